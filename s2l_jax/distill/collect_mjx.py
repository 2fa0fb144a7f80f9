"""Teacher collection on the MJX twin: mode-seeking rollouts of B envs as one jitted scan per batch.

The episodes land in the same resumable store, with the same fields, as `distill.collect` writes from
the pymunk env (obs, action, state per step; the chosen chunk and all candidate densities per decision;
seed, success, score, length, stalled, mean chosen density per episode), so the student trains on
either without knowing which backend made them. The stall rule runs inside the scan.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np

from s2l_jax.distill.collect import collect_into_store, collection_rule
from s2l_jax.envs import NoiseConfig, task_spec
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs.mjx_loop import default_twin, twin_episodes, with_episode_limit
from s2l_jax.policies.diffusion_policy import DiffusionPolicy
from s2l_jax.policies.unroll import StallRule
from s2l_jax.policies.unroll_scan import policy_unroll


def collect_batch_mjx(
    policy: DiffusionPolicy,
    params: Any,
    seeds: np.ndarray,
    key: jax.Array,
    cfg: ml_collections.ConfigDict,
    task: str = "pusht",
    env: mp.MJXPushT | None = None,
) -> list[dict[str, Any]]:
    """Rolls the teacher out on `seeds` in one scan and returns one episode dict per seed (as
    `distill.collect.collect_batch` does on the host). `env` defaults to the tuned 300-step twin;
    `cfg.max_steps` > 0 cuts its episodes there, as the host collection does."""
    if cfg.store_candidates:
        raise ValueError("store_candidates is not supported on the MJX backend; collect on pymunk")
    noise = NoiseConfig(kind=cfg.noise_kind, level=cfg.noise_level)
    rule, sampler = collection_rule(cfg)
    stall = StallRule(int(cfg.stall_patience), float(cfg.stall_min_improvement))
    env = with_episode_limit(env or default_twin(), int(cfg.get("max_steps", 0) or 0))  # as on the host
    loop, init, draws = twin_episodes(seeds, noise, env)
    final, traces = policy_unroll(
        loop, policy, params, init, draws, key,
        rule=rule, sampler=sampler, agent_dims=task_spec(task).agent_obs_dims, stall=stall,
        keep=("window", "z", "chosen_z"),
    )  # fmt: skip
    final, traces = jax.device_get((final.env, traces))
    dec = traces["decisions"]
    episodes = []
    for i, seed in enumerate(seeds):
        steps_on, dec_on = np.asarray(traces["active"][i]), np.asarray(dec["active"][i])
        chosen_z = np.asarray(dec["chosen_z"][i][dec_on], np.float64)
        episodes.append(
            {
                "steps": {
                    "obs": np.asarray(traces["obs"][i][steps_on], np.float32),
                    "action": np.asarray(traces["action"][i][steps_on], np.float32),
                    "state": np.asarray(traces["state"][i][steps_on], np.float32),
                },
                "extras": {
                    "chunk": np.asarray(dec["window"][i][dec_on], np.float32),
                    "density": np.asarray(dec["z"][i][dec_on], np.float32),
                },
                "meta": {
                    "seed": int(seed),
                    "success": bool(final.success[i]),
                    "score": float(final.score[i]),
                    "length": int(final.steps[i]),
                    "stalled": bool(traces["stalled"][i]) if "stalled" in traces else False,
                    "mean_chosen_density": float(chosen_z.mean()) if chosen_z.size else float("nan"),
                    "source": "teacher",
                    "backend": "mjx",
                },
            }
        )
    return episodes


def collect_teacher_rollouts_mjx(
    policy: DiffusionPolicy,
    params: Any,
    cfg: ml_collections.ConfigDict,
    task: str,
    out_dir: str | Path,
    env: mp.MJXPushT | None = None,
) -> dict[str, Any]:
    """`distill.collect.collect_teacher_rollouts` on the MJX twin: same store, seeds, keys and summary.

    Batches of `cfg.num_envs` episodes each run as one jitted scan (compiled once for the batch size;
    a shorter last batch compiles again). Resumable: committed seeds are skipped.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return collect_into_store(
        cfg,
        out_dir,
        lambda seeds, key: collect_batch_mjx(policy, params, seeds, key, cfg, task, env),
        desc="teacher rollouts (mjx)",
        summary_extra={"backend": "mjx"},
    )
