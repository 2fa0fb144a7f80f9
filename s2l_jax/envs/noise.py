"""Stochastic environments: `bid`, `bid_step`, `gaussian` and `push` noise around a batched env.

`bid` is BID's runner noise: once per decision it perturbs the actions that follow by the policy's own
predicted window (see `NoisyEnv.begin_decision`), so its size depends on the policy. `bid_step` (the
same recursion applied per step to the commanded actions), `gaussian` and `push` are policy-independent.
For every kind the random numbers drawn never depend on the actions (two policies see the same random
stream), everything is deterministic per (noise seed, env seed), and level 0 is exactly the plain
environment: actions pass through untouched and no object is moved.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from s2l_jax.envs.batched import BatchedEnv

NOISE_KINDS = ("none", "bid", "bid_step", "gaussian", "push")


@dataclasses.dataclass(frozen=True)
class NoiseConfig:
    """Which noise, how strong, and its fixed parameters."""

    kind: str = "none"
    level: float = 0.0  # bid, bid_step: σ; gaussian: std as a fraction of the action range; push: probability
    seed: int = 0  # salt combined with each episode's env seed
    window: int = 8  # bid_step: the seed vector is redrawn and the sum restarted every `window` steps
    ou_theta: float = 0.0  # gaussian: 0 → i.i.d.; in (0, 1] → OU with x ← (1−θ)x + sqrt(1−(1−θ)²)·ε
    push_distance: float = 20.0  # push: displacement length in task push units (Push-T px, robomimic mm)
    push_angle: float = 0.2  # push: max |rotation| in radians, drawn uniformly

    def __post_init__(self):
        if self.kind not in NOISE_KINDS:
            raise ValueError(f"unknown noise kind {self.kind!r}; expected one of {NOISE_KINDS}")
        if self.level < 0:
            raise ValueError(f"noise level must be >= 0, got {self.level}")
        if self.kind == "push" and self.level > 1:
            raise ValueError(f"push noise level is a probability, got {self.level}")


def bid_seed_vector(rng: np.random.Generator, action_dim: int) -> np.ndarray:
    """BID's seed vector s = (u + 0.5)·(±1): u ~ U[0,1) per dim, then a fair sign per dim (in that order)."""
    u = rng.random(action_dim)
    return (u + 0.5) * np.where(rng.random(action_dim) < 0.5, -1.0, 1.0)


