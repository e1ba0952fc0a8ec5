"""The multi-goal asymmetric self-play game (paper section 3, appendix A), batched over N worlds.

One world per episode. Alice and Bob each own a snapshot of the episode (both start at s0);
when an env's turn changes the game swaps the other role's snapshot in with `set_state`, so
every env is in its own phase at every step and no world idles. Per episode: Alice acts T
steps, her final object poses are the goal; an invalid goal ends the episode; otherwise Bob
acts from his own state until every object is at its goal or his timeout; after Bob's first
failure his remaining turns are skipped (failures, +5 for Alice) while Alice goes on from her
own last state; at most `goals_per_episode` goals.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import torch

from asp.backends.base import Backend, SimState, host_checks
from asp.game.goal_tracker import Counters, GoalTracker
from asp.game.goals import GoalConfig, objects_at_goal, validate_goal
from asp.game.observations import Obs, time_left_share
from asp.game.packed import Layout, PackedState
from asp.game.rewards import RewardConfig, alice_goal_reward, alice_timestep_reward
from asp.game.world import World

ALICE = 0
BOB = 1
NEAR_GAP = 0.035
"""metres between an object's side and the TCP where GameConfig.bob_starts_near starts Bob's turns"""


@dataclass(frozen=True)
class GameConfig:
    """The self-play game's rules; defaults are the paper's block setup (appendix B, table 3)."""

    alice_steps: int = 100
    """T: control steps of each of Alice's turns"""
    bob_steps_per_object: int = 200
    """Bob's timeout for a goal is this times the number of (unmasked) objects"""
    goals_per_episode: int = 5
    """goals Alice sets at most in one episode"""
    goal: GoalConfig = field(default_factory=GoalConfig)
    """success thresholds and rotation symmetry"""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Alice's reward variant"""
    cameras: tuple[str, ...] = ()
    """cameras rendered into both observations (e.g. front wrist); Bob also gets the goal image"""
    bob_time_left: bool = False
    """Bob also observes the share of his timeout still left, as a last robot feature (not in the paper)"""
    bob_starts_near: bool = False
    """a training aid, not in the paper: Bob's turns start with the TCP beside the object farthest from its
    goal, on the side away from the goal (holdouts still start him at s0's pose)"""

    def __post_init__(self) -> None:
        for name in ("alice_steps", "bob_steps_per_object", "goals_per_episode"):
            if getattr(self, name) < 1:
                raise ValueError(f"GameConfig.{name} must be >= 1, got {getattr(self, name)}")
        if isinstance(self.cameras, str):
            raise ValueError(f"GameConfig.cameras must be a tuple of names, e.g. ({self.cameras!r},)")
        if "goal" in self.cameras:
            raise ValueError("GameConfig.cameras must not name 'goal': Bob gets the goal image by himself")


class GameObs(NamedTuple):
    """Both roles' observations of every env, and whose turn it is."""

    role: torch.Tensor
    """(N,) long: 0 where it is Alice's turn, 1 where it is Bob's"""
    alice: Obs
    bob: Obs


class StepInfo(NamedTuple):
    """What happened in each env on one step; every field is (N,) (goals (N, K, .)) on the game device."""

    role: torch.Tensor
    """long: the role that acted on this step"""
    reward: torch.Tensor
    """float: the acting role's reward for this step"""
    turn_end: torch.Tensor
    """bool: the acting role's turn ended at this step"""
    episode_end: torch.Tensor
    """bool: the episode ended; the env already holds a fresh episode (Alice at a new s0)"""
    alice_reward: torch.Tensor
    """float: Alice's reward for her most recent goal, where alice_reward_ready"""
    alice_reward_ready: torch.Tensor
    """bool: that reward became known at this step (write it on the last step of her turn)"""
    goal_set: torch.Tensor
    """bool: Alice's turn ended with a valid goal"""
    goal_pos: torch.Tensor
    """float (N, K, 3): the goal she set (valid where goal_set)"""
    goal_quat: torch.Tensor
    """float (N, K, 4): the goal she set (valid where goal_set)"""
    bob_failed: torch.Tensor
    """bool: Alice's most recent goal was failed (timeout) or skipped by Bob: an ABC demonstration"""
    bob_success: torch.Tensor
    """bool: Bob's turn ended with success"""
    faulted: torch.Tensor
    """bool: the world went unstable; the episode was dropped (no reward for that turn) and reset"""


_PLAIN_COUNTS = ("alice_turns", "valid_goals", "out_of_zone", "bob_turns", "bob_successes", "skipped", "episodes",
                 "faults", "alice_rewards")
