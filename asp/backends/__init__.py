"""Backend registry: make_backend(name, ...) imports an engine only when it is asked for."""

from __future__ import annotations

import importlib
import importlib.util

import torch

from asp.backends.base import Backend, Contacts, SimState
from asp.scene import SceneSpec

BACKENDS: dict[str, tuple[str, str, str]] = {
    "mujoco": ("asp.backends.mujoco.backend", "MujocoBackend", "mujoco"),
    "warp": ("asp.backends.warp.backend", "WarpBackend", "mujoco_warp"),
    "bullet": ("asp.backends.bullet.backend", "BulletBackend", "pybullet"),
}
"""name -> (module, BackendBase subclass, the package it needs): a new engine is a folder and a line here
(docs/backends.md); the contract tests run on every entry"""

__all__ = ["BACKENDS", "Backend", "Contacts", "SimState", "available_backends", "make_backend", "resolve_device"]


def resolve_device(backend: str, device: str) -> str:
    """'auto' means the GPU for warp when there is one, else the CPU."""
    if device != "auto":
        return device
    return "cuda" if backend == "warp" and torch.cuda.is_available() else "cpu"


def available_backends() -> list[str]:
    """Backend names whose engine package is importable here."""
    return [n for n, (_, _, pkg) in BACKENDS.items() if importlib.util.find_spec(pkg) is not None]


def make_backend(
    name: str,
    spec: SceneSpec,
    num_envs: int = 1,
    device: str | torch.device = "cpu",
    seed: int = 0,
    **kwargs: object,
) -> Backend:
    """Build N worlds of `spec` on the named engine ('mujoco', 'warp' or 'bullet')."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; choose one of {sorted(BACKENDS)}")
    module, cls, pkg = BACKENDS[name]
    if importlib.util.find_spec(pkg) is None:
        raise ValueError(f"backend {name!r} needs the package {pkg!r}: pip install 'asp[{name}]'")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name == module:
            raise ValueError(f"backend {name!r} is not built yet") from e
        raise
    return getattr(mod, cls)(spec, num_envs=num_envs, device=device, seed=seed, **kwargs)
