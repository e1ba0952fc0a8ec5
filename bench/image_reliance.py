"""How much a hybrid's policy acts on its images: the KL between its action distribution on each world's own images
and on another world's images with the state kept, against the same with the state swapped and the images kept, over
the acting rows of a short self-play rollout on mujoco (both roles' own weights for the current and past players).

    MUJOCO_GL=egl PYTHONPATH=. python bench/image_reliance.py docs/results/h200-2026-12-24-s28/hybrid-agents-u99.pt

A policy that ignores its images reads a KL near 0 in the first column, whatever its holdouts say.
"""

from __future__ import annotations

import argparse
import dataclasses

import torch
from torch import Tensor

from asp.game import ALICE, BOB
from asp.learn.checkpoint import load_agents
from asp.learn.networks import STATE_KEYS, ActorCritic, MultiCategorical, Obs
from asp.learn.trainer import Trainer

NAMES = {ALICE: "Alice", BOB: "Bob"}


@torch.no_grad()
def policy_of(agent: ActorCritic, obs: Obs) -> MultiCategorical:
    """The agent's action distribution for rows `obs` from a fresh memory."""
    n = obs["robot"].shape[0]
    state = agent.initial_state(n, obs["robot"].device)
    done = torch.ones(n, dtype=torch.bool, device=obs["robot"].device)
    logits, _ = agent.policy(obs, (state.pi_h, state.pi_c), done, None, agent.embed_images(obs))
    return MultiCategorical(logits)


def kl(p: MultiCategorical, q: MultiCategorical) -> Tensor:
    """KL(p || q) per row, summed over the action's dimensions (at least 0: float rounding of equal rows reads below)."""
    return (p.logits.exp() * (p.logits - q.logits)).sum((-1, -2)).clamp_min(0.0)


def swapped(obs: Obs, keys: tuple[str, ...]) -> Obs:
    """obs with `keys` taken from the next row (the last row's from the first)."""
    return {k: v.roll(1, 0) if k in keys else v for k, v in obs.items()}


def main() -> None:
    """Per role: mean KL with the images swapped, with the state swapped, and the share of argmax actions each changes."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("agents", help="a hybrid run's agents (asp export --with-alice) or checkpoint")
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=120, help="rollout steps; the last half are measured")
    args = ap.parse_args()
    cfg, weights, update = load_agents(args.agents)
    if not cfg.vision:
        raise SystemExit(f"{args.agents} is a state-only run's: it has no cameras")
    cfg = dataclasses.replace(cfg, backend="mujoco", device="cpu", num_envs=args.num_envs, async_update=False,
                              init_from=None, init_from_state=False, progress=False)
    trainer = Trainer(cfg)
    for role in (ALICE, BOB):
        for agent in (trainer.agents[role], trainer.past[role]):
            agent.load_state_dict(weights[role])
    sums = {r: torch.zeros(4) for r in (ALICE, BOB)}
    rows = dict.fromkeys((ALICE, BOB), 0)
    for step in range(args.steps):
        trainer.collect_step()
        if step < args.steps // 2:
            continue
        seen = trainer.game.observe()
        for role, obs in ((ALICE, seen.alice), (BOB, seen.bob)):
            agent = trainer.agents[role]
            acting = (seen.role == role).nonzero().squeeze(-1)
            if len(acting) < 2:
                continue
            o = {k: obs[k][acting] for k in (*STATE_KEYS, *agent.cameras)}
            own = policy_of(agent, o)
            by_images, by_state = policy_of(agent, swapped(o, agent.cameras)), policy_of(agent, swapped(o, STATE_KEYS))
            sums[role] += torch.stack([kl(own, by_images).sum(), kl(own, by_state).sum(),
                                       (own.mode() != by_images.mode()).any(-1).float().sum(),
                                       (own.mode() != by_state.mode()).any(-1).float().sum()])
            rows[role] += len(acting)
    print(f"{args.agents}: update {update}; {args.num_envs} mujoco worlds, the last {args.steps - args.steps // 2} of "
          f"{args.steps} steps\n")
    print("| role | acting rows | KL, images swapped | KL, state swapped | argmax changed, images swapped | "
          "argmax changed, state swapped |\n|---|---|---|---|---|---|")
    for role in (ALICE, BOB):
        s = sums[role] / max(rows[role], 1)
        print(f"| {NAMES[role]} | {rows[role]} | {s[0]:.5f} | {s[1]:.4f} | {s[2]:.3f} | {s[3]:.3f} |")


if __name__ == "__main__":
    main()
