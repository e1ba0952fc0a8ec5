"""Backend-agnostic initial states; the sampler lives in base.py, beside the base class whose reset uses it."""

from __future__ import annotations

from asp.backends.base import initial_state

__all__ = ["initial_state"]
