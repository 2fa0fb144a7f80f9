"""Measures the Push-T expert: success, score, lengths, diversity across episodes and throughput.

PYTHONPATH=. python benchmarks/bench_pusht_expert.py --seeds 100000:100100 --workers 1 --out expert.json
"""

from __future__ import annotations

import argparse
import collections
import json
import time
from multiprocessing import Pool

import numpy as np

from s2l_jax.experts.pusht_expert import STYLES, run_expert_episode


def _episode(args: tuple[int, int | None]) -> dict:
    seed, style = args
    ep = run_expert_episode(seed, style=style)
    return {
        "seed": seed,
        "style": ep["style"],
        "style_name": ep["style_name"],
        "success": bool(ep["success"]),
        "score": float(ep["score"]),
        "length": int(ep["length"]),
        "first_face": ep["first_face"],
        "path_len": float(np.linalg.norm(np.diff(ep["state"][:, :2], axis=0), axis=1).sum()),
        "agent_path": ep["state"][:, :2],
    }


def entropy_bits(labels: list) -> float:
    """Shannon entropy (bits) of the empirical distribution of `labels`."""
    counts = np.array(list(collections.Counter(labels).values()), dtype=float)
    p = counts / counts.sum()
    return float(-(p * np.log2(p)).sum())


def path_spread(paths: list[np.ndarray], n: int = 32) -> float:
    """Mean per-step distance (px) between agent paths of different styles from the same seed set.

    Each path is resampled to n points by arc fraction; the spread is the mean distance of a path to
    the mean path of its seed over styles — 0 when the styles move the agent identically.
    """
    res = []
    for p in paths:
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        q = np.linspace(0, s[-1], n)
        res.append(np.stack([np.interp(q, s, p[:, 0]), np.interp(q, s, p[:, 1])], 1))
    r = np.stack(res)
    return float(np.linalg.norm(r - r.mean(0), axis=-1).mean())


def run(jobs: list[tuple[int, int | None]], workers: int) -> tuple[list[dict], float]:
    t0 = time.time()
    if workers <= 1:
        eps = [_episode(j) for j in jobs]
    else:
        with Pool(workers) as pool:
            eps = pool.map(_episode, jobs)
    return eps, time.time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100000:100100")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--style", type=int, default=None, help="force one style (default: the seed's)")
    ap.add_argument("--spread_seeds", type=int, default=20, help="seeds rerun under every style")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    a, b = (int(v) for v in args.seeds.split(":"))
    seeds = list(range(a, b))

    eps, wall = run([(s, args.style) for s in seeds], args.workers)
    lengths = np.array([e["length"] for e in eps])
    faces = [e["first_face"] for e in eps]
    by_style = collections.defaultdict(list)
    for e in eps:
        by_style[e["style_name"]].append(e)
    # Rerun a few seeds under every style: how far the styles' agent paths differ for the same start.
    spread_seeds = seeds[: args.spread_seeds]
    multi, _ = run([(s, k) for s in spread_seeds for k in range(len(STYLES))], args.workers)
    spreads = [path_spread([m["agent_path"] for m in multi if m["seed"] == s]) for s in spread_seeds]
    out = {
        "seeds": args.seeds,
        "n_episodes": len(eps),
        "success_rate": float(np.mean([e["success"] for e in eps])),
        "mean_score": float(np.mean([e["score"] for e in eps])),
        "mean_length": float(lengths.mean()),
        "median_length": float(np.median(lengths)),
        "first_face_counts": dict(collections.Counter(faces)),
        "first_face_entropy_bits": entropy_bits(faces),
        "per_style": {
            k: {
                "n": len(v),
                "success_rate": float(np.mean([e["success"] for e in v])),
                "mean_length": float(np.mean([e["length"] for e in v])),
                "first_face_counts": dict(collections.Counter(e["first_face"] for e in v)),
            }
            for k, v in sorted(by_style.items())
        },
        "style_path_spread_px": float(np.mean(spreads)) if len(STYLES) > 1 else 0.0,
        "mean_agent_path_px": float(np.mean([e["path_len"] for e in eps])),
        "workers": args.workers,
        "wall_s": wall,
        "episodes_per_min_per_core": len(eps) / wall * 60 / max(1, args.workers),
        "failed_seeds": [e["seed"] for e in eps if not e["success"]],
    }
    print(json.dumps(out, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
