"""The paper's figures on Push-T: each a set of pipeline runs and student sweeps, one row per cell.

    python -m experiments figure --config experiments/configs/figures.py:fig4_pusht
    python -m experiments figure --config experiments/configs/figures.py:fig4_pusht,smoke   # seconds, CI

The argument is `NAME[,VARIANT]`, VARIANT a pusht_s2l.py variant (default gpu). Every stage is cached in
the figure's folder (`--out`), so a figure builds over several ≤10-minute device calls and sessions; the
command writes `figures/NAME/figure.json` (rows, verdicts) and `figure.png` there. All figures of a variant
share one folder (`teacher_seed<S>/` per teacher seed), so fig3a's σ sweep trains from the rollouts of
fig4_pusht's teacher seed 0.

On a GPU machine whose sessions end (benchmarks/gpu_bg.sh runs the command in the background across
device calls and returns the folder without weights), teacher seed 0's finished stages come from the
results, and its other students train from its rollouts; `teacher_seeds` picks the seeds of one session:

    for t in results/figures/fig4_pusht/*.tgz; do tar xzf $t -C runs/pusht_figures_gpu; done
    CMD=figure CONFIG=experiments/configs/figures.py:fig4_pusht RUN=runs/pusht_figures_gpu \
        bash benchmarks/gpu_bg.sh start --config.figure.teacher_seeds='(0,)'

A call carries at most 64 MiB, the tracked files (~17 MiB) included. Push-T needs `.whl` only (not
`.whl_mjx`), and a returned folder travels best as one archive, since a zarr store is many small files:

    tar czf runs/carry/t4.tgz -C runs/pusht_figures_gpu --exclude=teacher_seed4/demos teacher_seed4

carried as `runs/carry` and untarred into `runs/pusht_figures_gpu` on the GPU machine.

A stage that needs a policy whose weights did not come back cannot run from such a folder. So fig2b
(every teacher evaluated at five noise levels) and fig3b (the teacher collects once per d) have teacher
seeds of their own, whose teachers do that work in the session that trains them: a first session runs
the pipeline up to its last collection (`UNTIL=` that collection's `summary.json`, or for fig3b the last
d's `rollouts/collect.json`, then `gpu_bg.sh stop`); the next ones, from the returned folder, train the
students (the pipeline's and the figure's as one vmapped step) and evaluate them, as many a session as
fit (`figure.student_seeds` or `figure.sweep_grid` picks them). fig3b's collections run right after the
pipeline's own, before any student trains. The next session may start on a fresh machine, whose `runs/` is
empty: so a returned folder that a later session resumes is committed to the figure's results as
`teacher_seed<S>_weightless.tgz` (as fig4_pusht's two), and travels as a tracked file. It leaves out
`demos/` (`tar czf ... --exclude='teacher_seed<S>/demos'`): stages are cached by their settings, so a
resumed run collects the same scripted demos again (~25 s on the GPU host) and finds the rest cached. The
tracked files count toward each call's 64 MiB, so a tarball that no session needs any more leaves the tree
(git history keeps it): Lift's calls carry ~29 MiB of wheels and bundle beside the tree.

Figures:
  fig2a       the scaling analysis: policies trained directly on 200 and 1000 expert demos, l = c + h = 16
              with c ∈ {0, 4, 8}, each evaluated with k ∈ {1, 3, 8, 15, 100} refinement steps (see
              `scaling_config`). On gpu: ~22-25 min on one H100 (an estimate, not yet run), one session.
  fig4_pusht  teacher (open loop, closed loop) and student, static and under `bid` 1: 2 teacher seeds × 3
              student seeds, 500 test seeds. On gpu, a teacher seed's pipeline (its student seed 0
              included) took 20:29 on one H200: demos 25 s, teacher 267 s, evaluations 240 s, collection
              136 s, student 561 s (300 epochs). Its folder comes home without weights
              (benchmarks/gpu_bg.sh); carried back, the seed's other students train from its rollouts, as
              one vmapped step (seeds 1 and 2: 21 min on one H100, start to figure: 114,300 steps each
              in 908 s with their validations, then 6 evaluations of ~35 s).
              Result (results/figures/fig4_pusht, 2 × 3 seeds): students 0.932 static against the
              open-loop teachers' 0.944 (paired −0.012 ± 0.012, a match; teacher seed 0's students
              −0.025 ± 0.018, seed 1's +0.001 ± 0.017), and 0.902 at bid 1 against 0.619 open and 0.962
              closed loop (+0.283 ± 0.021 and −0.060 ± 0.013).
  fig2b       the env-noise sweep: teacher (open, closed loop) and student under `bid` {0, 0.5, 1, 1.5,
              2} and `bid_step` 1; teacher seeds 2 and 3 × 3 student seeds, 500 test seeds. On gpu, per
              teacher seed, estimates from fig4's stages: ~20 min up to the collection (12 teacher
              evaluations of ~60 s), then ~21 min for students 0 and 1 as one vmapped step and their 12
              evaluations (`--config.figure.student_seeds='(0,1)'`), and ~14 min for student 2.
  fig3a       the student's context noise σ ∈ {0, 0.1, 0.2, 0.3, 0.4} (one teacher seed; σ = 0.2 is the
              pipeline's own student). On gpu from teacher seed 0's folder, two students a session
              (`--config.figure.sweep_grid='(0.0,0.1)'`, then `'(0.3,0.4)'`; the figure is assembled at
              home from the folders): 21 min each on one H100 (σ = 0 and 0.1, measured): 64 s to the
              first step, 114,300 vmapped steps at 4.83 ms each (9:12), 10 validations of the two together
              at ~22 s each (the first, compiling, 41 s), then 6 evaluations of ~28 s. σ = 0.3 and 0.4:
              20 min on one H200. Result (results/figures/fig3a): no best σ near 0.2. With the commanded
              context the curve is flat within seed noise (static 0.912-0.936); with the executed one,
              σ = 0 is worst under bid 1 (0.847 against 0.878-0.910).
  fig3b       the collection's mode coefficient d ∈ {−0.5, 0, 0.5, 1} (each d collects its own rollouts;
              d = 0.5 is the pipeline's own collection and student); teacher seed 4. On gpu, first up to
              the last collection: 16:47 on one H100 (demos 23 s, teacher 243 s, its 4 evaluations 140 s,
              4 collections of 135-145 s). Then two students a session (`sweep_grid='(-0.5,0.5)'`, then
              `'(0.0,1.0)'`), ~20-23 min each on one H100 (an estimate from fig3a's session): their
              stores differ in size, so their epochs differ in steps (226,100 in all for d = −0.5 and
              0.5) and they validate apart, 20 validations where fig3a's two took 10 of ~22 s. Carry
              the folder as one archive with `.whl` (without `demos/` and the d values not trained, ~13 MiB).
  fig4        Fig. 4 across tasks: fig4_pusht's rows beside those of the Lift, Can and Square pipelines
              (`lift_s2l.py:gpu` etc.), each read with the rules below (`merged_config`); no stage runs.

How the results are read, decided before running (SPEC §5, the S2L-study issue):
  static match   the paired student − teacher(open) 95% CI includes 0 and its lower end is ≥ −0.03;
  stochastic win student − teacher(open) > 0 (CI above 0) under `bid` 1, reported beside student −
                 teacher(closed): "reproduced" only if the student also beats the closed-loop teacher,
                 else "reproduced only against the open-loop teacher", else "not reproduced".
  fig2a          as demos grow from 200 to 1000, the best (c, k) moves toward longer c and fewer k; read
                 from the rows as seen, with CIs; no verdict is forced.
  fig2b / 3a / 3b are read as curves: the paper's shape (student above the open-loop teacher as noise
                 grows; a best σ near 0.2; d = 0.5 at or near the best) is stated as seen, with the CIs.
"""

