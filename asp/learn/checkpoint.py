"""Atomic checkpoints (a crash mid-write never leaves a broken file) and configs read back from a run."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import Tensor

from asp.files import atomic_open
from asp.learn.config import TrainConfig, preset
from asp.learn.rundir import CHECKPOINT
from asp.learn.vision import RUN_OPTIONS

REQUIRED = ("config", "ppo", "pool", "update_count", "env_steps")
"""keys every training checkpoint has (Trainer.state_dict)"""
RESUME_FROM_CLI = ("time_limit", "progress", "distributed", "dist_timeout", "force")
"""options of the command, not of the run: a resumed run always takes them from its command line"""
RESUME_OPTIONS = ("total_env_steps", "eval_every", "eval_episodes", "eval_envs", "checkpoint_every",
                  "game.bob_steps_per_object", "async_update", "ppo.cuda_graphs")
"""options (dotted names) a resume may change where given: Bob's turn length (a schedule: session 17's 200-step turns
after blocks1's 50), the update beside the collection and the Adam steps as CUDA graphs among them; any other that
differs from the run's own is refused"""
RESUME_IGNORED = ("resume", "run_dir", "preset", "init_from")
"""options that say where a run came from, not how it trains: kept as saved (train refuses --init-from with --resume)"""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write `state` to a unique temporary file beside `path`, fsync it, rename it over `path`, fsync the directory."""
    with atomic_open(Path(path), "wb") as f:
        torch.save(state, f)


def _damage(path: Path, error: Exception) -> str:
    size = path.stat().st_size
    if size == 0:
        return "it is empty (0 bytes): the write that made it never finished"
    detail = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return f"it is truncated or corrupt ({size} bytes; torch.load: {detail[:200]})"


def load_checkpoint(path: Path, device: torch.device | str = "cpu") -> dict[str, Any]:
    """Read a checkpoint (a file or a run directory's) onto `device`; a missing, damaged or foreign file is a ValueError naming it."""
    path, state = _read(path, device)
    return _training_state(path, state)


def _read(path: Path, device: torch.device | str) -> tuple[Path, dict[str, Any]]:
    """The file behind `path` (a run directory's checkpoint.pt) and the dict it holds, or a ValueError naming it."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.exists():
        raise ValueError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location=device, weights_only=False)
    except MemoryError:
        raise
    except Exception as e:
        raise ValueError(f"cannot load checkpoint {path}: {_damage(path, e)}") from e
    if not isinstance(state, dict):
        raise ValueError(f"{path} is not an asp training checkpoint (it holds a {type(state).__name__}, not a dict)")
    return path, state


def _training_state(path: Path, state: dict[str, Any]) -> dict[str, Any]:
    """`state` if it holds everything a training checkpoint must, else a ValueError naming what it lacks."""
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise ValueError(f"{path} is not an asp training checkpoint (it lacks {', '.join(missing)})")
    return state


FLAT_GAME_KEYS = ("alice_steps", "bob_steps_per_object", "goals_per_episode")
"""top-level keys of configs written before the game's rules were nested under "game" """


def _build(cls: type, data: Any, name: str) -> Any:
    """A (nested) config dataclass from its asdict() form: unknown keys dropped, lists back to tuples."""
    if not isinstance(data, dict):
        raise ValueError(f"config field {name!r} must be an object, got {data!r}")
    out = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        if isinstance(f.default_factory, type) and dataclasses.is_dataclass(f.default_factory):
            value = _build(f.default_factory, value, f"{name}.{f.name}" if name else f.name)
        out[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**out)


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """A TrainConfig from its asdict() form (as in config.json and checkpoints); unknown keys of other versions
    are dropped, and an older run's flat game keys (alice_steps, ..., alice_reward) move under "game"."""
    if not isinstance(data, dict):
        raise ValueError(f"a training config must be a JSON object, got {type(data).__name__}")
    if "game" not in data:
        game = {key: data[key] for key in FLAT_GAME_KEYS if key in data}
        if "alice_reward" in data:
            game["reward"] = {"variant": data["alice_reward"]}
        data = {**data, "game": game}
    return _build(TrainConfig, data, "")


def load_run_config(run_dir: Path) -> TrainConfig:
    """A run's own config: config.json, or the checkpoint's copy when config.json is missing or damaged."""
    run_dir = Path(run_dir)
    path = run_dir / "config.json"
    try:
        return config_from_dict(json.loads(path.read_text()))
    except FileNotFoundError:
        problem = "is missing"
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError, ValueError) as e:
        problem = f"is damaged ({e})"
    cfg = config_from_dict(load_checkpoint(run_dir / CHECKPOINT)["config"])
    warnings.warn(f"{path} {problem}; using the config saved in {run_dir / CHECKPOINT}", stacklevel=2)
    return cfg


