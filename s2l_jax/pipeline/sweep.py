"""Student ablations over a pipeline's teacher rollouts (the paper's Fig. 2a / 3a / 3b axes).

Each value of one student config field (e.g. ``policy.context_noise`` for Fig. 3a, ``policy.context`` for
Fig. 2a's c axis, ``policy.context_mode`` to compare FiLM with the prefix option) trains a fresh student on
the run's cached ``rollouts.zarr`` and evaluates it at every env-noise level of ``config.eval``. A field of
the collection instead (``collect.mode_coef`` for Fig. 3b) first collects the pipeline teacher's rollouts
with that value (a value equal to the run's own reuses its rollouts), then trains and evaluates the same
student on them. Runs are cached per value, so an interrupted sweep resumes; results go to ``sweep.json``,
``sweep.png`` (score against env noise, one line per value) and ``sweep_values.png`` (score against the
swept value, one line per env-noise level, with the rollouts' own score for a collection field).
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import shutil
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np

from s2l_jax.data.replay_store import load_replay
from s2l_jax.distill.collect import rollout_summary
from s2l_jax.eval.metrics import paired_gap, paired_gaps
from s2l_jax.eval.plots import plot_noise_curve, plot_score_curves
from s2l_jax.io import write_json_atomic
from s2l_jax.io.lock import FolderLock
from s2l_jax.pipeline.checkpoint_eval import eval_setup
from s2l_jax.pipeline.main_job import check_pipeline_config
from s2l_jax.pipeline.results_table import sweep_table
from s2l_jax.pipeline.stages import (
    _eval_stage,
    collect_stage,
    collection_changes,
    eval_seed_start,
    link_student_inputs,
    same_collection_source,
    train_stages,
)
from s2l_jax.pipeline.sweep_fields import collection_field, field_parent
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.policies.unroll import CONTEXT_SOURCES


def _set_field(cfg: ml_collections.ConfigDict, dotted: str, value: Any) -> None:
    node, leaf = field_parent(cfg, dotted)
    with node.unlocked():
        node[leaf] = type(node[leaf])(value) if node[leaf] is not None else value


def apply_sweep_value(cfg: ml_collections.ConfigDict, field: str, value: Any) -> None:
    """Sets every dotted path of `field` ("a.b" or "a.b+c.d") in `cfg` to `value`."""
    for dotted in field.split("+"):
        _set_field(cfg, dotted, value)


def _slug(value: Any) -> str:
    return re.sub(r"[^A-Za-z0-9.\-]+", "_", str(value))


def _extends(base: ml_collections.ConfigDict, other: ml_collections.ConfigDict) -> bool:
    """Whether collection `other` differs from `base` only by asking for more episodes, and `base`'s end
    on a whole batch (num_episodes a multiple of num_envs), so that `base`'s store is how `other`'s begins.
    Where the sampling ran (`mesh`, absent from older records) does not count."""
    a, b = base.to_dict(), other.to_dict()
    rest = lambda d: {k: v for k, v in d.items() if k not in ("num_episodes", "mesh")}
    return (
        rest(a) == rest(b)
        and b["num_episodes"] >= a["num_episodes"]
        and a["num_episodes"] % a["num_envs"] == 0
    )


def _holds_seeds(store: Path, collect: ml_collections.ConfigDict) -> bool:
    """Whether `store` exists and holds exactly the seeds seed_start .. seed_start + num_episodes − 1."""
    if not store.exists():
        return False
    seeds = {int(x) for x in load_replay(store, keys=()).meta_values("seed")}
    return seeds == set(range(collect.seed_start, collect.seed_start + collect.num_episodes))


def _is_run_collection(config: ml_collections.ConfigDict, store: Path) -> bool:
    """Whether the run's `store` is `config.collect`'s collection, complete: it holds exactly its seeds,
    its recorded inputs are this config's (`same_collection_source`: env backend, teacher), and the
    settings the run recorded in report.json (where it wrote one) are `config.collect`."""
    c = config.collect
    if not _holds_seeds(store, c) or not same_collection_source(store.parent, config, c):
        return False
    report = store.parent.parent / "report.json"
    return not report.exists() or json.loads(report.read_text())["config"]["collect"] == c.to_dict()


def _run_is_base(config: ml_collections.ConfigDict) -> bool:
    """Whether a collection sweep of `config` may start from the run's own rollouts (`_is_run_collection`);
    False for a student field's sweep, which collects nothing."""
    own = Path(config.run_dir) / "rollouts" / "rollouts.zarr"
    return collection_field(config.sweep.field) is not None and _is_run_collection(config, own)


