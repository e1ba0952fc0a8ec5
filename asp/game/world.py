"""What both games need from the worlds: seeded initial states, row-wise snapshots, observations."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import torch

from asp.backends.base import Backend, SimState
from asp.backends.initial import initial_state
from asp.game.observations import Obs, ObservationBuilder
from asp.robot.controller import TCPController


def write_rows(dst: SimState, env_ids: torch.Tensor, src: SimState) -> None:
    """In place: dst's rows env_ids take src's rows (src a full batch, or a sub-batch of len(env_ids))."""
    full = src.num_envs == dst.num_envs and env_ids.numel() != dst.num_envs
    for f in fields(dst):
        d = getattr(dst, f.name)
        s = getattr(src, f.name)
        d[env_ids] = (s[env_ids] if full else s).to(d.device, d.dtype)


def stack_rows(parts: list[tuple[torch.Tensor, SimState]]) -> tuple[torch.Tensor, SimState]:
    """Concatenate sub-batches (env_ids, rows) into one (env_ids, state) for a single set_state call."""
    ids = torch.cat([p[0] for p in parts])
    return ids, SimState(**{
        f.name: torch.cat([getattr(p[1], f.name).to(getattr(parts[0][1], f.name).dtype) for p in parts])
        for f in fields(SimState)
    })


class World:
    """One backend seen by a game: fresh initial states from the game's own seed, and observations.

    Initial states come from the backend-agnostic sampler (`asp.backends.initial`) driven by the
    game's generator, so one seed gives the same s0 on every engine and a reseed repeats them.
    """

    def __init__(self, sim: Backend, seed: int = 0, cameras: tuple[str, ...] = ()):
        known = tuple(c for c in sim.spec.camera_names if c != "goal")
        for c in cameras:
            if c not in known:
                raise ValueError(f"unknown camera {c!r} for observations; choose from {known}")
        self.sim = sim
        self.spec = sim.spec
        self.num_envs = sim.num_envs
        self.device = torch.device(sim.device)
        self.cameras = tuple(cameras)
        self.controller = TCPController(sim.spec, self.device)
        self.builder = ObservationBuilder(sim.spec, self.device)
        self.rng = np.random.default_rng(seed)

    def sample_initial(self, n: int) -> SimState:
        """n fresh initial states (robot at home, objects apart on the table)."""
        return initial_state(self.controller, self.rng, n)

    def render_goal(self) -> torch.Tensor:
        """uint8 (N, H, W, 3): every world's front view with the robot hidden."""
        return self.sim.render(("goal",))["goal"]

    def observe(self, goal_pos: torch.Tensor, goal_quat: torch.Tensor, has_goal: torch.Tensor,
                symmetric: bool, goal_image: torch.Tensor | None) -> tuple[Obs, Obs]:
        """Alice's and Bob's observations of every world's current state (Bob's goal rows zero where no goal)."""
        state = self.sim.get_state()
        tcp_pos, _ = self.sim.tcp_pose()
        contacts = self.sim.contacts()
        images = self.sim.render(self.cameras) if self.cameras else None
        alice = self.builder.alice(state, tcp_pos, contacts, images)
        image = None
        if self.cameras and goal_image is not None:
            image = goal_image * has_goal.view(-1, 1, 1, 1).to(goal_image.dtype)
        bob = self.builder.bob(alice, state, goal_pos, goal_quat, symmetric=symmetric, goal_image=image,
                               has_goal=has_goal)
        return alice, bob
