"""Evaluation: a sampled evaluation repeats (its own seeded generator, not torch's global one); the shipped Bob
still scores; --json keeps the numbers."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from asp.game.holdouts.game import HoldoutGame, make_holdout_backend
from asp.learn.config import EvalConfig
from asp.learn.evaluate import bob_policy, eval_command, evaluate_bob, load_bob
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


SHIPPED_BOB = Path(__file__).parents[2] / "docs/results/bob.pt"


def test_the_shipped_bob_still_solves_push_1_goals_on_mujoco() -> None:
    """The Bob that make demo renders (trained on warp, push-1 0.956 over these 100 episodes) keeps his skill: a
    change to the observations, the normalizers or the networks that he no longer fits drops him to a random Bob's
    0.000."""
    res = evaluate_bob(load_bob(str(SHIPPED_BOB), torch.device("cpu")), "push-1", "mujoco", num_envs=50,
                       episodes=100, device=torch.device("cpu"), seed=0)
    print(f"shipped Bob, push-1 on mujoco: {res['success_rate']:.3f} over {res['goals']:.0f} goals")
    assert res["success_rate"] >= 0.75  # 99% interval of his 100-episode score: [0.924, 0.975]


def test_eval_writes_what_it_prints_to_json(tmp_path: Path) -> None:
    """--json holds the options, the checkpoint's origin and each holdout's numbers, the same as returned (and
    printed)."""
    out = tmp_path / "evals" / "bob.json"
    cfg = EvalConfig(checkpoint=str(SHIPPED_BOB), holdout="nudge-1", episodes=2, num_envs=2, modes=("argmax",),
                     json=str(out))
    results = eval_command(cfg)
    written = json.loads(out.read_text())
    assert written["options"]["holdout"] == "nudge-1" and written["options"]["episodes"] == 2
    assert written["results"] == results and set(results) == {"nudge-1/argmax"}
    shipped = torch.load(SHIPPED_BOB, map_location="cpu", weights_only=False)
    assert written["origin"] == {"run": Path(shipped["config"]["run_dir"]).name,
                                     "update": shipped["update_count"], "env_steps": shipped["env_steps"]}
    assert 0.0 <= results["nudge-1/argmax"]["success_rate"] <= 1.0 and results["nudge-1/argmax"]["episodes"] == 2
    assert not list(out.parent.glob("*.tmp"))
