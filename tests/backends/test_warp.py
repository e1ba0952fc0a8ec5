"""Warp-only behaviour: contact buffers too small for the scene show up in faults(), never silently.

MuJoCo Warp pools contacts over all worlds (nconmax per world times nworld), and its narrowphase
flags every world that runs out of room in that pool, so a world that overflows may flag its
neighbours too; what must never happen is an overflow that no world reports.
"""

from __future__ import annotations

import dataclasses

import torch

import asp
from tests.conftest import skip_unless_backend


def test_contact_overflow_is_reported_in_faults() -> None:
    skip_unless_backend("warp")
    spec = asp.scene.blocks(1)
    sim = asp.make_backend("warp", spec, num_envs=2, device="cpu", nconmax=1)
    state = sim.get_state()
    pos = state.obj_pos.clone()
    pos[0, 0, 2] += 0.1  # world 0: the block hangs in the air, touching nothing
    sim.set_state(dataclasses.replace(state, obj_pos=pos))
    sim.step(torch.zeros(2, 6))
    faults = sim.faults()
    print(f"faults with room for {sim.nconmax} contact per world: {faults.tolist()}")
    assert bool(faults[1]), "world 1's block rests on the table with 4 contacts: it must report the overflow"
    roomy = asp.make_backend("warp", spec, num_envs=2, device="cpu")
    roomy.set_state(dataclasses.replace(state, obj_pos=pos))
    roomy.step(torch.zeros(2, 6))
    assert not roomy.faults().any()
