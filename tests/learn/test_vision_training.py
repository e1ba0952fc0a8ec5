"""Vision gate (b): a short hybrid-policy (`asp train --vision`) run on mujoco trains end to end and resumes;
the rendered images reach the rollout buffers and ABC's demonstrations as uint8, the goal image with them."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest
import torch

from asp.game import ALICE, BOB
from asp.learn.checkpoint import load_checkpoint, save_checkpoint
from asp.learn.config import EvalConfig, parse_train_args
from asp.learn.evaluate import eval_command
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPO, PPOConfig
from asp.learn.trainer import Trainer, _save, train
from asp.learn.validation import train_config_problems
from asp.learn.vision import ImpalaEncoder, VisionConfig
from tests.game.helpers import copy_goal
from tests.learn.test_trainer import teleporting_alice, tiny_config

SIZE = (16, 16)
NETWORK = NetworkConfig(embed_size=16, hidden_size=16, mlp_layers=1, lstm_size=8,
                        vision=VisionConfig(channels=(4, 8), blocks_per_stage=1, embed_size=8))


def vision_config(**kw: object):
    """The trainer tests' tiny run with the hybrid policy on 16x16 images."""
    return tiny_config(vision=True, image_size=SIZE, network=NETWORK, **kw)


def _run(trainer: Trainer, updates: int) -> list[dict[str, float]]:
    rows = []
    for _ in range(updates):
        for _ in range(trainer.cfg.rollout_steps):
            trainer.collect_step()
        rows.append(trainer.update())
    return rows


@pytest.mark.parametrize("rollout", [12, 3], ids=["goal-images-kept-per-step", "goal-images-read-at-the-flush"])
def test_vision_renders_into_the_buffers_and_the_demos_carry_the_goal_image(rollout: int) -> None:
    trainer = Trainer(vision_config(rollout_steps=rollout))
    # rollouts shorter than Alice's turn (4 steps) let the demos take their goal image from the game at the flush
    assert ("goal_image" in trainer._demo_at[ALICE]) == (rollout >= trainer.cfg.game.alice_steps)
    assert trainer.game_config.cameras == ("front", "wrist")
    assert trainer.agents[ALICE].cameras == ("front", "wrist")
    assert trainer.agents[BOB].cameras == ("front", "wrist", "goal")
    teleporting_alice(trainer)
    for _ in range(12):
        trainer.collect_step()
    alice, bob = trainer.buffers[ALICE], trainer.buffers[BOB]
    # Bob's goal image is kept once per turn, the other cameras once per step
    assert set(bob.turn_obs) == {"goal"} and not alice.turn_obs
    for buf, cams in ((alice, ("front", "wrist")), (bob, ("front", "wrist"))):
        assert set(buf.obs) == {"robot", "objects", "obj_mask", *cams}
        for images in [buf.obs[cam] for cam in cams] + list(buf.turn_obs.values()):
            assert images.dtype == torch.uint8 and images.shape[2:] == (*SIZE, 3)
    written = alice.pos[0]
    assert written > 0 and alice.obs["front"][:written, 0].float().std() > 0
    steps = trainer.cfg.game.alice_steps
    demos = trainer.demos
    assert demos, "teleporting Alice sets goals Bob fails: there must be demonstrations"
    obs, actions, _ = demos[0]
    assert set(obs) == {"robot", "objects", "obj_mask", "front", "wrist", "goal"}
    assert obs["goal"].shape == (steps, actions.shape[1], *SIZE, 3) and obs["goal"].dtype == torch.uint8
    assert torch.equal(obs["goal"][0], obs["goal"][-1]) and obs["goal"].float().std() > 0
    # the goal image is the front camera with the robot hidden: unlike Alice's own front images of that turn
    assert not torch.equal(obs["goal"][-1], obs["front"][-1])
    # and it is the image Bob saw for that goal in his turn
    seen = bob.turn_obs["goal"].flatten(0, 1)
    for m in range(actions.shape[1]):
        assert (seen == obs["goal"][0, m]).flatten(1).all(1).any(), f"demo {m}'s goal image is none Bob saw"