COLLECT_RECORD = "collect.json"  # a sweep value's collection settings, written once its store is complete


def _base_store(
    config: ml_collections.ConfigDict, collect: ml_collections.ConfigDict, out: Path, run_is_base: bool
) -> Path | None:
    """The folder of the largest complete collection that `collect` extends (`_extends`): the run's own
    (where `run_is_base`) or another value's of this sweep (its settings recorded in COLLECT_RECORD and
    its store holding exactly their seeds and recording no other env or teacher,
    `same_collection_source`); None when there is none."""
    found: list[tuple[int, str]] = []
    if run_is_base and _extends(config.collect, collect):
        found.append((config.collect.num_episodes, str(Path(config.run_dir) / "rollouts")))
    for record in sorted(out.glob(f"*/rollouts/{COLLECT_RECORD}")):
        c = ml_collections.ConfigDict(json.loads(record.read_text()))
        if (
            _extends(c, collect)
            and _holds_seeds(record.parent / "rollouts.zarr", c)
            and same_collection_source(record.parent, config, c)
        ):
            found.append((c.num_episodes, str(record.parent)))
    return Path(max(found)[1]) if found else None


def _summary_of(store: Path) -> dict[str, Any]:
    path = store.parent / "summary.json"
    return json.loads(path.read_text()) if path.exists() else rollout_summary(store)


def _copy_atomic(src: Path, dest: Path) -> None:
    """Copies the folder `src` to `dest` through a temporary sibling, so `dest` exists only when whole."""
    tmp = dest.with_name(dest.name + ".copying")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp)
    os.replace(tmp, dest)


def _rollouts_for(
    config: ml_collections.ConfigDict, field: str, value: Any, workdir: Path, run_is_base: bool, log
):
    """(store, collection summary) the student of one sweep value trains on.

    A student field trains on the run's own rollouts. A collection field reuses them where the value
    leaves the run's collection unchanged (and the run's store is that collection, complete); otherwise
    it collects into `workdir/rollouts`, starting from a copy of the largest complete store (the run's, or
    another value's of this sweep, `_base_store`) whose collection the value only extends by more episodes
    (each batch's key is folded from its first seed, so the copy is how a fresh collection would begin).
    `run_is_base`: `_is_run_collection` of the run's store.
    """
    run = Path(config.run_dir)
    own = run / "rollouts" / "rollouts.zarr"
    inner = collection_field(field)
    if inner is None:
        if not own.exists():
            raise FileNotFoundError(
                f"no teacher rollouts at {own}: run the pipeline with the same --out first "
                f"(python -m experiments pipeline --config ... --out {run})"
            )
        changed = collection_changes(own.parent, config, config.collect)
        if changed:
            raise ValueError(
                f"{own} was collected with other settings than this sweep's base config "
                f"({', '.join(changed[:4])} differ): pass the variant and overrides the run was made with "
                "(e.g. pusht_sweep.py:seed,smoke for a :smoke run)"
            )
        return own, _summary_of(own)
    collect = ml_collections.ConfigDict(config.collect.to_dict())
    apply_sweep_value(collect, inner, value)
    if collect.to_dict() == config.collect.to_dict() and run_is_base:
        return own, _summary_of(own)
    dest = workdir / "rollouts"
    base = None if dest.exists() else _base_store(config, collect, workdir.parent, run_is_base)
    if base is not None:
        log(f"sweep {field}={value}: starting from a copy of the rollouts in {base}")
        _copy_atomic(base, dest)
    log(f"sweep {field}={value}: teacher rollouts in {dest} (collecting those not stored yet)")
    summary = collect_stage(config, collect, dest)
    write_json_atomic(dest / COLLECT_RECORD, collect.to_dict())
    return dest / "rollouts.zarr", summary