import ml_collections

from experiments.configs import pusht_s2l
from experiments.configs.common import eval_fields

READING = (
    "static match: paired student - teacher(open) 95% CI includes 0 and its lower end >= -0.03; "
    "stochastic win: student - teacher(open) > 0 under bid 1 (CI above 0), reported beside student - "
    "teacher(closed)"
)
FIGURES = {
    # name: (teacher seeds, student seeds, sweep field, grid, eval noise levels, extra noises)
    "fig4_pusht": ((0, 1), (0, 1, 2), "", (), (0.0, 1.0), ()),
    "fig2b": ((2, 3), (0, 1, 2), "", (), (0.0, 0.5, 1.0, 1.5, 2.0), (("bid_step", 1.0),)),
    "fig3a": ((0,), (0,), "policy.context_noise", (0.0, 0.1, 0.2, 0.3, 0.4), (0.0, 1.0), ()),
    "fig3b": ((4,), (0,), "collect.rule.mode_coef", (-0.5, 0.0, 0.5, 1.0), (0.0, 1.0), ()),
}
# the scaling figure (policies on expert demos, no teacher): name: (demo counts, context lengths c,
# refinement steps k), at a total modeling length l = c + h of the teacher's horizon
SCALING = {"fig2a": ((200, 1000), (0, 4, 8), (1, 3, 8, 15, 100))}
SCALING_READING = (
    "as demos grow from 200 to 1000, the best (c, k) moves toward longer c and fewer k; read from the rows "
    "as seen, with CIs; no verdict is forced"
)


