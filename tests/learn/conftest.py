"""Shared fixtures for the learner tests: random observations and a tiny network config."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from asp.learn.networks import NetworkConfig, Obs


def _random_obs(lead: tuple[int, ...], seed: int = 0, robot_dim: int = 5, num_objects: int = 3,
                object_dim: int = 4) -> Obs:
    g = torch.Generator().manual_seed(seed)
    obj_mask = torch.rand(*lead, num_objects, generator=g) < 0.7
    obj_mask[..., 0] = True
    return {
        "robot": torch.randn(*lead, robot_dim, generator=g),
        "objects": torch.randn(*lead, num_objects, object_dim, generator=g),
        "obj_mask": obj_mask,
    }


@pytest.fixture
def make_obs() -> Callable[..., Obs]:
    """Factory make_obs(lead_shape, seed, robot_dim=5, num_objects=3, object_dim=4).

    Random features; some objects padded, object 0 always real.
    """
    return _random_obs


@pytest.fixture
def tiny() -> NetworkConfig:
    """A small network config so tests stay fast on two CPU cores."""
    return NetworkConfig(embed_size=16, encoder_layers=2, hidden_size=16, mlp_layers=1,
                         lstm_size=12)
