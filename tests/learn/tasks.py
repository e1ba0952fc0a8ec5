"""Small Bob tasks on the real mujoco backend, for the learning gates: observations, network and PPO end to end.

`NearBlockPush`: the TCP starts beside a block with the gripper closed; the goal is the block
pushed GOAL_SHIFT further along the line from the TCP through the block; a turn ends at success
(Bob's reward table: +1 entering, -1 leaving, +5 all in place) or after TIMEOUT steps. The TCP
starts from a few precomputed poses (one IK solve each, at construction). With `time_left`, Bob's robot row
ends with the share of the timeout left (`GameConfig.bob_time_left`), for bench/time_left_nearblock.py.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import torch

from asp.actions import bins_to_actions
from asp.backends import make_backend
from asp.game.goals import GoalConfig, all_at_goal, objects_at_goal
from asp.game.observations import BOB_OBJECT_DIM, BOB_ROBOT_DIM, ROBOT_DIM, Obs, time_left_share
from asp.game.rewards import bob_object_reward, bob_success_reward
from asp.game.world import World
from asp.learn.buffer import RoleBuffer
from asp.learn.networks import ActorCritic, NetworkConfig
from asp.learn.ppo import PPO, PPOConfig
from asp.robot.ik import home_qpos
from asp.scene import TableSpec, blocks

TIMEOUT = 30
GOAL_SHIFT = 0.08
"""metres between the block's start and its goal"""
TCP_GAP = 0.06
"""metres from the TCP to the block's centre at the start"""
START_OFFSETS = ((0.0, 0.0), (0.1, 0.1), (-0.1, 0.1), (0.1, -0.1), (-0.1, -0.1))
"""TCP start points relative to the placement area's centre"""


def outward_cosine(start_xy: torch.Tensor, goal_xy: torch.Tensor, table: TableSpec) -> torch.Tensor:
    """(M,) cosine between each move (start to goal, in the table's plane) and the way out from the placement area's
    centre, under the robot's home pose, to its start: positive for a move that leads away from under the robot."""
    centre = torch.tensor([table.area_center_x, table.area_center_y], dtype=start_xy.dtype)
    return torch.nn.functional.cosine_similarity(goal_xy - start_xy, start_xy - centre, dim=-1)


