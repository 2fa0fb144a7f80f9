"""`train_and_evaluate_many`: K runs of one shape as one vmapped train state, each run's files as its own."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from tqdm.auto import tqdm

from s2l_jax.io import write_json_atomic
from s2l_jax.io.lock import FolderLock
from s2l_jax.io.records import config_changes, without
from s2l_jax.parallel import mesh_from_config
from s2l_jax.train.loop import (
    PreparedRun,
    Validator,
    check_patience,
    open_run_writers,
    prepare_run,
    record_call,
    run_summary,
    stopped_early,
    validation_due,
)
from s2l_jax.train.multi import (
    make_multi_train_steps,
    model_slice,
    models_subset,
    stack_states,
    with_context_noise,
)
from s2l_jax.train.state import schedule_ratio

# Config fields in which the runs of one vmapped step may differ: the seed (init and batch keys), the
# context-noise σ (a traced per-model value), the data (per-model windows of one shape), the length (each
# model on its own schedule), and what the step does not read (validation and evaluation settings, paths,
# metric writers).
PER_MODEL_FIELDS = (
    "train.seed", "policy.context_noise", "data", "train.num_steps", "train.num_epochs", "eval",
    "run_dir", "train.writers",
)  # fmt: skip


def program_config(config: ml_collections.ConfigDict) -> str:
    """`config` without its PER_MODEL_FIELDS, as canonical JSON: runs whose strings are equal may share
    one vmapped step, as far as their configs tell (the data they load must agree too, see
    `train_and_evaluate_many`)."""
    return json.dumps(without(json.loads(config.to_json_best_effort()), PER_MODEL_FIELDS), sort_keys=True)


def why_not_one_step(configs: Sequence[ml_collections.ConfigDict]) -> str:
    """Why the runs of `configs` cannot train as one vmapped step ("" when they can): config fields other
    than PER_MODEL_FIELDS that differ, data parallelism (`mesh`), or a job of several processes."""
    if jax.process_count() > 1:
        return f"a job of {jax.process_count()} processes"
    if any(mesh_from_config(c) is not None for c in configs):
        return "data parallelism (mesh.enabled)"
    first = json.loads(program_config(configs[0]))
    changed: list[str] = []
    for c in configs[1:]:
        changed += [f for f in config_changes(first, json.loads(program_config(c))) if f not in changed]
    return f"{', '.join(changed)} differ" if changed else ""


def train_and_evaluate_many(
    configs: Sequence[ml_collections.ConfigDict],
    workdirs: Sequence[str | Path],
    validators: Sequence[Validator | None] | None = None,
    stop_at: int | None = None,
    log=print,
) -> list[dict[str, Any]]:
    """`train_and_evaluate(configs[k], workdirs[k], stop_at, validators[k])` for every k, the runs that
    load windows of one shape taking one vmapped step together (`multi.make_multi_train_steps`); the
    rest, in groups of their own, one group after another. Runs of different lengths (e.g. epochs over
    datasets of different sizes) share the step, each on its own learning-rate schedule
    (`state.schedule_ratio`), and each is frozen at its end while the longer ones go on.

    Each run keeps its own files as `train_and_evaluate` writes them: the recipe, latest and best
    checkpoints in `workdirs[k]/ckpt`, the metrics and `train_summary.json` (with `models_in_step`, the
    size of its group), its own validation and best-by-validation choice. A run resumes from its own
    latest checkpoint; runs at different steps train together, each frozen once at its end. Each model
    ends where its run alone would, to float rounding of the vmapped kernels (bit for bit in a group of
    one). Configs may differ only in PER_MODEL_FIELDS (`why_not_one_step`), else ValueError.
    """
    workdirs = [Path(w) for w in workdirs]
    validators = list(validators) if validators is not None else [None] * len(configs)
    if not len(configs) == len(workdirs) == len(validators):
        raise ValueError(f"{len(configs)} configs, {len(workdirs)} workdirs, {len(validators)} validators")
    for c, v in zip(configs, validators):
        check_patience(c, v)
    why = why_not_one_step(configs)
    if why:
        raise ValueError(f"these runs cannot train as one vmapped step: {why}")
    with contextlib.ExitStack() as locks:
        for w in workdirs:
            locks.enter_context(FolderLock(w, "train"))
        runs = [prepare_run(c, w) for c, w in zip(configs, workdirs)]
        groups: dict[str, list[int]] = {}
        for k, run in enumerate(runs):
            groups.setdefault(_step_shape(run), []).append(k)
        summaries: dict[int, dict[str, Any]] = {}
        for members in groups.values():
            if len(members) < len(runs):
                log(
                    f"training {len(members)} of {len(runs)} runs together (the others train on windows "
                    "of other shapes)"
                )
            group = [runs[k] for k in members]
            done = _train_group(group, [validators[k] for k in members], stop_at)
            summaries.update(zip(members, done))
    return [summaries[k] for k in range(len(runs))]


def _step_shape(run: PreparedRun) -> str:
    """What the vmapped step fixes for every model in it, beyond the config: the policy's spec (σ aside),
    the train state's and the windows' shapes and dtypes."""
    spec = dataclasses.replace(run.policy.spec, context_noise=0.0)
    state = jax.tree.map(lambda x: (x.shape, str(x.dtype)), run.state)
    windows = {k: (v.shape[1:], str(v.dtype)) for k, v in run.data_np.items()}
    return repr((spec, jax.tree.structure(state), jax.tree.leaves(state), windows))


def _stack_data(
    datasets: Sequence[dict[str, np.ndarray]],
) -> tuple[dict[str, jax.Array], bool, list[int] | None]:
    """(data, shared, num_rows_K) for `make_multi_train_steps`: one copy where every model has the same
    windows, else each model's stacked, zero-padded to the most rows (never sampled: num_rows_K)."""
    first = datasets[0]
    same = lambda d: d.keys() == first.keys() and all(np.array_equal(d[n], first[n]) for n in first)
    if all(same(d) for d in datasets[1:]):
        return {n: jnp.asarray(v) for n, v in first.items()}, True, None
    rows_K = [len(next(iter(d.values()))) for d in datasets]
    rows = max(rows_K)
    pad = lambda v: np.concatenate([v, np.zeros((rows - len(v), *v.shape[1:]), v.dtype)])
    stacked = {n: jnp.asarray(np.stack([pad(d[n]) for d in datasets])) for n in first}
    return stacked, False, None if len(set(rows_K)) == 1 else rows_K


