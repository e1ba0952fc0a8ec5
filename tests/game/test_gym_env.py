"""The gymnasium environments: registration, check_env, binned actions, the batched vector env."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import asp.game  # noqa: F401  (registers the ids)
from asp.game.gym_env import BlockEnv, BlockVectorEnv, bins_to_action
from asp.game.observations import BOB_OBJECT_DIM

IDS = ["asp/BlockPush-v0", "asp/BlockFlip-v0", "asp/BlockPickAndPlace-v0", "asp/BlockStack-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(env_id: str) -> None:
    env = gym.make(env_id, backend="mujoco")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_make_picks_the_holdout_and_spaces() -> None:
    env = gym.make("asp/BlockPush-v0", backend="mujoco", num_objects=2)
    assert env.unwrapped.holdout.name == "push-2"
    assert env.observation_space["objects"].shape == (2, BOB_OBJECT_DIM)
    assert env.action_space == gym.spaces.MultiDiscrete([11] * 6)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["goal_index"] == 0
    env.close()
    with pytest.raises(ValueError, match="unknown task"):
        BlockEnv(task="juggle")


def test_bins_map_onto_the_protocol_range() -> None:
    assert torch.allclose(bins_to_action(np.array([0, 5, 10, 1, 9, 3])),
                          torch.tensor([-1.0, 0.0, 1.0, -0.8, 0.8, -0.4]))


def test_an_episode_terminates_on_bob_s_failure() -> None:
    env = BlockEnv(task="push", bob_steps_per_object=3, render_mode="rgb_array")
    env.reset(seed=1)
    idle = np.full(6, 5)
    done = [env.step(idle)[2] for _ in range(3)]
    assert done == [False, False, True]
    assert env.render().shape == (64, 64, 3)
    env.close()


def test_images_when_cameras_are_on() -> None:
    env = BlockEnv(task="stack", cameras=("front", "wrist"), image_size=(16, 16))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"robot", "objects", "obj_mask", "front", "wrist", "goal"}
    assert obs["goal"].shape == (16, 16, 3) and obs["goal"].dtype == np.uint8
    assert obs in env.observation_space
    env.close()


def test_vector_env_batches_one_backend_and_autoresets_next_step() -> None:
    env = gym.make_vec("asp/BlockPush-v0", num_envs=2, bob_steps_per_object=2)
    assert isinstance(env, BlockVectorEnv) and env.sim.num_envs == 2
    obs, _ = env.reset(seed=0)
    again, _ = BlockVectorEnv(num_envs=2, bob_steps_per_object=2).reset(seed=0)
    assert all(np.array_equal(obs[k], again[k]) for k in obs), "seeded resets repeat"
    assert obs in env.observation_space and obs["objects"].shape == (2, 1, BOB_OBJECT_DIM)
    idle = np.full((2, 6), 5)
    _, r, term, trunc, info = env.step(idle)
    assert not term.any() and not trunc.any() and r.shape == (2,)
    obs1, r, term, _, info = env.step(idle)
    assert term.all() and info["failed"].all()
    obs2, r, term, _, _ = env.step(idle)
    assert not term.any() and (r == 0).all()
    assert not np.allclose(obs1["objects"], obs2["objects"]), "a new episode began"
    env.close()


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(num_objects=0), r"num_objects must be one of \[1, 2, 3, 4, 5, 6, 7, 8\] for task 'push', got 0"),
    (dict(num_objects=9), "num_objects must be one of"),
    (dict(task="stack", num_objects=1), r"num_objects must be one of \[2, 3, 4\] for task 'stack'"),
    (dict(num_objects=1.0), "num_objects must be one of"),
    (dict(bob_steps_per_object=0), "bob_steps_per_object must be an integer >= 1"),
    (dict(bob_steps_per_object=2.5), "bob_steps_per_object must be an integer >= 1"),
    (dict(cameras="front"), "cameras must be a tuple of camera names"),
    (dict(cameras=("front", "goal")), "cameras: unknown camera 'goal'"),
    (dict(cameras=("front", "front")), "cameras must be distinct"),
    (dict(image_size=(0, 64)), "image_size must be"),
    (dict(image_size=64), "image_size must be"),
    (dict(render_mode="human"), "render_mode must be None or 'rgb_array'"),
    (dict(backend="physx"), "unknown backend 'physx'"),
])
@pytest.mark.parametrize("cls", [BlockEnv, BlockVectorEnv])
def test_invalid_arguments_are_refused_not_defaulted(cls: type, kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        cls(**kwargs)


def test_vector_env_refuses_a_bad_num_envs_and_seed_lists() -> None:
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1, got 0"):
        BlockVectorEnv(num_envs=0)
    env = BlockVectorEnv(num_envs=2, bob_steps_per_object=2)
    obs, _ = env.reset(seed=[3, 4])
    again, _ = env.reset(seed=3)
    assert all(np.array_equal(obs[k], again[k]) for k in obs), "[s, s + 1] is the int seed s"
    for seed, message in (([3, 9], r"must be \[s, s \+ 1, ...\]"), ([3], "one entry per world")):
        with pytest.raises(ValueError, match=message):
            env.reset(seed=seed)
    with pytest.raises(ValueError, match="reset options: this env takes none"):
        env.reset(options={"difficulty": 2})
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 6\)"):
        env.step(np.full(6, 5))
    env.close()


@pytest.mark.parametrize("action", [np.array([0, 5, 11, 5, 5, 5]), np.array([-1, 5, 5, 5, 5, 5]),
                                    np.array([0.5, 5, 5, 5, 5, 5]), np.array([np.nan, 5, 5, 5, 5, 5])])
def test_out_of_range_bins_are_refused_not_clamped(action: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"integer bins in 0\.\.10"):
        bins_to_action(action)
    env = BlockEnv()
    env.reset(seed=0)
    before = env.game.turn_step.clone()
    with pytest.raises(ValueError, match="integer bins"):
        env.step(action)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(np.full((1, 6), 5))
    assert torch.equal(env.game.turn_step, before), "a refused action takes no step"
    env.close()
