"""Dotted paths into a student (or collection) config, as the sweeps name them (light: configs import it)."""

from __future__ import annotations

import ml_collections

# a sweep field under this prefix names a field of the pipeline's collection config, not the student's
COLLECT_PREFIX = "collect."


def collection_field(field: str) -> str | None:
    """The field inside ``config.collect`` that a sweep field names (``collect.mode_coef`` → ``mode_coef``),
    or None for a student field; a "+"-joined field must lie wholly in one of the two."""
    parts = field.split("+")
    inside = [p.startswith(COLLECT_PREFIX) for p in parts]
    if any(inside) and not all(inside):
        raise ValueError(f"sweep field {field!r} mixes collection and student fields")
    return "+".join(p[len(COLLECT_PREFIX) :] for p in parts) if all(inside) else None


def field_parent(cfg: ml_collections.ConfigDict, dotted: str) -> tuple[ml_collections.ConfigDict, str]:
    """The node holding the last key of `dotted` ("a.b.c" → (cfg.a.b, "c")); KeyError names a missing key."""
    *parents, leaf = dotted.split(".")
    node = cfg
    for name in parents:
        if name not in node:
            raise KeyError(f"field {dotted!r}: the config has no {name!r}")
        node = node[name]
    if leaf not in node:
        raise KeyError(f"field {dotted!r}: the config has no {leaf!r} under {'.'.join(parents)}")
    return node, leaf
