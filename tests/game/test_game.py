"""The multi-goal self-play game on the mujoco backend, with tiny turns and scripted or random players."""

from __future__ import annotations

import pytest
import torch

from asp.game.game import ALICE, BOB, NEAR_GAP, GameConfig, SelfPlayGame
from asp.game.holdouts.game import HoldoutGame, make_holdout_backend
from asp.game.observations import BOB_OBJECT_DIM, BOB_ROBOT_DIM, OBJECT_DIM, ROBOT_DIM
from tests.game.helpers import (
    OFF_TABLE_XY,
    OUT_OF_ZONE_XY,
    SPOTS,
    alice_turn,
    bob_turn,
    copy_goal,
    make_game,
    place,
    zeros,
)


def close(a: torch.Tensor, b: torch.Tensor, atol: float = 1e-9) -> bool:
    return torch.allclose(a.double(), b.double(), atol=atol)


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="alice_steps"):
        GameConfig(alice_steps=0)
    with pytest.raises(ValueError, match="goals_per_episode"):
        GameConfig(goals_per_episode=0)
    with pytest.raises(ValueError, match="goal"):
        GameConfig(cameras=("goal",))
    with pytest.raises(ValueError, match="tuple"):
        GameConfig(cameras="front")  # type: ignore[arg-type]


def test_first_observation_is_alice_without_a_goal() -> None:
    game = make_game(fixed=False)
    obs = game.observe()
    assert obs.role.tolist() == [ALICE, ALICE]
    assert obs.alice["robot"].shape == (2, ROBOT_DIM) and obs.alice["objects"].shape == (2, 2, OBJECT_DIM)
    assert obs.bob["objects"].shape == (2, 2, BOB_OBJECT_DIM)
    assert (obs.bob["objects"][..., OBJECT_DIM:] == 0).all(), "no goal yet: Bob's goal features are zero"
    assert torch.equal(obs.bob["objects"][..., :OBJECT_DIM], obs.alice["objects"])


def test_bob_s_time_left_runs_from_one_to_his_timeout_when_switched_on() -> None:
    game = make_game(bob_steps=3, time_left=True)  # 2 objects: a 6-step timeout
    obs = game.observe()
    assert obs.alice["robot"].shape == (2, ROBOT_DIM) and obs.bob["robot"].shape == (2, BOB_ROBOT_DIM)
    assert torch.equal(obs.bob["robot"][:, :ROBOT_DIM], obs.alice["robot"])
    alice_turn(game, {0: SPOTS[0], 1: SPOTS[1]})
    seen = []
    for _ in range(6):
        obs = game.observe()
        assert obs.role.tolist() == [BOB, BOB]
        seen.append(obs.bob["robot"][:, -1])
        game.step(zeros(game))
    want = torch.tensor([1 - k / 6 for k in range(6)]).unsqueeze(1).expand(6, 2)
    torch.testing.assert_close(torch.stack(seen), want)
    assert make_game().observe().bob["robot"].shape == (2, ROBOT_DIM), "off by default: the paper's observation"
    holdout = HoldoutGame(make_holdout_backend("push-1", "mujoco", num_envs=2), "push-1", time_left=True)
    timeout = int(holdout.goals.timeout[0])
    for k in range(3):
        torch.testing.assert_close(holdout.observe().bob["robot"][:, -1], torch.full((2,), 1 - k / timeout))
        holdout.step(torch.zeros(2, 6))


def test_the_start_near_aid_puts_bob_s_closed_gripper_behind_the_object_farthest_from_its_goal() -> None:
    game = make_game(num_objects=1, bob_steps=5, starts_near=True)
    s0 = game.sim.get_state()
    alice_turn(game, {0: SPOTS[0], 1: SPOTS[1]})
    assert game.observe().role.tolist() == [BOB, BOB]
    state, (tcp, _) = game.sim.get_state(), game.sim.tcp_pose()
    assert close(state.obj_pos, s0.obj_pos), "Bob starts from s0's objects"
    to_goal = (game.goals.pos - state.obj_pos)[:, 0, :2]
    gap = NEAR_GAP + game.sim.spec.objects[0].half_size[0]
    want = state.obj_pos[:, 0, :2] - gap * to_goal / to_goal.norm(dim=-1, keepdim=True)
    assert close(tcp[:, :2], want, atol=2e-3) and close(tcp[:, 2], state.tcp_target_pos[:, 2], atol=2e-3)
    spec = game.sim.spec
    assert close(state.tcp_target_pos[:, 2], torch.full((2,), spec.table.height + spec.control.min_tcp_height))
    assert close(state.finger_qpos, torch.full((2, 2), spec.gripper.finger_travel), atol=1e-3)
    for _ in range(3):
        game.step(zeros(game))
    assert close(game.sim.get_state().obj_pos, s0.obj_pos, atol=1e-3), "the closed gripper clears the object"
    plain = make_game(num_objects=1)
    plain_s0 = plain.sim.get_state()
    alice_turn(plain, {0: SPOTS[0], 1: SPOTS[1]})
    assert close(plain.sim.get_state().arm_qpos, plain_s0.arm_qpos, atol=1e-6), "off by default: Bob starts at s0"


