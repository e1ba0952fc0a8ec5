"""Observation layout (paper appendix B.3), padding, and ABC relabelling from Alice's rows."""

from __future__ import annotations

import dataclasses

import torch

import asp
from asp.game.observations import (
    BOB_OBJECT_DIM,
    OBJ_POS,
    OBJ_QUAT,
    OBJECT_DIM,
    ROBOT_DIM,
    ObservationBuilder,
    add_goal_features,
)
from asp.game.rotations import quat_angle, rotation_distance
from asp.quaternions import quat_from_yaw

SPEC = asp.scene.blocks(num_objects=3)


def sensed(sim) -> tuple:
    state = sim.get_state()
    tcp, _ = sim.tcp_pose()
    return state, tcp, sim.contacts()


def test_rows_hold_the_paper_s_features() -> None:
    sim = asp.make_backend("mujoco", SPEC, num_envs=2, seed=0)
    sim.step(torch.full((2, 6), 0.3))
    state, tcp, contacts = sensed(sim)
    b = ObservationBuilder(SPEC)
    alice = b.alice(state, tcp, contacts)
    assert alice["robot"].shape == (2, ROBOT_DIM) and alice["robot"].dtype == torch.float32
    rows = alice["objects"]
    assert rows.shape == (2, 3, OBJECT_DIM)
    assert torch.allclose(rows[..., OBJ_POS], state.obj_pos.float())
    q = rows[..., OBJ_QUAT].double()
    assert (q[..., 0] >= 0).all() and rotation_distance(q, state.obj_quat).max() < 1e-5
    assert torch.allclose(rows[..., 13:16], (state.obj_pos - tcp.unsqueeze(1)).float(), atol=1e-6)
    assert torch.allclose(rows[..., 18:21], torch.full((2, 3, 3), 0.0254))
    robot = alice["robot"]
    assert torch.allclose(robot[:, :6], torch.sin(state.arm_qpos).float(), atol=1e-6)
    assert torch.allclose(robot[:, 12:15], tcp.float(), atol=1e-6)
    assert torch.allclose(robot[:, 18:20], state.finger_qpos.float(), atol=1e-6)


def test_tcp_velocity_feature_matches_the_motion() -> None:
    sim = asp.make_backend("mujoco", SPEC, num_envs=1, seed=0)
    b = ObservationBuilder(SPEC)
    act = torch.tensor([[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]])
    for _ in range(4):
        sim.step(act)
    state, tcp0, c = sensed(sim)
    vel = b.robot(state, tcp0)[:, 15:18]
    sim.step(act)
    _, tcp1, _ = sensed(sim)
    finite = (tcp1 - tcp0) / SPEC.timing.control_dt
    assert vel[0, 0] > 0.05 and torch.allclose(vel.double(), finite, atol=0.15)


def test_bob_rows_append_goal_features_and_zero_padding() -> None:
    sim = asp.make_backend("mujoco", SPEC, num_envs=2, seed=1)
    state, tcp, contacts = sensed(sim)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    state = dataclasses.replace(state, obj_mask=mask)
    b = ObservationBuilder(SPEC)
    alice = b.alice(state, tcp, contacts)
    assert (alice["objects"][0, 2] == 0).all(), "padded objects are zero rows"
    goal_pos = state.obj_pos + torch.tensor([0.1, 0.0, 0.0], dtype=state.obj_pos.dtype)
    goal_quat = quat_from_yaw(torch.full((2, 3), 0.5, dtype=torch.float64))
    bob = b.bob(alice, state, goal_pos, goal_quat, has_goal=torch.tensor([True, False]))
    rows = bob["objects"]
    assert rows.shape == (2, 3, BOB_OBJECT_DIM)
    g = rows[0, :2, OBJECT_DIM:]
    assert torch.allclose(g[:, :3], goal_pos[0, :2].float())
    assert torch.allclose(g[:, 7:10], torch.tensor([0.1, 0.0, 0.0]).expand(2, 3), atol=1e-6)
    rel = g[:, 10:14].double()
    want = rotation_distance(state.obj_quat[0, :2], goal_quat[0, :2])
    assert torch.allclose(quat_angle(rel), want, atol=1e-5)
    assert (rows[0, 2] == 0).all() and (rows[1, :, OBJECT_DIM:] == 0).all()


def test_relabelling_alice_rows_matches_bob_s_observation() -> None:
    """ABC: Bob's rows from Alice's trajectory and the goal equal what Bob would have seen."""
    sim = asp.make_backend("mujoco", SPEC, num_envs=2, seed=2)
    b = ObservationBuilder(SPEC)
    goal_pos = sim.get_state().obj_pos + 0.05
    goal_quat = quat_from_yaw(torch.full((2, 3), -0.3, dtype=torch.float64))
    traj, direct = [], []
    for t in range(3):
        sim.step(torch.full((2, 6), 0.2 * t))
        state, tcp, contacts = sensed(sim)
        alice = b.alice(state, tcp, contacts)
        traj.append(alice["objects"])
        direct.append(b.bob(alice, state, goal_pos, goal_quat, symmetric=True)["objects"])
    relabelled = add_goal_features(torch.stack(traj), None, None, goal_pos, goal_quat,
                                   mask=torch.ones(2, 3, dtype=torch.bool), symmetric=True)
    assert relabelled.shape == (3, 2, 3, BOB_OBJECT_DIM)
    assert torch.allclose(relabelled, torch.stack(direct), atol=1e-5)
