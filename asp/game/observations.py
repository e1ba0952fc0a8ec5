"""Backend-agnostic observations for Alice and Bob (paper appendix B.3), as dicts of tensors.

Layout (float32 unless noted; padded objects are zero rows with `obj_mask` False):

- ``"robot"`` (N, ROBOT_DIM=20): sin (6) and cos (6) of the arm joint angles (joints turn
  through +-2 pi, so raw angles would wrap), TCP position (3), TCP linear velocity (3, exact:
  the arm Jacobian times the joint velocities), finger positions (2).
- ``"objects"`` (N, K, OBJECT_DIM=21) for Alice: position (3), orientation quaternion
  (4, w x y z with w >= 0), linear velocity (3), angular velocity (3, world frame), position
  relative to the TCP (3, object - TCP), gripper contact (2, left / right finger), half-size (3).
- Bob's ``"objects"`` (N, K, BOB_OBJECT_DIM=35): Alice's row plus the goal features
  (GOAL_DIM=14): goal position (3), goal quaternion (4), goal - object position (3), the
  smallest rotation from object to goal (4, in the object's frame; over the cube symmetries
  when the task has faces alike).
- ``"obj_mask"`` (N, K) bool.
- With ``GameConfig.bob_time_left`` (a switch, not in the paper), Bob's ``"robot"`` row has one more
  feature (BOB_ROBOT_DIM = ROBOT_DIM + 1): the share of his timeout still left, 1 at his turn's start.
- With images on: ``"front"`` and ``"wrist"`` uint8 (N, H, W, 3) for both, and Bob's
  ``"goal"`` (the front camera on the goal state, robot hidden).
"""

from __future__ import annotations

import torch

from asp.backends.base import Contacts, SimState
from asp.game.rotations import relative_rotation
from asp.quaternions import quat_canonical
from asp.robot.kinematics import ArmKinematics
from asp.scene import SceneSpec

Obs = dict[str, torch.Tensor]

ROBOT_DIM = 20
BOB_ROBOT_DIM = ROBOT_DIM + 1
"""Bob's robot row with the time-left feature"""
OBJECT_DIM = 21
GOAL_DIM = 14
BOB_OBJECT_DIM = OBJECT_DIM + GOAL_DIM
OBJ_POS = slice(0, 3)
"""columns of an object row holding its position"""
OBJ_QUAT = slice(3, 7)
"""columns of an object row holding its quaternion"""


class ObservationBuilder:
    """Builds Alice's and Bob's observations for one scene from a SimState and the sensors."""

    def __init__(self, spec: SceneSpec, device: torch.device | str = "cpu"):
        self.spec = spec
        self.device = torch.device(device)
        self.kin = ArmKinematics(spec.arm, spec.gripper, self.device)
        self.half_size = torch.tensor([o.half_size for o in spec.objects], dtype=torch.float32,
                                      device=self.device)

    def robot(self, state: SimState, tcp_pos: torch.Tensor) -> torch.Tensor:
        """(N, ROBOT_DIM) joint sin/cos, TCP position and velocity, finger positions."""
        q = state.arm_qpos.to(torch.float64)
        jac, _, _ = self.kin.jacobian(q)
        tcp_vel = (jac[:, :3] @ state.arm_qvel.to(torch.float64).unsqueeze(-1)).squeeze(-1)
        parts = [torch.sin(q), torch.cos(q), tcp_pos.to(torch.float64), tcp_vel,
                 state.finger_qpos.to(torch.float64)]
        return torch.cat(parts, -1).to(torch.float32)

    def objects(self, state: SimState, tcp_pos: torch.Tensor, contacts: Contacts) -> torch.Tensor:
        """(N, K, OBJECT_DIM) Alice's per-object rows (zero for padded objects)."""
        n, k = state.obj_pos.shape[:2]
        pos = state.obj_pos.to(torch.float64)
        rel = pos - tcp_pos.to(torch.float64).unsqueeze(1)
        parts = [pos, quat_canonical(state.obj_quat.to(torch.float64)), state.obj_linvel.to(torch.float64),
                 state.obj_angvel.to(torch.float64), rel, contacts.obj_gripper.to(torch.float64),
                 self.half_size.to(torch.float64).expand(n, k, 3)]
        rows = torch.cat(parts, -1).to(torch.float32)
        return rows * state.obj_mask.unsqueeze(-1)

    def alice(self, state: SimState, tcp_pos: torch.Tensor, contacts: Contacts,
              images: dict[str, torch.Tensor] | None = None) -> Obs:
        """Alice's observation dict (no goal)."""
        obs = {
            "robot": self.robot(state, tcp_pos),
            "objects": self.objects(state, tcp_pos, contacts),
            "obj_mask": state.obj_mask.clone(),
        }
        if images:
            obs.update({name: img for name, img in images.items() if name != "goal"})
        return obs

    def bob(self, alice: Obs, state: SimState, goal_pos: torch.Tensor, goal_quat: torch.Tensor,
            symmetric: bool = False, goal_image: torch.Tensor | None = None,
            has_goal: torch.Tensor | None = None, time_left: torch.Tensor | None = None) -> Obs:
        """Bob's observation dict: Alice's with goal features on every object row (and the goal image).

        `has_goal` (N,) bool zeroes the goal features of worlds that have no goal yet; `time_left` (N,),
        where given, is appended to the robot row.
        """
        obs = dict(alice)
        if time_left is not None:
            obs["robot"] = with_time_left(alice["robot"], time_left)
        mask = state.obj_mask if has_goal is None else state.obj_mask & has_goal.unsqueeze(-1)
        obs["objects"] = add_goal_features(alice["objects"], state.obj_pos, state.obj_quat, goal_pos,
                                           goal_quat, mask=mask, symmetric=symmetric)
        if goal_image is not None:
            obs["goal"] = goal_image
        return obs


