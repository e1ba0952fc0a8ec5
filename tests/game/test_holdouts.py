"""Holdout files load and validate; their goal samplers draw the goals each task describes."""

from __future__ import annotations

import copy
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import torch

from asp.game.goals import GoalConfig, validate_goal
from asp.game.holdouts.goals import resting_pose, sample_goals
from asp.game.holdouts.spec import holdout_names, load_holdout, parse_holdout
from asp.game.rotations import CUBE_ROTATIONS, rotation_distance
from asp.objects import sample_placement
from asp.quaternions import (
    quat_from_axis_angle,
    quat_from_yaw,
    quat_mul,
    quat_to_matrix,
)

F64 = torch.float64
GOOD = json.loads((resources.files("asp.game") / "holdouts" / "push-2.json").read_text())


@pytest.mark.parametrize("name", holdout_names())
def test_every_holdout_loads(name: str) -> None:
    h = load_holdout(name)
    family, n = name.rsplit("-", 1)
    assert h.name == name and h.num_objects == int(n) and h.goal.kind == family
    assert h.goals_per_episode == 5 and h.terminate_on_failure and h.bob_steps_per_object == 200
    assert h.lettered == h.goal.kind.startswith("flip") and h.symmetric == (not h.lettered)
    assert h.scene().num_objects == h.num_objects and h.goal_config().symmetric == h.symmetric


def test_the_paper_s_block_holdouts_and_extended_sets_exist() -> None:
    names = set(holdout_names())
    assert {f"push-{n}" for n in range(1, 9)} <= names
    assert {f"pick-and-place-{n}" for n in (1, 2, 3)} <= names and {f"stack-{n}" for n in (2, 3, 4)} <= names
    assert {"flip-1", "flip-2"} <= names
    for alias, name in (("push", "push-1"), ("flip", "flip-1"), ("pick-and-place", "pick-and-place-1"),
                        ("stack", "stack-2")):
        assert load_holdout(alias).name == name


def test_unknown_names_list_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown holdout 'push-9'; known: .*push-8.*stack-4"):
        load_holdout("push-9")


