"""The S2L main job: expert demos → teacher (and its evaluation) → mode-seeking collection → student →
its evaluation → report.

Every stage caches its artifacts in the run folder; a re-run skips finished stages and resumes an
interrupted one (the demo and rollout stores skip committed seeds, training resumes from its checkpoint).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import ml_collections

from s2l_jax.diffusion.sampling import METHODS
from s2l_jax.distill.collect import collect_teacher_rollouts
from s2l_jax.distill.lineage import check_inputs, config_changes, read_inputs, without
from s2l_jax.envs import NoiseConfig, task_spec
from s2l_jax.eval.machine import StageClock, machine_info
from s2l_jax.eval.metrics import format_mean_ci, paired_gaps
from s2l_jax.eval.run import (
    check_env_backend,
    evaluate_policy,
    plot_noise_curve,
    sampler_info,
    selection_info,
)
from s2l_jax.experts.collect import collect_expert_demos
from s2l_jax.train.checkpoint import POLICY_FILE, load_policy, restore_policy, write_json_atomic
from s2l_jax.train.loop import train_and_evaluate


def _stage_done(path: Path) -> dict[str, Any] | None:
    if path.exists():
        out = json.loads(path.read_text())
        if out.get("finished", True):
            return out
    return None


# Config fields that may differ between a cached training stage and a re-run without making it another
# run: paths (a moved run folder; what the data stores hold is traced by their records, lineage.py),
# evaluation settings, device placement and the steps fused per call.
RERUN_FREE = ("eval", "run_dir", "data.path", "data.extra_paths", "init_from", "mesh", "train.steps_per_call")


def _check_cached_config(cfg: ml_collections.ConfigDict, workdir: Path) -> None:
    """Refuses to reuse or resume a training stage whose checkpoint was made with other settings."""
    recipe = workdir / "ckpt" / POLICY_FILE
    if not recipe.exists():
        return
    recorded = json.loads(recipe.read_text()).get("config", {})
    changed = config_changes(recorded, json.loads(cfg.to_json_best_effort()), RERUN_FREE)
    if changed:
        raise ValueError(
            f"{workdir} holds a run trained with other settings ({', '.join(changed[:6])}"
            f"{', ...' if len(changed) > 6 else ''} differ); pass another --out, or delete {workdir} "
            "to train it again"
        )


def checkpoint_lineage(ckpt: Path) -> dict[str, Any]:
    """What the policy in checkpoint folder `ckpt` is: the id of the run that trained (or imported) it,
    its training config (RERUN_FREE fields aside) and the inputs recorded for the data it trained on
    (`lineage.read_inputs` of its stage). A checkpoint written before ids were kept has none."""
    recipe_path = ckpt / POLICY_FILE
    if not recipe_path.exists():
        raise FileNotFoundError(f"no checkpoint at {ckpt}: {POLICY_FILE} is missing")
    recipe = json.loads(recipe_path.read_text())
    out = {"config": without(recipe.get("config", {}), RERUN_FREE), "inputs": read_inputs(ckpt.parent)}
    if recipe.get("id"):
        out["id"] = recipe["id"]
    return out


def _train_stage(cfg: ml_collections.ConfigDict, data_path: Path, workdir: Path, log) -> dict[str, Any]:
    """Trains `cfg` on the store at `data_path` in `workdir`, unless a finished run is cached there
    with the same settings (`_check_cached_config`) and data (the inputs recorded beside the store and
    beside each of `data.extra_paths`)."""
    with cfg.unlocked():
        cfg.data.path = str(data_path)
    _check_cached_config(cfg, workdir)
    extra = [read_inputs(Path(p).parent) for p in cfg.data.get("extra_paths", ()) or ()]
    data = {"data": read_inputs(Path(data_path).parent), "extra_data": extra}
    check_inputs(workdir, data, "a policy trained on data")
    done = _stage_done(workdir / "train_summary.json")
    if done is not None and done.get("steps") == cfg.train.num_steps:
        log(f"{workdir.name}: cached ({done['steps']} steps)")
        return done
    return train_and_evaluate(cfg, workdir)


def teacher_checkpoint(config: ml_collections.ConfigDict) -> Path:
    """The pipeline's teacher: ``teacher.checkpoint`` if given, else the one it trains in the run folder."""
    return Path(config.teacher.get("checkpoint", "") or Path(config.run_dir) / "teacher" / "ckpt")