def _flat(data: TrainConfig | dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A config's options by their dotted names (game.goal.pos_threshold), lists as tuples."""
    out: dict[str, Any] = {}
    for key, value in (dataclasses.asdict(data) if dataclasses.is_dataclass(data) else data).items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = tuple(value) if isinstance(value, list) else value
    return out


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def resume_config(saved: TrainConfig, cli: TrainConfig, run_dir: Path) -> TrainConfig:
    """The resumed run's config: its own, with RESUME_FROM_CLI and the RESUME_OPTIONS given taken from `cli`.

    An option counts as given where `cli` differs from its parser's defaults (the preset named in
    `cli.preset`); one that is not a RESUME_OPTION must then equal the run's own value, else this
    raises a ValueError naming it, so that no option is silently ignored.
    """
    default = _flat(TrainConfig() if cli.preset == "custom" else preset(cli.preset))
    given = {k: v for k, v in _flat(cli).items() if v != default[k]}
    own = _flat(saved)
    refused = [f"{_flag(k)} {v!r} (the run has {own[k]!r})" for k, v in given.items()
               if k not in RESUME_OPTIONS + RESUME_FROM_CLI + RESUME_IGNORED and v != own[k]]
    if refused:
        raise ValueError(f"--resume {run_dir}: a resumed run keeps its own options, cannot change "
                         f"{'; '.join(refused)} (a resume may set {', '.join(map(_flag, RESUME_OPTIONS))})")
    applied = {k: v for k, v in given.items() if k in RESUME_OPTIONS}
    applied.update({k: getattr(cli, k) for k in RESUME_FROM_CLI}, resume=str(run_dir), run_dir=str(run_dir))
    data = dataclasses.asdict(saved)
    for key, value in applied.items():
        *parents, leaf = key.split(".")
        node = data
        for parent in parents:
            node = node[parent]
        node[leaf] = value
    return config_from_dict(data)


def resume_changes(saved: TrainConfig, resumed: TrainConfig) -> list[str]:
    """The RESUME_OPTIONS a resume changed, as "--flag new (the run had old)", for the run's log."""
    own, now = _flat(saved), _flat(resumed)
    return [f"{_flag(k)} {now[k]!r} (the run had {own[k]!r})" for k in RESUME_OPTIONS if now[k] != own[k]]


POLICY_KIND = "asp-bob-policy"


def export_bob(checkpoint: Path, out: Path, with_alice: bool = False) -> Path:
    """Bob's weights and the run's config from a training checkpoint, or from an exported file (to drop its Alice): a
    small file for `asp eval` and sharing; `with_alice` adds Alice's weights, so that `asp train --init-from` can start
    a run from the file."""
    from asp.game import ALICE, BOB

    path, state = _read(checkpoint, "cpu")
    if state.get("kind") == POLICY_KIND:
        if with_alice and "alice" not in state:
            raise ValueError(f"{path} holds Bob's weights only: --with-alice needs the run's checkpoint.pt")
        policy = {k: v for k, v in state.items() if k != "alice" or with_alice}
    else:
        state = _training_state(path, state)
        policy = {"kind": POLICY_KIND, "config": state["config"], "bob": state["ppo"][BOB]["agent"],
                  "update_count": state["update_count"], "env_steps": state["env_steps"]}
        if with_alice:
            policy["alice"] = state["ppo"][ALICE]["agent"]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, policy)
    return out


class Origin(NamedTuple):
    """Where a checkpoint's weights come from: its run directory's name, the update and the run's env steps, so
    that evaluations of several checkpoints can be placed on their run's curve."""

    run: str
    update: int
    env_steps: int


def load_bob_state(path: Path, device: torch.device | str = "cpu") -> tuple[TrainConfig, dict[str, Any], Origin]:
    """The run's config, Bob's weights and their origin from an exported policy file or a training checkpoint
    (file or run dir)."""
    from asp.game import BOB

    _, cfg, weights, origin = _agent_weights(path, device)
    return cfg, weights[BOB], origin


