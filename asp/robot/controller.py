"""TCP pose control: relative actions move a clipped TCP target, IK turns it into joint targets.

Backend-agnostic and batched: every backend calls `TCPController.apply` once per control step
and only servos its joints to the returned targets.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from asp.robot.ik import ClosedFormIK, few_on_cpu, home_qpos, solve_yaw_pitch_floats
from asp.scene import SceneSpec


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
        self._floats = (self.low.tolist(), self.high.tolist(), self.rot_step.tolist(), self.rot_high.tolist(),
                        self.max_joint_step.tolist())
        """the limits and steps as Python floats, for the small-batch path"""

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
        targets.

        A handful of fused torch ops and the closed-form IK; a few worlds on the CPU take the same steps in
        plain floats, where each torch op's fixed cost would outweigh the work (bench/ik_cost.py).
        """
        if few_on_cpu(action):
            return self._apply_floats(action, prev)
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

    def _apply_floats(self, action: torch.Tensor, prev: ControlTargets) -> ControlTargets:
        """`apply` world by world in Python floats, the targets rounded to float32 as the torch path keeps them."""
        low, high, rot_step, rot_high, max_step = self._floats
        step, grip_step, travel = self.spec.control.pos_step, self.grip_step, self.travel
        pos, rot, grip = [], [], []
        for a, p, r, g in zip(action.tolist(), prev.tcp_target_pos.tolist(), prev.tcp_target_rot.tolist(),
                              prev.gripper_target.tolist(), strict=True):
            a = [min(1.0, max(-1.0, x)) for x in a]
            pos.append([min(h, max(lo, x + step * d)) for x, d, lo, h in zip(p, a[:3], low, high, strict=True)])
            rot.append([min(h, max(-h, x + s * d)) for x, d, s, h in zip(r, a[3:5], rot_step, rot_high, strict=True)])
            grip.append(min(travel, max(0.0, g + grip_step * a[5])))
        pos32, rot32 = np.array(pos, dtype=np.float32), np.array(rot, dtype=np.float32)
        prev_q = prev.arm_target.tolist()
        solved = solve_yaw_pitch_floats(self.ik.geometry, pos32.tolist(), rot32.tolist(), prev_q)
        q = [[p + min(m, max(-m, x - p)) for x, p, m in zip(qs, ps, max_step, strict=True)]
             for qs, ps in zip(solved, prev_q, strict=True)]
        return ControlTargets(*(torch.from_numpy(x) for x in (pos32, rot32, np.array(grip, dtype=np.float32),
                                                               np.array(q, dtype=np.float32))))
