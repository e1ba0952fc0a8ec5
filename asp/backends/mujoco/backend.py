"""The reference backend: N CPU MuJoCo worlds stepped across all cores, with mujoco.Renderer cameras.

MuJoCo's bindings release the GIL inside mj_step, so a thread pool over chunks of worlds uses
every core; the gripper PID runs in Python between substeps, the same law as every backend.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import torch

from asp.backends.base import (
    ENGINE_FIELDS,
    MAX_SPEED,
    Contacts,
    SimState,
    check_action,
    check_cameras,
    check_env_ids,
    check_state,
    state_subset,
)
from asp.backends.initial import initial_state
from asp.backends.mujoco.model import ROBOT_GROUP, build_model, model_index
from asp.robot.controller import ControlTargets, TCPController
from asp.robot.gripper import pid_force
from asp.scene import SceneSpec


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4, wxyz)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse) of unit quaternions (..., 4, wxyz)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


class MujocoBackend:
    """N worlds of one SceneSpec in CPU MuJoCo; the numerical oracle for the other backends."""

    def __init__(
        self,
        spec: SceneSpec,
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        seed: int = 0,
        num_threads: int | None = None,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.spec = spec
        self.num_envs = num_envs
        self.device = torch.device(device)
        if self.device.type == "cpu":
            # The worlds are stepped on our own threads; torch's intra-op pool only fights them
            # (measured: a 6x6 batched solve went from 0.03 ms to 7 ms with 2 intra-op threads).
            torch.set_num_threads(1)
        self.model = build_model(spec)
        self.idx = model_index(self.model, spec.num_objects)
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.controller = TCPController(spec, self.device)
        self.rng = np.random.default_rng(seed)
        self.targets = self.controller.home(num_envs)
        self.pid_integral = np.zeros((num_envs, 2))
        self.obj_mask = torch.ones(num_envs, spec.num_objects, dtype=torch.bool, device=self.device)
        self._faults = np.zeros(num_envs, dtype=bool)
        # One thread per 16 worlds at most: below that the GIL hand-offs of the per-substep loop
        # cost more than a second core gives (measured on 2 cores: 8 worlds 5.6 ms on one thread,
        # 8.2 ms on two; 32 worlds 24.8 ms and 20.3 ms).
        threads = num_threads or max(1, min(os.cpu_count() or 1, num_envs // 16))
        self.num_threads = max(1, min(threads, num_envs))
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        self._chunks = np.array_split(np.arange(num_envs), self.num_threads)
        self._renderer: mujoco.Renderer | None = None
        # Which object owns each geom, and which finger (0 left, 1 right): -1 for none.
        self._geom_owner = np.full(self.model.ngeom, -1)
        self._geom_owner[self.idx.obj_geom] = np.arange(spec.num_objects)
        self._geom_side = np.full(self.model.ngeom, -1)
        self._geom_side[self.idx.finger_geoms[0]] = 0
        self._geom_side[self.idx.finger_geoms[1]] = 1
        self.reset()

    # -- stepping -------------------------------------------------------------------------

    def step(self, action: torch.Tensor) -> None:
        """One control step: new IK targets, then `substeps` physics steps with the gripper PID."""
        action = check_action(action, self.num_envs, self.device)
        self.targets = self.controller.apply(action, self.targets)
        arm_target = self.targets.arm_target.double().cpu().numpy()
        grip = self.targets.gripper_target.double().cpu().numpy()
        if self._pool is None:
            self._step_chunk(self._chunks[0], arm_target, grip)
        else:
            list(self._pool.map(lambda c: self._step_chunk(c, arm_target, grip), self._chunks))

    def _step_chunk(self, envs: np.ndarray, arm_target: np.ndarray, grip: np.ndarray) -> None:
        # Scalar Python floats in the substep loop: numpy calls on 2-element arrays held the GIL
        # longer than mj_step runs, so threads could not overlap (measured on 16 cores).
        m, ix, g = self.model, self.idx, self.spec.gripper
        dt = self.spec.timing.timestep
        (qa, qb), (va, vb), (ca, cb) = ix.finger_qpos.tolist(), ix.finger_qvel.tolist(), ix.finger_ctrl.tolist()
        for e in envs:
            d = self.datas[e]
            d.ctrl[ix.arm_ctrl] = arm_target[e]
            target = float(grip[e])
            ia, ib = self.pid_integral[e].tolist()
            qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
            for _ in range(self.spec.timing.substeps):
                ctrl[ca], ia = pid_force(float(qpos[qa]), float(qvel[va]), target, ia, dt, g)
                ctrl[cb], ib = pid_force(float(qpos[qb]), float(qvel[vb]), target, ib, dt, g)
                mujoco.mj_step(m, d)
            self.pid_integral[e] = (ia, ib)
            bad = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
            if bad or not np.isfinite(qvel).all() or np.abs(qvel).max() > MAX_SPEED:
                self._faults[e] = True

    def faults(self) -> torch.Tensor:
        """bool (N,): worlds that went unstable since their last reset or set_state."""
        return torch.from_numpy(self._faults.copy()).to(self.device)

    # -- state ----------------------------------------------------------------------------

    def reset(self, env_ids: torch.Tensor | None = None) -> SimState:
        """Fresh sampled initial states for env_ids (default all): home pose, objects placed apart."""
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        self.set_state(initial_state(self.controller, self.rng, ids.numel()), ids)
        return self.get_state()

    def get_state(self) -> SimState:
        """A float64 snapshot of every world; restoring it and replaying the same actions is deterministic."""
        ix = self.idx
        qpos = np.stack([d.qpos for d in self.datas])
        qvel = np.stack([d.qvel for d in self.datas])
        oq = ix.obj_qpos[:, None] + np.arange(7)
        ov = ix.obj_qvel[:, None] + np.arange(6)
        obj_q, obj_v = qpos[:, oq], qvel[:, ov]
        quat = obj_q[..., 3:7]
        angvel = quat_rotate(quat, obj_v[..., 3:6])  # MuJoCo's free-joint angular velocity is local

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x)).to(self.device)

        c = self.targets
        return SimState(
            arm_qpos=t(qpos[:, ix.arm_qpos]),
            arm_qvel=t(qvel[:, ix.arm_qvel]),
            finger_qpos=t(qpos[:, ix.finger_qpos]),
            finger_qvel=t(qvel[:, ix.finger_qvel]),
            obj_pos=t(obj_q[..., :3]),
            obj_quat=t(quat),
            obj_linvel=t(obj_v[..., :3]),
            obj_angvel=t(angvel),
            obj_mask=self.obj_mask.clone(),
            tcp_target_pos=c.tcp_target_pos.double().clone(),
            tcp_target_rot=c.tcp_target_rot.double().clone(),
            gripper_target=c.gripper_target.double().clone(),
            arm_target=c.arm_target.double().clone(),
            pid_integral=t(self.pid_integral.copy()),
        ).clone()

    def set_state(self, state: SimState, env_ids: torch.Tensor | None = None) -> None:
        """Restore env_ids (default all) from a full-batch state or a sub-batch of len(env_ids)."""
        ids = check_env_ids(env_ids, self.num_envs, self.device)
        state = state_subset(state, ids, self.num_envs)
        check_state(state, ids.numel(), self.spec.num_objects)
        ix = self.idx
        s = {f: getattr(state, f).detach().double().cpu().numpy() for f in ENGINE_FIELDS}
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
            d.ctrl[ix.arm_ctrl] = state.arm_target[j].double().cpu().numpy()
            d.time = 0.0
            d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 0
            mujoco.mj_forward(self.model, d)
            self.pid_integral[e] = s["pid_integral"][j]
            self._faults[e] = False
        self.obj_mask[ids] = state.obj_mask.to(self.device)
        self.targets = self.targets.replace_envs(ids, ControlTargets(
            state.tcp_target_pos, state.tcp_target_rot, state.gripper_target, state.arm_target))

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
        dev = self.device
        return Contacts(torch.from_numpy(grip).to(dev), torch.from_numpy(table).to(dev))

    def tcp_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (N, 3) and quaternion (N, 4, wxyz) of every world."""
        sid = self.idx.tcp_site
        pos = np.stack([d.site_xpos[sid] for d in self.datas])
        quat = np.zeros((self.num_envs, 4))
        for e, d in enumerate(self.datas):
            mujoco.mju_mat2Quat(quat[e], d.site_xmat[sid])
        return torch.from_numpy(pos).to(self.device), torch.from_numpy(quat).to(self.device)

    def render(self, cameras: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """uint8 (N, H, W, 3) per camera; 'goal' is the front camera with the robot hidden."""
        check_cameras(cameras, self.spec.camera_names)
        h, w = self.spec.image_size
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=h, width=w)
        hide = mujoco.MjvOption()
        hide.geomgroup[ROBOT_GROUP] = 0
        out = {}
        for cam in cameras:
            name, opt = ("front", hide) if cam == "goal" else (cam, None)
            imgs = np.empty((self.num_envs, h, w, 3), dtype=np.uint8)
            for e, d in enumerate(self.datas):
                if opt is None:
                    self._renderer.update_scene(d, camera=name)
                else:
                    self._renderer.update_scene(d, camera=name, scene_option=opt)
                imgs[e] = self._renderer.render()
            out[cam] = torch.from_numpy(imgs).to(self.device)
        return out

    def close(self) -> None:
        """Free the thread pool and renderer."""
        if self._pool is not None:
            self._pool.shutdown()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
