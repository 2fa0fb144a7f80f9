"""Gathers the CPU main job's students on the 100 validation seeds (200000..200099, static env) by the
teacher's training steps into summary.json and summary.png: 4000 steps (the config; the teacher of
cpu_2core_student_val_s37 and the >= 0.95 students of cpu_2core_student_val_s36) and 5000 (this folder's
t5000/), each with three training seeds and their paired gaps to their own teacher.

    PYTHONPATH=. python results/cpu_2core_teacher_steps_s38/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

from s2l_jax.distill.variant_compare import pipeline_seed_evals, sweep_evals, write_paired_summary

HERE = Path(__file__).parent
S36, S37 = HERE.parent / "cpu_2core_student_val_s36", HERE.parent / "cpu_2core_student_val_s37"


def main() -> None:
    runs = {
        4000: (
            json.loads((S37 / "teacher_val.json").read_text()),
            sweep_evals(S36 / "min_score_sweep_val.json", "0.95", ("0", "1", "2")),
        ),
        5000: pipeline_seed_evals(HERE / "t5000" / "report.json", HERE / "t5000" / "seed_sweep_val.json"),
    }
    title = "pusht_s2l.py:cpu, 2-core CPU: validation seeds, static env"
    print(write_paired_summary(HERE, runs, "teacher training steps", title))


if __name__ == "__main__":
    main()
