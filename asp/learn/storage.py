"""Rollout storage for recurrent PPO (one role, fixed (T, N) layout with holes) and ABC demos.

The self-play game interleaves Alice's and Bob's turns per env, so at a given step an env is
either this role's turn (``mask`` True) or not (``mask`` False, a hole). Holes are handled
the same way everywhere:

- the networks hold the LSTM state of a hole unchanged (see ``asp.learn.networks``);
- GAE skips holes: each env's valid steps form one chain, the next valid step is the
  successor and the discount counts the role's own steps; a hole's reward and done are
  ignored (credit late rewards with ``credit_last_valid``);
- losses average over valid steps only.

Two flags per step, on purpose distinct: ``starts[t]`` is the reset flag that was passed to
``ActorCritic.act`` at step t (an episode ended before it), replayed verbatim for BPTT;
``dones[t]`` says the episode ended after step t, for GAE.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from asp.actions import ACTION_DIM
from asp.learn.losses import gae
from asp.learn.networks import AgentState, Obs


@dataclass
class Minibatch:
    """Whole sequences (T, n) of a subset of envs, with the LSTM state they started from."""

    env_ids: Tensor
    obs: Obs
    actions: Tensor
    logp: Tensor
    values: Tensor
    advantages: Tensor
    returns: Tensor
    starts: Tensor
    mask: Tensor
    initial_state: AgentState
    lstm_mask: Tensor | None = None
    """steps that advance the LSTM when replayed (None: every step, for sequences with no holes)"""


def obs_buffers(num_steps: int, num_envs: int, robot_dim: int, num_objects: int,
                 object_dim: int, device: torch.device) -> Obs:
    """Zeroed (T, N, ...) observation buffers of the layout every learner storage keeps."""
    return {
        "robot": torch.zeros(num_steps, num_envs, robot_dim, device=device),
        "objects": torch.zeros(num_steps, num_envs, num_objects, object_dim, device=device),
        "obj_mask": torch.zeros(num_steps, num_envs, num_objects, dtype=torch.bool, device=device),
    }


def _env_splits(num: int, num_minibatches: int, generator: torch.Generator | None,
                device: torch.device) -> list[Tensor]:
    if num_minibatches < 1:
        raise ValueError(f"num_minibatches must be >= 1, got {num_minibatches}")
    if num_minibatches > num:
        raise ValueError(f"cannot split {num} sequences into {num_minibatches} minibatches")
    perm = torch.randperm(num, generator=generator)
    return [chunk.to(device) for chunk in torch.tensor_split(perm, num_minibatches)]


class RolloutStorage:
    """One role's rollout: T steps of N envs, filled by ``add`` step by step."""

    def __init__(self, num_steps: int, num_envs: int, robot_dim: int, num_objects: int,
                 object_dim: int, action_dims: int = ACTION_DIM,
                 device: torch.device | str = "cpu") -> None:
        """Allocate buffers for a (num_steps, num_envs) rollout of the given observation dims."""
        self.num_steps = num_steps
        self.num_envs = num_envs
        self.device = torch.device(device)
        t, n, dev = num_steps, num_envs, self.device
        self.obs = obs_buffers(t, n, robot_dim, num_objects, object_dim, dev)
        self.actions = torch.zeros(t, n, action_dims, dtype=torch.long, device=dev)
        self.logp = torch.zeros(t, n, device=dev)
        self.values = torch.zeros(t, n, device=dev)
        self.rewards = torch.zeros(t, n, device=dev)
        self.dones = torch.zeros(t, n, dtype=torch.bool, device=dev)
        self.starts = torch.zeros(t, n, dtype=torch.bool, device=dev)
        self.mask = torch.zeros(t, n, dtype=torch.bool, device=dev)
        self.advantages = torch.zeros(t, n, device=dev)
        self.returns = torch.zeros(t, n, device=dev)
        self.initial_state: AgentState | None = None
        self.step = 0
        self.has_returns = False
        self.contiguous = False
        """each column is one role's own steps back to back: masked steps still advance the LSTM"""
        self._last_valid = torch.full((n,), -1, dtype=torch.long, device=dev)

    def start(self, initial_state: AgentState) -> None:
        """Begin a rollout from the agent's current LSTM state (before step 0's reset)."""
        if initial_state.pi_h.shape[0] != self.num_envs:
            raise ValueError(f"initial state has {initial_state.pi_h.shape[0]} rows, "
                             f"expected {self.num_envs}")
        self.initial_state = AgentState(*(x.to(self.device) for x in initial_state.clone()))
        self.step = 0
        self.has_returns = False
        self._last_valid.fill_(-1)

    @property
    def full(self) -> bool:
        """Whether all T steps have been added."""
        return self.step == self.num_steps

    def add(self, obs: Obs, actions: Tensor, logp: Tensor, values: Tensor, rewards: Tensor,
            dones: Tensor, starts: Tensor, mask: Tensor | None = None) -> None:
        """Record one step for all N envs; ``mask`` False marks envs not on this role's turn."""
        if self.initial_state is None:
            raise ValueError("call start(initial_state) before add()")
        if self.full:
            raise ValueError(f"storage is full ({self.num_steps} steps)")
        t = self.step
        for key, buf in self.obs.items():
            if obs[key].shape != buf.shape[1:]:
                raise ValueError(f"obs[{key!r}] shape {tuple(obs[key].shape)}, "
                                 f"expected {tuple(buf.shape[1:])}")
            buf[t] = obs[key]
        self.actions[t] = actions
        self.logp[t] = logp
        self.values[t] = values
        self.rewards[t] = rewards
        self.dones[t] = dones
        self.starts[t] = starts
        valid = torch.ones(self.num_envs, dtype=torch.bool, device=self.device) if mask is None \
            else mask.to(device=self.device, dtype=torch.bool)
        self.mask[t] = valid
        self._last_valid = torch.where(valid, torch.full_like(self._last_valid, t),
                                       self._last_valid)
        self.step += 1

    def credit_last_valid(self, rewards: Tensor, dones: Tensor | None = None) -> Tensor:
        """Add rewards (N,) (and OR dones) onto each env's latest valid step in this rollout.

        For outcomes that arrive while the role is not acting (Alice's reward once Bob has
        tried her goal). Returns a bool (N,) of the envs credited; an env with no valid step
        yet in this rollout is not, and its reward is dropped.
        """
        credited = self._last_valid >= 0
        env = torch.nonzero(credited).squeeze(-1)
        steps = self._last_valid[env]
        self.rewards[steps, env] += rewards.to(self.rewards.dtype)[env]
        if dones is not None:
            self.dones[steps, env] |= dones.to(torch.bool)[env]
        return credited

    def last_valid_values(self) -> Tensor:
        """Each env's value estimate at its latest valid step (0 if none): a fallback bootstrap."""
        steps = self._last_valid.clamp(min=0)
        vals = self.values.gather(0, steps.unsqueeze(0)).squeeze(0)
        return torch.where(self._last_valid >= 0, vals, torch.zeros_like(vals))

    def compute_returns(self, last_value: Tensor, gamma: float = 0.998,
                        lam: float = 0.95) -> None:
        """Fill advantages and returns by GAE over each env's valid steps (holes skipped).

        ``last_value`` (N,) bootstraps each env's chain after its last valid step; where the
        role is not acting at the end of the rollout a caller without a fresh observation may
        pass ``last_valid_values()`` instead.
        """
        if not self.full:
            raise ValueError(f"storage holds {self.step} of {self.num_steps} steps")
        self.advantages, self.returns = gae(self.rewards, self.values, self.dones,
                                            last_value.to(self.device), gamma, lam, self.mask)
        self.has_returns = True

    def minibatches(self, num_minibatches: int,
                    generator: torch.Generator | None = None) -> Iterator[Minibatch]:
        """Yield ``num_minibatches`` minibatches that split the envs; each env exactly once."""
        if not self.has_returns:
            raise ValueError("call compute_returns() before minibatches()")
        if self.initial_state is None:
            raise ValueError("call start(initial_state) before minibatches()")
        for env_ids in _env_splits(self.num_envs, num_minibatches, generator, self.device):
            yield Minibatch(
                env_ids=env_ids,
                obs={key: buf[:, env_ids] for key, buf in self.obs.items()},
                actions=self.actions[:, env_ids],
                logp=self.logp[:, env_ids],
                values=self.values[:, env_ids],
                advantages=self.advantages[:, env_ids],
                returns=self.returns[:, env_ids],
                starts=self.starts[:, env_ids],
                mask=self.mask[:, env_ids],
                initial_state=self.initial_state.index(env_ids),
                lstm_mask=None if self.contiguous else self.mask[:, env_ids],
            )


