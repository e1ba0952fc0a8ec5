"""Recurrent PPO for one role, plus Bob's ABC loss on Alice's relabelled demonstrations.

The algorithm only: the runner (rollouts, logging, checkpoints) lives elsewhere and calls
``update`` once per rollout, with a RoleBuffer's storage.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from asp.learn.graphs import GraphedSteps
from asp.learn.losses import abc_loss, masked_mean, ppo_policy_loss, value_loss
from asp.learn.networks import ActorCritic
from asp.learn.normalizer import Reduce
from asp.learn.storage import DemoBatch, DemoStorage, Minibatch, RolloutStorage

METRICS = ("policy_loss", "value_loss", "entropy", "abc_loss", "demo_logp", "approx_kl", "clip_fraction", "grad_norm",
           "loss")
"""an Adam step's metrics, in the order of its vector (the two ABC ones only with demos)"""


@dataclass
class PPOConfig:
    """PPO + ABC hyperparameters; defaults are the paper's table (appendix B) where it gives one."""

    gamma: float = 0.998
    """discount factor (paper)"""
    gae_lambda: float = 0.95
    """GAE lambda (paper)"""
    ent_coef: float = 0.01
    """entropy regularization coefficient (paper)"""
    clip_coef: float = 0.2
    """PPO clipping parameter epsilon_ppo (paper)"""
    lr: float = 3e-4
    """Adam learning rate (paper)"""
    lr_warmup: int = 0
    """Adam steps over which the rate rises linearly from lr / lr_warmup to lr, counted from the optimizer's own first
    step: a run's start, or a warm start's (--init-from loads weights into a fresh Adam, whose first steps move every
    weight by about lr while its second moments are unknown; docs/results.md, session 25); 0: off, the paper's"""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL's choice; the paper gives none)"""
    adam_beta2: float = 0.999
    """Adam's second-moment decay (torch's default; the paper gives none; the BC gate fits at 0.9)"""
    update_epochs: int = 3
    """sample reuse: passes over each rollout (paper)"""
    vision_epochs: int = 0
    """a training aid for the hybrid's rate, not in the paper: the CNN trains in the first this many epochs of an
    update; then every image is encoded once and the rest of the epochs train on those embeddings, with no CNN pass
    (0: the CNN trains in every epoch, the paper's). The update is almost all CNN work at 64x64 (docs/benchmarks.md,
    session 28)"""
    num_minibatches: int = 4
    """minibatches per epoch, split over envs so that whole sequences stay together"""
    minibatch_steps: int = 0
    """finished steps an Adam step takes (0: num_minibatches an epoch, whatever the update's data): an update then
    splits into ceil(its steps / this) minibatches (at most one per sequence), so the Adam steps follow the data as
    the paper's fixed batch size does; with turns ending in waves, 79% of Bob's Adam steps in the H200 run took
    updates of under 1,000 steps (docs/results.md, session 11)"""
    vf_coef: float = 1.0
    """value loss weight (paper)"""
    clip_value_loss: bool = False
    """clip the value update around the rollout's values, as PPO2 (the paper does not say)"""
    abc_weight: float = 0.5
    """ABC loss weight beta (paper)"""
    abc_clip: float = 0.2
    """ABC clipping parameter epsilon (paper)"""
    abc_clipped: bool = True
    """use PPO-style ABC clipping; False is the paper's "no BC clipping" ablation"""
    max_grad_norm: float = 0.5
    """global gradient norm clip"""
    normalize_advantages: bool = True
    """standardize advantages within each minibatch over its valid steps"""
    update_normalizers: bool = True
    """fold the rollout's observations into the normalizers after the update"""
    seed: int = 0
    """seed of the minibatch shuffling generator"""
    cuda_graphs: bool = False
    """replay each Adam step as a CUDA graph (asp.learn.graphs): the state policy's step is bound by the host's
    launches on a GPU; the LSTM then runs a cell a step, and each minibatch is padded to one of few shapes (the same
    arithmetic to float rounding; CUDA only, not with --vision or --distributed)"""