class NoisyEnv:
    """Wraps a `BatchedEnv`; `step` returns info['executed_action'] (the actions after the noise).

    `noise_dims` limits `bid_step` and `gaussian` noise to those action dimensions (robot arms: the
    position part); `push_unit` converts `push_distance` into env units (1 for Push-T pixels, 1e-3 for
    metres). For `bid`, call `begin_decision(window)` once per decision, before that decision's steps.
    """

    def __init__(
        self,
        env: BatchedEnv,
        config: NoiseConfig,
        action_low: np.ndarray,
        action_high: np.ndarray,
        noise_dims: tuple[int, ...] | None = None,
        push_unit: float = 1.0,
    ):
        self.env = env
        self.config = config
        self.action_range = np.asarray(action_high, np.float64) - np.asarray(action_low, np.float64)
        self.noise_mask = np.ones(self.action_range.shape[0])
        if noise_dims is not None:
            self.noise_mask = np.zeros(self.action_range.shape[0])
            self.noise_mask[list(noise_dims)] = 1.0
        self.push_unit = push_unit
        self._rngs: list[np.random.Generator] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def __enter__(self) -> NoisyEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.env.close()

    def reset(self, seeds: np.ndarray) -> np.ndarray:
        obs = self.env.reset(seeds)
        b, a = self.env.batch_size, self.action_range.shape[0]
        self._rngs = [np.random.default_rng([self.config.seed, int(s)]) for s in self.env.seeds]
        self._t = 0
        self._prev = np.zeros((b, a))
        self._sign = np.zeros((b, a))
        self._n = np.zeros((b, a))
        self._sum = np.zeros((b, a))
        self._ou = np.zeros((b, a))
        self._e: np.ndarray | None = None  # bid: (B, T−1, A) blended step noise (None: no decision yet)
        self._cum: np.ndarray | None = None  # bid: (B, T−1, A) its cumulative sum along the window
        self._k = 0  # bid: steps executed since the last begin_decision
        return obs

    def begin_decision(self, window_BxTxA: np.ndarray) -> None:
        """Starts a decision: `window_BxTxA` is the policy's whole predicted window (env units).

        For kind `bid` (BID's runner), with σ = level and a fresh seed vector s per env and action dim:
        step_j = s ⊙ (p_{j+1} − p_j)·σ for j < T−1; e = step on the episode's first decision, else
        e = 0.9·e_prev + 0.1·step; the k-th step after this call adds cum_k = Σ_{j≤k} e_j. A window of
        fewer than 2 slots is read as p = [previous commanded action, window]; before the episode's first
        step there is no previous commanded action and the window's first action stands in for it (zero
        step, so that decision adds no noise). Other kinds ignore the call.
        """
        if self.config.kind != "bid":
            return
        p = np.asarray(window_BxTxA, dtype=np.float64)
        b, a = self.env.batch_size, self.action_range.shape[0]
        if p.ndim != 3 or p.shape[0] != b or p.shape[2] != a or p.shape[1] < 1:
            raise ValueError(f"window must be (B={b}, T>=1, A={a}), got shape {p.shape}")
        if p.shape[1] < 2:
            prev = p[:, 0] if self._t == 0 else self._prev
            p = np.concatenate([prev[:, None], p], axis=1)
        seed = np.stack([bid_seed_vector(rng, a) for rng in self._rngs])
        step = seed[:, None] * (p[:, 1:] - p[:, :-1]) * self.config.level
        if self._e is None:
            self._e = step
        elif self._e.shape != step.shape:
            raise ValueError(
                f"the predicted window changed length within an episode: {self._e.shape[1] + 1} slots, "
                f"then {step.shape[1] + 1}"
            )
        else:
            self._e = 0.9 * self._e + 0.1 * step
        self._cum = np.cumsum(self._e, axis=1)
        self._k = 0

    def _bid(self, actions: np.ndarray) -> np.ndarray:
        if self._cum is None:
            raise ValueError("bid noise: call begin_decision(window) before the steps of each decision")
        if self._k >= self._cum.shape[1]:
            raise ValueError(
                f"bid noise: a decision whose predicted window has {self._cum.shape[1] + 1} slots can "
                f"execute at most {self._cum.shape[1]} steps; call begin_decision(window) before the next"
            )
        executed = actions + self._cum[:, self._k]
        self._k += 1
        return executed

    def _bid_step(self, actions: np.ndarray) -> np.ndarray:
        cfg = self.config
        if self._t % cfg.window == 0:
            for i, rng in enumerate(self._rngs):
                self._sign[i] = bid_seed_vector(rng, actions.shape[1])
            self._sum[:] = 0.0
        prev = actions if self._t == 0 else self._prev
        self._n = 0.9 * self._n + 0.1 * (self._sign * (actions - prev) * cfg.level)
        self._sum += self._n
        return actions + self._sum

    def _gaussian(self, actions: np.ndarray) -> np.ndarray:
        eps = np.stack([rng.standard_normal(actions.shape[1]) for rng in self._rngs])
        theta = self.config.ou_theta
        if theta > 0:
            keep = 1.0 - theta
            self._ou = keep * self._ou + np.sqrt(1.0 - keep**2) * eps
            eps = self._ou
        return actions + eps * self.config.level * self.action_range

    def _push(self) -> None:
        cfg = self.config
        for i, rng in enumerate(self._rngs):
            hit, direction, turn = rng.random(), rng.random() * 2 * np.pi, rng.uniform(-1, 1)
            if hit < cfg.level and not self.env.done[i]:
                d = cfg.push_distance * self.push_unit
                self.env.envs[i].displace_object(
                    d * np.cos(direction), d * np.sin(direction), turn * cfg.push_angle
                )

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        actions = np.asarray(actions, dtype=np.float64)
        cfg = self.config
        executed = actions
        if cfg.kind == "bid" and cfg.level != 0:
            executed = self._bid(actions)
        elif cfg.kind == "bid_step":
            executed = self._bid_step(actions)
        elif cfg.kind == "gaussian":
            executed = self._gaussian(actions)
        if cfg.kind != "bid" and not self.noise_mask.all():  # BID's runner perturbs the whole vector
            executed = actions + self.noise_mask * (executed - actions)
        if cfg.level == 0:
            executed = actions  # level 0 is the identity, bit for bit
        self._prev = actions
        obs, reward, done, info = self.env.step(executed)
        if cfg.kind == "push":
            self._push()
            obs = np.stack([env.observation() for env in self.env.envs])
            self.env.obs[:] = obs
        self._t += 1
        info["executed_action"] = executed
        return obs, reward, done, info


def wrap(
    env: BatchedEnv,
    config: NoiseConfig,
    action_low: np.ndarray,
    action_high: np.ndarray,
    noise_dims: tuple[int, ...] | None = None,
    push_unit: float = 1.0,
):
    """Returns `env` itself for kind 'none', else a `NoisyEnv`."""
    if config.kind == "none":
        return env
    return NoisyEnv(env, config, action_low, action_high, noise_dims, push_unit)
