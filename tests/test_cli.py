"""The `asp` command: help lists every subcommand, bad commands fail, bench prints its tables."""

from __future__ import annotations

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


def test_bench_rejects_an_unknown_backend() -> None:
    with pytest.raises(ValueError, match="unknown backend"):
        main(["bench", "--backend", "physx", "--num-envs", "1", "--steps", "1"])
