"""The hybrid policy's collection step with its CNNs on the acting rows alone against whole groups (issue 14).

PYTHONPATH=. python bench/hybrid_collect.py [--num-envs 32] [--size 64] [--steps 24] [--repeats 2]
Trainer.acting_rows_only on and off, alternately; prints the collection step's wall time and the time and rows
of the CNN passes in it (Alice's and Bob's, current and past).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from asp.learn.config import preset
from asp.learn.trainer import Trainer


def timed_cnn(trainer: Trainer) -> list[float]:
    """Wrap every acting network's embed_images; the list returned sums [seconds, rows]."""
    spent = [0.0, 0.0]
    for agent in (*trainer.agents.values(), *trainer.past.values()):
        embed = agent.embed_images

        def timed(obs: dict[str, torch.Tensor], embed=embed) -> torch.Tensor:  # noqa: ANN001
            t0 = time.perf_counter()
            out = embed(obs)
            spent[0] += time.perf_counter() - t0
            spent[1] += obs["front"].shape[0]
            return out

        agent.embed_images = timed
    return spent


def main() -> None:
    """Time both ways on the smoke preset's mujoco game with the hybrid networks."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    cfg = dataclasses.replace(preset("smoke"), backend="mujoco", num_envs=args.num_envs, vision=True,
                              image_size=(args.size, args.size), progress=False, eval_every=0)
    for alone in (True, False) * args.repeats:
        trainer = Trainer(cfg)
        trainer.acting_rows_only = {r: alone for r in trainer.acting_rows_only}
        spent = timed_cnn(trainer)
        for _ in range(4):  # warm-up: first renders and kernels
            trainer.collect_step()
        spent[:] = [0.0, 0.0]
        t0 = time.perf_counter()
        for _ in range(args.steps):
            trainer.collect_step()
        wall = (time.perf_counter() - t0) / args.steps
        print(f"{'acting rows only' if alone else 'whole groups':>16}: {wall * 1e3:.0f} ms a collection step, "
              f"CNN {spent[0] / args.steps * 1e3:.0f} ms over {spent[1] / args.steps:.0f} rows")
        trainer.game.sim.close()


if __name__ == "__main__":
    main()
