"""Checkpoints: orbax for the train state (latest and best-by-validation), JSON for the policy recipe."""

from __future__ import annotations

import hashlib
import json
import os
import re
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import jax
import ml_collections
import numpy as np
import orbax.checkpoint as ocp

from s2l_jax.data.normalizer import Normalizer
from s2l_jax.io import write_json_atomic
from s2l_jax.io.records import config_changes
from s2l_jax.policies.diffusion_policy import DiffusionPolicy, make_policy
from s2l_jax.train.state import TrainState, init_train_state, make_optimizer

POLICY_FILE = "policy.json"

# Config fields that may differ between a saved training run and one that resumes it without making it
# another run: paths (a moved run folder; the data itself is compared by its record, `data_record`),
# evaluation settings, device placement, the steps fused per call and where metrics go.
RERUN_FREE = (
    "eval",
    "run_dir",
    "data.path",
    "data.extra_paths",
    "init_from",
    "mesh",
    "env.workers",
    "train.steps_per_call",
    "train.writers",
)


class CheckpointFallback(UserWarning):
    """A checkpoint folder lacks the train state asked for and another one is used."""


def data_record(obs: np.ndarray, actions: np.ndarray, ends: np.ndarray) -> dict[str, Any]:
    """What a run trained on, as its recipe records it: episode and step counts and a digest of the
    selected obs, actions and episode ends (two runs on different data differ in it)."""
    h = hashlib.sha256()
    for a in (obs, actions, ends):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return {
        "num_episodes": len(ends),
        "num_steps": int(ends[-1]) if len(ends) else 0,
        "sha256": h.hexdigest(),
    }


def has_saved_state(ckpt_dir: str | os.PathLike) -> bool:
    """Whether checkpoint folder `ckpt_dir` holds a saved train state (latest/ or best/ step folder)."""
    ckpt_dir = Path(ckpt_dir)
    return any(
        (ckpt_dir / name).is_dir() and any(p.name.isdigit() for p in (ckpt_dir / name).iterdir())
        for name in ("latest", "best")
    )


def resume_changes(
    ckpt_dir: str | os.PathLike,
    config: ml_collections.ConfigDict,
    policy: DiffusionPolicy,
    data: dict[str, Any] | None,
) -> list[str]:
    """How a run of `config` on `data` (`data_record`), whose normalizers `policy` holds, differs from the
    run saved in `ckpt_dir`: the changed config fields (RERUN_FREE aside) and "data (...)" for other
    data. [] when it may resume there (or nothing is saved there)."""
    recipe_path = Path(ckpt_dir) / POLICY_FILE
    if not recipe_path.exists() or not has_saved_state(ckpt_dir):
        return []
    try:
        recipe = json.loads(recipe_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"corrupt checkpoint recipe {recipe_path}: {e}") from e
    if not isinstance(recipe, dict):
        raise ValueError(f"corrupt checkpoint recipe {recipe_path}: not a JSON object")
    changed = config_changes(recipe.get("config", {}), json.loads(config.to_json_best_effort()), RERUN_FREE)
    before = recipe.get("data")
    if isinstance(before, dict) and data is not None:
        if before.get("num_episodes") != data["num_episodes"] or before.get("num_steps") != data["num_steps"]:
            changed.append(
                f"data ({before.get('num_episodes')} episodes of {before.get('num_steps')} steps, now "
                f"{data['num_episodes']} of {data['num_steps']})"
            )
        elif before.get("sha256") != data["sha256"]:
            changed.append("data (the same counts, other values)")
    elif (recipe.get("obs_norm"), recipe.get("action_norm")) != (
        json.loads(json.dumps(policy.obs_norm.to_dict(), default=float)),
        json.loads(json.dumps(policy.action_norm.to_dict(), default=float)),
    ):
        changed.append("data (the normalizers fitted on it differ)")
    return changed


def save_policy_recipe(
    ckpt_dir: str | os.PathLike,
    config: ml_collections.ConfigDict,
    policy: DiffusionPolicy,
    keep_id: bool = False,
    data: dict[str, Any] | None = None,
) -> str:
    """Stores what `load_policy` needs to rebuild the policy: the config and the fitted normalizers, and
    an `id` naming this training run (or import), so that two checkpoints of one config are told apart
    (`pipeline.stages.checkpoint_lineage`). `keep_id`: a resumed run keeps the id it already has.
    `data`: what it trains on (`data_record`), which a resumed run must match. Returns the id."""
    path = Path(ckpt_dir) / POLICY_FILE
    run_id = uuid.uuid4().hex
    if keep_id and path.exists():
        try:
            run_id = json.loads(path.read_text()).get("id") or run_id
        except (json.JSONDecodeError, AttributeError):
            pass  # an unreadable recipe is rewritten whole below
    write_json_atomic(
        path,
        {
            "id": run_id,
            "config": json.loads(config.to_json_best_effort()),
            "obs_norm": policy.obs_norm.to_dict(),
            "action_norm": policy.action_norm.to_dict(),
            **({"data": data} if data is not None else {}),
        },
    )
    return run_id


