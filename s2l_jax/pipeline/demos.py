"""Generates scripted-expert demonstrations into a resumable DP-layout store, in parallel worker processes."""

from __future__ import annotations

import multiprocessing as mp
from collections import Counter
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np
from tqdm.auto import tqdm

from s2l_jax.data.replay_store import ReplayWriter, load_replay
from s2l_jax.envs import robomimic_tasks
from s2l_jax.io import write_json_atomic
from s2l_jax.pipeline.lineage import check_inputs, warn_fewer, without

STEP_KEYS = ("action", "state", "keypoint", "n_contacts")
DEMOS_GROW = ("demos.num_episodes",)  # a demo store may grow by more episodes


def demo_inputs(d: ml_collections.ConfigDict, task: str) -> dict[str, Any]:
    """What a demo store collected with the `demos` block `d` for `task` is made from (recorded beside it
    in inputs.json): the task and `d`'s fields but the worker count."""
    return {"task": task.removesuffix("_abs"), "demos": without(d.to_dict(), ("workers",))}


def _run(args: tuple[int, int | None, bool, float]) -> dict[str, Any]:
    from s2l_jax.experts.pusht_expert import run_expert_episode

    seed, style, legacy, action_noise = args
    return run_expert_episode(seed, style=style, legacy=legacy, action_noise=action_noise)


def demo_summary(path: str | Path) -> dict[str, Any]:
    """Success rate, score and length statistics of every episode in a demo store."""
    replay = load_replay(path)
    eps = replay.episodes
    if not eps:
        raise ValueError(f"demo store {path} holds no episodes")
    lengths = np.diff(np.asarray(replay.episode_ends), prepend=0)
    score = np.array([e.get("score", np.nan) for e in eps], np.float64)
    success = np.array([bool(e.get("success", False)) for e in eps])
    return {
        "num_episodes": len(eps),
        "num_steps": int(lengths.sum()),
        "success_rate": float(success.mean()),
        "mean_score": float(np.nanmean(score)),
        "mean_length": float(lengths.mean()),
        "median_length": float(np.median(lengths)),
        "max_length": int(lengths.max()),
        "styles": dict(Counter(str(e.get("style")) for e in eps)),
        "first_faces": dict(Counter(str(e.get("first_face")) for e in eps)),
        "lengths": [int(v) for v in lengths],
    }


def collect_expert_demos(
    d: ml_collections.ConfigDict, run_dir: str | Path, task: str = "pusht"
) -> dict[str, Any]:
    """Runs the expert of `task` on seeds `d.seed_start + i` (i < d.num_episodes), skipping seeds already stored.

    `d` is a config's `demos` block; the store is `<run_dir>/demos.zarr`, the summary `<run_dir>/summary.json`.
    RoboMimic tasks (`lift`, `can`, `square`, with or without `_abs`) go to `collect_robomimic_demos`, whose
    store holds both the delta and the absolute actions. A store collected with other settings (task, or
    `d`'s fields but `num_episodes` and `workers`, recorded in `<run_dir>/inputs.json`) is refused.
    """
    robomimic = task.removesuffix("_abs") in robomimic_tasks.TASKS
    if task != "pusht" and not robomimic:
        known = ["pusht", *sorted(robomimic_tasks.TASKS)]
        raise ValueError(
            f"no scripted expert for task {task!r}; experts: {known} (RoboMimic ones also as <task>_abs)"
        )
    fewer = check_inputs(run_dir, demo_inputs(d, task), "expert demos", grow=DEMOS_GROW)
    if robomimic:
        warn_fewer(run_dir, "expert demos", fewer)
        from s2l_jax.experts.robomimic_collect import collect_robomimic_demos

        return collect_robomimic_demos(task.removesuffix("_abs"), d, run_dir)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seeds = d.seed_start + np.arange(d.num_episodes)
    style = None if d.style < 0 else int(d.style)
    with ReplayWriter(run_dir / "demos.zarr") as writer:
        done = writer.completed_seeds()
        beyond = sorted(done - {int(s) for s in seeds})
        if beyond and not fewer:  # a store without a record of how many it was asked for
            fewer = [f"{len(done)} episodes stored, seeds up to {beyond[-1]} > {len(seeds)} asked"]
        warn_fewer(run_dir, "expert demos", fewer)
        todo = [int(s) for s in seeds if int(s) not in done]
        jobs = [(s, style, bool(d.legacy), float(d.get("action_noise", 0.0))) for s in todo]
        bar = tqdm(
            total=len(seeds),
            initial=len(seeds) - len(todo),
            desc="expert demos",
            unit="ep",
            disable=not len(todo),
        )
        ctx = mp.get_context("spawn")
        with ctx.Pool(max(1, d.workers)) if d.workers > 1 else _Serial() as pool:
            for ep in pool.imap(_run, jobs):
                meta = {
                    k: ep[k] for k in ("seed", "style", "success", "score", "length", "first_face") if k in ep
                }
                meta["source"] = "pusht_expert"
                writer.append({k: ep[k] for k in STEP_KEYS}, meta)
                bar.update(1)
        bar.close()
    summary = demo_summary(run_dir / "demos.zarr")
    write_json_atomic(run_dir / "summary.json", summary)
    return summary


class _Serial:
    """A stand-in for a process pool that runs jobs in this process (workers = 1)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def imap(self, fn, jobs):
        return map(fn, jobs)
