"""PPO + ABC: replay consistency, a bandit it must learn, ABC pulls towards demos, resume."""

from __future__ import annotations

import copy

import pytest
import torch

from asp.learn.buffer import RoleBuffer
from asp.learn.networks import ActorCritic, NetworkConfig
from asp.learn.ppo import PPO, PPOConfig
from asp.learn.storage import DemoStorage


def _target(obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """The bandit's rewarded bin per head: 10 if robot[0] > 0 else 0, for all 6 heads."""
    return torch.where(obs["robot"][:, :1] > 0, 10, 0).expand(-1, 6)


def _buffer(agent: ActorCritic, n: int, steps: int) -> RoleBuffer:
    return RoleBuffer(steps, n, 5, 3, 4, steps, (agent.config.lstm_size,) * 2, torch.device("cpu"))


def _collect(agent, buf, make_obs, state, pending, seed, steps, holes=False, episodic=True):
    """`steps` steps of every env into the role buffer, the envs acting where a draw says so (holes: the
    other role's turn); reward is the fraction of heads on the target bin. Then every step is final."""
    g = torch.Generator().manual_seed(seed)
    n = buf.num_envs
    ids = torch.arange(n)
    for t in range(steps):
        obs = make_obs((n,), seed=seed * 1000 + t)
        mask = torch.rand(n, generator=g) < 0.6 if holes else torch.ones(n, dtype=torch.bool)
        action, logp, value, new = agent.act(obs, state, pending, mask, generator=g)
        buf.add_where(ids, mask, obs, action, logp, value, pending, state)
        state = new
        done = torch.ones(n, dtype=torch.bool) if episodic else torch.rand(n, generator=g) < 0.2
        buf.add_reward_where(mask, (action == _target(obs)).float().mean(-1))
        buf.end_turn_where(mask & done)
        pending = torch.where(mask, done, pending)
    buf.finalize_where(torch.ones(n, dtype=torch.bool))
    return state, pending


def _setup(make_obs, tiny: NetworkConfig, cfg: PPOConfig, n: int = 16, t_len: int = 6,
           holes: bool = True, seed: int = 0):
    torch.manual_seed(seed)
    agent = ActorCritic(5, 4, tiny)
    ppo = PPO(agent, cfg)
    buf = _buffer(agent, n, t_len)
    pending = torch.zeros(n, dtype=torch.bool)
    pending[::3] = True
    _collect(agent, buf, make_obs, agent.initial_state(n), pending, seed, t_len, holes=holes, episodic=False)
    return agent, ppo, buf.storage(cfg.gamma, cfg.gae_lambda)


def test_first_minibatch_replays_rollout_exactly(make_obs, tiny: NetworkConfig) -> None:
    cfg = PPOConfig(update_epochs=1, num_minibatches=1)
    _, ppo, storage = _setup(make_obs, tiny, cfg)
    metrics = ppo.update(storage)
    assert abs(metrics["approx_kl"]) < 1e-6
    assert metrics["clip_fraction"] == 0.0
    for key in ("policy_loss", "value_loss", "entropy", "grad_norm", "explained_variance"):
        assert key in metrics


def test_update_changes_params_and_reports_metrics(make_obs, tiny: NetworkConfig) -> None:
    agent, ppo, storage = _setup(make_obs, tiny, PPOConfig())
    before = [p.detach().clone() for p in agent.parameters()]
    metrics = ppo.update(storage)
    assert metrics["approx_kl"] > 0
    assert all(torch.isfinite(torch.tensor(v)) for k, v in metrics.items()
               if k != "explained_variance")
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.parameters(), strict=True))
    assert agent.policy.robot_norm.count.item() == storage.mask.sum().item()


def test_ppo_learns_contextual_bandit(make_obs) -> None:
    torch.manual_seed(0)
    n = 32
    # a 12-unit LSTM sometimes saturates at this lr and loses the context; 32 does not
    agent = ActorCritic(5, 4, NetworkConfig(embed_size=32, hidden_size=32, mlp_layers=1,
                                            lstm_size=32))
    ppo = PPO(agent, PPOConfig(lr=3e-3, num_minibatches=2, ent_coef=0.0))
    buf = _buffer(agent, n, 4)
    state, pending = agent.initial_state(n), torch.ones(n, dtype=torch.bool)
    mean_rewards = []
    for it in range(30):
        state, pending = _collect(agent, buf, make_obs, state, pending, it, 4)
        storage = buf.storage(0.99, 0.95)
        mean_rewards.append(storage.rewards.mean().item())
        ppo.update(storage)
        buf.advance()
    first, last = sum(mean_rewards[:3]) / 3, sum(mean_rewards[-3:]) / 3
    assert first < 0.2
    assert last > 0.6, mean_rewards


def _demos(make_obs, m: int = 6, length: int = 5) -> DemoStorage:
    obs = make_obs((length, m), seed=77)
    actions = torch.randint(0, 11, (length, m, 6), generator=torch.Generator().manual_seed(78))
    mask = torch.ones(length, m, dtype=torch.bool)
    mask[3:, 0] = False
    return DemoStorage(obs, actions, mask)


def _demo_logp(agent: ActorCritic, demos: DemoStorage) -> float:
    with torch.no_grad():
        logp, _ = agent.policy_sequence(demos.obs, agent.initial_state(demos.num_demos),
                                        demos.starts, demos.actions, demos.mask)
    return logp[demos.mask].mean().item()


