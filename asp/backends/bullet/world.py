"""One PyBullet world in its own DIRECT physics client, read and written as numpy arrays.

No torch here: a world can live in a worker process. Gravity: every robot body is gravity
compensated (as the mujoco model's gravcomp=1), so the client runs without gravity and each
object gets its weight as an applied force at every substep.

Arm servos: MuJoCo's position actuators are force laws (kp, kv, forcerange) that implicitfast integrates
with the joint-space inertia (armature included) and the damping implicit; under a load the joints
give way by load / kp. A bullet position motor is instead a hard velocity constraint that takes any
load up to its force limit without giving way: with a 2 kg block lifted at full speed the TCPs of the
two engines drifted 5 mm apart (8.7 mm at 4 kg) and bullet never sagged. So each substep the motors
are velocity motors whose target is the velocity MuJoCo's servo would reach, computed here with the
load the arm felt during the previous substep (`servo_velocity`); see docs/benchmarks.md, issue 12.
"""

from __future__ import annotations

import weakref

import numpy as np
import pybullet as pb

from asp.backends.base import STATE_FAULTS, state_fault_kinds
from asp.backends.bullet.model import (
    ARM_DAMPING,
    ARM_JOINTS,
    FINGER_JOINTS,
    FINGER_SIDE,
    PALM,
    build_scene,
    quat_matrix,
    spawn_object,
)
from asp.robot.gripper import pid_force
from asp.scene import ArmSpec, CameraSpec, SceneSpec

GRAVITY = 9.81
CONTACT_DISTANCE = 5e-4  # manifold points farther apart than this are not touching
NEAR, FAR = 0.01, 5.0


def servo_velocity(arm: ArmSpec, q: np.ndarray, v: np.ndarray, target: np.ndarray, load: np.ndarray,
                   inertia: np.ndarray, dt: float) -> np.ndarray:
    """Joint velocities after one substep of MuJoCo's arm servos (implicitfast), as bullet's motors' targets.

    The servo force kp (target - q) - kv v is clipped to the force limit; joint damping and, where the
    servo is not clipped, kv act implicitly (MuJoCo drops a clipped actuator's derivative: measured,
    the TCPs agree better with it dropped). `inertia` is the arm's joint-space inertia with the armature,
    `load` the other generalized forces on the joints (the payload, contacts, Coriolis).
    """
    kp, kd, limit = np.asarray(arm.servo_kp), np.asarray(arm.servo_kd), np.asarray(arm.force_limit)
    raw = kp * (target - q) - kd * v
    free = np.abs(raw) < limit
    force = np.clip(raw, -limit, limit) - ARM_DAMPING * v + load
    implicit = np.where(free, kd, 0.0) + ARM_DAMPING
    return v + dt * np.linalg.solve(inertia + np.diag(dt * implicit), force)


def wxyz(q: tuple[float, ...]) -> list[float]:
    """(x, y, z, w) -> (w, x, y, z)."""
    return [q[3], q[0], q[1], q[2]]


def xyzw(q: np.ndarray) -> list[float]:
    """(w, x, y, z) -> (x, y, z, w), normalised."""
    q = q / np.linalg.norm(q)
    return [q[1], q[2], q[3], q[0]]


