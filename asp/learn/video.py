"""`asp render`: Bob solving holdout goals, front | wrist | goal cameras side by side, as a GIF or MP4."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from asp.backends import resolve_device
from asp.game import HoldoutGame, make_holdout_backend
from asp.learn.evaluate import bob_policy, load_bob, observes_time_left


@dataclass
class RenderConfig:
    """A video of a checkpoint's Bob on one holdout."""

    checkpoint: str
    """checkpoint.pt of a run (or the run directory)"""
    holdout: str = "push-1"
    """holdout task name"""
    out: str = "bob.gif"
    """output file: .gif, or .mp4 (needs imageio-ffmpeg)"""
    backend: str = "mujoco"
    """physics engine"""
    episodes: int = 1
    """episodes recorded one after the other"""
    until_success: bool = False
    """play episodes until one in which Bob solves a goal (within --max-steps) and keep only that one: what he can do,
    next to the printed count of episodes it took (his success rate says how often)"""
    image_size: int = 128
    """square resolution of each camera"""
    fps: int = 25
    """frames per second (25 = real time at 0.04 s a control step)"""
    max_steps: int = 2000
    """stop after this many control steps"""
    seed: int = 0
    """seed of the holdout's initial states and goals"""
    device: str = "auto"
    """torch device (auto: cuda for warp when present)"""


@dataclass(frozen=True)
class Video:
    """What render_video wrote: the file, its frames, the episodes played and whether Bob solved a goal."""

    path: Path
    frames: int
    episodes: int
    solved: bool


def render_video(cfg: RenderConfig) -> Video:
    """Record the episodes and write the video (with --until-success: the first episode that solved a goal)."""
    import imageio.v2 as imageio

    out = Path(cfg.out)
    if out.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--out must end in .gif or .mp4, got {out.name!r}")
    device = torch.device(resolve_device(cfg.backend, cfg.device))
    bob = load_bob(cfg.checkpoint, device)
    size = bob.image_size if bob.cameras else (cfg.image_size, cfg.image_size)  # a hybrid Bob sees his own size
    sim = make_holdout_backend(cfg.holdout, cfg.backend, num_envs=1, device=device, seed=cfg.seed, image_size=size)
    game = HoldoutGame(sim, cfg.holdout, seed=cfg.seed, cameras=("front", "wrist"), time_left=observes_time_left(bob))
    policy = bob_policy(bob, 1, device)
    frames, last, start, episode, solved = [], [], torch.ones(1, dtype=torch.bool, device=device), 1, False
    with torch.no_grad():
        for _ in range(cfg.max_steps):
            obs = game.observe().bob
            frames.append(np.concatenate([obs[c][0].cpu().numpy() for c in ("front", "wrist", "goal")], 1))
            info = game.step(policy(obs, start))
            start = info.episode_end
            solved |= bool(info.bob_success[0])
            if not info.episode_end[0]:
                continue
            if solved if cfg.until_success else episode >= cfg.episodes:
                break
            episode += 1
            if cfg.until_success:  # this episode solved nothing: the next one replaces it
                last, frames = frames, []
    if cfg.until_success and not solved and last:
        frames = last
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".gif":
        imageio.mimsave(out, frames, duration=1000 / cfg.fps, loop=0)
    else:
        imageio.mimsave(out, frames, fps=cfg.fps)
    tried = ""
    if cfg.until_success:
        tried = f"; episode {episode}, the first that solved a goal" if solved else f"; none solved in {cfg.max_steps} steps"
    print(f"wrote {out} ({len(frames)} frames, {game.metrics()['success_rate']:.2f} success{tried})")
    return Video(out, len(frames), episode, solved)
