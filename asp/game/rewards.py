"""The paper's reward table for one goal (appendix A.2, table 1), as small batched functions.

| Alice          | Bob     | Alice reward | Bob reward               |
|----------------|---------|--------------|--------------------------|
| invalid goal   | -       | 0            | -                        |
| out-of-zone    | failure | 1 - 3 + 5    | 0 + per-object reward    |
| out-of-zone    | success | 1 - 3 + 0    | 5 + per-object reward    |
| valid          | failure | 1 + 5        | 0 + per-object reward    |
| valid          | success | 1 + 0        | 5 + per-object reward    |

Bob's per-object reward is the change in the number of objects at their goals since the last
step (robogym's `num_success - previous_num_success`): +1 for an object that enters its goal,
-1 for one that leaves it, so that over a turn it sums to at most +1 per object. Skipped
turns (after Bob failed once in the episode) count as failures for Alice.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

VALID_GOAL_REWARD = 1.0
OUT_OF_ZONE_PENALTY = -3.0
BOB_FAILED_REWARD = 5.0
OBJECT_REWARD = 1.0
SUCCESS_REWARD = 5.0
TIMESTEP_SCALE = 0.01

REWARD_VARIANTS = ("game", "timestep")


@dataclass(frozen=True)
class RewardConfig:
    """Which reward Alice gets for a goal: the paper's game reward or the timestep-based one."""

    variant: str = "game"
    """'game': +5 when Bob fails (the paper); 'timestep': scale * max(0, t_Bob - t_Alice) instead"""
    time_scale: float = TIMESTEP_SCALE
    """Sukhbaatar et al.'s time reward scale (the paper's ablation uses 0.01)"""

    def __post_init__(self) -> None:
        if self.variant not in REWARD_VARIANTS:
            raise ValueError(f"reward variant must be one of {REWARD_VARIANTS}, got {self.variant!r}")


def alice_goal_reward(valid: torch.Tensor, out_of_zone: torch.Tensor, bob_failed: torch.Tensor) -> torch.Tensor:
    """(N,) Alice's reward for one goal: 0 if invalid, else 1, -3 more out of zone, +5 more if Bob failed."""
    r = VALID_GOAL_REWARD + OUT_OF_ZONE_PENALTY * out_of_zone.float() + BOB_FAILED_REWARD * bob_failed.float()
    return torch.where(valid, r, torch.zeros_like(r))


def alice_timestep_reward(
    valid: torch.Tensor,
    out_of_zone: torch.Tensor,
    bob_steps: torch.Tensor,
    alice_steps: torch.Tensor | int,
    scale: float = TIMESTEP_SCALE,
) -> torch.Tensor:
    """(N,) the timestep variant: the validity shaping (1, -3) plus scale * max(0, t_Bob - t_Alice).

    After Sukhbaatar et al. (2017), R_A = gamma * max(0, t_B - t_A); a failed or skipped turn
    counts Bob's full timeout as t_B.
    """
    time = scale * (bob_steps.float() - torch.as_tensor(alice_steps, device=bob_steps.device).float()).clamp_min(0)
    r = VALID_GOAL_REWARD + OUT_OF_ZONE_PENALTY * out_of_zone.float() + time
    return torch.where(valid, r, torch.zeros_like(r))


def bob_object_reward(at_goal: torch.Tensor, prev_at_goal: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(N,) +1 per real object that entered its goal this step, -1 per one that left it."""
    delta = at_goal.float() - prev_at_goal.float()
    return OBJECT_REWARD * (delta * mask.float()).sum(-1)


def bob_success_reward(success: torch.Tensor) -> torch.Tensor:
    """(N,) +5 where all objects are in place (Bob's turn ends); 0 otherwise, also on timeout."""
    return SUCCESS_REWARD * success.float()
