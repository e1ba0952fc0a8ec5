"""`asp render`: the video holds the episodes asked for, or with --until-success the first that solved a goal."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio

from asp.learn.video import RenderConfig, render_video
from tests.learn.test_evaluate import SHIPPED_BOB


def test_until_success_keeps_only_the_first_episode_that_solved_a_goal(tmp_path: Path) -> None:
    """The shipped Bob (push-1 0.781) fails a seed's first episodes now and then; with --until-success the video is
    the episode that solved a goal alone, fewer frames than all the episodes up to it."""
    for seed in range(4, 20):  # on the dev box seed 4's first two episodes fail
        cfg = RenderConfig(checkpoint=str(SHIPPED_BOB), holdout="push-1", out=str(tmp_path / "bob.gif"), image_size=32,
                           until_success=True, max_steps=6000, seed=seed)
        kept = render_video(cfg)
        if kept.episodes > 1:
            break
    assert kept.solved and kept.episodes > 1, "no seed whose first episode fails: the test needs one"
    assert len(imageio.mimread(kept.path, memtest=False)) == kept.frames <= 1000, "one episode: five goals of <= 200 steps"
    every = render_video(RenderConfig(checkpoint=str(SHIPPED_BOB), holdout="push-1", out=str(tmp_path / "all.gif"),
                                      image_size=32, episodes=kept.episodes, max_steps=6000, seed=seed))
    assert every.episodes == kept.episodes
    assert len(imageio.mimread(every.path, memtest=False)) == every.frames > kept.frames, "the earlier episodes are dropped"