class BulletWorld:
    """The scene in one physics client: step with the gripper PID, state in and out, sensing."""

    def __init__(self, spec: SceneSpec, solver_iterations: int = 50):
        self.spec = spec
        self.cid = pb.connect(pb.DIRECT)
        self._disconnect = weakref.finalize(self, pb.disconnect, physicsClientId=self.cid)
        self.bodies = build_scene(self.cid, spec, solver_iterations)
        self.objects: list[int] = []
        self._respawn()
        self.weights = [[0.0, 0.0, -o.mass * GRAVITY] for o in spec.objects]
        self.arm_joints, self.finger_joints = list(ARM_JOINTS), list(FINGER_JOINTS)
        arm = spec.arm
        self.armature = np.diag(arm.armature)
        self.arm_kp, self.arm_kd, self.arm_limit = (np.array(x) for x in (arm.servo_kp, arm.servo_kd, arm.force_limit))
        self.free_implicit = np.diag(spec.timing.timestep * (self.arm_kd + ARM_DAMPING))
        self.arm_force = list(arm.force_limit)
        self.movable = [*ARM_JOINTS, *FINGER_JOINTS]
        self.integral = np.zeros(2)
        self.hidden = False
        h, w = spec.image_size
        self.projection = {
            c.name: pb.computeProjectionMatrixFOV(c.fovy, w / h, NEAR, FAR, physicsClientId=self.cid)
            for c in spec.cameras
        }

    def close(self) -> None:
        """Disconnect the physics client (also done when the world is garbage collected)."""
        self._disconnect()

    def corrupt(self) -> None:
        """Launch object 0 at 10 km/s, as an engine blow-up would (the contract tests' fault case)."""
        pb.resetBaseVelocity(self.objects[0], [0.0, 0.0, 1e4], [0.0, 0.0, 0.0], physicsClientId=self.cid)

    # -- stepping -------------------------------------------------------------------------

    def step(self, arm_target: np.ndarray, grip: float) -> np.ndarray:
        """One control step of substeps [arm servos, gripper PID, object weights, physics]; the fault kinds
        the state shows after it (bool, one per STATE_FAULTS).

        The load on the arm joints is what bullet's dynamics showed over the last substep, inertia times
        acceleration less the motor torques (none in the first substep: a step depends on the SimState alone).
        """
        cid, robot, g, arm = self.cid, self.bodies.robot, self.spec.gripper, self.spec.arm
        dt = self.spec.timing.timestep
        # The PID on Python floats, as in the mujoco backend: numpy on 2-element arrays cost three times more.
        target = float(grip)
        ia, ib = self.integral.tolist()
        states = pb.getJointStates(robot, self.movable, physicsClientId=cid)
        mass = np.array(pb.calculateMassMatrix(robot, [s[0] for s in states], physicsClientId=cid))[:6, :6]
        inertia = mass + self.armature
        free_step = dt * np.linalg.inv(inertia + self.free_implicit)  # servo_velocity's solve when nothing clips
        kp, kd, limit = self.arm_kp, self.arm_kd, self.arm_limit
        load, v_prev = np.zeros(6), None
        for _ in range(self.spec.timing.substeps):
            q = np.array([s[0] for s in states[:6]])
            v = np.array([s[1] for s in states[:6]])
            if v_prev is not None:
                load = mass @ ((v - v_prev) / dt) - np.array([s[3] for s in states[:6]])
            raw = kp * (arm_target - q) - kd * v
            if (np.abs(raw) < limit).all():
                v_next = v + free_step @ (raw - ARM_DAMPING * v + load)
            else:
                v_next = servo_velocity(arm, q, v, arm_target, load, inertia, dt)
            pb.setJointMotorControlArray(
                robot, self.arm_joints, pb.VELOCITY_CONTROL, targetVelocities=v_next.tolist(),
                forces=self.arm_force, velocityGains=[1.0] * 6, physicsClientId=cid,
            )
            (q0, v0, *_), (q1, v1, *_) = states[6:]
            fa, ia = pid_force(q0, v0, target, ia, dt, g)
            fb, ib = pid_force(q1, v1, target, ib, dt, g)
            pb.setJointMotorControlArray(robot, self.finger_joints, pb.TORQUE_CONTROL, forces=[fa, fb],
                                         physicsClientId=cid)
            for body, weight in zip(self.objects, self.weights, strict=True):
                com = pb.getBasePositionAndOrientation(body, physicsClientId=cid)[0]
                pb.applyExternalForce(body, -1, weight, com, pb.WORLD_FRAME, physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            v_prev = v
            states = pb.getJointStates(robot, self.movable, physicsClientId=cid)
        self.integral = np.array([ia, ib])
        return self.fault_kinds()

    def fault_kinds(self) -> np.ndarray:
        """bool (len(STATE_FAULTS),): how the state breaks the rule set_state applies (finite, in the world, slow)."""
        kinds = state_fault_kinds({k: v[None] for k, v in self.get().items()})
        return np.array([kinds[k][0] for k in STATE_FAULTS])

    # -- state ----------------------------------------------------------------------------

    def get(self) -> dict[str, np.ndarray]:
        """Joint, object and PID state as float64 arrays (quaternions w, x, y, z; world-frame velocities)."""
        cid, robot = self.cid, self.bodies.robot
        arm = pb.getJointStates(robot, self.arm_joints, physicsClientId=cid)
        fing = pb.getJointStates(robot, self.finger_joints, physicsClientId=cid)
        pos, quat, lin, ang = [], [], [], []
        for body in self.objects:
            p, q = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
            v, w = pb.getBaseVelocity(body, physicsClientId=cid)
            pos.append(p)
            quat.append(wxyz(q))
            lin.append(v)
            ang.append(w)
        return {
            "arm_qpos": np.array([s[0] for s in arm]),
            "arm_qvel": np.array([s[1] for s in arm]),
            "finger_qpos": np.array([s[0] for s in fing]),
            "finger_qvel": np.array([s[1] for s in fing]),
            "obj_pos": np.array(pos),
            "obj_quat": np.array(quat),
            "obj_linvel": np.array(lin),
            "obj_angvel": np.array(ang),
            "pid_integral": self.integral.copy(),
        }

    def _respawn(self) -> None:
        """Replace the object bodies by fresh ones.

        Bullet keeps contact manifolds (and what they cache) across resets of a body's pose;
        new bodies start without them, so a restored state replays bit for bit.
        """
        for body in self.objects:
            pb.removeBody(body, physicsClientId=self.cid)
        t = self.spec.table
        self.objects = [
            spawn_object(self.cid, obj, shapes, t.height + obj.half_size[2] + 0.01 + 0.1 * i)
            for i, (obj, shapes) in enumerate(zip(self.spec.objects, self.bodies.object_shapes, strict=True))
        ]

    def set(self, s: dict[str, np.ndarray]) -> None:
        """Write a state (the arrays of `get`); the servo targets come with every step."""
        cid, robot = self.cid, self.bodies.robot
        self._respawn()
        for j, q, v in zip(self.arm_joints, s["arm_qpos"], s["arm_qvel"], strict=True):
            pb.resetJointState(robot, j, float(q), float(v), physicsClientId=cid)
        for j, q, v in zip(self.finger_joints, s["finger_qpos"], s["finger_qvel"], strict=True):
            pb.resetJointState(robot, j, float(q), float(v), physicsClientId=cid)
        for k, body in enumerate(self.objects):
            pb.resetBasePositionAndOrientation(body, s["obj_pos"][k].tolist(), xyzw(s["obj_quat"][k]),
                                               physicsClientId=cid)
            pb.resetBaseVelocity(body, s["obj_linvel"][k].tolist(), s["obj_angvel"][k].tolist(),
                                 physicsClientId=cid)
        self.integral = np.array(s["pid_integral"], dtype=np.float64)

    # -- sensing --------------------------------------------------------------------------

    def palm_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation matrix of the palm (the flange) frame."""
        ls = pb.getLinkState(self.bodies.robot, PALM, computeForwardKinematics=1, physicsClientId=self.cid)
        return np.array(ls[4]), quat_matrix(ls[5])

    def tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and quaternion (w, x, y, z): midway between the pads, palm orientation."""
        ls = pb.getLinkState(self.bodies.robot, PALM, computeForwardKinematics=1, physicsClientId=self.cid)
        rot = quat_matrix(ls[5])
        pos = np.array(ls[4]) + rot[:, 2] * self.spec.gripper.tcp_offset
        q = np.array(wxyz(ls[5]))
        return pos, q if q[0] >= 0 else -q

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """bool (K, 2) object-finger and (K,) object-table contacts from the contact manifolds."""
        k = len(self.objects)
        grip, table = np.zeros((k, 2), dtype=bool), np.zeros(k, dtype=bool)
        for i, body in enumerate(self.objects):
            for c in pb.getContactPoints(bodyA=body, physicsClientId=self.cid):
                if c[8] > CONTACT_DISTANCE:
                    continue
                other, link = c[2], c[4]
                if other == self.bodies.robot and link in FINGER_SIDE:
                    grip[i, FINGER_SIDE[link]] = True
                elif other == self.bodies.table:
                    table[i] = True
        return grip, table

    def _hide_robot(self, hide: bool) -> None:
        """Make the robot and pedestal invisible (alpha 0) or visible again."""
        if hide == self.hidden:
            return
        for body, link, rgba in self.bodies.hidden:
            colour = [*rgba[:3], 0.0] if hide else list(rgba)
            pb.changeVisualShape(body, link, rgbaColor=colour, physicsClientId=self.cid)
        self.hidden = hide

    def view(self, cam: CameraSpec) -> list[float]:
        """The camera's view matrix; a wrist camera moves with the palm."""
        eye, target, up = (np.array(v, dtype=float) for v in (cam.pos, cam.lookat, cam.up))
        if cam.mount == "wrist":
            p, rot = self.palm_pose()
            eye, target, up = p + rot @ eye, p + rot @ target, rot @ up
        return pb.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist(), physicsClientId=self.cid)

    def render(self, name: str) -> np.ndarray:
        """uint8 (H, W, 3) image of a camera; 'goal' is the front camera with the robot hidden."""
        h, w = self.spec.image_size
        cam_name = "front" if name == "goal" else name
        cam = next(c for c in self.spec.cameras if c.name == cam_name)
        self._hide_robot(name == "goal")
        _, _, rgba, _, _ = pb.getCameraImage(
            w, h, self.view(cam), self.projection[cam_name], lightDirection=[-0.2, 0.0, 1.0], shadow=0,
            renderer=pb.ER_TINY_RENDERER, flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=self.cid,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()
