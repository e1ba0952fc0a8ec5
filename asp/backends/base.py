"""The backend protocol: SimState, Contacts, and the checks every backend applies at its boundary.

The game and the learner see only what is defined here, so any engine that implements
`Backend` runs the same self-play training.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from asp.objects import sample_placement
from asp.robot.controller import ControlTargets, TCPController
from asp.scene import SceneSpec

ACTION_DIM = 6
MAX_SPEED = 50.0
"""m/s or rad/s: a world moving faster than this is unstable and reported by faults()"""
WORLD_EXTENT = 5.0
"""m: an object farther than this from the arm's base (the origin) along any axis has left the world"""
MIN_QUAT_NORM = 1e-6
"""an object quaternion shorter than this has no orientation to normalise to"""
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
        """bool (N,): worlds that went unstable, or that the engine itself reset, since their last reset or set_state."""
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
    return action.detach().clamp(-1.0, 1.0)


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


def check_state(state: SimState, env_ids: torch.Tensor, num_objects: int, device: torch.device) -> SimState:
    """The state detached on `device`; ValueError naming the field and env unless every world can be simulated.

    Row j of `state` is meant for env env_ids[j].
    """
    if not isinstance(state, SimState):
        raise ValueError(f"state must be a SimState, got {type(state).__name__}")
    for name, shape in state_shapes(env_ids.numel(), num_objects).items():
        t = getattr(state, name)
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"state.{name} must be a torch.Tensor")
        if tuple(t.shape) != shape:
            raise ValueError(f"state.{name} must have shape {shape}, got {tuple(t.shape)}")
        if name == "obj_mask":
            if t.dtype != torch.bool:
                raise ValueError(f"state.obj_mask must be bool, got {t.dtype}")
        elif not torch.isfinite(t).all():
            raise ValueError(f"state.{name} of env {_first_bad(~torch.isfinite(t), env_ids)} contains NaN or inf")
    state = SimState(**{f.name: getattr(state, f.name).detach().to(device) for f in fields(state)})
    bad = unsimulable({f: getattr(state, f) for f in ENGINE_FIELDS})
    if torch.stack(list(bad.values())).any():  # one device sync when all is well
        name = next(n for n, b in bad.items() if b.any())
        raise ValueError(f"state.{name} of env {_first_bad(bad[name], env_ids)} {UNSIMULABLE[name]}")
    return state


def _first_bad(bad: torch.Tensor, env_ids: torch.Tensor) -> int:
    """The env id of the first row with a True anywhere in `bad`."""
    rows = bad.reshape(bad.shape[0], -1).any(1)
    return int(env_ids[rows.nonzero()[0, 0].to(env_ids.device)])


UNSIMULABLE = {
    "arm_qpos": "is not finite",
    "finger_qpos": "is not finite",
    "arm_qvel": f"has a joint faster than MAX_SPEED = {MAX_SPEED} rad/s",
    "finger_qvel": f"has a finger faster than MAX_SPEED = {MAX_SPEED} m/s",
    "obj_pos": f"puts an object outside the world (farther than WORLD_EXTENT = {WORLD_EXTENT} m along an axis)",
    "obj_quat": f"has a quaternion of (near) zero norm (below {MIN_QUAT_NORM}); it must be a rotation (w, x, y, z)",
    "obj_linvel": f"has an object faster than MAX_SPEED = {MAX_SPEED} m/s",
    "obj_angvel": f"has an object spinning faster than MAX_SPEED = {MAX_SPEED} rad/s",
}
"""Why a world fails `unsimulable`, per field, for set_state's error message"""


def unsimulable(s: Mapping[str, Any]) -> dict[str, Any]:
    """Per field of UNSIMULABLE, bool (N,): worlds no engine can (go on) simulate from these values.

    One rule for set_state's check and every engine's faults(). It works on numpy arrays and torch
    tensors alike; comparisons with NaN are False, so a non-finite value always counts as bad.
    """
    n = s["arm_qpos"].shape[0]
    inf = float("inf")

    def bad(ok: Any) -> Any:
        return ~ok.reshape(n, -1).all(1)

    def norm2(v: Any) -> Any:
        return (v * v).sum(-1)

    quat2 = norm2(s["obj_quat"])
    return {
        "arm_qpos": bad(abs(s["arm_qpos"]) < inf),
        "finger_qpos": bad(abs(s["finger_qpos"]) < inf),
        "arm_qvel": bad(abs(s["arm_qvel"]) <= MAX_SPEED),
        "finger_qvel": bad(abs(s["finger_qvel"]) <= MAX_SPEED),
        "obj_pos": bad(abs(s["obj_pos"]) <= WORLD_EXTENT),
        "obj_quat": bad((quat2 >= MIN_QUAT_NORM**2) & (quat2 < inf)),
        "obj_linvel": bad(norm2(s["obj_linvel"]) <= MAX_SPEED**2),
        "obj_angvel": bad(norm2(s["obj_angvel"]) <= MAX_SPEED**2),
    }


