"""Behaviour cloning of the scripted push-1 solver, for learning gate (b): demos, BC (+ DAgger) and evaluation.

The solver (`tests.game.solvers.StatePickPlace`) is a function of Bob's observation, so a policy
that fits its binned actions on the states it visits can solve what it solves. What limits the
clone is the number of distinct demonstrations, not the fit: measured on one seed, 63 demos fit
to logp -0.4 a step but solve 0.24 of unseen first goals, 243 demos 0.71 (argmax) / 0.77 (sampled),
365 demos 0.76 / 0.84. DAgger (`agent_driver`: the clone drives, the solver labels) did not help
at 63 demos.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch

from asp.actions import actions_to_bins, bins_to_actions
from asp.backends.base import Backend
from asp.game.holdouts import Holdout, load_holdout
from asp.game.holdouts.game import HoldoutGame, make_holdout_backend, play_holdout
from asp.game.observations import Obs
from asp.learn.evaluate import bob_policy
from asp.learn.networks import ActorCritic
from asp.learn.storage import DemoStorage
from tests.game.solvers import StatePickPlace

OBS_KEYS = ("robot", "objects", "obj_mask")

Driver = Callable[[Obs, torch.Tensor, torch.Tensor], torch.Tensor]
"""driver(bob_obs, expert_bins, episode_start) -> the bins (N, 6) actually played"""


def push1_first_goal(num_envs: int, seed: int = 0) -> tuple[Holdout, Backend]:
    """push-1 cut to its first goal (one goal an episode), and a mujoco backend for it."""
    holdout = dataclasses.replace(load_holdout("push-1"), goals_per_episode=1)
    return holdout, make_holdout_backend(holdout, "mujoco", num_envs=num_envs, seed=seed)


def expert_driver(obs: Obs, expert: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """Play the solver's own bins (plain behaviour cloning's demonstrations)."""
    return expert


def agent_driver(agent: ActorCritic, num_envs: int, deterministic: bool = True) -> Driver:
    """Play the agent's bins (DAgger: the agent chooses where to go, the solver labels it)."""
    state = agent.initial_state(num_envs)

    def drive(obs: Obs, expert: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        nonlocal state
        with torch.no_grad():
            bins, _, _, state = agent.act(obs, state, start, deterministic=deterministic)
        return bins

    return drive


def labelled_episodes(holdout: Holdout, sim: Backend, drive: Driver, seed: int = 0, solved_only: bool = False,
                      max_steps: int | None = None) -> tuple[DemoStorage, float]:
    """One first-goal episode per world, played by `drive` (for at most `max_steps`), every step labelled
    with the solver's bins; and the share of episodes solved. `solved_only` keeps only the solved ones."""
    game = HoldoutGame(sim, holdout, seed=seed, auto_reset=False)
    solver = StatePickPlace(sim.spec)
    obs, labels, live = [], [], []
    solved = torch.zeros(sim.num_envs, dtype=torch.bool)
    start = torch.ones(sim.num_envs, dtype=torch.bool)
    while game.active.any() and len(obs) != max_steps:
        o = {k: v for k, v in game.observe().bob.items() if k in OBS_KEYS}
        expert = actions_to_bins(solver.act(o))
        played = drive(o, expert, start)
        obs.append(o)
        labels.append(expert)
        live.append(game.active.clone())
        solved |= game.step(bins_to_actions(played)).bob_success
        start = torch.zeros_like(start)
    keep = solved if solved_only else torch.ones_like(solved)
    mask = torch.stack(live)[:, keep]
    length = int(mask.any(1).nonzero().max()) + 1
    stacked = {k: torch.stack([o[k] for o in obs[:length]])[:, keep] for k in OBS_KEYS}
    demos = DemoStorage(stacked, torch.stack(labels[:length])[:, keep], mask[:length])
    return demos, float(solved.float().mean())


def merge(a: DemoStorage, b: DemoStorage) -> DemoStorage:
    """Both demo sets side by side (the shorter padded with masked steps)."""
    length = max(a.mask.shape[0], b.mask.shape[0])

    def pad(x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, x[-1:].expand(length - x.shape[0], *x.shape[1:])]) if x.shape[0] < length else x

    def side(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return torch.cat([pad(x), pad(y)], 1)

    mask = torch.cat([pad(a.mask) & (torch.arange(length) < a.mask.shape[0]).unsqueeze(-1),
                      pad(b.mask) & (torch.arange(length) < b.mask.shape[0]).unsqueeze(-1)], 1)
    return DemoStorage({k: side(a.obs[k], b.obs[k]) for k in OBS_KEYS}, side(a.actions, b.actions), mask)


def behaviour_clone(agent: ActorCritic, demos: DemoStorage, steps: int, lr: float = 1e-2, batch: int = 64,
                    beta2: float = 0.9, seed: int = 0) -> list[float]:
    """Fit Bob's policy to the demos by maximum likelihood over whole sequences (`batch` demos a step, of like
    length); the mean log-likelihood per step.

    Each step takes a random window of `batch` demos in length order and runs the LSTM over its longest one's steps
    only: with the solver's demos 62 of 162 steps live on average, a step costs about half of one over random
    demos padded to the longest (~40 against 79 ms on two cores), so the fit gets twice the steps in the gate's
    time (session 19: 1,200 steps gave argmax 0.87-0.93 over five network seeds, where 600 random batches gave
    0.41-0.76 over three). Only live steps count in the loss. Adam's second moment forgets fast (beta2 0.9): with
    the usual 0.999 it remembers the first steps' large gradients and the fit stalls (session 4, 500 steps at lr
    5e-3: demo logp -5.05 with 0.999, -3.79 with 0.9).
    """
    agent.update_normalizers(demos.obs, demos.mask)
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(agent.policy.parameters(), lr=lr, betas=(0.9, beta2))
    lengths = demos.mask.sum(0)
    order = torch.argsort(lengths, stable=True)
    batch = min(batch, demos.num_demos)
    history = []
    for _ in range(steps):
        first = int(torch.randint(demos.num_demos - batch + 1, (1,), generator=gen))
        idx = order[first:first + batch]
        live = int(lengths[idx].max())
        obs = {k: v[:live, idx] for k, v in demos.obs.items()}
        mask = demos.mask[:live, idx]
        logp, _ = agent.policy_sequence(obs, agent.initial_state(idx.numel()), demos.starts[:live, idx],
                                        demos.actions[:live, idx])
        loss = -logp[mask].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(-loss.item())
    return history


def first_goal_success(agent: ActorCritic, holdout: Holdout, sim: Backend, deterministic: bool,
                       seed: int = 1) -> float:
    """Bob's first-goal success over one episode per world (argmax or sampled actions), on unseen starts."""
    agent.eval()
    res = play_holdout(sim, holdout, bob_policy(agent, sim.num_envs, torch.device("cpu"), deterministic), sim.num_envs,
                   seed=seed)
    agent.train()
    return float(res["first_success_rate"])
