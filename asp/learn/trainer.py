"""The self-play runner: collect both roles' experience from the game, update Alice and Bob, log, checkpoint.

Read top to bottom: `Trainer.collect_step` (both policies act where it is their turn, outcomes
go into each role's buffer), `Trainer.update` (PPO for Alice; PPO + ABC for Bob), `train` (the
loop with evaluation, logging, checkpoints and the time limit). With --distributed every torchrun
process runs this same loop on its own worlds, in step with the others (asp.learn.distributed).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from asp.actions import ACTION_DIM, bins_to_actions
from asp.backends import make_backend, resolve_device
from asp.files import atomic_write_text
from asp.game import (
    ALICE,
    BOB,
    SelfPlayGame,
    add_goal_features,
)
from asp.game.goals import validate_goal
from asp.game.observations import OBJ_POS, OBJ_QUAT, OBJECT_DIM, Obs, time_left_share, with_time_left
from asp.learn.buffer import RoleBuffer
from asp.learn.checkpoint import (
    load_checkpoint,
    load_init_weights,
    load_run_config,
    resume_changes,
    resume_config,
    save_checkpoint,
    state_into_hybrid,
)
from asp.learn.config import TrainConfig, role_cameras, role_dims, train_game, train_scene
from asp.learn.distributed import Context, probe, processes
from asp.learn.evaluate import HoldoutEvaluator
from asp.learn.logger import QuietLogger, RunLogger, truncate_metrics
from asp.learn.networks import STATE_KEYS, ActorCritic, AgentState, LSTMState
from asp.learn.ppo import PPO
from asp.learn.rundir import claim_run_dir_on_main
from asp.learn.storage import DemoStorage, RolloutStorage
from asp.learn.validation import validate_run_start, validate_train_config
from asp.learn.vision import EMBEDDING_SUFFIX


class Demo(NamedTuple):
    """One batch of ABC demonstrations (L, M) as Bob sees them, and the policy memory (h, c), each (M, H), they start
    from: Bob's as his turn on their goal began (zeros on an episode's first goal)."""

    obs: Obs
    actions: Tensor
    memory: LSTMState


def build_game(cfg: TrainConfig, device: torch.device, seed: int) -> SelfPlayGame:
    """The run's self-play game over cfg's backend and scene (what a Trainer gets when it is given none)."""
    spec = train_scene(cfg)
    sim = make_backend(cfg.backend, spec, num_envs=cfg.num_envs, device=device, seed=seed)
    return SelfPlayGame(sim, train_game(cfg, spec), seed=seed, lookahead=cfg.rollout_steps)


def _rows(obs: Obs, ids: Tensor, keys: tuple[str, ...]) -> Obs:
    return {k: obs[k][ids] for k in keys}


def _set_rows(state: AgentState, ids: Tensor, new: AgentState) -> None:
    for dst, src in zip(state, new, strict=True):
        dst[ids] = src


VALUE_PREFIX = "value."
"""the value network's keys in an ActorCritic's state: a past opponent only acts, so the pool keeps the rest"""


def _acting(weights: dict[str, Tensor]) -> dict[str, Tensor]:
    """The weights an opponent acts with (an older checkpoint's pool also kept the value network's)."""
    return {k: v for k, v in weights.items() if not k.startswith(VALUE_PREFIX)}


def _acting_weights(agent: nn.Module) -> dict[str, Tensor]:
    """A copy of what `agent` acts with: the pool's entry (half the checkpoint's size went to past value networks)."""
    return {k: v.detach().clone() for k, v in _acting(agent.state_dict()).items()}


class _RoleUpdate(NamedTuple):
    """One role's share of an update: its PPO, what it trains on (an empty storage where this process has no steps:
    it takes the others' Adam steps) and what its metrics need."""

    role: int
    ppo: PPO
    storage: RolloutStorage
    own: bool
    steps: int
    demos: DemoStorage | None
    abc_scale: float
    batches: int
    lost_steps: float | None


