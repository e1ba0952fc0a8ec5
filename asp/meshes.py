"""Mesh objects for SceneSpecs: loading, scaling, convex decomposition and mass properties.

Sources: pybullet_data's 1,000 procedurally generated objects (`random/NNN`, the stand-in for
ShapeNet), its named objects (mug, duck, torus, ...), and objects built from convex primitives
with trimesh (plate, cup, fork, spoon, ring, peg, domino). Every object ends up in its body
frame: origin at the centre of mass, axes principal for random objects and the mesh's own upright
axes for the others, so every engine reads the same pose and a diagonal inertia. Collision is a set of
convex parts (coacd, cached under ~/.cache/asp, or one convex hull); mass and inertia come from
the solid's volume at a set density. No physics engine is imported here.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import trimesh

from asp.files import atomic_open
from asp.scene import MeshSpec, ObjectSpec

DENSITY = 760.0
"""kg/m^3: a 5.08 cm cube of it weighs the blocks' 0.1 kg"""
RANDOM_SIZE = 0.06
"""m: the largest extent random objects are scaled to (the gripper opens 0.085 m)"""
MAX_HULL_VERTICES = 48
"""vertices kept per convex part, so that convex-convex collision stays cheap on every engine"""
MAX_PARTS = 8
NUM_RANDOM = 1000
COACD_PARAMS = {"threshold": 0.08, "max_convex_hull": MAX_PARTS, "preprocess_resolution": 30,
                "resolution": 1000, "mcts_nodes": 10, "mcts_iterations": 60, "mcts_max_depth": 2, "seed": 0}

# Named pybullet_data meshes: file, turn (axis-angle about x, radians) that stands them upright, size (m).
NAMED: dict[str, tuple[str, float, float]] = {
    "mug": ("objects/mug.obj", 0.0, 0.075),
    "duck": ("duck.obj", np.pi / 2, 0.07),
    "torus": ("torus/torus_textured.obj", np.pi / 2, 0.07),
    "lego": ("lego/lego.obj", np.pi / 2, 0.05),
    "soccerball": ("soccerball.obj", 0.0, 0.06),
    "bunny": ("bunny.obj", 0.0, 0.07),
}

PALETTE: tuple[tuple[float, float, float, float], ...] = (
    (0.90, 0.10, 0.10, 1.0), (0.95, 0.55, 0.10, 1.0), (0.95, 0.85, 0.10, 1.0), (0.10, 0.70, 0.10, 1.0),
    (0.10, 0.25, 0.90, 1.0), (0.45, 0.15, 0.75, 1.0), (0.85, 0.20, 0.85, 1.0), (0.10, 0.85, 0.85, 1.0),
    (0.55, 0.35, 0.20, 1.0), (0.85, 0.85, 0.85, 1.0),
)
"""rainbow order first (red, orange, yellow, green, blue, violet), then more"""


def pybullet_data_dir() -> Path:
    """Where pybullet_data's assets are (the package ships with pybullet)."""
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or spec.origin is None:
        raise ValueError("mesh objects from pybullet_data need the package pybullet (pip install pybullet)")
    return Path(spec.origin).parent


def cache_dir() -> Path:
    """Disk cache of convex decompositions ($ASP_CACHE or ~/.cache/asp)."""
    return Path(os.environ.get("ASP_CACHE", Path.home() / ".cache" / "asp")) / "convex"


def coacd_available() -> bool:
    """Whether coacd (convex decomposition) is installed."""
    return importlib.util.find_spec("coacd") is not None


# -- built objects: lists of convex trimesh parts, in metres, z up, resting on z = 0 ------------

def _box(ext: Sequence[float], pos: Sequence[float] = (0, 0, 0), yaw: float = 0.0) -> trimesh.Trimesh:
    t = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    t[:3, 3] = pos
    return trimesh.creation.box(extents=ext, transform=t)


def _cylinder(radius: float, height: float, z: float = 0.0, sections: int = 24) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation([0, 0, z + height / 2])
    return m


def _ring(r_in: float, r_out: float, height: float, z: float = 0.0, segments: int = 8) -> list[trimesh.Trimesh]:
    """An annulus as `segments` convex wedges (trapezoid prisms)."""
    parts = []
    step = 2 * np.pi / segments
    for s in range(segments):
        a0, a1 = s * step, (s + 1) * step
        pts = [(r * np.cos(a), r * np.sin(a), zz) for r in (r_in, r_out) for a in (a0, a1) for zz in (z, z + height)]
        parts.append(trimesh.convex.convex_hull(np.array(pts)))
    return parts


def _plate() -> list[trimesh.Trimesh]:
    return [_cylinder(0.055, 0.012, sections=32)]


