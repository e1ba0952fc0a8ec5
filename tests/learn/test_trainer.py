"""The self-play runner on the mujoco backend: ABC relabelling, checkpoints, resume after SIGKILL."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from asp.actions import bins_to_actions
from asp.game import ALICE, BOB, OBJECT_DIM, GameConfig
from asp.game.observations import BOB_ROBOT_DIM
from asp.learn.checkpoint import load_bob_state, load_checkpoint, save_checkpoint
from asp.learn.config import TrainConfig, preset
from asp.learn.evaluate import evaluate_bob, load_bob, observes_time_left
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPOConfig
from asp.learn.trainer import Trainer, build_game, train
from tests.game.helpers import SPOTS, place


def tiny_game(**kw: object) -> GameConfig:
    """Tiny turns: Alice 4 steps, Bob 3 an object, 2 goals an episode."""
    return GameConfig(**{"alice_steps": 4, "bob_steps_per_object": 3, "goals_per_episode": 2, **kw})


def tiny_config(**kw: object) -> TrainConfig:
    """Two worlds, tiny turns and networks: a few seconds per update on two cores."""
    base = dict(num_envs=2, rollout_steps=12, bptt=4, game=tiny_game(), eval_every=0, progress=False,
                opponent_share=0.0, pool_every=1,
                network=NetworkConfig(embed_size=16, hidden_size=16, mlp_layers=1, lstm_size=8))
    base.update(kw)
    return dataclasses.replace(TrainConfig(), **base)


def teleporting_alice(trainer: Trainer, spots: int = 1) -> list[tuple[int, torch.Tensor]]:
    """Make every Alice turn set a valid goal (block 0 moved on her last step to a free spot, the first of SPOTS, or
    one of the first `spots` in turn step by step); log her actions."""
    game, taken, steps = trainer.game, [], [0]
    step = game.step

    def wrapped(action: torch.Tensor):
        alice = (game.role == ALICE).nonzero().flatten().tolist()
        taken.extend((e, action[e].clone()) for e in alice)
        last = ((game.role == ALICE) & (game.turn_step == trainer.cfg.game.alice_steps - 1)).nonzero().flatten()
        place(trainer.sim, last.tolist(), 0, SPOTS[steps[0] % spots])
        steps[0] += 1
        return step(action)

    game.step = wrapped
    return taken


def test_abc_demos_are_alices_turns_relabelled_with_her_goals() -> None:
    trainer = Trainer(tiny_config())
    taken = teleporting_alice(trainer)
    for _ in range(12):
        trainer.collect_step()
    assert trainer.demos, "Bob (random, 3 steps) failed goals, so there must be demonstrations"
    obs, actions, _ = trainer.demos[0]
    length = trainer.cfg.game.alice_steps
    assert actions.shape[0] == length and obs["objects"].shape[-1] > OBJECT_DIM
    goal = obs["objects"][..., OBJECT_DIM : OBJECT_DIM + 3]
    spot = torch.tensor(SPOTS[0], dtype=goal.dtype)
    assert torch.allclose(goal[..., 0, :2], spot.expand_as(goal[..., 0, :2]), atol=2e-3)
    first_turn = [a for e, a in taken if e == 0][:length]
    assert torch.allclose(bins_to_actions(actions[:, 0]), torch.stack(first_turn))


def teleporting_bob(trainer: Trainer) -> list[tuple[int, torch.Tensor]]:
    """Make every Bob turn end with block 0 at SPOTS[1] (moved on his last step, away from Alice's goal); log his
    actions."""
    game, taken = trainer.game, []
    step = game.step

    def wrapped(action: torch.Tensor):
        bob = (game.role == BOB).nonzero().flatten().tolist()
        taken.extend((e, action[e].clone()) for e in bob)
        last = ((game.role == BOB) & (game.turn_step == game.goals.timeout - 1)).nonzero().flatten()
        place(trainer.sim, last.tolist(), 0, SPOTS[1])
        return step(action)

    game.step = wrapped
    return taken


def test_hindsight_demos_are_bobs_timed_out_turns_relabelled_with_where_he_left_the_block() -> None:
    trainer = Trainer(tiny_config(hindsight=True, abc=False))
    teleporting_alice(trainer)
    taken = teleporting_bob(trainer)
    for _ in range(12):
        trainer.collect_step()
    demos = trainer.demos
    assert demos, "every Bob turn timed out with the block moved: each is a hindsight demo"
    obs, actions, _ = demos[0]
    length = trainer.cfg.game.bob_steps_per_object  # one block
    assert actions.shape[0] == length
    goal = obs["objects"][..., 0, OBJECT_DIM : OBJECT_DIM + 3]
    spot = torch.tensor(SPOTS[1], dtype=goal.dtype)
    assert torch.allclose(goal[..., :2], spot.expand_as(goal[..., :2]), atol=2e-3)
    env = [e for e, _ in taken][0]
    assert torch.allclose(bins_to_actions(actions[:, 0]), torch.stack([a for e, a in taken if e == env][:length]))
    metrics = trainer.update()
    assert metrics["bob/hindsight_demos"] == metrics["bob/demos"] > 0


def test_alice_s_and_bob_s_demos_of_unequal_length_train_together() -> None:
    trainer = Trainer(tiny_config(hindsight=True))  # Alice's turns take 4 steps, Bob's 3
    teleporting_alice(trainer)
    teleporting_bob(trainer)
    for _ in range(12):
        trainer.collect_step()
    assert {d.actions.shape[0] for d in trainer.demos} == {4, 3}
    metrics = trainer.update()
    assert metrics["bob/demos"] > metrics["bob/hindsight_demos"] > 0 and math.isfinite(metrics["bob/abc_loss"])


def solving_bob_then_failing(trainer: Trainer) -> list[torch.Tensor]:
    """Alice moves block 0 to SPOTS[0] for her first goal and SPOTS[1] for her second; Bob solves the first (block
    teleported to it on his first step) and times out on the second. Returns the policy h Bob's second turns start
    from, as they start."""
    game, step, infer, memory = trainer.game, trainer.game.step, trainer._infer, []

    def wrapped(action: torch.Tensor):
        for e in ((game.role == ALICE) & (game.turn_step == trainer.cfg.game.alice_steps - 1)).nonzero().flatten():
            place(trainer.sim, [int(e)], 0, SPOTS[int(game.goals_set[e]) % 2])
        place(trainer.sim, ((game.role == BOB) & (game.turn_step == 0) & (game.goals_set == 1)).nonzero().flatten()
              .tolist(), 0, SPOTS[0])
        return step(action)

    def noting(agent, obs, state, starts, noise):
        for e in ((game.role == BOB) & (game.turn_step == 0) & (game.goals_set == 2)).nonzero().flatten().tolist():
            memory.append(state.pi_h[e].clone())
        return infer(agent, obs, state, starts, noise)

    game.step, trainer._infer = wrapped, noting
    return memory


@pytest.mark.parametrize("rollout_steps", [12, 3])  # the notes keep Bob's memory per step, or the flush reads it live
def test_a_later_goal_s_demo_starts_from_bob_s_memory_as_his_turn_on_it_began(rollout_steps: int) -> None:
    trainer = Trainer(tiny_config(rollout_steps=rollout_steps, bptt=3))
    memory = solving_bob_then_failing(trainer)
    demos = []
    for _ in range(2 * (12 // rollout_steps)):
        for _ in range(rollout_steps):
            trainer.collect_step()
        demos += trainer.demos
        trainer.update()
    assert trainer.game.metrics()["success_rate"] > 0 and memory, "Bob solved first goals and played second ones"
    assert demos, "and failed the second goals"
    for demo in demos:
        goal = demo.obs["objects"][0, :, 0, OBJECT_DIM : OBJECT_DIM + 2]
        torch.testing.assert_close(goal, torch.tensor(SPOTS[1]).expand_as(goal), atol=2e-3, rtol=0)
        assert demo.memory[0].abs().sum() > 0
    for row in (row for d in demos for row in d.memory[0]):
        assert any(torch.equal(row, m) for m in memory), "each demo starts from the memory of a second turn's start"


def test_hindsight_keeps_no_turn_that_left_the_block_where_it_was() -> None:
    trainer = Trainer(tiny_config(hindsight=True, abc=False))
    teleporting_alice(trainer)  # Bob, random for 3 steps from home, never reaches the block Alice moved
    for _ in range(12):
        trainer.collect_step()
    played = trainer.game.metrics()
    assert played["bob_goals"] > 0 and played["success_rate"] == 0.0, "Bob timed out on goals"
    assert trainer.demos == [], "but left the block where it was: no goal Alice could have set"


def test_with_bob_s_time_left_the_demos_count_down_as_his_turn_would_and_the_checkpoint_evaluates(
        tmp_path: Path) -> None:
    trainer = Trainer(tiny_config(game=tiny_game(bob_time_left=True)))
    teleporting_alice(trainer)
    for _ in range(12):
        trainer.collect_step()
    assert trainer.buffers[BOB].obs["robot"].shape[-1] == BOB_ROBOT_DIM
    obs = trainer.demos[0].obs
    length, timeout = trainer.cfg.game.alice_steps, trainer.cfg.game.bob_steps_per_object  # one block
    assert obs["robot"].shape[-1] == BOB_ROBOT_DIM
    want = torch.tensor([1 - i / timeout for i in range(length)]).unsqueeze(1).expand(length, obs["robot"].shape[1])
    torch.testing.assert_close(obs["robot"][..., -1], want)
    assert trainer.update()["bob/demos"] > 0
    save_checkpoint(tmp_path / "checkpoint.pt", trainer.state_dict())
    bob = load_bob(str(tmp_path / "checkpoint.pt"), torch.device("cpu"))
    assert observes_time_left(bob)
    res = evaluate_bob(bob, "push-1", "mujoco", num_envs=1, episodes=1, device=torch.device("cpu"))
    assert res["goals"] >= 1


@pytest.mark.parametrize("stagger", [False, True])
def test_checkpoint_resume_gives_identical_next_update(tmp_path: Path, stagger: bool) -> None:
    cfg = tiny_config(stagger_starts=stagger)
    a = Trainer(cfg)
    for _ in range(2):
        for _ in range(cfg.rollout_steps):
            a.collect_step()
        a.update()
    save_checkpoint(tmp_path / "checkpoint.pt", a.state_dict())
    a.start_episodes()
    b = Trainer(cfg)
    b.load_state_dict(load_checkpoint(tmp_path / "checkpoint.pt"))
    assert torch.equal(a.game.turn_step, b.game.turn_step), "the resumed run staggers its fresh episodes alike"
    for t in (a, b):
        for _ in range(cfg.rollout_steps):
            t.collect_step()
        t.update()
    for role in a.agents:
        for (name, pa), pb in zip(a.agents[role].state_dict().items(), b.agents[role].state_dict().values(),
                                  strict=True):
            assert torch.equal(pa, pb), f"role {role} {name} differs after resume"
    assert a.update_count == b.update_count == 3 and len(a.pool) == len(b.pool) == 3


def test_the_pool_keeps_what_opponents_act_with_and_loads_older_pools() -> None:
    """The checkpoint's past pairs hold no value networks (they halved its size), and an older checkpoint whose pool
    holds them still resumes; a past agent that lacks acting weights is an error, not a silent mix."""
    cfg = tiny_config(pool_every=1)
    a = Trainer(cfg)
    for _ in range(cfg.rollout_steps):
        a.collect_step()
    a.update()
    state = a.state_dict()
    assert "past" not in state and len(state["pool"]) == 1
    acting = {k for k in a.agents[BOB].state_dict() if not k.startswith("value.")}
    assert acting and set(state["pool"][0][BOB]) == acting
    older = {**state, "pool": [{r: a.agents[r].state_dict() for r in a.agents}]}
    b = Trainer(cfg)
    b.load_state_dict(older)
    assert b.pool[0][BOB].keys() == state["pool"][0][BOB].keys()
    b.past_pick[BOB] = 0
    b.pool[0][BOB] = {k: v for k, v in b.pool[0][BOB].items() if not k.startswith("policy.")}
    with pytest.raises(RuntimeError, match="lacks weights it acts with"):
        b._load_past(BOB)


def test_stagger_starts_spreads_the_first_turn_ends_over_alice_s_turn() -> None:
    """Off, every world's first Alice turn ends at step T; with --stagger-starts at several steps of 1..T."""
    ends = {}
    for stagger in (False, True):
        trainer = Trainer(tiny_config(num_envs=16, stagger_starts=stagger, game=tiny_game(alice_steps=8)))
        first = torch.full((16,), -1)
        for t in range(8):
            trainer.collect_step()
            ended = (trainer.game.role != ALICE) | (trainer.game.turn_step == 0)  # Bob's turn, or a new episode
            first = torch.where((first < 0) & ended, t + 1, first)
        ends[stagger] = first
    assert ends[False].tolist() == [8] * 16
    assert (ends[True] >= 1).all() and (ends[True] <= 8).all() and len(set(ends[True].tolist())) >= 4


def _train_command(run_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "asp", "train", "--preset", "smoke", "--num-envs", "2", "--rollout-steps", "16",
            "--game.alice-steps", "4", "--game.bob-steps-per-object", "4", "--total-env-steps", "192", "--eval-every", "0",
            "--checkpoint-every", "1", "--no-progress", "--run-dir", str(run_dir), *extra]


def test_a_run_killed_with_sigkill_resumes_from_its_last_checkpoint(tmp_path: Path) -> None:
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(_train_command(run), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not (run / "checkpoint.pt").exists() or load_checkpoint(run / "checkpoint.pt")["update_count"] < 2:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.time() < deadline, "no second checkpoint within 120 s"
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = load_checkpoint(run / "checkpoint.pt")["update_count"]
    done = subprocess.run([sys.executable, "-m", "asp", "train", "--resume", str(run), "--no-progress"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    final = load_checkpoint(run / "checkpoint.pt")
    assert final["env_steps"] >= 192 and final["update_count"] > killed_at
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    updates = [r["update"] for r in rows]
    assert updates[-1] == final["update_count"] and killed_at + 1 in updates
    assert updates == sorted(set(updates)), "a resumed run must not repeat the killed run's rows"
    at_kill, last = rows[updates.index(killed_at)], rows[-1]
    ran = {name: last[f"{name}/adam_steps_total"] - at_kill[f"{name}/adam_steps_total"] for name in ("alice", "bob")}
    assert any(ran.values())
    for name, steps in ran.items():  # the mean Adam rate counts the resumed command's steps over its own time
        assert steps <= last[f"{name}/mean_adam_steps_per_s"] * last["time/wall_s"] <= 1.05 * steps


def test_the_trainer_runs_the_game_it_is_given() -> None:
    cfg = tiny_config(num_envs=3)
    game = build_game(cfg, torch.device("cpu"), seed=0)
    trainer = Trainer(cfg, game=game)
    assert trainer.game is game and trainer.sim is game.sim
    trainer.collect_step()
    with pytest.raises(ValueError, match="the config asks for 2"):
        Trainer(tiny_config(), game=game)


def test_lettered_training_compares_full_rotations() -> None:
    plain, lettered = Trainer(tiny_config()), Trainer(tiny_config(lettered=True))
    assert plain.game_config.goal.symmetric and not lettered.game_config.goal.symmetric
    assert lettered.sim.spec.objects[0].lettered and not plain.sim.spec.objects[0].lettered


def test_presets_and_bad_options() -> None:
    from asp.learn.config import parse_train_args
    from asp.learn.validation import validate_train_config

    assert preset("smoke").num_envs < preset("blocks1").num_envs
    cfg = parse_train_args(["--preset", "smoke", "--num-envs", "3", "--no-abc", "--game.alice-steps", "7"])
    assert cfg.num_envs == 3 and not cfg.abc and cfg.preset == "smoke"
    assert cfg.game == dataclasses.replace(preset("smoke").game, alice_steps=7)
    for bad in (["--preset", "nope"], ["--game.reward.variant", "sometimes"], ["--game.alice-steps", "0"]):
        try:
            validate_train_config(parse_train_args(bad))
        except (ValueError, SystemExit):
            continue
        raise AssertionError(f"{bad} was accepted")


def test_ctrl_c_stops_at_an_update_boundary_with_a_consistent_checkpoint_and_exit_code_130(tmp_path: Path) -> None:
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    cmd = _train_command(run, "--checkpoint-every", "1000", "--total-env-steps", "32000")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not (run / "metrics.jsonl").exists() or not (run / "metrics.jsonl").read_text().strip():
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.time() < deadline, "no metrics row within 120 s"
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=120) == 130
    state = load_checkpoint(run / "checkpoint.pt")
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["update"] == state["update_count"], "the checkpoint is the last logged update"
    assert rows[-1]["env_steps"] == state["env_steps"] == state["update_count"] * 2 * 16, "saved at a boundary"


def test_minibatch_steps_make_the_adam_steps_follow_the_data() -> None:
    """With --ppo.minibatch-steps an update splits into ceil(finished steps / it) minibatches, at most one a sequence."""
    def first_update(**ppo: object) -> dict[str, float]:
        trainer = Trainer(tiny_config(num_envs=4, ppo=PPOConfig(num_minibatches=4, **ppo)))
        for _ in range(trainer.cfg.rollout_steps):
            trainer.collect_step()
        return trainer.update()

    fixed = first_update()
    epochs = PPOConfig().update_epochs
    assert fixed["alice/adam_steps"] == 4 * epochs, "the count of minibatches whatever the data"
    steps = fixed["alice/steps"]
    assert first_update(minibatch_steps=10**6)["alice/adam_steps"] == epochs, "one minibatch holds it all"
    assert first_update(minibatch_steps=math.ceil(steps / 2))["alice/adam_steps"] == 2 * epochs
    one_each = first_update(minibatch_steps=1)["alice/adam_steps"]
    assert 4 * epochs < one_each < steps * epochs, "one step a minibatch, but at most one minibatch a sequence"


def test_a_run_without_a_run_dir_records_the_one_it_got(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Its config and checkpoint name the directory, so that its exports' evaluations find their run (asp report)."""
    monkeypatch.chdir(tmp_path)
    run = train(tiny_config(total_env_steps=24))
    assert run.parent == Path("runs") and json.loads((run / "config.json").read_text())["run_dir"] == str(run)
    assert load_bob_state(run)[2].run == run.name
