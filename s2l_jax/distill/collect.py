"""Teacher demo collection with mode seeking: batched rollouts into a resumable store."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np
from tqdm.auto import tqdm

from s2l_jax.data.replay_store import ReplayWriter, load_replay
from s2l_jax.envs import NoiseConfig, make_batched_env, task_spec
from s2l_jax.io import write_json_atomic
from s2l_jax.parallel import mesh_from_config
from s2l_jax.policies.decision import ActFn, DecisionRule, Sampler, make_act_fn
from s2l_jax.policies.diffusion_policy import DiffusionPolicy
from s2l_jax.policies.unroll import StallRule, TrajectoryRecorder, unroll


def collection_rule(cfg: ml_collections.ConfigDict) -> tuple[DecisionRule, Sampler]:
    """The teacher's decision rule and sampler while it collects (`collect.rule`, `collect.sampler`)."""
    return DecisionRule.from_config(cfg.rule), Sampler.from_config(cfg.sampler)


def collect_batch(
    act_fn: ActFn,
    policy: DiffusionPolicy,
    seeds: np.ndarray,
    key: jax.Array,
    cfg: ml_collections.ConfigDict,
    task: str,
    workers: int | None = None,
) -> list[dict[str, Any]]:
    """Rolls the teacher out on `seeds` (one env each) with its mode-seeking decisions `act_fn` and
    returns one episode dict per seed.

    Stall rule (`policies.unroll.StallRule`): an episode whose progress has not risen by more than
    `cfg.stall_min_improvement` for `cfg.stall_patience` decisions is stopped and flagged; 0 disables
    it. `cfg.max_steps` (0 = the task's own limit) caps the episode length. `workers`: the host envs'
    processes (`envs.make_batched_env`).
    """
    noise = NoiseConfig(kind=cfg.noise_kind, level=cfg.noise_level)
    stall = StallRule(int(cfg.stall_patience), float(cfg.stall_min_improvement))
    with make_batched_env(task, len(seeds), noise, workers) as env:  # worker-backed envs hold processes
        rec = TrajectoryRecorder(len(seeds), candidates=cfg.store_candidates)
        out = unroll(
            env, act_fn, policy.spec, seeds, key, max_steps=cfg.max_steps, stall=stall, recorders=[rec]
        )
    return [_episode(out, i, cfg.store_candidates) for i in range(len(seeds))]


def _episode(out: dict[str, Any], i: int, candidates: bool) -> dict[str, Any]:
    """The store record of episode i of an unroll with a `TrajectoryRecorder`."""
    steps, dec = out["trajectories"][i], out["decisions"][i]
    ep = {
        "steps": {k: np.asarray(steps[k], np.float32) for k in ("obs", "action", "state")},
        "extras": {
            "chunk": np.asarray(dec["chunk"], np.float32),
            "density": np.asarray(dec["z"], np.float32),
        },
        "meta": {
            "seed": int(out["seeds"][i]),
            "success": bool(out["successes"][i]),
            "score": float(out["scores"][i]),
            "length": int(out["lengths"][i]),
            "stalled": bool(out["stalled"][i]),
            "mean_chosen_density": float(np.mean(dec["chosen_z"])) if dec["chosen_z"] else float("nan"),
            "source": "teacher",
        },
    }
    if candidates:
        ep["extras"]["candidates"] = np.asarray(dec["candidates"], np.float32)
    return ep


