"""Gathers this folder's validation-seed measurements of the main job's student into summary.json and
summary.png: per variant, the score of each training seed, their mean and range, and the mean paired gap
to the teacher on the same 100 validation seeds (200000..200099, static env).

    PYTHONPATH=. python results/cpu_2core_student_val_s38/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

from s2l_jax.distill.variant_compare import decided_evals, sweep_evals, write_summary

HERE = Path(__file__).parent
S36, S37 = HERE.parent / "cpu_2core_student_val_s36", HERE.parent / "cpu_2core_student_val_s37"
SEEDS = ("0", "1", "2")


def main() -> None:
    teacher = json.loads((S37 / "teacher_val.json").read_text())
    variants = {
        "the config (lr 1e-4, initial noise × 1; s36's students)": sweep_evals(
            S36 / "min_score_sweep_val.json", "0.95", SEEDS
        ),
        "lr 3e-5": sweep_evals(HERE / "lr_sweep_val.json", "3e-05", SEEDS),
        "lr 3e-4 (s37)": sweep_evals(S37 / "lr_sweep_val.json", "0.0003", SEEDS),
        "initial noise × 1.2": decided_evals(HERE, "init1.2"),
        "initial noise × 1.5": decided_evals(HERE, "init1.5"),
        "initial noise × 0.8 (s37)": decided_evals(S37, "init0.8"),
        "DDPM-3 (ancestral) instead of DDIM-3": decided_evals(HERE, "ddpm3"),
        "DDPM-5 (ancestral)": decided_evals(HERE, "ddpm5"),
    }
    print(write_summary(HERE, teacher, variants))


if __name__ == "__main__":
    main()
