"""SceneSpec: the backend-agnostic description of table, robot, objects, cameras and timing.

Pure frozen data: every backend builds its engine model from one of these, so the three engines
simulate the same scene. Nothing here imports an engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

# Eight distinct block colours (RGBA), as robogym's fixed block palette.
BLOCK_COLOURS: tuple[tuple[float, float, float, float], ...] = (
    (0.90, 0.10, 0.10, 1.0),
    (0.10, 0.70, 0.10, 1.0),
    (0.10, 0.25, 0.90, 1.0),
    (0.95, 0.85, 0.10, 1.0),
    (0.85, 0.20, 0.85, 1.0),
    (0.10, 0.85, 0.85, 1.0),
    (0.95, 0.55, 0.10, 1.0),
    (0.55, 0.35, 0.20, 1.0),
)

# Six face-mark colours for lettered blocks: one per face (+x, -x, +y, -y, +z, -z).
FACE_MARK_COLOURS: tuple[tuple[float, float, float, float], ...] = (
    (1.0, 1.0, 1.0, 1.0),
    (0.0, 0.0, 0.0, 1.0),
    (1.0, 0.6, 0.8, 1.0),
    (0.3, 0.3, 0.3, 1.0),
    (0.6, 1.0, 0.6, 1.0),
    (0.5, 0.3, 0.9, 1.0),
)


def face_marks(half: float) -> list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]]:
    """(position, half-size, rgba) of the six off-centre face marks of a lettered cube of half-size `half`.

    Off-centre, so that a face's turn shows too; one layout for every engine's model.
    """
    marks = []
    for face in range(6):
        axis, sign = face // 2, 1.0 - 2.0 * (face % 2)
        u, v = (axis + 1) % 3, (axis + 2) % 3
        pos, size = [0.0] * 3, [0.0] * 3
        pos[axis], pos[u] = sign * (half + 0.0005), 0.35 * half
        size[axis], size[u], size[v] = 0.001, 0.45 * half, 0.75 * half
        marks.append((tuple(pos), tuple(size), FACE_MARK_COLOURS[face]))
    return marks


@dataclass(frozen=True)
class TableSpec:
    """The table top and the placement area on it, in the world frame (z up, metres)."""

    size_x: float = 1.215
    size_y: float = 1.531
    height: float = 0.486
    thickness: float = 0.05
    center_x: float = 0.45
    center_y: float = 0.0
    area_center_x: float = 0.55
    area_center_y: float = 0.0
    area_size_x: float = 0.6075
    area_size_y: float = 0.582
    area_height: float = 0.26
    friction: float = 1.0

    @property
    def area_low(self) -> np.ndarray:
        """Lower corner (x, y, z) of the placement area."""
        return np.array(
            [
                self.area_center_x - self.area_size_x / 2,
                self.area_center_y - self.area_size_y / 2,
                self.height,
            ]
        )

    @property
    def area_high(self) -> np.ndarray:
        """Upper corner (x, y, z) of the placement area."""
        return np.array(
            [
                self.area_center_x + self.area_size_x / 2,
                self.area_center_y + self.area_size_y / 2,
                self.height + self.area_height,
            ]
        )

    @property
    def top_low(self) -> np.ndarray:
        """Lower (x, y) corner of the table top."""
        return np.array([self.center_x - self.size_x / 2, self.center_y - self.size_y / 2])

    @property
    def top_high(self) -> np.ndarray:
        """Upper (x, y) corner of the table top."""
        return np.array([self.center_x + self.size_x / 2, self.center_y + self.size_y / 2])


@dataclass(frozen=True)
class ArmSpec:
    """A UR16e-class arm from its public DH parameters, mounted on the table top at the origin."""

    d: tuple[float, ...] = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)
    a: tuple[float, ...] = (0.0, -0.4784, -0.36, 0.0, 0.0, 0.0)
    alpha: tuple[float, ...] = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.586)
    base_yaw: float = float(np.pi)
    joint_low: tuple[float, ...] = (-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi)
    joint_high: tuple[float, ...] = (2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi)
    link_masses: tuple[float, ...] = (7.369, 10.45, 4.321, 2.18, 2.033, 0.907)
    link_radius: tuple[float, ...] = (0.075, 0.07, 0.055, 0.05, 0.05, 0.045)
    servo_kp: tuple[float, ...] = (4000.0, 4000.0, 3000.0, 1000.0, 1000.0, 500.0)
    servo_kd: tuple[float, ...] = (400.0, 400.0, 300.0, 100.0, 100.0, 50.0)
    armature: tuple[float, ...] = (0.5, 0.5, 0.3, 0.1, 0.1, 0.05)
    force_limit: tuple[float, ...] = (330.0, 330.0, 150.0, 56.0, 56.0, 56.0)
    max_joint_speed: tuple[float, ...] = (2.094, 2.094, 3.142, 3.142, 3.142, 3.142)
    """rad/s the joint targets may move (UR16e datasheet: 120 deg/s base and shoulder, 180 deg/s the rest)"""
    seed_qpos: tuple[float, ...] = (0.0, -1.2, 1.6, -1.971, -1.571, 0.0)


@dataclass(frozen=True)
class GripperSpec:
    """A RobotIQ 2F-85-class parallel gripper: two sliding fingers driven by one PID law."""

    stroke: float = 0.085
    palm_half: tuple[float, float, float] = (0.045, 0.025, 0.03)
    palm_mass: float = 0.6
    finger_half: tuple[float, float, float] = (0.008, 0.012, 0.045)
    finger_base_z: float = 0.06
    finger_mass: float = 0.08
    pad_half: tuple[float, float, float] = (0.003, 0.011, 0.02)
    pad_friction: float = 2.0
    kp: float = 2000.0
    ki: float = 4000.0
    kd: float = 60.0
    integral_limit: float = 0.01
    force_limit: float = 60.0
    finger_damping: float = 1.0

    @property
    def finger_travel(self) -> float:
        """How far each finger slides from open (0) to closed (pads touching)."""
        return self.stroke / 2

    @property
    def tcp_offset(self) -> float:
        """Distance along the flange axis from the flange to the TCP (midway between the pads)."""
        return self.finger_base_z + 2 * self.finger_half[2] - self.pad_half[2]


@dataclass(frozen=True)
class ControlSpec:
    """How one action moves the TCP target and gripper target (relative steps, clipped)."""

    pos_step: float = 0.04
    yaw_step: float = 0.25
    pitch_step: float = 0.15
    gripper_step: float = 0.5
    pitch_limit: float = 0.8
    yaw_limit: float = np.pi
    workspace_margin: float = 0.03
    min_tcp_height: float = 0.024
    max_tcp_height: float = 0.35
    home_height: float = 0.22
    ik_iterations: int = 12
    ik_damping: float = 1e-3


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera; `mount` is 'world' (fixed) or 'wrist' (on the gripper palm)."""

    name: str
    mount: str
    pos: tuple[float, float, float]
    lookat: tuple[float, float, float]
    fovy: float
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class MeshSpec:
    """A mesh object's geometry in its body frame (origin at the centre of mass, principal axes).

    Arrays are read-only; two MeshSpecs are equal when their `key` (a content hash) is.
    """

    key: str
    vertices: np.ndarray = field(compare=False, repr=False)
    """float64 (V, 3): the visual mesh"""
    faces: np.ndarray = field(compare=False, repr=False)
    """int32 (F, 3)"""
    parts: tuple[np.ndarray, ...] = field(compare=False, repr=False)
    """float64 (P_i, 3) vertices of each convex collision part"""
    part_faces: tuple[np.ndarray, ...] = field(compare=False, repr=False)
    """int32 faces of each part's hull"""
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """principal moments of inertia (kg m^2) about the body axes"""


