"""Gymnasium environments of the block holdouts, Bob's side: `asp/BlockPush-v0` and friends.

`gymnasium.make("asp/BlockPush-v0", backend="mujoco", num_objects=2)` gives one world of
push-2; `gymnasium.make_vec(..., num_envs=N)` gives a `BlockVectorEnv` over one N-world
backend (autoreset on the next step, gymnasium's default). Actions are 11 bins per dimension
(bin b is -1 + 2 b / 10 in the protocol); observations are Bob's dict (see
`asp.game.observations`), numpy, clipped to +-OBS_LIMIT.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from asp.actions import ACTION_DIM, NUM_BINS, bins_to_actions
from asp.backends import make_backend
from asp.game.holdouts import Holdout, holdout_names, load_holdout
from asp.game.holdouts.game import HoldoutGame
from asp.game.observations import BOB_OBJECT_DIM, ROBOT_DIM, Obs

OBS_LIMIT = 100.0
TASKS: dict[str, tuple[str, int]] = {
    "BlockPush": ("push", 1),
    "BlockFlip": ("flip", 1),
    "BlockPickAndPlace": ("pick-and-place", 1),
    "BlockStack": ("stack", 2),
}
"""gymnasium name -> (holdout family, default number of blocks); the holdout is f"{family}-{n}"."""


def bins_to_action(bins: np.ndarray) -> torch.Tensor:
    """float32 protocol actions of bin indices (..., 6): bin b -> -1 + 2 b / (NUM_BINS - 1); other values are refused."""
    b = np.asarray(bins)
    if b.shape[-1:] != (ACTION_DIM,):
        raise ValueError(f"action must hold {ACTION_DIM} bin indices per world, got shape {b.shape}")
    if not (np.issubdtype(b.dtype, np.integer) or np.issubdtype(b.dtype, np.floating)) or not np.isfinite(b).all() \
            or (b != np.round(b)).any() or (b < 0).any() or (b >= NUM_BINS).any():
        raise ValueError(f"action must be integer bins in 0..{NUM_BINS - 1}, got {np.array2string(b, threshold=24)}")
    return bins_to_actions(torch.from_numpy(b.astype(np.int64)))


def observation_space(holdout: Holdout, cameras: tuple[str, ...], image_size: tuple[int, int]) -> spaces.Dict:
    """Bob's observation space for one world of a holdout."""
    k = holdout.num_objects
    d: dict[str, spaces.Space] = {
        "robot": spaces.Box(-OBS_LIMIT, OBS_LIMIT, (ROBOT_DIM,), np.float32),
        "objects": spaces.Box(-OBS_LIMIT, OBS_LIMIT, (k, BOB_OBJECT_DIM), np.float32),
        "obj_mask": spaces.MultiBinary(k),
    }
    for name in (*cameras, "goal") if cameras else ():
        d[name] = spaces.Box(0, 255, (*image_size, 3), np.uint8)
    return spaces.Dict(d)


def to_numpy(obs: Obs) -> dict[str, np.ndarray]:
    """A batch of Bob's torch observations as fresh numpy arrays in the gymnasium space's dtypes."""
    out = {}
    for key, t in obs.items():
        a = t.detach().cpu().numpy()
        if key == "obj_mask":
            out[key] = a.astype(np.int8)
        elif a.dtype == np.uint8:
            out[key] = a.copy()
        else:
            out[key] = np.clip(a, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)
    return out


def _is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _holdout(task: str, num_objects: int | None, bob_steps_per_object: int | None) -> Holdout:
    families = {fam: n for fam, n in TASKS.values()}
    if task not in families:
        raise ValueError(f"unknown task {task!r}; choose one of {sorted(families)}")
    if num_objects is None:
        num_objects = families[task]
    counts = sorted(int(n.rsplit("-", 1)[1]) for n in holdout_names() if n.rsplit("-", 1)[0] == task)
    if not _is_int(num_objects) or num_objects not in counts:
        raise ValueError(f"num_objects must be one of {counts} for task {task!r}, got {num_objects!r}")
    h = load_holdout(f"{task}-{num_objects}")
    if bob_steps_per_object is not None:
        if not _is_int(bob_steps_per_object) or bob_steps_per_object < 1:
            raise ValueError(f"bob_steps_per_object must be an integer >= 1, got {bob_steps_per_object!r}")
        h = replace(h, bob_steps_per_object=int(bob_steps_per_object))
    return h


