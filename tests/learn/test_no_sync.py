"""No host synchronisation in the per-step collection loop (issue 11): the game and trainer code never
wait for the device between two updates.

On the CPU a counter catches every call that would make a CUDA device wait (reading a value, a
data-dependent shape: item, tolist, bool, nonzero, boolean-mask indexing, unique, ...) when it is made
from the game's or the learner's collection code; the engines' own CPU internals are not counted. On a
GPU, torch's sync debug mode reports every real synchronisation.
"""

from __future__ import annotations

import sys
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
from torch.overrides import TorchFunctionMode

from asp.learn.ppo import PPOConfig
from asp.learn.trainer import Trainer
from tests.learn.test_same_metrics import scripted_help
from tests.learn.test_trainer import tiny_config

ROOT = Path(__file__).resolve().parents[2] / "asp"
WATCHED = (ROOT / "game", ROOT / "learn" / "trainer.py", ROOT / "learn" / "buffer.py", ROOT / "learn" / "storage.py",
           ROOT / "learn" / "networks.py")
"""the collection code path: the game, the trainer, its storage and the policies' inference (not the backends:
a CPU engine reads its own data; tests/backends/test_warp.py checks the GPU one)"""

READS = {"item", "tolist", "__bool__", "__int__", "__float__", "__index__", "nonzero", "argwhere", "numpy", "cpu",
         "unique", "unique_consecutive", "masked_select", "nonzero_static"}
"""torch functions and Tensor methods that read device values on the host or size their result from them"""
TORCH = Path(torch.__file__).resolve().parent


def _watched(filename: str, watched: tuple[Path, ...] = WATCHED) -> bool:
    path = Path(filename).resolve()
    return any(path == w or w in path.parents for w in watched)


def _has_bool_index(index: object) -> bool:
    items = index if isinstance(index, tuple) else (index,)
    return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in items)


def _syncs(func: Callable[..., object], args: tuple[object, ...], kwargs: dict[str, object]) -> str | None:
    """What in this torch call would synchronise a CUDA device, if anything."""
    name = getattr(func, "__name__", "")
    if name in READS:
        return name
    if name == "where" and len(args) + len(kwargs) == 1:
        return "where(cond)"
    if name in ("__getitem__", "__setitem__") and _has_bool_index(args[1]):
        return f"{name}[bool mask]"
    if name == "repeat_interleave" and "output_size" not in kwargs:
        return name
    return None


class SyncCounter(TorchFunctionMode):
    """Where (file:line) the watched code (default WATCHED; None: any) called something that synchronises a CUDA device."""

    def __init__(self, watched: tuple[Path, ...] | None = WATCHED) -> None:
        super().__init__()
        self.watched = watched
        self.calls: list[str] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):  # noqa: ANN001, ANN204
        kwargs = kwargs or {}
        what = _syncs(func, args, kwargs)
        if what is not None:
            frame = sys._getframe(1)
            while frame is not None and TORCH in Path(frame.f_code.co_filename).resolve().parents:
                frame = frame.f_back
            if frame is not None and (self.watched is None or _watched(frame.f_code.co_filename, self.watched)):
                self.calls.append(f"{Path(frame.f_code.co_filename).name}:{frame.f_lineno} {what}")
        return func(*args, **kwargs)


@contextmanager
def cuda_sync_warnings() -> Iterator[list[warnings.WarningMessage]]:
    """The warnings of the duration, under torch's sync debug mode: one for each synchronisation (CUDA only)."""
    torch.cuda.synchronize()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            yield seen
        finally:
            torch.cuda.set_sync_debug_mode("default")


def sync_lines(seen: list[warnings.WarningMessage]) -> Counter[str]:
    """The synchronisations among `seen`, counted by the line (file:line) that made them."""
    return Counter(f"{Path(w.filename).name}:{w.lineno}" for w in seen if "synchroniz" in str(w.message))


@contextmanager
def count_syncs(watched: tuple[Path, ...] | None = WATCHED) -> Iterator[SyncCounter]:
    """Count, for the duration, the synchronising torch calls that watched code (None: any code) makes."""
    with SyncCounter(watched) as counter:
        yield counter


