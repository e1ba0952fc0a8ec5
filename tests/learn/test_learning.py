"""A learning test that can fail: the real learner (networks, packed role buffer, PPO, ABC) on a reach task.

A point in a box must reach a goal shown as an object row (goal, goal - point); each episode is one
turn ending at success (+1, and +5 as in Bob's table) or a timeout. The physics is a few lines of
torch so the test measures the learner, not an engine, in seconds on two cores.
"""

from __future__ import annotations

import torch

from asp.actions import bins_to_actions
from asp.learn.buffer import RoleBuffer
from asp.learn.networks import ActorCritic, NetworkConfig
from asp.learn.ppo import PPO, PPOConfig
from asp.learn.storage import DemoStorage

N, TIMEOUT, STEP, RADIUS = 64, 24, 0.1, 0.12


class Reach:
    """N points in [-0.5, 0.5]^3 moved by action[:, :3] * STEP toward goals; success within RADIUS."""

    def __init__(self, seed: int) -> None:
        self.g = torch.Generator().manual_seed(seed)
        self.pos = torch.zeros(N, 3)
        self.goal = torch.zeros(N, 3)
        self.t = torch.zeros(N, dtype=torch.long)
        self.reset(torch.ones(N, dtype=torch.bool))

    def reset(self, which: torch.Tensor) -> None:
        n = int(which.sum())
        self.pos[which] = torch.rand(n, 3, generator=self.g) - 0.5
        self.goal[which] = torch.rand(n, 3, generator=self.g) - 0.5
        self.t[which] = 0

    def obs(self) -> dict[str, torch.Tensor]:
        rows = torch.cat([self.goal, self.goal - self.pos], -1).unsqueeze(1)
        return {"robot": self.pos.clone(), "objects": rows, "obj_mask": torch.ones(N, 1, dtype=torch.bool)}

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        self.pos = (self.pos + STEP * actions[:, :3]).clamp(-0.5, 0.5)
        self.t += 1
        success = (self.pos - self.goal).norm(dim=-1) < RADIUS
        done = success | (self.t >= TIMEOUT)
        return success.float() * 6.0, done, success


def run(updates: int, abc_demos: bool = False, seed: int = 0, rewards: bool = True,
        clipped: bool = True) -> tuple[float, list[dict[str, float]]]:
    """Train for `updates` rollouts: the success rate over the last three rollouts, and each update's metrics."""
    torch.manual_seed(seed)
    cfg = NetworkConfig(embed_size=32, hidden_size=32, mlp_layers=1, lstm_size=32)
    agent = ActorCritic(3, 6, cfg)
    ppo = PPO(agent, PPOConfig(num_minibatches=4, lr=1e-3, seed=seed, abc_clipped=clipped))
    env = Reach(seed)
    buf = RoleBuffer(64 + TIMEOUT + 16, N, 3, 1, 6, 16, (32, 32), torch.device("cpu"))
    ids, everyone = torch.arange(N), torch.ones(N, dtype=torch.bool)
    state, fresh = agent.initial_state(N), torch.ones(N, dtype=torch.bool)
    gen = torch.Generator().manual_seed(seed)
    history, metrics = [], []
    for _ in range(updates):
        wins = episodes = 0
        for _ in range(64):
            obs = env.obs()
            a, logp, v, new = agent.act(obs, state, fresh, generator=gen)
            buf.add_where(ids, everyone, obs, a, logp, v, fresh, state)
            state = new
            reward, done, success = env.step(bins_to_actions(a))
            buf.add_reward_where(everyone, reward if rewards else torch.zeros_like(reward))
            buf.end_turn_where(done)
            buf.finalize_where(done)
            wins += int(success.sum())
            episodes += int(done.sum())
            env.reset(done)
            fresh = done
        demos = expert_demos(env) if abc_demos else None
        metrics.append(ppo.update(buf.storage(0.99, 0.95), demos))
        buf.advance()
        history.append(wins / max(episodes, 1))
    return sum(history[-3:]) / 3, metrics


def expert_demos(env: Reach) -> DemoStorage:
    """Straight-line demonstrations from fresh starts (a stand-in for Alice's relabelled trajectories)."""
    pos = torch.rand(N, 3, generator=env.g) - 0.5
    goal = torch.rand(N, 3, generator=env.g) - 0.5
    robot, objects, actions = [], [], []
    for _ in range(8):
        robot.append(pos.clone())
        objects.append(torch.cat([goal, goal - pos], -1).unsqueeze(1))
        bins = torch.round(((goal - pos) / STEP).clamp(-1, 1) * 5 + 5).long()
        actions.append(torch.cat([bins, torch.full((N, 3), 5)], -1))
        pos = (pos + STEP * (bins.float() / 5 - 1)).clamp(-0.5, 0.5)
    obs = {"robot": torch.stack(robot), "objects": torch.stack(objects),
           "obj_mask": torch.ones(8, N, 1, dtype=torch.bool)}
    return DemoStorage(obs, torch.stack(actions), torch.ones(8, N, dtype=torch.bool))


def test_ppo_learns_to_reach_well_above_a_random_policy() -> None:
    random_rate, _ = run(updates=3)
    trained, _ = run(updates=40)
    print(f"reach success: random {random_rate:.3f}, after 40 updates {trained:.3f}")
    assert trained > max(0.6, 3 * random_rate)


def test_abc_alone_raises_demo_likelihood_and_clipping_limits_each_update() -> None:
    """With no reward, the ABC term must drive Bob towards the demonstrated actions, slower when clipped."""
    _, bc = run(updates=6, abc_demos=True, seed=1, rewards=False, clipped=False)
    _, clipped = run(updates=6, abc_demos=True, seed=1, rewards=False, clipped=True)
    first, plain_last, clipped_last = bc[0]["demo_logp"], bc[-1]["demo_logp"], clipped[-1]["demo_logp"]
    print(f"demo log-likelihood (fresh demos each update): start {first:.2f}, after 6 updates "
          f"unclipped {plain_last:.2f}, clipped {clipped_last:.2f}")
    assert plain_last > first + 5.0
    assert first < clipped_last < plain_last
