"""A torchrun worker for test_distributed: two trainers in step although only rank 0's Bob ever plays.

Rank 0's Alice always sets a valid goal (so its Bob plays and gets ABC demos); rank 1's random
Alice of 4 steps never does, so rank 1 has no Bob steps and no demos. Rank 0 writes, per update,
every rank's metrics row and weight digest as JSON to argv[1]. argv[3], where given, is PPO's minibatch_steps:
the ranks' Adam steps then follow their own data, so they must agree on the most any rank asks for.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from asp.learn.distributed import digest, exit_rank, processes
from asp.learn.trainer import Trainer
from tests.learn.test_trainer import teleporting_alice, tiny_config


def main(out: Path, updates: int, minibatch_steps: int = 0) -> None:
    """Run `updates` updates on every rank; rank 0 writes what every rank saw."""
    with processes(True, "cpu", 60.0) as ctx:
        cfg = tiny_config()
        trainer = Trainer(dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, minibatch_steps=minibatch_steps)), ctx)
        if ctx.rank == 0:
            teleporting_alice(trainer)
        log = []
        for _ in range(updates):
            for _ in range(trainer.cfg.rollout_steps):
                trainer.collect_step()
            row = trainer.update()
            log.append(ctx.gather({"row": row, "digest": digest(trainer.agents)}))
        if ctx.is_main:
            out.write_text(json.dumps(log))
        del trainer


if __name__ == "__main__":
    main(Path(sys.argv[1]), *map(int, sys.argv[2:]))
    exit_rank(0)