def test_a_vision_update_trains_the_shared_encoder_by_ppo_and_abc() -> None:
    trainer = Trainer(vision_config())
    teleporting_alice(trainer)
    before = {r: {k: v.clone() for k, v in a.vision.state_dict().items()} for r, a in trainer.agents.items()}
    rows = _run(trainer, 2)
    assert sum(row.get("bob/demos", 0.0) for row in rows) > 0
    assert all(torch.isfinite(torch.tensor(v)) for row in rows for v in row.values())
    for role, agent in trainer.agents.items():
        after = agent.vision.state_dict()
        assert any(not torch.equal(before[role][k], after[k]) for k in after), f"role {role}'s CNN did not train"


def test_checkpointed_images_train_as_the_plain_pass() -> None:
    """VisionConfig.checkpoint_images in real updates (PPO and ABC through the packed LSTM): the weights after them
    are the plain pass's, to float rounding."""
    trainers = []
    for chunk in (0, 5):
        network = dataclasses.replace(NETWORK, vision=dataclasses.replace(NETWORK.vision, checkpoint_images=chunk))
        trainer = Trainer(tiny_config(vision=True, image_size=SIZE, network=network))
        teleporting_alice(trainer)
        _run(trainer, 2)
        trainers.append(trainer)
    plain, chunked = trainers
    for role in plain.agents:
        sa, sb = plain.agents[role].state_dict(), chunked.agents[role].state_dict()
        for name, value in sa.items():
            assert torch.allclose(value.float(), sb[name].float(), atol=1e-5), f"role {role} {name}"


def test_vision_epochs_train_the_cnn_in_the_first_epochs_only() -> None:
    """--ppo.vision-epochs 1 of 3: the CNN ends the update as after one epoch alone, the rest trains in all three."""
    agents = {}
    for name, epochs, vision_epochs in (("first", 3, 1), ("one", 1, 0), ("all", 3, 0)):
        trainer = Trainer(vision_config(ppo=PPOConfig(update_epochs=epochs, vision_epochs=vision_epochs)))
        _run(trainer, 1)  # a random Alice's turns end within the first update: her CNN gets gradients
        agents[name] = trainer.agents[ALICE].state_dict()
    first, one, every = agents["first"], agents["one"], agents["all"]
    cnn = [k for k in first if k.startswith("vision.")]
    assert cnn and all(torch.equal(first[k], one[k]) for k in cnn)
    assert any(not torch.equal(first[k], every[k]) for k in cnn)
    assert any(not torch.equal(first[k], one[k]) for k in first if not k.startswith("vision."))
    problems = " ".join(train_config_problems(vision_config(ppo=PPOConfig(vision_epochs=1), distributed=True)))
    assert "--ppo.vision-epochs leaves the CNN without gradients" in problems


def test_epochs_past_vision_epochs_train_on_embeddings_encoded_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """--ppo.vision-epochs 1 of 3: once the CNN stops training, every image (the demos' too) is encoded once and the
    later epochs encode none; the weights end as when those epochs encode their minibatches again, without
    gradients."""
    encoded = {"frozen": 0, "once": 0}
    frozen = [False]  # from the CNN's last training epoch to the update's end
    encode, embed_once, update = ImpalaEncoder.forward, PPO.frozen_embeddings, PPO.update

    def counting(self: ImpalaEncoder, images: torch.Tensor) -> torch.Tensor:
        if not frozen[0]:
            return encode(self, images)
        encoded["frozen"] += images.shape[:-3].numel()
        with torch.no_grad():
            return encode(self, images)

    def counted_once(self: PPO, *args: object) -> object:
        frozen[0] = True
        before = encoded["frozen"]
        out = embed_once(self, *args)
        encoded["once"] += encoded["frozen"] - before
        return out

    def updating(self: PPO, *args: object, **kwargs: object) -> object:
        try:
            return update(self, *args, **kwargs)
        finally:
            frozen[0] = False

    monkeypatch.setattr(ImpalaEncoder, "forward", counting)
    monkeypatch.setattr(PPO, "frozen_embeddings", counted_once)
    monkeypatch.setattr(PPO, "update", updating)
    agents, counts = [], []
    for once in (True, False):
        if not once:  # the reference: the later epochs encode their minibatches' images again
            monkeypatch.setattr(PPO, "frozen_embeddings", lambda *args: (frozen.__setitem__(0, True), (None, None))[1])
        encoded.update(frozen=0, once=0)
        trainer = Trainer(vision_config(ppo=PPOConfig(vision_epochs=1)))
        teleporting_alice(trainer)
        rows = _run(trainer, 2)
        agents.append({r: a.state_dict() for r, a in trainer.agents.items()})
        counts.append(dict(encoded))
    assert sum(row.get("bob/demos", 0.0) for row in rows) > 0
    (once, again), (kept, recomputed) = counts, agents
    assert once["frozen"] == once["once"] > 0, once
    assert again["frozen"] > once["frozen"], (once, again)
    for role, state in kept.items():
        for name, value in state.items():
            assert torch.allclose(value.float(), recomputed[role][name].float(), atol=1e-5), f"role {role} {name}"