def add_run_demos(student: ml_collections.ConfigDict, run: Path) -> None:
    """Appends the run's expert demos (``run/demos/demos.zarr``) to ``student.data.extra_paths`` when
    ``student.data.add_run_demos`` is set, so the option follows ``--out``."""
    demos = str(run / "demos" / "demos.zarr")
    extra = tuple(student.data.get("extra_paths", ()) or ())
    if student.data.get("add_run_demos", False) and demos not in extra:
        with student.unlocked():
            student.data.extra_paths = (*extra, demos)


def link_student_inputs(student: ml_collections.ConfigDict, config: ml_collections.ConfigDict) -> None:
    """Points `student` (the pipeline `config`'s, or a sweep's copy) at what it starts from and trains on
    beyond the rollouts: the run's teacher (warm start) and the run's expert demos, where set."""
    warm_start_from_teacher(student, teacher_checkpoint(config))
    add_run_demos(student, Path(config.run_dir))


def warm_start_from_teacher(student: ml_collections.ConfigDict, teacher_ckpt: Path) -> None:
    """Points ``student.init_from`` at the teacher when ``student.init_from_teacher`` is set."""
    if student.get("init_from_teacher", False):
        with student.unlocked():
            student.init_from = str(teacher_ckpt)


def _stale_eval(
    res: dict[str, Any], sampler: dict[str, Any], selection: dict[str, Any] | None, inputs: dict[str, Any]
) -> str:
    """Why the cached evaluation `res` does not stand for one sampled with `sampler`, picked by
    `selection` and made from `inputs` ("" when it does)."""
    if (res.get("sampler"), res.get("selection")) != (sampler, selection):
        return "with another sampler or pick"
    if "inputs" not in res:
        return "without a record of its policy and env"
    changed = config_changes(res["inputs"], inputs)
    return f"with other {', '.join(changed[:4])}" if changed else ""


def student_decision_rule(ev: ml_collections.ConfigDict) -> dict[str, Any]:
    """The student's decision rule of an eval config (``student_candidates``, ``student_mode_coef``,
    ``student_pick``) as `_eval_stage`'s keywords; {} = one draw per decision. The pipeline and the sweeps
    evaluate with it."""
    pick = ev.get("student_pick", "density") or "density"
    return selection_info(ev.get("student_candidates", 0), ev.get("student_mode_coef", 0.5), pick) or {}


def eval_seed_start(ev: ml_collections.ConfigDict) -> tuple[int, str]:
    """An eval config's first episode seed (``seed_start``; 0 = the task's test seeds) and the suffix
    (``_from<seed_start>``, "" for the test seeds) that names what was evaluated from there, so that
    neither stands for the other."""
    start = int(ev.get("seed_start", 0) or 0)
    return start, f"_from{start}" if start else ""


