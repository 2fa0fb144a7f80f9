"""Mode-seeking chunk selection: kNN density over N candidate chunks and coupled truncation by d.

All functions are pure and jit/vmap-able; batch them over envs with `jax.vmap` (see `select_batch`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

if TYPE_CHECKING:
    from s2l_jax.policies.diffusion_policy import DiffusionPolicy


def pairwise_distance(cands_NxHxA: jax.Array) -> jax.Array:
    """D_ij: mean over the chunk's timesteps of the per-step L2 norm of â_i − â_j; (N, N)."""
    diff = cands_NxHxA[:, None] - cands_NxHxA[None, :]
    # The epsilon keeps the gradient of the norm finite on the diagonal; it changes values by < 1e-6.
    return jnp.mean(jnp.sqrt(jnp.sum(diff * diff, axis=-1) + 1e-12), axis=-1)


def knn_density(cands_NxHxA: jax.Array, n_modes: int = 3, eps: float = 1e-6) -> jax.Array:
    """Normalized density scores z (N,), higher = denser: z_i ∝ 1 / (mean of the k smallest D_ij, j ≠ i).

    k = N // n_modes, so each of `n_modes` equal clusters would have its members' neighbours inside it.
    """
    n = cands_NxHxA.shape[0]
    k = max(n // n_modes, 1)
    if k > n - 1:
        raise ValueError(f"k = N // n_modes = {k} needs at least {k + 1} candidates, got {n}")
    dist = pairwise_distance(cands_NxHxA)
    dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist)
    nearest = -jax.lax.top_k(-dist, k)[0]  # the k smallest distances of each row, j ≠ i
    phi = 1.0 / (jnp.mean(nearest, axis=-1) + eps)
    return phi / jnp.sum(phi)


def num_kept(n: int, d: jax.Array | float) -> jax.Array:
    """m = N − floor(|d|·(N−1)): all at d = 0, only one at |d| = 1."""
    return n - jnp.floor(jnp.abs(d) * (n - 1)).astype(jnp.int32)


def selection_probs(z_N: jax.Array, d: jax.Array | float) -> jax.Array:
    """Probability of picking each candidate given densities z and mode coefficient d.

    d > 0 keeps the m densest and picks ∝ z; d < 0 keeps the m least dense and picks ∝ 1/z; d = 0 picks
    uniformly among all. Ties in z are broken by index, which only matters for exactly equal scores.
    """
    n = z_N.shape[0]
    d = jnp.asarray(d, jnp.float32)
    m = num_kept(n, d)
    key_order = jnp.where(d < 0, z_N, -z_N)  # ascending sort puts the candidates to keep first
    rank = jnp.argsort(jnp.argsort(key_order, stable=True), stable=True)
    kept = rank < m
    weight = jnp.where(d > 0, z_N, jnp.where(d < 0, 1.0 / z_N, jnp.ones_like(z_N)))
    weight = jnp.where(kept, weight, 0.0)
    return weight / jnp.sum(weight)


def farthest_kept(moves_BxN: jax.Array, z_BxN: jax.Array, d: jax.Array | float) -> jax.Array:
    """(B,) index of the candidate with the largest move among those the density rule keeps at d
    (`selection_probs` > 0: all at d = 0, the m sparsest at d < 0, the m densest at d > 0).

    `moves` is each candidate's move, e.g. the distance from the agent to its first executed action: the
    "farthest" pick (`policies.decision.make_decide`) executes the boldest of the kept draws.
    """
    probs = jax.vmap(lambda z: selection_probs(z, d))(z_BxN)
    return jnp.argmax(jnp.where(probs > 0, moves_BxN, -jnp.inf), axis=-1)


def select(
    cands_NxHxA: jax.Array, key: jax.Array, d: jax.Array | float, n_modes: int = 3
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Chooses one candidate: returns (index, chosen chunk (H, A), densities z (N,)); same key → same pick."""
    z = knn_density(cands_NxHxA, n_modes)
    probs = selection_probs(z, d)
    idx = jax.random.categorical(key, jnp.log(probs))
    return idx, cands_NxHxA[idx], z


def select_batch(
    cands_BxNxHxA: jax.Array, key: jax.Array, d: jax.Array | float, n_modes: int = 3
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`select` for B envs at once (one key per env, split from `key`): (B,), (B, H, A), (B, N)."""
    keys = jax.random.split(key, cands_BxNxHxA.shape[0])
    return jax.vmap(lambda c, k: select(c, k, d, n_modes))(cands_BxNxHxA, keys)


def propose_and_pick(
    policy: DiffusionPolicy,
    params: Any,
    obs: jax.Array,
    key: jax.Array,
    num_candidates: int,
    d: jax.Array | float,
    n_modes: int = 3,
    num_steps: int | None = None,
    method: str | None = None,
    context: jax.Array | None = None,
    context_mask: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """N candidate chunks of `policy` for every env (vmapped in one call), kNN densities in normalized
    action units, and the pick by `d`: (chosen (B, H, A) env units, index (B,), z (B, N), cands (B, N, H, A)).

    A context policy (a student) conditions every candidate on `context` / `context_mask`.
    """
    key_sample, key_select = jax.random.split(key)
    cands = policy.predict(
        params,
        obs,
        key_sample,
        context,
        context_mask,
        num_candidates=num_candidates,
        num_steps=num_steps,
        method=method,
    )
    idx, _, z = select_batch(
        policy.action_norm.normalize(cands), key_select, jnp.asarray(d, jnp.float32), n_modes
    )
    chosen = jnp.take_along_axis(cands, idx[:, None, None, None], axis=1)[:, 0]
    return chosen, idx, z, cands