class NearBlockPush:
    """N worlds of the near-block push task on mujoco; observe() gives Bob's observation."""

    def __init__(self, num_envs: int, seed: int = 0, time_left: bool = False, spread: float = 0.0,
                 reach: tuple[float, float] = (GOAL_SHIFT, GOAL_SHIFT), turn: float = 0.0, timeout: int = TIMEOUT,
                 from_home: bool = False) -> None:
        """`spread`, `reach`, `turn` (bench/varied_goals.py) draw each goal off the push line by up to `spread` rad,
        `reach` metres from the block, turned up to `turn` rad; the defaults are the gate's straight push. `timeout`:
        steps of a turn; `from_home`: the robot starts at the home pose, gripper open, as Bob's self-play turns do."""
        self.spec = blocks(1)
        self.sim = make_backend("mujoco", self.spec, num_envs=num_envs, seed=seed)
        self.world = World(self.sim, seed)
        self.n = num_envs
        self.time_left = time_left
        self.timeout = timeout
        self.from_home = from_home
        self.spread, self.reach, self.turn = spread, reach, turn
        self.goal_cfg = GoalConfig(symmetric=True)
        self.g = torch.Generator().manual_seed(seed)
        t, g = self.spec.table, self.spec.gripper
        z = t.height + self.spec.control.min_tcp_height + 0.001
        self.starts = torch.tensor([(t.area_center_x + dx, t.area_center_y + dy, z) for dx, dy in START_OFFSETS],
                                   dtype=torch.float64)
        self.start_q = torch.stack([home_qpos(self.spec.arm, g, tuple(p.tolist())) for p in self.starts])
        self.block_z = t.height + self.spec.objects[0].half_size[2]
        self.closed = g.finger_travel
        self.goal_pos = torch.zeros(num_envs, 1, 3, dtype=torch.float64)
        self.goal_quat = torch.zeros(num_envs, 1, 4, dtype=torch.float64)
        self.t = torch.zeros(num_envs, dtype=torch.long)
        self.at_goal = torch.zeros(num_envs, 1, dtype=torch.bool)
        self.start_gap = torch.zeros(num_envs, dtype=torch.float64)
        """metres from each world's block to its goal at the start of its turn"""
        self.outward = torch.zeros(num_envs, dtype=torch.float64)
        """outward_cosine of each goal's push: positive where it leads away from under the robot's home pose"""
        self.state = self.sim.get_state()
        """the state after the last step"""
        self.reset(torch.ones(num_envs, dtype=torch.bool))

    def reset(self, which: torch.Tensor) -> None:
        """New starts in the envs where `which` is True."""
        ids = which.nonzero().squeeze(-1)
        if ids.numel() == 0:
            return
        m = ids.numel()
        pick = torch.randint(len(self.starts), (m,), generator=self.g)
        angle = torch.randint(4, (m,), generator=self.g).double() * (math.pi / 2)
        d = torch.stack([angle.cos(), angle.sin(), torch.zeros_like(angle)], -1)
        tcp = self.starts[pick]
        block = tcp + TCP_GAP * d
        block[:, 2] = self.block_z
        yaw = angle / 2  # a quaternion's half-angle: the block turned to face the push
        quat = torch.stack([yaw.cos(), torch.zeros_like(yaw), torch.zeros_like(yaw), yaw.sin()], -1)
        s = self.world.sample_initial(m)
        s = dataclasses.replace(s, obj_pos=block.unsqueeze(1).to(s.obj_pos.dtype), obj_quat=quat.unsqueeze(1).to(s.obj_quat.dtype))
        if not self.from_home:
            s = dataclasses.replace(
                s, arm_qpos=self.start_q[pick].to(s.arm_qpos.dtype), arm_target=self.start_q[pick].to(s.arm_target.dtype),
                tcp_target_pos=tcp.to(s.tcp_target_pos.dtype),
                finger_qpos=torch.full((m, 2), self.closed, dtype=s.finger_qpos.dtype),
                gripper_target=torch.full((m,), self.closed, dtype=s.gripper_target.dtype))
        self.sim.set_state(s, env_ids=ids)
        if (self.spread, self.reach, self.turn) == (0.0, (GOAL_SHIFT, GOAL_SHIFT), 0.0):
            self.goal_pos[ids] = (block + GOAL_SHIFT * d).unsqueeze(1)
            self.goal_quat[ids] = quat.unsqueeze(1)
        else:
            def draw(low: float, high: float) -> torch.Tensor:
                return low + (high - low) * torch.rand(m, generator=self.g, dtype=torch.float64)

            off = angle + draw(-self.spread, self.spread)
            way = torch.stack([off.cos(), off.sin(), torch.zeros_like(off)], -1)
            self.goal_pos[ids] = (block + draw(*self.reach).unsqueeze(-1) * way).unsqueeze(1)
            gyaw = yaw + draw(-self.turn, self.turn) / 2
            self.goal_quat[ids] = torch.stack([gyaw.cos(), torch.zeros_like(gyaw), torch.zeros_like(gyaw),
                                               gyaw.sin()], -1).unsqueeze(1)
        self.t[ids] = 0
        self.at_goal[ids] = False
        self.start_gap[ids] = (self.goal_pos[ids, 0] - block).norm(dim=-1)
        self.outward[ids] = outward_cosine(block[:, :2], self.goal_pos[ids, 0, :2], self.spec.table)

    def observe(self, goal_pos: torch.Tensor | None = None) -> Obs:
        """Bob's observation of every world (robot, objects with goal features, obj_mask); `goal_pos` (N, 1, 3), where
        given, stands in for the goals' positions."""
        left = time_left_share(self.t, torch.full_like(self.t, self.timeout)) if self.time_left else None
        goal_pos = self.goal_pos if goal_pos is None else goal_pos
        _, bob = self.world.observe(goal_pos, self.goal_quat, torch.ones(self.n, dtype=torch.bool),
                                    symmetric=True, goal_image=None, time_left=left)
        return {k: bob[k] for k in ("robot", "objects", "obj_mask")}

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Act; return (reward, done, success), each (N,); done envs are not reset here."""
        self.sim.step(actions)
        state = self.state = self.sim.get_state()
        at = objects_at_goal(state.obj_pos.double(), state.obj_quat.double(), self.goal_pos, self.goal_quat,
                             state.obj_mask, self.goal_cfg)
        success = all_at_goal(at, state.obj_mask)
        reward = bob_object_reward(at, self.at_goal, state.obj_mask) + bob_success_reward(success)
        self.at_goal = at
        self.t += 1
        done = success | (self.t >= self.timeout) | self.sim.faults()
        return reward.float(), done, success


def small_bob(seed: int = 0, time_left: bool = False) -> ActorCritic:
    """Bob's network at a size that trains in seconds on two cores."""
    torch.manual_seed(seed)
    return ActorCritic(BOB_ROBOT_DIM if time_left else ROBOT_DIM, BOB_OBJECT_DIM, NetworkConfig(embed_size=64, hidden_size=64, mlp_layers=1,
                                                                lstm_size=64))


