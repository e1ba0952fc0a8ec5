"""`asp report RUN_DIR`: PNG plots of a run from its metrics.jsonl."""

from __future__ import annotations

import json
import math
from bisect import bisect_right
from dataclasses import dataclass
from itertools import accumulate
from pathlib import Path

import tyro

from asp.learn.evaluate import eval_prefix
from asp.learn.logger import parse_row

HOLDOUT_PLOT = "holdout_success.png"
"""one panel per holdout: each run's argmax success (solid) and sampled (dashed), with their 99% bands"""
PLOTS = {
    "rewards.png": ("Mean reward per goal", lambda k: k in ("game/alice_reward_mean", "game/bob_reward_mean")),
    "goal_validity.png": ("Alice's goals", lambda k: k in ("game/goal_validity", "game/out_of_zone_rate",
                                                           "game/success_rate")),
    "throughput.png": ("Training throughput (env steps/s)", lambda k: k in ("time/steps_per_s",
                                                                            "time/collect_steps_per_s")),
    "losses.png": ("Losses", lambda k: k in ("bob/abc_loss", "alice/policy_loss", "bob/policy_loss")),
    "entropy.png": ("Policy entropy (max 6 ln 11 = 14.39)", lambda k: k in ("alice/entropy", "bob/entropy")),
    "kl.png": ("Approx KL per update and clip fraction", lambda k: k in ("alice/approx_kl", "bob/approx_kl",
                                                                        "alice/clip_fraction", "bob/clip_fraction")),
    "update_rate.png": ("Adam steps per second (each update's, and the mean since the command started)",
                        lambda k: k.split("/")[0] in ("alice", "bob") and k.endswith("adam_steps_per_s")),
    "explained_variance.png": ("Value explained variance", lambda k: k.endswith("/explained_variance")),
}

POOLED = {"game/success_rate": "game/bob_goals", "game/bob_reward_mean": "game/bob_goals",
          "game/goal_validity": "game/alice_goals"}
"""game rates plotted as ratios of sums over a trailing window, weighted by the count each update's rate is over:
4096 worlds start their episodes together, so turns end in waves a few updates apart, and between the waves an
update counts a few early finishers (Bob's successes: rate 1) or nothing (rate 0)"""
POINTS = 30
"""about how many pooled points a curve gets (the window is the run's updates over this, so that it spans
several waves once a run is long)"""
MIN_COUNT = 200
"""a pooled point also reaches back until its window counted this many (goals or turns): the updates after a
checkpoint, which starts fresh episodes everywhere, count only early finishers until the next wave"""


@dataclass
class ReportConfig:
    """Plot a training run, or several overlaid (e.g. an ablation beside its baseline)."""

    run_dirs: tyro.conf.Positional[tuple[str, ...]]
    """run directories (each holds metrics.jsonl)"""
    out: str = ""
    """where the PNGs go (default FIRST_RUN_DIR/report)"""
    evals: tuple[str, ...] = ()
    """`asp eval --json` files whose holdout numbers join the curve of the run their checkpoint came from (the run
    whose metrics have the checkpoint's update at its env steps): evaluations of a run's exports, made after it"""


