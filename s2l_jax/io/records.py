"""Comparing nested config records (JSON dicts): which dotted fields differ, and copies without some.

Standard library only, so that every layer (training's resume check, the pipeline's stage records) can
compare configs the same way.
"""

from __future__ import annotations

import json
from typing import Any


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


def dotted_parent(d: Any, dotted: str) -> tuple[dict[str, Any] | None, str]:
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
        node, leaf = dotted_parent(out, dotted)
        if node is not None:
            node.pop(leaf, None)
    return out


def value_text(v: Any) -> str:
    """A config value as a deviation record writes it: a ConfigDict as its dict, anything else as repr."""
    return str(v.to_dict()) if hasattr(v, "to_dict") else repr(v)
