"""Exact closed-form IK of the UR-class arm (Hawkins' analytic solution for the UR DH geometry).

The TCP sits `tcp_offset` beyond the flange on the flange axis with the flange's orientation, so
it is the UR's last link lengthened: d6 + tcp_offset. Of the 8 solutions (shoulder, wrist and
elbow branches) the one nearest the previous joint targets is taken, each angle moved by 2*pi to
its representative nearest the previous targets inside the joint limits; switching the elbow's or
the wrist's side costs extra (SIDE_COST). Out of reach, the nearest clamped branch is taken; with
no branch inside the limits (or NaN input) the previous targets stay. The same math runs world by
world in compiled code (every CPU batch: no GIL, no per-op cost) or as about a hundred array ops
in torch (a GPU's batches; numpy runs the same ops, as a reference); `ClosedFormIK` picks by device.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np
import torch

from asp.jit import njit
from asp.robot.kinematics import ArmKinematics, Array, rotation_error, tcp_rotation, tcp_rotation_arrays
from asp.scene import ArmSpec, GripperSpec

TAU = 2 * math.pi
WRIST_EPS = 1e-10
"""|sin q5| below which the wrist is singular (q6 turns about the axes of q2, q3, q4): the wrist branches
coincide, so one keeps q6 at its previous target and the other keeps q2 + q3 + q4"""
REACH_TOL = 1e-9
"""How far past 1 an acos argument may be (rounding at full stretch) and still count as reachable"""
UNREACHED_COST = 1e3
"""Added to a branch's cost when its pose was out of reach and clamped (exact branches come first)"""
SIDE_COST = 0.25
"""Added per side switched (elbow: sign of sin q3, wrist: of sin q5) from the previous targets' side:
the flipped branch must be nearer by this many rad^2, which happens only next to a singularity"""
ELBOW_EDGE = 1 - 1e-12
"""|cos q3| clamp: out of reach the arm stretches to within 1.4e-6 rad of straight (1e-13 m short),
so the two elbow branches stay apart and the stretched arm remembers its side"""
LIMIT_COST = 1e6
"""Added to a branch's cost when an angle has no representative inside the joint limits"""


@dataclass(frozen=True)
class URGeometry:
    """The six DH lengths the analytic solution uses, with the base mount and the joint limits."""

    d1: float
    a2: float
    a3: float
    d4: float
    d5: float
    d6: float
    base_pos: tuple[float, float, float]
    base_yaw: float
    low: tuple[float, ...]
    high: tuple[float, ...]

    @staticmethod
    def of(arm: ArmSpec, gripper: GripperSpec) -> URGeometry:
        """The geometry of a UR-class DH table, the TCP folded into d6; refuses any other table."""
        d, a, alpha = arm.d, arm.a, arm.alpha
        zero_ok = abs(a[0]) + abs(d[1]) + abs(d[2]) + abs(a[3]) + abs(a[4]) + abs(a[5]) < 1e-12
        half = math.pi / 2
        alpha_ok = max(abs(x - y) for x, y in zip(alpha, (half, 0.0, 0.0, half, -half, 0.0), strict=True)) < 1e-9
        if not (zero_ok and alpha_ok):
            raise ValueError(f"closed-form IK needs a UR-class DH table, got d={d} a={a} alpha={alpha}")
        return URGeometry(
            d[0], a[1], a[2], d[3], d[4], d[5] + gripper.tcp_offset,
            tuple(arm.base_pos), arm.base_yaw, tuple(arm.joint_low), tuple(arm.joint_high),
        )  # fmt: skip

    @functools.cached_property
    def packed(self) -> np.ndarray:
        """The geometry as the compiled solver reads it: d1, a2, a3, d4, d5, d6, base xyz, base yaw, low, high."""
        return np.array([self.d1, self.a2, self.a3, self.d4, self.d5, self.d6, *self.base_pos, self.base_yaw,
                         *self.low, *self.high], dtype=np.float64)


@njit
def _remainder_tau(x: float) -> float:
    """math.remainder(x, TAU) (exact, as both are; ties aside) from an exact fmod, which numba compiles."""
    r = np.fmod(x, TAU)
    if r > math.pi:
        r -= TAU
    elif r < -math.pi:
        r += TAU
    return r


@njit
def _nearest(q: float, p: float, lo: float, hi: float) -> float:
    """The representative of q (mod 2*pi) nearest p, moved by 2*pi back inside [lo, hi] if it can be."""
    q = p + _remainder_tau(q - p)
    if q > hi:
        q -= TAU
    elif q < lo:
        q += TAU
    return q