def _check_args(holdout: Holdout, cameras: tuple[str, ...], image_size: tuple[int, int], render_mode: str | None,
                num_envs: int = 1) -> None:
    """Refuse what the env would otherwise build wrongly or fail on later: no argument becomes a default."""
    if not _is_int(num_envs) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    if render_mode is not None and render_mode != "rgb_array":
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
    if not isinstance(image_size, (tuple, list)) or len(image_size) != 2 \
            or not all(_is_int(v) and v >= 1 for v in image_size):
        raise ValueError(f"image_size must be (height, width) in positive integers, got {image_size!r}")
    known = tuple(c for c in holdout.scene().camera_names if c != "goal")
    if isinstance(cameras, str) or not isinstance(cameras, (tuple, list)):
        raise ValueError(f"cameras must be a tuple of camera names from {known}, got {cameras!r}")
    for c in cameras:
        if c not in known:
            raise ValueError(f"cameras: unknown camera {c!r}; choose from {known} (the goal image comes with them)")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"cameras must be distinct, got {cameras!r}")


def _check_options(options: dict[str, Any] | None) -> None:
    if options:
        raise ValueError(f"reset options: this env takes none, got {sorted(options)}")


def _batch_seed(seed: int | list[int | None] | None, num_envs: int) -> int | None:
    """One seed for the batch: an int, or the list [s, s + 1, ...] gymnasium makes of it; other lists are refused."""
    if not isinstance(seed, (list, tuple)):
        return seed
    if len(seed) != num_envs:
        raise ValueError(f"seed: a list needs one entry per world ({num_envs}), got {len(seed)}")
    if all(s is None for s in seed):
        return None
    if not _is_int(seed[0]) or list(seed) != [seed[0] + i for i in range(num_envs)]:
        raise ValueError(f"seed: the worlds share one generator, so a list must be [s, s + 1, ...], got {list(seed)}")
    return int(seed[0])


class BlockEnv(gym.Env):
    """One world of a block holdout; an episode is the holdout's goals in sequence, ended by a failure."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, task: str = "push", num_objects: int | None = None, backend: str = "mujoco",
                 device: str = "cpu", cameras: tuple[str, ...] = (), image_size: tuple[int, int] = (64, 64),
                 render_mode: str | None = None, bob_steps_per_object: int | None = None):
        self.holdout = _holdout(task, num_objects, bob_steps_per_object)
        _check_args(self.holdout, cameras, image_size, render_mode)
        image_size = (int(image_size[0]), int(image_size[1]))
        self.sim = make_backend(backend, self.holdout.scene(image_size=image_size), num_envs=1, device=device)
        self.game = HoldoutGame(self.sim, self.holdout, cameras=tuple(cameras), auto_reset=False)
        self.render_mode = render_mode
        self.observation_space = observation_space(self.holdout, tuple(cameras), image_size)
        self.action_space = spaces.MultiDiscrete(np.full(ACTION_DIM, NUM_BINS))

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in to_numpy(self.game.observe().bob).items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """A new episode at a fresh s0 with its first goal; `seed` makes it repeatable."""
        _check_options(options)
        super().reset(seed=seed)
        self.game.world.rng = self.np_random
        self.game.reset()
        return self._obs(), {"goal_index": 0, "successes": 0}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One control step of Bob's binned action; terminated when the episode is over."""
        action = np.asarray(action)
        if action.shape != (6,):
            raise ValueError(f"action must be 6 bin indices, shape (6,), got shape {action.shape}")
        info = self.game.step(bins_to_action(action[None]))
        extra = {
            "success": bool(info.bob_success[0]),
            "failed": bool(info.bob_failed[0]),
            "faulted": bool(info.faulted[0]),
            "goal_index": int(self.game.goal_index[0]),
            "successes": int(self.game.successes[0]),
        }
        return self._obs(), float(info.reward[0]), bool(info.episode_end[0]), False, extra

    def render(self) -> np.ndarray | None:
        """The front camera (rgb_array mode)."""
        if self.render_mode != "rgb_array":
            return None
        return self.sim.render(("front",))["front"][0].cpu().numpy()

    def close(self) -> None:
        """Free the backend's renderer and threads (safe to call twice)."""
        close = getattr(self.sim, "close", None)
        if close is not None and not getattr(self, "_closed", False):
            close()
        self._closed = True