def _agent_weights(path: Path, device: torch.device | str
                   ) -> tuple[Path, TrainConfig, dict[int, dict[str, Any]], Origin]:
    """The file, its run's config, the agents' weights it holds by role (an export: Bob, and Alice where exported
    --with-alice; a training checkpoint: both) and their origin."""
    from asp.game import ALICE, BOB

    path, state = _read(path, device)
    if state.get("kind") == POLICY_KIND:
        weights = {BOB: state["bob"], **({ALICE: state["alice"]} if "alice" in state else {})}
    else:
        state = _training_state(path, state)
        weights = {role: state["ppo"][role]["agent"] for role in (ALICE, BOB)}
    cfg = config_from_dict(state["config"])
    origin = Origin(Path(cfg.run_dir).name, int(state.get("update_count", 0)), int(state.get("env_steps", 0)))
    return path, cfg, weights, origin


def load_agents(path: Path, device: torch.device | str = "cpu") -> tuple[TrainConfig, dict[int, dict[str, Any]], int]:
    """The run's config, Alice's and Bob's weights (by role) and the update they are from, out of an `asp export
    --with-alice` file or a training checkpoint (file or run dir): what --init-from starts a run from."""
    from asp.game import ALICE

    path, cfg, weights, origin = _agent_weights(path, device)
    if ALICE not in weights:
        raise ValueError(f"{path} holds Bob's weights only: export it with asp export --with-alice "
                         "(or give the run's checkpoint.pt)")
    return cfg, weights, origin.update


def state_into_hybrid(hybrid: dict[str, Tensor], state: dict[str, Tensor]) -> dict[str, Tensor]:
    """A hybrid agent's weights from a state agent's (--init-from-state): the state's where the shapes agree, the first
    MLP layers' state columns followed by zeros for the image features (so the hybrid acts as the state agent did),
    and the hybrid's own CNN; a ValueError names a weight that fits neither way."""
    out = dict(hybrid)
    for key, value in state.items():
        mine = hybrid.get(key)
        if mine is None:
            raise ValueError(f"the state agent's {key} has no place in the hybrid network")
        if mine.shape == value.shape:
            out[key] = value
        elif key.endswith("mlp.0.weight") and mine.shape[0] == value.shape[0] and mine.shape[1] > value.shape[1]:
            out[key] = torch.cat([value, value.new_zeros(mine.shape[0], mine.shape[1] - value.shape[1])], 1)
        else:
            raise ValueError(f"the state agent's {key} {tuple(value.shape)} does not fit the hybrid's {tuple(mine.shape)}")
    return out


def _architecture(cfg: TrainConfig) -> dict[str, Any]:
    """The options that set the agents' parameter shapes: network sizes, cameras (and their image size), Bob's
    time-left feature; the object count does not (objects are pooled), nor how the CNN runs (vision.RUN_OPTIONS)."""
    flat = _flat(cfg)
    how_it_runs = {f"network.vision.{option}" for option in RUN_OPTIONS}
    keys = [k for k in flat if k.startswith("network.") and k not in how_it_runs] + ["vision", "game.bob_time_left"] + \
        (["image_size"] if cfg.vision else [])
    return {k: flat[k] for k in keys}


def load_init_weights(path: Path, cfg: TrainConfig, device: torch.device | str = "cpu"
                      ) -> tuple[dict[int, dict[str, Any]], int]:
    """Both roles' weights for `cfg.init_from` = `path` and the update of its run they are from; a ValueError naming
    the file where they are missing or were built for other networks than cfg's."""
    source, weights, update = load_agents(path, device)
    theirs, ours = _architecture(source), _architecture(cfg)
    if cfg.init_from_state:
        if source.vision:
            raise ValueError(f"--init-from {path}: --init-from-state takes a state-only run's agents; these have cameras")
        ours = {k: v for k, v in ours.items() if k not in ("vision", "image_size") and not k.startswith("network.vision.")}
    differ = [f"{_flag(k)} {theirs[k]!r} (this run has {v!r})" for k, v in ours.items() if k in theirs and theirs[k] != v]
    if differ:
        raise ValueError(f"--init-from {path}: its weights are for other networks than this run's: {'; '.join(differ)}")
    return weights, update
