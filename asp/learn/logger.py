"""Run logging: a progress bar, TensorBoard scalars and metrics.jsonl (the file `asp report` plots)."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

from tqdm import tqdm

from asp.files import atomic_write_bytes

BAD_METRICS = "metrics.bad.jsonl"


class RunLogger:
    """One row per update to TensorBoard and metrics.jsonl (flushed each time, so a crash loses nothing)."""

    def __init__(self, run_dir: Path, total_steps: int, start_steps: int = 0, progress: bool = True) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.run_dir = Path(run_dir)
        self.writer = SummaryWriter(str(self.run_dir / "tb"))
        self.file = open(self.run_dir / "metrics.jsonl", "a")  # noqa: SIM115
        self.bar = tqdm(total=total_steps, initial=start_steps, unit="step", disable=not progress,
                        dynamic_ncols=True)
        self.steps = start_steps
        self.last: dict[str, float] = {}

    def log(self, update: int, env_steps: int, row: dict[str, float]) -> None:
        """Record one update's metrics at `env_steps`."""
        clean = {k: float(v) for k, v in row.items() if isinstance(v, (int, float)) and math.isfinite(float(v))}
        for key, value in clean.items():
            self.writer.add_scalar(key, value, env_steps)
        self.file.write(json.dumps({"update": update, "env_steps": env_steps, **clean}) + "\n")
        self.file.flush()
        self.last = clean
        self.bar.update(env_steps - self.steps)
        self.steps = env_steps
        shown = {"sps": clean.get("time/steps_per_s"), "adam/s": clean.get("bob/mean_adam_steps_per_s"),
                 "succ": clean.get("game/success_rate"), "valid": clean.get("game/goal_validity"),
                 "H_bob": clean.get("bob/entropy")}
        self.bar.set_postfix({k: f"{v:.3g}" for k, v in shown.items() if v is not None})

    def note(self, text: str) -> None:
        """A line above the progress bar."""
        tqdm.write(text)

    def close(self) -> None:
        """Flush and close everything."""
        self.bar.close()
        self.writer.close()
        self.file.close()


class QuietLogger:
    """The logger of ranks other than 0 in a distributed run: rank 0 alone writes."""

    def __init__(self) -> None:
        self.last: dict[str, float] = {}

    def log(self, update: int, env_steps: int, row: dict[str, float]) -> None:
        """Nothing: rank 0 logs."""

    def note(self, text: str) -> None:
        """Nothing: rank 0 prints."""

    def close(self) -> None:
        """Nothing to close."""


def parse_row(line: bytes) -> dict[str, float] | None:
    """A metrics.jsonl row as RunLogger writes it (an object of numbers with an int update and env_steps), else None."""
    try:
        row = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(row, dict) or not all(type(row.get(k)) is int for k in ("update", "env_steps")):
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row.values()):
        return None
    return row


def truncate_metrics(run_dir: Path, last_update: int) -> int:
    """Drop metrics.jsonl rows past a resumed checkpoint, so that a killed run's replayed updates are not doubled.

    A damaged line (a half-written row, garbage) is not fatal: it is moved to metrics.bad.jsonl
    with a warning. Returns how many lines were set aside.
    """
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return 0
    keep, bad = [], []
    for line in path.read_bytes().splitlines():
        if not line.strip():
            continue
        row = parse_row(line)
        if row is None:
            bad.append(line)
        elif row["update"] <= last_update:
            keep.append(line)
    if bad:
        with open(path.with_name(BAD_METRICS), "ab") as f:
            f.write(b"".join(line + b"\n" for line in bad))
        warnings.warn(f"{path}: {len(bad)} damaged line(s) moved to {path.with_name(BAD_METRICS)}", stacklevel=2)
    atomic_write_bytes(path, b"".join(line + b"\n" for line in keep))
    return len(bad)
