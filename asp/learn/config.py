"""Training configuration (`asp train --help` is generated from these field docstrings) and presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from asp.game.game import ALICE, GameConfig
from asp.game.observations import BOB_OBJECT_DIM, BOB_ROBOT_DIM, OBJECT_DIM, ROBOT_DIM
from asp.learn.networks import NetworkConfig
from asp.learn.ppo import PPOConfig
from asp.scene import SceneSpec, blocks, meshes


@dataclass
class TrainConfig:
    """Asymmetric self-play training of Alice and Bob (PPO + ABC) on one backend."""

    backend: str = "mujoco"
    """physics engine: mujoco, warp or bullet"""
    device: str = "auto"
    """torch device of the worlds and networks: auto = cuda for warp when a GPU is present, else cpu"""
    num_envs: int = 8
    """worlds played in parallel (each its own self-play episode)"""
    num_objects: int = 1
    """objects on the table during training (blocks: 1..8, meshes: 1..10)"""
    lettered: bool = False
    """lettered blocks with goals compared in full rotation (what the flip holdout asks); plain blocks
    compare rotations up to the cube's 24 symmetries"""
    objects: str = "blocks"
    """blocks, or meshes (asp.scene.meshes: goals in full rotation, axially alike objects by tilt)"""
    mesh_source: str = "random"
    """meshes: random (pybullet_data's random objects, the ShapeNet stand-in, drawn by --seed), named or built"""
    seed: int = 0
    """seed of the worlds, the game, the networks and the action sampling"""
    total_env_steps: int = 200_000
    """stop after this many environment control steps (all envs of all processes together)"""
    time_limit: float = 0.0
    """seconds of wall-clock after which training stops cleanly with a checkpoint (0: none)"""
    rollout_steps: int = 128
    """control steps per env between updates"""
    bptt: int = 32
    """truncated backpropagation-through-time length (chunks of one role's steps)"""
    game: GameConfig = field(default_factory=GameConfig)
    """the self-play game's rules (paper defaults: --game.alice-steps 100, --game.bob-steps-per-object 200,
    --game.goals-per-episode 5, 1 being the "single goal" ablation; --game.reward.variant timestep is
    Sukhbaatar et al.'s time-based Alice reward); goal.symmetric and goal.axial follow the scene"""
    abc: bool = True
    """train Bob with Alice behavioural cloning; False is the "no ABC" ablation"""
    demo_filter: bool = True
    """ABC only on goals Bob failed (paper); False is the "no demonstration filter" ablation"""
    stagger_starts: bool = False
    """a collection aid, not in the paper: after every fresh start (the run's, and each checkpoint's) each env's first
    Alice turn is cut to a random 1..T steps, so that turns end spread over the rollouts instead of in waves of
    every world at once (the paper's asynchronous workers never start together)"""
    async_update: bool = False
    """a speed switch (issue 11): each rollout's update runs on a thread (and CUDA stream) of its own beside the next
    rollout's collection, which acts with the weights one update older (a policy lag of one, as asynchronous PPO
    has; PPO's ratios use the acting policy's probabilities); one process only"""
    hindsight: bool = False
    """a training aid, not in the paper: Bob also clones his own timed-out turns, relabelled with where he left the
    objects as their goal (where that is a valid goal), beside Alice's demonstrations"""
    opponent_share: float = 0.2
    """share of games against a past version of the opponent (paper: 20%)"""
    pool_size: int = 8
    """past Alice and Bob snapshots kept for those games"""
    pool_every: int = 10
    """updates between snapshots added to the pool"""
    eval_every: int = 10
    """updates between holdout evaluations (0: never)"""
    eval_holdouts: tuple[str, ...] = ("push-1",)
    """holdouts evaluated during training"""
    eval_episodes: int = 10
    """episodes per holdout evaluation"""
    eval_envs: int = 2
    """worlds used by the holdout evaluation"""
    checkpoint_every: int = 50
    """updates between checkpoints (always one at the end); each starts fresh episodes in every world,
    so that a resumed run continues exactly as the uninterrupted one would"""
    run_dir: str = ""
    """where logs and checkpoints go (default runs/<backend>-<preset>-<time>)"""
    resume: str = ""
    """a run directory to continue from its last checkpoint"""
    init_from: str = ""
    """an export made with --with-alice, or a training checkpoint / run directory, whose Alice and Bob weights
    (policy, value and normalizers) a new run starts from; the optimizer, opponent pool and counters start fresh
    (not with --resume, which continues a run's own checkpoint)"""
    init_from_state: bool = False
    """a training aid, not in the paper (off by default): --init-from names a state-only run's agents and this --vision
    run starts from them. Every state weight is copied; the first MLP layers' columns for the image features are zero,
    so the hybrid first acts as the state policy did; the CNN starts fresh"""
    force: bool = False
    """start over in a used --run-dir: its earlier run's checkpoint.pt, metrics.jsonl, config.json and tb/ are removed"""
    preset: str = "custom"
    """the preset these values started from (recorded in the run)"""
    progress: bool = True
    """show a progress bar"""
    distributed: bool = False
    """data-parallel over torchrun's processes (torchrun --nproc-per-node N -m asp train --distributed ...): one per GPU (NCCL; more processes than GPUs share them over gloo) or CPU share (gloo), each with its own num_envs worlds and seed, DDP averaging the gradients; rank 0 logs, evaluates and checkpoints"""
    dist_timeout: float = 300.0
    """seconds a distributed rank waits for the others before the job fails (a dead or hung rank); must exceed rank 0's holdout evaluation and checkpoint time"""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO and ABC hyperparameters (paper defaults)"""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    """network sizes"""
    vision: bool = False
    """the hybrid policy: the game renders the front and wrist cameras (Bob also sees the goal image) and both roles
    take them through the IMPALA CNN (sized by --network.vision.*), fused with the state before the LSTM"""
    image_size: tuple[int, int] = (64, 64)
    """(height, width) of the camera images: the scene renders at this size (what the networks see with --vision)"""


PRESETS: dict[str, dict[str, object]] = {
    "smoke": dict(num_envs=4, total_env_steps=6_000, rollout_steps=64,
                  game=GameConfig(alice_steps=20, bob_steps_per_object=40, goals_per_episode=2), eval_every=4, eval_episodes=4, checkpoint_every=4, pool_every=3,
                  network=NetworkConfig(embed_size=64, hidden_size=64, lstm_size=64)),
    # GPU presets: short rollouts give several Adam steps a second (docs/results.md: at 32 steps collection took 4.1
    # of the 5.3 s an update on the H100, 16 halves it). blocks1 also plays the turns and the single goal that made
    # Bob learn on an H200 (session 12): Alice and Bob 50 steps, one goal an episode, Adam steps that follow the data
    # (--ppo.minibatch-steps); the paper's 100/200-step turns and five goals (the flags' defaults) left his
    # policy near uniform over as many updates. nudge-1 (goals 4-15 cm away, where a random Alice's lie) moves before
    # push-1 does. An evaluation of the four holdouts takes ~160 s on the GPU, so one every 200 updates (~10 min)
    # leaves most of the time to training. 16,384 worlds with Adam steps of 16,384 steps, staggered starts and lr
    # 1e-3 from the first update: the only from-scratch run that did not stall (session 19, push-1 0.853 after
    # 22.6 H100-minutes; at lr 2e-3 two runs stalled near 0.42; session 12's 4,096 worlds: 0.153 after 12.5 minutes).
    "blocks1": dict(num_envs=16384, num_objects=1, total_env_steps=200_000_000, rollout_steps=16, bptt=16,
                    eval_every=200, checkpoint_every=100, eval_episodes=100, eval_envs=100, stagger_starts=True,
                    eval_holdouts=("nudge-1", "push-1", "flip", "pick-and-place"),
                    game=GameConfig(alice_steps=50, bob_steps_per_object=50, goals_per_episode=1),
                    ppo=PPOConfig(lr=1e-3, minibatch_steps=16384)),
    "blocks2": dict(num_envs=4096, num_objects=2, total_env_steps=500_000_000, rollout_steps=16, bptt=16, eval_every=100,
                    checkpoint_every=100,
                    eval_episodes=100, eval_envs=100, eval_holdouts=("push-2", "stack-2"),
                    ppo=PPOConfig(lr=1e-3, num_minibatches=8)),
    # The paper's main run, with pybullet_data's random meshes standing in for ShapeNet's.
    "shapenet": dict(num_envs=4096, objects="meshes", mesh_source="random", num_objects=8,
                     total_env_steps=1_000_000_000, rollout_steps=16, bptt=16, eval_every=100,
                     checkpoint_every=100, eval_episodes=100, eval_envs=100,
                     eval_holdouts=("pick-and-place-ycb", "table-setting", "domino"),
                     ppo=PPOConfig(lr=1e-3, num_minibatches=8)),
}


ALICE_CAMERAS = ("front", "wrist")
"""the cameras of the hybrid policy's Alice: the current state from the front and from the wrist"""
BOB_CAMERAS = (*ALICE_CAMERAS, "goal")
"""Bob's: Alice's and the front camera on his goal with the robot hidden"""


