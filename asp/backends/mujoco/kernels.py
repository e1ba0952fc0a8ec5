"""Compiled loops over every world's MjData arrays (numba, GIL-free): the parts of a control step around mj_step.

Each takes a list of per-world views made once (`asp.jit.array_list`), so a step's reads and writes of
N worlds are one call, not N Python operations holding the GIL.
"""

from __future__ import annotations

import numpy as np

from asp.jit import njit


@njit
def gather_rows(arrays: list, out: np.ndarray) -> None:
    """out[i] = arrays[i] for every world: the stacked qpos or qvel, without a Python step a world."""
    for i in range(len(arrays)):
        out[i] = arrays[i]


@njit
def write_controls(arm: np.ndarray, grip: np.ndarray, arm_cols: np.ndarray, finger_cols: np.ndarray,
                   ctrls: list) -> None:
    """Each world's ctrl: its arm targets (N, 6) at arm_cols, its gripper target (N,) at every finger's column
    (float32 targets written exactly into float64)."""
    for i in range(len(ctrls)):
        ctrl = ctrls[i]
        for k in range(arm_cols.shape[0]):
            ctrl[arm_cols[k]] = arm[i, k]
        for k in range(finger_cols.shape[0]):
            ctrl[finger_cols[k]] = grip[i]


@njit
def take_all_warnings(counts: list, warned: np.ndarray) -> None:
    """warned[i] |= whether world i's MuJoCo warning counters moved since the last call, which are zeroed. MuJoCo
    answers a bad position, velocity or acceleration by resetting the world to the model's default
    pose and counting a warning: without this, that world teleports unseen."""
    for i in range(len(counts)):
        c = counts[i]
        for k in range(c.shape[0]):
            if c[k] != 0:
                warned[i] = True
                c[:] = 0
                break


@njit
def plainly_sound(qpos: list, qvel: list, pos_cols: np.ndarray, quat_cols: np.ndarray, speed: float, extent: float,
                  min_norm2: float) -> bool:
    """Whether every world's qpos is finite, every qvel component within +-speed, every object position component
    within +-extent and every object quaternion's squared norm at least min_norm2 (`quat_cols` (K, 4))."""
    for i in range(len(qpos)):
        q, v = qpos[i], qvel[i]
        for k in range(q.shape[0]):
            if not np.isfinite(q[k]):
                return False
        for k in range(v.shape[0]):
            if not -speed <= v[k] <= speed:  # NaN fails it too
                return False
        for k in range(pos_cols.shape[0]):
            if not -extent <= q[pos_cols[k]] <= extent:
                return False
        for k in range(quat_cols.shape[0]):
            norm2 = 0.0
            for c in range(4):
                norm2 += q[quat_cols[k, c]] * q[quat_cols[k, c]]
            if norm2 < min_norm2:
                return False
    return True
