"""Short-to-Long Distillation on RoboMimic Lift, end to end (robosuite on the CPU).

    python -m experiments pipeline --config experiments/configs/lift_s2l.py:cpu --out runs/lift_s2l_cpu

Stages (cached in `run_dir`, as in pusht_s2l.py): scripted-expert demos (7-D delta actions) → chunk
teacher (c=0, 16-step chunks, 8 executed, 100 DDPM steps) → mode-seeking teacher collection (N=16, 3 modes,
d=0.5) → context student (c=8, h=1, σ=0.2) → evaluation of both on the 100 test seeds at env noise 0 and
in the `gaussian` stochastic env → report.json, report.md, report.png. Lift's score is its success (0/1).

Stochastic env: i.i.d. `gaussian` noise on the position part of the delta action, std 0.2 × the action
range (0.4 units = 2 cm of commanded motion per step). The scripted expert, which replans every step,
still succeeds at that level (10/10 seeds, mean 64.7 steps against 53.7 without noise); at 0.4 it drops to
8/10.

Early stopping in collection: the env's `progress` (−(eef-to-cube distance + how far the cube is below the
success height), in m) must rise by 5 mm within 10 decisions (80 steps). The expert's longest stretch
without such a gain is 8 steps (the gripper closing), but the CPU teacher pauses over the cube: with a
patience of 5 decisions 46% of its episodes were stopped, while its successful ones had paused for up to
5 decisions. Episodes keep robosuite's 400-step limit.

Variants:
  cpu    residual-MLP teacher (512 wide, 3000 steps) and student (256 wide, 4000 steps), encode_cond,
         100 demos, 150 teacher episodes; the student drops the last stall patience × 8 steps of stalled
         rollouts. Measured alone on the 2-core machine: 37.1 min wall (demos 37 s, teacher 279 s,
         collection 390 s, student 249 s, evaluation 1264 s; results/cpu_2core_lift_v2). Success on 100
         test seeds [Wilson 95%]: teacher 0.92 [0.85, 0.96] static, 0.58 [0.48, 0.67] at gaussian 0.2;
         student 1.00 [0.96, 1.00] static, 0.43 [0.34, 0.53] at gaussian 0.2 with its commanded context,
         0.27 [0.19, 0.36] with the executed one. Teacher collection: 0.57 success, 0.43 stalled.
  cpu_unet  the Push-T main job's networks on this task: DP's U-Net at 1/8 width (pusht_teacher.py:cpu) as
         teacher (the `cpu` steps, candidates sampled with DDIM 10 in collection) and as student
         (predicts 16, executes 1, DDIM 10), warm-started from the teacher and fine-tuned 3000 steps at
         lr 1e-4; otherwise as `cpu`. Measured on 100 test seeds: Can teacher success 0.87 static, 0.23
         at gaussian 0.2, mode-seeking collection 0.92, student 0.96 static, 0.31 at gaussian 0.2
         (results/cpu_2core_can_warm); Square teacher 0.33, collection 0.35, student 0.30
         (results/cpu_2core_square_warm). Trained from scratch for 6000 steps the students scored 0.90
         (Can) and 0.12 (Square); predicting 4 actions, 0.63 (Can). Lift: teacher 1.00 static, 0.80 at gaussian
         0.2, student 0.99 and 0.85, 34 min from an empty folder (results/cpu_2core_lift_unet); after the
         student-label fix of 2026-12-18 (labels a_{t-1}..a_{t+14}, executing a_t) the Lift student scores
         1.00 and 0.88 (results/cpu_2core_lift_unet_fixed), Can's 0.96 and 0.27, Square's 0.36 static
         (results/cpu_2core_{can,square}_warm_fixed).
  gpu    the paper's settings (Tables 1–2) with DP's U-Net for teacher and student, as pusht_s2l.py:gpu:
         200 demos, 500 teacher episodes, student predicts 4 actions and executes 1, k-step DDIM extras.
  smoke  every stage at toy size (2 demos, tiny MLPs, 2 test seeds) for tests: ~80 s on 2 cores, most of
         it robosuite stepping untrained policies through full 400-step test episodes.

`can_s2l.py` and `square_s2l.py` are built by the same `robomimic_s2l_config` (their `cpu` teachers train
6000 steps).
"""

import ml_collections

from experiments.configs import pusht_s2l, pusht_teacher
from experiments.configs.robomimic_demos import demo_config

