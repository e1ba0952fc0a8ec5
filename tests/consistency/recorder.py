"""Each backend's run of a consistency plan, recorded once per test module and shared by its tests."""

from __future__ import annotations

from collections.abc import Callable

from asp import consistency
from asp.scene import SceneSpec
from tests.conftest import skip_unless_backend

Recorder = Callable[[str], consistency.Recording]


def recorder(spec: SceneSpec, plan: consistency.Plan) -> Recorder:
    """get(backend): that backend's recording of `plan` on `spec` (skipped where its engine is missing)."""
    cache: dict[str, consistency.Recording] = {}

    def get(name: str) -> consistency.Recording:
        skip_unless_backend(name)
        if name not in cache:
            cache[name] = consistency.record(name, spec, plan)
        return cache[name]

    return get
