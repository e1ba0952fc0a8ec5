"""The backend contract, run on every backend: shapes, checks, restores, tracking, gripper, pick, images."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import asp
from asp.backends import base
from asp.backends.base import FAULT_KINDS, Backend, SimState, state_shapes
from asp.robot import scripted
from asp.robot.kinematics import rotation_error, tcp_rotation
from tests.conftest import build

SPEC = asp.scene.blocks(num_objects=2)


@pytest.fixture
def sim(backend_name: str):
    return build(backend_name, SPEC, num_envs=2)


def quat_to_mat(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], -1).reshape(*q.shape[:-1], 3, 3)


def place_block(sim, state: SimState, k: int, xy: tuple[float, float], far: bool = True) -> SimState:
    """A copy of `state` with object k at xy on the table and the others moved out of the way."""
    pos = state.obj_pos.clone()
    h = SPEC.objects[k].half_size[2] + SPEC.table.height
    pos[:, k] = torch.tensor([xy[0], xy[1], h], dtype=pos.dtype)
    if far:
        for j in range(pos.shape[1]):
            if j != k:
                pos[:, j] = torch.tensor([0.35 + 0.06 * j, 0.27, h], dtype=pos.dtype)
    quat = state.obj_quat.clone()
    quat[:, k] = torch.tensor([1.0, 0, 0, 0], dtype=quat.dtype)
    new = dataclasses.replace(state, obj_pos=pos, obj_quat=quat)
    sim.set_state(new)
    return new



def replay_twice(sim: object, start: SimState, actions: list[torch.Tensor]) -> list[SimState]:
    """Play `actions` twice from `start` (restored each time); both replays must end in the same state."""
    replays = []
    for _ in range(2):
        sim.set_state(start)
        for a in actions:
            sim.step(a)
        replays.append(sim.get_state())
    for f in dataclasses.fields(SimState):
        first, second = getattr(replays[0], f.name), getattr(replays[1], f.name)
        assert torch.equal(first, second), f"replays from one restored state differ in {f.name}"
    return replays


def test_shapes_at_n1_and_n2(backend_name: str) -> None:
    for n in (1, 2):
        s = build(backend_name, SPEC, num_envs=n)
        state = s.reset()
        for name, shape in state_shapes(n, 2).items():
            assert tuple(getattr(state, name).shape) == shape, name
        s.step(torch.zeros(n, 6))
        pos, quat = s.tcp_pose()
        assert pos.shape == (n, 3) and quat.shape == (n, 4)
        c = s.contacts()
        assert c.obj_gripper.shape == (n, 2, 2) and c.obj_gripper.dtype == torch.bool
        assert c.obj_table.shape == (n, 2) and c.obj_table.all(), "blocks rest on the table"


def test_follows_the_protocol_reports_its_engine_rate_and_closes(sim) -> None:
    assert isinstance(sim, Backend)
    rate = sim.engine_rate(2)
    assert rate is None or rate > 0, "physics steps/s of the bare engine, where it has such a path"
    sim.close()
    sim.close()  # twice is harmless


def test_bad_input_raises_value_error(sim) -> None:
    bad_actions = [
        torch.zeros(3, 6), torch.zeros(2, 5), torch.zeros(2, 6, dtype=torch.float64),
        torch.full((2, 6), float("nan")), np.zeros((2, 6), dtype=np.float32),
        torch.tensor([[0.0] * 6, [0.0] * 5 + [float("-inf")]]),  # one entry, the last, not finite
    ]
    for a in bad_actions:
        with pytest.raises(ValueError):
            sim.step(a)
    state = sim.get_state()
    for ids in (torch.tensor([2]), torch.tensor([-1]), torch.tensor([0.0]), torch.tensor([0, 0])):
        with pytest.raises(ValueError):
            sim.set_state(state, ids)
    with pytest.raises(ValueError, match="obj_pos"):
        sim.set_state(dataclasses.replace(state, obj_pos=state.obj_pos[:, :1]))
    with pytest.raises(ValueError, match="NaN"):
        sim.set_state(dataclasses.replace(state, arm_qpos=state.arm_qpos * float("nan")))
    with pytest.raises(ValueError, match="unknown camera"):
        sim.render(("side",))


def test_restore_replays_exactly_and_subsets_leave_others(sim) -> None:
    gen = torch.Generator().manual_seed(0)
    actions = [torch.rand(2, 6, generator=gen) * 2 - 1 for _ in range(8)]
    for a in actions[:3]:
        sim.step(a)
    start = sim.get_state()
    for a in actions:
        sim.step(a)
    live = sim.get_state()
    replay = replay_twice(sim, start, actions)[0]
    for f in dataclasses.fields(SimState):
        if f.name != "obj_mask":
            diff = (getattr(replay, f.name).double() - getattr(live, f.name).double()).abs().max().item()
            assert diff < 1e-6, f"restored replay departs from the live run in {f.name} by {diff}"
    before = sim.get_state()
    sim.set_state(start, env_ids=torch.tensor([1]))
    after = sim.get_state()
    assert torch.equal(after.obj_pos[0], before.obj_pos[0])
    assert torch.equal(after.arm_qpos[0], before.arm_qpos[0])
    assert torch.equal(after.arm_qpos[1], start.arm_qpos[1])
    sim.set_state(start.index(torch.tensor([0])), env_ids=torch.tensor([0]))
    assert torch.equal(sim.get_state().obj_pos[0], start.obj_pos[0])


def test_reset_is_seeded(backend_name: str) -> None:
    a = build(backend_name, SPEC, num_envs=2, seed=3).reset()
    b = build(backend_name, SPEC, num_envs=2, seed=3).reset()
    c = build(backend_name, SPEC, num_envs=2, seed=4).reset()
    assert torch.allclose(a.obj_pos, b.obj_pos)
    assert not torch.allclose(a.obj_pos, c.obj_pos)


def test_resetting_no_world_changes_nothing(sim) -> None:
    before = sim.get_state()
    sim.reset(torch.zeros(0, dtype=torch.long))
    assert torch.equal(sim.get_state().obj_pos, before.obj_pos)


def settle(sim, steps: int = 30) -> None:
    for _ in range(steps):
        sim.step(torch.zeros(sim.num_envs, 6))


def test_tcp_tracks_a_10cm_move(sim) -> None:
    state = sim.reset()
    moves = torch.tensor([[0.1, 0.0, 0.0], [0.0, -0.1, -0.0]])
    goal = state.tcp_target_pos + moves
    for a in scripted.waypoint_actions(SPEC, state.tcp_target_pos, [scripted.Waypoint(goal, 0.0, 5)]):
        sim.step(a)
    settle(sim)
    pos, quat = sim.tcp_pose()
    target = sim.get_state()
    assert torch.allclose(target.tcp_target_pos.double(), goal.double(), atol=1e-6)
    err = (pos.double() - goal.double()).norm(dim=-1)
    rot = tcp_rotation(target.tcp_target_rot[:, 0].double(), target.tcp_target_rot[:, 1].double())
    rerr = rotation_error(rot, quat_to_mat(quat.double())).norm(dim=-1)
    print("tcp position error (m)", err.tolist(), "rotation error (rad)", rerr.tolist())
    assert (err < 0.005).all() and (rerr < 0.05).all()


def test_tcp_tracks_yaw_and_tilt(sim) -> None:
    sim.reset()
    a = torch.zeros(2, 6)
    a[0, 3], a[1, 4] = 1.0, -1.0
    for _ in range(2):
        sim.step(a)
    settle(sim)
    pos, quat = sim.tcp_pose()
    s = sim.get_state()
    rot = tcp_rotation(s.tcp_target_rot[:, 0].double(), s.tcp_target_rot[:, 1].double())
    assert s.tcp_target_rot[0, 0] > 0.4 and s.tcp_target_rot[1, 1] < -0.2
    assert (rotation_error(rot, quat_to_mat(quat.double())).norm(dim=-1) < 0.05).all()


def test_commands_into_the_table_and_out_of_the_workspace_are_clipped(sim) -> None:
    sim.reset()
    down = torch.zeros(2, 6)
    down[:, 2] = -1.0
    down[1, 0] = 1.0
    for _ in range(25):
        sim.step(down)
    settle(sim, 15)
    s = sim.get_state()
    pos, _ = sim.tcp_pose()
    t, c = SPEC.table, SPEC.control
    floor = t.height + c.min_tcp_height
    assert torch.allclose(s.tcp_target_pos[:, 2].double(), torch.tensor(floor, dtype=torch.float64))
    assert (pos[:, 2] > t.height + 0.01).all(), "the TCP never goes into the table"
    assert s.tcp_target_pos[1, 0] <= t.area_high[0] + c.workspace_margin + 1e-6


def test_gripper_closes_on_nothing_to_the_stop_without_overshoot(sim) -> None:
    state = sim.reset()
    travel = SPEC.gripper.finger_travel
    close = torch.zeros(2, 6)
    close[:, 5] = 1.0
    sim.step(close)
    sim.step(close)
    peak = 0.0
    for _ in range(25):
        sim.step(torch.zeros(2, 6))
        peak = max(peak, sim.get_state().finger_qpos.max().item())
    q = sim.get_state().finger_qpos
    assert torch.allclose(q, torch.full_like(q, travel), atol=1.5e-3), q
    # A half-range step (open -> half closed) may overshoot by at most 10% of the step.
    sim.set_state(state)
    half = torch.zeros(2, 6)
    half[:, 5] = 0.5
    sim.step(half)
    peak = 0.0
    for _ in range(25):
        sim.step(torch.zeros(2, 6))
        peak = max(peak, sim.get_state().finger_qpos.max().item())
    target = sim.get_state().gripper_target[0].item()
    final = sim.get_state().finger_qpos[0, 0].item()
    print("gripper step target", target, "final", final, "peak", peak)
    assert abs(final - target) < 1e-3
    assert peak - target <= 0.1 * target


def test_scripted_pick_lifts_and_holds_a_block(sim) -> None:
    state = place_block(sim, sim.reset(), 0, (0.55, 0.05))
    acts = scripted.pick_and_lift(SPEC, state.tcp_target_pos, state.obj_pos[:, 0], lift=0.15, hold_steps=50)
    lifted_at = len(acts) - 50
    for i, a in enumerate(acts):
        sim.step(a)
        if i == lifted_at:
            z_lift = sim.get_state().obj_pos[:, 0, 2].clone()
    final = sim.get_state()
    rise = final.obj_pos[:, 0, 2] - state.obj_pos[:, 0, 2]
    print("block rise (m)", rise.tolist())
    assert (rise > 0.13).all(), "the block rises with the gripper"
    assert torch.allclose(final.obj_pos[:, 0, 2], z_lift, atol=0.01), "and stays in hand for 2 s"
    assert sim.contacts().obj_gripper[:, 0].all()


def test_gripper_closing_on_a_block_holds_it_apart(sim) -> None:
    state = place_block(sim, sim.reset(), 0, (0.55, -0.05))
    acts = scripted.pick_and_lift(SPEC, state.tcp_target_pos, state.obj_pos[:, 0], lift=0.0, hold_steps=10)
    for a in acts:
        sim.step(a)
    q = sim.get_state().finger_qpos
    stop = SPEC.gripper.finger_travel - SPEC.objects[0].half_size[0]
    assert (q.sum(-1) < 2 * stop + 0.004).all() and (q.sum(-1) > 2 * stop - 0.01).all(), q


def assert_states_equal(a: SimState, b: SimState, what: str) -> None:
    for f in dataclasses.fields(SimState):
        assert torch.equal(getattr(a, f.name), getattr(b, f.name)), f"{what} changed {f.name}"


def with_row(state: SimState, name: str, env: int, value: torch.Tensor) -> SimState:
    """A copy of `state` whose field `name` has `value` in env's row (broadcast)."""
    t = getattr(state, name).clone()
    t[env] = value.to(t.dtype)
    return dataclasses.replace(state, **{name: t})


