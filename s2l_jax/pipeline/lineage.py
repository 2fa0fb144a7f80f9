"""What a cached stage of a run was made from, so that a re-run reuses or extends it only when that holds.

Each stage folder of a run (``demos/``, ``rollouts/``, ``teacher/``, ``student/``) keeps ``inputs.json``:
the settings that decide its content (a collection's config and, for teacher rollouts, the teacher that
ran; for a trained policy, the inputs of the store it trained on). A stage that finds a record of other
settings refuses to go on and names the fields that differ, rather than adding one collection's
episodes to another's store or reusing a policy trained on other data. Downstream records nest the
upstream ones, so a change anywhere up the chain is caught at every stage below it.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path
from typing import Any

from s2l_jax.io import write_json_atomic
from s2l_jax.io.records import config_changes, dotted_parent, without

INPUTS_FILE = "inputs.json"


def read_inputs(folder: str | Path) -> dict[str, Any]:
    """The inputs recorded in `folder` ({} where none are: a folder made before records were kept, or a
    store written outside the pipeline)."""
    path = Path(folder) / INPUTS_FILE
    if not path.exists():
        return {}
    try:
        out = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"corrupt {path}: {e}; delete it to record this run's inputs afresh") from e
    if not isinstance(out, dict):
        raise ValueError(f"corrupt {path}: not a JSON object; delete it to record this run's inputs afresh")
    return out


# files a store or a stage folder has before it holds anything: the inputs record, zarr's metadata
_SKELETON_FILES = frozenset({INPUTS_FILE, ".zarray", ".zgroup", ".zattrs", ".zmetadata", "zarr.json"})


def holds_no_work(folder: str | Path) -> bool:
    """True if `folder` holds no episode, checkpoint, metrics or summary: only an inputs record and the
    metadata of empty stores (what a stage writes before its first piece of work)."""
    return all(p.name in _SKELETON_FILES for p in Path(folder).rglob("*") if p.is_file())


def planned_inputs(
    folder: str | Path, inputs: dict[str, Any], what: str, grow: tuple[str, ...] = ()
) -> dict[str, Any]:
    """What `check_inputs` would record in `folder` for `inputs`, without writing anything: raises the
    ValueError it would raise for a folder that records other inputs, and returns the record (JSON-
    normalized, each `grow` field at the larger of its recorded and requested values). A folder that holds
    no work (`holds_no_work`) counts as empty, as `check_inputs` would clear it."""
    return _plan(Path(folder), inputs, what, grow)[0]


def _plan(
    folder: Path, inputs: dict[str, Any], what: str, grow: tuple[str, ...]
) -> tuple[dict[str, Any], bool, list[str]]:
    """(the record to write, whether the folder is to be cleared first, the grow fields asked below what
    the folder holds, as "field=held > asked")."""
    recorded = read_inputs(folder)
    changed = config_changes(recorded, inputs, grow)
    clear = bool(changed) and holds_no_work(folder)
    if clear:
        # an attempt that failed before its first episode or checkpoint (a typo, an empty data filter)
        # left only its record and empty store skeletons: nothing to keep, so the corrected settings start
        recorded, changed = {}, []
    if changed:
        names = ", ".join(changed[:6]) + (", ..." if len(changed) > 6 else "")
        raise ValueError(
            f"{folder} holds {what} made from other inputs ({names} differ); pass another --out, or "
            f"delete {folder} (and the stages made from it) to make it again"
        )
    inputs = without(inputs, ())
    fewer = []
    for dotted in grow:
        (old, leaf), (new, _) = dotted_parent(recorded, dotted), dotted_parent(inputs, dotted)
        before, after = (old or {}).get(leaf), (new or {}).get(leaf)
        if isinstance(before, (int, float)) and isinstance(after, (int, float)) and before > after:
            new[leaf] = before
            fewer.append(f"{dotted}={before:g} > {after:g}")
    return inputs, clear, fewer


def check_inputs(
    folder: str | Path, inputs: dict[str, Any], what: str, grow: tuple[str, ...] = ()
) -> list[str]:
    """Raises a ValueError if `folder` records inputs other than `inputs` (the dotted fields in `grow`
    aside: a store may grow by more episodes); otherwise records `inputs` there, each `grow` field at the
    larger of its recorded and requested values (a store only grows). Returns the `grow` fields asked
    below what the folder holds ("field=held > asked"), for the caller to warn of."""
    folder = Path(folder)
    record, clear, fewer = _plan(folder, inputs, what, grow)
    if clear:
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / INPUTS_FILE, record)
    return fewer


class FewerThanStored(UserWarning):
    """A stage asked for fewer episodes than its store holds; the store keeps (and serves) them all."""


def warn_fewer(folder: str | Path, what: str, fewer: list[str], stacklevel: int = 3) -> None:
    """Warns that the store in `folder` holds more `what` than asked for (`check_inputs`' list)."""
    if fewer:
        warnings.warn(
            f"{folder} already holds more {what} than asked for ({', '.join(fewer)}) and keeps them all: "
            "a store only grows; pass another --out for fewer",
            FewerThanStored,
            stacklevel=stacklevel,
        )