def role_cameras(cfg: TrainConfig, role: int) -> tuple[str, ...]:
    """The image observations a role's networks take: none for the state policy, else ALICE_ or BOB_CAMERAS."""
    if not cfg.vision:
        return ()
    return ALICE_CAMERAS if role == ALICE else BOB_CAMERAS


def role_dims(cfg: TrainConfig, role: int) -> tuple[int, int]:
    """(robot, object) features a role observes: Alice's rows, or Bob's with the goal (and the time left)."""
    if role == ALICE:
        return ROBOT_DIM, OBJECT_DIM
    return BOB_ROBOT_DIM if cfg.game.bob_time_left else ROBOT_DIM, BOB_OBJECT_DIM


def train_scene(cfg: TrainConfig) -> SceneSpec:
    """The scene a run trains in: --num-objects blocks, or meshes of --mesh-source drawn by --seed."""
    if cfg.objects == "meshes":
        return meshes(cfg.num_objects, source=cfg.mesh_source, seed=cfg.seed, image_size=cfg.image_size)
    return blocks(cfg.num_objects, lettered=cfg.lettered, image_size=cfg.image_size)


def train_game(cfg: TrainConfig, spec: SceneSpec) -> GameConfig:
    """The run's game rules, with the goal comparison its scene asks for: plain blocks' faces alike, lettered
    blocks and meshes in full rotation, axially alike meshes by their tilt; with --vision the hybrid policy's cameras."""
    axial = tuple(o.symmetry == "axial" for o in spec.objects) if cfg.objects == "meshes" else ()
    goal = dataclasses.replace(cfg.game.goal, symmetric=not cfg.lettered and cfg.objects == "blocks", axial=axial)
    return dataclasses.replace(cfg.game, goal=goal, cameras=ALICE_CAMERAS if cfg.vision else ())


