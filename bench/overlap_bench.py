"""Issue 11: does the learner's update, on a thread and a CUDA stream of its own (as `--async-update` runs it), go
beside the next rollout's collection on one card, or do the two take turns?

`PYTHONPATH=. python bench/overlap_bench.py [--backend warp --device cuda --num-envs 16384] [--agents FILE]
[--warmup 12] [--reps 3]` trains blocks1 for `warmup` updates (so that turns end in their waves, and the kept update
holds about a rollout's steps, as a steady run's does: after 3 it held a ninth of them, session 21), keeps one update's
storages (both roles, Bob's ABC demos) and copies of both agents with their own Adam, then times, `reps` times
each: a rollout's collection alone, the copies' update on the kept storages alone, and the two at once (the run's
own state never meets the copies). It prints the medians and the overlap, (collection + update) / both at once:
1.0 means they take turns, 2.0 that the shorter one is hidden entirely.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import statistics
import time
from collections.abc import Callable

import torch

from asp.learn.config import preset
from asp.learn.ppo import PPO
from asp.learn.trainer import Trainer, _Background, _flatten_lstms, _learn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="mujoco")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--agents", default="", help="start from these agents (asp export --with-alice)")
    parser.add_argument("--warmup", type=int, default=12)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    blocks1 = preset("blocks1")
    cfg = dataclasses.replace(blocks1, backend=args.backend, device=args.device, num_envs=args.num_envs,
                              init_from=args.agents, eval_every=0, progress=False)
    trainer = Trainer(cfg)
    cuda = trainer.device.type == "cuda"

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize()

    collect = trainer.collect_rollout

    for _ in range(args.warmup):
        collect()
        trainer.update()
    collect()
    learner = _learner(trainer)
    trainer.update()  # the counters, opponents and prefetch after the update the copies took

    def timed(work: Callable[[], object], then_update: bool) -> float:
        sync()
        start = time.perf_counter()
        work()
        sync()
        seconds = time.perf_counter() - start
        if then_update:
            trainer.update()
        return seconds

    def both() -> None:
        """The trainer's own way (`--async-update`): the update on its thread and stream, a rollout meanwhile."""
        update = _Background(learner, trainer.device)
        collect()
        update.join()

    rows: dict[str, list[float]] = {"collection": [], "update": [], "both": []}
    learner()  # the copies' Adam state is made on its first step
    for _ in range(args.reps):
        rows["collection"].append(timed(collect, then_update=True))
        rows["update"].append(timed(learner, then_update=False))
        rows["both"].append(timed(both, then_update=True))
    med = {k: statistics.median(v) for k, v in rows.items()}
    steps = cfg.rollout_steps * cfg.num_envs
    print(f"{args.backend} on {trainer.device}, {cfg.num_envs} worlds, {cfg.rollout_steps}-step rollouts "
          f"({steps} env steps), medians of {args.reps}:")
    for k, v in rows.items():
        print(f"  {k:<10} {med[k]:7.3f} s   (each: {', '.join(f'{s:.3f}' for s in v)})")
    print(f"  overlap (collection + update) / both: {(med['collection'] + med['update']) / med['both']:.2f}; "
          f"end to end {steps / (med['collection'] + med['update']):,.0f} env steps/s taking turns, "
          f"{steps / med['both']:,.0f} at once")


def _learner(trainer: Trainer) -> Callable[[], list[dict[str, float]]]:
    """This rollout's update as the trainer prepares it (its storages and demos, the buffers moved past them), run by
    copies of the agents, each with its own Adam, repeatably; it prints what the update holds."""
    jobs = [job._replace(ppo=PPO(copy.deepcopy(job.ppo.agent), job.ppo.config)) for job in trainer._prepare_update()[0]]
    for job in jobs:
        _flatten_lstms(job.ppo.agent)  # as the trainer's own copies: else cuDNN compacts the weights at every call
    if not jobs:
        raise SystemExit("no turn ended in the kept rollout, so there is no update to time: give more --num-envs or --warmup")

    def learn() -> list[dict[str, float]]:
        for job in jobs:
            if job.demos is not None:
                job.demos.logp = None  # recorded afresh, as each update's new demos are
        return _learn(jobs)

    rollout = trainer.cfg.rollout_steps * trainer.cfg.num_envs
    print("the update: " + "; ".join(
        f"{('Alice', 'Bob')[job.role]} {job.steps} steps, {job.batches} minibatches an epoch"
        + (f", {job.demos.actions.shape[1]} demos" if job.demos is not None else "") for job in jobs)
        + f" ({sum(job.steps for job in jobs) / rollout:.2f} of the rollout's {rollout} env steps; a steady run's"
          " update holds about all: give more --warmup where it holds much less)")
    return learn


if __name__ == "__main__":
    main()