def mutated(path: str, value: object) -> dict:
    data = copy.deepcopy(GOOD)
    *parents, last = path.split(".")
    node = data
    for p in parents:
        node = node[p]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("num_objects", KeyError, "field 'num_objects' is missing"),
        ("num_objects", "two", "field 'num_objects' must be an integer"),
        ("num_objects", True, "field 'num_objects' must be an integer"),
        ("num_objects", 0, r"field 'num_objects' must lie in \[1, 8\]"),
        ("symmetric", 1, "field 'symmetric' must be true or false"),
        ("colour", "red", "unknown field 'colour'"),
        ("goals_per_episode", 0, "field 'goals_per_episode' must be >= 1"),
        ("aliases", ["", "x"], "field 'aliases' must be a list of names"),
        ("goal", [], "field 'goal' must be an object"),
        ("goal.kind", "juggle", "field 'goal.kind' must be one of"),
        ("goal.kind", KeyError, "field 'goal.kind' is missing"),
        ("goal.margin", -0.1, r"field 'goal.margin' must lie in \[0.0, 0.25\]"),
        ("goal.margin", KeyError, "field 'goal.margin' is missing for kind 'push'"),
        ("goal.air_height", [0.1, 0.2], "field 'goal.air_height' is not used by kind 'push'"),
    ],
)
def test_bad_holdouts_name_the_field(path: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_holdout(mutated(path, value), "test.json")


@pytest.mark.parametrize(
    ("goal", "extra", "message"),
    [
        ({"kind": "pick-and-place", "margin": 0.05, "air_height": [0.2, 0.1], "num_in_air": 1}, {},
         r"field 'goal.air_height' must lie in \[0.2"),
        ({"kind": "pick-and-place", "margin": 0.05, "air_height": [0.0, 0.1], "num_in_air": 1}, {},
         "must be above the table"),
        ({"kind": "pick-and-place", "margin": 0.05, "air_height": 0.1, "num_in_air": 1}, {},
         r"field 'goal.air_height' must be a list \[low, high\]"),
        ({"kind": "pick-and-place", "margin": 0.05, "air_height": [0.1, 0.2], "num_in_air": 3}, {},
         r"field 'goal.num_in_air' must lie in \[1, 2\]"),
        ({"kind": "flip", "angles_deg": [45], "yaw_jitter_deg": 0.0}, {"lettered": True},
         "field 'goal.angles_deg' must be a non-empty list of"),
        ({"kind": "flip", "angles_deg": [90], "yaw_jitter_deg": 0.0}, {}, "field 'lettered' must be true for a flip"),
        ({"kind": "stack", "margin": 0.05}, {"num_objects": 1}, "field 'num_objects' must be >= 2 for a stack"),
        ({"kind": "nudge", "margin": 0.05, "reach": [0.04, 0.15]}, {}, "'nudge' moves one block; num_objects must be 1"),
        ({"kind": "nudge", "margin": 0.05, "reach": [0.2, 0.1]}, {"num_objects": 1}, r"field 'goal.reach' must lie in \[0.2"),
        ({"kind": "nudge", "margin": 0.05, "reach": 0.1}, {"num_objects": 1}, r"field 'goal.reach' must be a list"),
    ],
)
def test_bad_goal_parameters_name_the_field(goal: dict, extra: dict, message: str) -> None:
    data = {**copy.deepcopy(GOOD), "goal": goal, **extra}
    with pytest.raises(ValueError, match=message):
        parse_holdout(data, "test.json")


def test_bad_files_give_clear_errors(tmp_path: Path) -> None:
    broken = tmp_path / "broken.json"
    broken.write_text("{ not json")
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        load_holdout(broken)
    listed = tmp_path / "listed.json"
    listed.write_text("[1, 2]")
    with pytest.raises(ValueError, match="top level must be a JSON object"):
        load_holdout(listed)
    with pytest.raises(ValueError, match="does not exist"):
        load_holdout(tmp_path / "missing.json")
    ok = tmp_path / "mine.json"
    ok.write_text(json.dumps({**GOOD, "name": "mine", "num_objects": 3}))
    assert load_holdout(ok).num_objects == 3


def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def current(spec, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    r = np.random.default_rng(1)
    pos = torch.zeros(n, spec.num_objects, 3, dtype=F64)
    yaw = torch.zeros(n, spec.num_objects, dtype=F64)
    for i in range(n):
        xy, y = sample_placement(spec, r)
        pos[i, :, :2], yaw[i] = torch.from_numpy(xy), torch.from_numpy(y)
    pos[..., 2] = spec.table.height + 0.0254
    return pos, quat_from_yaw(yaw)


def all_valid(spec, start: tuple, goal: tuple, symmetric: bool) -> bool:
    mask = torch.ones(goal[0].shape[:2], dtype=torch.bool)
    res = validate_goal(*start, *goal, mask, spec.table, GoalConfig(symmetric=symmetric))
    return bool((res.code == 0).all())


@pytest.mark.parametrize("name", ["push-1", "push-3", "push-8"])
def test_push_goals_lie_apart_on_the_table_inside_the_area(name: str) -> None:
    h = load_holdout(name)
    spec = h.scene()
    start = current(spec, 20)
    pos, quat = sample_goals(h, spec, rng(), *start)
    t, m = spec.table, h.goal.margin
    assert torch.allclose(pos[..., 2], torch.full_like(pos[..., 2], t.height + 0.0254))
    assert (pos[..., 0] >= t.area_low[0] + m).all() and (pos[..., 0] <= t.area_high[0] - m).all()
    assert (pos[..., 1] >= t.area_low[1] + m).all() and (pos[..., 1] <= t.area_high[1] - m).all()
    gap = (pos[:, :, None, :2] - pos[:, None, :, :2]).norm(dim=-1) + torch.eye(spec.num_objects) * 9
    assert gap.min() >= 2 * spec.objects[0].radius
    assert torch.allclose(quat[..., 1:3], torch.zeros_like(quat[..., 1:3])), "upright: yaw only"
    assert all_valid(spec, start, (pos, quat), h.symmetric)


def test_nudge_goals_lie_within_reach_of_the_block_inside_the_area() -> None:
    h = load_holdout("nudge")
    spec = h.scene()
    start = current(spec, 200)
    pos, quat = sample_goals(h, spec, rng(), *start)
    t, m, (lo, hi) = spec.table, h.goal.margin, h.goal.reach
    shift = (pos[:, 0, :2] - start[0][:, 0, :2]).norm(dim=-1)
    inside = ((pos[:, 0, :2] >= torch.tensor(t.area_low[:2]) + m - 1e-9)
              & (pos[:, 0, :2] <= torch.tensor(t.area_high[:2]) - m + 1e-9)).all(-1)
    assert inside.all()
    assert (shift <= hi + 1e-9).all() and (shift >= lo - 1e-9).float().mean() > 0.95, "clipped only at the edges"
    assert shift.max() > 0.9 * hi and shift.min() < lo + 0.2 * (hi - lo), "the whole range is drawn"
    assert torch.allclose(pos[..., 2], torch.full_like(pos[..., 2], t.height + 0.0254))
    assert torch.allclose(quat[..., 1:3], torch.zeros_like(quat[..., 1:3])), "upright: yaw only"
    assert all_valid(spec, start, (pos, quat), h.symmetric)


@pytest.mark.parametrize("name", ["pick-and-place-1", "pick-and-place-3"])
def test_pick_and_place_goals_have_one_block_in_the_air(name: str) -> None:
    h = load_holdout(name)
    spec = h.scene()
    start = current(spec, 20)
    pos, quat = sample_goals(h, spec, rng(), *start)
    lift = pos[..., 2] - (spec.table.height + 0.0254)
    lo, hi = h.goal.air_height
    in_air = lift > 1e-9
    assert (in_air.sum(-1) == 1).all()
    assert (lift[in_air] >= lo).all() and (lift[in_air] <= hi).all()
    assert all_valid(spec, start, (pos, quat), h.symmetric)


@pytest.mark.parametrize("name", ["stack-2", "stack-4"])
def test_stack_goals_are_towers_in_random_orders(name: str) -> None:
    h = load_holdout(name)
    spec = h.scene()
    start = current(spec, 30)
    pos, quat = sample_goals(h, spec, rng(), *start)
    k = h.num_objects
    assert torch.allclose(pos[..., :2], pos[:, :1, :2].expand(-1, k, -1)), "one tower"
    levels = ((pos[..., 2] - spec.table.height - 0.0254) / 0.0508).round()
    assert torch.equal(levels.sort(-1).values, torch.arange(k, dtype=F64).expand(30, k))
    assert len({tuple(lv.tolist()) for lv in levels}) > 1, "the order varies"
    assert rotation_distance(quat, quat[:, :1].expand(-1, k, -1)).max() < 1e-9
    assert all_valid(spec, start, (pos, quat), h.symmetric)


@pytest.mark.parametrize("name", ["flip-1", "flip-2"])
def test_flip_goals_turn_each_block_onto_another_face_in_place(name: str) -> None:
    h = load_holdout(name)
    spec = h.scene()
    start_pos, start_quat = current(spec, 20)
    # Start from blocks already lying on various faces.
    faces = CUBE_ROTATIONS[torch.arange(20 * h.num_objects) % 24].reshape(20, h.num_objects, 4)
    start_quat = quat_mul(start_quat, faces)
    pos, quat = sample_goals(h, spec, rng(), start_pos, start_quat)
    assert torch.allclose(pos[..., :2], start_pos[..., :2]), "in place"
    assert torch.allclose(rotation_distance(start_quat, quat), torch.full((20, h.num_objects), math.pi / 2, dtype=F64))
    assert rotation_distance(start_quat, quat, symmetric=True).max() < 1e-6, "a cube turn of the same block"
    up_before = quat_to_matrix(start_quat)[..., 2, :]
    up_after = quat_to_matrix(quat)[..., 2, :]
    assert ((up_before * up_after).sum(-1).abs() < 1e-6).all(), "the face on top changes"
    assert all_valid(spec, (start_pos, start_quat), (pos, quat), h.symmetric)


def test_resting_pose_recovers_yaw_and_face_under_a_small_tilt() -> None:
    yaw = torch.tensor([0.3, -2.0, 1.2], dtype=F64)
    faces = CUBE_ROTATIONS[torch.tensor([0, 7, 19])]
    tilt = quat_from_axis_angle(torch.tensor([1.0, 1.0, 0.0], dtype=F64).expand(3, 3), torch.full((3,), 0.05, dtype=F64))
    q = quat_mul(tilt, quat_mul(quat_from_yaw(yaw), faces))
    got_yaw, got_face = resting_pose(q)
    rebuilt = quat_mul(quat_from_yaw(got_yaw), got_face)
    assert rotation_distance(rebuilt, q).max() < 0.06
