"""Short-to-Long Distillation on Push-T, end to end (the main job).

    python -m experiments pipeline --config experiments/configs/pusht_s2l.py:cpu

Stages (cached in `run_dir`): scripted-expert demos → chunk teacher (c=0, 16-step chunks, 8 executed)
→ mode-seeking teacher collection (N=16 candidates, 3 modes, d=0.5) → context student (c=8 previous
commanded actions, h=1, context noise σ=0.2, 100 DDPM steps; trained on the rollouts minus the last
stall_patience × 8 steps of stalled episodes; the cpu student keeps the episodes scoring ≥ 0.95)
→ evaluation of both at env noise 0 and in the `bid` stochastic env → report.json, report.md, report.png.

Variants:
  cpu    the main job, on a 2-core CPU in under 30 minutes: the CPU U-Net teacher (pusht_teacher.py:cpu,
         DP's U-Net at 1/8 width) trained for 4000 steps, 150 mode-seeking rollouts sampled with DDIM-10,
         and a U-Net student of the same size sampled with DDIM-3, warm-started from the teacher and
         fine-tuned 1000 steps on the rollouts plus the run's expert demos (student.data.add_run_demos);
         it executes, of 4 draws per decision, the one acting farthest from the agent
         (eval.student_pick "farthest", since 2026-12-23; before, the kNN density pick at d = -0.5; with
         --config.eval.student_candidates=0 it draws once, as the paper's student does). Measured with it:
         24:56 wall on a slow hour, teacher 0.643, student 0.777 static, paired gap +0.133; student seeds
         1 and 2 0.772 and 0.787 (results/cpu_2core_main_s39). Measured before it: 22:13
         wall, teacher 0.652, student 0.611 static with 8 draws (results/cpu_2core_main_s25); 33-39 min,
         0.647 and 0.581 with 8 draws on a machine 1.5-1.7x slower (results/cpu_2core_main_s26, _s27), and
         31:28, 0.647 and 0.571 with 4 on that machine (results/cpu_2core_main_s28), and 21:25, 0.641 and
         0.563 there with the U-Net's stride-2 convs as matmuls, the configs' layout since 2026-12-21
         (results/cpu_2core_main_s29), and 28:45 with the same numbers, bit for bit, on a slow hour
         (results/cpu_2core_main_s30); on 2026-12-22 20:09 and 22:25 (two hours), 0.643 and 0.576, paired
         gap -0.068 (results/cpu_2core_main_s32, _s34), student seeds 1 and 2 0.593 and 0.532
         (results/cpu_2core_student_spread_s33), and with --config.collect.num_steps=25, 23:48, student
         0.607 but 0.567 and 0.561 for seeds 1, 2 (results/cpu_2core_main_s34_c25);
         since the student's score filter (data.min_score 0.9, results/cpu_2core_student_val_s35),
         21:06, teacher 0.643, student 0.591, paired gap -0.053, seeds 1 and 2 0.595 and 0.578
         (results/cpu_2core_main_s36); at data.min_score 0.95 (results/cpu_2core_student_val_s36),
         25:03 on a slow hour, teacher 0.643, student 0.588, paired gap -0.056, seeds 1 and 2 0.629 and
         0.605, mean gap over the three 0.036 (results/cpu_2core_main_s37);
         with --config.demos.num_episodes=400, 23:21, 0.744 and 0.648
         (results/cpu_2core_main_demos400); on the rollouts alone
         28:35, teacher 0.653, student 0.535 (results/cpu_2core_main_1000); with 2000 fine-tuning
         steps 28:47, 0.648 and 0.575 on a faster machine (results/cpu_2core_main_pick); one draw: 23:42 and
         0.488 (results/cpu_2core_main_ddim3); DDIM-10, one draw: 0.384 (results/cpu_2core_main_fixed);
         from scratch, 8000 steps, DDIM-10: 0.285 (results/cpu_2core_main_unet).
  cpu_mlp  the former main job: residual-MLP teacher (pusht_teacher.py:cpu_mlp, 7.5k steps) and a 256-wide
         MLP student, both with 100 DDPM steps (results/cpu_2core_main).
  cpu_unet  the U-Net teacher with its full 8k steps and a U-Net student sampled with DDPM-100: a
         stronger teacher, a longer run than the main job's 30 min.
  gpu    the paper's settings (Tables 1–2): DP U-Net teacher, 500 teacher episodes, c=8, h=1, σ=0.2, d=0.5,
         batch 256, lr 1e-4; the student is DP's U-Net too (FiLM context, predicts 4 actions, executes 1,
         100 DDPM steps; also evaluated with k-step DDIM); the teacher learns from 500 expert demos. One
         H100: about 21 minutes of stages, teacher 0.949 and student 0.873 static (results/gpu_h100_s33).
         With the U-Nets' stride-2 convs as cuDNN convs, where the config now has matmuls
         (pusht_teacher.py): one H200, 19:59, 0.944 and 0.864 (results/gpu_h200_s30); with 200 demos on
         one H100, 18:11, 0.890 and 0.828 (results/gpu_h100_s29).
  smoke  seconds-long run of every stage, for tests.
"""

