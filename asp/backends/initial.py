"""Backend-agnostic initial states: the robot at home, objects placed apart on the table, at rest."""

from __future__ import annotations

import numpy as np
import torch

from asp.backends.base import SimState
from asp.objects import sample_placement
from asp.robot.controller import TCPController


def initial_state(controller: TCPController, rng: np.random.Generator, n: int) -> SimState:
    """n fresh float64 states: home pose, gripper open, objects resting apart, zero velocities."""
    spec = controller.spec
    k = spec.num_objects
    pos = np.zeros((n, k, 3))
    quat = np.zeros((n, k, 4))
    for i in range(n):
        xy, yaw = sample_placement(spec, rng)
        pos[i, :, :2] = xy
        pos[i, :, 2] = [spec.table.height + o.half_size[2] for o in spec.objects]
        quat[i, :, 0], quat[i, :, 3] = np.cos(yaw / 2), np.sin(yaw / 2)
    home = controller.home(n)
    dev = controller.device

    def zeros(*shape: int) -> torch.Tensor:
        return torch.zeros(*shape, dtype=torch.float64, device=dev)

    return SimState(
        arm_qpos=home.arm_target.double(),
        arm_qvel=zeros(n, 6),
        finger_qpos=zeros(n, 2),
        finger_qvel=zeros(n, 2),
        obj_pos=torch.from_numpy(pos).to(dev),
        obj_quat=torch.from_numpy(quat).to(dev),
        obj_linvel=zeros(n, k, 3),
        obj_angvel=zeros(n, k, 3),
        obj_mask=torch.ones(n, k, dtype=torch.bool, device=dev),
        tcp_target_pos=home.tcp_target_pos.double(),
        tcp_target_rot=home.tcp_target_rot.double(),
        gripper_target=home.gripper_target.double(),
        pid_integral=zeros(n, 2),
        arm_target=home.arm_target.double(),
    )
