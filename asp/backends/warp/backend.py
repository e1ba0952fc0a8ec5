"""GPU-batched MuJoCo Warp backend: the mujoco backend's MjModel (fingers without the pid actuator), N worlds.

State lives on the device; torch tensors are zero-copy views of the warp arrays, so the TCP/IK
controller, get_state, set_state and contacts never copy through the host. One control step
(substeps x [gripper PID kernel + mjw.step]) is one CUDA graph launch on a GPU. On CUDA, step,
set_state_where, get_state, faults, fault_kinds, contacts and tcp_pose never read the device.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from contextlib import contextmanager

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from asp.backends.base import (
    BackendBase,
    Contacts,
    SimState,
    state_fault_kinds,
)
from asp.backends.mujoco.model import ROBOT_GROUP, build_model, engine_fields, model_index, state_columns
from asp.quaternions import quat_conj, quat_rotate
from asp.robot.controller import ControlTargets
from asp.scene import SceneSpec

_OVERFLOW = mjw.OverflowType
CONTACT_OVERFLOW = int(_OVERFLOW.BROADPHASE | _OVERFLOW.NARROWPHASE | _OVERFLOW.CCD | _OVERFLOW.HFIELD
                       | _OVERFLOW.EPA_HORIZON)
"""d.overflow bits of a full collision buffer; the contact pool is shared, so one world's excess flags others"""
CONSTRAINT_OVERFLOW = int(_OVERFLOW.NEFC | _OVERFLOW.NJMAX_NNZ | _OVERFLOW.NVMAX)
"""d.overflow bits of a full constraint buffer (more than njmax rows in a world: some were dropped)"""
SOLVER_LIMIT = int(_OVERFLOW.ITERATIONS | _OVERFLOW.LS_ITERATIONS)
"""d.overflow bits of a solver that stopped at its iteration limit: no fault, as MuJoCo C stops there silently"""


@wp.kernel
def _gripper_pid(
    qpos: wp.array2d(dtype=float),
    target: wp.array(dtype=float),
    integral: wp.array2d(dtype=float),
    ctrl: wp.array2d(dtype=float),
    qadr: wp.array(dtype=int),
    cadr: wp.array(dtype=int),
    dt: float,
    kp: float,
    ki: float,
    ilimit: float,
):
    """asp.robot.gripper's law, one (world, finger) per thread: its P and I terms into ctrl; the model's
    actuator adds the damping bias and clamps at the force limit, as MuJoCo's pid actuator does."""
    w, f = wp.tid()
    err = target[w] - qpos[w, qadr[f]]
    i = integral[w, f]
    if not ((i >= ilimit and err > 0.0) or (i <= -ilimit and err < 0.0)):
        i = i + err * dt
    integral[w, f] = i
    ctrl[w, cadr[f]] = kp * err + ki * i


@wp.func
def _mark_contact(a: int, b: int, w: int, k: int, owner: wp.array(dtype=int), side: wp.array(dtype=int),
                  table: int, hits: wp.array(dtype=wp.int32)):
    """Flag object a's contact with geom b in world w: hits[3 (w k + obj) + s], s a finger's side or 2 the table."""
    if a < 0 or b < 0:
        return
    obj = owner[a]
    if obj < 0:
        return
    row = 3 * (w * k + obj)
    if side[b] >= 0:
        hits[row + side[b]] = 1
    if b == table:
        hits[row + 2] = 1


@wp.kernel
def _object_contacts(
    geom: wp.array(dtype=wp.vec2i),
    worldid: wp.array(dtype=int),
    nacon: wp.array(dtype=int),
    owner: wp.array(dtype=int),
    side: wp.array(dtype=int),
    table: int,
    k: int,
    hits: wp.array(dtype=wp.int32),
):
    """One thread a slot of the shared contact pool: the slots past nacon return at once, so that no atomic adds
    pile onto one address (torch's index_add_ over the whole pool sent every empty slot to world 0's first flag)."""
    i = wp.tid()
    if i >= nacon[0]:
        return
    g = geom[i]
    _mark_contact(g[0], g[1], worldid[i], k, owner, side, table, hits)
    _mark_contact(g[1], g[0], worldid[i], k, owner, side, table, hits)


