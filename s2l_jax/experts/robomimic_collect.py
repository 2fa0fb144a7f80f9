"""Generates RoboMimic expert demos (obs, delta and absolute actions) into a resumable replay store."""

from __future__ import annotations

import multiprocessing as mp
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np
from tqdm.auto import tqdm

from s2l_jax.data.replay_store import ReplayWriter, load_replay
from s2l_jax.io import write_json_atomic

STEP_KEYS = ("obs", "action", "abs_action")
META_KEYS = ("seed", "task", "style", "success", "score", "length", "last_phase", "seconds")
_ENV: dict[str, Any] = {}  # one env per worker process and task, built on first use


def _episode(args: tuple[str, int]) -> dict[str, Any]:
    from s2l_jax.envs import robomimic_tasks as rt
    from s2l_jax.experts.robomimic_expert import run_expert_episode

    task, seed = args
    if task not in _ENV:
        _ENV[task] = rt.make_env(task)
    return run_expert_episode(task, seed, _ENV[task])


def expert_episodes(task: str, seeds: Sequence[int], workers: int = 1) -> Iterator[dict[str, Any]]:
    """Runs the `task` expert on `seeds` (in `workers` spawn processes when > 1), yielding episodes in order."""
    jobs = [(task, int(s)) for s in seeds]
    if workers <= 1:
        yield from map(_episode, jobs)
        return
    with mp.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap(_episode, jobs)


def robomimic_demo_summary(path: str | Path, seconds: float | None = None) -> dict[str, Any]:
    """Success rate, length statistics, style counts (and throughput if `seconds` is given) of a store."""
    replay = load_replay(path, keys=[])
    eps = replay.episodes
    if not eps:
        raise ValueError(f"demo store {path} holds no episodes")
    lengths = np.diff(np.asarray(replay.episode_ends), prepend=0)
    success = np.array([bool(e.get("success", False)) for e in eps])
    out: dict[str, Any] = {
        "task": eps[0].get("task"),
        "num_episodes": len(eps),
        "num_steps": int(lengths.sum()),
        "success_rate": float(success.mean()),
        "mean_length": float(lengths.mean()),
        "mean_success_length": float(lengths[success].mean()) if success.any() else None,
        "max_length": int(lengths.max()),
        "styles": dict(Counter(str(e.get("style")) for e in eps)),
        "failed_seeds": [int(e["seed"]) for e in eps if not e.get("success", False)],
        "lengths": [int(v) for v in lengths],
    }
    if seconds is not None:
        out["collect_seconds"] = seconds
    return out


def collect_robomimic_demos(task: str, d: ml_collections.ConfigDict, run_dir: str | Path) -> dict[str, Any]:
    """Runs the expert on seeds `d.seed_start + i` (i < d.num_episodes), skipping seeds already stored.

    Writes `<run_dir>/demos.zarr` (data/obs, data/action (7-D delta), data/abs_action (10-D)) and
    `<run_dir>/summary.json`; failed episodes are stored too (flagged) unless `d.keep_failures` is False.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seeds = d.seed_start + np.arange(d.num_episodes)
    start, new_steps, new_eps = time.perf_counter(), 0, 0
    with ReplayWriter(run_dir / "demos.zarr") as writer:
        todo = [int(s) for s in seeds if int(s) not in writer.completed_seeds()]
        bar = tqdm(
            total=len(seeds),
            initial=len(seeds) - len(todo),
            desc=f"{task} expert demos",
            unit="ep",
            disable=not len(todo),
        )
        for ep in expert_episodes(task, todo, d.workers):
            new_steps, new_eps = new_steps + ep["length"], new_eps + 1
            if ep["success"] or d.get("keep_failures", True):
                meta = {k: ep[k] for k in META_KEYS}
                meta["source"] = "robomimic_expert"
                writer.append({k: ep[k] for k in STEP_KEYS}, meta)
            bar.update(1)
        bar.close()
    seconds = time.perf_counter() - start
    summary = robomimic_demo_summary(run_dir / "demos.zarr")
    summary["throughput"] = {
        "episodes": new_eps,
        "seconds": seconds,
        "workers": int(d.workers),
        "env_steps_per_s": new_steps / seconds if new_eps else None,
        "episodes_per_min": 60 * new_eps / seconds if new_eps else None,
    }
    write_json_atomic(run_dir / "summary.json", summary)
    return summary
