"""The success test and goal validation (paper appendix A.1: not moved, off the table, out of zone)."""

from __future__ import annotations

import math

import pytest
import torch

from asp.game.goals import GoalCode, GoalConfig, all_at_goal, objects_at_goal, validate_goal
from asp.quaternions import quat_from_axis_angle, quat_from_yaw, quat_mul
from asp.scene import TableSpec

F64 = torch.float64
TABLE = TableSpec()
REST_Z = TABLE.height + 0.0254
CFG = GoalConfig()


def poses(*xyz: tuple[float, float, float], yaw: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(1, K, 3) positions and (1, K, 4) quaternions of K objects at one yaw."""
    pos = torch.tensor([list(p) for p in xyz], dtype=F64).unsqueeze(0)
    return pos, quat_from_yaw(torch.full((1, len(xyz)), yaw, dtype=F64))


def check(start: tuple, goal: tuple, mask: torch.Tensor | None = None, cfg: GoalConfig = CFG) -> int:
    (sp, sq), (gp, gq) = start, goal
    m = torch.ones(sp.shape[:2], dtype=torch.bool) if mask is None else mask
    res = validate_goal(sp, sq, gp, gq, m, TABLE, cfg)
    assert bool(res.valid) == (int(res.code) in (GoalCode.VALID, GoalCode.OUT_OF_ZONE))
    assert bool(res.out_of_zone) == (int(res.code) == GoalCode.OUT_OF_ZONE)
    return int(res.code)


A = (0.5, 0.0, REST_Z)
B = (0.6, 0.1, REST_Z)


def test_nothing_moved_is_invalid() -> None:
    assert check(poses(A, B), poses(A, B)) == GoalCode.NOT_MOVED


def test_moves_below_both_thresholds_are_not_moves() -> None:
    nudged = (A[0] + 0.03, A[1], A[2])
    assert check(poses(A, B), poses(nudged, B, yaw=0.15)) == GoalCode.NOT_MOVED


def test_a_move_beyond_the_position_threshold_is_valid() -> None:
    assert check(poses(A, B), poses((A[0] + 0.05, A[1], A[2]), B)) == GoalCode.VALID


def test_a_turn_beyond_the_rotation_threshold_is_valid() -> None:
    assert check(poses(A), poses(A, yaw=0.3)) == GoalCode.VALID


def test_a_quarter_turn_of_a_symmetric_block_is_not_a_move() -> None:
    sym = GoalConfig(symmetric=True)
    assert check(poses(A), poses(A, yaw=math.pi / 2), cfg=sym) == GoalCode.NOT_MOVED
    assert check(poses(A), poses(A, yaw=math.pi / 2)) == GoalCode.VALID


def test_an_object_below_the_table_top_is_off_the_table() -> None:
    fallen = (A[0] + 0.2, A[1], 0.74 * TABLE.height)
    assert check(poses(A, B), poses(fallen, B)) == GoalCode.OFF_TABLE
    still_on = (A[0] + 0.2, A[1], 0.76 * TABLE.height)
    assert check(poses(A, B), poses(still_on, B)) != GoalCode.OFF_TABLE


def test_an_object_beyond_the_table_edge_is_off_the_table() -> None:
    beyond = (TABLE.top_high[0] + 0.01, 0.0, REST_Z)
    assert check(poses(A, B), poses(A, beyond)) == GoalCode.OFF_TABLE


def test_on_the_table_but_outside_the_placement_area_is_out_of_zone() -> None:
    side = (TABLE.area_low[0] - 0.05, 0.0, REST_Z)
    assert check(poses(A, B), poses(side, B)) == GoalCode.OUT_OF_ZONE
    high = (A[0], A[1], TABLE.area_high[2] + 0.02)
    assert check(poses(A, B), poses(high, B)) == GoalCode.OUT_OF_ZONE
    assert check(poses(A, B), poses(side, B), cfg=GoalConfig(zone_margin=0.06)) == GoalCode.VALID


def test_checks_run_in_the_paper_order() -> None:
    off = (TABLE.top_high[0] + 0.5, 0.0, 0.1)
    out = (TABLE.area_low[0] - 0.05, 0.0, REST_Z)
    assert check(poses(off, B), poses(off, B)) == GoalCode.NOT_MOVED, "not moved comes first"
    assert check(poses(A, out), poses(off, out)) == GoalCode.OFF_TABLE, "off the table before out of zone"


def test_padded_objects_are_ignored() -> None:
    mask = torch.tensor([[True, False]])
    far = (9.0, 9.0, 0.0)
    assert check(poses(A, B), poses(A, far), mask=mask) == GoalCode.NOT_MOVED
    assert check(poses(A, B), poses((A[0] + 0.1, A[1], A[2]), far), mask=mask) == GoalCode.VALID


def test_validation_is_batched_per_env() -> None:
    sp, sq = poses(A, B)
    sp, sq = sp.repeat(3, 1, 1), sq.repeat(3, 1, 1)
    gp, gq = sp.clone(), sq.clone()
    gp[1, 0, 0] += 0.1
    gp[2, 1, 0] = TABLE.area_low[0] - 0.05
    res = validate_goal(sp, sq, gp, gq, torch.ones(3, 2, dtype=torch.bool), TABLE, CFG)
    assert res.code.tolist() == [GoalCode.NOT_MOVED, GoalCode.VALID, GoalCode.OUT_OF_ZONE]
    assert res.valid.tolist() == [False, True, True] and res.out_of_zone.tolist() == [False, False, True]


@pytest.mark.parametrize(("dist", "angle", "ok"), [(0.039, 0.19, True), (0.041, 0.0, False), (0.0, 0.21, False)])
def test_success_needs_both_thresholds(dist: float, angle: float, ok: bool) -> None:
    gp, gq = poses(A)
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=F64)
    turn = quat_from_axis_angle(axis, torch.tensor(angle, dtype=F64))
    op = gp + torch.tensor([dist, 0.0, 0.0], dtype=F64)
    oq = quat_mul(gq, turn)
    mask = torch.ones(1, 1, dtype=torch.bool)
    at = objects_at_goal(op, oq, gp, gq, mask, CFG)
    assert bool(at[0, 0]) is ok and bool(all_at_goal(at, mask)[0]) is ok


def test_all_at_goal_needs_every_real_object() -> None:
    at = torch.tensor([[True, False], [True, True], [True, False]])
    mask = torch.tensor([[True, True], [True, True], [True, False]])
    assert all_at_goal(at, mask).tolist() == [False, True, True]


def test_bad_thresholds_raise() -> None:
    with pytest.raises(ValueError, match="positive"):
        GoalConfig(pos_threshold=0.0)
