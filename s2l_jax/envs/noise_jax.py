"""The stochastic envs of `envs/noise.py` as pure JAX functions, per env (`bid`, `bid_step`, `gaussian`, `push`).

None of the noise's random numbers depend on the actions, so all of them can be drawn before the rollout:
`host_draws` reproduces `NoisyEnv`'s numpy streams exactly (same generator per (noise seed, env seed),
same draw order), which makes a jitted rollout see the same noise as the host one; `key_draws` is the
pure-JAX alternative for large batches. `begin_decision` (once per decision, `bid` only) and
`apply_action_noise` (once per step) then run the same recursions as `NoisyEnv.begin_decision` / `step`,
and `push_displacement` decides `push` noise's teleport of the block. The state of a kind that is not
used is empty, so it costs nothing in a scan. The level is read from the draws (`NoiseDraws.level`), not
from the config, so the config's level does not enter a compiled program.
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

    bid_sign: jax.Array  # (n_windows, A): `bid_step`'s seed vectors (u + 0.5)·(±1), one per window
    eps: jax.Array  # (T, A): standard normals for `gaussian`
    push: jax.Array  # (T, 3): (hit ~ U[0,1), direction ~ U[0,2π), turn ~ U[-1,1)) for `push`
    bid_seed: jax.Array  # (n_decisions, A): `bid`'s seed vectors, one per decision (at most T decisions)
    # (): the noise level σ (per env when batched). Data, not a static setting: one compiled rollout
    # serves every level of a kind, and envs of different levels can share a batch.
    level: jax.Array


@struct.dataclass
class NoiseState:
    """The recursions' memory.

    `t`: steps since reset; `prev`: the previous commanded action; `n`, `total`: `bid_step`'s n and Σn;
    `ou`: the OU state of `gaussian`. `bid`: `e` and `cum` (W, A), the blended step noise of the last
    decision and its cumulative sum (W = T−1 for a predicted window of T >= 2 slots, 1 for T = 1; 0 when
    `init_state` is not given a window); `k`, the steps executed since the last `begin_decision`; `d`, the
    decisions begun since reset (d = 0: the next decision is the episode's first).
    """

    t: jax.Array
    prev: jax.Array
    n: jax.Array
    total: jax.Array
    ou: jax.Array
    e: jax.Array
    cum: jax.Array
    k: jax.Array
    d: jax.Array


def _num_windows(cfg: NoiseConfig, num_steps: int) -> int:
    return -(-num_steps // cfg.window)


def bid_slots(window: int) -> int:
    """The number of cum slots (steps one decision may execute) of a predicted window of `window` slots."""
    return max(window - 1, 1) if window > 0 else 0


def host_draws(cfg: NoiseConfig, env_seeds: np.ndarray, num_steps: int, action_dim: int) -> NoiseDraws:
    """`NoisyEnv`'s random numbers for envs `env_seeds` over `num_steps` steps, batched (B, ...).

    For `bid`, one seed vector per possible decision (a decision executes at least one step, so at most
    `num_steps` decisions), in the order `NoisyEnv.begin_decision` draws them.
    """
    seeds = np.asarray(env_seeds).reshape(-1)
    b, w = len(seeds), _num_windows(cfg, num_steps)
    sign = np.zeros((b, w if cfg.kind == "bid_step" else 0, action_dim))
    eps = np.zeros((b, num_steps if cfg.kind == "gaussian" else 0, action_dim))
    push = np.zeros((b, num_steps if cfg.kind == "push" else 0, 3))
    seed = np.zeros((b, num_steps if cfg.kind == "bid" else 0, action_dim))
    for i, s in enumerate(seeds):
        rng = np.random.default_rng([cfg.seed, int(s)])
        if cfg.kind == "bid_step":
            for k in range(w):
                u = rng.random(action_dim)
                sign[i, k] = (u + 0.5) * np.where(rng.random(action_dim) < 0.5, -1.0, 1.0)
        elif cfg.kind == "bid":
            # per decision: A uniforms u, then A uniforms for the signs (the same stream as drawing them
            # decision by decision, which is how NoisyEnv draws them)
            r = rng.random((num_steps, 2, action_dim))
            seed[i] = (r[:, 0] + 0.5) * np.where(r[:, 1] < 0.5, -1.0, 1.0)
        elif cfg.kind == "gaussian":
            eps[i] = np.stack([rng.standard_normal(action_dim) for _ in range(num_steps)])
        elif cfg.kind == "push":
            for t in range(num_steps):
                push[i, t] = (rng.random(), rng.random() * 2 * np.pi, rng.uniform(-1, 1))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return NoiseDraws(f32(sign), f32(eps), f32(push), f32(seed), f32(np.full(b, cfg.level)))


def key_draws(cfg: NoiseConfig, key: jax.Array, batch: int, num_steps: int, action_dim: int) -> NoiseDraws:
    """The same distributions drawn with JAX from `key` (not the numpy streams)."""
    k_u, k_s, k_eps, k_p = jax.random.split(key, 4)
    w = _num_windows(cfg, num_steps) if cfg.kind == "bid_step" else 0
    u = jax.random.uniform(k_u, (batch, w, action_dim))
    sign = (u + 0.5) * jnp.where(jax.random.uniform(k_s, u.shape) < 0.5, -1.0, 1.0)
    eps = jax.random.normal(k_eps, (batch, num_steps if cfg.kind == "gaussian" else 0, action_dim))
    p = jax.random.uniform(k_p, (batch, num_steps if cfg.kind == "push" else 0, 3))
    push = p * jnp.array([1.0, 2 * np.pi, 2.0]) - jnp.array([0.0, 0.0, 1.0])
    k_du, k_ds = jax.random.split(jax.random.fold_in(key, 4))
    du = jax.random.uniform(k_du, (batch, num_steps if cfg.kind == "bid" else 0, action_dim))
    seed = (du + 0.5) * jnp.where(jax.random.uniform(k_ds, du.shape) < 0.5, -1.0, 1.0)
    return NoiseDraws(sign, eps, push, seed, jnp.full((batch,), cfg.level, jnp.float32))


def init_state(action_dim: int, window: int = 0) -> NoiseState:
    """The state at reset (one env); `bid` needs `window`, the number of slots T of the predicted window."""
    z = jnp.zeros(action_dim, jnp.float32)
    w = jnp.zeros((bid_slots(window), action_dim), jnp.float32)
    zero = jnp.zeros((), jnp.int32)
    # k = W: no step may be taken before the first begin_decision
    return NoiseState(zero, z, z, z, z, w, w, jnp.full((), w.shape[0], jnp.int32), zero)


def begin_decision(
    cfg: NoiseConfig,
    draws: NoiseDraws,
    state: NoiseState,
    window_TxA: jax.Array,
    prev_action_A: jax.Array | None = None,
) -> NoiseState:
    """The state after one env's decision with predicted window `window_TxA`, as `NoisyEnv.begin_decision`.

    `prev_action_A` (default `state.prev`) is the previous commanded action, used only when T < 2 and
    only after the episode's first step (before it, the window's first action stands in for it). Other
    kinds return `state` unchanged. `init_state` must have been given the same window length T.
    """
    if cfg.kind != "bid":
        return state
    p = jnp.asarray(window_TxA, jnp.float32)
    if p.ndim != 2 or p.shape[0] < 1:
        raise ValueError(f"window must be (T>=1, A), got shape {p.shape}")
    if state.e.shape != (bid_slots(p.shape[0]), p.shape[1]):
        raise ValueError(
            f"bid noise state holds {state.e.shape[0]} slots, but a window of {p.shape[0]} needs "
            f"{bid_slots(p.shape[0])}: build it with init_state(action_dim, window={p.shape[0]})"
        )
    if p.shape[0] < 2:
        prev = state.prev if prev_action_A is None else jnp.asarray(prev_action_A, jnp.float32)
        prev = jnp.where(state.t == 0, p[0], prev)
        p = jnp.concatenate([prev[None], p])
    seed = draws.bid_seed[state.d]
    step = seed * (p[1:] - p[:-1]) * draws.level
    e = jnp.where(state.d == 0, step, 0.9 * state.e + 0.1 * step)
    return state.replace(e=e, cum=jnp.cumsum(e, axis=0), k=jnp.zeros((), jnp.int32), d=state.d + 1)


def apply_action_noise(
    cfg: NoiseConfig, draws: NoiseDraws, state: NoiseState, action_A: jax.Array, action_range_A: jax.Array
) -> tuple[jax.Array, NoiseState]:
    """(executed action, next state) for one env's commanded `action_A`, as `NoisyEnv.step` computes it.

    `bid`: adds cum_k for the k-th step since `begin_decision`; where `NoisyEnv` raises (more steps than
    the window has cum slots, or no decision begun) the executed action is NaN.
    """
    a = jnp.asarray(action_A, jnp.float32)
    t = state.t
    n, total, ou, k = state.n, state.total, state.ou, state.k
    executed = a
    if cfg.kind == "bid":
        slots = state.cum.shape[0]
        cum_k = state.cum[jnp.minimum(k, max(slots - 1, 0))] if slots else jnp.zeros_like(a)
        executed = jnp.where(k < slots, a + cum_k, jnp.nan)
        k = k + 1
    elif cfg.kind == "bid_step":
        start = t % cfg.window == 0
        sign = draws.bid_sign[t // cfg.window]
        total = jnp.where(start, 0.0, total)
        prev = jnp.where(t == 0, a, state.prev)
        n = 0.9 * n + 0.1 * (sign * (a - prev) * draws.level)
        total = total + n
        executed = a + total
    elif cfg.kind == "gaussian":
        eps = draws.eps[t]
        if cfg.ou_theta > 0:
            keep = 1.0 - cfg.ou_theta
            ou = keep * ou + np.sqrt(1.0 - keep**2) * eps
            eps = ou
        executed = a + eps * draws.level * action_range_A
    executed = jnp.where(draws.level == 0, a, executed)  # level 0 is the identity, bit for bit
    return executed, state.replace(t=t + 1, prev=a, n=n, total=total, ou=ou, k=k)


def push_displacement(cfg: NoiseConfig, draws: NoiseDraws, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(whether the block is pushed at step t, (dx, dy, dθ)) for `push` noise; no push for other kinds."""
    if cfg.kind != "push":
        return jnp.zeros((), bool), jnp.zeros(3, jnp.float32)
    hit, direction, turn = draws.push[t]
    d = cfg.push_distance
    delta = jnp.stack([d * jnp.cos(direction), d * jnp.sin(direction), turn * cfg.push_angle])
    return hit < draws.level, delta  # never at level 0 (hit >= 0)
