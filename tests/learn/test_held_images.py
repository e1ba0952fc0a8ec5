"""Bob's goal image is one a turn: a minibatch carries each turn's image once (storage.held_frames), and an update
that encodes each once trains as one that encodes every step's copy."""

from __future__ import annotations

import copy

import torch

from asp.learn.networks import ActorCritic, NetworkConfig
from asp.learn.ppo import PPO, PPOConfig
from asp.learn.storage import DemoStorage, RolloutStorage, held_frames
from asp.learn.vision import VisionConfig

SIZE = (12, 12)
NET = NetworkConfig(embed_size=8, hidden_size=8, mlp_layers=1, lstm_size=8,
                    vision=VisionConfig(channels=(4,), blocks_per_stage=1, embed_size=6))
T, N, ROBOT, OBJ = 6, 5, 7, 9


def test_held_frames_index_each_turns_image_once() -> None:
    turns = torch.tensor([[3, 7], [3, 8], [4, 8], [4, 8]])  # (T, B): column 0 changes turn at t=2, column 1 at t=1
    sel, frame = held_frames(turns)
    assert sel.tolist() == [0, 1, 3, 4]  # flat steps t * B + b of (0,0), (0,1), (1,1), (2,0)
    assert frame.tolist() == [[0, 1], [0, 2], [3, 2], [3, 2]]


def _images(*lead: int, g: torch.Generator) -> torch.Tensor:
    return torch.randint(0, 256, (*lead, *SIZE, 3), generator=g, dtype=torch.uint8)


def _obs(steps: int, cols: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    return {"robot": torch.randn(steps, cols, ROBOT, generator=g), "objects": torch.randn(steps, cols, 1, OBJ, generator=g),
            "obj_mask": torch.ones(steps, cols, 1, dtype=torch.bool), "front": _images(steps, cols, g=g)}


def _storage(g: torch.Generator) -> RolloutStorage:
    """(T, N) steps whose goal image changes with the turn, at other steps in each column."""
    obs = _obs(T, N, g)
    turns = (torch.rand(T, N, generator=g) < 0.3).long().cumsum(0) + 10 * torch.arange(N)
    goal_of_turn = _images(int(turns.max()) + 1, g=g)
    obs["goal"] = goal_of_turn[turns]
    zeros = torch.zeros(T, N)
    return RolloutStorage(obs=obs, actions=torch.randint(0, 11, (T, N, 6), generator=g), logp=zeros - 14.0,
                          values=zeros, rewards=zeros, starts=torch.zeros(T, N, dtype=torch.bool),
                          mask=torch.ones(T, N, dtype=torch.bool), advantages=torch.randn(T, N, generator=g),
                          returns=torch.randn(T, N, generator=g),
                          initial_state=ActorCritic(ROBOT, OBJ, NET).initial_state(N), turns=turns, held=("goal",))


def _demos(g: torch.Generator, held: tuple[str, ...]) -> DemoStorage:
    """4 demos of 5 steps, each with its own goal image, the last two shorter (padded with zero images)."""
    obs = _obs(5, 4, g)
    obs["goal"] = _images(4, g=g).unsqueeze(0).repeat(5, 1, 1, 1, 1)
    mask = torch.ones(5, 4, dtype=torch.bool)
    mask[3:, 2:] = False
    obs["goal"][3:, 2:] = 0
    return DemoStorage(obs, torch.randint(0, 11, (5, 4, 6), generator=g), mask, held=held)


def test_a_minibatchs_frames_put_back_are_the_storages_images() -> None:
    storage = _storage(torch.Generator().manual_seed(0))
    for mb in storage.minibatches(2, torch.Generator().manual_seed(1)):
        frames, frame = mb.obs["goal"], mb.obs["goal_frame"]
        assert frame.shape == mb.mask.shape and frames.shape[0] < frame.numel()
        assert torch.equal(frames[frame], storage.obs["goal"][:, mb.env_ids])


def test_updates_on_held_frames_train_as_every_steps_copy() -> None:
    torch.manual_seed(0)
    agent = ActorCritic(ROBOT, OBJ, NET, cameras=("front", "goal"), image_size=SIZE)
    trained = []
    for held in (("goal",), ()):
        g = torch.Generator().manual_seed(2)
        storage, demos = _storage(g), _demos(g, held)
        storage.held = held
        ppo = PPO(copy.deepcopy(agent), PPOConfig(num_minibatches=2, update_normalizers=False, lr=1e-2))
        for _ in range(2):
            demos.logp = None
            ppo.update(storage, demos)
        trained.append(ppo.agent.state_dict())
    for name, value in trained[0].items():
        assert torch.allclose(value, trained[1][name], atol=1e-5), name
    moved = [name for name, value in trained[0].items() if name.startswith("vision.")
             and not torch.equal(value, agent.state_dict()[name])]
    assert moved, "the CNN trained"
