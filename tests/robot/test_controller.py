"""The TCP controller: joint targets never move faster than the arm's rated joint speeds, on any threads."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import torch

import asp.scene
from asp.backends import make_backend
from asp.robot.controller import THREADED_MIN, TCPController


def test_joint_targets_move_at_most_the_rated_speed_even_where_the_ik_jumps() -> None:
    spec = asp.scene.blocks(1)
    ctl = TCPController(spec)
    home = ctl.home(4)
    far = home.arm_target.clone()
    far[:, 0] += torch.tensor([1.0, -1.0, 2.5, 0.0])  # previous targets far from the IK's nearest solution
    prev = dataclasses.replace(home, arm_target=far)
    new = ctl.apply(torch.zeros(4, 6), prev)
    step = torch.tensor(spec.arm.max_joint_speed, dtype=new.arm_target.dtype) * spec.timing.control_dt
    moved = (new.arm_target - far).abs()
    assert (moved <= step + 1e-6).all()
    assert torch.allclose(moved[:3, 0], step[0].expand(3), atol=1e-6), "a far target is approached at full speed"
    assert torch.allclose(new.arm_target[3], home.arm_target[3], atol=1e-5), "a target already reached stays"


def test_random_actions_no_longer_fling_blocks_out_of_the_speed_limit() -> None:
    """Random 11-bin actions on 16 mujoco worlds for 400 steps: the joints stay near their rated speed, no faults.

    Before the limit, 2.4% of random steps had a joint-target jump over 0.5 rad (another IK branch or a
    wrap) and the whipping arm flung blocks past MAX_SPEED in about 1 world-step in 12,000.
    """
    n = 16
    sim = make_backend("mujoco", asp.scene.blocks(1), num_envs=n, seed=0)
    sim.reset()
    g = torch.Generator().manual_seed(0)
    fastest = 0.0
    for _ in range(400):
        sim.step(torch.randint(0, 11, (n, 6), generator=g).float() / 5 - 1)
        assert not sim.faults().any()
        fastest = max(fastest, float(sim.get_state().arm_qvel.abs().max()))
    assert fastest < 4 * max(asp.scene.blocks(1).arm.max_joint_speed)


def test_threaded_step_gives_the_serial_targets() -> None:
    """A batch split over threads (unequal row ranges, more than the pool's workers) steps every world as alone."""
    spec = asp.scene.blocks(1)
    serial, threaded = TCPController(spec), TCPController(spec)
    n = THREADED_MIN + 45
    gen = torch.Generator().manual_seed(3)
    with ThreadPoolExecutor(2) as pool:
        threaded.use_threads(pool, 3)
        prev = serial.home(n)
        for _ in range(4):
            action = torch.rand(n, 6, generator=gen) * 2.4 - 1.2
            a, b = serial.apply(action, prev), threaded.apply(action, prev)
            for f in dataclasses.fields(a):
                assert torch.equal(getattr(a, f.name), getattr(b, f.name))
            prev = a

