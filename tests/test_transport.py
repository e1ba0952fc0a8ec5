"""A run's checkpoint across device sessions: split, sent back over two calls, carried in over two, joined exactly."""

from __future__ import annotations

import hashlib
import os
import subprocess
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
MIB = 1024 * 1024


def _sh(script: str, *args: str | Path, cwd: Path, check: bool = True, **env: str) -> subprocess.CompletedProcess[str]:
    """One of bench/'s transport scripts, with the device's limits scaled down by env."""
    done = subprocess.run(["bash", str(BENCH / script), *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=60)
    assert not check or done.returncode == 0, done.stderr
    return done


@pytest.fixture
def sent_back(tmp_path: Path) -> tuple[Path, bytes, list[Path]]:
    """A 5.25 MiB checkpoint split into 1 MiB parts and sent back through two calls that return 5 MiB each."""
    run = tmp_path / "runs" / "abc"
    run.mkdir(parents=True)
    ckpt = os.urandom(5 * MIB + MIB // 4)
    (run / "checkpoint.pt").write_bytes(ckpt)
    (run / "config.json").write_text('{"preset": "blocks1"}')
    (run / "metrics.jsonl").write_text('{"update": 7}\n')
    src = tmp_path / "src"
    dest = src / "abc"
    dest.mkdir(parents=True)
    (dest / "bob-u7.pt").write_bytes(os.urandom(MIB // 2))
    for name in ("config.json", "metrics.jsonl"):
        (dest / name).write_text((run / name).read_text())
    _sh("gpu_split.sh", run, dest, cwd=tmp_path, PART_MIB="1")
    outs = []
    for k in (1, 2):
        out = tmp_path / f"out{k}"
        out.mkdir()
        done = _sh("gpu_pack.sh", src, cwd=tmp_path, OUT=str(out), OUT_MIB="5", REST_MIB="1")
        assert ("files left" in done.stderr) == (k == 1)
        assert sum(f.stat().st_size for f in out.iterdir()) <= 5 * MIB
        outs.append(out)
    return tmp_path, ckpt, outs


def test_a_checkpoint_comes_back_in_two_calls_and_joins_exactly(sent_back: tuple[Path, bytes, list[Path]]) -> None:
    work, ckpt, outs = sent_back
    parts = sorted(f.name for out in outs for f in out.glob("abc-ckpt.part*"))
    assert parts == [f"abc-ckpt.part{i:02d}" for i in range(6)]
    assert (outs[0] / "abc-bob-u7.pt").exists()
    printed = _sh("gpu_carry.sh", "abc", *outs, cwd=work, CARRY_MIB="2").stdout
    carried = sorted(work.glob(".gpu/run[0-9]*"))
    assert len(carried) == 3 and printed.count("gpu_stash.sh") == 3
    assert all(sum(f.stat().st_size for f in d.rglob("ckpt.part*")) <= 2 * MIB for d in carried)
    stash = work / "stash"
    for d in carried:
        _sh("gpu_stash.sh", d, cwd=work, CARRIED=str(stash))
    joined = work / "resumed" / "abc"
    _sh("gpu_join.sh", "abc", joined, cwd=work, CARRIED=str(stash))
    assert hashlib.sha256((joined / "checkpoint.pt").read_bytes()).digest() == hashlib.sha256(ckpt).digest()
    assert (joined / "metrics.jsonl").read_text() == '{"update": 7}\n'


def test_a_missing_part_stops_the_carry_and_the_join(sent_back: tuple[Path, bytes, list[Path]]) -> None:
    work, _, outs = sent_back
    (outs[1] / "abc-ckpt.part04").unlink()
    assert _sh("gpu_carry.sh", "abc", *outs, cwd=work, check=False).returncode == 3
    stash = work / "stash" / "abc"
    stash.mkdir(parents=True)
    for out in outs:
        for f in out.glob("abc-ckpt.part*"):
            (stash / f.name.removeprefix("abc-")).write_bytes(f.read_bytes())
    subprocess.run(["tar", "-xzf", str(outs[1] / "rest.tgz"), "-C", str(work / "stash")], check=True)
    joined = work / "resumed" / "abc"
    assert _sh("gpu_join.sh", "abc", joined, cwd=work, check=False, CARRIED=str(work / "stash")).returncode == 4
    assert not joined.exists()


def test_a_bundle_comes_back_in_parts_of_the_limit_and_lays_out_the_tree_again(tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / "run").mkdir(parents=True)
    agents = os.urandom(2 * MIB + MIB // 2)
    (out / "run" / "bob-u7.pt").write_bytes(agents)
    (out / "gpu.txt").write_text("H100\n")
    _sh("gpu_bundle.sh", "call1", cwd=tmp_path, OUT=str(out), PART_MIB="1")
    parts = sorted(out.iterdir())
    assert [p.name for p in parts] == [f"call1.tar.part{i}" for i in range(3)]
    assert all(p.stat().st_size <= MIB for p in parts)
    dest = tmp_path / "dest"
    dest.mkdir()
    subprocess.run(f"cat {out}/call1.tar.part* | tar -x -C {dest}", shell=True, check=True)
    assert (dest / "run" / "bob-u7.pt").read_bytes() == agents and (dest / "gpu.txt").read_text() == "H100\n"
    assert _sh("gpu_bundle.sh", "again", cwd=tmp_path, check=False, OUT=str(out), PART_MIB="1",
               OUT_FILES="2").returncode == 3


def test_a_bundle_if_large_leaves_small_files_alone_and_bundles_where_one_is_over_the_limit(tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / "run").mkdir(parents=True)
    (out / "run" / "metrics.jsonl").write_bytes(os.urandom(MIB // 2))
    _sh("gpu_bundle.sh", "--if-large", "tag", cwd=tmp_path, OUT=str(out), LARGE_MIB="1", PART_MIB="1")
    assert sorted(p.name for p in out.rglob("*")) == ["metrics.jsonl", "run"], "nothing over the limit: as it was"
    agents = os.urandom(MIB + MIB // 4)
    (out / "run" / "agents-u3.pt").write_bytes(agents)
    _sh("gpu_bundle.sh", "--if-large", "tag", cwd=tmp_path, OUT=str(out), LARGE_MIB="1", PART_MIB="1")
    assert sorted(p.name for p in out.iterdir()) == ["tag.tar.part0", "tag.tar.part1"]
    dest = tmp_path / "dest"
    dest.mkdir()
    subprocess.run(f"cat {out}/tag.tar.part* | tar -x -C {dest}", shell=True, check=True)
    assert (dest / "run" / "agents-u3.pt").read_bytes() == agents
