"""`asp bench`: control steps/s of a backend, the engine's own rate beside it, and camera throughput."""

from __future__ import annotations

import platform
import subprocess
import time
from dataclasses import dataclass

import mujoco
import torch

from asp.backends import make_backend
from asp.scene import blocks


@dataclass(frozen=True)
class BenchConfig:
    """Measure a backend's stepping and rendering speed at one or more batch sizes."""

    backend: str = "mujoco"
    """engine: mujoco, warp or bullet"""
    num_envs: str = "16"
    """comma-separated batch sizes, e.g. 1024,4096,16384"""
    num_objects: int = 2
    """blocks in the scene"""
    steps: int = 50
    """timed control steps per batch size (after warm-up)"""
    device: str = "auto"
    """torch device: auto = cuda for warp when a GPU is present, else cpu"""
    raw: bool = True
    """also time the engine alone on the same model (warp: mujoco_warp.step in a CUDA graph; mujoco: mj_step)"""
    cameras: str = ""
    """comma-separated cameras to time (e.g. front,wrist,goal); empty skips rendering"""
    image_sizes: str = "64"
    """comma-separated square resolutions for the camera benchmark"""
    render_envs: int = 0
    """batch size for the camera benchmark (0: the largest of num_envs)"""
    render_steps: int = 10
    """timed render calls per resolution"""
    threads: str = ""
    """mujoco only: comma-separated worker-thread counts to compare (empty: all cores)"""


def machine() -> str:
    """The card and core count, for the benchmark record."""
    import os

    cpu = f"{os.cpu_count()} cores"
    if torch.cuda.is_available():
        return f"{torch.cuda.get_device_name()} + {cpu}"
    return f"{platform.processor() or platform.machine()}, {cpu}, no GPU"


def commit() -> str:
    """The git commit benchmarked (or 'unknown' outside a checkout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _resolve_device(cfg: BenchConfig) -> str:
    if cfg.device != "auto":
        return cfg.device
    return "cuda" if cfg.backend == "warp" and torch.cuda.is_available() else "cpu"


def random_actions(num_envs: int, steps: int, device: torch.device, seed: int = 0) -> torch.Tensor:
    """(steps, N, 6) binned random actions, as a policy's 11-bin heads emit them."""
    g = torch.Generator().manual_seed(seed)
    bins = torch.randint(0, 11, (steps, num_envs, 6), generator=g)
    return (bins.float() / 5.0 - 1.0).to(device)


def time_steps(sim: object, steps: int, device: torch.device) -> float:
    """Seconds per control step of `sim.step` with random actions, after two warm-up steps."""
    actions = random_actions(sim.num_envs, steps + 2, device)
    sim.step(actions[0])
    sim.step(actions[1])
    _sync(device)
    t0 = time.perf_counter()
    for a in actions[2:]:
        sim.step(a)
    _sync(device)
    return (time.perf_counter() - t0) / steps


