"""Issue 10's lever "Bob observing the time left in his turn", on learning gate (a)'s near-block push.

`PYTHONPATH=. python bench/time_left_nearblock.py SEED [--time-left]` trains tests/learn/tasks.py's Bob for 100 PPO updates
(64 mujoco worlds, 30-step timeout, lr 1e-3, as the gate) and prints the sampled success before and after, the
training success and Bob's value explained variance per 20 updates.
"""

from __future__ import annotations

import argparse

import torch

from tests.learn.tasks import NearBlockPush, small_bob, success_rate, train_bob


def main(seed: int, time_left: bool, updates: int) -> None:
    """One run; one line per 20 updates, then the gate's before/after."""
    torch.set_num_threads(1)
    task = NearBlockPush(64, seed=seed, time_left=time_left)
    bob = small_bob(seed=seed, time_left=time_left)
    before = success_rate(task, bob)
    history: list[dict[str, float]] = []
    rates = train_bob(task, bob, updates=updates, seed=seed, history=history)
    for i in range(0, updates, 20):
        ev = sum(h["explained_variance"] for h in history[i:i + 20]) / len(history[i:i + 20])
        print(f"time_left={time_left} seed {seed} updates {i + 1}-{i + 20}: training success "
              f"{sum(rates[i:i + 20]) / len(rates[i:i + 20]):.3f} explained variance {ev:.3f}", flush=True)
    print(f"time_left={time_left} seed {seed}: sampled success before {before:.3f} after {success_rate(task, bob):.3f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seed", type=int)
    parser.add_argument("--time-left", action="store_true")
    parser.add_argument("--updates", type=int, default=100)
    args = parser.parse_args()
    main(args.seed, args.time_left, args.updates)
