"""Data-parallel training over processes launched by torchrun: process group, agreement, DDP, test hooks.

Every process (rank) plays its own ``num_envs`` worlds with its own seed; the networks start
identical (same seed, and DDP broadcasts rank 0's at construction) and stay identical: DDP
averages the gradients of every minibatch, the normalizers merge every rank's batch, and the
trainer makes all ranks agree on how many optimizer steps an update takes and on when to stop.
Rank 0 alone logs, evaluates and writes checkpoints.

Two test hooks, read from the environment by every rank:

- ``ASP_DIST_DIGEST=1``: after every update each rank appends ``UPDATE SHA256`` of both agents'
  weights and buffers (normalizers included) to ``RUN_DIR/digests/rank{R}.txt``;
- ``ASP_DIST_FAIL_AT=R:U``: rank R raises at update U, to check that a dead rank ends the job.
"""

from __future__ import annotations

import gc
import hashlib
import inspect
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any, NoReturn

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel

from asp.learn.normalizer import Reduce

DIGEST_ENV = "ASP_DIST_DIGEST"
FAIL_ENV = "ASP_DIST_FAIL_AT"
TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
_NO_VALUE = torch.iinfo(torch.int64).max
_PEER_ERRORS = ("gloo", "NCCL", "closed by peer", "timed out", "Timeout")


@dataclass(frozen=True)
class Context:
    """This process's place in the run; the default is a lone process, for which every collective is a no-op."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device | None = None
    """the device of this rank's worlds, networks and collectives (None: a lone process picks its own)"""
    active: bool = False
    """a process group is up (launched with --distributed)"""

    @property
    def is_main(self) -> bool:
        """Rank 0, the one that logs, evaluates and checkpoints."""
        return self.rank == 0

    @property
    def reduce(self) -> Reduce | None:
        """The sum over processes for statistics that must match on every rank (None alone)."""
        return self.sum if self.active else None

    def sum(self, t: Tensor) -> Tensor:
        """``t`` summed over all processes, in place."""
        if self.active:
            dist.all_reduce(t)
        return t

    def _reduced(self, values: list[int], op: dist.ReduceOp) -> list[int]:
        """`values` reduced by `op` over all processes (an active context only)."""
        t = torch.tensor(values, dtype=torch.int64, device=self.device)
        dist.all_reduce(t, op=op)
        return t.tolist()

    def agree(self, *flags: bool) -> tuple[bool, ...]:
        """Each flag True where any process has it True, so that all ranks take the same branch."""
        if not self.active:
            return tuple(flags)
        return tuple(bool(v) for v in self._reduced([int(f) for f in flags], dist.ReduceOp.MAX))

    def count(self, flag: bool) -> int:
        """How many processes have ``flag`` True."""
        if not self.active:
            return int(flag)
        return self._reduced([int(flag)], dist.ReduceOp.SUM)[0]

    def min(self, value: int | None) -> int | None:
        """The least value over processes, a process with None offering none (None if no process has one)."""
        if not self.active:
            return value
        least = self._reduced([_NO_VALUE if value is None else value], dist.ReduceOp.MIN)[0]
        return None if least == _NO_VALUE else least

    def max(self, value: int) -> int:
        """The greatest value over processes."""
        return self._reduced([value], dist.ReduceOp.MAX)[0] if self.active else value

    def gather(self, obj: Any) -> list[Any] | None:
        """Every rank's ``obj`` in rank order on rank 0 (None on the others)."""
        if not self.active:
            return [obj]
        out: list[Any] | None = [None] * self.world_size if self.is_main else None
        dist.gather_object(obj, out, dst=0)
        return out

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank."""
        if not self.active:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def wrap(self, module: nn.Module) -> nn.Module:
        """DDP around ``module`` (gradients averaged over processes during backward); alone, the module itself.

        Buffers are not re-broadcast at each forward: the normalizers are kept equal by merging
        every rank's statistics, and the per-update digests check that they are. No `device_ids`: the learner's
        inputs are on the module's device already, and DDP would move every tensor of them there, the LSTM plan's
        host `batch_sizes` too (which a PackedSequence refuses on a GPU).
        """
        if not self.active:
            return module
        return DistributedDataParallel(module, **_no_forward_buffer_sync())


def _no_forward_buffer_sync() -> dict[str, bool]:
    """DDP's switch against a buffer broadcast in every forward (renamed in torch 2.13)."""
    params = inspect.signature(DistributedDataParallel.__init__).parameters
    return {"forward_sync_buffers": False} if "forward_sync_buffers" in params else {"broadcast_buffers": False}


