"""Dotted paths into a student config, as the student sweeps name them (light: configs import it)."""

from __future__ import annotations

import ml_collections


def field_parent(cfg: ml_collections.ConfigDict, dotted: str) -> tuple[ml_collections.ConfigDict, str]:
    """The node holding the last key of `dotted` ("a.b.c" → (cfg.a.b, "c")); KeyError names a missing key."""
    *parents, leaf = dotted.split(".")
    node = cfg
    for name in parents:
        if name not in node:
            raise KeyError(f"sweep field {dotted!r}: the student config has no {name!r}")
        node = node[name]
    if leaf not in node:
        raise KeyError(
            f"sweep field {dotted!r}: the student config has no {leaf!r} under {'.'.join(parents)}"
        )
    return node, leaf
