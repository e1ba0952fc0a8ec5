"""Policy and value networks: permutation-invariant object encoder, MLP, LSTM memory, heads.

Observations are a dict of tensors with a leading batch axis ``B`` (or ``T, B`` in the
sequence form used for truncated BPTT):

- ``"robot"``: float32 (B, Dr), the robot's own features;
- ``"objects"``: float32 (B, K, Do), one row per object (Bob's rows carry his goal features
  too, Alice's do not: the networks only take the dims);
- ``"obj_mask"``: bool (B, K), True for a real object, False for padding;
- with cameras (the hybrid policy, ``asp train --vision``): uint8 (B, H, W, 3) images under the
  camera names, front and wrist for Alice, and Bob's goal image too.

The hybrid policy's vision module (an IMPALA CNN, ``asp.learn.vision``) belongs to the
ActorCritic: one forward per step serves both the policy and the value network (the paper shares
it between them and nothing else), and its embedding joins the pooled objects and the robot
features in each network's MLP before the LSTM.

Memory convention: ``done[t]`` True means an episode ended just before step t (CleanRL's
``next_done``), so the LSTM state of that row is zeroed before step t is taken. ``mask[t]``
False means the row is not this role's turn at step t: its LSTM state is carried through
unchanged (it neither advances nor feeds the losses). A row with both set is zeroed and then
held, which is the same state a later step would reset to anyway.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from torch import Tensor, nn

from asp.actions import ACTION_DIM, NUM_BINS
from asp.game.observations import Obs
from asp.learn.normalizer import Reduce, RunningNorm
from asp.learn.vision import CameraFusion, VisionConfig

STATE_KEYS = ("robot", "objects", "obj_mask")
"""the observations every policy takes; the hybrid's camera images come beside them"""

LSTMState = tuple[Tensor, Tensor]
"""An LSTM state ``(h, c)``, each (B, H) (batch first, no layer axis)."""

CELLS = "cells"
"""run_lstm's plan that runs the sequence a cell at a time (lstm_step_by_step) instead of packed segments"""

Demos = tuple[Obs, Tensor, Tensor, Tensor, "LSTMState | None", "LSTMPlan | str | None"]
"""Demonstrations for ABC: obs (L, M, ...), starts (L, M), actions (L, M, D), mask (L, M), the policy memory
(h, c) each starts from (None: fresh), and their LSTM plan (None: made in the forward)."""


