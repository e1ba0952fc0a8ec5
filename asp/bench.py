"""`asp bench`: control steps/s of a backend, the engine's own rate beside it, camera throughput, and
(--selfplay) the backend alone, the game on it and full training on the same worlds, phase by phase."""

from __future__ import annotations

import dataclasses
import platform
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from asp.actions import bins_to_actions, random_bins
from asp.backends import Backend, make_backend, resolve_device
from asp.scene import SceneSpec, blocks, meshes


@dataclass(frozen=True)
class BenchConfig:
    """Measure a backend's stepping and rendering speed at one or more batch sizes."""

    backend: str = "mujoco"
    """engine: mujoco, warp or bullet"""
    num_envs: str = "16"
    """comma-separated batch sizes, e.g. 1024,4096,16384"""
    num_objects: int = 2
    """objects in the scene"""
    objects: str = "blocks"
    """blocks, or meshes (pybullet_data's random objects as in `asp train --objects meshes`, seed 0)"""
    steps: int = 50
    """timed control steps per batch size (after warm-up)"""
    device: str = "auto"
    """torch device: auto = cuda for warp when a GPU is present, else cpu"""
    torch_threads: int = 1
    """torch intra-op threads on a CPU device (0: torch's default); the engines step on threads of their own"""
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
    selfplay: bool = False
    """instead: the backend alone, the game with random players and full training on the same worlds
    (the --preset's settings; --steps control steps each, --steps per rollout in training), per phase"""
    preset: str = "blocks1"
    """--selfplay: the training preset whose settings (network, PPO, turns) are timed"""
    updates: int = 2
    """--selfplay: timed rollouts with their update (after --warmup-updates untimed ones)"""
    warmup_updates: int = 1
    """--selfplay: untimed rollouts and updates first (with --cuda-graphs, the ones that capture the common shapes)"""
    vision: bool = False
    """--selfplay: the hybrid policy (asp train --vision): front and wrist rendered every step, the goal image per
    new goal, the IMPALA CNN in both roles' networks"""
    vision_size: int = 64
    """--selfplay --vision: square image resolution of the cameras (asp train --image-size N N)"""
    vision_checkpoint_images: int = 0
    """--selfplay --vision: the update encodes images in chunks of this many, keeping no activations
    (--network.vision.checkpoint-images; 0: off)"""
    vision_bf16: bool = False
    """--selfplay --vision: the CNN under bfloat16 autocast (--network.vision.mixed-precision)"""
    vision_compile: bool = False
    """--selfplay --vision: the CNN under torch.compile (--network.vision.compile; compiled in the untimed warm-up
    rollout and update)"""
    vision_epochs: int = 0
    """--selfplay --vision: the epochs of an update in which the CNN trains (--ppo.vision-epochs; 0: all)"""
    vision_channels: str = ""
    """--selfplay --vision: comma-separated channels of the IMPALA stages (--network.vision.channels; empty: the
    preset's 16,32,32), to time a smaller encoder"""
    async_update: bool = False
    """--selfplay: training with each update beside the next rollout's collection (asp train --async-update); the
    phases are then the collecting thread's, and update is its wait for the update"""
    cuda_graphs: bool = False
    """--selfplay: training with the Adam steps replayed as CUDA graphs (asp train --ppo.cuda-graphs)"""


def machine() -> str:
    """The card and core count, for the benchmark record."""
    import os

    cpu = f"{os.cpu_count()} cores"
    if torch.cuda.is_available():
        return f"{torch.cuda.get_device_name()} + {cpu}"
    return f"{platform.processor() or platform.machine()}, {cpu}, no GPU"


def commit() -> str:
    """The git commit benchmarked, "-dirty" when the tracked files differ from it (a copied tree over an older .git,
    as on the device machine), or 'unknown' outside a checkout."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], capture_output=True, text=True,
                             timeout=5)
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def random_actions(num_envs: int, steps: int, device: torch.device, seed: int = 0) -> torch.Tensor:
    """(steps, N, 6) binned random actions, as a policy's 11-bin heads emit them."""
    return bins_to_actions(random_bins((steps, num_envs), torch.Generator().manual_seed(seed))).to(device)


def time_steps(sim: Backend, steps: int, device: torch.device) -> float:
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


