"""Closed-loop validation during training: a few static-env episodes, decided as the policy is evaluated.

One `ClosedLoopValidator` scores one model (`__call__`, the `train.loop.Validator` signature) or K models
of one structure in one unroll (`many`: each on its own copy of the validation seeds, deciding in one
vmapped policy call per step), so a vmapped group of students validates at the cost of about one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from s2l_jax.envs import NoiseConfig, episode_cut, make_batched_env, task_spec
from s2l_jax.pipeline.checkpoint_eval import env_workers
from s2l_jax.policies.decision import ActFn, DecisionRule, Sampler, make_act_fn, make_act_fn_many
from s2l_jax.policies.diffusion_policy import DiffusionPolicy, PolicySpec
from s2l_jax.policies.unroll import unroll


@dataclasses.dataclass(frozen=True)
class ClosedLoopValidator:
    """Episodes of `task` on `seeds` in the static env, deciding by `rule` with `sampler`; equal
    validators (same fields) may validate their models together (`many`)."""

    task: str
    seeds: tuple[int, ...]
    rule: DecisionRule
    sampler: Sampler
    agent_dims: tuple[int, ...]
    workers: int | None
    max_steps: int = 0  # steps per episode at most (0 = the task's limit)

    def __call__(self, policy: DiffusionPolicy, params: Any, key: jax.Array) -> dict[str, Any]:
        """The mean score, success rate and per-episode scores of one model."""
        act = make_act_fn(policy, params, self.rule, self.sampler, self.agent_dims)
        return self._scores(act, policy.spec, 1, key)[0]

    def many(
        self, policies: Sequence[DiffusionPolicy], params_K: Any, keys_K: jax.Array
    ) -> list[dict[str, Any]]:
        """`[self(policies[k], params_K[k], keys_K[k]) for k]` as one unroll: model k on its own copy of
        the seeds with its own key, all K deciding in one vmapped call (equal to the separate
        validations up to the float rounding of vmapped kernels). The policies must share a structure
        (spec and denoiser; the training-only context noise σ may differ); `params_K` is stacked."""
        # σ corrupts the context in training only: the policies decide alike whatever theirs
        plain = [p.replace(spec=dataclasses.replace(p.spec, context_noise=0.0)) for p in policies]
        if len({(p.spec, p.model) for p in plain}) > 1:
            raise ValueError("many() validates policies of one structure (spec and denoiser) only")
        policy_K = jax.tree.map(lambda *x: jnp.stack(x), *plain)
        act = make_act_fn_many(policy_K, params_K, self.rule, self.sampler, self.agent_dims)
        return self._scores(act, plain[0].spec, len(policies), keys_K)

    def _scores(self, act: ActFn, spec: PolicySpec, k: int, key: jax.Array) -> list[dict[str, Any]]:
        seeds = np.tile(np.asarray(self.seeds), k)
        with make_batched_env(self.task, len(seeds), NoiseConfig(), self.workers) as env:
            raw = unroll(env, act, spec, seeds, key, max_steps=self.max_steps)
        scores_K = np.asarray(raw["scores"], np.float64).reshape(k, -1)
        successes_K = np.asarray(raw["successes"]).reshape(k, -1)
        # the K models' episodes ran as one unroll: each reports that unroll's time
        split = {"policy": raw["policy_seconds"], "env": raw["env_seconds"]}
        return [
            {
                "mean_score": float(s.mean()),
                "success_rate": float(np.mean(w)),
                "scores": s,
                "seconds_split": split,
            }
            for s, w in zip(scores_K, successes_K)
        ]


def make_validator(config: ml_collections.ConfigDict) -> ClosedLoopValidator | None:
    """The closed-loop validation of a training config: `eval.val_episodes` episodes from
    `eval.val_seed_start` in the static env, deciding as the policy is evaluated (`eval.rule`,
    `eval.sampler`); None without validation episodes. It returns the mean score, the success rate and
    the per-episode scores, and the wall seconds spent deciding and stepping (`seconds_split`)."""
    ev = config.eval
    if not ev.val_episodes:
        return None
    return ClosedLoopValidator(
        task=config.task,
        seeds=tuple(int(s) for s in ev.val_seed_start + np.arange(ev.val_episodes)),
        rule=DecisionRule.from_config(ev.rule),
        sampler=Sampler.from_config(ev.sampler),
        agent_dims=tuple(task_spec(config.task).agent_obs_dims),
        workers=env_workers(config),
        max_steps=episode_cut(config.task, int(ev.get("max_steps", 0) or 0)),
    )
