"""A `BatchedEnv`-like host API over the MJX twin (`reset(seeds)`, `step(actions)`), one jitted call per step.

It lets the host rollout loop and the numpy noise wrappers drive the twin, which is how the jitted scan
is checked against them, and how action sequences are replayed open loop.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from s2l_jax.envs import mjx_pusht as mp


class MJXHostEnv:
    """B twins stepped in lock-step; exposes the bookkeeping (`done`, `score`, ...) of `BatchedEnv`."""

    def __init__(self, env: mp.MJXPushT, batch_size: int):
        self.env = env
        self.batch_size = batch_size
        self.max_steps = env.max_steps
        self.envs: list = []  # no per-env host objects (the `push` noise wrapper needs them)
        self.seeds = np.zeros(batch_size, np.int64)
        self._reset = mp.batch_reset_jit
        self._step = mp.batch_step_jit
        self.state: mp.State | None = None

    def reset(self, seeds: Sequence[int] | np.ndarray) -> np.ndarray:
        self.seeds = np.asarray(seeds, np.int64).reshape(-1)
        if self.seeds.shape[0] != self.batch_size:
            raise ValueError(f"got {self.seeds.shape[0]} seeds for a batch of {self.batch_size} envs")
        return self.reset_to(mp.initial_states(self.seeds))

    def reset_to(self, init_Bx5: np.ndarray) -> np.ndarray:
        """Starts every env from an explicit [agent_xy, block_xy, angle] state."""
        self.state = self._reset(self.env, jnp.asarray(init_Bx5, jnp.float32))
        return self.obs

    def begin_decision(self, window_BxTxA: np.ndarray) -> None:
        """Told the policy's predicted window (B, T, A) once per decision; a no-op, as in `BatchedEnv`."""

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        assert self.state is not None, "call reset() before step()"
        actions = np.asarray(actions, np.float32)
        if actions.shape != (self.batch_size, 2):
            raise ValueError(f"actions must be (B={self.batch_size}, 2), got shape {actions.shape}")
        self.state = self._step(self.env, self.state, jnp.asarray(actions))
        return self.obs, np.asarray(self.state.reward), self.done, self.info_arrays()

    def _get(self, name: str) -> np.ndarray:
        assert self.state is not None
        return np.asarray(getattr(self.state, name))

    @property
    def obs(self) -> np.ndarray:
        return self._get("obs").copy()

    @property
    def done(self) -> np.ndarray:
        return self._get("done").copy()

    @property
    def score(self) -> np.ndarray:
        return self._get("score").astype(np.float64)

    @property
    def success(self) -> np.ndarray:
        return self._get("success").copy()

    @property
    def length(self) -> np.ndarray:
        return self._get("steps").astype(np.int64)

    def block_pose(self) -> np.ndarray:
        """(B, 3) block poses."""
        assert self.state is not None
        return np.asarray(mp.block_pose(self.state), np.float64)

    def info_arrays(self) -> dict[str, np.ndarray]:
        return {
            "score": self.score,
            "success": self.success,
            "length": self.length,
            "coverage": self._get("coverage").astype(np.float64),
            "block_pose": self.block_pose(),
        }
