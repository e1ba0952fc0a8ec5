"""The mujoco backend's two forms of one check: a few worlds tested as floats, more as whole numpy batches."""

from __future__ import annotations

import math

import pytest

import asp
from asp.backends.base import MAX_SPEED, SCALAR_MAX, WORLD_EXTENT

SPEC = asp.scene.blocks(num_objects=2)
N = SCALAR_MAX + 2
"""worlds enough for the numpy form"""


def breaks(sim, env: int, kind: str) -> None:
    """Put one world's qpos or qvel past one of _plainly_sound's bounds (or just inside them for 'none')."""
    q, v = sim._qpos[env], sim._qvel[env]
    if kind == "none":
        v[0] = 0.49 * MAX_SPEED
    elif kind == "fast":
        v[1] = -0.51 * MAX_SPEED
    elif kind == "nan_qpos":
        q[2] = math.nan
    elif kind == "inf_qvel":
        v[3] = math.inf
    elif kind == "far":
        q[sim._obj_pos_list[4]] = -1.01 * WORLD_EXTENT
    else:
        q[sim._obj_quat_list[1]] = 0.0


@pytest.mark.parametrize("kind", ["none", "fast", "nan_qpos", "inf_qvel", "far", "zero_quat"])
def test_float_and_numpy_soundness_bounds_agree(kind: str) -> None:
    sim = asp.make_backend("mujoco", SPEC, num_envs=N)
    assert sim._plainly_sound()
    breaks(sim, 3, kind)
    whole = sim._plainly_sound()
    per_world = [sim._world_sound(q.tolist(), v.tolist()) for q, v in zip(sim._qpos, sim._qvel, strict=True)]
    assert whole == all(per_world) == (kind == "none")
    assert per_world.count(False) == (kind != "none") and per_world[3] == (kind == "none")