def _eval_stage(
    name: str,
    ckpt: Path,
    ev: ml_collections.ConfigDict,
    task: str,
    out: Path,
    log,
    method: str | None = None,
    num_steps: int | None = None,
    levels: tuple[float, ...] | None = None,
    backend: str = "pymunk",
    physics: str = "",
    num_candidates: int = 0,
    mode_coef: float = 0.5,
    pick: str = "density",
) -> list[dict]:
    """Evaluates one policy at each noise level (and both context sources for a student in noise).

    ``method``/``num_steps`` override the checkpoint's sampler (e.g. DDIM with k steps for a student
    trained with 100); ``levels`` overrides ``ev.noise_levels``; ``num_candidates`` (> 1),
    ``mode_coef`` and ``pick`` decide by mode seeking. A cached result is reused only if it was sampled
    and picked the same way, of a policy with the same lineage (`checkpoint_lineage`), on as many episodes
    of the same env backend.
    """
    policy, params, _, restored = restore_policy(ckpt)  # restored: the train state evaluated, its step
    sampler = sampler_info(policy, method, num_steps)
    selection = selection_info(num_candidates, mode_coef, pick)
    inputs = {
        "policy": checkpoint_lineage(ckpt),
        "num_episodes": int(ev.num_episodes),
        "env": {"backend": backend, "physics": physics},
    }
    # ev.seed_start > 0: the episodes' seeds from there (e.g. the validation seeds, to choose settings on)
    # instead of the task's test seeds, recorded and named in the file
    seed_start, suffix = eval_seed_start(ev)
    if seed_start:
        inputs["seed_start"] = seed_start
    results = []
    for level in ev.noise_levels if levels is None else levels:
        sources = ["commanded"]
        if policy.spec.context and level > 0:
            sources.append("executed")
        for source in sources:
            path = out / f"{name}_{ev.noise_kind}{level:g}_{source}{suffix}.json"
            res = json.loads(path.read_text()) if path.exists() else None
            stale = _stale_eval(res, sampler, selection, inputs) if res is not None else None
            if stale:
                log(f"{path.name}: cached {stale}, evaluating again")
                res = None
            if res is None:
                noise = NoiseConfig(kind=ev.noise_kind if level else "none", level=float(level))
                t0 = time.time()
                res = evaluate_policy(
                    policy,
                    params,
                    task,
                    ev.num_episodes,
                    noise,
                    context_source=source,
                    num_steps=num_steps,
                    method=method,
                    backend=backend,
                    max_envs=ev.get("max_envs", 0),
                    physics=physics,
                    num_candidates=num_candidates,
                    mode_coef=mode_coef,
                    pick=pick,
                    seed_start=seed_start,
                )
                res["sampler"], res["inputs"] = sampler, inputs
                res["checkpoint"] = restored
                res["seconds"] = time.time() - t0
                write_json_atomic(path, res)
            res["noise"]["level"] = float(level)  # "none" at level 0 is reported on the noise axis as 0
            log(
                f"{name} {res['noise']['kind']} {level:g} ({source}): score "
                f"{format_mean_ci(res['mean_score'], res['mean_score_ci95'])}, success {res['success_rate']:.2f}"
                + (
                    f", hovering {100 * res['still_fraction']:.1f}% of steps"
                    if "still_fraction" in res
                    else ""
                )
            )
            results.append({k: v for k, v in res.items() if k != "inputs"})  # the file keeps them
    return results


def _interval(result: dict[str, Any]) -> str:
    ci = result.get("success_rate_ci95")
    return f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else ""


def format_table(report: dict[str, Any]) -> str:
    """Markdown table: policy × noise level → mean score ± CI and success rate [Wilson 95% CI]."""
    rows = [
        "| policy | noise | context | mean score (95% CI) | success [95% CI] | n |",
        "|---|---|---|---|---|---|",
    ]
    for name, results in report["eval"].items():
        for r in results:
            ctx = r.get("context_source", "-") if name.startswith("student") else "-"
            rows.append(
                f"| {name} | {r['noise']['kind']} {r['noise']['level']:g} | {ctx} | "
                f"{format_mean_ci(r['mean_score'], r['mean_score_ci95'])} | "
                f"{r['success_rate']:.2f} {_interval(r)} | {r['n_episodes']} |"
            )
    return "\n".join(rows)


def format_gaps(gaps: list[dict[str, Any]]) -> str:
    """Markdown table of `paired_gaps`; empty without any."""
    if not gaps:
        return ""
    rows = [
        "| policy − teacher | noise | context | paired gap (95% CI) | n |",
        "|---|---|---|---|---|",
    ]
    for g in gaps:
        rows.append(
            f"| {g['policy']} | {g['noise']['kind']} {g['noise']['level']:g} | {g['context_source']} | "
            f"{format_mean_ci(g['gap'], g['gap_ci95'], signed=True)} | {g['n']} |"
        )
    return "\n".join(rows)


