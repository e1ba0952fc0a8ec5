"""Bob-only evaluation on a holdout task: the holdout's goals in sequence (`HoldoutGame`), and `play_holdout`.

An episode starts at a sampled s0 and presents `goals_per_episode` goals one after the other
from wherever Bob left the world; a goal ends on success (every object within the thresholds,
+5) or at Bob's timeout (a failure, which ends the episode when the holdout says so). The
success rate is the paper's total_successes / total_goals.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import torch

from asp.backends import make_backend
from asp.backends.base import Backend, SimState
from asp.game.game import BOB, GameObs, StepInfo
from asp.game.goal_tracker import Counters, GoalTracker
from asp.game.goals import all_at_goal, objects_at_goal
from asp.game.holdouts.goals import sample_goals
from asp.game.holdouts.spec import Holdout, load_holdout
from asp.game.observations import Obs, time_left_share
from asp.game.world import World

PolicyFn = Callable[[Obs, torch.Tensor], torch.Tensor]
"""policy(bob_obs, episode_start) -> (N, 6) float actions in [-1, 1]; episode_start (N,) bool marks
envs whose observation is the first of a new episode (reset recurrent memory there)."""

MAX_GOAL_DRAWS = 20

_COUNTERS = ("goals", "successes", "episodes", "episode_successes", "faults", "goal_reward_sum",
             "success_steps", "first_goals", "first_successes")


def check_holdout_scene(sim: Backend, holdout: Holdout) -> None:
    """Raise ValueError unless the backend's scene has the holdout's objects."""
    k = sim.spec.num_objects
    if k != holdout.num_objects:
        raise ValueError(f"holdout {holdout.name} needs {holdout.num_objects} objects, the scene has {k}; "
                         f"build the backend from holdout.scene()")
    lettered = all(o.lettered for o in sim.spec.objects)
    if lettered != holdout.lettered:
        raise ValueError(f"holdout {holdout.name} needs lettered={holdout.lettered} blocks; "
                         f"build the backend from holdout.scene()")
    if holdout.goal.kind == "pick-and-place":
        top = sim.spec.table.area_height - 2 * max(o.half_size[2] for o in sim.spec.objects)
        if holdout.goal.air_height[1] > top:
            raise ValueError(f"holdout {holdout.name}: goal.air_height {holdout.goal.air_height[1]} m leaves "
                             f"the placement area (at most {top:.3f} m)")


class HoldoutGame:
    """N holdout episodes over one N-world backend; Bob always acts (role 1)."""

    def __init__(self, sim: Backend, holdout: Holdout | str, seed: int = 0, cameras: tuple[str, ...] = (),
                 auto_reset: bool = True, time_left: bool = False):
        """`time_left`: Bob's robot row ends with the share of his timeout left (GameConfig.bob_time_left)."""
        self.holdout = holdout if isinstance(holdout, Holdout) else load_holdout(holdout)
        check_holdout_scene(sim, self.holdout)
        self.sim = sim
        self.world = World(sim, seed, cameras)
        self.goal_cfg = self.holdout.goal_config()
        self.num_envs = sim.num_envs
        self.device = self.world.device
        self.auto_reset = auto_reset
        self.time_left = time_left
        n, k, dev = self.num_envs, sim.spec.num_objects, self.device
        self.active = torch.zeros(n, dtype=torch.bool, device=dev)
        self.turn_step = torch.zeros(n, dtype=torch.long, device=dev)
        self.goal_index = torch.zeros(n, dtype=torch.long, device=dev)
        self.successes = torch.zeros(n, dtype=torch.long, device=dev)
        self.goals = GoalTracker(n, k, self.goal_cfg, self.holdout.bob_steps_per_object, dev, torch.float64,
                                 sim.spec.image_size if cameras else None)
        self.counts = Counters(_COUNTERS, dev)
        self.reset()

    def reset(self, env_ids: torch.Tensor | None = None) -> None:
        """Start new episodes (fresh s0 and a first goal) in env_ids (default: every env)."""
        ids = torch.arange(self.num_envs, device=self.device) if env_ids is None else env_ids.to(self.device)
        if ids.numel() == 0:
            return
        self.sim.set_state(self.world.sample_initial(ids.numel()), ids)
        self.active[ids] = True
        self.goal_index[ids] = 0
        self.successes[ids] = 0
        self._new_goals(ids)

    def _new_goals(self, ids: torch.Tensor) -> None:
        """Draw the next goal for env ids from their current world (never one already achieved)."""
        state = self.sim.get_state()
        cur = state.index(ids)
        todo = torch.arange(ids.numel())
        pos = torch.zeros(ids.numel(), *self.goals.pos.shape[1:], dtype=torch.float64)
        quat = torch.zeros(ids.numel(), *self.goals.quat.shape[1:], dtype=torch.float64)
        for _ in range(MAX_GOAL_DRAWS):
            p, q = sample_goals(self.holdout, self.sim.spec, self.world.rng, cur.obj_pos[todo].cpu(),
                                cur.obj_quat[todo].cpu())
            pos[todo], quat[todo] = p, q
            done = all_at_goal(objects_at_goal(cur.obj_pos[todo].cpu().double(), cur.obj_quat[todo].cpu().double(),
                                               p, q, cur.obj_mask[todo].cpu(), self.goal_cfg), cur.obj_mask[todo].cpu())
            todo = todo[done]
            if todo.numel() == 0:
                break
        self.goals.pos[ids] = pos.to(self.device)
        self.goals.quat[ids] = quat.to(self.device)
        self.turn_step[ids] = 0
        picked = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device).index_fill_(0, ids, True)
        self.goals.start_where(picked, state)
        if self.goals.image is not None:
            self._render_goals(ids, state)

    def _render_goals(self, ids: torch.Tensor, state: SimState) -> None:
        """Goal images: show each world its goal poses (robot hidden), render, put the world back."""
        now = state.index(ids)
        shown = replace(now, obj_pos=self.goals.pos[ids].to(now.obj_pos.dtype),
                        obj_quat=self.goals.quat[ids].to(now.obj_quat.dtype),
                        obj_linvel=torch.zeros_like(now.obj_linvel), obj_angvel=torch.zeros_like(now.obj_angvel))
        self.sim.set_state(shown, ids)
        img = self.world.render_goal(ids)
        self.sim.set_state(state.index(ids), ids)
        assert self.goals.image is not None
        self.goals.image[ids] = img

    def observe(self) -> GameObs:
        """Bob's (and, for symmetry with the self-play game, Alice's) observations; role is always Bob."""
        time_left = time_left_share(self.turn_step, self.goals.timeout) if self.time_left else None
        alice, bob = self.world.observe(self.goals.pos, self.goals.quat, self.active, self.goal_cfg.symmetric,
                                        self.goals.image, time_left=time_left)
        return GameObs(torch.full((self.num_envs,), BOB, dtype=torch.long, device=self.device), alice, bob)

    def step(self, action: torch.Tensor) -> StepInfo:
        """Apply Bob's actions (N, 6); score, end goals and episodes; inactive envs report nothing.

        In the StepInfo, turn_end marks a goal's end, bob_failed its timeout, and goal_set the envs
        whose next observation carries a new goal; the Alice fields are always zero.
        """
        n, dev = self.num_envs, self.device
        action = action.to(device=dev, dtype=torch.float32)
        self.sim.step(torch.where(self.active.unsqueeze(-1), action, torch.zeros_like(action)))
        self.turn_step += 1
        state = self.sim.get_state()
        raw_faults = self.sim.faults().to(dev)
        faulted = raw_faults & self.active
        bob = self.active & ~faulted
        reward, success = self.goals.score(state, bob)
        failed = bob & ~success & (self.turn_step >= self.goals.timeout)
        goal_end = success | failed
        self.goal_index += goal_end.long()
        self.successes += success.long()
        last = self.goal_index >= self.holdout.goals_per_episode
        episode_end = faulted | (failed & self.holdout.terminate_on_failure) | (goal_end & last)
        ended = episode_end & ~faulted
        first = self.goal_index == 1
        self.counts.add(
            goal_end.sum(), success.sum(), ended.sum(), self.successes[ended].sum(), faulted.sum(),
            self.goals.ret[goal_end].to(torch.float64).sum(), self.turn_step[success].sum(), (goal_end & first).sum(),
            (success & first).sum())
        next_goal = goal_end & ~episode_end
        if next_goal.any():
            self._new_goals(next_goal.nonzero().squeeze(-1))
        self.active &= ~episode_end
        if self.auto_reset and episode_end.any():
            self.reset(episode_end.nonzero().squeeze(-1))
        idle_faults = raw_faults & ~self.active
        if idle_faults.any():
            self.sim.set_state(self.world.sample_initial(int(idle_faults.sum())), idle_faults.nonzero().squeeze(-1))
        no = torch.zeros(n, dtype=torch.bool, device=dev)
        return StepInfo(
            role=torch.full((n,), BOB, dtype=torch.long, device=dev),
            reward=reward,
            turn_end=goal_end | faulted,
            episode_end=episode_end,
            alice_reward=torch.zeros(n, device=dev),
            alice_reward_ready=no,
            goal_set=next_goal | (episode_end & self.active),
            goal_pos=self.goals.pos.clone(),
            goal_quat=self.goals.quat.clone(),
            bob_failed=failed,
            bob_success=success,
            faulted=faulted,
        )

    def metrics(self) -> dict[str, float]:
        """Counts and rates since the last call (then cleared): success_rate = successes / goals."""
        c = self.counts.take()
        goals, eps = c["goals"], c["episodes"]
        first, later = c["first_goals"], c["goals"] - c["first_goals"]
        later_successes = c["successes"] - c["first_successes"]
        return {
            "success_rate": c["successes"] / goals if goals else 0.0,
            "goals": goals,
            "successes": c["successes"],
            "first_success_rate": c["first_successes"] / first if first else 0.0,
            "first_goals": first,
            "first_successes": c["first_successes"],
            "later_success_rate": later_successes / later if later else 0.0,
            "later_goals": later,
            "later_successes": later_successes,
            "episodes": eps,
            "successes_per_episode": c["episode_successes"] / eps if eps else 0.0,
            "goal_reward_mean": c["goal_reward_sum"] / goals if goals else 0.0,
            "steps_to_success": c["success_steps"] / c["successes"] if c["successes"] else 0.0,
            "faults": c["faults"],
        }


