"""Networks: object encoder invariances, LSTM resets and holds, sequence/step agreement, heads."""

from __future__ import annotations

import pytest
import torch

from asp.actions import actions_to_bins, bins_to_actions
from asp.learn import networks
from asp.learn.networks import (
    ActorCritic,
    MultiCategorical,
    NetworkConfig,
    ObjectEncoder,
    PolicyNet,
    lstm_step_by_step,
    run_lstm,
)


def test_encoder_invariant_to_object_order(make_obs) -> None:
    torch.manual_seed(0)
    enc = ObjectEncoder(5, 4, embed_size=8)
    obs = make_obs((6,), seed=1, num_objects=5)
    out = enc(obs["robot"], obs["objects"], obs["obj_mask"])
    for seed in range(3):
        perm = torch.randperm(5, generator=torch.Generator().manual_seed(seed))
        out_p = enc(obs["robot"], obs["objects"][:, perm], obs["obj_mask"][:, perm])
        torch.testing.assert_close(out_p, out)


def test_encoder_ignores_masked_objects(make_obs) -> None:
    torch.manual_seed(0)
    enc = ObjectEncoder(5, 4, embed_size=8)
    obs = make_obs((6,), seed=2, num_objects=4)
    obs["obj_mask"][:, 1] = False
    obs["obj_mask"][:, 2] = True
    out = enc(obs["robot"], obs["objects"], obs["obj_mask"])
    changed = obs["objects"].clone()
    changed[:, 1] = 1e4 * torch.randn(6, 4)
    torch.testing.assert_close(enc(obs["robot"], changed, obs["obj_mask"]), out)
    # a real object's features do matter (so the check above could fail)
    changed[:, 2] = 1e4 * torch.randn(6, 4)
    assert not torch.allclose(enc(obs["robot"], changed, obs["obj_mask"]), out)
    none = torch.zeros_like(obs["obj_mask"])
    assert torch.all(enc(obs["robot"], changed, none) == 0)
    assert enc(obs["robot"], obs["objects"][:, :0], none[:, :0]).shape == (6, 8)


def test_masked_object_gets_no_gradient(make_obs) -> None:
    enc = ObjectEncoder(5, 4, embed_size=8)
    obs = make_obs((3,), seed=3)
    obs["obj_mask"][:, 2] = False
    objects = obs["objects"].clone().requires_grad_(True)
    enc(obs["robot"], objects, obs["obj_mask"]).sum().backward()
    assert objects.grad is not None
    assert torch.all(objects.grad[:, 2] == 0)


def test_policy_invariant_to_object_order(make_obs, tiny: NetworkConfig) -> None:
    torch.manual_seed(0)
    net = PolicyNet(5, 4, tiny)
    obs = make_obs((4,), seed=4)
    state = net.initial_state(4)
    done = torch.zeros(4, dtype=torch.bool)
    logits, _ = net(obs, state, done)
    perm = torch.tensor([2, 0, 1])
    permuted = {"robot": obs["robot"], "objects": obs["objects"][:, perm],
                "obj_mask": obs["obj_mask"][:, perm]}
    torch.testing.assert_close(net(permuted, state, done)[0], logits)
    assert logits.shape == (4, 6, 11)


def _advance(agent: ActorCritic, make_obs, batch: int, steps: int):
    state = agent.initial_state(batch)
    done = torch.zeros(batch, dtype=torch.bool)
    for t in range(steps):
        _, _, _, state = agent.act(make_obs((batch,), seed=100 + t), state, done)
    return state


def test_done_resets_lstm_state(make_obs, tiny: NetworkConfig) -> None:
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, tiny)
    state = _advance(agent, make_obs, 3, 4)
    obs = make_obs((3,), seed=7)
    done = torch.tensor([True, False, True])
    logits, (h, _) = agent.policy(obs, (state.pi_h, state.pi_c), done)
    fresh_logits, (fh, _) = agent.policy(obs, agent.policy.initial_state(3),
                                          torch.zeros(3, dtype=torch.bool))
    torch.testing.assert_close(logits[done], fresh_logits[done])
    torch.testing.assert_close(h[done], fh[done])
    assert not torch.allclose(logits[1], fresh_logits[1])
    value, _ = agent.value(obs, (state.vf_h, state.vf_c), done)
    fresh_value, _ = agent.value(obs, agent.value.initial_state(3),
                                 torch.zeros(3, dtype=torch.bool))
    torch.testing.assert_close(value[done], fresh_value[done])
    assert not torch.allclose(value[1], fresh_value[1])


def test_masked_rows_hold_state(make_obs, tiny: NetworkConfig) -> None:
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, tiny)
    state = _advance(agent, make_obs, 3, 2)
    mask = torch.tensor([True, False, True])
    _, _, _, new = agent.act(make_obs((3,), seed=9), state,
                             torch.zeros(3, dtype=torch.bool), mask)
    for old_t, new_t in zip(state, new, strict=True):
        torch.testing.assert_close(new_t[1], old_t[1])
        assert not torch.allclose(new_t[0], old_t[0])


