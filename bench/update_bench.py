"""Bob's PPO + ABC update alone, on synthetic data of a blocks1 run's shapes: ms an Adam step, no engine needed.

`PYTHONPATH=. python bench/update_bench.py [--device cuda] [--columns 16384] [--minibatch-columns 1024] [--demos 2048]
[--updates 3]` builds one rollout storage of (16, columns) steps (a reset in 2% of them) and Alice's demos (50 steps
each, one fifth of them shorter), then times `PPO.update` over them (every step trains: columns / minibatch-columns
Adam steps an epoch, three epochs), after one untimed update. It uses only what every library version since the
packed LSTM has (ActorCritic, PPO, the storages), so two checkouts compare on one card in one call.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from asp.game.observations import BOB_OBJECT_DIM, BOB_ROBOT_DIM
from asp.learn.networks import ActorCritic
from asp.learn.ppo import PPO, PPOConfig
from asp.learn.storage import DemoStorage, RolloutStorage


def synthetic_obs(steps: int, columns: int, device: torch.device, g: torch.Generator) -> dict[str, torch.Tensor]:
    """Bob's observations (steps, columns) of one block, standard normal."""
    return {"robot": torch.randn(steps, columns, BOB_ROBOT_DIM, generator=g).to(device),
            "objects": torch.randn(steps, columns, 1, BOB_OBJECT_DIM, generator=g).to(device),
            "obj_mask": torch.ones(steps, columns, 1, dtype=torch.bool, device=device)}


def adam_step_ms(ppo: PPO, storage: RolloutStorage, demos: DemoStorage | None, updates: int,
                 device: torch.device) -> tuple[list[float], dict[str, float]]:
    """ms an Adam step of each of `updates` timed updates after an untimed one, and the last update's metrics."""
    ms = []
    for i in range(updates + 1):
        if demos is not None:
            demos.logp = None  # recorded afresh, as each update's new demos are
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        row = ppo.update(storage, demos)
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i:
            ms.append(1000 * (time.perf_counter() - start) / row["adam_steps"])
    return ms, row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--columns", type=int, default=1024)
    parser.add_argument("--minibatch-columns", type=int, default=64)
    parser.add_argument("--demos", type=int, default=128, help="Alice's demos (0: PPO alone)")
    parser.add_argument("--updates", type=int, default=3)
    parser.add_argument("--cuda-graphs", action="store_true", help="the Adam steps as CUDA graphs' replays")
    args = parser.parse_args()
    device, g, steps = torch.device(args.device), torch.Generator().manual_seed(0), 16
    torch.manual_seed(0)
    agent = ActorCritic(BOB_ROBOT_DIM, BOB_OBJECT_DIM).to(device)
    graphs = {"cuda_graphs": True} if args.cuda_graphs else {}  # older libraries have no such field
    ppo = PPO(agent, PPOConfig(num_minibatches=args.columns // args.minibatch_columns, update_normalizers=False,
                               **graphs))
    starts = torch.rand(steps, args.columns, generator=g) < 0.02
    starts[0] = True
    zeros = torch.zeros(steps, args.columns, device=device)
    storage = RolloutStorage(
        obs=synthetic_obs(steps, args.columns, device, g),
        actions=torch.randint(0, 11, (steps, args.columns, 6), generator=g).to(device),
        logp=zeros - 14.0, values=zeros, rewards=zeros, starts=starts.to(device),
        mask=torch.ones(steps, args.columns, dtype=torch.bool, device=device),
        advantages=torch.randn(steps, args.columns, generator=g).to(device),
        returns=torch.randn(steps, args.columns, generator=g).to(device),
        initial_state=agent.initial_state(args.columns, device))
    demos = None
    if args.demos:
        length = 50
        mask = torch.ones(length, args.demos, dtype=torch.bool)
        mask[length // 2:, : args.demos // 5] = False
        demos = DemoStorage(synthetic_obs(length, args.demos, device, g),
                            torch.randint(0, 11, (length, args.demos, 6), generator=g).to(device), mask.to(device))
    ms, row = adam_step_ms(ppo, storage, demos, args.updates, device)
    print(f"{args.columns} columns of {steps} steps, {args.minibatch_columns} a minibatch, {args.demos} demos, "
          f"{device}{', CUDA graphs' if args.cuda_graphs else ''}: {int(row['adam_steps'])} Adam steps an update, "
          f"ms an Adam step median "
          f"{statistics.median(ms):.2f} (of {', '.join(f'{m:.2f}' for m in ms)})")


if __name__ == "__main__":
    main()
