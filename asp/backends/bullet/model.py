"""SceneSpec -> PyBullet bodies in one physics client: the mujoco model's layout, sizes and masses.

The arm is one fixed-base multibody (6 revolute DH joints, a fixed palm, two prismatic fingers
with fixed pad links); table, floor and pedestal are static boxes/planes; objects are free
maximal-coordinate boxes. Collision classes and filters follow the mujoco contype/conaffinity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from asp.scene import ObjectSpec, SceneSpec, face_marks

# Collision classes (the mujoco model's bits); MASKS says which classes each one touches.
TABLE, OBJECT, ARM, GRIPPER = 1, 2, 4, 8
MASKS = {TABLE: OBJECT | GRIPPER, OBJECT: TABLE | OBJECT | ARM | GRIPPER, ARM: OBJECT, GRIPPER: TABLE | OBJECT}

# Link indices of the robot multibody (joint j drives link j).
ARM_JOINTS = (0, 1, 2, 3, 4, 5)
PALM, FINGER_LEFT, PAD_LEFT, FINGER_RIGHT, PAD_RIGHT = 6, 7, 8, 9, 10
FINGER_JOINTS = (FINGER_LEFT, FINGER_RIGHT)
FINGER_SIDE = {FINGER_LEFT: 0, PAD_LEFT: 0, FINGER_RIGHT: 1, PAD_RIGHT: 1}
ROBOT_PARENTS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 7, 10)  # each link's parent, 1-based (0: the base)
LINK_CLASS = (ARM,) * 6 + (GRIPPER,) * 5

# MuJoCo's slide-joint armature on each finger, folded into the finger link's mass so that the
# PID drives the same effective inertia along the slide (gravity is compensated either way).
FINGER_ARMATURE = 0.1
SPINNING_FRICTION = 0.005
ARM_DAMPING = 1.0

GREY, DARK, FINGER_RGBA, PAD_RGBA = (0.6, 0.62, 0.66, 1), (0.15, 0.15, 0.15, 1), (0.2, 0.2, 0.22, 1), (0.05, 0.05, 0.05, 1)
IDENTITY = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Part:
    """One primitive of a link: its shape, mass, and pose in the link frame (quat xyzw)."""

    shape: int
    size: tuple[float, ...]  # box: half extents; cylinder/capsule: (radius, half-length)
    mass: float
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY
    rgba: tuple[float, float, float, float] = GREY


@dataclass(frozen=True)
class Link:
    """One robot link: its parts and the joint that carries it (origin and axis in the parent link)."""

    parts: list[Part]
    pos: tuple[float, ...]
    quat: tuple[float, ...]
    joint: int
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class SceneBodies:
    """The body and shape ids of the scene built in one physics client."""

    client: int
    robot: int
    object_shapes: tuple[tuple[int, int], ...]  # (collision, visual) per object; bodies come from spawn_object
    table: int
    hidden: tuple[tuple[int, int, tuple[float, ...]], ...]  # (body, link, rgba) of the robot's visuals


def z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (xyzw) turning the z axis onto `direction`."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross([0.0, 0.0, 1.0], d)
    s = np.linalg.norm(axis)
    if s < 1e-9:
        return IDENTITY if d[2] > 0 else (1.0, 0.0, 0.0, 0.0)
    angle = np.arctan2(s, d[2])
    ax = axis / s * np.sin(angle / 2)
    return (float(ax[0]), float(ax[1]), float(ax[2]), float(np.cos(angle / 2)))


def quat_matrix(q: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """3x3 rotation of a quaternion (xyzw)."""
    return np.array(pb.getMatrixFromQuaternion(list(q))).reshape(3, 3)


def part_inertia(p: Part) -> np.ndarray:
    """Inertia tensor (3x3) of a solid primitive about its centre, in its own frame."""
    m = p.mass
    if p.shape == pb.GEOM_BOX:
        a, b, c = (2 * x for x in p.size)
        return np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) * m / 12
    r, h = p.size
    if p.shape == pb.GEOM_CYLINDER:
        side = m * (3 * r * r + 4 * h * h) / 12
        return np.diag([side, side, m * r * r / 2])
    vc, vs = np.pi * r * r * 2 * h, 4 / 3 * np.pi * r**3
    mc, ms = m * vc / (vc + vs), m * vs / (vc + vs)
    side = mc * (3 * r * r + 4 * h * h) / 12 + ms * (2 * r * r / 5 + h * h + 3 * h * r / 4)
    return np.diag([side, side, mc * r * r / 2 + ms * 2 * r * r / 5])


def mass_properties(parts: list[Part]) -> tuple[float, np.ndarray, tuple[float, ...], np.ndarray]:
    """Total mass, centre of mass, principal-frame quaternion (xyzw) and principal inertias."""
    mass = sum(p.mass for p in parts)
    com = sum(p.mass * np.array(p.pos) for p in parts) / mass
    tensor = np.zeros((3, 3))
    for p in parts:
        rot = quat_matrix(p.quat)
        d = np.array(p.pos) - com
        tensor += rot @ part_inertia(p) @ rot.T + p.mass * (d @ d * np.eye(3) - np.outer(d, d))
    values, vectors = np.linalg.eigh(tensor)
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] *= -1
    return mass, com, _matrix_quat(vectors), np.maximum(values, 1e-9)


def _matrix_quat(m: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (xyzw) of a rotation matrix (Shepperd's method)."""
    t = np.trace(m)
    if t > 0:
        s = 2 * np.sqrt(1 + t)
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
    q = np.zeros(4)
    q[i] = s / 4
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return tuple(float(x) for x in q)