def test_faults_report_a_world_that_leaves_only(sim) -> None:
    state = place_block(sim, sim.reset(), 0, (0.55, 0.05))
    launch = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 45.0]])  # world 1's block 1 flies up, under MAX_SPEED
    sim.set_state(with_row(state, "obj_linvel", 1, state.obj_linvel[1] + launch))
    sim.step(torch.zeros(2, 6))
    assert sim.faults().tolist() == [False, False], "fast but still in the world"
    for _ in range(4):
        sim.step(torch.zeros(2, 6))
    f = sim.faults()
    assert f.dtype == torch.bool and f.tolist() == [False, True], "5 m above the table is outside the world"
    sim.reset(torch.tensor([1]))
    assert not sim.faults().any()


def break_engine(sim, env: int) -> None:
    """Corrupt one world behind the protocol's back, as an engine blow-up would (each engine says how)."""
    sim._corrupt_world(env)


def test_a_world_the_engine_resets_or_cannot_simulate_is_a_fault(sim, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory
    sim.reset()
    break_engine(sim, 1)
    sim.step(torch.zeros(2, 6))
    assert sim.faults().tolist() == [False, True]
    sim.step(torch.zeros(2, 6))
    assert sim.faults().tolist() == [False, True], "a fault lasts until the world is reset"
    sim.reset(torch.tensor([1]))
    sim.step(torch.zeros(2, 6))
    assert not sim.faults().any(), "reset clears the fault and whatever the engine counted"


BAD_ROWS = [
    ("obj_linvel", torch.tensor([0.0, 0.0, 1e6]), "faster", "speed"),
    ("obj_angvel", torch.tensor([0.0, 400.0, 0.0]), "spinning", "speed"),
    ("arm_qvel", torch.tensor(-51.0), "faster", "speed"),
    ("obj_quat", torch.tensor([0.0, 0.0, 0.0, 0.0]), "zero norm", "bad_quat"),
    ("obj_pos", torch.tensor([0.5, 0.0, 100.0]), "outside the world", "outside_world"),
    ("obj_pos", torch.tensor([float("inf"), 0.0, 0.5]), "NaN or inf", "outside_world"),
    ("arm_qpos", torch.tensor(float("nan")), None, "nonfinite"),
    ("tcp_target_pos", torch.tensor(float("nan")), None, "nonfinite"),
    ("pid_integral", torch.tensor(float("inf")), None, "nonfinite"),
]
"""(field, a bad value of one row, set_state's message where it names the cause, the fault kind set_state_where flags)"""


def test_set_state_refuses_what_cannot_be_simulated_and_names_field_and_env(sim) -> None:
    state = sim.reset()
    for name, value, why, _ in BAD_ROWS:
        if why is None:
            continue
        with pytest.raises(ValueError, match=f"state.{name} of env 1 .*{why}"):
            sim.set_state(with_row(state, name, 1, value))
        with pytest.raises(ValueError, match=f"state.{name} of env 1 "):
            sim.set_state(with_row(state, name, 0, value).index(torch.tensor([0])), torch.tensor([1]))
    assert_states_equal(sim.get_state(), state, "a refused set_state")
    flicked = with_row(state, "obj_angvel", 1, torch.tensor([0.0, 80.0, 0.0]))  # a light mesh knocked by the arm
    sim.set_state(flicked)
    assert not sim.faults().any(), "a spin under MAX_SPIN is simulable"


def failing_engine(targets) -> None:
    raise RuntimeError("the engine failed mid-step")


def test_a_call_that_raises_changes_nothing_and_the_next_call_works(sim, monkeypatch) -> None:
    gen = torch.Generator().manual_seed(2)
    actions = [torch.rand(2, 6, generator=gen) * 2 - 1 for _ in range(3)]
    sim.step(actions[0])
    before = sim.get_state()
    sim.set_state(before)  # a restored start, so that the replay below matches bit for bit
    restored, faults = sim.get_state(), sim.faults()
    bad = before.clone()
    bad.obj_quat[1] = 0.0
    calls = [
        lambda: sim.step(torch.zeros(2, 5)),
        lambda: sim.step(torch.full((2, 6), float("nan"))),
        lambda: sim.set_state(bad),
        lambda: sim.set_state(with_row(before, "obj_linvel", 1, torch.tensor([0.0, 0.0, 1e3]))),
        lambda: sim.set_state(before, torch.tensor([0, 5])),
        lambda: sim.set_state(dataclasses.replace(before, arm_qpos=before.arm_qpos[:1])),
        lambda: sim.reset(torch.tensor([2])),
        lambda: sim.render(("side",)),
    ]
    for call in calls:
        with pytest.raises(ValueError):
            call()
        assert_states_equal(sim.get_state(), restored, "a rejected call")
        assert torch.equal(sim.faults(), faults)
    # An engine that fails mid-step keeps the controller's targets as they were.
    with monkeypatch.context() as m:
        m.setattr(sim, "_advance", failing_engine)
        with pytest.raises(RuntimeError, match="mid-step"):
            sim.step(actions[1])
    assert_states_equal(sim.get_state(), restored, "a failed engine step")
    # A policy's action that still needs grad is only data here: it must not poison later steps.
    grad_action = actions[1].clone().requires_grad_(True)
    for a in (grad_action, actions[2]):
        sim.step(a)
    after = sim.get_state()
    sim.set_state(dataclasses.replace(before, arm_qpos=before.arm_qpos.clone().requires_grad_(True)))
    for a in actions[1:]:
        sim.step(a)
    assert_states_equal(sim.get_state(), after, "replaying from the state before the rejected calls")
    sim.reset()
    sim.step(actions[0])


def test_images(backend_name: str) -> None:
    spec = dataclasses.replace(SPEC, image_size=(48, 48))
    sim = build(backend_name, spec, num_envs=1)
    state = place_block(sim, sim.reset(), 0, (0.55, 0.0))
    imgs = sim.render(("front", "wrist", "goal"))
    for name, img in imgs.items():
        assert img.shape == (1, 48, 48, 3) and img.dtype == torch.uint8, name
        assert img.float().std() > 5, f"{name} is not constant"
    assert (imgs["front"] != imgs["goal"]).any(dim=-1).float().mean() > 0.01, "the goal view hides the robot"
    # The wrist camera sees the block once the gripper hovers just above it.
    acts = scripted.waypoint_actions(spec, state.tcp_target_pos, [
        scripted.Waypoint(state.obj_pos[:, 0] + torch.tensor([0.0, 0.0, 0.12]), -1.0, 10)])
    wrist_before = sim.render(("wrist",))["wrist"].float()
    for a in acts:
        sim.step(a)
    settle(sim, 10)
    wrist = sim.render(("wrist",))["wrist"].float()
    red = (wrist[..., 0] > 150) & (wrist[..., 1] < 80) & (wrist[..., 2] < 80)
    red_before = (wrist_before[..., 0] > 150) & (wrist_before[..., 1] < 80) & (wrist_before[..., 2] < 80)
    assert red.float().mean() > 0.02 and red.float().mean() > red_before.float().mean()


def test_rendering_some_worlds_gives_their_rows_of_rendering_all(backend_name: str) -> None:
    """The goal image of the worlds that just got a goal: only those are drawn, each as in a full render."""
    sim = build(backend_name, dataclasses.replace(SPEC, image_size=(24, 24)), num_envs=3)
    sim.reset()  # each world at its own sampled placement
    full = sim.render(("front", "goal"))
    assert not torch.equal(full["goal"][0], full["goal"][2])
    some = sim.render(("front", "goal"), torch.tensor([2, 0]))
    for cam in ("front", "goal"):
        assert some[cam].shape == (2, 24, 24, 3)
        assert torch.equal(some[cam], full[cam][[2, 0]]), cam
    assert sim.render(("goal",), torch.tensor([], dtype=torch.long))["goal"].shape == (0, 24, 24, 3)
    with pytest.raises(ValueError, match="env_ids"):
        sim.render(("goal",), torch.tensor([3]))


def settled_pair(sim) -> tuple[SimState, SimState]:
    """Two different restorable states of the same worlds: a stepped one and a fresh reset."""
    gen = torch.Generator().manual_seed(4)
    for _ in range(3):
        sim.step(torch.rand(sim.num_envs, 6, generator=gen) * 2 - 1)
    sim.set_state(sim.get_state())
    stepped = sim.get_state()
    fresh = sim.reset()
    sim.set_state(stepped)
    return stepped, fresh


def test_set_state_where_writes_the_masked_rows_as_set_state_would_and_nothing_else(backend_name: str) -> None:
    sim = build(backend_name, SPEC, num_envs=3)
    here, other = settled_pair(sim)
    ids, mask = torch.tensor([0, 2]), torch.tensor([True, False, True])
    sim.set_state(other.index(ids), ids)
    want = sim.get_state()
    sim.set_state(here)
    break_engine(sim, 1)
    sim.step(torch.zeros(3, 6))
    assert sim.faults().tolist() == [False, True, False]
    broken = sim.get_state()
    sim.set_state_where(other, mask)
    got = sim.get_state()
    for f in dataclasses.fields(SimState):
        g, w, b = getattr(got, f.name), getattr(want, f.name), getattr(broken, f.name)
        assert torch.equal(g[mask], w[mask]), f"masked rows of {f.name} differ from set_state's"
        torch.testing.assert_close(g[1], b[1], rtol=0, atol=0, equal_nan=True, msg=f"unmasked row of {f.name} changed")
    assert sim.faults().tolist() == [False, True, False], "a write clears its worlds' faults only"


def test_set_state_where_with_nothing_masked_changes_no_later_step(sim) -> None:
    here, other = settled_pair(sim)
    gen = torch.Generator().manual_seed(5)
    actions = [torch.rand(2, 6, generator=gen) * 2 - 1 for _ in range(3)]
    runs = []
    for write in (False, False, True):  # the first run leaves the engine's warm start as the others find it
        sim.set_state(here)
        if write:
            sim.set_state_where(other, torch.zeros(2, dtype=torch.bool))
            assert_states_equal(sim.get_state(), runs[-1][0], "a write of no row")
        runs.append([sim.get_state()])
        for a in actions:
            sim.step(a)
        runs[-1].append(sim.get_state())
    assert_states_equal(runs[2][1], runs[1][1], "stepping after a write of no row")




def test_set_state_where_turns_a_bad_masked_row_into_a_fault_of_its_kind(sim) -> None:
    here, other = settled_pair(sim)
    both = torch.ones(2, dtype=torch.bool)
    for name, value, _, kind in BAD_ROWS:
        sim.set_state(here)
        before = sim.get_state()
        sim.set_state_where(with_row(other, name, 1, value), torch.tensor([False, True]) & ~both)
        assert not sim.faults().any(), "an unmasked bad row is never read"
        sim.set_state_where(with_row(other, name, 1, value), both)
        got, kinds = sim.get_state(), sim.fault_kinds()
        assert sim.faults().tolist() == [False, True], name
        assert kinds[kind].tolist() == [False, True], f"{name}: {kind} expected in {kinds}"
        for f in dataclasses.fields(SimState):
            g = getattr(got, f.name)
            assert torch.equal(g[1], getattr(before, f.name)[1]), f"{name}: the bad row's world changed {f.name}"
        sim.set_state_where(other, both)
        assert not sim.faults().any(), "a good write clears the fault"


def test_set_state_where_checks_types_and_shapes(sim) -> None:
    state = sim.get_state()
    faults = sim.faults()
    for mask in (torch.ones(3, dtype=torch.bool), torch.ones(2), [True, True], torch.ones(2, 1, dtype=torch.bool)):
        with pytest.raises(ValueError, match="mask"):
            sim.set_state_where(state, mask)
    with pytest.raises(ValueError, match="obj_pos"):
        sim.set_state_where(dataclasses.replace(state, obj_pos=state.obj_pos[:1]), torch.ones(2, dtype=torch.bool))
    with pytest.raises(ValueError, match="SimState"):
        sim.set_state_where({"arm_qpos": state.arm_qpos}, torch.ones(2, dtype=torch.bool))
    assert_states_equal(sim.get_state(), state, "a refused set_state_where")
    assert torch.equal(sim.faults(), faults)


def test_fault_kinds_name_why_and_add_up_to_faults(sim, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)
    kinds = sim.fault_kinds()
    assert set(FAULT_KINDS) <= set(kinds)
    assert all(v.dtype == torch.bool and v.shape == (2,) and not v.any() for v in kinds.values())
    state = place_block(sim, sim.reset(), 0, (0.55, 0.05))
    sim.set_state(with_row(state, "obj_linvel", 1, state.obj_linvel[1] + torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 45.0]])))
    for _ in range(5):
        sim.step(torch.zeros(2, 6))
    kinds = sim.fault_kinds()
    assert kinds["outside_world"].tolist() == [False, True]
    assert torch.equal(torch.stack(list(kinds.values())).any(0), sim.faults())
    break_engine(sim, 0)
    sim.step(torch.zeros(2, 6))
    kinds = sim.fault_kinds()
    assert torch.equal(torch.stack(list(kinds.values())).any(0), sim.faults())
    assert sim.faults().tolist() == [True, True]
    if type(sim).__name__ == "MujocoBackend":
        assert kinds["engine"].tolist() == [True, False], "MuJoCo warned about world 0 and reset it"
    sim.reset()
    assert not any(v.any() for v in sim.fault_kinds().values())


