"""Hand-checked values and gradients of the PPO, value and ABC losses, and GAE against a loop."""

from __future__ import annotations

import math

import pytest
import torch

from asp.learn.losses import abc_loss, gae, masked_mean, ppo_policy_loss, value_loss


def _logp(ratios: list[float]) -> torch.Tensor:
    return torch.tensor([math.log(r) for r in ratios], dtype=torch.float64, requires_grad=True)


def test_ppo_policy_loss_clips_both_sides_and_both_signs() -> None:
    logp = _logp([0.5, 1.0, 1.5, 0.5, 1.5])
    logp_old = torch.zeros(5, dtype=torch.float64)
    adv = torch.tensor([1.0, 1.0, 1.0, -1.0, -1.0], dtype=torch.float64)
    loss = ppo_policy_loss(logp, logp_old, adv, clip=0.2)
    # min(rA, clip(r)A): 0.5, 1.0, 1.2 (clipped above), -0.8 (clipped below), -1.5
    assert loss.item() == pytest.approx(-(0.5 + 1.0 + 1.2 - 0.8 - 1.5) / 5)
    loss.backward()
    # d/dlogp of -rA/5 where unclipped, 0 where the clipped branch is taken
    expected = torch.tensor([-0.5 / 5, -1.0 / 5, 0.0, 0.0, 1.5 / 5], dtype=torch.float64)
    torch.testing.assert_close(logp.grad, expected)


def test_ppo_policy_loss_mask_ignores_padding() -> None:
    logp = torch.tensor([0.1, 50.0, -0.1])
    logp_old = torch.zeros(3)
    adv = torch.tensor([2.0, 1e6, -1.0])
    mask = torch.tensor([True, False, True])
    expected = ppo_policy_loss(logp[mask], logp_old[mask], adv[mask])
    torch.testing.assert_close(ppo_policy_loss(logp, logp_old, adv, mask=mask), expected)


def test_abc_loss_advantage_one_clips_only_above() -> None:
    logp = _logp([0.5, 1.0, 1.5])
    logp_old = torch.zeros(3, dtype=torch.float64)
    loss = abc_loss(logp, logp_old, clip=0.2)
    # min(r, clip(r, 0.8, 1.2)) = 0.5, 1.0, 1.2
    assert loss.item() == pytest.approx(-(0.5 + 1.0 + 1.2) / 3)
    loss.backward()
    assert logp.grad is not None
    torch.testing.assert_close(
        logp.grad, torch.tensor([-0.5 / 3, -1.0 / 3, 0.0], dtype=torch.float64))
    assert logp.grad[2] == 0.0


def test_abc_loss_unclipped_is_negative_mean_logp() -> None:
    logp = torch.tensor([-1.0, -2.5, -0.25])
    logp_old = torch.tensor([-3.0, 0.0, 4.0])
    loss = abc_loss(logp, logp_old, clipped=False)
    assert loss.item() == pytest.approx((1.0 + 2.5 + 0.25) / 3)
    mask = torch.tensor([True, False, True])
    assert abc_loss(logp, logp_old, clipped=False, mask=mask).item() == pytest.approx(0.625)


def test_abc_loss_mask() -> None:
    logp = torch.tensor([math.log(1.1), 100.0])
    loss = abc_loss(logp, torch.zeros(2), mask=torch.tensor([True, False]))
    assert loss.item() == pytest.approx(-1.1)


def test_value_loss_plain_and_clipped() -> None:
    v = torch.tensor([1.0, 2.2])
    returns = torch.zeros(2)
    assert value_loss(v, returns).item() == pytest.approx(0.5 * (1.0 + 4.84) / 2)
    v_old = torch.tensor([2.0, 2.0])
    # clipped values 1.5 and 2.2: errors max(1, 2.25) and max(4.84, 4.84)
    assert value_loss(v, returns, v_old, clip=0.5).item() == pytest.approx(
        0.5 * (2.25 + 4.84) / 2)
    mask = torch.tensor([False, True])
    assert value_loss(v, returns, mask=mask).item() == pytest.approx(0.5 * 4.84)


def test_masked_mean_empty_mask_is_zero() -> None:
    assert masked_mean(torch.ones(3), torch.zeros(3, dtype=torch.bool)).item() == 0.0


def _gae_by_sums(rewards, values, dones, last_value, gamma, lam):
    """A_t = sum_k (gamma lam)^(k-t) delta_k, stopping after the first done; explicit sums."""
    t_len, n = rewards.shape
    adv = torch.zeros_like(values)
    for env in range(n):
        for t in range(t_len):
            total, weight = 0.0, 1.0
            for k in range(t, t_len):
                nxt = last_value[env] if k + 1 == t_len else values[k + 1, env]
                nonterminal = 0.0 if dones[k, env] else 1.0
                delta = rewards[k, env] + gamma * nxt * nonterminal - values[k, env]
                total += weight * delta
                if dones[k, env]:
                    break
                weight *= gamma * lam
            adv[t, env] = total
    return adv, adv + values


