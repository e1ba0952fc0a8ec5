"""`asp render`: the video holds the episodes asked for, or with --until-success the first that solved a goal."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import pytest

from asp.learn.video import RenderConfig, render_video
from tests.learn.test_evaluate import SHIPPED_BOB


def test_until_success_keeps_only_the_first_episode_that_solved_a_goal(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """The shipped Bob (push-1 0.153) solves a goal within a few episodes; the video is that episode alone."""
    cfg = RenderConfig(checkpoint=str(SHIPPED_BOB), holdout="push-1", out=str(tmp_path / "bob.gif"), image_size=32,
                       until_success=True, max_steps=6000)
    frames = len(imageio.mimread(render_video(cfg), memtest=False))
    printed = capsys.readouterr().out
    assert "the first that solved a goal" in printed, printed
    episode = int(printed.split("; episode ")[1].split(",")[0])
    assert frames <= 1000, "one push-1 episode: five goals of at most 200 steps"
    every = RenderConfig(checkpoint=str(SHIPPED_BOB), holdout="push-1", out=str(tmp_path / "all.gif"), image_size=32,
                         episodes=episode, max_steps=6000)
    recorded = len(imageio.mimread(render_video(every), memtest=False))
    assert recorded > frames if episode > 1 else recorded == frames, "the earlier episodes are dropped, not shown"
