"""DP's task (``pusht_lowdim``, ``lift_lowdim``, ..., with or without ``_abs``) mapped onto our registry."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from s2l_jax.envs import robomimic_tasks
from s2l_jax.envs.registry import task_spec
from s2l_jax.pipeline.dp_import.dp_config import DPConfig, as_bool, as_int, as_reader

# DP's low-dim robomimic observation: these obs keys, concatenated in this order (our envs' layout too)
DP_ROBOMIMIC_OBS_KEYS = ("object", *robomimic_tasks.ROBOT_KEYS)

# DP fields that name the task, most specific first (a dataset path only when no name says it), and the
# fields that say whether actions are absolute
_NAME_FIELDS = ("task.task_name", "task.name", "task_name")
_PATH_FIELDS = ("task.dataset_path", "task.dataset.dataset_path")
_DATASET_PATH_FIELDS = (*_PATH_FIELDS, "task.dataset.zarr_path")
_ABS_FIELDS = ("task.abs_action", "task.dataset.abs_action", "task.env_runner.abs_action", "abs_action")
_OBS_KEY_FIELDS = ("task.obs_keys", "task.dataset.obs_keys", "task.env_runner.obs_keys")


@dataclasses.dataclass(frozen=True)
class DPTask:
    """Our registry's task for a DP cfg, and where the cfg said so."""

    name: str  # a task of s2l_jax.envs.registry, e.g. "square_abs"
    abs_action: bool  # robomimic: 10-D absolute actions (pos, rot6d, gripper) rather than 7-D deltas
    dp_name: str  # DP's own name of it (its task.name / task_name), e.g. "square_lowdim"
    named_by: str  # the DP field the task was read from
    abs_from: str  # the DP field abs_action was read from, or how it was inferred
    dataset_path: str  # DP's task.dataset_path ("" if absent)


def dp_dims(cfg: Mapping | DPConfig) -> tuple[int, int]:
    """(obs_dim, action_dim) of a DP low-dim cfg: the policy's, else the top level's, else the task's."""
    cfg = as_reader(cfg)
    dims = []
    for name in ("obs_dim", "action_dim"):
        keys = (f"policy.{name}", name, f"task.{name}")
        dims.append(as_int(cfg.first(keys), name))
    return dims[0], dims[1]


def dp_task(cfg: Mapping | DPConfig, obs_dim: int, action_dim: int) -> DPTask:
    """Maps DP's task (``pusht_lowdim``; ``lift_lowdim``, ``can_lowdim``, ``square_lowdim``, with or without
    ``_abs``; its ``task.task_name`` / ``task.name`` / ``task_name`` / ``task.dataset_path`` and
    ``abs_action``) onto our registry, and checks the obs and action dims and DP's robomimic obs keys."""
    cfg = as_reader(cfg)
    values = _task_field_values(cfg)
    dp_name = values.get("task.name") or values.get("task_name") or next(iter(values.values()), "")
    named_by, base = _base_task_of(cfg, values, dp_name)
    abs_action, abs_from = _abs_action(cfg, values, base, action_dim)
    if base == "pusht" and abs_action:
        raise ValueError(
            f"DP cfg has {abs_from}=True for Push-T, whose actions are absolute positions already"
        )
    is_robomimic = base in robomimic_tasks.TASKS
    name = f"{base}_abs" if is_robomimic and abs_action else base
    spec = task_spec(name)
    if (spec.obs_dim, spec.action_dim) != (obs_dim, action_dim):
        hint = ""
        if is_robomimic and action_dim != spec.action_dim:
            hint = (
                f" (abs_action={abs_action} from {abs_from}; our {base} takes 7-D delta and {base}_abs "
                "10-D absolute actions)"
            )
        raise ValueError(
            f"DP task {dp_name!r} has obs_dim {obs_dim} and action_dim {action_dim}, but our task {name!r} "
            f"has {spec.obs_dim} and {spec.action_dim}{hint}"
        )
    if is_robomimic:
        _check_obs_keys(cfg)
    return DPTask(name, bool(abs_action), dp_name, named_by, abs_from, _dataset_path(cfg))


