"""PPOConfig.cuda_graphs: padded minibatches and an LSTM a cell a step train as the packed update does."""

from __future__ import annotations

import copy

import pytest
import torch

from asp.learn.graphs import padded_columns
from asp.learn.networks import ActorCritic, NetworkConfig
from asp.learn.ppo import PPO, PPOConfig
from asp.learn.storage import DemoStorage, RolloutStorage


def _storage(make_obs, agent: ActorCritic, n: int, t_len: int, device: torch.device) -> RolloutStorage:
    """n sequences of t_len steps with resets and a tenth of the steps not training."""
    g = torch.Generator().manual_seed(3)
    starts = torch.rand(t_len, n, generator=g) < 0.2
    starts[0, ::2] = True
    f = torch.randn(t_len, n, generator=g)
    return RolloutStorage(
        obs={k: v.to(device) for k, v in make_obs((t_len, n), seed=4).items()},
        actions=torch.randint(0, 11, (t_len, n, 6), generator=g).to(device),
        logp=(f * 0.1 - 14.0).to(device), values=f.to(device), rewards=f.to(device), starts=starts.to(device),
        mask=(torch.rand(t_len, n, generator=g) > 0.1).to(device), advantages=torch.randn(t_len, n, generator=g).to(device),
        returns=torch.randn(t_len, n, generator=g).to(device),
        initial_state=type(agent.initial_state(1))(*(torch.randn(n, agent.config.lstm_size, generator=g).to(device)
                                                    for _ in range(4))))


def _demos(make_obs, m: int, length: int, lstm: int, device: torch.device) -> DemoStorage:
    g = torch.Generator().manual_seed(5)
    mask = torch.ones(length, m, dtype=torch.bool)
    mask[length // 2:, : m // 3] = False
    memory = tuple(torch.randn(m, lstm, generator=g).to(device) for _ in range(2))
    return DemoStorage({k: v.to(device) for k, v in make_obs((length, m), seed=6).items()},
                       torch.randint(0, 11, (length, m, 6), generator=g).to(device), mask.to(device), memory=memory)


def _pair(make_obs, tiny: NetworkConfig, device: torch.device, **cfg: object) -> tuple[PPO, PPO]:
    """Two PPOs on one agent's copies, the second with cuda_graphs."""
    torch.manual_seed(0)
    agent = ActorCritic(5, 4, tiny).to(device)
    config = PPOConfig(num_minibatches=2, lr=3e-3, **cfg)
    return PPO(agent, config), PPO(copy.deepcopy(agent), PPOConfig(**{**config.__dict__, "cuda_graphs": True}))


def _train(ppo: PPO, storage: RolloutStorage, demos: DemoStorage, updates: int) -> list[dict[str, float]]:
    rows = []
    for _ in range(updates):
        demos.logp = None
        rows.append(ppo.update(storage, demos))
    return rows


def _same(plain: PPO, graphed: PPO, rows: tuple[list, list], atol: float) -> None:
    for a, b in zip(plain.agent.state_dict().values(), graphed.agent.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, atol=atol, rtol=1e-4)
    for row_a, row_b in zip(*rows, strict=True):
        assert row_a.keys() | {"graph_replays"} == row_b.keys()
        for k in row_a:
            if k != "update_time_s":
                assert row_a[k] == pytest.approx(row_b[k], rel=1e-3, abs=atol), k


def test_padded_columns_add_at_most_an_eighth() -> None:
    sizes = range(1, 5000)
    padded = [padded_columns(n) for n in sizes]
    assert all(n <= p <= n * 9 / 8 for n, p in zip(sizes, padded, strict=True))
    assert padded[:16] == list(range(1, 17)) and padded_columns(17) == 18 and padded_columns(1000) == 1024
    assert len(set(padded[1000:2000])) <= 9  # few graphs over a doubling


def test_padded_cell_steps_train_as_the_packed_ones(make_obs, tiny: NetworkConfig) -> None:
    """On the CPU the cuda_graphs path runs eagerly: 37 sequences in two minibatches (19 padded to 20, 18) and 38
    demos of 19 steps (19 each, padded to 20 demos of 20 steps) give the packed update's weights and metrics over two
    updates, the rate's warm-up included."""
    cpu = torch.device("cpu")
    plain, graphed = _pair(make_obs, tiny, cpu, lr_warmup=4)
    storage = _storage(make_obs, plain.agent, 37, 7, cpu)
    demos = _demos(make_obs, 38, 19, tiny.lstm_size, cpu)
    rows = _train(plain, storage, demos, 2), _train(graphed, storage, demos, 2)
    assert len(graphed.graphed.shapes) == 2 and not any(s.graph for s in graphed.graphed.shapes.values())
    assert {tuple(b.shape[:2]) for s in graphed.graphed.shapes.values() for k, b in s.buffers.items()
            if k == "demo.mask"} == {(20, 20)}
    _same(plain, graphed, rows, atol=2e-5)


CUDA_ATOL = 5e-4
"""cuDNN's packed LSTM against the graphs' fused cells: after 18 Adam steps at lr 3e-3, 1 weight of 144 differed by
1.2e-4 on an H200 (docs/results/h200-2026-12-25-s34/tests.txt); padding that trains (its mask copied, not False)
moved a weight by 0.015 in the CPU test's 12 steps"""


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
def test_graph_replays_train_as_the_packed_steps_on_cuda(make_obs, tiny: NetworkConfig) -> None:
    """Three updates of six Adam steps: each of the two shapes warms up eagerly, is captured, then replays; a
    round trip through state_dict drops the graphs and the next update captures again."""
    cuda = torch.device("cuda")
    plain, graphed = _pair(make_obs, tiny, cuda, lr_warmup=8)
    storage = _storage(make_obs, plain.agent, 37, 7, cuda)
    demos = _demos(make_obs, 38, 19, tiny.lstm_size, cuda)
    rows = _train(plain, storage, demos, 3), _train(graphed, storage, demos, 3)
    assert [row["graph_replays"] for row in rows[1]] == [2, 6, 6]  # each shape: two eager steps, then replays
    _same(plain, graphed, rows, atol=CUDA_ATOL)
    graphed.load_state_dict(graphed.state_dict())
    assert not graphed.graphed.shapes
    rows = _train(plain, storage, demos, 2), _train(graphed, storage, demos, 2)
    assert [row["graph_replays"] for row in rows[1]] == [2, 6]
    _same(plain, graphed, rows, atol=CUDA_ATOL)
