"""Gathers this folder's runs into summary.json and summary.png: per teacher step count, the teacher's score
and its three students' (training seeds 0, 1, 2) on the 100 validation seeds (200000..200099, static env),
with each student's paired gap to its own teacher.

    PYTHONPATH=. python results/gpu_h100_teacher_steps_s38/summary.py
"""

from __future__ import annotations

from pathlib import Path

from s2l_jax.distill.variant_compare import pipeline_seed_evals, write_paired_summary

HERE = Path(__file__).parent


def main() -> None:
    runs = {
        steps: pipeline_seed_evals(
            HERE / f"t{steps}" / "report.json", HERE / f"t{steps}" / "seed_sweep_val.json"
        )
        for steps in (4000, 8000)
    }
    title = "pusht_s2l.py:cpu on one H100: validation seeds, static env"
    print(write_paired_summary(HERE, runs, "teacher training steps", title))


if __name__ == "__main__":
    main()
