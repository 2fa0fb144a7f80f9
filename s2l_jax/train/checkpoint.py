"""Checkpoints: orbax for the train state (latest and best-by-validation), JSON for the policy recipe."""

from __future__ import annotations

import json
import os
import re
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import jax
import ml_collections
import orbax.checkpoint as ocp

from s2l_jax.data.normalizer import Normalizer
from s2l_jax.io import write_json_atomic
from s2l_jax.policies.diffusion_policy import DiffusionPolicy, make_policy
from s2l_jax.train.state import TrainState, init_train_state, make_optimizer

POLICY_FILE = "policy.json"


def save_policy_recipe(
    ckpt_dir: str | os.PathLike,
    config: ml_collections.ConfigDict,
    policy: DiffusionPolicy,
    keep_id: bool = False,
) -> None:
    """Stores what `load_policy` needs to rebuild the policy: the config and the fitted normalizers, and
    an `id` naming this training run (or import), so that two checkpoints of one config are told apart
    (`pipeline.stages.checkpoint_lineage`). `keep_id`: a resumed run keeps the id it already has."""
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
        },
    )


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
        self.latest.save(int(state.step), args=ocp.args.StandardSave(state), force=True)
        self.latest.wait_until_finished()

    def save_best(self, state: TrainState, score: float) -> None:
        self.best.save(
            int(state.step), args=ocp.args.StandardSave(state), metrics={"score": float(score)}, force=True
        )
        self.best.wait_until_finished()

    def restore_latest(self, like: TrainState) -> TrainState | None:
        step = self.latest.latest_step()
        if step is None:
            return None
        return self.latest.restore(step, args=ocp.args.StandardRestore(like))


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
    policy = make_policy(config, obs_norm, act_norm)
    like = abstract_train_state(policy, config)
    for name, mngr, step in _saved(ckpt_dir, which):
        folder = ckpt_dir / name / str(step)
        if not (folder / "default").is_dir():  # orbax's own error for this names "Composite" args instead
            raise ValueError(f"damaged checkpoint {folder}: its state folder default/ is missing")
        try:
            state = mngr.restore(step, args=ocp.args.StandardRestore(like))
        except Exception as e:  # unreadable or truncated array files, mismatched tree
            raise ValueError(f"cannot restore {folder}: {_root_cause(e)}") from e
        return RestoredPolicy(policy, state.ema_params, config, {"which": name, "step": int(step)})
    raise FileNotFoundError(f"checkpoint folder {ckpt_dir} holds no saved train state under {_order(which)}")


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
