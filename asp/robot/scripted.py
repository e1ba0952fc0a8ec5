"""Scripted controllers (reach, grasp, lift, push) for tests, consistency checks and demos."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from asp.scene import SceneSpec


@dataclass(frozen=True)
class Waypoint:
    """Move the TCP target towards `goal` (N, 3) for `steps` steps at `speed` of the full step."""

    goal: torch.Tensor
    grip: float
    steps: int
    speed: float = 1.0


def reach_action(
    spec: SceneSpec, target_now: torch.Tensor, goal: torch.Tensor, grip: float = 0.0, speed: float = 1.0
) -> torch.Tensor:
    """(N, 6) float32 action moving the TCP target from target_now towards goal (N, 3)."""
    move = ((goal - target_now) / spec.control.pos_step).clamp(-speed, speed).float()
    out = torch.zeros(goal.shape[0], 6, dtype=torch.float32, device=goal.device)
    out[:, :3] = move
    out[:, 5] = grip
    return out


def waypoint_actions(spec: SceneSpec, start: torch.Tensor, waypoints: list[Waypoint]) -> list[torch.Tensor]:
    """Open-loop actions through the waypoints from the TCP target `start` (N, 3)."""
    target = start.clone().float()
    out = []
    for w in waypoints:
        for _ in range(w.steps):
            a = reach_action(spec, target, w.goal.float(), w.grip, w.speed)
            target = target + a[:, :3] * spec.control.pos_step
            out.append(a)
    return out


def pick_and_lift(
    spec: SceneSpec, start: torch.Tensor, obj_pos: torch.Tensor, lift: float = 0.15, hold_steps: int = 50
) -> list[torch.Tensor]:
    """Descend onto a block, close, lift by `lift` metres and hold for `hold_steps`."""
    above, up = obj_pos.clone(), obj_pos.clone()
    above[:, 2] += 0.1
    up[:, 2] += lift
    return waypoint_actions(spec, start, [
        Waypoint(above, -1.0, 12), Waypoint(obj_pos, -1.0, 12, 0.5), Waypoint(obj_pos, 1.0, 12),
        Waypoint(up, 1.0, 15, 0.5), Waypoint(up, 1.0, hold_steps),
    ])


def push(
    spec: SceneSpec, start: torch.Tensor, obj_pos: torch.Tensor, direction: torch.Tensor, distance: float,
    gap: float = 0.03, speed: float = 0.25, hold_steps: int = 15,
) -> list[torch.Tensor]:
    """Lower the closed gripper `gap` metres behind a block and push it `distance` metres along `direction`.

    `speed` scales the TCP step while pushing: a cube pushed on a full face is close to tipping, so
    a slow, short approach keeps the outcome from hanging on the impact.
    """
    d = direction.float() / direction.float().norm(dim=-1, keepdim=True)
    behind = obj_pos.float() - d * (spec.objects[0].half_size[0] + gap)
    behind[:, 2] = obj_pos[:, 2]
    above = behind.clone()
    above[:, 2] += 0.1
    travel = distance + gap - spec.gripper.finger_half[1]
    end = behind + d * travel
    push_steps = int(travel / (spec.control.pos_step * speed)) + 2
    return waypoint_actions(spec, start, [
        Waypoint(above, 1.0, 14), Waypoint(behind, 1.0, 12, 0.5), Waypoint(end, 1.0, push_steps, speed),
        Waypoint(end, 1.0, hold_steps),
    ])
