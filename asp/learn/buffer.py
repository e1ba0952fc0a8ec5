"""One role's experience, packed per env in that role's own time, turned into PPO storage per update.

Every env is in its own phase, and Alice's reward for a goal arrives only after Bob has tried
it, possibly many updates-worth of steps later. So each env's column holds only the steps that
role took, back to back: Alice's last step is always the last one written, whatever Bob did
since. A turn becomes trainable once its rewards are final (Bob: at his turn's end; Alice: when
her goal is resolved). Each update trains on the final, untrained steps; columns then shift
left by whole BPTT chunks so that unfinished turns wait for the next update with their LSTM
state intact. Turns are episodic for GAE (done at each turn's end), as in Algorithm 2, while the
LSTM memory runs on across the turns of an episode.

A camera that shows the same image for a whole turn (Bob's goal) can be kept once per turn instead of
once per step (`turn_cameras`): each env keeps the images of its last `turn_slots` turns in a ring, and
each step remembers its turn. A step whose turn has left the ring by the update (more than
`turn_slots` turns in one column, only possible with very short turns) does not train.
"""

from __future__ import annotations

import torch
from torch import Tensor

from asp.actions import ACTION_DIM
from asp.game.observations import Obs
from asp.learn.networks import AgentState
from asp.learn.storage import RolloutStorage, obs_buffers