# a figure merged from other figures and pipeline runs: name: its tasks (Push-T's part is fig4_pusht)
MERGED = {"fig4": ("pusht", "lift", "can", "square")}


def get_config(arg: str = "fig4_pusht") -> ml_collections.ConfigDict:
    name, _, variant = arg.partition(",")
    if name not in (*FIGURES, *SCALING, *MERGED):
        raise ValueError(f"unknown figure {name!r}; valid: {(*SCALING, *FIGURES, *MERGED)}")
    variant = variant or "gpu"
    if name in SCALING:
        return scaling_config(name, variant)
    if name in MERGED:
        return merged_config(name, variant)
    c = pusht_s2l.get_config(variant)
    t_seeds, s_seeds, field, grid, levels, extra = FIGURES[name]
    if variant == "smoke":  # one teacher (seed 0, shared), two students, two grid values: every code path
        t_seeds, s_seeds, grid = (0,), s_seeds[:2], grid[:2]
    c.run_dir = f"runs/pusht_figures_{variant}"  # shared: the figures reuse each other's runs
    c.eval.noise_levels = levels
    c.eval.student_ddim_steps = ()  # the pipeline's few-step extras: no figure row reads them
    if variant in ("gpu", "paper"):
        c.eval.num_episodes = 500  # 500 test seeds (SPEC's default is 100): paired CIs of about ±0.03
    c.figure = ml_collections.ConfigDict(
        {
            "name": name,
            "teacher_seeds": t_seeds,
            "student_seeds": s_seeds,
            "sweep_field": field,
            "sweep_grid": grid,
            "extra_noise": extra,
            "reading": READING,
        }
    )
    return c


