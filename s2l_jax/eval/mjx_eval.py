"""Evaluation on the MJX twin: the jitted unroll over a batch of seeds, summarized as the host's."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from s2l_jax.envs import eval_seeds, task_spec
from s2l_jax.envs.mjx_loop import twin, twin_episodes, with_episode_limit
from s2l_jax.envs.noise import NoiseConfig
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.policies.diffusion_policy import DiffusionPolicy
from s2l_jax.policies.unroll import still_counts
from s2l_jax.policies.unroll_scan import policy_unroll


def evaluate_on_twin(
    policy: DiffusionPolicy,
    params: Any,
    num_episodes: int,
    noise: NoiseConfig,
    rule: DecisionRule,
    sampler: Sampler,
    context_source: str = "commanded",
    seed: int = 0,
    seed_start: int = 0,
    physics: str = "",
    max_steps: int = 0,
) -> dict[str, np.ndarray]:
    """The twin's counterpart of the host unroll's output (per-episode arrays plus hovering counts) on
    the first `num_episodes` Push-T test seeds from `seed_start` (0 = the task's own), each at most
    `max_steps` steps long (0 = the task's limit)."""
    seeds = eval_seeds("pusht", num_episodes, seed_start)
    spec = task_spec("pusht")
    loop, init, draws = twin_episodes(seeds, noise, with_episode_limit(twin(physics), max_steps))
    final, traces = policy_unroll(
        loop, policy, params, init, draws, jax.random.key(seed),
        rule=rule, sampler=sampler, agent_dims=spec.agent_obs_dims, context_source=context_source,
    )  # fmt: skip
    # the agent's position before each action, as the host rollouts record it for their hovering count
    final, agent = jax.device_get((final.env, traces["obs"][..., list(spec.agent_obs_dims)]))
    lengths = np.asarray(final.steps)
    counts = still_counts(list(np.moveaxis(agent, 1, 0)), lengths, spec.still_steps, spec.still_motion)
    return {
        "seeds": seeds,
        "scores": np.asarray(final.score),
        "successes": np.asarray(final.success),
        "lengths": lengths,
        "still_steps": counts,
    }