class RoleBuffer:
    """Packed per-env columns of one role's steps, with LSTM states at BPTT chunk starts (and, for the hybrid
    policy, the uint8 camera images of every step, or of every turn for `turn_cameras`, on the worlds' device
    as rendered)."""

    def __init__(self, capacity: int, num_envs: int, robot_dim: int, num_objects: int, object_dim: int,
                 bptt: int, lstm_sizes: tuple[int, int], device: torch.device, cameras: tuple[str, ...] = (),
                 image_size: tuple[int, int] = (64, 64), turn_cameras: tuple[str, ...] = (),
                 turn_slots: int = 32) -> None:
        self.bptt = bptt
        self.cap = -(-capacity // bptt) * bptt
        self.num_envs = num_envs
        self.dims = (robot_dim, num_objects, object_dim)
        self.images = (tuple(cameras), tuple(image_size))
        self.device = device
        c, n, dev = self.cap, num_envs, device
        if not set(turn_cameras) <= set(cameras):
            raise ValueError(f"turn_cameras {turn_cameras} must be among the cameras {cameras}")
        if turn_cameras and turn_slots < 1:
            raise ValueError(f"turn_slots must be >= 1, got {turn_slots}")
        step_cameras = tuple(cam for cam in cameras if cam not in turn_cameras)
        self.obs: Obs = obs_buffers(c, n, robot_dim, num_objects, object_dim, dev, step_cameras, image_size)
        self.turn_obs = {cam: torch.zeros(turn_slots, n, *image_size, 3, dtype=torch.uint8, device=dev)
                         for cam in turn_cameras}
        steps, slots, envs = (c, turn_slots, n) if turn_cameras else (0, 0, 0)  # turn bookkeeping: turn images only
        self.turn_of = torch.zeros(steps, n, dtype=torch.long, device=dev)
        """each step's turn: its number in its env's column, counted from 1"""
        self.slot_turn = torch.zeros(slots, n, dtype=torch.long, device=dev)
        """the turn whose images each ring slot holds (0: none)"""
        self.turns = torch.zeros(envs, dtype=torch.long, device=dev)
        self.in_turn = torch.zeros(envs, dtype=torch.bool, device=dev)
        self.lost_steps = 0
        """steps of the last storage() left out because their turn's images had left the ring"""
        self.actions = torch.zeros(c, n, ACTION_DIM, dtype=torch.long, device=dev)
        self.logp = torch.zeros(c, n, device=dev)
        self.values = torch.zeros(c, n, device=dev)
        self.rewards = torch.zeros(c, n, device=dev)
        self.dones = torch.zeros(c, n, dtype=torch.bool, device=dev)
        self.starts = torch.zeros(c, n, dtype=torch.bool, device=dev)
        self.trained = torch.zeros(c, n, dtype=torch.bool, device=dev)
        pi, vf = lstm_sizes
        chunks = c // bptt
        self.chunk_state = AgentState(torch.zeros(chunks, n, pi, device=dev), torch.zeros(chunks, n, pi, device=dev),
                                      torch.zeros(chunks, n, vf, device=dev), torch.zeros(chunks, n, vf, device=dev))
        self.pos = torch.zeros(n, dtype=torch.long, device=dev)
        self.final = torch.zeros(n, dtype=torch.long, device=dev)
        self._cols = torch.arange(n, device=dev)

    def add_where(self, ids: Tensor, mask: Tensor, obs: Obs, actions: Tensor, logp: Tensor, values: Tensor,
                  starts: Tensor, state_before: AgentState) -> None:
        """Append one step for the envs ids[mask] (rows of obs etc. are ids' rows); rows where mask is False are
        left as they were (fixed shapes, no device read)."""
        p = self.pos[ids].clamp(max=self.cap - 1)
        ci, at_chunk = p // self.bptt, (((p % self.bptt) == 0) & mask).unsqueeze(-1)
        for buf, row in zip(self.chunk_state, state_before, strict=True):
            buf[ci, ids] = torch.where(at_chunk, row, buf[ci, ids])

        def put(buf: Tensor, row: Tensor | float | bool) -> None:
            m = mask.view(-1, *([1] * (buf.dim() - 2)))
            value = row.to(buf.dtype) if torch.is_tensor(row) else row  # a Python scalar: no host-to-device copy
            buf[p, ids] = torch.where(m, value, buf[p, ids])

        for key, buf in self.obs.items():
            put(buf, obs[key])
        if self.turn_obs:
            new = mask & ~self.in_turn[ids]
            self.turns[ids] += new.long()
            self.in_turn[ids] |= mask
            turn = self.turns[ids]
            slot = turn % len(self.slot_turn)
            for key, ring in self.turn_obs.items():
                ring[slot, ids] = torch.where(new.view(-1, 1, 1, 1), obs[key], ring[slot, ids])
            self.slot_turn[slot, ids] = torch.where(new, turn, self.slot_turn[slot, ids])
            put(self.turn_of, turn)
        for buf, row in ((self.actions, actions), (self.logp, logp), (self.values, values), (self.rewards, 0.0),
                         (self.dones, False), (self.starts, starts), (self.trained, False)):
            put(buf, row)
        self.pos[ids] += mask.long()

    def add_reward_where(self, mask: Tensor, rewards: Tensor) -> None:
        """Add rewards (N,) onto the latest step of each env where mask (N,) bool (envs with a step)."""
        last, ok = (self.pos - 1).clamp(min=0), mask & (self.pos > 0)
        self.rewards[last, self._cols] += torch.where(ok, rewards.to(self.rewards.dtype), 0.0)

    def end_turn_where(self, mask: Tensor) -> None:
        """Mark the latest step of each env where mask (N,) bool as the end of its turn (no bootstrapping past it)."""
        last = (self.pos - 1).clamp(min=0)
        self.dones[last, self._cols] |= mask & (self.pos > 0)
        if self.turn_obs:
            self.in_turn &= ~mask

    def finalize_where(self, mask: Tensor) -> None:
        """Every step written so far for the envs where mask (N,) bool has its final reward: trainable."""
        self.final = torch.where(mask, self.pos, self.final)

    def segment(self, ids: Tensor, start: Tensor, length: int) -> tuple[Obs, Tensor]:
        """Obs and actions (length, len(ids), ...) of each env's steps from `start` (an ABC demonstration)."""
        rows = start.unsqueeze(0) + torch.arange(length, device=self.device).unsqueeze(1)
        cols = ids.unsqueeze(0).expand_as(rows)
        obs = {k: v[rows, cols] for k, v in self.obs.items()}
        if self.turn_obs:
            obs, _ = self._turn_images(obs, self.turn_of[rows, cols], cols)
        return obs, self.actions[rows, cols]

    def _turn_images(self, obs: Obs, turn: Tensor, cols: Tensor) -> tuple[Obs, Tensor]:
        """obs with the turn cameras' images of steps whose turns are `turn` in env columns `cols` (same shape),
        and which of those steps still have them (zero images where not)."""
        slot = turn % len(self.slot_turn)
        kept = self.slot_turn[slot, cols] == turn
        for key, ring in self.turn_obs.items():
            obs[key] = ring[slot, cols] * kept.view(*kept.shape, 1, 1, 1)
        return obs, kept

    def trainable(self) -> Tensor:
        """bool (cap, N): final steps not yet used by an update."""
        t = torch.arange(self.cap, device=self.device).unsqueeze(1)
        return (t < self.final.unsqueeze(0)) & ~self.trained

    def storage(self, gamma: float, lam: float) -> RolloutStorage | None:
        """The trainable steps as (bptt, chunks) PPO storage with GAE filled in; None if there are none."""
        from asp.learn.losses import gae

        if int(self.pos.max()) > self.cap:
            raise RuntimeError(f"role buffer overflowed its {self.cap} steps: update more often (--rollout-steps)")
        mask = self.trainable()
        if not bool(mask.any()):
            return None
        adv, ret = gae(self.rewards, self.values, self.dones, torch.zeros(self.num_envs, device=self.device),
                       gamma, lam, mask)
        nc, length = self.cap // self.bptt, self.bptt

        def chunked(x: Tensor) -> Tensor:
            y = x.reshape(nc, length, self.num_envs, *x.shape[2:]).transpose(0, 1)
            return y.reshape(length, nc * self.num_envs, *x.shape[2:])

        keep = chunked(mask).any(0).nonzero().squeeze(-1)
        chunk, env = keep // self.num_envs, keep % self.num_envs

        def kept(x: Tensor) -> Tensor:
            """chunked(x)[:, keep], copying only the kept chunks (the camera images are most of the buffer)."""
            return x.reshape(nc, length, self.num_envs, *x.shape[2:])[chunk, :, env].transpose(0, 1).contiguous()

        obs, trains = {key: kept(v) for key, v in self.obs.items()}, kept(mask)
        if self.turn_obs:
            obs, seen = self._turn_images(obs, kept(self.turn_of), env.unsqueeze(0).expand(length, -1))
            self.lost_steps = int((trains & ~seen).sum())
            trains &= seen
        return RolloutStorage(
            obs=obs,
            **{name: kept(x) for name, x in (
                ("actions", self.actions), ("logp", self.logp), ("values", self.values), ("rewards", self.rewards),
                ("starts", self.starts), ("advantages", adv), ("returns", ret))},
            mask=trains,
            initial_state=AgentState(*(s.reshape(nc * self.num_envs, -1)[keep] for s in self.chunk_state)),
            **({"turns": kept(self.turn_of), "held": tuple(self.turn_obs)} if self.turn_obs else {}))

    def empty_storage(self, columns: int) -> RolloutStorage:
        """Storage of `columns` sequences with no valid step: a process with nothing to train still takes
        the other processes' optimizer steps (zero loss, zero gradient), as DDP needs."""
        robot_dim, k, obj_dim = self.dims
        t, dev = self.bptt, self.device
        zeros = torch.zeros(t, columns, device=dev)
        no = torch.zeros(t, columns, dtype=torch.bool, device=dev)
        return RolloutStorage(
            obs_buffers(t, columns, robot_dim, k, obj_dim, dev, *self.images),
            torch.zeros(t, columns, ACTION_DIM, dtype=torch.long, device=dev),
            zeros, zeros, zeros, no, no, zeros, zeros,
            AgentState(*(torch.zeros(columns, s.shape[-1], device=dev) for s in self.chunk_state)))

    def advance(self) -> Tensor:
        """After an update: mark the used steps and drop whole chunks before each env's final step.

        Returns each env's shift (subtract it from positions kept outside the buffer).
        """
        self.trained |= self.trainable()
        shift = (self.final // self.bptt) * self.bptt
        if not bool(shift.any()):
            return shift
        rows = (torch.arange(self.cap, device=self.device).unsqueeze(1) + shift.unsqueeze(0)).clamp(max=self.cap - 1)
        cols = self._cols.unsqueeze(0).expand_as(rows)
        for key in list(self.obs):
            self.obs[key] = self.obs[key][rows, cols]
        for name in ("actions", "logp", "values", "rewards", "dones", "starts", "trained",
                     *(("turn_of",) if self.turn_obs else ())):
            setattr(self, name, getattr(self, name)[rows, cols])
        crow = (torch.arange(self.cap // self.bptt, device=self.device).unsqueeze(1)
                + (shift // self.bptt).unsqueeze(0)).clamp(max=self.cap // self.bptt - 1)
        ccol = self._cols.unsqueeze(0).expand_as(crow)
        self.chunk_state = AgentState(*(s[crow, ccol] for s in self.chunk_state))
        self.pos -= shift
        self.final -= shift
        return shift

    def clear(self) -> None:
        """Forget everything (fresh episodes everywhere, e.g. at a checkpoint)."""
        self.pos.zero_()
        self.final.zero_()
        self.trained.fill_(True)
        self.in_turn.zero_()
