"""Quaternion helpers and the rotation distance of the success test (plain and over cube symmetries)."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from asp.game.rotations import CUBE_ROTATIONS, quat_angle, rotation_distance
from asp.quaternions import (
    matrix_to_quat,
    quat_conj,
    quat_from_axis_angle,
    quat_from_yaw,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
)

F64 = torch.float64
finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(finite, finite, finite, finite).filter(lambda q: sum(x * x for x in q) > 0.01)
angles = st.floats(0.0, math.pi, allow_nan=False)
axes = st.tuples(finite, finite, finite).filter(lambda a: sum(x * x for x in a) > 0.01)


def q(values: tuple[float, ...]) -> torch.Tensor:
    return quat_normalize(torch.tensor(values, dtype=F64))


def test_quat_mul_composes_rotations_and_broadcasts() -> None:
    """The product of the outer-product terms is the rotation of R(a) R(b), in both dtypes and under broadcasting;
    conj_a is the conjugate's product."""
    gen = torch.Generator().manual_seed(3)
    a, b = quat_normalize(torch.randn(2, 5, 1, 4, generator=gen, dtype=F64)).unbind(0)
    ab = quat_mul(CUBE_ROTATIONS, b)
    assert ab.shape == (5, 24, 4)
    assert torch.allclose(quat_to_matrix(ab), quat_to_matrix(CUBE_ROTATIONS) @ quat_to_matrix(b), atol=1e-12)
    assert torch.allclose(quat_mul(a, b, conj_a=True), quat_mul(quat_conj(a), b), atol=1e-15)
    assert torch.allclose(quat_to_matrix(quat_mul(a, b, conj_a=True)),
                          quat_to_matrix(a).transpose(-1, -2) @ quat_to_matrix(b), atol=1e-12)
    single = quat_mul(a.float(), b.float())
    assert single.dtype == torch.float32 and torch.allclose(single.double(), quat_mul(a, b), atol=1e-6)


def test_cube_rotations_are_24_distinct_proper_rotations() -> None:
    mats = quat_to_matrix(CUBE_ROTATIONS)
    assert CUBE_ROTATIONS.shape == (24, 4)
    assert torch.allclose(CUBE_ROTATIONS[0], torch.tensor([1.0, 0, 0, 0], dtype=F64))
    assert torch.allclose(torch.linalg.det(mats), torch.ones(24, dtype=F64))
    assert torch.allclose(mats.abs().sum(-1), torch.ones(24, 3, dtype=F64))
    flat = mats.round().reshape(24, 9)
    assert torch.unique(flat, dim=0).shape[0] == 24


@settings(max_examples=30, deadline=None)
@given(quats)
def test_every_cube_symmetry_is_at_zero_symmetric_distance(values: tuple[float, ...]) -> None:
    base = q(values).expand(24, 4)
    turned = quat_mul(base, CUBE_ROTATIONS)
    assert rotation_distance(base, turned, symmetric=True).max() < 1e-6
    plain = rotation_distance(base, turned)
    assert plain[0] < 1e-6 and plain[1:].min() > math.pi / 2 - 1e-6


@settings(max_examples=40, deadline=None)
@given(quats, quats, st.booleans())
def test_distance_is_symmetric_in_its_arguments_and_bounded(a: tuple, b: tuple, sym: bool) -> None:
    qa, qb = q(a), q(b)
    d_ab = rotation_distance(qa, qb, sym)
    assert torch.allclose(d_ab, rotation_distance(qb, qa, sym), atol=1e-6)
    assert torch.allclose(d_ab, rotation_distance(-qa, qb, sym), atol=1e-6), "q and -q are one rotation"
    # Over the cube's symmetries no rotation is farther than about 62.8 degrees from the nearest one.
    assert 0.0 <= float(d_ab) <= (1.0962 if sym else math.pi) + 1e-6
    if sym:
        assert float(d_ab) <= float(rotation_distance(qa, qb)) + 1e-9


@settings(max_examples=40, deadline=None)
@given(quats, axes, angles)
def test_distance_is_the_angle_turned(base: tuple, axis: tuple, angle: float) -> None:
    qa = q(base)
    turn = quat_from_axis_angle(torch.tensor(axis, dtype=F64), torch.tensor(angle, dtype=F64))
    assert abs(float(rotation_distance(qa, quat_mul(qa, turn))) - angle) < 1e-6
    assert abs(float(rotation_distance(qa, quat_mul(turn, qa))) - angle) < 1e-6


def test_symmetric_distance_of_known_yaws() -> None:
    zero = torch.tensor([1.0, 0, 0, 0], dtype=F64)
    for deg, plain, sym in ((10, 10, 10), (44, 44, 44), (60, 60, 30), (90, 90, 0), (135, 135, 45),
                            (180, 180, 0)):
        turned = quat_from_yaw(torch.tensor(math.radians(deg), dtype=F64))
        assert math.isclose(math.degrees(float(rotation_distance(zero, turned))), plain, abs_tol=1e-6), deg
        assert math.isclose(math.degrees(float(rotation_distance(zero, turned, True))), sym, abs_tol=1e-6), deg


def test_flip_onto_a_side_face_is_a_quarter_turn_without_symmetry_only() -> None:
    zero = torch.tensor([1.0, 0, 0, 0], dtype=F64)
    flip = quat_from_axis_angle(torch.tensor([1.0, 0, 0], dtype=F64), torch.tensor(math.pi / 2, dtype=F64))
    assert math.isclose(float(rotation_distance(zero, flip)), math.pi / 2, abs_tol=1e-9)
    assert float(rotation_distance(zero, flip, True)) < 1e-9


@settings(max_examples=30, deadline=None)
@given(quats)
def test_matrix_round_trip_and_rotate(values: tuple[float, ...]) -> None:
    qa = q(values)
    back = matrix_to_quat(quat_to_matrix(qa))
    assert float(quat_angle(quat_mul(back, qa * torch.tensor([1.0, -1, -1, -1], dtype=F64)))) < 1e-6
    v = torch.tensor([0.3, -0.2, 0.9], dtype=F64)
    assert torch.allclose(quat_rotate(qa, v), quat_to_matrix(qa) @ v, atol=1e-9)


def test_matrix_to_quat_is_exact_at_half_turns() -> None:
    for axis in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 0]):
        turn = quat_from_axis_angle(torch.tensor(axis, dtype=F64), torch.tensor(math.pi, dtype=F64))
        back = matrix_to_quat(quat_to_matrix(turn))
        assert float(rotation_distance(turn, back)) < 1e-6, axis


def test_batched_shapes_broadcast() -> None:
    a = quat_from_yaw(torch.linspace(0, 3, 12, dtype=F64)).reshape(3, 4, 4)
    b = torch.tensor([1.0, 0, 0, 0], dtype=F64)
    assert rotation_distance(a, b).shape == (3, 4)
    assert rotation_distance(a, b, symmetric=True).shape == (3, 4)
