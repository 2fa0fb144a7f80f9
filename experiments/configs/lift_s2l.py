"""Short-to-Long Distillation on RoboMimic Lift, end to end (robosuite on the CPU).

    python -m experiments pipeline --config experiments/configs/lift_s2l.py:cpu --out runs/lift_s2l_cpu

Stages as in pusht_s2l.py: scripted-expert demos (7-D delta actions) → chunk teacher → its evaluation,
open and closed loop → mode-seeking collection (N=16, 3 modes, d=0.5) → context student (c=8, h=1,
σ=0.2) → evaluation on the 100 test seeds, static and under i.i.d. `gaussian` noise on the position part
of the action (std 0.2 × the action range); `gpu` also under BID's `bid` 1 on the whole action vector.
Lift's score is its success (0/1). `can_s2l.py` and
`square_s2l.py` are built by the same `robomimic_s2l_config`.

Early stopping in collection watches the env's `progress` (−(eef-to-object + object-to-goal distance), m):
it must rise by 5 mm within the patience (decisions; `STALL`).

Variants:
  gpu    DP's U-Nets for teacher and student, as pusht_s2l.py:gpu (scale deviations only). Not yet run. One or
         two 30-minute device sessions, estimated from Push-T's stages, robosuite's ~10 ms per step on one
         core (16 workers) and Lift's 52-step demos: (A) demos (77 s on 2 cores; they can be collected at home
         and carried), teacher (~5 min with its validations), its 6 evaluations (~2-5 min) and the collection
         (~2 min), with `UNTIL=runs/lift_s2l_gpu/rollouts/summary.json`; (B) the student (300 epochs, ~35k
         steps, 10 validations) and its 7 evaluations (3 noise settings, DDIM 1-15 static; ~8 min). A session
         without time for (B) ends with `gpu_bg.sh stop`: the teacher's work is done, the folder comes home
         without weights, and (B) runs from it next. Can and Square episodes are 3-4x longer. On the GPU
         machine robosuite comes from `python benchmarks/build_robosuite_bundle.py --out bundle` (22.5 MiB; it
         holds mujoco), carried with `.whl` and the run folder (~47 MiB with the tracked files; a call carries
         64): `install_wheels .whl bundle` (benchmarks/gpu_env.sh), then `CMD=pipeline
         CONFIG=experiments/configs/lift_s2l.py:gpu RUN=runs/lift_s2l_gpu bash benchmarks/gpu_bg.sh start`.
  cpu    residual-MLP teacher and student (SPEC §3), 100 demos, 150 rollouts, fewer steps. 67 min on 2
         cores, 48 of them evaluations (results/lift_s2l_cpu): teacher success 0.92 static, 0.59 at
         gaussian 0.2; the closed-loop teacher 0.00 and 0.03 (its episodes run to the 400-step limit);
         student 0.79 and 0.30.
  smoke  every stage at toy size (2 demos, tiny MLPs, 2 test seeds) for tests (~80 s on 2 cores).
"""

import ml_collections

from experiments.configs import pusht_s2l, pusht_teacher
from experiments.configs.common import deviate, env_fields, sampler
from experiments.configs.robomimic_demos import demo_config

VARIANTS = ("gpu", "cpu", "smoke")
STALL = {"lift": (10, 0.005), "can": (15, 0.005), "square": (15, 0.005)}
TEACHER = {"gpu": "gpu", "cpu": "cpu_mlp", "smoke": "smoke"}
CPU_TEACHER_STEPS = {"lift": 3000, "can": 6000, "square": 6000}


def robomimic_teacher(task: str, arg: str) -> ml_collections.ConfigDict:
    """The chunk teacher of `task`: pusht_teacher's DP defaults and denoisers, robomimic data and noise."""
    c = pusht_teacher.get_config(TEACHER[arg])
    c.task = task
    c.run_dir = ""
    c.data.path = f"runs/{task}_demos_default/demos.zarr"  # the pipeline points it at its own demos
    c.eval.noise_kind, c.eval.noise_levels = "gaussian", (0.0, 0.2)
    return c


def robomimic_s2l_config(task: str, arg: str) -> ml_collections.ConfigDict:
    """The S2L pipeline config of a RoboMimic task (lift, can, square) with delta actions."""
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    c = ml_collections.ConfigDict()
    c.task = task
    c.run_dir = f"runs/{task}_s2l_{arg}"
    c.demos = demo_config(task, "default").demos
    c.teacher = robomimic_teacher(task, arg)
    c.teacher.checkpoint = ""  # a checkpoint folder replaces teacher training
    patience, min_gain = STALL[task]
    c.collect = pusht_s2l.collect_config(patience)
    c.collect.stall_min_improvement = min_gain
    c.eval = pusht_s2l.pipeline_eval("gaussian", (0.0, 0.2))
    c.env = env_fields()  # host envs (robosuite)
    c.student = pusht_s2l.student_from(c.teacher)
    c.student.run_dir = ""
    c.deviations = tuple(dict(d, field=f"teacher.{d['field']}") for d in c.teacher.deviations)
    if arg == "gpu":
        c.demos.workers = 8
        deviate(c, "student.policy.horizon", 4, "scale",
                "DP's U-Net needs a multiple of 4; it still executes 1 action per decision (h=1)")  # fmt: skip
        c.eval.student_ddim_steps = (1, 3, 8, 15)
        c.eval.extra_noise = (("bid", 1.0),)  # BID's runner noise on the whole action vector, every policy
    elif arg == "cpu":
        deviate(c, "demos.num_episodes", 100, "scale", "CPU time")
        deviate(c, "teacher.train.num_steps", CPU_TEACHER_STEPS[task], "scale", "CPU time")
        c.teacher.train.eval_every = CPU_TEACHER_STEPS[task] // 3
        deviate(c, "collect.num_episodes", 150, "scale", "CPU time")
        c.collect.num_envs = 50
        deviate(c, "student.train.num_epochs", 0, "scale", "CPU time: a fixed number of steps instead")
        deviate(c, "student.train.num_steps", 4000, "scale", "CPU time")
        c.student.train.eval_every = c.student.train.ckpt_every = 2000
        deviate(c, "student.model.width", 256, "scale", "one decision per env step on CPU")
    elif arg == "smoke":
        c.demos.num_episodes, c.demos.workers = 2, 1
        c.teacher.eval.val_episodes = 0  # no validation rollouts: the latest checkpoint is used
        c.collect.num_episodes, c.collect.num_envs = 2, 2
        c.collect.sampler = sampler("ddim", 2)
        c.eval.num_episodes = 2
        c.student.train.num_epochs, c.student.train.num_steps = 0, 40
        c.student.train.eval_every = c.student.train.ckpt_every = 20
        c.student.eval.val_episodes = 0
    return c


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    return robomimic_s2l_config("lift", arg)