@dataclass(frozen=True)
class ObjectSpec:
    """One rigid object: a box of `half_size`, or a mesh (then `half_size` bounds it about its centre of
    mass in x and y, and its z is the centre's height above the table when the object rests upright)."""

    name: str
    half_size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    mass: float
    friction: float = 1.0
    lettered: bool = False
    mesh: MeshSpec | None = None
    symmetry: str = "none"
    """'none' (goals compare the full rotation) or 'axial' (alike turned about the body z axis)"""

    @property
    def radius(self) -> float:
        """Radius of the bounding circle in the table plane, for non-overlapping placement."""
        return float(np.hypot(self.half_size[0], self.half_size[1]))


@dataclass(frozen=True)
class TimingSpec:
    """Physics timestep and substeps per control step."""

    timestep: float = 0.002
    substeps: int = 20

    @property
    def control_dt(self) -> float:
        """Seconds of simulated time in one control step."""
        return self.timestep * self.substeps


def default_cameras(table: TableSpec) -> tuple[CameraSpec, ...]:
    """Front camera facing the robot over the placement area, and the wrist camera."""
    cx, cy, h = table.area_center_x, table.area_center_y, table.height
    return (
        CameraSpec("front", "world", (cx + 0.95, cy, h + 0.6), (cx - 0.08, cy, h), 45.0),
        CameraSpec("wrist", "wrist", (0.0, 0.07, 0.0), (0.0, 0.0, 0.3), 60.0, (0.0, 1.0, 0.0)),
    )


