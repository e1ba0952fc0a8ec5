"""Device reads a collection step of the hybrid policy, by file (issue 14): each one stalls the host until the card
has drained its queue, so that the next kernels' launches no longer overlap the card's work.

`PYTHONPATH=. python bench/collect_reads.py [--rollouts 2] [--as-on-gpu]` runs tests/learn/test_no_sync.py's sync
counter over the collection of its tiny hybrid run (mujoco, 4 worlds, half of them played by past opponents) and
prints the reads a step from each of asp's files (game.py: the goals to render, which --as-on-gpu draws as on a GPU,
with no read; trainer.py: the acting rows).
"""

from __future__ import annotations

import argparse
import collections

import pytest

from tests.learn.test_no_sync import ROOT, WATCHED, _helped_trainer, count_syncs
from tests.learn.test_vision_training import NETWORK, SIZE


def reads_a_step(rollouts: int, as_on_gpu: bool = False) -> dict[str, float]:
    """Reads a collection step by file, over `rollouts` rollouts with an update after each."""
    with pytest.MonkeyPatch.context() as mp:
        trainer = _helped_trainer(mp, vision=True, image_size=SIZE, network=NETWORK)
        trainer.game.render_goals_apart = not as_on_gpu
        calls: list[str] = []
        for _ in range(rollouts):
            with count_syncs((*WATCHED, ROOT / "learn" / "vision.py")) as counter:
                trainer.collect_rollout()
            calls += counter.calls
            trainer.update()
    steps = rollouts * trainer.cfg.rollout_steps
    return {name: count / steps for name, count in collections.Counter(c.split(":")[0] for c in calls).items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=2)
    parser.add_argument("--as-on-gpu", action="store_true", help="draw the goal images as on a GPU (no read)")
    args = parser.parse_args()
    for name, per_step in sorted(reads_a_step(args.rollouts, args.as_on_gpu).items()):
        print(f"{name}: {per_step:.2f} device reads a collection step")


if __name__ == "__main__":
    main()
