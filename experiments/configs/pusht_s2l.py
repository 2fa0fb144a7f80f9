"""Short-to-Long Distillation on Push-T, end to end (the main job).

    python -m experiments pipeline --config experiments/configs/pusht_s2l.py:cpu

Stages (cached in `run_dir`): scripted-expert demos → chunk teacher (c=0, 16-step chunks, 8 executed)
→ its evaluation, open loop (8 actions per decision) and closed loop (1) → mode-seeking collection (N=16
candidates, 3 modes, d=0.5) → context student (c=8 previous commanded actions, h=1, context noise σ=0.2,
300 epochs, from scratch on the rollouts) → its evaluation → report.json/md/png with paired gaps and this
variant's deviations from the paper. Evaluation: 100 test seeds, static and under BID's noise (`bid`).

Variants (the base is the paper's, SPEC §1; each lists its departures in `deviations`):
  paper     every setting as published (fp32 DP U-Nets, 100 DDPM steps everywhere). Hours on one GPU.
  gpu       scale deviations only (bf16, 30k teacher steps, 300-epoch student). ~20 min on one H200 (as
            figures.py:fig4_pusht's teacher seed 0, 500 test seeds: teacher 0.947, student 0.912 static).
  cpu       scale deviations only: 1/8-width U-Nets, 150 rollouts, DDIM samplers for collection and the
            student, fewer steps: teacher 0.648, student 0.212 static (results/pusht_s2l_cpu; 21-31
            min on 2 cores, 1,952-3,052 CPU-s).
  cpu_plus  `cpu` plus method deviations beyond the paper (warm start from the teacher, the expert demos
            and a score filter in the student's data, the farthest-of-4 decision rule).
  smoke     seconds-long run of every stage, for tests.
"""

import ml_collections

from experiments.configs import pusht, pusht_teacher
from experiments.configs.common import decision_rule, deviate, env_fields, eval_fields, sampler

VARIANTS = ("paper", "gpu", "cpu", "cpu_plus", "smoke")
TEACHER = {"paper": "paper", "gpu": "gpu", "cpu": "cpu", "cpu_plus": "cpu", "smoke": "smoke"}


