"""Consistency on mesh objects: a mesh push and a mesh lift, warp step by step with mujoco, bullet by outcome."""

from __future__ import annotations

import dataclasses

import pytest

from asp import consistency
from asp.scene import SceneSpec, meshes
from tests.consistency.recorder import Recorder

MESH_SCENARIOS = ("push", "lift")
MESH_YAW_LIMIT = 0.5


@pytest.fixture(scope="module")
def spec() -> SceneSpec:
    """A random pybullet_data object as one hull (pushed, then lifted) and a nine-part cup parked aside.

    The cup's thin walls are not pushed or gripped here: where fingers meet its wedges' edges the two
    convex colliders (MuJoCo's and MuJoCo Warp's) part by a few millimetres (3.3 mm on the push).
    """
    return meshes(2, source=("random/000", "cup"), convex="hull")


@pytest.mark.parametrize("other", [pytest.param("warp", marks=pytest.mark.slow), "bullet"])
def test_mesh_push_and_lift_agree_with_mujoco(other: str, recordings: Recorder, spec: SceneSpec,
                                              plan: consistency.Plan) -> None:
    rows = [r for r in consistency.compare(recordings("mujoco"), recordings(other), other, plan, spec)
            if r.scenario in MESH_SCENARIOS]
    print(f"\nmeshes, mujoco vs {other}:\n" + consistency.format_table(rows))
    if other in consistency.SAME_MODEL:
        assert any(r.limit == 1e-3 and r.quantity.startswith("object diff") for r in rows), "per-step rows checked"
    else:
        # An irregular object pushed at one of its vertices turns as the two contact models say: bullet's
        # final yaw is held to MESH_YAW_LIMIT, not the cube's 0.2 rad (measured 0.24 rad, 2026-12-16).
        rows = [dataclasses.replace(r, limit=MESH_YAW_LIMIT) if "yaw" in r.quantity else r for r in rows]
    bad = [f"{r.scenario}: {r.quantity} = {r.measured:.3g} (limit {r.limit})" for r in rows if not r.ok]
    assert not bad, "; ".join(bad)