def derived_student(
    config: ml_collections.ConfigDict, inner: str | None, value: Any
) -> ml_collections.ConfigDict:
    """The run's student config with collection field `inner` (None: none) set to `value`: student
    fields that the config derives from the collection (FieldReferences, e.g. ``data.stall_tail_steps``
    from ``collect.stall_patience``) follow it, as they do for a command-line override."""
    full = copy.deepcopy(config)
    if inner is not None:
        apply_sweep_value(full.collect, inner, value)
    return full.student


def training_seeds(config: ml_collections.ConfigDict) -> tuple[int, ...]:
    """``sweep.seeds``: the student training seeds each value trains with (() = the student's own
    ``train.seed`` only), refused for the seed sweep itself and where a seed repeats."""
    seeds = tuple(int(s) for s in config.sweep.get("seeds", ()))
    if seeds and "train.seed" in config.sweep.field.split("+"):
        raise ValueError("sweep.seeds with the seed sweep (sweep.field train.seed): set sweep.grid instead")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"sweep.seeds repeats a seed: {seeds}")
    return seeds


def _run_evals(
    run: Path, ev: ml_collections.ConfigDict, name: str = "teacher", max_steps: int = 0
) -> list[dict[str, Any]]:
    """The run's evaluations of policy `name` ("teacher" open loop, "teacher_closed", "student") in the
    sweep's noise kind and on its seeds (``run/eval/<name>_*.json``, as the pipeline writes them, named by the eval
    config's kind at every level and by a seed_start other than the test seeds'), which each student is
    paired with by seed (each context source the run evaluated: a teacher's is "commanded"), on episodes
    cut at `max_steps` as the sweep's are (0: the task's whole episodes); [] where the run has none."""
    suffix = eval_seed_start(ev)[1]
    found = []
    for ctx in CONTEXT_SOURCES:
        for path in sorted((run / "eval").glob(f"{name}_{ev.noise_kind}*_{ctx}{suffix}.json")):
            r = json.loads(path.read_text())  # (its record names kind "none" at level 0)
            if "seeds" in r and int(r.get("max_steps", 0) or 0) == max_steps:
                found.append(r)
    return found