def format_timing(report: dict[str, Any]) -> str:
    """One line of this invocation's stage times, their sum, the CPU seconds and the machine (stages
    found cached take ~0 s; empty for a report written before the times were recorded), and where the run
    folder saw earlier invocations, every invocation's sum (`stage_seconds`)."""
    wall, cpu, machine = report.get("seconds"), report.get("cpu_seconds"), report.get("machine")
    if not wall:
        return ""
    line = ", ".join(f"{k} {v:.0f} s" for k, v in wall.items())
    line = f"stages: {line}; {_minutes(sum(wall.values()))} in all"
    if cpu:
        line += f", {sum(cpu.values()):.0f} CPU s"
    if machine:
        line += f" ({machine['cpu']}, {machine['cores']} cores, {', '.join(sorted(set(machine['devices'])))})"
    runs = report.get("invocations", [])
    if len(runs) > 1:
        line += f"; {len(runs)} invocations, {_minutes(sum(report['stage_seconds'].values()))} in all"
    return line


def _minutes(seconds: float) -> str:
    return f"{int(seconds // 60)}:{int(seconds % 60):02d}"


def stage_history(previous: dict[str, Any], clock: StageClock, machine: dict[str, Any]) -> list[dict]:
    """The stage times of every invocation that wrote a run folder's report, this one (`clock`) last:
    `previous` is the report found on disk, whose entry for this invocation (an earlier write of it) is
    replaced, and whose bare `seconds` (a report from before the history was kept) become one entry."""
    runs = previous.get("invocations")
    if runs is None:
        legacy = {k: previous[k] for k in ("seconds", "cpu_seconds", "machine") if k in previous}
        runs = [{"started": None, **legacy}] if "seconds" in legacy else []
    now = {
        "started": clock.started,
        "seconds": dict(clock.wall),
        "cpu_seconds": dict(clock.cpu),
        "machine": machine,
    }
    return [r for r in runs if r["started"] != clock.started] + [now]