def _train_group(
    runs: Sequence[PreparedRun], validators: Sequence[Validator | None], stop_at: int | None
) -> list[dict[str, Any]]:
    first = runs[0]
    tcfg = first.config.train
    loss, per_model = first.policy.loss, {}
    sigma_K = [float(r.policy.spec.context_noise) for r in runs]
    if first.policy.spec.context and len(set(sigma_K)) > 1:  # (without context, σ is never read)
        loss, per_model = (
            with_context_noise(first.policy),
            {"context_noise": jnp.asarray(sigma_K, jnp.float32)},
        )
    data, shared, num_rows_K = _stack_data([r.data_np for r in runs])
    longest = max(runs, key=lambda r: r.num_steps)
    lengths: dict[str, Any] = {}  # runs of one length: `tx` alone sets their schedule
    if len({r.num_steps for r in runs}) > 1:
        ratio = functools.partial(schedule_ratio, tcfg, longest.num_steps)
        lengths = {"num_steps_K": [r.num_steps for r in runs], "lr_ratio": ratio}
    train_steps = make_multi_train_steps(
        loss, longest.tx, data, tcfg.batch_size, tcfg.steps_per_call, shared_data=shared,
        num_rows_K=num_rows_K, per_model=per_model, ema_power=tcfg.ema_power, ema_max=tcfg.ema_max,
        update_mask=first.update_mask, **lengths,
    )  # fmt: skip
    state_K = stack_states([r.state for r in runs])
    keys_K = jnp.stack([r.key_train for r in runs])
    start_K = np.array([int(r.state.step) for r in runs])
    end_K = np.array([r.num_steps if stop_at is None else min(stop_at, r.num_steps) for r in runs])
    end_K = np.where([stopped_early(r, int(s)) for r, s in zip(runs, start_K)], start_K, end_K)
    steps_K = start_K.copy()
    t0 = time.time()
    bar = tqdm(
        total=sum(r.num_steps for r in runs),
        initial=int(start_K.sum()),
        desc=f"train {len(runs)}",
        unit="step",
    )
    with contextlib.ExitStack() as stack:
        writers = [stack.enter_context(open_run_writers(r, int(s))) for r, s in zip(runs, start_K)]
        while (steps_K < end_K).any():
            active_K = steps_K < end_K
            state_K, metrics_K = train_steps(state_K, keys_K, jnp.asarray(active_K))
            steps_K = np.asarray(jax.device_get(state_K.step))
            metrics_K = jax.device_get(metrics_K)
            validated = _validate_together(runs, validators, state_K, steps_K, active_K)
            for k in np.flatnonzero(active_K):
                # the state is taken out only for a validation or a checkpoint: a copy of the model
                state_at = functools.partial(model_slice, state_K, int(k))
                metrics = jax.tree.map(lambda m_K, k=k: m_K[k], metrics_K)
                validate = validators[k]
                if k in validated:  # already run, with the models that validate alike
                    validate = functools.partial(_validated, validated[k])
                record_call(
                    runs[k], int(steps_K[k]), state_at, metrics, int(end_K[k]), validate,
                    writers[k], time.time() - t0,
                )  # fmt: skip
                if stopped_early(runs[k], int(steps_K[k])):  # frozen from here, the others go on
                    end_K[k] = steps_K[k]
            bar.update(int(active_K.sum()) * tcfg.steps_per_call)
    bar.close()
    seconds = time.time() - t0
    summaries = []
    for k, run in enumerate(runs):
        summary = {
            **run_summary(run, model_slice(state_K, k), int(start_K[k]), seconds),
            "models_in_step": len(runs),
        }
        write_json_atomic(run.workdir / "train_summary.json", summary)
        summaries.append(summary)
    return summaries


