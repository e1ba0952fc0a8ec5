"""Option checks before any work: a bad value fails at once with a message naming the option, not later in a loop."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from asp.actions import ACTION_DIM, NUM_BINS
from asp.backends import BACKENDS, available_backends, resolve_device
from asp.game.goals import GoalConfig
from asp.learn.config import PRESETS, EvalConfig, TrainConfig
from asp.scene import BLOCK_COLOURS, MESH_SOURCES


class _Problems(list[str]):
    """Every problem found, so that one message lists them all."""

    def integer(self, option: str, value: object, low: int, high: int | None = None) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
            need = f">= {low}" if high is None else f"in {low}..{high}"
            self.append(f"{option} must be an integer {need}, got {value!r}")

    def real(self, option: str, value: object, low: float, high: float = math.inf, open_low: bool = False,
             open_high: bool = False) -> None:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value)
        ok = ok and (value > low if open_low else value >= low) and (value < high if open_high else value <= high)
        if not ok:
            interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
            self.append(f"{option} must be a number in {interval}, got {value!r}")

    def choice(self, option: str, value: object, choices: tuple[str, ...] | list[str]) -> None:
        if value not in choices:
            self.append(f"{option} must be one of {', '.join(choices)}, got {value!r}")

    def raise_any(self, what: str) -> None:
        if self:
            raise ValueError(f"invalid {what} option{'s' if len(self) > 1 else ''}: {'; '.join(self)}")


def _backend(p: _Problems, backend: str, device: str) -> None:
    p.choice("--backend", backend, tuple(BACKENDS))
    if backend in BACKENDS and backend not in available_backends():
        p.append(f"--backend {backend} needs the package {BACKENDS[backend][2]!r}: pip install 'asp[{backend}]'")
    if device == "auto":
        return
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        p.append(f"--device must be auto, cpu, cuda or cuda:N, got {device!r}")
        return
    if dev.type == "cuda" and not torch.cuda.is_available():
        p.append(f"--device {device}: no CUDA GPU is available here")
    elif dev.type not in ("cpu", "cuda"):
        p.append(f"--device must be auto, cpu, cuda or cuda:N, got {device!r}")


def _holdouts(p: _Problems, option: str, names: tuple[str, ...]) -> None:
    from asp.game.holdouts import load_holdout

    if isinstance(names, str) or not names:
        p.append(f"{option} must name at least one holdout, got {names!r}")
        return
    for name in names:
        try:
            load_holdout(name)
        except ValueError as e:
            p.append(f"{option}: {e}")


def train_config_problems(cfg: TrainConfig) -> list[str]:
    """Every invalid option of `cfg`, each a sentence naming its command-line flag."""
    p = _Problems()
    _backend(p, cfg.backend, cfg.device)
    p.integer("--num-envs", cfg.num_envs, 1)
    p.choice("--objects", cfg.objects, ("blocks", "meshes"))
    p.integer("--num-objects", cfg.num_objects, 1, 10 if cfg.objects == "meshes" else len(BLOCK_COLOURS))
    if cfg.objects == "meshes":
        p.choice("--mesh-source", cfg.mesh_source, MESH_SOURCES)
        if cfg.lettered:
            p.append("--lettered is for blocks; mesh objects have no lettered faces")
    p.integer("--seed", cfg.seed, 0)
    p.integer("--total-env-steps", cfg.total_env_steps, 1)
    p.real("--time-limit", cfg.time_limit, 0.0, open_high=True)
    for option, value in (("--rollout-steps", cfg.rollout_steps), ("--bptt", cfg.bptt),
                          ("--pool-size", cfg.pool_size), ("--checkpoint-every", cfg.checkpoint_every)):
        p.integer(option, value, 1)
    goal = cfg.game.goal
    if goal.symmetric != GoalConfig.symmetric or goal.axial != GoalConfig.axial:
        p.append("--game.goal.symmetric and --game.goal.axial follow the scene (--lettered, --objects): leave them unset")
    if cfg.game.cameras:
        p.append("--game.cameras: the cameras follow --vision (front and wrist, Bob also the goal image); leave it unset")
    _vision(p, cfg)
    if cfg.hindsight and cfg.vision:
        p.append("--hindsight relabels Bob's turns by their end state, which has no goal image: not with --vision")
    p.real("--opponent-share", cfg.opponent_share, 0.0, 1.0, open_high=True)
    p.integer("--pool-every", cfg.pool_every, 0)
    p.integer("--eval-every", cfg.eval_every, 0)
    p.integer("--eval-episodes", cfg.eval_episodes, 1)
    p.integer("--eval-envs", cfg.eval_envs, 1)
    if cfg.eval_every:
        _holdouts(p, "--eval-holdouts", cfg.eval_holdouts)
    p.real("--dist-timeout", cfg.dist_timeout, 0.0, open_low=True, open_high=True)
    if cfg.async_update and cfg.distributed:
        p.append("--async-update runs the update beside the collection in one process: not with --distributed")
    if cfg.async_update and cfg.vision and cfg.network.vision.compile:
        p.append("--network.vision.compile traces the CNN on one thread while --async-update's other thread runs it, "
                 "which torch.compile refuses (FX tracing of a dynamo-optimized function, an H200 in session 29): "
                 "not together")
    p.choice("--preset", cfg.preset, ("custom", *PRESETS))
    if cfg.init_from_state and not (cfg.vision and cfg.init_from):
        p.append("--init-from-state starts a --vision run from the state agents of --init-from: it needs both")
    if cfg.init_from and not cfg.resume:
        _init_from(p, cfg)
    _ppo(p, cfg)
    _network(p, cfg)
    return list(p)


def _ppo(p: _Problems, cfg: TrainConfig) -> None:
    c = cfg.ppo
    p.real("--ppo.gamma", c.gamma, 0.0, 1.0)
    p.real("--ppo.gae-lambda", c.gae_lambda, 0.0, 1.0)
    p.real("--ppo.lr", c.lr, 0.0, open_low=True, open_high=True)
    p.real("--ppo.adam-eps", c.adam_eps, 0.0, open_low=True, open_high=True)
    p.real("--ppo.adam-beta2", c.adam_beta2, 0.0, 1.0, open_high=True)
    p.integer("--ppo.update-epochs", c.update_epochs, 1)
    p.integer("--ppo.vision-epochs", c.vision_epochs, 0)
    if c.vision_epochs and cfg.distributed:
        p.append("--ppo.vision-epochs leaves the CNN without gradients in some epochs, which DDP's reduction does not "
                 "allow: not with --distributed")
    p.integer("--ppo.num-minibatches", c.num_minibatches, 1)
    p.integer("--ppo.lr-warmup", c.lr_warmup, 0)
    p.real("--ppo.clip-coef", c.clip_coef, 0.0, open_low=True, open_high=True)
    p.real("--ppo.abc-clip", c.abc_clip, 0.0, open_low=True, open_high=True)
    p.real("--ppo.max-grad-norm", c.max_grad_norm, 0.0, open_low=True, open_high=True)
    for option, value in (("--ppo.ent-coef", c.ent_coef), ("--ppo.vf-coef", c.vf_coef),
                          ("--ppo.abc-weight", c.abc_weight)):
        p.real(option, value, 0.0, open_high=True)
    if c.cuda_graphs:
        if not resolve_device(cfg.backend, cfg.device).startswith("cuda"):
            p.append("--ppo.cuda-graphs replays the Adam steps as CUDA graphs: it needs a CUDA device (--device cuda)")
        if cfg.vision:
            p.append("--ppo.cuda-graphs graphs the state policy's Adam steps, not the hybrid's: not with --vision")
        if cfg.distributed:
            p.append("--ppo.cuda-graphs: not with --distributed (DDP reduces the gradients outside any graph)")


def _network(p: _Problems, cfg: TrainConfig) -> None:
    n = cfg.network
    for option, value in (("--network.embed-size", n.embed_size), ("--network.hidden-size", n.hidden_size),
                          ("--network.lstm-size", n.lstm_size), ("--network.encoder-layers", n.encoder_layers),
                          ("--network.mlp-layers", n.mlp_layers)):
        p.integer(option, value, 1)
    if n.num_bins != NUM_BINS:
        p.append(f"--network.num-bins must be {NUM_BINS} (the bins the action mapping uses), got {n.num_bins!r}")
    if n.action_dims != ACTION_DIM:
        p.append(f"--network.action-dims must be {ACTION_DIM} (the backend protocol's action size), "
                 f"got {n.action_dims!r}")


def _init_from(p: _Problems, cfg: TrainConfig) -> None:
    from asp.learn.checkpoint import load_init_weights

    try:
        load_init_weights(Path(cfg.init_from), cfg)
    except ValueError as e:
        message = str(e)
        p.append(message if message.startswith("--init-from") else f"--init-from: {message}")


def _vision(p: _Problems, cfg: TrainConfig) -> None:
    size = cfg.image_size
    if isinstance(size, str) or not isinstance(size, (tuple, list)) or len(size) != 2:
        p.append(f"--image-size must be two integers (height width), got {size!r}")
    else:
        for value in size:
            p.integer("--image-size", value, 1)
    v = cfg.network.vision
    if isinstance(v.channels, str) or not isinstance(v.channels, (tuple, list)) or not v.channels:
        p.append(f"--network.vision.channels must be one or more integers (a residual stage each), got {v.channels!r}")
    else:
        for value in v.channels:
            p.integer("--network.vision.channels", value, 1)
    p.integer("--network.vision.blocks-per-stage", v.blocks_per_stage, 0)
    p.integer("--network.vision.embed-size", v.embed_size, 1)


def validate_run_start(cfg: TrainConfig) -> None:
    """Refuse a command that both continues a run (--resume) and starts one from weights (--init-from)."""
    if cfg.resume and cfg.init_from:
        raise ValueError(f"--init-from {cfg.init_from} and --resume {cfg.resume} exclude each other: --resume continues "
                         "a run from its own checkpoint, --init-from starts a new run from another's weights")


def validate_train_config(cfg: TrainConfig) -> None:
    """Raise one ValueError listing every invalid training option, before any world or network is built."""
    _Problems(train_config_problems(cfg)).raise_any("training")


def validate_eval_config(cfg: EvalConfig) -> None:
    """Raise one ValueError listing every invalid `asp eval` option (a missing checkpoint: FileNotFoundError)."""
    path = Path(cfg.checkpoint)
    if not (path / "checkpoint.pt" if path.is_dir() else path).is_file():
        where = f"{path} holds no checkpoint.pt" if path.is_dir() else f"{path} does not exist"
        raise FileNotFoundError(f"--checkpoint: {where}")
    p = _Problems()
    _backend(p, cfg.backend, cfg.device)
    if not cfg.all:
        _holdouts(p, "--holdout", (cfg.holdout,))
    p.integer("--episodes", cfg.episodes, 1)
    p.integer("--num-envs", cfg.num_envs, 1)
    p.integer("--seed", cfg.seed, 0)
    for mode in cfg.modes or ("",):
        p.choice("--modes", mode, ("argmax", "sampled"))
    p.raise_any("eval")
