"""Warp-only behaviour: contact buffers too small for the scene show up in faults(), never silently; d.overflow's
bits become fault kinds; the per-step calls read nothing on the host.

MuJoCo Warp pools contacts over all worlds (nconmax per world times nworld), and its narrowphase
flags every world that runs out of room in that pool, so a world that overflows may flag its
neighbours too; what must never happen is an overflow that no world reports.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

import asp
from asp.backends import base
from tests.conftest import skip_unless_backend
from tests.learn.test_no_sync import count_syncs

BACKENDS = Path(asp.__file__).resolve().parent / "backends"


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
    kinds = sim.fault_kinds()
    assert torch.equal(kinds["contact_overflow"], faults) and not kinds["constraint_overflow"].any()
    roomy = asp.make_backend("warp", spec, num_envs=2, device="cpu")
    roomy.set_state(dataclasses.replace(state, obj_pos=pos))
    roomy.step(torch.zeros(2, 6))
    assert not roomy.faults().any()


def test_the_mesh_buffers_hold_what_mujoco_needs_at_ten_meshes_with_room_to_spare() -> None:
    """A random rollout of 10 meshes on mujoco (the same model and pair rules): warp's default room a world for
    contacts is at least 1.5x and for constraint rows 2x the most any world used (maxuse since its last reset)."""
    skip_unless_backend("warp")
    from asp.backends.warp.backend import default_buffers
    from asp.bench import random_rollout_faults

    spec = asp.scene.meshes(10)
    sim = asp.make_backend("mujoco", spec, num_envs=8, seed=0, num_threads=1)
    sim.reset()
    random_rollout_faults(sim, 150, torch.device("cpu"))
    ncon, nefc = max(d.maxuse_con for d in sim.datas), max(d.maxuse_efc for d in sim.datas)
    nconmax, njmax = default_buffers(spec)
    print(f"10 meshes: most contacts {ncon} (room {nconmax}), most constraint rows {nefc} (room {njmax})")
    assert ncon >= 20, "the objects touch the table and each other: a count this low means the rollout measured nothing"
    assert 1.5 * ncon <= nconmax and 2 * nefc <= njmax


def test_overflow_bits_are_kinds_and_a_solver_limit_is_no_fault() -> None:
    """d.overflow as MuJoCo Warp leaves it: buffers full are faults of their kind, an iteration limit is not."""
    skip_unless_backend("warp")
    from mujoco_warp import OverflowType

    sim = asp.make_backend("warp", asp.scene.blocks(1), num_envs=4, device="cpu")
    bits = [OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS, OverflowType.NEFC, OverflowType.NARROWPHASE,
            OverflowType.TACTILE]
    sim.overflow.copy_(torch.tensor([int(b) for b in bits], dtype=sim.overflow.dtype))
    sim.step(torch.zeros(4, 6))
    kinds = sim.fault_kinds()
    assert sim.faults().tolist() == [False, True, True, True]
    assert sim.solver_limited.tolist() == [True, False, False, False]
    assert kinds["constraint_overflow"].tolist() == [False, True, False, False]
    assert kinds["contact_overflow"].tolist() == [False, False, True, False]
    assert kinds["engine"].tolist() == [False, False, False, True]
    assert not sim.overflow.any(), "the bits are taken once"
    sim.set_state_where(sim.get_state(), torch.tensor([True, True, False, False]))
    assert sim.faults().tolist() == [False, False, True, True] and not sim.solver_limited.any()


def test_the_per_step_calls_read_nothing_on_the_host(monkeypatch: pytest.MonkeyPatch) -> None:
    """The CUDA path (host_checks off) on warp's CPU device: no torch call in asp/backends reads a value."""
    skip_unless_backend("warp")
    monkeypatch.setattr(base, "host_checks", lambda device: False)
    sim = asp.make_backend("warp", asp.scene.blocks(2), num_envs=2, device="cpu")
    other = sim.get_state()
    sim.step(torch.zeros(2, 6))
    with count_syncs(watched=(BACKENDS,)) as counter:
        sim.step(torch.full((2, 6), 0.5))
        state = sim.get_state()
        sim.faults(), sim.fault_kinds(), sim.contacts(), sim.tcp_pose()
        sim.set_state_where(other, torch.tensor([True, False]))
        sim.set_state_where(state, torch.zeros(2, dtype=torch.bool))
        sim.step(torch.full((2, 6), float("nan")))
    assert counter.calls == [], counter.calls
    assert sim.fault_kinds()["bad_action"].all()