def collect_teacher_rollouts(
    policy: DiffusionPolicy,
    params: Any,
    cfg: ml_collections.ConfigDict,
    task: str,
    out_dir: str | Path,
    workers: int | None = None,
) -> dict[str, Any]:
    """Collects `cfg.num_episodes` teacher episodes (seeds from `cfg.seed_start`) into `out_dir/rollouts.zarr`,
    the host envs in `workers` processes (`envs.make_batched_env`; None = the task's way).

    Resumable: seeds already committed are skipped, in batches of `cfg.num_envs` parallel envs.
    Writes `out_dir/summary.json` with success rate, mean score and mean chosen-chunk density.
    With `cfg.mesh.enabled` the N-candidate sampling of each decision is split by env over the mesh's
    devices (`make_act_fn`); the envs still step on the host.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mesh = mesh_from_config(cfg)
    rule, sampler = collection_rule(cfg)
    dims = task_spec(task).agent_obs_dims  # what a "farthest" pick measures from
    act_fn = make_act_fn(policy, params, rule, sampler, dims, mesh)
    return collect_into_store(
        cfg, out_dir, lambda seeds, key: collect_batch(act_fn, policy, seeds, key, cfg, task, workers)
    )


def collect_into_store(
    cfg: ml_collections.ConfigDict,
    out_dir: Path,
    run_batch: Callable[[np.ndarray, jax.Array], list[dict[str, Any]]],
    desc: str = "teacher rollouts",
    summary_extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The resumable collection driver shared by the host and MJX backends.

    Seeds `cfg.seed_start + i` not yet committed in `out_dir/rollouts.zarr` go to `run_batch(seeds, key)`
    in batches of `cfg.num_envs` (the key folded with the batch's first seed); its episodes are appended
    as they come. Writes and returns `out_dir/summary.json` (`rollout_summary` plus `summary_extra`).
    """
    seeds = cfg.seed_start + np.arange(cfg.num_episodes)
    with ReplayWriter(out_dir / "rollouts.zarr") as writer:
        todo = _todo(seeds, writer.completed_seeds())
        bar = tqdm(
            total=len(seeds), initial=len(seeds) - len(todo), desc=desc, unit="ep", disable=not len(todo)
        )
        for start in range(0, len(todo), cfg.num_envs):
            batch = todo[start : start + cfg.num_envs]
            key = jax.random.fold_in(jax.random.key(cfg.seed), int(batch[0]))
            for ep in run_batch(batch, key):
                writer.append(ep["steps"], ep["meta"], extras=ep["extras"])
                bar.update(1)
        bar.close()
    summary = {**rollout_summary(out_dir / "rollouts.zarr"), **(summary_extra or {})}
    write_json_atomic(out_dir / "summary.json", summary)
    return summary


def _todo(seeds: np.ndarray, completed: set[int]) -> np.ndarray:
    return np.array([s for s in seeds if int(s) not in completed], np.int64)


def missing_seeds(cfg: ml_collections.ConfigDict, out_dir: str | Path) -> np.ndarray:
    """The seeds of collection `cfg` that `out_dir/rollouts.zarr` does not hold yet (all of them when
    there is no store)."""
    seeds = cfg.seed_start + np.arange(cfg.num_episodes)
    store = Path(out_dir) / "rollouts.zarr"
    if not store.exists():
        return seeds
    return _todo(seeds, {int(e["seed"]) for e in load_replay(store).episodes})


def finished_summary(out_dir: str | Path) -> dict[str, Any]:
    """The summary of a complete collection in `out_dir`: the one it wrote, or, where that is missing or
    counts other episodes (a run cut off between its last episode and its summary), made from its store."""
    path, summary = Path(out_dir) / "summary.json", rollout_summary(Path(out_dir) / "rollouts.zarr")
    if path.exists():
        written = json.loads(path.read_text())
        if written.get("num_episodes") == summary["num_episodes"]:
            return written
    write_json_atomic(path, summary)
    return summary


def rollout_summary(path: str | Path) -> dict[str, Any]:
    """Success rate, mean score, stall rate and mean chosen density over a rollout store."""
    eps = load_replay(path).episodes
    get = lambda k: np.array([e[k] for e in eps], np.float64)
    return {
        "num_episodes": len(eps),
        "success_rate": float(get("success").mean()),
        "mean_score": float(get("score").mean()),
        "stall_rate": float(get("stalled").mean()),
        "mean_length": float(get("length").mean()),
        "mean_chosen_density": float(np.nanmean(get("mean_chosen_density"))),
    }