def _cup() -> list[trimesh.Trimesh]:
    return [_cylinder(0.03, 0.006, sections=24), *_ring(0.024, 0.03, 0.066, z=0.006, segments=8)]


def _fork() -> list[trimesh.Trimesh]:
    handle = _box((0.11, 0.016, 0.008), (-0.035, 0, 0.004))
    neck = _box((0.02, 0.026, 0.008), (0.03, 0, 0.004))
    tines = [_box((0.04, 0.005, 0.008), (0.06, y, 0.004)) for y in (-0.0105, -0.0035, 0.0035, 0.0105)]
    return [handle, neck, *tines]


def _spoon() -> list[trimesh.Trimesh]:
    handle = _box((0.11, 0.016, 0.008), (-0.035, 0, 0.004))
    bowl = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    bowl.apply_scale([0.028, 0.02, 0.007])
    bowl.apply_translation([0.045, 0, 0.007])
    return [handle, bowl]


def _peg() -> list[trimesh.Trimesh]:
    return [_cylinder(0.045, 0.012, sections=24), _cylinder(0.012, 0.11, z=0.012, sections=16)]


def _domino() -> list[trimesh.Trimesh]:
    return [_box((0.012, 0.03, 0.06), (0, 0, 0.03))]


def _ring_of(r_out: float) -> Callable[[], list[trimesh.Trimesh]]:
    return lambda: _ring(0.016, r_out, 0.012, segments=8)


BUILT_SOURCE = ("plate", "cup", "fork", "spoon", "domino", "peg", "ring0")
"""what source="built" draws from, in order"""

BUILT: dict[str, Callable[[], list[trimesh.Trimesh]]] = {
    "plate": _plate, "cup": _cup, "fork": _fork, "spoon": _spoon, "peg": _peg, "domino": _domino,
    **{f"ring{i}": _ring_of(0.04 - 0.004 * i) for i in range(6)},
}
AXIAL = {"plate", "cup", "peg", "soccerball", *(f"ring{i}" for i in range(6))}
"""objects that look the same turned about their vertical axis: goals compare only their tilt"""


# -- loaded meshes -------------------------------------------------------------------------------

def _load(name: str) -> tuple[trimesh.Trimesh, float]:
    """A named or random pybullet_data mesh, upright and centred, and the size to scale it to."""
    root = pybullet_data_dir()
    if name.startswith("random/"):
        idx = int(name.split("/", 1)[1])
        if not 0 <= idx < NUM_RANDOM:
            raise ValueError(f"random mesh index must be in 0..{NUM_RANDOM - 1}, got {idx}")
        path, turn, size = root / "random_urdfs" / f"{idx:03d}" / f"{idx:03d}.obj", 0.0, RANDOM_SIZE
    else:
        rel, turn, size = NAMED[name]
        path = root / rel
    mesh = trimesh.load(path, force="mesh", process=True)
    if turn:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(turn, [1, 0, 0]))
    return mesh, size


def _reduce(points: np.ndarray, limit: int = MAX_HULL_VERTICES) -> trimesh.Trimesh:
    """The convex hull of points, with at most `limit` vertices (farthest-point subsampling)."""
    hull = trimesh.convex.convex_hull(points)
    v = np.asarray(hull.vertices)
    if len(v) <= limit:
        return hull
    keep = [int(np.argmax(np.linalg.norm(v - v.mean(0), axis=1)))]
    dist = np.linalg.norm(v - v[keep[0]], axis=1)
    while len(keep) < limit:
        keep.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(v - v[keep[-1]], axis=1))
    return trimesh.convex.convex_hull(v[keep])


def _decompose(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """coacd's convex parts (vertex arrays) of a unit-scaled mesh, cached on disk by the mesh's content."""
    import coacd

    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    digest.update(repr(sorted(COACD_PARAMS.items())).encode())
    path = cache_dir() / f"{digest.hexdigest()[:24]}.npz"
    if path.is_file():
        with np.load(path) as data:
            return [data[f"p{i}"] for i in range(len(data.files))]
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), **COACD_PARAMS)
    verts = [np.asarray(p[0], dtype=np.float64) for p in parts]
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as f:
        np.savez(f, **{f"p{i}": v for i, v in enumerate(verts)})
    return verts


def _principal_frame(tensor: np.ndarray) -> np.ndarray:
    """Rotation (columns: body axes) diagonalising an inertia tensor: x the axis of least inertia, z of most
    (a random object then rests on its flattest side)."""
    _, vecs = np.linalg.eigh(tensor)
    if np.linalg.det(vecs) < 0:
        vecs[:, 2] *= -1
    return vecs