class CheckpointStore:
    """`<dir>/latest` keeps the newest train state, `<dir>/best` the one with the best validation score."""

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory).absolute()
        opts = dict(create=True, enable_async_checkpointing=False)
        self.latest = ocp.CheckpointManager(
            self.directory / "latest", options=ocp.CheckpointManagerOptions(max_to_keep=1, **opts)
        )
        self.best = ocp.CheckpointManager(
            self.directory / "best",
            options=ocp.CheckpointManagerOptions(
                max_to_keep=1, best_fn=lambda m: m["score"], best_mode="max", **opts
            ),
        )

    def save_latest(self, state: TrainState) -> None:
        _save_once(self.latest, state)

    def save_best(self, state: TrainState, score: float) -> None:
        _save_once(self.best, state, metrics={"score": float(score)})

    def restore_latest(self, like: TrainState) -> TrainState | None:
        """The latest saved train state (None if there is none); a damaged one is a ValueError naming its
        folder, as `restore_policy`'s."""
        step = self.latest.latest_step()
        if step is None:
            return None
        folder = self.directory / "latest" / str(step)
        hint = f"; pass --new_run to train afresh there (the damaged run is moved aside), or delete {folder.parent.parent.parent}"
        if not (folder / "default").is_dir():
            raise ValueError(f"cannot resume from {folder}: its state folder default/ is missing{hint}")
        try:
            return self.latest.restore(step, args=ocp.args.StandardRestore(like))
        except Exception as e:  # unreadable or truncated array files, mismatched tree
            raise ValueError(f"cannot resume from {folder}: {_root_cause(e)}{hint}") from e


def _save_once(mngr: ocp.CheckpointManager, state: TrainState, **kw: Any) -> None:
    """Saves `state` at its step and waits, unless that step is saved already: a run resumed from an earlier
    latest state (one interrupted between its best and latest saves, say) reaches it again with the same
    state, training being exact, so the saved one is kept as it is."""
    step = int(state.step)
    if step in mngr.all_steps():
        return
    mngr.save(step, args=ocp.args.StandardSave(state), force=True, **kw)
    mngr.wait_until_finished()


class RestoredPolicy(NamedTuple):
    """A policy rebuilt from a checkpoint folder, and which train state it came from."""

    policy: DiffusionPolicy
    params: Any  # the EMA params
    config: ml_collections.ConfigDict
    restored: dict[str, Any]  # {"which": "best" | "latest", "step": the training step it was saved at}


def load_policy(
    ckpt_dir: str | os.PathLike, which: str = "best"
) -> tuple[DiffusionPolicy, Any, ml_collections.ConfigDict]:
    """Rebuilds (policy, EMA params, config) from a checkpoint folder written by training.

    `which` is "best" (falls back to "latest" when no validation ran) or "latest".
    """
    return restore_policy(ckpt_dir, which)[:3]


def restore_policy(ckpt_dir: str | os.PathLike, which: str = "best") -> RestoredPolicy:
    """`load_policy`, which also says which train state it restored (`RestoredPolicy.restored`)."""
    if which not in ("best", "latest"):
        raise ValueError(f"which must be 'best' or 'latest', got {which!r}")
    ckpt_dir = Path(ckpt_dir).absolute()
    policy, config = policy_from_recipe(ckpt_dir)
    like = abstract_train_state(policy, config)
    for name, mngr, step in _saved(ckpt_dir, which):
        folder = ckpt_dir / name / str(step)
        if not (folder / "default").is_dir():  # orbax's own error for this names "Composite" args instead
            raise ValueError(f"damaged checkpoint {folder}: its state folder default/ is missing")
        try:
            state = mngr.restore(step, args=ocp.args.StandardRestore(like))
        except Exception as e:  # unreadable or truncated array files, mismatched tree
            raise ValueError(f"cannot restore {folder}: {_root_cause(e)}") from e
        if which == "best" and name == "latest":
            _warn_latest(ckpt_dir, config, step)
        return RestoredPolicy(policy, state.ema_params, config, {"which": name, "step": int(step)})
    raise FileNotFoundError(
        f"checkpoint folder {ckpt_dir} holds no saved train state under {_order(which)}; only its recipe "
        f"{POLICY_FILE} is there (a run folder copied without its weights?)"
    )