def _validated(result: dict[str, Any], policy, params, key) -> dict[str, Any]:
    """A validator that returns the result of a validation run with other models (`_validate_together`)."""
    return result


def _validate_together(
    runs: Sequence[PreparedRun],
    validators: Sequence[Validator | None],
    state_K: Any,
    steps_K: np.ndarray,
    active_K: np.ndarray,
) -> dict[int, dict[str, Any]]:
    """The validations due after this call (`validation_due`) of the models whose validators are equal
    and can validate several models at once (a `many(policies, params_K, keys_K)` method, as
    `pipeline.validation.ClosedLoopValidator` has), each such set as one unroll; {model: result}. Each
    model keeps the key it validates with alone. The others validate one by one in `record_call`."""
    together: dict[Any, list[int]] = {}
    for k in np.flatnonzero(active_K):
        v = validators[k]
        if v is not None and hasattr(v, "many") and validation_due(runs[k], int(steps_K[k])):
            together.setdefault(v, []).append(int(k))
    out: dict[int, dict[str, Any]] = {}
    for v, ks in together.items():
        if len(ks) < 2:
            continue
        keys = jnp.stack([jax.random.fold_in(runs[k].key_val, int(steps_K[k])) for k in ks])
        params = models_subset(state_K.ema_params, ks)
        out.update(zip(ks, v.many([runs[k].policy for k in ks], params, keys)))
    return out
