"""The `asp` command: train | eval | render | report | bench | consistency (each with its own --help)."""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _one_torch_thread() -> None:
    """The command owns its process: the policies' small CPU matmuls run fastest on one torch thread (training on
    2 cores ran 3-12x slower on torch's default, docs/backends.md); the engines keep their own threads."""
    import torch

    torch.set_num_threads(1)


def _train(argv: list[str]) -> None:
    from asp.learn.config import parse_train_args
    from asp.learn.trainer import train

    _one_torch_thread()
    train(parse_train_args(argv))


def _eval(argv: list[str]) -> None:
    import tyro

    from asp.learn.config import EvalConfig
    from asp.learn.evaluate import eval_command

    _one_torch_thread()
    eval_command(tyro.cli(EvalConfig, args=argv, prog="asp eval"))


def _render(argv: list[str]) -> None:
    import tyro

    from asp.learn.video import RenderConfig, render_video

    _one_torch_thread()
    render_video(tyro.cli(RenderConfig, args=argv, prog="asp render"))


def _report(argv: list[str]) -> None:
    import tyro

    from asp.learn.report import ReportConfig, write_report

    write_report(tyro.cli(ReportConfig, args=argv, prog="asp report"))


def _bench(argv: list[str]) -> None:
    import tyro

    from asp.bench import BenchConfig, run

    print(run(tyro.cli(BenchConfig, args=argv, prog="asp bench")))


def _export(argv: list[str]) -> None:
    from dataclasses import dataclass

    import tyro

    from asp.learn.checkpoint import export_bob

    @dataclass
    class ExportConfig:
        """Bob's weights (--with-alice: Alice's too) and the run's config from a training checkpoint, as one small
        file for `asp eval` (and with Alice for `asp train --init-from`)."""

        checkpoint: str
        """checkpoint.pt of a run (or the run directory), or an exported file (to drop its Alice)"""
        out: str
        """the policy file to write (e.g. docs/results/bob.pt)"""
        with_alice: bool = False
        """also Alice's weights, so that the file can start a new run (asp train --init-from FILE)"""

    cfg = tyro.cli(ExportConfig, args=argv, prog="asp export")
    print(f"wrote {export_bob(Path(cfg.checkpoint), Path(cfg.out), cfg.with_alice)}")


def _consistency(argv: list[str]) -> None:
    from asp.consistency import main as consistency_main

    consistency_main(argv)


COMMANDS: dict[str, tuple[Callable[[list[str]], None], str]] = {
    "train": (_train, "train Alice and Bob by asymmetric self-play (PPO + ABC)"),
    "eval": (_eval, "success rate of a checkpoint's Bob on holdout tasks, with a 99% interval"),
    "render": (_render, "a video of Bob solving holdout goals, three cameras side by side"),
    "report": (_report, "PNG plots of a run: holdout success, rewards, goal validity"),
    "bench": (_bench, "control steps/s and camera frames/s of a backend"),
    "export": (_export, "Bob's weights from a checkpoint as one small file that asp eval and render take"),
    "consistency": (_consistency, "how far the backends agree on scripted scenarios"),
}


def usage() -> str:
    """The top-level help text."""
    lines = ["usage: asp COMMAND [--help] [options]", "", "commands:"]
    lines += [f"  {name:<12} {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


USER_ERRORS = (ValueError, FileNotFoundError)
"""what a bad option, name or path raises: reported in one line (tyro's parse errors exit 2 by themselves)"""


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def main(argv: list[str] | None = None) -> None:
    """Dispatch to a subcommand; `asp --help` lists them; a user error is one line (`--debug` anywhere: the traceback)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    if argv[0] not in COMMANDS:
        print(f"asp: unknown command {argv[0]!r}\n\n{usage()}", file=sys.stderr)
        raise SystemExit(2)
    try:
        COMMANDS[argv[0]][0](argv[1:])
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        print("interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except USER_ERRORS as e:
        if debug:
            raise
        print(f"asp {argv[0]}: error: {_one_line(e)}  (--debug shows the traceback)", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