def test_where_values_are_not_read_a_nan_action_is_a_fault(backend_name: str, monkeypatch) -> None:
    """The CUDA rule, forced on the CPU: a NaN action row steps as zeros and reports 'bad_action'."""
    monkeypatch.setattr(base, "host_checks", lambda device: False)
    sims = [build(backend_name, SPEC, num_envs=2) for _ in range(2)]
    action = torch.tensor([[0.5, -0.2, 0.1, 0.3, 0.0, 1.0], [float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0]])
    sims[0].step(action)
    sims[1].step(torch.nan_to_num(action, nan=0.0) * torch.tensor([[1.0], [0.0]]))
    assert_states_equal(sims[0].get_state(), sims[1].get_state(), "a NaN row against a zero row")
    assert sims[0].faults().tolist() == [False, True]
    assert sims[0].fault_kinds()["bad_action"].tolist() == [False, True]
    assert not sims[1].faults().any()


MESH_SPEC = asp.scene.meshes(2, source=("domino", "cup"))


def test_mesh_scene_rests_replays_lifts_and_renders(backend_name: str) -> None:
    """A mesh scene (a one-part domino, a nine-part cup) on every backend: resting contacts, exact restores,
    a scripted pick of the standing domino, and its colour in the front image."""
    sim = build(backend_name, MESH_SPEC, num_envs=2)
    start = sim.reset()
    settle(sim, 10)
    rested = sim.get_state()
    moved = (rested.obj_pos - start.obj_pos).norm(dim=-1).max().item()
    assert moved < 0.005, f"mesh objects placed at their rest height stay put, moved {moved}"
    assert sim.contacts().obj_table.all()
    gen = torch.Generator().manual_seed(1)
    actions = [torch.rand(2, 6, generator=gen) * 2 - 1 for _ in range(4)]
    replay_twice(sim, rested, actions)
    pos = rested.obj_pos.clone()
    pos[:, 0, :2] = torch.tensor([0.55, 0.05], dtype=pos.dtype)
    pos[:, 1, :2] = torch.tensor([0.40, 0.22], dtype=pos.dtype)
    quat = torch.zeros_like(rested.obj_quat)
    quat[..., 0] = 1.0
    state = dataclasses.replace(sim.reset(), obj_pos=pos, obj_quat=quat)
    sim.set_state(state)
    acts = scripted.pick_and_lift(MESH_SPEC, state.tcp_target_pos, state.obj_pos[:, 0], lift=0.15, hold_steps=10)
    for a in acts:
        sim.step(a)
    rise = sim.get_state().obj_pos[:, 0, 2] - state.obj_pos[:, 0, 2]
    print("domino rise (m)", rise.tolist())
    assert (rise > 0.13).all(), "the domino rises with the gripper"
    assert sim.contacts().obj_gripper[:, 0].all()
    assert not sim.contacts().obj_table[:, 0].any()
    sim.set_state(state)
    img = sim.render(("goal",))["goal"].float()
    reddish = img[..., 0] - img[..., 1:].amax(-1) > 40
    assert (reddish.sum((1, 2)) >= 4).all(), "the red domino and the orange cup show in the image"
    sim.set_state(dataclasses.replace(state, obj_pos=state.obj_pos + torch.tensor([0.0, 0.0, -0.2])))
    gone = sim.render(("goal",))["goal"].float()
    assert not (gone[..., 0] - gone[..., 1:].amax(-1) > 40).any(), "and only they are reddish"
