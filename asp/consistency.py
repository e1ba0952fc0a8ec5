"""Cross-backend consistency: the same scripted scenarios from one SimState on every engine, compared.

Six scenarios run side by side as the six worlds of one batch (each world its own scenario):
a TCP reach through 5 targets, the gripper closing and opening on nothing, a 10 cm push, a
grasp-and-lift, a grasp-lift-place of one block onto the other, and a grasp-and-lift of a
4 kg payload at full speed. The actions are open loop,
computed once from the shared initial state, so every backend gets exactly the same inputs.
MuJoCo is the reference. Warp runs the same MjModel (but for the fingers: MuJoCo's pid actuator there,
warp's kernel of the same law with the same damping bias), so it must follow MuJoCo step by step;
another engine (bullet) must agree on where things settle and on what the manipulation achieved, and
its TCP must follow the command as MuJoCo's does under the payload (within 5 mm at every step).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib.metadata
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from asp.backends import available_backends, make_backend
from asp.backends.base import SimState, initial_state
from asp.robot import scripted
from asp.robot.controller import TCPController
from asp.scene import SceneSpec, blocks

SCENARIOS = ("reach", "gripper", "push", "lift", "place", "payload")
SAME_MODEL = {"warp"}  # backends that simulate mujoco's own MjModel
REACH_OFFSETS = ((0.10, 0.0, 0.0), (0.10, 0.12, -0.08), (-0.08, 0.10, -0.12), (-0.10, -0.12, 0.0), (0.0, 0.0, -0.14))
REACH_STEPS = 10
GRIP_STEPS = 12
PUSH_DISTANCE, PUSH_GAP, PUSH_SPEED = 0.10, 0.014, 0.05
PARKED = ((0.30, 0.25), (0.30, -0.25))  # out-of-the-way spots for blocks a scenario does not use
PAYLOAD_MASS, PAYLOAD_LIFT = 4.0, 0.25  # kg of block 1 (the payload; only "place" also uses it, as the base), m lifted
PAYLOAD_TCP = 5e-3  # m: another engine's TCP within this of MuJoCo's at every step of the payload lift
NUMBERS = {5: "Five", 6: "Six", 7: "Seven"}
ENGINE_PACKAGES = {"mujoco": "mujoco", "warp": "mujoco-warp", "bullet": "pybullet"}


@dataclass(frozen=True)
class Plan:
    """The shared start state, the (T, N, 6) actions, and the steps where settled values are compared."""

    state: SimState
    actions: torch.Tensor
    reach_checks: tuple[int, ...]
    grip_checks: tuple[int, ...]


@dataclass(frozen=True)
class Recording:
    """Per control step (T, N, ...) of one backend: TCP, fingers, objects; plus its wall time."""

    tcp: np.ndarray
    fingers: np.ndarray
    obj_pos: np.ndarray
    obj_quat: np.ndarray
    seconds: float


@dataclass(frozen=True)
class Row:
    """One measured quantity of one scenario and backend pair, with its limit (None: for information)."""

    scenario: str
    pair: str
    quantity: str
    measured: float
    limit: float | None = None
    at_least: bool = False

    @property
    def ok(self) -> bool:
        """Within the limit (an upper bound, or a lower one when at_least)."""
        if self.limit is None:
            return True
        return self.measured >= self.limit if self.at_least else self.measured <= self.limit


def scene() -> SceneSpec:
    """The 2-block scene every scenario runs in; block 1 is the payload."""
    spec = blocks(num_objects=2)
    heavy = dataclasses.replace(spec.objects[1], mass=PAYLOAD_MASS)
    return dataclasses.replace(spec, objects=(spec.objects[0], heavy))


def _place(state: SimState, env: int, xy: list[tuple[float, float]], spec: SceneSpec) -> None:
    """Put env's blocks at the given (x, y) on the table, unrotated, in place."""
    for k, (x, y) in enumerate(xy):
        state.obj_pos[env, k] = torch.tensor([x, y, spec.table.height + spec.objects[k].half_size[2]])
        state.obj_quat[env, k] = torch.tensor([1.0, 0.0, 0.0, 0.0])