def _shapes(cid: int, parts: list[Part], collide: bool = True) -> tuple[int, int]:
    """Collision and visual shape arrays of a link's parts."""
    kinds = [p.shape for p in parts]
    half = [list(p.size) if p.shape == pb.GEOM_BOX else [0.0, 0.0, 0.0] for p in parts]
    radii = [p.size[0] if p.shape != pb.GEOM_BOX else 0.0 for p in parts]
    lengths = [2 * p.size[1] if p.shape != pb.GEOM_BOX else 0.0 for p in parts]
    pos = [list(p.pos) for p in parts]
    quat = [list(p.quat) for p in parts]
    col = -1
    if collide:
        col = pb.createCollisionShapeArray(kinds, radii=radii, halfExtents=half, lengths=lengths,
                                           collisionFramePositions=pos, collisionFrameOrientations=quat,
                                           physicsClientId=cid)
    vis = pb.createVisualShapeArray(kinds, radii=radii, halfExtents=half, lengths=lengths,
                                    rgbaColors=[list(p.rgba) for p in parts], visualFramePositions=pos,
                                    visualFrameOrientations=quat, physicsClientId=cid)
    return col, vis


def robot_links(spec: SceneSpec) -> list[Link]:
    """The mujoco model's bodies as links: 6 DH links, the palm, and per finger a slider and its pad."""
    arm, g = spec.arm, spec.gripper
    links = []
    pos, quat = (0.0, 0.0, 0.0), IDENTITY
    for i in range(6):
        r, m = arm.link_radius[i], arm.link_masses[i]
        off = np.array([arm.a[i], 0.0, arm.d[i]])
        parts = [Part(pb.GEOM_CYLINDER, (r, r), 0.3 * m)]
        if np.linalg.norm(off) > 1e-6:
            parts.append(Part(pb.GEOM_CAPSULE, (0.8 * r, np.linalg.norm(off) / 2), 0.7 * m,
                              tuple(off / 2), z_to(off)))
        links.append(Link(parts, pos, quat, pb.JOINT_REVOLUTE))
        pos = tuple(off)
        quat = (float(np.sin(arm.alpha[i] / 2)), 0.0, 0.0, float(np.cos(arm.alpha[i] / 2)))
    palm = Part(pb.GEOM_BOX, g.palm_half, g.palm_mass, (0.0, 0.0, g.palm_half[2]), rgba=DARK)
    links.append(Link([palm], pos, quat, pb.JOINT_FIXED))
    fx, _, fz = g.finger_half
    for sign in (1.0, -1.0):
        finger = Part(pb.GEOM_BOX, g.finger_half, g.finger_mass + FINGER_ARMATURE,
                      (sign * (fx + 2 * g.pad_half[0]), 0.0, fz), rgba=FINGER_RGBA)
        links.append(Link([finger], (sign * g.finger_travel, 0.0, g.finger_base_z), IDENTITY,
                          pb.JOINT_PRISMATIC, (-sign, 0.0, 0.0)))
        pad = Part(pb.GEOM_BOX, g.pad_half, 0.01, rgba=PAD_RGBA)
        links.append(Link([pad], (sign * g.pad_half[0], 0.0, g.tcp_offset - g.finger_base_z), IDENTITY,
                          pb.JOINT_FIXED))
    return links


