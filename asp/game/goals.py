"""The success test (every object within 0.04 m and 0.2 rad of its goal) and goal validation.

Validation follows the paper's order (appendix A.1): nothing moved -> invalid; an object off
the table -> invalid; valid but an object outside the placement area -> out-of-zone.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import torch

from asp.game.rotations import rotation_distance, tilt_distance
from asp.scene import TableSpec


@dataclass(frozen=True)
class GoalConfig:
    """Success thresholds and how rotations are compared."""

    pos_threshold: float = 0.04
    """metres between object centres (L2) for an object to count as at its goal"""
    rot_threshold: float = 0.2
    """radians of the smallest rotation from object to goal"""
    symmetric: bool = False
    """faces alike: rotation distance is the minimum over the 24 cube symmetries (robogym's mod90)"""
    off_table_height: float = 0.75
    """an object below this fraction of the table height is off the table (robogym)"""
    zone_margin: float = 0.0
    """metres of slack around the placement area before a goal is out-of-zone"""
    axial: tuple[bool, ...] = ()
    """per object (empty: none): alike turned about its own z axis, so only its tilt is compared"""

    def __post_init__(self) -> None:
        if self.pos_threshold <= 0 or self.rot_threshold <= 0:
            raise ValueError(
                f"thresholds must be positive, got pos {self.pos_threshold}, rot {self.rot_threshold}"
            )


class GoalCode(IntEnum):
    """Outcome of goal validation, per env."""

    VALID = 0
    OUT_OF_ZONE = 1
    NOT_MOVED = 2
    OFF_TABLE = 3


class GoalCheck(NamedTuple):
    """Per-env validation result: `code` (N,) long, `valid` and `out_of_zone` (N,) bool."""

    code: torch.Tensor
    valid: torch.Tensor
    out_of_zone: torch.Tensor


def objects_at_goal(
    obj_pos: torch.Tensor,
    obj_quat: torch.Tensor,
    goal_pos: torch.Tensor,
    goal_quat: torch.Tensor,
    mask: torch.Tensor,
    cfg: GoalConfig,
) -> torch.Tensor:
    """(N, K) bool: real objects within both thresholds of their goal pose (padding is False)."""
    dist = (obj_pos - goal_pos).norm(dim=-1)
    rot = rotation_distance(obj_quat, goal_quat, cfg.symmetric)
    if any(cfg.axial):
        axial = _cached_constant(tuple(float(a) for a in cfg.axial), torch.bool, obj_quat.device)
        rot = torch.where(axial, tilt_distance(obj_quat, goal_quat), rot)
    return (dist < cfg.pos_threshold) & (rot < cfg.rot_threshold) & mask


def all_at_goal(at_goal: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(N,) bool: every real object is at its goal."""
    return (at_goal | ~mask).all(-1)


def _constant(values: Sequence[float], like: torch.Tensor) -> torch.Tensor:
    """A scene constant as a tensor beside `like`, made once per device and dtype (no copy every step)."""
    return _cached_constant(tuple(float(v) for v in values), like.dtype, like.device)


@functools.cache
def _cached_constant(values: tuple[float, ...], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(values, dtype=dtype, device=device)


def off_table(obj_pos: torch.Tensor, mask: torch.Tensor, table: TableSpec, cfg: GoalConfig) -> torch.Tensor:
    """(N, K) bool: real objects below 0.75 of the table height or outside the table top's x/y."""
    low, high = _constant(table.top_low, obj_pos), _constant(table.top_high, obj_pos)
    xy = obj_pos[..., :2]
    out = (obj_pos[..., 2] < cfg.off_table_height * table.height) | ((xy < low) | (xy > high)).any(-1)
    return out & mask


def outside_area(obj_pos: torch.Tensor, mask: torch.Tensor, table: TableSpec, cfg: GoalConfig) -> torch.Tensor:
    """(N, K) bool: real objects whose centre lies outside the 3-D placement area (plus margin)."""
    low = _constant(table.area_low, obj_pos) - cfg.zone_margin
    high = _constant(table.area_high, obj_pos) + cfg.zone_margin
    return ((obj_pos < low) | (obj_pos > high)).any(-1) & mask


def validate_goal(
    start_pos: torch.Tensor,
    start_quat: torch.Tensor,
    goal_pos: torch.Tensor,
    goal_quat: torch.Tensor,
    mask: torch.Tensor,
    table: TableSpec,
    cfg: GoalConfig,
    unmoved: torch.Tensor | None = None,
) -> GoalCheck:
    """Classify Alice's goals against the poses her turn started from, in the paper's order; `unmoved`: the
    objects_at_goal of start against goal, where the caller tested it already."""
    if unmoved is None:
        unmoved = objects_at_goal(start_pos, start_quat, goal_pos, goal_quat, mask, cfg)
    moved = (~unmoved & mask).any(-1)
    fell = off_table(goal_pos, mask, table, cfg).any(-1)
    away = outside_area(goal_pos, mask, table, cfg).any(-1)
    code = torch.full(moved.shape, int(GoalCode.VALID), dtype=torch.long, device=moved.device)
    code = torch.where(away, int(GoalCode.OUT_OF_ZONE), code)
    code = torch.where(fell, int(GoalCode.OFF_TABLE), code)
    code = torch.where(~moved, int(GoalCode.NOT_MOVED), code)
    valid = code <= int(GoalCode.OUT_OF_ZONE)
    return GoalCheck(code=code, valid=valid, out_of_zone=code == int(GoalCode.OUT_OF_ZONE))
