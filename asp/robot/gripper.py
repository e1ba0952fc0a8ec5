"""The gripper PID law, shared by every backend and evaluated at every physics substep."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

from asp.scene import GripperSpec

Array = TypeVar("Array", float, np.ndarray, torch.Tensor)


def _clip(x: Array, limit: float) -> Array:
    if isinstance(x, float):
        return max(-limit, min(limit, x))
    if isinstance(x, torch.Tensor):
        return x.clamp(-limit, limit)
    return np.clip(x, -limit, limit)


def pid_force(
    q: Array, qd: Array, target: Array, integral: Array, dt: float, g: GripperSpec
) -> tuple[Array, Array]:
    """Finger forces and the updated error integral (anti-windup clamp, force limit).

    Derivative on the measurement (-kd * qd), so a target step gives no derivative kick.
    Works on Python floats (the CPU backends' per-world loops), numpy arrays and torch tensors alike.
    """
    err = target - q
    integral = _clip(integral + err * dt, g.integral_limit)
    force = _clip(g.kp * err + g.ki * integral - g.kd * qd, g.force_limit)
    return force, integral
