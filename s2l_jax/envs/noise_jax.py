"""The stochastic envs of `envs/noise.py` as pure JAX functions (`bid`, `gaussian`, `push`), per env.

The noise is policy-independent, so all of its random numbers can be drawn before the rollout:
`host_draws` reproduces `NoisyEnv`'s numpy streams exactly (same generator per (noise seed, env seed),
same draw order), which makes a jitted rollout see the same noise as the host one; `key_draws` is the
pure-JAX alternative for large batches. `apply_action_noise` then runs the same recursions as
`NoisyEnv._bid` / `_gaussian`, and `push_displacement` decides `push` noise's teleport of the block.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from s2l_jax.envs.noise import NoiseConfig


@struct.dataclass
class NoiseDraws:
    """Pre-drawn randomness of one env (leading batch axis when batched); unused kinds are empty."""

    bid_sign: jax.Array  # (n_windows, A): BID's seed vectors (u + 0.5)·(±1), one per window
    eps: jax.Array  # (T, A): standard normals for `gaussian`
    push: jax.Array  # (T, 3): (hit ~ U[0,1), direction ~ U[0,2π), turn ~ U[-1,1)) for `push`


@struct.dataclass
class NoiseState:
    """The recursions' memory: step count, previous commanded action, BID's n and Σn, the OU state."""

    t: jax.Array
    prev: jax.Array
    n: jax.Array
    total: jax.Array
    ou: jax.Array


def _num_windows(cfg: NoiseConfig, num_steps: int) -> int:
    return -(-num_steps // cfg.window)


def host_draws(cfg: NoiseConfig, env_seeds: np.ndarray, num_steps: int, action_dim: int) -> NoiseDraws:
    """`NoisyEnv`'s random numbers for envs `env_seeds` over `num_steps` steps, batched (B, ...)."""
    seeds = np.asarray(env_seeds).reshape(-1)
    b, w = len(seeds), _num_windows(cfg, num_steps)
    sign = np.zeros((b, w if cfg.kind == "bid" else 0, action_dim))
    eps = np.zeros((b, num_steps if cfg.kind == "gaussian" else 0, action_dim))
    push = np.zeros((b, num_steps if cfg.kind == "push" else 0, 3))
    for i, s in enumerate(seeds):
        rng = np.random.default_rng([cfg.seed, int(s)])
        if cfg.kind == "bid":
            for k in range(w):
                u = rng.random(action_dim)
                sign[i, k] = (u + 0.5) * np.where(rng.random(action_dim) < 0.5, -1.0, 1.0)
        elif cfg.kind == "gaussian":
            eps[i] = np.stack([rng.standard_normal(action_dim) for _ in range(num_steps)])
        elif cfg.kind == "push":
            for t in range(num_steps):
                push[i, t] = (rng.random(), rng.random() * 2 * np.pi, rng.uniform(-1, 1))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return NoiseDraws(f32(sign), f32(eps), f32(push))


def key_draws(cfg: NoiseConfig, key: jax.Array, batch: int, num_steps: int, action_dim: int) -> NoiseDraws:
    """The same distributions drawn with JAX from `key` (not the numpy streams)."""
    k_u, k_s, k_eps, k_p = jax.random.split(key, 4)
    w = _num_windows(cfg, num_steps) if cfg.kind == "bid" else 0
    u = jax.random.uniform(k_u, (batch, w, action_dim))
    sign = (u + 0.5) * jnp.where(jax.random.uniform(k_s, u.shape) < 0.5, -1.0, 1.0)
    eps = jax.random.normal(k_eps, (batch, num_steps if cfg.kind == "gaussian" else 0, action_dim))
    p = jax.random.uniform(k_p, (batch, num_steps if cfg.kind == "push" else 0, 3))
    push = p * jnp.array([1.0, 2 * np.pi, 2.0]) - jnp.array([0.0, 0.0, 1.0])
    return NoiseDraws(sign, eps, push)


def init_state(action_dim: int) -> NoiseState:
    """The state at reset (one env)."""
    z = jnp.zeros(action_dim, jnp.float32)
    return NoiseState(jnp.zeros((), jnp.int32), z, z, z, z)


def apply_action_noise(
    cfg: NoiseConfig, draws: NoiseDraws, state: NoiseState, action_A: jax.Array, action_range_A: jax.Array
) -> tuple[jax.Array, NoiseState]:
    """(executed action, next state) for one env's commanded `action_A`, as `NoisyEnv.step` computes it."""
    a = jnp.asarray(action_A, jnp.float32)
    t = state.t
    n, total, ou = state.n, state.total, state.ou
    executed = a
    if cfg.kind == "bid":
        start = t % cfg.window == 0
        sign = draws.bid_sign[t // cfg.window]
        total = jnp.where(start, 0.0, total)
        prev = jnp.where(t == 0, a, state.prev)
        n = 0.9 * n + 0.1 * (sign * (a - prev) * cfg.level)
        total = total + n
        executed = a + total
    elif cfg.kind == "gaussian":
        eps = draws.eps[t]
        if cfg.ou_theta > 0:
            keep = 1.0 - cfg.ou_theta
            ou = keep * ou + np.sqrt(1.0 - keep**2) * eps
            eps = ou
        executed = a + eps * cfg.level * action_range_A
    if cfg.level == 0:
        executed = a  # level 0 is the identity, bit for bit
    return executed, NoiseState(t + 1, a, n, total, ou)


def push_displacement(cfg: NoiseConfig, draws: NoiseDraws, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(whether the block is pushed at step t, (dx, dy, dθ)) for `push` noise; no push for other kinds."""
    if cfg.kind != "push" or cfg.level == 0:
        return jnp.zeros((), bool), jnp.zeros(3, jnp.float32)
    hit, direction, turn = draws.push[t]
    d = cfg.push_distance
    delta = jnp.stack([d * jnp.cos(direction), d * jnp.sin(direction), turn * cfg.push_angle])
    return hit < cfg.level, delta
