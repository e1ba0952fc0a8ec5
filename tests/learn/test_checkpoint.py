"""Resume and load survive damage: broken checkpoints are named errors, bad metrics lines are set aside, configs come back."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
import torch

import asp.learn.checkpoint as checkpoint
from asp.learn.checkpoint import (
    config_from_dict,
    load_checkpoint,
    load_run_config,
    resume_config,
    save_checkpoint,
)
from asp.learn.config import TrainConfig, preset
from asp.learn.logger import BAD_METRICS, truncate_metrics
from asp.learn.ppo import PPOConfig


def _state(cfg: TrainConfig | None = None) -> dict[str, Any]:
    return {"config": dataclasses.asdict(cfg or TrainConfig(num_envs=3)), "ppo": {0: {"w": torch.arange(2000.0)}},
            "pool": [], "update_count": 4, "env_steps": 512}


def test_save_then_load_round_trips_and_leaves_no_temporary(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "checkpoint.pt", _state())
    save_checkpoint(tmp_path / "checkpoint.pt", {**_state(), "update_count": 5})
    state = load_checkpoint(tmp_path)  # a run directory means its checkpoint.pt
    assert state["update_count"] == 5 and torch.equal(state["ppo"][0]["w"], torch.arange(2000.0))
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_a_failed_save_keeps_the_previous_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    save_checkpoint(tmp_path / "checkpoint.pt", _state())

    def broken(obj: object, f: Any) -> None:
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(tmp_path / "checkpoint.pt", {**_state(), "update_count": 9})
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["update_count"] == 4
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


@pytest.mark.parametrize(("damage", "message"), [
    (lambda data: b"", "is empty"),
    (lambda data: data[: len(data) // 2], "truncated or corrupt"),
    (lambda data: data[:-7], "truncated or corrupt"),
    (lambda data: b"\x80\x04garbage" * 40, "truncated or corrupt"),
])
def test_a_damaged_checkpoint_is_a_value_error_naming_the_file(tmp_path: Path, damage: Any, message: str) -> None:
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, _state())
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(ValueError, match=message) as e:
        load_checkpoint(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_foreign_file_names_what_it_lacks(tmp_path: Path) -> None:
    torch.save({"config": {}, "ppo": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="lacks pool, update_count, env_steps"):
        load_checkpoint(tmp_path / "other.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(ValueError, match="holds a list"):
        load_checkpoint(tmp_path / "list.pt")
    with pytest.raises(ValueError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "missing.pt")


def test_the_config_comes_from_the_checkpoint_when_config_json_is_gone(tmp_path: Path) -> None:
    cfg = dataclasses.replace(preset("smoke"), num_envs=3, eval_holdouts=("push-1", "flip"))
    save_checkpoint(tmp_path / "checkpoint.pt", _state(cfg))
    with pytest.warns(UserWarning, match="config.json is missing"):
        assert load_run_config(tmp_path) == cfg
    (tmp_path / "config.json").write_text('{"num_envs": 3, "ppo": ')
    with pytest.warns(UserWarning, match="config.json is damaged"):
        assert load_run_config(tmp_path) == cfg
    (tmp_path / "config.json").write_text(json.dumps(dataclasses.asdict(dataclasses.replace(cfg, seed=7))))
    assert load_run_config(tmp_path).seed == 7, "a healthy config.json is the run's config"


def test_config_from_dict_drops_keys_of_other_versions() -> None:
    data = dataclasses.asdict(TrainConfig(num_envs=5))
    data["retired_option"] = 1
    data["ppo"]["retired_coef"] = 0.1
    del data["network"]
    cfg = config_from_dict(data)
    assert cfg.num_envs == 5 and cfg.ppo == PPOConfig() and isinstance(cfg.eval_holdouts, tuple)


def test_config_round_trips_and_older_flat_game_keys_move_under_game() -> None:
    cfg = dataclasses.replace(preset("smoke"), image_size=(32, 24))
    assert config_from_dict(json.loads(json.dumps(dataclasses.asdict(cfg)))) == cfg
    old = dataclasses.asdict(TrainConfig())
    del old["game"]
    old.update(alice_steps=7, bob_steps_per_object=9, goals_per_episode=3, alice_reward="timestep")
    game = config_from_dict(old).game
    assert (game.alice_steps, game.bob_steps_per_object, game.goals_per_episode) == (7, 9, 3)
    assert game.reward.variant == "timestep"


def test_resume_applies_allowed_options_and_refuses_the_others(tmp_path: Path) -> None:
    saved = dataclasses.replace(preset("smoke"), num_envs=3, time_limit=60.0)
    cli = dataclasses.replace(TrainConfig(), total_env_steps=9_000, resume=str(tmp_path))
    cfg = resume_config(saved, cli, tmp_path)
    assert cfg.total_env_steps == 9_000, "--total-env-steps on resume is applied"
    assert cfg.time_limit == 0.0, "the time limit is the command's own"
    assert (cfg.num_envs, cfg.preset, cfg.run_dir, cfg.resume) == (3, "smoke", str(tmp_path), str(tmp_path))
    assert resume_config(saved, dataclasses.replace(cli, num_envs=3), tmp_path).num_envs == 3, "the same value is fine"
    with pytest.raises(ValueError, match=r"cannot change --num-envs 5 \(the run has 3\); --ppo\.lr 0\.1"):
        resume_config(saved, dataclasses.replace(cli, num_envs=5, ppo=PPOConfig(lr=0.1)), tmp_path)
    smoke_cli = dataclasses.replace(preset("smoke"), resume=str(tmp_path))
    assert resume_config(saved, smoke_cli, tmp_path).total_env_steps == saved.total_env_steps, \
        "a preset's defaults are not options given"
    longer = resume_config(saved, dataclasses.replace(cli, game=dataclasses.replace(cli.game, bob_steps_per_object=77)),
                           tmp_path)
    assert (longer.game.bob_steps_per_object, longer.game.alice_steps) == (77, saved.game.alice_steps)
    assert checkpoint.resume_changes(saved, longer) == [
        f"--total-env-steps 9000 (the run had {saved.total_env_steps})",
        f"--game.bob-steps-per-object 77 (the run had {saved.game.bob_steps_per_object})"]


def test_truncate_sets_damaged_metrics_lines_aside(tmp_path: Path) -> None:
    good = [json.dumps({"update": u, "env_steps": 8 * u, "loss": 0.5}) for u in (1, 2, 3)]
    lines = [good[0].encode(), b"\xff\xfe binary", b"null", b'{"update": "2", "env_steps": 16}', good[1].encode(),
             b"", good[2].encode(), b'{"update": 4, "env_st']
    (tmp_path / "metrics.jsonl").write_bytes(b"\n".join(lines))
    with pytest.warns(UserWarning, match=f"4 damaged line\\(s\\) moved to .*{BAD_METRICS}"):
        assert truncate_metrics(tmp_path, last_update=2) == 4
    assert (tmp_path / "metrics.jsonl").read_text() == good[0] + "\n" + good[1] + "\n"
    assert (tmp_path / BAD_METRICS).read_bytes().splitlines() == [lines[1], lines[2], lines[3], lines[7]]


def test_truncate_of_a_healthy_file_warns_nothing(tmp_path: Path, recwarn: pytest.WarningsRecorder) -> None:
    rows = [json.dumps({"update": u, "env_steps": u}) for u in (1, 2)]
    (tmp_path / "metrics.jsonl").write_text("\n".join(rows) + "\n")
    assert truncate_metrics(tmp_path, last_update=5) == 0
    assert (tmp_path / "metrics.jsonl").read_text().splitlines() == rows
    assert not (tmp_path / BAD_METRICS).exists() and not recwarn.list
    assert truncate_metrics(tmp_path / "nothing-here", 1) == 0


def test_resume_option_lists_name_real_fields() -> None:
    names = set(checkpoint._flat(TrainConfig()))
    assert set(checkpoint.RESUME_OPTIONS + checkpoint.RESUME_FROM_CLI + checkpoint.RESUME_IGNORED) <= names


def test_exported_bob_is_small_and_loads_the_same_weights(tmp_path: Path) -> None:
    from asp.learn.evaluate import load_bob
    from asp.learn.trainer import Trainer, _save
    from tests.learn.test_trainer import tiny_config

    trainer = Trainer(tiny_config(run_dir=str(tmp_path / "runs" / "b1")))
    for _ in range(3):
        trainer.collect_step()
    _save(trainer, tmp_path)
    out = checkpoint.export_bob(tmp_path / "checkpoint.pt", tmp_path / "bob.pt")
    assert out.stat().st_size < (tmp_path / "checkpoint.pt").stat().st_size / 2
    for source in (tmp_path, out):
        bob = load_bob(str(source), torch.device("cpu"))
        for name, value in trainer.agents[1].state_dict().items():
            assert torch.equal(bob.state_dict()[name], value), f"{source}: {name} differs"
        assert checkpoint.load_bob_state(source)[2] == checkpoint.Origin("b1", 0, 3 * trainer.cfg.num_envs)
    (tmp_path / "broken.pt").write_bytes(b"\x80garbage")
    with pytest.raises(ValueError, match="cannot load checkpoint .*broken.pt"):
        load_bob(str(tmp_path / "broken.pt"), torch.device("cpu"))


def test_a_resume_that_lengthens_bob_s_turns_keeps_them_in_later_resumes(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from asp.cli import main
    from asp.learn.trainer import train
    from tests.learn.test_trainer import tiny_config

    run = tmp_path / "run"
    small = {k: getattr(tiny_config(), k) for k in ("num_envs", "rollout_steps", "bptt", "network", "eval_every")}
    train(dataclasses.replace(preset("smoke"), **small, run_dir=str(run), total_env_steps=24, progress=False))
    # 200 is TrainConfig's default: it counts as given because the run's preset (smoke: 40) sets the defaults
    main(["train", "--resume", str(run), "--total-env-steps", "48", "--game.bob-steps-per-object", "200",
          "--no-progress"])
    assert "resumed at update 1 with --total-env-steps 48 (the run had 24); --game.bob-steps-per-object 200 (the " \
           "run had 40)" in capsys.readouterr().out
    main(["train", "--resume", str(run), "--total-env-steps", "72", "--no-progress"])  # no turn length given
    state = load_checkpoint(run)
    assert state["update_count"] == 3 and state["config"]["game"]["bob_steps_per_object"] == 200
    assert json.loads((run / "config.json").read_text())["game"]["bob_steps_per_object"] == 200