def time_left_share(turn_step: torch.Tensor, timeout: torch.Tensor) -> torch.Tensor:
    """The share of Bob's timeout still left after `turn_step` steps of his turn, in [0, 1]."""
    return (1.0 - turn_step.to(torch.float32) / timeout.clamp(min=1).to(torch.float32)).clamp(0.0, 1.0)


def with_time_left(robot: torch.Tensor, time_left: torch.Tensor) -> torch.Tensor:
    """Robot rows (..., ROBOT_DIM) with the time-left feature (...,) appended: Bob's (..., BOB_ROBOT_DIM)."""
    return torch.cat([robot, time_left.to(robot.dtype).unsqueeze(-1)], -1)


def add_goal_features(
    alice_objects: torch.Tensor,
    obj_pos: torch.Tensor | None,
    obj_quat: torch.Tensor | None,
    goal_pos: torch.Tensor,
    goal_quat: torch.Tensor,
    mask: torch.Tensor | None = None,
    symmetric: bool = False,
) -> torch.Tensor:
    """(..., K, BOB_OBJECT_DIM) Alice's object rows with goal features appended, for Bob or ABC relabelling.

    `obj_pos`/`obj_quat` default to the pose columns of the rows themselves (exact to float32);
    goals broadcast against the rows' leading axes, so one goal (N, K, .) relabels a whole
    trajectory (T, N, K, .). `mask` (broadcastable to (..., K)) zeroes padded objects.
    """
    if alice_objects.shape[-1] != OBJECT_DIM:
        raise ValueError(f"alice_objects must have {OBJECT_DIM} features per object, got {alice_objects.shape[-1]}")
    dt = torch.float64
    pos = (alice_objects[..., OBJ_POS] if obj_pos is None else obj_pos).to(dt)
    quat = (alice_objects[..., OBJ_QUAT] if obj_quat is None else obj_quat).to(dt)
    gpos, gquat = goal_pos.to(dt), goal_quat.to(dt)
    pos, gpos = torch.broadcast_tensors(pos, gpos)
    quat, gquat = torch.broadcast_tensors(quat, gquat)
    rel_rot = relative_rotation(quat, gquat, symmetric)
    feats = torch.cat([gpos, quat_canonical(gquat), gpos - pos, rel_rot], -1).to(alice_objects.dtype)
    feats = feats.expand(*alice_objects.shape[:-1], GOAL_DIM)
    if mask is not None:
        feats = feats * mask.to(feats.dtype).unsqueeze(-1)
    return torch.cat([alice_objects, feats], -1)