def test_no_sync_on_cuda() -> None:
    """torch's sync debug mode as an error around every per-step call of the warp backend on a GPU."""
    skip_unless_backend("warp")
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device: test_the_per_step_calls_read_nothing_on_the_host stands in")
    sim = asp.make_backend("warp", asp.scene.blocks(2), num_envs=64, device="cuda")
    other = sim.get_state()
    action = torch.rand(64, 6, device="cuda") * 2 - 1
    sim.step(action)  # the first step captures the CUDA graph
    mask = torch.rand(64, device="cuda") < 0.5
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(3):
            sim.step(action)
            state = sim.get_state()
            sim.faults(), sim.fault_kinds(), sim.contacts(), sim.tcp_pose()
            sim.set_state_where(other, mask)
            other = state
        sim.step(torch.full((64, 6), float("nan"), device="cuda"))
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert sim.fault_kinds()["bad_action"].all().item()


def test_set_state_where_on_cuda_writes_what_set_state_writes() -> None:
    """The GPU path of the masked write: masked rows as set_state's, the others bit for bit, bad rows faults."""
    skip_unless_backend("warp")
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device: the contract tests check the same on warp's CPU device")
    n = 64
    sim = asp.make_backend("warp", asp.scene.blocks(2), num_envs=n, device="cuda")
    for _ in range(3):
        sim.step(torch.rand(n, 6, device="cuda") * 2 - 1)
    here = sim.get_state()
    other = sim.reset()
    mask = torch.arange(n, device="cuda") % 3 == 0
    ids = mask.nonzero().squeeze(-1)
    sim.set_state(here)
    sim.set_state(other.index(ids), ids)
    want = sim.get_state()
    sim.set_state(here)
    before = sim.get_state()
    bad = other.clone()
    bad.obj_quat[3] = 0.0  # env 3 is masked: its world keeps `before` and reports bad_quat
    sim.set_state_where(bad, mask)
    got = sim.get_state()
    ok = mask.clone()
    ok[3] = False
    for f in dataclasses.fields(got):
        g = getattr(got, f.name)
        assert torch.equal(g[ok], getattr(want, f.name)[ok]), f.name
        assert torch.equal(g[~ok], getattr(before, f.name)[~ok]), f.name
    assert sim.faults().nonzero().flatten().tolist() == [3]
    assert sim.fault_kinds()["bad_quat"][3].item()


def test_the_graph_of_a_write_s_refresh_matches_its_plain_launches_on_cuda() -> None:
    """After every write the captured kinematics and collision leave tcp_pose and contacts as plain launches do."""
    skip_unless_backend("warp")
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device: CUDA graphs exist only there (the CPU device launches plainly)")
    n = 64
    sims = [asp.make_backend("warp", asp.scene.blocks(2), num_envs=n, device="cuda", use_graph=g) for g in (True, False)]
    first = sims[0].get_state()
    for _ in range(5):
        sims[0].step(torch.rand(n, 6, device="cuda") * 2 - 1)
    starts = first, sims[0].get_state()
    for sim in sims:
        sim.set_state(first)
    mask = torch.arange(n, device="cuda") % 2 == 0
    for i in range(4):  # set_state ran the plain refresh: the first write here captures, the later ones replay
        for sim in sims:
            sim.set_state_where(starts[i % 2], mask)
        (pos, quat), (pos_b, quat_b) = (s.tcp_pose() for s in sims)
        assert torch.equal(pos, pos_b) and torch.equal(quat, quat_b), i
        c, c_b = (s.contacts() for s in sims)
        assert torch.equal(c.obj_gripper, c_b.obj_gripper) and torch.equal(c.obj_table, c_b.obj_table), i
        for sim in sims:
            sim.step(torch.zeros(n, 6, device="cuda"))


