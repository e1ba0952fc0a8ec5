"""The gripper PID law, shared by every backend and evaluated at every physics substep.

It is the law of MuJoCo's native `pid` actuator (input "pos", actearly), which the mujoco backend
runs inside mj_step: the warp kernel and the bullet loop compute the same terms. On the MuJoCo
engines the damping term -kd * qd is an actuator bias that implicitfast integrates implicitly;
bullet applies it explicitly, as an ordinary force.
"""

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


def _held(err: Array, integral: Array, limit: float) -> Array:
    """1 where the integral is at or past its limit and the error pushes it further out, else 0."""
    if isinstance(err, float):
        return float((integral >= limit and err > 0) or (integral <= -limit and err < 0))
    out = ((integral >= limit) & (err > 0)) | ((integral <= -limit) & (err < 0))
    return out.to(err.dtype) if isinstance(out, torch.Tensor) else out.astype(float)


def integrate_error(err: Array, integral: Array, dt: float, g: GripperSpec) -> Array:
    """The next error integral: MuJoCo's pid anti-windup stops accumulating beyond ±integral_limit.

    Not a clamp: the step that crosses the limit is kept whole, so the integral may end up to
    one step (|err| * dt) past it, exactly as the native actuator's activation does.
    """
    return integral + dt * err * (1.0 - _held(err, integral, g.integral_limit))


def pid_force(
    q: Array, qd: Array, target: Array, integral: Array, dt: float, g: GripperSpec
) -> tuple[Array, Array]:
    """Finger forces (damping explicit) and the updated error integral, at the force limit.

    Derivative on the measurement (-kd * qd), so a target step gives no derivative kick; the
    integral term uses this substep's updated integral (the native actuator's actearly).
    Works on Python floats (bullet's per-world loop), numpy arrays and torch tensors alike.
    """
    err = target - q
    integral = integrate_error(err, integral, dt, g)
    return _clip(g.kp * err + g.ki * integral - g.kd * qd, g.force_limit), integral
