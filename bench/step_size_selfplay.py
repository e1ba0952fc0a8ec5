"""Self-play on the CPU with another TCP position step (issue 10's exploration lever), in the real Trainer.

`python bench/step_size_selfplay.py STEP UPDATES` prints Alice's goal validity and Bob's success per 20
updates: 64 mujoco worlds, Alice and Bob 50 steps a turn, one goal an episode, ABC, the gates' small
networks. The trainer is handed a game whose scene has the other `ControlSpec.pos_step`.
"""

from __future__ import annotations

import dataclasses
import sys

import torch

from asp.backends import make_backend
from asp.game import GameConfig, SelfPlayGame
from asp.learn.config import TrainConfig, train_game, train_scene
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPOConfig
from asp.learn.trainer import Trainer


def main(step: float, updates: int) -> None:
    """Train and print one row per 20 updates."""
    torch.set_num_threads(1)
    cfg = dataclasses.replace(
        TrainConfig(), num_envs=64, rollout_steps=16, bptt=16, eval_every=0, progress=False, opponent_share=0.0,
        pool_every=0, game=GameConfig(alice_steps=50, bob_steps_per_object=50, goals_per_episode=1),
        network=NetworkConfig(embed_size=64, hidden_size=64, mlp_layers=1, lstm_size=64),
        ppo=PPOConfig(lr=1e-3, num_minibatches=4))
    spec = train_scene(cfg)
    spec = dataclasses.replace(spec, control=dataclasses.replace(spec.control, pos_step=step))
    torch.manual_seed(cfg.seed)
    sim = make_backend("mujoco", spec, num_envs=cfg.num_envs, seed=cfg.seed)
    trainer = Trainer(cfg, game=SelfPlayGame(sim, train_game(cfg, spec), seed=cfg.seed, lookahead=cfg.rollout_steps))
    valid = episodes = successes = goals = 0.0
    for update in range(1, updates + 1):
        for _ in range(cfg.rollout_steps):
            trainer.collect_step()
        trainer.update()
        m = trainer.game.metrics()
        valid, episodes = valid + m["goal_validity"] * m["episodes"], episodes + m["episodes"]
        successes, goals = successes + m["success_rate"] * m["bob_goals"], goals + m["bob_goals"]
        if update % 20 == 0:
            print(f"step {step} updates {update - 19}-{update}: validity {valid / max(episodes, 1):.3f} "
                  f"bob success {successes / max(goals, 1):.3f} ({goals:.0f} goals)", flush=True)
            valid = episodes = successes = goals = 0.0


if __name__ == "__main__":
    main(float(sys.argv[1]), int(sys.argv[2]))
