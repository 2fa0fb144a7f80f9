"""Evaluation of a policy on the MJX twin of Push-T: host-side start states and noise, one jitted scan."""

from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

from s2l_jax.envs import eval_seeds, task_spec
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs import noise_jax as nj
from s2l_jax.envs.mjx_pusht_model import PhysicsParams, parse_physics
from s2l_jax.envs.noise import NoiseConfig
from s2l_jax.eval.jax_rollout import policy_rollout
from s2l_jax.eval.metrics import still_summary, summarize
from s2l_jax.eval.rollout import still_counts
from s2l_jax.policies.diffusion_policy import DiffusionPolicy


@functools.cache
def default_env(params: PhysicsParams | None = None) -> mp.MJXPushT:
    """The twin with the given (default: tuned) physics, built once per process."""
    return mp.make_env(params)


def twin(physics: str = "") -> mp.MJXPushT:
    """The twin for a config's `env.physics`: PhysicsParams overrides such as "iterations=1" ("" = tuned)."""
    return default_env(parse_physics(physics) if physics else None)


def episode_inputs(
    seeds: np.ndarray, noise: NoiseConfig, max_steps: int, action_dim: int
) -> tuple[jax.Array, nj.NoiseDraws]:
    """Start states and noise draws of the episodes on `seeds`, identical to the pymunk env's."""
    init = jax.numpy.asarray(mp.initial_states(seeds), jax.numpy.float32)
    # The chunked scan may take up to n_action_steps − 1 steps past the limit; draw a margin of 16.
    return init, nj.host_draws(noise, seeds, max_steps + 16, action_dim)


def rollout_on_seeds(
    policy: DiffusionPolicy,
    params: Any,
    task: str,
    seeds: np.ndarray,
    noise: NoiseConfig,
    key: jax.Array,
    env: mp.MJXPushT | None = None,
    **rollout_kwargs: Any,
) -> tuple[mp.State, dict[str, jax.Array]]:
    """`policy_rollout` over the episodes of `seeds` (start states and noise as the pymunk env's).

    `rollout_kwargs` go to `policy_rollout` (context_source, num_candidates, mode_coef, num_steps, ...).
    """
    if task != "pusht":
        raise ValueError(f"the MJX backend only has Push-T, got task {task!r}")
    env = env or default_env()
    spec = task_spec(task)
    init, draws = episode_inputs(seeds, noise, env.max_steps, policy.spec.action_dim)
    action_range = tuple(float(r) for r in spec.action_high - spec.action_low)
    return policy_rollout(
        env, policy, params, init, draws, key, noise, action_range=action_range, **rollout_kwargs
    )


def evaluate_policy_mjx(
    policy: DiffusionPolicy,
    params: Any,
    task: str,
    num_episodes: int,
    noise: NoiseConfig,
    seed: int = 0,
    context_source: str = "commanded",
    num_steps: int | None = None,
    method: str | None = None,
    num_candidates: int | None = None,
    mode_coef: float = 0.5,
    env: mp.MJXPushT | None = None,
    seed_start: int = 0,
    pick: str = "density",
) -> dict[str, Any]:
    """`eval.run.evaluate_policy` on the twin: the same seeds, noise streams, keys and summary."""
    seeds = eval_seeds(task, num_episodes, seed_start)
    spec = task_spec(task)
    final, traces = rollout_on_seeds(
        policy,
        params,
        task,
        seeds,
        noise,
        jax.random.key(seed),
        env,
        context_source=context_source,
        num_candidates=num_candidates,
        mode_coef=mode_coef,
        num_steps=num_steps,
        method=method,
        pick=pick,
        agent_dims=spec.agent_obs_dims,
    )
    # the agent's position before each action, as the host rollouts record it for their hovering count
    final, agent = jax.device_get((final, traces["obs"][..., list(spec.agent_obs_dims)]))
    out = summarize(final.score, final.success, final.steps, seeds)
    if spec.agent_obs_dims:
        lengths = np.asarray(final.steps)
        counts = still_counts(list(np.moveaxis(agent, 1, 0)), lengths, spec.still_steps, spec.still_motion)
        out.update(still_summary(counts, lengths))
    out["noise"] = {"kind": noise.kind, "level": noise.level}
    out["context_source"] = context_source
    out["backend"] = "mjx"
    return out
