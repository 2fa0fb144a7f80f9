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
from tqdm.auto import tqdm

from s2l_jax.data.replay_store import ReplayWriter
from s2l_jax.distill.collect import rollout_summary
from s2l_jax.envs import NoiseConfig, task_spec
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.eval.jax_rollout import policy_rollout
from s2l_jax.eval.mjx_eval import default_env, episode_inputs
from s2l_jax.policies.diffusion_policy import DiffusionPolicy
from s2l_jax.train.checkpoint import write_json_atomic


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
    `distill.collect.collect_batch` does on the host). `env` defaults to the tuned 300-step twin."""
    if task != "pusht":
        raise ValueError(f"the MJX backend only has Push-T, got task {task!r}")
    if cfg.get("store_candidates", False):
        raise ValueError("store_candidates is not supported on the MJX backend; collect on pymunk")
    env = env or default_env()
    spec = task_spec(task)
    noise = NoiseConfig(kind=cfg.get("noise_kind", "none"), level=cfg.get("noise_level", 0.0))
    init, draws = episode_inputs(seeds, noise, env.max_steps, policy.spec.action_dim)
    final, traces = policy_rollout(
        env,
        policy,
        params,
        init,
        draws,
        key,
        noise,
        "commanded",
        int(cfg.num_candidates),
        float(cfg.mode_coef),
        int(cfg.n_modes),
        cfg.get("num_steps") or None,
        cfg.get("method") or None,
        tuple(float(r) for r in spec.action_high - spec.action_low),
        with_aux=True,
        stall_patience=int(cfg.stall_patience),
        stall_min_improvement=float(cfg.get("stall_min_improvement", 1e-6)),
    )
    final, traces = jax.device_get((final, traces))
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
                    "chunk": np.asarray(dec["chunk"][i][dec_on], np.float32),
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
    seeds = cfg.seed_start + np.arange(cfg.num_episodes)
    with ReplayWriter(out_dir / "rollouts.zarr") as writer:
        todo = np.array([s for s in seeds if int(s) not in writer.completed_seeds()], np.int64)
        bar = tqdm(total=len(seeds), initial=len(seeds) - len(todo), desc="teacher rollouts (mjx)", unit="ep")
        for start in range(0, len(todo), cfg.num_envs):
            batch = todo[start : start + cfg.num_envs]
            key = jax.random.fold_in(jax.random.key(cfg.seed), int(batch[0]))
            for ep in collect_batch_mjx(policy, params, batch, key, cfg, task, env):
                writer.append(ep["steps"], ep["meta"], extras=ep["extras"])
                bar.update(1)
        bar.close()
    summary = {**rollout_summary(out_dir / "rollouts.zarr"), "backend": "mjx"}
    write_json_atomic(out_dir / "summary.json", summary)
    return summary
