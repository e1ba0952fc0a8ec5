"""A fixed seed gives the same training on the CPU as the recorded one (issue 11: speed-ups change nothing).

The fixture was written at commit 6c0217f, before the per-step collection went sync-free, and matched after it;
it was regenerated for three changes of the trajectories by design: the native MuJoCo gripper law (issue 12),
the joint-speed limit on the arm's targets, and the controller's float path for a few worlds (issue 12: the targets'
last bits; the game metrics stayed equal, one bias moved 1.05e-4). The compiled controller that replaced the float
path (session 24) computes the same bits, and matched without a change. Regenerate it only for a deliberate change of behaviour:
`PYTHONPATH=. .venv/bin/python -m tests.learn.test_same_metrics`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from asp.game.game import ALICE, BOB, SelfPlayGame
from asp.game.rewards import RewardConfig
from asp.learn.checkpoint import load_checkpoint
from asp.learn.trainer import train
from tests.game.helpers import OUT_OF_ZONE_XY, SPOTS, copy_goal, place
from tests.learn.test_trainer import tiny_config, tiny_game

FIXTURE = Path(__file__).parent / "data" / "same_metrics.json"
RUNS = {
    "opponents": dict(num_envs=4, opponent_share=0.5, checkpoint_every=2, total_env_steps=4 * 12 * 6),
    "two_blocks_timestep": dict(num_envs=3, num_objects=2, lettered=True, game=tiny_game(reward=RewardConfig("timestep")),
                                checkpoint_every=10, total_env_steps=3 * 12 * 4),
}
VOLATILE = ("time", "_per_s")
"""metric names that measure the machine, not the run"""
NEW = {"game/fault_rate", "game/alice_goals",
       *(f"game/faults_{k}" for k in ("nonfinite", "speed", "outside_world", "bad_quat", "engine"))}
"""metrics added since the fixture was recorded (issue 11: each fault kind apart; the count under goal_validity)"""


EXACT = ("game/", "update", "env_steps", "/steps", "/adam_steps", "bob/demos")
"""what the actions alone decide: equal to the last bit. The losses and weights may differ in the last
bits: the networks now run on each role's fixed group of envs, not on just the acting ones, and a CPU
matmul's rounding depends on the batch size (measured: ~1e-7 relative on one step's values)."""
RTOL, ATOL = 1e-5, 1e-5
WEIGHT_RTOL, WEIGHT_ATOL = 1e-3, 1e-4
"""Adam turns those last bits of near-zero gradients into ~1e-5 in the policy head's bias after a few updates"""


def weights(checkpoint: Path) -> dict[str, list[float]]:
    """Sum and sum of magnitudes of each weight and normalizer of both roles in a run's checkpoint."""
    out = {}
    for role, ppo in sorted(load_checkpoint(checkpoint)["ppo"].items()):
        for name, t in sorted(ppo["agent"].items()):
            t = t.detach().double()
            out[f"{role}/{name}"] = [float(t.sum()), float(t.abs().sum())]
    return out


def scripted_help(monkeypatch: pytest.MonkeyPatch) -> None:
    """Random players never move a block in a few steps: on a fixed schedule Alice's last step puts block 0
    somewhere (in or out of the zone) and Bob's first step solves the goal, so every game outcome occurs."""
    step = SelfPlayGame.step
    calls = [0]

    def helped(game: SelfPlayGame, action: torch.Tensor):
        calls[0] += 1
        last = (game.role == ALICE) & (game.turn_step == game.config.alice_steps - 1)
        for e in last.nonzero().flatten().tolist():
            place(game.sim, [e], 0, (*SPOTS, OUT_OF_ZONE_XY)[(e + calls[0]) % 5])
        first = (game.role == BOB) & (game.turn_step == 0)
        copy_goal(game, [e for e in first.nonzero().flatten().tolist() if (e + calls[0]) % 3 == 0])
        return step(game, action)

    monkeypatch.setattr(SelfPlayGame, "step", helped)


def record(name: str, run_dir: Path) -> dict[str, object]:
    """The metric rows (machine-dependent keys dropped) and the final weights' digest of one short run."""
    torch.set_num_threads(1)
    cfg = tiny_config(run_dir=str(run_dir), **RUNS[name])
    with pytest.MonkeyPatch.context() as mp:
        scripted_help(mp)
        out = train(cfg)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    rows = [{k: v for k, v in r.items() if not any(s in k for s in VOLATILE)} for r in rows]
    return {"rows": rows, "weights": weights(out / "checkpoint.pt")}


def _same(key: str, a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        if not any(e in key for e in EXACT):
            return math.isclose(a, b, rel_tol=RTOL, abs_tol=ATOL)
    return a == b


@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_fixed_seed_gives_the_recorded_metrics_and_weights(name: str, tmp_path: Path) -> None:
    want = json.loads(FIXTURE.read_text())[name]
    got = record(name, tmp_path / "run")
    assert len(got["rows"]) == len(want["rows"])
    for i, (g, w) in enumerate(zip(got["rows"], want["rows"], strict=True)):
        assert w.keys() <= g.keys(), f"row {i}: metrics lost: {sorted(w.keys() - g.keys())}"
        assert all(k in NEW for k in g.keys() - w.keys()), f"row {i}: new metrics {sorted(g.keys() - w.keys())}"
        diff = {k: (g[k], w[k]) for k in w if not _same(k, g[k], w[k])}
        assert not diff, f"row {i} (update {w.get('update')}): {diff}"
    assert got["weights"].keys() == want["weights"].keys()
    for name, w in want["weights"].items():
        assert all(math.isclose(a, b, rel_tol=WEIGHT_RTOL, abs_tol=WEIGHT_ATOL) for a, b in zip(got["weights"][name], w, strict=True)), \
            f"{name}: {got['weights'][name]} != {w}"


def main() -> None:
    """Write the fixture from the current code."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        data = {name: record(name, Path(tmp) / name) for name in sorted(RUNS)}
    FIXTURE.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {FIXTURE}")


if __name__ == "__main__":
    main()