def read_metrics(run_dir: Path) -> list[dict[str, float]]:
    """The rows of metrics.jsonl (a damaged line, e.g. half-written by a crash, is skipped)."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        raise ValueError(f"{run_dir}: no metrics.jsonl (is this a training run directory?)")
    rows = [parse_row(line) for line in path.read_bytes().splitlines()]
    return [r for r in rows if r is not None]


def write_report(cfg: ReportConfig) -> list[Path]:
    """HOLDOUT_PLOT and one PNG per plot in PLOTS, x = env steps; with several runs each curve is labelled by its
    run; cfg.evals join their runs' holdout curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not cfg.run_dirs:
        raise ValueError("give at least one run directory")
    names = [Path(d).name for d in cfg.run_dirs]
    if len(set(names)) < len(names):
        raise ValueError(f"run directories with the same name would share their curves' labels: {', '.join(cfg.run_dirs)}")
    runs = {name: read_metrics(Path(d)) for name, d in zip(names, cfg.run_dirs, strict=True)}
    for path in cfg.evals:
        origin, row = eval_row(path)
        run = run_of(origin, runs, path)
        runs[run] = sorted(runs[run] + [row], key=lambda r: r["env_steps"])
    out = Path(cfg.out or Path(cfg.run_dirs[0]) / "report")
    out.mkdir(parents=True, exist_ok=True)
    written = [p for p in [_holdout_figure(runs, out / HOLDOUT_PLOT)] if p]
    for filename, (title, wanted) in PLOTS.items():
        fig, ax = plt.subplots(figsize=(7, 4))
        drawn = False
        for run, rows in runs.items():
            for key in sorted({k for r in rows for k in r if wanted(k)}):
                _plot_series(ax, rows, key, f"{run}: {key}" if len(runs) > 1 else key)
                drawn = True
        if drawn:
            ax.set_xlabel("environment steps")
            ax.set_title(title)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            fig.savefig(out / filename, dpi=110)
            written.append(out / filename)
        plt.close(fig)
    print("wrote " + ", ".join(str(p) for p in written))
    return written


def eval_row(path: str) -> tuple[dict[str, object], dict[str, float]]:
    """An `asp eval --json` file's checkpoint origin, and its numbers as a metrics row at the checkpoint's update and
    env steps: eval/HOLDOUT (BACKEND)/... for argmax, eval/HOLDOUT (BACKEND)/sampled/... (the backend named, as it
    may not be the one the run trained on)."""
    data = json.loads(Path(path).read_text())
    if "origin" not in data:
        raise ValueError(f"{path}: no checkpoint origin in it (written before asp eval recorded one: rerun it)")
    origin, backend = data["origin"], data["options"]["backend"]
    row = {"update": origin["update"], "env_steps": origin["env_steps"]}
    for key, result in data["results"].items():
        holdout, mode = key.rsplit("/", 1)
        row.update({eval_prefix(f"{holdout} ({backend})", mode) + k: v for k, v in result.items()})
    return origin, row


def run_of(origin: dict[str, object], runs: dict[str, list[dict[str, float]]], path: str) -> str:
    """The run an evaluated checkpoint came from: among the runs whose metrics have its update at its env steps,
    the one of its run directory's name, else the only one (a run directory that was moved or renamed)."""
    matches = [name for name, rows in runs.items()
               if any(r.get("update") == origin["update"] and r.get("env_steps") == origin["env_steps"] for r in rows)]
    if origin["run"] in matches:
        return str(origin["run"])
    if len(matches) == 1:
        return matches[0]
    where = f"update {origin['update']} at {origin['env_steps']} env steps (run {origin['run']!r})"
    if not matches:
        raise ValueError(f"--evals {path}: no run given has its checkpoint's {where}")
    raise ValueError(f"--evals {path}: runs {', '.join(matches)} all have its checkpoint's {where}")


def training_minutes(rows: list[dict[str, float]]) -> tuple[list[float], list[float]]:
    """(env steps, minutes of training to date) at each update that timed its collection and update: the loop's own
    time, summed over resumes (a resumed command's wall clock starts again; start-up and evaluations are left out)."""
    timed = [r for r in rows if "time/collect_s" in r and "time/update_s" in r]
    minutes = accumulate((r["time/collect_s"] + r["time/update_s"]) / 60 for r in timed)
    return [r["env_steps"] for r in timed], list(minutes)


def _minutes_axis(ax: object, steps: list[float], minutes: list[float]) -> None:
    """A top axis in minutes of training, from training_minutes' points (two or more: one run's time, one axis)."""
    import numpy as np

    top = ax.secondary_xaxis("top", functions=(lambda x: np.interp(x, steps, minutes),
                                               lambda m: np.interp(m, minutes, steps)))
    top.set_xlabel("minutes of training", fontsize=8)


