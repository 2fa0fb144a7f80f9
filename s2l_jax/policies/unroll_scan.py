"""The closed loop as one `lax.scan`: policy + env + env noise for B envs on the accelerator.

It has the host unroll's shape (`policies.unroll.unroll`) and shares its pieces: the decision function
(`decision.make_decide`), the history shift and the stall rule. The env is any loop env with pure batched
`reset`, `begin_decision`, `step` and `stop` (`envs.mjx_loop.TwinLoop`), so the same policy, keys and
noise draws give the same episodes as the host loop driving the same env.
"""

from __future__ import annotations

import functools
from typing import Any, Protocol

import jax
import jax.numpy as jnp

from s2l_jax.policies.decision import DecideFn, DecisionRule, Sampler, make_decide
from s2l_jax.policies.diffusion_policy import DiffusionPolicy, PolicySpec
from s2l_jax.policies.unroll import CONTEXT_SOURCES, StallRule, shift_in


class LoopEnv(Protocol):
    """A batched env with pure methods over a pytree state that has `obs`, `done` and `progress`."""

    max_steps: int

    def reset(self, init: Any, draws: Any, window: int) -> Any: ...

    def begin_decision(self, s: Any, window_BxTxA: jax.Array) -> Any: ...

    def step(self, s: Any, action_BxA: jax.Array) -> tuple[Any, dict[str, jax.Array]]: ...

    def stop(self, s: Any, stop_B: jax.Array) -> Any: ...


def unroll_scan(
    env: LoopEnv,
    decide: DecideFn,
    spec: PolicySpec,
    start: Any,
    key: jax.Array,
    context_source: str = "commanded",
    stall: StallRule = StallRule(),
    keep: tuple[str, ...] = (),
) -> tuple[Any, dict[str, jax.Array]]:
    """Runs one episode per env from loop state `start`; returns the final state and traces (B, T, ...).

    Traces are the env's step traces (`TwinLoop.step`), cut to the episode limit. `keep` names decision
    aux arrays ("window", "z", "chosen_z") to trace per decision under `traces["decisions"]` (B, D, ...),
    with `active` (the env was running when the decision was made). With `stall.patience`,
    `traces["stalled"]` (B,) flags the episodes the stall rule stopped. Jit it with `decide` and the
    static settings closed over.
    """
    if context_source not in CONTEXT_SOURCES:
        raise ValueError(f"context_source must be one of {CONTEXT_SOURCES}, got {context_source!r}")
    b, c = start.obs.shape[0], spec.context
    hist = jnp.repeat(start.obs[:, None], spec.n_obs_steps, axis=1)
    ctx = jnp.zeros((b, c, spec.action_dim), jnp.float32)
    mask = jnp.zeros((b, c), bool)

    def env_step(carry, action_BxA):
        s, hist, ctx, mask = carry
        s, trace = env.step(s, action_BxA)
        hist = shift_in(hist, s.obs)
        if c:
            ctx = shift_in(ctx, trace["executed"] if context_source == "executed" else action_BxA)
            mask = shift_in(mask, jnp.ones(b, bool))
        return (s, hist, ctx, mask), trace

    def decision(carry, _):
        loop_carry, key, stall_carry = carry
        key, sub = jax.random.split(key)
        s, hist, ctx, mask = loop_carry
        was_active = ~s.done
        actions, aux = decide(hist, ctx, mask, sub)
        s = env.begin_decision(s, aux["window"])
        steps = jnp.swapaxes(actions[:, : spec.n_action_steps], 0, 1)
        (s, hist, ctx, mask), trace = jax.lax.scan(env_step, (s, hist, ctx, mask), steps)
        if stall.patience:
            stall_carry, newly = stall.update(stall_carry, s.progress, was_active, s.done)
            s = env.stop(s, newly)
        kept = {k: aux[k] for k in keep}
        return ((s, hist, ctx, mask), key, stall_carry), (trace, {**kept, "active": was_active})

    n_decisions = -(-env.max_steps // spec.n_action_steps)
    carry = ((start, hist, ctx, mask), key, stall.init(b, jnp))
    ((final, *_), _, stall_carry), (traces, per_decision) = jax.lax.scan(decision, carry, None, n_decisions)
    # (decisions, steps per decision, B, ...) -> (B, T, ...), cut to the episode limit.
    traces = jax.tree.map(
        lambda x: jnp.moveaxis(x.reshape((-1, *x.shape[2:])), 0, 1)[:, : env.max_steps], traces
    )
    if keep:
        traces["decisions"] = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), per_decision)
    if stall.patience:
        traces["stalled"] = stall_carry[2]
    return final, traces


@functools.partial(
    jax.jit, static_argnames=("rule", "sampler", "agent_dims", "context_source", "stall", "keep")
)
def policy_unroll(
    env: LoopEnv,
    policy: DiffusionPolicy,
    params: Any,
    init: Any,
    draws: Any,
    key: jax.Array,
    rule: DecisionRule = DecisionRule(),
    sampler: Sampler = Sampler(),
    agent_dims: tuple[int, ...] = (),
    context_source: str = "commanded",
    stall: StallRule = StallRule(),
    keep: tuple[str, ...] = (),
) -> tuple[Any, dict[str, jax.Array]]:
    """`unroll_scan` of `policy` deciding by `rule` from `env.reset(init, draws)`, jitted once per policy
    structure and settings, so repeated evaluations reuse the compiled program. `env.reset` gets the
    policy's predicted window length (what `bid` noise reads at every decision)."""
    decide = make_decide(policy, params, rule, sampler, agent_dims)
    start = env.reset(init, draws, policy.spec.horizon)
    return unroll_scan(env, decide, policy.spec, start, key, context_source, stall, keep)