def raw_mujoco_rate(sim: object, steps: int) -> float:
    """Physics steps/s of bare mj_step on one core, no asp code around it, from world 0's current state."""
    src = sim.datas[0]
    d = mujoco.MjData(sim.model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = src.qpos, src.qvel, src.ctrl
    mujoco.mj_forward(sim.model, d)
    n = steps * sim.spec.timing.substeps
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(sim.model, d)
    return n / (time.perf_counter() - t0)


def raw_warp_rate(sim: object, steps: int) -> float:
    """Physics steps/s of mujoco_warp.step alone, from the same model and world states as `sim`, in one graph."""
    import mujoco_warp as mjw
    import warp as wp

    substeps = sim.spec.timing.substeps
    with wp.ScopedDevice(sim.wp_device):
        d = mjw.put_data(sim.mjm, mujoco.MjData(sim.mjm), nworld=sim.num_envs, nconmax=sim.nconmax, njmax=sim.njmax)
        for name in ("qpos", "qvel", "ctrl"):
            wp.copy(getattr(d, name), getattr(sim.d, name))
        mjw.forward(sim.m, d)
        mjw.step(sim.m, d)
        graph = None
        if sim.wp_device != "cpu":
            with wp.ScopedCapture() as cap:
                for _ in range(substeps):
                    mjw.step(sim.m, d)
            graph = cap.graph
        launch = (lambda: wp.capture_launch(graph)) if graph else (lambda: [mjw.step(sim.m, d) for _ in range(substeps)])
        launch()
        wp.synchronize()
        t0 = time.perf_counter()
        for _ in range(steps):
            launch()
        wp.synchronize()
        return steps * substeps * sim.num_envs / (time.perf_counter() - t0)


def bench_steps(cfg: BenchConfig) -> list[dict[str, float | int | str]]:
    """One row per batch size (and thread count): control steps/s, physics steps/s, the engine-alone rate."""
    device = _resolve_device(cfg)
    spec = blocks(cfg.num_objects)
    threads = [int(x) for x in cfg.threads.split(",") if x] if cfg.backend == "mujoco" else []
    rows = []
    for n in [int(x) for x in cfg.num_envs.split(",") if x]:
        for t in threads or [0]:
            kwargs = {"num_threads": t} if t else {}
            sim = make_backend(cfg.backend, spec, num_envs=n, device=device, **kwargs)
            dt = time_steps(sim, cfg.steps, sim.device)
            row: dict[str, float | int | str] = {"backend": cfg.backend, "num_envs": n, "device": str(sim.device)}
            if cfg.backend == "mujoco":
                row["threads"] = sim.num_threads
            row.update({"ms_per_step": dt * 1e3, "control_steps_per_s": n / dt,
                        "physics_steps_per_s": n * spec.timing.substeps / dt})
            if cfg.raw and cfg.backend == "warp":
                raw = raw_warp_rate(sim, cfg.steps)
                row["raw_physics_steps_per_s"] = raw
                row["ratio_to_raw"] = row["physics_steps_per_s"] / raw
            elif cfg.raw and cfg.backend == "mujoco":
                raw = raw_mujoco_rate(sim, cfg.steps) * sim.num_threads
                row["raw_mj_step_per_s_x_threads"] = raw
                row["ratio_to_raw"] = row["physics_steps_per_s"] / raw
            rows.append(row)
            del sim
    return rows


def bench_cameras(cfg: BenchConfig) -> list[dict[str, float | int | str]]:
    """One row per resolution: env-frames/s (all requested cameras of one env = one env-frame), step included."""
    cams = tuple(c for c in cfg.cameras.split(",") if c)
    if not cams:
        return []
    device = _resolve_device(cfg)
    n = cfg.render_envs or max(int(x) for x in cfg.num_envs.split(",") if x)
    rows = []
    for size in [int(x) for x in cfg.image_sizes.split(",") if x]:
        spec = blocks(cfg.num_objects, image_size=(size, size))
        sim = make_backend(cfg.backend, spec, num_envs=n, device=device)
        actions = random_actions(n, cfg.render_steps + 1, sim.device)
        sim.step(actions[0])
        sim.render(cams)
        _sync(sim.device)
        t0 = time.perf_counter()
        for a in actions[1:]:
            sim.step(a)
            sim.render(cams)
        _sync(sim.device)
        dt = (time.perf_counter() - t0) / cfg.render_steps
        rows.append({"backend": cfg.backend, "num_envs": n, "resolution": f"{size}x{size}",
                     "cameras": ",".join(cams), "env_frames_per_s": n / dt,
                     "images_per_s": n * len(cams) / dt})
        del sim
    return rows


def format_rows(rows: list[dict[str, float | int | str]]) -> str:
    """A markdown table of benchmark rows."""
    if not rows:
        return ""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    fmt = lambda v: f"{v:,.3g}" if isinstance(v, float) and abs(v) < 10 else (f"{v:,.0f}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def run(cfg: BenchConfig) -> str:
    """Run the benchmark and return its markdown report (machine, commit, date, tables)."""
    header = f"{time.strftime('%Y-%m-%d')} · {machine()} · commit {commit()} · torch {torch.__version__}"
    parts = [header, format_rows(bench_steps(cfg)), format_rows(bench_cameras(cfg))]
    return "\n\n".join(p for p in parts if p)
