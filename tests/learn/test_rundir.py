"""Run directories: one run owns one (refused when used, locked while running), files replaced atomically."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import asp.files as files
from asp.files import atomic_open, atomic_write_text
from asp.learn.distributed import Context
from asp.learn.rundir import claim_run_dir, claim_run_dir_on_main


def _used(path: Path) -> Path:
    path.mkdir()
    (path / "checkpoint.pt").write_bytes(b"old")
    (path / "metrics.jsonl").write_text('{"update": 1, "env_steps": 8}\n')
    (path / "tb").mkdir()
    (path / "tb" / "events").write_text("x")
    (path / "notes.txt").write_text("mine")
    return path


def test_a_new_run_makes_and_locks_its_directory(tmp_path: Path) -> None:
    run = tmp_path / "a" / "run"
    with claim_run_dir(run) as claimed:
        assert claimed == run and run.is_dir()
        assert (run / ".lock").read_text().strip() == str(os.getpid())
        with pytest.raises(ValueError, match=r"another run holds .*\.lock \(pid \d+\)"), claim_run_dir(run, resume=True):
            pass
        (run / "checkpoint.pt").write_bytes(b"ckpt")
    with claim_run_dir(run, resume=True):
        pass  # the lock is released when the run ends


def test_a_used_directory_is_refused_and_left_untouched(tmp_path: Path) -> None:
    run = _used(tmp_path / "run")
    with pytest.raises(ValueError, match=r"is not empty .*--resume .*--force"), claim_run_dir(run):
        pass
    assert (run / "checkpoint.pt").read_bytes() == b"old"
    assert (run / "metrics.jsonl").exists() and (run / "tb" / "events").exists()


def test_force_clears_only_the_earlier_run_s_files(tmp_path: Path) -> None:
    run = _used(tmp_path / "run")
    (run / ".checkpoint.pt.abc123.tmp").write_bytes(b"half")
    with claim_run_dir(run, force=True):
        assert sorted(p.name for p in run.iterdir()) == [".lock", "notes.txt"]


def test_resume_keeps_the_files_and_needs_a_directory(tmp_path: Path) -> None:
    run = _used(tmp_path / "run")
    with claim_run_dir(run, resume=True):
        assert (run / "checkpoint.pt").read_bytes() == b"old"
    with pytest.raises(FileNotFoundError, match="no such run directory"), claim_run_dir(tmp_path / "none", resume=True):
        pass
    with pytest.raises(ValueError, match="exclude each other"), claim_run_dir(run, resume=True, force=True):
        pass


def test_a_failed_start_leaves_no_half_made_directory(tmp_path: Path) -> None:
    run = tmp_path / "run"
    with pytest.raises(RuntimeError), claim_run_dir(run):
        (run / "config.json").write_text("{}")
        raise RuntimeError("building the worlds failed")
    assert not run.exists()
    run.mkdir()
    with pytest.raises(KeyboardInterrupt), claim_run_dir(run):
        (run / "config.json").write_text("{}")
        raise KeyboardInterrupt
    assert run.is_dir() and not (run / "config.json").exists(), "an empty directory given stays, emptied again"
    with pytest.raises(RuntimeError), claim_run_dir(run):
        (run / "checkpoint.pt").write_bytes(b"progress")
        raise RuntimeError("later failure")
    assert (run / "checkpoint.pt").exists(), "a run that checkpointed keeps its directory"


def test_a_run_directory_that_is_a_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="is a file"), claim_run_dir(tmp_path / "f"):
        pass


def test_another_process_holding_the_lock_is_refused(tmp_path: Path) -> None:
    run = tmp_path / "run"
    code = ("import sys, time\nfrom asp.learn.rundir import claim_run_dir\n"
            f"with claim_run_dir({str(run)!r}):\n    print('held', flush=True)\n    time.sleep(30)\n")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ValueError, match=f"another run holds .*pid {holder.pid}"), \
                claim_run_dir(run, resume=True):
            pass
    finally:
        holder.kill()
        holder.wait()
    with claim_run_dir(run, resume=True):
        pass  # the kernel frees a killed run's lock


def test_atomic_open_keeps_the_old_file_on_error_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "config.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(target, "w") as f:
        f.write("half")
        raise RuntimeError
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_two_writers_use_distinct_temporaries(tmp_path: Path) -> None:
    target = tmp_path / "checkpoint.pt"
    with atomic_open(target) as a, atomic_open(target) as b:
        assert a.name != b.name
        a.write(b"first")
        b.write(b"second")
    assert target.read_bytes() == b"first", "the writer that finishes last wins, whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_the_directory_is_fsynced_after_the_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []
    target = tmp_path / "config.json"
    monkeypatch.setattr(files, "fsync_dir", lambda d: seen.append((Path(d), target.read_text())))
    atomic_write_text(target, "new")
    assert seen == [(tmp_path, "new")]
    with pytest.raises(ValueError, match="whole files"), atomic_open(target, "a"):
        pass


class _Rank:
    """A Context stand-in for rank r, whose broadcast hands out rank 0's object (recorded by rank 0)."""

    def __init__(self, rank: int, sent: list[object]) -> None:
        self.is_main, self.sent = rank == 0, sent

    def broadcast(self, obj: object) -> object:
        if self.is_main:
            self.sent.append(obj)
        return self.sent[0]


def test_only_rank_0_claims_and_every_rank_raises_its_refusal(tmp_path: Path) -> None:
    run = _used(tmp_path / "run")
    with claim_run_dir_on_main(Context(), run, resume=True) as claimed:
        assert claimed == run and (run / ".lock").read_text().strip() == str(os.getpid())
    sent: list[object] = []
    with pytest.raises(ValueError, match="is not empty"), claim_run_dir_on_main(_Rank(0, sent), run):
        pass
    with pytest.raises(ValueError, match="is not empty"), claim_run_dir_on_main(_Rank(1, sent), run):
        pass
    missing: list[object] = []
    with pytest.raises(FileNotFoundError), claim_run_dir_on_main(_Rank(0, missing), tmp_path / "x", resume=True):
        pass
    with pytest.raises(FileNotFoundError), claim_run_dir_on_main(_Rank(1, missing), tmp_path / "x", resume=True):
        pass
    with claim_run_dir_on_main(_Rank(1, [None]), tmp_path / "other"):
        assert not (tmp_path / "other").exists(), "ranks other than 0 touch nothing"
