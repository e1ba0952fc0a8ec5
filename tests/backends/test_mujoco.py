"""The mujoco backend's compiled fault screen against the same bounds written in numpy, at a few worlds and more."""

from __future__ import annotations

import math

import numpy as np
import pytest

import asp
from asp.backends.base import MAX_SPEED, MIN_QUAT_NORM, WORLD_EXTENT

SPEC = asp.scene.blocks(num_objects=2)


def breaks(sim, env: int, kind: str) -> None:
    """Put one world's qpos or qvel past one of _plainly_sound's bounds (or just inside them for 'none')."""
    q, v = sim._qpos[env], sim._qvel[env]
    if kind == "none":
        v[0] = 0.49 * MAX_SPEED
    elif kind == "fast":
        v[1] = -0.51 * MAX_SPEED
    elif kind == "nan_qpos":
        q[2] = math.nan
    elif kind == "nan_qvel":
        v[3] = math.nan
    elif kind == "far":
        q[sim._obj_pos_cols.ravel()[4]] = -1.01 * WORLD_EXTENT
    else:
        q[sim._obj_quat_cols[1]] = 0.0


def numpy_sound(sim) -> list[bool]:
    """_plainly_sound's bounds world by world, in numpy."""
    qpos, qvel = np.stack(sim._qpos), np.stack(sim._qvel)
    quat = qpos[:, sim._obj_quat_cols]
    return list(np.isfinite(qpos).all(1) & (np.abs(qvel) <= MAX_SPEED / 2).all(1)
                & (np.abs(qpos[:, sim._obj_pos_cols.ravel()]) <= WORLD_EXTENT).all(1)
                & ((quat * quat).sum(-1) >= MIN_QUAT_NORM**2).all(1))


@pytest.mark.parametrize("num_envs", [1, 10])
@pytest.mark.parametrize("kind", ["none", "fast", "nan_qpos", "nan_qvel", "far", "zero_quat"])
def test_compiled_screen_keeps_the_numpy_bounds(kind: str, num_envs: int) -> None:
    sim = asp.make_backend("mujoco", SPEC, num_envs=num_envs)
    assert sim._plainly_sound() and all(numpy_sound(sim))
    env = num_envs // 2
    breaks(sim, env, kind)
    per_world = numpy_sound(sim)
    assert sim._plainly_sound() == all(per_world) == (kind == "none")
    assert per_world.count(False) == (kind != "none") and per_world[env] == (kind == "none")
    np.testing.assert_array_equal(sim._stacked()[0], np.stack(sim._qpos))
