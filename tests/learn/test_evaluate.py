"""Evaluation repeats: a sampled evaluation draws from its own seeded generator, not torch's global one."""

from __future__ import annotations

import torch

from asp.game.holdouts.game import HoldoutGame, make_holdout_backend
from asp.learn.evaluate import bob_policy
from tests.learn.tasks import small_bob


def test_sampled_bob_policy_repeats_with_its_seed_whatever_the_global_rng() -> None:
    bob = small_bob(seed=3)
    game = HoldoutGame(make_holdout_backend("push-1", "mujoco", num_envs=4), "push-1")
    obs = game.observe().bob
    start = torch.ones(4, dtype=torch.bool)
    played = []
    for global_seed in (0, 1):
        torch.manual_seed(global_seed)
        policy = bob_policy(bob, 4, torch.device("cpu"), deterministic=False, seed=5)
        played.append(torch.stack([policy(obs, start) for _ in range(3)]))
    torch.testing.assert_close(played[0], played[1])
    other = bob_policy(bob, 4, torch.device("cpu"), deterministic=False, seed=6)
    assert not torch.equal(played[0][0], other(obs, start))
