"""The hybrid policy's collection step, each of its two savings on and off (issue 14).

PYTHONPATH=. python bench/hybrid_collect.py [--compare acting-rows|goal-cache] [--num-envs 32] [--size 64]
    [--steps 24] [--repeats 2]
acting-rows: the CNNs on the acting rows alone against whole groups (Trainer.acting_rows_only); goal-cache: Bob's goal
image encoded once a goal against at every step (Trainer.goal_cache). The two ways alternately; prints the collection
step's wall time and the time and images of the CNN passes in it (Alice's and Bob's, current and past).
With --valid-goals every Alice turn ends in a valid goal (the block moved to a free spot on her last step, as in the
trainer tests), so Bob plays about half of the steps, as against a trained Alice (validity 0.98 in session 19's run).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from asp.learn.config import preset
from asp.learn.trainer import Trainer
from asp.learn.vision import EMBEDDING_SUFFIX


def timed_cnn(trainer: Trainer) -> list[float]:
    """Wrap every acting network's embed_images and embed_camera; the list returned sums [seconds, images]."""
    spent = [0.0, 0.0]
    for agent in (*trainer.agents.values(), *trainer.past.values()):
        for name in ("embed_images", "embed_camera"):
            embed = getattr(agent, name)

            def timed(obs: dict[str, torch.Tensor] | torch.Tensor, embed=embed,  # noqa: ANN001
                      cameras=agent.cameras) -> torch.Tensor:
                t0 = time.perf_counter()
                out = embed(obs)
                spent[0] += time.perf_counter() - t0
                if isinstance(obs, torch.Tensor):
                    spent[1] += obs.shape[0]
                else:
                    spent[1] += obs["front"].shape[0] * sum(c + EMBEDDING_SUFFIX not in obs for c in cameras)
                return out

            setattr(agent, name, timed)
    return spent


def main() -> None:
    """Time both ways on the smoke preset's mujoco game with the hybrid networks."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--compare", choices=("acting-rows", "goal-cache"), default="acting-rows")
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--valid-goals", action="store_true")
    p.add_argument("--warmup", type=int, default=4, help="untimed collection steps first")
    args = p.parse_args()
    cfg = dataclasses.replace(preset("smoke"), backend="mujoco", num_envs=args.num_envs, vision=True,
                              image_size=(args.size, args.size), progress=False, eval_every=0)
    names = {"acting-rows": ("acting rows only", "whole groups"), "goal-cache": ("goal once a goal", "goal every step")}
    for on in (True, False) * args.repeats:
        trainer = Trainer(cfg)
        if args.compare == "acting-rows":
            trainer.acting_rows_only = {r: on for r in trainer.acting_rows_only}
        else:
            trainer.goal_cache = on
        if args.valid_goals:
            from tests.learn.test_trainer import teleporting_alice

            teleporting_alice(trainer, spots=3)
        spent = timed_cnn(trainer)
        for _ in range(args.warmup):  # first renders and kernels (and with --valid-goals, Bob's first turns)
            trainer.collect_step()
        spent[:] = [0.0, 0.0]
        t0 = time.perf_counter()
        for _ in range(args.steps):
            trainer.collect_step()
        wall = (time.perf_counter() - t0) / args.steps
        print(f"{names[args.compare][0 if on else 1]:>16}: {wall * 1e3:.0f} ms a collection step, "
              f"CNN {spent[0] / args.steps * 1e3:.0f} ms over {spent[1] / args.steps:.0f} images")
        trainer.game.sim.close()


if __name__ == "__main__":
    main()
