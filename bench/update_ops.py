"""The torch ops of one training update that launch a kernel: inside the Adam steps (what --ppo.cuda-graphs replays
as one graph a step) and outside them (not graphed), by the function that ran them.

    MUJOCO_GL=egl PYTHONPATH=. python bench/update_ops.py [--num-envs 256] [--minibatch-steps 256] [--warmup 4]

Preset blocks1's training on the mujoco backend (CPU): --warmup untimed updates, then one more rollout and the
counted update. On a GPU each such op outside a graph costs the host a launch.
"""

from __future__ import annotations

import argparse
import dataclasses

from game_ops import OpCounter

from asp.learn.config import preset
from asp.learn.ppo import PPO
from asp.learn.trainer import Trainer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--minibatch-steps", type=int, default=256)
    ap.add_argument("--warmup", type=int, default=4)
    args = ap.parse_args()
    base = preset("blocks1")
    trainer = Trainer(dataclasses.replace(base, backend="mujoco", device="cpu", num_envs=args.num_envs, eval_every=0,
                                          progress=False, checkpoint_every=0,
                                          ppo=dataclasses.replace(base.ppo, minibatch_steps=args.minibatch_steps)))
    trainer.start_episodes()
    for _ in range(args.warmup):
        trainer.rollout_and_update()
    trainer.collect_rollout()
    counter = OpCounter()
    counter.labels.stack = ["Trainer.update (its own ops)"]
    counter.label(PPO, "_adam_step", "PPO._adam_step")
    counter.label(PPO, "update", "PPO.update (its own ops)")
    for name in ("_prepare_update", "_finish_update"):
        counter.label(trainer, name, f"Trainer.{name}")
    with counter:
        metrics = trainer.update()
    steps = {k: v for k, v in metrics.items() if k.endswith("adam_steps")}
    counter.report(f"mujoco, {args.num_envs} worlds, update {args.warmup + 1}, Adam steps {steps}: kernel-launching "
                   "torch ops")


if __name__ == "__main__":
    main()
