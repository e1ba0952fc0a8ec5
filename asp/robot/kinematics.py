"""Batched torch forward kinematics, Jacobian and reference damped-least-squares IK of the DH arm.

Every backend builds its arm from the same DH table, so these functions are the one truth of
where the TCP is for given joint angles, on any engine and device.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np
import torch

from asp.scene import ArmSpec, GripperSpec

Array = np.ndarray | torch.Tensor

# Flange orientation at which the gripper points straight down: z -> -z, x -> x, y -> -y.
R_DOWN = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))


def rot_y(angle: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations about y."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(*angle.shape, 3, 3)


def rot_z(angle: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations about z."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*angle.shape, 3, 3)


def rotation_error(r_des: torch.Tensor, r_cur: torch.Tensor) -> torch.Tensor:
    """(..., 3) world-frame axis-angle vector that rotates r_cur onto r_des."""
    r = r_des @ r_cur.transpose(-1, -2)
    cos = ((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    angle = torch.acos(cos)
    axis = torch.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    sin = torch.sin(angle)
    scale = torch.where(sin.abs() > 1e-6, angle / (2 * sin), 0.5 + angle**2 / 12)
    return axis * scale.unsqueeze(-1)


def tcp_rotation(yaw: torch.Tensor, pitch: torch.Tensor) -> torch.Tensor:
    """Gripper orientation for a wrist yaw (about world z) and tilt, pointing down at zero."""
    down = torch.tensor(R_DOWN, dtype=yaw.dtype, device=yaw.device)
    return rot_z(yaw) @ rot_y(pitch) @ down


def tcp_rotation_arrays(xp: ModuleType, yaw: Array, pitch: Array) -> Array:
    """tcp_rotation (N, 3, 3) in numpy or torch (xp), from constants-free ops (CUDA-graph safe)."""
    cy, sy, cp, sp = xp.cos(yaw), xp.sin(yaw), xp.cos(pitch), xp.sin(pitch)
    rows = [cy * cp, sy, -cy * sp, sy * cp, -cy, -sy * sp, -sp, xp.zeros_like(sp), -cp]
    return xp.stack(rows, -1).reshape(-1, 3, 3)


class ArmKinematics:
    """The DH arm plus gripper TCP offset, evaluated on batches of joint angles."""

    def __init__(self, arm: ArmSpec, gripper: GripperSpec, device: torch.device | str = "cpu"):
        self.arm = arm
        self.device = torch.device(device)
        dt = torch.float64
        self.d = torch.tensor(arm.d, dtype=dt, device=self.device)
        self.a = torch.tensor(arm.a, dtype=dt, device=self.device)
        self.alpha = torch.tensor(arm.alpha, dtype=dt, device=self.device)
        self.low = torch.tensor(arm.joint_low, dtype=dt, device=self.device)
        self.high = torch.tensor(arm.joint_high, dtype=dt, device=self.device)
        self.base_pos = torch.tensor(arm.base_pos, dtype=dt, device=self.device)
        self.base_rot = rot_z(torch.tensor(arm.base_yaw, dtype=dt, device=self.device))
        self.tcp_offset = gripper.tcp_offset
        self._cos_alpha, self._sin_alpha = torch.cos(self.alpha), torch.sin(self.alpha)

    def frames(self, q: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Joint-axis frames: rotations and origins before each joint, then the flange.

        Each joint's Rz(q) Tz(d) Tx(a) Rx(alpha) is built for all six joints in one stack (the
        standard DH matrix), so a call is a handful of batched ops, not dozens.
        """
        q = q.to(torch.float64)
        b = q.shape[0]
        c, s = torch.cos(q), torch.sin(q)
        ca, sa = self._cos_alpha.expand(b, 6), self._sin_alpha.expand(b, 6)
        zero = torch.zeros_like(c)
        link_rot = torch.stack([c, -s * ca, s * sa, s, c * ca, -c * sa, zero, sa, ca], -1).reshape(b, 6, 3, 3)
        link_pos = torch.stack([self.a * c, self.a * s, self.d.expand(b, 6)], -1)
        rot = self.base_rot.expand(b, 3, 3)
        pos = self.base_pos.expand(b, 3)
        rots, poss = [rot], [pos]
        for i in range(6):
            pos = pos + (rot @ link_pos[:, i].unsqueeze(-1)).squeeze(-1)
            rot = rot @ link_rot[:, i]
            rots.append(rot)
            poss.append(pos)
        return rots, poss

    def tcp(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (B, 3) and rotation (B, 3, 3) for joint angles (B, 6)."""
        rots, poss = self.frames(q)
        flange_rot, flange_pos = rots[-1], poss[-1]
        return flange_pos + flange_rot[:, :, 2] * self.tcp_offset, flange_rot

    def jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Geometric Jacobian (B, 6, 6) of the TCP, with the TCP position and rotation."""
        rots, poss = self.frames(q)
        tcp_rot = rots[-1]
        tcp_pos = poss[-1] + tcp_rot[:, :, 2] * self.tcp_offset
        z = torch.stack([r[:, :, 2] for r in rots[:6]], 1)
        origins = torch.stack(poss[:6], 1)
        lin = torch.linalg.cross(z, tcp_pos.unsqueeze(1) - origins, dim=-1)
        return torch.cat([lin, z], -1).transpose(1, 2), tcp_pos, tcp_rot

    def dls_ik(
        self,
        pos: torch.Tensor,
        rot: torch.Tensor,
        q0: torch.Tensor,
        iterations: int = 12,
        damping: float = 1e-3,
        tolerance: float = 1e-9,
    ) -> torch.Tensor:
        """Damped-least-squares IK from q0 towards the TCP pose (pos, rot); joint limits kept.

        The numerical reference the closed form (asp.robot.ik) is tested and timed against; no
        controller uses it (bench/ik_cost.py: it is slower at every batch size). Stops early once every world's pose error is below `tolerance` (m and rad): warm-started
        from the last solution, a control step's move converges in a few iterations, and each
        iteration is dozens of small batched ops (about 0.4 ms on a CPU core).
        """
        q = q0.to(torch.float64).clone()
        pos, rot = pos.to(torch.float64), rot.to(torch.float64)
        eye = torch.eye(6, dtype=torch.float64, device=q.device) * damping**2
        for _ in range(iterations):
            jac, p, r = self.jacobian(q)
            err = torch.cat([pos - p, rotation_error(rot, r)], -1)
            if tolerance > 0 and float(err.abs().max()) < tolerance:
                break
            jjt = jac @ jac.transpose(1, 2) + eye
            dq = (jac.transpose(1, 2) @ torch.linalg.solve(jjt, err.unsqueeze(-1))).squeeze(-1)
            q = torch.minimum(torch.maximum(q + dq.clamp(-0.5, 0.5), self.low), self.high)
        return q

