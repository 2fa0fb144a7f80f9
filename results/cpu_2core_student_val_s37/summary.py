"""Gathers this folder's validation-seed measurements of the main job's student into summary.json and
summary.png: per variant, the score of each training seed, their mean and range, and the mean paired gap
to the teacher on the same 100 validation seeds (200000..200099, static env).

    PYTHONPATH=. python results/cpu_2core_student_val_s37/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

from s2l_jax.distill.variant_compare import decided_evals, sweep_evals, write_summary

HERE = Path(__file__).parent
S36 = HERE.parent / "cpu_2core_student_val_s36"
SEEDS = ("0", "1", "2")


def main() -> None:
    teacher = json.loads((HERE / "teacher_val.json").read_text())
    variants = {
        "the config: rollouts scoring ≥ 0.95 (s36's students)": sweep_evals(
            S36 / "min_score_sweep_val.json", "0.95", SEEDS
        ),
        "rollouts scoring 1.0 (the successes, 34 of 150)": sweep_evals(
            HERE / "min_score_sweep_val.json", "1.0", SEEDS
        ),
        "lr 3e-4": sweep_evals(HERE / "lr_sweep_val.json", "0.0003", SEEDS),
        "initial noise × 0.8": decided_evals(HERE, "init0.8"),
        "initial noise × 0.5": decided_evals(HERE, "init0.5"),
        "4 draws, d = 0": decided_evals(HERE, "cand4_d0.0"),
        "4 draws, d = −1": decided_evals(HERE, "cand4_d-1.0"),
        "expert demos + 1 rollout (no S2L data)": sweep_evals(HERE / "episodes_sweep_val.json", "1", SEEDS),
    }
    print(write_summary(HERE, teacher, variants))


if __name__ == "__main__":
    main()
