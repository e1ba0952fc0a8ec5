"""Every row of the paper's reward table (appendix A.2, table 1), Bob's per-object reward, the timestep variant."""

from __future__ import annotations

import pytest
import torch

from asp.game.rewards import (
    RewardConfig,
    alice_goal_reward,
    alice_timestep_reward,
    bob_object_reward,
    bob_success_reward,
)

T, F = True, False


@pytest.mark.parametrize(
    ("valid", "out_of_zone", "bob_failed", "alice"),
    [
        (F, F, F, 0.0),  # invalid goal: 0 (Bob does not play)
        (F, F, T, 0.0),
        (T, T, T, 1 - 3 + 5),  # out-of-zone, Bob fails
        (T, T, F, 1 - 3 + 0),  # out-of-zone, Bob succeeds
        (T, F, T, 1 + 5),  # valid, Bob fails
        (T, F, F, 1 + 0),  # valid, Bob succeeds
    ],
)
def test_alice_reward_table(valid: bool, out_of_zone: bool, bob_failed: bool, alice: float) -> None:
    r = alice_goal_reward(torch.tensor([valid]), torch.tensor([out_of_zone]), torch.tensor([bob_failed]))
    assert r.tolist() == [alice]


def test_bob_success_reward_is_five_only_on_success() -> None:
    assert bob_success_reward(torch.tensor([True, False])).tolist() == [5.0, 0.0]


def test_bob_per_object_reward_counts_entering_and_leaving() -> None:
    prev = torch.tensor([[False, False, True], [True, True, False]])
    now = torch.tensor([[True, False, True], [False, True, False]])
    mask = torch.ones(2, 3, dtype=torch.bool)
    assert bob_object_reward(now, prev, mask).tolist() == [1.0, -1.0]


def test_bob_per_object_reward_ignores_padding() -> None:
    prev = torch.tensor([[False, False]])
    now = torch.tensor([[True, True]])
    assert bob_object_reward(now, prev, torch.tensor([[True, False]])).tolist() == [1.0]


def test_per_object_rewards_sum_to_at_most_one_per_object_over_a_turn() -> None:
    g = torch.Generator().manual_seed(0)
    mask = torch.ones(4, 3, dtype=torch.bool)
    prev = torch.zeros(4, 3, dtype=torch.bool)
    total = torch.zeros(4)
    for _ in range(50):
        now = torch.rand(4, 3, generator=g) < 0.5
        total += bob_object_reward(now, prev, mask)
        prev = now
        assert (total <= 3).all() and (total >= 0).all()
    assert torch.equal(total, prev.float().sum(-1)), "the sum is the number of objects in place now"


@pytest.mark.parametrize(
    ("valid", "out_of_zone", "bob_steps", "expected"),
    [(F, F, 500, 0.0), (T, F, 50, 1.0), (T, F, 300, 1.0 + 0.01 * 200), (T, T, 300, 1.0 - 3.0 + 2.0)],
)
def test_timestep_variant(valid: bool, out_of_zone: bool, bob_steps: int, expected: float) -> None:
    r = alice_timestep_reward(torch.tensor([valid]), torch.tensor([out_of_zone]), torch.tensor([bob_steps]), 100)
    assert r.tolist() == pytest.approx([expected])


def test_reward_config_rejects_unknown_variants() -> None:
    assert RewardConfig(variant="timestep").variant == "timestep"
    with pytest.raises(ValueError, match="variant"):
        RewardConfig(variant="dense")