def plan(spec: SceneSpec) -> Plan:
    """The scenarios' start state (one world each) and open-loop actions."""
    state = initial_state(TCPController(spec), np.random.default_rng(0), len(SCENARIOS))
    state = dataclasses.replace(state, obj_pos=state.obj_pos.clone(), obj_quat=state.obj_quat.clone())
    block0 = {"push": (0.52, -0.05), "lift": (0.55, -0.06), "place": (0.48, -0.06)}
    block1 = {"place": (0.62, 0.10), "payload": (0.55, -0.06)}
    for env, name in enumerate(SCENARIOS):
        xy = [block0.get(name, PARKED[0]), block1.get(name, PARKED[1])]
        _place(state, env, xy, spec)
    start = state.tcp_target_pos.float()
    h = spec.objects[0].half_size[2]

    def one(env: int) -> tuple[torch.Tensor, torch.Tensor]:
        return start[env : env + 1], state.obj_pos[env : env + 1].float()

    tcp, _ = one(0)
    reach = scripted.waypoint_actions(spec, tcp, [
        scripted.Waypoint(tcp + torch.tensor([off]), -1.0, REACH_STEPS) for off in REACH_OFFSETS])
    tcp, _ = one(1)
    grip = scripted.waypoint_actions(spec, tcp, [
        scripted.Waypoint(tcp, 1.0, GRIP_STEPS), scripted.Waypoint(tcp, -1.0, GRIP_STEPS)])
    tcp, obj = one(2)
    push = scripted.push(spec, tcp, obj[:, 0], torch.tensor([[0.0, 1.0, 0.0]]), PUSH_DISTANCE, gap=PUSH_GAP,
                         speed=PUSH_SPEED, hold_steps=10)
    tcp, obj = one(3)
    lift = scripted.pick_and_lift(spec, tcp, obj[:, 0], lift=0.15, hold_steps=10)
    tcp, obj = one(4)
    p0, p1 = obj[:, 0], obj[:, 1]
    up = torch.tensor([[0.0, 0.0, 0.15]])
    drop = p1 + torch.tensor([[0.0, 0.0, 2 * h + 0.004]])
    place = scripted.waypoint_actions(spec, tcp, [
        scripted.Waypoint(p0 + torch.tensor([[0.0, 0.0, 0.1]]), -1.0, 12),
        scripted.Waypoint(p0, -1.0, 12, 0.5), scripted.Waypoint(p0, 1.0, 12),
        scripted.Waypoint(p0 + up, 1.0, 12, 0.5), scripted.Waypoint(p1 + up, 1.0, 15, 0.5),
        scripted.Waypoint(drop, 1.0, 14, 0.5), scripted.Waypoint(drop, -1.0, 10),
        scripted.Waypoint(drop + torch.tensor([[0.0, 0.0, 0.1]]), -1.0, 10),
    ])
    tcp, obj = one(5)
    held = obj[:, 1]
    payload = scripted.waypoint_actions(spec, tcp, [
        scripted.Waypoint(held + torch.tensor([[0.0, 0.0, 0.1]]), -1.0, 12), scripted.Waypoint(held, -1.0, 12, 0.5),
        scripted.Waypoint(held, 1.0, 12), scripted.Waypoint(held + torch.tensor([[0.0, 0.0, PAYLOAD_LIFT]]), 1.0, 18),
    ])
    per_env = [reach, grip, push, lift, place, payload]
    steps = max(len(a) for a in per_env)
    actions = torch.zeros(steps, len(SCENARIOS), 6)
    for env, acts in enumerate(per_env):
        actions[: len(acts), env] = torch.cat(acts)
    reach_checks = tuple(REACH_STEPS * (i + 1) - 1 for i in range(len(REACH_OFFSETS)))
    return Plan(state, actions, reach_checks, (GRIP_STEPS - 1, 2 * GRIP_STEPS - 1))