def unstable_worlds(s: Mapping[str, np.ndarray]) -> np.ndarray:
    """bool (N,): worlds whose engine arrays break the `unsimulable` rule (a faults() check)."""
    with np.errstate(all="ignore"):
        return np.any(np.stack(list(unsimulable(s).values())), axis=0)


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


def initial_state(controller: TCPController, rng: np.random.Generator, n: int) -> SimState:
    """n fresh float64 states: home pose, gripper open, objects resting apart, zero velocities."""
    spec = controller.spec
    k = spec.num_objects
    pos = np.zeros((n, k, 3))
    quat = np.zeros((n, k, 4))
    for i in range(n):
        xy, yaw = sample_placement(spec, rng)
        pos[i, :, :2] = xy
        pos[i, :, 2] = [spec.table.height + o.half_size[2] for o in spec.objects]
        quat[i, :, 0], quat[i, :, 3] = np.cos(yaw / 2), np.sin(yaw / 2)
    home = controller.home(n)
    dev = controller.device

    def zeros(*shape: int) -> torch.Tensor:
        return torch.zeros(*shape, dtype=torch.float64, device=dev)

    return SimState(
        arm_qpos=home.arm_target.double(),
        arm_qvel=zeros(n, 6),
        finger_qpos=zeros(n, 2),
        finger_qvel=zeros(n, 2),
        obj_pos=torch.from_numpy(pos).to(dev),
        obj_quat=torch.from_numpy(quat).to(dev),
        obj_linvel=zeros(n, k, 3),
        obj_angvel=zeros(n, k, 3),
        obj_mask=torch.ones(n, k, dtype=torch.bool, device=dev),
        tcp_target_pos=home.tcp_target_pos.double(),
        tcp_target_rot=home.tcp_target_rot.double(),
        gripper_target=home.gripper_target.double(),
        pid_integral=zeros(n, 2),
        arm_target=home.arm_target.double(),
    )


class BackendBase:
    """What every engine shares: setup, the controller's targets, the boundary checks, the order of a call.

    Each call checks all its input and computes what it will store before it changes anything,
    so a call that raises leaves the backend exactly as it was. An engine implements `_advance`
    (the physics of one control step), `_write` (engine fields of some worlds), get_state,
    faults and the sensing methods.
    """

    def __init__(self, spec: SceneSpec, num_envs: int, device: str | torch.device, seed: int) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.spec = spec
        self.num_envs = int(num_envs)
        self.device = torch.device(device)
        if self.device.type == "cpu":
            # The engines step on their own threads or processes; torch's intra-op pool only fights them
            # (measured: a 6x6 batched solve went from 0.03 ms to 7 ms with 2 intra-op threads).
            torch.set_num_threads(1)
        self.controller = TCPController(spec, self.device)
        self.rng = np.random.default_rng(seed)
        self.targets = self.controller.home(self.num_envs)
        self.obj_mask = torch.ones(self.num_envs, spec.num_objects, dtype=torch.bool, device=self.device)

    def step(self, action: torch.Tensor) -> None:
        """One control step: new IK targets, then the engine's substeps; the targets are kept once they ran."""
        action = check_action(action, self.num_envs, self.device)
        targets = self.controller.apply(action, self.targets)
        self._advance(targets)
        self.targets = targets

    def reset(self, env_ids: torch.Tensor | None = None) -> SimState:
        """Fresh sampled initial states for env_ids (default all): home pose, objects placed apart."""
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        self.set_state(initial_state(self.controller, self.rng, ids.numel()), ids)
        return self.get_state()

    def set_state(self, state: SimState, env_ids: torch.Tensor | None = None) -> None:
        """Restore env_ids (default all) from a full-batch state or a sub-batch of len(env_ids)."""
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        state = check_state(state_subset(state, ids, self.num_envs), ids, self.spec.num_objects, self.device)
        targets = self.targets.replace_envs(ids, ControlTargets(
            state.tcp_target_pos, state.tcp_target_rot, state.gripper_target, state.arm_target))
        self._write(state, ids)
        self.obj_mask[ids] = state.obj_mask
        self.targets = targets

    def controller_state(self, dtype: torch.dtype) -> dict[str, torch.Tensor]:
        """The SimState fields that are not the engine's (targets and mask), as copies in `dtype`."""
        c = self.targets
        return {
            "obj_mask": self.obj_mask.clone(),
            "tcp_target_pos": c.tcp_target_pos.to(dtype).clone(),
            "tcp_target_rot": c.tcp_target_rot.to(dtype).clone(),
            "gripper_target": c.gripper_target.to(dtype).clone(),
            "arm_target": c.arm_target.to(dtype).clone(),
        }

    def get_state(self) -> SimState:
        """A snapshot of every env (the engine's)."""
        raise NotImplementedError

    def _advance(self, targets: ControlTargets) -> None:
        """Run one control step's substeps towards `targets` (already checked) in every world."""
        raise NotImplementedError

    def _write(self, state: SimState, ids: torch.Tensor) -> None:
        """Write the engine fields of a checked state into worlds ids and clear their faults."""
        raise NotImplementedError

    def close(self) -> None:
        """Free what the engine holds (nothing by default)."""
