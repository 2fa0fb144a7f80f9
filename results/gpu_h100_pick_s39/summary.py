"""Gathers this folder's run into summary.json and summary.png: the `pusht_s2l.py:cpu` pipeline on one
H100 with the "farthest" decision rule, its teacher and three students (training seeds 0, 1, 2) on the
100 validation seeds (200000..200099, static env), with each student's paired gap to the teacher.

    PYTHONPATH=. python results/gpu_h100_pick_s39/summary.py
"""

from __future__ import annotations

from pathlib import Path

from s2l_jax.distill.variant_compare import pipeline_seed_evals, write_summary

HERE = Path(__file__).parent


def main() -> None:
    teacher, students = pipeline_seed_evals(
        HERE / "t4000" / "report.json", HERE / "t4000" / "sweep_train.seed" / "sweep_from200000.json"
    )
    print(write_summary(HERE, teacher, {"farthest of 4 draws from the agent, d = 0": students}))


if __name__ == "__main__":
    main()