"""the game's counters that count worlds; then each fault kind's (faults_<kind>), then _WEIGHTED_COUNTS"""
_WEIGHTED_COUNTS = ("episode_goals", "alice_reward_sum", "bob_return_sum", "bob_turn_steps")
"""the counters that sum a value over some worlds"""


class SelfPlayGame:
    """N self-play episodes over one N-world backend; observe() and step() like a vector env."""

    def __init__(self, sim: Backend, config: GameConfig | None = None, seed: int = 0, lookahead: int = 16):
        """`lookahead`: steps the initial states sampled ahead last without reading the device (prefetch())."""
        self.config = config or GameConfig()
        self.world = World(sim, seed, self.config.cameras)
        self.sim = sim
        self.num_envs = sim.num_envs
        self.device = self.world.device
        self.render_goals_apart = host_checks(self.device)
        """draw the goal image of the worlds that just got a goal alone, found by a device read (a CPU engine draws
        each world apart); on a GPU every world's is drawn at once each step (warp's ray tracer draws every world
        anyway) and kept where a goal was just set, so that collection does not wait on the card"""
        self.initial = self.world.sample_ahead(self.num_envs, lookahead)
        self._fault_kinds = tuple(sorted(sim.fault_kinds()))
        self.counts = Counters((*_PLAIN_COUNTS, *(f"faults_{k}" for k in self._fault_kinds), *_WEIGHTED_COUNTS),
                               self.device)
        self.reset()

    # -- episodes -------------------------------------------------------------------------

    def reset(self) -> None:
        """Every env starts a new episode at a freshly sampled s0."""
        n, dev = self.num_envs, self.device
        self.initial.fill(n)
        s0 = self.initial.take(torch.ones(n, dtype=torch.bool, device=dev))
        self.sim.set_state(s0.state)
        state = self.sim.get_state()
        k = state.obj_pos.shape[1]
        dt = state.obj_pos.dtype
        self.layout = Layout.of(state)
        self.snapshots = PackedState.pack(state, self.layout).repeat(2)
        """Alice's and Bob's snapshots (2, N rows): where each next turn starts"""
        self.alice_state, self.bob_state = self.snapshots[ALICE].state, self.snapshots[BOB].state
        self.role = torch.zeros(n, dtype=torch.long, device=dev)
        self.turn_step = torch.zeros(n, dtype=torch.long, device=dev)
        self.goals_set = torch.zeros(n, dtype=torch.long, device=dev)
        self.bob_out = torch.zeros(n, dtype=torch.bool, device=dev)
        self.has_goal = torch.zeros(n, dtype=torch.bool, device=dev)
        self.goals = GoalTracker(n, k, self.config.goal, self.config.bob_steps_per_object, dev, dt,
                                 self.sim.spec.image_size if self.config.cameras else None)
        self.goals.timeout = self.goals.timeout_of(state.obj_mask)
        self.goal_out_of_zone = torch.zeros(n, dtype=torch.bool, device=dev)
        self.start_pos = state.obj_pos.clone()
        self.start_quat = state.obj_quat.clone()
        self.fresh = torch.zeros(n, dtype=torch.bool, device=dev)
        """envs whose new episode's snapshots wait for the next get_state (taken right after their set_state)"""
        self._fresh_pending = False

    def stagger(self, offsets: torch.Tensor) -> None:
        """Count each env's current Alice turn as `offsets` (N,) steps in (after reset): its first goal comes
        sooner, so that the envs' turns stop ending all at once."""
        if not bool(((offsets >= 0) & (offsets < self.config.alice_steps)).all()):
            raise ValueError(f"stagger offsets must lie in [0, {self.config.alice_steps})")
        self.turn_step = torch.where(self.role == ALICE, offsets.to(self.turn_step), self.turn_step)

    def prefetch(self) -> None:
        """Sample initial states ahead now (one device read), so that the next `lookahead` steps need none."""
        self.initial.fill()

    def rng_state(self) -> dict:
        """The world generator's state as of the episodes started so far (what a checkpoint keeps)."""
        return self.initial.rng_state()

    def set_rng_state(self, state: dict) -> None:
        """Restore the world generator (before reset(), as a resumed run does)."""
        self.initial.set_rng_state(state)

    def _take_fresh(self, state: SimState) -> None:
        """New episodes start from the state the backend holds after their set_state: both snapshots and
        the validation start take it (as get_state gives it back, e.g. quaternions renormalised)."""
        self.snapshots.where_(self.fresh, PackedState.pack(state, self.layout))
        m = self.fresh.view(-1, 1, 1)
        self.start_pos = torch.where(m, state.obj_pos.to(self.start_pos.dtype), self.start_pos)
        self.start_quat = torch.where(m, state.obj_quat.to(self.start_quat.dtype), self.start_quat)
        self.fresh = torch.zeros_like(self.fresh)
        self._fresh_pending = False

    # -- observing ------------------------------------------------------------------------

    def observe(self) -> GameObs:
        """Alice's and Bob's observations of every env's current world, and whose turn it is."""
        state = self.sim.get_state()
        if self._fresh_pending:
            self._take_fresh(state)
        time_left = time_left_share(self.turn_step, self.goals.timeout) if self.config.bob_time_left else None
        alice, bob = self.world.observe(self.goals.pos, self.goals.quat, self.has_goal,
                                        self.config.goal.symmetric, self.goals.image, state, time_left)
        return GameObs(self.role.clone(), alice, bob)

    # -- stepping -------------------------------------------------------------------------

    def step(self, action: torch.Tensor) -> StepInfo:
        """Apply each env's acting role's action (N, 6) in [-1, 1], score it, and change turns.

        Nothing here reads the device: every branch is a mask, every write a fixed-shape `where`.
        """
        cfg, n, dev = self.config, self.num_envs, self.device
        if self._fresh_pending:
            self._take_fresh(self.sim.get_state())
        self.sim.step(action.to(device=dev, dtype=torch.float32))
        role = self.role.clone()
        self.turn_step += 1
        state = self.sim.get_state()
        mask = state.obj_mask
        faulted = self.sim.faults().to(dev)
        alice = (role == ALICE) & ~faulted
        bob = (role == BOB) & ~faulted
        zeros_f = torch.zeros(n, dtype=torch.float32, device=dev)
        at_goal, unmoved, starts_at_goal = self._success_tests(state)

        # Bob: +1/-1 per object entering/leaving its goal, +5 and turn over when all are in.
        reward, success = self.goals.score(state, bob, at_goal)
        timeout = bob & ~success & (self.turn_step >= self.goals.timeout)
        bob_end = success | timeout
        self.bob_out |= timeout

        # Alice: after T steps her object poses are the goal; validate against her turn's start.
        alice_end = alice & (self.turn_step >= cfg.alice_steps)
        check = validate_goal(self.start_pos, self.start_quat, state.obj_pos, state.obj_quat, mask,
                              self.sim.spec.table, cfg.goal, unmoved)
        goal_set = alice_end & check.valid
        invalid = alice_end & ~check.valid
        skipped = goal_set & self.bob_out
        to_bob = goal_set & ~self.bob_out
        self._store_goal(goal_set, state, check.out_of_zone)

        # Alice's reward for a goal: known at Bob's turn end, at a skip, or at an invalid goal.
        self.goals.timeout = torch.where(skipped, self.goals.timeout_of(state.obj_mask), self.goals.timeout)
        alice_reward = self._alice_reward(bob_end, skipped, timeout)
        ready = bob_end | skipped | invalid
        alice_reward = torch.where(ready, alice_reward, zeros_f)

        full = self.goals_set >= cfg.goals_per_episode
        episode_end = faulted | invalid | ((skipped | bob_end) & full)
        to_alice = bob_end & ~full
        alice_again = skipped & ~full
        self.snapshots.where_(torch.stack([goal_set, bob_end]), PackedState.pack(state, self.layout))
        self._count(alice_end, goal_set, skipped, bob_end, success, episode_end, faulted, alice_reward, ready)
        self._change_turns(to_bob, to_alice, alice_again, episode_end, starts_at_goal)

        return StepInfo(
            role=role,
            reward=reward,
            turn_end=faulted | alice_end | bob_end,
            episode_end=episode_end,
            alice_reward=alice_reward,
            alice_reward_ready=ready,
            goal_set=goal_set,
            goal_pos=self.goals.pos.clone(),
            goal_quat=self.goals.quat.clone(),
            bob_failed=timeout | skipped,
            bob_success=success,
            faulted=faulted,
        )

    def _success_tests(self, state: SimState) -> tuple[torch.Tensor, ...]:
        """(N, K) each, from one objects_at_goal call over the three pose pairs a step tests (a third of the kernels
        of three calls; on a GPU each is a launch: docs/benchmarks.md, session 32): the objects of `state` at Bob's
        goal; Alice's objects still at her turn's start; and Bob's snapshot's objects at the goal Alice may set now
        (her objects in `state`), where his next turn starts."""
        bob, goals = self.bob_state, self.goals
        pos = torch.cat([state.obj_pos, self.start_pos, bob.obj_pos])
        quat = torch.cat([state.obj_quat, self.start_quat, bob.obj_quat])
        goal_pos = torch.cat([goals.pos, state.obj_pos, state.obj_pos])
        goal_quat = torch.cat([goals.quat, state.obj_quat, state.obj_quat])
        mask = torch.cat([state.obj_mask, state.obj_mask, bob.obj_mask])
        return objects_at_goal(pos, quat, goal_pos, goal_quat, mask, self.config.goal).chunk(3)

    def _store_goal(self, goal_set: torch.Tensor, state: SimState, out_of_zone: torch.Tensor) -> None:
        """Keep the goals Alice just set (and their images) as the envs' current goals."""
        self.goals.set_where(goal_set, state.obj_pos, state.obj_quat)
        self.goal_out_of_zone = torch.where(goal_set, out_of_zone, self.goal_out_of_zone)
        self.has_goal |= goal_set
        self.goals_set += goal_set.long()
        if self.goals.image is None:
            return
        if self.render_goals_apart:
            ids = goal_set.nonzero().squeeze(-1)  # the one device read, with cameras on a CPU engine only
            if ids.numel():
                self.goals.image[ids] = self.world.render_goal(ids)
        else:
            self.goals.image.copy_(torch.where(goal_set.view(-1, 1, 1, 1), self.world.render_goal(), self.goals.image))

    def _alice_reward(self, bob_end: torch.Tensor, skipped: torch.Tensor, timeout: torch.Tensor) -> torch.Tensor:
        """(N,) Alice's reward for her current goal where it is decided (Bob's turn over or skipped)."""
        valid = bob_end | skipped
        failed = timeout | skipped
        if self.config.reward.variant == "timestep":
            bob_steps = torch.where(failed, self.goals.timeout, self.turn_step)
            r = alice_timestep_reward(valid, self.goal_out_of_zone, bob_steps, self.config.alice_steps,
                                      self.config.reward.time_scale)
        else:
            r = alice_goal_reward(valid, self.goal_out_of_zone, failed)
        return r.float()

    def _change_turns(self, to_bob: torch.Tensor, to_alice: torch.Tensor, alice_again: torch.Tensor,
                      new_episode: torch.Tensor, starts_at_goal: torch.Tensor) -> None:
        """Swap the next role's snapshot into each env whose turn changed, in one state write; `starts_at_goal`: the
        objects of Bob's snapshot at the goal just set (_success_tests)."""
        s0 = self.initial.take(new_episode)
        bob_rows = PackedState.pack(self._beside_object(self.bob_state), self.layout) if self.config.bob_starts_near \
            else self.snapshots[BOB]
        rows = PackedState.where(to_bob, bob_rows, PackedState.where(to_alice, self.snapshots[ALICE], s0))
        self.sim.set_state_where(rows.state, to_bob | to_alice | new_episode)
        self.fresh = self.fresh | new_episode
        self._fresh_pending = True
        self.goals_set = torch.where(new_episode, 0, self.goals_set)
        self.bob_out &= ~new_episode
        self.has_goal &= ~new_episode
        changed = to_bob | to_alice | alice_again | new_episode
        self.turn_step = torch.where(changed, 0, self.turn_step)
        self.role = torch.where(to_bob, BOB, torch.where(to_alice | new_episode, ALICE, self.role))
        # Alice's turn starts from her own snapshot: validation compares against it (new episodes: _take_fresh).
        starts = (to_alice | alice_again).view(-1, 1, 1)
        self.start_pos = torch.where(starts, self.alice_state.obj_pos, self.start_pos)
        self.start_quat = torch.where(starts, self.alice_state.obj_quat, self.start_quat)
        self.goals.start_where(to_bob, self.bob_state, starts_at_goal)

    def _beside_object(self, state: SimState) -> SimState:
        """`state` with the robot at rest, its TCP at the table NEAR_GAP behind the object farthest from its
        goal (seen from the goal), pointing down, the gripper closed (open fingers would reach the object), the
        joints from the controller's IK (GameConfig.bob_starts_near)."""
        ctl, spec = self.world.controller, self.sim.spec
        to_goal = (self.goals.pos - state.obj_pos.to(self.goals.pos.dtype))[..., :2]
        far = torch.where(state.obj_mask, to_goal.norm(dim=-1), -1.0).argmax(-1)
        rows = torch.arange(self.num_envs, device=self.device)
        d = to_goal[rows, far]
        along_x = torch.zeros_like(d)
        along_x[:, 0] = 1.0  # any side will do for an object already at its goal's xy (made on the device, no copy)
        d = torch.where(d.norm(dim=-1, keepdim=True) > 1e-6, d, along_x)
        d = d / d.norm(dim=-1, keepdim=True)
        obj = state.obj_pos[rows, far].to(torch.float32)
        gap = NEAR_GAP + float(max(max(o.half_size[:2]) for o in spec.objects))
        z = torch.full_like(obj[:, 2], spec.table.height + spec.control.min_tcp_height)
        tcp = ctl.clip_pos(torch.cat([obj[:, :2] - gap * d.to(torch.float32), z.unsqueeze(-1)], -1))
        rot = torch.zeros(self.num_envs, 2, device=self.device)
        q = ctl.ik.yaw_pitch(tcp, rot, state.arm_target.to(torch.float32)).to(self.device)
        return replace(state, arm_qpos=q.to(state.arm_qpos.dtype), arm_qvel=torch.zeros_like(state.arm_qvel),
                       arm_target=q.to(state.arm_target.dtype), tcp_target_pos=tcp.to(state.tcp_target_pos.dtype),
                       tcp_target_rot=rot.to(state.tcp_target_rot.dtype),
                       finger_qpos=torch.full_like(state.finger_qpos, ctl.travel),
                       finger_qvel=torch.zeros_like(state.finger_qvel),
                       gripper_target=torch.full_like(state.gripper_target, ctl.travel),
                       pid_integral=torch.zeros_like(state.pid_integral))

    # -- metrics --------------------------------------------------------------------------

    def _count(self, alice_end: torch.Tensor, goal_set: torch.Tensor, skipped: torch.Tensor,
               bob_end: torch.Tensor, success: torch.Tensor, episode_end: torch.Tensor, faulted: torch.Tensor,
               alice_reward: torch.Tensor, ready: torch.Tensor) -> None:
        """The step's counts in two sums, the worlds each mask holds and the values where a mask holds: 16 kernels
        where a sum a count made 32 (on a GPU each costs the step about 4 us)."""
        ended = episode_end & ~faulted
        kinds = self.sim.fault_kinds()  # each kind the backend reports lies within faults()
        worlds = torch.stack([alice_end, goal_set, goal_set & self.goal_out_of_zone, bob_end, success, skipped, ended,
                              faulted, ready, *(kinds[k] for k in self._fault_kinds)]).sum(-1, dtype=torch.float64)
        values = torch.stack([self.goals_set.to(torch.float64), alice_reward.to(torch.float64),
                              self.goals.ret.to(torch.float64), self.turn_step.to(torch.float64)])
        summed = torch.where(torch.stack([ended, ready, bob_end, bob_end]), values, 0.0).sum(-1)
        self.counts.add_sums(torch.cat([worlds, summed]))

    def metrics(self, reduce: Callable[[torch.Tensor], torch.Tensor] | None = None) -> dict[str, float]:
        """Rates since the last call (then cleared); a rate with nothing counted yet is 0.

        success_rate = Bob's successes / goals Bob played (the paper's total_successes /
        total_goals: skipped goals are not played); goal_validity = valid goals / Alice's turns;
        out_of_zone_rate = out-of-zone goals / valid goals; goals_per_episode over episodes that
        ended without a fault; bob_reward_mean is per Bob turn, alice_reward_mean per decided goal; bob_goals and
        alice_goals are the counts under success_rate and goal_validity (what `asp report` pools them by).
        fault_rate = faulted / (faulted + completed) episodes; faults_<kind> counts each kind apart (a world
        can show several). With ``reduce`` (a sum over training processes) the counts, hence the rates,
        cover all of them.
        """
        c = self.counts.take(reduce)

        def rate(a: float, b: float) -> float:
            return a / b if b else 0.0

        return {
            "success_rate": rate(c["bob_successes"], c["bob_turns"]),
            "goal_validity": rate(c["valid_goals"], c["alice_turns"]),
            "out_of_zone_rate": rate(c["out_of_zone"], c["valid_goals"]),
            "goals_per_episode": rate(c["episode_goals"], c["episodes"]),
            "episodes": c["episodes"],
            "alice_reward_mean": rate(c["alice_reward_sum"], c["alice_rewards"]),
            "bob_reward_mean": rate(c["bob_return_sum"], c["bob_turns"]),
            "bob_turn_length": rate(c["bob_turn_steps"], c["bob_turns"]),
            "bob_goals": c["bob_turns"],
            "alice_goals": c["alice_turns"],
            "skipped_goals": c["skipped"],
            "faults": c["faults"],
            "fault_rate": rate(c["faults"], c["faults"] + c["episodes"]),
            **{f"faults_{k}": c[f"faults_{k}"] for k in self._fault_kinds},
        }