def test_bob_starts_at_s0_then_alice_resumes_from_her_own_last_state() -> None:
    game = make_game(bob_steps=2)
    s0 = game.sim.get_state()
    info = alice_turn(game, {0: SPOTS[0]})
    assert info.role.tolist() == [ALICE, ALICE] and info.turn_end.all()
    assert info.goal_set.tolist() == [True, False], "env 1's Alice did nothing: invalid"
    assert info.episode_end.tolist() == [False, True]
    assert info.alice_reward_ready.tolist() == [False, True] and info.alice_reward[1] == 0
    goal = info.goal_pos[0].clone()
    assert close(goal[0, :2], torch.tensor(SPOTS[0]), atol=2e-3)

    obs = game.observe()
    assert obs.role.tolist() == [BOB, ALICE], "each env is in its own phase"
    now = game.sim.get_state()
    for name in ("obj_pos", "obj_quat", "arm_qpos", "finger_qpos", "tcp_target_pos"):
        assert close(getattr(now, name)[0], getattr(s0, name)[0]), f"Bob starts from Alice's s0 ({name})"
    bob = obs.bob["objects"][0]
    assert close(bob[:, OBJECT_DIM:OBJECT_DIM + 3], goal.float(), atol=1e-6), "Bob sees Alice's goal"

    infos = bob_turn(game)
    last = infos[-1]
    assert len(infos) == 2 * 2, "Bob's timeout is bob_steps_per_object x objects"
    assert last.role[0] == BOB and last.bob_failed[0] and not last.bob_success[0]
    assert last.alice_reward_ready[0] and last.alice_reward[0] == 1 + 5
    assert game.observe().role[0] == ALICE
    assert close(game.sim.get_state().obj_pos[0], goal), "Alice resumes where she set her goal"

    # Doing nothing now is an invalid goal: nothing moved since the start of *her* turn.
    info = alice_turn(game)
    assert not info.goal_set[0] and info.episode_end[0] and info.alice_reward_ready[0]
    assert info.alice_reward[0] == 0


def test_an_idle_alice_sets_an_invalid_goal_and_the_episode_restarts() -> None:
    game = make_game(fixed=False, alice_steps=4)
    s0 = game.sim.get_state()
    info = alice_turn(game)
    assert info.turn_end.all() and info.episode_end.all() and not info.goal_set.any()
    assert info.alice_reward_ready.all() and (info.alice_reward == 0).all()
    assert game.observe().role.tolist() == [ALICE, ALICE]
    fresh = game.sim.get_state()
    assert not close(fresh.obj_pos, s0.obj_pos, atol=1e-3), "a new episode samples a new s0"
    assert (game.observe().bob["objects"][..., OBJECT_DIM:] == 0).all()
    m = game.metrics()
    assert m["episodes"] == 2 and m["goal_validity"] == 0 and m["goals_per_episode"] == 0
    assert game.metrics()["episodes"] == 0, "metrics are cleared by reading them"


def test_a_bob_that_copies_the_goal_succeeds() -> None:
    game = make_game()
    info = alice_turn(game, {0: SPOTS[0], 1: SPOTS[1]})
    assert info.goal_set.all()
    goal = info.goal_pos.clone()
    infos = bob_turn(game, copy=[0, 1])
    assert len(infos) == 1
    last = infos[0]
    assert last.bob_success.all() and last.turn_end.all() and not last.bob_failed.any()
    assert last.reward.tolist() == [1 + 5, 1 + 5], "one object entered its goal, then +5"
    assert last.alice_reward_ready.all() and last.alice_reward.tolist() == [1.0, 1.0]
    assert game.observe().role.tolist() == [ALICE, ALICE]
    assert close(game.sim.get_state().obj_pos, goal)
    m = game.metrics()
    assert m["success_rate"] == 1 and m["bob_reward_mean"] == 6 and m["alice_reward_mean"] == 1


