"""asp report: game rates pooled by their counts, so that updates that ended no episode do not read as 0."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from asp.learn.report import ReportConfig, eval_rows, pooled, write_report


def test_pooled_rates_weigh_each_update_by_its_count() -> None:
    rows = [{"env_steps": i, "rate": r, "count": c} for i, (r, c) in enumerate([(0.0, 0), (1.0, 2), (0.0, 0),
                                                                                 (0.5, 2), (0.25, 4)])]
    assert pooled(rows, "rate", "count", 2, min_count=0) == [(1, 1.0), (2, 1.0), (3, 0.5), (4, (1.0 + 1.0) / 6)]
    assert pooled(rows, "rate", "count", 1, min_count=0) == [(1, 1.0), (3, 0.5), (4, 0.25)]
    # reaching back to 4 counted: update 3 pools updates 1-3; update 4 counted 4 itself
    assert pooled(rows, "rate", "count", 1, min_count=4) == [(1, 1.0), (2, 1.0), (3, 0.75), (4, 0.25)]


def test_report_plots_a_run_with_and_without_the_counts(tmp_path: Path) -> None:
    rows = [{"update": u, "env_steps": 100 * u, "game/success_rate": float(u % 2), "game/bob_goals": u % 3,
             "game/goal_validity": 0.5, "bob/entropy": 14.0} for u in range(1, 200)]
    rows[-1].pop("game/bob_goals")  # an older run's row: the curve keeps the rows that have the count
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    written = {p.name for p in write_report(ReportConfig(run_dirs=(str(tmp_path),), out=str(tmp_path / "r")))}
    assert {"goal_validity.png", "entropy.png"} <= written


def _eval_json(path: Path, run: str, update: int, backend: str, success: float) -> str:
    """An `asp eval --json` file as eval_command writes it, for a checkpoint of `run` at `update`."""
    result = {"success_rate": success, "ci99_low": success - 0.1, "ci99_high": success + 0.1}
    path.write_text(json.dumps({"options": {"backend": backend}, "checkpoint": {"run": run, "update": update,
                                                                                 "env_steps": 100 * update},
                                "results": {"push-1/argmax": result, "push-1/sampled": result}}))
    return str(path)


def test_evals_join_the_curve_of_the_run_they_came_from(tmp_path: Path) -> None:
    runs = []
    for name in ("abc", "noabc"):
        run = tmp_path / name
        run.mkdir()
        (run / "metrics.jsonl").write_text("".join(json.dumps({"update": u, "env_steps": 100 * u, "bob/entropy": 14.0})
                                                   + "\n" for u in range(1, 30)))
        runs.append(str(run))
    evals = (_eval_json(tmp_path / "a20.json", "abc", 20, "mujoco", 0.4),
             _eval_json(tmp_path / "a10.json", "abc", 10, "mujoco", 0.2),
             _eval_json(tmp_path / "a10b.json", "abc", 10, "bullet", 0.3),
             _eval_json(tmp_path / "n20.json", "noabc", 20, "mujoco", 0.1))
    rows = eval_rows(evals)
    assert [r["update"] for r in rows["abc"]] == [20, 10, 10] and rows["noabc"][0]["eval/push-1/success_rate"] == 0.1
    assert rows["abc"][2]["eval/push-1 (bullet)/sampled/ci99_high"] == 0.4
    written = write_report(ReportConfig(run_dirs=tuple(runs), out=str(tmp_path / "r"), evals=evals))
    assert tmp_path / "r" / "holdout_success.png" in written
    with pytest.raises(ValueError, match="'abc', which is not among"):
        write_report(ReportConfig(run_dirs=(runs[1],), out=str(tmp_path / "r"), evals=evals))
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"options": {"backend": "mujoco"}, "results": {}}))
    with pytest.raises(ValueError, match="no checkpoint origin"):
        eval_rows((str(old),))