@pytest.mark.parametrize("vision_epochs", [0, 1], ids=["cnn-every-epoch", "cnn-first-epoch"])
def test_a_normalized_embedding_reaches_the_networks_standardized_by_the_final_cnns_statistics(
        monkeypatch: pytest.MonkeyPatch, vision_epochs: int) -> None:
    """VisionConfig.normalize: an update folds its rollout's raw embeddings under the CNN's final weights into the
    vision normalizer, and the networks take the embedding standardized: unit variation over those steps."""
    network = dataclasses.replace(NETWORK, vision=dataclasses.replace(NETWORK.vision, normalize=True))
    trainer = Trainer(tiny_config(vision=True, image_size=SIZE, network=network, ppo=PPOConfig(vision_epochs=vision_epochs)))
    teleporting_alice(trainer)
    storages, update = {}, PPO.update
    monkeypatch.setattr(PPO, "update", lambda self, storage, *a, **k: (storages.__setitem__(id(self), storage),
                                                                       update(self, storage, *a, **k))[1])
    _run(trainer, 1)
    for role, agent in trainer.agents.items():
        storage = storages[id(trainer.ppo[role])]
        raw = trainer.ppo[role].frozen_embeddings(storage, None, 1)[0][storage.mask].double()
        norm = agent.vision_norm
        assert norm.count == len(raw) > 1
        assert torch.allclose(norm.mean, raw.mean(0), atol=1e-9) and torch.allclose(norm.var, raw.var(0, False), atol=1e-9)
        varies = raw.std(0) > 1e-6
        assert varies.any()
        seen = norm(raw.float())
        assert torch.allclose(seen.std(0, False)[varies], torch.ones(int(varies.sum())), atol=0.05)
        obs = storage._obs(torch.arange(2), torch.arange(2))
        with torch.no_grad():
            assert torch.equal(agent.embed_images(obs), norm(agent.vision(obs)))


def test_a_resumed_vision_trainer_takes_the_same_next_update(tmp_path: Path) -> None:
    cfg = vision_config()
    a = Trainer(cfg)
    _run(a, 2)
    save_checkpoint(tmp_path / "checkpoint.pt", a.state_dict())
    a.start_episodes()
    b = Trainer(cfg)
    b.load_state_dict(load_checkpoint(tmp_path / "checkpoint.pt"))
    _run(a, 1)
    _run(b, 1)
    for role in a.agents:
        sa, sb = a.agents[role].state_dict(), b.agents[role].state_dict()
        assert any(k.startswith("vision.") for k in sa)
        for name, value in sa.items():
            assert torch.equal(value, sb[name]), f"role {role} {name} differs after resume"