def cuda_placement(local_rank: int, local_world: int, gpus: int) -> tuple[int, str]:
    """A rank's GPU and the collectives' backend: NCCL where each rank has a GPU of its own; gloo where ranks share
    GPUs (NCCL refuses two ranks on one device), so that more processes than GPUs can train one run (their
    host-side collection in parallel) instead of failing on a device that does not exist."""
    if gpus < 1:
        raise RuntimeError("--distributed on cuda, but this process sees no GPU")
    return local_rank % gpus, "gloo" if local_world > gpus else "nccl"


def setup(device: str, timeout_s: float) -> Context:
    """Join torchrun's process group: NCCL with a GPU per rank, gloo where ranks share GPUs or on the CPU.

    A collective that waits longer than ``timeout_s`` fails the rank (a hung or dead peer),
    and torchrun then ends the others.
    """
    missing = [k for k in TORCHRUN_ENV if k not in os.environ]
    if missing:
        raise RuntimeError(f"--distributed needs torchrun's environment ({', '.join(missing)} unset): launch "
                           "with  torchrun --nproc-per-node N -m asp train --distributed ...")
    rank, world, local = (int(os.environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    timeout = timedelta(seconds=timeout_s)
    dev = torch.device(device)
    if dev.type == "cuda":
        os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
        index, backend = cuda_placement(local, int(os.environ.get("LOCAL_WORLD_SIZE", world)),
                                        torch.cuda.device_count())
        dev = torch.device("cuda", index)
        torch.cuda.set_device(dev)
        dist.init_process_group(backend, timeout=timeout, **({"device_id": dev} if backend == "nccl" else {}))
    else:
        dist.init_process_group("gloo", timeout=timeout)
    return Context(rank=rank, world_size=world, local_rank=local, device=dev, active=True)


def failure_message(ctx: Context, err: BaseException) -> str:
    """Which rank failed and why, with a hint when the failure is a collective's (another rank went first)."""
    text = f"asp train: rank {ctx.rank} of {ctx.world_size} failed: {type(err).__name__}: {err}"
    if isinstance(err, dist.DistError) or any(word in str(err) for word in _PEER_ERRORS):
        text += ("\nasp train: a collective with the other ranks failed: another rank probably died first "
                 "(see its message above) or did not answer within --dist-timeout")
    return text


@contextmanager
def processes(enabled: bool, device: str, timeout_s: float) -> Iterator[Context]:
    """The run's Context: a lone process, or (enabled) a rank of torchrun's group, torn down at the end.

    A distributed rank that fails prints which rank it is and why before the error propagates
    (torchrun then stops the other ranks and exits non-zero).
    """
    if not enabled:
        yield Context()
        return
    ctx = setup(device, timeout_s)
    clean = False
    try:
        yield ctx
        clean = True
    except Exception as err:
        print(failure_message(ctx, err), file=sys.stderr, flush=True)
        raise
    finally:
        teardown(clean)


def teardown(clean: bool) -> None:
    """Free the process group so that no gloo thread outlives it.

    DDP wrappers hold the group alive; collecting them first lets ``destroy_process_group`` join
    its threads. After a clean run a barrier makes sure no rank still has a collective in flight.
    """
    gc.collect()
    if clean:
        dist.barrier()
    dist.destroy_process_group()
    gc.collect()


def exit_rank(code: int = 0) -> NoReturn:
    """End a torchrun rank at once, skipping interpreter finalisation.

    A gloo worker thread that is still releasing a tensor when the interpreter finalises aborts
    the process ("terminate called without an active exception", pytorch/pytorch#38228), which
    turns a finished run into a failed one; a rank's work is done and flushed by now.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def digest(modules: Mapping[Any, nn.Module]) -> str:
    """SHA-256 of the modules' weights and buffers, to check bit for bit that ranks agree."""
    h = hashlib.sha256()
    for key in sorted(modules):
        for name, t in modules[key].state_dict().items():
            h.update(f"{key}/{name}/{t.dtype}/{tuple(t.shape)}".encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def probe(ctx: Context, run_dir: Path, update: int, modules: Mapping[Any, nn.Module]) -> None:
    """The test hooks (module docstring): fail on purpose at ASP_DIST_FAIL_AT, record digests with ASP_DIST_DIGEST."""
    if os.environ.get(FAIL_ENV) == f"{ctx.rank}:{update}":
        raise RuntimeError(f"{FAIL_ENV}: rank {ctx.rank} fails at update {update} on purpose")
    if os.environ.get(DIGEST_ENV):
        path = Path(run_dir) / "digests" / f"rank{ctx.rank}.txt"
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a") as f:
            f.write(f"{update} {digest(modules)}\n")
