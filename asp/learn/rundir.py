"""One run owns its run directory: refuse a used one, hold a lock for the whole run, write files atomically."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING

from asp.files import TMP_SUFFIX

if TYPE_CHECKING:
    from asp.learn.distributed import Context

LOCK = ".lock"
CHECKPOINT = "checkpoint.pt"
RUN_FILES = ("checkpoint.pt", "config.json", "metrics.jsonl", "metrics.bad.jsonl", "tb")
"""what a training run writes: what --force clears before a new run starts in a used directory"""


def _contents(path: Path) -> list[str]:
    return sorted(p.name for p in path.iterdir() if p.name != LOCK)


def _lock(path: Path) -> IO[str]:
    """The run directory's lock file, held exclusively (fails at once if another process holds it)."""
    f = open(path / LOCK, "a+")  # noqa: SIM115
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "unknown"
        f.close()
        raise ValueError(f"another run holds {path / LOCK} (pid {holder}); wait for it to end or choose "
                         f"another --run-dir") from None
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def _clear(path: Path) -> None:
    """Remove what an earlier run wrote here (--force), and its leftover temporary files."""
    for name in _contents(path):
        p = path / name
        if name in RUN_FILES or (name.startswith(".") and name.endswith(TMP_SUFFIX)):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()


@contextlib.contextmanager
def claim_run_dir(path: Path, resume: bool = False, force: bool = False) -> Iterator[Path]:
    """Own `path` for the whole block: refuse a used directory unless resuming or forced, and lock it.

    A new run needs a missing or empty directory; `force` clears an earlier run's files first,
    `resume` needs an existing one. A directory this call made is removed again if the block
    raises before a checkpoint was written, so a failed start leaves nothing half made.
    """
    path = Path(path)
    if resume and force:
        raise ValueError("--resume and --force exclude each other: resume continues a run, force replaces it")
    if path.exists() and not path.is_dir():
        raise ValueError(f"run directory {path} is a file, not a directory")
    if resume and not path.is_dir():
        raise FileNotFoundError(f"--resume {path}: no such run directory")
    made = not path.exists()
    path.mkdir(parents=True, exist_ok=True)
    try:
        lock = _lock(path)
    except BaseException:
        if made:
            shutil.rmtree(path, ignore_errors=True)
        raise
    try:
        used = _contents(path)
        if used and not resume and not force:
            raise ValueError(f"run directory {path} is not empty (it holds {', '.join(used[:5])}"
                             f"{', ...' if len(used) > 5 else ''}); pass --resume {path} to continue that run, "
                             f"--force to replace it, or choose another --run-dir")
        if force:
            _clear(path)
        fresh = made or not used or force
        try:
            yield path
        except BaseException:
            if fresh and not (path / CHECKPOINT).exists():
                if made:
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    _clear(path)
            raise
    finally:
        fcntl.flock(lock, fcntl.LOCK_UN)
        lock.close()


@contextlib.contextmanager
def claim_run_dir_on_main(ctx: Context, path: Path, resume: bool = False, force: bool = False) -> Iterator[Path]:
    """claim_run_dir on rank 0 only; a refusal is raised on every rank, so that none waits for a run that never starts."""
    with contextlib.ExitStack() as stack:
        error: BaseException | None = None
        if ctx.is_main:
            try:
                stack.enter_context(claim_run_dir(path, resume, force))
            except (ValueError, FileNotFoundError) as e:
                error = e
        shared = ctx.broadcast(None if error is None else (isinstance(error, FileNotFoundError), str(error)))
        if error is not None:
            raise error
        if shared is not None:
            raise (FileNotFoundError if shared[0] else ValueError)(shared[1])
        yield Path(path)
