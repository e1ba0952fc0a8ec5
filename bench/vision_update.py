"""Bob's hybrid-policy update alone, with his goal image encoded once a turn or at every step: ms an Adam step.

`PYTHONPATH=. python bench/vision_update.py [--device cuda] [--columns 64] [--minibatch-columns 16] [--size 64]
[--turn 50] [--demos 16] [--updates 2] [--vision-epochs 0 1]` builds one rollout storage of (16, columns) steps of
Bob's three cameras (front, wrist, goal), whose goal image changes with his turn (turns of about --turn steps, at
random phases), and demos of 50 steps with one goal image each, then times `PPO.update` with the storages' held
cameras on (each turn's goal image encoded once a minibatch) and off (every step's copy encoded), after one untimed
update each, for each `--vision-epochs` (PPOConfig.vision_epochs: the epochs in which the CNN trains).
"""

from __future__ import annotations

import argparse
import copy
import statistics

import torch

from asp.game.observations import BOB_OBJECT_DIM, BOB_ROBOT_DIM
from asp.learn.networks import ActorCritic
from asp.learn.ppo import PPO, PPOConfig
from asp.learn.storage import DemoStorage, RolloutStorage
from bench.update_bench import adam_step_ms

CAMERAS = ("front", "wrist", "goal")


def images(lead: tuple[int, ...], size: int, g: torch.Generator, device: torch.device) -> torch.Tensor:
    """Random uint8 images (*lead, size, size, 3)."""
    return torch.randint(0, 256, (*lead, size, size, 3), generator=g, dtype=torch.uint8).to(device)


def obs(steps: int, cols: int, size: int, g: torch.Generator, device: torch.device) -> dict[str, torch.Tensor]:
    """Bob's state observations of one block and his front and wrist images."""
    return {"robot": torch.randn(steps, cols, BOB_ROBOT_DIM, generator=g).to(device),
            "objects": torch.randn(steps, cols, 1, BOB_OBJECT_DIM, generator=g).to(device),
            "obj_mask": torch.ones(steps, cols, 1, dtype=torch.bool, device=device),
            "front": images((steps, cols), size, g, device), "wrist": images((steps, cols), size, g, device)}


def main() -> None:
    """Time both ways on the same data and weights."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--columns", type=int, default=64)
    parser.add_argument("--minibatch-columns", type=int, default=16)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--turn", type=int, default=50)
    parser.add_argument("--demos", type=int, default=16)
    parser.add_argument("--updates", type=int, default=2)
    parser.add_argument("--vision-epochs", type=int, nargs="+", default=[0],
                        help="PPOConfig.vision_epochs to time, each (0: the CNN trains in every epoch)")
    args = parser.parse_args()
    device, g, steps = torch.device(args.device), torch.Generator().manual_seed(0), 16
    torch.manual_seed(0)
    agent = ActorCritic(BOB_ROBOT_DIM, BOB_OBJECT_DIM, cameras=CAMERAS, image_size=(args.size, args.size)).to(device)
    phase = torch.randint(0, args.turn, (args.columns,), generator=g)
    turns = (torch.arange(steps).unsqueeze(1) + phase) // args.turn + 1000 * torch.arange(args.columns)
    _, turn_ids = torch.unique(turns, return_inverse=True)
    o = obs(steps, args.columns, args.size, g, device)
    o["goal"] = images((int(turn_ids.max()) + 1,), args.size, g, device)[turn_ids.to(device)]
    zeros = torch.zeros(steps, args.columns, device=device)
    storage = RolloutStorage(
        obs=o, actions=torch.randint(0, 11, (steps, args.columns, 6), generator=g).to(device), logp=zeros - 14.0,
        values=zeros, rewards=zeros, starts=torch.zeros(steps, args.columns, dtype=torch.bool, device=device),
        mask=torch.ones(steps, args.columns, dtype=torch.bool, device=device),
        advantages=torch.randn(steps, args.columns, generator=g).to(device),
        returns=torch.randn(steps, args.columns, generator=g).to(device),
        initial_state=agent.initial_state(args.columns, device), turns=turn_ids.to(device), held=("goal",))
    d = obs(50, args.demos, args.size, g, device)
    d["goal"] = images((args.demos,), args.size, g, device).unsqueeze(0).expand(50, -1, -1, -1, -1).contiguous()
    demos = DemoStorage(d, torch.randint(0, 11, (50, args.demos, 6), generator=g).to(device),
                        torch.ones(50, args.demos, dtype=torch.bool, device=device))
    print(f"{args.columns} columns of {steps} steps, {args.minibatch_columns} a minibatch, {args.demos} demos, "
          f"{args.size}x{args.size} images, turns of {args.turn} steps, {device}")
    for vision_epochs in args.vision_epochs:
        for held in (("goal",), (), ("goal",), ()):
            storage.held, demos.held = held, held
            ppo = PPO(copy.deepcopy(agent), PPOConfig(num_minibatches=args.columns // args.minibatch_columns,
                                                      update_normalizers=False, vision_epochs=vision_epochs))
            ms, _ = adam_step_ms(ppo, storage, demos, args.updates, device)
            print(f"vision epochs {vision_epochs or 'all'}, goal image {'once a turn' if held else 'every step'}: ms an "
                  f"Adam step median {statistics.median(ms):.1f} (of {', '.join(f'{m:.1f}' for m in ms)})", flush=True)


if __name__ == "__main__":
    main()
