"""Every stage's refusal check of a pipeline run, before its first write.

A stage refuses a folder that records other inputs (`lineage.check_inputs`) or a checkpoint trained with
other settings (`stages._check_cached_config`). Run stage by stage, a later stage's refusal would come
after an earlier stage had grown its store and rewritten its record: more demos asked for, say, grow the
demo store, then the teacher refuses to resume on it, and the run's own command is refused from then on.
`check_before_writes` runs them all first, on the records each stage *would* write (`planned_inputs`),
so a refused re-run changes nothing.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import ml_collections

from s2l_jax.pipeline.demos import DEMOS_GROW, demo_inputs
from s2l_jax.pipeline.lineage import holds_no_work, planned_inputs, read_inputs, without
from s2l_jax.pipeline.stages import (
    COLLECTION_GROWS,
    RERUN_FREE,
    _check_cached_config,
    checkpoint_lineage,
    collection_inputs,
    link_student_inputs,
    teacher_checkpoint,
)
from s2l_jax.train.checkpoint import POLICY_FILE

# a stage folder's record that this run does not know yet: made afresh from an upstream stage with a new id
UNKNOWN = None


def _key(store: str | os.PathLike) -> str:
    """The folder a store's record sits in, as one spelling."""
    return os.path.abspath(Path(store).parent)


def _has_saved_state(ckpt: Path) -> bool:
    """Whether a training run in checkpoint folder `ckpt` saved a state it resumes from (and so keeps its
    id: `save_policy_recipe(keep_id=...)`)."""
    latest = ckpt / "latest"
    return latest.is_dir() and any(p.name.isdigit() and p.is_dir() for p in latest.iterdir())


def _refuse_made_afresh(folder: Path, what: str, upstream: str) -> None:
    if read_inputs(folder) and not holds_no_work(folder):
        raise ValueError(
            f"{folder} holds {what} made from {upstream}, which this run makes afresh; delete {folder} "
            "(and the stages made from it), or pass another --out"
        )


def _training(
    cfg: ml_collections.ConfigDict, workdir: Path, records: dict[str, Any]
) -> dict[str, Any] | None:
    """`stages._train_stage`'s checks of `cfg` in `workdir`, on the store records this run will have
    written by then (`records`, by folder; others are read); returns the inputs record it would write
    (UNKNOWN where a store it trains on is made afresh)."""
    _check_cached_config(cfg, workdir)
    read = lambda p: records[_key(p)] if _key(p) in records else read_inputs(Path(p).parent)
    data = read(cfg.data.path)
    extra = [read(p) for p in cfg.data.get("extra_paths", ()) or ()]
    if data is UNKNOWN or UNKNOWN in extra:
        _refuse_made_afresh(workdir, "a policy trained on data", "a store")
        return UNKNOWN
    return planned_inputs(workdir, {"data": data, "extra_data": extra}, "a policy trained on data")


def _teacher_lineage(
    cfg: ml_collections.ConfigDict, ckpt: Path, inputs: dict[str, Any] | None
) -> dict[str, Any] | None:
    """`stages.checkpoint_lineage` of the teacher once its stage has run: UNKNOWN if it is trained afresh
    (a new id)."""
    recipe_path = ckpt / POLICY_FILE
    if inputs is UNKNOWN or not recipe_path.exists():
        return UNKNOWN
    recipe = json.loads(recipe_path.read_text())
    if not isinstance(recipe, dict) or not recipe.get("id"):
        return UNKNOWN  # a recipe without an id gets a new one when its run goes on
    summary = ckpt.parent / "train_summary.json"
    finished = summary.exists() and json.loads(summary.read_text()).get("finished", True)
    if not finished and not _has_saved_state(ckpt):
        return UNKNOWN  # starts over with a new id (a finished one keeps it, its weights carried off or not)
    # a finished stage is reused as it is; one that goes on rewrites its recipe with this config
    config = recipe.get("config", {}) if finished else json.loads(cfg.to_json_best_effort())
    return {"config": without(config, RERUN_FREE), "inputs": inputs, "id": recipe["id"]}


def check_before_writes(config: ml_collections.ConfigDict) -> None:
    """Raises the ValueError that some stage of `run_pipeline(config)` would raise on the run folder's
    records, before anything is written (see the module's docstring)."""
    run = Path(config.run_dir)
    records: dict[str, Any] = {}
    demos_store = run / "demos" / "demos.zarr"
    records[_key(demos_store)] = planned_inputs(
        run / "demos", demo_inputs(config.demos, config.task), "expert demos", grow=DEMOS_GROW
    )

    if config.teacher.get("checkpoint", ""):
        lineage = checkpoint_lineage(teacher_checkpoint(config))
    else:
        teacher = ml_collections.ConfigDict(config.teacher.to_dict())
        teacher.data.path = str(demos_store)
        inputs = _training(teacher, run / "teacher", records)
        lineage = _teacher_lineage(teacher, run / "teacher" / "ckpt", inputs)

    rollouts = run / "rollouts"
    if lineage is UNKNOWN:
        _refuse_made_afresh(rollouts, "teacher rollouts", f"a teacher ({run / 'teacher'})")
        records[_key(rollouts / "rollouts.zarr")] = UNKNOWN
    else:
        inputs = collection_inputs(config, config.collect, teacher=lineage)
        records[_key(rollouts / "rollouts.zarr")] = planned_inputs(
            rollouts, inputs, "teacher rollouts", grow=COLLECTION_GROWS
        )

    student = ml_collections.ConfigDict(config.student.to_dict())
    link_student_inputs(student, config)
    student.data.path = str(rollouts / "rollouts.zarr")
    _training(student, run / "student", records)
