"""What a hybrid run's CNN learned: how far each role's encoder moved from its initial weights (rebuilt from the run's
seed, as the trainer builds them), and how well a linear probe on its standardized front-image embedding locates the
block, against the same probe on the initial encoder.

    MUJOCO_GL=egl PYTHONPATH=. python bench/hybrid_cnn.py docs/results/h200-2026-12-24-s28/hybrid-agents-u99.pt

A `--init-from-state` run starts its image columns at zero, so whether the CNN learns is not in its holdouts. A move
near 1.4 of the start's norm would mean the rebuilt weights are not the run's initial ones. The probe's images are one
block at random placements, drawn by --backend (mujoco's OpenGL, or warp's ray tracer as in the run), its fit a ridge
regression. A run under bfloat16 autocast (--network.vision.mixed-precision) gets one more row: its weights in float32,
since the run's own embedding is rounded to bfloat16 (session 31: with --network.vision.normalize its offset grew
past what bfloat16 resolves of its variation across images). The last column is the front embedding's variation as
the MLPs take it, through the run's vision normalizer (--network.vision.normalize) where it has one.
"""

from __future__ import annotations

import argparse
import dataclasses

import torch
from torch import Tensor

from asp.backends import make_backend
from asp.game import ALICE, BOB
from asp.learn.checkpoint import load_agents
from asp.learn.config import TrainConfig, role_cameras, role_dims, train_scene
from asp.learn.networks import ActorCritic

NAMES = {ALICE: "Alice", BOB: "Bob"}


def initial_agents(cfg: TrainConfig, seed: int) -> dict[int, ActorCritic]:
    """Both roles' networks as Trainer.__init__ first builds them under `seed` (Alice's, then Bob's)."""
    torch.manual_seed(seed)
    return {r: ActorCritic(*role_dims(cfg, r), cfg.network, role_cameras(cfg, r), cfg.image_size) for r in (ALICE, BOB)}


def in_float32(cfg: TrainConfig) -> TrainConfig:
    """The run's config with its CNN out of bfloat16 autocast (the same weights, read in float32)."""
    vision = dataclasses.replace(cfg.network.vision, mixed_precision=False)
    return dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, vision=vision))


