"""Per-call cost of the closed-form IK (each path and the dispatcher), the reference DLS and the whole
TCP controller step, on one control step's problem: targets one random action away from solved poses.

    .venv/bin/python bench/ik_cost.py --num-envs 1,2,4,8,16,32,128,256,1024 --threads 1
    python bench/ik_cost.py --device cuda --num-envs 1,1024,16384     # the torch path on a GPU

Prints a markdown table (microseconds per call, best of 7 repeats) and the closed form's agreement
with the DLS wherever the DLS converged (1e-9 m and rad). Worlds apart start at a stretched elbow,
where the DLS may bend it either way and the closed form keeps its side.
"""

from __future__ import annotations

import argparse
import math
import timeit
from collections.abc import Callable

import numpy as np
import torch

import asp.scene
from asp.robot.controller import ControlTargets, TCPController
from asp.robot.ik import solve_arrays, solve_compiled
from asp.robot.kinematics import ArmKinematics, rotation_error, tcp_rotation

F64 = torch.float64
DLS_MAX = 1024
"""Largest CPU batch the DLS is timed at (it costs about 20 ms there)"""


def best_us(fn: Callable[[], object], budget_s: float = 0.3) -> float:
    """Microseconds per call, best of 7 repeats of enough calls to fill about budget_s / 7."""
    if torch.cuda.is_available():
        inner = fn

        def fn() -> None:
            inner()
            torch.cuda.synchronize()

    once = timeit.timeit(fn, number=1)
    number = max(1, int(budget_s / 7 / max(once, 1e-7)))
    return min(timeit.repeat(fn, number=number, repeat=7)) / number * 1e6


def control_problem(ctl: TCPController, n: int, seed: int) -> tuple[torch.Tensor, ...]:
    """Solved joints at random workspace poses, and the pose one random action step away."""
    gen = torch.Generator().manual_seed(seed)
    c = ctl.spec.control
    low, high = ctl.low.cpu().double(), ctl.high.cpu().double()
    pos = low + (high - low) * torch.rand(n, 3, dtype=F64, generator=gen)
    yp = (torch.rand(n, 2, dtype=F64, generator=gen) * 2 - 1) * torch.tensor([math.pi, c.pitch_limit])
    prev = ctl.ik(pos, tcp_rotation(yp[:, 0], yp[:, 1]), ctl.home_q.cpu().double().repeat(n, 1))
    step = (torch.rand(n, 5, dtype=F64, generator=gen) * 2 - 1) * torch.tensor(
        [c.pos_step, c.pos_step, c.pos_step, c.yaw_step, c.pitch_step]
    )
    pos2, yp2 = pos + step[:, :3], yp + step[:, 3:]
    return tuple(t.to(ctl.device) for t in (pos2, tcp_rotation(yp2[:, 0], yp2[:, 1]), prev, yp2))


def costs(ctl: TCPController, kin: ArmKinematics, n: int) -> dict[str, float]:
    """Microseconds per call of every path at batch size n."""
    pos, rot, prev, yp = control_problem(ctl, n, seed=n)
    g, c = ctl.ik.geometry, ctl.spec.control
    targets = ControlTargets(pos.float(), yp.float(), torch.zeros(n, device=pos.device), prev.float())
    action = torch.zeros(n, 6, device=pos.device)
    cpu = pos.device.type == "cpu"
    out = {
        "closed form": best_us(lambda: ctl.ik(pos, rot, prev)),
        "compiled": best_us(lambda: solve_compiled(g, pos.numpy(), rot.numpy(), prev.numpy())) if cpu else math.nan,
        "numpy": best_us(lambda: solve_arrays(np, g, pos.numpy(), rot.numpy(), prev.numpy())) if cpu else math.nan,
        "torch": best_us(lambda: solve_arrays(torch, g, pos, rot, prev)),
        "controller step": best_us(lambda: ctl.apply(action, targets)),
    }
    dls = (lambda: kin.dls_ik(pos, rot, prev, c.ik_iterations, c.ik_damping)) if n <= DLS_MAX or not cpu else None
    out["DLS"] = best_us(dls, budget_s=1.0) if dls else math.nan
    return out


def agreement(ctl: TCPController, kin: ArmKinematics, n: int) -> dict[str, float]:
    """Where the DLS converged: the share of worlds, the largest joint gap (all, and from regular
    joints: |sin q3|, |sin q5| > 1e-3) and the closed form's largest TCP error."""
    pos, rot, prev, _ = control_problem(ctl, n, seed=12345)
    c = ctl.spec.control
    dls = kin.dls_ik(pos, rot, prev, c.ik_iterations, c.ik_damping)
    closed = ctl.ik(pos, rot, prev)
    p, r = kin.tcp(dls)
    ok = ((p - pos).norm(dim=-1) < 1e-9) & (rotation_error(rot, r).norm(dim=-1) < 1e-9)
    regular = ok & (prev[:, 2].sin().abs() > 1e-3) & (prev[:, 4].sin().abs() > 1e-3)
    gap = (closed - dls).abs().amax(-1)
    return {
        "converged": ok.double().mean().item(),
        "gap": gap[ok].max().item(),
        "apart": (gap[ok] > 1e-6).sum().item(),
        "gap_regular": gap[regular].max().item(),
        "regular": regular.sum().item(),
        "error": (kin.tcp(closed)[0] - pos)[ok].norm(dim=-1).max().item(),
    }


def main() -> None:
    """Time every path at each batch size and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", default="1,8,1024", help="comma-separated batch sizes")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu", help="torch device of the controller and the DLS")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    spec = asp.scene.blocks(num_objects=2)
    ctl, kin = TCPController(spec, args.device), ArmKinematics(spec.arm, spec.gripper, args.device)
    cols = ["closed form", "compiled", "numpy", "torch", "DLS", "controller step"]
    print(f"device {args.device}, torch threads {args.threads}; us per call (best of 7)\n")
    print("| N | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for n in (int(x) for x in args.num_envs.split(",")):
        row = costs(ctl, kin, n)
        print(f"| {n} | " + " | ".join("-" if math.isnan(row[k]) else f"{row[k]:.0f}" for k in cols) + " |")
    a = agreement(ctl, kin, 4096)
    print(f"\nover 4096 control steps the DLS converged in {a['converged']:.1%}; there the closed form's TCP "
          f"error is at most {a['error']:.1e} m, its joints within {a['gap_regular']:.1e} rad of the DLS's "
          f"from the {a['regular']} regular starts, and {a['apart']} worlds apart (largest {a['gap']:.2f} rad)")

if __name__ == "__main__":
    main()