def test_contacts_are_the_pool_s_object_contacts_in_each_world() -> None:
    """contacts() flags exactly the object-finger and object-table pairs the shared pool lists for each world (its
    first nacon slots), on a pick that closes both fingers on a block in half the worlds."""
    skip_unless_backend("warp")
    from asp.robot import scripted
    from tests.backends.test_contract import SPEC, place_block

    n = 4
    sim = asp.make_backend("warp", SPEC, num_envs=n, device="cpu")
    state = place_block(sim, sim.reset(), 0, (0.55, -0.05))
    far = state.tcp_target_pos.clone()
    far[1::2, :2] += torch.tensor([0.0, 0.2], dtype=far.dtype)  # odd worlds close their gripper beside the block
    acts = scripted.pick_and_lift(SPEC, far, state.obj_pos[:, 0], lift=0.05, hold_steps=2)
    ix = sim.idx
    owner, side = sim._owner.numpy(), sim._side.numpy()
    for t, a in enumerate(acts):
        sim.step(a)
        got = sim.contacts()
        grip = torch.zeros(n, SPEC.num_objects, 2, dtype=torch.bool)
        table = torch.zeros(n, SPEC.num_objects, dtype=torch.bool)
        geom, world = sim.d.contact.geom.numpy(), sim.d.contact.worldid.numpy()
        for i in range(int(sim.d.nacon.numpy()[0])):
            for x, y in (geom[i], geom[i][::-1]):
                if x < 0 or y < 0 or owner[x] < 0:
                    continue
                if side[y] >= 0:
                    grip[world[i], owner[x], side[y]] = True
                table[world[i], owner[x]] |= bool(y == ix.table_geom)
        assert torch.equal(got.obj_gripper, grip) and torch.equal(got.obj_table, table), t
    assert got.obj_gripper[0::2, 0].all() and not got.obj_gripper[1::2].any(), "the even worlds hold the block"
    assert got.obj_table[1::2, 0].all(), "the odd worlds' block stays on the table"


def test_tcp_pose_s_quaternion_is_matrix_to_quat_of_the_site_s_rotation() -> None:
    """The kernel's quaternion against asp.quaternions.matrix_to_quat, on rotations that take each of Shepperd's
    four branches (half turns about x, y and z among them) and on the arm's own poses."""
    skip_unless_backend("warp")
    from asp.quaternions import matrix_to_quat, quat_from_axis_angle, quat_to_matrix

    n = 8
    sim = asp.make_backend("warp", asp.scene.blocks(1), num_envs=n, device="cpu")
    for _ in range(3):
        sim.step(torch.rand(n, 6) * 2 - 1)
    xmat = sim.site_xmat[:, sim.idx.tcp_site]
    _, quat = sim.tcp_pose()
    assert torch.allclose(quat, matrix_to_quat(xmat), atol=1e-6), "the arm's poses"
    axes = torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0.3, -0.5, 0.8], [1, 0, 0], [0, 1, 1], [1, 1, 1]])
    angles = torch.tensor([torch.pi, torch.pi, torch.pi, torch.pi, 0.4, 0.0, 2.5, -2.0])
    want = matrix_to_quat(quat_to_matrix(quat_from_axis_angle(axes, angles)))
    xmat.copy_(quat_to_matrix(want))
    _, quat = sim.tcp_pose()
    assert torch.allclose(quat, want, atol=1e-6), (quat, want)
    assert (quat[:, 0] >= 0).all()
