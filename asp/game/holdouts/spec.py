"""Holdout tasks (paper appendix B.6) as validated data files under asp/game/holdouts/*.json.

Each file names one block task: how many objects, lettered faces or not, whether rotations
are compared over the cube symmetries, goals per episode, whether a failure ends the episode,
Bob's timeout, and the parameters of its goal sampler (`asp.game.holdouts.goals`). A file may
list aliases: "push" is "push-1", "flip" is "flip-1", "pick-and-place" is "pick-and-place-1",
"stack" is "stack-2".

Mesh holdouts (under holdouts/meshes/) name their objects (`asp.meshes` names) and may use the
`layout` goal: the objects at fixed offsets from a random centre, turned together by a random yaw
(table setting, rainbow rings on a peg, a row of dominoes).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from asp.game.goals import GoalConfig
from asp.scene import SceneSpec, blocks, meshes

GOAL_KINDS = ("push", "nudge", "flip", "pick-and-place", "stack", "layout")
FLIP_ANGLES = (90, 180)
MAX_BLOCKS = 8
MAX_MESHES = 10
CONVEX_MODES = ("auto", "coacd", "hull")


@dataclass(frozen=True)
class GoalSampling:
    """How a holdout draws its goals; which fields matter depends on `kind`."""

    kind: str
    """push: all on the table; nudge: the one block moved `reach` metres from where it lies, at a random yaw (not in
    the paper: a first rung that moves long before push's goals anywhere on the table); flip: each block turned onto
    another face in place; pick-and-place: on the table but `num_in_air` blocks lifted; stack: one tower of all
    blocks in a random order"""
    margin: float = 0.05
    """metres kept free along the placement area's edges for sampled positions"""
    air_height: tuple[float, float] = (0.05, 0.15)
    """pick-and-place: range of heights (m) a lifted block's bottom is above the table"""
    num_in_air: int = 1
    """pick-and-place: how many blocks are in the air"""
    angles_deg: tuple[int, ...] = (90,)
    """flip: the turn (90 or 180 degrees about a horizontal axis) is drawn from these"""
    yaw_jitter_deg: float = 0.0
    """flip: extra random turn about the vertical axis, up to this many degrees either way; layout: the
    whole arrangement's random turn"""
    reach: tuple[float, float] = (0.04, 0.15)
    """nudge: range of distances (m) from the block's start to its goal"""
    layout: tuple[tuple[float, float, float, float], ...] = ()
    """layout: per object (dx, dy, bottom height above the table, yaw in degrees) from the centre"""


@dataclass(frozen=True)
class Holdout:
    """One holdout task: the scene it needs, the episode rules and the goal sampler."""

    name: str
    description: str
    num_objects: int
    lettered: bool
    symmetric: bool
    goals_per_episode: int
    terminate_on_failure: bool
    bob_steps_per_object: int
    goal: GoalSampling
    aliases: tuple[str, ...] = ()
    objects: tuple[str, ...] = ()
    """mesh objects by name (see asp.meshes); empty: blocks"""
    convex: str = "auto"
    """how mesh objects' collision is made: 'auto', 'coacd' or 'hull'"""

    def goal_config(self) -> GoalConfig:
        """The success test of this task (paper thresholds, its rotation symmetry, axially alike meshes)."""
        if not self.objects:
            return GoalConfig(symmetric=self.symmetric)
        from asp.meshes import AXIAL

        return GoalConfig(symmetric=self.symmetric, axial=tuple(name in AXIAL for name in self.objects))

    def scene(self, **kwargs: Any) -> SceneSpec:
        """The scene this holdout runs in (kwargs go to `asp.scene.blocks` or `asp.scene.meshes`)."""
        if self.objects:
            return meshes(self.num_objects, source=self.objects, convex=self.convex, **kwargs)
        return blocks(self.num_objects, lettered=self.lettered, **kwargs)


_FIELDS: dict[str, type | tuple[type, ...]] = {
    "name": str,
    "description": str,
    "num_objects": int,
    "lettered": bool,
    "symmetric": bool,
    "goals_per_episode": int,
    "terminate_on_failure": bool,
    "bob_steps_per_object": int,
    "goal": dict,
}
_OPTIONAL = {"aliases": list, "objects": list, "convex": str}
_GOAL_FIELDS: dict[str, tuple[str, ...]] = {
    "push": ("margin",),
    "nudge": ("margin", "reach"),
    "flip": ("angles_deg", "yaw_jitter_deg"),
    "pick-and-place": ("margin", "air_height", "num_in_air"),
    "stack": ("margin",),
    "layout": ("margin", "yaw_jitter_deg", "layout"),
}


def _holdout_dir() -> Path:
    return Path(str(resources.files("asp.game.holdouts")))


def _read_all(meshes: bool = True) -> dict[str, Holdout]:
    out: dict[str, Holdout] = {}
    paths = sorted(_holdout_dir().glob("*.json"))
    if meshes:
        paths += sorted((_holdout_dir() / "meshes").glob("*.json"))
    for path in paths:
        h = parse_holdout(_read_json(path), str(path))
        for key in (h.name, *h.aliases):
            if key in out:
                raise ValueError(f"holdout name {key!r} is used twice (second in {path})")
            out[key] = h
    return out


def holdout_names(include_aliases: bool = False, meshes: bool = False) -> list[str]:
    """Names of the packaged block holdouts (sorted), optionally with their aliases and the mesh holdouts."""
    table = _read_all(meshes)
    return sorted(k for k, h in table.items() if include_aliases or k == h.name)


def load_holdout(name: str | Path) -> Holdout:
    """The packaged holdout `name` (or an alias), or the holdout in a .json file at that path."""
    path = Path(name)
    if path.suffix == ".json":
        if not path.is_file():
            raise ValueError(f"holdout file {path} does not exist")
        return parse_holdout(_read_json(path), str(path))
    table = _read_all()
    if str(name) not in table:
        raise ValueError(f"unknown holdout {str(name)!r}; known: {', '.join(sorted(table))}")
    return table[str(name)]


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"holdout {path}: not valid JSON ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"holdout {path}: the top level must be a JSON object, got {type(data).__name__}")
    return data


_TYPE_NAMES = {str: "a string", int: "an integer", bool: "true or false", dict: "an object", list: "a list"}


def _check_type(src: str, key: str, value: Any, t: type | tuple[type, ...]) -> None:
    numeric = t is int or isinstance(t, tuple)
    if not isinstance(value, t) or (numeric and isinstance(value, bool)):
        name = _TYPE_NAMES[t] if isinstance(t, type) else "a number"
        raise ValueError(f"holdout {src}: field {key!r} must be {name}, got {value!r}")


def _number(src: str, key: str, value: Any, low: float, high: float = float("inf")) -> float:
    _check_type(src, key, value, (int, float))
    if not low <= value <= high:
        raise ValueError(f"holdout {src}: field {key!r} must lie in [{low}, {high}], got {value}")
    return float(value)


def _parse_goal(src: str, data: dict[str, Any], num_objects: int) -> GoalSampling:
    if "kind" not in data:
        raise ValueError(f"holdout {src}: field 'goal.kind' is missing; one of {GOAL_KINDS}")
    kind = data["kind"]
    if kind not in GOAL_KINDS:
        raise ValueError(f"holdout {src}: field 'goal.kind' must be one of {GOAL_KINDS}, got {kind!r}")
    allowed = _GOAL_FIELDS[kind]
    for key in data:
        if key != "kind" and key not in allowed:
            raise ValueError(f"holdout {src}: field 'goal.{key}' is not used by kind {kind!r} "
                             f"(its fields: {', '.join(allowed)})")
    for key in allowed:
        if key not in data:
            raise ValueError(f"holdout {src}: field 'goal.{key}' is missing for kind {kind!r}")
    args: dict[str, Any] = {"kind": kind}
    if "margin" in data:
        args["margin"] = _number(src, "goal.margin", data["margin"], 0.0, 0.25)
    if "air_height" in data:
        v = data["air_height"]
        if not (isinstance(v, list) and len(v) == 2):
            raise ValueError(f"holdout {src}: field 'goal.air_height' must be a list [low, high], got {v!r}")
        lo = _number(src, "goal.air_height", v[0], 0.0)
        hi = _number(src, "goal.air_height", v[1], lo)
        if lo <= 0:
            raise ValueError(f"holdout {src}: field 'goal.air_height' must be above the table (> 0), got {v}")
        args["air_height"] = (lo, hi)
    if "reach" in data:
        v = data["reach"]
        if not (isinstance(v, list) and len(v) == 2):
            raise ValueError(f"holdout {src}: field 'goal.reach' must be a list [low, high] of metres, got {v!r}")
        lo = _number(src, "goal.reach", v[0], 0.0, 0.5)
        args["reach"] = (lo, _number(src, "goal.reach", v[1], lo, 0.5))
        if num_objects != 1:
            raise ValueError(f"holdout {src}: goal kind 'nudge' moves one block; num_objects must be 1, got {num_objects}")
    if "num_in_air" in data:
        _check_type(src, "goal.num_in_air", data["num_in_air"], int)
        args["num_in_air"] = int(_number(src, "goal.num_in_air", data["num_in_air"], 1, num_objects))
    if "angles_deg" in data:
        v = data["angles_deg"]
        if not (isinstance(v, list) and v and all(a in FLIP_ANGLES and not isinstance(a, bool) for a in v)):
            raise ValueError(f"holdout {src}: field 'goal.angles_deg' must be a non-empty list of "
                             f"{FLIP_ANGLES}, got {v!r}")
        args["angles_deg"] = tuple(int(a) for a in v)
    if "yaw_jitter_deg" in data:
        args["yaw_jitter_deg"] = _number(src, "goal.yaw_jitter_deg", data["yaw_jitter_deg"], 0.0, 180.0)
    if "layout" in data:
        v = data["layout"]
        ok = isinstance(v, list) and len(v) == num_objects and all(
            isinstance(row, list) and len(row) == 4 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                            for x in row) for row in v)
        if not ok:
            raise ValueError(f"holdout {src}: field 'goal.layout' must list [dx, dy, height, yaw_deg] for each "
                             f"of the {num_objects} objects, got {v!r}")
        if any(row[2] < 0 for row in v):
            raise ValueError(f"holdout {src}: field 'goal.layout' heights must be >= 0 (above the table), got {v!r}")
        args["layout"] = tuple(tuple(float(x) for x in row) for row in v)
    return GoalSampling(**args)


