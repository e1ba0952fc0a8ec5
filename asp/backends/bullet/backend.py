"""The PyBullet backend: N worlds, one DIRECT client each, joint servos to the shared IK targets.

The TCP controller (IK) and the gripper PID law are asp.robot's, as in every backend; the arm
joints are bullet position servos closing errors at the mujoco servos' kp/kd rate, the fingers
take the PID force at every substep. Cameras use the TinyRenderer.
"""

from __future__ import annotations

import numpy as np
import torch

from asp.backends.base import (
    ENGINE_FIELDS,
    Contacts,
    SimState,
    check_action,
    check_cameras,
    check_env_ids,
    check_state,
    state_subset,
)
from asp.backends.bullet.worlds import LocalWorlds, ProcessWorlds
from asp.backends.initial import initial_state
from asp.robot.controller import ControlTargets, TCPController
from asp.scene import SceneSpec


class BulletBackend:
    """N worlds of one SceneSpec in PyBullet; `workers` > 1 spreads them over processes.

    One process is the default: on 2 cores the per-step IK (in this process) dominates and the
    pipe round trips ate what the second core gave (see worlds.py).
    """

    def __init__(
        self,
        spec: SceneSpec,
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        seed: int = 0,
        workers: int = 1,
        solver_iterations: int = 50,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.spec = spec
        self.num_envs = num_envs
        self.device = torch.device(device)
        if self.device.type == "cpu":
            torch.set_num_threads(1)
        self.controller = TCPController(spec, self.device)
        self.rng = np.random.default_rng(seed)
        self.targets = self.controller.home(num_envs)
        self.obj_mask = torch.ones(num_envs, spec.num_objects, dtype=torch.bool, device=self.device)
        self.workers = max(1, min(workers, num_envs))
        if self.workers > 1:
            self.worlds: LocalWorlds | ProcessWorlds = ProcessWorlds(spec, num_envs, self.workers, solver_iterations)
        else:
            self.worlds = LocalWorlds(spec, num_envs, solver_iterations)
        self._faults = np.zeros(num_envs, dtype=bool)
        self.reset()

    def _t(self, x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device)

    # -- stepping -------------------------------------------------------------------------

    def step(self, action: torch.Tensor) -> None:
        """One control step: new IK targets, then `substeps` physics steps with the gripper PID."""
        action = check_action(action, self.num_envs, self.device)
        self.targets = self.controller.apply(action, self.targets)
        arm_target = self.targets.arm_target.double().cpu().numpy()
        grip = self.targets.gripper_target.double().cpu().numpy()
        self._faults = self.worlds.step(arm_target, grip)

    def faults(self) -> torch.Tensor:
        """bool (N,): worlds that went unstable since their last reset or set_state."""
        return self._t(self._faults.copy())

    # -- state ----------------------------------------------------------------------------

    def reset(self, env_ids: torch.Tensor | None = None) -> SimState:
        """Fresh sampled initial states for env_ids (default all): home pose, objects placed apart."""
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        self.set_state(initial_state(self.controller, self.rng, ids.numel()), ids)
        return self.get_state()

    def get_state(self) -> SimState:
        """A float64 snapshot of every world."""
        s = self.worlds.get()
        c = self.targets
        return SimState(
            **{k: self._t(s[k]) for k in ENGINE_FIELDS},
            obj_mask=self.obj_mask.clone(),
            tcp_target_pos=c.tcp_target_pos.double().clone(),
            tcp_target_rot=c.tcp_target_rot.double().clone(),
            gripper_target=c.gripper_target.double().clone(),
            arm_target=c.arm_target.double().clone(),
        )

    def set_state(self, state: SimState, env_ids: torch.Tensor | None = None) -> None:
        """Restore env_ids (default all) from a full-batch state or a sub-batch of len(env_ids)."""
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        state = state_subset(state, ids, self.num_envs)
        check_state(state, ids.numel(), self.spec.num_objects)
        arrays = {k: getattr(state, k).detach().double().cpu().numpy() for k in ENGINE_FIELDS}
        ids_np = ids.cpu().numpy()
        self.worlds.set(ids_np, arrays, state.arm_target.detach().double().cpu().numpy())
        self._faults[ids_np] = False
        self.obj_mask[ids] = state.obj_mask.to(self.device)
        self.targets = self.targets.replace_envs(ids, ControlTargets(
            state.tcp_target_pos, state.tcp_target_rot, state.gripper_target, state.arm_target))

    # -- sensing --------------------------------------------------------------------------

    def contacts(self) -> Contacts:
        """Object-finger and object-table contacts from each world's contact manifolds."""
        grip, table = self.worlds.contacts()
        return Contacts(self._t(grip), self._t(table))

    def tcp_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (N, 3) and quaternion (N, 4, wxyz) of every world."""
        pos, quat = self.worlds.tcp()
        return self._t(pos), self._t(quat)

    def render(self, cameras: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """uint8 (N, H, W, 3) per camera; 'goal' is the front camera with the robot hidden."""
        check_cameras(cameras, self.spec.camera_names)
        return {name: self._t(img) for name, img in self.worlds.render(tuple(cameras)).items()}

    def close(self) -> None:
        """Disconnect every physics client (and stop the workers)."""
        self.worlds.close()