def _build_robot(cid: int, spec: SceneSpec) -> int:
    """The arm + gripper multibody, fixed at the arm's base pose."""
    arm, g = spec.arm, spec.gripper
    links = robot_links(spec)
    masses, cols, viss, ipos, iquat, inertias = [], [], [], [], [], []
    for link in links:
        mass, com, pquat, principal = mass_properties(link.parts)
        col, vis = _shapes(cid, link.parts)
        masses.append(mass)
        cols.append(col)
        viss.append(vis)
        ipos.append(com.tolist())
        iquat.append(list(pquat))
        inertias.append(principal)
    yaw = arm.base_yaw
    robot = pb.createMultiBody(
        baseMass=0.0, basePosition=list(arm.base_pos), baseOrientation=[0, 0, np.sin(yaw / 2), np.cos(yaw / 2)],
        linkMasses=masses, linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss,
        linkPositions=[list(lk.pos) for lk in links], linkOrientations=[list(lk.quat) for lk in links],
        linkInertialFramePositions=ipos, linkInertialFrameOrientations=iquat,
        linkParentIndices=list(ROBOT_PARENTS), linkJointTypes=[lk.joint for lk in links],
        linkJointAxis=[list(lk.axis) for lk in links],
        physicsClientId=cid,
    )
    pb.changeDynamics(robot, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
    for j, inertia in enumerate(inertias):
        pb.changeDynamics(robot, j, localInertiaDiagonal=inertia.tolist(), lateralFriction=1.0,
                          linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                          activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=cid)
        cls = LINK_CLASS[j]
        pb.setCollisionFilterGroupMask(robot, j, cls, MASKS[cls], physicsClientId=cid)
    for j in ARM_JOINTS:
        # no bullet damping: the arm's damping is in world.servo_velocity, implicit as in MuJoCo
        pb.changeDynamics(robot, j, jointLowerLimit=arm.joint_low[j], jointUpperLimit=arm.joint_high[j],
                          jointDamping=0.0, physicsClientId=cid)
    for j in FINGER_JOINTS:
        pb.changeDynamics(robot, j, jointLowerLimit=0.0, jointUpperLimit=g.finger_travel,
                          jointDamping=g.finger_damping, physicsClientId=cid)
    for j in (PAD_LEFT, PAD_RIGHT):
        pb.changeDynamics(robot, j, lateralFriction=g.pad_friction, spinningFriction=0.0, physicsClientId=cid)
    pb.setJointMotorControlArray(robot, list(FINGER_JOINTS), pb.VELOCITY_CONTROL, forces=[0.0, 0.0],
                                 physicsClientId=cid)
    return robot


def _static_box(cid: int, half: tuple[float, ...], pos: tuple[float, ...], rgba: tuple[float, ...],
                friction: float) -> int:
    """A fixed box of the TABLE class."""
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half), physicsClientId=cid)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba), physicsClientId=cid)
    body = pb.createMultiBody(0.0, col, vis, basePosition=list(pos), physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=cid)
    pb.setCollisionFilterGroupMask(body, -1, TABLE, MASKS[TABLE], physicsClientId=cid)
    return body


