"""torch.compile for the per-step tensor functions of the game and the controller on a GPU (numba's counterpart for
the CPU is asp.jit).

Each of these functions is a chain of dozens of small ops over N worlds, one kernel each: at 4096 worlds a kernel
costs the card about 2.4 us whatever it does (docs/benchmarks.md, session 32), so that a game step's thousand of them
weigh as much as a tenth of its physics. Compiled for fixed shapes they run as a few fused kernels. On a CPU they
stay as they are: the ops there cost what their arithmetic does, and compiling would only add start-up time.
ASP_FUSE=0 turns it off everywhere.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

import torch

F = TypeVar("F", bound=Callable)

BACKEND = "inductor"
"""torch.compile's backend (the tests trace with 'aot_eager', which checks that a function compiles as one graph
without generating code)"""


def fusing(device: torch.device | str) -> bool:
    """Whether per-step functions on `device` run compiled: on CUDA unless ASP_FUSE=0."""
    return torch.device(device).type == "cuda" and os.environ.get("ASP_FUSE", "1") != "0"


def fused(fn: F, device: torch.device | str) -> F:
    """fn compiled as one graph for the shapes it meets (each a graph of its own) where fusing(device), else fn."""
    if not fusing(device):
        return fn
    return torch.compile(fn, dynamic=False, fullgraph=True, backend=BACKEND)  # type: ignore[return-value]
