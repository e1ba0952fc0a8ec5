"""Batched torch quaternions (w, x, y, z): products, rotation of vectors, matrices and back.

One set for the whole package: the backends (angular velocities, TCP orientation), the robot
and the game's rotation distances all use these.
"""

from __future__ import annotations

import functools

import torch

_PRODUCT_TERMS = (((0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, -1)),
                  ((0, 1, 1), (1, 0, 1), (2, 3, 1), (3, 2, -1)),
                  ((0, 2, 1), (1, 3, -1), (2, 0, 1), (3, 1, 1)),
                  ((0, 3, 1), (1, 2, 1), (2, 1, -1), (3, 0, 1)))
"""the Hamilton product's terms: component k of a * b sums sign * a_i * b_j over its four (i, j, sign)"""


@functools.cache
def _product_terms(conj_a: bool, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each term's a_i * b_j lies in the flattened outer product (4, 4), and its sign (conj_a: a's vector
    part negated), made once per device and dtype."""
    flat = torch.tensor([[4 * i + j for i, j, _ in terms] for terms in _PRODUCT_TERMS], device=device)
    sign = torch.tensor([[s * (-1 if conj_a and i else 1) for i, _, s in terms] for terms in _PRODUCT_TERMS],
                        dtype=dtype, device=device)
    return flat, sign


def quat_mul(a: torch.Tensor, b: torch.Tensor, conj_a: bool = False) -> torch.Tensor:
    """Hamilton product a * b (conj_a: a's conjugate * b) of quaternions (..., 4); broadcasts over leading axes.
    Four kernels from the outer product, where the sum written out component by component launches 29: the game
    takes several products a step (its rotation distances), and on a GPU each kernel costs about 3.6 us."""
    outer = (a.unsqueeze(-1) * b.unsqueeze(-2)).flatten(-2)
    flat, sign = _product_terms(conj_a, outer.dtype, outer.device)
    return (outer[..., flat] * sign).sum(-1)


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (the inverse of a unit quaternion) of (..., 4)."""
    return torch.cat([q[..., :1], -q[..., 1:]], -1)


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
