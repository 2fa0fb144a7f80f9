"""The S2L main job: expert demos → teacher (and its evaluation, open and closed loop) → mode-seeking
collection → student → its evaluation → report with the paired gaps and the config's deviations.

Every stage caches its artifacts in the run folder; a re-run skips finished stages and resumes an
interrupted one (the demo and rollout stores skip committed seeds, training resumes from its checkpoint).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import ml_collections

from s2l_jax.eval.run import EvalSetup
from s2l_jax.io.lock import FolderLock
from s2l_jax.io.machine import StageClock
from s2l_jax.io.records import value_text
from s2l_jax.pipeline.checkpoint_eval import eval_setup
from s2l_jax.pipeline.demos import collect_expert_demos
from s2l_jax.pipeline.lineage import read_inputs
from s2l_jax.pipeline.preflight import check_before_writes
from s2l_jax.pipeline.report import previous_report, write_report
from s2l_jax.pipeline.stages import (
    _eval_stage,
    _train_stage,
    collect_stage,
    env_backend,
    link_student_inputs,
    teacher_checkpoint,
    train_stages,
)
from s2l_jax.pipeline.sweep_fields import field_parent
from s2l_jax.pipeline.validate import raise_problems, validate_pipeline_config
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.train.checkpoint import POLICY_FILE

DEVIATION_KINDS = ("scale", "method")


def check_pipeline_config(config: ml_collections.ConfigDict) -> None:
    """Raises one ValueError naming every setting that a stage could not run (`validate_pipeline_config`:
    task, env backend, physics, env noise, samplers, decision rules, ranges, the run folder), before any
    stage runs (so a typo does not surface after the teacher's training)."""
    problems = validate_pipeline_config(config)
    try:
        check_deviations(config.get("deviations", ()))
    except ValueError as e:
        problems.append(str(e))
    if env_backend(config)[0] == "mjx" and config.collect.get("mesh", {}).get("enabled", False):
        problems.append(
            "collect.mesh.enabled splits the pymunk collection's sampling over devices; the MJX collection "
            "(env.backend='mjx') runs on one device, so drop one of the two"
        )
    raise_problems(problems)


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


def check_deviations(
    deviations: Any, config: ml_collections.ConfigDict | None = None
) -> list[dict[str, Any]]:
    """A config's departures from the paper (SPEC §1), as the report records them: one
    {field, paper, here, kind, reason} each, kind "scale" (forced by the machine) or "method".

    With `config`, each `here` is the value the run uses, read from `config` (a command-line override
    may have changed a declared field after the variant declared it: its reason then says so), and a
    field set back to the paper's value is no departure, so it is left out."""
    out = []
    for d in deviations or ():
        d = dict(d)
        missing = {"field", "paper", "here", "kind", "reason"} - set(d)
        if missing:
            raise ValueError(f"deviation {d} lacks {sorted(missing)}")
        if d["kind"] not in DEVIATION_KINDS:
            raise ValueError(f"deviation {d['field']}: kind {d['kind']!r} is not one of {DEVIATION_KINDS}")
        if config is not None:
            node, leaf = field_parent(config, d["field"])
            here = value_text(node[leaf])
            if here == d["paper"]:
                continue
            if here != d["here"]:
                d["here"], d["reason"] = (
                    here,
                    f"{d['reason']} (declared {d['here']}, overridden)",
                )
        out.append(d)
    return out


def _evaluations(config: ml_collections.ConfigDict, setup: EvalSetup, run: Path, clock, log) -> dict:
    """The teacher's evaluations (at the eval's levels, then in each of `eval.extra_noise`): open loop (its
    own executed actions) and, with
    `eval.teacher_closed_loop`, closed loop (one action per decision, the same sampler) at
    `eval.teacher_closed_levels` (() = every level) on the first `eval.teacher_closed_episodes` seeds
    (0 = all of them)."""
    ev, ckpt = config.eval, teacher_checkpoint(config)
    out = {}
    with clock("eval"):
        out["teacher"] = eval_in_every_noise("teacher", ckpt, ev, setup, run / "eval", log)
        if ev.teacher_closed_loop:
            n = min(ev.teacher_closed_episodes or setup.num_episodes, setup.num_episodes)
            closed = dataclasses.replace(setup, num_episodes=n)
            levels = tuple(ev.teacher_closed_levels) or None
            out["teacher_closed"] = eval_in_every_noise(
                "teacher_closed", ckpt, ev, closed, run / "eval", log, levels=levels, n_action_steps=1
            )
    return out


def eval_in_every_noise(
    name: str,
    ckpt: Path,
    ev: ml_collections.ConfigDict,
    setup: EvalSetup,
    out: Path,
    log,
    levels: tuple[float, ...] | None = None,
    **how: Any,
) -> list[dict]:
    """`_eval_stage` at the eval's levels of `ev.noise_kind` (or `levels`), then in each further env noise
    (kind, level) of `ev.extra_noise` (a figure's `bid_step` 1, say); `how` (the stage's `rule`, `sampler`
    and `n_action_steps`) is the same in each."""
    results = _eval_stage(name, ckpt, ev, setup, out, log, levels=levels, **how)
    for kind, level in ev.get("extra_noise", ()) or ():
        other = ml_collections.ConfigDict(ev.to_dict())
        other.noise_kind = str(kind)
        results += _eval_stage(name, ckpt, other, setup, out, log, levels=(float(level),), **how)
    return results


def run_pipeline(
    config: ml_collections.ConfigDict,
    log=print,
    companions: Callable[[], list[tuple[ml_collections.ConfigDict, Path, Path]]] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Runs every stage of `config` in `config.run_dir` and writes report.json, report.md and report.png.

    Before any work: the whole config is validated (`check_pipeline_config`), the run folder is locked
    against a second pipeline (`io.lock.FolderLock`), and every stage's refusal check runs on the records
    the stages would write (`preflight.check_before_writes`), so a refused re-run changes nothing.
    `companions` (called once the rollouts exist) gives further (student config, store, workdir) jobs,
    a figure's other students, say, that train with the run's student as one vmapped step where they
    can (`stages.train_stages`); each ends as it would alone, to float rounding. `overrides`, the
    command line's `--config.*` values, are recorded in the report beside the deviations."""
    check_pipeline_config(config)  # before any stage, so a typo does not surface after 25 minutes
    run = Path(config.run_dir)
    with FolderLock(run, "pipeline", log=log):
        check_orphaned_stages(config, run)
        check_before_writes(config)
        return _run_stages(config, run, log, companions, overrides)


def _run_stages(
    config: ml_collections.ConfigDict,
    run: Path,
    log,
    companions: Callable[[], list[tuple]] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    clock = StageClock()  # the evaluation stage's time counts the teacher's evaluation and the student's
    previous = previous_report(run)  # earlier invocations' stage times, read before this one writes

    with clock("demos"):
        demos = collect_expert_demos(config.demos, run / "demos", task=config.task)
    log(f"demos: {demos['num_episodes']} episodes, success {demos['success_rate']:.2f}")

    with clock("teacher"):
        if config.teacher.get("checkpoint", ""):
            log(f"teacher: using the checkpoint {teacher_checkpoint(config)} (e.g. one made by `import_dp`)")
        else:
            _train_stage(config.teacher, run / "demos" / "demos.zarr", run / "teacher", log)

    # the teacher is evaluated as soon as it is trained: a run cut off later (or stopped on purpose after a
    # weak teacher) still has its test scores in run/eval
    setup = eval_setup(config, config.eval)
    evals = _evaluations(config, setup, run, clock, log)

    with clock("collect"):
        rollouts = collect_stage(config, config.collect, run / "rollouts")
    log(f"teacher rollouts: {rollouts['num_episodes']} episodes, score {rollouts['mean_score']:.3f}")

    with clock("student"):
        link_student_inputs(config.student, config)
        own = (config.student, run / "rollouts" / "rollouts.zarr", run / "student")
        if companions is None:
            _train_stage(*own, log)
        else:
            train_stages([own, *companions()], multi_model=True, max_models=8, log=log)

    report: dict[str, Any] = {
        "config": json.loads(config.to_json_best_effort()),
        "deviations": check_deviations(config.get("deviations", ()), config),
        **({"overrides": {k: repr(v) for k, v in overrides.items()}} if overrides else {}),
        "demos": demos,
        "rollouts": rollouts,
    }
    student_ckpt, sev = run / "student" / "ckpt", config.student.eval
    rule, sampler = DecisionRule.from_config(sev.rule), Sampler.from_config(sev.sampler)
    with clock("eval"):
        evals["student"] = eval_in_every_noise(
            "student", student_ckpt, config.eval, setup, run / "eval", log, rule=rule, sampler=sampler
        )
    report["eval"] = evals
    write_report(report, clock, run, config, previous)  # written now so a job cut short still leaves it
    # Few-step inference of the same student (the paper's k axis): DDIM with k steps, static env.
    for k in config.eval.student_ddim_steps:
        with clock("eval"):
            report["eval"][f"student_ddim{k}"] = _eval_stage(
                f"student_ddim{k}", student_ckpt, config.eval, setup, run / "eval", log,
                rule, Sampler("ddim", int(k)), levels=(0.0,),
            )  # fmt: skip
        write_report(report, clock, run, config, previous)
    return report
