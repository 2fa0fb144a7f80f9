"""Student ablations on the teacher rollouts of a Push-T pipeline run (paper Fig. 2a / 3a / 3b axes).

    python -m experiments pipeline --config experiments/configs/pusht_s2l.py:gpu --out runs/pusht_s2l_gpu
    python -m experiments sweep --config experiments/configs/pusht_sweep.py:context_noise,gpu \\
        --out runs/pusht_s2l_gpu

The argument is `SWEEP[,VARIANT]`: the swept student field, and the pipeline variant (default cpu) whose
run folder (`--out`) holds `rollouts/rollouts.zarr`. `--config.sweep.num_steps=N` shortens training;
`--config.sweep.seeds='(0,1,2)'` trains every value with each of those student seeds and reports their
mean, the number a value's difference should be read from (one seed moved the CPU main job's student by
0.06: results/cpu_2core_student_spread_s33). Each student is paired by episode seed with the run's teacher.
On the cpu base the students also train on the run's expert demos (student.data.add_run_demos), which the
data sweeps (episodes, min_score, rollouts) leave whole; --config.student.data.add_run_demos=False sweeps
the rollouts alone, as the paper's ablations do.

Variants:
  context_noise  σ ∈ {0, 0.1, 0.2, 0.3, 0.4}      (Fig. 3a)
  context        c ∈ {0, 2, 4, 8, 16}              (Fig. 2a's context axis)
  context_mode   film (the paper's) vs prefix      (how the context enters the denoiser)
  horizon        predicted actions h ∈ {1, 2, 4, 8} with one executed ({4, 8, 16} for the U-Net students,
                 whose horizon must be divisible by 4; on CPU, 16 lifted the student trained on the demos
                 from 0.501 to 0.678: results/cpu_2core_student_horizon)
  diffusion_steps  a student trained and sampled (DDPM) with T ∈ {10, 20, 100} diffusion steps
  train_timesteps  the noise levels the student's loss draws: all T (DP's) or only those its sampler visits
                 (99, 66, 32 for the cpu student's DDIM-3)
  width          MLP student width ∈ {128, 256, 512} (MLP variants only, e.g. width,cpu_mlp)
  min_score      the student trains only on teacher rollouts scoring ≥ {0, 0.3, 0.5} (score filtering)
  train_steps    student training steps ∈ {5k, 10k, 20k, 40k} (validated every student.train.eval_every)
  lr             the student's peak learning rate ∈ {3e-5, 1e-4, 3e-4} (the cpu student fine-tunes at 1e-4)
  episodes       the student trains on the first {50, 100, 200} teacher rollouts (0 = all; data scaling)
  mode_coef      the mode-seeking coefficient d ∈ {-0.5, 0, 0.5, 1} of the teacher's collection (Fig. 3b):
                 each d other than the run's own collects its own rollouts (same seeds), then trains the
                 run's student on them
  seed           the student's training seed ∈ {0, 1, 2} (batch order, diffusion noise, context noise):
                 the run-to-run spread that any other sweep's differences are read against
  collect_steps  the teacher's collection sampler steps ∈ {10, 25, 100}: DDIM on the cpu variants, whose own
                 collection takes 10, and the teacher's own sampler (DDPM, 100) on gpu; each other value
                 collects its own rollouts, same seeds
  rollouts       the teacher collects {150, 300, 500} episodes (the paper's data axis: 500 at its
                 settings); a count above the run's own starts from a copy of the run's rollouts (the
                 CPU variants' 150), the others are collected afresh
"""

import ml_collections

from experiments.configs import pusht_s2l
from s2l_jax.distill.sweep_fields import collection_field, field_parent

SWEEPS = {
    "context_noise": ("policy.context_noise", (0.0, 0.1, 0.2, 0.3, 0.4)),
    "context": ("policy.context", (0, 2, 4, 8, 16)),
    "context_mode": ("policy.context_mode", ("film", "prefix")),
    "horizon": ("policy.horizon", (1, 2, 4, 8)),
    "diffusion_steps": ("diffusion.num_train_steps+diffusion.num_inference_steps", (10, 20, 100)),
    "train_timesteps": ("diffusion.train_timesteps", ("all", "sampler")),
    "width": ("model.width", (128, 256, 512)),
    "min_score": ("data.min_score", (0.0, 0.3, 0.5)),
    "train_steps": ("train.num_steps", (5000, 10_000, 20_000, 40_000)),
    "lr": ("train.lr", (3e-5, 1e-4, 3e-4)),
    "episodes": ("data.max_episodes", (50, 100, 200)),
    "mode_coef": ("collect.mode_coef", (-0.5, 0.0, 0.5, 1.0)),
    "rollouts": ("collect.num_episodes", (150, 300, 500)),
    "collect_steps": ("collect.num_steps", (10, 25, 100)),
    "seed": ("train.seed", (0, 1, 2)),
}

# the U-Net halves its sequence once per level below the top: 2 stride-2 levels need h divisible by 4
UNET_HORIZONS = (4, 8, 16)


def get_config(arg: str = "context_noise") -> ml_collections.ConfigDict:
    name, _, base = arg.partition(",")
    if name not in SWEEPS:
        raise ValueError(f"unknown sweep {name!r}; valid: {tuple(SWEEPS)}")
    c = pusht_s2l.get_config(base or "cpu")
    field, values = SWEEPS[name]
    if name == "horizon" and c.student.model.kind == "unet":
        values = UNET_HORIZONS
    inner = collection_field(field)
    for path in (inner or field).split("+"):
        try:
            field_parent(c.collect if inner else c.student, path)
        except KeyError:
            hint = f": the MLP students have it, try {name},cpu_mlp" if path == "model.width" else ""
            owner = "collect" if inner else "student"
            what = owner if inner else f"student ({c.student.model.kind})"
            raise ValueError(
                f"sweep {name!r} sets {owner}.{path}, which the {what} config of "
                f"variant {base or 'cpu'!r} does not have{hint}"
            ) from None
    # seeds: the student training seeds every value trains with, reported with their mean (() = the
    # student's own train.seed); e.g. --config.sweep.seeds='(0,1,2)'
    c.sweep = ml_collections.ConfigDict({"field": field, "grid": values, "num_steps": 0, "seeds": ()})
    return c
