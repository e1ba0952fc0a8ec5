"""Training over two torchrun processes (gloo on the CPU; on a GPU where there is one): ranks stay bit-identical, a
dead rank ends the job."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from asp.learn.checkpoint import load_checkpoint
from asp.learn.distributed import DIGEST_ENV, FAIL_ENV, cuda_placement
from asp.learn.trainer import train
from tests.learn.test_trainer import tiny_config

ROOT = Path(__file__).resolve().parents[2]
UPDATES = 5
STEPS_PER_UPDATE = 2 * 2 * 12
"""ranks x worlds per rank x rollout steps"""
TINY = ["--backend", "mujoco", "--preset", "smoke", "--num-envs", "2", "--rollout-steps", "12", "--bptt", "4",
        "--game.alice-steps", "4", "--game.bob-steps-per-object", "3", "--game.goals-per-episode", "2", "--eval-every", "0",
        "--opponent-share", "0", "--pool-every", "1", "--checkpoint-every", "1", "--network.embed-size", "16",
        "--network.hidden-size", "16", "--network.mlp-layers", "1", "--network.lstm-size", "8",
        "--total-env-steps", str(UPDATES * STEPS_PER_UPDATE)]


def _torchrun(*args: str, timeout: float = 120, **env: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", *args]
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))  # the GPU machine's packages
    full_env = {**os.environ, "PYTHONPATH": path, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), DIGEST_ENV: "1",
                **env}
    return subprocess.run(cmd, env=full_env, capture_output=True, text=True, timeout=timeout)


def _train(run: Path, *extra: str, **env: str) -> subprocess.CompletedProcess[str]:
    return _torchrun("-m", "asp", "train", "--distributed", "--no-progress", "--run-dir", str(run), *TINY, *extra,
                     **env)


def _digests(run: Path, rank: int) -> dict[int, str]:
    lines = (run / "digests" / f"rank{rank}.txt").read_text().split("\n")
    return {int(u): h for u, h in (line.split() for line in lines if line)}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted two-rank run of UPDATES updates, checkpointing after each."""
    run = tmp_path_factory.mktemp("distributed") / "reference"
    done = _train(run)
    assert done.returncode == 0, done.stderr
    return run


def test_both_ranks_hold_identical_weights_and_normalizers_after_every_update(reference: Path) -> None:
    digests = _digests(reference, 0)
    assert list(digests) == list(range(1, UPDATES + 1))
    assert _digests(reference, 1) == digests
    assert len(set(digests.values())) == UPDATES, "every update changes the weights"
    rows = [json.loads(line) for line in (reference / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [STEPS_PER_UPDATE * (u + 1) for u in range(UPDATES)]
    state = load_checkpoint(reference / "checkpoint.pt")
    assert len(state["ranks"]) == 2 and state["ranks"][0]["world_rng"] != state["ranks"][1]["world_rng"]
    count = state["ppo"][0]["agent"]["policy.robot_norm.count"].item()
    assert count > sum(r["alice/steps"] for r in rows), "the normalizers count both ranks' steps"


def test_a_dead_rank_ends_the_job_and_the_run_resumes_exactly(tmp_path: Path, reference: Path) -> None:
    run = tmp_path / "run"
    start = time.perf_counter()
    failed = _train(run, **{FAIL_ENV: "1:3"})
    assert failed.returncode != 0 and time.perf_counter() - start < 120
    assert "rank 1 of 2 failed: RuntimeError: ASP_DIST_FAIL_AT: rank 1 fails at update 3 on purpose" in failed.stderr
    assert load_checkpoint(run / "checkpoint.pt")["update_count"] == 2
    resumed = _torchrun("-m", "asp", "train", "--distributed", "--no-progress", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    assert _digests(run, 0) == _digests(run, 1) == _digests(reference, 0)


@pytest.mark.parametrize("minibatch_steps", [0, 4])
def test_ranks_stay_in_step_when_only_rank_0_has_bob_steps_and_demos(tmp_path: Path, minibatch_steps: int) -> None:
    """With minibatch_steps, rank 0's Bob steps ask for several Adam steps and rank 1's none: both take rank 0's."""
    out = tmp_path / "log.json"
    done = _torchrun("-m", "tests.learn.dist_worker", str(out), "3", str(minibatch_steps))
    assert done.returncode == 0, done.stderr
    for update in json.loads(out.read_text()):
        rank0, rank1 = update
        assert rank0["digest"] == rank1["digest"]
        assert rank0["row"]["bob/steps"] > 0 and rank0["row"]["bob/demos"] > 0 and "bob/abc_loss" in rank0["row"]
        assert "bob/steps" not in rank1["row"] and rank1["row"]["bob/demos"] == 0
        if minibatch_steps:
            expected = 3 * -(-int(rank0["row"]["bob/steps"]) // minibatch_steps)  # epochs x ceil(steps / minibatch)
            assert rank0["row"]["bob/adam_steps"] == expected > 3


def test_distributed_outside_torchrun_says_how_to_launch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(RuntimeError, match="torchrun --nproc-per-node"):
        train(tiny_config(distributed=True, run_dir=str(tmp_path / "run")))


def test_ranks_beyond_the_gpus_share_them_over_gloo() -> None:
    assert [cuda_placement(r, 2, 2) for r in range(2)] == [(0, "nccl"), (1, "nccl")]
    assert [cuda_placement(r, 4, 2) for r in range(4)] == [(0, "gloo"), (1, "gloo"), (0, "gloo"), (1, "gloo")]
    assert cuda_placement(1, 2, 1) == (0, "gloo")
    with pytest.raises(RuntimeError, match="sees no GPU"):
        cuda_placement(0, 1, 0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU: two ranks of a warp run on cuda")
def test_two_ranks_train_in_step_on_cuda(tmp_path: Path) -> None:
    """Where the two ranks share one GPU this is the gloo path of cuda_placement, with several GPUs NCCL's."""
    run = tmp_path / "cuda"
    tiny = [a if a != "mujoco" else "warp" for a in TINY]
    done = _torchrun("-m", "asp", "train", "--distributed", "--no-progress", "--run-dir", str(run), *tiny,
                     "--device", "cuda", timeout=600, MUJOCO_GL="disable")
    assert done.returncode == 0, done.stderr
    assert _digests(run, 0) == _digests(run, 1) and len(_digests(run, 0)) == UPDATES
