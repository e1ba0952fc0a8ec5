"""TCP pose control: relative actions move a clipped TCP target, IK turns it into joint targets.

Backend-agnostic and batched: every backend calls `TCPController.apply` once per control step
and only servos its joints to the returned targets. CPU batches take the step world by world in
compiled code; a GPU's take it in a handful of fused torch ops.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
import torch

from asp.robot.ik import ClosedFormIK, control_rows, home_qpos
from asp.scene import SceneSpec

THREADED_MIN = 128
"""Smallest CPU batch whose compiled step is split over the backend's threads (a pool's dispatch costs about as
much as 30 worlds' steps)"""


@dataclass(frozen=True)
class ControlTargets:
    """What the controller carries between steps (the controller part of SimState)."""

    tcp_target_pos: torch.Tensor
    tcp_target_rot: torch.Tensor
    gripper_target: torch.Tensor
    arm_target: torch.Tensor

    def replace_envs(self, env_ids: torch.Tensor, new: ControlTargets) -> ControlTargets:
        """A copy with the rows env_ids taken from `new` (a sub-batch of len(env_ids)), as set_state needs."""
        fields = {}
        for f in dataclasses.fields(self):
            t = getattr(self, f.name).clone()
            t[env_ids] = getattr(new, f.name).to(t.device, t.dtype)
            fields[f.name] = t
        return ControlTargets(**fields)


class TCPController:
    """Maps (N, 6) actions in [-1, 1] to TCP, gripper and joint targets for one scene."""

    def __init__(self, spec: SceneSpec, device: torch.device | str = "cpu"):
        self.spec = spec
        self.device = torch.device(device)
        self.ik = ClosedFormIK(spec.arm, spec.gripper)
        t, c = spec.table, spec.control
        m = c.workspace_margin
        self.low = torch.tensor(
            [t.area_low[0] - m, t.area_low[1] - m, t.height + c.min_tcp_height],
            dtype=torch.float32,
            device=self.device,
        )
        self.high = torch.tensor(
            [t.area_high[0] + m, t.area_high[1] + m, t.height + c.max_tcp_height],
            dtype=torch.float32,
            device=self.device,
        )
        self.home_pos = (t.area_center_x, t.area_center_y, t.height + c.home_height)
        self.home_q = home_qpos(spec.arm, spec.gripper, self.home_pos).to(self.device)
        self.travel = spec.gripper.finger_travel
        self.grip_step = c.gripper_step * self.travel
        self.rot_step = torch.tensor([c.yaw_step, c.pitch_step], device=self.device)
        self.rot_high = torch.tensor([c.yaw_limit, c.pitch_limit], device=self.device)
        self.rot_low = -self.rot_high
        self.max_joint_step = torch.tensor(spec.arm.max_joint_speed, device=self.device) * spec.timing.control_dt
        self.min_joint_step = -self.max_joint_step
        self._limits = np.array([*self.low.tolist(), *self.high.tolist(), *self.rot_step.tolist(),
                                 *self.rot_high.tolist(), *self.max_joint_step.tolist(), c.pos_step, self.grip_step,
                                 self.travel], dtype=np.float64)
        """what ik.control_rows reads: TCP low (3) and high (3), yaw and pitch steps (2) and limits (2), joint steps (6),
        then the TCP step, the gripper step and the finger travel"""
        self._pool: Executor | None = None
        self._parts = 1

    def use_threads(self, pool: Executor, parts: int) -> None:
        """Step CPU batches of THREADED_MIN worlds or more in `parts` row ranges on `pool` (the compiled step
        releases the GIL, so they run side by side)."""
        self._pool, self._parts = pool, max(1, int(parts))

    def home(self, n: int) -> ControlTargets:
        """Targets of the home pose: TCP over the placement area, pointing down, gripper open."""
        dev = self.device
        return ControlTargets(
            tcp_target_pos=torch.tensor(self.home_pos, dtype=torch.float32, device=dev).repeat(n, 1),
            tcp_target_rot=torch.zeros(n, 2, device=dev),
            gripper_target=torch.zeros(n, device=dev),
            arm_target=self.home_q.to(torch.float32).repeat(n, 1),
        )

    def clip_pos(self, pos: torch.Tensor) -> torch.Tensor:
        """TCP positions clipped to the workspace box (never into the table)."""
        return pos.clamp(self.low, self.high)

    def apply(self, action: torch.Tensor, prev: ControlTargets) -> ControlTargets:
        """New targets after one relative action (clamped to [-1, 1]); the IK takes the branch nearest the previous
        targets. A CPU batch is stepped in compiled code, a GPU's in torch (bench/ik_cost.py)."""
        if action.device.type == "cpu":
            return self._apply_compiled(action, prev)
        return self._apply_tensors(action, prev)

    def _apply_tensors(self, action: torch.Tensor, prev: ControlTargets) -> ControlTargets:
        """`apply` in a handful of fused torch ops and the batched IK, for any device."""
        action = action.clamp(-1.0, 1.0)
        pos = self.clip_pos(torch.add(prev.tcp_target_pos, action[:, 0:3], alpha=self.spec.control.pos_step))
        rot = torch.addcmul(prev.tcp_target_rot, action[:, 3:5], self.rot_step)
        rot = rot.clamp(self.rot_low, self.rot_high)
        grip = torch.add(prev.gripper_target, action[:, 5], alpha=self.grip_step).clamp(0.0, self.travel)
        q = self.ik.yaw_pitch(pos, rot, prev.arm_target)
        # The joint targets move at most at the arm's rated speed: where the IK solution jumps (another
        # branch, a wrap, an out-of-reach target) the arm would otherwise whip and fling what it holds.
        q = prev.arm_target + (q - prev.arm_target).clamp(self.min_joint_step, self.max_joint_step)
        return ControlTargets(pos, rot, grip, q)

    def _apply_compiled(self, action: torch.Tensor, prev: ControlTargets) -> ControlTargets:
        """`apply` world by world in float64 (ik.control_rows), the targets rounded to float32 as the torch path keeps
        them."""
        n = action.shape[0]
        out = (np.empty((n, 3), np.float32), np.empty((n, 2), np.float32), np.empty(n, np.float32),
               np.empty((n, 6), np.float32))
        ins = (action.detach().numpy(), *(getattr(prev, f.name).detach().numpy() for f in dataclasses.fields(prev)))
        geo, lim = self.ik.geometry.packed, self._limits

        def rows(r: slice) -> None:
            control_rows(*(x[r] for x in ins), geo, lim, *(x[r] for x in out))

        if self._pool is None or n < THREADED_MIN:
            rows(slice(None))
        else:
            bounds = np.linspace(0, n, self._parts + 1).astype(int).tolist()
            list(self._pool.map(rows, [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]))
        return ControlTargets(*(torch.from_numpy(x) for x in out))
