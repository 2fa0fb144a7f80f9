"""The CPU main job's three students (the >= 0.95 students of cpu_2core_student_val_s36: training seeds
0, 1, 2) on the 100 validation seeds, static env, deciding as the config does (DDIM-3, 4 draws, d = -0.5)
but executing the average of the last K predictions of the current action: each decision predicts the
16-action window a_{t-1}..a_{t+14}, so the decisions at t, t-1, ..., t-K+1 each predicted a_t (temporal
ensembling). K = 1 is the config's own rule and must reproduce its scores. Writes eval_K{k}_seed{s}.json.

    PYTHONPATH=. python results/cpu_2core_student_ensemble_s38/run.py --ks 1,2,4
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from s2l_jax.envs import NoiseConfig
from s2l_jax.eval.rollout import mode_seeking_decision_fn
from s2l_jax.eval.run import evaluate_policy
from s2l_jax.train.checkpoint import restore_policy, write_json_atomic

HERE = Path(__file__).parent
CKPTS = {
    "0": "runs/main_s37/student/ckpt",
    "1": "runs/main_s37/sweep_data.min_score/0.95/seed1/student/ckpt",
    "2": "runs/main_s37/sweep_data.min_score/0.95/seed2/student/ckpt",
}


def ensembled_act_fn(policy, params, k: int, num_candidates: int = 4, mode_coef: float = -0.5):
    """A host decision function that executes the mean of the last `k` predictions of the current action,
    restarting at each episode start (a context mask with nothing in it)."""
    decide = jax.jit(mode_seeking_decision_fn(policy, params, num_candidates, mode_coef, with_aux=True))
    offset = policy.spec.action_offset
    chunks: list[np.ndarray] = []  # the last k chosen windows (B, H, A), newest last

    def act(obs, ctx, mask, key):
        _, aux = decide(obs, ctx, mask, key)
        if not np.any(mask):
            chunks.clear()
        chunks.append(np.asarray(aux["chunk"]))
        del chunks[:-k]
        # the window decided i steps ago predicted the current action at index offset + i
        preds = [c[:, offset + i] for i, c in enumerate(reversed(chunks)) if offset + i < c.shape[1]]
        return np.mean(preds, axis=0)[:, None]

    return act


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--ks", default="1,2,4")
    parser.add_argument("--seeds", default="0,1,2")
    args = parser.parse_args()
    for k in [int(x) for x in args.ks.split(",")]:
        for s in args.seeds.split(","):
            out = HERE / f"eval_K{k}_seed{s}.json"
            if out.exists():
                continue
            policy, params, _, restored = restore_policy(CKPTS[s])
            res = evaluate_policy(
                policy, params, "pusht", 100, NoiseConfig(kind="none", level=0.0), seed_start=200000,
                act_fn=ensembled_act_fn(policy, params, k), num_candidates=4, mode_coef=-0.5,
            )  # fmt: skip
            res.update(ensemble_k=k, checkpoint=CKPTS[s], restored=restored)
            write_json_atomic(out, res)
            print(f"K={k} seed {s}: {res['mean_score']:.3f} ± {res['mean_score_ci95']:.3f}", flush=True)


if __name__ == "__main__":
    main()
