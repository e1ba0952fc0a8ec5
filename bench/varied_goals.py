"""Issue 10: where PPO stops climbing as gate (a)'s goals get more like a random Alice's (bench/goal_shapes.py).

`PYTHONPATH=. python bench/varied_goals.py SPREAD REACH_LOW REACH_HIGH TURN [--seed S] [--updates U] [--worlds W]
[--ent-coef C] [--epochs E] [--gamma G] [--timeout T] [--from-home]`
trains tests/learn/tasks.py's near-block Bob (W mujoco worlds, default 64; T-step turns, default 30; the TCP beside
the block, or with --from-home at the home pose; lr 1e-3, as the gate) on goals drawn up to SPREAD rad off the push
line, REACH_LOW..REACH_HIGH m from the block, turned up to TURN rad, and prints the training success per 20 updates
and the sampled success before and after.
"""

from __future__ import annotations

import argparse

import torch

from tests.learn.tasks import NearBlockPush, small_bob, success_rate, train_bob


def main(spread: float, reach: tuple[float, float], turn: float, seed: int, updates: int, worlds: int,
         ent_coef: float, epochs: int, gamma: float, timeout: int, from_home: bool) -> None:
    """One run; one line per 20 updates, then before/after."""
    torch.set_num_threads(1)
    task = NearBlockPush(worlds, seed=seed, spread=spread, reach=reach, turn=turn, timeout=timeout,
                         from_home=from_home)
    bob = small_bob(seed=seed)
    before = success_rate(task, bob)
    rates = train_bob(task, bob, updates=updates, seed=seed, ent_coef=ent_coef,
                      update_epochs=epochs, gamma=gamma)
    tag = (f"spread {spread} reach {reach} turn {turn} seed {seed} worlds {worlds} ent {ent_coef} epochs {epochs} "
           f"gamma {gamma} timeout {timeout}{' from home' if from_home else ''}")
    for i in range(0, updates, 20):
        print(f"{tag} updates {i + 1}-{i + 20}: training success {sum(rates[i:i + 20]) / 20:.3f}", flush=True)
    print(f"{tag}: sampled success before {before:.3f} after {success_rate(task, bob):.3f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spread", type=float)
    parser.add_argument("reach_low", type=float)
    parser.add_argument("reach_high", type=float)
    parser.add_argument("turn", type=float)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--updates", type=int, default=100)
    parser.add_argument("--worlds", type=int, default=64)
    parser.add_argument("--ent-coef", type=float, default=0.01)
    parser.add_argument("--epochs", type=int, default=3, help="PPO passes over each rollout")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount (the Trainer uses the paper's 0.998)")
    parser.add_argument("--timeout", type=int, default=30, help="steps of Bob's turn (self-play's bench runs: 50)")
    parser.add_argument("--from-home", action="store_true", help="the robot starts at home, not beside the block")
    args = parser.parse_args()
    main(args.spread, (args.reach_low, args.reach_high), args.turn, args.seed, args.updates, args.worlds,
         args.ent_coef, args.epochs, args.gamma, args.timeout, args.from_home)
