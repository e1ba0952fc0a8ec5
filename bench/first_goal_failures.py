"""Where a trained Bob fails a holdout's first goals: success by goal distance, direction and turn, and what a failed
turn ended with (block never moved, moved but off in position, on the spot but turned wrong).

`PYTHONPATH=. python bench/first_goal_failures.py BOB [--holdout push-1] [--worlds 200] [--backend mujoco] [--sampled]`
plays one first goal in each world (argmax actions unless --sampled) from the holdout's own initial states and
goals (seed 0) and prints the breakdowns; they point at the next lever for the learning issue (docs/results.md).
One-object holdouts and state-only Bobs; a world that faults is counted apart.
"""

from __future__ import annotations

import argparse

import torch

from asp.game.holdouts import load_holdout
from asp.game.holdouts.game import HoldoutGame, make_holdout_backend
from asp.game.rotations import rotation_distance
from asp.learn.evaluate import bob_policy, load_bob, observes_time_left

MOVED = 0.01
"""a block that ended this close to its start (m) was never really pushed"""


def first_goals(bob_path: str, holdout: str, worlds: int, backend: str, deterministic: bool) -> dict[str, torch.Tensor]:
    """Per world: the first goal's start and goal poses, whether it was solved, the turn's closest TCP approach to
    the block and closest block approach to the goal (with the rotation error there), and the block's final
    height and position and rotation errors."""
    device = torch.device("cpu")
    bob = load_bob(bob_path, device).eval()
    if bob.cameras:
        raise SystemExit(f"{bob_path}: a vision Bob (cameras {bob.cameras}); this script plays state-only Bobs")
    sim = make_holdout_backend(holdout, backend, num_envs=worlds, device=device, seed=0)
    game = HoldoutGame(sim, holdout, seed=0, auto_reset=False, time_left=observes_time_left(bob))  # reset: first goals
    symmetric = game.goal_cfg.symmetric
    policy = bob_policy(bob, worlds, device, deterministic, seed=0)
    s0 = sim.get_state()
    goal_quat = game.goals.quat[:, 0].clone()
    out = {"start": s0.obj_pos[:, 0].double(), "goal": game.goals.pos[:, 0].clone(),
           "rot_error_at_start": rotation_distance(s0.obj_quat[:, 0].double(), goal_quat, symmetric)}
    solved = torch.zeros(worlds, dtype=torch.bool)
    faulted = torch.zeros(worlds, dtype=torch.bool)
    done = torch.zeros(worlds, dtype=torch.bool)
    steps = torch.zeros(worlds, dtype=torch.long)
    closest = torch.full((worlds,), float("inf"), dtype=torch.float64)
    nearest = closest.clone()
    rot_at_nearest = torch.zeros(worlds, dtype=torch.float64)
    end_pos, end_quat = s0.obj_pos[:, 0].double().clone(), s0.obj_quat[:, 0].double().clone()
    start = torch.ones(worlds, dtype=torch.bool)
    with torch.no_grad():
        while not done.all():
            info = game.step(policy(game.observe().bob, start))
            start = torch.zeros_like(start)
            state = sim.get_state()
            tcp, _ = sim.tcp_pose()
            live = ~done
            closest = torch.where(live, torch.minimum(closest, (tcp.double() - state.obj_pos[:, 0].double()).norm(dim=-1)),
                                  closest)
            error = (state.obj_pos[:, 0].double() - out["goal"]).norm(dim=-1)
            closer = live & (error < nearest)
            nearest = torch.where(closer, error, nearest)
            rot_at_nearest = torch.where(closer, rotation_distance(state.obj_quat[:, 0].double(), goal_quat, symmetric),
                                         rot_at_nearest)
            steps += live.long()
            ended = live & (info.turn_end | info.episode_end)
            end_pos[ended] = state.obj_pos[ended, 0].double()
            end_quat[ended] = state.obj_quat[ended, 0].double()
            solved |= ended & info.bob_success
            faulted |= ended & info.faulted  # its world is already a fresh one: the poses above are not its end
            done |= ended
            game.active &= ~ended  # one goal a world
    out.update(solved=solved, faulted=faulted, steps=steps.double(), closest=closest, nearest=nearest,
               rot_at_nearest=rot_at_nearest, end_z=end_pos[:, 2], pos_error=(end_pos - out["goal"]).norm(dim=-1),
               moved=(end_pos - out["start"]).norm(dim=-1), rot_error=rotation_distance(end_quat, goal_quat, symmetric))
    return out