def record(name: str, spec: SceneSpec, p: Plan, device: str = "cpu") -> Recording:
    """Run the plan on one backend and keep TCP, fingers and objects at every control step."""
    t0 = time.perf_counter()
    sim = make_backend(name, spec, num_envs=p.state.num_envs, device=device, seed=0)
    sim.set_state(p.state.to(sim.device))
    tcp, fingers, pos, quat = [], [], [], []
    for a in p.actions:
        sim.step(a.to(sim.device))
        s = sim.get_state()
        tcp.append(sim.tcp_pose()[0].double().cpu().numpy())
        fingers.append(s.finger_qpos.double().cpu().numpy())
        pos.append(s.obj_pos.double().cpu().numpy())
        quat.append(s.obj_quat.double().cpu().numpy())
    if hasattr(sim, "close"):
        sim.close()
    return Recording(np.stack(tcp), np.stack(fingers), np.stack(pos), np.stack(quat), time.perf_counter() - t0)


def yaw(quat: np.ndarray) -> np.ndarray:
    """Yaw (rotation about world z) of (..., 4) w, x, y, z quaternions."""
    w, x, y, z = np.moveaxis(quat, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def cube_yaw_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|yaw a - yaw b| modulo a quarter turn: a cube's faces are alike."""
    d = np.remainder(a - b + math.pi / 4, math.pi / 2) - math.pi / 4
    return np.abs(d)


def compare(ref: Recording, other: Recording, name: str, p: Plan, spec: SceneSpec) -> list[Row]:
    """The rows of one pair (mujoco vs `name`): per-step agreement for warp, outcomes for any engine."""
    pair = f"mujoco-{name}"
    env = {s: i for i, s in enumerate(SCENARIOS)}
    h = spec.objects[0].half_size[2]
    rows = []
    strict = 1e-3 if name in SAME_MODEL else None
    for s, e in env.items():
        tcp = np.linalg.norm(ref.tcp[:, e] - other.tcp[:, e], axis=-1).max()
        obj = np.linalg.norm(ref.obj_pos[:, e] - other.obj_pos[:, e], axis=-1).max()
        tcp_limit = PAYLOAD_TCP if strict is None and s == "payload" else strict
        rows.append(Row(s, pair, "TCP diff, every step (m)", float(tcp), tcp_limit))
        rows.append(Row(s, pair, "object diff, every step (m)", float(obj), strict))
    r = np.linalg.norm(ref.tcp[list(p.reach_checks), env["reach"]] - other.tcp[list(p.reach_checks), env["reach"]],
                       axis=-1)
    rows.append(Row("reach", pair, "TCP diff, settled at each target (m)", float(r.max()), 5e-3))
    g = np.abs(ref.fingers[list(p.grip_checks), env["gripper"]] - other.fingers[list(p.grip_checks), env["gripper"]])
    rows.append(Row("gripper", pair, "finger diff, settled closed/open (m)", float(g.max()), 2e-3))
    e = env["push"]
    start = p.state.obj_pos[e, 0].double().numpy()
    rows.append(Row("push", pair, "final block position diff (m)",
                    float(np.linalg.norm(ref.obj_pos[-1, e, 0] - other.obj_pos[-1, e, 0])), 0.02))
    rows.append(Row("push", pair, "final block yaw diff (rad)",
                    float(cube_yaw_diff(yaw(ref.obj_quat[-1, e, 0]), yaw(other.obj_quat[-1, e, 0]))), 0.2))
    pushed = min(np.linalg.norm(rec.obj_pos[-1, e, 0, :2] - start[:2]) for rec in (ref, other))
    rows.append(Row("push", pair, "block pushed, smaller of the two (m)", float(pushed), 0.05, at_least=True))
    e = env["lift"]
    rise = min(rec.obj_pos[-1, e, 0, 2] - p.state.obj_pos[e, 0, 2].item() for rec in (ref, other))
    rows.append(Row("lift", pair, "block rise, smaller of the two (m)", float(rise), 0.10, at_least=True))
    e = env["place"]
    dz = max(abs(rec.obj_pos[-1, e, 0, 2] - rec.obj_pos[-1, e, 1, 2] - 2 * h) for rec in (ref, other))
    dxy = max(np.linalg.norm(rec.obj_pos[-1, e, 0, :2] - rec.obj_pos[-1, e, 1, :2]) for rec in (ref, other))
    rows.append(Row("place", pair, "placed block height error on the lower one, larger of the two (m)",
                    float(dz), 0.01))
    rows.append(Row("place", pair, "placed block off-centre, larger of the two (m)", float(dxy), h))
    e = env["payload"]
    rise = min(rec.obj_pos[-1, e, 1, 2] - p.state.obj_pos[e, 1, 2].item() for rec in (ref, other))
    rows.append(Row("payload", pair, "payload rise, smaller of the two (m)", float(rise), PAYLOAD_LIFT - 0.02,
                    at_least=True))
    return rows


def run_consistency(backends: list[str], out: Path | None = None, device: str = "cpu") -> list[Row]:
    """Record every backend (mujoco is the reference), compare each with mujoco, optionally write `out`."""
    if "mujoco" not in backends:
        raise ValueError(f"the consistency suite compares against mujoco; got backends {backends}")
    missing = [b for b in backends if b not in available_backends()]
    if missing:
        raise ValueError(f"backends {missing} are not installed here; available: {available_backends()}")
    spec = scene()
    p = plan(spec)
    recs = {b: record(b, spec, p, device) for b in backends}
    rows = [row for b in backends if b != "mujoco" for row in compare(recs["mujoco"], recs[b], b, p, spec)]
    if out is not None:
        write_report(out, rows, backends, {b: r.seconds for b, r in recs.items()}, p)
    return rows


def format_table(rows: list[Row]) -> str:
    """Markdown table of the rows."""
    lines = ["| scenario | pair | quantity | measured | limit | ok |", "|---|---|---|---|---|---|"]
    for r in rows:
        limit = "" if r.limit is None else ("≥ " if r.at_least else "≤ ") + f"{r.limit:.3g}"
        ok = "" if r.limit is None else ("yes" if r.ok else "**NO**")
        lines.append(f"| {r.scenario} | {r.pair} | {r.quantity} | {r.measured:.3g} | {limit} | {ok} |")
    return "\n".join(lines)


def _version(pkg: str) -> str:
    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return "?"


def write_report(out: Path, rows: list[Row], backends: list[str], seconds: dict[str, float], p: Plan) -> None:
    """docs/consistency.md: the command, the date, the machine, and the table."""
    versions = ", ".join(f"{ENGINE_PACKAGES.get(b, b)} {_version(ENGINE_PACKAGES.get(b, b))}" for b in backends)
    times = ", ".join(f"{b} {s:.1f} s" for b, s in seconds.items())
    text = "\n".join([
        "# Cross-backend consistency",
        "",
        "Generated by `asp consistency --backends " + ",".join(backends) + "` (asp.consistency.main) on "
        + datetime.date.today().isoformat() + f" ({platform.machine()}, {os.cpu_count()} CPUs, {versions}).",
        "",
        f"{NUMBERS[len(SCENARIOS)]} scripted scenarios ({', '.join(SCENARIOS)}) run as the"
        f" {NUMBERS[len(SCENARIOS)].lower()} worlds of one batch, from one",
        f"SimState set on every backend, {p.actions.shape[0]} control steps of the same open-loop actions.",
        "MuJoCo is the reference; warp simulates the same MjModel and must follow it at every step; bullet",
        "is another engine and must agree on settled poses and on what each manipulation achieved, and",
        f"follow MuJoCo's TCP within {PAYLOAD_TCP * 1e3:g} mm at every step while it lifts a {PAYLOAD_MASS:g} kg"
        f" payload {PAYLOAD_LIFT * 100:g} cm at full speed.",
        f"Wall time per backend (building, stepping, reading back): {times}.",
        "",
        format_table(rows),
        "",
    ])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


def main(argv: list[str] | None = None) -> int:
    """`asp consistency --backends mujoco,warp,bullet`: print the table, write the report; 1 if a limit fails."""
    parser = argparse.ArgumentParser(prog="asp consistency", description=__doc__.splitlines()[0])
    parser.add_argument("--backends", default="mujoco,warp,bullet", help="comma-separated, mujoco first")
    parser.add_argument("--out", type=Path, default=Path("docs/consistency.md"), help="report to write")
    parser.add_argument("--device", default="cpu", help="torch device of the backends (warp: cpu or cuda)")
    args = parser.parse_args(argv)
    rows = run_consistency([b.strip() for b in args.backends.split(",") if b.strip()], args.out, args.device)
    print(format_table(rows))
    return 0 if all(r.ok for r in rows) else 1
