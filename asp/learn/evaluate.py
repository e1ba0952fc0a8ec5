"""Holdout evaluation of Bob: during training, and `asp eval` on a checkpoint with 99% intervals."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import torch

from asp.actions import bins_to_actions
from asp.backends import resolve_device
from asp.backends.base import Backend
from asp.game import (
    BOB,
    PolicyFn,
    holdout_names,
    make_holdout_backend,
    play_holdout,
)
from asp.game.observations import BOB_ROBOT_DIM, Obs
from asp.learn.checkpoint import Origin, load_bob_state
from asp.learn.config import EvalConfig, TrainConfig, role_cameras, role_dims
from asp.learn.networks import STATE_KEYS, ActorCritic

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


def bob_policy(agent: ActorCritic, num_envs: int, device: torch.device, deterministic: bool = True,
               seed: int = 0) -> PolicyFn:
    """A PolicyFn for HoldoutGame: Bob's network with its own recurrent state, reset at episode starts, and
    its own sampling generator (a sampled evaluation repeats exactly with the same seed)."""
    state = agent.initial_state(num_envs, device)
    generator = torch.Generator(device=device).manual_seed(seed)

    keys = (*STATE_KEYS, *agent.cameras)

    def policy(obs: Obs, start: torch.Tensor) -> torch.Tensor:
        nonlocal state
        o = {k: obs[k] for k in keys}
        bins, _, _, state = agent.act(o, state, start, deterministic=deterministic, generator=generator)
        return bins_to_actions(bins)

    return policy


def observes_time_left(agent: ActorCritic) -> bool:
    """Whether this Bob was trained with GameConfig.bob_time_left (his robot rows are one feature longer)."""
    return agent.robot_dim == BOB_ROBOT_DIM


def holdout_worlds(agent: ActorCritic, holdout: str, backend: str, num_envs: int, device: torch.device,
                   seed: int = 0) -> Backend:
    """Worlds of a holdout for this Bob: its scene rendered at the size his cameras were trained on."""
    size = {"image_size": agent.image_size} if agent.cameras else {}
    return make_holdout_backend(holdout, backend, num_envs=num_envs, device=device, seed=seed, **size)


def evaluate_bob(agent: ActorCritic, holdout: str, backend: str, num_envs: int, episodes: int,
                 device: torch.device, seed: int = 0, deterministic: bool = True,
                 sim: Backend | None = None) -> dict[str, float]:
    """Bob's success rate on one holdout (successes / goals, the paper's) with its 99% Wilson interval."""
    sim = sim or holdout_worlds(agent, holdout, backend, num_envs, device, seed)
    agent.eval()
    cameras = tuple(c for c in agent.cameras if c != "goal")  # the holdout game renders Bob's goal image itself
    out = play_holdout(sim, holdout, bob_policy(agent, sim.num_envs, device, deterministic, seed), episodes,
                       seed=seed, cameras=cameras, time_left=observes_time_left(agent))
    agent.train()
    return {**out, **intervals(out)}


def intervals(res: dict[str, float]) -> dict[str, float]:
    """99% Wilson intervals of the overall, first-goal and later-goal success rates."""
    out = {}
    for prefix, succ, goals in (("", "successes", "goals"), ("first_", "first_successes", "first_goals"),
                                ("later_", "later_successes", "later_goals")):
        out[f"{prefix}ci99_low"], out[f"{prefix}ci99_high"] = wilson_interval(res[succ], res[goals])
    return out


EVAL_MODES = {"argmax": True, "sampled": False}
"""evaluation modes: each head's most likely bin (a near-uniform policy then drifts one way), or a sample"""


def eval_prefix(holdout: str, mode: str) -> str:
    """The metrics keys' prefix of a holdout's evaluation: eval/HOLDOUT/ for argmax, eval/HOLDOUT/MODE/ else."""
    return f"eval/{holdout}/" if mode == "argmax" else f"eval/{holdout}/{mode}/"


ROW_KEYS = ("success_rate", "ci99_low", "ci99_high", "goals", "first_success_rate", "first_ci99_low",
            "first_ci99_high", "later_success_rate")


