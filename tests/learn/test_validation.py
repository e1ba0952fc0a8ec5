"""Options are validated before any work, each problem named by its command-line flag."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from asp.game import GameConfig, GoalConfig
from asp.learn.config import PRESETS, EvalConfig, TrainConfig, preset
from asp.learn.evaluate import eval_command
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPOConfig
from asp.learn.validation import train_config_problems, validate_eval_config, validate_train_config


@pytest.mark.parametrize("name", ["custom", *PRESETS])
def test_defaults_and_presets_are_valid(name: str) -> None:
    validate_train_config(TrainConfig() if name == "custom" else preset(name))


BAD_TRAIN = [
    (dict(num_envs=0), "--num-envs"),
    (dict(num_objects=0), "--num-objects"),
    (dict(num_objects=9), "--num-objects must be an integer in 1..8"),
    (dict(seed=-1), "--seed"),
    (dict(total_env_steps=0), "--total-env-steps"),
    (dict(time_limit=-1.0), "--time-limit"),
    (dict(time_limit=float("nan")), "--time-limit"),
    (dict(rollout_steps=0), "--rollout-steps"),
    (dict(bptt=0), "--bptt"),
    (dict(game=GameConfig(goal=GoalConfig(symmetric=True))), "--game.goal.symmetric and --game.goal.axial follow"),
    (dict(game=GameConfig(cameras=("front",))), "--game.cameras"),
    (dict(hindsight=True, vision=True), "--hindsight relabels Bob's turns by their end state"),
    (dict(opponent_share=1.0), "--opponent-share"),
    (dict(pool_size=0), "--pool-size"),
    (dict(pool_every=-1), "--pool-every"),
    (dict(eval_every=-1), "--eval-every"),
    (dict(eval_episodes=0), "--eval-episodes"),
    (dict(eval_envs=0), "--eval-envs"),
    (dict(eval_holdouts=("push-9",)), "--eval-holdouts: unknown holdout 'push-9'"),
    (dict(eval_holdouts=()), "--eval-holdouts must name at least one"),
    (dict(checkpoint_every=0), "--checkpoint-every"),
    (dict(dist_timeout=0.0), "--dist-timeout"),
    (dict(backend="physx"), "--backend must be one of mujoco, warp, bullet"),
    (dict(device="tpu:0"), "--device"),
    (dict(preset="huge"), "--preset"),
    (dict(ppo=PPOConfig(gamma=1.5)), "--ppo.gamma"),
    (dict(ppo=PPOConfig(gae_lambda=-0.1)), "--ppo.gae-lambda"),
    (dict(ppo=PPOConfig(lr=0.0)), "--ppo.lr"),
    (dict(ppo=PPOConfig(adam_eps=0.0)), "--ppo.adam-eps"),
    (dict(ppo=PPOConfig(adam_beta2=1.0)), "--ppo.adam-beta2"),
    (dict(ppo=PPOConfig(update_epochs=0)), "--ppo.update-epochs"),
    (dict(ppo=PPOConfig(num_minibatches=0)), "--ppo.num-minibatches"),
    (dict(ppo=PPOConfig(lr_warmup=-1)), "--ppo.lr-warmup"),
    (dict(device="cpu", ppo=PPOConfig(cuda_graphs=True)), "--ppo.cuda-graphs replays the Adam steps as CUDA graphs"),
    (dict(ppo=PPOConfig(clip_coef=0.0)), "--ppo.clip-coef"),
    (dict(ppo=PPOConfig(abc_clip=0.0)), "--ppo.abc-clip"),
    (dict(ppo=PPOConfig(max_grad_norm=0.0)), "--ppo.max-grad-norm"),
    (dict(ppo=PPOConfig(ent_coef=-0.01)), "--ppo.ent-coef"),
    (dict(ppo=PPOConfig(vf_coef=float("inf"))), "--ppo.vf-coef"),
    (dict(ppo=PPOConfig(abc_weight=-1.0)), "--ppo.abc-weight"),
    (dict(network=NetworkConfig(embed_size=0)), "--network.embed-size"),
    (dict(network=NetworkConfig(mlp_layers=0)), "--network.mlp-layers"),
    (dict(network=NetworkConfig(lstm_size=0)), "--network.lstm-size"),
    (dict(network=NetworkConfig(num_bins=7)), "--network.num-bins must be 11"),
    (dict(network=NetworkConfig(action_dims=4)), "--network.action-dims must be 6"),
]


@pytest.mark.parametrize(("change", "flag"), BAD_TRAIN, ids=[f for _, f in BAD_TRAIN])
def test_each_bad_training_option_is_named(change: dict[str, object], flag: str) -> None:
    cfg = dataclasses.replace(TrainConfig(), **change)
    with pytest.raises(ValueError, match="invalid training option") as e:
        validate_train_config(cfg)
    assert flag in str(e.value)
    assert len(train_config_problems(cfg)) == 1, "a bad option is reported once, and nothing else"


def test_every_problem_is_listed_in_one_line() -> None:
    cfg = dataclasses.replace(TrainConfig(), num_envs=0, rollout_steps=0, ppo=PPOConfig(num_minibatches=0))
    with pytest.raises(ValueError, match="invalid training options") as e:
        validate_train_config(cfg)
    message = str(e.value)
    assert all(f in message for f in ("--num-envs", "--rollout-steps", "--ppo.num-minibatches"))
    assert "\n" not in message


def test_holdouts_are_checked_only_when_evaluating() -> None:
    validate_train_config(dataclasses.replace(TrainConfig(), eval_every=0, eval_holdouts=("nope",)))


def test_types_that_slip_past_the_parser_are_refused() -> None:
    problems = train_config_problems(dataclasses.replace(TrainConfig(), num_envs=2.5, abc=True, rollout_steps=True))
    assert problems == ["--num-envs must be an integer >= 1, got 2.5", "--rollout-steps must be an integer >= 1, got True"]


def test_eval_options(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="--checkpoint: .*missing.pt does not exist"):
        validate_eval_config(EvalConfig(checkpoint=str(tmp_path / "missing.pt")))
    with pytest.raises(FileNotFoundError, match="holds no checkpoint.pt"):
        validate_eval_config(EvalConfig(checkpoint=str(tmp_path)))
    ckpt = tmp_path / "checkpoint.pt"
    ckpt.write_bytes(b"not loaded by validation")
    validate_eval_config(EvalConfig(checkpoint=str(tmp_path)))
    bad = EvalConfig(checkpoint=str(ckpt), holdout="juggle", episodes=0, num_envs=0, backend="physx", seed=-2,
                     modes=("argmax", "greedy"))
    with pytest.raises(ValueError) as e:
        validate_eval_config(bad)
    assert all(f in str(e.value) for f in ("--holdout", "--episodes", "--num-envs", "--backend", "--seed", "--modes"))
    with pytest.raises(ValueError, match="--modes"):
        validate_eval_config(EvalConfig(checkpoint=str(ckpt), modes=()))
    validate_eval_config(EvalConfig(checkpoint=str(ckpt), holdout="juggle", all=True))


def test_eval_command_validates_before_it_loads(tmp_path: Path) -> None:
    ckpt = tmp_path / "checkpoint.pt"
    ckpt.write_bytes(b"garbage that loading would reject")
    with pytest.raises(ValueError, match="--episodes"):
        eval_command(EvalConfig(checkpoint=str(ckpt), episodes=0))
    with pytest.raises(ValueError, match="cannot load checkpoint .*truncated or corrupt"):
        eval_command(EvalConfig(checkpoint=str(ckpt)))


@pytest.mark.parametrize(("changes", "message"), [
    (dict(vision=True), "--ppo.cuda-graphs graphs the state policy's Adam steps, not the hybrid's"),
    (dict(distributed=True), "--ppo.cuda-graphs: not with --distributed")])
def test_cuda_graphs_refuse_the_hybrid_and_ddp(changes: dict, message: str) -> None:
    """Beside the CUDA device it needs (which this machine may lack: that problem is the first test's)."""
    cfg = dataclasses.replace(TrainConfig(), ppo=PPOConfig(cuda_graphs=True), **changes)
    assert any(message in problem for problem in train_config_problems(cfg))
    assert not any(message in problem for problem in train_config_problems(dataclasses.replace(cfg, ppo=PPOConfig())))