def _learn(work: list[_RoleUpdate], cfg: TrainConfig) -> list[dict[str, float]]:
    """The update's Adam steps, Alice's then Bob's; a hybrid's out-of-memory error says what to change."""
    try:
        return [job.ppo.update(job.storage, job.demos, job.abc_scale, job.batches) for job in work]
    except torch.OutOfMemoryError as err:
        if not cfg.vision:
            raise
        jobs = [job for job in work if job.steps]
        images = max((-(-job.steps // job.batches) * len(role_cameras(cfg, job.role)) for job in jobs), default=0)
        raise torch.OutOfMemoryError(
            f"the hybrid's update ran out of device memory: a minibatch encodes about {images:,} images of "
            f"{cfg.image_size[0]}x{cfg.image_size[1]} (and the demos') and keeps their CNN activations. Set "
            f"--network.vision.checkpoint-images (e.g. 4096: chunks re-encoded instead of kept), or fewer "
            f"--ppo.minibatch-steps or --num-envs (on an 80 GB H100, blocks1's hybrid at 4096 worlds ran out in its "
            f"first update and 2048 ran: docs/results.md, session 31).\n{err}") from err


class _Background:
    """`fn` on a thread of its own and, on CUDA, a stream of its own that starts after the work queued so far; `join`
    returns its result (or raises its error) once its device work is done."""

    def __init__(self, fn: Callable[[], list[dict[str, float]]], device: torch.device) -> None:
        self._result: list[dict[str, float]] = []
        self._error: BaseException | None = None
        stream = torch.cuda.Stream(device) if device.type == "cuda" else None
        if stream is not None:
            stream.wait_stream(torch.cuda.current_stream(device))

        def run() -> None:
            try:
                with torch.cuda.stream(stream) if stream is not None else contextlib.nullcontext():
                    self._result = fn()
                if stream is not None:
                    stream.synchronize()
            except BaseException as e:  # raised again by join, on the loop's thread
                self._error = e

        self._thread = threading.Thread(target=run, name="asp-update", daemon=True)
        self._thread.start()

    def join(self) -> list[dict[str, float]]:
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._result


def _flatten_lstms(agent: nn.Module) -> None:
    """Put each LSTM's weights into one chunk again, so that cuDNN need not compact them at every call."""
    for module in agent.modules():
        if isinstance(module, nn.LSTM):
            module.flatten_parameters()


class Trainer:
    """Owns the worlds, the game, both agents with their PPO, buffers, the opponent pool and counters.

    Under several processes (ctx) the worlds, game and sampling use the seed cfg.seed + rank, the
    networks cfg.seed on every rank.
    """

    def __init__(self, cfg: TrainConfig, ctx: Context | None = None, game: SelfPlayGame | None = None) -> None:
        """`game`: the self-play game over its built backend (default: `build_game(cfg)`'s); its worlds must be
        cfg's num_envs worlds on this process's device."""
        self.cfg = cfg
        self.ctx = ctx or Context()
        self.device = self.ctx.device or torch.device(resolve_device(cfg.backend, cfg.device))
        seed = cfg.seed + self.ctx.rank
        torch.manual_seed(cfg.seed)
        self.game = game or build_game(cfg, self.device, seed)
        if self.game.num_envs != cfg.num_envs or self.game.sim.spec.num_objects != cfg.num_objects:
            raise ValueError(f"the game has {self.game.num_envs} worlds of {self.game.sim.spec.num_objects} objects; "
                             f"the config asks for {cfg.num_envs} of {cfg.num_objects}")
        self.sim, self.game_config = self.game.sim, self.game.config
        n, k = cfg.num_envs, cfg.num_objects
        self.cameras = {r: role_cameras(cfg, r) for r in (ALICE, BOB)}
        self.obs_keys = {r: STATE_KEYS + cams for r, cams in self.cameras.items()}
        dims = {r: role_dims(cfg, r) for r in (ALICE, BOB)}  # (robot, object) features
        self.agents = {r: ActorCritic(*dims[r], cfg.network, self.cameras[r], cfg.image_size).to(self.device)
                       for r in (ALICE, BOB)}
        self.init_update = self._init_from(cfg.init_from) if cfg.init_from and not cfg.resume else None
        shuffle = cfg.seed + 2 * self.ctx.rank
        self.ppo = {role: PPO(agent, dataclasses.replace(cfg.ppo, seed=shuffle + role), self.ctx.wrap(agent), self.ctx.reduce)
                    for role, agent in self.agents.items()}
        self.past = {r: copy.deepcopy(a) for r, a in self.agents.items()}
        self.past_pick = {ALICE: -1, BOB: -1}
        self.pool: list[dict[int, dict[str, Tensor]]] = []
        # What collection acts with: the agents, or under --async-update copies that take the weights after each update
        self.actors = {r: copy.deepcopy(a) for r, a in self.agents.items()} if cfg.async_update else self.agents
        self._pending: tuple[list[_RoleUpdate], float, _Background] | None = None
        for agent in (*self.past.values(), *(self.actors.values() if cfg.async_update else ())):
            _flatten_lstms(agent)  # a deep copy's LSTM weights lie apart: cuDNN would compact them at every call
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        rules = self.game_config
        bob_timeout = rules.bob_steps_per_object * k
        capacity = cfg.rollout_steps + max(bob_timeout, 2 * rules.alice_steps) + 2 * cfg.bptt
        lstm = (cfg.network.lstm_size, cfg.network.lstm_size)
        # Bob's goal image is the same for his whole turn: kept once per turn, in a ring of an eighth of the
        # buffer's steps (turns would have to average under 8 steps to outrun it).
        self.buffers = {r: RoleBuffer(capacity, n, dims[r][0], k, dims[r][1], cfg.bptt, lstm, self.device,
                                      self.cameras[r], cfg.image_size,
                                      turn_cameras=("goal",) if "goal" in self.cameras[r] else (),
                                      turn_slots=max(8, capacity // 8))
                        for r in (ALICE, BOB)}
        m = int(n * cfg.opponent_share / 2)
        self.current = {r: torch.ones(n, dtype=torch.bool, device=self.device) for r in (ALICE, BOB)}
        self.current[ALICE][n - 2 * m : n - m] = False
        self.current[BOB][n - m :] = False
        # Which envs play which version is fixed: each (role, version) is a static index (no device read).
        self.groups = {r: [(cur, ids) for cur, ids in ((True, c.nonzero().squeeze(-1)), (False, (~c).nonzero().squeeze(-1)))
                           if ids.numel()] for r, c in self.current.items()}
        self.past_role = {r: (~c).long() for r, c in self.current.items()}
        self.acting_rows_only = {r: bool(cams) for r, cams in self.cameras.items()}
        """whose networks act on the rows that act alone (a device read a group, so the hybrid's CNN encodes each env's
        images for one role, not both): a state policy runs on its whole group, masked, with no read"""
        self.goal_cache = "goal" in self.cameras[BOB]
        """Bob's goal image is encoded once a goal (and again when the weights change), its embedding kept per env
        for the rest of his turn, not encoded at every step"""
        self.goal_embedding = (torch.zeros(n, cfg.network.vision.embed_size, device=self.device) if self.goal_cache
                               else None)
        self.goal_stale = torch.ones(n, dtype=torch.bool, device=self.device)
        """the envs whose goal_embedding is not their goal image's under their Bob's acting weights"""
        self.update_count = 0
        self.env_steps = 0
        self.adam_steps = {"alice": 0, "bob": 0}
        self.start_episodes()

    def _init_from(self, path: str) -> int:
        """Load --init-from's Alice and Bob into the agents before their optimizers, DDP wrappers and past copies
        exist (so all start from them); returns the update of its run the weights are from."""
        weights, update = load_init_weights(Path(path), self.cfg)
        for role, agent in self.agents.items():
            try:
                agent.load_state_dict(state_into_hybrid(agent.state_dict(), weights[role]) if self.cfg.init_from_state
                                      else weights[role])
            except (RuntimeError, ValueError) as e:
                detail = " ".join(str(e).split())[:300]
                raise ValueError(f"--init-from {path}: {('Alice', 'Bob')[role]}'s weights do not fit this run's "
                                 f"networks ({detail})") from e
        return update

    # -- episodes and bookkeeping ---------------------------------------------------------

    def start_episodes(self) -> None:
        """Fresh episodes everywhere and empty buffers (at start, and at every checkpoint)."""
        n, dev, k = self.cfg.num_envs, self.device, self.cfg.num_objects
        self.game.reset()
        if self.cfg.stagger_starts:  # from the saved generator, so that a resumed run staggers as the saving run did
            self.game.stagger(torch.randint(0, self.game_config.alice_steps, (n,), generator=self.generator, device=dev))
        for buf in self.buffers.values():
            buf.clear()
        self.goal_stale.fill_(True)
        self.state = {r: a.initial_state(n, dev) for r, a in self.agents.items()}
        self.past_state = {r: a.initial_state(n, dev) for r, a in self.past.items()}
        self.fresh = {r: torch.ones(n, dtype=torch.bool, device=dev) for r in (ALICE, BOB)}
        self.alice_turn_start = torch.zeros(n, dtype=torch.long, device=dev)
        self.pending_goal = torch.zeros(n, dtype=torch.bool, device=dev)
        self._rollout_ready = False  # --async-update: a collected rollout that waits for its update
        self._demos: list[Demo] = []
        self._hindsight_demos = 0
        self.bob_memory = self.agents[BOB].policy.initial_state(n, dev)
        t = self.cfg.rollout_steps
        # A demo's goal, and Bob's memory as his turn on it began, stay the env's until Alice's next turn ends, at least
        # alice_steps later: when that is after the next flush, the flush reads them from the game and bob_memory (a
        # copy per step is ~50 MB (image) and 8 MB per 256 LSTM units at 4096 worlds)
        stored = t >= self.game_config.alice_steps

        def notes() -> dict[str, Tensor]:
            memory = {f"memory_{x}": torch.zeros(t, *m.shape, device=dev) for x, m in zip("hc", self.bob_memory,
                                                                                          strict=True)}
            return {"mask": torch.zeros(t, n, dtype=torch.bool, device=dev),
                    "start": torch.zeros(t, n, dtype=torch.long, device=dev),
                    "goal_pos": torch.zeros(t, n, k, 3, device=dev), "goal_quat": torch.zeros(t, n, k, 4, device=dev),
                    **(memory if stored else {})}

        # Demonstrations noted step by step, by whose turn they replay: Alice's (ABC) and, with --hindsight, Bob's own
        self._demo_at: dict[int, dict[str, Tensor]] = {}
        if self.cfg.abc:
            self._demo_at[ALICE] = notes()
        if self.cfg.hindsight:
            self._demo_at[BOB] = {**notes(), "length": torch.zeros(t, n, dtype=torch.long, device=dev)}
        if self.cfg.abc and "goal" in self.cameras[BOB] and stored:
            self._demo_at[ALICE]["goal_image"] = torch.zeros(t, n, *self.cfg.image_size, 3, dtype=torch.uint8, device=dev)
        self._demo_steps = 0
        self.game.prefetch()

    @property
    def demos(self) -> list[Demo]:
        """ABC demonstrations collected since the last update: Alice's relabelled turns (and Bob's, --hindsight)."""
        self._flush_demos()
        return self._demos

    # -- collection -----------------------------------------------------------------------

    @torch.no_grad()
    def collect_step(self) -> None:
        """One control step of every env: each acting role's policy (current or past) picks its action.

        No device read for a state policy: every network runs on its fixed group of envs, and the rows where its
        role is not acting are masked out of the actions, LSTM states and buffers. A hybrid policy's group is cut to
        the rows that act (acting_rows_only).
        """
        obs = self.game.observe()
        group = 2 * obs.role + torch.where(obs.role == ALICE, self.past_role[ALICE], self.past_role[BOB])
        order = torch.sort(group, stable=True).indices
        noise = self._noise(order)
        rows, stale = self._acting_rows(group, order) if any(self.acting_rows_only.values()) else ((), ())
        bins = torch.zeros(self.cfg.num_envs, ACTION_DIM, dtype=torch.long, device=self.device)
        for role, role_obs in ((ALICE, obs.alice), (BOB, obs.bob)):
            acting = obs.role == role
            for current, members in self.groups[role]:
                slot = 2 * role + (not current)
                ids = rows[slot] if self.acting_rows_only[role] else members
                if not ids.numel():
                    continue
                agent = self.actors[role] if current else self.past[role]
                states = self.state[role] if current else self.past_state[role]
                o, before, starts, mine = (_rows(role_obs, ids, self.obs_keys[role]), states.index(ids),
                                           self.fresh[role][ids], acting[ids])
                sees = o if role != BOB or not self.goal_cache else \
                    self._with_goal_embedding(agent, o, ids, stale[slot] if self.acting_rows_only[role] else None)
                a, logp, value, after = self._infer(agent, sees, before, starts, noise[ids])
                if role == BOB and current and self._demo_at:
                    self._note_memory(ids, mine & (self.game.turn_step[ids] == 0), starts, before)
                _set_rows(states, ids, AgentState(*(torch.where(mine.unsqueeze(-1), x, y) for x, y in zip(after, before,
                                                                                                        strict=True))))
                bins[ids] = torch.where(mine.unsqueeze(-1), a, bins[ids])
                if current:
                    self.buffers[role].add_where(ids, mine, o, a, logp, value, starts, before)
            self.fresh[role] &= ~acting
        info = self.game.step(bins_to_actions(bins))
        if self.goal_cache:
            self.goal_stale |= info.goal_set
        self.env_steps += self.cfg.num_envs * self.ctx.world_size
        self._record(info)

    def _acting_rows(self, group: Tensor, order: Tensor) -> tuple[tuple[Tensor, ...], list[int]]:
        """The envs (ascending) whose role acts in each group of `group` (N,) (Alice current, Alice past, Bob current,
        Bob past), from `order`, the envs sorted by group; and how many of each group's envs have a stale goal
        embedding. The hybrid's one device read a step: its CNNs then encode each env's images for one role alone."""
        counts = torch.zeros(8, dtype=torch.long, device=self.device)
        counts.index_add_(0, torch.cat([group, 4 + group]), torch.cat([torch.ones_like(group), self.goal_stale.long()]))
        host = counts.tolist()  # the hybrid's device read
        return order.split(host[:4]), host[4:]

    def _with_goal_embedding(self, agent: ActorCritic, obs: Obs, ids: Tensor, stale: int | None) -> Obs:
        """Bob's rows `obs` of envs `ids` with his goal's kept embedding beside its image (so the CNN skips it),
        encoding first the goals of the envs marked stale: `stale` of them (None: counted here, a device read)."""
        marked = self.goal_stale[ids]
        if stale is None:
            stale = int(marked.sum())  # the cache's device read (whole groups, not the acting rows alone)
        if stale:
            new = torch.argsort(marked.logical_not().to(torch.int32), stable=True)[:stale]
            self.goal_embedding[ids[new]] = agent.embed_camera(obs["goal"][new])
            self.goal_stale[ids[new]] = False
        return {**obs, "goal" + EMBEDDING_SUFFIX: self.goal_embedding[ids]}

    def _note_memory(self, ids: Tensor, first: Tensor, fresh: Tensor, before: AgentState) -> None:
        """Bob's policy memory in envs `ids` where his turn starts (`first`; zeros on a `fresh` episode): what the
        demos of this turn's goal start from, as he did (zeros where a past Bob plays: only the current one's is kept)."""
        turn, kept = first.unsqueeze(-1), (first & ~fresh).unsqueeze(-1)
        for memory, now in zip(self.bob_memory, (before.pi_h, before.pi_c), strict=True):
            memory[ids] = torch.where(turn, torch.where(kept, now, 0.0), memory[ids])

    def _noise(self, order: Tensor) -> Tensor:
        """(N, D, bins) uniform draws, one per env, in the order of the groups (`order`: Alice current, Alice past,
        Bob current, Bob past; envs ascending): the draws each acting group would have taken in turn."""
        net = self.cfg.network
        drawn = torch.rand(self.cfg.num_envs, net.action_dims, net.num_bins, generator=self.generator,
                           device=self.device)
        return torch.empty_like(drawn).index_copy_(0, order, drawn)

    @staticmethod
    def _infer(agent: ActorCritic, obs: Obs, state: AgentState, starts: Tensor, noise: Tensor
               ) -> tuple[Tensor, Tensor, Tensor, AgentState]:
        """ActorCritic.act for one step with its uniform draws given (a method apart, for bench's timing)."""
        return agent.act(obs, state, starts, noise=noise)

    def _record(self, info: object) -> None:
        """Rewards, turn ends and ABC demonstrations of one step into the buffers (masks only, no device read)."""
        cfg, alice, bob = self.cfg, self.buffers[ALICE], self.buffers[BOB]
        for role, buf in ((ALICE, alice), (BOB, bob)):
            acted = (info.role == role) & self.current[role]
            buf.add_reward_where(acted, info.reward)
            ended = acted & info.turn_end
            buf.end_turn_where(ended)
            if role == BOB:
                buf.finalize_where(ended)
            else:
                self.alice_turn_start = torch.where(ended, (alice.pos - self.game_config.alice_steps).clamp(min=0),
                                                    self.alice_turn_start)
        resolved = info.alice_reward_ready & self.current[ALICE]
        alice.add_reward_where(resolved, info.alice_reward)
        alice.finalize_where(resolved)
        demo = info.bob_failed if cfg.demo_filter else (resolved & (self.pending_goal | info.goal_set))
        self.pending_goal = (self.pending_goal | info.goal_set) & ~info.alice_reward_ready
        if self._demo_at:
            self._note_demos(
                demo & self.current[ALICE] & (alice.pos >= self.game_config.alice_steps),
                # --hindsight: Bob's own timed-out turns, their goal where he left the objects
                (info.role == BOB) & self.current[BOB] & info.turn_end & ~info.bob_success & ~info.faulted
                & (bob.pos >= self.game.goals.timeout) if cfg.hindsight else None)
        over = info.episode_end  # a faulted world's episode ends too
        for role, buf in ((ALICE, alice), (BOB, bob)):
            mine = over & self.current[role]
            buf.end_turn_where(mine)
            buf.finalize_where(mine)
            self.fresh[role] |= over
        self.pending_goal &= ~over

    def _note_demos(self, alice: Tensor, bob: Tensor | None) -> None:
        """Remember which envs' latest Alice turn is a demonstration (cut out of her buffer at the update) and, with
        --hindsight, which envs' Bob turn just timed out: a demonstration of reaching where he left the objects."""
        if self._demo_steps == self.cfg.rollout_steps:
            self._flush_demos()
        t = self._demo_steps
        for at in self._demo_at.values():
            if "memory_h" in at:
                at["memory_h"][t], at["memory_c"][t] = self.bob_memory
        if ALICE in self._demo_at:
            at = self._demo_at[ALICE]
            at["mask"][t], at["start"][t] = alice, self.alice_turn_start
            at["goal_pos"][t], at["goal_quat"][t] = self.game.goals.pos, self.game.goals.quat
            if "goal_image" in at:
                at["goal_image"][t] = self.game.goals.image
        if bob is not None:
            at, end, timeout = self._demo_at[BOB], self.game.bob_state, self.game.goals.timeout
            at["mask"][t], at["length"][t], at["start"][t] = bob, timeout, self.buffers[BOB].pos - timeout
            at["goal_pos"][t], at["goal_quat"][t] = end.obj_pos, end.obj_quat
        self._demo_steps += 1

    def _flush_demos(self) -> None:
        """The noted demonstrations, step by step in env order: Alice's relabelled turns (all steps in one read of the
        device), then Bob's."""
        if ALICE in self._demo_at and self._demo_steps:
            at = self._demo_at[ALICE]
            t, ids = at["mask"][: self._demo_steps].nonzero(as_tuple=True)
            self._add_demos(ALICE, ids, self._demo_memory(at, t, ids), at["start"][t, ids],
                            self.game_config.alice_steps, at["goal_pos"][t, ids], at["goal_quat"][t, ids],
                            self._demo_image(t, ids))
        for t in range(self._demo_steps) if BOB in self._demo_at else ():
            at = self._demo_at[BOB]
            ids = at["mask"][t].nonzero().squeeze(-1)
            for length in at["length"][t][ids].unique().tolist():
                same = ids[at["length"][t][ids] == length]
                kept, start, goal_pos, goal_quat = self._valid_hindsight(
                    same, at["start"][t][same], at["goal_pos"][t][same], at["goal_quat"][t][same])
                self._add_demos(BOB, kept, self._demo_memory(at, torch.full_like(kept, t), kept), start, length,
                                goal_pos, goal_quat)
        self._demo_steps = 0

    def _demo_memory(self, at: dict[str, Tensor], t: Tensor, ids: Tensor) -> LSTMState:
        """Bob's memory as the turns of the demos noted at steps t in envs `ids` began (the game's, where not kept)."""
        if "memory_h" in at:
            return at["memory_h"][t, ids], at["memory_c"][t, ids]
        return self.bob_memory[0][ids], self.bob_memory[1][ids]

    def _demo_image(self, t: Tensor, ids: Tensor) -> Tensor | None:
        """The goal images (M, H, W, 3) of the demos noted at steps t in envs `ids` (None without Bob's goal camera)."""
        if "goal" not in self.cameras[BOB]:
            return None
        at = self._demo_at[ALICE]
        return at["goal_image"][t, ids] if "goal_image" in at else self.game.goals.image[ids]

    def _add_demos(self, role: int, ids: Tensor, memory: LSTMState, start: Tensor, length: int, goal_pos: Tensor,
                   goal_quat: Tensor, goal_image: Tensor | None = None) -> None:
        """The `length`-step turns of `role` from `start` in these envs, with Bob's `memory` rows as they began,
        relabelled with the goal as Bob would see it: Alice's (ABC; with the hybrid policy her camera images and the
        goal's image (M, H, W, 3) on every step), or Bob's own timed-out ones (hindsight)."""
        if ids.numel() == 0:
            return
        obs, actions = self.buffers[role].segment(ids, start, length)
        objects = add_goal_features(obs["objects"][..., :OBJECT_DIM], None, None, goal_pos, goal_quat,
                                    mask=obs["obj_mask"], symmetric=self.game_config.goal.symmetric)
        demo = {**obs, "objects": objects}
        if role == ALICE and self.game_config.bob_time_left:  # as if Bob had taken Alice's steps: time running from 1
            steps = torch.arange(length, device=self.device).unsqueeze(1)
            timeout = self.game.goals.timeout_of(obs["obj_mask"][0])
            demo["robot"] = with_time_left(obs["robot"], time_left_share(steps, timeout.unsqueeze(0)))
        if goal_image is not None:
            demo["goal"] = goal_image.unsqueeze(0).expand(length, *goal_image.shape)
        self._demos.append(Demo(demo, actions, memory))
        self._hindsight_demos += len(ids) if role == BOB else 0

    def _valid_hindsight(self, ids: Tensor, start: Tensor, goal_pos: Tensor, goal_quat: Tensor
                         ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(envs, starts, goal positions, goal rotations) of the hindsight demos whose end is a goal Alice could have
        set from their turn's start (moved, on the table)."""
        buf = self.buffers[BOB]
        rows, mask = buf.obs["objects"][start, ids], buf.obs["obj_mask"][start, ids]
        check = validate_goal(rows[..., OBJ_POS], rows[..., OBJ_QUAT], goal_pos, goal_quat, mask,
                              self.game.sim.spec.table, self.game_config.goal)
        keep = check.valid.nonzero().squeeze(-1)
        return ids[keep], start[keep], goal_pos[keep], goal_quat[keep]

    # -- update ---------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        """PPO on each role's final steps (Bob also ABC on the demos collected since the last update).

        Under several processes all ranks take the same number of optimizer steps: a role is
        trained when any rank has steps for it, with the minibatch count all can split into, and
        a rank with none runs the same steps on an empty storage (zero gradient).
        """
        work, demos = self._prepare_update()
        return self._finish_update(work, demos, _learn(work, self.cfg))

    def collect_rollout(self) -> None:
        """cfg.rollout_steps steps of every world, with the acting weights."""
        for _ in range(self.cfg.rollout_steps):
            self.collect_step()

    def rollout_and_update(self) -> tuple[dict[str, float], float]:
        """One rollout and one update, as `asp train`'s loop runs them: (the update's metrics, the seconds until the
        rollout was collected). Under --async-update the rollout is collected beside the update of the one before
        (after fresh episodes, one rollout is collected first)."""
        start = time.perf_counter()
        if not self.cfg.async_update:
            self.collect_rollout()
            collected = time.perf_counter() - start
            return self.update(), collected
        if not self._rollout_ready:
            self.collect_rollout()
        self.start_update()
        self.collect_rollout()  # beside that update, with the weights from before it
        self._rollout_ready = True
        collected = time.perf_counter() - start
        return self.finish_update(), collected

    def start_update(self) -> None:
        """--async-update: this rollout's update, on a thread (and CUDA stream) of its own, while the next rollout
        is collected with the weights it had (finish_update waits for it)."""
        work, demos = self._prepare_update()
        self._pending = (work, demos, _Background(lambda: _learn(work, self.cfg), self.device))

    def finish_update(self) -> dict[str, float]:
        """Wait for start_update's update, then act with its weights from the next step on; its metrics."""
        work, demos, background = self._pending
        self._pending = None
        out = self._finish_update(work, demos, background.join())
        self._sync_actors()
        return out

    def _sync_actors(self) -> None:
        """--async-update's acting copies take the agents' weights (after an update, and a checkpoint's load)."""
        for role, actor in self.actors.items():
            if actor is not self.agents[role]:
                actor.load_state_dict(self.agents[role].state_dict())
        self.goal_stale.fill_(True)

    def _prepare_update(self) -> tuple[list[_RoleUpdate], float]:
        """Each role's storage, minibatch count and demos for this update, with the buffers moved past them (so that
        collection may go on while the update runs), and the count of Bob's demos."""
        self._flush_demos()
        work = []
        for role in (ALICE, BOB):
            ppo, buf = self.ppo[role], self.buffers[role]
            storage = buf.storage(ppo.config.gamma, ppo.config.gae_lambda)
            columns = self.ctx.min(None if storage is None else storage.num_envs)
            if columns is None:
                continue
            steps = 0 if storage is None else int(storage.mask.sum())
            batches = max(1, min(self._minibatches(steps), columns))
            demos = self._demo_storage() if role == BOB else None
            abc_scale = self.ctx.world_size / max(1, self.ctx.count(demos is not None)) if role == BOB else 1.0
            lost = float(buf.lost_steps) if buf.turn_obs else None
            work.append(_RoleUpdate(role, ppo, storage if storage is not None else buf.empty_storage(batches),
                                    storage is not None, steps, demos, abc_scale, batches, lost))
            if storage is not None:
                shift = buf.advance()
                if role == ALICE:
                    self.alice_turn_start -= shift
        demos, self._demos = float(sum(d.actions.shape[1] for d in self._demos)), []
        return work, demos

    def _finish_update(self, work: list[_RoleUpdate], demos: float, results: list[dict[str, float]]
                       ) -> dict[str, float]:
        """The update's metrics and what follows it: the counters, the pool, the next opponents."""
        out: dict[str, float] = {}
        for job, metrics in zip(work, results, strict=True):
            if not job.own:
                continue
            name = ("alice", "bob")[job.role]
            self.adam_steps[name] += int(metrics["adam_steps"])
            out.update({f"{name}/{k}": v for k, v in metrics.items()})
            out[f"{name}/steps"] = float(job.steps)
            out[f"{name}/reward_per_step"] = float(job.storage.rewards[job.storage.mask].mean())
            if job.lost_steps is not None:
                out[f"{name}/steps_without_goal_image"] = job.lost_steps
        if self.cfg.abc or self.cfg.hindsight:
            out["bob/demos"] = demos
        if self.cfg.hindsight:
            out["bob/hindsight_demos"], self._hindsight_demos = float(self._hindsight_demos), 0
        self.update_count += 1
        if self.cfg.pool_every and self.update_count % self.cfg.pool_every == 0:
            self.pool.append({r: _acting_weights(a) for r, a in self.agents.items()})
            del self.pool[: -self.cfg.pool_size]
        self._pick_opponents()
        self.goal_stale.fill_(True)  # new weights: Bob's goals are encoded again
        self.game.prefetch()
        return out

    def _demo_storage(self) -> DemoStorage | None:
        """The demos since the last update as one padded (L, M) storage (Alice's and Bob's turns differ in length)."""
        if not self._demos:
            return None
        length = max(d.actions.shape[0] for d in self._demos)

        def padded(x: Tensor) -> Tensor:
            return torch.cat([x, x.new_zeros(length - x.shape[0], *x.shape[1:])]) if x.shape[0] < length else x

        obs = {k: torch.cat([padded(d.obs[k]) for d in self._demos], 1) for k in self.obs_keys[BOB]}
        actions = torch.cat([padded(d.actions) for d in self._demos], 1)
        mask = torch.cat([padded(torch.ones(d.actions.shape[:2], dtype=torch.bool, device=self.device))
                          for d in self._demos], 1)
        memory = tuple(torch.cat([d.memory[i] for d in self._demos]) for i in range(2))
        return DemoStorage(obs, actions, mask, memory=memory, held=("goal",) if "goal" in obs else ())

    def _minibatches(self, steps: int) -> int:
        """Minibatches an epoch: the config's count, or with minibatch_steps the most that any process's `steps`
        (its finished steps) ask for (all processes take the same number of Adam steps)."""
        cfg = self.cfg.ppo
        if not cfg.minibatch_steps:
            return cfg.num_minibatches
        return self.ctx.max(math.ceil(steps / cfg.minibatch_steps))

    def _pick_opponents(self) -> None:
        """Past versions for the 20% of games against an old opponent (current weights until the pool fills)."""
        for role in (ALICE, BOB):
            self.past_pick[role] = int(self.rng.integers(len(self.pool))) if self.pool else -1
            self._load_past(role)

    def _load_past(self, role: int) -> None:
        pick = self.past_pick[role]
        weights = self.pool[pick][role] if pick >= 0 else _acting(self.agents[role].state_dict())
        missing, unexpected = self.past[role].load_state_dict(weights, strict=False)
        if unexpected or any(not k.startswith(VALUE_PREFIX) for k in missing):
            raise RuntimeError(f"a past {'Alice' if role == ALICE else 'Bob'} lacks weights it acts with: "
                               f"missing {missing}, unexpected {unexpected}")
        _flatten_lstms(self.past[role])

    # -- checkpoints ----------------------------------------------------------------------

    def state_dict(self) -> dict[str, object]:
        """Everything a resumed run needs to continue exactly.

        The top level is rank 0's view (a complete single-process checkpoint); under several
        processes "ranks" adds every rank's own random streams and opponent picks, gathered to
        rank 0 (a collective: every rank calls this).
        """
        state = {
            "config": dataclasses.asdict(self.cfg),
            "ppo": {r: p.state_dict() for r, p in self.ppo.items()},
            "pool": self.pool,
            "update_count": self.update_count,
            "env_steps": self.env_steps,
            "adam_steps": dict(self.adam_steps),
            **self._rank_state(),
        }
        if self.ctx.active:
            state["ranks"] = self.ctx.gather(self._rank_state())
        return state

    def _rank_state(self) -> dict[str, object]:
        """What differs between ranks: random streams and the opponents picked (the weights are shared)."""
        return {"rng": self.rng.bit_generator.state, "world_rng": self.game.rng_state(),
                "generator": self.generator.get_state(), "torch_rng": torch.get_rng_state(),
                "shuffle": {r: p.generator.get_state() for r, p in self.ppo.items()},
                "past_pick": dict(self.past_pick)}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore a checkpoint, then start fresh episodes exactly as the saving run did.

        Rank r > 0 takes its own entry of "ranks"; where the checkpoint has none (written by fewer
        processes) it keeps the fresh streams of seed cfg.seed + r.
        """
        for r, p in self.ppo.items():
            p.load_state_dict(state["ppo"][r])
        self._sync_actors()
        self.pool = [{r: _acting(w) for r, w in pair.items()} for pair in state["pool"]]
        self.update_count = int(state["update_count"])
        self.env_steps = int(state["env_steps"])
        self.adam_steps = dict(state.get("adam_steps", self.adam_steps))
        ranks = state.get("ranks") or []
        if self.ctx.rank == 0:
            self._load_rank_state(state)
        elif self.ctx.rank < len(ranks):
            self._load_rank_state(ranks[self.ctx.rank])
        for role in self.past:
            self._load_past(role)
        self.start_episodes()

    def _load_rank_state(self, own: dict[str, object]) -> None:
        self.rng.bit_generator.state = own["rng"]
        self.game.set_rng_state(own["world_rng"])
        self.generator.set_state(own["generator"])
        torch.set_rng_state(own["torch_rng"])
        for r, g in own.get("shuffle", {}).items():
            self.ppo[r].generator.set_state(g)
        self.past_pick.update(own.get("past_pick", {}))


class _StopSignals:
    """SIGTERM and a first Ctrl-C ask the loop to stop at the next update boundary (with a checkpoint);
    a second Ctrl-C stops at once, keeping the last checkpoint."""

    def __init__(self) -> None:
        self.name: str | None = None
        self.previous = {s: signal.signal(s, self._handle) for s in (signal.SIGTERM, signal.SIGINT)}

    def _handle(self, signum: int, frame: object) -> None:
        if signum == signal.SIGINT and self.name == "SIGINT":
            raise KeyboardInterrupt
        self.name = signal.Signals(signum).name
        if signum == signal.SIGINT:
            print("\nasp train: stopping at the end of this update (Ctrl-C again to stop now)", flush=True)

    def restore(self) -> None:
        """Put back the handlers the loop found."""
        for s, handler in self.previous.items():
            signal.signal(s, handler)


def _save(trainer: Trainer, run_dir: Path) -> None:
    """A checkpoint of the trainer, written by rank 0 (every rank takes part in gathering it)."""
    state = trainer.state_dict()
    if trainer.ctx.is_main:
        save_checkpoint(run_dir / "checkpoint.pt", state)


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) a training; returns the run directory with logs, metrics and checkpoint.pt."""
    validate_run_start(cfg)
    changes: list[str] = []
    if cfg.resume:
        run_dir = Path(cfg.resume)
        if not (run_dir / "checkpoint.pt").exists():
            raise ValueError(f"--resume {run_dir}: no checkpoint.pt there")
        saved = load_run_config(run_dir)
        cfg = resume_config(saved, cfg, run_dir)
        changes = resume_changes(saved, cfg)
    validate_train_config(cfg)
    entry = time.perf_counter()
    with processes(cfg.distributed, resolve_device(cfg.backend, cfg.device), cfg.dist_timeout) as ctx:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_dir = Path(ctx.broadcast(cfg.resume or cfg.run_dir or f"runs/{cfg.backend}-{cfg.preset}-{stamp}"))
        cfg = dataclasses.replace(cfg, run_dir=str(run_dir))  # its config, checkpoints and exports name it
        with claim_run_dir_on_main(ctx, run_dir, resume=bool(cfg.resume), force=cfg.force):
            if ctx.is_main and (changes or not cfg.resume):  # so that a later resume keeps what this one changed
                atomic_write_text(run_dir / "config.json", json.dumps(dataclasses.asdict(cfg), indent=2))
            return _run(cfg, ctx, run_dir, entry, changes)


def _run(cfg: TrainConfig, ctx: Context, run_dir: Path, entry: float, changes: list[str]) -> Path:
    """The training loop; under several processes every rank runs it in step and agrees when to stop."""
    trainer = Trainer(cfg, ctx)
    if cfg.resume:
        # On the CPU: random-generator states must stay CPU tensors; load_state_dict moves the rest.
        trainer.load_state_dict(load_checkpoint(run_dir / "checkpoint.pt"))
        if ctx.is_main:
            truncate_metrics(run_dir, trainer.update_count)
    logger = RunLogger(run_dir, cfg.total_env_steps, trainer.env_steps, cfg.progress) if ctx.is_main \
        else QuietLogger()
    if changes:
        logger.note(f"resumed at update {trainer.update_count} with {'; '.join(changes)}")
    if trainer.init_update is not None:
        logger.note(f"initialised Alice and Bob from {cfg.init_from} (update {trainer.init_update} of its run)")
    evaluator = HoldoutEvaluator(cfg, trainer.device) if cfg.eval_every and ctx.is_main else None
    stop = _StopSignals()
    start = time.perf_counter()
    saved_at = trainer.update_count if cfg.resume else -1
    adam_at_start = dict(trainer.adam_steps)
    finished = False
    try:
        while trainer.env_steps < cfg.total_env_steps:
            t0, before = time.perf_counter(), trainer.env_steps
            row, collect_s = trainer.rollout_and_update()
            t1 = t0 + collect_s
            probe(ctx, run_dir, trainer.update_count, trainer.agents)
            t2 = time.perf_counter()
            steps = trainer.env_steps - before
            row.update({f"game/{k}": v for k, v in trainer.game.metrics(ctx.reduce).items()})
            row.update({"time/collect_s": t1 - t0, "time/update_s": t2 - t1,
                        "time/collect_steps_per_s": steps / (t1 - t0), "time/steps_per_s": steps / (t2 - t0),
                        "time/wall_s": time.perf_counter() - start})
            for name in ("alice", "bob"):
                if f"{name}/adam_steps" in row:
                    row[f"{name}/adam_steps_per_s"] = row[f"{name}/adam_steps"] / (t2 - t0)
                row[f"{name}/adam_steps_total"] = float(trainer.adam_steps[name])
                # the steady rate: one update's own rate swings with the waves in which turns end
                row[f"{name}/mean_adam_steps_per_s"] = (trainer.adam_steps[name] - adam_at_start[name]) / (t2 - start)
            if evaluator and trainer.update_count % cfg.eval_every == 0:
                row.update(evaluator.run(trainer.agents[BOB], trainer.update_count))
            logger.log(trainer.update_count, trainer.env_steps, row)
            # Stop when the next iteration would end past the limit, counted from the command's start.
            now = time.perf_counter()
            late = bool(cfg.time_limit) and now - entry + (now - t0) > cfg.time_limit
            out_of_time, signalled = ctx.agree(late, stop.name is not None)
            if trainer.update_count % cfg.checkpoint_every == 0 or out_of_time or signalled:
                _save(trainer, run_dir)
                saved_at = trainer.update_count
                trainer.start_episodes()
            if out_of_time or signalled:
                logger.note(f"time limit of {cfg.time_limit:.0f} s reached" if out_of_time else
                            f"stopped by {stop.name or 'another rank'}: checkpoint at update {saved_at}")
                break
        finished = True
    finally:
        stop.restore()
        # Only a clean stop writes a checkpoint: after an error or a second Ctrl-C the last one stands.
        if trainer.update_count != saved_at and finished:
            _save(trainer, run_dir)
        logger.close()
    if stop.name == "SIGINT":
        raise KeyboardInterrupt
    final = {k: round(v, 3) for k, v in logger.last.items() if k.startswith("eval/") and k.endswith("success_rate")}
    logger.note(f"run directory: {run_dir}  (checkpoint.pt, metrics.jsonl, tb/)  final: {final}")
    return run_dir
