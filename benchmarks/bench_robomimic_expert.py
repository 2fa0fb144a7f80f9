"""RoboMimic scripted experts: success and throughput over N seeds per task, and the B=8 worker speed-up.

    PYTHONPATH=. nice -n 5 python benchmarks/bench_robomimic_expert.py --tasks lift,can,square \
        --seeds 100000:100100 --workers 2 --out results/cpu_2core/robomimic_expert.json

Speed-up: env steps/s of one in-process env vs a B=8 `ProcessBatchedEnv` (one worker per core, and one
per env), all stepping the same smooth open-loop actions in alternating timed blocks (medians over the
rounds); resets and worker start-up are not timed. `--speedup_only` reruns just that part.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import time

import numpy as np

from s2l_jax.envs import make_batched_env
from s2l_jax.envs import robomimic_tasks as rt
from s2l_jax.experts.robomimic_collect import expert_episodes
from s2l_jax.io import write_json_atomic


def wiggle(t: int) -> np.ndarray:
    """A smooth 7-D delta action that keeps the arm moving in free space (every env gets the same one)."""
    pos = 0.3 * np.sin(t / 10.0 + np.arange(3))
    return np.concatenate([pos, np.zeros(3), [np.sign(np.sin(t / 25.0))]])


def expert_stats(task: str, seeds: list[int], workers: int) -> dict:
    start = time.perf_counter()
    eps = [
        {k: ep[k] for k in ("seed", "success", "length", "style", "last_phase", "seconds")}
        for ep in expert_episodes(task, seeds, workers)
    ]
    wall = time.perf_counter() - start
    lengths = np.array([e["length"] for e in eps])
    success = np.array([e["success"] for e in eps])
    steps = int(lengths.sum())
    busy = float(sum(e["seconds"] for e in eps))  # per-episode time inside the workers
    return {
        "n_episodes": len(eps),
        "success_rate": float(success.mean()),
        "mean_length": float(lengths.mean()),
        "mean_success_length": float(lengths[success].mean()) if success.any() else None,
        "styles": dict(collections.Counter(e["style"] for e in eps)),
        "success_by_style": {
            k: float(np.mean([e["success"] for e in eps if e["style"] == k]))
            for k in sorted({e["style"] for e in eps})
        },
        "failed_seeds": [e["seed"] for e in eps if not e["success"]],
        "failed_last_phase": dict(collections.Counter(e["last_phase"] for e in eps if not e["success"])),
        "workers": workers,
        "wall_s": wall,
        "env_steps": steps,
        "env_steps_per_s_wall": steps / wall,
        "env_steps_per_s_per_worker": steps / busy,
        "episodes_per_min_wall": 60 * len(eps) / wall,
    }


def speedup(task: str, batch: int, steps: int, rounds: int = 5, warmup: int = 10) -> dict:
    """Median env steps/s of one env and of B-env worker pools, measured in alternating blocks of `steps`.

    Alternating blocks keep slow drifts of a shared machine's load from favouring either side.
    """
    single = rt.make_env(task)
    single.reset(seed=0)
    pools = {"one_worker": (1, 1), "per_core": (batch, None), "per_env": (batch, batch)}
    envs = {k: make_batched_env(task, b, num_workers=w) for k, (b, w) in pools.items()}
    rates: dict[str, list[float]] = {k: [] for k in ["single", *pools]}
    t = 0
    try:
        for env in envs.values():
            env.reset(np.arange(env.batch_size))
        for r in range(rounds + 1):
            for k in rates:
                n = warmup if r == 0 else steps
                start = time.perf_counter()
                for i in range(n):
                    a = wiggle(t + i)
                    if k == "single":
                        single.step(a)
                    else:
                        envs[k].step(np.repeat(a[None], envs[k].batch_size, axis=0))
                elapsed = time.perf_counter() - start
                if r > 0:  # round 0 warms up every pool
                    rates[k].append((1 if k == "single" else envs[k].batch_size) * n / elapsed)
            t += steps
    finally:
        for env in envs.values():
            env.close()
    base = float(np.median(rates["single"]))
    out: dict = {"single_env_steps_per_s": base, "batch": batch, "steps_per_block": steps, "rounds": rounds}
    out["single_env_rounds"] = rates["single"]
    for k, env in envs.items():
        med = float(np.median(rates[k]))
        out[k] = {"batch": env.batch_size, "workers": env.num_workers, "env_steps_per_s": med,
                  "speedup": med / base, "rounds": rates[k]}  # fmt: skip
    return out


def table(results: dict) -> str:
    lines = [
        "| task | episodes | success | mean length | steps/s (wall, all workers) | steps/s per worker "
        "| 1 env steps/s | B=8 steps/s (per core) | speed-up | B=8 steps/s (per env) | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, r in results["tasks"].items():
        e, s = r["expert"], r["speedup"]
        lines.append(
            f"| {task} | {e['n_episodes']} | {e['success_rate']:.2f} | {e['mean_length']:.1f} "
            f"| {e['env_steps_per_s_wall']:.1f} | {e['env_steps_per_s_per_worker']:.1f} "
            f"| {s['single_env_steps_per_s']:.1f} | {s['per_core']['env_steps_per_s']:.1f} "
            f"| {s['per_core']['speedup']:.2f}x | {s['per_env']['env_steps_per_s']:.1f} | {s['per_env']['speedup']:.2f}x |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="lift,can,square")
    ap.add_argument("--seeds", default="100000:100100")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--speed_steps", type=int, default=40, help="env steps per timed block")
    ap.add_argument("--speed_rounds", type=int, default=5)
    ap.add_argument("--out", default="results/cpu_2core/robomimic_expert.json")
    ap.add_argument(
        "--speedup_only", action="store_true", help="rerun only the speed-up, keep --out's expert stats"
    )
    args = ap.parse_args()
    a, b = (int(v) for v in args.seeds.split(":"))
    seeds = list(range(a, b))
    if args.speedup_only:
        with open(args.out) as f:
            results = json.load(f)
        for task in args.tasks.split(","):
            results["tasks"][task]["speedup"] = speedup(task, args.batch, args.speed_steps, args.speed_rounds)
            results["tasks"][task]["speedup"]["load_average"] = os.getloadavg()
            write_json_atomic(args.out, results)
        results["table"] = table(results)
        write_json_atomic(args.out, results)
        print(results["table"])
        return
    results = {"seeds": args.seeds, "cpu_count": os.cpu_count(), "tasks": {}}
    for task in args.tasks.split(","):
        results["tasks"][task] = {
            "expert": expert_stats(task, seeds, args.workers),
            "speedup": speedup(task, args.batch, args.speed_steps, args.speed_rounds),
        }
        results["tasks"][task]["speedup"]["load_average"] = os.getloadavg()
        write_json_atomic(args.out, results)  # partial results survive an interrupted run
        print(f"{task}: {json.dumps(results['tasks'][task]['expert']['success_rate'])} success", flush=True)
    results["table"] = table(results)
    write_json_atomic(args.out, results)
    print(results["table"])


if __name__ == "__main__":
    main()