class BlockVectorEnv(VectorEnv):
    """N worlds of a block holdout on one batched backend; autoreset on the step after an episode ends."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, task: str = "push", num_objects: int | None = None,
                 backend: str = "mujoco", device: str = "cpu", cameras: tuple[str, ...] = (),
                 image_size: tuple[int, int] = (64, 64), render_mode: str | None = None,
                 bob_steps_per_object: int | None = None):
        self.holdout = _holdout(task, num_objects, bob_steps_per_object)
        _check_args(self.holdout, cameras, image_size, render_mode, num_envs)
        image_size = (int(image_size[0]), int(image_size[1]))
        self.num_envs = int(num_envs)
        self.sim = make_backend(backend, self.holdout.scene(image_size=image_size), num_envs=num_envs, device=device)
        self.game = HoldoutGame(self.sim, self.holdout, cameras=tuple(cameras), auto_reset=False)
        self.render_mode = render_mode
        self.single_observation_space = observation_space(self.holdout, tuple(cameras), image_size)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.single_action_space = spaces.MultiDiscrete(np.full(ACTION_DIM, NUM_BINS))
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._needs_reset = torch.zeros(num_envs, dtype=torch.bool, device=self.game.device)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """New episodes in every world; an int `seed` makes them repeatable."""
        _check_options(options)
        super().reset(seed=_batch_seed(seed, self.num_envs))
        self.game.world.rng = self.np_random
        self.game.reset()
        self._needs_reset.zero_()
        return to_numpy(self.game.observe().bob), {}

    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray,
                                                  dict[str, Any]]:
        """One batched step; worlds whose episode ended last step restart instead (their action is unused)."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, 6):
            raise ValueError(f"actions must have shape ({self.num_envs}, 6), got {actions.shape}")
        info = self.game.step(bins_to_action(actions))
        restart = self._needs_reset.clone()
        self.game.reset(restart.nonzero().squeeze(-1))
        reward = torch.where(restart, torch.zeros_like(info.reward), info.reward)
        terminated = info.episode_end & ~restart
        self._needs_reset = terminated.clone()
        infos = {
            "success": info.bob_success.cpu().numpy(),
            "failed": info.bob_failed.cpu().numpy(),
            "faulted": info.faulted.cpu().numpy(),
        }
        return (to_numpy(self.game.observe().bob), reward.double().cpu().numpy(), terminated.cpu().numpy(),
                np.zeros(self.num_envs, dtype=bool), infos)

    def render(self) -> np.ndarray | None:
        """Front camera images (N, H, W, 3) in rgb_array mode."""
        if self.render_mode != "rgb_array":
            return None
        return self.sim.render(("front",))["front"].cpu().numpy()

    def close_extras(self, **kwargs: Any) -> None:
        """Free the backend's renderer and threads."""
        close = getattr(self.sim, "close", None)
        if close is not None:
            close()


def register_envs() -> None:
    """Register asp/BlockPush-v0, asp/BlockFlip-v0, asp/BlockPickAndPlace-v0, asp/BlockStack-v0 (once)."""
    for name, (task, n) in TASKS.items():
        env_id = f"asp/{name}-v0"
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point="asp.game.gym_env:BlockEnv",
                     vector_entry_point="asp.game.gym_env:BlockVectorEnv",
                     kwargs={"task": task, "num_objects": n})
