"""Mesh objects in PyBullet: the SceneSpec's convex parts as one compound of GEOM_MESH hulls.

PyBullet builds a compound of convex hulls only from files, so each part is written once as a
small .obj under the asp cache (named by the mesh's content key) and loaded with
createCollisionShapeArray (without collision frames: PyBullet 3.2.7 then loses the
collision). The body frame is the spec's (centre of mass, principal axes), so the
base pose PyBullet reports is the object pose the other engines report.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pybullet as pb

from asp.meshes import cache_dir
from asp.scene import MeshSpec, ObjectSpec


def _write_obj(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    """One Wavefront file (written to a temporary name, then moved, so readers never see half a file)."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def part_files(mesh: MeshSpec) -> list[str]:
    """Paths of the mesh's convex parts as .obj files, written the first time they are needed."""
    root = cache_dir().parent / "bullet" / mesh.key
    out = []
    for j, (verts, faces) in enumerate(zip(mesh.parts, mesh.part_faces, strict=True)):
        path = root / f"part{j}.obj"
        if not path.is_file():
            _write_obj(path, verts, faces)
        out.append(str(path))
    return out


def mesh_shapes(cid: int, obj: ObjectSpec) -> tuple[int, int]:
    """Collision (compound of convex hulls) and visual (the visual mesh) shapes of a mesh object."""
    mesh = obj.mesh
    if mesh is None:
        raise ValueError(f"object {obj.name} has no mesh")
    files = part_files(mesh)
    n = len(files)
    col = pb.createCollisionShapeArray(
        [pb.GEOM_MESH] * n, fileNames=files, meshScales=[[1.0, 1.0, 1.0]] * n, physicsClientId=cid,
    )
    vis = pb.createVisualShape(pb.GEOM_MESH, vertices=mesh.vertices.tolist(), indices=mesh.faces.ravel().tolist(),
                               rgbaColor=list(obj.rgba), physicsClientId=cid)
    if col < 0 or vis < 0:
        raise ValueError(f"PyBullet could not build the shapes of mesh object {obj.name}")
    return col, vis
