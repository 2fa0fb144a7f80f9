"""A batched host API over B single environments: `reset(seeds) -> obs (B, O)`, `step(actions (B, A))`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np


class HostEnv(Protocol):
    """A single CPU environment with seeded resets."""

    max_steps: int

    def reset(self, seed: int | None = None) -> np.ndarray: ...

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]: ...


class BatchedEnv:
    """Steps B host envs in lock-step; an env that is done is frozen and reports its last values.

    Tracks each episode's score (max reward so far), success and length, so evaluators and collectors
    share one bookkeeping.
    """

    def __init__(self, make_env: Callable[[], HostEnv], batch_size: int):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.envs = [make_env() for _ in range(batch_size)]
        self.batch_size = batch_size
        self.seeds: np.ndarray = np.zeros(batch_size, dtype=np.int64)
        self._reset_bookkeeping()

    def _reset_bookkeeping(self) -> None:
        b = self.batch_size
        self.done = np.zeros(b, dtype=bool)
        self.score = np.zeros(b)
        self.success = np.zeros(b, dtype=bool)
        self.length = np.zeros(b, dtype=np.int64)
        self.last_reward = np.zeros(b)
        self.last_info: list[dict[str, Any]] = [{} for _ in range(b)]

    @property
    def max_steps(self) -> int:
        return self.envs[0].max_steps

    def reset(self, seeds: Sequence[int] | np.ndarray) -> np.ndarray:
        """Resets env i to `seeds[i]`; returns observations (B, O)."""
        seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
        if seeds.shape[0] != self.batch_size:
            raise ValueError(f"got {seeds.shape[0]} seeds for a batch of {self.batch_size} envs")
        self.seeds = seeds
        self._reset_bookkeeping()
        self.obs = np.stack(self._reset_envs([int(s) for s in seeds]))
        return self.obs.copy()

    def _reset_envs(self, seeds: list[int]) -> list[np.ndarray]:
        """Resets env i to seeds[i] (a subclass may do it in worker processes)."""
        return [env.reset(seed=s) for env, s in zip(self.envs, seeds)]

    def _step_envs(
        self, indices: list[int], actions: np.ndarray
    ) -> list[tuple[np.ndarray, float, bool, dict]]:
        """Steps envs `indices` with `actions` (len(indices), A); one (obs, reward, done, info) each."""
        return [self.envs[i].step(a) for i, a in zip(indices, actions)]

    def begin_decision(self, window_BxTxA: np.ndarray) -> None:
        """Told the policy's predicted window (B, T, A) once per decision; a no-op (noise wrappers use it)."""

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Steps every env that is not done; returns obs (B, O), reward (B,), done (B,), info arrays."""
        actions = np.asarray(actions)
        if actions.ndim != 2 or actions.shape[0] != self.batch_size:
            raise ValueError(f"actions must be (B={self.batch_size}, A), got shape {actions.shape}")
        live = [i for i in range(self.batch_size) if not self.done[i]]
        for i, (obs, reward, done, info) in zip(live, self._step_envs(live, actions[live])):
            self.obs[i] = obs
            self.last_reward[i] = reward
            self.last_info[i] = info
            self.score[i] = max(self.score[i], reward)
            self.success[i] |= bool(info.get("success", False))
            self.length[i] += 1
            self.done[i] = done
        return self.obs.copy(), self.last_reward.copy(), self.done.copy(), self.info_arrays()

    def close(self) -> None:
        """Closes the envs that can be closed (worker-backed subclasses also stop their processes)."""
        for env in self.envs:
            close = getattr(env, "close", None)
            if close is not None:
                close()

    def __enter__(self) -> BatchedEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def info_arrays(self) -> dict[str, np.ndarray]:
        """The per-env info dicts stacked into arrays, plus the episode bookkeeping."""
        out: dict[str, np.ndarray] = {
            "score": self.score.copy(),
            "success": self.success.copy(),
            "length": self.length.copy(),
        }
        keys = self.last_info[0].keys() if self.last_info and self.last_info[0] else []
        for k in keys:
            if all(k in inf for inf in self.last_info):
                out[k] = np.stack([np.asarray(inf[k]) for inf in self.last_info])
        return out