class PPO:
    """Owns one role's ActorCritic and one Adam optimizer over its policy and value parameters."""

    def __init__(self, agent: ActorCritic, config: PPOConfig | None = None, model: nn.Module | None = None,
                 reduce: Reduce | None = None) -> None:
        """Set up the optimizer and the shuffling generator for ``agent``; ``model`` is what each minibatch's
        forward goes through (the agent, or its DDP wrapper), ``reduce`` the sum over processes of the
        normalizer statistics (None: one process)."""
        self.agent = agent
        self.config = config or PPOConfig()
        self.optimizer = torch.optim.Adam(agent.parameters(), lr=self.config.lr,
                                          betas=(0.9, self.config.adam_beta2), eps=self.config.adam_eps)
        self._configure_optimizer()
        self.generator = torch.Generator()
        self.generator.manual_seed(self.config.seed)
        self.num_updates = 0
        self.model = agent if model is None else model
        self.reduce = reduce
        on_cuda = next(agent.parameters()).device.type == "cuda"
        self.graphed = GraphedSteps(self._adam_step, on_cuda) if self.config.cuda_graphs else None
        """cuda_graphs' steps: replays on CUDA; elsewhere the same padded steps run eagerly (the tests' CPU)"""

    def _configure_optimizer(self) -> None:
        """Under cuda_graphs, Adam keeps its step counts and rate on the device (capturable, the rate a tensor that
        the warm-up writes), else on the host; a loaded optimizer takes this run's setting whatever it was saved
        with."""
        device = next(self.agent.parameters()).device
        graphs = self.config.cuda_graphs and device.type == "cuda"
        for group in self.optimizer.param_groups:
            group["capturable"] = graphs
            group["lr"] = torch.tensor(float(group["lr"]), device=device) if graphs else float(group["lr"])
        for state in self.optimizer.state.values():
            if "step" in state:
                state["step"] = state["step"].to(device if graphs else "cpu", torch.float32)

    @torch.no_grad()
    def behaviour_logp(self, demos: DemoStorage) -> Tensor:
        """Record and return the current policy's log-likelihood (L, M) of the demo actions."""
        state = self.agent.demo_state(demos.num_demos, demos.memory, demos.mask.device)
        logp, _ = self.agent.policy_sequence(demos.obs, state, demos.starts, demos.actions,
                                             demos.mask)
        demos.logp = torch.where(demos.mask, logp, torch.zeros_like(logp))
        return demos.logp

    def update(self, storage: RolloutStorage, demos: DemoStorage | None = None,
               abc_scale: float = 1.0, num_minibatches: int | None = None) -> dict[str, float]:
        """Run epochs x minibatches of PPO (plus ABC if demos are given); return mean metrics.

        ``abc_scale`` multiplies the ABC term: processes / processes with demos under DDP, whose
        gradient average would otherwise count the processes without demos as zeros.
        ``num_minibatches`` overrides the config's (a rollout with fewer env columns than minibatches).
        """
        cfg = self.config
        batches = cfg.num_minibatches if num_minibatches is None else num_minibatches
        start = time.perf_counter()
        if demos is not None and demos.logp is None:
            self.behaviour_logp(demos)
        total: Tensor | None = None
        steps = 0
        replays = 0 if self.graphed is None else self.graphed.counts["replayed"]
        embedded = demo_embedded = None
        for epoch in range(cfg.update_epochs):
            if epoch == cfg.vision_epochs > 0 and self.agent.vision is not None:  # the CNN's weights stay from here
                embedded, demo_embedded = self.frozen_embeddings(storage, demos, batches)
            demo_batches = [] if demos is None else \
                list(demos.minibatches(batches, self.generator, demo_embedded, plans=self.graphed is None))
            minibatches = storage.minibatches(batches, self.generator, embedded, plans=self.graphed is None)
            for i, mb in enumerate(minibatches):
                db = demo_batches[i % len(demo_batches)] if demo_batches else None
                step = self._adam_step if self.graphed is None else self.graphed
                vector = step(mb, db, abc_scale).double()
                total = vector if total is None else total + vector  # on the device: one host read an update
                steps += 1
        if cfg.update_normalizers:
            raw = None
            if self.agent.vision_norm is not None:  # the final CNN's embedding: the cache's, else one more encoding
                raw = embedded if embedded is not None else self.frozen_embeddings(storage, None, batches)[0]
            self.agent.update_normalizers(storage.obs, storage.mask, self.reduce, raw)
        self.num_updates += 1
        names = [k for k in METRICS if demos is not None or k not in ("abc_loss", "demo_logp")]
        out = {} if total is None else {k: v / steps for k, v in zip(names, total.tolist(), strict=True)}
        out["adam_steps"] = float(steps)
        if self.graphed is not None:
            out["graph_replays"] = float(self.graphed.counts["replayed"] - replays)
        out["explained_variance"] = _explained_variance(storage)
        out["update_time_s"] = time.perf_counter() - start
        return out

    def _adam_step(self, mb: Minibatch, db: DemoBatch | None, abc_scale: float) -> Tensor:
        """One Adam step on a minibatch (and its demos); its METRICS as one vector, read by no one on the host."""
        cfg = self.config
        logp, entropy, value, demo_logp = self.model(
            mb.obs, mb.initial_state, mb.starts, mb.actions, None,
            None if db is None else (db.obs, db.starts, db.actions, db.mask, db.memory, db.plan), mb.plan)
        adv = mb.advantages
        if cfg.normalize_advantages:
            mean = masked_mean(adv, mb.mask)
            std = masked_mean((adv - mean).square(), mb.mask).sqrt()
            adv = (adv - mean) / (std + 1e-8)
        pg_loss = ppo_policy_loss(logp, mb.logp, adv, cfg.clip_coef, mb.mask)
        v_loss = value_loss(value, mb.returns, mb.values if cfg.clip_value_loss else None,
                            cfg.clip_coef if cfg.clip_value_loss else None, mb.mask)
        ent = masked_mean(entropy, mb.mask)
        loss = pg_loss - cfg.ent_coef * ent + cfg.vf_coef * v_loss
        metrics = [pg_loss, v_loss, ent]
        if db is not None:
            abc = abc_loss(demo_logp, db.logp, cfg.abc_clip, cfg.abc_clipped, db.mask)
            loss = loss + cfg.abc_weight * abc_scale * abc
            metrics += [abc, masked_mean(demo_logp, db.mask)]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.agent.parameters(), cfg.max_grad_norm)
        if cfg.lr_warmup > 0:
            self._warm_up()
        self.optimizer.step()
        with torch.no_grad():
            log_ratio = logp - mb.logp
            ratio = log_ratio.exp()
            kl = masked_mean((ratio - 1.0) - log_ratio, mb.mask)
            clipped = masked_mean(((ratio - 1.0).abs() > cfg.clip_coef).to(ratio.dtype), mb.mask)
            return torch.stack([*metrics, kl, clipped, grad_norm, loss]).detach()

    @torch.no_grad()
    def frozen_embeddings(self, storage: RolloutStorage, demos: DemoStorage | None,
                          parts: int) -> tuple[Tensor, Tensor | None]:
        """Every step's and demo step's fused camera embedding, encoded once when the CNN stops training in an
        update (--ppo.vision-epochs): its weights no longer change, so the later epochs take these in place of
        their images and run no CNN at all."""
        encode = self.agent.vision
        return storage.embed(encode, parts), None if demos is None else demos.embed(encode, parts)

    def _warm_up(self) -> None:
        """Set the rate of the coming Adam step from the steps the optimizer has taken (its own count, resumed with
        it: on the host, no device read; under cuda_graphs on the device, where the graph reads and writes it)."""
        first = self.optimizer.param_groups[0]["params"][0]
        taken = self.optimizer.state[first]["step"] if first in self.optimizer.state else 0
        warmup = self.config.lr_warmup
        for group in self.optimizer.param_groups:
            if isinstance(group["lr"], Tensor):  # the count is a device tensor once Adam has stepped
                share = ((taken + 1) / warmup).clamp(max=1.0) if isinstance(taken, Tensor) else min(1.0, 1 / warmup)
                group["lr"].copy_(share * self.config.lr)
            else:
                group["lr"] = self.config.lr * min(1.0, (int(taken) + 1) / warmup)

    def state_dict(self) -> dict[str, Any]:
        """All needed to resume: weights and normalizers, optimizer, counters, shuffling RNG."""
        return {
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "num_updates": self.num_updates,
            "generator": self.generator.get_state(),
            "config": asdict(self.config),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` saved (the config is kept as constructed)."""
        self.agent.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._configure_optimizer()
        if self.graphed is not None:
            self.graphed.clear()
        self.num_updates = int(state["num_updates"])
        self.generator.set_state(state["generator"])


def _explained_variance(storage: RolloutStorage) -> float:
    mask = storage.mask
    if int(mask.sum()) < 2:
        return float("nan")
    values, returns = storage.values[mask], storage.returns[mask]
    var = returns.var()
    return float("nan") if float(var) == 0.0 else float(1.0 - (returns - values).var() / var)
