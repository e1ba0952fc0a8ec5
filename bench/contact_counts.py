"""Issue 13 item 5's buffer check, on the CPU: the most contacts and constraint rows any world needs in a random
rollout, against the room the warp backend gives a world (`nconmax`, `njmax`).

`python bench/contact_counts.py OBJECTS [WORLDS] [STEPS]` runs WORLDS mujoco worlds (default 16) of OBJECTS random
meshes (asp.scene.meshes, seed 0) for STEPS random control steps (default 1000) and prints the largest `ncon` and
`nefc` any world reached at any substep (MuJoCo's `maxuse_con`, `maxuse_efc`). MuJoCo Warp collides the same model with the same pair rules, so
these are the counts its buffers must hold.
"""

from __future__ import annotations

import argparse

import torch

from asp.backends import make_backend
from asp.backends.warp.backend import default_buffers
from asp.bench import random_rollout_faults
from asp.scene import meshes


def main(objects: int, worlds: int, steps: int) -> None:
    """One rollout; one line of maxima."""
    torch.set_num_threads(1)
    spec = meshes(objects)
    sim = make_backend("mujoco", spec, num_envs=worlds, seed=0, num_threads=1)
    sim.reset()
    faults = random_rollout_faults(sim, steps, torch.device("cpu"))
    # MjData.maxuse_con / maxuse_efc: the most contacts and constraint rows since the world's last mj_resetData
    ncon, nefc = max(d.maxuse_con for d in sim.datas), max(d.maxuse_efc for d in sim.datas)
    nconmax, njmax = default_buffers(spec)
    print(f"{objects} meshes ({sum(len(o.mesh.parts) for o in spec.objects)} convex parts), {worlds} worlds x {steps} "
          f"steps: max ncon {ncon} (warp's nconmax {nconmax}), max nefc {nefc} (njmax {njmax}); "
          f"faults (world-steps, by kind): {faults}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("objects", type=int)
    parser.add_argument("worlds", type=int, nargs="?", default=16)
    parser.add_argument("steps", type=int, nargs="?", default=1000)
    args = parser.parse_args()
    main(args.objects, args.worlds, args.steps)