def test_bob_per_object_rewards_over_a_turn() -> None:
    game = make_game(bob_steps=50)
    alice_turn(game, {0: SPOTS[0], 1: SPOTS[0]})
    copy_goal(game, [0, 1])
    info = game.step(zeros(game))
    assert info.bob_success.all() and info.reward.tolist() == [6.0, 6.0]
    for _ in range(game.config.alice_steps - 1):
        game.step(zeros(game))
    place(game.sim, [0, 1], 0, SPOTS[1])
    place(game.sim, [0, 1], 1, SPOTS[3])
    assert game.step(zeros(game)).goal_set.all(), "both objects moved"
    info = game.step(zeros(game))
    assert info.reward.tolist() == [0.0, 0.0]
    # Env 0's Bob puts object 0 in place, then knocks it out again: +1 then -1.
    place(game.sim, [0], 0, SPOTS[1])
    assert game.step(zeros(game)).reward.tolist() == [1.0, 0.0]
    place(game.sim, [0], 0, SPOTS[2])
    assert game.step(zeros(game)).reward.tolist() == [-1.0, 0.0]
    place(game.sim, [0], 0, SPOTS[1])
    place(game.sim, [0], 1, SPOTS[3])
    info = game.step(zeros(game))
    assert info.reward.tolist() == [1 + 1 + 5, 0.0] and info.bob_success.tolist() == [True, False]


def test_after_bob_fails_his_turns_are_skipped_and_alice_goes_on() -> None:
    game = make_game(num_envs=1, goals=3, bob_steps=1)
    assert alice_turn(game, {0: SPOTS[0]}).goal_set[0]
    last = bob_turn(game)[-1]
    assert last.bob_failed[0] and not last.episode_end[0]
    for i, spot in enumerate(SPOTS[1:3]):
        info = alice_turn(game, {0: spot})
        assert info.goal_set[0] and info.bob_failed[0], "a skipped goal counts as Bob's failure"
        assert info.alice_reward_ready[0] and info.alice_reward[0] == 6
        assert info.episode_end[0] == (i == 1), "the episode ends after goals_per_episode goals"
        if i == 0:
            assert game.observe().role[0] == ALICE, "Bob's turn is skipped"
            assert close(game.sim.get_state().obj_pos[0], info.goal_pos[0])
    m = game.metrics()
    assert m["bob_goals"] == 1 and m["skipped_goals"] == 2 and m["success_rate"] == 0
    assert m["episodes"] == 1 and m["goals_per_episode"] == 3
    assert m["alice_goals"] == 3 and m["goal_validity"] == 1.0, "three turns of Alice's, each setting a valid goal"


def test_out_of_zone_goals_cost_alice_three() -> None:
    game = make_game()
    info = alice_turn(game, {0: OUT_OF_ZONE_XY, 1: OUT_OF_ZONE_XY})
    assert info.goal_set.all(), "out of zone is still a valid goal"
    last = bob_turn(game, copy=[0])[-1]
    assert last.bob_success.tolist() == [True, False]
    assert last.alice_reward[0] == 1 - 3 + 0
    last = bob_turn(game)[-1]
    assert last.bob_failed[1] and last.alice_reward[1] == 1 - 3 + 5
    assert game.metrics()["out_of_zone_rate"] == 1


def test_a_goal_off_the_table_is_invalid() -> None:
    game = make_game()
    place(game.sim, [0], 1, OFF_TABLE_XY, z=0.3)
    info = alice_turn(game, {1: SPOTS[0]})
    assert info.goal_set.tolist() == [False, True] and info.episode_end.tolist() == [True, False]
    assert info.alice_reward_ready[0] and info.alice_reward[0] == 0


def test_timestep_variant_rewards_alice_for_bob_s_time() -> None:
    game = make_game(variant="timestep", alice_steps=2, bob_steps=10)
    alice_turn(game, {0: SPOTS[0], 1: SPOTS[0]})
    for _ in range(4):
        assert not game.step(zeros(game)).turn_end.any()
    copy_goal(game, [0])
    info = game.step(zeros(game))
    assert info.bob_success.tolist() == [True, False]
    assert info.alice_reward[0].item() == pytest.approx(1 + 0.01 * (5 - 2))
    last = bob_turn(game)[-1]
    assert last.bob_failed[1] and last.alice_reward[1].item() == pytest.approx(1 + 0.01 * (20 - 2))