def _helped_trainer(mp: pytest.MonkeyPatch, **kw: object) -> Trainer:
    scripted_help(mp)
    return Trainer(tiny_config(num_envs=4, opponent_share=0.5, **kw))


def test_the_counter_sees_a_sync_in_watched_code() -> None:
    from asp.game import goals

    with count_syncs() as counter:
        goals.all_at_goal(torch.ones(2, 1, dtype=torch.bool), torch.ones(2, 1, dtype=torch.bool))
        _ = torch.ones(3)[torch.ones(3, dtype=torch.bool)]
    assert counter.calls == [], "test code is not watched"
    flag = torch.ones(1, dtype=torch.bool)
    with count_syncs() as counter:
        exec(compile("bool(flag); flag.nonzero(); flag[flag]", str(ROOT / "game" / "goals.py"), "exec"), {"flag": flag})
    assert [c.split(maxsplit=1)[1] for c in counter.calls] == ["__bool__", "nonzero", "__getitem__[bool mask]"], \
        counter.calls


def _collect(trainer: Trainer, rollouts: int = 3) -> list[str]:
    calls = []
    for _ in range(rollouts):
        with count_syncs() as counter:
            for _ in range(trainer.cfg.rollout_steps):
                trainer.collect_step()
        calls += counter.calls
        trainer.update()
    assert trainer.game.metrics()["bob_goals"] > 0, "the window must hold Bob's turns and turn changes"
    return calls


@pytest.mark.parametrize("lettered", [False, True])
def test_collect_steps_never_read_the_device(lettered: bool) -> None:
    """On the mujoco backend's own set_state_where (its host read of the mask is the CPU engine's, not watched)."""
    with pytest.MonkeyPatch.context() as mp:
        trainer = _helped_trainer(mp, lettered=lettered, num_objects=2)
        assert callable(trainer.sim.set_state_where)
        calls = _collect(trainer)
    assert calls == [], "\n".join(calls)


def _cuda_trainer(mp: pytest.MonkeyPatch, **kw: object) -> Trainer:
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device: the CPU counter above stands in")
    pytest.importorskip("mujoco_warp")
    scripted_help(mp)
    return Trainer(tiny_config(backend="warp", device="cuda", num_envs=64, opponent_share=0.5, **kw))


def test_no_sync_from_game_or_trainer_on_cuda() -> None:
    """torch's sync debug mode, warnings attributed to the line that synchronised: none in watched code; and no
    LSTM whose weights cuDNN must compact at every call (the first collection step plays the past agents)."""
    with pytest.MonkeyPatch.context() as mp:
        trainer = _cuda_trainer(mp)
        with warnings.catch_warnings(record=True) as first:
            warnings.simplefilter("always")
            trainer.collect_step()
        with cuda_sync_warnings() as seen:
            for _ in range(trainer.cfg.rollout_steps - 1):
                trainer.collect_step()
    ours = [f"{Path(w.filename).name}:{w.lineno}" for w in seen if _watched(w.filename)]
    assert not ours, f"synchronising lines: {sorted(set(ours))}"
    apart = [str(w.message) for w in first if "contiguous chunk" in str(w.message)]
    assert not apart, f"an LSTM's weights lie apart (cuDNN compacts them at every call): {apart[0]}"


def test_adam_steps_never_wait_on_cuda() -> None:
    """An update's reads of the device come a fixed few times a role (the host copy of the resets, the
    normalizers, the metrics), never once an Adam step: with 40 Adam steps or more, no line of the learner reads it
    once in four of them (at c364665 three lines read it once an Adam step: the LSTM plan's two, the minibatch's ids)."""
    with pytest.MonkeyPatch.context() as mp:
        trainer = _cuda_trainer(mp, ppo=PPOConfig(minibatch_steps=8))
        for _ in range(2):
            for _ in range(trainer.cfg.rollout_steps):
                trainer.collect_step()
            with cuda_sync_warnings() as seen:
                row = trainer.update()
    steps = sum(int(row.get(f"{role}/adam_steps", 0)) for role in ("alice", "bob"))
    lines = sync_lines([w for w in seen if _watched(w.filename, (ROOT / "learn",))])
    assert steps >= 40, f"too few Adam steps to tell ({steps})"
    assert 4 * max(lines.values(), default=0) < steps, f"{steps} Adam steps: {lines}"
