"""`train_and_evaluate(config, workdir)`: the outer training loop that owns all I/O (data, checkpoints, logs)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from tqdm.auto import tqdm

from s2l_jax.data.dataset_formats import normalizer_family
from s2l_jax.data.training_set import (
    build_training_set,
    chunk_training_set,
    fit_normalizers,
    relative_to_origin,
)
from s2l_jax.io import write_json_atomic
from s2l_jax.io.lock import FolderLock
from s2l_jax.io.writers import METRICS_FILE, Writers, open_writers
from s2l_jax.parallel import data_sharding, mesh_from_config, place_for_training, replicate
from s2l_jax.policies.diffusion_policy import DiffusionPolicy, make_policy
from s2l_jax.train.checkpoint import (
    POLICY_FILE,
    CheckpointStore,
    data_record,
    load_policy,
    resume_changes,
    save_policy_recipe,
)
from s2l_jax.train.data import drop_still_windows, load_demos
from s2l_jax.train.state import TrainState, init_train_state, make_optimizer, make_train_steps
from s2l_jax.train.warm_start import graft_params, new_rows_mask

# (policy, EMA params, key) -> {"mean_score", "success_rate", ...}: the closed-loop validation that picks the
# best checkpoint, supplied by the caller (the integration layer owns the envs)
Validator = Callable[[DiffusionPolicy, Any, jax.Array], dict[str, Any]]

# train.trainable: every parameter, or only what a warm start added (its grown rows; the rest stays frozen)
TRAINABLE = ("all", "new")


def train_schedule(tcfg: ml_collections.ConfigDict, num_windows: int) -> tuple[int, int, int]:
    """(num_steps, eval_every, ckpt_every) of a train config over `num_windows` training windows:
    `num_epochs` > 0 sets the steps to epochs × windows / batch; `eval_every` and `ckpt_every` 0 mean
    every ~10% of the steps; all rounded up to multiples of `steps_per_call`."""
    k = int(tcfg.steps_per_call)
    if k <= 0:
        raise ValueError(f"train.steps_per_call must be positive, got {k}")
    up = lambda n: -(-int(n) // k) * k
    steps = int(tcfg.num_steps)
    if tcfg.num_epochs > 0:
        steps = math.ceil(tcfg.num_epochs * num_windows / tcfg.batch_size)
    if steps <= 0:
        raise ValueError(f"train.num_steps (or num_epochs) must be positive, got {steps}")
    steps, tenth = up(steps), up(max(steps // 10, 1))
    return (
        steps,
        up(tcfg.eval_every) if tcfg.eval_every else tenth,
        up(tcfg.ckpt_every) if tcfg.ckpt_every else tenth,
    )


def _check_finite(metrics: dict[str, float], step: int, where: str = "") -> None:
    bad = {k: v for k, v in metrics.items() if not math.isfinite(v)}
    if bad:
        raise FloatingPointError(
            f"{where}non-finite training metrics at step {step}: {bad}. Lower train.lr, check the data for NaNs, "
            "or resume from the last checkpoint with a different seed."
        )


def _warm_start_source(
    config: ml_collections.ConfigDict, origin: tuple[int, ...]
) -> tuple[DiffusionPolicy, Any] | None:
    """The checkpoint named by ``config.init_from`` ("" = none): its policy (normalizers) and EMA params."""
    path = config.init_from
    if not path:
        return None
    policy, params, _ = load_policy(path)
    if tuple(policy.spec.action_origin) != origin:
        raise ValueError(
            f"init_from {path}: its actions are relative to obs {policy.spec.action_origin}, this policy's "
            f"to {origin}; a warm start needs the same action frame"
        )
    if policy.spec.n_obs_steps != config.policy.n_obs_steps:
        raise ValueError(
            f"init_from {path}: it sees {policy.spec.n_obs_steps} obs steps, this policy "
            f"{config.policy.n_obs_steps}; the FiLM condition would not line up"
        )
    return policy, params


def train_and_evaluate(
    config: ml_collections.ConfigDict,
    workdir: str | Path,
    stop_at: int | None = None,
    validate: Validator | None = None,
    new_run: bool = False,
) -> dict[str, Any]:
    """Trains the policy of `config` in `workdir`, resuming from `workdir/ckpt` if a run was interrupted.

    `stop_at` ends this call after that many total steps (as an interruption would), keeping checkpoints.
    `validate` scores the EMA params every `train.eval_every` steps; the best score's state is kept as
    the `best` checkpoint (without it, `best` is not written and evaluation reads `latest`).
    With `train.patience` > 0 (and `validate`) training stops early, `patience` validations after the best
    without a better score (`stopped_early`; the summary counts it as finished).
    A run saved in `workdir` with other settings or on other data (`checkpoint.resume_changes`) is
    refused, naming what differs; `new_run` instead moves it to `workdir/replaced/<its id>` and starts a
    new run (a new id) there. `workdir` is locked for the call (`io.lock.FolderLock`): a second run on it
    is refused, naming this one. Metrics go to `train.writers` (metrics.jsonl always; see io.writers);
    a resumed run drops the records of the steps it trains again.
    Returns a summary dict (also written to `workdir/train_summary.json`).
    """
    workdir = Path(workdir)
    if jax.process_index() != 0:  # the first process holds the lock for the job
        return _train(config, workdir, stop_at, validate, new_run)
    with FolderLock(workdir, "train"):
        return _train(config, workdir, stop_at, validate, new_run)


def _move_aside(workdir: Path) -> Path | None:
    """Moves the run saved in `workdir` (checkpoints, metrics, summary) to `workdir/replaced/<its id>`;
    returns that folder (None if nothing was there)."""
    names = ("ckpt", METRICS_FILE, "train_summary.json", "tensorboard", "wandb")
    present = [n for n in names if (workdir / n).exists()]
    if not present:
        return None
    try:
        old_id = json.loads((workdir / "ckpt" / POLICY_FILE).read_text()).get("id", "")
    except (OSError, json.JSONDecodeError, AttributeError):
        old_id = ""
    dest = workdir / "replaced" / (old_id or time.strftime("%Y%m%d-%H%M%S"))
    while dest.exists():
        dest = dest.with_name(dest.name + "_")
    dest.mkdir(parents=True)
    for n in present:
        os.replace(workdir / n, dest / n)
    return dest


@dataclasses.dataclass
class PreparedRun:
    """One model's training as `prepare_run` sets it up: the policy, its training windows (host arrays),
    schedule, optimizer, keys, checkpoint store and the train state to start from (restored if saved)."""

    config: ml_collections.ConfigDict
    workdir: Path
    policy: DiffusionPolicy
    data_np: dict[str, np.ndarray]
    num_still: int  # windows dropped by data.drop_still_px
    num_episodes: int
    num_steps: int
    eval_every: int
    ckpt_every: int
    tx: optax.GradientTransformation
    key_train: jax.Array
    key_val: jax.Array
    store: CheckpointStore
    run_id: str
    state: TrainState
    update_mask: Any
    grafted: dict[str, int]

    @property
    def num_windows(self) -> int:
        return int(next(iter(self.data_np.values())).shape[0])


def prepare_run(config: ml_collections.ConfigDict, workdir: Path, new_run: bool = False) -> PreparedRun:
    """Loads the data of `config`, builds its policy and training windows, checks (or with `new_run`
    moves aside) a run saved in `workdir`, writes the recipe and restores the latest train state."""
    workdir.mkdir(parents=True, exist_ok=True)
    tcfg = config.train
    trainable = tcfg.trainable
    if trainable not in TRAINABLE:
        raise ValueError(f"train.trainable={trainable!r}; valid: {TRAINABLE}")
    if trainable == "new" and not config.init_from:
        raise ValueError("train.trainable='new' trains only what a warm start adds; set init_from as well")
    obs, actions, ends = load_demos(config)
    abs_action = bool(config.data.abs_action)
    origin = tuple(config.policy.action_origin)
    warm = _warm_start_source(config, origin)
    if warm is not None:  # the warm-started net keeps the units its weights were trained in
        warm_policy, warm_params = warm
        obs_norm, action_norm = warm_policy.obs_norm, warm_policy.action_norm
    else:
        obs_norm, action_norm = fit_normalizers(obs, actions, normalizer_family(config), abs_action)
        if origin:  # the denoiser's actions are relative to an obs position: fit their normalizer on those
            p = config.policy
            windows = chunk_training_set(obs, actions, ends, p.n_obs_steps, p.horizon, p.n_action_steps)
            rel = relative_to_origin(windows, origin).reshape(-1, actions.shape[-1])
            _, action_norm = fit_normalizers(obs, rel, normalizer_family(config), abs_action)
    policy = make_policy(config, obs_norm, action_norm)
    data_np = build_training_set(obs, actions, ends, policy.spec, obs_norm, action_norm)
    data_np, num_still = drop_still_windows(data_np, obs, ends, config.data)

    num_windows = int(next(iter(data_np.values())).shape[0])
    num_steps, eval_every, ckpt_every = train_schedule(tcfg, num_windows)
    tx = make_optimizer(tcfg, num_steps)
    key = jax.random.key(tcfg.seed)
    key_init, key_train, key_val = jax.random.split(key, 3)
    # In a job of several processes every one trains (and calls orbax, which coordinates the checkpoint
    # writes); only the first writes the recipe, the metrics log and the summary, or they would race.
    primary = jax.process_index() == 0
    trained_on = data_record(obs, actions, ends)
    if new_run:
        if jax.process_count() > 1:  # the others would open the checkpoints while the first moves them
            raise ValueError(
                f"new_run in a job of {jax.process_count()} processes: move {workdir} aside first"
            )
        moved = _move_aside(workdir)
        if moved is not None:
            print(f"{workdir}: new run; the previous one is in {moved}")
    else:  # every process reads the same recipe, so all refuse alike
        changed = resume_changes(workdir / "ckpt", config, policy, trained_on)
        if changed:
            raise ValueError(
                f"{workdir} holds a run trained with other settings ({', '.join(changed[:6])}"
                f"{', ...' if len(changed) > 6 else ''} differ); pass another --out, or --new_run to start a "
                f"new run there (the old one is moved to {workdir / 'replaced'})"
            )
    store = CheckpointStore(workdir / "ckpt")
    run_id = ""
    if primary:  # a run that resumes keeps its id
        run_id = save_policy_recipe(
            workdir / "ckpt", config, policy, keep_id=store.latest.latest_step() is not None, data=trained_on
        )
    params = policy.init_params(key_init)
    grafted: dict[str, int] = {}
    if warm is not None:  # new input rows (e.g. the student's context) start at zero
        params, grafted = graft_params(params, warm_params)
    update_mask = new_rows_mask(params, warm_params) if trainable == "new" else None
    state = init_train_state(params, tx)
    restored = store.restore_latest(state)
    if restored is not None:
        state = restored
    return PreparedRun(
        config, workdir, policy, data_np, num_still, len(ends), num_steps, eval_every, ckpt_every, tx,
        key_train, key_val, store, run_id, state, update_mask, grafted,
    )  # fmt: skip


def open_run_writers(run: PreparedRun, start_step: int) -> Writers:
    """The metric writers of `run` (`train.writers`) on the first process, none on the others; a resumed
    run drops what they recorded after its restored step (trained again)."""
    if jax.process_index() != 0:
        return Writers([])
    return open_writers(
        run.config.train.get("writers", ("jsonl",)), run.workdir, run_id=run.run_id,
        run_name=run.workdir.name, config=json.loads(run.config.to_json_best_effort()),
        resume_step=start_step,
    )  # fmt: skip


def record_call(
    run: PreparedRun,
    step: int,
    state_at: Callable[[], TrainState],
    metrics: dict[str, Any],
    end: int,
    validate: Validator | None,
    writers: Writers,
    elapsed: float,
) -> dict[str, Any]:
    """What follows one call of the train step for `run`, now at `step`: the NaN guard, the validation
    that keeps the best state (every `eval_every` steps and at the last), the latest checkpoint (every
    `ckpt_every` steps, at `end` and at an early stop) and the metrics record, which it writes and
    returns. `state_at()` gives the train state; it is called only when a validation or a checkpoint
    needs it (taking one model out of a vmapped state costs a copy of it)."""
    m = {k: float(v) for k, v in jax.device_get(metrics).items()}
    _check_finite(m, step, f"{run.workdir}: ")
    record: dict[str, Any] = {"step": step, "time": elapsed, **m}
    validating = validate is not None and validation_due(run, step)
    saving = step % run.ckpt_every == 0 or step == end or stopped_early(run, step)
    state = state_at() if validating or saving else None
    if validating:
        val = validate(run.policy, state.ema_params, jax.random.fold_in(run.key_val, step))
        record["val_score"] = val["mean_score"]
        record["val_success"] = val["success_rate"]
        for part, sec in val.get("seconds_split", {}).items():  # where the validation's time went
            record[f"val_{part}_seconds"] = sec
        run.store.save_best(state, val["mean_score"])
    if saving:
        run.store.save_latest(state)
    writers.write({k: v for k, v in record.items() if k != "step"}, step)
    return record


def validation_due(run: PreparedRun, step: int) -> bool:
    """Whether `run` validates at `step` (with a validator): every `eval_every` steps and at the last."""
    return step % run.eval_every == 0 or step == run.num_steps


def check_patience(config: ml_collections.ConfigDict, validate: Validator | None) -> None:
    """Early stopping (`train.patience` > 0) reads validations: a ValueError without a validator."""
    if config.train.get("patience", 0) and validate is None:
        raise ValueError("train.patience (early stopping) needs validation: set eval.val_episodes > 0")


def stopped_early(run: PreparedRun, step: int) -> bool:
    """Early stopping (`train.patience` > 0): `patience` validations of `run` since its best checkpoint
    without a better score. Read from the saved best, so a resumed run stops where it would have."""
    patience = int(run.config.train.get("patience", 0))
    if patience <= 0 or step >= run.num_steps:
        return False
    best = run.store.best.best_step()
    return best is not None and step - best >= patience * run.eval_every


def run_summary(
    run: PreparedRun, state: TrainState, start_step: int, seconds: float, num_devices: int = 1
) -> dict[str, Any]:
    """The train summary of `run` ended at `state` (written to `workdir/train_summary.json`); an early
    stop (`stopped_early`) counts as finished."""
    tcfg = run.config.train
    trainable = tcfg.trainable
    early = stopped_early(run, int(state.step))
    return {
        "steps": int(state.step),
        "finished": int(state.step) >= run.num_steps or early,
        **({"stopped_early": True} if early else {}),
        "num_steps": run.num_steps,
        "epochs": run.num_steps * tcfg.batch_size / run.num_windows,
        "train_seconds_this_call": seconds,
        "resumed_from": start_step,
        "num_train_windows": run.num_windows,
        "num_episodes": run.num_episodes,
        **({"dropped_still_windows": run.num_still} if run.num_still else {}),
        "device": jax.devices()[0].device_kind,
        "num_devices": num_devices,
        **({"warm_start": {"from": str(run.config.init_from), **run.grafted}} if run.grafted else {}),
        **({"trainable": trainable} if trainable != "all" else {}),
    }


def _train(
    config: ml_collections.ConfigDict,
    workdir: Path,
    stop_at: int | None,
    validate: Validator | None,
    new_run: bool,
) -> dict[str, Any]:
    run = prepare_run(config, workdir, new_run)
    tcfg = config.train
    check_patience(config, validate)
    state, update_mask = run.state, run.update_mask
    data = jax.tree.map(jnp.asarray, run.data_np)
    # Data parallelism (config.mesh): replicated state, each batch split over the mesh's `data` axis.
    mesh = mesh_from_config(config)
    if mesh is not None:
        state, data = place_for_training(state, run.data_np, mesh, tcfg.batch_size, config.mesh.dataset)
        update_mask = None if update_mask is None else replicate(update_mask, mesh)
    k = tcfg.steps_per_call
    train_steps = make_train_steps(
        run.policy.loss,
        run.tx,
        data,
        tcfg.batch_size,
        k,
        ema_power=tcfg.ema_power,
        ema_max=tcfg.ema_max,
        batch_sharding=None if mesh is None else data_sharding(mesh),
        update_mask=update_mask,
    )
    num_steps = run.num_steps
    end = num_steps if stop_at is None else min(stop_at, num_steps)
    start_step = int(state.step)
    t0 = time.time()
    primary = jax.process_index() == 0
    quiet = {} if primary else {"disable": True}  # (an explicit disable=False would override TQDM_DISABLE)
    bar = tqdm(total=num_steps, initial=start_step, desc="train", unit="step", **quiet)
    with open_run_writers(run, start_step) as writers:
        while int(state.step) < end and not stopped_early(run, int(state.step)):
            state, metrics = train_steps(state, run.key_train)
            record = record_call(
                run, int(state.step), lambda s=state: s, metrics, end, validate, writers, time.time() - t0
            )
            bar.update(k)
            bar.set_postfix(
                loss=f"{record['loss']:.4f}",
                **({"val": f"{record['val_score']:.3f}"} if "val_score" in record else {}),
            )
    bar.close()
    summary = run_summary(run, state, start_step, time.time() - t0, 1 if mesh is None else mesh.size)
    if primary:
        write_json_atomic(workdir / "train_summary.json", summary)
    return summary