@dataclass(frozen=True)
class SceneSpec:
    """Everything a backend needs to build the same scene: table, robot, objects, cameras, timing."""

    objects: tuple[ObjectSpec, ...]
    table: TableSpec = field(default_factory=TableSpec)
    arm: ArmSpec = field(default_factory=ArmSpec)
    gripper: GripperSpec = field(default_factory=GripperSpec)
    control: ControlSpec = field(default_factory=ControlSpec)
    timing: TimingSpec = field(default_factory=TimingSpec)
    cameras: tuple[CameraSpec, ...] = ()
    image_size: tuple[int, int] = (64, 64)

    def __post_init__(self) -> None:
        if not self.objects:
            raise ValueError("SceneSpec needs at least one object")
        if not self.cameras:
            object.__setattr__(self, "cameras", default_cameras(self.table))
        names = [c.name for c in self.cameras]
        if "goal" in names:
            raise ValueError("'goal' is derived from the front camera; do not declare it")

    @property
    def num_objects(self) -> int:
        """K, the number of object slots."""
        return len(self.objects)

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Names `render` accepts: the declared cameras plus 'goal' (front, robot hidden)."""
        return tuple(c.name for c in self.cameras) + ("goal",)

    def with_image_size(self, height: int, width: int) -> SceneSpec:
        """The same scene rendered at another resolution."""
        return replace(self, image_size=(height, width))


def blocks(
    num_objects: int = 1,
    *,
    lettered: bool = False,
    half_size: float = 0.0254,
    mass: float = 0.1,
    friction: float = 1.0,
    image_size: tuple[int, int] = (64, 64),
    timing: TimingSpec | None = None,
) -> SceneSpec:
    """A scene of 1..8 cubes in distinct colours; `lettered` marks each face (for flip)."""
    if not 1 <= num_objects <= len(BLOCK_COLOURS):
        raise ValueError(f"num_objects must be in 1..{len(BLOCK_COLOURS)}, got {num_objects}")
    if half_size <= 0:
        raise ValueError(f"half_size must be positive, got {half_size}")
    objs = tuple(
        ObjectSpec(
            name=f"block{i}",
            half_size=(half_size, half_size, half_size),
            rgba=BLOCK_COLOURS[i],
            mass=mass,
            friction=friction,
            lettered=lettered,
        )
        for i in range(num_objects)
    )
    return SceneSpec(objects=objs, image_size=image_size, timing=timing or TimingSpec())


MESH_SOURCES = ("random", "named", "built")


def meshes(
    num_objects: int = 1,
    *,
    source: str | tuple[str, ...] = "random",
    seed: int = 0,
    convex: str = "auto",
    size: float | None = None,
    density: float | None = None,
    friction: float = 1.0,
    image_size: tuple[int, int] = (64, 64),
    timing: TimingSpec | None = None,
) -> SceneSpec:
    """A scene of 1..10 mesh objects, every one scaled to fit the gripper, mass from its volume.

    source: 'random' (pybullet_data's random objects, the ShapeNet stand-in, drawn by seed), 'named'
    (its mug, duck, torus, ... in turn), 'built' (trimesh-built plate, cup, fork, ... in turn), or a
    tuple of object names (see asp.meshes); convex: 'coacd', 'hull' or 'auto' (see asp.meshes.mesh_object).
    """
    from asp import meshes as m

    if not 1 <= num_objects <= 10:
        raise ValueError(f"num_objects must be in 1..10, got {num_objects}")
    if isinstance(source, tuple):
        if len(source) != num_objects:
            raise ValueError(f"source names {len(source)} objects, num_objects is {num_objects}")
        names = list(source)
    elif source == "random":
        names = m.random_names(num_objects, seed)
    elif source == "named":
        names = [list(m.NAMED)[i % len(m.NAMED)] for i in range(num_objects)]
    elif source == "built":
        names = [m.BUILT_SOURCE[i % len(m.BUILT_SOURCE)] for i in range(num_objects)]
    else:
        raise ValueError(f"source must be one of {MESH_SOURCES} or a tuple of names, got {source!r}")
    objs = tuple(
        m.mesh_object(name, rgba=m.PALETTE[i % len(m.PALETTE)], size=size, density=density or m.DENSITY,
                      friction=friction, convex=convex, label=f"{name.replace('/', '')}_{i}")
        for i, name in enumerate(names)
    )
    return SceneSpec(objects=objs, image_size=image_size, timing=timing or TimingSpec())
