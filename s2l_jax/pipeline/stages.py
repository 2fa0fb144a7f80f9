"""The main job's cached stages: training, evaluation and collection, each checked against its inputs."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import ml_collections

from s2l_jax.distill.collect import collect_teacher_rollouts, finished_summary, missing_seeds
from s2l_jax.envs import NoiseConfig
from s2l_jax.eval.metrics import format_mean_ci
from s2l_jax.eval.run import EvalSetup, evaluate_policy
from s2l_jax.io import write_json_atomic
from s2l_jax.pipeline.checkpoint_eval import env_workers, with_policy_fields, write_eval_metrics
from s2l_jax.pipeline.lineage import check_inputs, config_changes, read_inputs, warn_fewer, without
from s2l_jax.pipeline.validation import make_validator
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.train.checkpoint import POLICY_FILE, RERUN_FREE, load_policy, policy_from_recipe, restore_policy
from s2l_jax.train.loop import train_and_evaluate
from s2l_jax.train.multi_loop import program_config, train_and_evaluate_many, why_not_one_step


def _stage_done(path: Path) -> dict[str, Any] | None:
    if path.exists():
        out = json.loads(path.read_text())
        if out.get("finished", True):
            return out
    return None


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


def _cached_training(
    cfg: ml_collections.ConfigDict, data_path: Path, workdir: Path, log
) -> dict[str, Any] | None:
    """Points `cfg` at the store at `data_path` and returns the summary of the finished run cached in
    `workdir` (None when there is none yet), refusing one made with other settings
    (`_check_cached_config`) or data (the inputs recorded beside the store and beside each of
    `data.extra_paths`)."""
    with cfg.unlocked():
        cfg.data.path = str(data_path)
    _check_cached_config(cfg, workdir)
    extra = [read_inputs(Path(p).parent) for p in cfg.data.get("extra_paths", ()) or ()]
    data = {"data": read_inputs(Path(data_path).parent), "extra_data": extra}
    check_inputs(workdir, data, "a policy trained on data")
    done = _stage_done(workdir / "train_summary.json")
    if done is not None and done.get("finished"):
        log(f"{workdir.name}: cached ({done['steps']} steps)")
        return done
    return None


def _train_stage(cfg: ml_collections.ConfigDict, data_path: Path, workdir: Path, log) -> dict[str, Any]:
    """Trains `cfg` on the store at `data_path` in `workdir`, unless a finished run is cached there
    (`_cached_training`)."""
    done = _cached_training(cfg, data_path, workdir, log)
    if done is not None:
        return done
    return train_and_evaluate(cfg, workdir, validate=make_validator(cfg))


def train_stages(
    jobs: list[tuple[ml_collections.ConfigDict, Path, Path]], multi_model: bool, max_models: int, log
) -> list[dict[str, Any]]:
    """The train summary of each (student config, data store, workdir) of `jobs`, each trained (or found
    cached) as `_train_stage` does: with `multi_model`, the students yet to train whose configs differ
    only in what one vmapped step keeps per model (`multi_loop.PER_MODEL_FIELDS`: seed, σ, data, length)
    train together, up to `max_models` at a time (`train_and_evaluate_many`), each into its own workdir
    and files as if alone; the others (other context lengths or horizons, say), and all without
    `multi_model`, train one after another (`train_and_evaluate`). Students on different stores (a
    collection sweep's: epochs over stores of different sizes) share a step, each on its own schedule."""
    summaries = [_cached_training(cfg, store, wd, log) for cfg, store, wd in jobs]
    groups: dict[str, list[int]] = {}
    for i, (cfg, _, _) in enumerate(jobs):
        if summaries[i] is None:
            groups.setdefault(program_config(cfg) if multi_model else str(i), []).append(i)
    chunks = [
        m[j : j + max(max_models, 1)] for m in groups.values() for j in range(0, len(m), max(max_models, 1))
    ]
    if multi_model and len(groups) > 1:
        why = why_not_one_step([jobs[m[0]][0] for m in groups.values()])
        log(f"sweep: {len(groups)} groups of students train one after another ({why})")
    for chunk in chunks:
        configs = [jobs[i][0] for i in chunk]
        why = why_not_one_step(configs) if len(chunk) > 1 else "one student"
        if why:
            if len(chunk) > 1:
                log(f"sweep: {len(chunk)} students train one after another ({why})")
            for i in chunk:  # (their caches were checked above, and their configs pointed at their data)
                cfg, _, wd = jobs[i]
                summaries[i] = train_and_evaluate(cfg, wd, validate=make_validator(cfg))
            continue
        log(f"sweep: {len(chunk)} students train as one vmapped step")
        validators = [make_validator(c) for c in configs]
        done = train_and_evaluate_many(configs, [jobs[i][2] for i in chunk], validators, log=log)
        for i, summary in zip(chunk, done):
            summaries[i] = summary
    return summaries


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
    if res["inputs"].get("max_steps", 0) != inputs.get("max_steps", 0):
        return "with another episode limit (eval.max_steps)"
    changed = config_changes(res["inputs"], inputs)
    return f"with other {', '.join(changed[:4])}" if changed else ""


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
    setup: EvalSetup,
    out: Path,
    log,
    rule: DecisionRule = DecisionRule(),
    sampler: Sampler = Sampler(),
    levels: tuple[float, ...] | None = None,
    n_action_steps: int = 0,
) -> list[dict]:
    """Evaluates one policy at each noise level (and both context sources for a student in noise).

    `rule` and `sampler` say how it decides; `levels` overrides ``ev.noise_levels``; `n_action_steps`
    (> 0) executes that many actions of each chunk (1: the closed-loop teacher). A cached result is
    reused only if it was sampled and picked the same way, of a policy with the same lineage
    (`checkpoint_lineage`), on as many episodes of the same env backend.
    """
    # the weights are restored only if some result is not cached: a run folder carried home without them
    # still reports (and resumes past) its evaluations
    policy, config = policy_from_recipe(ckpt)
    policy = with_policy_fields(policy, config, n_action_steps=n_action_steps)
    params = restored = None
    sampler_rec, selection = sampler.info(policy), rule.info()
    inputs = {
        "policy": checkpoint_lineage(ckpt),
        "num_episodes": setup.num_episodes,
        "env": {"backend": setup.backend, "physics": setup.physics},
        # the actions executed per decision, recorded whether overridden or the policy's own, so that an
        # open-loop result does not stand for a closed-loop one of the same name, nor the other way round
        "n_action_steps": int(policy.spec.n_action_steps),
    }
    # seed_start > 0: the episodes' seeds from there (e.g. the validation seeds, to choose settings on)
    # instead of the task's test seeds, recorded and named in the file (by the seeds `setup` runs)
    suffix = f"_from{setup.seed_start}" if setup.seed_start else ""
    if setup.seed_start:
        inputs["seed_start"] = setup.seed_start
    if setup.max_steps:  # episodes cut short (quick checks), recorded so they never stand for full ones
        inputs["max_steps"] = setup.max_steps
        log(f"{name}: episodes end after {setup.max_steps} steps (eval.max_steps), not the task's scores")
    results, fresh = [], []
    for level in ev.noise_levels if levels is None else levels:
        sources = ["commanded"]
        if policy.spec.context and level > 0:
            sources.append("executed")
        for source in sources:
            path = out / f"{name}_{ev.noise_kind}{level:g}_{source}{suffix}.json"
            res = json.loads(path.read_text()) if path.exists() else None
            stale = _stale_eval(res, sampler_rec, selection, inputs) if res is not None else None
            if stale:
                log(f"{path.name}: cached {stale}, evaluating again")
                res = None
            if res is None:
                if restored is None:  # restored: the train state evaluated, its step
                    _, params, _, restored = restore_policy(ckpt)
                noise = NoiseConfig(kind=ev.noise_kind if level else "none", level=float(level))
                t0 = time.time()
                res = evaluate_policy(policy, params, setup, noise, rule, sampler, context_source=source)
                res["sampler"], res["inputs"] = sampler_rec, inputs
                res["checkpoint"] = restored
                res["seconds"] = time.time() - t0
                write_json_atomic(path, res)
                fresh.append(res)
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
    # the evaluations made now (not the cached ones) go to the checkpoint's metric writers, if any
    if fresh:
        step = (restored or {}).get("step", 0)
        write_eval_metrics(config, out, fresh, step, f"eval/{name}/", run_name=f"{out.parent.name} {name}")
    return results


