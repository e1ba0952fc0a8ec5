"""What the hybrid policy's update holds in memory per image: the IMPALA CNN's forward and backward on the CPU.

    python bench/vision_memory.py [--sizes 64,96] [--images 384] [--chunk 64]

For each image size, plain and with bfloat16 autocast, each without and with `VisionConfig.checkpoint_images`,
a fresh process encodes a batch of uint8 images (the paper's IMPALA 16, 32, 32, 256-unit embedding, three cameras'
worth of images in one call as CameraFusion makes it) and runs the backward of their sum; the rise of its peak
resident memory is what the pass held. Two batch sizes (--images and twice that) split it into a part that grows
with the images and one that does not (a checkpointed chunk's own activations). Printed as a markdown table, with
what one of blocks1's minibatches (16,384 steps of Bob's three cameras) would need.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

MINIBATCH_IMAGES = 16_384 * 3
"""Bob's images in one of blocks1's minibatches (16,384 finished steps, front, wrist and goal cameras)"""


def measure(size: int, images: int, bf16: bool, chunk: int) -> dict[str, float]:
    """In this process: the peak RSS growth (bytes) of one forward and backward over `images` images."""
    import torch

    from asp.learn.vision import ImpalaEncoder, VisionConfig

    torch.manual_seed(0)
    enc = ImpalaEncoder((size, size), VisionConfig(mixed_precision=bf16, checkpoint_images=chunk))
    x = torch.randint(0, 256, (images, size, size, 3), dtype=torch.uint8)
    with torch.no_grad():
        enc(x[:2])  # the kernels' own buffers, before the baseline
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    enc(x).sum().backward()
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"bytes": peak - base, "seconds": seconds}


def main() -> None:
    """One subprocess per configuration (a fresh peak each), then the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="64,96", help="comma-separated square image sizes")
    parser.add_argument("--images", type=int, default=384, help="images in the batch")
    parser.add_argument("--chunk", type=int, default=64, help="checkpoint_images of the checkpointed rows")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        size, bf16, chunk = json.loads(args.one)
        print(json.dumps(measure(size, args.images, bf16, chunk)))
        return
    n = args.images
    print(f"peak RSS growth of one forward and backward, batches of {n} and {2 * n} images\n")
    print("| image | autocast | checkpoint_images | MB an image | fixed MB | a blocks1 minibatch (GiB) | s, larger batch |")
    print("|---|---|---|---|---|---|---|")
    for size in (int(s) for s in args.sizes.split(",")):
        for bf16 in (False, True):
            for chunk in (0, args.chunk):
                (small, _), (large, seconds) = (growth(size, k, bf16, chunk) for k in (n, 2 * n))
                per = (large - small) / n
                fixed = max(0.0, small - per * n)
                print(f"| {size}x{size} | {'bf16' if bf16 else 'float32'} | {chunk or 'off'} | {per / 1e6:.2f} | "
                      f"{fixed / 1e6:.0f} | {(fixed + per * MINIBATCH_IMAGES) / 2**30:.1f} | {seconds:.2f} |", flush=True)


def growth(size: int, images: int, bf16: bool, chunk: int) -> tuple[float, float]:
    """measure() in a fresh process: its peak RSS growth in bytes, and the pass's seconds."""
    out = subprocess.run([sys.executable, __file__, "--images", str(images), "--one", json.dumps([size, bf16, chunk])],
                         capture_output=True, text=True, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    return got["bytes"], got["seconds"]


if __name__ == "__main__":
    main()
