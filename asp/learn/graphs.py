"""PPO's Adam steps as replays of CUDA graphs (PPOConfig.cuda_graphs): one launch a step instead of hundreds.

An Adam step of the state policy is bound by the host: the card was busy 16 of its 25-30 ms, the rest launching
some 3,900 small ops (docs/benchmarks.md, session 18). A graph replays the whole step (forward, losses, backward,
the norm's clip and Adam) from fixed input buffers. Its shapes must not change, so each minibatch is copied into
the buffers of its padded shape: its columns rounded up to at most 1/8 more, the extra ones a repeat of its first
with no step that trains; the LSTM runs a cell a step (run_lstm's CELLS) instead of packed segments. The first
steps of a new shape run eagerly (CUDA graphs want a warm-up), the next one captures it, and all later ones replay.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from asp.learn.networks import CELLS, AgentState
from asp.learn.storage import DemoBatch, Minibatch

WARMUP = 2
"""eager steps of a new shape before its capture"""

Step = Callable[[Minibatch, "DemoBatch | None", float], Tensor]
"""one Adam step on a minibatch (and its demos, their loss scaled by the float), returning its metrics as one
vector"""


def padded_columns(n: int) -> int:
    """`n` rounded up to a multiple of 2^(bits - 4): at most 1/8 more, so that few shapes (graphs) ever occur."""
    unit = 1 << max(n.bit_length() - 4, 0)
    return -(-n // unit) * unit


def _column_axis(name: str) -> int:
    """The sequence fields are (T, n, ...); the LSTM states and demo memories (n, H)."""
    return 0 if name.startswith(("initial_state", "memory")) else 1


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


def _axis(name: str) -> int:
    return _column_axis(name.removeprefix("demo."))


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

    def clear(self) -> None:
        """Forget every graph (the optimizer's state tensors, which they update in place, were replaced)."""
        self.shapes.clear()

    def __call__(self, mb: Minibatch, db: DemoBatch | None, abc_scale: float) -> Tensor:
        """The step's metrics vector for this minibatch: valid until the next call (a graph's output buffer)."""
        fields = _fields(mb, db)
        n, m = mb.mask.shape[1], None if db is None else db.mask.shape[1]
        key = (abc_scale, *((k, v.dtype, *(padded_columns(s) if i == _axis(k) else s for i, s in enumerate(v.shape)))
                    for k, v in fields.items()))
        shape = self.shapes.get(key)
        if shape is None:
            buffers = {k: v.new_zeros(dims) for (k, _, *dims), v in zip(key[1:], fields.values(), strict=True)}
            shape = self.shapes[key] = _Shape(buffers, *_batches(buffers, db is not None))
        for k, v in fields.items():
            axis, cols = _axis(k), m if k.startswith("demo.") else n
            buf = shape.buffers[k]
            buf.narrow(axis, 0, cols).copy_(v)
            if buf.shape[axis] > cols:
                pad = buf.narrow(axis, cols, buf.shape[axis] - cols)
                pad.copy_(v.narrow(axis, 0, 1).expand_as(pad)) if k not in ("mask", "demo.mask") else pad.fill_(False)
        if not self.capture:
            return self.step(shape.mb, shape.db, abc_scale)
        if shape.eager_steps < WARMUP:
            shape.eager_steps += 1
            self.side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(self.side):
                out = self.step(shape.mb, shape.db, abc_scale)
            torch.cuda.current_stream().wait_stream(self.side)
            return out
        if shape.graph is None:
            shape.graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(shape.graph, pool=self.pool, capture_error_mode="thread_local"):
                shape.out = self.step(shape.mb, shape.db, abc_scale)
        shape.graph.replay()
        return shape.out
