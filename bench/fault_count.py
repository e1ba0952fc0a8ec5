"""Issue 11 item 4's fault count: world-steps that faulted, by kind, in a random-action rollout on one backend.

`python bench/fault_count.py BACKEND WORLDS STEPS [--meshes K] [--device D]` steps WORLDS worlds of one block (or
K random meshes) with random binned actions, resets each faulted world at once, and prints the count per kind.
"""

from __future__ import annotations

import argparse
import time

import torch

from asp.backends import make_backend
from asp.bench import random_rollout_faults
from asp.scene import blocks, meshes


def main(backend: str, worlds: int, steps: int, mesh_count: int, device: str) -> None:
    """One rollout; one line of counts."""
    torch.set_num_threads(1)
    spec = meshes(mesh_count) if mesh_count else blocks(1)
    sim = make_backend(backend, spec, num_envs=worlds, seed=0, device=device)
    sim.reset()
    t0 = time.perf_counter()
    counts = random_rollout_faults(sim, steps, torch.device(device))
    print(f"{backend} ({device}), {worlds} worlds x {steps} steps of {mesh_count or 1} "
          f"{'meshes' if mesh_count else 'block'}: {counts} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("backend")
    parser.add_argument("worlds", type=int)
    parser.add_argument("steps", type=int)
    parser.add_argument("--meshes", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    main(args.backend, args.worlds, args.steps, args.meshes, args.device)