def random_rollout_faults(sim: Backend, steps: int, device: torch.device) -> dict[str, int]:
    """World-steps that faulted, per fault kind, in `steps` random control steps (a faulted world reset at once)."""
    counts = dict.fromkeys(sim.fault_kinds(), 0)
    for action in random_actions(sim.num_envs, steps, device):
        sim.step(action)
        for kind, hit in sim.fault_kinds().items():
            counts[kind] += int(hit.sum())
        faulted = sim.faults()
        if faulted.any():
            sim.reset(faulted.nonzero().squeeze(-1))
    return counts


RAW_COLUMN = {"mujoco": "raw_mj_step_per_s"}
"""the column of a backend's engine_rate where it is not raw_physics_steps_per_s (mujoco's: bare mj_step on the
backend's threads; tables before 2026-12-16's session 4 have raw_mj_step_per_s_x_threads, one core's rate times
the threads)"""


def bench_scene(cfg: BenchConfig, image_size: tuple[int, int] = (64, 64)) -> SceneSpec:
    """The scene a benchmark times: --num-objects blocks or random meshes."""
    if cfg.objects == "meshes":
        return meshes(cfg.num_objects, image_size=image_size)
    if cfg.objects != "blocks":
        raise ValueError(f"--objects must be blocks or meshes, got {cfg.objects!r}")
    return blocks(cfg.num_objects, image_size=image_size)


def bench_steps(cfg: BenchConfig) -> list[dict[str, float | int | str]]:
    """One row per batch size (and thread count): control steps/s, physics steps/s, the engine-alone rate."""
    device = resolve_device(cfg.backend, cfg.device)
    spec = bench_scene(cfg)
    threads = [int(x) for x in cfg.threads.split(",") if x] if cfg.backend == "mujoco" else []
    rows = []
    for n in [int(x) for x in cfg.num_envs.split(",") if x]:
        for t in threads or [0]:
            kwargs = {"num_threads": t} if t else {}
            sim = make_backend(cfg.backend, spec, num_envs=n, device=device, **kwargs)
            dt = time_steps(sim, cfg.steps, sim.device)
            row: dict[str, float | int | str] = {"backend": cfg.backend, "num_envs": n, "device": str(sim.device)}
            if cfg.objects != "blocks":
                row["objects"] = f"{cfg.num_objects} {cfg.objects}"
            if cfg.backend == "mujoco":
                row["threads"] = sim.num_threads
            row.update({"ms_per_step": dt * 1e3, "control_steps_per_s": n / dt,
                        "physics_steps_per_s": n * spec.timing.substeps / dt})
            raw = sim.engine_rate(cfg.steps) if cfg.raw else None
            if raw is not None:
                row[RAW_COLUMN.get(cfg.backend, "raw_physics_steps_per_s")] = raw
                row["ratio_to_raw"] = row["physics_steps_per_s"] / raw
            rows.append(row)
            sim.close()
    return rows


def bench_cameras(cfg: BenchConfig) -> list[dict[str, float | int | str]]:
    """One row per resolution: env-frames/s (all requested cameras of one env = one env-frame), step included."""
    cams = tuple(c for c in cfg.cameras.split(",") if c)
    if not cams:
        return []
    device = resolve_device(cfg.backend, cfg.device)
    n = cfg.render_envs or max(int(x) for x in cfg.num_envs.split(",") if x)
    rows = []
    for size in [int(x) for x in cfg.image_sizes.split(",") if x]:
        spec = bench_scene(cfg, image_size=(size, size))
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
        sim.close()
    return rows


PHASES = ("physics", "render", "state_io", "game", "vision", "policy", "storage", "update", "other")
"""where a self-play step's time goes: sim.step; sim.render (the cameras, --vision); the backend's get/set_state,
contacts, tcp_pose, faults; the game's own rules and observations; the IMPALA CNN's forward passes (rollout and
update; its backward is in update); the rest of both roles' networks; the role buffers; PPO + ABC; the glue"""


