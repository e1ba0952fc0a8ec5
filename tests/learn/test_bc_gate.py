"""Learning gate (b): behaviour cloning of the scripted push-1 solver shows that Bob's observations and
network can hold a push-1 policy (under two minutes on two cores; pytest -s shows the numbers)."""

from __future__ import annotations

import pytest

from tests.learn.bc import (
    behaviour_clone,
    expert_driver,
    first_goal_success,
    labelled_episodes,
    push1_first_goal,
)
from tests.learn.tasks import small_bob

pytestmark = pytest.mark.slow

DEMOS = 384
"""worlds of solver demonstrations: the clone's success grows with their number (see tests/learn/bc.py)"""
EVAL_WORLDS = 128
BC_STEPS = 1200


def test_b_behaviour_cloning_of_the_scripted_solver_reaches_0_8_on_push_1_first_goals() -> None:
    holdout, sim = push1_first_goal(DEMOS)
    demos, solver = labelled_episodes(holdout, sim, expert_driver, seed=0, solved_only=True)
    bob = small_bob(seed=0)
    logp = behaviour_clone(bob, demos, BC_STEPS)
    _, eval_sim = push1_first_goal(EVAL_WORLDS, seed=1)
    argmax = first_goal_success(bob, holdout, eval_sim, deterministic=True)
    sampled = first_goal_success(bob, holdout, eval_sim, deterministic=False)
    print(f"push-1 first goals: solver {solver:.3f} ({demos.num_demos} demos), BC argmax {argmax:.3f}, "
          f"sampled {sampled:.3f} over {EVAL_WORLDS} unseen worlds (demo logp {logp[0]:.2f} -> {logp[-1]:.2f})")
    assert solver >= 0.9
    assert sampled >= 0.8
    assert argmax >= 0.7
