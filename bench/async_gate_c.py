"""What --async-update's policy lag does to learning, on the CPU: gate (c) of tests/learn/test_learning_gates.py
(Alice learns to set valid goals in the real self-play trainer, 200 updates of 64 mujoco worlds) run plainly and with
the update beside the collection, for each seed given.

`MUJOCO_GL=egl PYTHONPATH=. python bench/async_gate_c.py [SEED ...]` prints Alice's goal validity per 20 updates and
the wall time of each run.
"""

from __future__ import annotations

import sys
import time

from tests.learn.tasks import alice_validity_windows


def main() -> None:
    for seed in map(int, sys.argv[1:] or ["0"]):
        for async_update in (False, True):
            start = time.perf_counter()
            windows = alice_validity_windows(seed, async_update)
            print(f"seed {seed}, {'--async-update' if async_update else 'plain'}: "
                  f"{', '.join(f'{w:.3f}' for w in windows)} ({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
