"""The backend protocol: SimState, Contacts, and the checks every backend applies at its boundary.

The game and the learner see only what is defined here, so any engine that implements
`Backend` runs the same self-play training.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol, runtime_checkable

import torch

from asp.scene import SceneSpec

ACTION_DIM = 6
MAX_SPEED = 50.0
"""m/s or rad/s: a world moving faster than this is unstable and reported by faults()"""
ENGINE_FIELDS = ("arm_qpos", "arm_qvel", "finger_qpos", "finger_qvel", "obj_pos", "obj_quat", "obj_linvel",
                 "obj_angvel", "pid_integral")
"""SimState fields a CPU engine keeps per world (the rest is the controller's targets and the mask)"""


@dataclass(frozen=True)
class SimState:
    """A batched, engine-independent snapshot of N worlds, exact enough to restore.

    Quaternions are (w, x, y, z). The controller fields hold what the TCP controller and
    gripper PID carry from one step to the next.
    """

    arm_qpos: torch.Tensor  # (N, 6)
    arm_qvel: torch.Tensor  # (N, 6)
    finger_qpos: torch.Tensor  # (N, 2)
    finger_qvel: torch.Tensor  # (N, 2)
    obj_pos: torch.Tensor  # (N, K, 3)
    obj_quat: torch.Tensor  # (N, K, 4)
    obj_linvel: torch.Tensor  # (N, K, 3)
    obj_angvel: torch.Tensor  # (N, K, 3)
    obj_mask: torch.Tensor  # (N, K) bool
    tcp_target_pos: torch.Tensor  # (N, 3)
    tcp_target_rot: torch.Tensor  # (N, 2) yaw, pitch
    gripper_target: torch.Tensor  # (N,) finger position target, 0 open .. travel closed
    pid_integral: torch.Tensor  # (N, 2)
    arm_target: torch.Tensor  # (N, 6) joint targets from IK

    @property
    def num_envs(self) -> int:
        """N, the leading batch size."""
        return self.arm_qpos.shape[0]

    def to(self, device: torch.device | str) -> SimState:
        """The same state on another device."""
        return SimState(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def index(self, env_ids: torch.Tensor) -> SimState:
        """The sub-batch of the given envs."""
        return SimState(**{f.name: getattr(self, f.name)[env_ids] for f in fields(self)})

    def clone(self) -> SimState:
        """A deep copy, safe against later in-place writes."""
        return SimState(**{f.name: getattr(self, f.name).clone() for f in fields(self)})



def state_shapes(num_envs: int, num_objects: int) -> dict[str, tuple[int, ...]]:
    """The shape every SimState field must have."""
    n, k = num_envs, num_objects
    return {
        "arm_qpos": (n, 6),
        "arm_qvel": (n, 6),
        "finger_qpos": (n, 2),
        "finger_qvel": (n, 2),
        "obj_pos": (n, k, 3),
        "obj_quat": (n, k, 4),
        "obj_linvel": (n, k, 3),
        "obj_angvel": (n, k, 3),
        "obj_mask": (n, k),
        "tcp_target_pos": (n, 3),
        "tcp_target_rot": (n, 2),
        "gripper_target": (n,),
        "pid_integral": (n, 2),
        "arm_target": (n, 6),
    }


@dataclass(frozen=True)
class Contacts:
    """Which objects touch what, per world."""

    obj_gripper: torch.Tensor  # (N, K, 2) bool: touches the left / right finger
    obj_table: torch.Tensor  # (N, K) bool


@runtime_checkable
class Backend(Protocol):
    """N worlds of one SceneSpec on one engine, stepped as a batch."""

    spec: SceneSpec
    num_envs: int
    device: torch.device

    def reset(self, env_ids: torch.Tensor | None = None) -> SimState:
        """Put the given (default: all) envs at a fresh sampled initial state."""
        ...

    def step(self, action: torch.Tensor) -> None:
        """Advance every env one control step under a float32 (N, 6) action in [-1, 1]."""
        ...

    def get_state(self) -> SimState:
        """A snapshot of every env."""
        ...

    def set_state(self, state: SimState, env_ids: torch.Tensor | None = None) -> None:
        """Restore the given envs (default: all) from `state` (full batch or len(env_ids))."""
        ...

    def contacts(self) -> Contacts:
        """Object contacts of every env."""
        ...

    def tcp_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (N, 3) and quaternion (N, 4, wxyz) in the world frame."""
        ...

    def render(self, cameras: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """uint8 (N, H, W, 3) images of the named cameras."""
        ...

    def faults(self) -> torch.Tensor:
        """bool (N,): worlds that went unstable since their last reset or set_state."""
        ...


def check_action(action: torch.Tensor, num_envs: int, device: torch.device) -> torch.Tensor:
    """Raise ValueError unless `action` is a finite float32 (N, 6) tensor on `device`."""
    if not isinstance(action, torch.Tensor):
        raise ValueError(f"action must be a torch.Tensor, got {type(action).__name__}")
    if action.shape != (num_envs, ACTION_DIM):
        raise ValueError(f"action must have shape ({num_envs}, {ACTION_DIM}), got {tuple(action.shape)}")
    if action.dtype != torch.float32:
        raise ValueError(f"action must be float32, got {action.dtype}")
    if action.device.type != device.type:
        raise ValueError(f"action must be on device {device}, got {action.device}")
    if not torch.isfinite(action).all():
        raise ValueError("action contains NaN or inf")
    return action.clamp(-1.0, 1.0)


def check_env_ids(env_ids: torch.Tensor | None, num_envs: int, device: torch.device) -> torch.Tensor:
    """Raise ValueError unless env_ids is a 1-D integer tensor of distinct ids in [0, N)."""
    if env_ids is None:
        return torch.arange(num_envs, device=device)
    if not isinstance(env_ids, torch.Tensor):
        raise ValueError(f"env_ids must be a torch.Tensor, got {type(env_ids).__name__}")
    if env_ids.dtype in (torch.float16, torch.float32, torch.float64, torch.bool):
        raise ValueError(f"env_ids must be an integer tensor, got {env_ids.dtype}")
    if env_ids.ndim != 1:
        raise ValueError(f"env_ids must be 1-D, got shape {tuple(env_ids.shape)}")
    if env_ids.numel() and (env_ids.min() < 0 or env_ids.max() >= num_envs):
        raise ValueError(f"env_ids must lie in [0, {num_envs}), got {env_ids.tolist()}")
    if env_ids.unique().numel() != env_ids.numel():
        raise ValueError("env_ids must be distinct")
    return env_ids.to(device=device, dtype=torch.long)


def check_state(state: SimState, num_envs: int, num_objects: int) -> None:
    """Raise ValueError unless every field of `state` has the right shape and is finite."""
    if not isinstance(state, SimState):
        raise ValueError(f"state must be a SimState, got {type(state).__name__}")
    for name, shape in state_shapes(num_envs, num_objects).items():
        t = getattr(state, name)
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"state.{name} must be a torch.Tensor")
        if tuple(t.shape) != shape:
            raise ValueError(f"state.{name} must have shape {shape}, got {tuple(t.shape)}")
        if name == "obj_mask":
            if t.dtype != torch.bool:
                raise ValueError(f"state.obj_mask must be bool, got {t.dtype}")
        elif not torch.isfinite(t).all():
            raise ValueError(f"state.{name} contains NaN or inf")


def check_cameras(cameras: tuple[str, ...], known: tuple[str, ...]) -> None:
    """Raise ValueError for an empty request or a camera the scene does not have."""
    if isinstance(cameras, str):
        raise ValueError(f"cameras must be a tuple of names, e.g. ({cameras!r},)")
    if not cameras:
        raise ValueError(f"cameras must name at least one of {known}")
    for c in cameras:
        if c not in known:
            raise ValueError(f"unknown camera {c!r}; this scene has {known}")


def state_subset(state: SimState, env_ids: torch.Tensor, num_envs: int) -> SimState:
    """The rows of `state` meant for env_ids: all of a full batch is indexed, a sub-batch kept."""
    if state.num_envs == num_envs and env_ids.numel() != num_envs:
        return state.index(env_ids.to(state.arm_qpos.device))
    return state
