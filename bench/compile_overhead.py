"""Microseconds a call of two per-step game functions, eager and under torch.compile (one graph, fixed shapes).

    MUJOCO_GL=egl PYTHONPATH=. python bench/compile_overhead.py [--device cuda] [--num-envs 4096]

Session 32 compiled the game's per-step functions on an H100 and its game step took 3x as long (docs/benchmarks.md);
this times one call of `objects_at_goal` (the success test, over the 24 cube turns) and of the observation's robot
rows (float64, the arm's Jacobian) each way, with the device synchronised only around the timed loop, so that on a
GPU a call's host cost shows where it exceeds its kernels'.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

import asp
from asp.game.goals import GoalConfig, objects_at_goal
from asp.game.observations import ObservationBuilder


def per_call_us(fn: Callable[..., object], *args: object, reps: int = 200) -> float:
    """Mean microseconds a call over `reps` calls after 5 untimed ones (which compile)."""
    sync = torch.cuda.synchronize if torch.cuda.is_available() else (lambda: None)
    for _ in range(5):
        fn(*args)
    sync()
    start = time.perf_counter()
    for _ in range(reps):
        fn(*args)
    sync()
    return 1e6 * (time.perf_counter() - start) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--backends", default="aot_eager,inductor", help="torch.compile backends to time")
    args = ap.parse_args()
    torch.set_num_threads(1)
    dev, n = torch.device(args.device), args.num_envs
    spec = asp.scene.blocks(1)
    g = torch.Generator().manual_seed(0)
    pos, goal_pos = (torch.rand(n, 1, 3, generator=g).to(dev) for _ in range(2))
    quat, goal_quat = (torch.nn.functional.normalize(torch.rand(n, 1, 4, generator=g), dim=-1).to(dev) for _ in range(2))
    mask = torch.ones(n, 1, dtype=torch.bool, device=dev)
    goal = GoalConfig(symmetric=True)
    sim = asp.make_backend("mujoco", spec, num_envs=n)
    state = sim.get_state()
    state = type(state)(**{k: v.to(dev) for k, v in vars(state).items()})
    tcp = sim.tcp_pose()[0].to(dev)
    builder = ObservationBuilder(spec, dev)
    at_goal_args = (pos, quat, goal_pos, goal_quat, mask, goal)
    print(f"{dev}, {n} worlds: us a call")
    print(f"  eager: objects_at_goal {per_call_us(objects_at_goal, *at_goal_args):.0f}, "
          f"robot rows {per_call_us(builder.robot, state, tcp):.0f}")
    for backend in args.backends.split(","):
        torch._dynamo.reset()
        at_goal = torch.compile(objects_at_goal, dynamic=False, fullgraph=True, backend=backend)
        robot = torch.compile(builder.robot, dynamic=False, fullgraph=True, backend=backend)
        print(f"  {backend}: objects_at_goal {per_call_us(at_goal, *at_goal_args):.0f}, "
              f"robot rows {per_call_us(robot, state, tcp):.0f}")


if __name__ == "__main__":
    main()
