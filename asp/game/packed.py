"""SimState rows with their float fields side by side in one buffer: a row-wise `where` or gather over a snapshot is
then one kernel, not one a field (the game's snapshots and initial states; on a GPU each kernel costs the game's step
about 4 us at 4096 worlds, docs/benchmarks.md, session 34)."""

from __future__ import annotations

import dataclasses
import math
from functools import cached_property

import torch

from asp.backends.base import SimState


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each float field of a SimState lies along the buffer's last axis, and its shape a row."""

    floats: tuple[tuple[str, int, tuple[int, ...]], ...]
    """(name, offset, shape past the env axis) of each float field, in SimState's order"""
    others: tuple[str, ...]
    """the fields kept apart (not float: the object mask)"""

    @staticmethod
    def of(state: SimState) -> Layout:
        """The layout of `state`'s fields (N, ...)."""
        floats, others, offset = [], [], 0
        for f in dataclasses.fields(state):
            t = getattr(state, f.name)
            if t.is_floating_point():
                floats.append((f.name, offset, tuple(t.shape[1:])))
                offset += t[0].numel()
            else:
                others.append(f.name)
        return Layout(tuple(floats), tuple(others))


def _rows(mask: torch.Tensor, trailing: int) -> torch.Tensor:
    """`mask` (..., N) with `trailing` unit axes, to broadcast against rows (..., N, ...) of that many axes past N."""
    return mask.view(*mask.shape, *([1] * trailing))


class PackedState:
    """Rows of SimState: `values` (..., N, D) holds every float field, `others` the rest; `state` views them."""

    def __init__(self, values: torch.Tensor, others: dict[str, torch.Tensor], layout: Layout) -> None:
        self.values = values
        self.others = others
        self.layout = layout

    @staticmethod
    def pack(state: SimState, layout: Layout | None = None) -> PackedState:
        """`state`'s rows (N, ...): its float fields copied into one buffer (they share a dtype, as a backend's do),
        the others as they are."""
        layout = layout or Layout.of(state)
        n = state.num_envs
        values = torch.cat([getattr(state, name).reshape(n, -1) for name, _, _ in layout.floats], -1)
        return PackedState(values, {k: getattr(state, k) for k in layout.others}, layout)

    @cached_property
    def state(self) -> SimState:
        """The rows as a SimState whose fields are views of the buffers: in-place writes here show there."""
        lead = self.values.shape[:-1]
        views = {name: self.values[..., offset:offset + math.prod(shape)].view(*lead, *shape)
                 for name, offset, shape in self.layout.floats}
        return SimState(**views, **self.others)

    def __getitem__(self, i: int) -> PackedState:
        """The rows at index `i` of the leading axis (a view)."""
        return PackedState(self.values[i], {k: v[i] for k, v in self.others.items()}, self.layout)

    def repeat(self, copies: int) -> PackedState:
        """`copies` copies of these rows along a new leading axis."""
        return PackedState(self.values.expand(copies, *self.values.shape).clone(),
                           {k: v.expand(copies, *v.shape).clone() for k, v in self.others.items()}, self.layout)

    def index(self, rows: torch.Tensor) -> PackedState:
        """The rows `rows` (long) of the env axis, a copy."""
        return PackedState(self.values[rows], {k: v[rows] for k, v in self.others.items()}, self.layout)

    def index_copy_(self, rows: torch.Tensor, src: PackedState) -> None:
        """In place: rows `rows` take src's."""
        self.values.index_copy_(0, rows, src.values.to(self.values.dtype))
        for k, v in self.others.items():
            v.index_copy_(0, rows, src.others[k])

    def where_(self, mask: torch.Tensor, src: PackedState) -> None:
        """In place: the rows where `mask` (..., N) take src's (broadcast against these rows); no host read."""
        torch.where(_rows(mask, 1), src.values.to(self.values.dtype), self.values, out=self.values)
        for k, v in self.others.items():
            torch.where(_rows(mask, v.dim() - self.values.dim() + 1), src.others[k], v, out=v)

    @staticmethod
    def where(mask: torch.Tensor, a: PackedState, b: PackedState) -> PackedState:
        """Rows of a where `mask` (N,), of b elsewhere (b cast to a's dtype)."""
        past = a.values.dim() - 1
        return PackedState(torch.where(_rows(mask, 1), a.values, b.values.to(a.values.dtype)),
                           {k: torch.where(_rows(mask, v.dim() - past), v, b.others[k]) for k, v in a.others.items()},
                           a.layout)

