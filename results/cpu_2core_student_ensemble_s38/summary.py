"""Gathers this folder's evaluations into summary.json and summary.png: per K, the three students' scores on
the 100 validation seeds (static env), their mean and range, and the mean paired gap to the teacher there.

    PYTHONPATH=. python results/cpu_2core_student_ensemble_s38/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

from s2l_jax.distill.variant_compare import write_summary

HERE = Path(__file__).parent
S37 = HERE.parent / "cpu_2core_student_val_s37"


def main() -> None:
    teacher = json.loads((S37 / "teacher_val.json").read_text())
    names = {1: "K = 1: the config's rule", 2: "K = 2: mean of the last 2 predictions", 4: "K = 4"}
    variants = {
        name: [json.loads((HERE / f"eval_K{k}_seed{s}.json").read_text()) for s in "012"]
        for k, name in names.items()
    }
    print(write_summary(HERE, teacher, variants))


if __name__ == "__main__":
    main()
