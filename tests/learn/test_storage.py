"""RolloutStorage and DemoStorage: layout, holes, crediting, minibatches over envs."""

from __future__ import annotations

import pytest
import torch

from asp.learn.losses import gae
from asp.learn.networks import AgentState
from asp.learn.storage import DemoStorage, RolloutStorage


def _state(n: int, h: int = 3) -> AgentState:
    base = torch.arange(n, dtype=torch.float32).unsqueeze(-1).expand(n, h)
    return AgentState(base.clone(), base + 100, base + 200, base + 300)


def _filled(make_obs, t_len: int = 6, n: int = 8, seed: int = 0) -> RolloutStorage:
    g = torch.Generator().manual_seed(seed)
    st = RolloutStorage(t_len, n, robot_dim=5, num_objects=3, object_dim=4)
    st.start(_state(n))
    for t in range(t_len):
        obs = make_obs((n,), seed=seed * 100 + t)
        st.add(obs, torch.randint(0, 11, (n, 6), generator=g), torch.randn(n, generator=g),
               torch.randn(n, generator=g), torch.randn(n, generator=g),
               torch.rand(n, generator=g) < 0.2, torch.rand(n, generator=g) < 0.2,
               torch.rand(n, generator=g) < 0.7)
    return st


def test_minibatches_cover_every_env_once_with_whole_sequences(make_obs) -> None:
    st = _filled(make_obs)
    st.compute_returns(torch.zeros(8))
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        seen = []
        for mb in st.minibatches(4, g):
            seen += mb.env_ids.tolist()
            n = len(mb.env_ids)
            assert mb.obs["objects"].shape == (6, n, 3, 4)
            assert mb.actions.shape == (6, n, 6) and mb.mask.shape == (6, n)
            torch.testing.assert_close(mb.obs["robot"], st.obs["robot"][:, mb.env_ids])
            torch.testing.assert_close(mb.advantages, st.advantages[:, mb.env_ids])
            # initial LSTM state rows belong to the same envs
            torch.testing.assert_close(mb.initial_state.pi_h[:, 0], mb.env_ids.float())
            torch.testing.assert_close(mb.initial_state.vf_c[:, 0], mb.env_ids.float() + 300)
        assert sorted(seen) == list(range(8))


def test_uneven_split_still_covers_all(make_obs) -> None:
    st = _filled(make_obs, n=7)
    st.compute_returns(torch.zeros(7))
    ids = [mb.env_ids.tolist() for mb in st.minibatches(3)]
    assert len(ids) == 3 and sorted(i for chunk in ids for i in chunk) == list(range(7))
    with pytest.raises(ValueError):
        list(st.minibatches(8))


def test_compute_returns_uses_masked_gae(make_obs) -> None:
    st = _filled(make_obs)
    last = torch.randn(8)
    st.compute_returns(last, gamma=0.9, lam=0.7)
    adv, ret = gae(st.rewards, st.values, st.dones, last, 0.9, 0.7, st.mask)
    torch.testing.assert_close(st.advantages, adv)
    torch.testing.assert_close(st.returns, ret)


def test_requires_full_storage_and_returns(make_obs) -> None:
    st = RolloutStorage(3, 2, 5, 3, 4)
    with pytest.raises(ValueError):
        st.add(make_obs((2,)), torch.zeros(2, 6, dtype=torch.long), torch.zeros(2),
               torch.zeros(2), torch.zeros(2), torch.zeros(2, dtype=torch.bool),
               torch.zeros(2, dtype=torch.bool))
    st.start(_state(2))
    with pytest.raises(ValueError):
        st.compute_returns(torch.zeros(2))
    with pytest.raises(ValueError):
        next(st.minibatches(1))
    with pytest.raises(ValueError, match="robot"):
        st.add(make_obs((2,), robot_dim=4), torch.zeros(2, 6, dtype=torch.long), torch.zeros(2),
               torch.zeros(2), torch.zeros(2), torch.zeros(2, dtype=torch.bool),
               torch.zeros(2, dtype=torch.bool))


def test_credit_last_valid_and_last_valid_values(make_obs) -> None:
    st = RolloutStorage(3, 3, 5, 3, 4)
    st.start(_state(3))
    masks = [[True, False, False], [True, True, False], [False, False, False]]
    for t, m in enumerate(masks):
        st.add(make_obs((3,), seed=t), torch.zeros(3, 6, dtype=torch.long), torch.zeros(3),
               torch.tensor([10.0 * t + 1, 10.0 * t + 2, 10.0 * t + 3]), torch.ones(3),
               torch.zeros(3, dtype=torch.bool), torch.zeros(3, dtype=torch.bool),
               torch.tensor(m))
    credited = st.credit_last_valid(torch.tensor([5.0, 7.0, 9.0]),
                                    torch.tensor([True, False, True]))
    assert credited.tolist() == [True, True, False]
    assert st.rewards[1, 0].item() == 6.0 and st.rewards[1, 1].item() == 8.0
    assert st.rewards[:, 2].tolist() == [1.0, 1.0, 1.0]
    assert st.dones[1, 0].item() and not st.dones[1, 1].item() and not st.dones[:, 2].any()
    torch.testing.assert_close(st.last_valid_values(), torch.tensor([11.0, 12.0, 0.0]))


def test_demo_storage_pads_steps_and_objects() -> None:
    trajs = [
        {"robot": torch.randn(4, 5), "objects": torch.randn(4, 2, 4),
         "obj_mask": torch.ones(4, 2, dtype=torch.bool),
         "actions": torch.randint(0, 11, (4, 6))},
        {"robot": torch.randn(2, 5), "objects": torch.randn(2, 3, 4),
         "obj_mask": torch.ones(2, 3, dtype=torch.bool),
         "actions": torch.randint(0, 11, (2, 6))},
    ]
    demos = DemoStorage.from_trajectories(trajs)
    assert demos.obs["objects"].shape == (4, 2, 3, 4)
    assert demos.mask[:, 1].tolist() == [True, True, False, False]
    assert demos.obs["obj_mask"][:, 0, 2].sum() == 0
    assert demos.starts[0].all() and not demos.starts[1:].any()
    torch.testing.assert_close(demos.actions[:2, 1], trajs[1]["actions"])
    with pytest.raises(ValueError, match="logp"):
        next(demos.minibatches(2))
    demos.logp = torch.zeros(4, 2)
    ids = sorted(i for b in demos.minibatches(4) for i in b.demo_ids.tolist())
    assert ids == [0, 1]


def test_split_gives_exactly_the_minibatches_asked_for(make_obs) -> None:
    """Processes under DDP must take equal optimizer steps: 5 envs into 4 is 4 minibatches (torch.chunk gave 3)."""
    st = _filled(make_obs, n=5)
    st.compute_returns(torch.zeros(5))
    assert [len(mb.env_ids) for mb in st.minibatches(4)] == [2, 1, 1, 1]
