"""The mujoco backend's compiled loops: the fault screen against the same bounds in numpy, and the whole step
without numba."""

from __future__ import annotations

import json
import math
import subprocess
import sys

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


STEPS_SCRIPT = """
import sys
if sys.argv[1] == "without":
    sys.modules["numba"] = None  # import numba now fails, as on a machine without it
import json, torch, asp
sim = asp.make_backend("mujoco", asp.scene.blocks(num_objects=2), num_envs=3, seed=0)
gen = torch.Generator().manual_seed(0)
for _ in range(5):
    sim.step(torch.rand(3, 6, generator=gen) * 2 - 1)
print(json.dumps({"qpos": sim.get_state().arm_qpos.tolist(), "faults": sim.faults().tolist()}))
"""


def test_without_numba_the_same_steps_run_interpreted() -> None:
    """Where numba cannot be imported, the controller and the mujoco loops run as Python, to the same states."""
    runs = {}
    for mode in ("with", "without"):
        out = subprocess.run([sys.executable, "-c", STEPS_SCRIPT, mode], capture_output=True, text=True, check=True)
        runs[mode] = json.loads(out.stdout.strip().splitlines()[-1])
        assert ("numba is not installed" in out.stderr) == (mode == "without")
    assert runs["with"] == runs["without"]
