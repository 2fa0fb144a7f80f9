"""Gathers this folder's validation-seed evaluations of the main job's students into summary.json and
summary.png, against the teacher on the same 100 validation seeds (200000..200099, static env): the
library's evaluations of the "farthest" pick (decide/<kind>/seed<s>), the probe's rules (s<seed>_*.json)
and one student trained on the DDIM-3 levels only (train_timesteps_sampler_seed0.json).

    PYTHONPATH=. python results/cpu_2core_student_decide_s39/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

from s2l_jax.distill.variant_compare import decided_evals, sweep_evals, write_summary

HERE = Path(__file__).parent
S36, S37 = HERE.parent / "cpu_2core_student_val_s36", HERE.parent / "cpu_2core_student_val_s37"
PROBES = {
    "farthest of the 3 sparsest (d = -0.5)": ("s0_far.json", "s1_far.json", "s2_far.json"),
    "farthest of 8 draws, of the 5 sparsest (d = -0.5)": ("s0_far8.json",),
    "farthest of 4 from the previous commanded action (d = -0.5)": ("s0_farctx.json",),
    "coherence: of the 3 sparsest, nearest the previous plan": ("s0_kept8.json",),
    "coherence: of all 4, nearest the previous plan": ("s0_all8.json",),
    "density pick, context noise 0.1 at evaluation": ("s0_noise0.1.json",),
    "density pick, context noise 0.2 at evaluation": ("s0_noise0.2.json",),
    "density pick through the probe (a check: = the config's seed 0)": ("s0_density.json",),
}


def _probe(name: str, teacher: dict) -> dict:
    row = json.loads((HERE / name).read_text())
    # the probe evaluates the 100 seeds from 200000 in order in the static env; its first version
    # did not store them
    row.setdefault("seeds", list(range(200000, 200000 + len(row["scores"]))))
    row.setdefault("noise", teacher["noise"])
    return row


def main() -> None:
    teacher = json.loads((S37 / "teacher_val.json").read_text())
    variants = {
        "density pick among 4, d = -0.5 (the config until now)": sweep_evals(
            S36 / "min_score_sweep_val.json", "0.95", ("0", "1", "2")
        ),
        "farthest of 4 from the agent, d = 0 (the config now)": decided_evals(HERE, "farthest4_d0"),
    }
    variants.update({label: [_probe(f, teacher) for f in files] for label, files in PROBES.items()})
    variants["trained on the DDIM-3 levels only (train_timesteps=sampler), density pick"] = [
        json.loads((HERE / "train_timesteps_sampler_seed0.json").read_text())
    ]
    print(write_summary(HERE, teacher, variants))


if __name__ == "__main__":
    main()
