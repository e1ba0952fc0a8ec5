"""The gates' near-block task itself: where its turns start and when they time out (bench/selfplay_ab.py's probes)."""

from __future__ import annotations

import torch

from asp.actions import ACTION_DIM, bins_to_actions
from tests.learn.tasks import TCP_GAP, NearBlockPush, goal_sensitivity, small_bob, turn_outcomes


def _tcp_to_block(task: NearBlockPush) -> torch.Tensor:
    tcp, _ = task.sim.tcp_pose()
    return (tcp[:, :2].double() - task.sim.get_state().obj_pos[:, 0, :2].double()).norm(dim=-1)


def test_turns_start_beside_the_block_or_at_home() -> None:
    beside = NearBlockPush(4, seed=3)
    assert torch.allclose(_tcp_to_block(beside), torch.full((4,), TCP_GAP, dtype=torch.float64), atol=2e-3)
    home = NearBlockPush(4, seed=3, from_home=True, spread=0.8, reach=(0.04, 0.15), turn=0.8)
    assert (_tcp_to_block(home) > 0.1).all(), "the home pose is far from every start's block"
    fingers = home.sim.get_state().finger_qpos
    assert (fingers.abs() < beside.sim.get_state().finger_qpos.abs()).all(), "open at home, closed beside the block"


def test_turns_end_at_their_timeout() -> None:
    task = NearBlockPush(2, seed=0, from_home=True, timeout=3)
    idle = bins_to_actions(torch.full((2, ACTION_DIM), 5))  # the middle bin: hold still
    ends = [task.step(idle)[1].clone() for _ in range(3)]
    assert not ends[0].any() and not ends[1].any() and ends[2].all()


def test_closest_approach_tells_a_start_beside_the_block_from_one_at_home() -> None:
    bob = small_bob()
    beside = turn_outcomes(NearBlockPush(4, seed=1), bob, steps=30).closest
    home = turn_outcomes(NearBlockPush(4, seed=1, from_home=True, timeout=10), bob, steps=20).closest
    assert beside <= TCP_GAP + 1e-3 < 0.1 < home


class _GoalAtTheBlock(NearBlockPush):
    """Goals where the blocks lie, as if a turn had started 0.1 m away: a turn that leaves the block is all done."""

    def reset(self, which: torch.Tensor) -> None:
        super().reset(which)
        self.goal_pos[which] = self.sim.get_state().obj_pos.double()[which]
        self.start_gap[which] = 0.1


def test_progress_and_placement_measure_the_block_against_its_goal() -> None:
    bob = small_bob()
    untouched = turn_outcomes(NearBlockPush(2, seed=0, from_home=True, timeout=2), bob, steps=2)
    assert untouched.placed == 0.0 and abs(untouched.progress) < 0.05, "a block nobody reached stays where it was"
    there = turn_outcomes(_GoalAtTheBlock(2, seed=0, from_home=True, timeout=2), bob, steps=2)
    assert there.placed == 1.0 and there.progress > 0.95


def test_outward_tells_pushes_away_from_the_centre_from_pushes_towards_it() -> None:
    task = NearBlockPush(16, seed=2)
    t = task.spec.table
    block = task.sim.get_state().obj_pos[:, 0, :2].double()
    from_centre = (block - torch.tensor([t.area_center_x, t.area_center_y], dtype=torch.float64)).norm(dim=-1)
    centred = (from_centre - TCP_GAP).abs() < 1e-3  # started at the centre: the push leads straight out
    assert centred.any() and torch.allclose(task.outward[centred], torch.ones(int(centred.sum()), dtype=torch.float64))
    assert (task.outward[~centred] < 0).any(), "a block beside the centre pushed across it is pushed inward"


def test_goal_sensitivity_is_zero_only_where_the_mirrored_goal_is_the_goal() -> None:
    bob = small_bob()
    torch.nn.init.normal_(bob.policy.head.weight)  # an untrained head is near uniform, whatever the goal
    assert goal_sensitivity(_GoalAtTheBlock(4, seed=0), bob, steps=1).kl == 0.0, "a goal at the block mirrors onto itself"
    told = goal_sensitivity(NearBlockPush(4, seed=0), bob, steps=3)
    assert 1e-4 < told.kl and 0.1 < told.from_uniform
    assert goal_sensitivity(NearBlockPush(4, seed=0), small_bob(), steps=3).from_uniform < 1e-3, "untrained: uniform"
