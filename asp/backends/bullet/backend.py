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
    host_arrays,
)
from asp.backends.bullet.worlds import LocalWorlds, ProcessWorlds
from asp.robot.controller import ControlTargets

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

    def _build(self, workers: int = 1, solver_iterations: int = 50) -> None:
        """One DIRECT client a world, in this process or (`workers` > 1) spread over worker processes."""
        check_memory(self.num_envs)
        self.workers = max(1, min(workers, self.num_envs))
        if self.workers > 1:
            self.worlds: LocalWorlds | ProcessWorlds = ProcessWorlds(self.spec, self.num_envs, self.workers,
                                                                      solver_iterations)
        else:
            self.worlds = LocalWorlds(self.spec, self.num_envs, solver_iterations)

    # -- stepping -------------------------------------------------------------------------

    def _advance(self, targets: ControlTargets) -> None:
        """`substeps` physics steps with the gripper PID in every world."""
        t = host_arrays(targets, ("arm_target", "gripper_target"))
        kinds = self.worlds.step(t["arm_target"], t["gripper_target"])
        self.fault_log.add({k: kinds[:, i] for i, k in enumerate(STATE_FAULTS)})

    # -- state ----------------------------------------------------------------------------

    def _read(self) -> dict[str, torch.Tensor]:
        """Every world's float64 engine fields."""
        s = self.worlds.get()
        return {k: self._tensor(s[k]) for k in ENGINE_FIELDS}

    def _write(self, state: SimState, ids: torch.Tensor) -> None:
        """Write the checked rows into worlds ids (fresh object bodies, joints, PID integrals)."""
        self.worlds.set(ids.cpu().numpy(), host_arrays(state, ENGINE_FIELDS))

    # -- sensing --------------------------------------------------------------------------

    def contacts(self) -> Contacts:
        """Object-finger and object-table contacts from each world's contact manifolds."""
        grip, table = self.worlds.contacts()
        return Contacts(self._tensor(grip), self._tensor(table))

    def tcp_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (N, 3) and quaternion (N, 4, wxyz) of every world."""
        pos, quat = self.worlds.tcp()
        return self._tensor(pos), self._tensor(quat)

    def _render(self, cameras: tuple[str, ...], env_ids: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """The asked worlds' TinyRenderer images; 'goal' with the robot's visuals hidden."""
        ids = np.arange(self.num_envs) if env_ids is None else env_ids.cpu().numpy()
        return {name: self._tensor(img) for name, img in self.worlds.render(cameras, ids).items()}

    def _corrupt_world(self, env: int) -> None:
        """Object 0 of world env launched at 10 km/s: it leaves the world within the next step."""
        self.worlds.corrupt(env)

    def close(self) -> None:
        """Disconnect every physics client (and stop the workers)."""
        self.worlds.close()
