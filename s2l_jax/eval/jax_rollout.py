"""Fully-jitted rollouts on the MJX twin: policy + env + env noise as one `lax.scan` over time for B envs.

The scan mirrors `eval/rollout.py` step for step (observation history padded by repeating the first
observation, the same key split per decision, context of the last c commanded or executed actions with
its mask, finished envs frozen), so the same policy, keys and noise draws give the same episodes as the
host loop driving the same env.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs import noise_jax as nj
from s2l_jax.envs.noise import NoiseConfig
from s2l_jax.eval.rollout import decision_fn, mode_seeking_decision_fn
from s2l_jax.policies.diffusion_policy import DiffusionPolicy

# (obs_hist (B, To, O), context (B, c, A), context_mask (B, c), key) -> actions to execute (B, n, A),
# or (actions, aux) where aux is a dict of per-decision arrays (B, ...) traced under "decisions"
DecideFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]


def _shift_in(buf_BxCx: jax.Array, new_Bx: jax.Array) -> jax.Array:
    return jnp.concatenate([buf_BxCx[:, 1:], new_Bx[:, None].astype(buf_BxCx.dtype)], axis=1)


def rollout_scan(
    env: mp.MJXPushT,
    decide: DecideFn,
    init_Bx5: jax.Array,
    draws: nj.NoiseDraws,
    key: jax.Array,
    noise: NoiseConfig,
    n_obs_steps: int,
    n_action_steps: int,
    action_dim: int = 2,
    context: int = 0,
    context_source: str = "commanded",
    action_range: np.ndarray | None = None,
    stall_patience: int = 0,
    stall_min_improvement: float = 1e-6,
) -> tuple[mp.State, dict[str, jax.Array]]:
    """Runs one episode per start state; returns the final env state and per-step traces (B, T, ...).

    Traces: `obs` and `state` (DP's 5-D state) before each step, `action` (commanded), `executed`,
    `reward`, `block_pose` after each step, and `active` (whether the env was still running when the
    step was taken). With a `decide` that returns aux arrays, `traces["decisions"]` holds them per
    decision (B, D, ...) with `active` (the env was running when the decision was made).

    `stall_patience` > 0 applies teacher collection's stall rule (`distill.collect.collect_batch`):
    an env whose coverage has not risen by more than `stall_min_improvement` for that many decisions
    is stopped, and `traces["stalled"]` (B,) flags it. Jit it with `decide` and the static settings
    closed over (see `policy_rollout`).
    """
    if context_source not in ("commanded", "executed"):
        raise ValueError(f"context_source must be 'commanded' or 'executed', got {context_source!r}")
    b = init_Bx5.shape[0]
    rng = jnp.asarray(np.full(action_dim, 512.0) if action_range is None else action_range, jnp.float32)
    state = mp.batch_reset(env, init_Bx5)
    hist = jnp.repeat(state.obs[:, None], n_obs_steps, axis=1)
    ctx = jnp.zeros((b, context, action_dim), jnp.float32)
    mask = jnp.zeros((b, context), bool)
    nstate = jax.vmap(lambda _: nj.init_state(action_dim))(jnp.arange(b))

    def env_step(carry, action_BxA):
        state, nstate, hist, ctx, mask = carry
        t = nstate.t
        executed, nstate = jax.vmap(nj.apply_action_noise, in_axes=(None, 0, 0, 0, None))(
            noise, draws, nstate, action_BxA, rng
        )
        active = ~state.done
        before = {"obs": state.obs, "state": _dp_state(state)}
        state = mp.batch_step(env, state, executed)
        hit, delta = jax.vmap(nj.push_displacement, in_axes=(None, 0, 0))(noise, draws, t)
        if noise.kind == "push" and noise.level > 0:
            pushed = jax.vmap(mp.displace_block)(state, delta)
            state = mp.reset_where(hit & ~state.done, state, pushed)
        hist = _shift_in(hist, state.obs)
        if context:
            ctx = _shift_in(ctx, executed if context_source == "executed" else action_BxA)
            mask = _shift_in(mask, jnp.ones(b, bool))
        trace = {
            **before,
            "action": action_BxA,
            "executed": executed,
            "reward": state.reward,
            "block_pose": mp.block_pose(state),
            "active": active,
        }
        return (state, nstate, hist, ctx, mask), trace

    def decision(carry, _):
        env_carry, key, (best, since, stalled) = carry
        key, sub = jax.random.split(key)
        state, _, hist, ctx, mask = env_carry
        was_active = ~state.done
        out = decide(hist, ctx, mask, sub)
        actions, aux = out if isinstance(out, tuple) else (out, {})
        env_carry, trace = jax.lax.scan(env_step, env_carry, jnp.swapaxes(actions[:, :n_action_steps], 0, 1))
        if stall_patience:
            state = env_carry[0]
            improved = state.coverage > best + stall_min_improvement
            best = jnp.where(improved, state.coverage, best)
            since = jnp.where(improved, 0, since + 1)
            newly = was_active & ~state.done & (since >= stall_patience)
            stalled = stalled | newly
            env_carry = (state.replace(done=state.done | newly), *env_carry[1:])
        return (env_carry, key, (best, since, stalled)), (trace, {**aux, "active": was_active})

    n_decisions = -(-env.max_steps // n_action_steps)
    stall = (jnp.full(b, -jnp.inf, jnp.float32), jnp.zeros(b, jnp.int32), jnp.zeros(b, bool))
    carry = ((state, nstate, hist, ctx, mask), key, stall)
    (env_carry, _, (_, _, stalled)), (traces, per_decision) = jax.lax.scan(decision, carry, None, n_decisions)
    # (decisions, steps per decision, B, ...) -> (B, T, ...), cut to the episode limit.
    traces = jax.tree.map(
        lambda x: jnp.moveaxis(x.reshape((-1, *x.shape[2:])), 0, 1)[:, : env.max_steps], traces
    )
    if len(per_decision) > 1:  # the decide fn returned aux arrays: (D, B, ...) -> (B, D, ...)
        traces["decisions"] = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), per_decision)
    if stall_patience:
        traces["stalled"] = stalled
    return env_carry[0], traces


def _dp_state(state: mp.State) -> jax.Array:
    """(B, 5) agent (x, y), block (x, y), block angle mod 2π: the pymunk env's `get_state`."""
    q = state.data.qpos[..., :5]
    return jnp.concatenate([q[..., :4], jnp.mod(q[..., 4:5], 2 * jnp.pi)], axis=-1)


@functools.partial(
    jax.jit,
    static_argnames=(
        "noise",
        "context_source",
        "num_candidates",
        "mode_coef",
        "n_modes",
        "num_steps",
        "method",
        "action_range",
        "with_aux",
        "stall_patience",
        "stall_min_improvement",
        "pick",
        "agent_dims",
    ),
)
def policy_rollout(
    env: mp.MJXPushT,
    policy: DiffusionPolicy,
    params: Any,
    init_Bx5: jax.Array,
    draws: nj.NoiseDraws,
    key: jax.Array,
    noise: NoiseConfig,
    context_source: str = "commanded",
    num_candidates: int | None = None,
    mode_coef: float = 0.5,
    n_modes: int = 3,
    num_steps: int | None = None,
    method: str | None = None,
    action_range: tuple[float, ...] = (512.0, 512.0),
    with_aux: bool = False,
    stall_patience: int = 0,
    stall_min_improvement: float = 1e-6,
    pick: str = "density",
    agent_dims: tuple[int, ...] = (),
) -> tuple[mp.State, dict[str, jax.Array]]:
    """`rollout_scan` of a student (or, with `num_candidates`, a mode-seeking teacher), jitted once per
    policy structure and settings, so repeated evaluations reuse the compiled program. `with_aux` traces
    the teacher's chosen chunks and densities; `stall_patience` applies the collection stall rule; `pick`
    and `agent_dims` choose among the candidates as `mode_seeking_decision_fn` does."""
    if num_candidates:
        decide = mode_seeking_decision_fn(
            policy, params, num_candidates, mode_coef, n_modes, num_steps, method, with_aux=with_aux,
            pick=pick, agent_dims=agent_dims,
        )  # fmt: skip
    else:
        decide = decision_fn(policy, params, num_steps, method)
    s = policy.spec
    return rollout_scan(
        env,
        decide,
        init_Bx5,
        draws,
        key,
        noise,
        s.n_obs_steps,
        s.n_action_steps,
        s.action_dim,
        s.context,
        context_source,
        np.asarray(action_range),
        stall_patience,
        stall_min_improvement,
    )
