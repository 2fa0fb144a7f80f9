"""Does the cheap validation rank a training run's checkpoints as a full evaluation does?

    python benchmarks/validation_ranking.py --run runs/pusht_s2l_cpu --stage student --out F.json
    python benchmarks/validation_ranking.py --run RUN --stage teacher --full-episodes 100 --out F.json

Retrains one stage of a finished pipeline run folder (its training config, as recorded in
`RUN/STAGE/ckpt`, on the same data) in a new folder (`--workdir`), and at every validation point scores
the EMA params twice on the validation seeds (200000.., never the test seeds): with the config's own
validation (`eval.val_episodes` episodes, what picks the best checkpoint) and with `--full-episodes`
episodes (the full evaluation's size), each through `pipeline.stages.make_validator`, so both decide as the
policy is evaluated. The JSON holds both scores per step, their Spearman rank correlation, which step
each picks, and the full score lost by taking the cheap pick (its regret). Read: the cheap validation is
fit to pick checkpoints when the full evaluation cannot tell its pick from the best: the paired 95% CI of
the two picks' full scores (same seeds) includes 0.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import ml_collections
import numpy as np

from s2l_jax.eval.metrics import mean_ci
from s2l_jax.pipeline.stages import make_validator
from s2l_jax.train.checkpoint import POLICY_FILE
from s2l_jax.train.loop import train_and_evaluate


def stage_config(run: Path, stage: str) -> ml_collections.ConfigDict:
    """The training config that `run/stage` was trained with, as its checkpoint recipe records it."""
    recipe = run / stage / "ckpt" / POLICY_FILE
    if not recipe.exists():
        raise SystemExit(f"error: {recipe} is missing: pass the folder of a finished pipeline run")
    return ml_collections.ConfigDict(json.loads(recipe.read_text())["config"])


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation, ties given their mean rank."""

    def ranks(x: np.ndarray) -> np.ndarray:
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        for v in np.unique(x):
            r[x == v] = r[x == v].mean()
        return r

    ra, rb = ranks(a), ranks(b)
    return float(np.corrcoef(ra, rb)[0, 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a finished pipeline run folder")
    ap.add_argument("--stage", default="student", choices=("student", "teacher"))
    ap.add_argument("--full-episodes", type=int, default=100)
    ap.add_argument("--workdir", default="", help="where to retrain (default RUN/validation_ranking_STAGE)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    run = Path(args.run)
    config = stage_config(run, args.stage)
    cheap_episodes = int(config.eval.val_episodes)
    if not cheap_episodes:
        raise SystemExit(f"error: {run / args.stage} was trained without validation (eval.val_episodes=0)")
    full_config = ml_collections.ConfigDict(config.to_dict())
    full_config.eval.val_episodes = args.full_episodes
    cheap, full = make_validator(config), make_validator(full_config)
    points: list[dict] = []
    full_scores: list[np.ndarray] = []

    def both(policy, params, key):
        t0 = time.perf_counter()
        c = cheap(policy, params, key)
        t1 = time.perf_counter()
        f = full(policy, params, key)
        full_scores.append(f["scores"])
        points.append(
            {"cheap": c["mean_score"], "full": f["mean_score"], "full_success": f["success_rate"],
             "cheap_s": t1 - t0, "full_s": time.perf_counter() - t1}
        )  # fmt: skip
        print(
            f"validation {len(points)}: cheap {c['mean_score']:.3f}, full {f['mean_score']:.3f}", flush=True
        )
        return c

    workdir = Path(args.workdir or run / f"validation_ranking_{args.stage}")
    if (workdir / "metrics.jsonl").exists():
        raise SystemExit(
            f"error: {workdir} already holds a training run; delete it or pass another --workdir"
        )
    summary = train_and_evaluate(config, workdir, validate=both)
    steps = [
        r["step"]
        for r in map(json.loads, (workdir / "metrics.jsonl").read_text().splitlines())
        if "val_score" in r
    ]
    cheap_s = np.array([p["cheap"] for p in points])
    full_s = np.array([p["full"] for p in points])
    pick, best = int(np.argmax(cheap_s)), int(np.argmax(full_s))
    # the cheap pick's full score minus the full pick's, paired over the same validation seeds
    gap_mean, gap_half = mean_ci(full_scores[pick] - full_scores[best])
    gap = {"mean": gap_mean, "ci95": [gap_mean - gap_half, gap_mean + gap_half]}
    out = {
        "run": str(run),
        "stage": args.stage,
        "device": str(jax.devices()[0]),
        "cheap_episodes": cheap_episodes,
        "full_episodes": args.full_episodes,
        "val_seed_start": int(config.eval.val_seed_start),
        "steps": steps[-len(points) :],
        "points": points,
        "spearman": spearman(cheap_s, full_s) if len(points) > 2 else None,
        "cheap_pick_step": steps[-len(points) :][pick],
        "full_pick_step": steps[-len(points) :][best],
        "regret": float(full_s[best] - full_s[pick]),
        "pick_gap": gap,
        "fit": bool(gap["ci95"][0] <= 0.0 <= gap["ci95"][1]) or pick == best,
        "seconds": summary["train_seconds_this_call"],
    }
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"{'step':>7} {'cheap':>7} {'full':>7}")
    for s, p in zip(out["steps"], points):
        print(f"{s:>7} {p['cheap']:>7.3f} {p['full']:>7.3f}")
    print(
        f"Spearman {out['spearman']}; cheap picks step {out['cheap_pick_step']}, full {out['full_pick_step']}; "
        f"regret {out['regret']:.3f}, paired {gap['mean']:+.3f} [{gap['ci95'][0]:+.3f}, {gap['ci95'][1]:+.3f}] "
        f"(fit: {out['fit']}); wrote {args.out}"
    )


if __name__ == "__main__":
    main()
