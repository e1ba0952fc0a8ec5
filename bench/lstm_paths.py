"""The learner's LSTM pass, packed (run_lstm: one call for all segments) against one call a step (the recurrence
the learner ran before session 15 wherever a step had a reset or a hold, which at 1,024 columns was every step).

`PYTHONPATH=. python bench/lstm_paths.py [--device cuda] [--columns 64 1024] [--steps 16] [--size 256]` prints the
milliseconds of one forward and backward per path, on columns with 2% resets and half of them held for the first half
of the sequence (a turn change), as a 16-step minibatch of blocks1 has them.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

from asp.learn.networks import lstm_step_by_step, run_lstm


def time_path(fn: Callable, lstm: torch.nn.LSTM, x: torch.Tensor, done: torch.Tensor, mask: torch.Tensor,
              repeats: int) -> float:
    """Milliseconds of one forward and backward through `fn`, the median of `repeats` after a warm-up."""
    state = (torch.zeros(x.shape[1], lstm.hidden_size, device=x.device),) * 2
    times = []
    for i in range(repeats + 1):
        if x.is_cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        out, _ = fn(lstm, x, state, done, mask)
        out.sum().backward()
        if x.is_cuda:
            torch.cuda.synchronize()
        if i:
            times.append(1000 * (time.perf_counter() - start))
    return sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--columns", type=int, nargs="+", default=[64, 1024])
    parser.add_argument("--steps", type=int, default=16)
    parser.add_argument("--size", type=int, default=256, help="input and LSTM width (the networks' default 256)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    dev = torch.device(args.device)
    gen = torch.Generator(device=dev).manual_seed(0)
    lstm = torch.nn.LSTM(args.size, args.size).to(dev)
    print(f"device {dev}, {torch.get_num_threads()} threads, {args.steps} steps, width {args.size}")
    for cols in args.columns:
        x = torch.randn(args.steps, cols, args.size, device=dev, generator=gen, requires_grad=True)
        done = torch.rand(args.steps, cols, device=dev, generator=gen) < 0.02
        mask = torch.ones_like(done)
        mask[: args.steps // 2, : cols // 2] = False
        packed = time_path(run_lstm, lstm, x, done, mask, args.repeats)
        stepped = time_path(lstm_step_by_step, lstm, x, done, mask, args.repeats)
        print(f"{cols:6d} columns: packed {packed:8.2f} ms, a call a step {stepped:8.2f} ms, ratio {stepped / packed:.2f}")


if __name__ == "__main__":
    main()