def test_abc_pulls_policy_towards_demonstrations(make_obs, tiny: NetworkConfig) -> None:
    results = {}
    for name, weight in (("rl", 0.0), ("abc", 5.0)):
        cfg = PPOConfig(abc_weight=weight, lr=1e-2, update_normalizers=False)
        agent, ppo, storage = _setup(make_obs, tiny, cfg)
        demos = _demos(make_obs)
        start = _demo_logp(agent, demos)
        metrics = ppo.update(storage, demos)
        torch.testing.assert_close(demos.logp[demos.mask].mean().item(), start)
        assert "abc_loss" in metrics
        results[name] = _demo_logp(agent, demos) - start
    assert results["abc"] > 0.2
    assert results["abc"] > results["rl"] + 0.3


def test_demos_start_from_their_policy_memory(make_obs, tiny: NetworkConfig) -> None:
    agent, ppo, storage = _setup(make_obs, tiny, PPOConfig(update_normalizers=False))
    fresh = _demos(make_obs)
    g = torch.Generator().manual_seed(5)
    memory = tuple(torch.randn(fresh.num_demos, tiny.lstm_size, generator=g) for _ in range(2))
    demos = DemoStorage(fresh.obs, fresh.actions, fresh.mask, memory=memory)
    state = agent.initial_state(fresh.num_demos)._replace(pi_h=memory[0], pi_c=memory[1])
    with torch.no_grad():
        want, _ = agent.policy_sequence(fresh.obs, state, torch.zeros_like(fresh.mask), fresh.actions, fresh.mask)
    got = ppo.behaviour_logp(demos)
    torch.testing.assert_close(got[demos.mask], want[demos.mask])
    assert not torch.allclose(got, ppo.behaviour_logp(fresh)), "the memory changes what the policy says"
    mb, db = next(storage.minibatches(1)), next(demos.minibatches(1))
    with torch.no_grad():  # the ABC loss's forward, as in PPO.update
        *_, demo_logp = agent(mb.obs, mb.initial_state, mb.starts, mb.actions, None,
                              (db.obs, db.starts, db.actions, db.mask, db.memory, db.plan))
    torch.testing.assert_close(demo_logp[db.mask], want[:, db.demo_ids][db.mask])


def test_abc_clipping_limits_the_pull(make_obs, tiny: NetworkConfig) -> None:
    gains = {}
    for clipped in (True, False):
        cfg = PPOConfig(abc_weight=5.0, abc_clipped=clipped, lr=1e-2, vf_coef=0.0,
                        clip_coef=0.0, ent_coef=0.0, update_normalizers=False)
        agent, ppo, storage = _setup(make_obs, tiny, cfg)
        storage.advantages.zero_()
        demos = _demos(make_obs)
        start = _demo_logp(agent, demos)
        ppo.update(storage, demos)
        gains[clipped] = _demo_logp(agent, demos) - start
    assert 0 < gains[True] < gains[False]


def test_state_dict_round_trip_gives_identical_outputs_and_update(make_obs,
                                                                  tiny: NetworkConfig) -> None:
    agent, ppo, storage = _setup(make_obs, tiny, PPOConfig(num_minibatches=2))
    ppo.update(storage)
    saved = copy.deepcopy(ppo.state_dict())
    torch.manual_seed(123)
    other_agent = ActorCritic(5, 4, tiny)
    other = PPO(other_agent, PPOConfig(num_minibatches=2, seed=99))
    other.load_state_dict(saved)
    obs = make_obs((16,), seed=5)
    state = agent.initial_state(16)
    done = torch.zeros(16, dtype=torch.bool)
    a = agent.act(obs, state, done, deterministic=True)
    b = other_agent.act(obs, state, done, deterministic=True)
    for x, y in zip(a[:3], b[:3], strict=True):
        torch.testing.assert_close(x, y)
    storage_b = copy.deepcopy(storage)
    m1 = ppo.update(storage)
    m2 = other.update(storage_b)
    for key in m1:
        if key != "update_time_s":
            assert m1[key] == m2[key] or (m1[key] != m1[key] and m2[key] != m2[key]), key
    for p, q in zip(agent.state_dict().values(), other_agent.state_dict().values(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


def test_lr_warmup_ramps_the_rate_over_the_optimizers_first_adam_steps(make_obs, tiny: NetworkConfig) -> None:
    """PPOConfig.lr_warmup: the k-th Adam step of a fresh optimizer takes lr * k / lr_warmup, then lr; a resumed
    optimizer goes on from its own step count."""
    cfg = PPOConfig(lr=1e-3, lr_warmup=8, update_epochs=2, num_minibatches=2)
    agent, ppo, storage = _setup(make_obs, tiny, cfg)
    rates = []
    step = ppo.optimizer.step

    def spy(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        rates.append(ppo.optimizer.param_groups[0]["lr"])
        return step(*args, **kwargs)

    ppo.optimizer.step = spy
    ppo.update(copy.deepcopy(storage))
    other = PPO(ActorCritic(5, 4, tiny), cfg)
    other.load_state_dict(copy.deepcopy(ppo.state_dict()))
    ppo.update(copy.deepcopy(storage))
    ppo.update(copy.deepcopy(storage))
    assert rates == pytest.approx([1e-3 * k / 8 for k in range(1, 9)] + [1e-3] * 4)
    other_rates = []
    other_step = other.optimizer.step
    other.optimizer.step = lambda *a, **k: other_rates.append(other.optimizer.param_groups[0]["lr"]) or other_step(*a, **k)
    other.update(copy.deepcopy(storage))
    assert other_rates == pytest.approx([1e-3 * k / 8 for k in range(5, 9)])
    plain = PPO(ActorCritic(5, 4, tiny), PPOConfig(lr=1e-3))
    plain.update(copy.deepcopy(storage))
    assert plain.optimizer.param_groups[0]["lr"] == 1e-3
