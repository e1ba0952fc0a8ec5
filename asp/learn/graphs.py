"""PPO's Adam steps as replays of CUDA graphs (PPOConfig.cuda_graphs): one launch a step instead of hundreds.

An Adam step of the state policy is bound by the host: the card was busy 16 of its 25-30 ms, the rest launching
some 3,900 small ops (docs/benchmarks.md, session 18). A graph replays the whole step (forward, losses, backward,
the norm's clip and Adam) from fixed input buffers. Its shapes must not change, so each minibatch is copied into
the buffers of its padded shape: its columns rounded up to at most 1/8 more, the extra ones a repeat of its first
with no step that trains; the LSTM runs a cell a step (run_lstm's CELLS) instead of packed segments. The first
steps of a new shape run eagerly (CUDA graphs want a warm-up), the next one captures it, and all later ones replay.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from asp.learn.networks import CELLS, AgentState
from asp.learn.storage import DemoBatch, Minibatch

WARMUP = 2
"""eager steps of a new shape before its capture"""

TRAINS = ("mask", "demo.mask")
"""the fields that say which steps train: False in the padding"""

Step = Callable[[Minibatch, "DemoBatch | None", float], Tensor]
"""one Adam step on a minibatch (and its demos, their loss scaled by the float), returning its metrics as one
vector"""


def padded_columns(n: int) -> int:
    """`n` rounded up to a multiple of 2^(bits - 4): at most 1/8 more, so that few shapes (graphs) ever occur."""
    unit = 1 << max(n.bit_length() - 4, 0)
    return -(-n // unit) * unit


def _padded_axes(name: str) -> tuple[int, ...]:
    """The axes a field is padded along: the columns of the (T, n, ...) sequences (T is the BPTT length, fixed), the
    rows of the LSTM states and demo memories (n, H), and both the steps and columns of the demos (L, m, ...)."""
    if name.startswith(("initial_state", "demo.memory")):
        return (0,)
    return (0, 1) if name.startswith("demo.") else (1,)


def _fields(mb: Minibatch, db: DemoBatch | None) -> dict[str, Tensor]:
    """The tensors an Adam step reads, by name (the plans and ids aside)."""
    out = {f"obs.{k}": v for k, v in mb.obs.items()}
    out.update({k: getattr(mb, k) for k in ("actions", "logp", "values", "advantages", "returns", "starts", "mask")})
    out.update({f"initial_state.{k}": v for k, v in mb.initial_state._asdict().items()})
    if db is not None:
        out.update({f"demo.obs.{k}": v for k, v in db.obs.items()})
        out.update({f"demo.{k}": getattr(db, k) for k in ("actions", "logp", "starts", "mask")})
        memory = db.memory if db.memory is not None else (torch.zeros(db.mask.shape[1], mb.initial_state.pi_h.shape[1],
                                                                       device=db.mask.device),) * 2
        out.update({"demo.memory.h": memory[0], "demo.memory.c": memory[1]})
    return out


@dataclasses.dataclass
class _Shape:
    """One padded shape's input buffers, the batches made of them, and its graph once captured."""

    buffers: dict[str, Tensor]
    mb: Minibatch
    db: DemoBatch | None
    eager_steps: int = 0
    graph: Any = None
    out: Tensor | None = None


def _batches(buf: dict[str, Tensor], with_demos: bool) -> tuple[Minibatch, DemoBatch | None]:
    """A Minibatch (and DemoBatch) whose tensors are the buffers: what the step reads, and the graph captures."""
    def group(prefix: str) -> dict[str, Tensor]:
        return {k.removeprefix(prefix): v for k, v in buf.items() if k.startswith(prefix)}

    mb = Minibatch(env_ids=torch.empty(0), obs=group("obs."), initial_state=AgentState(**group("initial_state.")),
                   plan=CELLS, **{k: buf[k] for k in ("actions", "logp", "values", "advantages", "returns", "starts",
                                                      "mask")})
    if not with_demos:
        return mb, None
    memory = group("demo.memory.")
    db = DemoBatch(demo_ids=torch.empty(0), obs=group("demo.obs."), memory=(memory["h"], memory["c"]), plan=CELLS,
                   **{k: buf[f"demo.{k}"] for k in ("actions", "logp", "starts", "mask")})
    return mb, db


class GraphedSteps:
    """Runs `step` on each minibatch from the buffers of its padded shape, as a CUDA graph's replay once captured
    (`capture` False: always eagerly, the same arithmetic, for the CPU's tests)."""

    def __init__(self, step: Step, capture: bool) -> None:
        self.step = step
        self.capture = capture
        self.shapes: dict[tuple, _Shape] = {}
        self.pool = torch.cuda.graph_pool_handle() if capture else None
        """one memory pool for all shapes' graphs: they never run at once, and nothing outlives a replay"""
        self.side = torch.cuda.Stream() if capture else None
        """where the steps run, eager, captured or replayed, ordered after the caller's stream and before its next
        work"""
        self.counts: collections.Counter[str] = collections.Counter()
        """Adam steps run eagerly, graphs captured, replays"""

    def clear(self) -> None:
        """Forget every graph (the optimizer's state tensors, which they update in place, were replaced); their pool
        goes with the last of them, so later graphs take a new one."""
        self.shapes.clear()
        if self.capture:
            self.pool = torch.cuda.graph_pool_handle()

    def __call__(self, mb: Minibatch, db: DemoBatch | None, abc_scale: float) -> Tensor:
        """The step's metrics vector for this minibatch: valid until the next call (a graph's output buffer)."""
        fields = _fields(mb, db)
        key = (abc_scale, *((k, v.dtype, *(padded_columns(s) if i in _padded_axes(k) else s
                                           for i, s in enumerate(v.shape))) for k, v in fields.items()))
        shape = self.shapes.get(key)
        if shape is None:
            buffers = {k: v.new_zeros(dims) for (k, _, *dims), v in zip(key[1:], fields.values(), strict=True)}
            shape = self.shapes[key] = _Shape(buffers, *_batches(buffers, db is not None))
        for k, v in fields.items():
            buf = shape.buffers[k]
            real = buf
            for axis in _padded_axes(k):
                real = real.narrow(axis, 0, v.shape[axis])
            real.copy_(v)
            for axis in _padded_axes(k):  # the padding: no step that trains, and else a copy of real values
                if buf.shape[axis] > v.shape[axis]:
                    pad = buf.narrow(axis, v.shape[axis], buf.shape[axis] - v.shape[axis])
                    pad.fill_(False) if k in TRAINS else pad.copy_(buf.narrow(axis, 0, 1).expand_as(pad))
        if not self.capture:
            self.counts["eager"] += 1
            return self.step(shape.mb, shape.db, abc_scale)
        self.side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(self.side):
            if shape.eager_steps < WARMUP:
                shape.eager_steps += 1
                self.counts["eager"] += 1
                out = self.step(shape.mb, shape.db, abc_scale)
            else:
                if shape.graph is None:  # not torch.cuda.graph's context: its gc, sync and emptied cache cost more
                    shape.graph = torch.cuda.CUDAGraph()
                    shape.graph.capture_begin(pool=self.pool, capture_error_mode="thread_local")
                    try:
                        shape.out = self.step(shape.mb, shape.db, abc_scale)
                    finally:
                        shape.graph.capture_end()
                    self.counts["captured"] += 1
                shape.graph.replay()
                self.counts["replayed"] += 1
                out = shape.out
        torch.cuda.current_stream().wait_stream(self.side)
        return out
