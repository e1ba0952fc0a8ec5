"""asp report: game rates pooled by their counts, so that updates that ended no episode do not read as 0."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from asp.learn.report import (
    ReportConfig,
    eval_row,
    pooled,
    read_metrics,
    run_of,
    training_minutes,
    write_report,
)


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
    path.write_text(json.dumps({"options": {"backend": backend}, "origin": {"run": run, "update": update,
                                                                            "env_steps": 100 * update},
                                "results": {"push-1/argmax": result, "push-1/sampled": result}}))
    return str(path)


def _runs(tmp_path: Path, *names: str, steps_per_update: int = 100) -> list[str]:
    """Run directories of 29 updates whose metrics hold only entropy."""
    out = []
    for name in names:
        run = tmp_path / name
        run.mkdir(parents=True)
        (run / "metrics.jsonl").write_text("".join(json.dumps({"update": u, "env_steps": steps_per_update * u,
                                                               "bob/entropy": 14.0}) + "\n" for u in range(1, 30)))
        out.append(str(run))
    return out


def test_evaluations_join_the_run_whose_metrics_hold_their_checkpoint(tmp_path: Path) -> None:
    abc, noabc = _runs(tmp_path, "abc", "noabc")
    (other,) = _runs(tmp_path, "s15", steps_per_update=50)
    origin, row = eval_row(_eval_json(tmp_path / "a10b.json", "abc", 10, "bullet", 0.3))
    assert origin == {"run": "abc", "update": 10, "env_steps": 1000}
    assert row["eval/push-1 (bullet)/success_rate"] == 0.3 and row["eval/push-1 (bullet)/sampled/ci99_high"] == 0.4
    runs = {Path(d).name: read_metrics(Path(d)) for d in (abc, noabc, other)}
    assert run_of(origin, runs, "a10b.json") == "abc"  # noabc has the same update at the same steps: the name decides
    assert run_of({"run": "abc-new", "update": 10, "env_steps": 500}, runs, "x.json") == "s15"  # renamed: the steps
    with pytest.raises(ValueError, match="no run given has its checkpoint's update 10 at 999 env steps"):
        run_of({"run": "abc", "update": 10, "env_steps": 999}, runs, "x.json")
    with pytest.raises(ValueError, match="runs abc, noabc all have"):
        run_of({"run": "third", "update": 10, "env_steps": 1000}, runs, "x.json")
    evals = (_eval_json(tmp_path / "a20.json", "abc", 20, "mujoco", 0.4), str(tmp_path / "a10b.json"))
    out = tmp_path / "r"
    assert out / "holdout_success.png" in write_report(ReportConfig(run_dirs=(abc, noabc), out=str(out), evals=evals))
    with pytest.raises(ValueError, match="the same name"):
        write_report(ReportConfig(run_dirs=(abc, abc), out=str(out)))
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"options": {"backend": "mujoco"}, "results": {}}))
    with pytest.raises(ValueError, match="no checkpoint origin"):
        eval_row(str(old))


def test_training_minutes_sum_each_update_s_loop_time_across_resumes(tmp_path: Path) -> None:
    """The minutes axis of a holdout panel: collection plus update of each timed update, summed, evaluations' rows
    (no times) skipped; a resume's wall clock restarting does not reset it."""
    rows = [{"update": 1, "env_steps": 100, "time/collect_s": 30.0, "time/update_s": 30.0, "time/wall_s": 60.0},
            {"update": 2, "env_steps": 200, "eval/push-1/success_rate": 0.5},
            {"update": 2, "env_steps": 200, "time/collect_s": 60.0, "time/update_s": 30.0, "time/wall_s": 150.0},
            {"update": 3, "env_steps": 300, "time/collect_s": 20.0, "time/update_s": 10.0, "time/wall_s": 30.0}]
    assert training_minutes(rows) == ([100, 200, 300], [1.0, 2.5, 3.0])
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    evals = (_eval_json(tmp_path / "e.json", tmp_path.name, 3, "mujoco", 0.5),)
    path = tmp_path / "r" / "holdout_success.png"
    assert path in write_report(ReportConfig(run_dirs=(str(tmp_path),), out=str(tmp_path / "r"), evals=evals))
