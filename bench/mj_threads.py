"""How far bare mj_step itself speeds up on two threads of this machine (issue 12 item 3's ceiling).

`python bench/mj_threads.py [REPS]`: 32 worlds of the blocks(1) scene, reset by the mujoco backend, stepped
20 substeps at a time by a thread pool with no asp code around mj_step; ms per control step on 1 and 2
threads, and the speed-up, per repetition.
"""

from __future__ import annotations

import copy
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco

from asp.backends import make_backend
from asp.scene import blocks


def main(reps: int) -> None:
    """Print ms per step on 1 and 2 threads and the speed-up, once per repetition."""
    sim = make_backend("mujoco", blocks(1), num_envs=32, seed=0)
    sim.reset()
    model, datas = sim.model, [copy.copy(d) for d in sim.datas]

    def chunk(worlds: list[mujoco.MjData]) -> None:
        for d in worlds:
            mujoco.mj_step(model, d, 20)

    for rep in range(reps):
        ms = {}
        for threads in (1, 2):
            with ThreadPoolExecutor(threads) as pool:
                chunks = [datas[i::threads] for i in range(threads)]
                list(pool.map(chunk, chunks))
                t = time.perf_counter()
                for _ in range(20):
                    list(pool.map(chunk, chunks))
                ms[threads] = (time.perf_counter() - t) / 20 * 1e3
        print(f"rep {rep}: 1 thread {ms[1]:.2f} ms, 2 threads {ms[2]:.2f} ms, speed-up {ms[1] / ms[2]:.2f}x", flush=True)
    sim.close()


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
