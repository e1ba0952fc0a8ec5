"""numba's `njit` for the CPU's per-world loops (the controller, the mujoco step's, the action check), which then run
as machine code without the GIL.

Where numba is missing (a machine whose image lacks it) the same functions run interpreted: the same
numbers, many times slower, with a warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable
from typing import TypeVar

import numpy as np

try:
    import numba
    from numba.typed import List as TypedList
except ImportError:  # the fallback is exercised only where numba cannot be installed
    numba = None
    warnings.warn("numba is not installed: the CPU controller and checks run interpreted, many times slower",
                  stacklevel=1)

F = TypeVar("F", bound=Callable)


def njit(fn: F) -> F:
    """fn compiled on its first call (cached on disk) and releasing the GIL, or fn itself without numba."""
    return fn if numba is None else numba.njit(nogil=True, cache=True)(fn)


def array_list(arrays: Iterable[np.ndarray]) -> list:
    """The arrays as a list compiled functions take at no cost per call (numba's typed List; a list without it)."""
    arrays = list(arrays)
    return arrays if numba is None else TypedList(arrays)


@njit
def all_finite(x: np.ndarray) -> bool:
    """Whether no entry of the (N, K) array x is NaN or infinite, in one pass that stops at the first that is."""
    for i in range(x.shape[0]):
        for k in range(x.shape[1]):
            if not np.isfinite(x[i, k]):
                return False
    return True
