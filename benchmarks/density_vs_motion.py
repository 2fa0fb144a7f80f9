"""Does the kNN density of mode seeking favour candidate chunks that barely move the agent?

    python benchmarks/density_vs_motion.py --checkpoint runs/pusht_s2l_cpu_v9/teacher/ckpt \\
        --episodes 20 --workdir /tmp/dvm --out results/cpu_2core_mode_coef/density_vs_motion.json

Collects `--episodes` Push-T teacher rollouts with the main job's collection settings
(`pusht_s2l.py:--variant`'s `collect`, N=16 candidates, d = `--mode-coef`) with every decision's candidate
set stored. Then for each decision it measures each candidate's motion: the distance from the agent (at
the decision) to the chunk's last executed target, the point its `n_action_steps` commanded actions end
at (the agent lags its targets; an episode's last decision may run fewer steps). It reports:
- the Spearman rank correlation between that motion and the candidate's density z, per decision,
  averaged over decisions (negative: denser candidates move less);
- the motion of the densest candidate next to the median motion of the set;
- how often the densest candidate is among the quarter of the set that moves least;
- the mean density rank (0 = sparsest, N − 1 = densest; (N − 1) / 2 on average) of the candidates in
  bands of motion (0–10, 10–20, 20–40, 40–80, 80+ px), and in the decisions whose median candidate
  moves less than 10 px, the densest candidate's motion next to the median.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from experiments.configs import pusht_s2l
from s2l_jax.data.replay_store import load_replay
from s2l_jax.distill.collect import collect_teacher_rollouts
from s2l_jax.envs import task_spec
from s2l_jax.io import write_json_atomic
from s2l_jax.train.checkpoint import load_policy

MOTION_BANDS = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0), (80.0, float("inf")))


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks along the last axis (0 = smallest)."""
    return np.argsort(np.argsort(x, axis=-1), axis=-1).astype(np.float64)


def spearman_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Spearman correlation of each row of `a` with the same row of `b` (no ties assumed)."""
    ra, rb = _ranks(a), _ranks(b)
    ra -= ra.mean(-1, keepdims=True)
    rb -= rb.mean(-1, keepdims=True)
    return (ra * rb).sum(-1) / np.sqrt((ra**2).sum(-1) * (rb**2).sum(-1))


def decision_motion(
    store: str | Path, n_exec: int, agent_dims: tuple[int, ...], slot: int
) -> tuple[np.ndarray, np.ndarray]:
    """(motion (D, N), density (D, N)) over every decision of every episode in `store`: the distance from
    the agent at the decision (every `n_exec` steps) to each candidate's target at chunk slot `slot`."""
    replay = load_replay(store, keys=("obs", "candidates", "density"))
    motion, density = [], []
    for i in range(replay.num_episodes):
        ep = replay.episode(i)
        cands, z = ep["candidates"], ep["density"]  # (D, N, H, A), (D, N)
        agent = ep["obs"][::n_exec][: len(cands)][:, list(agent_dims)]  # the agent at each decision
        motion.append(np.linalg.norm(cands[:, :, slot] - agent[:, None], axis=-1))
        density.append(z)
    return np.concatenate(motion), np.concatenate(density)


def check_workdir(workdir: Path, settings: dict) -> None:
    """Records `settings` (the checkpoint and the collection, episodes aside) in `workdir`, or checks that
    the ones recorded there match: a store of another teacher or collection is not resumed into."""
    path = Path(workdir) / "settings.json"
    if path.exists():
        recorded = json.loads(path.read_text())
        if recorded != settings:
            diff = sorted(k for k in settings.keys() | recorded.keys() if settings.get(k) != recorded.get(k))
            raise SystemExit(
                f"{workdir} holds rollouts of other settings (differing: {', '.join(diff)}); "
                "pass a fresh --workdir or the same settings"
            )
    elif (Path(workdir) / "rollouts.zarr").exists():
        raise SystemExit(f"{workdir} holds rollouts without recorded settings; pass a fresh --workdir")
    else:
        write_json_atomic(path, settings)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="teacher checkpoint folder")
    ap.add_argument("--variant", default="cpu", help="pusht_s2l variant whose collection settings are used")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--mode-coef", type=float, default=0.0, help="d of the collection (0: uniform pick)")
    ap.add_argument(
        "--workdir", required=True, help="folder for the rollout store (resumed if its settings match)"
    )
    ap.add_argument("--out", required=True, help="JSON path")
    args = ap.parse_args()

    policy, params, _ = load_policy(args.checkpoint)
    cfg = pusht_s2l.get_config(args.variant).collect
    cfg.num_episodes, cfg.num_envs = args.episodes, min(args.episodes, cfg.num_envs)
    cfg.store_candidates, cfg.rule.mode_coef = True, args.mode_coef
    # more episodes of the same collection extend the store; any other change needs a fresh workdir
    settings = {"checkpoint": str(Path(args.checkpoint).resolve()), "variant": args.variant}
    settings |= {k: v for k, v in cfg.to_dict().items() if k not in ("num_episodes", "num_envs")}
    check_workdir(args.workdir, settings)
    summary = collect_teacher_rollouts(policy, params, cfg, "pusht", args.workdir)
    s = policy.spec
    # the candidates are whole predicted chunks: the executed part ends at this slot
    last_exec = s.action_offset + s.n_action_steps - 1
    store = Path(args.workdir) / "rollouts.zarr"
    motion, z = decision_motion(store, s.n_action_steps, task_spec("pusht").agent_obs_dims, last_exec)
    rho = spearman_rows(motion, z)
    densest = np.argmax(z, axis=1)
    rows = np.arange(len(z))
    quarter = np.quantile(motion, 0.25, axis=1)
    out = {
        "checkpoint": args.checkpoint,
        "mode_coef": args.mode_coef,
        "episodes": summary["num_episodes"],
        "rollouts_mean_score": summary["mean_score"],
        "decisions": len(z),
        "candidates": int(z.shape[1]),
        "executed_slot": int(last_exec),
        "spearman_motion_density_mean": float(np.nanmean(rho)),
        "spearman_negative_share": float(np.mean(rho < 0)),
        "densest_motion_px_mean": float(motion[rows, densest].mean()),
        "median_motion_px_mean": float(np.median(motion, axis=1).mean()),
        "sparsest_motion_px_mean": float(motion[rows, np.argmin(z, axis=1)].mean()),
        "densest_in_least_moving_quarter": float(np.mean(motion[rows, densest] <= quarter)),
    }
    ranks = _ranks(z)
    bands = {}
    for lo, hi in MOTION_BANDS:
        sel = (motion >= lo) & (motion < hi)
        rank = float(ranks[sel].mean()) if sel.any() else None  # None: no candidate in the band
        bands[f"{lo:g}-{hi:g}"] = {"share": float(sel.mean()), "mean_density_rank": rank}
    out["density_rank_by_motion_px"] = bands
    slow = np.median(motion, axis=1) < 10.0
    out["slow_decisions"] = {
        "count": int(slow.sum()),
        "densest_motion_px_mean": float(motion[rows, densest][slow].mean()) if slow.any() else None,
        "median_motion_px_mean": float(np.median(motion, axis=1)[slow].mean()) if slow.any() else None,
    }
    write_json_atomic(args.out, out)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
