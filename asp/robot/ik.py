"""Exact closed-form IK of the UR-class arm (Hawkins' analytic solution for the UR DH geometry).

The TCP sits `tcp_offset` beyond the flange on the flange axis with the flange's orientation, so
it is the UR's last link lengthened: d6 + tcp_offset. Of the 8 solutions (shoulder, wrist and
elbow branches) the one nearest the previous joint targets is taken, each angle moved by 2*pi to
its representative nearest the previous targets inside the joint limits; switching the elbow's or
the wrist's side costs extra (SIDE_COST). Out of reach, the nearest clamped branch is taken; with
no branch inside the limits (or NaN input) the previous targets stay. The same math runs as
plain Python floats (one world: fewest interpreter steps), numpy (small batches on the CPU) or
torch (large batches, any device); `ClosedFormIK` picks by batch size.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np
import torch

from asp.robot.kinematics import (
    ArmKinematics,
    Array,
    rotation_error,
    tcp_rotation,
    tcp_rotation_arrays,
    tcp_rotation_floats,
)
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
SCALAR_MAX = 8
"""Largest CPU batch solved world by world in plain Python, and the controller's and checks' float paths' too
(bench/ik_cost.py at 8 worlds: the IK 210-232 us as floats against 258-266 in numpy, the controller step 338
against 418)"""
NUMPY_MAX = 256
"""Largest CPU batch solved in numpy; larger ones (or any on a GPU) go through torch"""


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


def _nearest(q: float, p: float, lo: float, hi: float) -> float:
    """The representative of q (mod 2*pi) nearest p, moved by 2*pi back inside [lo, hi] if it can be."""
    q = p + math.remainder(q - p, TAU)
    if q > hi:
        q -= TAU
    elif q < lo:
        q += TAU
    return q


def _limit_cost(q: float, lo: float, hi: float) -> float:
    """LIMIT_COST when q is outside [lo, hi], else 0."""
    return 0.0 if lo <= q <= hi else LIMIT_COST


def _base_frame(g: URGeometry, pos: list[float], rot: list[list[float]]) -> tuple[float, ...]:
    """The TCP axes n, o, a and the wrist centre w (12 floats) in the arm's DH base frame."""
    cy, sy = math.cos(g.base_yaw), math.sin(g.base_yaw)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot
    ax, ay = cy * r02 + sy * r12, cy * r12 - sy * r02
    bx, by, bz = pos[0] - g.base_pos[0], pos[1] - g.base_pos[1], pos[2] - g.base_pos[2]
    return (
        cy * r00 + sy * r10, cy * r10 - sy * r00, r20,
        cy * r01 + sy * r11, cy * r11 - sy * r01, r21,
        ax, ay, r22,
        cy * bx + sy * by - g.d6 * ax, cy * by - sy * bx - g.d6 * ay, bz - g.d6 * r22,
    )  # fmt: skip