def _tokens(value: Any) -> list[str]:
    return re.split(r"[^a-z0-9]+", str(value).lower())


def _base_task(value: Any) -> str | None:
    """'pusht' or a robomimic task ('lift', 'can', 'square') named in a DP task name or dataset path."""
    tokens = set(_tokens(value))
    found = [t for t in ("pusht", *robomimic_tasks.TASKS) if t in tokens]
    return found[0] if len(found) == 1 else None


def _task_field_values(cfg: DPConfig) -> dict[str, str]:
    """The non-empty task names of `_NAME_FIELDS` and the file names of `_PATH_FIELDS`, by field."""
    values: dict[str, str] = {}
    for field in _NAME_FIELDS + _PATH_FIELDS:
        try:
            v = cfg.get(field, None)
        except ValueError:  # e.g. a path built with a resolver we do not have: other fields name the task
            continue
        if isinstance(v, str) and v:
            values[field] = v if field in _NAME_FIELDS else Path(v).name  # a path: its file name
    return values


def _base_task_of(cfg: DPConfig, values: dict[str, str], dp_name: str) -> tuple[str, str]:
    """(the field that names it, our base task) for DP's task field `values`."""
    paths = {f: v for f, v in values.items() if f in _PATH_FIELDS}
    bases = {f: b for f, v in values.items() if f in _NAME_FIELDS and (b := _base_task(v)) is not None}
    if len(set(bases.values())) > 1:
        raise ValueError(f"DP cfg names different tasks: {', '.join(f'{f}={values[f]!r}' for f in bases)}")
    if not bases:  # no name says it: the dataset path's folders and file name may
        for f in paths:
            full = str(cfg.get(f))
            if (b := _base_task(full)) is not None:
                bases = {f: b}
                break
    if bases:
        return next(iter(bases.items()))
    registered = []  # a task registered under DP's own name
    for f, v in values.items():
        try:
            task_spec(v)
            registered.append((f, v))
        except ValueError:
            pass
    if not registered:
        raise ValueError(
            f"DP task {dp_name or '(unnamed)'!r} (from {', '.join(values) or 'no task field'}) maps to none "
            "of our tasks; supported DP tasks: pusht_lowdim, lift_lowdim, can_lowdim, square_lowdim "
            "(robomimic ones with or without _abs)"
        )
    return registered[0]


def _abs_action(cfg: DPConfig, values: dict[str, str], base: str, action_dim: int) -> tuple[bool, str]:
    """(whether actions are absolute, the field it was read from or how it was inferred)."""
    for field in _ABS_FIELDS:
        if cfg.has(field):
            return as_bool(cfg.get(field), field), field
    if any("abs" in _tokens(v) for v in values.values()):
        return True, "the task name / dataset path (`_abs`)"
    if base in robomimic_tasks.TASKS:
        return action_dim == robomimic_tasks.ABS_ACTION_DIM, f"action_dim {action_dim}"
    return False, "default"


def _check_obs_keys(cfg: DPConfig) -> None:
    keys = cfg.first(_OBS_KEY_FIELDS, None)
    if keys is not None and tuple(keys) != DP_ROBOMIMIC_OBS_KEYS:
        raise ValueError(
            f"DP cfg's obs_keys {list(keys)} differ from our low-dim observation layout "
            f"{list(DP_ROBOMIMIC_OBS_KEYS)} (concatenated in this order)"
        )


def _dataset_path(cfg: DPConfig) -> str:
    """DP's dataset path ("" if the cfg has none, or one this reader cannot resolve)."""
    try:
        return str(cfg.first(_DATASET_PATH_FIELDS, ""))
    except ValueError:
        return ""