class PhaseClock:
    """Exclusive time per phase: each span between two marks goes to the innermost wrapped call then running.

    Marks are CUDA events on a GPU (read once, after one synchronisation at the end) and perf_counter
    stamps on the CPU, so the timed code itself gains no synchronisation point.
    """

    def __init__(self, device: torch.device) -> None:
        self.cuda = device.type == "cuda"
        self.device = device
        self.stack = ["other"]
        self.marks: list[tuple[object, str]] = []

    def _mark(self) -> None:
        if self.cuda:
            stamp: object = torch.cuda.Event(enable_timing=True)
            stamp.record()
        else:
            stamp = time.perf_counter()
        self.marks.append((stamp, self.stack[-1]))

    def wrap(self, obj: object, name: str, phase: str) -> None:
        """Time obj.name (a bound method, replaced on the instance) as `phase`."""
        fn: Callable[..., object] = getattr(obj, name)

        def timed(*args: object, **kwargs: object) -> object:
            if threading.current_thread() is not threading.main_thread():  # --async-update's update: not marked
                return fn(*args, **kwargs)
            self.stack.append(phase)
            self._mark()
            try:
                return fn(*args, **kwargs)
            finally:
                self.stack.pop()
                self._mark()

        setattr(obj, name, timed)

    def start(self) -> None:
        """Forget earlier marks; time from now."""
        self.marks.clear()
        self._mark()

    def totals(self) -> dict[str, float]:
        """Seconds per phase since start() (synchronises once on a GPU)."""
        self._mark()
        _sync(self.device)
        out = dict.fromkeys(PHASES, 0.0)
        for (a, phase), (b, _) in zip(self.marks, self.marks[1:], strict=False):
            out[phase] += a.elapsed_time(b) / 1e3 if self.cuda else b - a
        return out


def _train_config(cfg: BenchConfig, num_envs: int) -> object:
    from asp.learn.config import preset

    base = preset(cfg.preset)
    channels = tuple(int(c) for c in cfg.vision_channels.split(",") if c) or base.network.vision.channels
    vision = dataclasses.replace(base.network.vision, checkpoint_images=cfg.vision_checkpoint_images,
                                 mixed_precision=cfg.vision_bf16, compile=cfg.vision_compile, channels=channels)
    return dataclasses.replace(base, backend=cfg.backend, device=cfg.device, num_envs=num_envs,
                               num_objects=cfg.num_objects, objects=cfg.objects, rollout_steps=cfg.steps, eval_every=0,
                               progress=False, vision=cfg.vision, image_size=(cfg.vision_size, cfg.vision_size),
                               async_update=cfg.async_update,
                               network=dataclasses.replace(base.network, vision=vision),
                               ppo=dataclasses.replace(base.ppo, vision_epochs=cfg.vision_epochs,
                                                       cuda_graphs=cfg.cuda_graphs))


def _wrap_trainer(clock: PhaseClock, trainer: object) -> None:
    """Every phase's entry points on this trainer, its backend, game, networks and buffers."""
    for name in ("get_state", "set_state", "set_state_where", "contacts", "tcp_pose", "faults", "fault_kinds"):
        clock.wrap(trainer.sim, name, "state_io")
    clock.wrap(trainer.sim, "step", "physics")
    clock.wrap(trainer.sim, "render", "render")
    agents = {id(a): a for a in (*trainer.agents.values(), *trainer.past.values(), *trainer.actors.values())}
    for agent in agents.values():
        if getattr(agent, "vision", None) is not None:
            clock.wrap(agent, "embed_images", "vision")
            clock.wrap(agent, "embed_camera", "vision")
    clock.wrap(trainer.game, "step", "game")
    clock.wrap(trainer.game, "observe", "game")
    if hasattr(trainer, "_infer"):
        clock.wrap(trainer, "_infer", "policy")
    else:
        for agent in agents.values():
            clock.wrap(agent, "act", "policy")
    for buf in trainer.buffers.values():
        for name in ("add", "add_where"):
            if hasattr(buf, name):
                clock.wrap(buf, name, "storage")
    clock.wrap(trainer, "_record", "storage")
    clock.wrap(trainer, "update", "update")
    clock.wrap(trainer, "finish_update", "update")


def _timed(device: torch.device, fn: Callable[[], None]) -> float:
    _sync(device)
    t0 = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - t0


def _phase_row(n: int, run: str, steps: int, totals: dict[str, float]) -> dict[str, float | int | str]:
    total = sum(totals.values())
    row: dict[str, float | int | str] = {"num_envs": n, "run": run}
    row.update({f"{p}_ms": 1e3 * t / steps for p, t in totals.items()})
    row.update({f"{p}_%": 100 * t / total for p, t in totals.items()})
    return row


