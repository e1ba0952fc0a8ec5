"""The per-step functions asp.fuse compiles on a GPU: each traces as one graph, and a game that runs them compiled
plays exactly as one that does not. Traced here with torch.compile's 'aot_eager' backend (dynamo and AOTAutograd,
the same ops, no generated code), since this machine has no GPU; the card's own check is docs/benchmarks.md's."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch._dynamo.utils import counters

import asp
from asp import fuse
from asp.game.game import GameConfig, SelfPlayGame
from asp.game.goals import GoalConfig
from asp.robot.controller import ControlTargets, TCPController
from asp.robot.ik import solve_yaw_pitch
from tests.conftest import skip_unless_backend


@pytest.fixture
def fusing_on_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    """asp.fuse compiles (with aot_eager, every graph whole) on the CPU as it would on CUDA."""
    monkeypatch.setattr(fuse, "fusing", lambda device: True)
    monkeypatch.setattr(fuse, "BACKEND", "aot_eager")
    torch._dynamo.reset()
    counters.clear()
    yield
    torch._dynamo.reset()


def test_fusing_is_for_cuda_alone_and_can_be_turned_off(monkeypatch: pytest.MonkeyPatch) -> None:
    assert not fuse.fusing("cpu")
    assert fuse.fusing("cuda")
    monkeypatch.setenv("ASP_FUSE", "0")
    assert not fuse.fusing("cuda")
    plain = GameConfig
    assert fuse.fused(plain, "cuda") is plain


def _game(n: int = 4) -> SelfPlayGame:
    spec = asp.scene.blocks(2)
    sim = asp.make_backend("warp", spec, num_envs=n, seed=5, device="cpu")
    cfg = GameConfig(alice_steps=4, bob_steps_per_object=3, goals_per_episode=3, goal=GoalConfig(symmetric=True))
    return SelfPlayGame(sim, cfg, seed=5)


def test_a_fused_game_plays_as_the_plain_one(fusing_on_cpu: None) -> None:
    """Observations and every StepInfo field bit for bit over turns, goals and episodes, on warp (whose tcp_pose is
    fused too)."""
    skip_unless_backend("warp")
    fused = _game()
    with pytest.MonkeyPatch.context() as m:
        m.setattr(fuse, "fusing", lambda device: False)
        plain = _game()
    assert fused.world.builder._robot is not fused.world.builder.robot, "the fused game compiles its functions"
    assert plain.world.builder._robot == plain.world.builder.robot
    g = torch.Generator().manual_seed(0)
    ended = 0
    for t in range(14):
        obs = [game.observe() for game in (fused, plain)]
        for a, b in zip(obs[0].alice.values(), obs[1].alice.values(), strict=True):
            assert torch.equal(a, b), t
        for a, b in zip(obs[0].bob.values(), obs[1].bob.values(), strict=True):
            assert torch.equal(a, b), t
        action = torch.rand(4, 6, generator=g) * 2 - 1
        infos = [game.step(action) for game in (fused, plain)]
        for f in infos[0]._fields:
            assert torch.equal(getattr(infos[0], f), getattr(infos[1], f)), (t, f)
        ended += int(infos[0].turn_end.sum())
    assert ended >= 8, "turns ended and goals were validated"
    assert counters["stats"]["unique_graphs"] == 6, "a graph a fused function (validate_goal, objects_at_goal, the "\
        "observation's robot, object and goal rows, tcp_pose's quaternion): none compiled again as turns changed"


def test_the_fused_controller_step_gives_the_torch_path_s_targets(fusing_on_cpu: None) -> None:
    """The GPU's controller path, its IK in torch (a CPU's runs in numba), compiled: the same targets as uncompiled."""
    ctl = TCPController(asp.scene.blocks(1))
    ctl.ik.yaw_pitch = lambda pos, rot, prev: solve_yaw_pitch(torch, ctl.ik.geometry, pos, rot, prev)
    g = torch.Generator().manual_seed(1)
    n = 16
    prev = ControlTargets(torch.tensor(ctl.home_pos).expand(n, 3).clone(), torch.zeros(n, 2), torch.zeros(n),
                          ctl.home_q.to(torch.float32).expand(n, 6).clone())
    for _ in range(5):
        action = torch.rand(n, 6, generator=g) * 2 - 1
        want, got = ctl._apply_tensors(action, prev), ctl._apply_fused(action, prev)
        assert ctl._apply_fused is not ctl._apply_tensors
        for f in dataclasses.fields(want):
            assert torch.equal(getattr(got, f.name), getattr(want, f.name)), f.name
        prev = want
