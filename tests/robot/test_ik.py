"""The closed-form IK: exact round trips, nearest branch, limits, singular and unreachable poses."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

import asp.scene
from asp.robot.controller import ControlTargets, TCPController
from asp.robot.ik import (
    ClosedFormIK,
    URGeometry,
    _nearest,
    home_qpos,
    solve_arrays,
    solve_compiled,
    yaw_pitch_rotation,
)
from asp.robot.kinematics import ArmKinematics, rotation_error, tcp_rotation, tcp_rotation_arrays

SPEC = asp.scene.blocks(num_objects=1)
KIN = ArmKinematics(SPEC.arm, SPEC.gripper)
IK = ClosedFormIK(SPEC.arm, SPEC.gripper)
GEOM = IK.geometry
LOW = torch.tensor(SPEC.arm.joint_low, dtype=torch.float64)
HIGH = torch.tensor(SPEC.arm.joint_high, dtype=torch.float64)
F64 = torch.float64


def random_joints(n: int, seed: int, margin: float = 0.0, away: float = 1e-3) -> torch.Tensor:
    """Joint angles uniform inside the limits, |sin q5| > away (wrist) and |sin q3| > away (elbow)."""
    gen = torch.Generator().manual_seed(seed)
    q = LOW + margin + (HIGH - LOW - 2 * margin) * torch.rand(4 * n, 6, dtype=F64, generator=gen)
    return q[(q[:, 4].sin().abs() > away) & (q[:, 2].sin().abs() > away)][:n]


def solve_all_paths(pos: torch.Tensor, rot: torch.Tensor, prev: torch.Tensor) -> dict[str, torch.Tensor]:
    """The same problem through the compiled, numpy and torch paths."""
    return {
        "compiled": torch.from_numpy(solve_compiled(GEOM, pos.numpy(), rot.numpy(), prev.numpy())),
        "numpy": torch.from_numpy(solve_arrays(np, GEOM, pos.numpy(), rot.numpy(), prev.numpy())),
        "torch": solve_arrays(torch, GEOM, pos, rot, prev),
    }


def pose_error(q: torch.Tensor, pos: torch.Tensor, rot: torch.Tensor) -> tuple[float, float]:
    """Largest TCP position (m) and rotation (rad) error of FK(q) against the pose."""
    p, r = KIN.tcp(q)
    return (p - pos).norm(dim=-1).max().item(), rotation_error(rot, r).norm(dim=-1).max().item()


@pytest.mark.parametrize("path", ["compiled", "numpy", "torch"])
def test_round_trip_random_reachable_poses(path: str) -> None:
    """FK(IK(FK(q))) is the pose FK(q) to 1e-9 m and 1e-9 rad, from any previous targets."""
    q = random_joints(500, seed=0)
    pos, rot = KIN.tcp(q)
    prev = random_joints(500, seed=1)
    out = solve_all_paths(pos, rot, prev)[path]
    assert torch.isfinite(out).all()
    assert ((out >= LOW) & (out <= HIGH)).all()
    pos_err, rot_err = pose_error(out, pos, rot)
    assert pos_err < 1e-9 and rot_err < 1e-9


def test_paths_agree() -> None:
    """The compiled loop, numpy and torch give the same joints (to rounding)."""
    q = random_joints(300, seed=2)
    pos, rot = KIN.tcp(q)
    out = solve_all_paths(pos, rot, q + 0.1)
    assert (out["compiled"] - out["numpy"]).abs().max() < 1e-9
    assert (out["compiled"] - out["torch"]).abs().max() < 1e-9


def test_nearest_branch_recovers_the_joints_it_came_from() -> None:
    """From slightly moved previous targets the branch chosen is never farther than the true joints."""
    q = random_joints(500, seed=3, margin=0.2, away=0.1)
    pos, rot = KIN.tcp(q)
    prev = q + 0.02 * torch.randn(q.shape, dtype=F64, generator=torch.Generator().manual_seed(4))
    out = IK(pos, rot, prev)
    assert (((out - prev) ** 2).sum(-1) <= ((q - prev) ** 2).sum(-1) + 1e-12).all()
    assert (out - q).abs().max(-1).values.lt(1e-6).float().mean() > 0.98


def test_angles_take_the_representative_nearest_prev() -> None:
    """Shifting the previous targets by 2*pi shifts the answer too, where the limits allow."""
    q = torch.tensor([[-0.3, -1.2, 1.6, 1.9, -1.5, 0.4]], dtype=F64)
    pos, rot = KIN.tcp(q)
    shift = torch.tensor([[2 * math.pi, 0.0, 0.0, -2 * math.pi, 2 * math.pi, -2 * math.pi]], dtype=F64)
    for path, out in solve_all_paths(pos, rot, q + shift).items():
        assert (out - q - shift).abs().max() < 1e-9, path


def test_wrap_moves_back_inside_the_limits() -> None:
    """The representative nearest prev is moved by 2*pi when it falls outside the limits."""
    lo, hi = -2 * math.pi, 2 * math.pi
    assert _nearest(1.0, 2 * math.pi - 0.05, lo, hi) == pytest.approx(1.0)
    assert _nearest(-1.0, 4.0, lo, hi) == pytest.approx(2 * math.pi - 1.0)
    assert _nearest(2.5, -2.5, -math.pi, math.pi) == pytest.approx(2.5)
    q = random_joints(200, seed=7)
    pos, rot = KIN.tcp(q)
    prev = LOW + (HIGH - LOW) * torch.rand(q.shape, dtype=F64, generator=torch.Generator().manual_seed(8))
    for path, out in solve_all_paths(pos, rot, prev).items():
        assert ((out >= LOW) & (out <= HIGH)).all(), path


@pytest.mark.parametrize("q6_prev", [0.65, -0.9, 2.5])
def test_wrist_singularity_keeps_q6_or_the_elbow(q6_prev: float) -> None:
    """With sin(q5) = 0 the pose stays exact, either q6 or q2 + q3 + q4 keeps its previous value."""
    q = torch.tensor([[0.2, -1.1, 1.4, -1.8, 0.0, 0.7]], dtype=F64)
    pos, rot = KIN.tcp(q)
    prev = q.clone()
    prev[0, 5] = q6_prev
    for path, out in solve_all_paths(pos, rot, prev).items():
        assert torch.isfinite(out).all(), path
        assert max(pose_error(out, pos, rot)) < 1e-9, path
        kept_q6 = abs(out[0, 5].item() - q6_prev) < 1e-12
        kept_elbow = abs(out[0, 1:4].sum().item() - prev[0, 1:4].sum().item()) < 1e-12
        assert kept_q6 or kept_elbow, path
        assert ((out - prev) ** 2).sum() <= ((q - prev) ** 2).sum() + 1e-12, path


def test_unreachable_poses_stay_finite_and_nearby() -> None:
    """Out of reach, on the base axis or NaN: finite joints; out of reach means the arm stretched towards it."""
    rot = tcp_rotation(torch.zeros(4, dtype=F64), torch.zeros(4, dtype=F64))
    base = torch.tensor(SPEC.arm.base_pos, dtype=F64)
    pos = torch.stack(
        [
            base + torch.tensor([3.0, 0.5, 0.3], dtype=F64),
            base + torch.tensor([0.0, 0.0, 0.4], dtype=F64),
            base + torch.tensor([0.0, 0.0, -0.5], dtype=F64),
            torch.full((3,), float("nan"), dtype=F64),
        ]
    )
    prev = torch.tensor(SPEC.arm.seed_qpos, dtype=F64).repeat(4, 1)
    for path, out in solve_all_paths(pos, rot, prev).items():
        assert torch.isfinite(out).all(), path
        assert (out[3] == prev[3]).all(), path
        assert 0 < out[0, 2].item() < 1e-5, path


def control_steps(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joints solved from home at random workspace targets (some out of reach), and targets one step on."""
    ctl = TCPController(SPEC)
    gen = torch.Generator().manual_seed(seed)
    low, high = ctl.low.double(), ctl.high.double()
    pos = low + (high - low) * torch.rand(n, 3, dtype=F64, generator=gen)
    yaw_pitch = (torch.rand(n, 2, dtype=F64, generator=gen) * 2 - 1) * torch.tensor([math.pi, 0.8], dtype=F64)
    start = IK(pos, tcp_rotation(yaw_pitch[:, 0], yaw_pitch[:, 1]), ctl.home_q.double().repeat(n, 1))
    step = (torch.rand(n, 5, dtype=F64, generator=gen) * 2 - 1) * torch.tensor([0.04, 0.04, 0.04, 0.25, 0.15])
    pos2, yp2 = pos + step[:, :3], yaw_pitch + step[:, 3:]
    return pos2, tcp_rotation(yp2[:, 0], yp2[:, 1]), start


