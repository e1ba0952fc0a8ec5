"""RoleBuffer -> RolloutStorage (each env's own steps packed, masked GAE, late rewards) and DemoStorage; minibatches."""

from __future__ import annotations

import pytest
import torch

from asp.learn.buffer import RoleBuffer
from asp.learn.losses import gae
from asp.learn.networks import AgentState
from asp.learn.storage import DemoStorage, RolloutStorage


def _state(n: int, h: int = 3) -> AgentState:
    base = torch.arange(n, dtype=torch.float32).unsqueeze(-1).expand(n, h)
    return AgentState(base.clone(), base + 100, base + 200, base + 300)


def _filled(make_obs, t_len: int = 6, n: int = 8, seed: int = 0) -> tuple[RoleBuffer, RolloutStorage]:
    """t_len steps of n envs into a role buffer (each env acting on a random 70% of them), all final."""
    g = torch.Generator().manual_seed(seed)
    buf = RoleBuffer(t_len, n, 5, 3, 4, t_len, (3, 3), torch.device("cpu"))
    ids = torch.arange(n)
    for t in range(t_len):
        acting = torch.rand(n, generator=g) < 0.7
        buf.add_where(ids, acting, make_obs((n,), seed=seed * 100 + t), torch.randint(0, 11, (n, 6), generator=g),
                      torch.randn(n, generator=g), torch.randn(n, generator=g), torch.rand(n, generator=g) < 0.2,
                      _state(n))
        buf.add_reward_where(acting, torch.randn(n, generator=g))
        buf.end_turn_where(acting & (torch.rand(n, generator=g) < 0.2))
    buf.finalize_where(torch.ones(n, dtype=torch.bool))
    return buf, buf.storage(0.9, 0.7)


def test_minibatches_cover_every_env_once_with_whole_sequences(make_obs) -> None:
    _, st = _filled(make_obs)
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
    _, st = _filled(make_obs, n=7)
    ids = [mb.env_ids.tolist() for mb in st.minibatches(3)]
    assert len(ids) == 3 and sorted(i for chunk in ids for i in chunk) == list(range(7))
    with pytest.raises(ValueError):
        list(st.minibatches(8))


def test_each_env_s_own_steps_are_packed_with_masked_gae(make_obs) -> None:
    buf, st = _filled(make_obs)
    written = buf.pos
    for env in range(8):
        k = int(written[env])
        assert st.mask[:k, env].all() and not st.mask[k:, env].any()
    adv, ret = gae(buf.rewards, buf.values, buf.dones, torch.zeros(8), 0.9, 0.7, st.mask)
    torch.testing.assert_close(st.advantages, adv)
    torch.testing.assert_close(st.returns, ret)


def test_nothing_final_gives_no_storage_and_late_rewards_land_on_the_latest_step(make_obs) -> None:
    """Only final steps train; a reward that comes while the role is not acting goes onto its last step."""
    buf = RoleBuffer(4, 3, 5, 3, 4, 4, (3, 3), torch.device("cpu"))
    ids = torch.arange(3)
    for t, acting in enumerate(([True, True, False], [True, False, False])):
        buf.add_where(ids, torch.tensor(acting), make_obs((3,), seed=t), torch.zeros(3, 6, dtype=torch.long),
                      torch.zeros(3), torch.zeros(3), torch.zeros(3, dtype=torch.bool), _state(3))
    assert buf.storage(0.9, 0.7) is None
    buf.add_reward_where(torch.tensor([True, True, True]), torch.tensor([5.0, 7.0, 9.0]))
    assert buf.rewards[:2, :2].tolist() == [[0.0, 7.0], [5.0, 0.0]] and not buf.rewards[:, 2].any()
    buf.finalize_where(torch.tensor([True, False, True]))
    st = buf.storage(0.9, 0.7)
    assert st.num_envs == 1 and st.mask[:, 0].tolist() == [True, True, False, False]  # env 2 has no step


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
    _, st = _filled(make_obs, n=5)
    assert [len(mb.env_ids) for mb in st.minibatches(4)] == [2, 1, 1, 1]