@pytest.mark.slow
def test_b_asp_train_vision_runs_end_to_end_and_resumes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    cfg = dataclasses.replace(vision_config(total_env_steps=2 * 12 * 2, checkpoint_every=1, eval_every=2, eval_episodes=2,
                                            eval_envs=2), run_dir=str(run))
    train(cfg)
    first = load_checkpoint(run / "checkpoint.pt")
    assert first["update_count"] == 2 and first["config"]["vision"] is True
    train(dataclasses.replace(cfg, resume=str(run), total_env_steps=2 * 12 * 4))
    final = load_checkpoint(run / "checkpoint.pt")
    assert final["update_count"] == 4 and final["env_steps"] == 2 * 12 * 4
    assert final["ppo"][BOB]["agent"]["vision.encoder.fc.weight"].shape[0] == NETWORK.vision.embed_size
    alice_fc = "vision.encoder.fc.weight"  # random Alices seldom set a goal Bob plays: her CNN trains every update
    assert not torch.equal(final["ppo"][ALICE]["agent"][alice_fc], first["ppo"][ALICE]["agent"][alice_fc])
    rows = [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and all("eval/push-1/success_rate" in r for r in rows[1::2])
    # asp eval on the hybrid checkpoint: Bob sees front, wrist and goal images at his own size.
    res = eval_command(EvalConfig(checkpoint=str(run), holdout="push-1", episodes=2, num_envs=2, modes=("sampled",)))
    assert res["push-1/sampled"]["goals"] >= 2


def test_init_from_state_starts_a_hybrid_that_acts_as_the_state_agents_did_and_then_learns_to_see(
        tmp_path: Path) -> None:
    """--init-from-state (a training aid): a state run's agents, widened into the hybrid's networks with zero image
    columns, give the same actions, log-probabilities and values; an update then moves the image columns."""
    state = Trainer(tiny_config())
    teleporting_alice(state)
    _run(state, 1)
    (tmp_path / "source").mkdir()
    _save(state, tmp_path / "source")
    hybrid = Trainer(vision_config(init_from=str(tmp_path / "source"), init_from_state=True))
    obs = hybrid.game.observe()
    for role, role_obs in ((ALICE, obs.alice), (BOB, obs.bob)):
        theirs, ours = state.agents[role].state_dict(), hybrid.agents[role].state_dict()
        assert any(k.startswith("vision.") for k in ours) and not any(k.startswith("vision.") for k in theirs)
        for key, value in theirs.items():
            if key.endswith("mlp.0.weight"):
                width = value.shape[1]
                assert torch.equal(ours[key][:, :width], value) and not ours[key][:, width:].any(), key
                assert ours[key].shape[1] == width + len(hybrid.agents[role].cameras) * NETWORK.vision.embed_size
            else:
                assert torch.equal(ours[key], value), key
        start = torch.ones(hybrid.cfg.num_envs, dtype=torch.bool)
        acted = [agent.act({k: role_obs[k] for k in keys}, agent.initial_state(hybrid.cfg.num_envs, "cpu"), start,
                           deterministic=True)
                 for agent, keys in ((state.agents[role], ("robot", "objects", "obj_mask")),
                                     (hybrid.agents[role], hybrid.obs_keys[role]))]
        assert torch.equal(acted[0][0], acted[1][0]), f"role {role}: other actions"
        for a, b in zip(acted[0][1:3], acted[1][1:3], strict=True):
            assert torch.allclose(a, b, atol=1e-5), f"role {role}: {a} against {b}"
    column = "policy.mlp.0.weight"
    width = state.agents[ALICE].state_dict()[column].shape[1]
    _run(hybrid, 1)  # a random Alice's turns end every update: her image columns get gradients
    assert hybrid.agents[ALICE].state_dict()[column][:, width:].abs().max() > 0


def test_init_from_state_is_refused_without_vision_or_from_a_hybrid(tmp_path: Path) -> None:
    hybrid = Trainer(vision_config())
    (tmp_path / "hybrid").mkdir()
    _save(hybrid, tmp_path / "hybrid")
    problems = " ".join(train_config_problems(tiny_config(init_from=str(tmp_path / "hybrid"), init_from_state=True)))
    assert "--init-from-state starts a --vision run from the state agents of --init-from: it needs both" in problems
    problems = " ".join(train_config_problems(vision_config(init_from=str(tmp_path / "hybrid"), init_from_state=True)))
    assert "--init-from-state takes a state-only run's agents; these have cameras" in problems


def test_a_hybrid_run_starts_from_agents_whose_cnn_ran_otherwise(tmp_path: Path) -> None:
    """How the CNN runs (bf16, chunks, layout, compile) is not its architecture: --init-from takes such agents."""
    source = Trainer(vision_config())
    _save(source, tmp_path)
    vision = dataclasses.replace(NETWORK.vision, mixed_precision=True, checkpoint_images=4, channels_last=False)
    other = Trainer(dataclasses.replace(vision_config(init_from=str(tmp_path)),
                                        network=dataclasses.replace(NETWORK, vision=vision)))
    for role in (ALICE, BOB):
        theirs, ours = source.agents[role].state_dict(), other.agents[role].state_dict()
        assert theirs.keys() == ours.keys() and all(torch.equal(ours[k], v) for k, v in theirs.items()), role
    wider = dataclasses.replace(NETWORK, vision=dataclasses.replace(NETWORK.vision, channels=(4, 16)))
    with pytest.raises(ValueError, match="other networks"):
        Trainer(dataclasses.replace(vision_config(init_from=str(tmp_path)), network=wider))


def test_asp_train_vision_flags_parse_and_are_checked() -> None:
    cfg = parse_train_args(["--vision", "--image-size", "32", "24", "--network.vision.channels", "8", "16"])
    assert cfg.vision and cfg.image_size == (32, 24) and cfg.network.vision.channels == (8, 16)
    assert train_config_problems(cfg) == []
    assert not parse_train_args([]).vision
    problems = " ".join(train_config_problems(dataclasses.replace(cfg, image_size=(0, 24))))
    assert "--image-size" in problems
    compiled = parse_train_args(["--vision", "--network.vision.compile", "--async-update"])
    assert "--network.vision.compile traces the CNN" in " ".join(train_config_problems(compiled))
    assert train_config_problems(dataclasses.replace(compiled, async_update=False)) == []


def test_selfplay_bench_times_rendering_and_the_cnn_with_vision() -> None:
    from asp.bench import PHASES, BenchConfig, _train_config, bench_selfplay

    cfg = BenchConfig(backend="mujoco", num_envs="2", steps=3, selfplay=True, preset="smoke", updates=1, vision=True,
                      vision_size=16, vision_channels="8,16")
    assert _train_config(cfg, 2).network.vision.channels == (8, 16)
    assert _train_config(dataclasses.replace(cfg, vision_channels=""), 2).network.vision.channels == (16, 32, 32)
    rates, phases = bench_selfplay(cfg)
    game, training = phases
    assert rates[0]["train_steps_per_s"] > 0
    assert game["render_ms"] > 0 and game["vision_ms"] == 0
    assert training["render_ms"] > 0 and training["vision_ms"] > 0
    assert sum(training[f"{p}_%"] for p in PHASES) == pytest.approx(100)


def test_vision_collection_reads_the_device_once_a_step_to_pick_the_acting_rows() -> None:
    """The sync counter of tests/learn/test_no_sync.py, also over the CNN: with the goal images drawn as on a GPU, the
    one read a step is the trainer's for the rows that act and the goals to encode (documented there), none from the
    images' way into the networks and buffers."""
    from tests.learn.test_no_sync import ROOT, WATCHED, _helped_trainer, count_syncs

    with pytest.MonkeyPatch.context() as mp:
        trainer = _helped_trainer(mp, vision=True, image_size=SIZE, network=NETWORK)
        trainer.game.render_goals_apart = False  # as on a GPU: no read for the goals to render
        calls = []
        for _ in range(2):
            with count_syncs((*WATCHED, ROOT / "learn" / "vision.py")) as counter:
                for _ in range(trainer.cfg.rollout_steps):
                    trainer.collect_step()
            calls += counter.calls
            trainer.update()
    assert trainer.game.metrics()["bob_goals"] > 0
    own = (ROOT / "learn" / "trainer.py").read_text().splitlines()
    documented = {"trainer.py": (own, ("the hybrid's device read",))}

    def allowed(call: str) -> bool:
        name, line = call.split()[0].split(":")
        text, marks = documented.get(name, ([], ()))
        return any(mark in text[int(line) - 1] for mark in marks)

    others = [c for c in calls if not allowed(c)]
    assert calls and not others, "\n".join(others)
    assert sum(c.startswith("trainer.py") for c in calls) == 2 * trainer.cfg.rollout_steps


def _assert_same_collection(a: Trainer, b: Trainer) -> None:
    """Both trainers' buffers hold the same steps and actions, their log-probabilities and values to float rounding."""
    for role in (ALICE, BOB):
        x, y = a.buffers[role], b.buffers[role]
        assert torch.equal(x.pos, y.pos) and x.pos.sum() > 0
        assert torch.equal(x.actions, y.actions)
        assert torch.allclose(x.logp, y.logp, atol=1e-5) and torch.allclose(x.values, y.values, atol=1e-5)


def test_a_hybrid_encodes_each_envs_images_for_the_role_that_acts_alone() -> None:
    """Trainer.acting_rows_only: each step the CNNs see every env once (Alice's rows or Bob's), not twice, and the
    actions, log-probabilities and values are those of the whole-group pass that masks the idle rows."""
    trainers, rows = [], []
    for alone in (True, False):
        trainer = Trainer(vision_config(num_envs=6, opponent_share=0.5))
        trainer.acting_rows_only = {r: alone for r in trainer.acting_rows_only}
        teleporting_alice(trainer)
        seen = []
        for agent in (*trainer.agents.values(), *trainer.past.values()):
            embed = agent.embed_images
            agent.embed_images = lambda obs, embed=embed, seen=seen: seen.append(obs["front"].shape[0]) or embed(obs)
        for _ in range(2 * trainer.cfg.rollout_steps):
            trainer.collect_step()
        trainers.append(trainer)
        rows.append(sum(seen))
    steps = 2 * trainers[0].cfg.rollout_steps
    assert rows == [steps * 6, 2 * steps * 6]
    _assert_same_collection(*trainers)


@pytest.mark.parametrize("rollout, perfect_bob", [(16, False), (12, True)],
                         ids=["a-turn-across-an-update", "two-goals-in-a-rollout"])
def test_bobs_goal_image_is_encoded_once_a_goal_and_weights_and_acts_as_if_encoded_every_step(
        rollout: int, perfect_bob: bool) -> None:
    """Trainer.goal_cache: the goal's embedding is kept for Bob's turn and made again for each new goal and after each
    update (new weights); Bob's actions, log-probabilities and values are those of encoding it at every step."""
    trainers, goals = [], []
    for cache in (True, False):
        trainer = Trainer(vision_config(num_envs=6, opponent_share=0.5, rollout_steps=rollout, ppo=PPOConfig(lr=1e-2)))
        trainer.goal_cache = cache
        teleporting_alice(trainer, spots=3)
        if perfect_bob:  # every goal solved at once: an episode's two goals both go to Bob, in one rollout
            def solved(action: torch.Tensor, step: object = trainer.game.step, game: object = trainer.game) -> object:
                copy_goal(game, (game.role == BOB).nonzero().flatten().tolist())
                return step(action)
            trainer.game.step = solved
        encoded, checked = [0], [0]
        for agent in (trainer.agents[BOB], trainer.past[BOB]):
            for name in ("embed_images", "embed_camera"):
                def counted(*args: object, fn: object = getattr(agent, name), name: str = name,
                            encoded: list[int] = encoded) -> object:
                    obs = args[0]
                    if name == "embed_camera":
                        encoded[0] += obs.shape[0]
                    elif "goal_embedding" not in obs and "goal_frame" not in obs and obs["goal"].dim() == 4:
                        encoded[0] += obs["goal"].shape[0]  # a collection step's (the update's hold frames)
                    return fn(*args)
                setattr(agent, name, counted)
        # with 16-step rollouts the update after Bob's first turn falls inside his second: its goal is encoded again
        for r in range(2):
            for _ in range(trainer.cfg.rollout_steps):
                trainer.collect_step()
                if cache:  # what the next step acts on: each kept embedding is its env's goal's, under its weights
                    kept = ((trainer.game.role == BOB) & ~trainer.goal_stale).nonzero().squeeze(-1)
                    for e in kept.tolist():
                        agent = trainer.agents[BOB] if trainer.current[BOB][e] else trainer.past[BOB]
                        want = agent.vision.encoder(trainer.game.goals.image[e : e + 1])[0]
                        assert torch.allclose(trainer.goal_embedding[e], want, atol=1e-6), e
                    checked[0] += kept.numel()
            if not r:
                trainer.update()
        trainers.append(trainer)
        goals.append(encoded[0])
        assert checked[0] > 0 or not cache or perfect_bob  # a perfect Bob's turns are one step
    assert 0 < goals[0] <= goals[1] and (goals[0] < goals[1] or perfect_bob), goals  # a perfect Bob's turns: a step
    _assert_same_collection(*trainers)


@pytest.mark.parametrize("vision", [True, False], ids=["hybrid", "state"])
def test_an_update_out_of_memory_says_what_to_change_in_a_hybrid_and_passes_through_otherwise(
        vision: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    trainer = Trainer(vision_config() if vision else tiny_config())
    trainer.collect_rollout()

    def out_of_memory(*args: object) -> None:
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 574.00 MiB.")

    for role in (ALICE, BOB):
        monkeypatch.setattr(trainer.ppo[role], "update", out_of_memory)
    with pytest.raises(torch.OutOfMemoryError) as raised:
        trainer.update()
    message = str(raised.value)
    assert message.endswith("CUDA out of memory. Tried to allocate 574.00 MiB.")
    assert ("--network.vision.checkpoint-images" in message) == vision
    if vision:
        images = re.search(r"about ([\d,]+) images of 16x16", message)
        assert images and int(images.group(1).replace(",", "")) > 0, message
