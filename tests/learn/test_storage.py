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


def _goal_run(make_obs, buf: RoleBuffer, turn_lengths: list[list[int]], seed: int = 0) -> dict[str, list]:
    """Each env plays turns of the given lengths with one goal image per turn (its env, turn: a distinct value)
    and a new front image every step; returns the images written per env, step by step."""
    n = len(turn_lengths)
    ids, g = torch.arange(n), torch.Generator().manual_seed(seed)
    plan = [[(turn, k == length - 1) for turn, length in enumerate(lengths) for k in range(length)]
            for lengths in turn_lengths]
    written: dict[str, list] = {"front": [[] for _ in range(n)], "goal": [[] for _ in range(n)]}
    for t in range(max(len(p) for p in plan)):
        acting = torch.tensor([t < len(p) for p in plan])
        obs = make_obs((n,), seed=seed * 100 + t)
        obs["front"] = torch.randint(0, 256, (n, 4, 5, 3), dtype=torch.uint8, generator=g)
        obs["goal"] = torch.stack([torch.full((4, 5, 3), 10 * e + (plan[e][t][0] if t < len(plan[e]) else 0),
                                              dtype=torch.uint8) for e in range(n)])
        buf.add_where(ids, acting, obs, torch.zeros(n, 6, dtype=torch.long), torch.zeros(n), torch.zeros(n),
                      torch.zeros(n, dtype=torch.bool), _state(n))
        for e in range(n):
            if acting[e]:
                written["front"][e].append(obs["front"][e])
                written["goal"][e].append(obs["goal"][e])
        buf.end_turn_where(torch.tensor([t < len(p) and p[t][1] for p in plan]))
    buf.finalize_where(torch.ones(n, dtype=torch.bool))
    return written


def test_a_turn_camera_is_kept_once_per_turn_and_read_back_on_every_step(make_obs) -> None:
    """Bob's goal image stored per turn: the storage and a demo segment give every step its turn's image, and
    the per-step store holds no goal images at all."""
    buf = RoleBuffer(12, 2, 5, 3, 4, 12, (3, 3), torch.device("cpu"), cameras=("front", "goal"),
                     image_size=(4, 5), turn_cameras=("goal",), turn_slots=4)
    assert "goal" not in buf.obs and buf.turn_obs["goal"].shape == (4, 2, 4, 5, 3)
    written = _goal_run(make_obs, buf, [[3, 1, 4], [5, 2]])
    st = buf.storage(0.9, 0.7)
    assert buf.lost_steps == 0
    for env, k in ((0, 8), (1, 7)):
        assert st.mask[:k, env].all() and not st.mask[k:, env].any()
        torch.testing.assert_close(st.obs["goal"][:k, env], torch.stack(written["goal"][env]))
        torch.testing.assert_close(st.obs["front"][:k, env], torch.stack(written["front"][env]))
    seg, _ = buf.segment(torch.tensor([0, 1]), torch.tensor([2, 4]), 3)
    torch.testing.assert_close(seg["goal"][:, 0], torch.stack(written["goal"][0][2:5]))
    torch.testing.assert_close(seg["goal"][:, 1], torch.stack(written["goal"][1][4:7]))


def test_steps_whose_turn_left_the_ring_do_not_train(make_obs) -> None:
    """Three turns in a ring of two: the first turn's steps lose their goal image and are left out of training
    (counted); the later turns train with theirs."""
    buf = RoleBuffer(8, 1, 5, 3, 4, 8, (3, 3), torch.device("cpu"), cameras=("goal",), image_size=(4, 5),
                     turn_cameras=("goal",), turn_slots=2)
    written = _goal_run(make_obs, buf, [[2, 1, 3]])
    st = buf.storage(0.9, 0.7)
    assert buf.lost_steps == 2
    assert st.mask[:, 0].tolist() == [False, False, True, True, True, True, False, False]
    torch.testing.assert_close(st.obs["goal"][2:6, 0], torch.stack(written["goal"][0][2:6]))
    assert not st.obs["goal"][:2].any()


def test_turn_cameras_must_be_cameras() -> None:
    with pytest.raises(ValueError, match="turn_cameras"):
        RoleBuffer(8, 1, 5, 3, 4, 8, (3, 3), torch.device("cpu"), cameras=("front",), turn_cameras=("goal",))


def test_a_turn_camera_survives_the_shift_after_an_update(make_obs) -> None:
    """A turn that straddles an update keeps its goal image after the buffer shifts its columns."""
    buf = RoleBuffer(12, 1, 5, 3, 4, 4, (3, 3), torch.device("cpu"), cameras=("goal",), image_size=(4, 5),
                     turn_cameras=("goal",), turn_slots=2)
    ids, no = torch.arange(1), torch.zeros(1, dtype=torch.bool)

    def play(steps: int, image: int, end: bool) -> None:
        for k in range(steps):
            obs = make_obs((1,), seed=k)
            obs["goal"] = torch.full((1, 4, 5, 3), image, dtype=torch.uint8)
            buf.add_where(ids, ~no, obs, torch.zeros(1, 6, dtype=torch.long), torch.zeros(1), torch.zeros(1), no,
                          _state(1))
        buf.end_turn_where(torch.tensor([end]))

    play(5, 7, end=True)
    buf.finalize_where(~no)
    play(2, 9, end=False)
    assert buf.storage(0.9, 0.7).mask.sum() == 5
    assert buf.advance().tolist() == [4]
    play(2, 9, end=True)
    buf.finalize_where(~no)
    st = buf.storage(0.9, 0.7)
    assert buf.lost_steps == 0 and st.mask.sum() == 4
    assert st.obs["goal"][st.mask].eq(9).all() and st.obs["goal"][0, 0].eq(7).all()
