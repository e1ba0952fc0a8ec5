"""Bob-only holdout episodes and `evaluate`: goals in sequence, termination on failure, the success rate."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import asp
from asp.game.holdouts import load_holdout
from asp.game.holdouts.game import HoldoutGame, make_holdout_backend, play_holdout
from asp.game.observations import OBJECT_DIM
from tests.game.solvers import PickPlaceSolver


def quick(name: str, steps: int = 1):
    """The holdout with Bob's timeout cut to `steps` per object."""
    return dataclasses.replace(load_holdout(name), bob_steps_per_object=steps)


def teleport_to_goals(sim, goal_pos: torch.Tensor, goal_quat: torch.Tensor, env_ids: torch.Tensor) -> None:
    """A perfect Bob: put the objects of env_ids exactly at the given goal poses, at rest."""
    if env_ids.numel() == 0:
        return
    s = sim.get_state()
    zero = torch.zeros_like(s.obj_linvel)
    new = dataclasses.replace(s, obj_pos=goal_pos.to(s.obj_pos.dtype), obj_quat=goal_quat.to(s.obj_quat.dtype),
                              obj_linvel=zero, obj_angvel=zero)
    sim.set_state(new.index(env_ids), env_ids)


def test_holdout_game_presents_unsolved_goals_to_bob() -> None:
    sim = make_holdout_backend("push-2", num_envs=2)
    game = HoldoutGame(sim, "push-2", seed=0)
    obs = game.observe()
    assert obs.role.tolist() == [1, 1]
    goal = obs.bob["objects"][..., OBJECT_DIM:OBJECT_DIM + 3]
    assert torch.allclose(goal.double(), game.goals.pos, atol=1e-6)
    dist = (sim.get_state().obj_pos - game.goals.pos).norm(dim=-1)
    assert (dist.max(-1).values > 0.04).all(), "never a goal that is already achieved"


def test_a_failure_ends_the_episode() -> None:
    sim = make_holdout_backend("push-1", num_envs=2)
    game = HoldoutGame(sim, quick("push-1", 3))
    for t in range(3):
        info = game.step(torch.zeros(2, 6))
        assert info.episode_end.all() == (t == 2)
    assert info.bob_failed.all() and info.turn_end.all() and not info.bob_success.any()
    m = game.metrics()
    assert m["goals"] == 2 and m["episodes"] == 2 and m["success_rate"] == 0


def test_goals_follow_one_another_until_the_episode_is_done() -> None:
    sim = make_holdout_backend("stack-2", num_envs=2)
    game = HoldoutGame(sim, quick("stack-2", 50))
    rewards = []
    for g in range(5):
        old = game.goals.pos.clone()
        teleport_to_goals(sim, game.goals.pos, game.goals.quat, torch.tensor([0, 1]))
        info = game.step(torch.zeros(2, 6))
        assert info.bob_success.all(), g
        assert info.episode_end.all() == (g == 4)
        if g < 4:
            assert info.goal_set.all() and not torch.allclose(game.goals.pos, old)
        rewards.append(info.reward)
    assert all(r.tolist() == [7.0, 7.0] for r in rewards), "two objects enter their goals, +5"
    m = game.metrics()
    assert m["success_rate"] == 1 and m["goals"] == 10 and m["successes_per_episode"] == 5


def test_goal_images_show_the_goal_and_leave_the_world_alone() -> None:
    h = load_holdout("pick-and-place-1")
    sim = asp.make_backend("mujoco", h.scene(image_size=(24, 24)), num_envs=2)
    game = HoldoutGame(sim, h, cameras=("front",))
    after = sim.get_state()
    obs = game.observe().bob
    assert obs["goal"].shape == (2, 24, 24, 3) and obs["goal"].float().std() > 5
    assert (obs["goal"] != game.world.render_goal()).any(), "the goal view differs from the current one"
    game._render_goals(torch.tensor([0, 1]), after)
    assert torch.allclose(sim.get_state().obj_pos, after.obj_pos), "rendering the goal restores the world"


def test_a_scripted_solver_reaches_success_on_push_1() -> None:
    sim = make_holdout_backend("push-1", num_envs=1)
    game = HoldoutGame(sim, "push-1", seed=1)
    solver = PickPlaceSolver(sim.spec, 1)
    solver.plan(0, sim.get_state(), 0, game.goals.pos[0, 0], game.goals.quat[0, 0])
    for _ in range(150):
        info = game.step(solver.act(sim.get_state()))
        if info.turn_end[0]:
            break
    assert info.bob_success[0] and info.reward[0] == 6
    assert game.metrics()["successes"] == 1


def test_evaluate_runs_exactly_the_episodes_asked_for() -> None:
    sim = make_holdout_backend("push-1", num_envs=2)
    starts = []

    def idle(obs, start):
        starts.append(start.clone())
        return torch.zeros(2, 6)

    out = play_holdout(sim, quick("push-1", 2), idle, episodes=3)
    assert out["episodes"] == 3 and out["goals"] == 3 and out["success_rate"] == 0
    assert out["first_goals"] == 3 and out["later_goals"] == 0 and out["first_success_rate"] == 0
    assert out["steps"] == 4, "env 0 plays two episodes of 2 steps, env 1 one"
    assert sum(int(s.sum()) for s in starts) == 3 and starts[0].all()


def test_evaluate_scores_a_perfect_bob() -> None:
    sim = make_holdout_backend("pick-and-place-2", num_envs=2)

    def perfect(obs, start):
        rows = obs["objects"][..., OBJECT_DIM:]
        teleport_to_goals(sim, rows[..., :3], rows[..., 3:7], torch.arange(2))
        return torch.zeros(2, 6)

    out = play_holdout(sim, quick("pick-and-place-2", 5), perfect, episodes=2)
    assert out["success_rate"] == 1 and out["goals"] == 10 and out["successes_per_episode"] == 5
    assert (out["first_goals"], out["later_goals"]) == (2, 8), "each episode's first goal is counted apart"
    assert out["first_success_rate"] == out["later_success_rate"] == 1
    assert out["steps"] == 5


def test_scene_mismatch_is_refused() -> None:
    sim = make_holdout_backend("push-2", num_envs=1)
    with pytest.raises(ValueError, match="needs 1 objects"):
        HoldoutGame(sim, "push-1")
    with pytest.raises(ValueError, match="lettered"):
        HoldoutGame(sim, dataclasses.replace(load_holdout("push-2"), lettered=True))
    with pytest.raises(ValueError, match="episodes"):
        play_holdout(sim, "push-2", lambda o, s: torch.zeros(1, 6), episodes=0)