import ml_collections

from experiments.configs import pusht, pusht_teacher

VARIANTS = ("cpu", "cpu_mlp", "cpu_unet", "gpu", "smoke")
# pusht_teacher variant of a pipeline variant's teacher where the names differ: cpu_unet trains the CPU
# U-Net teacher (`cpu`) for its full 8k steps; the other variants use the teacher variant of their name
TEACHER_VARIANT = {"cpu_unet": "cpu"}
CPU_VARIANTS = ("cpu", "cpu_mlp", "cpu_unet")


def student_from(teacher: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The context student: same denoiser family, c=8 context, h=1, executes 1 action, 100 DDPM steps."""
    s = ml_collections.ConfigDict(teacher.to_dict())
    s.policy.update(
        {
            "context": 8,
            "context_mode": "film",
            "context_noise": 0.2,
            "horizon": 1,
            "n_action_steps": 1,
            "action_offset": 0,
            "action_origin": (),  # the student's actions (and context) stay absolute
        }
    )
    # The paper samples the student with 100 DDPM steps. Few-step DDIM is evaluated separately
    # (eval.student_ddim_steps): on CPU an MLP student scored 0.46 with DDPM-100 but 0.14 with DDIM-3
    # (20 test seeds, trained on the H200 teacher's rollouts).
    s.data.min_score = 0.0
    # further stores whose episodes join the rollouts whole; () = none
    s.data.extra_paths = ()
    # ... and the run's own expert demos (run_dir/demos/demos.zarr, the teacher's data) among them
    s.data.add_run_demos = False
    # drop the windows of steps after which the point at obs dims still_dims (() = the task's agent
    # position, TaskSpec.agent_obs_dims) moves less than drop_still_px over the next still_steps steps
    # (hovering; 0 = keep all; see train.loop.drop_still_windows)
    s.data.drop_still_px = 0.0
    s.data.still_steps = 8
    s.data.still_dims = ()
    # warm start: a checkpoint folder whose EMA params (and normalizers) initialize the student, the new
    # context rows of its FiLM condition at zero; the pipeline fills it with its teacher when
    # init_from_teacher is set
    s.init_from = ""
    s.init_from_teacher = False
    return s


def link_student(c: ml_collections.ConfigDict) -> None:
    """Derives student fields from the run's as FieldReferences, so they follow any later change (a
    command-line override, a sweep value): the stall tail it does not train on (``collect.stall_patience``
    × the teacher's executed actions) and its decision rule (``eval.student_candidates``,
    ``eval.student_mode_coef``, ``eval.student_pick``): its validation picks the best checkpoint deciding as it is evaluated, and
    the checkpoint records the rule, so ``python -m experiments eval`` of it decides as the pipeline did."""
    c.student.data.stall_tail_steps = c.collect.get_ref("stall_patience") * c.teacher.policy.n_action_steps
    for student_field, run_field in (
        ("val_candidates", "student_candidates"),
        ("val_mode_coef", "student_mode_coef"),
        ("val_pick", "student_pick"),
        ("num_candidates", "student_candidates"),
        ("mode_coef", "student_mode_coef"),
        ("pick", "student_pick"),
    ):
        c.student.eval[student_field] = c.eval.get_ref(run_field)


def collect_config(stall_patience: int, **overrides) -> ml_collections.ConfigDict:
    """Mode-seeking teacher collection (N=16, 3 modes, d=0.5, 500 episodes); `overrides` replace fields."""
    c = ml_collections.ConfigDict(
        {
            "num_episodes": 500,
            "seed_start": 10_000,  # disjoint from expert seeds (0..), validation (200000..) and test (100000..)
            "num_envs": 100,
            "num_candidates": 16,
            "n_modes": 3,
            "mode_coef": 0.5,
            "stall_patience": stall_patience,  # decisions without progress; 0 turns the stall rule off
            "stall_min_improvement": 1e-6,  # the progress gain that counts, in the task's progress units
            "max_steps": 0,  # 0 = the task's own episode limit
            "store_candidates": False,
            "method": "",  # "" = the teacher's own sampler (DDPM, 100 steps)
            "num_steps": 0,
            "seed": 0,
            "noise_kind": "none",
            "noise_level": 0.0,
            # split each decision's candidate sampling by env over the devices (docs/multi_gpu.md)
            "mesh": {"enabled": False, "data": -1},
        }
    )
    c.update(overrides)
    return c


def eval_config(noise_kind: str, noise_levels: tuple[float, ...]) -> ml_collections.ConfigDict:
    """Final evaluation: 100 test seeds at each env-noise level of `noise_kind`."""
    return ml_collections.ConfigDict(
        {
            "num_episodes": 100,
            "noise_kind": noise_kind,
            "noise_levels": noise_levels,
            "student_ddim_steps": (),  # extra static-env evaluations of the student with k-step DDIM
            # the student decides by mode seeking: N candidates per decision (0 = one sample, the paper's
            # student) and one picked by kNN density with coefficient d (negative: the sparser ones)
            "student_candidates": 0,
            "student_mode_coef": 0.5,
            # ... or, with "farthest", the candidate whose first executed action lies farthest from the agent,
            # among those d keeps (all at d = 0; eval.rollout.mode_seeking_decision_fn)
            "student_pick": "density",
            "max_envs": 0,  # host envs at once (0 = all episodes); a robosuite env holds ~120 MB
            # the first episode seed (0 = the task's test seeds; e.g. 200000, the validation seeds, to
            # choose a sweep's value on without touching the test seeds)
            "seed_start": 0,
        }
    )


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    c = ml_collections.ConfigDict()
    c.task = "pusht"
    c.run_dir = f"runs/pusht_s2l_{arg}"
    c.demos = pusht.get_config("default").demos
    c.teacher = pusht_teacher.get_config(TEACHER_VARIANT.get(arg, arg))
    # decisions (x8 steps) without coverage progress; 8 stopped 32% of a 0.885 teacher's episodes
    c.collect = collect_config(stall_patience=15)
    c.eval = eval_config("bid", (0.0, 1.0, 2.0))
    # evaluation (and collection) env: "pymunk" or "mjx"; physics: the twin's PhysicsParams overrides,
    # e.g. "iterations=10" (the twin's solver iterations; the default 1 is measured in results/mjx_cpu)
    c.env = ml_collections.ConfigDict({"backend": "pymunk", "physics": ""})
    if arg == "cpu_mlp":
        # 7.5k teacher steps and 150 teacher episodes: 10k and 200 took 33.0 min in all on 2 cores
        # (results/cpu_2core_w256; the teacher's best validation was at 7.5k steps there)
        c.teacher.train.num_steps, c.teacher.train.eval_every = 7500, 2500
    if arg == "cpu":
        # half the U-Net teacher's steps: 0.648 ± 0.073 on the test seeds after 4000 steps (590 s of
        # training; results/cpu_2core_unet_teacher), where 8000 steps (0.817) take 19 minutes. A longer
        # teacher widens the student's gap: 5000 steps, teacher 0.765 and students 0.703 against 0.720 and
        # 0.675 on the validation seeds over three student seeds (results/cpu_2core_teacher_steps_s38)
        c.teacher.train.num_steps, c.teacher.train.eval_every = 4000, 4000
    if arg in ("cpu", "cpu_unet"):
        # the U-Net teacher collects with 10 DDIM steps (the 8k-step teacher: 0.731 on the test seeds
        # against 0.817 with its 100 DDPM steps, 5x cheaper: results/cpu_2core_unet_teacher); 25 steps
        # give better rollouts but not a better student over seeds (results/cpu_2core_main_s34_c25)
        c.collect.method, c.collect.num_steps = "ddim", 10
    if arg in CPU_VARIANTS:
        c.collect.num_episodes = 150
        c.collect.num_envs = 50
        # the teacher is evaluated with its own 100 DDPM steps
        c.eval.noise_levels = (0.0, 1.0)
    elif arg == "smoke":
        c.demos.num_episodes = 4
        c.demos.workers = 1
        c.collect.num_episodes, c.collect.num_envs = 4, 4
        c.collect.method, c.collect.num_steps = "ddim", 2
        c.eval.num_episodes, c.eval.noise_levels = 3, (0.0, 1.0)
    c.student = student_from(c.teacher)
    if arg in ("cpu", "cpu_unet", "gpu"):
        # The student is the teacher's U-Net with the context in its FiLM condition (the paper's choice).
        # Its two stride-2 levels need a horizon divisible by 4, so it predicts the next 4 commanded
        # actions and executes the first (one decision per env step, h=1 executed). On CPU an MLP student
        # scored 0.202 on the 8k-step U-Net teacher's 0.750 rollouts, the U-Net student 0.474
        # (results/cpu_2core_unet_pipeline{,_v2}).
        c.student.policy.horizon = 4
    if arg == "gpu":
        c.eval.student_ddim_steps = (1, 3, 8, 15)
        c.demos.workers = 8
        # 500 expert demos (DP's Push-T set has 206 human ones). With 200 the 30k-step teacher scored
        # 0.890 on an H100 and 0.906 on an H200 (results/gpu_h100_s29, gpu_h200), its test failures being
        # seeds the scripted expert solves; with 500, 0.949 ± 0.028 on an H100 (results/gpu_h100_s33) and
        # 0.944 ± 0.030 on an H200 (results/gpu_h200_s30)
        c.demos.num_episodes = 500
    if arg in CPU_VARIANTS:
        # two validations (20 episodes each), 10k steps for a student trained from scratch (the main
        # job's, below, is warm-started and fine-tunes for 1k; from scratch it trained 8k to stay inside
        # 30 min: 25:11 and 0.285, results/cpu_2core_main_unet)
        c.student.train.num_steps, c.student.train.eval_every = 10_000, 5000
    if arg == "cpu_mlp":
        # a student decides every env step with 100 DDPM steps: its sampling dominates the CPU evaluation
        # (270 s per 100 test episodes at width 512), and the cost grows with width², so it is 256 wide
        # (the Lift student's width); `sweep ...:width,cpu_mlp` compares widths on a run's rollouts
        c.student.model.width = 256
    if arg == "cpu":
        # The main job's student starts from its teacher's weights (a warm start; the paper trains its
        # student from scratch): it predicts the teacher's 16-action window (a_{t-1}..a_{t+14}, offset 1,
        # executing a_t) so every weight carries over, the new context rows of its FiLM condition start
        # at zero, and it fine-tunes at lr 1e-4. On the main job's rollouts, sampled with DDIM-10: 0.384
        # static / 0.534 at `bid` 1, against 0.285 / 0.341 from scratch (results/cpu_2core_main_fixed);
        # with DDIM-3 0.488 / 0.523 (results/cpu_2core_main_ddim3). It fine-tunes 1000 steps: validated
        # every 250 steps with its 8-draw pick, a 2000-step student showed no trend (0.57-0.68 on 20
        # seeds from 250 steps on, results/cpu_2core_student_val_pick), and 2000 steps took the job past
        # 30 minutes on a slower machine of the same kind (30:22)
        c.student.init_from_teacher = True
        c.student.policy.horizon, c.student.policy.action_offset = 16, 1
        c.student.train.lr = 1e-4
        c.student.train.num_steps, c.student.train.eval_every = 1000, 500
        # ... on the teacher's 150 rollouts plus the 200 expert demos the teacher learned from (a choice
        # the paper does not make: its student learns from 500 rollouts alone). With the main job's
        # teacher and rollouts (results/cpu_2core_main_s24): 0.648 on the 100 validation seeds against
        # 0.591 without the demos (teacher 0.719; results/cpu_2core_main_demos)
        c.student.data.add_run_demos = True
        # ... of which it keeps the episodes scoring >= 0.95 (52 of the 150 rollouts, and the demos).
        # Chosen on the 100 validation seeds over training seeds 0 / 1 / 2 (results/cpu_2core_student_val_s35,
        # _s36): all rollouts 0.630 (seeds 0.587-0.663), >= 0.5 0.641, >= 0.8 0.652, >= 0.9 0.666
        # (0.645-0.686), >= 0.95 0.675 (0.664-0.683), against a teacher at 0.720 there; the last two
        # steps are inside the seed spread. σ = 0.4 (0.605) and 0.8 (0.603) did not beat the paper's 0.2,
        # nor did c = 4 / 16, 300 rollouts, 250 / 500 steps, 2 or 4 executed actions, DDIM-2 / 4 or 8
        # draws (_s36). On the test seeds >= 0.95 scored 0.588 / 0.629 / 0.605, >= 0.9 0.591 / 0.595 /
        # 0.578, all rollouts 0.576 / 0.593 / 0.532 (teacher 0.643). On the validation seeds the successes
        # alone (1.0) scored 0.658, lr 3e-4 0.649, and the demos without the rollouts 0.656
        # (results/cpu_2core_student_val_s37); lr 3e-5 0.653 (results/cpu_2core_student_val_s38)
        c.student.data.min_score = 0.95
        # the main job's student decides with 3 DDIM steps (validation and evaluation). Chosen on the 100
        # validation seeds (200000..., `eval --config.eval.seed_start=200000`) with the DDIM-10 main job's
        # student: DDIM-1 / 2 / 3 / 5 / 10 scored 0.096 / 0.580 / 0.534 / 0.459 / 0.420 static, and
        # DDIM-2 / 3 / 10 0.478 / 0.534 / 0.523 at `bid` 1 (results/cpu_2core_student_ddim_k); with the
        # >= 0.95 students the ancestral DDPM-3 / 5 scored 0.469 / 0.453 against DDIM-3's 0.675
        # (results/cpu_2core_student_val_s38)
        c.student.diffusion.sampler, c.student.diffusion.num_inference_steps = "ddim", 3
        # ... and until 2026-12-23 picked each decision among DDIM-3 candidates (4, below) by kNN density
        # with d = -0.5, favouring the sparser ones (a choice the paper does not make: its student draws
        # one sample). The single draw of this student hovers near the block; the densest of several draws hovers more. Chosen on
        # the 100 validation seeds with the DDIM-3 main job's student (results/cpu_2core_student_pick):
        # static, one draw 0.534; 16 candidates d = 1 / 0.5 / 0 / -0.5 / -1: 0.386 / 0.418 / 0.573 / 0.624
        # / 0.571 (MJX twin); pymunk, d = -0.5: 16 candidates 0.615, 8 candidates 0.626; `bid` 1: one
        # draw 0.534, 16 candidates 0.529, 8 candidates 0.508. It draws 4: with the current main job's
        # student (results/cpu_2core_main_s27's; results/cpu_2core_student_candidates) 1 / 2 / 4 / 8
        # draws scored 0.547 / 0.512 / 0.622 / 0.619 static and 4 / 8 draws 0.521 / 0.525 at `bid` 1 on
        # the validation seeds, 4 in 55% of 8's evaluation time; with the >= 0.95 students, d = 0 / -1 among
        # the 4 scored 0.604 / 0.652 and a sampler started from 0.8x / 0.5x its noise 0.451 / 0.416, against
        # 0.675 (results/cpu_2core_student_val_s37), from 1.2x / 1.5x 0.533 / 0.239 (_s38), and executing
        # the mean of the last 2 / 4 predictions of each action 0.570 / 0.461
        # (results/cpu_2core_student_ensemble_s38).
        # Since 2026-12-23 it executes, of its 4 DDIM-3 draws, the one whose action lies farthest from the
        # agent (eval.student_pick "farthest"; d = 0 keeps all 4 in the running; also not in the paper).
        # On the validation seeds the three >= 0.95 students scored 0.823 / 0.812 / 0.793 (mean 0.809)
        # against 0.683 / 0.679 / 0.664 (0.675) with the density pick at d = -0.5, and hovered on 1% of
        # steps against 3-4%; the farthest of the 3 sparsest (d = -0.5) 0.804 / 0.775 / 0.770, of 8 draws
        # (d = -0.5) 0.834 with seed 0 only; the draw farthest from the previous commanded action 0.705,
        # the draw nearest the previous decision's plan 0.443-0.497 (results/cpu_2core_student_decide_s39)
        c.eval.student_candidates, c.eval.student_mode_coef = 4, 0.0
        c.eval.student_pick = "farthest"
        # the teacher does not validate (its one checkpoint leaves nothing to choose; 20 DDPM-100
        # episodes took ~35 s); set after student_from, whose student keeps its 20 validation episodes
        c.teacher.eval.val_episodes = 0
    # Rollouts stopped by the stall rule end in `stall_patience` decisions without coverage progress: the
    # student trains on what came before (on the CPU teacher's rollouts 62% of episodes stalled).
    link_student(c)
    c.student.data.min_episode_steps = 16
    if arg == "smoke":
        c.student.data.stall_tail_steps = 0  # an untrained teacher stalls in every (short) smoke episode
    c.student.run_dir = ""
    c.teacher.run_dir = ""
    c.teacher.checkpoint = ""  # a checkpoint folder (e.g. from `import_dp`) replaces teacher training
    return c
