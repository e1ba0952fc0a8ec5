"""Random 11-bin actions on 32 mujoco worlds for 800 steps: faults, joint-target jumps, arm speed, TCP tracking.

`python bench/joint_jumps.py limit` measures the controller as it is; `nolimit` lifts the joint-speed limit
(max_joint_speed 1e6), which is how docs/results.md measured "before".
"""

from __future__ import annotations

import dataclasses
import sys

import torch

from asp.actions import bins_to_actions, random_bins
from asp.backends import make_backend
from asp.scene import blocks

NUM_ENVS, STEPS, JUMP = 32, 800, 0.5


def main(mode: str) -> None:
    """Print one line of measurements for the controller with (limit) or without (nolimit) the speed limit."""
    spec = blocks(1)
    if mode == "nolimit":
        spec = dataclasses.replace(spec, arm=dataclasses.replace(spec.arm, max_joint_speed=(1e6,) * 6))
    sim = make_backend("mujoco", spec, num_envs=NUM_ENVS, seed=0)
    sim.reset()
    g = torch.Generator().manual_seed(0)
    faults = jumps = 0
    speeds, errors = [], []
    prev = sim.get_state().arm_target.clone()
    for _ in range(STEPS):
        sim.step(bins_to_actions(random_bins((NUM_ENVS,), g)))
        state = sim.get_state()
        jumps += int(((state.arm_target - prev).abs() > JUMP).any(-1).sum())
        speeds.append(state.arm_qvel.abs().max(-1).values)
        tcp, _ = sim.tcp_pose()
        errors.append((tcp - state.tcp_target_pos).norm(dim=-1))
        bad = sim.faults()
        faults += int(bad.sum())
        if bad.any():
            sim.reset(bad.nonzero().squeeze(-1))
            state = sim.get_state()
        prev = state.arm_target.clone()
    err, speed = torch.cat(errors).double(), torch.cat(speeds).double()
    q = torch.tensor([0.5, 0.9, 0.99], dtype=torch.float64)
    e50, e90, e99 = err.quantile(q).tolist()
    print(f"{mode}: faults {faults}, steps with a joint-target jump > {JUMP} rad {jumps} of {NUM_ENVS * STEPS}, "
          f"TCP error median {e50:.4f} p90 {e90:.4f} p99 {e99:.4f} m, "
          f"arm speed p99 {speed.quantile(0.99).item():.2f} max {speed.max().item():.2f} rad/s")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "limit")