def play_holdout(sim: Backend, holdout: Holdout | str, policy: PolicyFn, episodes: int, seed: int = 0,
             cameras: tuple[str, ...] = (), time_left: bool = False) -> dict[str, float]:
    """Run `episodes` holdout episodes split evenly over the backend's envs; the holdout's metrics.

    Each env plays a fixed quota of episodes (so short, failed episodes are not over-counted);
    a faulted episode uses up its slot and is reported under "faults". Adds "steps" (batched steps run).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    game = HoldoutGame(sim, holdout, seed=seed, cameras=cameras, auto_reset=False, time_left=time_left)
    n, dev = game.num_envs, game.device
    quota = torch.full((n,), episodes // n, dtype=torch.long, device=dev)
    quota[: episodes % n] += 1
    game.active &= quota > 0
    quota -= game.active.long()
    start = game.active.clone()
    steps = 0
    with torch.no_grad():
        while game.active.any():
            action = policy(game.observe().bob, start)
            info = game.step(action)
            steps += 1
            again = info.episode_end & (quota > 0)
            game.reset(again.nonzero().squeeze(-1))
            quota -= again.long()
            start = again
    out = game.metrics()
    out["steps"] = float(steps)
    return out


def make_holdout_backend(holdout: Holdout | str, backend: str = "mujoco", num_envs: int = 1,
                         device: str | torch.device = "cpu", seed: int = 0, **scene_kwargs: object) -> Backend:
    """A backend of the holdout's block scene, ready for HoldoutGame or play_holdout."""
    h = holdout if isinstance(holdout, Holdout) else load_holdout(holdout)
    return make_backend(backend, h.scene(**scene_kwargs), num_envs=num_envs, device=device, seed=seed)
