"""Bob's probes (bench/selfplay_ab.py's `--probe near home`) for any trained Bob: a checkpoint, run directory or export.

`PYTHONPATH=. python bench/probe_bob.py BOB [BOB ...] [--probe near home] [--seed 0]` prints, per Bob, his sampled
success on the fixed near-block tasks that do not move with Alice (tests/learn/tasks.py's near-block row with goals
like a random Alice's), what his turns did on the way (closest approach, progress, placed share, split by outward and
inward goals) and his goal KL against his KL from uniform: the numbers that showed the CPU Bobs learning while their
holdout success stayed at zero (docs/results.md, sessions 7-10). On the CPU mujoco backend, whatever Bob trained on;
`--seed 0` gives the probes of the CPU runs' seed 0.
"""

from __future__ import annotations

import argparse

import torch

from asp.learn.evaluate import load_bob
from asp.learn.networks import ActorCritic
from tests.learn.tasks import TURN_COLUMNS, NearBlockPush, goal_sensitivity, summarize, turn_records

PROBES = ("near", "home")


def probe_tasks(probes: tuple[str, ...], seed: int) -> dict[str, NearBlockPush]:
    """The probes' tasks: 64 worlds, goals 4-15 cm from the block, up to 0.8 rad off the line and turned; beside the
    block with 30-step turns (near) or from the home pose with 50 (home)."""
    return {p: NearBlockPush(64, seed=seed + 7, spread=0.8, reach=(0.04, 0.15), turn=0.8, from_home=p == "home",
                             timeout=50 if p == "home" else 30) for p in probes}


def probe_line(tasks: dict[str, NearBlockPush], bob: ActorCritic) -> str:
    """One line of every probe's outcomes and goal KL for `bob` (two turns a world, sampled actions)."""
    out = ""
    for name, task in tasks.items():
        rows = turn_records(task, bob, steps=2 * task.timeout)
        o = summarize(rows, task.goal_cfg.pos_threshold)
        out += (f" {name} probe {o.success:.3f} (closest {o.closest:.3f} m, progress {o.progress:.2f},"
                f" placed {o.placed:.3f}")
        out_of_centre = rows[:, TURN_COLUMNS.index("outward")]
        for way, pick in (("outward", out_of_centre > 0), ("inward", out_of_centre <= 0)):
            w = summarize(rows[pick], task.goal_cfg.pos_threshold)
            out += f"; {way} {w.success:.3f}, progress {w.progress:.2f}"
        told = goal_sensitivity(task, bob, steps=task.timeout)
        out += f"; goal KL {told.kl:.4f} of {told.from_uniform:.4f})"
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bobs", nargs="+", help="checkpoint.pt, a run directory or an exported bob.pt")
    parser.add_argument("--probe", nargs="+", choices=PROBES, default=PROBES)
    parser.add_argument("--seed", type=int, default=0, help="the probes' seed (that of the CPU runs' seed-S probes)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    tasks = probe_tasks(tuple(args.probe), args.seed)
    for path in args.bobs:
        bob = load_bob(path, torch.device("cpu"))
        print(f"{path}:{probe_line(tasks, bob)}", flush=True)


if __name__ == "__main__":
    main()