VARIANTS = ("cpu", "cpu_unet", "gpu", "smoke")
CPU_VARIANTS = ("cpu", "cpu_unet")
# (stall patience in decisions, minimum progress gain in m): longer tasks pause longer (Square's expert
# goes 53 steps without a 5 mm gain while it turns the nut over the peg)
STALL = {"lift": (10, 0.005), "can": (15, 0.005), "square": (15, 0.005)}
# pusht_teacher variant of each variant's teacher: `cpu` keeps the residual MLP; `cpu_unet` takes the
# CPU U-Net, whose N=16 candidates are sampled with DDIM 10 to keep collection affordable
ROBOMIMIC_TEACHER_VARIANT = {"cpu": "cpu_mlp", "cpu_unet": "cpu"}
# `cpu` teacher (train steps, validate every): Can's and Square's expert episodes are 3-4x longer than
# Lift's (15.7k / 19.6k training windows against 5.2k), so they get twice the steps
CPU_TEACHER_STEPS = {"lift": (3000, 1500), "can": (6000, 2000), "square": (6000, 2000)}


def robomimic_teacher(task: str, arg: str) -> ml_collections.ConfigDict:
    """The chunk teacher of `task`: pusht_teacher's DP defaults and denoisers, robomimic data and test seeds."""
    c = pusht_teacher.get_config(ROBOMIMIC_TEACHER_VARIANT.get(arg, arg))
    c.task = task
    c.run_dir = f"runs/{task}_teacher_{arg}"
    c.data.path = f"runs/{task}_demos_default/demos.zarr"  # the pipeline points it at its own demos
    c.eval.noise_kind, c.eval.noise_levels = "gaussian", (0.0, 0.2)
    c.env.backend = "pymunk"  # host envs (robosuite in worker processes); "mjx" exists only for Push-T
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
    patience, min_gain = STALL[task]
    c.collect = pusht_s2l.collect_config(patience, stall_min_improvement=min_gain)
    c.eval = pusht_s2l.eval_config("gaussian", (0.0, 0.2))
    c.env = ml_collections.ConfigDict({"backend": "pymunk"})  # host envs; see robomimic_teacher
    if arg in CPU_VARIANTS:
        c.demos.num_episodes = 100  # Lift: 100/100 expert successes, 52 steps each (5.2k windows)
        # 70 ms a step here; validation (20 seeds) scored 1.00 after 3000 steps in a 6000-step trial run
        c.teacher.train.num_steps, c.teacher.train.eval_every = CPU_TEACHER_STEPS[task]
        c.teacher.eval.val_episodes = 20
        c.collect.num_episodes, c.collect.num_envs = 150, 50
        if arg == "cpu_unet":
            c.collect.method, c.collect.num_steps = "ddim", 10
    elif arg == "smoke":
        c.demos.num_episodes, c.demos.workers = 2, 1
        c.teacher.eval.val_episodes = 0  # no validation rollouts: the latest checkpoint is used
        c.collect.num_episodes, c.collect.num_envs = 2, 2
        c.collect.method, c.collect.num_steps = "ddim", 2
        c.eval.num_episodes = 2
    c.student = pusht_s2l.student_from(c.teacher)
    if arg == "gpu":
        c.student.policy.horizon = 4  # the U-Net's two stride-2 levels need a multiple of 4 (pusht_s2l.py)
    if arg == "cpu_unet":
        # on Can's 92%-success rollouts a U-Net student predicting 16 actions matched its teacher (0.90 vs
        # 0.87) where one predicting 4 did not (0.63): results/cpu_2core_can_unet. Warm-started from the
        # teacher (its 16-action window, offset 1) and fine-tuned 3000 steps at lr 1e-4, as the Push-T main
        # job's student, it succeeds 0.96 on Can and 0.30 on Square, against 0.90 and 0.12 trained from
        # scratch for 6000 steps (teachers 0.87 and 0.33; results/cpu_2core_{can,square}_warm)
        c.student.policy.horizon = 16
        c.student.init_from_teacher = True
        c.student.policy.action_offset = 1
        c.student.train.lr = 1e-4
        c.student.train.num_steps, c.student.train.eval_every = 3000, 1500
        c.student.diffusion.sampler, c.student.diffusion.num_inference_steps = "ddim", 10
    elif arg == "gpu":
        c.eval.student_ddim_steps = (1, 3, 8, 15)
        c.demos.workers = 8
    elif arg == "cpu":
        c.student.train.num_steps, c.student.train.eval_every = 4000, 2000
        # the student decides every step (400 decisions for a failing test episode): a 512-wide MLP took
        # 0.98 s per DDPM-100 decision for 100 envs here, a 256-wide one 0.45 s
        c.student.model.width = 256
    # as on Push-T: students do not train on the no-progress tails of stalled teacher rollouts
    pusht_s2l.link_student(c)
    if arg == "smoke":
        c.student.data.stall_tail_steps = 0
    else:
        c.student.data.min_episode_steps = 16
    c.student.run_dir = ""
    c.teacher.run_dir = ""
    c.teacher.checkpoint = ""  # a checkpoint folder replaces teacher training
    return c


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    return robomimic_s2l_config("lift", arg)
