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
from pathlib import Path
from typing import Any

from s2l_jax.io import write_json_atomic

INPUTS_FILE = "inputs.json"


def config_changes(
    recorded: dict[str, Any], current: dict[str, Any], free: tuple[str, ...] = (), prefix: str = ""
) -> list[str]:
    """Dotted names of the fields whose values differ between two config dicts (JSON-normalized), except
    those under `free` (dotted paths) and those the recorded one lacks (fields added to the code since).
    Lists of dicts of equal length are compared item by item (``extra_data[1].demos.style``)."""
    changed = []
    for name in sorted(recorded):
        path = f"{prefix}{name}"
        if path in free:
            continue
        changed += _value_changes(recorded.get(name), current.get(name), free, path)
    return changed


def _value_changes(a: Any, b: Any, free: tuple[str, ...], path: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return config_changes(a, b, free, f"{path}.")
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b) and a and isinstance(a[0], dict):
        return [c for i, (x, y) in enumerate(zip(a, b)) for c in _value_changes(x, y, free, f"{path}[{i}]")]
    return [path] if a != b else []


def _parent(d: Any, dotted: str) -> tuple[dict[str, Any] | None, str]:
    """The dict holding dotted field `dotted` of the nested dict `d` (None where a level is missing),
    and the field's last name."""
    *parents, leaf = dotted.split(".")
    for p in parents:
        d = d.get(p) if isinstance(d, dict) else None
    return (d if isinstance(d, dict) else None), leaf


def without(d: dict[str, Any], fields: tuple[str, ...]) -> dict[str, Any]:
    """A JSON-normalized copy of the nested dict `d` with the dotted `fields` removed (those absent are
    ignored)."""
    out = json.loads(json.dumps(d, default=float))
    for dotted in fields:
        node, leaf = _parent(out, dotted)
        if node is not None:
            node.pop(leaf, None)
    return out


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


def check_inputs(folder: str | Path, inputs: dict[str, Any], what: str, grow: tuple[str, ...] = ()) -> None:
    """Raises a ValueError if `folder` records inputs other than `inputs` (the dotted fields in `grow`
    aside: a store may grow by more episodes); otherwise records `inputs` there, each `grow` field at the
    larger of its recorded and requested values (a store asked for fewer episodes keeps those it has)."""
    folder = Path(folder)
    recorded = read_inputs(folder)
    changed = config_changes(recorded, inputs, grow)
    if changed and holds_no_work(folder):
        # an attempt that failed before its first episode or checkpoint (a typo, an empty data filter)
        # left only its record and empty store skeletons: nothing to keep, so the corrected settings start
        shutil.rmtree(folder)
        recorded, changed = {}, []
    if changed:
        names = ", ".join(changed[:6]) + (", ..." if len(changed) > 6 else "")
        raise ValueError(
            f"{folder} holds {what} made from other inputs ({names} differ); pass another --out, or "
            f"delete {folder} (and the stages made from it) to make it again"
        )
    inputs = without(inputs, ())
    for dotted in grow:
        (old, leaf), (new, _) = _parent(recorded, dotted), _parent(inputs, dotted)
        before, after = (old or {}).get(leaf), (new or {}).get(leaf)
        if isinstance(before, (int, float)) and isinstance(after, (int, float)) and before > after:
            new[leaf] = before
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / INPUTS_FILE, inputs)