def student_from(teacher: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The context student (Table 2): the teacher's denoiser, c=8 commanded actions of context with
    σ=0.2 noise, one action predicted and executed per decision, 100 DDPM steps, 300 epochs."""
    s = ml_collections.ConfigDict(teacher.to_dict())
    s.policy.update(
        {"context": 8, "context_noise": 0.2, "horizon": 1, "n_action_steps": 1, "action_offset": 0}
    )
    s.train.num_epochs, s.train.lr = 300, 1e-4
    s.train.eval_every = s.train.ckpt_every = 0  # every ~10% of the epochs
    s.eval.val_episodes = 20
    s.init_from_teacher = False  # warm start from the run's teacher (not in the paper)
    s.deviations = ()
    return s


def collect_config(stall_patience: int) -> ml_collections.ConfigDict:
    """Mode-seeking teacher collection (Table 1): 500 episodes, N=16, 3 modes, d=0.5, early stopping."""
    return ml_collections.ConfigDict(
        {
            "num_episodes": 500,
            "seed_start": 10_000,  # disjoint from expert seeds (0..), validation (200000..) and test (100000..)
            "num_envs": 100,
            "rule": decision_rule(16, 0.5),
            "sampler": sampler(),  # the teacher's own (DDPM, 100 steps)
            "stall_patience": stall_patience,  # decisions without progress; 0 turns the stall rule off
            "stall_min_improvement": 1e-6,  # the progress gain that counts, in the task's progress units
            "max_steps": 0,  # 0 = the task's own episode limit
            "store_candidates": False,
            "seed": 0,
            "noise_kind": "none",
            "noise_level": 0.0,
            "mesh": {"enabled": False, "data": -1},  # split each decision's sampling over devices
        }
    )


def pipeline_eval(noise_kind: str, noise_levels: tuple[float, ...]) -> ml_collections.ConfigDict:
    """The final evaluation of teacher (open and closed loop) and student on the 100 test seeds."""
    ev = eval_fields(noise_kind, noise_levels)
    ev.teacher_closed_loop = True  # also evaluate the teacher executing 1 action per decision ...
    ev.teacher_closed_levels = ()  # ... at these noise levels (() = all) ...
    ev.teacher_closed_episodes = 0  # ... on the first n test seeds (0 = all)
    ev.extra_noise = ()  # further (kind, level) env noises every policy is evaluated in
    ev.student_ddim_steps = ()  # extra static-env evaluations of the student with k-step DDIM
    return ev


def base_config(arg: str) -> ml_collections.ConfigDict:
    """The paper's pipeline on Push-T with the teacher variant of `arg`."""
    c = ml_collections.ConfigDict()
    c.task = "pusht"
    c.run_dir = f"runs/pusht_s2l_{arg}"
    c.demos = pusht.get_config("default").demos
    c.teacher = pusht_teacher.get_config(TEACHER[arg])
    c.teacher.run_dir = ""
    c.teacher.checkpoint = ""  # a checkpoint folder (e.g. from `import_dp`) replaces teacher training
    c.collect = collect_config(stall_patience=15)
    c.eval = pipeline_eval("bid", (0.0, 1.0, 2.0))
    c.env = env_fields()
    c.student = student_from(c.teacher)
    c.student.run_dir = ""
    # the U-Net halves its sequence twice: it predicts 4 actions and executes the first, one decision
    # per env step as the paper's h=1
    c.deviations = tuple(dict(d, field=f"teacher.{d['field']}") for d in c.teacher.deviations)
    # the student is the teacher's denoiser: a smaller or faster teacher net is the student's too
    c.deviations += tuple(
        dict(d, field=f"student.{d['field']}") for d in c.teacher.deviations if d["field"].startswith("model")
    )
    return c


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    c = base_config(arg)
    if c.student.model.kind == "unet":
        deviate(c, "student.policy.horizon", 4, "scale",
                "DP's U-Net needs a multiple of 4; it still executes 1 action per decision (h=1)")  # fmt: skip
    if arg == "gpu":
        c.demos.workers = 8
        host_workers(c, 16)  # the GPU machine's 16 cores step the pymunk episodes
        deviate(c, "demos.num_episodes", 500, "scale", "scripted demos replace DP's 206 human ones")
        c.eval.student_ddim_steps = (1, 3, 8, 15)
    elif arg in ("cpu", "cpu_plus"):
        _cpu(c)
        if arg == "cpu_plus":
            _beyond_the_paper(c)
    elif arg == "smoke":
        c.demos.num_episodes, c.demos.workers = 4, 1
        c.collect.num_episodes, c.collect.num_envs = 4, 4
        c.collect.sampler = sampler("ddim", 2)
        c.eval.num_episodes, c.eval.noise_levels = 3, (0.0, 1.0)
        c.student.train.num_epochs, c.student.train.num_steps = 0, 40
        c.student.train.eval_every = c.student.train.ckpt_every = 20
        c.student.eval.val_episodes = 2
        # 100-step episodes (the task's are 300): every stage's code path, a third of the env steps
        for ev in (c.eval, c.teacher.eval, c.student.eval):
            ev.max_steps = 100
        c.collect.max_steps = 100
    return c


def host_workers(c: ml_collections.ConfigDict, n: int) -> None:
    """Every stage's host envs (evaluation, validation, collection) in `n` processes: the same episodes."""
    for env in (c.env, c.teacher.env, c.student.env):
        env.workers = n


def _cpu(c: ml_collections.ConfigDict) -> None:
    """The scale deviations that fit the main job into ~30 minutes on 2 CPU cores."""
    deviate(c, "collect.num_episodes", 150, "scale", "CPU time")
    c.collect.num_envs = 50
    deviate(c, "collect.sampler", sampler("ddim", 10), "scale", "16 candidates per decision on CPU")
    deviate(c, "eval.noise_levels", (0.0, 1.0), "scale", "CPU time")
    # the closed-loop teacher decides every step with 100 DDPM steps: ~10x its open-loop cost
    deviate(c, "eval.teacher_closed_levels", (1.0,), "scale", "CPU time: the stochastic claim's bar only")
    deviate(c, "eval.teacher_closed_episodes", 50, "scale", "CPU time: the first 50 test seeds")
    deviate(c, "student.train.num_epochs", 20, "scale", "CPU time")
    deviate(c, "student.train.lr", 1e-3, "scale", "a small net trained for few steps, as its teacher")
    deviate(c, "student.diffusion.sampler", "ddim", "scale", "one decision per env step on CPU")
    deviate(c, "student.diffusion.num_inference_steps", 3, "scale", "one decision per env step on CPU")


def _beyond_the_paper(c: ml_collections.ConfigDict) -> None:
    """Method deviations (not in the paper) that lift the CPU student above its teacher."""
    c.student.init_from_teacher = True
    c.deviations = (*c.deviations, {"field": "student.init_from_teacher", "paper": "False", "here": "True",
                    "kind": "method", "reason": "warm start: the teacher's weights, new context rows at 0"})  # fmt: skip
    deviate(c, "student.policy.horizon", 16, "method", "the teacher's window, so every weight carries over")
    c.student.policy.action_offset = 1
    c.student.train.num_epochs, c.student.train.lr = 0, 1e-4
    # its length is the fine-tune's step count (declared below), not epochs; its lr the paper's
    c.deviations = tuple(
        d for d in c.deviations if d["field"] not in ("student.train.lr", "student.train.num_epochs")
    )
    deviate(c, "student.train.num_steps", 1000, "method", "a fine-tune of the warm-started student")
    c.student.train.eval_every, c.student.train.ckpt_every = 500, 1000
    deviate(c, "student.data.add_run_demos", True, "method", "the expert demos join the rollouts")
    deviate(c, "student.data.min_score", 0.95, "method", "rollouts scoring below 0.95 are dropped")
    deviate(c, "student.data.stall_tail_steps", 15 * 8, "method", "stalled rollouts lose their stalled tail")
    # ... the last stall_patience decisions' steps: a reference, so a patience override or sweep moves it
    c.student.data.stall_tail_steps = c.collect.get_ref("stall_patience") * c.teacher.policy.n_action_steps
    c.student.data.min_episode_steps = 16
    deviate(c, "student.eval.rule", decision_rule(4, 0.0, "farthest"), "method",
            "of 4 draws, the one acting farthest from the agent")  # fmt: skip
    c.teacher.eval.val_episodes = 0  # its one checkpoint leaves nothing to choose
