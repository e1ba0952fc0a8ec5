"""The consistency suite: warp follows mujoco step by step, bullet agrees on where things end up."""

from __future__ import annotations

from pathlib import Path

import pytest

from asp import consistency
from asp.scene import SceneSpec
from tests.consistency.recorder import Recorder


@pytest.fixture(scope="module")
def spec() -> SceneSpec:
    return consistency.scene()


def test_plan_gives_every_scenario_its_own_world(plan: consistency.Plan) -> None:
    steps, n, dim = plan.actions.shape
    assert n == len(consistency.SCENARIOS) == plan.state.num_envs and dim == 6
    assert steps <= 100, "the warp CPU run stays short"
    assert plan.actions.abs().max() <= 1.0
    moved = plan.actions.abs().sum(0).sum(-1)
    assert (moved > 0).all(), "every scenario acts"


@pytest.mark.parametrize("other", [pytest.param("warp", marks=pytest.mark.slow), "bullet"])
def test_backend_agrees_with_mujoco(other: str, recordings: Recorder, spec: SceneSpec,
                                    plan: consistency.Plan) -> None:
    ref = recordings("mujoco")
    rows = consistency.compare(ref, recordings(other), other, plan, spec)
    print(f"\nmujoco vs {other}:\n" + consistency.format_table(rows))
    bad = [f"{r.scenario}: {r.quantity} = {r.measured:.3g} (limit {r.limit})" for r in rows if not r.ok]
    assert not bad, "; ".join(bad)


def test_report_names_the_command(recordings: Recorder, spec: SceneSpec, plan: consistency.Plan,
                                  tmp_path: Path) -> None:
    rows = consistency.compare(recordings("mujoco"), recordings("bullet"), "bullet", plan, spec)
    out = tmp_path / "consistency.md"
    consistency.write_report(out, rows, ["mujoco", "bullet"], {"mujoco": 1.0, "bullet": 2.0}, plan)
    text = out.read_text()
    assert "asp consistency --backends mujoco,bullet" in text and "| push | mujoco-bullet |" in text


def test_run_consistency_rejects_a_missing_reference() -> None:
    with pytest.raises(ValueError, match="mujoco"):
        consistency.run_consistency(["bullet"])
