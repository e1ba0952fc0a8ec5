"""The torch ops of one self-play game step (observe + step) that launch a kernel, by the function that ran them.

    MUJOCO_GL=egl PYTHONPATH=. python bench/game_ops.py [--backend warp] [--steps 8]

On a GPU at 4096 worlds each such op costs the card about 3.6 us whatever it computes (docs/benchmarks.md, session
32), so their count is what the game's phase costs there; views and other ops that launch nothing are left out. It
counts on the CPU (warp's CPU device by default, 8 worlds, random players of preset blocks1's game), where the
controller's IK runs in numba: on CUDA the backend's step adds its torch IK (185 kernel-launching ops).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses

import torch
from torch.utils._python_dispatch import TorchDispatchMode

import asp.game.game as game_module
import asp.game.observations as observations
from asp.actions import bins_to_actions, random_bins
from asp.bench import PhaseClock
from asp.learn.config import preset
from asp.learn.trainer import Trainer

NO_KERNEL = {"view", "select", "slice", "unsqueeze", "expand", "t", "detach", "alias", "unbind", "split", "view_as",
             "_unsafe_view", "squeeze", "permute", "as_strided", "lift_fresh", "split_with_sizes", "unsafe_split",
             "transpose", "_reshape_alias", "reshape", "diagonal", "narrow", "chunk"}
"""aten ops that only make a view (or a no-op) of their input"""


class Labels(PhaseClock):
    """asp.bench's PhaseClock for its wrapping alone: its phases are the labels, and it keeps no timestamps."""

    def _mark(self) -> None:
        pass


class OpCounter(TorchDispatchMode):
    """Counts each kernel-launching aten op under the innermost labelled function running."""

    def __init__(self) -> None:
        super().__init__()
        self.labels = Labels(torch.device("cpu"))
        self.labels.stack = ["SelfPlayGame.step (its own ops)"]
        self.label = self.labels.wrap
        """label(owner, name, tag): count owner.name's ops (but those of labelled functions it calls) as tag"""
        self.counts: collections.Counter[str] = collections.Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # noqa: ANN001, ANN204
        if str(func.overloadpacket).split(".")[-1] not in NO_KERNEL:
            self.counts[self.labels.stack[-1]] += 1
        return func(*args, **(kwargs or {}))

    def report(self, title: str, per: float = 1.0) -> None:
        """Print the counts by label, most first, each divided by `per` (the steps counted), then their total."""
        print(title)
        for tag, count in [*self.counts.most_common(), ("all", sum(self.counts.values()))]:
            print(f"  {tag:38s} {count / per:9.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="warp")
    ap.add_argument("--steps", type=int, default=8)
    args = ap.parse_args()
    n = 8
    cfg = dataclasses.replace(preset("blocks1"), backend=args.backend, device="cpu", num_envs=n, eval_every=0,
                              progress=False)
    trainer = Trainer(cfg)
    game, sim = trainer.game, trainer.sim
    trainer.start_episodes()
    counter = OpCounter()
    for name in ("get_state", "set_state_where", "contacts", "tcp_pose", "faults", "fault_kinds", "step"):
        counter.label(sim, name, f"backend.{name}")
    for owner, names, prefix in ((game.world, ("observe",), "World"), (game.world.builder, ("robot", "objects"),
                                 "ObservationBuilder"), (game.goals, ("score", "start_where", "set_where"),
                                 "GoalTracker"), (game.initial, ("take",), "InitialStates"),
                                 (game, ("_store_goal", "_alice_reward", "_change_turns", "_count", "_take_fresh"),
                                  "SelfPlayGame")):
        for name in names:
            counter.label(owner, name, f"{prefix}.{name}")
    for name in ("validate_goal", "objects_at_goal", "where_rows", "select_rows"):
        if hasattr(game_module, name):
            counter.label(game_module, name, name)
    packed = getattr(game_module, "PackedState", None)  # the snapshots in one buffer (5584b0a on)
    for name in ("pack", "where_", "where", "index") if packed else ():
        counter.label(packed, name, f"PackedState.{name}")
    counter.label(game.world.builder.kin, "jacobian", "ArmKinematics.jacobian")
    counter.label(observations, "add_goal_features", "add_goal_features")
    bins = random_bins((4 + args.steps, n), torch.Generator().manual_seed(0))
    for b in bins[:4]:
        game.observe()
        game.step(bins_to_actions(b))
    with counter:
        for b in bins[4:]:
            game.observe()
            game.step(bins_to_actions(b))
    counter.report(f"{args.backend}, {n} worlds, {args.steps} steps: kernel-launching torch ops a game step", args.steps)


if __name__ == "__main__":
    main()
