"""A batch of BulletWorlds behind one numpy interface, in this process or spread over worker processes.

PyBullet holds the GIL while it steps, so threads do not help; worker processes (one per core,
each owning a contiguous chunk of worlds) do, at the cost of a pipe round trip per call.
"""

from __future__ import annotations

import multiprocessing as mp
import weakref
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from asp.backends.bullet.world import BulletWorld
from asp.scene import SceneSpec


class LocalWorlds:
    """n worlds stepped one after another in this process."""

    def __init__(self, spec: SceneSpec, n: int, solver_iterations: int = 50):
        self.worlds = [BulletWorld(spec, solver_iterations) for _ in range(n)]

    def step(self, arm_target: np.ndarray, grip: np.ndarray) -> np.ndarray:
        """Step every world; bool (n, len(STATE_FAULTS)): the fault kinds each world's state shows now."""
        return np.stack([w.step(a, float(g)) for w, a, g in zip(self.worlds, arm_target, grip, strict=True)])

    def get(self) -> dict[str, np.ndarray]:
        """Every world's state, stacked along a leading axis."""
        states = [w.get() for w in self.worlds]
        return {k: np.stack([s[k] for s in states]) for k in states[0]}

    def set(self, ids: np.ndarray, state: dict[str, np.ndarray]) -> None:
        """Write rows j of `state` into worlds ids[j]."""
        for j, e in enumerate(ids.tolist()):
            self.worlds[e].set({k: v[j] for k, v in state.items()})

    def tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (n, 3) and quaternions (n, 4)."""
        poses = [w.tcp() for w in self.worlds]
        return np.stack([p for p, _ in poses]), np.stack([q for _, q in poses])

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Object-finger (n, K, 2) and object-table (n, K) contacts."""
        c = [w.contacts() for w in self.worlds]
        return np.stack([g for g, _ in c]), np.stack([t for _, t in c])

    def render(self, names: tuple[str, ...], ids: np.ndarray) -> dict[str, np.ndarray]:
        """uint8 (len(ids), H, W, 3) per camera name, of worlds ids in order."""
        h, w = self.worlds[0].spec.image_size
        return {name: np.stack([self.worlds[i].render(name) for i in ids]) if len(ids) else
                np.zeros((0, h, w, 3), dtype=np.uint8) for name in names}

    def corrupt(self, env: int | None) -> None:
        """Launch object 0 of world env (None: none) out of the world (the contract tests' engine fault)."""
        if env is not None:
            self.worlds[env].corrupt()

    def close(self) -> None:
        """Disconnect every client."""
        for w in self.worlds:
            w.close()


def _serve(conn: Connection, spec: SceneSpec, n: int, solver_iterations: int) -> None:
    """Worker loop: build n worlds, then answer (method, args) calls until told to close."""
    worlds = LocalWorlds(spec, n, solver_iterations)
    conn.send("ready")
    while True:
        method, args = conn.recv()
        if method == "close":
            worlds.close()
            conn.send(None)
            return
        try:
            conn.send((True, getattr(worlds, method)(*args)))
        except Exception as e:  # noqa: BLE001 - sent back and re-raised in the parent
            conn.send((False, e))


class ProcessWorlds:
    """The batch split into contiguous chunks, one worker process per chunk."""

    def __init__(self, spec: SceneSpec, n: int, workers: int, solver_iterations: int = 50):
        ctx = mp.get_context("fork")
        self.chunks = [c for c in np.array_split(np.arange(n), workers) if c.size]
        self.conns: list[Connection] = []
        self.procs = []
        for chunk in self.chunks:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(child, spec, chunk.size, solver_iterations), daemon=True)
            proc.start()
            child.close()
            self.conns.append(parent)
            self.procs.append(proc)
        for conn in self.conns:
            conn.recv()
        self._stop = weakref.finalize(self, _stop_workers, self.conns, self.procs)

    def _call(self, method: str, per_chunk: list[tuple[Any, ...]]) -> list[Any]:
        for conn, args in zip(self.conns, per_chunk, strict=True):
            conn.send((method, args))
        replies = [conn.recv() for conn in self.conns]  # every reply, so a failure leaves no stale one queued
        for ok, value in replies:
            if not ok:
                raise value
        return [value for _, value in replies]

    def _all(self, method: str) -> list[Any]:
        return self._call(method, [()] * len(self.conns))

    def step(self, arm_target: np.ndarray, grip: np.ndarray) -> np.ndarray:
        """Step every chunk in parallel; bool (n, len(STATE_FAULTS)) fault kinds."""
        return np.concatenate(self._call("step", [(arm_target[c], grip[c]) for c in self.chunks]))

    def get(self) -> dict[str, np.ndarray]:
        """Every world's state, stacked along a leading axis."""
        parts = self._all("get")
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def set(self, ids: np.ndarray, state: dict[str, np.ndarray]) -> None:
        """Write rows j of `state` into worlds ids[j], each on the worker that owns it."""
        calls = []
        for c in self.chunks:
            rows = np.nonzero((ids >= c[0]) & (ids <= c[-1]))[0]
            calls.append((ids[rows] - c[0], {k: v[rows] for k, v in state.items()}))
        self._call("set", calls)

    def tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (n, 3) and quaternions (n, 4)."""
        parts = self._all("tcp")
        return np.concatenate([p for p, _ in parts]), np.concatenate([q for _, q in parts])

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Object-finger (n, K, 2) and object-table (n, K) contacts."""
        parts = self._all("contacts")
        return np.concatenate([g for g, _ in parts]), np.concatenate([t for _, t in parts])

    def render(self, names: tuple[str, ...], ids: np.ndarray) -> dict[str, np.ndarray]:
        """uint8 (len(ids), H, W, 3) per camera name, of worlds ids in order, each drawn by the worker that owns it."""
        order = np.argsort(ids, kind="stable")
        ascending = ids[order]
        parts = self._call("render", [(names, ascending[(ascending >= c[0]) & (ascending <= c[-1])] - c[0])
                                      for c in self.chunks])
        back = np.empty_like(order)
        back[order] = np.arange(len(order))
        return {name: np.concatenate([p[name] for p in parts])[back] for name in names}

    def corrupt(self, env: int) -> None:
        """Launch object 0 of world env out of the world, on the worker that owns it."""
        self._call("corrupt", [(env - c[0],) if c[0] <= env <= c[-1] else (None,) for c in self.chunks])

    def close(self) -> None:
        """Stop the workers (also done when this object is garbage collected)."""
        self._stop()


def _stop_workers(conns: list[Connection], procs: list[mp.process.BaseProcess]) -> None:
    """Ask every worker to close its worlds, then wait for it."""
    for conn in conns:
        conn.send(("close", ()))
    for conn, proc in zip(conns, procs, strict=True):
        conn.recv()
        proc.join()