def test_stretched_arm_keeps_its_elbow_side() -> None:
    """Stretched out of reach and brought back, the arm bends its elbow the way it was bent before."""
    pos, rot, start = control_steps(2048, seed=9)
    stretched = start[:, 2].abs() < 1e-5
    assert stretched.sum() > 20
    for path, out in solve_all_paths(pos[stretched], rot[stretched], start[stretched]).items():
        assert (out[:, 2] > 0).all(), path


def test_agrees_with_dls_where_it_converges() -> None:
    """One control step from a regular solved pose: the closed form and converged DLS agree to 1e-6 rad.

    From a stretched elbow (a singularity) the DLS may bend it either way; the closed form keeps its side.
    """
    pos2, rot2, start = control_steps(1024, seed=5)
    regular = (start[:, 2].sin().abs() > 1e-3) & (start[:, 4].sin().abs() > 1e-3)
    pos2, rot2, start = pos2[regular], rot2[regular], start[regular]
    dls = KIN.dls_ik(pos2, rot2, start, iterations=12, damping=1e-3)
    closed = IK(pos2, rot2, start)
    p, r = KIN.tcp(dls)
    converged = ((p - pos2).norm(dim=-1) < 1e-9) & (rotation_error(rot2, r).norm(dim=-1) < 1e-9)
    assert converged.float().mean() > 0.8
    assert (closed - dls)[converged].abs().max() < 1e-6


