"""Where a trained Bob's entropy sits: each action head's entropy and top-bin probability on a holdout's steps.

`PYTHONPATH=. python bench/head_entropy.py BOB [--holdout push-1] [--episodes 20] [--num-envs 10]` plays argmax
episodes of the holdout on the CPU mujoco backend, as `asp eval` does, and prints per head (TCP x, y, z, wrist
yaw, pitch, gripper) the mean entropy of the distribution Bob acted from (uniform: ln 11 = 2.398), the mean
probability of its most likely bin, and how often the argmax bin is the middle one (no motion). Session 27's Bob
summed to 13.81 of 14.39 in training while solving 95% of push-1: this says which heads hold it.
"""

from __future__ import annotations

import argparse
import math

import torch

from asp.actions import ACTION_DIM, NUM_BINS
from asp.learn.evaluate import evaluate_bob, load_bob

HEADS = ("x", "y", "z", "yaw", "pitch", "gripper")


def main(path: str, holdout: str, episodes: int, num_envs: int) -> None:
    """One table: a row a head."""
    torch.set_num_threads(1)
    agent = load_bob(path, torch.device("cpu"))
    seen: list[torch.Tensor] = []
    step = agent.policy.forward

    def recording(*args: object, **kwargs: object) -> object:
        logits, state = step(*args, **kwargs)
        seen.append(logits.detach().reshape(-1, ACTION_DIM, NUM_BINS))
        return logits, state

    agent.policy.forward = recording
    res = evaluate_bob(agent, holdout, "mujoco", num_envs=num_envs, episodes=episodes, device=torch.device("cpu"))
    p = torch.cat(seen).softmax(-1)
    entropy = -(p * p.clamp_min(1e-12).log()).sum(-1)
    middle = p.argmax(-1) == NUM_BINS // 2
    print(f"{path}: {holdout} argmax success {res['success_rate']:.3f} over {res['goals']:.0f} goals, "
          f"{p.shape[0]:,} steps; entropy summed {entropy.sum(-1).mean():.2f} of {ACTION_DIM * math.log(NUM_BINS):.2f}")
    print("| head | entropy (of 2.398) | top bin's probability | argmax the middle bin |")
    print("|---|---|---|---|")
    for i, name in enumerate(HEADS):
        print(f"| {name} | {entropy[:, i].mean():.3f} | {p[:, i].max(-1).values.mean():.3f} | "
              f"{middle[:, i].float().mean():.3f} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bob")
    parser.add_argument("--holdout", default="push-1")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--num-envs", type=int, default=10)
    args = parser.parse_args()
    main(args.bob, args.holdout, args.episodes, args.num_envs)
