"""The action space every layer shares: 6 relative controls in [-1, 1] (DESIGN.md's protocol), each chosen
by a policy head of 11 bins (the paper's); the one place these facts and the bin mapping are written."""

from __future__ import annotations

import torch
from torch import Tensor

ACTION_DIM = 6
"""TCP translation x y z, wrist yaw and pitch, gripper target"""
NUM_BINS = 11
"""bins per action dimension: bin i is the action -1 + 2 i / (NUM_BINS - 1)"""


def bins_to_actions(bins: Tensor) -> Tensor:
    """The protocol's float32 actions of bin indices (..., ACTION_DIM)."""
    return bins.to(torch.float32) * (2.0 / (NUM_BINS - 1)) - 1.0


def actions_to_bins(actions: Tensor) -> Tensor:
    """The nearest bin of each continuous action (clipped to [-1, 1]): how a scripted solver's actions
    become demonstrations a policy can clone."""
    idx = torch.round((actions.to(torch.float32) + 1.0) * ((NUM_BINS - 1) / 2.0))
    return idx.clamp(0, NUM_BINS - 1).to(torch.long)


def random_bins(shape: tuple[int, ...], generator: torch.Generator | None = None) -> Tensor:
    """Uniform bin indices (..., ACTION_DIM), what an untrained policy's heads emit."""
    return torch.randint(0, NUM_BINS, (*shape, ACTION_DIM), generator=generator)
