"""SceneSpec -> mujoco.MjSpec -> MjModel, plus the index of ids the backends read and write.

Built with MjSpec (no XML templates) so that the warp backend compiles the very same model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from asp.scene import CameraSpec, GripperSpec, ObjectSpec, SceneSpec, face_marks

# Collision bits: (contype & other.conaffinity) or (other.contype & conaffinity) collides.
TABLE, OBJECT, ARM, GRIPPER = 1, 2, 4, 8
ROBOT_GROUP = 2  # geom group hidden by the goal camera
GEOM = mujoco.mjtGeom


def look_at_quat(pos: np.ndarray, lookat: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of a camera at pos looking at lookat (camera looks along -z)."""
    f = lookat - pos
    f = f / np.linalg.norm(f)
    x = np.cross(f, up)
    x = x / np.linalg.norm(x)
    y = np.cross(x, f)
    mat = np.stack([x, y, -f], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def dh_link_frames(spec: SceneSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """Child-body offsets (pos, quat) of Tz(d_i) Tx(a_i) Rx(alpha_i) for each of the 6 links."""
    out = []
    for d, a, alpha in zip(spec.arm.d, spec.arm.a, spec.arm.alpha, strict=True):
        out.append((np.array([a, 0.0, d]), np.array([np.cos(alpha / 2), np.sin(alpha / 2), 0, 0])))
    return out


def _add_camera(body: mujoco.MjsBody, cam: CameraSpec) -> None:
    pos, lookat, up = (np.array(v, dtype=float) for v in (cam.pos, cam.lookat, cam.up))
    body.add_camera(name=cam.name, pos=pos, quat=look_at_quat(pos, lookat, up), fovy=cam.fovy)


def _add_face_marks(body: mujoco.MjsBody, obj: ObjectSpec) -> None:
    """The scene's face marks as visual-only boxes (group 1), so every face and its turn can be told apart."""
    for pos, size, rgba in face_marks(obj.half_size[0]):
        body.add_geom(type=GEOM.mjGEOM_BOX, pos=pos, size=size, rgba=rgba, contype=0, conaffinity=0,
                      density=0.0, group=1)


def _add_mesh_object(s: mujoco.MjSpec, body: mujoco.MjsBody, obj: ObjectSpec, i: int) -> None:
    """A mesh object: its convex parts as colliding mesh geoms (hidden group 3; the first named obj{i}),
    its visual mesh in group 0, and the spec's mass and principal inertia at the body origin."""
    mesh = obj.mesh
    assert mesh is not None
    body.explicitinertial = True
    body.mass = obj.mass
    body.ipos = [0.0, 0.0, 0.0]
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.inertia = list(mesh.inertia)
    for j, (verts, faces) in enumerate(zip(mesh.parts, mesh.part_faces, strict=True)):
        name = f"obj{i}" if j == 0 else f"obj{i}_part{j}"
        m = s.add_mesh(name=f"{name}_hull", uservert=verts.ravel().tolist(), userface=faces.ravel().tolist())
        m.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX
        body.add_geom(
            name=name, type=GEOM.mjGEOM_MESH, meshname=f"{name}_hull", rgba=obj.rgba, density=0.0,
            friction=[obj.friction, 0.005, 0.0001], group=3,
            contype=OBJECT, conaffinity=TABLE | OBJECT | ARM | GRIPPER, condim=4,
            solref=[0.004, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
        )
    vis = s.add_mesh(name=f"obj{i}_visual", uservert=mesh.vertices.ravel().tolist(),
                     userface=mesh.faces.ravel().tolist())
    vis.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    body.add_geom(name=f"obj{i}_visual", type=GEOM.mjGEOM_MESH, meshname=f"obj{i}_visual", rgba=obj.rgba,
                  contype=0, conaffinity=0, density=0.0, group=0)


def object_geoms(m: mujoco.MjModel, num_objects: int) -> np.ndarray:
    """The colliding geoms of each object: (K,) for one geom an object, else (P, K) with column k
    object k's geoms (padded by repeating its first), so `owner[ids] = arange(K)` maps every geom."""
    cols = []
    for i in range(num_objects):
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obj{i}")
        ids = [g for g in range(m.body_geomadr[body], m.body_geomadr[body] + m.body_geomnum[body])
               if m.geom_contype[g] or m.geom_conaffinity[g]]
        cols.append(ids)
    p = max(len(c) for c in cols)
    if p == 1:
        return np.array([c[0] for c in cols])
    return np.array([[c[min(r, len(c) - 1)] for c in cols] for r in range(p)])


def build_spec(spec: SceneSpec, native_pid: bool = True) -> mujoco.MjSpec:
    """The MjSpec of a SceneSpec: floor, table, pedestal, arm, gripper, objects, cameras.

    native_pid: the fingers' PID law as MuJoCo pid actuators; False leaves its P and I terms to a kernel.
    """
    s = mujoco.MjSpec()
    s.modelname = "asp"
    s.compiler.degree = False
    s.option.timestep = spec.timing.timestep
    s.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    s.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    s.option.impratio = 10.0
    # Without warm starts a step depends on the SimState alone, so restores replay exactly.
    s.option.disableflags = mujoco.mjtDisableBit.mjDSBL_WARMSTART
    h, w = spec.image_size
    s.visual.global_.offwidth = max(640, w)
    s.visual.global_.offheight = max(480, h)
    world = s.worldbody
    t = spec.table
    world.add_light(name="sun", pos=[0.5, 0.0, 3.0], dir=[0.2, 0.0, -1.0],
                    type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False)
    world.add_geom(name="floor", type=GEOM.mjGEOM_PLANE, size=[3, 3, 0.1],
                   rgba=[0.45, 0.45, 0.5, 1], contype=TABLE, conaffinity=0)
    world.add_geom(
        name="table", type=GEOM.mjGEOM_BOX,
        pos=[t.center_x, t.center_y, t.height - t.thickness / 2],
        size=[t.size_x / 2, t.size_y / 2, t.thickness / 2],
        rgba=[0.78, 0.74, 0.66, 1], friction=[t.friction, 0.005, 0.0001],
        contype=TABLE, conaffinity=0,
    )
    base = np.array(spec.arm.base_pos)
    ped = base[2] - t.height
    if ped > 0:
        world.add_geom(name="pedestal", type=GEOM.mjGEOM_BOX, pos=[base[0], base[1], t.height + ped / 2],
                       size=[0.09, 0.09, ped / 2], rgba=[0.3, 0.3, 0.3, 1], contype=TABLE,
                       conaffinity=0, group=ROBOT_GROUP)
    _build_arm(s, spec, native_pid)
    for i, obj in enumerate(spec.objects):
        body = world.add_body(name=f"obj{i}", pos=[0.0, 0.0, t.height + obj.half_size[2] + 0.01 + 0.1 * i])
        body.add_freejoint(name=f"obj{i}_free")
        if obj.mesh is not None:
            _add_mesh_object(s, body, obj, i)
            continue
        hs = np.array(obj.half_size)
        body.add_geom(
            name=f"obj{i}", type=GEOM.mjGEOM_BOX, size=hs, rgba=obj.rgba,
            mass=obj.mass, friction=[obj.friction, 0.005, 0.0001],
            contype=OBJECT, conaffinity=TABLE | OBJECT | ARM | GRIPPER, condim=4,
            solref=[0.004, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
        )
        if obj.lettered:
            _add_face_marks(body, obj)
    for cam in spec.cameras:
        if cam.mount == "world":
            _add_camera(world, cam)
    return s


def _build_arm(s: mujoco.MjSpec, spec: SceneSpec, native_pid: bool) -> None:
    arm = spec.arm
    parent = s.worldbody
    pos, quat = np.array(arm.base_pos), np.array([np.cos(arm.base_yaw / 2), 0, 0, np.sin(arm.base_yaw / 2)])
    frames = dh_link_frames(spec)
    grey = [0.6, 0.62, 0.66, 1]
    for i in range(6):
        body = parent.add_body(name=f"link{i}", pos=pos, quat=quat, gravcomp=1.0)
        body.add_joint(
            name=f"joint{i}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
            range=[arm.joint_low[i], arm.joint_high[i]], armature=arm.armature[i], damping=1.0,
        )
        off = frames[i][0]
        r = arm.link_radius[i]
        body.add_geom(name=f"link{i}_joint", type=GEOM.mjGEOM_CYLINDER, size=[r, r, 0],
                      rgba=grey, mass=arm.link_masses[i] * 0.3, contype=ARM, conaffinity=0,
                      group=ROBOT_GROUP)
        if np.linalg.norm(off) > 1e-6:
            body.add_geom(name=f"link{i}_tube", type=GEOM.mjGEOM_CAPSULE,
                          fromto=np.concatenate([np.zeros(3), off]), size=[r * 0.8, 0, 0],
                          rgba=grey, mass=arm.link_masses[i] * 0.7, contype=ARM, conaffinity=0,
                          group=ROBOT_GROUP)
        pos, quat = frames[i]
        parent = body
        act = s.add_actuator(name=f"servo{i}", target=f"joint{i}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=arm.servo_kp[i], kv=arm.servo_kd[i])
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-arm.force_limit[i], arm.force_limit[i]]
    _build_gripper(s, parent, pos, quat, spec, native_pid)


def _build_gripper(s: mujoco.MjSpec, flange_parent: mujoco.MjsBody, pos: np.ndarray,
                   quat: np.ndarray, spec: SceneSpec, native_pid: bool) -> None:
    g = spec.gripper
    palm = flange_parent.add_body(name="palm", pos=pos, quat=quat, gravcomp=1.0)
    px, py, pz = g.palm_half
    palm.add_geom(name="palm", type=GEOM.mjGEOM_BOX, pos=[0, 0, pz], size=[px, py, pz],
                  rgba=[0.15, 0.15, 0.15, 1], mass=g.palm_mass, contype=GRIPPER, conaffinity=TABLE,
                  group=ROBOT_GROUP)
    palm.add_site(name="tcp", pos=[0, 0, g.tcp_offset], size=[0.004, 0, 0], rgba=[1, 0, 0, 0], group=3)
    for cam in spec.cameras:
        if cam.mount == "wrist":
            _add_camera(palm, cam)
    fx, fy, fz = g.finger_half
    for side, sign in (("left", 1.0), ("right", -1.0)):
        finger = palm.add_body(name=f"finger_{side}", pos=[sign * g.finger_travel, 0, g.finger_base_z],
                               gravcomp=1.0)
        finger.add_joint(
            name=f"finger_{side}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-sign, 0, 0],
            range=[0.0, g.finger_travel], armature=0.1, damping=g.finger_damping,
            solref_limit=[0.004, 1.0], solimp_limit=[0.95, 0.99, 0.001, 0.5, 2.0],
        )
        finger.add_geom(name=f"finger_{side}", type=GEOM.mjGEOM_BOX,
                        pos=[sign * (fx + 2 * g.pad_half[0]), 0, fz], size=[fx, fy, fz],
                        rgba=[0.2, 0.2, 0.22, 1], mass=g.finger_mass, contype=GRIPPER,
                        conaffinity=TABLE, group=ROBOT_GROUP)
        finger.add_geom(name=f"pad_{side}", type=GEOM.mjGEOM_BOX,
                        pos=[sign * g.pad_half[0], 0, g.tcp_offset - g.finger_base_z],
                        size=list(g.pad_half), rgba=[0.05, 0.05, 0.05, 1], mass=0.01,
                        friction=[g.pad_friction, 0.01, 0.0001], condim=4,
                        solref=[0.004, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
                        contype=GRIPPER, conaffinity=TABLE, group=ROBOT_GROUP)
        act = s.add_actuator(name=f"finger_{side}", target=f"finger_{side}",
                             trntype=mujoco.mjtTrn.mjTRN_JOINT)
        _finger_law(act, g, native_pid)


def _finger_law(act: mujoco.MjsActuator, g: GripperSpec, native_pid: bool) -> None:
    """asp.robot.gripper's law: MuJoCo's own pid actuator (ctrl is the finger target, act the integral),
    or, for engines without it (MuJoCo Warp), its damping alone (ctrl is kp * err + ki * integral)."""
    if native_pid:
        act.set_to_pid(kp=g.kp, kv=g.kd, ki=g.ki, imax=g.integral_limit, ctrlspec=int(mujoco.mjtCtrlInput.mjINPUT_POS))
        act.actearly = True  # the integral term uses this substep's integral, as the law does
    else:
        act.gaintype, act.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm[0] = 1.0
        act.biasprm[:3] = [0.0, 0.0, -g.kd]  # as the pid actuator's bias: implicit in implicitfast
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-g.force_limit, g.force_limit]


@dataclass(frozen=True)
class ModelIndex:
    """Addresses into qpos/qvel/ctrl and the geom ids that contacts are read from."""

    arm_qpos: np.ndarray
    arm_qvel: np.ndarray
    finger_qpos: np.ndarray
    finger_qvel: np.ndarray
    obj_qpos: np.ndarray  # (K,) start of each free joint in qpos
    obj_qvel: np.ndarray  # (K,) start of each free joint in qvel
    arm_ctrl: np.ndarray
    finger_ctrl: np.ndarray
    finger_act: np.ndarray  # (2,) the pid actuators' integral in act; empty without native_pid
    obj_geom: np.ndarray  # (K,), or (P, K) for objects of several convex parts (see object_geoms)
    finger_geoms: tuple[np.ndarray, np.ndarray]  # left, right finger + pad geom ids
    table_geom: int
    tcp_site: int
    palm_body: int


def model_index(m: mujoco.MjModel, num_objects: int) -> ModelIndex:
    """Look up every id the backend needs by name, once."""

    def jid(name: str) -> int:
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

    def gid(name: str) -> int:
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    def aid(name: str) -> int:
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

    arm_j = [jid(f"joint{i}") for i in range(6)]
    fing_j = [jid("finger_left"), jid("finger_right")]
    obj_j = [jid(f"obj{i}_free") for i in range(num_objects)]
    return ModelIndex(
        arm_qpos=m.jnt_qposadr[arm_j].copy(),
        arm_qvel=m.jnt_dofadr[arm_j].copy(),
        finger_qpos=m.jnt_qposadr[fing_j].copy(),
        finger_qvel=m.jnt_dofadr[fing_j].copy(),
        obj_qpos=m.jnt_qposadr[obj_j].copy(),
        obj_qvel=m.jnt_dofadr[obj_j].copy(),
        arm_ctrl=np.array([aid(f"servo{i}") for i in range(6)]),
        finger_ctrl=np.array([aid("finger_left"), aid("finger_right")]),
        finger_act=m.actuator_actadr[[aid("finger_left"), aid("finger_right")]][: 2 if m.na else 0].copy(),
        obj_geom=object_geoms(m, num_objects),
        finger_geoms=(
            np.array([gid("finger_left"), gid("pad_left")]),
            np.array([gid("finger_right"), gid("pad_right")]),
        ),
        table_geom=gid("table"),
        tcp_site=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp"),
        palm_body=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "palm"),
    )


@dataclass(frozen=True)
class StateColumns:
    """Where SimState's engine fields sit in a batch of qpos and qvel rows: index arrays (numpy, or torch on the
    device), shared by the mujoco and warp backends, which hold the same model."""

    arm_q: Any
    arm_v: Any
    finger_q: Any
    finger_v: Any
    obj_q: Any  # (K, 7): position, then quaternion (w, x, y, z)
    obj_v: Any  # (K, 6): linear, then angular velocity (body frame)


def state_columns(ix: ModelIndex, as_index: Callable[[np.ndarray], Any] = np.asarray) -> StateColumns:
    """The columns of `ix`, each made an index array by `as_index`."""
    return StateColumns(*(as_index(a) for a in (
        ix.arm_qpos, ix.arm_qvel, ix.finger_qpos, ix.finger_qvel,
        ix.obj_qpos[:, None] + np.arange(7), ix.obj_qvel[:, None] + np.arange(6))))


def engine_fields(qpos: Any, qvel: Any, pid_integral: Any, cols: StateColumns) -> dict[str, Any]:
    """ENGINE_FIELDS from batched qpos and qvel (numpy or torch) as MuJoCo holds them: object angular velocity
    in the body frame."""
    obj_q, obj_v = qpos[:, cols.obj_q], qvel[:, cols.obj_v]
    return {
        "arm_qpos": qpos[:, cols.arm_q],
        "arm_qvel": qvel[:, cols.arm_v],
        "finger_qpos": qpos[:, cols.finger_q],
        "finger_qvel": qvel[:, cols.finger_v],
        "obj_pos": obj_q[..., :3],
        "obj_quat": obj_q[..., 3:7],
        "obj_linvel": obj_v[..., :3],
        "obj_angvel": obj_v[..., 3:6],
        "pid_integral": pid_integral,
    }


def build_model(spec: SceneSpec, native_pid: bool = True) -> mujoco.MjModel:
    """Compile the scene into an MjModel (see build_spec for native_pid)."""
    return build_spec(spec, native_pid).compile()
