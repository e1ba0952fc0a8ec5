"""The holdout tasks in one place: their specs (the JSON files beside this module, `spec`), how their goals
are drawn (`goals`), and the Bob-only game that plays them (`game`)."""

from asp.game.holdouts.game import HoldoutGame, PolicyFn, make_holdout_backend, play_holdout
from asp.game.holdouts.spec import GoalSampling, Holdout, holdout_names, load_holdout

__all__ = ["GoalSampling", "Holdout", "HoldoutGame", "PolicyFn", "holdout_names", "load_holdout",
           "make_holdout_backend", "play_holdout"]
