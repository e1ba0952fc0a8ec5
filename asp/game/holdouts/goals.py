"""Goal samplers of the holdout tasks: push, nudge, flip, pick-and-place and stack goals, and mesh layouts.

Randomness comes from a numpy Generator (the game's), the maths from `asp.game.rotations`; a
goal is (pos (n, K, 3), quat (n, K, 4)) float64 for the n envs that need one.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from asp.game.holdouts.spec import Holdout
from asp.game.rotations import CUBE_ROTATIONS
from asp.objects import sample_placement
from asp.quaternions import quat_from_axis_angle, quat_from_yaw, quat_mul, quat_to_matrix
from asp.scene import SceneSpec

F64 = torch.float64


def _shrunk(spec: SceneSpec, margin: float) -> SceneSpec:
    """The scene with its placement area shrunk by `margin` on every side (for goal positions)."""
    t = spec.table
    table = replace(t, area_size_x=max(t.area_size_x - 2 * margin, 1e-3),
                    area_size_y=max(t.area_size_y - 2 * margin, 1e-3))
    return replace(spec, table=table)


def _rest_height(spec: SceneSpec) -> np.ndarray:
    """(K,) centre heights of objects resting upright on the table."""
    return np.array([spec.table.height + o.half_size[2] for o in spec.objects])


def push_goals(spec: SceneSpec, rng: np.random.Generator, n: int, margin: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Every object on the table, apart, at a random yaw, inside the area shrunk by `margin`."""
    area = _shrunk(spec, margin)
    k = spec.num_objects
    pos, yaw = np.zeros((n, k, 3)), np.zeros((n, k))
    for i in range(n):
        pos[i, :, :2], yaw[i] = sample_placement(area, rng)
        pos[i, :, 2] = _rest_height(spec)
    return torch.from_numpy(pos), quat_from_yaw(torch.from_numpy(yaw))


NUDGE_TRIES = 20
"""directions drawn per nudge goal, the first inside the area kept"""


def nudge_goals(spec: SceneSpec, rng: np.random.Generator, obj_pos: torch.Tensor, margin: float,
                reach: tuple[float, float]) -> tuple[torch.Tensor, torch.Tensor]:
    """The one object `reach` metres from where it lies, in a random direction that keeps it inside the area
    shrunk by `margin` (the farthest-in of NUDGE_TRIES where none does), upright at a random yaw."""
    t, n = _shrunk(spec, margin).table, obj_pos.shape[0]
    low, high = np.asarray(t.area_low[:2]), np.asarray(t.area_high[:2])
    start = obj_pos[:, 0, :2].cpu().double().numpy()
    angle = rng.uniform(-np.pi, np.pi, size=(n, NUDGE_TRIES))
    dist = rng.uniform(*reach, size=(n, NUDGE_TRIES, 1))
    xy = start[:, None] + dist * np.stack([np.cos(angle), np.sin(angle)], -1)
    outside = np.maximum(np.maximum(low - xy, xy - high), 0.0).sum(-1)
    pick = outside.argmin(-1)
    pos = np.zeros((n, 1, 3))
    pos[:, 0, :2] = np.clip(xy[np.arange(n), pick], low, high)
    pos[:, 0, 2] = _rest_height(spec)
    return torch.from_numpy(pos), quat_from_yaw(torch.from_numpy(rng.uniform(-np.pi, np.pi, size=(n, 1))))


