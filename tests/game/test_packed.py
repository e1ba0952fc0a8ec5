"""PackedState: the game's snapshots and initial states as one float buffer, written row-wise as the fields would be."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from asp.backends.base import SimState, state_shapes
from asp.game.packed import Layout, PackedState


def random_state(n: int, k: int, dtype: torch.dtype, seed: int) -> SimState:
    gen = torch.Generator().manual_seed(seed)
    return SimState(**{name: torch.rand(shape, generator=gen) < 0.5 if name == "obj_mask"
                       else torch.randn(shape, generator=gen, dtype=dtype)
                       for name, shape in state_shapes(n, k).items()})


def assert_state(got: SimState, want: SimState) -> None:
    for f in dataclasses.fields(SimState):
        a, b = getattr(got, f.name), getattr(want, f.name)
        assert a.dtype == b.dtype and torch.equal(a, b), f.name


def test_the_views_hold_the_fields_and_write_through() -> None:
    state = random_state(5, 2, torch.float32, 0)
    packed = PackedState.pack(state)
    assert packed.values.shape == (5, sum(getattr(state, n)[0].numel() for n, _, _ in packed.layout.floats))
    assert packed.layout.others == ("obj_mask",)
    assert_state(packed.state, state)
    packed.state.gripper_target[3] = 7.0
    assert 7.0 in packed.values[3]


def test_where_writes_the_masked_rows_of_each_snapshot_as_a_where_a_field() -> None:
    """A (2, N) mask over two snapshots and an (N,) mask broadcast over both, against a field-by-field where."""
    first, src = random_state(6, 3, torch.float32, 1), random_state(6, 3, torch.float32, 2)
    layout = Layout.of(first)
    snaps = PackedState.pack(first, layout).repeat(2)
    alice, bob = snaps[0].state, snaps[1].state
    masks = torch.tensor([[True, False, True, False, False, True], [False, False, True, True, False, False]])
    snaps.where_(masks, PackedState.pack(src, layout))
    for view, mask in ((alice, masks[0]), (bob, masks[1])):
        assert_state(view, SimState(**{f.name: torch.where(mask.view(-1, *[1] * (getattr(first, f.name).dim() - 1)),
                                                           getattr(src, f.name), getattr(first, f.name))
                                       for f in dataclasses.fields(SimState)}))
    fresh = torch.tensor([True, True, False, False, False, False])
    snaps.where_(fresh, PackedState.pack(first, layout))
    assert torch.equal(alice.obj_pos[:2], first.obj_pos[:2]) and torch.equal(bob.obj_mask[:2], first.obj_mask[:2])
    assert torch.equal(bob.obj_pos[3], src.obj_pos[3])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_where_casts_the_other_rows_to_the_first_s_dtype(dtype: torch.dtype) -> None:
    """The game's turn change: snapshot rows (the backend's dtype) or float64 initial states, exactly as a cast of
    each field."""
    a, b = random_state(4, 1, dtype, 3), random_state(4, 1, torch.float64, 4)
    mask = torch.tensor([True, False, False, True])
    got = PackedState.where(mask, PackedState.pack(a), PackedState.pack(b)).state
    want = SimState(**{f.name: torch.where(mask.view(-1, *[1] * (getattr(a, f.name).dim() - 1)), getattr(a, f.name),
                                           getattr(b, f.name).to(getattr(a, f.name).dtype))
                       for f in dataclasses.fields(SimState)})
    assert_state(got, want)


def test_index_and_index_copy_move_whole_rows() -> None:
    state, rows = random_state(5, 2, torch.float64, 5), PackedState.pack(random_state(2, 2, torch.float64, 6))
    packed = PackedState.pack(state)
    packed.index_copy_(torch.tensor([4, 1]), rows)
    assert_state(packed.index(torch.tensor([4, 1])).state, rows.state)
    assert torch.equal(packed.state.arm_qpos[0], state.arm_qpos[0])
