"""Learning gates on the real mujoco backend: each asserts a learned outcome in under two minutes on two cores.

(a) PPO lifts Bob on the near-block push (tests/learn/tasks.py) from its random rate to well above;
(b) behaviour cloning of the scripted solver's push-1 first goals shows that observations and network
    can hold a push-1 policy; (c) Alice learns to set valid goals in the real self-play trainer.
They print their numbers (pytest -s shows them).
"""

from __future__ import annotations

import pytest

from tests.learn.tasks import NearBlockPush, alice_validity_windows, small_bob, success_rate, train_bob

pytestmark = pytest.mark.slow


def test_a_ppo_lifts_bob_on_the_near_block_push_from_random_to_at_least_0_4() -> None:
    task = NearBlockPush(64, seed=0)
    bob = small_bob(seed=0)
    before = success_rate(task, bob)
    train_bob(task, bob, updates=100)
    after = success_rate(task, bob)
    print(f"near-block push, sampled success over 60 steps x 64 worlds: before {before:.3f}, "
          f"after 100 PPO updates {after:.3f}")
    assert before < 0.2
    assert after >= 0.4


def test_c_alice_learns_to_set_valid_goals_in_the_real_self_play_trainer() -> None:
    """Alice's valid-goal rate over windows of 20 updates: near random at first, well above it at the end.

    200 updates: at 160 the last window ranged 0.24-0.50 over seeds 0-3 (it climbs steeply there), at 200 0.59-0.76
    (docs/results.md, "Gate (c)'s length")."""
    windows = alice_validity_windows()
    print("Alice's goal validity per 20 updates: " + ", ".join(f"{w:.3f}" for w in windows))
    assert windows[0] < 0.1
    assert windows[-1] >= 0.3 and windows[-1] > 4 * windows[0]
