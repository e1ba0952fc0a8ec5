"""`asp bench --selfplay`: every rate, the ratios and a phase table from one small mujoco run."""

from __future__ import annotations

import pytest

from asp.bench import PHASES, BenchConfig, bench_selfplay
from asp.cli import main
from asp.learn.trainer import Trainer


def test_selfplay_bench_rates_ratios_and_phases() -> None:
    rates, phases = bench_selfplay(BenchConfig(backend="mujoco", num_envs="2", steps=3, selfplay=True,
                                               preset="smoke", updates=1))
    (row,) = rates
    for key in ("backend", "game", "collect", "train"):
        assert row[f"{key}_steps_per_s"] > 0
    assert row["game/backend"] == pytest.approx(row["game_steps_per_s"] / row["backend_steps_per_s"])
    assert [p["run"] for p in phases] == ["game+backend", "training"]
    game, train = phases
    assert game["physics_ms"] > 0 and game["policy_ms"] == 0 and game["update_ms"] == 0
    assert all(train[f"{p}_ms"] > 0 for p in ("physics", "game", "policy", "storage", "update"))
    assert sum(train[f"{p}_%"] for p in PHASES) == pytest.approx(100)


def test_cli_prints_both_tables(capsys: pytest.CaptureFixture[str]) -> None:
    main(["bench", "--selfplay", "--backend", "mujoco", "--num-envs", "2", "--steps", "2", "--preset", "smoke",
          "--updates", "1"])
    out = capsys.readouterr().out
    assert "train/backend" in out and "policy_ms" in out


def test_selfplay_bench_times_training_with_the_update_beside_the_collection(monkeypatch: pytest.MonkeyPatch) -> None:
    """--async-update: the phases are the collecting thread's, whose update is its wait for the update thread."""
    started = []
    start = Trainer.start_update
    monkeypatch.setattr(Trainer, "start_update", lambda self: started.append(1) or start(self))
    rates, phases = bench_selfplay(BenchConfig(backend="mujoco", num_envs="2", steps=3, selfplay=True,
                                               preset="smoke", updates=2, warmup_updates=2,
                                               async_update=True))
    assert len(started) == 4  # the two warm-up updates and the two timed ones, each beside a collection
    train = phases[1]
    assert rates[0]["train_steps_per_s"] > 0 and train["physics_ms"] > 0 and train["update_ms"] >= 0
    assert sum(train[f"{p}_%"] for p in PHASES) == pytest.approx(100)


def test_selfplay_bench_refuses_no_timed_update() -> None:
    with pytest.raises(ValueError, match="--updates must be >= 1"):
        bench_selfplay(BenchConfig(backend="mujoco", num_envs="2", selfplay=True, preset="smoke", updates=0))