def _holdout_figure(runs: dict[str, list[dict[str, float]]], path: Path) -> Path | None:
    """HOLDOUT_PLOT, or None where no run has an evaluation; with one run, each panel also reads in its minutes."""
    import matplotlib.pyplot as plt

    keys = {k for rows in runs.values() for r in rows for k in r if k.startswith("eval/") and k.endswith("/success_rate")}
    holdouts = sorted({k[len("eval/"): -len("/success_rate")].removesuffix("/sampled") for k in keys})
    if not holdouts:
        return None
    clock = training_minutes(next(iter(runs.values()))) if len(runs) == 1 else ([], [])
    cols = min(3, len(holdouts))
    grid_rows = math.ceil(len(holdouts) / cols)
    fig, axes = plt.subplots(grid_rows, cols, figsize=(4.5 * cols, 3.6 * grid_rows), squeeze=False, sharex=True, sharey=True)
    for ax in axes.flat[len(holdouts):]:
        ax.set_visible(False)
    for ax, holdout in zip(axes.flat, holdouts, strict=False):
        ax.xaxis.set_tick_params(labelbottom=True)  # every panel its own steps: the rows differ in what they hold
        for i, (run, rows) in enumerate(runs.items()):
            for mode, style in (("", {"linestyle": "-", "marker": "o"}),
                                ("sampled/", {"linestyle": "--", "marker": "s", "markerfacecolor": "none"})):
                label = f"{run + ': ' if len(runs) > 1 else ''}{mode.rstrip('/') or 'argmax'}"
                _plot_series(ax, rows, f"eval/{holdout}/{mode}success_rate", label, color=f"C{i}", **style)
        ax.set_title(holdout)
        ax.set_xlabel("environment steps")
        if len(clock[0]) >= 2:
            _minutes_axis(ax, *clock)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("Bob's success, zero-shot (99% band)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def pooled(rows: list[dict[str, float]], key: str, weight: str, window: int,
           min_count: float = MIN_COUNT) -> list[tuple[float, float]]:
    """(env steps, rate) with the rate over the trailing `window` updates, and further back until they counted
    `min_count`, as sum(rate x count) / sum(count): updates that counted nothing add nothing."""
    kept = [r for r in rows if key in r and weight in r]
    counts = list(accumulate((r[weight] for r in kept), initial=0.0))
    totals = list(accumulate((r[key] * r[weight] for r in kept), initial=0.0))
    pts = []
    for i, r in enumerate(kept, 1):
        start = max(0, min(i - window, bisect_right(counts, counts[i] - min_count) - 1))
        if counts[i] > counts[start]:
            pts.append((r["env_steps"], (totals[i] - totals[start]) / (counts[i] - counts[start])))
    return pts


def _plot_series(ax: object, rows: list[dict[str, float]], key: str, label: str, **style: object) -> None:
    """One metric against env steps; game rates pooled by their counts; holdout success rates get their 99% band."""
    weight = POOLED.get(key)
    if weight and any(weight in r for r in rows):
        window = max(1, len(rows) // POINTS)
        pts = pooled(rows, key, weight, window)
        label = f"{label} (pooled: {window}+ updates, {MIN_COUNT}+ counted)"
    else:
        pts = [(r["env_steps"], r[key]) for r in rows if key in r]
    if not pts:
        return
    style = {"marker": "o" if len(pts) < 30 else None, **style}
    line = ax.plot([p[0] for p in pts], [p[1] for p in pts], label=label, **style)
    if key.startswith("eval/") and key.endswith("/success_rate"):
        base = key[: -len("success_rate")]
        band = [(r["env_steps"], r[base + "ci99_low"], r[base + "ci99_high"], r[key]) for r in rows
                if base + "ci99_low" in r]
        if len(band) == 1:  # a lone evaluation: its interval as an error bar (a band of one point is not drawn)
            x, low, high, y = band[0]
            ax.errorbar([x], [y], yerr=[[y - low], [high - y]], color=line[0].get_color(), capsize=3)
        elif band:
            ax.fill_between([b[0] for b in band], [b[1] for b in band], [b[2] for b in band], alpha=0.15,
                            color=line[0].get_color())