@wp.kernel
def _site_quat(xmat: wp.array2d(dtype=wp.mat33), site: int, quat: wp.array2d(dtype=float)):
    """asp.quaternions.matrix_to_quat of one site's rotation a world, in one launch where the torch ops are 35: Shepperd's
    method from the largest of w, x, y, z, normalised, w >= 0 (wxyz)."""
    w = wp.tid()
    m = xmat[w, site]
    q = wp.vec4(1.0 + m[0, 0] + m[1, 1] + m[2, 2], m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1])
    best = m[0, 0] + m[1, 1] + m[2, 2]
    if m[0, 0] > best:
        best = m[0, 0]
        q = wp.vec4(m[2, 1] - m[1, 2], 1.0 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0])
    if m[1, 1] > best:
        best = m[1, 1]
        q = wp.vec4(m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1.0 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1])
    if m[2, 2] > best:
        q = wp.vec4(m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1.0 - m[0, 0] - m[1, 1] + m[2, 2])
    q = q / wp.max(wp.length(q), 1e-12)
    if q[0] < 0.0:
        q = -q
    for i in range(4):
        quat[w, i] = q[i]


def default_buffers(spec: SceneSpec) -> tuple[int, int]:
    """(nconmax, njmax) a world gets by default, and 6 constraint rows a contact. Blocks: box-box contacts up to 8 a
    pair, each block against the table, the fingers and the others. Meshes: 1.6-2.3x the most contacts MuJoCo gave
    any world (20 at 1 mesh, 64 at 8, 86 at 10: bench/contact_counts.py), since the pool is shared by the worlds and its
    CCD scratch (~5 kB a contact) scales with it: the block rule's 848 a world at 8 meshes and 16,384 worlds asked
    30 GB for one of its arrays, and the H100 ran out of memory."""
    k = spec.num_objects
    nconmax = 16 + 16 * k if any(o.mesh is not None for o in spec.objects) else 16 + 8 * k * (k + 5)
    return nconmax, 6 * nconmax + 64