class MultiCategorical:
    """Independent categorical heads (..., D, num_bins); one action is D bin indices (..., D)."""

    def __init__(self, logits: Tensor) -> None:
        """Wrap unnormalized logits of shape (..., D, num_bins)."""
        self.logits = logits - logits.logsumexp(-1, keepdim=True)

    def log_prob(self, actions: Tensor) -> Tensor:
        """Log-probability of long actions (..., D): the sum over heads."""
        picked = self.logits.gather(-1, actions.to(torch.long).unsqueeze(-1)).squeeze(-1)
        return picked.sum(-1)

    def entropy(self) -> Tensor:
        """Entropy of the joint distribution: the sum of the heads' entropies."""
        return -(self.logits.exp() * self.logits).sum(-1).sum(-1)

    def sample(self, generator: torch.Generator | None = None, noise: Tensor | None = None) -> Tensor:
        """Draw one action (..., D) by the Gumbel-max trick; `noise` gives the uniform draws (..., D, bins)
        (so that one draw can serve every group of envs), else they come from `generator`."""
        if noise is None:
            noise = torch.rand(self.logits.shape, generator=generator, device=self.logits.device)
        u = noise.clamp(1e-20, 1.0)
        return (self.logits - torch.log(-torch.log(u))).argmax(-1)

    def mode(self) -> Tensor:
        """The most likely bin of every head (..., D), for deterministic evaluation."""
        return self.logits.argmax(-1)


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes of one policy or value network (both use the same sizes, not the same weights).

    The defaults are modest so that CPU tests and small runs are quick. The paper's model
    figure (appendix B.2) is not reproduced in its text; the RLlib reimplementation
    ``rodrigodelazcano/Asymmetric-Self-Play`` uses an LSTM of 1024 units after a 5 x 512 MLP,
    which is the scale to use for paper-sized runs.
    """

    embed_size: int = 256
    """width of the per-object embedding (the max-pooled vector)"""
    encoder_layers: int = 2
    """number of layers of the per-object MLP"""
    hidden_size: int = 256
    """width of the MLP between the pooled embedding and the LSTM"""
    mlp_layers: int = 2
    """number of layers of that MLP"""
    lstm_size: int = 256
    """hidden units of the single-layer LSTM memory"""
    num_bins: int = NUM_BINS
    """bins per action dimension (the paper's 11)"""
    action_dims: int = ACTION_DIM
    """action dimensions (TCP x, y, z, wrist yaw, pitch, gripper)"""
    vision: VisionConfig = field(default_factory=VisionConfig)
    """the hybrid policy's IMPALA CNN (built only with cameras, asp train --vision)"""


def _layer(in_dim: int, out_dim: int, gain: float = 2.0**0.5) -> nn.Linear:
    layer = nn.Linear(in_dim, out_dim)
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def _mlp(in_dim: int, width: int, num_layers: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(num_layers):
        layers += [_layer(in_dim if i == 0 else width, width), nn.ReLU()]
    return nn.Sequential(*layers)


class ObjectEncoder(nn.Module):
    """Per-object MLP over [object features, robot features], max-pooled over real objects.

    The output does not depend on the order of the objects nor on padded rows; with no real
    object the output is zeros.
    """

    def __init__(self, robot_dim: int, object_dim: int, embed_size: int = 256,
                 num_layers: int = 2) -> None:
        """Build the per-object MLP for the given feature dims."""
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {num_layers}")
        self.embed_size = embed_size
        self.net = _mlp(robot_dim + object_dim, embed_size, num_layers)

    def forward(self, robot: Tensor, objects: Tensor, obj_mask: Tensor) -> Tensor:
        """Encode robot (..., Dr), objects (..., K, Do), obj_mask (..., K) into (..., embed)."""
        k = objects.shape[-2]
        if k == 0:
            return robot.new_zeros(*robot.shape[:-1], self.embed_size)
        per_object = torch.cat([objects, robot.unsqueeze(-2).expand(*objects.shape[:-1], -1)], -1)
        emb = self.net(per_object)
        mask = obj_mask.unsqueeze(-1)
        lowest = torch.finfo(emb.dtype).min
        pooled = torch.where(mask, emb, torch.full_like(emb, lowest)).amax(-2)
        return torch.where(mask.any(-2), pooled, torch.zeros_like(pooled))


def _check_obs(obs: Obs, lead: int) -> None:
    for key in STATE_KEYS:
        if key not in obs:
            raise ValueError(f"observation dict lacks key {key!r}; has {sorted(obs)}")
    robot, objects, obj_mask = obs["robot"], obs["objects"], obs["obj_mask"]
    if robot.dim() != lead + 1 or objects.dim() != lead + 2 or obj_mask.dim() != lead + 1:
        raise ValueError(
            f"expected robot/objects/obj_mask with {lead} leading dims, got shapes "
            f"{tuple(robot.shape)}, {tuple(objects.shape)}, {tuple(obj_mask.shape)}"
        )
    if objects.shape[:-1] != obj_mask.shape or robot.shape[:-1] != objects.shape[:-2]:
        raise ValueError(
            f"inconsistent shapes robot {tuple(robot.shape)}, objects {tuple(objects.shape)}, "
            f"obj_mask {tuple(obj_mask.shape)}"
        )
    if obj_mask.dtype != torch.bool:
        raise ValueError(f"obj_mask must be bool, got {obj_mask.dtype}")


class LSTMPlan(NamedTuple):
    """How run_lstm cuts a (T, B) sequence of resets and holds into segments, packed longest first: it depends on
    them alone, so it is made on the host (from host copies, the storage's: no device read) and the policy's and the
    value's LSTM of one minibatch share it."""

    src: Tensor
    """(P,) the flat step t * B + b of each packed row"""
    batch_sizes: Tensor
    """(L,) host int64: the segments longer than each position (a PackedSequence's)"""
    h0_col: Tensor
    """(S,) the column each segment (longest first) belongs to"""
    carried: Tensor
    """(S, 1) the segment continues its column's initial state (else it starts from zero)"""
    last: Tensor
    """(B,) each column's last segment (its place in the packed order)"""
    ran: Tensor
    """(B, 1) the column has an active step"""
    zero: Tensor
    """(B, 1) a reset after the column's last active step"""


def to_device(t: Tensor, device: torch.device) -> Tensor:
    """A host tensor on `device`, without waiting for it on CUDA (a copy from pinned memory)."""
    return t.pin_memory().to(device, non_blocking=True) if device.type == "cuda" else t.to(device)


def lstm_plan(done: Tensor, mask: Tensor | None = None, device: torch.device | None = None) -> LSTMPlan:
    """run_lstm's segments for resets `done` and active steps `mask` (T, B), made on the host (one read of the
    two where they are on a device), on `device` (default done's)."""
    device = done.device if device is None else device
    flags = torch.stack([done, torch.ones_like(done) if mask is None else mask]).cpu()
    done, active = flags[0], flags[1]
    t_len, batch = done.shape
    steps = torch.arange(t_len).unsqueeze(1).expand(t_len, batch)
    last = torch.where(active, steps, -1).cummax(0).values  # each column's last active step at or before t
    before = torch.cat([last.new_full((1, batch), -1), last[:-1]])  # ... strictly before t
    resets = done.long().cumsum(0)

    def resets_up_to(idx: Tensor) -> Tensor:  # each column's resets up to and including its step idx (-1: none)
        return torch.where(idx >= 0, resets.gather(0, idx.clamp(min=0)), 0)

    fresh = resets - resets_up_to(before) > 0  # a reset in (before, t]
    starts = active & (fresh | (before < 0))  # the segments' first steps
    col, step = active.T.nonzero(as_tuple=True)  # the active steps, column by column
    first = starts[step, col]
    seg = first.long().cumsum(0) - 1  # each active step's segment, numbered column by column
    order = torch.arange(seg.shape[0])
    pos = order - torch.where(first, order, 0).cummax(0).values  # its place in the segment
    lengths = torch.bincount(seg)
    ranked = torch.argsort(lengths, descending=True, stable=True)  # the segments, longest first
    rank = torch.empty_like(ranked)
    rank[ranked] = torch.arange(ranked.shape[0])
    places = torch.arange(int(lengths.max()) if len(lengths) else 0)
    batch_sizes = (lengths.unsqueeze(0) > places.unsqueeze(1)).sum(1)  # the segments longer than each place
    src = torch.empty_like(order)
    src[(batch_sizes.cumsum(0) - batch_sizes)[pos] + rank[seg]] = step * batch + col
    last_seg = (starts.sum(0).cumsum(0) - 1).clamp(min=0)  # each column's last segment
    plan = LSTMPlan(src, batch_sizes, col[first][ranked], (~fresh[step, col])[first][ranked].unsqueeze(-1),
                    rank[last_seg] if len(rank) else last_seg, active.any(0).unsqueeze(-1),
                    (resets[-1] - resets_up_to(last[-1:])[0] > 0).unsqueeze(-1))  # a reset after the last active step
    return plan._replace(**{k: to_device(v, device) for k, v in plan._asdict().items() if k != "batch_sizes"})


def run_lstm(lstm: nn.LSTM, x: Tensor, state: LSTMState, done: Tensor,
             mask: Tensor | None = None, plan: LSTMPlan | str | None = None) -> tuple[Tensor, LSTMState]:
    """Run a single-layer LSTM over x (T, B, F) with per-step resets (done) and holds (~mask).

    A reset zeroes the state before its step; a held step leaves the state as it was, and its output is zero (no
    loss reads it). Each column's active steps are cut at its resets into segments (`plan`, else lstm_plan's), and
    all segments go through one packed LSTM call (one cuDNN call on the GPU instead of one a step). One step (T = 1,
    the rollout's) reads nothing on the host and gives held steps the output of a step from the held state. The plan
    CELLS runs lstm_step_by_step instead.
    """
    if x.shape[0] == 1:
        return _lstm_step(lstm, x, state, done[0], None if mask is None else mask[0])
    if plan == CELLS:
        return lstm_step_by_step(lstm, x, state, done, mask)
    p = lstm_plan(done, mask) if plan is None else plan
    t_len, batch = done.shape
    h, c = state
    if len(p.batch_sizes):
        h0, c0 = (torch.where(p.carried, v.index_select(0, p.h0_col), 0.0).unsqueeze(0) for v in (h, c))
        packed = nn.utils.rnn.PackedSequence(x.flatten(0, 1).index_select(0, p.src), p.batch_sizes)
        out_p, (h_n, c_n) = lstm(packed, (h0, c0))
        out = out_p.data.new_zeros(t_len * batch, lstm.hidden_size).index_copy(0, p.src, out_p.data)
        out = out.view(t_len, batch, lstm.hidden_size)
        h = torch.where(p.ran, h_n[0].index_select(0, p.last), h)
        c = torch.where(p.ran, c_n[0].index_select(0, p.last), c)
    else:
        out = x.new_zeros(t_len, batch, lstm.hidden_size)
    return out, (torch.where(p.zero, 0.0, h), torch.where(p.zero, 0.0, c))


def lstm_step_by_step(lstm: nn.LSTM, x: Tensor, state: LSTMState, done: Tensor,
                      mask: Tensor | None = None) -> tuple[Tensor, LSTMState]:
    """The recurrence that run_lstm packs, one fused LSTM cell a step: reset before a done step, hold the state where
    masked (its output is then zero). No shape depends on the data and nothing is read on the host, so a CUDA graph
    can hold it (run_lstm's plan CELLS, PPOConfig.cuda_graphs); also the reference of the packed path's tests."""
    weights = (lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0)
    h, c = state
    outs = []
    for t in range(x.shape[0]):
        reset = done[t].unsqueeze(-1)
        h, c = torch.where(reset, 0.0, h), torch.where(reset, 0.0, c)
        h1, c1 = torch.lstm_cell(x[t], (h, c), *weights)
        if mask is None:
            h, c = h1, c1
            outs.append(h1)
        else:
            active = mask[t].unsqueeze(-1)
            outs.append(torch.where(active, h1, 0.0))
            h, c = torch.where(active, h1, h), torch.where(active, c1, c)
    return torch.stack(outs), (h, c)


def _lstm_step(lstm: nn.LSTM, x: Tensor, state: LSTMState, done: Tensor,
               mask: Tensor | None) -> tuple[Tensor, LSTMState]:
    """run_lstm at T = 1 with resets and holds as `where`: the same arithmetic, no branch on the values."""
    reset = done.unsqueeze(-1)
    h, c = (torch.where(reset, torch.zeros_like(t), t) for t in state)
    out, (h1, c1) = lstm(x, (h.unsqueeze(0).contiguous(), c.unsqueeze(0).contiguous()))
    if mask is None:
        return out, (h1[0], c1[0])
    active = mask.unsqueeze(-1)
    return out, (torch.where(active, h1[0], h), torch.where(active, c1[0], c))


class _RecurrentNet(nn.Module):
    """Normalizers -> object encoder -> MLP -> LSTM; the heads are added by subclasses."""

    def __init__(self, robot_dim: int, object_dim: int, config: NetworkConfig, vision_dim: int = 0) -> None:
        super().__init__()
        self.robot_dim = robot_dim
        self.object_dim = object_dim
        self.config = config
        self.robot_norm = RunningNorm(robot_dim)
        self.object_norm = RunningNorm(object_dim)
        self.encoder = ObjectEncoder(robot_dim, object_dim, config.embed_size,
                                     config.encoder_layers)
        self.vision_dim = vision_dim
        self.mlp = _mlp(config.embed_size + robot_dim + vision_dim, config.hidden_size, config.mlp_layers)
        self.lstm = nn.LSTM(config.hidden_size, config.lstm_size)
        for name, param in self.lstm.named_parameters():
            if name.startswith("weight"):
                nn.init.orthogonal_(param)
            else:
                nn.init.zeros_(param)

    def initial_state(self, batch: int, device: torch.device | str | None = None) -> LSTMState:
        """Zero LSTM state (h, c) for ``batch`` rows."""
        dev = device if device is not None else self.robot_norm.mean.device
        zeros = torch.zeros(batch, self.config.lstm_size, device=dev)
        return zeros, zeros.clone()

    @torch.no_grad()
    def update_normalizers(self, obs: Obs, mask: Tensor | None = None, reduce: Reduce | None = None) -> None:
        """Fold obs (any leading dims) into the normalizers, skipping masked rows and padding."""
        robot, objects, obj_mask = obs["robot"], obs["objects"], obs["obj_mask"]
        row_mask = None if mask is None else mask.to(torch.bool)
        self.robot_norm.update(robot, row_mask, reduce)
        obj_rows = obj_mask if row_mask is None else obj_mask & row_mask.unsqueeze(-1)
        self.object_norm.update(objects, obj_rows, reduce)

    def _memory(self, obs_seq: Obs, state: LSTMState, done_seq: Tensor, mask_seq: Tensor | None,
                vision: Tensor | None, plan: LSTMPlan | str | None = None) -> tuple[Tensor, LSTMState]:
        _check_obs(obs_seq, 2)
        robot = self.robot_norm(obs_seq["robot"])
        objects = self.object_norm(obs_seq["objects"])
        pooled = self.encoder(robot, objects, obs_seq["obj_mask"])
        if (vision is None) != (self.vision_dim == 0):
            raise ValueError(f"this network takes a vision embedding of {self.vision_dim} features, got "
                             f"{None if vision is None else tuple(vision.shape)}")
        x = self.mlp(torch.cat([pooled, robot] if vision is None else [pooled, robot, vision], -1))
        if done_seq.shape != x.shape[:2]:
            raise ValueError(f"done shape {tuple(done_seq.shape)} != (T, B) {tuple(x.shape[:2])}")
        return run_lstm(self.lstm, x, state, done_seq.to(torch.bool),
                        None if mask_seq is None else mask_seq.to(torch.bool), plan)


def _unsqueeze_obs(obs: Obs) -> Obs:
    return {key: value.unsqueeze(0) for key, value in obs.items()}


def _lead(x: Tensor | None) -> Tensor | None:
    return None if x is None else x.unsqueeze(0)


class PolicyNet(_RecurrentNet):
    """Recurrent policy network: logits of ``action_dims`` categorical heads of ``num_bins``."""

    def __init__(self, robot_dim: int, object_dim: int,
                 config: NetworkConfig | None = None, vision_dim: int = 0) -> None:
        """Build the policy for the given feature dims (and a vision embedding of `vision_dim`, if any)."""
        config = config or NetworkConfig()
        super().__init__(robot_dim, object_dim, config, vision_dim)
        self.head = _layer(config.lstm_size, config.action_dims * config.num_bins, gain=0.01)

    def forward_sequence(self, obs_seq: Obs, state: LSTMState, done_seq: Tensor, mask_seq: Tensor | None = None,
                         vision: Tensor | None = None, plan: LSTMPlan | str | None = None) -> tuple[Tensor, LSTMState]:
        """Logits (T, B, D, bins) over a sequence (`vision`: its image embedding (T, B, F); `plan`: its LSTM
        segments, if made), and the last LSTM state."""
        out, state = self._memory(obs_seq, state, done_seq, mask_seq, vision, plan)
        logits = self.head(out).unflatten(-1, (self.config.action_dims, self.config.num_bins))
        return logits, state

    def forward(self, obs: Obs, state: LSTMState, done: Tensor,
                mask: Tensor | None = None, vision: Tensor | None = None) -> tuple[Tensor, LSTMState]:
        """Logits (B, D, bins) for one step (`vision`: its image embedding (B, F)), and the new LSTM state."""
        logits, state = self.forward_sequence(_unsqueeze_obs(obs), state, done.unsqueeze(0),
                                              None if mask is None else mask.unsqueeze(0), _lead(vision))
        return logits[0], state


class ValueNet(_RecurrentNet):
    """Recurrent value network with its own parameters (the paper keeps them separate)."""

    def __init__(self, robot_dim: int, object_dim: int,
                 config: NetworkConfig | None = None, vision_dim: int = 0) -> None:
        """Build the value network for the given feature dims (and a vision embedding of `vision_dim`, if any)."""
        config = config or NetworkConfig()
        super().__init__(robot_dim, object_dim, config, vision_dim)
        self.head = _layer(config.lstm_size, 1, gain=1.0)

    def forward_sequence(self, obs_seq: Obs, state: LSTMState, done_seq: Tensor, mask_seq: Tensor | None = None,
                         vision: Tensor | None = None, plan: LSTMPlan | str | None = None) -> tuple[Tensor, LSTMState]:
        """Values (T, B) over a sequence (`vision`: its image embedding (T, B, F); `plan`: its LSTM segments, if
        made), and the last LSTM state."""
        out, state = self._memory(obs_seq, state, done_seq, mask_seq, vision, plan)
        return self.head(out).squeeze(-1), state

    def forward(self, obs: Obs, state: LSTMState, done: Tensor,
                mask: Tensor | None = None, vision: Tensor | None = None) -> tuple[Tensor, LSTMState]:
        """Value (B,) for one step (`vision`: its image embedding (B, F)), and the new LSTM state."""
        value, state = self.forward_sequence(_unsqueeze_obs(obs), state, done.unsqueeze(0),
                                             None if mask is None else mask.unsqueeze(0), _lead(vision))
        return value[0], state


class AgentState(NamedTuple):
    """Recurrent state of one role: policy and value LSTM states, each tensor (B, H)."""

    pi_h: Tensor
    pi_c: Tensor
    vf_h: Tensor
    vf_c: Tensor

    def index(self, idx: Tensor | slice) -> AgentState:
        """Rows ``idx`` of every tensor (for minibatches over envs)."""
        return AgentState(*(t[idx] for t in self))

    def clone(self) -> AgentState:
        """A detached copy (the storage keeps one per rollout)."""
        return AgentState(*(t.detach().clone() for t in self))


class ActorCritic(nn.Module):
    """One role's agent (Alice or Bob): an independent PolicyNet and ValueNet, and with cameras the
    vision module they share (the hybrid policy)."""

    def __init__(self, robot_dim: int, object_dim: int, config: NetworkConfig | None = None,
                 cameras: tuple[str, ...] = (), image_size: tuple[int, int] = (64, 64)) -> None:
        """Build policy and value networks for the given observation dims; `cameras` (observation keys of
        uint8 images of `image_size` (H, W)) add the shared IMPALA CNN, none gives the state policy."""
        super().__init__()
        self.config = config or NetworkConfig()
        self.robot_dim = robot_dim
        self.object_dim = object_dim
        self.cameras = tuple(cameras)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        vision_dim = len(self.cameras) * self.config.vision.embed_size
        self.policy = PolicyNet(robot_dim, object_dim, self.config, vision_dim)
        self.value = ValueNet(robot_dim, object_dim, self.config, vision_dim)
        self.vision = CameraFusion(self.cameras, self.image_size, self.config.vision) if self.cameras else None
        self.vision_norm = RunningNorm(vision_dim) if self.cameras and self.config.vision.normalize else None

    def embed_images(self, obs: Obs) -> Tensor | None:
        """The shared vision embedding (..., F) of obs's camera images (any leading dims), standardized where the
        config asks (VisionConfig.normalize); None for a state policy."""
        if self.vision is None:
            return None
        fused = self.vision(obs)
        return fused if self.vision_norm is None else self.vision_norm(fused)

    def embed_camera(self, images: Tensor) -> Tensor:
        """The shared encoder's embedding (..., E) of one camera's uint8 images (..., H, W, 3): what collection keeps
        of Bob's goal image for his whole turn (obs[camera + EMBEDDING_SUFFIX])."""
        if self.vision is None:
            raise ValueError("a state policy has no vision module to embed images with")
        return self.vision.encoder(images)

    def initial_state(self, batch: int, device: torch.device | str | None = None) -> AgentState:
        """Zero recurrent state for ``batch`` envs."""
        return AgentState(*self.policy.initial_state(batch, device),
                          *self.value.initial_state(batch, device))

    @torch.no_grad()
    def act(self, obs: Obs, state: AgentState, done: Tensor, mask: Tensor | None = None,
            deterministic: bool = False, generator: torch.Generator | None = None, noise: Tensor | None = None
            ) -> tuple[Tensor, Tensor, Tensor, AgentState]:
        """Sample an action for one step: (action (B, D) long, logp (B,), value (B,), new state); no host read.

        `noise` (B, D, bins) gives the sampler's uniform draws (MultiCategorical.sample).
        """
        vision = self.embed_images(obs)
        logits, (pi_h, pi_c) = self.policy(obs, (state.pi_h, state.pi_c), done, mask, vision)
        value, (vf_h, vf_c) = self.value(obs, (state.vf_h, state.vf_c), done, mask, vision)
        dist = MultiCategorical(logits)
        action = dist.mode() if deterministic else dist.sample(generator, noise)
        return action, dist.log_prob(action), value, AgentState(pi_h, pi_c, vf_h, vf_c)

    def policy_sequence(self, obs_seq: Obs, state0: AgentState, dones_seq: Tensor,
                        actions: Tensor, mask: Tensor | None = None, vision: Tensor | None = None,
                        plan: LSTMPlan | str | None = None) -> tuple[Tensor, Tensor]:
        """Log-probability and entropy (T, B) of ``actions`` (T, B, D) along a sequence (`vision`: the
        sequence's image embedding when the caller has it, else computed here; `plan`: its LSTM segments)."""
        if vision is None:
            vision = self.embed_images(obs_seq)
        logits, _ = self.policy.forward_sequence(obs_seq, (state0.pi_h, state0.pi_c),
                                                 dones_seq, mask, vision, plan)
        dist = MultiCategorical(logits)
        return dist.log_prob(actions), dist.entropy()

    def evaluate_sequence(self, obs_seq: Obs, state0: AgentState, dones_seq: Tensor,
                          actions: Tensor, mask: Tensor | None = None, plan: LSTMPlan | str | None = None
                          ) -> tuple[Tensor, Tensor, Tensor]:
        """Replay a stored sequence with gradients: logp, entropy and value, each (T, B); the policy's and the
        value's LSTM share one plan of its segments (`plan`, else made here)."""
        vision = self.embed_images(obs_seq)
        if plan is None and dones_seq.shape[0] > 1:
            plan = lstm_plan(dones_seq.to(torch.bool), None if mask is None else mask.to(torch.bool))
        logp, entropy = self.policy_sequence(obs_seq, state0, dones_seq, actions, mask, vision, plan)
        value, _ = self.value.forward_sequence(obs_seq, (state0.vf_h, state0.vf_c), dones_seq,
                                               mask, vision, plan)
        return logp, entropy, value

    def forward(self, obs_seq: Obs, state0: AgentState, dones_seq: Tensor, actions: Tensor,
                mask: Tensor | None = None, demos: Demos | None = None, plan: LSTMPlan | str | None = None
                ) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
        """All one PPO (+ ABC) minibatch needs in one call, so that DDP sees one forward per backward.

        Returns ``evaluate_sequence``'s logp, entropy and value (`plan`: the sequence's LSTM segments, else made
        here), and the policy's log-likelihood (L, M) of the demonstrated actions when ``demos`` are given (else None).
        """
        logp, entropy, value = self.evaluate_sequence(obs_seq, state0, dones_seq, actions, mask, plan)
        if demos is None:
            return logp, entropy, value, None
        demo_obs, demo_starts, demo_actions, demo_mask, memory, demo_plan = demos
        state = self.demo_state(demo_mask.shape[1], memory, demo_mask.device)
        demo_logp, _ = self.policy_sequence(demo_obs, state, demo_starts, demo_actions, demo_mask, plan=demo_plan)
        return logp, entropy, value, demo_logp

    def demo_state(self, batch: int, memory: LSTMState | None, device: torch.device | str) -> AgentState:
        """The state `batch` demonstrations start from: their policy memory (h, c), or fresh where None."""
        fresh = self.initial_state(batch, device)
        return fresh if memory is None else fresh._replace(pi_h=memory[0], pi_c=memory[1])

    @torch.no_grad()
    def update_normalizers(self, obs: Obs, mask: Tensor | None = None, reduce: Reduce | None = None,
                           embedding: Tensor | None = None) -> None:
        """Fold observations into both networks' normalizers (rows with mask False are skipped), and `embedding`,
        the raw fused camera embedding of the same rows, into the vision normalizer where there is one."""
        self.policy.update_normalizers(obs, mask, reduce)
        self.value.update_normalizers(obs, mask, reduce)
        if self.vision_norm is not None:
            if embedding is None:
                raise ValueError("a normalized vision embedding needs the rows' raw embedding to update its statistics")
            self.vision_norm.update(embedding, mask, reduce)
