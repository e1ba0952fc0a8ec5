"""How far bare mj_step itself speeds up on two threads of this machine (issue 12 item 3's ceiling).

`python bench/mj_threads.py [REPS]`: 32 worlds of the blocks(1) scene, reset by the mujoco backend, stepped
20 substeps at a time with no asp code around mj_step, by a Python thread pool (`pool`) and by MuJoCo's own
`mujoco.rollout.Rollout` (`rollout`: one call for all worlds, its C++ thread pool, the state copied in and out
as rollout does); ms per control step on 1 and 2 threads, and the speed-up, per repetition.
"""

from __future__ import annotations

import copy
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
from mujoco import rollout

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

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.stack([_state(model, d, spec) for d in datas])
    control = np.repeat(np.stack([d.ctrl for d in datas])[:, None], 20, axis=1)

    def pooled(threads: int) -> float:
        with ThreadPoolExecutor(threads) as pool:
            chunks = [datas[i::threads] for i in range(threads)]
            list(pool.map(chunk, chunks))
            t = time.perf_counter()
            for _ in range(20):
                list(pool.map(chunk, chunks))
            return (time.perf_counter() - t) / 20

    def rolled(threads: int) -> float:
        with rollout.Rollout(nthread=threads) as runner:
            scratch = [copy.copy(datas[0]) for _ in range(threads)]
            runner.rollout(model, scratch, states, control, nstep=20)
            t = time.perf_counter()
            for _ in range(20):
                runner.rollout(model, scratch, states, control, nstep=20)
            return (time.perf_counter() - t) / 20

    for rep in range(reps):
        for name, run in (("pool", pooled), ("rollout", rolled)):
            one, two = run(1) * 1e3, run(2) * 1e3
            print(f"rep {rep} {name}: 1 thread {one:.2f} ms, 2 threads {two:.2f} ms, speed-up {one / two:.2f}x",
                  flush=True)
    sim.close()


def _state(model: mujoco.MjModel, d: mujoco.MjData, spec: int) -> np.ndarray:
    """One world's full physics state, as rollout takes it."""
    out = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d, out, spec)
    return out


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