def parse_holdout(data: dict[str, Any], src: str = "<dict>") -> Holdout:
    """Validate a holdout's JSON object; a ValueError names the field and what is wrong with it."""
    for key in data:
        if key not in _FIELDS and key not in _OPTIONAL:
            raise ValueError(f"holdout {src}: unknown field {key!r}; fields are "
                             f"{', '.join([*_FIELDS, *_OPTIONAL])}")
    for key, t in _FIELDS.items():
        if key not in data:
            raise ValueError(f"holdout {src}: field {key!r} is missing")
        _check_type(src, key, data[key], t)
    n = data["num_objects"]
    objects = data.get("objects", [])
    _check_type(src, "objects", objects, list)
    if not all(isinstance(o, str) and o for o in objects):
        raise ValueError(f"holdout {src}: field 'objects' must be a list of mesh object names, got {objects!r}")
    limit = MAX_MESHES if objects else MAX_BLOCKS
    if not 1 <= n <= limit:
        raise ValueError(f"holdout {src}: field 'num_objects' must lie in [1, {limit}], got {n}")
    if objects and len(objects) != n:
        raise ValueError(f"holdout {src}: field 'objects' names {len(objects)} objects, 'num_objects' is {n}")
    convex = data.get("convex", "auto")
    if convex not in CONVEX_MODES:
        raise ValueError(f"holdout {src}: field 'convex' must be one of {CONVEX_MODES}, got {convex!r}")
    if objects and data["lettered"]:
        raise ValueError(f"holdout {src}: field 'lettered' must be false for mesh objects")
    for key in ("goals_per_episode", "bob_steps_per_object"):
        if data[key] < 1:
            raise ValueError(f"holdout {src}: field {key!r} must be >= 1, got {data[key]}")
    aliases = data.get("aliases", [])
    _check_type(src, "aliases", aliases, list)
    if not all(isinstance(a, str) and a for a in aliases):
        raise ValueError(f"holdout {src}: field 'aliases' must be a list of names, got {aliases!r}")
    goal = _parse_goal(src, data["goal"], n)
    if goal.kind == "stack" and n < 2:
        raise ValueError(f"holdout {src}: field 'num_objects' must be >= 2 for a stack, got {n}")
    if goal.kind == "flip" and not data["lettered"]:
        raise ValueError(f"holdout {src}: field 'lettered' must be true for a flip (faces must differ)")
    if goal.kind == "layout" and not objects:
        raise ValueError(f"holdout {src}: a layout goal needs mesh 'objects'")
    return Holdout(
        name=data["name"],
        description=data["description"],
        num_objects=n,
        lettered=data["lettered"],
        symmetric=data["symmetric"],
        goals_per_episode=data["goals_per_episode"],
        terminate_on_failure=data["terminate_on_failure"],
        bob_steps_per_object=data["bob_steps_per_object"],
        goal=goal,
        aliases=tuple(aliases),
        objects=tuple(objects),
        convex=convex,
    )
