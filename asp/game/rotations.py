"""Batched quaternion helpers (w, x, y, z) and the rotation distances used by the success test.

`rotation_distance(..., symmetric=True)` is robogym's `mod90` distance: the smallest angle over
the 24 proper rotations of a cube, so a block whose faces look alike matches a goal turned by
any multiple of 90 degrees about its axes.
"""

from __future__ import annotations

import itertools

import torch


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of quaternions (..., 4); broadcasts over leading axes."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (the inverse of a unit quaternion) of (..., 4)."""
    return q * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype, device=q.device)


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4)."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def quat_canonical(q: torch.Tensor) -> torch.Tensor:
    """The representative with w >= 0 of each quaternion pair {q, -q} (same rotation)."""
    return torch.where(q[..., :1] < 0, -q, q)


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices of unit quaternions (..., 4)."""
    w, x, y, z = quat_normalize(q).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternions (w >= 0) of rotation matrices (..., 3, 3); exact also at 180 degrees.

    Shepperd's method: solve from the largest of w, x, y, z so no component is taken from a sign
    of a near-zero difference.
    """
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    cands = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2],
                         m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                         m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                         1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                         m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )
    diag = torch.stack([m00 + m11 + m22, m00, m11, m22], -1)
    best = diag.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    return quat_canonical(quat_normalize(q))


def quat_from_axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) rotating by `angle` (...) about `axis` (..., 3)."""
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    half = angle[..., None] / 2
    return torch.cat([torch.cos(half), axis * torch.sin(half)], -1)


def quat_from_yaw(yaw: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) of rotations by `yaw` (...) about the world z axis."""
    z = torch.zeros_like(yaw)
    return torch.stack([torch.cos(yaw / 2), z, z, torch.sin(yaw / 2)], -1)


def _cube_rotation_matrices() -> torch.Tensor:
    """The 24 signed permutation matrices with determinant +1, identity first."""
    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = torch.zeros(3, 3, dtype=torch.float64)
            for row, (col, s) in enumerate(zip(perm, signs, strict=True)):
                m[row, col] = s
            if torch.linalg.det(m) > 0:
                mats.append(m)
    return torch.stack(mats)


CUBE_ROTATIONS: torch.Tensor = matrix_to_quat(_cube_rotation_matrices())
"""float64 (24, 4): the proper rotations of a cube as unit quaternions (w >= 0), identity first."""


def quat_angle(q: torch.Tensor) -> torch.Tensor:
    """Rotation angle in [0, pi] of unit quaternions (...): 2 acos|w|, computed stably by atan2."""
    return 2 * torch.atan2(q[..., 1:].norm(dim=-1), q[..., 0].abs())


def relative_rotation(q_a: torch.Tensor, q_b: torch.Tensor, symmetric: bool = False) -> torch.Tensor:
    """The smallest rotation r (w >= 0) in a's own frame with q_b = q_a' * r, (..., 4).

    q_a' is q_a itself, or with `symmetric` the cube symmetry of q_a (q_a * s) closest to q_b.
    """
    rel = quat_mul(quat_conj(q_a), q_b)
    if symmetric:
        sym = CUBE_ROTATIONS.to(rel.device, rel.dtype)
        cands = quat_mul(quat_conj(sym), rel.unsqueeze(-2))
        best = cands[..., 0].abs().argmax(-1)
        rel = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    return quat_canonical(rel)


def rotation_distance(q_a: torch.Tensor, q_b: torch.Tensor, symmetric: bool = False) -> torch.Tensor:
    """Smallest rotation angle (...) in [0, pi] from q_a to q_b; `symmetric`: over the 24 cube turns."""
    return quat_angle(relative_rotation(quat_normalize(q_a), quat_normalize(q_b), symmetric))
