"""Test-wide setup: headless rendering, one torch thread (2-core machines), backend parameters."""

from __future__ import annotations

import importlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

from asp.backends import BACKENDS, make_backend  # noqa: E402
from asp.scene import SceneSpec  # noqa: E402

torch.set_num_threads(1)

ALL_BACKENDS = list(BACKENDS)


def skip_unless_backend(name: str) -> None:
    """Skip when the backend's engine is not installed or the backend is not built yet."""
    module, _, pkg = BACKENDS[name]
    if importlib.util.find_spec(pkg) is None:
        pytest.skip(f"{name}: package {pkg} is not installed")
    try:
        found = importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        found = False
    if not found:
        pytest.skip(f"{name}: backend module {module} does not exist yet")


@pytest.fixture(params=ALL_BACKENDS)
def backend_name(request: pytest.FixtureRequest) -> str:
    """Each backend name in turn, skipped where its engine is missing."""
    skip_unless_backend(request.param)
    return request.param


def build(name: str, spec: SceneSpec, num_envs: int = 2, seed: int = 0):
    """A backend on the CPU (warp on its CPU device)."""
    return make_backend(name, spec, num_envs=num_envs, device="cpu", seed=seed)
