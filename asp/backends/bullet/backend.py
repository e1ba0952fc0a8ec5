"""The PyBullet backend: N worlds, one DIRECT client each, joint servos to the shared IK targets.

The TCP controller (IK) and the gripper PID law are asp.robot's, as in every backend; the arm
joints are bullet velocity motors driven, at every substep, to the velocity MuJoCo's position
servos would reach under the same load (world.servo_velocity); the fingers take the PID force at
every substep. Cameras use the TinyRenderer.
"""

from __future__ import annotations

import numpy as np
import torch

from asp.backends.base import (
    ENGINE_FIELDS,
    STATE_FAULTS,
    BackendBase,
    Contacts,
    SimState,
    check_cameras,
)
from asp.backends.bullet.worlds import LocalWorlds, ProcessWorlds
from asp.robot.controller import ControlTargets
from asp.scene import SceneSpec

MB_PER_WORLD = 30
"""Resident memory one world takes: measured 28.3-29.0 MB (1 to 8 blocks, 64 or 128 px images, after steps
and renders), whatever the objects; the rest of the physics client's arrays and caches."""


def available_mb() -> float:
    """MemAvailable from /proc/meminfo in MB (inf where there is none to read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("inf")


def check_memory(num_envs: int) -> None:
    """Raise ValueError when num_envs worlds would not fit in the memory available (bullet aborts instead)."""
    need, have = num_envs * MB_PER_WORLD, available_mb()
    if need > have:
        raise ValueError(
            f"bullet needs about {need:,.0f} MB for num_envs={num_envs} ({MB_PER_WORLD} MB a world), but this "
            f"machine has {have:,.0f} MB available (MemAvailable); use num_envs <= {int(have // MB_PER_WORLD)}"
        )


class BulletBackend(BackendBase):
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
        super().__init__(spec, num_envs, device, seed)
        num_envs = self.num_envs
        check_memory(num_envs)
        self.workers = max(1, min(workers, num_envs))
        if self.workers > 1:
            self.worlds: LocalWorlds | ProcessWorlds = ProcessWorlds(spec, num_envs, self.workers, solver_iterations)
        else:
            self.worlds = LocalWorlds(spec, num_envs, solver_iterations)
        self.fault_log = self._fault_log()
        self.reset()

    def _t(self, x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device)

    # -- stepping -------------------------------------------------------------------------

    def _advance(self, targets: ControlTargets) -> None:
        """`substeps` physics steps with the gripper PID in every world."""
        arm_target = targets.arm_target.double().cpu().numpy()
        grip = targets.gripper_target.double().cpu().numpy()
        kinds = self.worlds.step(arm_target, grip)
        self.fault_log.add({k: kinds[:, i] for i, k in enumerate(STATE_FAULTS)})

    # -- state ----------------------------------------------------------------------------

    def get_state(self) -> SimState:
        """A float64 snapshot of every world."""
        s = self.worlds.get()
        return SimState(**{k: self._t(s[k]) for k in ENGINE_FIELDS}, **self.controller_state(torch.float64))

    def _write(self, state: SimState, ids: torch.Tensor) -> None:
        """Write the checked rows into worlds ids (fresh object bodies, joints, PID integrals)."""
        arrays = {k: getattr(state, k).double().cpu().numpy() for k in ENGINE_FIELDS}
        ids_np = ids.cpu().numpy()
        self.worlds.set(ids_np, arrays)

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
