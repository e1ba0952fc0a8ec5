"""Small drivers for the game tests: a fixed block layout, teleporting players, turn runners."""

from __future__ import annotations

import dataclasses
import math

import torch

import asp
from asp.backends.base import SimState
from asp.game.game import BOB, GameConfig, SelfPlayGame, StepInfo
from asp.game.goals import GoalConfig
from asp.game.rewards import RewardConfig

HOME_XY = ((0.45, -0.1), (0.70, 0.15))
"""where the fixed layout puts objects 0 and 1 at s0"""
SPOTS = ((0.40, -0.22), (0.40, 0.02), (0.55, -0.15), (0.30, -0.05))
"""free places on the table, inside the placement area, for Alice to put object 0"""
OUT_OF_ZONE_XY = (0.55, 0.45)
OFF_TABLE_XY = (0.55, 0.95)


def make_game(num_envs: int = 2, num_objects: int = 2, alice_steps: int = 3, bob_steps: int = 2,
              goals: int = 5, fixed: bool = True, variant: str = "game", cameras: tuple[str, ...] = (),
              image_size: tuple[int, int] = (64, 64), seed: int = 0, time_left: bool = False,
              starts_near: bool = False) -> SelfPlayGame:
    """A mujoco self-play game with tiny turns; `fixed` makes every s0 the HOME_XY layout."""
    spec = asp.scene.blocks(num_objects, image_size=image_size)
    sim = asp.make_backend("mujoco", spec, num_envs=num_envs, seed=seed)
    cfg = GameConfig(alice_steps=alice_steps, bob_steps_per_object=bob_steps, goals_per_episode=goals,
                     goal=GoalConfig(), reward=RewardConfig(variant=variant), cameras=cameras, bob_time_left=time_left,
                     bob_starts_near=starts_near)
    game = SelfPlayGame(sim, cfg, seed=seed)
    if fixed:
        sample = game.world.sample_initial

        def layout(n: int) -> SimState:
            s = sample(n)
            pos, quat = s.obj_pos.clone(), torch.zeros_like(s.obj_quat)
            quat[..., 0] = 1.0
            for k, xy in enumerate(HOME_XY[:num_objects]):
                pos[:, k, :2] = torch.tensor(xy, dtype=pos.dtype)
            return dataclasses.replace(s, obj_pos=pos, obj_quat=quat)

        game.world.sample_initial = layout
        game.reset()
    return game


def zeros(game: SelfPlayGame) -> torch.Tensor:
    return torch.zeros(game.num_envs, 6)


def place(sim, env_ids: list[int], obj: int, xy: tuple[float, float], z: float | None = None,
          yaw: float = 0.0) -> None:
    """Teleport object `obj` of the given envs to xy at rest (on the table unless z is given)."""
    if not env_ids:
        return
    state = sim.get_state()
    pos, quat = state.obj_pos.clone(), state.obj_quat.clone()
    ids = torch.tensor(env_ids, device=pos.device)
    rest = sim.spec.table.height + sim.spec.objects[obj].half_size[2]
    pos[ids, obj] = torch.tensor([xy[0], xy[1], rest if z is None else z], dtype=pos.dtype, device=pos.device)
    quat[ids, obj] = torch.tensor([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], dtype=quat.dtype,
                                  device=quat.device)
    lin, ang = state.obj_linvel.clone(), state.obj_angvel.clone()
    lin[ids, obj] = 0.0
    ang[ids, obj] = 0.0
    new = dataclasses.replace(state, obj_pos=pos, obj_quat=quat, obj_linvel=lin, obj_angvel=ang)
    sim.set_state(new.index(ids), ids)


def copy_goal(game: SelfPlayGame, env_ids: list[int]) -> None:
    """A perfect Bob: put every object of the given envs exactly at its current goal pose."""
    if not env_ids:
        return
    state = game.sim.get_state()
    ids = torch.tensor(env_ids)
    zero = torch.zeros_like(state.obj_linvel)
    new = dataclasses.replace(state, obj_pos=game.goals.pos.clone(), obj_quat=game.goals.quat.clone(),
                              obj_linvel=zero, obj_angvel=zero)
    game.sim.set_state(new.index(ids), ids)


def alice_turn(game: SelfPlayGame, moves: dict[int, tuple[float, float]] | None = None) -> StepInfo:
    """Run one Alice turn in lockstep; before her last step put object 0 of env e at moves[e]."""
    for _ in range(game.config.alice_steps - 1):
        game.step(zeros(game))
    for env, xy in (moves or {}).items():
        place(game.sim, [env], 0, xy)
    return game.step(zeros(game))


def bob_turn(game: SelfPlayGame, copy: list[int] | None = None, max_steps: int = 1000) -> list[StepInfo]:
    """Step until some env's Bob turn ends (returning every step's info); envs in `copy` solve at once."""
    copy_goal(game, copy or [])
    infos = []
    for _ in range(max_steps):
        infos.append(game.step(zeros(game)))
        if (infos[-1].turn_end & (infos[-1].role == BOB)).any():
            return infos
    raise AssertionError("Bob's turn did not end")