@dataclass
class DemoBatch:
    """Whole demonstrations (L, m) for the ABC loss; each starts from a fresh LSTM state."""

    demo_ids: Tensor
    obs: Obs
    actions: Tensor
    logp: Tensor
    starts: Tensor
    mask: Tensor


class DemoStorage:
    """Alice's relabelled trajectories (goal = her final state) as Bob sees them, padded (L, M).

    ``obs`` is in Bob's observation format, ``actions`` are Alice's, ``mask`` marks real
    (not padded) steps, and ``logp`` is Bob's behaviour policy's log-likelihood of the
    actions. ``logp`` may be left None: ``PPO.update`` then records it with the current
    parameters before the first gradient step, which is Bob's behaviour policy when the demos
    come from the rollout just collected.
    """

    def __init__(self, obs: Obs, actions: Tensor, mask: Tensor, logp: Tensor | None = None,
                 starts: Tensor | None = None) -> None:
        """Wrap padded demo tensors; ``starts`` defaults to a reset at step 0 of each demo."""
        length, num = mask.shape
        if actions.shape[:2] != (length, num) or obs["robot"].shape[:2] != (length, num):
            raise ValueError(f"demo tensors must share (L, M) = {(length, num)}")
        self.obs = obs
        self.actions = actions.to(torch.long)
        self.mask = mask.to(torch.bool)
        self.logp = logp
        if starts is None:
            starts = torch.zeros_like(self.mask)
            starts[0] = True
        self.starts = starts.to(torch.bool)

    @property
    def num_demos(self) -> int:
        """Number of demonstrations M."""
        return self.mask.shape[1]

    @classmethod
    def from_trajectories(cls, trajectories: Sequence[dict[str, Tensor]]) -> DemoStorage:
        """Pad a list of trajectories (keys robot, objects, obj_mask, actions, optional logp).

        Each trajectory has its own length L_i and object count K_i; steps are padded to the
        longest and objects to the most, padded objects masked out.
        """
        if not trajectories:
            raise ValueError("need at least one trajectory")
        length = max(tr["actions"].shape[0] for tr in trajectories)
        k = max(tr["objects"].shape[1] for tr in trajectories)
        first = trajectories[0]
        dev = first["actions"].device
        num = len(trajectories)
        obs = obs_buffers(length, num, first["robot"].shape[-1], k, first["objects"].shape[-1],
                           dev)
        actions = torch.zeros(length, num, first["actions"].shape[-1], dtype=torch.long,
                              device=dev)
        mask = torch.zeros(length, num, dtype=torch.bool, device=dev)
        with_logp = all("logp" in tr for tr in trajectories)
        logp = torch.zeros(length, num, device=dev) if with_logp else None
        for i, tr in enumerate(trajectories):
            n, ki = tr["actions"].shape[0], tr["objects"].shape[1]
            obs["robot"][:n, i] = tr["robot"]
            obs["objects"][:n, i, :ki] = tr["objects"]
            obs["obj_mask"][:n, i, :ki] = tr["obj_mask"]
            actions[:n, i] = tr["actions"]
            mask[:n, i] = True
            if logp is not None:
                logp[:n, i] = tr["logp"]
        return cls(obs, actions, mask, logp)

    def minibatches(self, num_minibatches: int,
                    generator: torch.Generator | None = None) -> Iterator[DemoBatch]:
        """Yield up to ``num_minibatches`` minibatches splitting the demos; each demo once."""
        if self.logp is None:
            raise ValueError("demo logp (Bob's behaviour log-likelihood) is not recorded")
        dev = self.mask.device
        for ids in _env_splits(self.num_demos, min(num_minibatches, self.num_demos), generator,
                               dev):
            yield DemoBatch(
                demo_ids=ids,
                obs={key: buf[:, ids] for key, buf in self.obs.items()},
                actions=self.actions[:, ids],
                logp=self.logp[:, ids],
                starts=self.starts[:, ids],
                mask=self.mask[:, ids],
            )
