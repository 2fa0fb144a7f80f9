"""Gathers this folder's validation-seed measurements of the main job's student into summary.json and
summary.png: per variant, the score of each training seed, their mean and range, and the mean paired gap
to the teacher on the same 100 validation seeds.

    python results/cpu_2core_student_val_s36/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

from s2l_jax.distill.variant_compare import eval_command_results, sweep_evals, write_summary

HERE = Path(__file__).parent
S35 = HERE.parent / "cpu_2core_student_val_s35"
SEEDS = ("0", "1", "2")


def _sweep(name: str, value: str, folder: Path = HERE) -> list[dict]:
    """The static, commanded-context evaluations of one swept value, by training seed."""
    return sweep_evals(folder / f"{name}_sweep_val.json", value, SEEDS)


def _evals(kind: str) -> list[dict]:
    """The `eval` command's results for the main job's students (seeds 0..2) decided another way."""
    return eval_command_results([HERE / "decide" / kind / f"seed{s}" for s in SEEDS])


def main() -> None:
    teacher = json.loads((S35 / "teacher_val.json").read_text())
    variants = {
        "s35 config (min_score 0.9)": _sweep("min_score", "0.9", S35),
        "300 rollouts": _sweep("rollouts", "300"),
        "context c=4": _sweep("context", "4"),
        "context c=16": _sweep("context", "16"),
        "250 training steps": _sweep("train_steps", "250"),
        "500 training steps": _sweep("train_steps", "500"),
        "executes 2 actions per decision": _evals("n_action_steps/n2"),
        "executes 4 actions per decision": _evals("n_action_steps/n4"),
        "DDIM-2": _evals("ddim2"),
        "DDIM-4": _evals("ddim4"),
        "8 draws": _evals("cand8"),
        "min_score 0.8": _sweep("min_score", "0.8"),
        "min_score 0.95 (the config since s36)": _sweep("min_score", "0.95"),
    }
    print(write_summary(HERE, teacher, variants))


if __name__ == "__main__":
    main()
