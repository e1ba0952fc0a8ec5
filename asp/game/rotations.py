"""The rotation distances of the success test, over the 24 cube symmetries where faces look alike.

`rotation_distance(..., symmetric=True)` is robogym's `mod90` distance: the smallest angle over
the 24 proper rotations of a cube, so a block whose faces look alike matches a goal turned by
any multiple of 90 degrees about its axes.
"""

from __future__ import annotations

import functools
import itertools

import torch

from asp.quaternions import (
    matrix_to_quat,
    quat_canonical,
    quat_mul,
    quat_normalize,
    quat_to_matrix,
)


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


@functools.cache
def _cube_rotations(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """CUBE_ROTATIONS on a device, made once instead of copied at every step."""
    return CUBE_ROTATIONS.to(device, dtype)


def quat_angle(q: torch.Tensor) -> torch.Tensor:
    """Rotation angle in [0, pi] of unit quaternions (...): 2 acos|w|, computed stably by atan2."""
    return 2 * torch.atan2(q[..., 1:].norm(dim=-1), q[..., 0].abs())


def relative_rotation(q_a: torch.Tensor, q_b: torch.Tensor, symmetric: bool = False) -> torch.Tensor:
    """The smallest rotation r (w >= 0) in a's own frame with q_b = q_a' * r, (..., 4).

    q_a' is q_a itself, or with `symmetric` the cube symmetry of q_a (q_a * s) closest to q_b.
    """
    rel = quat_mul(q_a, q_b, conj_a=True)
    if symmetric:
        cands = quat_mul(_cube_rotations(rel.dtype, rel.device), rel.unsqueeze(-2), conj_a=True)
        best = cands[..., 0].abs().argmax(-1)
        rel = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    return quat_canonical(rel)


def rotation_distance(q_a: torch.Tensor, q_b: torch.Tensor, symmetric: bool = False) -> torch.Tensor:
    """Smallest rotation angle (...) in [0, pi] from q_a to q_b; `symmetric`: over the 24 cube turns."""
    return quat_angle(relative_rotation(quat_normalize(q_a), quat_normalize(q_b), symmetric))


def tilt_distance(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
    """Angle (...) in [0, pi] between the body z axes of q_a and q_b: the rotation distance of an object
    that looks alike turned about its own z axis (a plate, a cup, a ring)."""
    za = quat_to_matrix(quat_normalize(q_a))[..., :, 2]
    zb = quat_to_matrix(quat_normalize(q_b))[..., :, 2]
    return torch.atan2(torch.linalg.cross(za, zb).norm(dim=-1), (za * zb).sum(-1))