def bench_selfplay_one(cfg: BenchConfig, n: int) -> tuple[dict[str, float | int | str], list[dict]]:
    """One batch size: backend alone, game + backend with random players, full training, on one Trainer's worlds."""
    from asp.learn.trainer import Trainer

    trainer = Trainer(_train_config(cfg, n))
    sim, game, dev = trainer.sim, trainer.game, trainer.device
    backend_s = time_steps(sim, cfg.steps, dev) * cfg.steps
    trainer.start_episodes()
    bins = random_bins((cfg.steps + 2, n), torch.Generator().manual_seed(0)).to(dev)
    clock = PhaseClock(dev)
    _wrap_trainer(clock, trainer)

    def play(rows: torch.Tensor) -> None:
        for b in rows:
            game.observe()
            game.step(bins_to_actions(b))

    play(bins[:2])
    if hasattr(game, "prefetch"):
        game.prefetch()
    clock.start()
    game_s = _timed(dev, lambda: play(bins[2:]))
    game_phases = clock.totals()
    trainer.start_episodes()

    def rollouts(count: int) -> None:
        for _ in range(count):
            trainer.rollout_and_update()

    rollouts(cfg.warmup_updates)
    graphed = [p.graphed for p in trainer.ppo.values() if p.graphed is not None]
    before = [dict(g.counts) for g in graphed]
    clock.start()
    train_s = _timed(dev, lambda: rollouts(cfg.updates))
    train_phases = clock.totals()
    steps = cfg.steps * cfg.updates
    collect_s = train_s - train_phases["update"]
    rate = {"backend": n * cfg.steps / backend_s, "game": n * cfg.steps / game_s,
            "collect": n * steps / collect_s, "train": n * steps / train_s}
    row: dict[str, float | int | str] = {"backend": cfg.backend, "num_envs": n, "device": str(dev),
                                         **{f"{k}_steps_per_s": v for k, v in rate.items()},
                                         "game/backend": rate["game"] / rate["backend"],
                                         "collect/backend": rate["collect"] / rate["backend"],
                                         "train/backend": rate["train"] / rate["backend"]}
    if graphed:  # the timed updates' Adam steps (replayed, new shapes' eager ones, captures); the shapes seen in all
        for name in ("replayed", "eager", "captured"):
            row[f"adam_{name}"] = sum(g.counts[name] - b.get(name, 0) for g, b in zip(graphed, before, strict=True))
        row["graph_shapes"] = sum(len(g.shapes) for g in graphed)
    phases = [_phase_row(n, "game+backend", cfg.steps, game_phases), _phase_row(n, "training", steps, train_phases)]
    trainer.sim.close()
    return row, phases


def bench_selfplay(cfg: BenchConfig) -> tuple[list[dict], list[dict]]:
    """Rates and their ratios per batch size, and ms per control step of each phase (issue 11's table)."""
    if cfg.updates < 1 or cfg.warmup_updates < 0:
        raise ValueError(f"--updates must be >= 1 and --warmup-updates >= 0, got {cfg.updates}, {cfg.warmup_updates}")
    rates, phases = [], []
    for n in [int(x) for x in cfg.num_envs.split(",") if x]:
        row, rows = bench_selfplay_one(cfg, n)
        rates.append(row)
        phases.extend(rows)
    return rates, phases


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
    if cfg.torch_threads and resolve_device(cfg.backend, cfg.device) == "cpu":
        torch.set_num_threads(cfg.torch_threads)
    header = f"{time.strftime('%Y-%m-%d')} · {machine()} · commit {commit()} · torch {torch.__version__}"
    if cfg.selfplay and cfg.vision:
        header += (f" · hybrid {cfg.vision_size}x{cfg.vision_size}, checkpoint-images {cfg.vision_checkpoint_images},"
                   f" bf16 {cfg.vision_bf16}, compile {cfg.vision_compile}, vision epochs {cfg.vision_epochs or 'all'},"
                   f" channels {cfg.vision_channels or 'preset'}")
    if cfg.selfplay and cfg.async_update:
        header += " · update beside the collection"
    if cfg.selfplay and cfg.cuda_graphs:
        header += " · Adam steps as CUDA graphs"
    if cfg.selfplay:
        rates, phases = bench_selfplay(cfg)
        return "\n\n".join([header, format_rows(rates), format_rows(phases)])
    parts = [header, format_rows(bench_steps(cfg)), format_rows(bench_cameras(cfg))]
    return "\n\n".join(p for p in parts if p)
