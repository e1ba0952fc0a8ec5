"""Atomic checkpoints (a crash mid-write never leaves a broken file) and configs read back from a run."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch

from asp.learn.config import TrainConfig
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPOConfig


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write `state` to a temporary file beside `path`, fsync it, then rename it over `path`."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: Path, device: torch.device | str = "cpu") -> dict[str, Any]:
    """Read a checkpoint onto `device`, with a clear error for a missing or foreign file."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"no checkpoint at {path}")
    state = torch.load(path, map_location=device, weights_only=False)
    if not isinstance(state, dict) or "ppo" not in state or "config" not in state:
        raise ValueError(f"{path} is not an asp training checkpoint")
    return state


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """A TrainConfig from its asdict() form (as in config.json and checkpoints)."""
    data = dict(data)
    data["ppo"] = PPOConfig(**data["ppo"])
    data["network"] = NetworkConfig(**data["network"])
    data["eval_holdouts"] = tuple(data["eval_holdouts"])
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{k: v for k, v in data.items() if k in known})
