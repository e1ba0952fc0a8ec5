"""Scripted players for the game tests: a pick-rotate-place solver that reads the world's state."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from asp.backends.base import SimState
from asp.game.holdout_goals import resting_pose
from asp.scene import SceneSpec


@dataclass(frozen=True)
class Move:
    """Drive the TCP target to `pos` (3,) and wrist yaw `yaw` with gripper command `grip`, for `steps`."""

    pos: torch.Tensor
    yaw: float
    grip: float
    steps: int
    speed: float = 1.0


def wrap_quarter(a: float) -> float:
    """An angle wrapped to [-pi/4, pi/4): cubes look alike every quarter turn."""
    return (a + math.pi / 4) % (math.pi / 2) - math.pi / 4


class PickPlaceSolver:
    """Per env: grasp the block aligned with its faces, lift, turn to the goal's yaw, set it down."""

    def __init__(self, spec: SceneSpec, num_envs: int):
        self.spec = spec
        self.plans: list[list[Move]] = [[] for _ in range(num_envs)]
        self.counters = [0] * num_envs

    def plan(self, env: int, state: SimState, k: int, goal_pos: torch.Tensor, goal_quat: torch.Tensor) -> None:
        """New plan for env: carry object k from where it is to goal_pos/goal_quat (its goal row)."""
        pos = state.obj_pos[env, k].double()
        cur_yaw = float(state.tcp_target_rot[env, 0])
        obj_yaw, _ = resting_pose(state.obj_quat[env, k].double())
        goal_yaw, _ = resting_pose(goal_quat.double())
        grasp_yaw = cur_yaw + wrap_quarter(float(obj_yaw) - cur_yaw)
        place_yaw = grasp_yaw + wrap_quarter(float(goal_yaw) - float(obj_yaw))
        up = torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)
        goal = goal_pos.double()
        self.plans[env] = [
            Move(pos + up, grasp_yaw, -1.0, 14), Move(pos, grasp_yaw, -1.0, 10, 0.5),
            Move(pos, grasp_yaw, 1.0, 10), Move(pos + up, grasp_yaw, 1.0, 8),
            Move(goal + up, place_yaw, 1.0, 16), Move(goal + torch.tensor([0.0, 0.0, 0.003]), place_yaw, 1.0, 12, 0.5),
            Move(goal, place_yaw, -1.0, 8), Move(goal + up, place_yaw, -1.0, 10),
        ]
        self.counters[env] = 0

    def act(self, state: SimState) -> torch.Tensor:
        """(N, 6) actions following each env's plan (zeros once it is used up)."""
        c = self.spec.control
        out = torch.zeros(len(self.plans), 6)
        for e, plan in enumerate(self.plans):
            t = self.counters[e]
            for m in plan:
                if t < m.steps:
                    break
                t -= m.steps
            else:
                continue
            self.counters[e] += 1
            move = ((m.pos - state.tcp_target_pos[e].double()) / c.pos_step).clamp(-m.speed, m.speed)
            out[e, :3] = move.float()
            out[e, 3] = max(-1.0, min(1.0, (m.yaw - float(state.tcp_target_rot[e, 0])) / c.yaw_step))
            out[e, 5] = m.grip
        return out