def pick_and_place_goals(spec: SceneSpec, rng: np.random.Generator, n: int, margin: float,
                         air_height: tuple[float, float], num_in_air: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Push goals with `num_in_air` random objects lifted by a height drawn from `air_height`."""
    pos, quat = push_goals(spec, rng, n, margin)
    for i in range(n):
        lifted = rng.choice(spec.num_objects, size=num_in_air, replace=False)
        pos[i, lifted, 2] += torch.from_numpy(rng.uniform(*air_height, size=num_in_air))
    return pos, quat


def stack_goals(spec: SceneSpec, rng: np.random.Generator, n: int, margin: float) -> tuple[torch.Tensor, torch.Tensor]:
    """One tower of all objects in a random order at a random place and yaw."""
    t = spec.table
    k = spec.num_objects
    r = max(o.radius for o in spec.objects)
    low = t.area_low[:2] + margin + r
    high = np.maximum(t.area_high[:2] - margin - r, low)
    half_z = np.array([o.half_size[2] for o in spec.objects])
    pos, yaw = np.zeros((n, k, 3)), np.zeros((n, k))
    for i in range(n):
        pos[i, :, :2] = rng.uniform(low, high)
        yaw[i] = rng.uniform(-math.pi, math.pi)
        z = t.height
        for j in rng.permutation(k):
            pos[i, j, 2] = z + half_z[j]
            z += 2 * half_z[j]
    return torch.from_numpy(pos), quat_from_yaw(torch.from_numpy(yaw))


def resting_pose(quat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The nearest upright pose of cubes (..., 4): yaw (...) and face turn c (..., 4), q ~ yaw(psi) * c."""
    sym = CUBE_ROTATIONS.to(quat.device, F64)
    m = quat_to_matrix(quat.to(F64)).unsqueeze(-3) @ quat_to_matrix(sym).transpose(-1, -2)
    best = m[..., 2, 2].argmax(-1)
    mb = torch.gather(m, -3, best[..., None, None, None].expand(*best.shape, 1, 3, 3)).squeeze(-3)
    return torch.atan2(mb[..., 1, 0], mb[..., 0, 0]), sym[best]


def flip_goals(spec: SceneSpec, rng: np.random.Generator, obj_pos: torch.Tensor, obj_quat: torch.Tensor,
               angles_deg: tuple[int, ...], yaw_jitter_deg: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Each block turned onto another face where it stands: about one of its own horizontal face axes."""
    n, k = obj_pos.shape[:2]
    yaw, face = resting_pose(obj_quat)
    rest = quat_mul(quat_from_yaw(yaw), face)
    axis_local = torch.zeros(n, k, 3, dtype=F64)
    which = torch.from_numpy(rng.integers(0, 2, size=(n, k)))
    sign = torch.from_numpy(rng.choice([-1.0, 1.0], size=(n, k)))
    axis_local[..., 0] = torch.where(which == 0, sign, torch.zeros_like(sign))
    axis_local[..., 1] = torch.where(which == 1, sign, torch.zeros_like(sign))
    c, s = torch.cos(yaw), torch.sin(yaw)
    axis = torch.stack([c * axis_local[..., 0] - s * axis_local[..., 1],
                        s * axis_local[..., 0] + c * axis_local[..., 1], torch.zeros_like(c)], -1)
    angle = torch.from_numpy(np.radians(rng.choice(np.array(angles_deg, dtype=float), size=(n, k))))
    jitter = torch.from_numpy(np.radians(rng.uniform(-yaw_jitter_deg, yaw_jitter_deg, size=(n, k))))
    quat = quat_mul(quat_from_yaw(jitter), quat_mul(quat_from_axis_angle(axis, angle), rest))
    pos = obj_pos.to(F64).clone()
    pos[..., 2] = torch.from_numpy(_rest_height(spec))
    return pos, quat


def layout_goals(spec: SceneSpec, rng: np.random.Generator, n: int, margin: float, yaw_range_deg: float,
                 layout: tuple[tuple[float, float, float, float], ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """The objects at their layout offsets (dx, dy, bottom height, yaw) from a random centre, all turned by
    one random yaw within +-yaw_range_deg; the centre is drawn so that every object stays in the area."""
    t = spec.table
    rows = np.array(layout, dtype=float)
    radii = np.array([o.radius for o in spec.objects])
    reach = float(np.max(np.hypot(rows[:, 0], rows[:, 1]) + radii))
    low = t.area_low[:2] + margin + reach
    high = np.maximum(t.area_high[:2] - margin - reach, low)
    pos, yaw = np.zeros((n, len(rows), 3)), np.zeros((n, len(rows)))
    for i in range(n):
        centre = rng.uniform(low, high)
        turn = np.radians(rng.uniform(-yaw_range_deg, yaw_range_deg))
        c, s = np.cos(turn), np.sin(turn)
        pos[i, :, 0] = centre[0] + c * rows[:, 0] - s * rows[:, 1]
        pos[i, :, 1] = centre[1] + s * rows[:, 0] + c * rows[:, 1]
        pos[i, :, 2] = _rest_height(spec) + rows[:, 2]
        yaw[i] = turn + np.radians(rows[:, 3])
    return torch.from_numpy(pos), quat_from_yaw(torch.from_numpy(yaw))


def sample_goals(holdout: Holdout, spec: SceneSpec, rng: np.random.Generator, obj_pos: torch.Tensor,
                 obj_quat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Goals (pos, quat) float64 on the CPU for the envs whose current object poses are given."""
    g, n = holdout.goal, obj_pos.shape[0]
    if g.kind == "push":
        return push_goals(spec, rng, n, g.margin)
    if g.kind == "nudge":
        return nudge_goals(spec, rng, obj_pos, g.margin, g.reach)
    if g.kind == "pick-and-place":
        return pick_and_place_goals(spec, rng, n, g.margin, g.air_height, g.num_in_air)
    if g.kind == "stack":
        return stack_goals(spec, rng, n, g.margin)
    if g.kind == "layout":
        return layout_goals(spec, rng, n, g.margin, g.yaw_jitter_deg, g.layout)
    return flip_goals(spec, rng, obj_pos.cpu(), obj_quat.cpu(), g.angles_deg, g.yaw_jitter_deg)
