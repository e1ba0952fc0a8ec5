"""The hybrid ActorCritic: the IMPALA CNN over the cameras, shared by policy and value, fused before the LSTM."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from asp.learn.networks import ActorCritic, NetworkConfig
from asp.learn.vision import VisionConfig

SIZE = (12, 10)
CAMERAS = ("front", "wrist", "goal")


@pytest.fixture
def hybrid(tiny: NetworkConfig) -> NetworkConfig:
    """The tiny config with a tiny IMPALA encoder."""
    return dataclasses.replace(tiny, vision=VisionConfig(channels=(4, 8), blocks_per_stage=1, embed_size=5))


def _with_images(obs: dict[str, torch.Tensor], seed: int = 0) -> dict[str, torch.Tensor]:
    lead = obs["robot"].shape[:-1]
    g = torch.Generator().manual_seed(seed)
    images = {c: torch.randint(0, 256, (*lead, *SIZE, 3), generator=g, dtype=torch.uint8) for c in CAMERAS}
    return {**obs, **images}


def test_state_policy_has_no_vision_parameters(tiny: NetworkConfig) -> None:
    agent = ActorCritic(5, 4, tiny)
    assert agent.vision is None
    assert not [name for name in agent.state_dict() if "vision" in name]


def test_one_vision_module_is_shared_and_the_rest_is_separate(hybrid: NetworkConfig) -> None:
    agent = ActorCritic(5, 4, hybrid, cameras=CAMERAS, image_size=SIZE)
    vision = {p.data_ptr() for p in agent.vision.parameters()}
    pi = {p.data_ptr() for p in agent.policy.parameters()}
    vf = {p.data_ptr() for p in agent.value.parameters()}
    assert vision and not vision & (pi | vf) and not pi & vf
    assert agent.policy.mlp[0].in_features == hybrid.embed_size + 5 + 3 * 5


def test_both_losses_train_the_shared_encoder(make_obs, hybrid: NetworkConfig) -> None:
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, hybrid, cameras=CAMERAS, image_size=SIZE)
    obs = _with_images(make_obs((4, 3), seed=1))
    dones = torch.zeros(4, 3, dtype=torch.bool)
    actions = torch.randint(0, hybrid.num_bins, (4, 3, hybrid.action_dims))
    for pick in (0, 2):  # the policy's log-likelihood alone, then the value alone
        agent.zero_grad()
        out = agent.evaluate_sequence(obs, agent.initial_state(3), dones, actions)
        out[pick].sum().backward()
        grads = [p.grad for p in agent.vision.parameters()]
        assert all(g is not None for g in grads) and sum(g.abs().sum() for g in grads) > 0


def test_images_change_the_action_distribution_and_value(make_obs, hybrid: NetworkConfig) -> None:
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, hybrid, cameras=CAMERAS, image_size=SIZE)
    obs = make_obs((3,), seed=2)
    state, done = agent.initial_state(3), torch.zeros(3, dtype=torch.bool)
    logits_a, _ = agent.policy(obs, (state.pi_h, state.pi_c), done,
                               vision=agent.embed_images(_with_images(obs, seed=3)))
    logits_b, _ = agent.policy(obs, (state.pi_h, state.pi_c), done,
                               vision=agent.embed_images(_with_images(obs, seed=4)))
    assert not torch.allclose(logits_a, logits_b)
    with pytest.raises(ValueError, match="lacks camera images"):
        agent.act(obs, state, done)
    with pytest.raises(ValueError, match="vision embedding"):
        agent.policy(obs, (state.pi_h, state.pi_c), done)


def test_hybrid_sequence_form_equals_stepping(make_obs, hybrid: NetworkConfig) -> None:
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, hybrid, cameras=CAMERAS, image_size=SIZE)
    t_len, batch = 6, 3
    obs_seq = _with_images(make_obs((t_len, batch), seed=5), seed=6)
    g = torch.Generator().manual_seed(7)
    dones = torch.rand(t_len, batch, generator=g) < 0.2
    mask = torch.rand(t_len, batch, generator=g) < 0.7
    state0 = agent.initial_state(batch)
    state, step_logp, step_value, actions = state0, [], [], []
    for t in range(t_len):
        a, logp, value, state = agent.act({k: v[t] for k, v in obs_seq.items()}, state, dones[t], mask[t])
        actions.append(a)
        step_logp.append(logp)
        step_value.append(value)
    logp, _, value = agent.evaluate_sequence(obs_seq, state0, dones, torch.stack(actions), mask)
    torch.testing.assert_close(logp[mask], torch.stack(step_logp)[mask])
    torch.testing.assert_close(value[mask], torch.stack(step_value)[mask])
