"""Student ablations on the teacher rollouts of a Push-T pipeline run (the paper's Fig. 2a / 3a / 3b axes).

    python -m experiments pipeline --config experiments/configs/pusht_s2l.py:cpu --out runs/pusht_s2l_cpu
    python -m experiments sweep --config experiments/configs/pusht_sweep.py:context_noise,cpu \
        --out runs/pusht_s2l_cpu

The argument is `SWEEP[,VARIANT]`: the swept field and the pipeline variant (default cpu) whose run folder
(`--out`) holds `rollouts/rollouts.zarr`. Each value trains a fresh student (a `collect.*` field first
collects its own rollouts) and evaluates it as the pipeline does, paired by seed with the run's teacher,
open and closed loop, and with the run's own student. `--config.sweep.seeds='(0,1,2)'` trains every value with each seed and reports
their mean; `--config.sweep.num_steps=N` shortens training. On the cpu variant one value takes ~5 min.
Students that differ only in seed or σ (the seed and context_noise sweeps, and `sweep.seeds`) train as one
vmapped step, `sweep.max_models` (8) at a time, each into its own folder as if alone; so do students on
other data (mode_coef, episodes, ...) and of other lengths (train_steps), each on its own schedule. The
others (context, horizon, lr, ...) train one after another, as all do with `--config.sweep.multi_model=False`.

Variants: context_noise σ (Fig. 3a), context c (Fig. 2a), context_mode, horizon, diffusion_steps,
train_timesteps, min_score, train_steps, lr, episodes, mode_coef d (Fig. 3b; each d collects its own
rollouts), rollouts, collect_steps, seed (the run-to-run spread other differences are read against).
"""

import ml_collections

from experiments.configs import pusht_s2l
from s2l_jax.pipeline.sweep_fields import collection_field, field_parent

SWEEPS = {
    "context_noise": ("policy.context_noise", (0.0, 0.1, 0.2, 0.3, 0.4)),
    "context": ("policy.context", (0, 2, 4, 8, 16)),
    "context_mode": ("policy.context_mode", ("film", "prefix")),
    "horizon": ("policy.horizon", (1, 2, 4, 8)),
    "diffusion_steps": ("diffusion.num_train_steps+diffusion.num_inference_steps", (10, 20, 100)),
    "train_timesteps": ("diffusion.train_timesteps", ("all", "sampler")),
    "min_score": ("data.min_score", (0.0, 0.3, 0.5)),
    "train_steps": ("train.num_steps", (5000, 10_000, 20_000, 40_000)),
    "lr": ("train.lr", (3e-5, 1e-4, 3e-4)),
    "episodes": ("data.max_episodes", (50, 100, 200)),
    "mode_coef": ("collect.rule.mode_coef", (-0.5, 0.0, 0.5, 1.0)),
    "rollouts": ("collect.num_episodes", (150, 300, 500)),
    "collect_steps": ("collect.sampler.num_steps", (10, 25, 100)),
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
            hint = ""
            owner = "collect" if inner else "student"
            what = owner if inner else f"student ({c.student.model.kind})"
            raise ValueError(
                f"sweep {name!r} sets {owner}.{path}, which the {what} config of "
                f"variant {base or 'cpu'!r} does not have{hint}"
            ) from None
    # seeds: the student training seeds every value trains with, reported with their mean (() = the
    # student's own train.seed); e.g. --config.sweep.seeds='(0,1,2)'. multi_model: students that differ
    # only in seed, σ or data train as one vmapped step, up to max_models at a time (False: one by one).
    c.sweep = ml_collections.ConfigDict(
        {"field": field, "grid": values, "num_steps": 0, "seeds": (), "multi_model": True, "max_models": 8}
    )
    return c
