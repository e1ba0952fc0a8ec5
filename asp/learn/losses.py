"""PPO, value, ABC losses and GAE as pure tensor functions (checkable by hand).

Every loss takes an optional boolean ``mask`` of the same shape as its inputs: steps with
mask False (padding, or steps that were another role's turn) count neither in the sum nor in
the number of steps averaged over.
"""

from __future__ import annotations

import torch
from torch import Tensor


def masked_mean(x: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean of x over the entries where mask is True (0 when there are none)."""
    if mask is None:
        return x.mean()
    mask = mask.to(torch.bool)
    if mask.shape != x.shape:
        raise ValueError(f"mask shape {tuple(mask.shape)} != input shape {tuple(x.shape)}")
    total = torch.where(mask, x, torch.zeros_like(x)).sum()
    return total / mask.sum().clamp(min=1).to(x.dtype)


def ppo_policy_loss(logp: Tensor, logp_old: Tensor, adv: Tensor, clip: float = 0.2,
                    mask: Tensor | None = None) -> Tensor:
    """PPO clipped surrogate -mean(min(r A, clip(r, 1 - c, 1 + c) A)), r = exp(logp - logp_old)."""
    ratio = torch.exp(logp - logp_old)
    surrogate = torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
    return -masked_mean(surrogate, mask)


def value_loss(v: Tensor, returns: Tensor, v_old: Tensor | None = None,
               clip: float | None = None, mask: Tensor | None = None) -> Tensor:
    """0.5 * mean squared error; with v_old and clip, PPO2's 0.5 * mean(max(e^2, e_clipped^2))."""
    err = (v - returns).square()
    if v_old is not None and clip is not None:
        v_clipped = v_old + (v - v_old).clamp(-clip, clip)
        err = torch.max(err, (v_clipped - returns).square())
    return 0.5 * masked_mean(err, mask)


def abc_loss(logp: Tensor, logp_old: Tensor, clip: float = 0.2, clipped: bool = True,
             mask: Tensor | None = None) -> Tensor:
    """Alice behavioural cloning loss: the PPO surrogate with advantage 1, or naive BC.

    ``logp`` is Bob's current log-likelihood of Alice's demonstrated actions, ``logp_old`` his
    behaviour policy's at collection time. Clipped: -mean(min(r, clip(r, 1 - eps, 1 + eps))),
    so once r exceeds 1 + eps the step gives no more gradient (the policy has moved far
    enough towards the demonstration this update), while below 1 - eps it still pulls the
    likelihood up. Unclipped (the paper's "no BC clipping" ablation): -mean(logp).
    """
    if not clipped:
        return -masked_mean(logp, mask)
    ratio = torch.exp(logp - logp_old)
    return -masked_mean(torch.min(ratio, ratio.clamp(1.0 - clip, 1.0 + clip)), mask)


def gae(rewards: Tensor, values: Tensor, dones: Tensor, last_value: Tensor,
        gamma: float = 0.998, lam: float = 0.95,
        mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Generalized advantage estimation on (T, N) tensors; returns (advantages, returns).

    ``dones[t]`` True means the episode ended after step t: no bootstrapping from step t + 1.
    ``last_value`` (N,) is the value of the observation after the last step.

    With ``mask`` (T, N), steps where it is False are skipped: each env's valid steps form
    their own chain (the next valid step is the successor, the discount counts valid steps
    only), a skipped step's reward and done are ignored, and its advantage and return are 0.
    """
    if not (rewards.shape == values.shape == dones.shape) or rewards.dim() != 2:
        raise ValueError(
            f"rewards, values, dones must share a (T, N) shape; got {tuple(rewards.shape)}, "
            f"{tuple(values.shape)}, {tuple(dones.shape)}"
        )
    if last_value.shape != rewards.shape[1:]:
        raise ValueError(f"last_value shape {tuple(last_value.shape)} != (N,) {rewards.shape[1:]}")
    nonterminal = 1.0 - dones.to(values.dtype)
    t_len = rewards.shape[0]
    valid = torch.ones_like(dones, dtype=torch.bool) if mask is None else mask.to(torch.bool)
    # each step's successor: the next valid step's value (last_value past the last); then the TD errors and the
    # advantage's discount for all steps at once, so that the recurrence left is three kernels a step, not twelve
    steps = torch.arange(t_len, device=values.device).unsqueeze(-1).expand_as(valid)
    at = torch.where(valid, steps, t_len).flip(0).cummin(0).values.flip(0)
    after = torch.cat([at[1:], torch.full_like(at[:1], t_len)])
    next_value = torch.cat([values, last_value.to(values.dtype).unsqueeze(0)]).gather(0, after)
    delta = rewards + gamma * next_value * nonterminal - values
    discount = gamma * lam * nonterminal
    advantages = torch.empty_like(values)
    next_adv = torch.zeros_like(values[0])
    for t in reversed(range(t_len)):
        torch.add(delta[t], discount[t] * next_adv, out=advantages[t])
        next_adv = torch.where(valid[t], advantages[t], next_adv)
    advantages = torch.where(valid, advantages, 0.0)
    returns = torch.where(valid, advantages + values, 0.0)
    return advantages, returns