def _mass_properties(parts: list[trimesh.Trimesh], density: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and inertia tensor (about the COM) of a union of disjoint convex solids."""
    mass = sum(p.volume for p in parts) * density
    com = sum(p.volume * p.center_mass for p in parts) * density / mass
    tensor = np.zeros((3, 3))
    for p in parts:
        m = p.volume * density
        d = p.center_mass - com
        tensor += p.moment_inertia * density + m * (d @ d * np.eye(3) - np.outer(d, d))
    return float(mass), com, tensor


def _frozen(a: np.ndarray, dtype: type) -> np.ndarray:
    out = np.ascontiguousarray(a, dtype=dtype)
    out.setflags(write=False)
    return out


def mesh_object(name: str, *, rgba: tuple[float, float, float, float] = PALETTE[0], size: float | None = None,
                density: float = DENSITY, friction: float = 1.0, convex: str = "auto",
                label: str | None = None) -> ObjectSpec:
    """One mesh object as an ObjectSpec: a built (BUILT), named (NAMED) or random ('random/NNN') mesh.

    size: the largest extent in metres (built objects keep their own size unless given);
    convex: 'coacd' (decomposed, cached), 'hull' (one convex hull) or 'auto' (coacd when installed).
    """
    if convex not in ("auto", "coacd", "hull"):
        raise ValueError(f"convex must be 'auto', 'coacd' or 'hull', got {convex!r}")
    if density <= 0:
        raise ValueError(f"density must be positive, got {density}")
    if name in BUILT:
        parts = BUILT[name]()
        visual = trimesh.util.concatenate(parts)
        if size is not None:
            s = size / visual.extents.max()
            parts = [p.copy().apply_scale(s) for p in parts]
            visual = trimesh.util.concatenate(parts)
        points = [np.asarray(p.vertices) for p in parts]
    elif name in NAMED or name.startswith("random/"):
        visual, default = _load(name)
        visual.apply_translation(-visual.bounds.mean(0))
        visual.apply_scale((size or default) / visual.extents.max())
        use_coacd = convex == "coacd" or (convex == "auto" and coacd_available())
        if convex == "coacd" and not coacd_available():
            raise ValueError("convex='coacd' needs the package coacd (pip install coacd)")
        if use_coacd:
            unit = visual.copy()
            unit.apply_scale(1.0 / unit.extents.max())
            scale = visual.extents.max()
            points = [v * scale for v in _decompose(unit)]
        else:
            points = [np.asarray(visual.vertices)]
    else:
        known = ", ".join([*BUILT, *NAMED, "random/NNN"])
        raise ValueError(f"unknown mesh object {name!r}; known: {known}")
    parts = [_reduce(v) for v in points]  # each part's convex hull, at most MAX_HULL_VERTICES
    mass, com, tensor = _mass_properties(parts, density)
    # Random objects turn to their principal axes; built and named ones keep their own upright axes (built
    # ones are symmetric, so those are principal; for named ones the small products of inertia are dropped).
    rot = _principal_frame(tensor) if name.startswith("random/") else np.eye(3)
    inertia = np.diag(rot.T @ tensor @ rot)

    def to_body(v: np.ndarray) -> np.ndarray:
        return (np.asarray(v) - com) @ rot

    part_verts = [to_body(p.vertices) for p in parts]
    hull_pts = np.concatenate(part_verts)
    lo, hi = hull_pts.min(0), hull_pts.max(0)
    half = np.maximum(np.abs(lo), np.abs(hi))
    vis_v = to_body(visual.vertices)
    digest = hashlib.sha256()
    for arr in (vis_v, np.asarray(visual.faces), *part_verts):
        digest.update(np.ascontiguousarray(arr).tobytes())
    mesh = MeshSpec(
        key=f"{name}-{digest.hexdigest()[:16]}",
        vertices=_frozen(vis_v, np.float64),
        faces=_frozen(visual.faces, np.int32),
        parts=tuple(_frozen(v, np.float64) for v in part_verts),
        part_faces=tuple(_frozen(p.faces, np.int32) for p in parts),
        inertia=(float(inertia[0]), float(inertia[1]), float(inertia[2])),
    )
    return ObjectSpec(
        name=label or name.replace("/", ""),
        half_size=(float(half[0]), float(half[1]), float(-lo[2])),
        rgba=rgba, mass=mass, friction=friction, mesh=mesh,
        symmetry="axial" if name in AXIAL else "none",
    )


def random_names(num_objects: int, seed: int) -> list[str]:
    """`num_objects` distinct random pybullet_data objects drawn by seed."""
    rng = np.random.default_rng(seed)
    return [f"random/{i:03d}" for i in rng.permutation(NUM_RANDOM)[:num_objects]]