def minus_run_student(evals: list[dict[str, Any]], own: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each evaluation in `evals` minus the run's own student's (`own`) at the same env noise and context
    source, paired by seed (`paired_gap`): how far a swept value moves the student from the run's."""
    key = lambda r: (r["noise"]["kind"], r["noise"]["level"], r.get("context_source", "-"))
    by_key = {key(r): r for r in own if "seeds" in r}
    out = []
    for e in evals:
        base = by_key.get(key(e))
        gap = paired_gap(e, base) if base is not None and "seeds" in e else None
        if gap is not None:
            out.append(
                {"noise": e["noise"], "context_source": e.get("context_source", "-"), "gap": gap[0],
                 "gap_ci95": gap[1], "n": gap[2]}
            )  # fmt: skip
    return out


def seed_means(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per env-noise level and context source, the mean over training seeds of the students' mean score
    (and of their paired gaps to the teacher, where each has one), with each seed's number: `runs` holds
    one {"eval", "paired"} record per seed, all evaluated at the same levels."""
    key = lambda r: (r["noise"]["kind"], r["noise"]["level"], r.get("context_source", "-"))
    scores: dict[tuple, list[float]] = {}
    gaps: dict[tuple, list[float]] = {}
    closed: dict[tuple, list[float]] = {}
    noise = {}
    for r in runs:
        for e in r["eval"]:
            scores.setdefault(key(e), []).append(e["mean_score"])
            noise[key(e)] = e["noise"]
        for g in r.get("paired", []):
            into = closed if g.get("baseline") == "teacher_closed" else gaps
            into.setdefault(key(g), []).append(g["gap"])
    out = []
    for k, s in scores.items():
        m = {
            "noise": noise[k],
            "context_source": k[2],
            "mean_score": float(np.mean(s)),
            "seed_scores": s,
        }
        if len(gaps.get(k, ())) == len(s):
            m["gap"], m["seed_gaps"] = float(np.mean(gaps[k])), gaps[k]
        if len(closed.get(k, ())) == len(s):
            m["gap_closed"], m["seed_gaps_closed"] = float(np.mean(closed[k])), closed[k]
        out.append(m)
    return out


def _sweep_students(config: ml_collections.ConfigDict, out: Path, run_is_base: bool, log) -> list[tuple]:
    """(value, rollouts summary, [(seed, folder, student config, store)]) per value of the sweep in
    `config` (its rollouts collected first where the field is the collection's)."""
    field, inner, seeds = config.sweep.field, collection_field(config.sweep.field), training_seeds(config)
    students = []
    for value in tuple(config.sweep.grid):
        workdir = out / _slug(value)
        store, rollouts = _rollouts_for(config, field, value, workdir, run_is_base, log)
        cfg = derived_student(config, inner, value)
        if inner is None:
            apply_sweep_value(cfg, field, value)
        link_student_inputs(cfg, config)
        if config.sweep.get("num_steps", 0):
            n = int(config.sweep.num_steps)
            t = cfg.train
            t.num_steps, t.steps_per_call = n, math.gcd(n, t.steps_per_call)
            t.eval_every = t.eval_every if n % t.eval_every == 0 else n
            t.ckpt_every = t.ckpt_every if n % t.ckpt_every == 0 else n
        own_seed = int(cfg.train.seed)
        jobs = []
        for seed in seeds or (own_seed,):
            # the student's own seed trains in the value's folder (where a sweep without seeds put it)
            wd = workdir if seed == own_seed else workdir / f"seed{seed}"
            cfg_s = copy.deepcopy(cfg)
            cfg_s.train.seed = seed
            log(f"sweep {field}={value}" + (f", seed {seed}" if seeds else "") + f": training in {wd}")
            jobs.append((seed, wd, cfg_s, store))
        students.append((value, rollouts, jobs))
    return students


def sweep_training_jobs(config: ml_collections.ConfigDict, log=print) -> list[tuple]:
    """The (student config, store, workdir) of every student `run_student_sweep(config)` trains, built as
    it builds them, so a pipeline can train its own student in one vmapped step with them and the sweep
    then finds them cached. A collection field's rollouts are collected here first, as the sweep would
    collect them: called once the run's own rollouts exist, every collection is done while the teacher's
    weights are still needed by the run, before any student trains."""
    run = Path(config.run_dir)
    out = run / f"sweep_{_slug(config.sweep.field)}"
    if collection_field(config.sweep.field) is None:
        students = _sweep_students(config, out, False, log)
    else:
        with FolderLock(out, "sweep", log=log):  # as run_student_sweep collects: one at a time
            students = _sweep_students(config, out, _run_is_base(config), log)
    return [(cfg_s, store, wd / "student") for _, _, jobs in students for _, wd, cfg_s, store in jobs]


def run_student_sweep(config: ml_collections.ConfigDict, log=print) -> dict[str, Any]:
    """Trains and evaluates one student per value of ``config.sweep.field``.

    ``config`` is a pipeline config (``experiments/configs/pusht_s2l.py``) plus ``sweep.field`` (a dotted
    path inside ``config.student``, or several joined by "+" that all take the value, e.g.
    ``diffusion.num_train_steps+diffusion.num_inference_steps``; or ``collect.<field>`` for a field of the
    teacher's collection, whose values each get their own rollouts), ``sweep.grid`` and optionally
    ``sweep.num_steps`` (student training steps; 0 keeps the student's own). Students are evaluated on
    the env backend of ``config.env``, as the pipeline's are. Student fields the config derives from the
    collection (``data.stall_tail_steps`` from ``collect.stall_patience``) follow a collection value
    (`derived_student`). ``sweep.seeds`` (optional) trains each value with every seed listed (the
    student's own in the value's folder, another in ``value/seed<S>``) and reports the mean over them;
    each student is paired by episode seed with the run's teacher evaluations and with the run's own
    student's (``minus_run_student``) at the same env noise, where the run folder holds them on the same
    seeds (``run/eval``); ``eval.seed_start`` > 0 evaluates on those
    seeds (e.g. the validation seeds) and writes ``sweep_from<seed_start>.*`` beside the test seeds' files.
    Every value's rollouts come first, then the students train, then they are evaluated: with
    ``sweep.multi_model`` (default True) those that differ only in seed, σ or data train as one vmapped
    step, ``sweep.max_models`` (default 8) at a time, the others one after another (`stages.train_stages`).
    """
    check_pipeline_config(config)
    run = Path(config.run_dir)
    field, values = config.sweep.field, tuple(config.sweep.grid)
    if not values:
        raise ValueError("sweep.grid is empty")
    inner = collection_field(field)
    run_is_base = _run_is_base(config)
    out = run / f"sweep_{_slug(field)}"
    with FolderLock(out, "sweep", log=log):  # one sweep of a field at a time
        results: dict[str, Any] = {"field": field, "values": list(values), "runs": {}}
        curves = {}
        seeds = training_seeds(config)
        setup = eval_setup(config, config.eval)
        cut = setup.max_steps
        teachers = {name: _run_evals(run, config.eval, name, cut) for name in ("teacher", "teacher_closed")}
        own_student = _run_evals(run, config.eval, "student", cut)
        students = _sweep_students(config, out, run_is_base, log)
        trained = train_stages(
            [(cfg_s, store, wd / "student") for _, _, jobs in students for _, wd, cfg_s, store in jobs],
            bool(config.sweep.get("multi_model", True)),
            int(config.sweep.get("max_models", 8)),
            log,
        )
        summaries = iter(trained)
        for value, rollouts, jobs in students:
            by_seed = {}
            for seed, wd, cfg_s, _ in jobs:
                summary = next(summaries)
                rule, sampler = (
                    DecisionRule.from_config(cfg_s.eval.rule),
                    Sampler.from_config(cfg_s.eval.sampler),
                )
                evals = _eval_stage(
                    "student", wd / "student" / "ckpt", config.eval, setup, wd / "eval", log, rule, sampler
                )
                paired = paired_gaps({"eval": {**teachers, "student": evals}})
                by_seed[seed] = {
                    "seed": seed,
                    "train": summary,
                    "eval": evals,
                    "paired": paired,
                    "minus_run_student": minus_run_student(evals, own_student),
                }
            entry = dict(next(iter(by_seed.values())))
            if seeds:
                entry["seeds"] = {str(s): r for s, r in by_seed.items()}
                entry["seed_mean"] = seed_means(list(by_seed.values()))
            if inner is not None:
                entry["rollouts"] = rollouts
            results["runs"][str(value)] = entry
            curve = entry["seed_mean"] if seeds else entry["eval"]
            curves[f"{field.split('+')[0].split('.')[-1]}={value}"] = [
                r for r in curve if r.get("context_source", "commanded") == "commanded"
            ]
        # a sweep evaluated on other seeds than the test seeds (eval.seed_start) writes files of its own
        start, suffix = eval_seed_start(config.eval)
        name = f"sweep{suffix}"
        results["seed_start"] = start
        write_json_atomic(out / f"{name}.json", results)
        title = f"{config.task} student sweep over {field}" + (f", seeds from {start}" if start else "")
        plot_noise_curve(curves, out / f"{name}.png", title=title)
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            plot_value_curve(results, out / f"{name}_values.png", title=title)
        rows = sweep_table(results)
        results["table"] = "\n".join(rows)
        (out / f"{name}.md").write_text(results["table"] + "\n")
        log(f"wrote {out / f'{name}.json'} and {out / f'{name}.png'}")
        return results


def plot_value_curve(results: dict[str, Any], path: Path, title: str = "") -> Path:
    """The students' mean score (± 95% CI, or the seed range of a mean over seeds; commanded context)
    against the swept value, one line per env-noise level, plus the teacher rollouts' mean score where
    each value collected its own."""
    points = [(float(v), results["runs"][str(v)]) for v in results["values"]]
    curves: dict[str, list[dict[str, Any]]] = {}
    for x, r in points:
        for e in r.get("seed_mean", r["eval"]):  # the mean over training seeds where there are several
            if e.get("context_source", "commanded") == "commanded":
                seeds = f", mean of {len(e['seed_scores'])} seeds (bars: range)" if "seed_scores" in e else ""
                curves.setdefault(f"student, env noise {e['noise']['level']:g}{seeds}", []).append(
                    {**e, "x": x}
                )
    if all("rollouts" in r for _, r in points):
        curves["teacher rollouts"] = [{"mean_score": r["rollouts"]["mean_score"], "x": x} for x, r in points]
    return plot_score_curves(curves, path, title, results["field"], lambda p: p["x"])