def test_a_faulted_world_ends_its_episode_only() -> None:
    game = make_game()
    alice_turn(game, {0: SPOTS[0], 1: SPOTS[0]})
    game.sim.datas[1].qvel[0] = float("nan")  # set_state refuses such a state; MuJoCo resets the world and warns
    info = game.step(zeros(game))
    assert info.faulted.tolist() == [False, True] and info.episode_end.tolist() == [False, True]
    assert info.reward[1] == 0 and not info.alice_reward_ready[1]
    assert game.observe().role.tolist() == [BOB, ALICE]
    assert not game.sim.faults().any()
    assert game.metrics()["faults"] == 1


def test_goal_counts_per_episode_with_random_players() -> None:
    """Every episode has as many goals played as successes, or one more (the failure)."""
    game = make_game(alice_steps=2, bob_steps=2, fixed=True)
    g = torch.Generator().manual_seed(0)
    played = [[0, 0] for _ in range(2)]
    episodes = []
    successes = turns = 0
    for _ in range(160):
        obs = game.observe()
        for e in range(2):
            r = torch.rand(3, generator=g)
            if obs.role[e] == ALICE and game.turn_step[e] == 1 and r[0] < 0.8:
                place(game.sim, [e], 0, SPOTS[int(r[1] * len(SPOTS))])
            if obs.role[e] == BOB and game.turn_step[e] == 0 and r[2] < 0.6:
                copy_goal(game, [e])
        info = game.step(torch.rand(2, 6, generator=g) * 0.2 - 0.1)
        for e in range(2):
            if info.role[e] == BOB and info.turn_end[e]:
                played[e][0] += 1
                played[e][1] += int(info.bob_success[e])
                turns += 1
                successes += int(info.bob_success[e])
            if info.episode_end[e]:
                episodes.append(tuple(played[e]))
                played[e] = [0, 0]
    assert len(episodes) >= 5 and any(p[1] > 0 for p in episodes) and any(p[0] > p[1] for p in episodes)
    for goals, wins in episodes:
        assert goals in (wins, wins + 1) and goals <= 5
    m = game.metrics()
    assert m["success_rate"] == pytest.approx(successes / turns)


def test_goal_images_come_with_cameras() -> None:
    game = make_game(cameras=("front",), image_size=(24, 24))
    obs = game.observe()
    assert set(obs.alice) == {"robot", "objects", "obj_mask", "front"}
    assert obs.bob["goal"].shape == (2, 24, 24, 3) and obs.bob["goal"].dtype == torch.uint8
    assert (obs.bob["goal"] == 0).all()
    alice_turn(game, {0: SPOTS[0], 1: SPOTS[1]})
    goal_img = game.observe().bob["goal"]
    assert goal_img.float().std() > 5
    assert (goal_img[0] != goal_img[1]).any(), "each env sees its own goal"


def test_a_goal_image_is_drawn_where_a_goal_is_set_alone_whether_drawn_apart_or_all_at_once() -> None:
    """SelfPlayGame.render_goals_apart: a CPU engine draws the new goals' worlds found by a read; a GPU's way (no
    read) draws every world and keeps the image only where a goal was set. Both keep the same images."""
    images = []
    for apart in (True, False):
        game = make_game(cameras=("front",), image_size=(24, 24))
        game.render_goals_apart = apart
        info = alice_turn(game, {0: SPOTS[0]})  # env 1's block stays: no goal there
        assert info.goal_set.tolist() == [True, False]
        images.append(game.goals.image.clone())
    assert torch.equal(*images)
    assert images[0][0].float().std() > 5 and (images[0][1] == 0).all()


def test_step_info_shapes_and_devices() -> None:
    game = make_game(num_envs=3, num_objects=1)
    info = game.step(zeros(game))
    for name, t in info._asdict().items():
        assert t.device == game.device, name
        assert t.shape[0] == 3, name
    assert info.goal_pos.shape == (3, 1, 3) and info.goal_quat.shape == (3, 1, 4)
    assert info.reward.dtype == torch.float32 and info.turn_end.dtype == torch.bool
    assert info.role.dtype == torch.long


def test_same_seed_same_game() -> None:
    a = make_game(fixed=False, seed=3)
    b = make_game(fixed=False, seed=3)
    assert close(a.sim.get_state().obj_pos, b.sim.get_state().obj_pos)
    assert isinstance(a, SelfPlayGame)