@njit
def _limit_cost(q: float, lo: float, hi: float) -> float:
    """LIMIT_COST when q is outside [lo, hi], else 0."""
    return 0.0 if lo <= q <= hi else LIMIT_COST


@njit
def yaw_pitch_rotation(yaw: float, pitch: float, out: np.ndarray) -> None:
    """tcp_rotation of one world written into out (3, 3), for the compiled paths."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    out[0, 0], out[0, 1], out[0, 2] = cy * cp, sy, -cy * sp
    out[1, 0], out[1, 1], out[1, 2] = sy * cp, -cy, -sy * sp
    out[2, 0], out[2, 1], out[2, 2] = -sp, 0.0, -cp


@njit
def solve_one(geo: np.ndarray, px: float, py: float, pz: float, rot: np.ndarray, prev: np.ndarray,
              out: np.ndarray) -> None:
    """All 8 branches for one world (geometry packed as URGeometry.packed); the one nearest prev, or prev if none
    is usable, into out (6,).

    At the wrist singularity the two wrist branches coincide, so one keeps q6 at its previous
    target and the other keeps q2 + q3 + q4 (the elbow's wrist position) at its previous value.
    """
    d1, a2, a3, d4, d5, d6 = geo[0], geo[1], geo[2], geo[3], geo[4], geo[5]
    lo, hi = geo[10:16], geo[16:22]
    cy, sy = math.cos(geo[9]), math.sin(geo[9])
    ax, ay, az = cy * rot[0, 2] + sy * rot[1, 2], cy * rot[1, 2] - sy * rot[0, 2], rot[2, 2]
    nx, ny, nz = cy * rot[0, 0] + sy * rot[1, 0], cy * rot[1, 0] - sy * rot[0, 0], rot[2, 0]
    ox, oy, oz = cy * rot[0, 1] + sy * rot[1, 1], cy * rot[1, 1] - sy * rot[0, 1], rot[2, 1]
    bx, by, bz = px - geo[6], py - geo[7], pz - geo[8]
    wx, wy, wz = cy * bx + sy * by - d6 * ax, cy * by - sy * bx - d6 * ay, bz - d6 * az
    r = math.hypot(wx, wy)
    t1 = d4 / r if r > 0 else math.inf
    miss1 = UNREACHED_COST if t1 > 1 + REACH_TOL else 0.0
    phi, shoulder = math.atan2(wy, wx), math.asin(min(t1, 1.0))
    p1, p2, p3, p4, p5, p6 = prev[0], prev[1], prev[2], prev[3], prev[4], prev[5]
    k3, l3 = 2 * a2 * a3, a2 * a2 + a3 * a3
    side3, side5 = math.sin(p3), math.sin(p5)
    best_cost = LIMIT_COST
    out[:] = prev
    for q1 in (phi + shoulder, phi + math.pi - shoulder):
        q1 = _nearest(q1, p1, lo[0], hi[0])
        s1, c1 = math.sin(q1), math.cos(q1)
        cost1 = miss1 + (q1 - p1) ** 2 + _limit_cost(q1, lo[0], hi[0])
        c5 = max(-1.0, min(1.0, s1 * ax - c1 * ay))
        zx, zy = s1 * nx - c1 * ny, s1 * ox - c1 * oy
        s5a = math.hypot(zx, zy)
        x5, y5 = c1 * wx + s1 * wy, wz - d1
        for wrist in (1.0, -1.0):
            s5 = wrist * s5a
            q6 = p6 if s5a < WRIST_EPS else math.atan2(-wrist * zy, wrist * zx)
            flip5 = SIDE_COST if wrist * side5 < 0 else 0.0
            c5c6, c5s6 = c5 * math.cos(q6), c5 * math.sin(q6)
            ux, uy = c5c6 * nx - c5s6 * ox - s5 * ax, c5c6 * ny - c5s6 * oy - s5 * ay
            theta = math.atan2(c5c6 * nz - c5s6 * oz - s5 * az, c1 * ux + s1 * uy)
            if s5a < WRIST_EPS and wrist < 0:
                q6, theta = q6 + c5 * (theta - p2 - p3 - p4), p2 + p3 + p4
            q5, q6 = _nearest(math.atan2(s5, c5), p5, lo[4], hi[4]), _nearest(q6, p6, lo[5], hi[5])
            cost5 = cost1 + flip5 + (q5 - p5) ** 2 + (q6 - p6) ** 2
            cost5 += _limit_cost(q5, lo[4], hi[4]) + _limit_cost(q6, lo[5], hi[5])
            x, y = x5 - d5 * math.sin(theta), y5 + d5 * math.cos(theta)
            c3 = (x * x + y * y - l3) / k3
            miss3 = UNREACHED_COST if abs(c3) > 1 + REACH_TOL else 0.0
            c3 = max(-ELBOW_EDGE, min(ELBOW_EDGE, c3))
            s3a = math.sqrt(1 - c3 * c3)
            reach = math.atan2(y, x)
            for elbow in (1.0, -1.0):
                s3 = elbow * s3a
                q3 = _nearest(math.atan2(s3, c3), p3, lo[2], hi[2])
                q2 = _nearest(reach - math.atan2(a3 * s3, a2 + a3 * c3), p2, lo[1], hi[1])
                q4 = _nearest(theta - q2 - q3, p4, lo[3], hi[3])
                cost = cost5 + miss3 + (SIDE_COST if elbow * side3 < 0 else 0.0) + (q2 - p2) ** 2 + (q3 - p3) ** 2 + (q4 - p4) ** 2
                cost += _limit_cost(q2, lo[1], hi[1]) + _limit_cost(q3, lo[2], hi[2])
                cost += _limit_cost(q4, lo[3], hi[3])
                if cost < best_cost:
                    best_cost = cost
                    out[0], out[1], out[2], out[3], out[4], out[5] = q1, q2, q3, q4, q5, q6


@njit
def _solve_rows(geo: np.ndarray, pos: np.ndarray, rot: np.ndarray, prev: np.ndarray, out: np.ndarray) -> None:
    """solve_one over N worlds: pos (N, 3), rot (N, 3, 3), prev and out (N, 6), float64."""
    for i in range(pos.shape[0]):
        solve_one(geo, pos[i, 0], pos[i, 1], pos[i, 2], rot[i], prev[i], out[i])


@njit
def _solve_yaw_pitch_rows(geo: np.ndarray, pos: np.ndarray, yaw_pitch: np.ndarray, prev: np.ndarray,
                          out: np.ndarray) -> None:
    """solve_one over N worlds from (yaw, pitch) targets (N, 2); float32 in and out, float64 inside."""
    rot, p, q = np.empty((3, 3)), np.empty(6), np.empty(6)
    for i in range(pos.shape[0]):
        yaw_pitch_rotation(np.float64(yaw_pitch[i, 0]), np.float64(yaw_pitch[i, 1]), rot)
        p[:] = prev[i]
        solve_one(geo, np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(pos[i, 2]), rot, p, q)
        out[i] = q


@njit
def control_rows(action: np.ndarray, pos: np.ndarray, rot: np.ndarray, grip: np.ndarray, q: np.ndarray,
                 geo: np.ndarray, lim: np.ndarray, out_pos: np.ndarray, out_rot: np.ndarray, out_grip: np.ndarray,
                 out_q: np.ndarray) -> None:
    """TCPController.apply for N worlds: the previous targets (pos, rot, grip, q) and lim (TCPController._limits)
    in, the new targets out; each step clamped as in its torch form, the IK solved in float64. It lives beside the
    IK it calls because numba's disk cache is not rebuilt when a function in another file changes."""
    a, prev, sol, rotation = np.empty(6), np.empty(6), np.empty(6), np.empty((3, 3))
    step, grip_step, travel = lim[16], lim[17], lim[18]
    for i in range(action.shape[0]):
        for k in range(6):
            a[k] = min(1.0, max(-1.0, np.float64(action[i, k])))
        for k in range(3):
            out_pos[i, k] = min(lim[3 + k], max(lim[k], np.float64(pos[i, k]) + step * a[k]))
        for k in range(2):
            out_rot[i, k] = min(lim[8 + k], max(-lim[8 + k], np.float64(rot[i, k]) + lim[6 + k] * a[3 + k]))
        out_grip[i] = min(travel, max(0.0, np.float64(grip[i]) + grip_step * a[5]))
        yaw_pitch_rotation(np.float64(out_rot[i, 0]), np.float64(out_rot[i, 1]), rotation)
        for k in range(6):
            prev[k] = q[i, k]
        solve_one(geo, np.float64(out_pos[i, 0]), np.float64(out_pos[i, 1]), np.float64(out_pos[i, 2]), rotation,
                  prev, sol)
        for k in range(6):
            out_q[i, k] = prev[k] + min(lim[10 + k], max(-lim[10 + k], sol[k] - prev[k]))


def solve_compiled(g: URGeometry, pos: np.ndarray, rot: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """Joint targets (N, 6) world by world in compiled code (every CPU batch): float64 pos (N, 3), rot (N, 3, 3),
    prev (N, 6)."""
    out = np.empty(prev.shape)
    _solve_rows(g.packed, *(np.ascontiguousarray(a, dtype=np.float64) for a in (pos, rot, prev)), out)
    return out


# Branch signs over the flat branch axis: shoulder, wrist and elbow, 2 x 2 x 2.
BRANCH_SIGNS = tuple(
    tuple(float(1 - 2 * ((b >> k) & 1)) for b in range(8)) for k in (2, 1, 0)
)


def _const(xp: ModuleType, like: Array, values: tuple) -> Array:
    """A constant array of like's dtype and device (torch's cached: no host copy inside a CUDA graph)."""
    return np.asarray(values, dtype=like.dtype) if xp is np else _torch_const(values, like.dtype, like.device)


@functools.lru_cache(maxsize=64)
def _torch_const(values: tuple, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The tensor of values, made once per dtype and device."""
    return torch.tensor(values, dtype=dtype, device=device)


def _clip1(xp: ModuleType, x: Array) -> Array:
    """x clipped to [-1, 1] (np.clip's wrapper costs more than two ufuncs on small arrays)."""
    return np.minimum(np.maximum(x, -1.0), 1.0) if xp is np else x.clamp(-1.0, 1.0)


def _columns(xp: ModuleType, x: Array) -> tuple[Array, ...]:
    """The columns of (N, K) as K arrays (N, 1), to broadcast against the (8,) branch signs."""
    return tuple(x.T[:, :, None]) if xp is np else x.unsqueeze(-1).unbind(1)


def _raw_branches(xp: ModuleType, g: URGeometry, pos: Array, rot: Array, prev: Array) -> tuple[Array, Array]:
    """The 8 solutions (N, 8, 6) before wrapping, and their reach and side penalties (N, 8).

    At the wrist singularity the wrist branches coincide: one keeps q6 at its previous target,
    the other keeps q2 + q3 + q4 at its previous value (as in solve_one).
    """
    atan2, cos, sin, sqrt = xp.arctan2, xp.cos, xp.sin, xp.sqrt
    sh, wr, el = (_const(xp, pos, s) for s in BRANCH_SIGNS)
    cy, sy = math.cos(g.base_yaw), math.sin(g.base_yaw)
    base = _const(xp, rot, ((cy, sy, 0.0), (-sy, cy, 0.0), (0.0, 0.0, 1.0)))
    nx, ox, ax, ny, oy, ay, nz, oz, az = _columns(xp, (base @ rot).reshape(-1, 9))
    bx, by, bz = _columns(xp, (pos - _const(xp, pos, g.base_pos)) @ base.T)
    p6, p234 = prev[:, 5:6], prev[:, 1:2] + prev[:, 2:3] + prev[:, 3:4]
    wx, wy, wz = bx - g.d6 * ax, by - g.d6 * ay, bz - g.d6 * az
    t1 = g.d4 / sqrt(wx * wx + wy * wy + 1e-300)
    q1 = atan2(wy, wx) + math.pi / 2 + sh * (xp.arcsin(_clip1(xp, t1)) - math.pi / 2)
    s1, c1 = sin(q1), cos(q1)
    c5 = _clip1(xp, s1 * ax - c1 * ay)
    zx, zy = s1 * nx - c1 * ny, s1 * ox - c1 * oy
    s5 = wr * sqrt(zx * zx + zy * zy)
    singular = s5 * s5 < WRIST_EPS * WRIST_EPS
    q6 = xp.where(singular, p6, atan2(-wr * zy, wr * zx))
    c5c6, c5s6 = c5 * cos(q6), c5 * sin(q6)
    ux, uy = c5c6 * nx - c5s6 * ox - s5 * ax, c5c6 * ny - c5s6 * oy - s5 * ay
    theta = atan2(c5c6 * nz - c5s6 * oz - s5 * az, c1 * ux + s1 * uy)
    keep = singular & (wr < 0)
    q6 = xp.where(keep, q6 + c5 * (theta - p234), q6)
    theta = xp.where(keep, p234, theta)
    x = c1 * wx + s1 * wy - g.d5 * sin(theta)
    y = wz - g.d1 + g.d5 * cos(theta)
    c3 = (x * x + y * y - g.a2 * g.a2 - g.a3 * g.a3) / (2 * g.a2 * g.a3)
    miss = (t1 > 1 + REACH_TOL) | (xp.abs(c3) > 1 + REACH_TOL)
    c3 = ELBOW_EDGE * _clip1(xp, c3 / ELBOW_EDGE)
    s3 = el * sqrt(1 - c3 * c3)
    q3 = atan2(s3, c3)
    q2 = atan2(y, x) - atan2(g.a3 * s3, g.a2 + g.a3 * c3)
    q4 = theta - q2 - q3
    flips = (wr * sin(prev[:, 4:5]) < 0) * 1.0 + (el * sin(prev[:, 2:3]) < 0)
    return xp.stack([q1, q2, q3, q4, atan2(s5, c5), q6], -1), UNREACHED_COST * miss + SIDE_COST * flips


def solve_arrays(xp: ModuleType, g: URGeometry, pos: Array, rot: Array, prev: Array) -> Array:
    """Joint targets (N, 6) for float64 arrays pos (N, 3), rot (N, 3, 3), prev (N, 6); xp is numpy or torch.

    All 8 branches are computed at once on a flat branch axis and wrapped, limited and ranked in
    one pass, so the op count (about a hundred) does not grow with the batch.
    """
    q, penalty = _raw_branches(xp, g, pos, rot, prev)
    p = prev[:, None, :]
    q = p + (xp.remainder(q - p + math.pi, TAU) - math.pi)
    lo, hi = _const(xp, q, g.low), _const(xp, q, g.high)
    q = xp.where(q > hi, q - TAU, q)
    q = xp.where(q < lo, q + TAU, q)
    outside = ((q < lo) | (q > hi)).any(-1)
    cost = ((q - p) ** 2).sum(-1) + penalty + LIMIT_COST * outside
    best = xp.argmin(cost, -1)
    rows = np.arange(q.shape[0]) if xp is np else torch.arange(q.shape[0], device=q.device)
    return xp.where((cost[rows, best] < LIMIT_COST)[:, None], q[rows, best], prev)


class ClosedFormIK:
    """Batched exact IK of the TCP pose, branch nearest the previous joint targets, never NaN."""

    def __init__(self, arm: ArmSpec, gripper: GripperSpec):
        self.geometry = URGeometry.of(arm, gripper)

    def __call__(self, pos: torch.Tensor, rot: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        """Float64 joint targets (N, 6) for TCP positions (N, 3) and rotations (N, 3, 3) in the world."""
        if prev.device.type == "cpu":
            return torch.from_numpy(solve_compiled(self.geometry, pos.detach().numpy(), rot.detach().numpy(),
                                                            prev.detach().numpy()))
        pos, rot, prev = pos.to(torch.float64), rot.to(torch.float64), prev.to(torch.float64)
        return solve_arrays(torch, self.geometry, pos, rot, prev)

    def yaw_pitch(self, pos: torch.Tensor, yaw_pitch: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        """Float32 joint targets for the controller's TCP targets: positions and (yaw, pitch) (N, 2)."""
        if prev.device.type == "cpu":
            out = np.empty(prev.shape, dtype=np.float32)
            _solve_yaw_pitch_rows(self.geometry.packed, pos.detach().numpy(), yaw_pitch.detach().numpy(),
                                  prev.detach().numpy(), out)
            return torch.from_numpy(out)
        return solve_yaw_pitch(torch, self.geometry, pos, yaw_pitch, prev)


def solve_yaw_pitch(xp: ModuleType, g: URGeometry, pos: Array, yaw_pitch: Array, prev: Array) -> Array:
    """solve_arrays for the controller's (yaw, pitch) targets, float32 joints from float32 targets."""
    f64, f32 = (np.float64, np.float32) if xp is np else (torch.float64, torch.float32)
    pos, yaw_pitch, prev = (a.astype(f64) if xp is np else a.to(f64) for a in (pos, yaw_pitch, prev))
    rot = tcp_rotation_arrays(xp, yaw_pitch[:, 0], yaw_pitch[:, 1])
    q = solve_arrays(xp, g, pos, rot, prev)
    return q.astype(f32) if xp is np else q.to(f32)


def home_qpos(arm: ArmSpec, gripper: GripperSpec, home_pos: tuple[float, float, float]) -> torch.Tensor:
    """Joint angles (6,) that put the TCP at home_pos pointing down, on the branch of arm.seed_qpos."""
    kin = ArmKinematics(arm, gripper)
    zero = torch.zeros(1, dtype=torch.float64)
    rot = tcp_rotation(zero, zero)
    pos = torch.tensor([home_pos], dtype=torch.float64)
    q = ClosedFormIK(arm, gripper)(pos, rot, torch.tensor([arm.seed_qpos], dtype=torch.float64))
    p, r = kin.tcp(q)
    err = (p - pos).norm().item()
    if err > 1e-9 or rotation_error(rot, r).norm().item() > 1e-9:
        raise ValueError(f"home pose {home_pos} is out of the arm's reach (error {err:.4f} m)")
    return q[0]
