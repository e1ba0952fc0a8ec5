"""Mesh holdouts: they load, their layout goals keep the arrangement, and the duck is solved through the game."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from asp.game import HoldoutGame, holdout_names, load_holdout, make_holdout_backend
from asp.game.holdouts.goals import sample_goals
from asp.scene import SceneSpec
from tests.game.solvers import Move, PickPlaceSolver, wrap_quarter

LAYOUTS = ("table-setting", "rainbow", "domino")


def test_mesh_holdouts_are_listed_apart_from_the_block_ones() -> None:
    meshes = set(holdout_names(meshes=True)) - set(holdout_names())
    assert {*LAYOUTS, "pick-and-place-duck", "pick-and-place-mug"} <= meshes
    assert load_holdout("pick-and-place-ycb").name == "pick-and-place-duck"


@pytest.mark.parametrize("name", LAYOUTS)
def test_layout_goals_keep_the_arrangement_inside_the_area(name: str) -> None:
    h = load_holdout(name)
    spec = h.scene()
    k = spec.num_objects
    assert all(o.mesh is not None for o in spec.objects) and not h.goal_config().symmetric
    assert h.goal_config().axial == tuple(o.symmetry == "axial" for o in spec.objects)
    pos, quat = sample_goals(h, spec, np.random.default_rng(0), torch.zeros(16, k, 3), torch.zeros(16, k, 4))
    rows = torch.tensor(h.goal.layout, dtype=torch.float64)
    t = spec.table
    assert (pos[..., :2] >= torch.from_numpy(t.area_low[:2])).all()
    assert (pos[..., :2] <= torch.from_numpy(t.area_high[:2])).all()
    rest = torch.tensor([t.height + o.half_size[2] for o in spec.objects], dtype=torch.float64)
    assert torch.allclose(pos[..., 2], rest + rows[:, 2])
    gaps = (pos[:, :, None, :2] - pos[:, None, :, :2]).norm(dim=-1)
    want = (rows[:, None, :2] - rows[None, :, :2]).norm(dim=-1)
    assert torch.allclose(gaps, want.expand_as(gaps), atol=1e-9), "the arrangement only moves and turns"


def _yaw(q: torch.Tensor) -> float:
    w, x, y, z = q.tolist()
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _carry_plan(spec: SceneSpec, solver: PickPlaceSolver, state, goal_pos: torch.Tensor, goal_quat: torch.Tensor) -> None:
    """Grasp the duck across its body axes, lift, turn by the full yaw to its goal and hold it there."""
    pos = state.obj_pos[0, 0].double()
    cur = float(state.tcp_target_rot[0, 0])
    obj_yaw = _yaw(state.obj_quat[0, 0])
    grasp = cur + wrap_quarter(obj_yaw - cur)
    place = _wrap(grasp + _wrap(_yaw(goal_quat) - obj_yaw))
    up = torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)
    goal = goal_pos.double()
    solver.plans[0] = [
        Move(pos + up, grasp, -1.0, 14), Move(pos, grasp, -1.0, 10, 0.5), Move(pos, grasp, 1.0, 10),
        Move(pos + up, grasp, 1.0, 8), Move(goal, place, 1.0, 40, 0.5), Move(goal, place, 1.0, 60),
    ]
    solver.counters[0] = 0


def test_a_scripted_solver_lifts_the_duck_to_its_goal_through_the_holdout_game() -> None:
    """pick-and-place-ycb (the duck, coacd parts, full rotation): a goal solved on the evaluation path."""
    sim = make_holdout_backend("pick-and-place-ycb", num_envs=1)
    game = HoldoutGame(sim, "pick-and-place-ycb", seed=1)
    solver = PickPlaceSolver(sim.spec, 1)
    _carry_plan(sim.spec, solver, sim.get_state(), game.goals.pos[0, 0], game.goals.quat[0, 0])
    for _ in range(200):
        info = game.step(solver.act(sim.get_state()))
        if info.turn_end[0]:
            break
    assert info.bob_success[0], "the duck is carried, turned by its full yaw and held at its goal"
    assert game.metrics()["successes"] == 1
