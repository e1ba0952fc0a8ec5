"""Short self-play runs on the CPU for issue 10's levers, in the real Trainer, one lever at a time.

`PYTHONPATH=. python bench/selfplay_ab.py UPDATES [options]` trains 64 mujoco worlds (`--worlds`): Alice and Bob 50
steps a turn (`--bob-steps`: Bob's, the paper's 200), one goal an episode (`--goals`: the paper's 5), ABC, no past opponents, the gates' small
networks, lr 1e-3, 16-step rollouts. Per 20 updates it prints Alice's goal validity, Bob's success over the goals he
played, and Bob's entropy and value explained variance (means over the updates). `--probe near home` adds Bob's
sampled success on fixed tasks that do not move with Alice: tests/learn/tasks.py's near-block row with goals like a
random Alice's (4-15 cm, up to 0.8 rad off the line, turned up to 0.8 rad; 64 worlds), the robot beside the block
with 30-step turns (`near`), or at home with 50-step turns (`home`), and what the turns did on the way
(tests/learn/tasks.TurnOutcomes, and split by whether the goal lies outward or inward of the block as seen from the
placement area's centre: the TCP's closest approach to the block, the block's progress to its goal, the
share placed within the position threshold), and how much his policy depends on the goal (tasks.goal_sensitivity: the
KL between his actions for the goal and for the goal mirrored through the block). `--eval N` then scores nudge-1 and push-1 over
N episodes from the holdouts' own starts, argmax and sampled.

The levers: `--step` (the scene's TCP position step, `ControlSpec.pos_step`, default 0.04 m), `--time-left`
(`GameConfig.bob_time_left`), `--start-near` (the training aid `GameConfig.bob_starts_near`), `--no-abc`,
`--abc-weight` (the paper's 0.5), `--no-demo-filter` (clone all of Alice's goals, not only those Bob failed),
`--hindsight` (the training aid `TrainConfig.hindsight`: Bob also clones his own timed-out turns), `--beta2` (Adam's
second-moment decay, `PPOConfig.adam_beta2`), and
`--rot-threshold` (training's rotation threshold, a diagnosis: the holdouts keep their own test), and `--async-update`
(each update beside the next rollout's collection, as `asp train --async-update` runs it: a policy lag of one). With several goals an
episode it also prints how many of Bob's demos start from his memory of the episode's earlier goals (a later goal's
demo starts from his policy's LSTM state as his turn on it began) and what that memory changes: his demo
log-likelihood per step from that memory against from a fresh state, before each update. `--save PATH` writes the
trainer's checkpoint at every printed row; `--resume PATH` continues from one to UPDATES in all (with the same options:
fresh episodes at the resume, as at any checkpoint of `asp train`).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
from pathlib import Path

import torch

from asp.backends import make_backend
from asp.game import BOB, GameConfig, SelfPlayGame, StepInfo
from asp.learn.checkpoint import load_checkpoint, save_checkpoint
from asp.learn.config import TrainConfig, train_game, train_scene
from asp.learn.evaluate import EVAL_MODES, evaluate_bob
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPOConfig
from asp.learn.storage import DemoStorage
from asp.learn.trainer import Trainer
from bench.probe_bob import probe_line, probe_tasks
from tests.learn.tasks import outward_cosine


def main(updates: int, step: float | None, time_left: bool, start_near: bool, abc: bool, seed: int,
         episodes: int, rot_threshold: float | None = None, worlds: int = 64, probes: tuple[str, ...] = (),
         bob_steps: int = 50, abc_weight: float = 0.5, demo_filter: bool = True, hindsight: bool = False,
         beta2: float = 0.999, goals: int = 1, save: str = "", resume: str = "", async_update: bool = False) -> None:
    """Train and print one row per 20 updates."""
    torch.set_num_threads(1)
    cfg = dataclasses.replace(
        TrainConfig(), num_envs=worlds, rollout_steps=16, bptt=16, eval_every=0, progress=False, opponent_share=0.0,
        pool_every=0, seed=seed, abc=abc, demo_filter=demo_filter, hindsight=hindsight, async_update=async_update,
        game=GameConfig(alice_steps=50, bob_steps_per_object=bob_steps, goals_per_episode=goals, bob_time_left=time_left,
                        bob_starts_near=start_near),
        network=NetworkConfig(embed_size=64, hidden_size=64, mlp_layers=1, lstm_size=64),
        ppo=PPOConfig(lr=1e-3, num_minibatches=4, abc_weight=abc_weight, adam_beta2=beta2))
    if rot_threshold is not None:
        cfg = dataclasses.replace(cfg, game=dataclasses.replace(
            cfg.game, goal=dataclasses.replace(cfg.game.goal, rot_threshold=rot_threshold)))
    spec = train_scene(cfg)
    if step is not None:
        spec = dataclasses.replace(spec, control=dataclasses.replace(spec.control, pos_step=step))
    torch.manual_seed(cfg.seed)
    sim = make_backend("mujoco", spec, num_envs=cfg.num_envs, seed=cfg.seed)
    trainer = Trainer(cfg, game=SelfPlayGame(sim, train_game(cfg, spec), seed=cfg.seed, lookahead=cfg.rollout_steps))
    tasks = probe_tasks(probes, seed)

    def probed() -> str:
        return probe_line(tasks, trainer.agents[BOB])

    if resume:
        trainer.load_state_dict(load_checkpoint(Path(resume)))
    outward = watch_goal_directions(trainer.game)
    memory = watch_demo_memory(trainer)

    if tasks and not resume:
        print(f"before training:{probed()}", flush=True)
    sums = dict.fromkeys(("valid", "episodes", "successes", "goals", "entropy", "ev", "rows", "demos", "hindsight"), 0.0)
    for update in range(trainer.update_count + 1, updates + 1):
        row, _ = trainer.rollout_and_update()
        m = trainer.game.metrics()
        sums["valid"] += m["goal_validity"] * m["episodes"]
        sums["episodes"] += m["episodes"]
        sums["successes"] += m["success_rate"] * m["bob_goals"]
        sums["goals"] += m["bob_goals"]
        sums["demos"] += row.get("bob/demos", 0.0)
        sums["hindsight"] += row.get("bob/hindsight_demos", 0.0)
        if "bob/entropy" in row:
            sums["entropy"] += row["bob/entropy"]
            sums["ev"] += row["bob/explained_variance"]
            sums["rows"] += 1
        if update % 20 == 0:
            rows = max(sums["rows"], 1)
            print(f"updates {update - 19}-{update}:{probed()} validity {sums['valid'] / max(sums['episodes'], 1):.3f} "
                  f"bob success {sums['successes'] / max(sums['goals'], 1):.3f} ({sums['goals']:.0f} goals) "
                  f"entropy {sums['entropy'] / rows:.2f} explained variance {sums['ev'] / rows:.3f}", flush=True)
            print(f"  Alice's goals pushed outward: {outward.share():.3f} of {len(outward.cos)}; Bob's demos"
                  f" {sums['demos']:.0f} ({sums['hindsight']:.0f} his own)", flush=True)
            if goals > 1:
                print(f"  {memory.line()}", flush=True)
            if save:
                save_checkpoint(Path(save), trainer.state_dict())
            sums = dict.fromkeys(sums, 0.0)
            memory.clear()
            outward.cos.clear()
    for (mode, deterministic), holdout in itertools.product(EVAL_MODES.items() if episodes else (), ("nudge-1", "push-1")):
        res = evaluate_bob(trainer.agents[BOB], holdout, "mujoco", 20, episodes, trainer.device, seed=1,
                           deterministic=deterministic)
        print(f"{holdout} {mode}: {res['success_rate']:.3f} [{res['ci99_low']:.3f}, {res['ci99_high']:.3f}] "
              f"over {res['goals']:.0f} goals", flush=True)


class GoalDirections:
    """tasks.outward_cosine of each goal Alice sets (the block's move from her turn's start): the bias that Bob's
    home probe splits by."""

    def __init__(self) -> None:
        self.cos: list[float] = []

    def share(self) -> float:
        """The share of the goals recorded that moved the block outward."""
        return sum(c > 0 for c in self.cos) / max(len(self.cos), 1)


def watch_goal_directions(game: SelfPlayGame) -> GoalDirections:
    """Wrap `game.step` to record the direction of every goal Alice sets (one object)."""
    seen, step = GoalDirections(), game.step

    def recording_step(action: torch.Tensor) -> StepInfo:
        start = game.start_pos[:, 0, :2].double().clone()
        info = step(action)
        ids = info.goal_set.nonzero().squeeze(-1)
        seen.cos += outward_cosine(start[ids], info.goal_pos[ids, 0, :2].double(), game.sim.spec.table).tolist()
        return info

    game.step = recording_step
    return seen


class DemoMemory:
    """Bob's demos that start from his memory of the episode's earlier goals, and their demo log-likelihood (summed
    over the steps) from that memory and from a fresh state."""

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        """Start the next reading."""
        self.demos, self.remembered, self.steps, self.logp, self.logp_fresh = 0, 0, 0, 0.0, 0.0

    def line(self) -> str:
        """One printed reading."""
        steps = max(self.steps, 1)
        return (f"demos from memory: {self.remembered} of {self.demos}; their demo logp per step from it "
                f"{self.logp / steps:.3f}, from a fresh state {self.logp_fresh / steps:.3f}")


def watch_demo_memory(trainer: Trainer) -> DemoMemory:
    """Wrap `trainer._demo_storage` to read, before each update, the demos that start from a remembered state."""
    seen, make, bob = DemoMemory(), trainer._demo_storage, trainer.agents[BOB]

    @torch.no_grad()
    def reading() -> DemoStorage | None:
        demos = make()
        if demos is None:
            return None
        seen.demos += demos.num_demos
        ids = (demos.memory[0].abs().sum(-1) > 0).nonzero().squeeze(-1)
        if ids.numel():
            obs, actions, mask = {k: v[:, ids] for k, v in demos.obs.items()}, demos.actions[:, ids], demos.mask[:, ids]
            starts = torch.zeros_like(mask)
            for memory, total in (((demos.memory[0][ids], demos.memory[1][ids]), "logp"), (None, "logp_fresh")):
                logp, _ = bob.policy_sequence(obs, bob.demo_state(len(ids), memory, mask.device), starts, actions, mask)
                setattr(seen, total, getattr(seen, total) + float(logp[mask].sum()))
            seen.remembered += len(ids)
            seen.steps += int(mask.sum())
        return demos

    trainer._demo_storage = reading
    return seen


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("updates", type=int)
    parser.add_argument("--step", type=float, default=None, help="TCP position step in m (the scene's default 0.04)")
    parser.add_argument("--time-left", action="store_true", help="Bob observes the share of his timeout left")
    parser.add_argument("--start-near", action="store_true", help="Bob's turns start beside the object (an aid)")
    parser.add_argument("--no-abc", action="store_true", help="Bob learns by PPO alone")
    parser.add_argument("--rot-threshold", type=float, default=None, help="training's rotation threshold (rad)")
    parser.add_argument("--worlds", type=int, default=64)
    parser.add_argument("--eval", type=int, default=0, help="nudge-1 and push-1 holdout episodes after training (0: none)")
    parser.add_argument("--probe", nargs="*", choices=("near", "home"), default=(),
                        help="Bob's success on a fixed near-block row every 20 updates, starting beside the block or at home")
    parser.add_argument("--bob-steps", type=int, default=50, help="steps of Bob's turn (the paper: 200)")
    parser.add_argument("--abc-weight", type=float, default=0.5, help="ABC loss weight (the paper: 0.5)")
    parser.add_argument("--no-demo-filter", action="store_true", help="clone all of Alice's goals, not only Bob's failed")
    parser.add_argument("--hindsight", action="store_true", help="Bob also clones his own timed-out turns (an aid)")
    parser.add_argument("--beta2", type=float, default=0.999, help="Adam's second-moment decay (torch's 0.999)")
    parser.add_argument("--goals", type=int, default=1, help="goals an episode (the paper: 5)")
    parser.add_argument("--async-update", action="store_true", help="each update beside the next rollout's collection")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--save", default="", help="write the trainer's checkpoint here at every printed row")
    parser.add_argument("--resume", default="", help="continue from this checkpoint (the same options)")
    args = parser.parse_args()
    main(args.updates, args.step, args.time_left, args.start_near, not args.no_abc, args.seed, args.eval,
         args.rot_threshold, args.worlds, tuple(args.probe),
         args.bob_steps, args.abc_weight, not args.no_demo_filter, args.hindsight, args.beta2, args.goals, args.save,
         args.resume, args.async_update)
