"""What --async-update's policy lag does to learning, on the CPU: gate (c) of tests/learn/test_learning_gates.py
(Alice learns to set valid goals in the real self-play trainer, 160 updates of 64 mujoco worlds) run plainly and with
the update beside the collection, for each seed given.

`MUJOCO_GL=egl PYTHONPATH=. python bench/async_gate_c.py [SEED ...]` prints Alice's goal validity per 20 updates and
the wall time of each run.
"""

from __future__ import annotations

import dataclasses
import sys
import time

from asp.game.game import GameConfig
from asp.learn.config import TrainConfig
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPOConfig
from asp.learn.trainer import Trainer


def validity_windows(async_update: bool, seed: int, updates: int = 160, window: int = 20) -> list[float]:
    """Gate (c)'s run (its config, another seed where given); Alice's validity over each `window` updates."""
    cfg = dataclasses.replace(
        TrainConfig(), num_envs=64, rollout_steps=16, bptt=16, seed=seed, async_update=async_update,
        game=GameConfig(alice_steps=50, bob_steps_per_object=5, goals_per_episode=1), eval_every=0, progress=False,
        opponent_share=0.0, pool_every=0, abc=False,
        network=NetworkConfig(embed_size=64, hidden_size=64, mlp_layers=1, lstm_size=64),
        ppo=PPOConfig(lr=1e-3, num_minibatches=4))
    trainer = Trainer(cfg)

    def collect() -> None:
        for _ in range(cfg.rollout_steps):
            trainer.collect_step()

    if async_update:
        collect()
    valid = turns = 0.0
    windows = []
    for update in range(1, updates + 1):
        if async_update:
            trainer.start_update()
            collect()
            trainer.finish_update()
        else:
            collect()
            trainer.update()
        m = trainer.game.metrics()
        valid, turns = valid + m["goal_validity"] * m["episodes"], turns + m["episodes"]
        if update % window == 0:
            windows.append(valid / max(turns, 1.0))
            valid = turns = 0.0
    return windows


def main() -> None:
    for seed in map(int, sys.argv[1:] or ["0"]):
        for async_update in (False, True):
            start = time.perf_counter()
            windows = validity_windows(async_update, seed)
            print(f"seed {seed}, {'--async-update' if async_update else 'plain'}: "
                  f"{', '.join(f'{w:.3f}' for w in windows)} ({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