def success_rate(task: NearBlockPush, agent: ActorCritic, steps: int = 60, seed: int = 1) -> float:
    """Finished turns that succeeded, over `steps` steps of every world from fresh starts (sampled actions)."""
    return turn_outcomes(task, agent, steps, seed).success


class TurnOutcomes(NamedTuple):
    """What Bob's finished turns did, stage by stage: reach the block, move it to the goal's place, match the goal."""

    success: float
    """share of the turns that ended at the goal"""
    closest: float
    """median over the turns of the TCP's closest approach to the block, in m"""
    progress: float
    """median over the turns of the share of the block's start distance to its goal that it was moved closer"""
    placed: float
    """share of the turns that ended with the block within the position threshold, whatever its rotation"""


def turn_outcomes(task: NearBlockPush, agent: ActorCritic, steps: int = 60, seed: int = 1) -> TurnOutcomes:
    """The outcomes of the turns finished in `steps` steps of every world from fresh starts (sampled actions): they
    tell a Bob who does not reach the block from one who reaches but does not push it home."""
    return summarize(turn_records(task, agent, steps, seed), task.goal_cfg.pos_threshold)


TURN_COLUMNS = ("closest", "progress", "gap", "success", "outward")
"""the columns of turn_records: the TCP's closest approach to the block (m), the share of the block's start distance
to its goal it was moved closer, its final distance (m), 1 at success, and the goal's NearBlockPush.outward"""


def turn_records(task: NearBlockPush, agent: ActorCritic, steps: int = 60, seed: int = 1) -> torch.Tensor:
    """(turns, len(TURN_COLUMNS)) one row per turn finished in `steps` steps of every world from fresh starts."""
    n = task.n
    task.reset(torch.ones(n, dtype=torch.bool))
    state, fresh = agent.initial_state(n), torch.ones(n, dtype=torch.bool)
    gen = torch.Generator().manual_seed(seed)
    closest = torch.full((n,), math.inf, dtype=torch.float64)
    ends = []
    with torch.no_grad():
        for _ in range(steps):
            a, _, _, state = agent.act(task.observe(), state, fresh, generator=gen)
            _, done, success = task.step(bins_to_actions(a))
            tcp, _ = task.sim.tcp_pose()
            block = task.state.obj_pos[:, 0].double()
            closest = torch.minimum(closest, (tcp.double() - block).norm(dim=-1))
            gap = (block - task.goal_pos[:, 0]).norm(dim=-1)
            ends.append(torch.stack([closest, 1 - gap / task.start_gap, gap, success.double(), task.outward], -1)[done])
            closest[done] = math.inf
            task.reset(done)
            fresh = done
    return torch.cat(ends)


def summarize(records: torch.Tensor, pos_threshold: float) -> TurnOutcomes:
    """TurnOutcomes of turn_records' rows (or of a subset of them)."""
    if records.numel() == 0:
        return TurnOutcomes(0.0, math.nan, math.nan, 0.0)
    median = records[:, :2].median(dim=0).values
    placed = float((records[:, 2] < pos_threshold).double().mean())
    return TurnOutcomes(float(records[:, 3].mean()), float(median[0]), float(median[1]), placed)


class GoalSensitivity(NamedTuple):
    """How much of what Bob's policy says depends on the goal (both in nats, summed over the action heads)."""

    kl: float
    """mean KL between his action distribution for each goal and for that goal mirrored through the block"""
    from_uniform: float
    """mean KL from the uniform policy to his (the entropy below its maximum): all that the policy says"""


