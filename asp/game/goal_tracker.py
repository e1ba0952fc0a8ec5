"""What the self-play game and the holdout game both keep per world: Bob's current goal, his progress on
it (objects at goal, timeout, return), the goal image, and the counters their metrics are read from."""

from __future__ import annotations

from collections.abc import Callable

import torch

from asp.backends.base import SimState
from asp.game.goals import GoalConfig, all_at_goal, objects_at_goal
from asp.game.rewards import bob_object_reward, bob_success_reward


class GoalTracker:
    """Bob's goal in each of N worlds and how far he is with it: scoring a step is the paper's Bob reward
    (+1/-1 per object entering/leaving its goal, +5 when all are in), identical in both games."""

    def __init__(self, num_envs: int, num_objects: int, goal: GoalConfig, steps_per_object: int,
                 device: torch.device, dtype: torch.dtype = torch.float32,
                 image_size: tuple[int, int] | None = None) -> None:
        """`steps_per_object`: Bob's timeout per unmasked object; `image_size`: (H, W) of a goal image, if any."""
        n, k = num_envs, num_objects
        self.goal = goal
        self.steps_per_object = steps_per_object
        self.pos = torch.zeros(n, k, 3, dtype=dtype, device=device)
        self.quat = torch.zeros(n, k, 4, dtype=dtype, device=device)
        self.quat[..., 0] = 1.0
        self.prev_at_goal = torch.zeros(n, k, dtype=torch.bool, device=device)
        self.timeout = torch.zeros(n, dtype=torch.long, device=device)
        self.ret = torch.zeros(n, dtype=torch.float32, device=device)
        """Bob's return on the current goal so far"""
        self.image = None if image_size is None else torch.zeros(n, *image_size, 3, dtype=torch.uint8, device=device)

    def timeout_of(self, obj_mask: torch.Tensor) -> torch.Tensor:
        """(...,) Bob's timeout for a goal in each world of these object masks (..., K): steps per object times its objects."""
        return obj_mask.sum(-1) * self.steps_per_object

    def at_goal(self, state: SimState) -> torch.Tensor:
        """(N, K) objects of `state` within the thresholds of their goal."""
        return objects_at_goal(state.obj_pos, state.obj_quat, self.pos, self.quat, state.obj_mask, self.goal)

    def set_where(self, mask: torch.Tensor, pos: torch.Tensor, quat: torch.Tensor) -> None:
        """New goals (N, K, .) in the worlds where `mask` (N,) is True."""
        m = mask.view(-1, 1, 1)
        self.pos = torch.where(m, pos.to(self.pos.dtype), self.pos)
        self.quat = torch.where(m, quat.to(self.quat.dtype), self.quat)

    def start_where(self, mask: torch.Tensor, state: SimState, at_goal: torch.Tensor | None = None) -> None:
        """Bob's turn on the current goal starts from `state` where `mask`: timeout, objects already in, return 0
        (`at_goal`: at_goal(state) where the caller tested it already)."""
        self.timeout = torch.where(mask, self.timeout_of(state.obj_mask), self.timeout)
        at_goal = self.at_goal(state) if at_goal is None else at_goal
        self.prev_at_goal = torch.where(mask.unsqueeze(-1), at_goal, self.prev_at_goal)
        self.ret = torch.where(mask, 0.0, self.ret)

    def score(self, state: SimState, acting: torch.Tensor, at_goal: torch.Tensor | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Bob's reward (N,) float and success (N,) bool for this step where `acting` (else 0 / False); `at_goal`:
        at_goal(state) where the caller tested it already."""
        mask = state.obj_mask
        at_goal = self.at_goal(state) if at_goal is None else at_goal
        success = all_at_goal(at_goal, mask) & acting
        r = bob_object_reward(at_goal, self.prev_at_goal, mask) + bob_success_reward(success)
        reward = torch.where(acting, r.float(), 0.0)
        self.prev_at_goal = torch.where(acting.unsqueeze(-1), at_goal, self.prev_at_goal)
        self.ret += reward
        return reward, success


class Counters:
    """Named float64 counts summed on the device, read (and cleared) once per metrics() call."""

    def __init__(self, names: tuple[str, ...], device: torch.device) -> None:
        self.names = names
        self.values = torch.zeros(len(names), dtype=torch.float64, device=device)

    def add(self, *counts: torch.Tensor) -> None:
        """Add one count per name, in the order of `names` (tensors of any dtype, no device read)."""
        self.values += torch.stack(counts).to(torch.float64)

    def add_sums(self, sums: torch.Tensor) -> None:
        """Add the counts (len(names),) of one vector (any dtype): one kernel where add's stack takes one a count."""
        self.values += sums

    def take(self, reduce: Callable[[torch.Tensor], torch.Tensor] | None = None) -> dict[str, float]:
        """The counts since the last call (one device read), then zero; `reduce` sums them over processes."""
        values = self.values if reduce is None else reduce(self.values.clone())
        out = dict(zip(self.names, values.tolist(), strict=True))
        self.values.zero_()
        return out