class WarpBackend(BackendBase):
    """N worlds of one SceneSpec stepped together by MuJoCo Warp on a GPU (or warp's CPU device)."""

    ENGINE_FAULTS = ("contact_overflow", "constraint_overflow")
    DEFAULT_DEVICE = "cuda"
    STATE_DTYPE = torch.float32
    FAULTS_ON_DEVICE = True

    def _build(self, nconmax: int | None = None, njmax: int | None = None, use_graph: bool | None = None) -> None:
        """The model and N worlds on warp's device; `nconmax` contacts and `njmax` constraint rows a world
        (default: room for every object pair), the substeps as one CUDA graph (`use_graph`, default on a GPU)."""
        spec, num_envs = self.spec, self.num_envs
        self.wp_device = "cpu" if self.device.type == "cpu" else f"cuda:{self.device.index or 0}"
        self.mjm = build_model(spec, native_pid=False)  # MuJoCo Warp has no pid actuator: the kernel below
        self.idx = model_index(self.mjm, spec.num_objects)
        default_con, default_jac = default_buffers(spec)
        self.nconmax = nconmax or default_con
        self.njmax = njmax or default_jac
        with wp.ScopedDevice(self.wp_device):
            self.m = mjw.put_model(self.mjm)
            # A fresh MjData (no contacts yet): reset(), after _build, sets every world and runs forward.
            mjd = mujoco.MjData(self.mjm)
            self.d = mjw.put_data(self.mjm, mjd, nworld=num_envs, nconmax=self.nconmax, njmax=self.njmax)
            self._pid_integral = wp.zeros((num_envs, 2), dtype=float)
            self._grip_target = wp.zeros(num_envs, dtype=float)
            self._qadr = wp.array(self.idx.finger_qpos.astype(np.int32), dtype=int)
            self._cadr = wp.array(self.idx.finger_ctrl.astype(np.int32), dtype=int)
        t = wp.to_torch
        self.qpos, self.qvel, self.ctrl = t(self.d.qpos), t(self.d.qvel), t(self.d.ctrl)
        self.pid_integral, self.grip_target = t(self._pid_integral), t(self._grip_target)
        self.site_xpos, self.site_xmat = t(self.d.site_xpos), t(self.d.site_xmat)
        self.overflow = t(self.d.overflow)
        self.solver_limited = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        """worlds whose constraint solver stopped at its iteration limit since their last write (not faults)"""
        self._lookups()
        self.use_graph = self.device.type == "cuda" if use_graph is None else use_graph
        self._graph = None
        self._refresh_graph = None
        self._refreshed = False
        self._render_ctx: dict[str, object] = {}

    def _lookups(self) -> None:
        dev, ix, k = self.device, self.idx, self.spec.num_objects
        owner = np.full(self.mjm.ngeom, -1, dtype=np.int32)
        owner[ix.obj_geom] = np.arange(k)
        side = np.full(self.mjm.ngeom, -1, dtype=np.int32)
        side[ix.finger_geoms[0]], side[ix.finger_geoms[1]] = 0, 1
        with wp.ScopedDevice(self.wp_device):
            self._owner = wp.array(owner, dtype=int)
            self._side = wp.array(side, dtype=int)
            self._hits = wp.zeros(self.num_envs * k * 3, dtype=wp.int32)
            self._tcp_quat = wp.zeros((self.num_envs, 4), dtype=float)
        self.hits, self.tcp_quat = wp.to_torch(self._hits).view(self.num_envs, k, 3), wp.to_torch(self._tcp_quat)
        lt = lambda a: torch.as_tensor(a, dtype=torch.long, device=dev)  # noqa: E731
        self.cols = state_columns(ix, lt)
        self._arm_c = lt(ix.arm_ctrl)

    @contextmanager
    def _on_warp_stream(self) -> Iterator[None]:
        """Run torch and warp work on warp's stream, ordered after and before the caller's stream."""
        with wp.ScopedDevice(self.wp_device):
            if self.device.type != "cuda":
                yield
                return
            caller = torch.cuda.current_stream(self.device)
            ws = wp.stream_to_torch(wp.get_stream())
            ws.wait_stream(caller)
            with torch.cuda.stream(ws):
                yield
            caller.wait_stream(ws)

    # -- stepping -------------------------------------------------------------------------

    def _substeps(self) -> None:
        g = self.spec.gripper
        for _ in range(self.spec.timing.substeps):
            wp.launch(
                _gripper_pid, dim=(self.num_envs, 2),
                inputs=[self.d.qpos, self._grip_target, self._pid_integral, self.d.ctrl, self._qadr,
                        self._cadr, self.spec.timing.timestep, g.kp, g.ki, g.integral_limit],
            )
            mjw.step(self.m, self.d)

    def _advance(self, targets: ControlTargets) -> None:
        """The substeps towards `targets`, as the captured graph on a GPU."""
        with self._on_warp_stream():
            if self.use_graph and self._graph is None:
                self._graph = self._capture()
            self.ctrl[:, self._arm_c] = targets.arm_target
            self.grip_target.copy_(targets.gripper_target)
            if self._graph is None:
                self._substeps()
            else:
                wp.capture_launch(self._graph)
            self.fault_log.add({**state_fault_kinds(self._engine_fields()), **self._overflow_kinds()})
            self.solver_limited |= (self.overflow & SOLVER_LIMIT) != 0
            self.overflow.zero_()

    def _overflow_kinds(self) -> dict[str, torch.Tensor]:
        """The fault kinds in d.overflow's bits: contact and constraint buffers apart, any other bit 'engine'."""
        ov = self.overflow
        other = ~(CONTACT_OVERFLOW | CONSTRAINT_OVERFLOW | SOLVER_LIMIT)
        return {"contact_overflow": (ov & CONTACT_OVERFLOW) != 0,
                "constraint_overflow": (ov & CONSTRAINT_OVERFLOW) != 0,
                "engine": (ov & other) != 0}

    def _capture(self) -> object:
        """The substeps as one CUDA graph; a first plain run, undone after, compiles every kernel."""
        before = self.get_state()
        self._substeps()
        self._write_rows(before, torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        with wp.ScopedCapture() as cap:
            self._substeps()
        return cap.graph

    # -- state ----------------------------------------------------------------------------

    def _engine_fields(self) -> dict[str, torch.Tensor]:
        """The engine's SimState fields as warp holds them (object angular velocity in the body frame)."""
        return engine_fields(self.qpos, self.qvel, self.pid_integral, self.cols)

    def _read(self) -> dict[str, torch.Tensor]:
        """Every world's float32 engine fields, copied on the device."""
        s = self._engine_fields()
        s["obj_angvel"] = quat_rotate(s["obj_quat"], s["obj_angvel"])
        s["pid_integral"] = s["pid_integral"].clone()  # contiguous() would hand back the live buffer
        return {k: v.contiguous() for k, v in s.items()}

    def _write(self, state: SimState, ids: torch.Tensor) -> None:
        """Write the checked rows into worlds ids on the device (set_state's sub-batch, spread to a full batch)."""
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[ids] = True
        full = {}
        for f in dataclasses.fields(state):
            t = getattr(state, f.name)
            full[f.name] = t.new_zeros(self.num_envs, *t.shape[1:]).index_copy_(0, ids, t)
        self._write_where(SimState(**full), mask)

    def _write_where(self, state: SimState, ok: torch.Tensor) -> None:
        """Write the rows of a full-batch state where ok through torch.where on the warp arrays (no host read)."""
        with self._on_warp_stream():
            self._write_rows(state, ok)

    def _write_rows(self, s: SimState, ok: torch.Tensor) -> None:
        """The engine fields of the rows where ok into qpos, qvel, ctrl and the PID integrals, their overflow
        bits cleared; then kinematics and collision, which MuJoCo Warp runs over every world (it has no
        per-world forward): the other worlds' state is untouched, their tcp_pose and contacts refreshed
        to their current qpos (a step leaves them one substep behind)."""
        f32 = torch.float32
        quat = s.obj_quat.to(f32)
        quat = quat / quat.norm(dim=-1, keepdim=True)  # NaN only in rows not written
        local_w = quat_rotate(quat_conj(quat), s.obj_angvel.to(f32))
        qpos, qvel, ctrl = self.qpos.clone(), self.qvel.clone(), self.ctrl.clone()
        c = self.cols
        qpos[:, c.arm_q] = s.arm_qpos.to(f32)
        qvel[:, c.arm_v] = s.arm_qvel.to(f32)
        qpos[:, c.finger_q] = s.finger_qpos.to(f32)
        qvel[:, c.finger_v] = s.finger_qvel.to(f32)
        qpos[:, c.obj_q] = torch.cat([s.obj_pos.to(f32), quat], -1)
        qvel[:, c.obj_v] = torch.cat([s.obj_linvel.to(f32), local_w], -1)
        ctrl[:, self._arm_c] = s.arm_target.to(f32)
        rows = ok.unsqueeze(-1)
        self.qpos.copy_(torch.where(rows, qpos, self.qpos))
        self.qvel.copy_(torch.where(rows, qvel, self.qvel))
        self.ctrl.copy_(torch.where(rows, ctrl, self.ctrl))
        self.pid_integral.copy_(torch.where(rows, s.pid_integral.to(f32), self.pid_integral))
        self.overflow.copy_(torch.where(ok, 0, self.overflow))
        self.solver_limited &= ~ok
        self._refresh()

    def _refresh(self) -> None:
        """Kinematics and collision over every world, as one CUDA graph after a first plain run (which compiles
        their kernels): launched one by one they cost 12 ms of host time a write at 4096 worlds on an H200."""
        if self._refresh_graph is None and self.use_graph and self._refreshed:
            with wp.ScopedCapture() as cap:
                mjw.kinematics(self.m, self.d)
                mjw.collision(self.m, self.d)
            self._refresh_graph = cap.graph
        if self._refresh_graph is not None:
            wp.capture_launch(self._refresh_graph)
            return
        mjw.kinematics(self.m, self.d)
        mjw.collision(self.m, self.d)
        self._refreshed = True

    # -- sensing --------------------------------------------------------------------------

    def contacts(self) -> Contacts:
        """Object-finger and object-table contacts from the whole contact pool, in one kernel: fixed shapes, no
        host read."""
        c = self.d.contact
        with self._on_warp_stream():
            self.hits.zero_()
            wp.launch(_object_contacts, dim=c.geom.shape[0],
                      inputs=[c.geom, c.worldid, self.d.nacon, self._owner, self._side, self.idx.table_geom,
                              self.spec.num_objects, self._hits])
            flags = self.hits > 0
            return Contacts(flags[..., :2], flags[..., 2])

    def tcp_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (N, 3) and quaternion (N, 4, wxyz) from the TCP site."""
        sid = self.idx.tcp_site
        with self._on_warp_stream():
            wp.launch(_site_quat, dim=self.num_envs, inputs=[self.d.site_xmat, sid, self._tcp_quat])
            return self.site_xpos[:, sid].clone(), self.tcp_quat.clone()

    def _context(self, goal: bool) -> object:
        key = "goal" if goal else "views"
        if key not in self._render_ctx:
            h, w = self.spec.image_size
            cams = ["front"] if goal else [c.name for c in self.spec.cameras]
            groups = [g for g in (0, 1, 2) if not (goal and g == ROBOT_GROUP)]
            with wp.ScopedDevice(self.wp_device):
                self._render_ctx[key] = mjw.create_render_context(
                    self.mjm, nworld=self.num_envs, cam_res=(w, h), render_rgb=True, render_depth=False,
                    enabled_geom_groups=groups, cam_active=cams, use_shadows=False,
                    background_color=(0.0, 0.0, 0.0, 1.0),
                )
        return self._render_ctx[key]

    def _render(self, cameras: tuple[str, ...], env_ids: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """MuJoCo Warp's batched ray tracer, one context for the views and one with the robot hidden for 'goal'
        (it draws every world in one batch; env_ids picks rows of that)."""
        h, w = self.spec.image_size
        out: dict[str, torch.Tensor] = {}
        names = [c.name for c in self.spec.cameras]
        for goal in (False, True):
            wanted = [c for c in cameras if (c == "goal") == goal]
            if not wanted:
                continue
            rc = self._context(goal)
            with wp.ScopedDevice(self.wp_device):
                mjw.refit_bvh(self.m, self.d, rc)
                mjw.render(self.m, self.d, rc)
                for cam in wanted:
                    index = 0 if goal else names.index(cam)
                    rgb = wp.zeros((self.num_envs, h, w), dtype=wp.vec3)
                    mjw.get_rgb(rc, index, rgb)
                    img = wp.to_torch(rgb)
                    out[cam] = (img.clamp(0, 1) * 255).round().to(torch.uint8)
        return {c: out[c] if env_ids is None else out[c][env_ids] for c in cameras}

    def _corrupt_world(self, env: int) -> None:
        """A NaN joint velocity in world env, on the device."""
        self.qvel[env, 0] = float("nan")

    def engine_rate(self, steps: int) -> float:
        """mujoco_warp.step alone (no gripper kernel, no asp code), from a copy of the same world states, as one
        graph of the substeps on a GPU."""
        substeps = self.spec.timing.substeps
        m = self.m
        with wp.ScopedDevice(self.wp_device):
            d = mjw.put_data(self.mjm, mujoco.MjData(self.mjm), nworld=self.num_envs, nconmax=self.nconmax,
                             njmax=self.njmax)
            for name in ("qpos", "qvel", "ctrl"):
                wp.copy(getattr(d, name), getattr(self.d, name))
            mjw.forward(m, d)
            mjw.step(m, d)
            graph = None
            if self.wp_device != "cpu":
                with wp.ScopedCapture() as cap:
                    for _ in range(substeps):
                        mjw.step(m, d)
                graph = cap.graph
            launch = (lambda: wp.capture_launch(graph)) if graph else (lambda: [mjw.step(m, d) for _ in range(substeps)])
            launch()
            wp.synchronize()
            t0 = time.perf_counter()
            for _ in range(steps):
                launch()
            wp.synchronize()
            return steps * substeps * self.num_envs / (time.perf_counter() - t0)

    def close(self) -> None:
        """Drop the captured graphs and the render contexts (the device arrays go with the backend)."""
        self._graph = self._refresh_graph = None
        self._render_ctx.clear()