def env_backend(config: ml_collections.ConfigDict) -> tuple[str, str]:
    """(backend, physics) of a pipeline config's `env`: "pymunk" or "mjx", and the MJX twin's
    PhysicsParams overrides ("" = its defaults)."""
    env = config.get("env", {})
    return env.get("backend", "pymunk"), env.get("physics", "")


COLLECTION_GROWS = ("collect.num_episodes",)  # a store of teacher rollouts may grow by more episodes


def collection_inputs(
    config: ml_collections.ConfigDict,
    collect: ml_collections.ConfigDict,
    teacher: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """What teacher rollouts collected with `collect` by the pipeline `config` are made from (recorded by
    `collect_stage` in the store's folder): task, env backend, the collection's settings but where they
    ran (`num_envs`, `mesh`), and the teacher's `checkpoint_lineage` (`teacher`, if given: the lineage it
    will have once its stage has run)."""
    backend, physics = env_backend(config)
    return {
        "task": config.task,
        "env": {"backend": backend, "physics": physics},
        "collect": without(collect.to_dict(), ("num_envs", "mesh")),
        "teacher": teacher if teacher is not None else checkpoint_lineage(teacher_checkpoint(config)),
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
    fewer = check_inputs(out, collection_inputs(config, collect), "teacher rollouts", grow=COLLECTION_GROWS)
    warn_fewer(out, "teacher rollouts", fewer)
    if not len(missing_seeds(collect, out)):  # complete: the teacher's weights are not needed
        return finished_summary(out)
    policy, params, _ = load_policy(ckpt)
    if backend == "mjx":  # the whole collection as jitted scans on the MJX twin
        from s2l_jax.distill.collect_mjx import collect_teacher_rollouts_mjx
        from s2l_jax.envs.mjx_loop import twin

        return collect_teacher_rollouts_mjx(policy, params, collect, config.task, out, env=twin(physics))
    return collect_teacher_rollouts(policy, params, collect, config.task, out, env_workers(config))
