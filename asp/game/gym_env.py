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

from asp.backends import make_backend
from asp.game.evaluation import HoldoutGame
from asp.game.holdouts import Holdout, load_holdout
from asp.game.observations import BOB_OBJECT_DIM, ROBOT_DIM, Obs

NUM_BINS = 11
OBS_LIMIT = 100.0
TASKS: dict[str, tuple[str, int]] = {
    "BlockPush": ("push", 1),
    "BlockFlip": ("flip", 1),
    "BlockPickAndPlace": ("pick-and-place", 1),
    "BlockStack": ("stack", 2),
}
"""gymnasium name -> (holdout family, default number of blocks); the holdout is f"{family}-{n}"."""


def bins_to_action(bins: np.ndarray) -> torch.Tensor:
    """float32 protocol actions of bin indices (..., 6): bin b -> -1 + 2 b / (NUM_BINS - 1)."""
    b = np.asarray(bins, dtype=np.float32)
    return torch.from_numpy(b * (2.0 / (NUM_BINS - 1)) - 1.0)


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


def _holdout(task: str, num_objects: int | None, bob_steps_per_object: int | None) -> Holdout:
    families = {fam: n for fam, n in TASKS.values()}
    if task not in families:
        raise ValueError(f"unknown task {task!r}; choose one of {sorted(families)}")
    h = load_holdout(f"{task}-{num_objects or families[task]}")
    if bob_steps_per_object is not None:
        if bob_steps_per_object < 1:
            raise ValueError(f"bob_steps_per_object must be >= 1, got {bob_steps_per_object}")
        h = replace(h, bob_steps_per_object=bob_steps_per_object)
    return h


class BlockEnv(gym.Env):
    """One world of a block holdout; an episode is the holdout's goals in sequence, ended by a failure."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, task: str = "push", num_objects: int | None = None, backend: str = "mujoco",
                 device: str = "cpu", cameras: tuple[str, ...] = (), image_size: tuple[int, int] = (64, 64),
                 render_mode: str | None = None, bob_steps_per_object: int | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.holdout = _holdout(task, num_objects, bob_steps_per_object)
        self.sim = make_backend(backend, self.holdout.scene(image_size=image_size), num_envs=1, device=device)
        self.game = HoldoutGame(self.sim, self.holdout, cameras=tuple(cameras), auto_reset=False)
        self.render_mode = render_mode
        self.observation_space = observation_space(self.holdout, tuple(cameras), image_size)
        self.action_space = spaces.MultiDiscrete(np.full(6, NUM_BINS))

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in to_numpy(self.game.observe().bob).items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """A new episode at a fresh s0 with its first goal; `seed` makes it repeatable."""
        super().reset(seed=seed)
        self.game.world.rng = self.np_random
        self.game.reset()
        return self._obs(), {"goal_index": 0, "successes": 0}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One control step of Bob's binned action; terminated when the episode is over."""
        info = self.game.step(bins_to_action(np.asarray(action)[None]))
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
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.holdout = _holdout(task, num_objects, bob_steps_per_object)
        self.num_envs = num_envs
        self.sim = make_backend(backend, self.holdout.scene(image_size=image_size), num_envs=num_envs, device=device)
        self.game = HoldoutGame(self.sim, self.holdout, cameras=tuple(cameras), auto_reset=False)
        self.render_mode = render_mode
        self.single_observation_space = observation_space(self.holdout, tuple(cameras), image_size)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.single_action_space = spaces.MultiDiscrete(np.full(6, NUM_BINS))
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._needs_reset = torch.zeros(num_envs, dtype=torch.bool, device=self.game.device)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """New episodes in every world; an int `seed` makes them repeatable."""
        if isinstance(seed, list):
            seed = seed[0]
        super().reset(seed=seed)
        self.game.world.rng = self.np_random
        self.game.reset()
        self._needs_reset.zero_()
        return to_numpy(self.game.observe().bob), {}

    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray,
                                                  dict[str, Any]]:
        """One batched step; worlds whose episode ended last step restart instead (their action is unused)."""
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
