"""Where the learner's update spends its time (issue 11): torch.profiler around a blocks1 run's updates.

`PYTHONPATH=. python bench/update_profile.py [--backend warp --device cuda --num-envs 16384] [--minibatch-steps
16384] [--agents FILE] [--warmup 4] [--updates 3]` collects rollouts as training does (not profiled), runs `warmup`
updates so that turns end in their waves, then profiles the next `updates`: for each, its Adam steps and ms an
Adam step per role; then, over all of them, the ops that took most of the device's (or on the CPU the host's)
time; and in one more update every call that waits for the device, by line (on the GPU under CUDA's sync debug
mode; on the CPU the learner's calls that would wait on a GPU, as tests/learn/test_no_sync.py counts them: by
name, so Adam's step counters and run_lstm's segment lengths, host tensors on a GPU too, count though they never wait).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

from asp.learn.config import preset
from asp.learn.trainer import Trainer
from tests.learn.test_no_sync import count_syncs, cuda_sync_warnings, sync_lines

LEARN = Path(__file__).resolve().parents[1] / "asp" / "learn"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="mujoco")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--minibatch-steps", type=int, default=0, help="finished steps an Adam step (0: blocks1's)")
    parser.add_argument("--agents", default="", help="start from these agents (asp export --with-alice)")
    parser.add_argument("--warmup", type=int, default=4)
    parser.add_argument("--updates", type=int, default=3)
    parser.add_argument("--rows", type=int, default=20, help="ops to list")
    args = parser.parse_args()
    blocks1 = preset("blocks1")
    ppo = dataclasses.replace(blocks1.ppo, minibatch_steps=args.minibatch_steps or blocks1.ppo.minibatch_steps)
    cfg = dataclasses.replace(blocks1, backend=args.backend, device=args.device, num_envs=args.num_envs, ppo=ppo,
                              init_from=args.agents, stagger_starts=True, eval_every=0, progress=False)
    trainer = Trainer(cfg)
    cuda = trainer.device.type == "cuda"

    collect = trainer.collect_rollout

    for _ in range(args.warmup):
        collect()
        print(f"update {trainer.update_count + 1}: {per_role(trainer.update())} (not profiled)")
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    self_time: Counter[str] = Counter()
    host_time: Counter[str] = Counter()
    calls: Counter[str] = Counter()
    adam_steps = 0
    for _ in range(args.updates):
        collect()
        with profile(activities=activities) as prof:
            start = time.perf_counter()
            row = trainer.update()
            if cuda:
                torch.cuda.synchronize()
            wall = time.perf_counter() - start
        for op in prof.key_averages():
            self_time[op.key] += op.self_device_time_total if cuda else op.self_cpu_time_total
            host_time[op.key] += op.self_cpu_time_total
            calls[op.key] += op.count
        adam_steps += sum(int(row.get(f"{r}/adam_steps", 0)) for r in ("alice", "bob"))
        print(f"update {trainer.update_count}: {wall:.2f} s (profiled); {per_role(row)}")
    n = max(1, adam_steps)
    total = sum(self_time.values())
    aten = sum(c for key, c in calls.items() if key.startswith("aten::"))
    if cuda:
        print(f"host time (the profiler's, all ops' self time) an Adam step {sum(host_time.values()) / 1000 / n:.1f} ms")
    print(f"{adam_steps} Adam steps; {'device' if cuda else 'host'} time an Adam step {total / 1000 / n:.1f} ms, "
          f"{aten / n:.0f} aten calls an Adam step (nested ones counted too); by op:")
    for key, us in self_time.most_common(args.rows):
        print(f"  {key[:60]:60s} {us / 1000 / n:7.2f} ms {100 * us / max(1, total):5.1f}%  {calls[key] / n:6.1f} calls")
    print(f"one more update: {synchronizing_calls(trainer, collect, cuda)}")


def per_role(row: dict[str, float]) -> str:
    """Each role's Adam steps in an update and its ms an Adam step, from the update's metrics."""
    steps = {r: int(row.get(f"{r}/adam_steps", 0)) for r in ("alice", "bob")}
    return ", ".join(f"{r} {n} Adam steps, {1000 * row[f'{r}/update_time_s'] / n:.1f} ms each"
                     for r, n in steps.items() if n) or "no Adam step"


def synchronizing_calls(trainer: Trainer, collect: Callable[[], None], cuda: bool) -> str:
    """The calls of one update that wait for the device: on the GPU as CUDA's sync debug mode counts them, on the
    CPU as the no-sync test's counter finds them in the learner's code (by line: those would wait on a GPU)."""
    collect()
    if not cuda:
        with count_syncs((LEARN,)) as counter:
            row = trainer.update()
        lines = Counter(counter.calls)
        where = "; ".join(f"{line} x{n}" for line, n in lines.most_common())
    else:
        with cuda_sync_warnings() as caught:
            row = trainer.update()
        lines = sync_lines(caught)
        where = "; ".join(f"{line} x{n}" for line, n in lines.most_common(12))
    steps = sum(int(row.get(f"{r}/adam_steps", 0)) for r in ("alice", "bob"))
    return f"{lines.total()} synchronizing calls over {steps} Adam steps: {where}"

if __name__ == "__main__":
    main()
