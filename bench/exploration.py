"""How much of the table an untrained policy reaches: uniform 11-bin actions on mujoco worlds, with and
without robogym's exponential action smoothing and with other position step sizes (issue 10, item 4).

`python bench/exploration.py [ALPHA STEP ...]` prints one row per setting: the median over worlds of the closest the
TCP came to the block in Bob's 200 steps, the share of worlds where it came within 5 cm, and the share
of Alice turns (100 steps) that end with a valid goal (the block moved, still on the table).
"""

from __future__ import annotations

import dataclasses
import sys

import torch

from asp.actions import bins_to_actions, random_bins
from asp.backends import make_backend
from asp.game.goals import GoalConfig, validate_goal
from asp.scene import blocks

NUM_ENVS, BOB_STEPS, ALICE_STEPS = 128, 200, 100


def run(alpha: float, pos_step: float, seed: int = 0) -> dict[str, float]:
    """One setting's measurements over NUM_ENVS worlds from fresh initial states."""
    spec = blocks(1)
    spec = dataclasses.replace(spec, control=dataclasses.replace(spec.control, pos_step=pos_step))
    sim = make_backend("mujoco", spec, num_envs=NUM_ENVS, seed=seed)
    start = sim.reset()
    applied = torch.zeros(NUM_ENVS, 6)
    g = torch.Generator().manual_seed(seed)
    closest = torch.full((NUM_ENVS,), float("inf"))
    valid = torch.zeros(NUM_ENVS, dtype=torch.bool)
    for t in range(BOB_STEPS):
        # robogym's smoothing: the applied action is alpha times the last applied one plus (1 - alpha) the policy's.
        applied = torch.lerp(bins_to_actions(random_bins((NUM_ENVS,), g)), applied, alpha)
        sim.step(applied)
        state = sim.get_state()
        tcp, _ = sim.tcp_pose()
        closest = torch.minimum(closest, (state.obj_pos[:, 0] - tcp).norm(dim=-1))
        if t + 1 == ALICE_STEPS:
            valid = validate_goal(start.obj_pos, start.obj_quat, state.obj_pos, state.obj_quat, state.obj_mask,
                                  spec.table, GoalConfig()).valid
    return {"closest_median_m": closest.median().item(), "within_5cm": (closest < 0.05).float().mean().item(),
            "alice_valid": valid.float().mean().item()}


def main(settings: list[tuple[float, float]]) -> None:
    """Print the table of docs/results.md's exploration section."""
    print("| smoothing alpha | pos step (m) | closest TCP-block, median (m) | worlds within 5 cm | valid Alice goals |")
    print("|---|---|---|---|---|")
    for alpha, step in settings:
        rows = [run(alpha, step, seed) for seed in range(2)]
        mean = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]}
        print(f"| {alpha} | {step} | {mean['closest_median_m']:.3f} | {mean['within_5cm']:.3f} | "
              f"{mean['alice_valid']:.3f} |")


if __name__ == "__main__":
    args = [float(x) for x in sys.argv[1:]]
    main(list(zip(args[::2], args[1::2], strict=True)) or [(0.0, 0.04), (0.55, 0.04), (0.8, 0.04), (0.0, 0.08), (0.0, 0.1)])
