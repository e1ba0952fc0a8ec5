"""Where a self-play step's backend time goes: each backend call the game makes, timed alone between device
synchronisations, then the GPU kernels that took longest (torch profiler).

    PYTHONPATH=. python bench/selfplay_calls.py --num-envs 4096 --backend warp

Found the sorting accumulate in the warp backend's contacts (issue 11, docs/benchmarks.md); the synchronisations
make each call's share exact but the whole slower than a real step.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch
from torch.profiler import ProfilerActivity, profile

from asp.actions import bins_to_actions, random_bins
from asp.learn.config import preset
from asp.learn.trainer import Trainer

CALLS = ("step", "get_state", "set_state_where", "contacts", "tcp_pose", "faults", "fault_kinds")


def main() -> None:
    """Random players on preset blocks1's game: ms a step per backend call, then the top kernels."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=4096)
    ap.add_argument("--backend", default="warp")
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()
    cfg = dataclasses.replace(preset("blocks1"), backend=args.backend, num_envs=args.num_envs, eval_every=0,
                              progress=False)
    trainer = Trainer(cfg)
    sim, game, dev = trainer.sim, trainer.game, trainer.device
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    spent = dict.fromkeys(CALLS, 0.0)
    calls = dict.fromkeys(CALLS, 0)
    def timer(name: str) -> object:
        fn = getattr(sim, name)

        def timed(*a: object, **k: object) -> object:
            sync()
            t0 = time.perf_counter()
            out = fn(*a, **k)
            sync()
            spent[name] += time.perf_counter() - t0
            calls[name] += 1
            return out
        return timed

    for name in CALLS:
        setattr(sim, name, timer(name))
    trainer.start_episodes()
    bins = random_bins((args.steps + 10, args.num_envs), torch.Generator().manual_seed(0)).to(dev)

    def play(rows: torch.Tensor) -> None:
        for b in rows:
            game.observe()
            game.step(bins_to_actions(b))

    play(bins[:5])
    for name in CALLS:
        spent[name], calls[name] = 0.0, 0
    sync()
    t0 = time.perf_counter()
    play(bins[5:5 + args.steps])
    sync()
    n = args.steps
    print(f"{args.backend}, {args.num_envs} worlds: {1e3 * (time.perf_counter() - t0) / n:.1f} ms a game step")
    for name in CALLS:
        print(f"  {name:16s} {calls[name] / n:.1f} calls, {1e3 * spent[name] / n:7.2f} ms a step")
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if dev.type == "cuda" else [])
    with profile(activities=activities) as prof:
        play(bins[5 + args.steps:])
        sync()
    key = "cuda_time_total" if dev.type == "cuda" else "cpu_time_total"
    print(prof.key_averages().table(sort_by=key, row_limit=12, max_name_column_width=60))


if __name__ == "__main__":
    main()