def scaling_config(name: str, variant: str) -> ml_collections.ConfigDict:
    """Fig. 2a (paper §2, "Scaling Analysis"): diffusion policies trained directly on the expert demos (no
    teacher, no distillation), one per (demo count, context length c), each evaluated with k steps.

    Each cell trains the variant's teacher config (`demos_policy`: pusht_teacher.py at this variant, its
    model, optimizer and step count; every cell the same number of steps, whatever its data) on the first
    n episodes (`data.max_episodes`) of one store of expert demos on seeds 0..max(n)−1, so the 200-demo
    cells train on the first 200 of the 1000. The modeling length l = c + h stays the teacher's horizon 16
    (c = 0: h = 16, c = 4: h = 12, c = 8: h = 8; DP's U-Net needs horizons that are multiples of 4, so the
    paper's c ∈ {0, 2, 4, 6, 8} is reduced to {0, 4, 8}). Where the paper is silent this figure reads:
      c = 0   DP's chunk policy, as the teacher: 2 obs steps, 16 actions predicted from slot n_obs − 1,
              8 executed per decision;
      c > 0   conditioned on the c previous commanded actions as the student is (FiLM, context noise
              σ = 0.2 in training: the paper's context design), predicting h = 16 − c actions from the
              current step and executing 1 per decision;
      k       100 is the trained 100-step DDPM sampler, k < 100 DDIM with k steps (as the pipeline's
              `student_ddim_steps`).
    Evaluation: static env, the variant's test seeds (`eval.num_episodes`: 500 on gpu/paper, 3 on smoke),
    one draw per decision; each row is a cell's mean score with its 95% CI and its success rate with the
    Wilson interval. The smoke grid is demos (4, 6) × c (0, 8) × k (1, 100) on the smoke teacher's MLP.

    Pre-registered reading, stated before any result: as demos grow from 200 to 1000, the best (c, k) moves
    toward longer c and fewer k; read from the rows as seen, with CIs; no verdict is forced.

        python -m experiments figure --config experiments/configs/figures.py:fig2a         # gpu
        python -m experiments figure --config experiments/configs/figures.py:fig2a,smoke   # ~1 min on CPU

    A context's two cells (200 and 1000 demos) share their shapes and step count, so they train as one
    vmapped step, then both are evaluated, context by context (`figure.multi_model=False` trains them
    one by one).

    Cost on gpu (an estimate, not yet run): the 1000 demos ~1 min on 8 workers (the pipeline's 500 take 25 s
    there), or collected at home (~6 min on 2 cores: 500 took 171 s) and carried as an archive: `python -m
    experiments collect_demos --config experiments/configs/pusht.py:default --config.demos.num_episodes=1000
    --out runs/pusht_figures_gpu/fig2a/demos` (the same store: seeds 0-999); per context, 30k vmapped steps at
    ~5.9 ms (two models cost 1.43× one, results/multi_model_speed) ≈ 3 min, 6 joint validations of 50 episodes
    (~1 min for c = 0, ~2.5 min for c > 0, which decide every step) and 10 evaluations of 500 episodes (~1.5
    min for c = 0, ~2-4 min for c > 0): ~22-25 min on one H100 over several ≤10-minute calls (every training
    and evaluation is cached in `runs/pusht_figures_<variant>/fig2a/`). A cell's weights live only in the
    session that trains it, so a session without the time for all three contexts ends at a context's boundary:
    it waits with

        UNTIL=runs/pusht_figures_gpu/fig2a/demos1000_c4/eval/demos_policy_k100_none0_commanded.json

    then `gpu_bg.sh stop`, and the next session trains and evaluates c = 8.
    """
    demos, contexts, ks = SCALING[name]
    s2l = pusht_s2l.get_config(variant)
    if variant == "smoke":  # both policy kinds and both samplers in ~1 min: tiny stores, a tiny MLP
        demos, contexts, ks = (4, 6), (0, 8), (1, 100)
    c = ml_collections.ConfigDict()
    c.task = s2l.task
    c.run_dir = f"runs/pusht_figures_{variant}"
    c.demos = s2l.demos
    c.demos.num_episodes = max(demos)  # seeds 0..max − 1; fewer demos are the store's first episodes
    c.env = s2l.env
    c.demos_policy = s2l.teacher
    c.eval = eval_fields("none", (0.0,))  # the static env only
    c.eval.num_episodes = 500 if variant in ("gpu", "paper") else s2l.eval.num_episodes
    c.eval.max_steps = s2l.eval.max_steps  # the task's limit (smoke: shorter)
    length = int(c.demos_policy.policy.horizon)
    c.figure = ml_collections.ConfigDict(
        {
            "name": name,
            "kind": "scaling",
            "demos": demos,
            "contexts": contexts,
            "length": length,  # l = c + h
            "ks": ks,
            "context_noise": 0.2,
            "reading": SCALING_READING,
        }
    )
    teacher = tuple(dict(d, field=f"demos_policy.{d['field']}") for d in c.demos_policy.deviations)
    c.deviations = (
        *teacher,
        {"field": "figure.contexts", "paper": "(0, 2, 4, 6, 8)", "here": repr(contexts), "kind": "scale",
         "reason": "h = 16 - c must be a multiple of 4 for DP's U-Net"},
        {"field": "figure.demos", "paper": "1x to 10x the ~200 human demos", "here": repr(demos),
         "kind": "scale", "reason": "two data scales of scripted expert demos"},
    )  # fmt: skip
    return c


def merged_config(name: str, variant: str) -> ml_collections.ConfigDict:
    """Fig. 4 across tasks (the RoboMimic issue): Push-T's `fig4_pusht` figure beside the Lift, Can and
    Square pipelines at this variant (`lift_s2l.py` etc., each run with its default `--out`), every part
    read with the same pre-registered verdicts (`READING`; RoboMimic's score is its success, and its
    stochastic env is also `gaussian` 0.2). No stage runs here: parts not run yet are listed as missing.

        python -m experiments figure --config experiments/configs/figures.py:fig4   # seconds, on CPU

    `--config.figure.sources.pusht=results/figures/fig4_pusht/figure.json` takes the curated Push-T part.
    """
    c = ml_collections.ConfigDict()
    c.run_dir = f"runs/pusht_figures_{variant}"
    sources = {
        t: f"{c.run_dir}/figures/fig4_pusht/figure.json" if t == "pusht" else f"runs/{t}_s2l_{variant}"
        for t in MERGED[name]
    }
    c.figure = ml_collections.ConfigDict(
        {"name": name, "kind": "merged", "tasks": MERGED[name], "sources": sources, "reading": READING}
    )
    return c