def _warn_latest(ckpt_dir: Path, config: ml_collections.ConfigDict, step: int) -> None:
    if not config.get("eval", {}).get("val_episodes", 0):
        why = "no validation ran (eval.val_episodes = 0)"
    elif "dp_source" in config:
        why = "an imported checkpoint has no validation of its own"
    else:  # validation was configured: stopped before its first one, or best/ was removed
        why = "no validated state was saved (a run stopped before its first validation, or a removed best/)"
    warnings.warn(
        f"{ckpt_dir}: no best/ checkpoint, so latest/{step} is used: {why}", CheckpointFallback, stacklevel=4
    )


def policy_from_recipe(ckpt_dir: str | os.PathLike) -> tuple[DiffusionPolicy, ml_collections.ConfigDict]:
    """The policy (its spec, networks and normalizers, no weights) and training config recorded in a
    checkpoint folder's recipe: all an evaluation needs to tell whether its cached results stand, so a run
    folder carried home without its weights still reuses them."""
    ckpt_dir = Path(ckpt_dir).absolute()
    recipe_path = ckpt_dir / POLICY_FILE
    if not recipe_path.exists():
        hint = ""
        if (ckpt_dir / "ckpt" / POLICY_FILE).exists():  # a stage folder (run/student) given for its ckpt/
            hint = f"; did you mean {ckpt_dir / 'ckpt'}?"
        elif not ckpt_dir.exists():
            hint = " (the folder does not exist)"
        raise FileNotFoundError(f"no checkpoint at {ckpt_dir}: {POLICY_FILE} is missing{hint}")
    try:
        recipe = json.loads(recipe_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"corrupt checkpoint recipe {recipe_path}: {e}") from e
    missing = [
        k for k in ("config", "obs_norm", "action_norm") if not isinstance(recipe, dict) or k not in recipe
    ]
    if missing:
        raise ValueError(f"corrupt checkpoint recipe {recipe_path}: no {', '.join(missing)}")
    try:
        config = ml_collections.ConfigDict(recipe["config"])
        obs_norm, act_norm = (
            Normalizer.from_dict(recipe["obs_norm"]),
            Normalizer.from_dict(recipe["action_norm"]),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"corrupt checkpoint recipe {recipe_path}: {type(e).__name__}: {e}") from e
    return make_policy(config, obs_norm, act_norm), config


def _order(which: str) -> list[str]:
    return ["best", "latest"] if which == "best" else [which]


def _saved(ckpt_dir: Path, which: str) -> Iterator[tuple[str, ocp.CheckpointManager, int]]:
    """(sub-folder, its manager, step) of each saved train state `load_policy(ckpt_dir, which)` would try,
    in its order."""
    for name in _order(which):
        mngr = ocp.CheckpointManager(ckpt_dir / name, options=ocp.CheckpointManagerOptions(create=False))
        step = mngr.best_step() if name == "best" else mngr.latest_step()
        if step is not None:
            yield name, mngr, step


def saved_step(ckpt_dir: str | os.PathLike, which: str = "best") -> dict[str, Any] | None:
    """Which train state `load_policy(ckpt_dir, which)` restores: {"which": "best" | "latest", "step": the
    training step it was saved at}; None if there is none (`load_policy` then raises)."""
    for name, _, step in _saved(Path(ckpt_dir).absolute(), which):
        return {"which": name, "step": int(step)}
    return None


def _root_cause(e: BaseException) -> str:
    """The first line of the innermost exception in `e`'s chain (orbax wraps TensorStore's errors)."""
    while (e.__cause__ or e.__context__) is not None:
        e = e.__cause__ or e.__context__
    # TensorStore appends its spec, a page of JSON, as " [tensorstore_spec=...]" or "[tensorstore_spec[1]=..."
    first = re.split(r"\s*\[tensorstore_spec", (str(e).splitlines() or [""])[0])[0]
    return f"{type(e).__name__}: {first[:600]}"


def abstract_train_state(policy: DiffusionPolicy, config: ml_collections.ConfigDict) -> TrainState:
    """Shapes and dtypes of the train state that `config` trains, without allocating it, placed on this
    process's first device: orbax would otherwise restore onto the devices recorded at save time, so a
    checkpoint written on a CPU machine could not be read on a GPU one (and the reverse)."""
    tx = make_optimizer(config.train, config.train.num_steps)
    shapes = jax.eval_shape(lambda k: init_train_state(policy.init_params(k), tx), jax.random.key(0))
    here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=here), shapes)
