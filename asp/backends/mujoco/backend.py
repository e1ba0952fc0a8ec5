"""The reference backend: N CPU MuJoCo worlds stepped across all cores, with mujoco.Renderer cameras.

The gripper PID is MuJoCo's own pid actuator (asp.robot.gripper's law), so a control step of a
world is one mj_step(nstep=substeps) call that holds no GIL; a persistent thread pool over
chunks of worlds then uses every core.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import torch

from asp.backends.base import (
    ENGINE_FIELDS,
    MAX_SPEED,
    MIN_QUAT_NORM,
    WORLD_EXTENT,
    BackendBase,
    Contacts,
    SimState,
    host_arrays,
    state_fault_kinds,
)
from asp.backends.mujoco.kernels import gather_rows, plainly_sound, take_all_warnings, write_controls
from asp.backends.mujoco.model import ROBOT_GROUP, build_model, engine_fields, model_index, state_columns
from asp.jit import array_list
from asp.robot.controller import ControlTargets


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4, wxyz)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse) of unit quaternions (..., 4, wxyz)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


class MujocoBackend(BackendBase):
    """N worlds of one SceneSpec in CPU MuJoCo; the numerical oracle for the other backends."""

    def _build(self, num_threads: int | None = None) -> None:
        """The MjModel, one MjData per world and a pool of `num_threads` (default: every core) stepping them."""
        spec, num_envs = self.spec, self.num_envs
        self.model = build_model(spec)
        self.idx = model_index(self.model, spec.num_objects)
        self.cols = state_columns(self.idx)
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        # Views into every MjData, made once: the per-world Python of a step holds the GIL, and an attribute read
        # of an MjData array costs about as much as writing it (iterating d.warning cost 100 us a world).
        self._ctrl = [d.ctrl for d in self.datas]
        self._warnings = [d.warning.number for d in self.datas]
        self._qpos, self._qvel = [d.qpos for d in self.datas], [d.qvel for d in self.datas]
        # ... and the same views as the compiled loops take them (asp.backends.mujoco.kernels)
        self._lists = {name: array_list(getattr(self, name)) for name in ("_ctrl", "_warnings", "_qpos", "_qvel")}
        # A world's control step holds the GIL only to enter mj_step, so every core helps from 2 worlds.
        threads = num_threads or min(os.cpu_count() or 1, num_envs)
        self.num_threads = max(1, min(threads, num_envs))
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        self._chunks = np.array_split(np.arange(num_envs), self.num_threads)
        if self._pool is not None:
            self.controller.use_threads(self._pool, self.num_threads)
        self._renderer: mujoco.Renderer | None = None
        # qpos columns of the objects' positions (flat) and quaternions (K, 4), contiguous once for the screen
        self._obj_pos_cols = np.ascontiguousarray(self.cols.obj_q[:, :3].ravel())
        self._obj_quat_cols = np.ascontiguousarray(self.cols.obj_q[:, 3:])
        # Which object owns each geom, and which finger (0 left, 1 right): -1 for none.
        self._geom_owner = np.full(self.model.ngeom, -1)
        self._geom_owner[self.idx.obj_geom] = np.arange(spec.num_objects)
        self._geom_side = np.full(self.model.ngeom, -1)
        self._geom_side[self.idx.finger_geoms[0]] = 0
        self._geom_side[self.idx.finger_geoms[1]] = 1

    # -- stepping -------------------------------------------------------------------------

    def _advance(self, targets: ControlTargets) -> None:
        """`substeps` physics steps of every world, the gripper law inside them, chunks of worlds on threads."""
        # .cpu() for a run whose tensors live on a GPU (asp train --backend mujoco --device cuda)
        write_controls(targets.arm_target.cpu().numpy(), targets.gripper_target.cpu().numpy(), self.idx.arm_ctrl,
                       self.idx.finger_ctrl, self._lists["_ctrl"])
        if self._pool is None:
            self._step_chunk(self._chunks[0])
        else:
            list(self._pool.map(self._step_chunk, self._chunks))
        take_all_warnings(self._lists["_warnings"], self.fault_log.flags["engine"])  # MuJoCo warned (and maybe reset)
        if not self._plainly_sound():
            self.fault_log.add(state_fault_kinds(self._engine_fields()))

    def _stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, nq) qpos and (N, nv) qvel of every world, copied once for the checks and reads of one call."""
        qpos, qvel = np.empty((self.num_envs, self.model.nq)), np.empty((self.num_envs, self.model.nv))
        gather_rows(self._lists["_qpos"], qpos)
        gather_rows(self._lists["_qvel"], qvel)
        return qpos, qvel

    def _plainly_sound(self) -> bool:
        """Whether no world can break `unsimulable`, from a few bounds on every world's qpos and qvel (a tenth of its
        cost). Stricter than the rule (component speeds to half MAX_SPEED bound the object speed norms), so False only
        means the full check must run."""
        return plainly_sound(self._lists["_qpos"], self._lists["_qvel"], self._obj_pos_cols,
                             self._obj_quat_cols, MAX_SPEED / 2, WORLD_EXTENT, MIN_QUAT_NORM**2)

    def _step_chunk(self, envs: np.ndarray) -> None:
        """One control step of each world in envs: one GIL-free mj_step call each, on a worker thread."""
        m, n, datas = self.model, self.spec.timing.substeps, self.datas
        for e in envs.tolist():
            mujoco.mj_step(m, datas[e], n)

    # -- state ----------------------------------------------------------------------------

    def _engine_fields(self) -> dict[str, np.ndarray]:
        """ENGINE_FIELDS of every world as MuJoCo holds them (object angular velocity in the body frame)."""
        qpos, qvel = self._stacked()
        return engine_fields(qpos, qvel, np.stack([d.act for d in self.datas])[:, self.idx.finger_act], self.cols)

    def _read(self) -> dict[str, torch.Tensor]:
        """Every world's float64 engine fields; restoring them and replaying the same actions is deterministic."""
        s = self._engine_fields()
        s["obj_angvel"] = quat_rotate(s["obj_quat"], s["obj_angvel"])  # MuJoCo's free-joint angular velocity is local
        return {k: self._tensor(v) for k, v in s.items()}

    def _write(self, state: SimState, ids: torch.Tensor) -> None:
        """Write the checked rows into the MjData of worlds ids, then recompute derived quantities."""
        ix = self.idx
        s = host_arrays(state, (*ENGINE_FIELDS, "arm_target", "gripper_target"))
        quat = s["obj_quat"] / np.linalg.norm(s["obj_quat"], axis=-1, keepdims=True)
        local_w = quat_rotate(quat_conj(quat), s["obj_angvel"])
        for j, e in enumerate(ids.tolist()):
            d = self.datas[e]
            d.qpos[ix.arm_qpos] = s["arm_qpos"][j]
            d.qvel[ix.arm_qvel] = s["arm_qvel"][j]
            d.qpos[ix.finger_qpos] = s["finger_qpos"][j]
            d.qvel[ix.finger_qvel] = s["finger_qvel"][j]
            for k in range(self.spec.num_objects):
                a, v = ix.obj_qpos[k], ix.obj_qvel[k]
                d.qpos[a : a + 3] = s["obj_pos"][j, k]
                d.qpos[a + 3 : a + 7] = quat[j, k]
                d.qvel[v : v + 3] = s["obj_linvel"][j, k]
                d.qvel[v + 3 : v + 6] = local_w[j, k]
            d.ctrl[ix.arm_ctrl] = s["arm_target"][j]
            d.ctrl[ix.finger_ctrl] = s["gripper_target"][j]
            d.act[ix.finger_act] = s["pid_integral"][j]
            d.time = 0.0
            self._warnings[e][:] = 0  # a restored world starts with no warning of its own
            mujoco.mj_forward(self.model, d)

    # -- sensing --------------------------------------------------------------------------

    def contacts(self) -> Contacts:
        """Object-finger and object-table contacts from each world's contact list."""
        ix, k = self.idx, self.spec.num_objects
        owner, side = self._geom_owner, self._geom_side
        grip = np.zeros((self.num_envs, k, 2), dtype=bool)
        table = np.zeros((self.num_envs, k), dtype=bool)
        for e, d in enumerate(self.datas):
            if d.ncon == 0:
                continue
            geom = d.contact.geom[: d.ncon]
            for a, b in ((geom[:, 0], geom[:, 1]), (geom[:, 1], geom[:, 0])):
                obj = owner[a]
                hit = obj >= 0
                fs = side[b]
                f = hit & (fs >= 0)
                grip[e, obj[f], fs[f]] = True
                tb = hit & (b == ix.table_geom)
                table[e, obj[tb]] = True
        return Contacts(self._tensor(grip), self._tensor(table))

    def tcp_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (N, 3) and quaternion (N, 4, wxyz) of every world."""
        sid = self.idx.tcp_site
        pos = np.stack([d.site_xpos[sid] for d in self.datas])
        quat = np.zeros((self.num_envs, 4))
        for e, d in enumerate(self.datas):
            mujoco.mju_mat2Quat(quat[e], d.site_xmat[sid])
        return self._tensor(pos), self._tensor(quat)

    def _render(self, cameras: tuple[str, ...], env_ids: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """One mujoco.Renderer over the asked worlds in turn; 'goal' hides the robot's geom group."""
        h, w = self.spec.image_size
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=h, width=w)
        hide = mujoco.MjvOption()
        hide.geomgroup[ROBOT_GROUP] = 0
        datas = self.datas if env_ids is None else [self.datas[i] for i in env_ids.tolist()]
        out = {}
        for cam in cameras:
            name, opt = ("front", hide) if cam == "goal" else (cam, None)
            imgs = np.empty((len(datas), h, w, 3), dtype=np.uint8)
            for e, d in enumerate(datas):
                if opt is None:
                    self._renderer.update_scene(d, camera=name)
                else:
                    self._renderer.update_scene(d, camera=name, scene_option=opt)
                imgs[e] = self._renderer.render()
            out[cam] = self._tensor(imgs)
        return out

    def _corrupt_world(self, env: int) -> None:
        """A NaN joint velocity: MuJoCo resets this world to its default pose at the next step, with a warning."""
        self.datas[env].qvel[0] = float("nan")

    def engine_rate(self, steps: int) -> float:
        """Bare mj_step from a copy of every world's current state, on the backend's own threads and chunks:
        the rate of MuJoCo alone on these cores (every world, not world 0 alone: a step's cost depends on the
        state; measured, not one core's rate times the threads, which two cores of a VM do not reach)."""
        n = steps * self.spec.timing.substeps
        copies = []
        for src in self.datas:
            d = mujoco.MjData(self.model)
            d.qpos[:], d.qvel[:], d.act[:], d.ctrl[:] = src.qpos, src.qvel, src.act, src.ctrl
            mujoco.mj_forward(self.model, d)
            copies.append(d)

        def run(envs: np.ndarray) -> None:
            for e in envs.tolist():
                mujoco.mj_step(self.model, copies[e], n)

        t0 = time.perf_counter()
        if self._pool is None:
            run(self._chunks[0])
        else:
            list(self._pool.map(run, self._chunks))
        return n * len(copies) / (time.perf_counter() - t0)

    def close(self) -> None:
        """Free the thread pool and renderer."""
        if self._pool is not None:
            self._pool.shutdown()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