def front_images(cfg: TrainConfig, num_images: int, seed: int, backend: str) -> tuple[Tensor, Tensor]:
    """Front images uint8 (M, H, W, 3) of the run's scene at random placements, and the first block's xy (M, 2)."""
    sim = make_backend(backend, train_scene(cfg), num_envs=100, device="cpu", seed=seed)
    images, xy = [], []
    try:
        for _ in range(-(-num_images // 100)):
            state = sim.reset()
            images.append(sim.render(("front",))["front"].clone())
            xy.append(state.obj_pos[:, 0, :2].to(torch.float32).clone())
    finally:
        sim.close()
    return torch.cat(images)[:num_images], torch.cat(xy)[:num_images]


@torch.no_grad()
def embed(agent: ActorCritic, images: Tensor) -> Tensor:
    """The agent's front embeddings (M, E) of uint8 images, in float32, encoded 250 at a time."""
    return torch.cat([agent.vision.encoder(images[i:i + 250]).float() for i in range(0, len(images), 250)])


def probe_error(train: tuple[Tensor, Tensor], test: tuple[Tensor, Tensor], ridge: float) -> Tensor:
    """Held-out xy errors (M,) in metres of a ridge regression from embeddings (M, E) to xy (M, 2), each feature
    standardized by the training embeddings' statistics (so that the embedding's scale does not set the ridge's)."""
    mean, std = train[0].mean(0), train[0].std(0).clamp_min(1e-8)

    def features(emb: Tensor) -> Tensor:
        return torch.cat([(emb - mean) / std, torch.ones(len(emb), 1)], 1)

    x, y = features(train[0]), train[1]
    w = torch.linalg.solve(x.T @ x + ridge * torch.eye(x.shape[1]), x.T @ y)
    return (features(test[0]) @ w - test[1]).norm(dim=-1)


def as_taken(agent: ActorCritic, front: Tensor) -> Tensor:
    """Front embeddings (M, E) as the MLPs take them: through the run's vision normalizer where it has one (which
    standardizes feature by feature, so the other cameras' features may stand at zero)."""
    norm = agent.vision_norm
    if norm is None:
        return front
    start = agent.cameras.index("front") * front.shape[1]
    cut = slice(start, start + front.shape[1])
    fused = front.new_zeros(len(front), norm.dim)
    fused[:, cut] = front
    return norm(fused)[:, cut]


def main() -> None:
    """Per role: each encoder weight's move, the whole encoder's, then the probe's error at the start and now."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("agents", help="a hybrid run's agents (asp export --with-alice) or checkpoint")
    ap.add_argument("--train-images", type=int, default=2000)
    ap.add_argument("--test-images", type=int, default=500)
    ap.add_argument("--ridge", type=float, default=1.0, help="on standardized features")
    ap.add_argument("--start-seed", type=int, default=None, help="rebuild the start from this seed instead of the "
                    "run's (a check: other weights than the run's initial ones read near 1.4)")
    ap.add_argument("--backend", default="mujoco", help="the renderer of the probe's images (warp: its ray tracer on "
                    "warp's CPU device, as the run's own images were drawn on its GPU)")
    args = ap.parse_args()
    cfg, weights, update = load_agents(args.agents)
    if not cfg.vision:
        raise SystemExit(f"{args.agents} is a state-only run's: it has no CNN")
    seed = cfg.seed if args.start_seed is None else args.start_seed
    start = initial_agents(cfg, seed)
    print(f"{args.agents}: update {update}, the run's seed {cfg.seed}, the start rebuilt from seed {seed}, image size "
          f"{cfg.image_size}\n")
    print("| role | weight | shape | start norm | moved | moved / start |\n|---|---|---|---|---|---|")
    for role in (ALICE, BOB):
        init = start[role].state_dict()
        moved_sq = start_sq = 0.0
        for key, value in weights[role].items():
            if not key.startswith("vision.") or not key.endswith("weight"):
                continue
            n, d = init[key].float().norm().item(), (value.float() - init[key].float()).norm().item()
            moved_sq, start_sq = moved_sq + d * d, start_sq + n * n
            print(f"| {NAMES[role]} | {key} | {tuple(value.shape)} | {n:.3f} | {d:.4f} | {d / n:.4f} |")
        print(f"| {NAMES[role]} | the whole encoder | | {start_sq ** 0.5:.3f} | {moved_sq ** 0.5:.4f} | "
              f"**{(moved_sq / start_sq) ** 0.5:.4f}** |")
    print("\n| role | first MLP layer | rms of its state columns | rms of its image columns |\n|---|---|---|---|")
    for role in (ALICE, BOB):
        for net in ("policy", "value"):
            w = weights[role][f"{net}.mlp.0.weight"].float()
            cut = w.shape[1] - start[role].vision.out_size
            print(f"| {NAMES[role]} | {net} | {w[:, :cut].square().mean().sqrt():.4f} | "
                  f"{w[:, cut:].square().mean().sqrt():.4f} |")
    train = front_images(cfg, args.train_images, 0, args.backend)
    test = front_images(cfg, args.test_images, 1, args.backend)
    guess = (test[1] - train[1].mean(0)).norm(dim=-1)
    print(f"\nlinear probe of the block's xy on the front embedding ({args.train_images} / {args.test_images} "
          f"{args.backend} images, ridge {args.ridge}); predicting the mean: {100 * guess.mean():.2f} cm\n")
    print("| role | encoder | mean error, cm | median | p90 | embedding: mean | its std across images | units alive | "
          "std across images as the MLPs take it |\n|---|---|---|---|---|---|---|---|---|")
    versions = {f"u{update}": initial_agents(cfg, seed)}
    if cfg.network.vision.mixed_precision:
        versions[f"u{update} in float32"] = initial_agents(in_float32(cfg), seed)
    for role in (ALICE, BOB):
        rows = [("start", start[role])]
        for name, agents in versions.items():
            agents[role].load_state_dict(weights[role])
            rows.append((name, agents[role]))
        for name, agent in rows:
            emb = embed(agent.eval(), test[0])
            err = 100 * probe_error((embed(agent, train[0]), train[1]), (emb, test[1]), args.ridge)
            print(f"| {NAMES[role]} | {name} | {err.mean():.2f} | {err.median():.2f} | {err.quantile(0.9):.2f} | "
                  f"{emb.mean():.4f} | {emb.std(0).mean():.5f} | {(emb > 0).any(0).float().mean():.3f} | "
                  f"{as_taken(agent, emb).std(0).mean():.5f} |")


if __name__ == "__main__":
    main()
