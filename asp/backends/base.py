"""The backend protocol: SimState, Contacts, and the checks every backend applies at its boundary.

The game and the learner see only what is defined here, so any engine that implements
`Backend` runs the same self-play training.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from asp.actions import ACTION_DIM
from asp.jit import all_finite
from asp.objects import sample_placement
from asp.robot.controller import ControlTargets, TCPController
from asp.scene import SceneSpec

MAX_SPEED = 50.0
"""m/s or rad/s: a world whose joints or objects move faster than this is unstable and reported by faults()"""
MAX_SPIN = 300.0
"""rad/s: the same for an object's spin. Light mesh objects (10-30 g) knocked by the arm at full speed spin at
50-75 rad/s and simulate on (bench/contact_counts.py: 3-6 such world-steps in 16,000 with 8 random meshes)"""
WORLD_EXTENT = 5.0
"""m: an object farther than this from the arm's base (the origin) along any axis has left the world"""
MIN_QUAT_NORM = 1e-6
"""an object quaternion shorter than this has no orientation to normalise to"""
ENGINE_FIELDS = ("arm_qpos", "arm_qvel", "finger_qpos", "finger_qvel", "obj_pos", "obj_quat", "obj_linvel",
                 "obj_angvel", "pid_integral")
"""SimState fields a CPU engine keeps per world (the rest is the controller's targets and the mask)"""
STATE_FAULTS = {"nonfinite": ("arm_qpos", "finger_qpos"), "speed": ("arm_qvel", "finger_qvel", "obj_linvel", "obj_angvel"),
                "outside_world": ("obj_pos",), "bad_quat": ("obj_quat",)}