def test_sequence_form_equals_stepping(make_obs, tiny: NetworkConfig, monkeypatch: pytest.MonkeyPatch) -> None:
    """Replaying a sequence gives the stepped logp, value and state; its two LSTMs plan the segments once."""
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, tiny)
    t_len, batch = 8, 4
    obs_seq = make_obs((t_len, batch), seed=11)
    g = torch.Generator().manual_seed(12)
    dones = torch.rand(t_len, batch, generator=g) < 0.2
    mask = torch.rand(t_len, batch, generator=g) < 0.7
    mask[2:5] = True
    dones[2:5] = False
    dones[0, 1] = True
    state0 = _advance(agent, make_obs, batch, 3)
    state = state0
    step_logp, step_value, actions = [], [], []
    for t in range(t_len):
        obs = {k: v[t] for k, v in obs_seq.items()}
        a, logp, value, state = agent.act(obs, state, dones[t], mask[t])
        actions.append(a)
        step_logp.append(logp)
        step_value.append(value)
    actions_t = torch.stack(actions)
    plans = []
    monkeypatch.setattr(networks, "lstm_plan", lambda *a, real=networks.lstm_plan: plans.append(a) or real(*a))
    logp, entropy, value = agent.evaluate_sequence(obs_seq, state0, dones, actions_t, mask)
    assert len(plans) == 1, "the policy's and the value's LSTM share one plan (its host reads)"
    torch.testing.assert_close(logp[mask], torch.stack(step_logp)[mask])
    torch.testing.assert_close(value[mask], torch.stack(step_value)[mask])
    assert entropy.shape == (t_len, batch)
    # the state the sequence ends in equals the stepped one
    _, (h, c) = agent.policy.forward_sequence(obs_seq, (state0.pi_h, state0.pi_c), dones, mask)
    torch.testing.assert_close(h, state.pi_h)
    torch.testing.assert_close(c, state.pi_c)
    # and it does depend on the initial state (rows never reset before their first valid step)
    other = agent.evaluate_sequence(obs_seq, agent.initial_state(batch), dones, actions_t, mask)
    assert not torch.allclose(other[0][mask], logp[mask])


def test_policy_and_value_share_no_parameters(tiny: NetworkConfig) -> None:
    agent = ActorCritic(5, 4, tiny)
    pi = {p.data_ptr() for p in agent.policy.parameters()}
    vf = {p.data_ptr() for p in agent.value.parameters()}
    assert pi and vf and not pi & vf


def test_multicategorical_matches_torch_categoricals() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(5, 6, 11, generator=g)
    dist = MultiCategorical(logits)
    actions = dist.sample(g)
    assert actions.shape == (5, 6) and actions.dtype == torch.long
    ref = torch.distributions.Categorical(logits=logits)
    torch.testing.assert_close(dist.log_prob(actions), ref.log_prob(actions).sum(-1))
    torch.testing.assert_close(dist.entropy(), ref.entropy().sum(-1))
    torch.testing.assert_close(dist.mode(), logits.argmax(-1))


def test_multicategorical_sampling_frequencies() -> None:
    probs = torch.tensor([0.7, 0.2, 0.1])
    dist = MultiCategorical(probs.log().expand(4000, 1, 3))
    counts = torch.bincount(dist.sample(torch.Generator().manual_seed(1)).flatten(), minlength=3)
    torch.testing.assert_close(counts / 4000.0, probs, atol=0.03, rtol=0)


def test_given_noise_samples_as_the_generator_would() -> None:
    logits = torch.randn(5, 6, 11, generator=torch.Generator().manual_seed(0))
    dist = MultiCategorical(logits)
    noise = torch.rand(5, 6, 11, generator=torch.Generator().manual_seed(3))
    assert torch.equal(dist.sample(noise=noise), dist.sample(torch.Generator().manual_seed(3)))


