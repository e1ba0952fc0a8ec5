"""The `asp` command: help lists every subcommand, user errors are one line (exit 2), bench prints its tables."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from asp.cli import COMMANDS, main


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    main(["--help"])
    out = capsys.readouterr().out
    for name in ("train", "eval", "render", "report", "bench", "consistency"):
        assert name in out and name in COMMANDS


def test_unknown_command_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["trian"])
    assert e.value.code == 2 and "unknown command 'trian'" in capsys.readouterr().err


def test_bench_prints_steps_raw_rate_and_cameras(capsys: pytest.CaptureFixture[str]) -> None:
    main(["bench", "--backend", "mujoco", "--num-envs", "1,2", "--threads", "1", "--steps", "2",
          "--cameras", "front,goal", "--render-steps", "1"])
    out = capsys.readouterr().out
    assert "control_steps_per_s" in out and "ratio_to_raw" in out and "env_frames_per_s" in out
    assert out.count("| mujoco |") == 3


def test_a_user_error_is_one_line_with_exit_code_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["bench", "--backend", "physx", "--num-envs", "1", "--steps", "1"])
    err = capsys.readouterr().err
    assert e.value.code == 2
    assert err.count("\n") == 1 and err.startswith("asp bench: error: unknown backend 'physx'")
    assert "Traceback" not in err


def test_debug_anywhere_shows_the_traceback() -> None:
    for argv in (["--debug", "train", "--preset", "nope"], ["train", "--preset", "nope", "--debug"]):
        with pytest.raises(ValueError, match="unknown preset 'nope'"):
            main(argv)


def _raise(error: BaseException) -> object:
    def command(argv: list[str]) -> None:
        raise error

    return command


def test_a_missing_file_is_a_user_error(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(COMMANDS, "eval", (_raise(FileNotFoundError("--checkpoint: x does not exist")), "eval"))
    with pytest.raises(SystemExit) as e:
        main(["eval", "--checkpoint", "x"])
    assert e.value.code == 2 and "asp eval: error: --checkpoint: x does not exist" in capsys.readouterr().err


def test_other_errors_keep_their_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(COMMANDS, "train", (_raise(RuntimeError("a bug")), "train"))
    with pytest.raises(RuntimeError, match="a bug"):
        main(["train"])


def test_ctrl_c_exits_130(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(COMMANDS, "train", (_raise(KeyboardInterrupt()), "train"))
    with pytest.raises(SystemExit) as e:
        main(["train"])
    assert e.value.code == 130 and capsys.readouterr().err.strip() == "interrupted"


def test_parse_errors_still_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["train", "--num-envs", "many"])
    assert e.value.code == 2


def _asp(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run([sys.executable, "-m", "asp", *argv], capture_output=True, text=True, env=env, timeout=120)


def test_the_installed_command_prints_one_line_and_no_traceback(tmp_path: Path) -> None:
    out = _asp("eval", "--checkpoint", str(tmp_path / "missing.pt"))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"asp eval: error: --checkpoint: {tmp_path / 'missing.pt'} does not "
                                                "exist  (--debug shows the traceback)"]
    debug = _asp("eval", "--debug", "--checkpoint", str(tmp_path / "missing.pt"))
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "FileNotFoundError" in debug.stderr
