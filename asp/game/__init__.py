"""The self-play game: goals and success tests, rewards, observations, the game, holdouts, gym envs.

Importing this package registers the gymnasium ids asp/BlockPush-v0, asp/BlockFlip-v0,
asp/BlockPickAndPlace-v0 and asp/BlockStack-v0.
"""

from asp.game.game import ALICE, BOB, GameConfig, GameObs, SelfPlayGame, StepInfo
from asp.game.goals import GoalCheck, GoalCode, GoalConfig, validate_goal
from asp.game.gym_env import BlockEnv, BlockVectorEnv, register_envs
from asp.game.holdouts import (
    GoalSampling,
    Holdout,
    HoldoutGame,
    PolicyFn,
    holdout_names,
    load_holdout,
    make_holdout_backend,
    play_holdout,
)
from asp.game.observations import (
    BOB_OBJECT_DIM,
    OBJECT_DIM,
    ROBOT_DIM,
    Obs,
    ObservationBuilder,
    add_goal_features,
)
from asp.game.rewards import RewardConfig

register_envs()

__all__ = [
    "ALICE",
    "BOB",
    "BOB_OBJECT_DIM",
    "OBJECT_DIM",
    "ROBOT_DIM",
    "BlockEnv",
    "BlockVectorEnv",
    "GameConfig",
    "GameObs",
    "GoalCheck",
    "GoalCode",
    "GoalConfig",
    "GoalSampling",
    "Holdout",
    "HoldoutGame",
    "Obs",
    "ObservationBuilder",
    "PolicyFn",
    "RewardConfig",
    "SelfPlayGame",
    "StepInfo",
    "add_goal_features",
    "play_holdout",
    "holdout_names",
    "load_holdout",
    "make_holdout_backend",
    "register_envs",
    "validate_goal",
]
