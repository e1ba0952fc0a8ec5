"""What PPO trains on: one role's rollout as whole sequences (written by `asp.learn.buffer.RoleBuffer`,
the one writing path) and ABC's demonstrations.

Each sequence holds one role's own steps back to back (the self-play game interleaves the roles per
env; the buffer packs them apart), so the LSTM replays every step; ``mask`` False marks steps that
do not train (not final yet, or trained by an earlier update), and losses average over the rest.
``starts[t]`` is the reset flag that was passed to ``ActorCritic.act`` at step t (an episode ended
before it), replayed verbatim for BPTT; the buffer's own ``dones`` (the turn ended after step t) has
served GAE by the time a storage exists.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor

from asp.learn.networks import STATE_KEYS, AgentState, LSTMPlan, LSTMState, Obs, lstm_plan, to_device
from asp.learn.vision import FRAME_SUFFIX, FUSED_EMBEDDING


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
    plan: LSTMPlan | None = None
    """the LSTM segments of its sequences (their steps all play: `starts` alone cuts them)"""


def obs_buffers(num_steps: int, num_envs: int, robot_dim: int, num_objects: int,
                 object_dim: int, device: torch.device, cameras: tuple[str, ...] = (),
                 image_size: tuple[int, int] = (64, 64)) -> Obs:
    """Zeroed (T, N, ...) observation buffers of the layout every learner storage keeps; each of `cameras`
    adds uint8 (T, N, H, W, 3) images of `image_size` (the hybrid policy's, kept as rendered)."""
    obs = {
        "robot": torch.zeros(num_steps, num_envs, robot_dim, device=device),
        "objects": torch.zeros(num_steps, num_envs, num_objects, object_dim, device=device),
        "obj_mask": torch.zeros(num_steps, num_envs, num_objects, dtype=torch.bool, device=device),
    }
    for camera in cameras:
        obs[camera] = torch.zeros(num_steps, num_envs, *image_size, 3, dtype=torch.uint8, device=device)
    return obs


def _state_rows(obs: Obs, ids: Tensor) -> Obs:
    """The state observations (T, n, ...) of sequences `ids`, without the camera images."""
    return {key: obs[key][:, ids] for key in STATE_KEYS}


def held_frames(turns: Tensor) -> tuple[Tensor, Tensor]:
    """For host turn ids (T, B) of a held camera's steps: the flat steps t * B + b (K,) where a column's image is
    new (its first step, or its turn changed), and each step's frame among those K (T, B)."""
    t_len, batch = turns.shape
    new = torch.ones_like(turns, dtype=torch.bool)
    new[1:] = turns[1:] != turns[:-1]
    flat = new.reshape(-1)
    rank = flat.long().cumsum(0) - 1
    steps = torch.arange(t_len).unsqueeze(1).expand(t_len, batch)
    last = torch.where(new, steps, 0).cummax(0).values  # each step's latest new image in its column
    return flat.nonzero().squeeze(1), rank[last * batch + torch.arange(batch)]


def _env_splits(num: int, num_minibatches: int, generator: torch.Generator | None,
                device: torch.device, shuffle: bool = True) -> Iterator[tuple[Tensor, Tensor]]:
    """The sequences' ids of each minibatch (shuffled by `generator`, else in order) on the host (its LSTM plan is
    made there) and on `device`."""
    if num_minibatches < 1:
        raise ValueError(f"num_minibatches must be >= 1, got {num_minibatches}")
    if num_minibatches > num:
        raise ValueError(f"cannot split {num} sequences into {num_minibatches} minibatches")
    order = torch.randperm(num, generator=generator) if shuffle else torch.arange(num)
    for ids in torch.tensor_split(order, num_minibatches):
        yield ids, to_device(ids, device)


def _embed_all(splits: Iterator[tuple[Tensor, Tensor]], batch_obs: Callable[[Tensor, Tensor], Obs],
               encode: Callable[[Obs], Tensor]) -> Tensor:
    """The fused camera embedding (T, N, F) of every sequence, encoded split by split in order."""
    return torch.cat([encode(batch_obs(host_ids, ids)) for host_ids, ids in splits], 1)


@dataclass
class RolloutStorage:
    """One role's steps for an update: (T, N) sequences of that role's own steps back to back (a RoleBuffer's
    BPTT chunks, so the LSTM replays every step), GAE's advantages and returns, and each sequence's initial
    LSTM state; `mask` marks the steps that train (final and not trained before)."""

    obs: Obs
    actions: Tensor
    logp: Tensor
    values: Tensor
    rewards: Tensor
    starts: Tensor
    mask: Tensor
    advantages: Tensor
    returns: Tensor
    initial_state: AgentState
    turns: Tensor | None = None
    """(T, N) the turn each step belongs to, where `held` cameras show one image a turn"""
    held: tuple[str, ...] = ()
    """cameras whose image is the same for all steps of a turn (Bob's goal): a minibatch carries each once"""

    @property
    def num_envs(self) -> int:
        """N, the number of sequences."""
        return self.mask.shape[1]

    def minibatches(self, num_minibatches: int, generator: torch.Generator | None = None,
                    embedded: Tensor | None = None, plans: bool = True) -> Iterator[Minibatch]:
        """Yield ``num_minibatches`` minibatches that split the sequences; each exactly once; each one's LSTM plan
        is made from the host copy of the resets, so that the Adam steps never wait for the device (`plans` False:
        none, for an LSTM run a cell a step). With `embedded` (``embed``'s), they carry its rows in place of the
        camera images."""
        dev = self.mask.device
        for host_ids, env_ids in _env_splits(self.num_envs, num_minibatches, generator, dev):
            obs = self._obs(host_ids, env_ids) if embedded is None else \
                {**_state_rows(self.obs, env_ids), FUSED_EMBEDDING: embedded[:, env_ids]}
            yield Minibatch(
                env_ids=env_ids,
                obs=obs,
                actions=self.actions[:, env_ids],
                logp=self.logp[:, env_ids],
                values=self.values[:, env_ids],
                advantages=self.advantages[:, env_ids],
                returns=self.returns[:, env_ids],
                starts=self.starts[:, env_ids],
                mask=self.mask[:, env_ids],
                initial_state=self.initial_state.index(env_ids),
                plan=lstm_plan(self.host_starts[:, host_ids], device=dev) if plans else None,
            )

    def embed(self, encode: Callable[[Obs], Tensor], parts: int) -> Tensor:
        """The fused camera embedding (T, N, F) of every step, `encode`d in `parts` env splits as minibatches carry
        the images (a held camera's frames once each)."""
        return _embed_all(_env_splits(self.num_envs, parts, None, self.mask.device, shuffle=False), self._obs, encode)

    def _obs(self, host_ids: Tensor, env_ids: Tensor) -> Obs:
        """The observations (T, n, ...) of sequences `env_ids`, each held camera as its distinct frames."""
        obs = {key: buf[:, env_ids] for key, buf in self.obs.items() if key not in self.held}
        if self.held:
            sel, frame = held_frames(self.host_turns[:, host_ids])
            dev = self.mask.device
            rows, cols = to_device(torch.stack([sel // len(host_ids), sel % len(host_ids)]), dev)
            frame = to_device(frame, dev)
            for key in self.held:
                obs[key], obs[key + FRAME_SUFFIX] = self.obs[key][rows, env_ids[cols]], frame
        return obs

    @cached_property
    def host_starts(self) -> Tensor:
        """`starts` on the host, read once for all the update's epochs (a storage is not written after it is made)."""
        return self.starts.cpu()

    @cached_property
    def host_turns(self) -> Tensor:
        """`turns` on the host, read once for all the update's epochs."""
        return self.turns.cpu()


@dataclass
class DemoBatch:
    """Whole demonstrations (L, m) for the ABC loss, each from its policy memory (fresh where None)."""

    demo_ids: Tensor
    obs: Obs
    actions: Tensor
    logp: Tensor
    starts: Tensor
    mask: Tensor
    memory: LSTMState | None = None
    plan: LSTMPlan | None = None
    """the LSTM segments of its demonstrations"""


class DemoStorage:
    """Alice's relabelled trajectories (goal = her final state) as Bob sees them, padded (L, M).

    ``obs`` is in Bob's observation format, ``actions`` are Alice's, ``mask`` marks real
    (not padded) steps, and ``logp`` is Bob's behaviour policy's log-likelihood of the
    actions. ``logp`` may be left None: ``PPO.update`` then records it with the current
    parameters before the first gradient step, which is Bob's behaviour policy when the demos
    come from the rollout just collected. ``memory`` is the policy LSTM state (h, c), each
    (M, H), each demo starts from (None: a fresh one). ``held`` names cameras whose image is one a demo
    (its goal), as at its first step: a minibatch carries each once.
    """

    def __init__(self, obs: Obs, actions: Tensor, mask: Tensor, logp: Tensor | None = None,
                 starts: Tensor | None = None, memory: LSTMState | None = None, held: tuple[str, ...] = ()) -> None:
        """Wrap padded demo tensors; ``starts`` defaults to a reset at step 0 of each demo without ``memory``."""
        length, num = mask.shape
        if actions.shape[:2] != (length, num) or obs["robot"].shape[:2] != (length, num):
            raise ValueError(f"demo tensors must share (L, M) = {(length, num)}")
        self.obs = obs
        self.held = tuple(held)
        self.actions = actions.to(torch.long)
        self.mask = mask.to(torch.bool)
        self.logp = logp
        if memory is not None and any(m.shape[0] != num for m in memory):
            raise ValueError(f"demo memory must have {num} rows, got {[tuple(m.shape) for m in memory]}")
        self.memory = memory
        if starts is None:
            starts = torch.zeros_like(self.mask)
            starts[0] = memory is None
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

    def minibatches(self, num_minibatches: int, generator: torch.Generator | None = None,
                    embedded: Tensor | None = None, plans: bool = True) -> Iterator[DemoBatch]:
        """Yield up to ``num_minibatches`` minibatches splitting the demos; each demo once; with `embedded`
        (``embed``'s), its rows in place of the camera images; `plans` False: without their LSTM plans."""
        if self.logp is None:
            raise ValueError("demo logp (Bob's behaviour log-likelihood) is not recorded")
        dev = self.mask.device
        starts, mask = self.host_starts_mask if plans else (None, None)
        for host_ids, ids in _env_splits(self.num_demos, min(num_minibatches, self.num_demos), generator, dev):
            obs = self._obs(host_ids, ids) if embedded is None else \
                {**_state_rows(self.obs, ids), FUSED_EMBEDDING: embedded[:, ids]}
            yield DemoBatch(
                demo_ids=ids,
                obs=obs,
                actions=self.actions[:, ids],
                logp=self.logp[:, ids],
                starts=self.starts[:, ids],
                mask=self.mask[:, ids],
                memory=None if self.memory is None else (self.memory[0][ids], self.memory[1][ids]),
                plan=lstm_plan(starts[:, host_ids], mask[:, host_ids], dev) if plans else None,
            )

    def embed(self, encode: Callable[[Obs], Tensor], parts: int) -> Tensor:
        """The fused camera embedding (L, M, F) of every demo step, `encode`d in `parts` demo splits."""
        splits = _env_splits(self.num_demos, min(parts, self.num_demos), None, self.mask.device, shuffle=False)
        return _embed_all(splits, self._obs, encode)

    def _obs(self, host_ids: Tensor, ids: Tensor) -> Obs:
        """The observations (L, m, ...) of demos `ids`, each held camera as one frame a demo."""
        obs = {key: buf[:, ids] for key, buf in self.obs.items() if key not in self.held}
        if self.held:
            frame = to_device(torch.arange(len(host_ids)).repeat(self.mask.shape[0], 1), self.mask.device)
            for key in self.held:
                obs[key], obs[key + FRAME_SUFFIX] = self.obs[key][0, ids], frame
        return obs

    @cached_property
    def host_starts_mask(self) -> Tensor:
        """`starts` and `mask` (2, L, M) on the host, read once for all the update's epochs."""
        return torch.stack([self.starts, self.mask]).cpu()