def _solve_one(g: URGeometry, pos: list[float], rot: list[list[float]], prev: list[float]) -> list[float]:
    """All 8 branches for one world in plain floats; the one nearest prev, or prev if none is usable.

    At the wrist singularity the two wrist branches coincide, so one keeps q6 at its previous
    target and the other keeps q2 + q3 + q4 (the elbow's wrist position) at its previous value.
    """
    asin, atan2, cos, sin, sqrt = math.asin, math.atan2, math.cos, math.sin, math.sqrt
    lo, hi = g.low, g.high
    nx, ny, nz, ox, oy, oz, ax, ay, az, wx, wy, wz = _base_frame(g, pos, rot)
    r = math.hypot(wx, wy)
    t1 = g.d4 / r if r > 0 else math.inf
    miss1 = UNREACHED_COST if t1 > 1 + REACH_TOL else 0.0
    phi, shoulder = atan2(wy, wx), asin(min(t1, 1.0))
    p1, p2, p3, p4, p5, p6 = prev
    k3, l3 = 2 * g.a2 * g.a3, g.a2 * g.a2 + g.a3 * g.a3
    side3, side5 = sin(p3), sin(p5)
    best, best_cost = prev, LIMIT_COST
    for q1 in (phi + shoulder, phi + math.pi - shoulder):
        q1 = _nearest(q1, p1, lo[0], hi[0])
        s1, c1 = sin(q1), cos(q1)
        cost1 = miss1 + (q1 - p1) ** 2 + _limit_cost(q1, lo[0], hi[0])
        c5 = max(-1.0, min(1.0, s1 * ax - c1 * ay))
        zx, zy = s1 * nx - c1 * ny, s1 * ox - c1 * oy
        s5a = math.hypot(zx, zy)
        x5, y5 = c1 * wx + s1 * wy, wz - g.d1
        for wrist in (1.0, -1.0):
            s5 = wrist * s5a
            q6 = p6 if s5a < WRIST_EPS else atan2(-wrist * zy, wrist * zx)
            flip5 = SIDE_COST if wrist * side5 < 0 else 0.0
            c5c6, c5s6 = c5 * cos(q6), c5 * sin(q6)
            ux, uy = c5c6 * nx - c5s6 * ox - s5 * ax, c5c6 * ny - c5s6 * oy - s5 * ay
            theta = atan2(c5c6 * nz - c5s6 * oz - s5 * az, c1 * ux + s1 * uy)
            if s5a < WRIST_EPS and wrist < 0:
                q6, theta = q6 + c5 * (theta - p2 - p3 - p4), p2 + p3 + p4
            q5, q6 = _nearest(atan2(s5, c5), p5, lo[4], hi[4]), _nearest(q6, p6, lo[5], hi[5])
            cost5 = cost1 + flip5 + (q5 - p5) ** 2 + (q6 - p6) ** 2
            cost5 += _limit_cost(q5, lo[4], hi[4]) + _limit_cost(q6, lo[5], hi[5])
            x, y = x5 - g.d5 * sin(theta), y5 + g.d5 * cos(theta)
            c3 = (x * x + y * y - l3) / k3
            miss3 = UNREACHED_COST if abs(c3) > 1 + REACH_TOL else 0.0
            c3 = max(-ELBOW_EDGE, min(ELBOW_EDGE, c3))
            s3a = sqrt(1 - c3 * c3)
            reach = atan2(y, x)
            for elbow in (1.0, -1.0):
                s3 = elbow * s3a
                q3 = _nearest(atan2(s3, c3), p3, lo[2], hi[2])
                q2 = _nearest(reach - atan2(g.a3 * s3, g.a2 + g.a3 * c3), p2, lo[1], hi[1])
                q4 = _nearest(theta - q2 - q3, p4, lo[3], hi[3])
                cost = cost5 + miss3 + (SIDE_COST if elbow * side3 < 0 else 0.0) + (q2 - p2) ** 2 + (q3 - p3) ** 2 + (q4 - p4) ** 2
                cost += _limit_cost(q2, lo[1], hi[1]) + _limit_cost(q3, lo[2], hi[2])
                cost += _limit_cost(q4, lo[3], hi[3])
                if cost < best_cost:
                    best, best_cost = [q1, q2, q3, q4, q5, q6], cost
    return best


def solve_floats(
    g: URGeometry, pos: list[list[float]], rot: list[list[list[float]]], prev: list[list[float]]
) -> list[list[float]]:
    """Joint targets for a few worlds given as nested lists (the cheapest path at N=1)."""
    return [_solve_one(g, p, r, q) for p, r, q in zip(pos, rot, prev, strict=True)]


def solve_yaw_pitch_floats(
    g: URGeometry, pos: list[list[float]], yaw_pitch: list[list[float]], prev: list[list[float]]
) -> list[list[float]]:
    """solve_floats for the controller's (yaw, pitch) targets."""
    return solve_floats(g, pos, [tcp_rotation_floats(y, p) for y, p in yaw_pitch], prev)


def few_on_cpu(x: torch.Tensor) -> bool:
    """Whether a batch is a few CPU worlds (at most SCALAR_MAX rows), which the float paths take."""
    return x.device.type == "cpu" and x.shape[0] <= SCALAR_MAX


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
    the other keeps q2 + q3 + q4 at its previous value (as in _solve_one).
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
        if few_on_cpu(prev):
            q = solve_floats(self.geometry, pos.tolist(), rot.tolist(), prev.tolist())
            return torch.tensor(q, dtype=torch.float64)
        return self._arrays(pos, rot, prev)

    def yaw_pitch(self, pos: torch.Tensor, yaw_pitch: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        """Float32 joint targets for the controller's TCP targets: positions and (yaw, pitch) (N, 2)."""
        g = self.geometry
        if few_on_cpu(prev):
            q = solve_yaw_pitch_floats(g, pos.tolist(), yaw_pitch.tolist(), prev.tolist())
            return torch.tensor(q, dtype=torch.float32)
        if prev.device.type == "cpu" and prev.shape[0] <= NUMPY_MAX:
            return torch.from_numpy(solve_yaw_pitch(np, g, pos.numpy(), yaw_pitch.numpy(), prev.numpy()))
        return solve_yaw_pitch(torch, g, pos, yaw_pitch, prev)

    def _arrays(self, pos: torch.Tensor, rot: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        """The batched path: numpy for CPU batches up to NUMPY_MAX, torch beyond or on a GPU."""
        pos, rot, prev = pos.to(torch.float64), rot.to(torch.float64), prev.to(torch.float64)
        if prev.device.type == "cpu" and prev.shape[0] <= NUMPY_MAX:
            return torch.from_numpy(solve_arrays(np, self.geometry, pos.numpy(), rot.numpy(), prev.numpy()))
        return solve_arrays(torch, self.geometry, pos, rot, prev)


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