def previous_report(run: Path) -> dict[str, Any]:
    """The report.json an earlier invocation left in `run`; {} if there is none or it is unreadable (its
    stage history is then lost, the run folder's artifacts are not)."""
    try:
        return json.loads((run / "report.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def _write_report(
    report: dict[str, Any], clock: StageClock, run: Path, config, previous: dict[str, Any]
) -> None:
    """report.json, report.md and report.png (score vs env noise, teacher vs student) in `run`; the report
    also records each stage's wall (`seconds`) and CPU seconds (`cpu_seconds`, user + system of this
    process and its ended worker processes) and the machine (`machine`) of this invocation; and, as a
    re-run finds finished stages cached (~0 s), every invocation's (`invocations`, see `stage_history`;
    `previous` is the report found on disk when this invocation began) with their per-stage sums
    (`stage_seconds`), which is what the run folder's stages cost."""
    report["seconds"] = dict(clock.wall)
    report["cpu_seconds"] = dict(clock.cpu)
    report.setdefault("machine", machine_info())  # once per invocation, not once per write
    report["invocations"] = stage_history(previous, clock, report["machine"])
    totals: dict[str, float] = {}
    for r in report["invocations"]:
        for stage, t in r["seconds"].items():
            totals[stage] = totals.get(stage, 0.0) + t
    report["stage_seconds"] = totals
    report["paired"] = paired_gaps(report)
    report["table"] = "\n\n".join(t for t in (format_table(report), format_gaps(report["paired"])) if t)
    write_json_atomic(run / "report.json", report)
    (run / "report.md").write_text(report["table"] + "\n\n" + format_timing(report) + "\n")
    curves = {
        name: [r for r in results if r.get("context_source", "commanded") == "commanded"]
        for name, results in report["eval"].items()
        if name in ("teacher", "student")
    }
    plot_noise_curve(
        curves,
        run / "report.png",
        title=f"{config.task} S2L: teacher vs student ({config.eval.noise_kind} noise)",
    )


def env_backend(config: ml_collections.ConfigDict) -> tuple[str, str]:
    """(backend, physics) of a pipeline config's `env`: "pymunk" or "mjx", and the MJX twin's
    PhysicsParams overrides ("" = its defaults)."""
    env = config.get("env", {})
    return env.get("backend", "pymunk"), env.get("physics", "")


def check_pipeline_config(config: ml_collections.ConfigDict) -> None:
    """Raises a ValueError naming a task, env backend, physics, env noise or sampler setting that a stage
    could not run, before any stage runs (so a typo does not surface after the teacher's training)."""
    task_spec(config.task)
    backend, physics = env_backend(config)
    check_env_backend(config.task, backend, physics)
    for where, kind, levels in (
        ("eval", config.eval.noise_kind, config.eval.noise_levels),
        ("collect", config.collect.get("noise_kind", "none"), (config.collect.get("noise_level", 0.0),)),
    ):
        try:
            for level in levels:
                NoiseConfig(kind=kind, level=float(level))
        except ValueError as e:
            raise ValueError(f"{where}.noise_kind / noise_level(s): {e}") from None
    method = config.collect.get("method", "")
    if method and method not in METHODS:
        raise ValueError(
            f"unknown collect.method {method!r}; valid: '' (the teacher's own), {', '.join(METHODS)}"
        )
    if backend == "mjx" and config.collect.get("mesh", {}).get("enabled", False):
        raise ValueError(
            "collect.mesh.enabled splits the pymunk collection's sampling over devices; the MJX collection "
            "(env.backend='mjx') runs on one device, so drop one of the two"
        )


COLLECTION_GROWS = ("collect.num_episodes",)  # a store of teacher rollouts may grow by more episodes


def collection_inputs(
    config: ml_collections.ConfigDict, collect: ml_collections.ConfigDict
) -> dict[str, Any]:
    """What teacher rollouts collected with `collect` by the pipeline `config` are made from (recorded by
    `collect_stage` in the store's folder): task, env backend, the collection's settings but where they
    ran (`num_envs`, `mesh`), and the teacher's `checkpoint_lineage`."""
    backend, physics = env_backend(config)
    return {
        "task": config.task,
        "env": {"backend": backend, "physics": physics},
        "collect": without(collect.to_dict(), ("num_envs", "mesh")),
        "teacher": checkpoint_lineage(teacher_checkpoint(config)),
    }


def collection_changes(
    folder: Path, config: ml_collections.ConfigDict, collect: ml_collections.ConfigDict
) -> list[str]:
    """The fields in which the rollouts in `folder` record inputs other than `collection_inputs(config,
    collect)` (episode counts aside); none for a folder without a record."""
    return config_changes(read_inputs(folder), collection_inputs(config, collect), COLLECTION_GROWS)


def same_collection_source(
    folder: Path, config: ml_collections.ConfigDict, collect: ml_collections.ConfigDict
) -> bool:
    """Whether the rollouts in `folder` record no inputs other than this collection's (`collection_changes`)."""
    return not collection_changes(folder, config, collect)


def collect_stage(
    config: ml_collections.ConfigDict, collect: ml_collections.ConfigDict, out: Path
) -> dict[str, Any]:
    """Mode-seeking teacher rollouts of the pipeline's teacher with the `collect` settings into `out`
    (resumable), on the env backend of `config.env`; returns the collection summary."""
    ckpt = teacher_checkpoint(config)
    backend, physics = env_backend(config)
    check_inputs(out, collection_inputs(config, collect), "teacher rollouts", grow=COLLECTION_GROWS)
    policy, params, _ = load_policy(ckpt)
    if backend == "mjx":  # the whole collection as jitted scans on the MJX twin
        from s2l_jax.distill.collect_mjx import collect_teacher_rollouts_mjx
        from s2l_jax.eval.mjx_eval import twin

        return collect_teacher_rollouts_mjx(policy, params, collect, config.task, out, env=twin(physics))
    return collect_teacher_rollouts(policy, params, collect, config.task, out)


def check_orphaned_stages(config: ml_collections.ConfigDict, run: Path) -> None:
    """Raises a ValueError, before any work, where a teacher would be trained afresh (its checkpoint is
    gone) beside the rollouts of an earlier one: a new training run gets a new id, so those rollouts would
    be refused only after the teacher's training."""
    rollouts = run / "rollouts"
    if config.teacher.get("checkpoint", "") or (run / "teacher" / "ckpt" / POLICY_FILE).exists():
        return
    if read_inputs(rollouts).get("teacher"):
        raise ValueError(
            f"{rollouts} holds the rollouts of a teacher that {run / 'teacher'} no longer holds, and a teacher "
            f"trained now would not match them; delete {rollouts} (and the stages made from it), or pass "
            "another --out"
        )


def run_pipeline(config: ml_collections.ConfigDict, log=print) -> dict[str, Any]:
    """Runs every stage of `config` in `config.run_dir` and writes report.json, report.md and report.png."""
    check_pipeline_config(config)  # before any stage, so a typo does not surface after 25 minutes
    run = Path(config.run_dir)
    check_orphaned_stages(config, run)
    run.mkdir(parents=True, exist_ok=True)
    clock = StageClock()  # the evaluation stage's time counts the teacher's evaluation and the student's
    previous = previous_report(run)  # earlier invocations' stage times, read before this one writes

    with clock("demos"):
        demos = collect_expert_demos(config.demos, run / "demos", task=config.task)
    log(f"demos: {demos['num_episodes']} episodes, success {demos['success_rate']:.2f}")

    teacher_ckpt = teacher_checkpoint(config)
    with clock("teacher"):
        if config.teacher.get("checkpoint", ""):
            log(f"teacher: using the checkpoint {teacher_ckpt} (e.g. one made by `import_dp`)")
        else:
            _train_stage(config.teacher, run / "demos" / "demos.zarr", run / "teacher", log)

    # the teacher is evaluated as soon as it is trained: a run cut off later (or stopped on purpose after a
    # weak teacher) still has its test scores in run/eval
    ev = config.eval
    backend, physics = env_backend(config)
    with clock("eval"):
        teacher_eval = _eval_stage(
            "teacher", teacher_ckpt, ev, config.task, run / "eval", log, backend=backend, physics=physics
        )

    with clock("collect"):
        rollouts = collect_stage(config, config.collect, run / "rollouts")
    log(f"teacher rollouts: {rollouts['num_episodes']} episodes, score {rollouts['mean_score']:.3f}")

    with clock("student"):
        link_student_inputs(config.student, config)
        _train_stage(config.student, run / "rollouts" / "rollouts.zarr", run / "student", log)

    report: dict[str, Any] = {
        "config": json.loads(config.to_json_best_effort()),
        "demos": demos,
        "rollouts": rollouts,
    }
    student_pick = student_decision_rule(ev)
    with clock("eval"):
        student_eval = _eval_stage(
            "student",
            run / "student" / "ckpt",
            ev,
            config.task,
            run / "eval",
            log,
            backend=backend,
            physics=physics,
            **student_pick,
        )
    report["eval"] = {"teacher": teacher_eval, "student": student_eval}
    _write_report(report, clock, run, config, previous)  # written now so a job cut short still leaves it
    # Few-step inference of the same student (the paper's k axis): DDIM with k steps, static env.
    for k in ev.get("student_ddim_steps", ()):
        with clock("eval"):
            report["eval"][f"student_ddim{k}"] = _eval_stage(
                f"student_ddim{k}",
                run / "student" / "ckpt",
                ev,
                config.task,
                run / "eval",
                log,
                method="ddim",
                num_steps=int(k),
                levels=(0.0,),
                backend=backend,
                physics=physics,
            )
        _write_report(report, clock, run, config, previous)
    return report