@pytest.mark.parametrize("seed", range(6))
def test_packed_lstm_is_the_step_by_step_recurrence_with_its_gradients(seed: int) -> None:
    """Segments cut at resets and packed into one call give each active step's output, the final state and the
    gradients of the step-by-step recurrence, whatever the resets and holds (columns held throughout, a reset on a
    held step, a reset after the last active step, the first step reset)."""
    g = torch.Generator().manual_seed(seed)
    lstm = torch.nn.LSTM(4, 3).double()
    t_len, batch = 7, 9
    x = torch.randn(t_len, batch, 4, generator=g, dtype=torch.float64, requires_grad=True)
    h = torch.randn(batch, 3, generator=g, dtype=torch.float64, requires_grad=True)
    c = torch.randn(batch, 3, generator=g, dtype=torch.float64, requires_grad=True)
    done = torch.rand(t_len, batch, generator=g) < 0.25
    mask = torch.rand(t_len, batch, generator=g) < 0.7
    mask[:, 0] = False
    mask[:, 1] = True
    done[-1, 2], mask[-1, 2] = True, False
    done[0, 3] = True
    results = []
    for fn in (run_lstm, lstm_step_by_step):
        out, (h_end, c_end) = fn(lstm, x, (h, c), done, mask)
        loss = (out * torch.linspace(-1, 1, 3, dtype=torch.float64)).sum() + h_end.square().sum() + c_end.sum()
        grads = torch.autograd.grad(loss, [x, h, c, *lstm.parameters()])
        results.append((out, h_end, c_end, *grads))
    for got, want in zip(*results, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_packed_lstm_without_a_mask_or_an_active_step() -> None:
    """No mask is every step active; a sequence with no active step keeps its state (zeroed where reset)."""
    torch.manual_seed(0)
    lstm = torch.nn.LSTM(4, 3)
    x, h, c = torch.randn(5, 4, 4), torch.randn(4, 3), torch.randn(4, 3)
    done = torch.zeros(5, 4, dtype=torch.bool)
    done[2, 1] = True
    want = lstm_step_by_step(lstm, x, (h, c), done, torch.ones_like(done))
    got = run_lstm(lstm, x, (h, c), done)
    torch.testing.assert_close(got[0], want[0])
    torch.testing.assert_close(got[1], want[1])
    held = run_lstm(lstm, x, (h, c), done, torch.zeros_like(done))
    assert torch.equal(held[0], torch.zeros(5, 4, 3))
    keep = torch.ones(4, 1, dtype=torch.bool)
    keep[1] = False
    assert torch.equal(held[1][0], torch.where(keep, h, 0.0)) and torch.equal(held[1][1], torch.where(keep, c, 0.0))


@pytest.mark.parametrize("masked", [False, True])
def test_one_lstm_step_is_the_recurrence_and_reads_nothing(masked: bool) -> None:
    """T = 1 resets and holds by `where`: the active steps' numbers of the general path, and no value read."""
    from tests.learn.test_no_sync import count_syncs

    torch.manual_seed(0)
    lstm = torch.nn.LSTM(4, 3)
    x, h, c = torch.randn(2, 5, 4), torch.randn(5, 3), torch.randn(5, 3)
    done = torch.tensor([[True, False, False, True, False], [False, True, False, False, False]])
    mask = torch.tensor([[True, False, True, False, True], [True, True, False, True, True]]) if masked else None
    want, want_state = run_lstm(lstm, x, (h, c), done, mask)
    active = torch.ones_like(done) if mask is None else mask
    state = (h, c)
    for t in range(2):
        with count_syncs(watched=None) as reads:
            out, state = run_lstm(lstm, x[t : t + 1], state, done[t : t + 1], None if mask is None else mask[t : t + 1])
        assert reads.calls == [], reads.calls
        torch.testing.assert_close(out[0][active[t]], want[t][active[t]])
    for a, b in zip(state, want_state, strict=True):
        torch.testing.assert_close(a, b)


def test_bins_and_actions() -> None:
    bins = torch.arange(11)
    torch.testing.assert_close(bins_to_actions(bins), torch.linspace(-1, 1, 11))
    assert bins_to_actions(torch.tensor([5])).item() == 0.0
    torch.testing.assert_close(actions_to_bins(bins_to_actions(bins)), bins)
    torch.testing.assert_close(actions_to_bins(torch.tensor([-3.0, 0.09, 0.11, 2.0])),
                               torch.tensor([0, 5, 6, 10]))


def test_bad_observation_raises(make_obs, tiny: NetworkConfig) -> None:
    agent = ActorCritic(5, 4, tiny)
    obs = make_obs((2,), seed=0)
    del obs["obj_mask"]
    with pytest.raises(ValueError, match="obj_mask"):
        agent.act(obs, agent.initial_state(2), torch.zeros(2, dtype=torch.bool))


def test_forward_is_evaluate_sequence_plus_the_demo_likelihood(make_obs, tiny: NetworkConfig) -> None:
    """The one call PPO makes per minibatch (what DDP wraps) returns what the separate methods do."""
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, tiny)
    g = torch.Generator().manual_seed(3)
    obs, dones = make_obs((6, 3), seed=1), torch.rand(6, 3, generator=g) < 0.2
    actions = torch.randint(0, 11, (6, 3, 6), generator=g)
    state = agent.initial_state(3)
    demo_obs, demo_starts = make_obs((4, 2), seed=2), torch.zeros(4, 2, dtype=torch.bool)
    demo_starts[0] = True
    demo_actions, demo_mask = torch.randint(0, 11, (4, 2, 6), generator=g), torch.ones(4, 2, dtype=torch.bool)
    demo_mask[3, 1] = False
    *out, none = agent(obs, state, dones, actions)
    assert none is None
    for got, want in zip(out, agent.evaluate_sequence(obs, state, dones, actions), strict=True):
        torch.testing.assert_close(got, want)
    *_, demo_logp = agent(obs, state, dones, actions, None, (demo_obs, demo_starts, demo_actions, demo_mask, None, None))
    want, _ = agent.policy_sequence(demo_obs, agent.initial_state(2), demo_starts, demo_actions, demo_mask)
    torch.testing.assert_close(demo_logp, want)