def goal_sensitivity(task: NearBlockPush, agent: ActorCritic, steps: int = 30, seed: int = 1) -> GoalSensitivity:
    """How much Bob's policy depends on where the goal is, along `steps` steps of his own turns from fresh starts:
    `kl` is 0 for a Bob who ignores the goal. The task's draws are left as they were, so that turn_records after it
    sees the same starts."""
    n, draws = task.n, task.g.get_state()
    task.reset(torch.ones(n, dtype=torch.bool))
    state, fresh = agent.initial_state(n), torch.ones(n, dtype=torch.bool)
    gen = torch.Generator().manual_seed(seed)
    kls, informed = [], []
    with torch.no_grad():
        for _ in range(steps):
            obs = task.observe()
            mirrored = task.observe(2 * task.sim.get_state().obj_pos.double() - task.goal_pos)
            memory = (state.pi_h, state.pi_c)
            p = torch.log_softmax(agent.policy(obs, memory, fresh)[0], -1)
            q = torch.log_softmax(agent.policy(mirrored, memory, fresh)[0], -1)
            kls.append((p.exp() * (p - q)).sum((-2, -1)).mean())
            informed.append((p.exp() * (p + math.log(p.shape[-1]))).sum((-2, -1)).mean())
            a, _, _, state = agent.act(obs, state, fresh, generator=gen)
            _, done, _ = task.step(bins_to_actions(a))
            task.reset(done)
            fresh = done
    task.g.set_state(draws)
    # KLs: below 0 only by rounding
    return GoalSensitivity(max(0.0, float(torch.stack(kls).mean())), max(0.0, float(torch.stack(informed).mean())))


def train_bob(task: NearBlockPush, agent: ActorCritic, updates: int, rollout: int = 16, seed: int = 0,
              log: bool = False, history: list[dict[str, float]] | None = None, gamma: float = 0.99,
              **ppo_options: object) -> list[float]:
    """PPO on the task through the real RoleBuffer and PPO; the success rate of each update's finished turns
    (each update's PPO metrics appended to `history`, where given)."""
    n = task.n
    ppo = PPO(agent, PPOConfig(**{"lr": 1e-3, "num_minibatches": 4, **ppo_options}, seed=seed))
    lstm = (agent.config.lstm_size, agent.config.lstm_size)
    buf = RoleBuffer(rollout + task.timeout + 16, n, agent.robot_dim, 1, BOB_OBJECT_DIM, 16, lstm, torch.device("cpu"))
    ids, everyone = torch.arange(n), torch.ones(n, dtype=torch.bool)
    task.reset(torch.ones(n, dtype=torch.bool))
    state, fresh = agent.initial_state(n), torch.ones(n, dtype=torch.bool)
    gen = torch.Generator().manual_seed(seed)
    rates = []
    for u in range(updates):
        wins = turns = 0
        for _ in range(rollout):
            obs = task.observe()
            with torch.no_grad():
                a, logp, v, new = agent.act(obs, state, fresh, generator=gen)
            buf.add_where(ids, everyone, obs, a, logp, v, fresh, state)
            state = new
            reward, done, success = task.step(bins_to_actions(a))
            buf.add_reward_where(everyone, reward)
            buf.end_turn_where(done)
            buf.finalize_where(done)
            wins, turns = wins + int(success.sum()), turns + int(done.sum())
            task.reset(done)
            fresh = done
        storage = buf.storage(gamma, 0.95)
        rates.append(wins / max(turns, 1))
        if storage is None:  # no turn has ended yet (turns longer than the rollout)
            continue
        metrics = ppo.update(storage, num_minibatches=min(ppo.config.num_minibatches, storage.num_envs))
        buf.advance()
        if history is not None:
            history.append(metrics)
        if log:
            print(f"update {u}: success {rates[-1]:.3f} entropy {metrics['entropy']:.2f} "
                  f"kl {metrics['approx_kl']:.4f} ev {metrics['explained_variance']:.2f}", flush=True)
    return rates


def alice_validity_windows(seed: int = 0, async_update: bool = False, updates: int = 200, window: int = 20
                           ) -> list[float]:
    """Gate (c)'s run: the real self-play trainer on 64 mujoco worlds, Alice's goal validity over each `window`
    updates (with `async_update` each update runs beside the next rollout's collection, as `--async-update` does)."""
    from asp.game import GameConfig
    from asp.learn.config import TrainConfig
    from asp.learn.trainer import Trainer

    cfg = dataclasses.replace(
        TrainConfig(), num_envs=64, rollout_steps=16, bptt=16, seed=seed, async_update=async_update,
        game=GameConfig(alice_steps=50, bob_steps_per_object=5, goals_per_episode=1), eval_every=0, progress=False,
        opponent_share=0.0, pool_every=0, abc=False,
        network=NetworkConfig(embed_size=64, hidden_size=64, mlp_layers=1, lstm_size=64),
        ppo=PPOConfig(lr=1e-3, num_minibatches=4))
    trainer = Trainer(cfg)
    valid = turns = 0.0
    windows = []
    for update in range(1, updates + 1):
        trainer.rollout_and_update()
        m = trainer.game.metrics()
        valid, turns = valid + m["goal_validity"] * m["episodes"], turns + m["episodes"]
        if update % window == 0:
            windows.append(valid / max(turns, 1.0))
            valid = turns = 0.0
    return windows