class HoldoutEvaluator:
    """The periodic holdout evaluation of a training run (worlds built once per holdout)."""

    def __init__(self, cfg: TrainConfig, device: torch.device) -> None:
        self.cfg = cfg
        self.device = device
        size = {"image_size": cfg.image_size} if cfg.vision else {}
        self.sims = {h: make_holdout_backend(h, cfg.backend, num_envs=min(cfg.eval_envs, cfg.eval_episodes),
                                             device=device, seed=cfg.seed + 1000, **size)
                     for h in cfg.eval_holdouts}

    def run(self, agent: ActorCritic, update: int) -> dict[str, float]:
        """eval/<holdout>/success_rate (argmax; first and later goals apart, with intervals) and
        eval/<holdout>/sampled/... for every configured holdout."""
        row: dict[str, float] = {}
        for name, sim in self.sims.items():
            for mode, deterministic in EVAL_MODES.items():
                res = evaluate_bob(agent, name, self.cfg.backend, sim.num_envs, self.cfg.eval_episodes,
                                   self.device, seed=update, deterministic=deterministic, sim=sim)
                row.update({eval_prefix(name, mode) + key: res[key] for key in ROW_KEYS})
        return row


def load_bob(checkpoint: str, device: torch.device) -> ActorCritic:
    """Bob's network from a training checkpoint (a file or a run directory) or an exported policy file."""
    return load_bob_with_origin(checkpoint, device)[0]


def load_bob_with_origin(checkpoint: str, device: torch.device) -> tuple[ActorCritic, Origin]:
    """Bob's network and where it comes from (run, update, env steps), for results that name their checkpoint."""
    cfg, weights, origin = load_bob_state(Path(checkpoint), device)
    bob = ActorCritic(*role_dims(cfg, BOB), cfg.network, role_cameras(cfg, BOB), cfg.image_size).to(device)
    bob.load_state_dict(weights)
    return bob, origin


def eval_command(cfg: EvalConfig) -> dict[str, dict[str, float]]:
    """Evaluate and print a table of success rates with 99% intervals (options checked before any work)."""
    from asp.learn.validation import validate_eval_config

    validate_eval_config(cfg)
    device = torch.device(resolve_device(cfg.backend, cfg.device))
    bob, origin = load_bob_with_origin(cfg.checkpoint, device)
    names = holdout_names() if cfg.all else [cfg.holdout]
    results = {}
    print(f"{'holdout':<20} {'mode':<8} {'success':>8}  99% interval    {'first goals':<22} "
          f"{'later goals':<11} goals episodes")
    for name in names:
        sim = holdout_worlds(bob, name, cfg.backend, min(cfg.num_envs, cfg.episodes), device, cfg.seed)
        for mode in cfg.modes:
            r = evaluate_bob(bob, name, cfg.backend, sim.num_envs, cfg.episodes, device, cfg.seed,
                             EVAL_MODES[mode], sim=sim)
            results[f"{name}/{mode}"] = r
            print(f"{name:<20} {mode:<8} {r['success_rate']:>8.3f}  [{r['ci99_low']:.3f}, {r['ci99_high']:.3f}]  "
                  f"{r['first_success_rate']:.3f} [{r['first_ci99_low']:.3f}, {r['first_ci99_high']:.3f}]  "
                  f"{r['later_success_rate']:.3f} [{r['later_ci99_low']:.3f}, {r['later_ci99_high']:.3f}]  "
                  f"{int(r['goals']):>5} {int(r['episodes']):>8}", flush=True)
        if cfg.json:
            _write_json(Path(cfg.json), cfg, origin, results)
    return results


def _write_json(path: Path, cfg: EvalConfig, origin: Origin, results: dict[str, dict[str, float]]) -> None:
    """The options, the checkpoint's origin and the results so far, replaced in one rename so that a crash leaves
    the last whole file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps({"options": dataclasses.asdict(cfg), "origin": origin._asdict(),
                               "results": results}, indent=1) + "\n")
    tmp.replace(path)
