"""The consistency suites' shared fixtures: each module names its scene (`spec`); the plan and every backend's
recording of it are made once per module."""

from __future__ import annotations

import pytest

from asp import consistency
from asp.scene import SceneSpec
from tests.consistency.recorder import Recorder, recorder


@pytest.fixture(scope="module")
def plan(spec: SceneSpec) -> consistency.Plan:
    return consistency.plan(spec)


@pytest.fixture(scope="module")
def recordings(spec: SceneSpec, plan: consistency.Plan) -> Recorder:
    """Each backend's run of the plan, recorded once per module (warp on CPU takes ~30 s)."""
    return recorder(spec, plan)
