"""Bullet-only checks: worker processes change nothing but speed; memory is checked up front; importing asp loads no engine."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time

import pytest
import torch

import asp
from asp.backends.base import SimState
from tests.conftest import skip_unless_backend

SPEC = asp.scene.blocks(num_objects=2)


def test_worker_processes_match_one_process() -> None:
    skip_unless_backend("bullet")
    runs = []
    for workers in (1, 2):
        sim = asp.make_backend("bullet", SPEC, num_envs=3, seed=5, workers=workers)
        gen = torch.Generator().manual_seed(1)
        for _ in range(4):
            sim.step(torch.rand(3, 6, generator=gen) * 2 - 1)
        sim.set_state(sim.get_state().index(torch.tensor([2])), env_ids=torch.tensor([0]))
        runs.append((sim.get_state(), sim.tcp_pose(), sim.contacts(), sim.render(("front",))["front"]))
        sim.close()
    (s1, t1, c1, i1), (s2, t2, c2, i2) = runs
    for f in dataclasses.fields(SimState):
        assert torch.equal(getattr(s1, f.name), getattr(s2, f.name)), f.name
    assert torch.equal(s1.obj_pos[0], s1.obj_pos[2])
    assert all(torch.equal(a, b) for a, b in zip(t1, t2, strict=True))
    assert torch.equal(c1.obj_table, c2.obj_table) and torch.equal(i1, i2)


def test_importing_asp_loads_no_engine() -> None:
    code = "import sys, asp, asp.consistency; print(sorted(m for m in ('pybullet', 'mujoco_warp', 'warp') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def resident_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


def test_too_many_worlds_for_the_memory_are_refused_before_any_is_built(monkeypatch) -> None:
    skip_unless_backend("bullet")
    import asp.backends.bullet.backend as bullet

    n = 10 * int(bullet.available_mb() // bullet.MB_PER_WORLD)
    start = time.perf_counter()
    with pytest.raises(ValueError, match=rf"needs about [\d,]+ MB for num_envs={n} .* MB available"):
        asp.make_backend("bullet", SPEC, num_envs=n)
    assert time.perf_counter() - start < 5.0, "refused up front, not after building worlds"
    monkeypatch.setattr(bullet, "available_mb", lambda: 3.5 * bullet.MB_PER_WORLD)
    with pytest.raises(ValueError, match="use num_envs <= 3"):
        asp.make_backend("bullet", SPEC, num_envs=4)
    asp.make_backend("bullet", SPEC, num_envs=3).close()


def test_a_world_takes_no_more_memory_than_the_check_assumes() -> None:
    skip_unless_backend("bullet")
    from asp.backends.bullet.backend import MB_PER_WORLD

    asp.make_backend("bullet", SPEC, num_envs=1).close()  # libraries and caches loaded once
    n = 6
    before = resident_mb()
    sim = asp.make_backend("bullet", SPEC, num_envs=n)
    for _ in range(3):
        sim.step(torch.zeros(n, 6))
    sim.render(("front", "wrist", "goal"))
    per_world = (resident_mb() - before) / n
    sim.close()
    print(f"bullet: {per_world:.1f} MB a world (the check assumes {MB_PER_WORLD})")
    assert per_world <= MB_PER_WORLD


def test_a_call_that_fails_in_the_workers_leaves_no_stale_reply() -> None:
    skip_unless_backend("bullet")
    sim = asp.make_backend("bullet", SPEC, num_envs=2, workers=2)
    before = sim.get_state()
    with pytest.raises(AttributeError):
        sim.worlds._call("no_such_method", [()] * 2)
    assert torch.equal(sim.get_state().obj_pos, before.obj_pos), "the next call reads its own replies"
    sim.step(torch.zeros(2, 6))
    sim.close()


@pytest.mark.parametrize("error", [0.002, 0.3], ids=["within the force limit", "clipped"])
def test_servo_velocity_is_mujocos_servo_substep(error: float) -> None:
    """From rest, one substep of bullet's servo law gives MuJoCo's arm velocities (implicitfast, armature,
    kv implicit only where the servo force is not clipped), with MuJoCo's own joint-space inertia."""
    skip_unless_backend("bullet")
    import mujoco
    import numpy as np

    from asp.backends.bullet.world import servo_velocity
    from asp.backends.mujoco.model import build_model, model_index

    m = build_model(SPEC)
    d = mujoco.MjData(m)
    idx = model_index(m, len(SPEC.objects))
    rng = np.random.default_rng(3)
    q = np.array(SPEC.arm.seed_qpos) + rng.uniform(-0.2, 0.2, 6)
    target = q + error * rng.choice([-1.0, 1.0], 6)
    d.qpos[idx.arm_qpos] = q
    d.qpos[idx.finger_qpos] = 0.01
    for k, adr in enumerate(idx.obj_qpos):  # objects parked far from the arm
        d.qpos[adr : adr + 3] = [0.3 + 0.2 * k, 0.6, 0.5]
    d.ctrl[idx.arm_ctrl] = target
    d.ctrl[idx.finger_ctrl] = 0.01  # the finger PID exerts nothing: no error, no integral, at rest
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    arm, fing = idx.arm_qvel, idx.finger_qvel
    dt = SPEC.timing.timestep
    # The fingers' rows, eliminated: their PID's kv and damping are implicit too, and they exert nothing here.
    finger_implicit = dt * (SPEC.gripper.kd + SPEC.gripper.finger_damping) * np.eye(2)
    coupling = full[np.ix_(arm, fing)]
    inertia = full[np.ix_(arm, arm)] - coupling @ np.linalg.solve(full[np.ix_(fing, fing)] + finger_implicit, coupling.T)
    expected = servo_velocity(SPEC.arm, q, np.zeros(6), target, np.zeros(6), inertia, dt)
    mujoco.mj_step(m, d)
    assert np.abs(d.qvel[arm] - expected).max() < 1e-9 * max(1.0, np.abs(expected).max())
    assert np.abs(expected).max() > 1e-3, "the servos moved the arm"
