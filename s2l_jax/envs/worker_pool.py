"""`BatchedEnv` whose B envs live in worker processes (forkserver or spawn, pipes), so CPU sims step in parallel."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from s2l_jax.envs.batched import BatchedEnv, HostEnv


class WorkerError(RuntimeError):
    """An env inside a worker process raised; the message carries the worker's traceback."""


def _serve(conn: Connection, make_env: Callable[..., HostEnv], kwargs: dict[str, Any], n_envs: int) -> None:
    """Worker loop: owns `n_envs` envs and answers (command, payload) messages until 'close'."""
    try:
        envs = [make_env(**kwargs) for _ in range(n_envs)]
        conn.send(("ok", None))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            cmd, payload = conn.recv()
        except (EOFError, KeyboardInterrupt):
            break
        if cmd == "close":
            break
        try:
            if cmd == "reset":
                out: Any = [envs[j].reset(seed=s) for j, s in payload]
            elif cmd == "step":
                out = [envs[j].step(a) for j, a in payload]
            elif cmd == "call":  # (local index, method name, args) → the method's result
                j, name, args = payload
                out = getattr(envs[j], name)(*args)
            elif cmd == "getattr":  # (local index, attribute name) → its value
                j, name = payload
                out = getattr(envs[j], name)
            else:
                raise ValueError(f"unknown worker command {cmd!r}")
            conn.send(("ok", out))
        except Exception:
            conn.send(("error", traceback.format_exc()))
    for env in envs:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    conn.close()


class _EnvHandle:
    """Stands in for env i in `ProcessBatchedEnv.envs`: method calls run in the owning worker."""

    def __init__(self, pool: ProcessBatchedEnv, index: int):
        self._pool, self._index = pool, index

    def __getattr__(self, name: str) -> Callable[..., Any]:
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args: self._pool.call(self._index, name, *args)


class ProcessBatchedEnv(BatchedEnv):
    """B envs spread over `num_workers` processes (env i lives in worker i % num_workers).

    Same interface and bookkeeping as `BatchedEnv`; `envs[i].method(*args)` is forwarded to env i. Close it
    (or use it as a context manager) to stop the workers; they also exit when this process goes away.
    Workers start from a clean server process ("forkserver", the default) or a fresh interpreter ("spawn"),
    never by forking this one, which may hold JAX's threads.
    """

    def __init__(
        self,
        make_env: Callable[..., HostEnv],
        batch_size: int,
        env_kwargs: dict[str, Any] | None = None,
        num_workers: int | None = None,
        action_dim: int | None = None,
        max_steps: int | None = None,
        start_method: str = "forkserver",
    ):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        workers = min(batch_size, num_workers or os.cpu_count() or 1)
        if workers < 1:
            raise ValueError(f"num_workers must be >= 1, got {num_workers}")
        self.batch_size, self.num_workers = batch_size, workers
        self.action_dim, self._max_steps = action_dim, max_steps
        self.seeds = np.zeros(batch_size, dtype=np.int64)
        self._owner = [(i % workers, i // workers) for i in range(batch_size)]
        ctx = mp.get_context(start_method)
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        try:
            for w in range(workers):
                n_envs = self._num_envs_of(w)
                parent, child = ctx.Pipe()
                proc = ctx.Process(
                    target=_serve, args=(child, make_env, env_kwargs or {}, n_envs), daemon=True
                )
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            for w in range(workers):
                self._receive(w)
        except BaseException:
            self.close()
            raise
        self.envs = [_EnvHandle(self, i) for i in range(batch_size)]
        self._reset_bookkeeping()

    @property
    def max_steps(self) -> int:
        if self._max_steps is None:
            w, j = self._owner[0]
            self._conns[w].send(("getattr", (j, "max_steps")))
            self._max_steps = int(self._receive(w))
        return self._max_steps

    def _receive(self, w: int) -> Any:
        try:
            status, out = self._conns[w].recv()
        except (EOFError, OSError):  # EOF, or a reset connection when the worker was killed
            raise WorkerError(self._death_message(w)) from None
        if status == "error":
            raise WorkerError(f"env worker {w} failed:\n{out}")
        return out

    def _num_envs_of(self, w: int) -> int:
        return sum(1 for owner, _ in self._owner if owner == w)

    def _death_message(self, w: int) -> str:
        proc = self._procs[w]
        proc.join(timeout=5.0)  # the pipe closes before the process is reaped: wait for its exit code
        code = proc.exitcode
        msg = f"env worker {w} died (exit code {code})"
        if code == -signal.SIGKILL:
            msg += (
                f": killed by SIGKILL, most often the kernel's out-of-memory killer; this worker held "
                f"{self._num_envs_of(w)} "
                "envs. Run fewer envs at once (fewer episodes per batch) or fewer jobs side by side."
            )
        return msg

    def _scatter(self, cmd: str, indices: Sequence[int], values: Sequence[Any]) -> list[Any]:
        """Sends each worker its share, then gathers the answers back into `indices` order."""
        if not self._conns:
            raise ValueError("ProcessBatchedEnv is closed")
        jobs: dict[int, list[tuple[int, int, Any]]] = {}
        for pos, (i, v) in enumerate(zip(indices, values)):
            w, j = self._owner[i]
            jobs.setdefault(w, []).append((pos, j, v))
        for w, job in jobs.items():
            try:
                self._conns[w].send((cmd, [(j, v) for _, j, v in job]))
            except OSError:  # broken pipe: the worker is gone (its exit code is reported below)
                pass
        out: list[Any] = [None] * len(indices)
        errors = []
        for w, job in jobs.items():  # drain every worker even if one failed, so the pipes stay in sync
            try:
                for (pos, _, _), result in zip(job, self._receive(w)):
                    out[pos] = result
            except WorkerError as e:
                errors.append(e)
        if errors:
            raise errors[0]
        return out

    def _reset_envs(self, seeds: list[int]) -> list[np.ndarray]:
        return self._scatter("reset", range(self.batch_size), seeds)

    def _step_envs(
        self, indices: list[int], actions: np.ndarray
    ) -> list[tuple[np.ndarray, float, bool, dict]]:
        return self._scatter("step", indices, list(actions))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        actions = np.asarray(actions)
        if self.action_dim is not None and (actions.ndim != 2 or actions.shape[1:] != (self.action_dim,)):
            raise ValueError(
                f"actions must be (B={self.batch_size}, A={self.action_dim}), got shape {actions.shape}"
            )
        return super().step(actions)

    def call(self, i: int, name: str, *args: Any) -> Any:
        """Calls `envs[i].<name>(*args)` in its worker and returns the result."""
        if not self._conns:
            raise ValueError("ProcessBatchedEnv is closed")
        w, j = self._owner[i]
        self._conns[w].send(("call", (j, name, args)))
        return self._receive(w)

    def close(self) -> None:
        """Stops the workers (idempotent)."""
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []

    def __del__(self) -> None:
        if getattr(self, "_conns", None):
            self.close()
