"""What a random Alice's valid goals ask of Bob: how far each block moved and how far it turned (issue 10).

`python bench/goal_shapes.py [WORLDS] [STEPS]` plays the self-play game of bench/selfplay_ab.py (1 block, Alice
and Bob 50 steps, one goal an episode) with random actions for both roles, and prints for Alice's valid goals
the quantiles of the block's move and turn (over the cube's symmetries) from her turn's start, and the share
of goals a straight push could meet (turned less than the success test's rotation threshold).
"""

from __future__ import annotations

import argparse

import torch

from asp.backends import make_backend
from asp.bench import random_actions
from asp.game import GameConfig, SelfPlayGame
from asp.game.rotations import rotation_distance
from asp.scene import blocks


def main(worlds: int, steps: int) -> None:
    """One random game; one line of quantiles."""
    torch.set_num_threads(1)
    cfg = GameConfig(alice_steps=50, bob_steps_per_object=50, goals_per_episode=1)
    game = SelfPlayGame(make_backend("mujoco", blocks(1), num_envs=worlds, seed=0), cfg, seed=0)
    moves, turns = [], []
    for action in random_actions(worlds, steps, torch.device("cpu")):
        start_pos, start_quat = game.start_pos.clone(), game.start_quat.clone()
        info = game.step(action)
        ids = info.goal_set.nonzero().squeeze(-1)
        moves.append((info.goal_pos[ids, 0, :2] - start_pos[ids, 0, :2]).norm(dim=-1))
        turns.append(rotation_distance(start_quat[ids, 0], info.goal_quat[ids, 0].to(start_quat.dtype), symmetric=True))
    move, turn = torch.cat(moves), torch.cat(turns)
    q = torch.tensor([0.1, 0.5, 0.9], dtype=move.dtype)
    rot = cfg.goal.rot_threshold
    print(f"{move.numel()} valid goals: move (m) p10/p50/p90 {[round(x, 3) for x in move.quantile(q).tolist()]}, "
          f"turn (rad) p10/p50/p90 {[round(x, 3) for x in turn.quantile(q.to(turn.dtype)).tolist()]}; "
          f"turned less than {rot} rad: {(turn < rot).double().mean():.3f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("worlds", type=int, nargs="?", default=64)
    parser.add_argument("steps", type=int, nargs="?", default=2000)
    args = parser.parse_args()
    main(args.worlds, args.steps)
