"""Vision gate (a): the IMPALA encoder, trained by supervision on front-camera images rendered by the mujoco
backend, locates a block to within 1 cm on held-out images (under two minutes on two cores; pytest -s shows
the numbers). It shows that the hybrid policy's vision module and the renders carry the objects' positions."""

from __future__ import annotations

import time

import pytest
import torch
from torch import Tensor, nn

from asp.backends import make_backend
from asp.learn.vision import ImpalaEncoder, VisionConfig
from asp.scene import blocks

pytestmark = pytest.mark.slow

IMAGE_SIZE = (48, 48)
"""front images small enough to train on two cores; a 64x64 render costs about twice as much per step"""
VISION = VisionConfig(channels=(8, 16, 16), blocks_per_stage=1, embed_size=64)
TRAIN_IMAGES = 2400
HELD_OUT_IMAGES = 500
STEPS = 300
BATCH = 32
LR = 3e-3
WORLDS = 100
"""worlds rendered per reset (each reset places the block anew)"""


def rendered_blocks(num_images: int, seed: int) -> tuple[Tensor, Tensor]:
    """Front images uint8 (M, H, W, 3) of one block at random placements, and the block's xy (M, 2) in metres."""
    sim = make_backend("mujoco", blocks(1, image_size=IMAGE_SIZE), num_envs=WORLDS, device="cpu", seed=seed)
    images, xy = [], []
    try:
        for _ in range(-(-num_images // WORLDS)):
            state = sim.reset()
            images.append(sim.render(("front",))["front"].clone())
            xy.append(state.obj_pos[:, 0, :2].to(torch.float32).clone())
    finally:
        sim.close()
    return torch.cat(images)[:num_images], torch.cat(xy)[:num_images]


def fit_xy(images: Tensor, xy: Tensor) -> nn.Module:
    """The encoder and a linear head, trained to regress the standardized xy (one-cycle Adam, smooth L1)."""
    torch.manual_seed(0)
    mean, scale = xy.mean(0), xy.std(0)
    model = nn.Sequential(ImpalaEncoder(IMAGE_SIZE, VISION), nn.Linear(VISION.embed_size, 2))
    opt = torch.optim.Adam(model.parameters(), LR)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, LR, total_steps=STEPS, pct_start=0.15)
    g = torch.Generator().manual_seed(0)
    for _ in range(STEPS):
        idx = torch.randint(0, len(images), (BATCH,), generator=g)
        loss = nn.functional.smooth_l1_loss(model(images[idx]), (xy[idx] - mean) / scale, beta=0.05)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    model.register_buffer("xy_mean", mean)
    model.register_buffer("xy_scale", scale)
    return model


@torch.no_grad()
def predict_xy(model: nn.Module, images: Tensor) -> Tensor:
    """Predicted xy (M, 2) in metres."""
    out = torch.cat([model(images[i : i + 250]) for i in range(0, len(images), 250)])
    return out * model.xy_scale + model.xy_mean


def test_a_impala_encoder_locates_a_block_from_the_front_camera_within_1_cm() -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        t0, cpu0 = time.perf_counter(), time.process_time()
        train_images, train_xy = rendered_blocks(TRAIN_IMAGES, seed=0)
        test_images, test_xy = rendered_blocks(HELD_OUT_IMAGES, seed=1)
        t1 = time.perf_counter()
        model = fit_xy(train_images, train_xy)
        t2, cpu2 = time.perf_counter(), time.process_time()
        err = (predict_xy(model, test_images) - test_xy).norm(dim=-1)
    finally:
        torch.set_num_threads(threads)
    guess = (test_xy - train_xy.mean(0)).norm(dim=-1)
    print(f"front {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}, {TRAIN_IMAGES} train / {HELD_OUT_IMAGES} held-out images: "
          f"xy error mean {100 * err.mean():.2f} cm, median {100 * err.median():.2f}, p90 {100 * err.quantile(0.9):.2f}, "
          f"max {100 * err.max():.2f} (predicting the mean: {100 * guess.mean():.1f} cm); "
          f"render {t1 - t0:.0f} s, train {STEPS} steps {t2 - t1:.0f} s; {cpu2 - cpu0:.0f} CPU s in all")
    assert err.mean() < 0.01
    assert err.median() < 0.01
    assert err.quantile(0.9) < 0.015