"""fault kinds a world's state shows, each from fields of `unsimulable`"""
FAULT_KINDS = (*STATE_FAULTS, "engine")
"""the kinds every backend's fault_kinds() reports; 'engine': the engine itself gave up on the world (a MuJoCo
warning and reset); an engine may add its own (warp: contact_overflow, constraint_overflow), and a backend
whose value checks cannot read the device adds 'bad_action' (see `host_checks`)"""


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

    def render(self, cameras: tuple[str, ...], env_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """uint8 (N, H, W, 3) images of the named cameras (of worlds env_ids only, in that order, where given)."""
        ...

    def set_state_where(self, state: SimState, mask: torch.Tensor) -> None:
        """Restore the worlds where mask (N,) bool from the rows of a full-batch `state`; no host read on a GPU."""
        ...

    def faults(self) -> torch.Tensor:
        """bool (N,): worlds that went unstable, or that the engine itself reset, since their last reset or set_state."""
        ...

    def fault_kinds(self) -> dict[str, torch.Tensor]:
        """Per kind, bool (N,): why each world in faults() faulted (their union is faults())."""
        ...

    def close(self) -> None:
        """Free the engine's threads, processes and clients; the backend is not used after."""
        ...

    def engine_rate(self, steps: int) -> float | None:
        """Physics steps/s of the bare engine on the same model and world states (None: no such path)."""
        ...


def host_checks(device: torch.device) -> bool:
    """Whether value checks (finite actions) may read tensors on `device` and raise: free on the CPU, a sync on CUDA."""
    return device.type != "cuda"


def check_action(action: torch.Tensor, num_envs: int, device: torch.device,
                 read: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The action (the controller clamps it), and which rows were not finite; ValueError unless it is a float32
    (N, 6) tensor on `device`.

    With `read` (host_checks) a NaN or inf also raises; without, those rows become zeros and come back
    flagged (N,) bool, for the caller to report as faults, and nothing is read on the host.
    """
    if not isinstance(action, torch.Tensor):
        raise ValueError(f"action must be a torch.Tensor, got {type(action).__name__}")
    if action.shape != (num_envs, ACTION_DIM):
        raise ValueError(f"action must have shape ({num_envs}, {ACTION_DIM}), got {tuple(action.shape)}")
    if action.dtype != torch.float32:
        raise ValueError(f"action must be float32, got {action.dtype}")
    if action.device.type != device.type:
        raise ValueError(f"action must be on device {device}, got {action.device}")
    action = action.detach()
    if read:
        # on the CPU one compiled pass: a fifth of the time of one torch reduction at one world
        finite = all_finite(action.numpy()) if action.device.type == "cpu" else bool(torch.isfinite(action).all())
        if not finite:
            raise ValueError("action contains NaN or inf")
        return action, None
    bad = ~torch.isfinite(action).all(1)
    return torch.where(bad.unsqueeze(-1), 0.0, action), bad


def check_mask(mask: torch.Tensor, num_envs: int, device: torch.device) -> torch.Tensor:
    """Raise ValueError unless mask is a bool (N,) tensor on `device` (its values are not read)."""
    if not isinstance(mask, torch.Tensor):
        raise ValueError(f"mask must be a torch.Tensor, got {type(mask).__name__}")
    if mask.dtype != torch.bool:
        raise ValueError(f"mask must be bool, got {mask.dtype}")
    if mask.shape != (num_envs,):
        raise ValueError(f"mask must have shape ({num_envs},), got {tuple(mask.shape)}")
    if mask.device.type != device.type:
        raise ValueError(f"mask must be on device {device}, got {mask.device}")
    return mask.detach()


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


def check_state_shapes(state: SimState, num_envs: int, num_objects: int, device: torch.device) -> SimState:
    """The state detached on `device`; ValueError unless every field is a tensor of its shape (values not read)."""
    if not isinstance(state, SimState):
        raise ValueError(f"state must be a SimState, got {type(state).__name__}")
    for name, shape in state_shapes(num_envs, num_objects).items():
        t = getattr(state, name)
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"state.{name} must be a torch.Tensor")
        if tuple(t.shape) != shape:
            raise ValueError(f"state.{name} must have shape {shape}, got {tuple(t.shape)}")
        if name == "obj_mask" and t.dtype != torch.bool:
            raise ValueError(f"state.obj_mask must be bool, got {t.dtype}")
    return SimState(**{f.name: getattr(state, f.name).detach().to(device) for f in fields(state)})


def check_state(state: SimState, env_ids: torch.Tensor, num_objects: int, device: torch.device) -> SimState:
    """The state detached on `device`; ValueError naming the field and env unless every world can be simulated.

    Row j of `state` is meant for env env_ids[j].
    """
    state = check_state_shapes(state, env_ids.numel(), num_objects, device)
    for f in fields(state):
        t = getattr(state, f.name)
        if f.name != "obj_mask" and not torch.isfinite(t).all():
            raise ValueError(f"state.{f.name} of env {_first_bad(~torch.isfinite(t), env_ids)} contains NaN or inf")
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
    "obj_angvel": f"has an object spinning faster than MAX_SPIN = {MAX_SPIN} rad/s",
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
        return ~ok.reshape(n, math.prod(ok.shape[1:])).all(1)  # no -1: an empty batch has no size to infer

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
        "obj_angvel": bad(norm2(s["obj_angvel"]) <= MAX_SPIN**2),
    }


def any_of(flags: Iterable[Any]) -> Any:
    """The elementwise or of bool arrays or tensors."""
    return functools.reduce(operator.or_, flags)


def state_fault_kinds(s: Mapping[str, Any]) -> dict[str, Any]:
    """Per kind of STATE_FAULTS, bool (N,): worlds whose engine fields (numpy or torch) break `unsimulable`."""
    with np.errstate(all="ignore"):
        bad = unsimulable(s)
    return {kind: any_of(bad[f] for f in names) for kind, names in STATE_FAULTS.items()}


def row_faults(state: SimState) -> dict[str, torch.Tensor]:
    """Per kind of STATE_FAULTS, bool (N,): rows of a state no engine can simulate; a NaN or inf in a field
    that `unsimulable` does not cover (the controller's targets, the PID integral) counts as 'nonfinite'."""
    kinds = state_fault_kinds({f: getattr(state, f) for f in ENGINE_FIELDS})
    n = state.num_envs
    rest = [getattr(state, f.name) for f in fields(state) if f.name not in UNSIMULABLE and f.name != "obj_mask"]
    kinds["nonfinite"] = any_of([kinds["nonfinite"], *(~torch.isfinite(t).reshape(n, -1).all(1) for t in rest)])
    return kinds


class FaultLog:
    """Per kind, bool (N,) flags of the worlds that faulted since their last write.

    numpy for a CPU engine (its threads and workers flag worlds one by one, for free), torch on the
    device for a GPU one (flags set and cleared without a host read).
    """

    def __init__(self, kinds: Iterable[str], num_envs: int, device: torch.device | None = None) -> None:
        self.device = device
        self.flags = {k: self._zeros(num_envs) for k in kinds}

    def _zeros(self, n: int) -> Any:
        if self.device is None:
            return np.zeros(n, dtype=bool)
        return torch.zeros(n, dtype=torch.bool, device=self.device)

    def _own(self, x: Any) -> Any:
        """x as the log's own array type."""
        if self.device is None:
            return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
        return torch.as_tensor(x, device=self.device)

    def add(self, kinds: Mapping[str, Any]) -> None:
        """Flag the worlds of each kind (bool (N,) each)."""
        for kind, hit in kinds.items():
            self.flags[kind] |= self._own(hit)

    def clear(self, ids: Any) -> None:
        """Clear every kind of the worlds `ids` (an index array)."""
        ids = self._own(ids)
        for f in self.flags.values():
            f[ids] = False

    def clear_where(self, mask: Any) -> None:
        """Clear every kind of the worlds where mask (N,) bool."""
        keep = ~self._own(mask)
        for f in self.flags.values():
            f &= keep

    def any(self) -> torch.Tensor:
        """bool (N,) torch: the worlds with a fault of any kind."""
        x = any_of(self.flags.values())  # a new array: there are always several kinds
        return torch.from_numpy(x) if isinstance(x, np.ndarray) else x

    def kinds(self) -> dict[str, torch.Tensor]:
        """Per kind, a bool (N,) torch copy."""
        return {k: self._tensor(v) for k, v in self.flags.items()}

    def _tensor(self, x: Any) -> torch.Tensor:
        return torch.from_numpy(x.copy()) if isinstance(x, np.ndarray) else x.clone()


def check_cameras(cameras: tuple[str, ...], known: tuple[str, ...]) -> None:
    """Raise ValueError for an empty request or a camera the scene does not have."""
    if isinstance(cameras, str):
        raise ValueError(f"cameras must be a tuple of names, e.g. ({cameras!r},)")
    if not cameras:
        raise ValueError(f"cameras must name at least one of {known}")
    for c in cameras:
        if c not in known:
            raise ValueError(f"unknown camera {c!r}; this scene has {known}")


def host_arrays(obj: SimState | ControlTargets, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The named fields of a state or targets as float64 numpy arrays: what a CPU engine writes."""
    return {f: getattr(obj, f).double().cpu().numpy() for f in names}


def targets_where(mask: torch.Tensor, new: ControlTargets, old: ControlTargets) -> ControlTargets:
    """The rows of `new` where mask (N,) bool, of `old` elsewhere (both full batches), in old's dtypes."""
    out = {}
    for f in fields(old):
        o = getattr(old, f.name)
        out[f.name] = torch.where(mask.view(-1, *([1] * (o.dim() - 1))), getattr(new, f.name).to(o.device, o.dtype), o)
    return ControlTargets(**out)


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
    """What every engine shares: setup, the controller's targets, the boundary checks, the order of a call, faults.

    Each call checks all its input and computes what it will store before it changes anything,
    so a call that raises leaves the backend exactly as it was. An engine implements `_build` (its
    worlds, from the keyword options of the constructor), `_advance` (the physics of one control
    step), `_write` (engine fields of some worlds), `_read` (engine fields of every world),
    `contacts`, `tcp_pose`, `_render` and `_corrupt_world`, and records its worlds' faults in
    `fault_log`; `close` and `engine_rate` where it holds something or has a bare-engine path.
    docs/backends.md shows a minimal engine.

    Checks of shape, dtype, device and env ids always raise ValueError. Checks of values raise
    only where reading them costs nothing (`host_checks`: tensors on the CPU); on a CUDA device
    step() and set_state_where() never read the host, and bad values become faults instead.
    """

    ENGINE_FAULTS: tuple[str, ...] = ()
    """fault kinds this engine reports beyond FAULT_KINDS"""
    DEFAULT_DEVICE = "cpu"
    """the torch device when the caller names none"""
    STATE_DTYPE = torch.float64
    """the float dtype of get_state's tensors (the engine's own precision)"""
    FAULTS_ON_DEVICE = False
    """fault flags as torch tensors on the device (a GPU engine: no host read), else numpy (a CPU engine)"""

    def __init__(self, spec: SceneSpec, num_envs: int = 1, device: str | torch.device | None = None, seed: int = 0,
                 **options: Any) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.spec = spec
        self.num_envs = int(num_envs)
        self.device = torch.device(self.DEFAULT_DEVICE if device is None else device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"{type(self).__name__} on {str(device)!r} needs a GPU; use device='cpu'")
        self.host_checks = host_checks(self.device)
        """value checks raise (True) or become faults without a host read (False, on CUDA)"""
        self.controller = TCPController(spec, self.device)
        self.rng = np.random.default_rng(seed)
        self.targets = self.controller.home(self.num_envs)
        self.obj_mask = torch.ones(self.num_envs, spec.num_objects, dtype=torch.bool, device=self.device)
        self.fault_log = self._fault_log(self.device if self.FAULTS_ON_DEVICE else None)
        self._build(**options)
        self.reset()

    def _fault_log(self, device: torch.device | None = None) -> FaultLog:
        """The log of this backend's fault kinds: numpy flags (device None) or torch flags on `device`."""
        kinds = (*FAULT_KINDS, *self.ENGINE_FAULTS, *(() if self.host_checks else ("bad_action",)))
        return FaultLog(kinds, self.num_envs, device)

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        """A CPU engine's numpy array as a tensor on the device."""
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device)

    def step(self, action: torch.Tensor) -> None:
        """One control step: new IK targets, then the engine's substeps; the targets are kept once they ran.

        A NaN or inf action raises ValueError where host_checks; on CUDA its world steps with a zero action
        instead and reports a 'bad_action' fault.
        """
        action, bad = check_action(action, self.num_envs, self.device, self.host_checks)
        targets = self.controller.apply(action, self.targets)
        self._advance(targets)
        self.targets = targets
        if bad is not None:
            self.fault_log.add({"bad_action": bad})

    def reset(self, env_ids: torch.Tensor | None = None) -> SimState:
        """Fresh sampled initial states for env_ids (default all): home pose, objects placed apart."""
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        self.set_state(initial_state(self.controller, self.rng, ids.numel()), ids)
        return self.get_state()

    def set_state(self, state: SimState, env_ids: torch.Tensor | None = None) -> None:
        """Restore env_ids (default all) from a full-batch state or a sub-batch of len(env_ids).

        Every check raises ValueError (ids, shapes, NaN, unsimulable values) at the cost of host reads; the
        game's per-step writes use set_state_where, which reads nothing.
        """
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        state = check_state(state_subset(state, ids, self.num_envs), ids, self.spec.num_objects, self.device)
        targets = self.targets.replace_envs(ids, ControlTargets(
            state.tcp_target_pos, state.tcp_target_rot, state.gripper_target, state.arm_target))
        self._write(state, ids)
        self.fault_log.clear(ids)
        self.obj_mask[ids] = state.obj_mask
        self.targets = targets

    def set_state_where(self, state: SimState, mask: torch.Tensor) -> None:
        """Restore the worlds where mask (N,) bool from the same rows of a full-batch `state`; the others untouched.

        The rows where mask is False are never read (they may hold anything). A masked row no engine can
        simulate (NaN or inf anywhere, or what `unsimulable` refuses) does not raise: its world keeps the
        state it had and reports a fault of that kind (faults(), fault_kinds()) until its next write. Only
        the types, shapes and devices of `state` and `mask` raise ValueError. A CPU engine reads the mask
        on the host; a GPU engine writes every row through `where` and reads nothing.
        """
        mask = check_mask(mask, self.num_envs, self.device)
        state = check_state_shapes(state, self.num_envs, self.spec.num_objects, self.device)
        if host_checks(self.device) and not bool(mask.any()):
            return  # most steps change no world's turn: nothing to check or write (a free read on the CPU)
        bad = {k: b & mask for k, b in row_faults(state).items()}
        ok = mask & ~any_of(bad.values())
        targets = targets_where(ok, ControlTargets(
            state.tcp_target_pos, state.tcp_target_rot, state.gripper_target, state.arm_target), self.targets)
        self._write_where(state, ok)
        self.fault_log.clear_where(ok)
        self.fault_log.add(bad)
        self.obj_mask = torch.where(ok.unsqueeze(-1), state.obj_mask, self.obj_mask)
        self.targets = targets

    def _write_where(self, state: SimState, ok: torch.Tensor) -> None:
        """Write the rows of a full-batch state where ok into those worlds: a CPU engine's _write on their ids."""
        ids = ok.nonzero().squeeze(-1)  # the host read a CPU engine makes anyway
        if ids.numel():
            self._write(state.index(ids), ids)

    def faults(self) -> torch.Tensor:
        """bool (N,): worlds that went unstable, or that the engine itself gave up on, since their last write."""
        return self.fault_log.any().to(self.device)

    def fault_kinds(self) -> dict[str, torch.Tensor]:
        """Per kind (FAULT_KINDS, the engine's own, 'bad_action' on CUDA), bool (N,): a world may show several;
        their union is faults()."""
        return {k: v.to(self.device) for k, v in self.fault_log.kinds().items()}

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
        """A snapshot of every env: the engine's fields (`_read`) and the controller's, in STATE_DTYPE."""
        return SimState(**self._read(), **self.controller_state(self.STATE_DTYPE))

    def render(self, cameras: tuple[str, ...], env_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """uint8 (N, H, W, 3) per camera, or (len(env_ids), H, W, 3) of those worlds (a CPU engine draws only
        them: the goal image of the worlds that just got a goal); 'goal' is the front camera with the robot hidden."""
        check_cameras(cameras, self.spec.camera_names)
        ids = None if env_ids is None else check_env_ids(env_ids, self.num_envs, self.device)
        return self._render(tuple(cameras), ids)

    def close(self) -> None:
        """Free what the engine holds (threads, processes, clients); nothing by default."""

    def engine_rate(self, steps: int) -> float | None:
        """Physics steps/s of the bare engine on this model from the worlds' current states, no asp code around it
        (`steps` control steps' worth); None where the engine has no such path. `asp bench` sets it beside ours."""
        return None

    # -- what an engine implements ---------------------------------------------------------

    def _build(self, **options: Any) -> None:
        """Build the engine's worlds (spec, num_envs, device, controller and fault_log are set); the options are
        the engine's own constructor keywords. reset() runs after."""
        raise NotImplementedError

    def _advance(self, targets: ControlTargets) -> None:
        """Run one control step's substeps towards `targets` (already checked) in every world."""
        raise NotImplementedError

    def _write(self, state: SimState, ids: torch.Tensor) -> None:
        """Write the engine fields of a checked state into worlds ids (set_state clears their faults)."""
        raise NotImplementedError

    def _read(self) -> dict[str, torch.Tensor]:
        """ENGINE_FIELDS of every world as copies on the device (object angular velocity in the world frame)."""
        raise NotImplementedError

    def contacts(self) -> Contacts:
        """Object contacts of every env."""
        raise NotImplementedError

    def tcp_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (N, 3) and quaternion (N, 4, wxyz) of every world."""
        raise NotImplementedError

    def _render(self, cameras: tuple[str, ...], env_ids: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """uint8 images per camera of a checked request: every world's (None), else those of env_ids in order."""
        raise NotImplementedError

    def _corrupt_world(self, env: int) -> None:
        """Break world env behind the protocol's back, as an engine blow-up would: the contract tests' fault case
        (the next step must report it in faults())."""
        raise NotImplementedError
