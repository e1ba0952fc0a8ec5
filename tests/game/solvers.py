"""Scripted players for the game tests: a pick-rotate-place solver that reads the world's state."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from asp.backends.base import SimState
from asp.game.holdouts.goals import resting_pose
from asp.robot.kinematics import ArmKinematics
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


ROBOT_Q_SIN, ROBOT_Q_COS, ROBOT_TCP, ROBOT_FINGERS = slice(0, 6), slice(6, 12), slice(12, 15), slice(18, 20)
"""columns of Bob's robot row: joint sin, joint cos, TCP position, finger positions"""
OBJ_QUAT, OBJ_REL = slice(3, 7), slice(13, 16)
"""columns of an object row: quaternion, position relative to the TCP (object - TCP)"""
GOAL_POS, GOAL_QUAT = slice(21, 24), slice(24, 28)
"""columns of Bob's object row: goal position and quaternion"""


class StatePickPlace:
    """Pick-turn-place of object 0 as a function of Bob's observation alone (no plan, no clock).

    The phase is read off the observation: holding (the fingers stopped part-closed, the block
    between them) carries it, lifted, over the goal and turns it to the goal's yaw; at the grasp pose
    the gripper closes; anywhere else the gripper opens and the TCP goes over the block (turning
    to its faces), then down. So a memoryless policy can copy it exactly.
    """

    LIFT = 0.05
    """metres above the goal at which a held block travels"""
    HOVER = 0.07
    """metres above the block at which the open gripper lines up"""
    XY_TOL = 0.012
    """metres of TCP-block misalignment allowed before descending or closing"""
    YAW_TOL = 0.15
    """radians of gripper-face misalignment allowed before descending"""
    SPEED = 0.6
    """largest position action: the arm keeps up with its target (at 1 the target runs ahead and overshoots)"""

    def __init__(self, spec: SceneSpec):
        self.spec = spec
        self.kin = ArmKinematics(spec.arm, spec.gripper)
        self.travel = spec.gripper.finger_travel

    def wrist_yaw(self, robot: torch.Tensor) -> torch.Tensor:
        """(N,) the gripper's yaw about world z, from the joint angles Bob observes."""
        q = torch.atan2(robot[:, ROBOT_Q_SIN], robot[:, ROBOT_Q_COS]).double()
        _, rot = self.kin.tcp(q)
        return torch.atan2(rot[:, 1, 0], rot[:, 0, 0])

    def act(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """(N, 6) actions in [-1, 1] from Bob's observation (robot, objects rows of object 0)."""
        robot, row = obs["robot"].double(), obs["objects"][:, 0].double()
        tcp, fingers = robot[:, ROBOT_TCP], robot[:, ROBOT_FINGERS].mean(-1)
        rel = row[:, OBJ_REL]
        block = tcp + rel
        goal = row[:, GOAL_POS]
        yaw = self.wrist_yaw(robot)
        block_yaw, _ = resting_pose(row[:, OBJ_QUAT])
        goal_yaw, _ = resting_pose(row[:, GOAL_QUAT])
        grasp_err = quarter(block_yaw - yaw)
        place_err = quarter(goal_yaw - block_yaw)
        centred = rel[:, :2].norm(dim=-1) < self.XY_TOL
        pinched = (fingers > 0.25 * self.travel) & (fingers < 0.8 * self.travel)
        holding = pinched & (rel[:, :2].norm(dim=-1) < 0.035) & (rel[:, 2].abs() < 0.02)
        at_grasp = centred & (rel[:, 2].abs() < 0.01) & (grasp_err.abs() < self.YAW_TOL)
        carry = self._carry(tcp, block, goal)
        reach = self._reach(tcp, block, fingers, centred & (grasp_err.abs() < self.YAW_TOL))
        target = torch.where(holding.unsqueeze(-1), carry, torch.where(at_grasp.unsqueeze(-1), tcp, reach))
        c = self.spec.control
        out = torch.zeros(robot.shape[0], 6, dtype=torch.float64)
        out[:, :3] = ((target - tcp) / c.pos_step).clamp(-self.SPEED, self.SPEED)
        out[:, 3] = (torch.where(holding, place_err, torch.where(at_grasp, 0.0, grasp_err)) / c.yaw_step).clamp(-1, 1)
        out[:, 5] = torch.where(holding | at_grasp, 1.0, -1.0)
        return out.float()

    def _carry(self, tcp: torch.Tensor, block: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """TCP targets with the block held: in a funnel over the goal (higher the farther off), up before across."""
        off = (goal[:, :2] - block[:, :2]).norm(dim=-1)
        height = goal[:, 2] + (1.5 * (off - 0.01)).clamp(0.0, self.LIFT)
        target = tcp.clone()
        target[:, 2] = tcp[:, 2] + height - block[:, 2]
        move = (block[:, 2] > height - 0.015).unsqueeze(-1)
        target[:, :2] = torch.where(move, tcp[:, :2] + goal[:, :2] - block[:, :2], tcp[:, :2])
        return target

    def _reach(self, tcp: torch.Tensor, block: torch.Tensor, fingers: torch.Tensor,
               lined_up: torch.Tensor) -> torch.Tensor:
        """TCP targets with the gripper empty: over the block, then down to its centre once lined up and open."""
        down = lined_up & (fingers < 0.15 * self.travel)
        target = block.clone()
        target[:, 2] = torch.where(down, block[:, 2], block[:, 2] + self.HOVER)
        high = tcp[:, 2] > block[:, 2] + self.HOVER - 0.02
        target[:, :2] = torch.where((high | down).unsqueeze(-1), block[:, :2], tcp[:, :2])
        return target


def quarter(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi/4, pi/4) (tensor wrap_quarter)."""
    return torch.remainder(a + math.pi / 4, math.pi / 2) - math.pi / 4
