"""Gathers this folder's probe evaluations (one training seed: the main job's student of
runs/main_s37) into summary.json and summary.png, against the teacher on the same 100 validation seeds.

    PYTHONPATH=. python results/cpu_2core_student_decide_s39/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

from s2l_jax.distill.variant_compare import write_summary

HERE = Path(__file__).parent
S37 = HERE.parent / "cpu_2core_student_val_s37"
ROWS = {
    "s0_density.json": "density pick among 4 draws, d = -0.5 (the config's)",
    "s0_kept8.json": "coherence: of the 3 sparsest, the nearest to the previous plan (8 steps)",
    "s0_all8.json": "coherence: of all 4, the nearest to the previous plan (8 steps)",
    "s0_noise0.1.json": "density pick, context noise 0.1 at evaluation",
    "s0_noise0.2.json": "density pick, context noise 0.2 at evaluation",
}


def main() -> None:
    teacher = json.loads((S37 / "teacher_val.json").read_text())
    variants = {}
    for name, label in ROWS.items():
        row = json.loads((HERE / name).read_text())
        # the probe evaluates the 100 seeds from 200000 in order in the static env; its first version
        # did not store them
        row.setdefault("seeds", list(range(200000, 200000 + len(row["scores"]))))
        row.setdefault("noise", teacher["noise"])
        variants[label] = [row]
    print(write_summary(HERE, teacher, variants))


if __name__ == "__main__":
    main()
