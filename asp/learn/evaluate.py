"""Holdout evaluation of Bob: during training, and `asp eval` on a checkpoint with 99% intervals."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from asp.game import BOB, BOB_OBJECT_DIM, ROBOT_DIM, PolicyFn, evaluate, holdout_names, make_holdout_backend
from asp.game.observations import Obs
from asp.learn.config import TrainConfig
from asp.learn.networks import ActorCritic, bins_to_actions

Z_99 = 2.5758293035489004


def wilson_interval(successes: float, trials: float, z: float = Z_99) -> tuple[float, float]:
    """Wilson score interval for a success rate (99% by default); (0, 1) when there are no trials."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def bob_policy(agent: ActorCritic, num_envs: int, device: torch.device, deterministic: bool = True) -> PolicyFn:
    """A PolicyFn for HoldoutGame: Bob's network with its own recurrent state, reset at episode starts."""
    state = agent.initial_state(num_envs, device)

    def policy(obs: Obs, start: torch.Tensor) -> torch.Tensor:
        nonlocal state
        o = {k: obs[k] for k in ("robot", "objects", "obj_mask")}
        bins, _, _, state = agent.act(o, state, start, deterministic=deterministic)
        return bins_to_actions(bins)

    return policy


def evaluate_holdout(agent: ActorCritic, holdout: str, backend: str, num_envs: int, episodes: int,
                     device: torch.device, seed: int = 0, deterministic: bool = True,
                     sim: object | None = None) -> dict[str, float]:
    """Bob's success rate on one holdout (successes / goals, the paper's) with its 99% Wilson interval."""
    sim = sim or make_holdout_backend(holdout, backend, num_envs=num_envs, device=device, seed=seed)
    agent.eval()
    out = evaluate(sim, holdout, bob_policy(agent, sim.num_envs, device, deterministic), episodes, seed=seed)
    agent.train()
    low, high = wilson_interval(out["successes"], out["goals"])
    return {**out, "ci99_low": low, "ci99_high": high}


class HoldoutEvaluator:
    """The periodic holdout evaluation of a training run (worlds built once per holdout)."""

    def __init__(self, cfg: TrainConfig, device: torch.device) -> None:
        self.cfg = cfg
        self.device = device
        self.sims = {h: make_holdout_backend(h, cfg.backend, num_envs=min(cfg.eval_envs, cfg.eval_episodes),
                                             device=device, seed=cfg.seed + 1000)
                     for h in cfg.eval_holdouts}

    def run(self, agent: ActorCritic, update: int) -> dict[str, float]:
        """eval/<holdout>/success_rate (and its interval) for every configured holdout."""
        row: dict[str, float] = {}
        for name, sim in self.sims.items():
            res = evaluate_holdout(agent, name, self.cfg.backend, sim.num_envs, self.cfg.eval_episodes,
                                   self.device, seed=update, sim=sim)
            for key in ("success_rate", "ci99_low", "ci99_high", "goals"):
                row[f"eval/{name}/{key}"] = res[key]
        return row


@dataclass
class EvalConfig:
    """Bob's zero-shot success on holdout tasks, from a training checkpoint."""

    checkpoint: str
    """checkpoint.pt of a run (or the run directory)"""
    holdout: str = "push-1"
    """holdout task name"""
    all: bool = False
    """evaluate every holdout instead of one"""
    episodes: int = 100
    """episodes per holdout"""
    backend: str = "mujoco"
    """physics engine"""
    num_envs: int = 10
    """worlds in parallel"""
    device: str = "auto"
    """torch device (auto: cuda for warp when present)"""
    seed: int = 0
    """seed of the holdout's initial states and goals"""
    deterministic: bool = True
    """take each head's most likely bin instead of sampling"""


def load_bob(checkpoint: str, device: torch.device) -> ActorCritic:
    """Bob's network from a training checkpoint (a file or a run directory)."""
    from pathlib import Path

    from asp.learn.checkpoint import config_from_dict, load_checkpoint

    path = Path(checkpoint)
    state = load_checkpoint(path / "checkpoint.pt" if path.is_dir() else path, device)
    cfg = config_from_dict(state["config"])
    bob = ActorCritic(ROBOT_DIM, BOB_OBJECT_DIM, cfg.network).to(device)
    bob.load_state_dict(state["ppo"][BOB]["agent"])
    return bob


def run_eval(cfg: EvalConfig) -> dict[str, dict[str, float]]:
    """Evaluate and print a table of success rates with 99% intervals (options checked before any work)."""
    from asp.learn.trainer import resolve_device
    from asp.learn.validation import validate_eval_config

    validate_eval_config(cfg)
    device = torch.device(resolve_device(cfg.backend, cfg.device))
    bob = load_bob(cfg.checkpoint, device)
    names = holdout_names() if cfg.all else [cfg.holdout]
    results = {}
    print(f"{'holdout':<20} {'success':>8}  99% interval     goals  episodes")
    for name in names:
        r = evaluate_holdout(bob, name, cfg.backend, min(cfg.num_envs, cfg.episodes), cfg.episodes, device,
                             cfg.seed, cfg.deterministic)
        results[name] = r
        print(f"{name:<20} {r['success_rate']:>8.3f}  [{r['ci99_low']:.3f}, {r['ci99_high']:.3f}]  "
              f"{int(r['goals']):>6}  {int(r['episodes']):>8}", flush=True)
    return results