def _face_marks(obj: ObjectSpec) -> list[Part]:
    """The scene's face marks, as in the mujoco model's lettered blocks."""
    return [Part(pb.GEOM_BOX, size, 0.0, pos, rgba=rgba) for pos, size, rgba in face_marks(obj.half_size[0])]


def object_shapes(cid: int, obj: ObjectSpec) -> tuple[int, int]:
    """Collision and visual shapes of an object, made once per client and shared by its respawns."""
    if obj.mesh is not None:
        from asp.backends.bullet.meshes import mesh_shapes

        return mesh_shapes(cid, obj)
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(obj.half_size), physicsClientId=cid)
    parts = [Part(pb.GEOM_BOX, obj.half_size, obj.mass, rgba=obj.rgba)]
    if obj.lettered:
        parts += _face_marks(obj)
    _, vis = _shapes(cid, parts, collide=False)
    return col, vis


def spawn_object(cid: int, obj: ObjectSpec, shapes: tuple[int, int], z: float) -> int:
    """A new free body (a box, or a mesh's compound) with the object's size, mass, friction and inertia."""
    body = pb.createMultiBody(obj.mass, shapes[0], shapes[1], basePosition=[0.0, 0.0, z],
                              useMaximalCoordinates=True, physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=obj.friction, spinningFriction=SPINNING_FRICTION,
                      rollingFriction=0.0, linearDamping=0.0, angularDamping=0.0, restitution=0.0,
                      activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=cid)
    pb.setCollisionFilterGroupMask(body, -1, OBJECT, MASKS[OBJECT], physicsClientId=cid)
    if obj.mesh is not None:
        pb.changeDynamics(body, -1, mass=obj.mass, localInertiaDiagonal=list(obj.mesh.inertia), physicsClientId=cid)
    return body


def build_scene(cid: int, spec: SceneSpec, solver_iterations: int = 50) -> SceneBodies:
    """Fill an empty physics client with the scene (a black backdrop stands in for mujoco's empty sky).

    Gravity is off: see world.py for how weights are applied.
    """
    pb.resetSimulation(physicsClientId=cid)
    pb.setPhysicsEngineParameter(fixedTimeStep=spec.timing.timestep, numSubSteps=0,
                                 numSolverIterations=solver_iterations, deterministicOverlappingPairs=1,
                                 physicsClientId=cid)
    pb.setGravity(0.0, 0.0, 0.0, physicsClientId=cid)
    t = spec.table
    plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
    floor_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[3.0, 3.0, 0.001], visualFramePosition=[0, 0, -0.001],
                                     rgbaColor=[0.45, 0.45, 0.5, 1], physicsClientId=cid)
    floor = pb.createMultiBody(0.0, plane, floor_vis, physicsClientId=cid)
    pb.setCollisionFilterGroupMask(floor, -1, TABLE, MASKS[TABLE], physicsClientId=cid)
    backdrop = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.01, 6.0, 4.0], rgbaColor=[0, 0, 0, 1],
                                    physicsClientId=cid)
    pb.createMultiBody(0.0, -1, backdrop, basePosition=[-3.0, 0.0, 2.0], physicsClientId=cid)
    table = _static_box(cid, (t.size_x / 2, t.size_y / 2, t.thickness / 2),
                        (t.center_x, t.center_y, t.height - t.thickness / 2), (0.78, 0.74, 0.66, 1), t.friction)
    hidden = []
    base = spec.arm.base_pos
    ped = base[2] - t.height
    if ped > 0:
        rgba = (0.3, 0.3, 0.3, 1)
        pedestal = _static_box(cid, (0.09, 0.09, ped / 2), (base[0], base[1], t.height + ped / 2), rgba, 1.0)
        hidden.append((pedestal, -1, rgba))
    robot = _build_robot(cid, spec)
    for j, link in enumerate(robot_links(spec)):
        hidden.append((robot, j, link.parts[0].rgba))
    shapes = tuple(object_shapes(cid, obj) for obj in spec.objects)
    return SceneBodies(cid, robot, shapes, table, tuple(hidden))
