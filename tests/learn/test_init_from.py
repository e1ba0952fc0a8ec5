"""asp train --init-from: a new run starts from another run's Alice and Bob (weights only, from a small export)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from asp.cli import main
from asp.game import ALICE, BOB
from asp.learn.checkpoint import export_bob, load_checkpoint
from asp.learn.trainer import Trainer, _save, train
from asp.learn.validation import validate_train_config
from tests.learn.test_trainer import teleporting_alice, tiny_config


def _one_update(trainer: Trainer) -> None:
    for _ in range(trainer.cfg.rollout_steps):
        trainer.collect_step()
    trainer.update()


def _assert_same(a: torch.nn.Module, b: dict[str, torch.Tensor], what: str) -> None:
    ours = a.state_dict()
    assert ours.keys() == b.keys(), what
    for name, value in b.items():
        assert torch.equal(ours[name], value), f"{what}: {name} differs"


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> tuple[Trainer, Path]:
    """A tiny run one update in, saved as a run directory."""
    run = tmp_path_factory.mktemp("source")
    trainer = Trainer(tiny_config())
    _one_update(trainer)
    _save(trainer, run)
    return trainer, run


def test_export_with_alice_holds_both_agents_and_without_it_no_alice(source: tuple[Trainer, Path],
                                                                     tmp_path: Path) -> None:
    _, run = source
    state = load_checkpoint(run)
    main(["export", "--checkpoint", str(run), "--out", str(tmp_path / "both.pt"), "--with-alice"])
    both = torch.load(tmp_path / "both.pt", weights_only=False)
    for key, role in (("alice", ALICE), ("bob", BOB)):
        assert both[key].keys() == state["ppo"][role]["agent"].keys()
        for name, value in state["ppo"][role]["agent"].items():
            assert torch.equal(both[key][name], value), f"{key}: {name} differs"
    plain = torch.load(export_bob(run, tmp_path / "bob.pt"), weights_only=False)
    assert "alice" not in plain and sorted(plain) == sorted(k for k in both if k != "alice")


def test_export_of_an_export_drops_alice_and_keeps_the_rest(source: tuple[Trainer, Path], tmp_path: Path) -> None:
    _, run = source
    both = export_bob(run, tmp_path / "both.pt", with_alice=True)
    main(["export", "--checkpoint", str(both), "--out", str(tmp_path / "bob.pt")])
    trimmed, direct = (torch.load(p, weights_only=False) for p in (tmp_path / "bob.pt", export_bob(run, tmp_path / "d.pt")))
    assert sorted(trimmed) == sorted(direct) and "alice" not in trimmed
    assert trimmed["config"] == direct["config"] and trimmed["update_count"] == direct["update_count"]
    for name, value in direct["bob"].items():
        assert torch.equal(trimmed["bob"][name], value), name
    assert "alice" in torch.load(export_bob(both, tmp_path / "again.pt", with_alice=True), weights_only=False)
    with pytest.raises(ValueError, match=r"bob\.pt holds Bob's weights only: --with-alice needs"):
        export_bob(tmp_path / "bob.pt", tmp_path / "x.pt", with_alice=True)


def test_a_run_from_an_export_starts_with_its_weights_and_fresh_counters(source: tuple[Trainer, Path],
                                                                         tmp_path: Path) -> None:
    old, run = source
    export_bob(run, tmp_path / "both.pt", with_alice=True)
    for origin in (tmp_path / "both.pt", run):  # an export, or the run directory itself
        new = Trainer(tiny_config(init_from=str(origin), seed=1))  # another seed: other initial weights
        assert new.init_update == 1
        assert (new.update_count, new.env_steps, new.pool, new.adam_steps) == (0, 0, [], {"alice": 0, "bob": 0})
        for role in (ALICE, BOB):
            _assert_same(new.agents[role], old.agents[role].state_dict(), f"{origin} role {role}")
            _assert_same(new.past[role], old.agents[role].state_dict(), f"{origin} past role {role}")
            assert not new.ppo[role].optimizer.state, "the optimizer starts fresh"
    teleporting_alice(new)  # valid goals, so that Bob plays (and trains) too
    _one_update(new)
    assert new.update_count == 1
    for role in (ALICE, BOB):
        after, before = new.agents[role].state_dict(), old.agents[role].state_dict()
        assert any(not torch.equal(after[k], before[k]) for k in before), f"role {role} did not train"


def test_train_logs_where_it_started_and_its_resume_keeps_the_option(source: tuple[Trainer, Path], tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    _, run = source
    export_bob(run, tmp_path / "both.pt", with_alice=True)
    cfg = tiny_config(init_from=str(tmp_path / "both.pt"), total_env_steps=24, run_dir=str(tmp_path / "new"))
    train(cfg)
    assert f"initialised Alice and Bob from {tmp_path / 'both.pt'} (update 1 of its run)" in capsys.readouterr().out
    (tmp_path / "both.pt").unlink()  # a resume reads its own checkpoint, not the file it started from
    train(dataclasses.replace(tiny_config(), resume=str(tmp_path / "new"), total_env_steps=48))
    state = load_checkpoint(tmp_path / "new")
    assert state["update_count"] == 2 and state["config"]["init_from"] == cfg.init_from
    assert "initialised" not in capsys.readouterr().out


def test_init_from_with_resume_is_refused(source: tuple[Trainer, Path]) -> None:
    _, run = source
    with pytest.raises(ValueError, match=r"--init-from .* and --resume .* exclude each other"):
        train(tiny_config(init_from=str(run), resume=str(run)))


def test_init_from_a_file_without_alice_or_no_file_is_refused(source: tuple[Trainer, Path], tmp_path: Path) -> None:
    _, run = source
    plain = export_bob(run, tmp_path / "bob.pt")
    with pytest.raises(ValueError, match=r"--init-from: .*bob\.pt holds Bob's weights only: .*--with-alice"):
        validate_train_config(tiny_config(init_from=str(plain)))
    with pytest.raises(ValueError, match=r"--init-from: no checkpoint at .*missing\.pt"):
        validate_train_config(tiny_config(init_from=str(tmp_path / "missing.pt")))


def test_init_from_other_networks_is_refused(source: tuple[Trainer, Path], tmp_path: Path) -> None:
    _, run = source
    cfg = tiny_config(init_from=str(run))
    bigger = tiny_config(init_from=str(run), network=dataclasses.replace(cfg.network, lstm_size=16))
    with pytest.raises(ValueError, match=r"--init-from .*: .*--network\.lstm-size 8 \(this run has 16\)"):
        validate_train_config(bigger)
    with pytest.raises(ValueError, match=r"--network\.lstm-size 8 \(this run has 16\)"):
        Trainer(bigger)
    path = export_bob(run, tmp_path / "both.pt", with_alice=True)
    state = torch.load(path, weights_only=False)
    state["alice"] = {k: v[..., :1] if v.dim() else v for k, v in state["alice"].items()}  # same config, other shapes
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"--init-from .*both\.pt: Alice's weights do not fit"):
        Trainer(dataclasses.replace(cfg, init_from=str(path)))