def median(values: torch.Tensor, pick: torch.Tensor) -> float:
    """The median of the picked values (nan where none is picked)."""
    return float(values[pick].median()) if pick.any() else float("nan")


def rate_by(name: str, values: torch.Tensor, solved: torch.Tensor, edges: list[float]) -> str:
    """Success in each bin of `values` between `edges`."""
    parts = []
    for low, high in zip(edges[:-1], edges[1:], strict=True):
        pick = (values >= low) & (values < high)
        if pick.any():
            parts.append(f"[{low:g}, {high:g}): {solved[pick].double().mean():.3f} ({int(pick.sum())})")
    return f"{name}: " + ", ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bob")
    parser.add_argument("--holdout", default="push-1")
    parser.add_argument("--worlds", type=int, default=200)
    parser.add_argument("--backend", default="mujoco")
    parser.add_argument("--sampled", action="store_true")
    args = parser.parse_args()
    holdout = load_holdout(args.holdout)
    if holdout.num_objects != 1:
        raise SystemExit(f"{args.holdout} has {holdout.num_objects} objects; this script reads one")
    r = first_goals(args.bob, args.holdout, args.worlds, args.backend, not args.sampled)
    goal_cfg = holdout.goal_config()
    pos_tol, rot_tol = goal_cfg.pos_threshold, goal_cfg.rot_threshold
    table_z = holdout.scene().table.height
    kept = ~r["faulted"]
    if r["faulted"].any():
        print(f"{int(r['faulted'].sum())} worlds faulted: left out below")
        r = {k: v[kept] for k, v in r.items()}
    solved = r["solved"]
    dist = (r["goal"] - r["start"])[:, :2].norm(dim=-1)
    outward = r["goal"][:, :2].norm(dim=-1) - r["start"][:, :2].norm(dim=-1)  # the arm's base is at the origin
    print(f"{args.bob}: {args.holdout} first goals, {'sampled' if args.sampled else 'argmax'}, {len(solved)} worlds: "
          f"success {solved.double().mean():.3f}; the block within {pos_tol:g} m of its goal at some step "
          f"{(r['nearest'] < pos_tol).double().mean():.3f}")
    print(rate_by("  goal distance (m)", dist, solved, [0.0, 0.1, 0.2, 0.3, 0.4, 1.0]))
    print(rate_by("  goal farther from the base by (m)", outward, solved, [-1.0, -0.2, -0.1, 0.0, 0.1, 0.2, 1.0]))
    print(rate_by("  rotation to make (rad)", r["rot_error_at_start"], solved, [0.0, rot_tol, 0.4, 0.6, 0.8, 1.1, 3.2]))
    failed = ~solved
    nf = int(failed.sum())
    if nf:
        never = failed & (r["moved"] < MOVED)
        off_pos = failed & ~never & (r["pos_error"] >= pos_tol)
        off_rot = failed & ~never & (r["pos_error"] < pos_tol) & (r["rot_error"] >= rot_tol)
        print(f"  {nf} failed: block never moved {int(never.sum())} (closest TCP approach median "
              f"{median(r['closest'], never):.3f} m), moved but off in position "
              f"{int(off_pos.sum())} (final error median {median(r['pos_error'], off_pos):.3f} m, nearest on the way "
              f"{median(r['nearest'], off_pos):.3f} m, there turned {median(r['rot_at_nearest'], off_pos):.2f} rad "
              f"off, {int((off_pos & (r['end_z'] < table_z)).sum())} off the table), "
              f"in place but turned wrong {int(off_rot.sum())}, other {nf - int(never.sum() + off_pos.sum() + off_rot.sum())}")
    steps = r["steps"]
    print(f"  solved in a median {median(steps, solved):.0f} steps (the goal's timeout "
          f"{holdout.bob_steps_per_object}); solved within 50 steps (blocks1's training turn) "
          f"{(solved & (steps <= 50)).double().mean():.3f}, within 100 {(solved & (steps <= 100)).double().mean():.3f}")


if __name__ == "__main__":
    main()
