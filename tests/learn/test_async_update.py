"""--async-update: the update beside the next rollout's collection trains as the plain update does, the collection
acts with the weights from before it, and a run resumes exactly."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from asp.learn.checkpoint import load_checkpoint
from asp.learn.trainer import Trainer, train
from asp.learn.validation import train_config_problems
from tests.learn.test_trainer import teleporting_alice, tiny_config


def _weights(trainer: Trainer, which: str) -> dict[int, dict[str, torch.Tensor]]:
    return {r: {k: v.clone() for k, v in a.state_dict().items()} for r, a in getattr(trainer, which).items()}


def _same(a: dict[int, dict[str, torch.Tensor]], b: dict[int, dict[str, torch.Tensor]], exact: bool = True) -> bool:
    close = torch.equal if exact else lambda x, y: torch.allclose(x.float(), y.float(), rtol=1e-5, atol=1e-6)
    return all(close(a[r][k], b[r][k]) for r in a for k in a[r])


def _untimed(row: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in row.items() if "time" not in k and "per_s" not in k}


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="the update's own CUDA stream needs a GPU"))])
def test_an_update_beside_the_collection_trains_as_the_plain_one_while_collection_acts_with_the_old_weights(
        device: str) -> None:
    engine = {"backend": "warp", "device": "cuda"} if device == "cuda" else {}
    plain, beside = Trainer(tiny_config(**engine)), Trainer(tiny_config(async_update=True, **engine))
    exact = device == "cpu"  # cuDNN's and the index kernels' sums may differ in their last bits between two runs
    for trainer in (plain, beside):
        teleporting_alice(trainer)  # valid goals, so that Bob plays and trains too
        trainer.collect_rollout()
    start = _weights(beside, "actors")
    plain_row = plain.update()
    beside.start_update()
    beside.collect_rollout()  # the next rollout, while the update runs on its own thread
    assert _same(_weights(beside, "actors"), start), "collection acted with weights the update had changed"
    row = beside.finish_update()
    assert beside.update_count == plain.update_count == 1
    assert row["alice/adam_steps"] == plain_row["alice/adam_steps"] and row["bob/adam_steps"] > 0
    assert _same(_weights(beside, "agents"), _weights(plain, "agents"), exact), "the update beside is not the plain one"
    assert not _same(_weights(beside, "agents"), start)
    assert _same(_weights(beside, "actors"), _weights(beside, "agents")), "collection goes on with the new weights"


def test_an_async_run_resumes_exactly(tmp_path: Path) -> None:
    # 24 env steps a rollout; a fresh start (and each checkpoint) collects two rollouts before its first update
    whole, parted = tmp_path / "whole", tmp_path / "parted"
    train(tiny_config(async_update=True, run_dir=str(whole), total_env_steps=120, checkpoint_every=2))
    train(tiny_config(async_update=True, run_dir=str(parted), total_env_steps=72, checkpoint_every=2))
    train(tiny_config(async_update=True, resume=str(parted), total_env_steps=120, checkpoint_every=2))
    rows = {run: [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
            for run in (whole, parted)}
    assert [r["update"] for r in rows[whole]] == [r["update"] for r in rows[parted]] == [1, 2, 3]
    assert [r["env_steps"] for r in rows[whole]] == [48, 72, 120]
    for a, b in zip(rows[whole], rows[parted], strict=True):
        assert _untimed(a) == _untimed(b)
    a, b = load_checkpoint(whole), load_checkpoint(parted)
    for role in (0, 1):
        for name, value in a["ppo"][role]["agent"].items():
            assert torch.equal(value, b["ppo"][role]["agent"][name]), f"role {role} {name} differs after resume"
    plain = tmp_path / "plain"  # a plain run may go on with the update beside its collection
    train(tiny_config(run_dir=str(plain), total_env_steps=48))
    train(tiny_config(resume=str(plain), async_update=True, total_env_steps=96))
    assert load_checkpoint(plain)["config"]["async_update"]


def test_async_update_is_for_one_process() -> None:
    assert any("--async-update" in p for p in train_config_problems(tiny_config(async_update=True, distributed=True)))
    assert not any("--async-update" in p for p in train_config_problems(tiny_config(async_update=True)))
