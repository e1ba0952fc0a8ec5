"""What both games need from the worlds: seeded initial states and observations."""

from __future__ import annotations

import numpy as np
import torch

from asp.backends.base import Backend, SimState, initial_state
from asp.game.observations import Obs, ObservationBuilder
from asp.game.packed import PackedState
from asp.robot.controller import TCPController


class World:
    """One backend seen by a game: fresh initial states from the game's own seed, and observations.

    Initial states come from the backend-agnostic sampler (`asp.backends.base.initial_state`) driven by the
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

    def sample_ahead(self, num_envs: int, lookahead: int) -> InitialStates:
        """A queue of this world's initial states sampled ahead, handed out without reading the device."""
        return InitialStates(self, num_envs, lookahead)

    def render_goal(self, env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """uint8 (N, H, W, 3): every world's front view with the robot hidden (of worlds env_ids only, where given)."""
        return self.sim.render(("goal",), env_ids)["goal"]

    def observe(self, goal_pos: torch.Tensor, goal_quat: torch.Tensor, has_goal: torch.Tensor,
                symmetric: bool, goal_image: torch.Tensor | None, state: SimState | None = None,
                time_left: torch.Tensor | None = None) -> tuple[Obs, Obs]:
        """Alice's and Bob's observations of every world's current state (Bob's goal rows zero where no goal);
        `state` is the backend's get_state() when the caller already took it; `time_left` (N,), where given,
        ends Bob's robot row."""
        state = self.sim.get_state() if state is None else state
        tcp_pos, _ = self.sim.tcp_pose()
        contacts = self.sim.contacts()
        images = self.sim.render(self.cameras) if self.cameras else None
        alice = self.builder.alice(state, tcp_pos, contacts, images)
        image = None
        if self.cameras and goal_image is not None:
            image = goal_image * has_goal.view(-1, 1, 1, 1).to(goal_image.dtype)
        bob = self.builder.bob(alice, state, goal_pos, goal_quat, symmetric=symmetric, goal_image=image,
                               has_goal=has_goal, time_left=time_left)
        return alice, bob


class InitialStates:
    """The world's stream of initial states, sampled ahead on the host so that a step can hand them out.

    take(mask) gives the next states to the envs where mask, in env order, exactly as sampling them then
    would have; it reads the device (how many were taken) only when the host cannot prove that the
    queue still holds a state for every env, i.e. every `lookahead` steps unless fill() is called between.
    """

    def __init__(self, world: World, num_envs: int, lookahead: int) -> None:
        self.world = world
        self.num_envs = num_envs
        self.capacity = num_envs * (lookahead + 1)
        self.rows: PackedState | None = None
        self.head = torch.zeros((), dtype=torch.long, device=world.device)
        self.sampled = 0
        """stream index one past the last state sampled (host)"""
        self.known = 0
        """stream index of the next state to hand out, as last read from the device"""
        self.unread = 0
        """states possibly handed out since that read (an upper bound)"""
        self.batches: list[tuple[int, dict]] = []
        """(stream index, the generator's state before it) of each sampled batch not yet all handed out"""

    def fill(self, target: int | None = None) -> None:
        """Read how many were taken (one sync) and sample until `target` (default: capacity) are waiting."""
        self.known, self.unread = int(self.head), 0
        while len(self.batches) > 1 and self.batches[1][0] <= self.known:
            del self.batches[0]
        count = min(self.capacity, target or self.capacity) - (self.sampled - self.known)
        if count <= 0:
            return
        self.batches.append((self.sampled, self.world.rng.bit_generator.state))
        new = PackedState.pack(self.world.sample_initial(count))
        slots = torch.arange(self.sampled, self.sampled + count, device=self.world.device) % self.capacity
        if self.rows is None:
            self.rows = PackedState(new.values.new_zeros(self.capacity, new.values.shape[1]),
                                    {k: v.new_zeros(self.capacity, *v.shape[1:]) for k, v in new.others.items()},
                                    new.layout)
        self.rows.index_copy_(slots, new)
        self.sampled += count

    def take(self, mask: torch.Tensor) -> PackedState:
        """(N rows) the next initial states for the envs where mask (N,) bool, in env order; others: any row."""
        if self.rows is None or self.sampled - self.known - self.unread < self.num_envs:
            self.fill()
        rank = (mask.long().cumsum(0) - 1).clamp(min=0)
        slots = (self.head + rank) % self.capacity
        self.head += mask.sum()
        self.unread += self.num_envs
        return self.rows.index(slots)

    def rng_state(self) -> dict:
        """The generator's state as if only the states handed out had been sampled (for checkpoints)."""
        taken = int(self.head)
        rng = self.world.rng.bit_generator
        if taken >= self.sampled or not self.batches:
            return rng.state
        start, before = [b for b in self.batches if b[0] <= taken][-1]
        if taken == start:
            return before
        now = rng.state
        rng.state = before
        self.world.sample_initial(taken - start)
        at = rng.state
        rng.state = now
        return at

    def set_rng_state(self, state: dict) -> None:
        """Continue the stream from `state`: the states sampled ahead are dropped."""
        self.world.rng.bit_generator.state = state
        self.rows, self.sampled, self.known, self.unread, self.batches = None, 0, 0, 0, []
        self.head.zero_()
