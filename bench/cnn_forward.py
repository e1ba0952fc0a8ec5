"""Issue 14's CNN forward alone: ms a batch of the IMPALA encoder in each precision, layout and cuDNN setting.

`PYTHONPATH=. python bench/cnn_forward.py [--device cuda] [--batch 8192] [--size 64] [--repeats 20]` encodes one
batch of random uint8 images (a control step's at 4096 worlds: Alice's front and wrist, Bob's front and wrist) with
no gradients, as collection does, and prints ms a batch for float32 and bf16 autocast, channels-last and
contiguous NCHW, with `torch.backends.cudnn.benchmark` off and on, and with `--compile` compiled two ways: the whole
encoder for this batch's shape (`torch.compile(encoder)`, "encoder") and as training runs it (`VisionConfig.compile`:
for any batch size, "training"), each channels-last. On the H200 the forward passes took 88-92 ms a
control step in float32 and bf16 alike (session 26): this splits where it goes. Each variant's embedding is checked
against float32's (bf16 to 5e-2, the others to 1e-4).
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time

import torch

from asp.learn.vision import ImpalaEncoder, VisionConfig
from bench.vision_update import images as random_images


def time_ms(fn: object, images: torch.Tensor, repeats: int) -> float:
    """Median ms of fn(images) after two untimed calls (cuDNN's autotuning and torch.compile's tracing)."""
    timings = []
    for i in range(repeats + 2):
        if images.is_cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn(images)
        if images.is_cuda:
            torch.cuda.synchronize()
        if i >= 2:
            timings.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(timings)


def main(device: str, batch: int, size: int, repeats: int, compile_too: bool) -> None:
    """One table: a row a variant."""
    dev = torch.device(device)
    images = random_images((batch,), size, torch.Generator().manual_seed(0), dev)
    reference = ImpalaEncoder((size, size), VisionConfig(channels_last=True)).to(dev).eval()
    weights = reference.state_dict()
    with torch.no_grad():
        expected = reference(images)
    print(f"{batch} images of {size}x{size} on {device} ({torch.cuda.get_device_name(dev) if dev.type == 'cuda' else 'cpu'})")
    print("| precision | layout | cudnn.benchmark | compiled | ms a batch | images/s | max diff from float32 |")
    print("|---|---|---|---|---|---|---|")
    for bf16, channels_last, bench, compiled in itertools.product(
            (False, True), (True, False), (False, True) if dev.type == "cuda" else (False,),
            ("no", "encoder", "training") if compile_too else ("no",)):
        if compiled != "no" and (not channels_last or dev.type == "cuda" and not bench):
            continue  # compiled rows only channels-last with cuDNN's autotuning on: each compile takes tens of seconds
        torch.backends.cudnn.benchmark = bench
        config = VisionConfig(channels_last=channels_last, mixed_precision=bf16, compile=compiled == "training")
        enc = ImpalaEncoder((size, size), config).to(dev)
        enc.load_state_dict(weights)
        enc.eval()
        fn = torch.compile(enc) if compiled == "encoder" else enc
        try:
            with torch.no_grad():
                ms = time_ms(fn, images, repeats)
                diff = float((fn(images) - expected).abs().max())
        except Exception as e:  # a compiler missing on the machine: say so, and go on with the other rows
            print(f"| {'bf16' if bf16 else 'float32'} | | {bench} | {compiled} | failed: {type(e).__name__}: "
                  f"{' '.join(str(e).split())[:120]} | | |")
            continue
        limit = 5e-2 if bf16 else 1e-4
        flag = "" if diff <= limit else f" (over {limit:g})"
        print(f"| {'bf16' if bf16 else 'float32'} | {'channels-last' if channels_last else 'NCHW'} | {bench} | "
              f"{compiled} | {ms:.1f} | {batch / ms * 1e3:,.0f} | {diff:.1e}{flag} |")
    torch.backends.cudnn.benchmark = False


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--batch", type=int, default=8192)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--compile", action="store_true", help="also each variant under torch.compile")
    args = parser.parse_args()
    main(args.device, args.batch, args.size, args.repeats, args.compile)