def preset(name: str) -> TrainConfig:
    """The TrainConfig of a named preset (smoke, blocks1, blocks2, shapenet)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return dataclasses.replace(TrainConfig(), preset=name, **PRESETS[name])


@dataclass
class EvalConfig:
    """Bob's zero-shot success on holdout tasks, from a training checkpoint."""

    checkpoint: str
    """checkpoint.pt of a run (or the run directory)"""
    holdout: str = "push-1"
    """holdout task name"""
    all: bool = False
    """evaluate every holdout instead of one"""
    episodes: int = 100
    """episodes per holdout"""
    backend: str = "mujoco"
    """physics engine"""
    num_envs: int = 10
    """worlds in parallel"""
    device: str = "auto"
    """torch device (auto: cuda for warp when present)"""
    seed: int = 0
    """seed of the holdout's initial states and goals"""
    modes: tuple[str, ...] = ("argmax", "sampled")
    """how Bob picks actions: argmax (each head's most likely bin) and/or sampled (from the policy)"""
    json: str = ""
    """also write the results to this JSON file, rewritten after each holdout (for plots and comparisons)"""


def parse_train_args(argv: list[str]) -> TrainConfig:
    """`asp train [--preset NAME] [overrides]`: the preset's values as defaults for tyro's parser (train() checks them)."""
    import tyro

    name = "custom"
    rest = list(argv)
    for i, arg in enumerate(rest):
        if arg == "--preset" and i + 1 < len(rest):
            name = rest[i + 1]
            del rest[i : i + 2]
            break
        if arg.startswith("--preset="):
            name = arg.split("=", 1)[1]
            del rest[i]
            break
    if name == "custom":
        name = _resumed_preset(rest)
    default = TrainConfig() if name == "custom" else preset(name)
    cfg = tyro.cli(TrainConfig, default=default, args=rest, prog="asp train",
                   description=f"Train Alice and Bob by asymmetric self-play. --preset {{{','.join(PRESETS)}}} "
                               "sets the defaults below.")
    return cfg


def _resumed_preset(argv: list[str]) -> str:
    """The preset of the run that --resume names ("custom" without one), whose values are then the parser's defaults:
    a resume's option counts as given where it differs from them (checkpoint.resume_config), so that a blocks1 run
    resumed with --game.bob-steps-per-object 200 takes it although 200 is TrainConfig's own default."""
    from asp.learn.checkpoint import load_run_config

    paths = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--resume"] + \
        [a.split("=", 1)[1] for a in argv if a.startswith("--resume=")]
    try:
        name = load_run_config(Path(paths[0])).preset if paths else "custom"
    except (OSError, ValueError):  # no run there: train() says so
        return "custom"
    return name if name in PRESETS else "custom"
