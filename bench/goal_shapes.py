"""What Alice's valid goals ask of Bob: how far each block moved and how far it turned (issue 10).

`python bench/goal_shapes.py [WORLDS] [STEPS]` plays the self-play game of bench/selfplay_ab.py (1 block, Alice
and Bob 50 steps, one goal an episode) with random actions for both roles, and prints for Alice's valid goals
the quantiles of the block's move and turn (over the cube's symmetries) from her turn's start, and the share
of goals a straight push could meet (turned less than the success test's rotation threshold).
`--agents FILE` (an `asp export --with-alice` file or a checkpoint of a blocks1 run) plays the trained Alice and
Bob instead, as training does (sampled actions, stagger, a fifth of the games against the same agents as past
opponents), and adds Bob's success on her goals by the turn they ask for; `--bob-steps N` gives Bob N steps a
goal instead of blocks1's 50.
"""

from __future__ import annotations

import argparse
import dataclasses

import torch

from asp.backends import make_backend
from asp.bench import random_actions
from asp.game import ALICE, GameConfig, SelfPlayGame, StepInfo
from asp.game.rotations import rotation_distance
from asp.learn.config import preset
from asp.learn.trainer import Trainer
from asp.scene import blocks
from bench.first_goal_failures import rate_by

TURNS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.1)
"""bins of the turn a goal asks for (rad; over the cube's symmetries no turn is more than 1.1, a yaw no more than
0.785)"""


class Goals:
    """Alice's valid goals as they are set (move, turn), and Bob's outcome on each, through the game's own step."""

    def __init__(self, game: SelfPlayGame) -> None:
        self.game = game
        self.real_step = game.step
        game.step = self.step  # type: ignore[method-assign]  # the trainer calls game.step
        self.symmetric = game.config.goal.symmetric
        self.moves: list[torch.Tensor] = []
        self.turns: list[torch.Tensor] = []
        self.t = 0
        self.asked = torch.full((game.num_envs,), -1.0, dtype=torch.float64)
        self.set_at = torch.zeros(game.num_envs, dtype=torch.long)
        self.outcomes: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def step(self, action: torch.Tensor) -> StepInfo:
        """The game's step, noting the goals it sets and how Bob's turns end."""
        start_pos, start_quat = self.game.start_pos.clone(), self.game.start_quat.clone()
        info = self.real_step(action)
        self.t += 1
        ended = info.turn_end & (self.asked >= 0) & (info.bob_success | info.bob_failed)
        if ended.any():
            self.outcomes.append((self.asked[ended].clone(), info.bob_success[ended].clone(), self.set_at[ended].clone()))
            self.asked[ended] = -1.0
        ids = info.goal_set.nonzero().squeeze(-1)
        turn = rotation_distance(start_quat[ids, 0], info.goal_quat[ids, 0].to(start_quat.dtype), self.symmetric)
        self.moves.append((info.goal_pos[ids, 0, :2] - start_pos[ids, 0, :2]).norm(dim=-1))
        self.turns.append(turn)
        self.asked[ids] = turn.double()
        self.set_at[ids] = self.t
        return info

    def bob_outcomes(self, settled_by: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(turn asked, solved) of the goals set by step `settled_by`: all of them have ended (a goal set later
        counts only if solved early, which would lift the rate)."""
        asked, solved, set_at = (torch.cat(x) for x in zip(*self.outcomes, strict=True))
        keep = set_at <= settled_by
        return asked[keep], solved[keep].double()


def drop_rollout(trainer: Trainer) -> None:
    """What an update does to the buffers and demos, without training: the agents stay as loaded."""
    trainer._flush_demos()
    trainer._demos = []
    for role, buf in trainer.buffers.items():
        shift = buf.advance()
        if role == ALICE:
            trainer.alice_turn_start -= shift


def main(worlds: int, steps: int, agents: str, bob_steps: int) -> None:
    """One game; one line of quantiles, and with agents Bob's success by the turn asked."""
    torch.set_num_threads(1)
    cfg = GameConfig(alice_steps=50, bob_steps_per_object=50, goals_per_episode=1)
    if agents:
        blocks1 = preset("blocks1")
        rules = dataclasses.replace(blocks1.game, bob_steps_per_object=bob_steps or blocks1.game.bob_steps_per_object)
        train_cfg = dataclasses.replace(blocks1, backend="mujoco", device="cpu", num_envs=worlds, game=rules,
                                        init_from=agents, stagger_starts=True, eval_every=0, progress=False)
        trainer = Trainer(train_cfg)
        game, cfg = trainer.game, trainer.game_config
    else:
        game = SelfPlayGame(make_backend("mujoco", blocks(1), num_envs=worlds, seed=0), cfg, seed=0)
    goals = Goals(game)
    with torch.no_grad():
        if agents:
            for t in range(1, steps + 1):
                trainer.collect_step()
                if t % train_cfg.rollout_steps == 0:
                    drop_rollout(trainer)
        else:
            for action in random_actions(worlds, steps, torch.device("cpu")):
                game.step(action)
    move, turn = torch.cat(goals.moves), torch.cat(goals.turns)
    q = torch.tensor([0.1, 0.5, 0.9], dtype=move.dtype)
    rot = cfg.goal.rot_threshold
    print(f"{move.numel()} valid goals: move (m) p10/p50/p90 {[round(x, 3) for x in move.quantile(q).tolist()]}, "
          f"turn (rad) p10/p50/p90 {[round(x, 3) for x in turn.quantile(q.to(turn.dtype)).tolist()]}; "
          f"turned less than {rot} rad: {(turn < rot).double().mean():.3f}")
    if agents and goals.outcomes:
        asked, solved = goals.bob_outcomes(steps - cfg.bob_steps_per_object * train_cfg.num_objects)
        print(f"Bob's success on {asked.numel()} of her goals (set before the last {cfg.bob_steps_per_object} steps) "
              f"{solved.mean():.3f}; " + rate_by("by the turn asked (rad)", asked, solved, list(TURNS)))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("worlds", type=int, nargs="?", default=64)
    parser.add_argument("steps", type=int, nargs="?", default=2000)
    parser.add_argument("--agents", default="", help="trained Alice and Bob (asp export --with-alice, or a checkpoint)")
    parser.add_argument("--bob-steps", type=int, default=0, help="with --agents: Bob's steps a goal (blocks1's 50)")
    args = parser.parse_args()
    main(args.worlds, args.steps, args.agents, args.bob_steps)
