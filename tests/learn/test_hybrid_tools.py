"""bench/hybrid_cnn.py and bench/image_reliance.py, the hybrid's measuring tools: what they assume of the trainer and
what they read of a policy."""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path
from types import ModuleType

import torch

from asp.game import ALICE, BOB
from asp.learn.networks import STATE_KEYS
from asp.learn.trainer import Trainer
from tests.learn.test_vision_training import vision_config

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_hybrid_cnn_rebuilds_the_networks_a_trainer_starts_with() -> None:
    """The CNN's move is measured from these: they must be the trainer's own initial weights, bit for bit."""
    cfg = vision_config(seed=3)
    trainer = Trainer(cfg)
    rebuilt = _script("hybrid_cnn").initial_agents(cfg, cfg.seed)
    for role in (ALICE, BOB):
        mine, theirs = trainer.agents[role].state_dict(), rebuilt[role].state_dict()
        assert mine.keys() == theirs.keys()
        assert all(torch.equal(mine[k], theirs[k]) for k in mine), role


def test_image_reliance_reads_zero_where_the_image_columns_are_zero_and_more_where_not() -> None:
    tool = _script("image_reliance")
    trainer = Trainer(vision_config())
    for _ in range(3):
        trainer.collect_step()
    agent = trainer.agents[BOB]
    obs = {k: trainer.game.observe().bob[k] for k in (*STATE_KEYS, *agent.cameras)}
    obs["front"] = torch.randint(0, 256, obs["front"].shape, dtype=torch.uint8)  # distinct images in every row
    first = agent.policy.mlp[0].weight
    images = slice(first.shape[1] - agent.vision.out_size, None)
    with torch.no_grad():
        first[:, images] = 0.0
    own = tool.policy_of(agent, obs)
    assert torch.equal(tool.kl(own, tool.policy_of(agent, tool.swapped(obs, agent.cameras))),
                       torch.zeros(len(obs["robot"])))
    with torch.no_grad():
        first[:, images] = torch.randn_like(first[:, images])
        agent.policy.head.weight.normal_()  # a head that starts near uniform would hide the images' effect
    own = tool.policy_of(agent, obs)
    assert tool.kl(own, tool.policy_of(agent, tool.swapped(obs, agent.cameras))).min() > 1e-5


def test_hybrid_cnn_reads_a_bf16_runs_weights_in_float32_as_well() -> None:
    """The float32 row must be the run's own weights without autocast, so that the two rows differ by rounding only."""
    tool = _script("hybrid_cnn")
    plain = vision_config(seed=3)
    vision = replace(plain.network.vision, mixed_precision=True)
    mixed = replace(plain, network=replace(plain.network, vision=vision))
    run = tool.initial_agents(mixed, 3)[BOB].vision.encoder.eval()
    read = tool.initial_agents(tool.in_float32(mixed), 3)[BOB].vision.encoder.eval()
    reference = tool.initial_agents(plain, 3)[BOB].vision.encoder.eval()
    read.load_state_dict(run.state_dict())
    assert mixed.network.vision.mixed_precision and torch.equal(read.fc.weight, reference.fc.weight)
    images = torch.randint(0, 256, (8, *plain.image_size, 3), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.equal(read(images), reference(images))
        assert not torch.equal(run(images), read(images))
        torch.testing.assert_close(run(images), read(images), atol=0.05, rtol=0.05)


def test_hybrid_cnn_reads_the_front_embedding_through_the_runs_vision_normalizer() -> None:
    tool = _script("hybrid_cnn")
    plain = vision_config(seed=3)
    normalized = replace(plain, network=replace(plain.network, vision=replace(plain.network.vision, normalize=True)))
    agent = tool.initial_agents(normalized, 3)[BOB]
    width, fused_width = agent.vision.encoder.embed_size, agent.vision.out_size
    fused = torch.randn(10, fused_width) * torch.rand(fused_width) * 3 + torch.randn(fused_width)
    agent.vision_norm.update(fused)
    start = agent.cameras.index("front") * width
    front = slice(start, start + width)
    torch.testing.assert_close(tool.as_taken(agent, fused[:, front]), agent.vision_norm(fused)[:, front])
    assert torch.equal(tool.as_taken(tool.initial_agents(plain, 3)[BOB], fused[:, front]), fused[:, front])
