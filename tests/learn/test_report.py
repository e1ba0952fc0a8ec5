"""asp report: game rates pooled by their counts, so that updates that ended no episode do not read as 0."""

from __future__ import annotations

import json
from pathlib import Path

from asp.learn.report import ReportConfig, pooled, write_report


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