def test_tcp_rotation_compiled_and_numpy_match_torch() -> None:
    """The controller's compiled and numpy paths build the same rotation as tcp_rotation."""
    yaw, pitch = torch.tensor([0.3, -2.9], dtype=F64), torch.tensor([-0.7, 0.2], dtype=F64)
    ref = tcp_rotation(yaw, pitch)
    assert (torch.from_numpy(tcp_rotation_arrays(np, yaw.numpy(), pitch.numpy())) - ref).abs().max() < 1e-15
    assert (tcp_rotation_arrays(torch, yaw, pitch) - ref).abs().max() < 1e-15
    for i in range(2):
        got = np.empty((3, 3))
        yaw_pitch_rotation(yaw[i].item(), pitch[i].item(), got)
        got = torch.from_numpy(got)
        assert (got - ref[i]).abs().max() < 1e-15


def test_controller_same_targets_at_any_batch_size() -> None:
    """The compiled CPU step and the torch step (a GPU's, run here on the CPU) give one controller, and a world's
    targets do not depend on the batch it is stepped in."""
    ctl = TCPController(SPEC)
    gen = torch.Generator().manual_seed(6)
    n = 300
    prev = ctl.home(n)
    for _ in range(5):
        action = torch.rand(n, 6, generator=gen) * 2 - 1
        batch = ctl.apply(action, prev)
        tensors = ctl._apply_tensors(action, prev)
        for f in dataclasses.fields(batch):
            assert (getattr(batch, f.name) - getattr(tensors, f.name)).abs().max() < 1e-5
        for size in (1, 30):
            parts = [ctl.apply(action[i : i + size], rows(prev, i, size)).arm_target for i in range(0, n, size)]
            assert torch.equal(torch.cat(parts), batch.arm_target)
        prev = batch


def rows(targets: ControlTargets, start: int, size: int) -> ControlTargets:
    """The targets of worlds start .. start + size - 1 alone."""
    return ControlTargets(*(getattr(targets, f.name)[start : start + size] for f in dataclasses.fields(targets)))


def test_home_pose_is_exact() -> None:
    """The home joints put the TCP at the home position pointing down."""
    ctl = TCPController(SPEC)
    rot = tcp_rotation(torch.zeros(1, dtype=F64), torch.zeros(1, dtype=F64))
    pos = torch.tensor([ctl.home_pos], dtype=F64)
    q = home_qpos(SPEC.arm, SPEC.gripper, ctl.home_pos).unsqueeze(0)
    assert max(pose_error(q, pos, rot)) < 1e-9


def test_refuses_a_non_ur_table() -> None:
    """The analytic solution holds for the UR DH layout only."""
    arm = asp.scene.ArmSpec(a=(0.1, -0.4784, -0.36, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="UR-class"):
        URGeometry.of(arm, SPEC.gripper)

