"""Teacher demo collection with mode seeking: batched rollouts into a resumable store."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np
from tqdm.auto import tqdm

from s2l_jax.data.replay_store import ReplayWriter, load_replay
from s2l_jax.distill.mode_seeking import propose_and_pick
from s2l_jax.envs import NoiseConfig, make_batched_env
from s2l_jax.parallel import mesh_from_config, replicate, shard_propose_padded
from s2l_jax.policies.diffusion_policy import DiffusionPolicy
from s2l_jax.train.checkpoint import write_json_atomic


def make_propose_and_select(
    policy: DiffusionPolicy,
    params: Any,
    num_candidates: int,
    n_modes: int,
    num_steps: int | None,
    method: str | None,
):
    """One jitted call: N candidate chunks for every env (vmapped), kNN densities, and the mode-seeking pick.

    Returns `fn(obs (B, To, O), key, d) -> (chosen (B, H, A) env units, index (B,), z (B, N), cands (B, N, H, A))`.
    Densities are computed in normalized action units, so that no action dimension's scale dominates the distances.
    """

    @jax.jit
    def fn(obs, key, d):
        return propose_and_pick(policy, params, obs, key, num_candidates, d, n_modes, num_steps, method)

    return fn


def _progress(info: dict[str, np.ndarray]) -> np.ndarray:
    """Task progress used by the stall rule (higher is better): the env's own `progress` if it reports one
    (robomimic: −(eef-to-object + object-to-goal distance) in m), else Push-T coverage, else the score."""
    for key in ("progress", "coverage", "score"):
        if key in info:
            return np.asarray(info[key], np.float64)
    raise KeyError(f"no progress measure among the env's info keys {sorted(info)}")


def collect_batch(
    propose,
    policy: DiffusionPolicy,
    seeds: np.ndarray,
    key: jax.Array,
    cfg: ml_collections.ConfigDict,
    task: str,
) -> list[dict[str, Any]]:
    """Rolls the teacher out on `seeds` (one env each) and returns one episode dict per seed.

    Stall rule: an episode whose progress has not risen by more than `cfg.stall_min_improvement` (default
    1e-6, in the task's progress units) for `cfg.stall_patience` decisions is stopped and flagged;
    `stall_patience` 0 disables it. `cfg.max_steps` (0 = the task's own limit) caps the episode length.
    """
    env = make_batched_env(
        task, len(seeds), NoiseConfig(kind=cfg.get("noise_kind", "none"), level=cfg.get("noise_level", 0.0))
    )
    try:
        return _roll_out(env, propose, policy, seeds, key, cfg)
    finally:
        env.close()  # worker-backed envs (robosuite) hold processes


def _roll_out(env, propose, policy: DiffusionPolicy, seeds: np.ndarray, key: jax.Array, cfg) -> list[dict]:
    s = policy.spec
    b = len(seeds)
    max_steps = min(env.max_steps, cfg.get("max_steps", 0) or env.max_steps)
    patience, min_gain = cfg.stall_patience, cfg.get("stall_min_improvement", 1e-6)
    obs = env.reset(seeds)
    hist = np.repeat(obs[:, None], s.n_obs_steps, axis=1)
    rec: list[dict[str, list]] = [
        {"obs": [], "action": [], "state": [], "chunk": [], "z": [], "chosen_z": [], "cands": []}
        for _ in range(b)
    ]
    best = np.full(b, -np.inf)
    since_best = np.zeros(b, np.int64)
    stalled = np.zeros(b, bool)
    t = 0
    while t < max_steps and not env.done.all():
        key, sub = jax.random.split(key)
        chosen, idx, z, cands = jax.device_get(propose(hist, sub, cfg.mode_coef))
        execute = np.asarray(policy.executed(chosen))
        was_active = ~env.done
        for i in np.flatnonzero(was_active):
            rec[i]["chunk"].append(chosen[i])
            rec[i]["z"].append(z[i])
            rec[i]["chosen_z"].append(z[i, idx[i]])
            if cfg.store_candidates:
                rec[i]["cands"].append(cands[i])
        for j in range(execute.shape[1]):
            if t >= max_steps or env.done.all():
                break
            for i in np.flatnonzero(~env.done):
                rec[i]["obs"].append(env.obs[i].copy())
                rec[i]["state"].append(env.envs[i].get_state())
                rec[i]["action"].append(execute[i, j])
            obs, _, _, _ = env.step(execute[:, j])
            hist = np.concatenate([hist[:, 1:], obs[:, None]], axis=1)
            t += 1
        progress = _progress(env.info_arrays())
        improved = progress > best + min_gain
        best = np.where(improved, progress, best)
        since_best = np.where(improved, 0, since_best + 1)
        if patience > 0:
            newly = was_active & ~env.done & (since_best >= patience)
            stalled |= newly
            env.done[newly] = True  # early stop: a stalled episode ends here and is flagged
    episodes = []
    for i in range(b):
        r = rec[i]
        ep = {
            "steps": {
                "obs": np.asarray(r["obs"], np.float32),
                "action": np.asarray(r["action"], np.float32),
                "state": np.asarray(r["state"], np.float32),
            },
            "extras": {
                "chunk": np.asarray(r["chunk"], np.float32),
                "density": np.asarray(r["z"], np.float32),
            },
            "meta": {
                "seed": int(seeds[i]),
                "success": bool(env.success[i]),
                "score": float(env.score[i]),
                "length": int(env.length[i]),
                "stalled": bool(stalled[i]),
                "mean_chosen_density": float(np.mean(r["chosen_z"])) if r["chosen_z"] else float("nan"),
                "source": "teacher",
            },
        }
        if cfg.store_candidates:
            ep["extras"]["candidates"] = np.asarray(r["cands"], np.float32)
        episodes.append(ep)
    return episodes


def collect_teacher_rollouts(
    policy: DiffusionPolicy, params: Any, cfg: ml_collections.ConfigDict, task: str, out_dir: str | Path
) -> dict[str, Any]:
    """Collects `cfg.num_episodes` teacher episodes (seeds from `cfg.seed_start`) into `out_dir/rollouts.zarr`.

    Resumable: seeds already committed are skipped, in batches of `cfg.num_envs` parallel envs.
    Writes `out_dir/summary.json` with success rate, mean score and mean chosen-chunk density.
    With `cfg.mesh.enabled` the N-candidate sampling of each decision is split by env over the mesh's
    devices (`shard_propose_padded`); the envs still step on the host.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mesh = mesh_from_config(cfg)
    propose = make_propose_and_select(
        policy,
        params if mesh is None else replicate(params, mesh),
        cfg.num_candidates,
        cfg.n_modes,
        cfg.get("num_steps") or None,
        cfg.get("method") or None,
    )
    if mesh is not None:
        propose = shard_propose_padded(propose, mesh)
    return collect_into_store(
        cfg, out_dir, lambda seeds, key: collect_batch(propose, policy, seeds, key, cfg, task)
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
        todo = np.array([s for s in seeds if int(s) not in writer.completed_seeds()], np.int64)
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
