"""Issue 12's thread ceiling: the parts of a mujoco control step that no worker thread can take over.

`python bench/serial_parts.py WORLDS [REPEATS]` times, at WORLDS worlds of one block on one thread, a whole
control step, the controller (`TCPController.apply`), the stacked state, the fault screen (`_plainly_sound`) and
the controls' and warnings' loops around the engine (asp.backends.mujoco.kernels), against bare `mj_step` over the
same states. All but the controller's share (split over the threads from 128 worlds) run on the calling thread
before or after the pool's work, so with T threads a step cannot take less than they do plus the engine's share.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from asp.backends import make_backend
from asp.backends.mujoco.kernels import take_all_warnings, write_controls
from asp.scene import blocks


def main(worlds: int, repeats: int) -> None:
    """One table row per repeat, in ms per control step."""
    torch.set_num_threads(1)
    sim = make_backend("mujoco", blocks(1), num_envs=worlds, num_threads=1)
    action = torch.rand(worlds, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    arm, grip = np.zeros((worlds, len(sim.idx.arm_ctrl)), np.float32), np.zeros(worlds, np.float32)
    ctrls, warnings, warned = sim._lists["_ctrl"], sim._lists["_warnings"], np.zeros(worlds, bool)
    pc = time.perf_counter
    print("| worlds | step | controller | stacked state | fault screen | controls and warnings | bare mj_step |")
    print("|---|---|---|---|---|---|---|")
    for _ in range(repeats):
        t0 = pc()
        sim.step(action)
        t1 = pc()
        sim.controller.apply(action, sim.targets)
        t2 = pc()
        sim._stacked()
        t3 = pc()
        sim._plainly_sound()
        t4 = pc()
        write_controls(arm, grip, sim.idx.arm_ctrl, sim.idx.finger_ctrl, ctrls)
        take_all_warnings(warnings, warned)
        t5 = pc()
        raw = worlds * sim.spec.timing.substeps / sim.engine_rate(1)
        parts = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, raw)
        print(f"| {worlds} | " + " | ".join(f"{1e3 * x:.2f}" for x in parts) + " |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("worlds", type=int)
    parser.add_argument("repeats", type=int, nargs="?", default=3)
    args = parser.parse_args()
    main(args.worlds, args.repeats)