def test_gae_matches_direct_sums_with_dones() -> None:
    g = torch.Generator().manual_seed(3)
    rewards = torch.randn(7, 3, generator=g, dtype=torch.float64)
    values = torch.randn(7, 3, generator=g, dtype=torch.float64)
    dones = torch.rand(7, 3, generator=g) < 0.3
    dones[2, 0] = True
    dones[6, 1] = True
    last_value = torch.randn(3, generator=g, dtype=torch.float64)
    adv, ret = gae(rewards, values, dones, last_value, gamma=0.9, lam=0.8)
    exp_adv, exp_ret = _gae_by_sums(rewards, values, dones, last_value, 0.9, 0.8)
    torch.testing.assert_close(adv, exp_adv)
    torch.testing.assert_close(ret, exp_ret)


def test_gae_single_step_by_hand() -> None:
    adv, ret = gae(torch.tensor([[1.0, 1.0]]), torch.tensor([[0.5, 0.5]]),
                   torch.tensor([[False, True]]), torch.tensor([2.0, 2.0]), gamma=0.5, lam=0.9)
    torch.testing.assert_close(adv, torch.tensor([[1.0 + 0.5 * 2.0 - 0.5, 1.0 - 0.5]]))
    torch.testing.assert_close(ret, torch.tensor([[2.0, 1.0]]))


def test_gae_with_mask_equals_gae_on_compacted_chains() -> None:
    g = torch.Generator().manual_seed(4)
    t_len, n = 9, 4
    rewards = torch.randn(t_len, n, generator=g, dtype=torch.float64)
    values = torch.randn(t_len, n, generator=g, dtype=torch.float64)
    dones = torch.rand(t_len, n, generator=g) < 0.25
    mask = torch.rand(t_len, n, generator=g) < 0.6
    mask[:, 3] = False
    last_value = torch.randn(n, generator=g, dtype=torch.float64)
    adv, ret = gae(rewards, values, dones, last_value, 0.95, 0.9, mask=mask)
    for env in range(n):
        idx = torch.nonzero(mask[:, env]).squeeze(-1)
        assert torch.all(adv[~mask[:, env], env] == 0) and torch.all(ret[~mask[:, env], env] == 0)
        if len(idx) == 0:
            continue
        a, r = gae(rewards[idx, env:env + 1], values[idx, env:env + 1], dones[idx, env:env + 1],
                   last_value[env:env + 1], 0.95, 0.9)
        torch.testing.assert_close(adv[idx, env], a[:, 0])
        torch.testing.assert_close(ret[idx, env], r[:, 0])
    # a masked step's reward and done do not matter
    rewards2, dones2 = rewards.clone(), dones.clone()
    rewards2[~mask] = 1e3
    dones2[~mask] = ~dones2[~mask]
    adv2, _ = gae(rewards2, values, dones2, last_value, 0.95, 0.9, mask=mask)
    torch.testing.assert_close(adv2, adv)


def _gae_step_by_step(rewards, values, dones, last_value, gamma, lam, mask):  # noqa: ANN001, ANN202
    """The recurrence a step at a time, each step's successor carried along the chain (gae's form before its TD
    errors were vectorized)."""
    nonterminal = 1.0 - dones.to(values.dtype)
    advantages = torch.zeros_like(values)
    next_value, next_adv = last_value, torch.zeros_like(last_value)
    for t in reversed(range(rewards.shape[0])):
        delta = rewards[t] + gamma * next_value * nonterminal[t] - values[t]
        adv = delta + gamma * lam * nonterminal[t] * next_adv
        advantages[t] = torch.where(mask[t], adv, torch.zeros_like(adv))
        next_value = torch.where(mask[t], values[t], next_value)
        next_adv = torch.where(mask[t], adv, next_adv)
    return advantages, torch.where(mask, advantages + values, torch.zeros_like(values))


def test_gae_is_the_step_by_step_recurrence_to_the_bit() -> None:
    """float32 over 160 steps, a masked step's reward NaN: the same-metrics fixture needs the same bits."""
    g = torch.Generator().manual_seed(5)
    t_len, n = 160, 32
    rewards, values = torch.randn(t_len, n, generator=g), torch.randn(t_len, n, generator=g)
    dones, mask = torch.rand(t_len, n, generator=g) < 0.05, torch.rand(t_len, n, generator=g) < 0.7
    mask[:, 0] = False
    rewards[~mask] = float("nan")
    last_value = torch.randn(n, generator=g)
    got = gae(rewards, values, dones, last_value, 0.998, 0.95, mask=mask)
    want = _gae_step_by_step(rewards, values, dones, last_value, 0.998, 0.95, mask)
    assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
