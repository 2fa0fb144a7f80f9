"""Warm start: a new policy's parameters initialized from a trained checkpoint (e.g. the student from its teacher).

A leaf of the same shape is copied. A kernel whose input dimension grew (the student's FiLM condition
is the teacher's [timestep embedding, obs] with [context, mask] appended) takes the source kernel in its
leading rows and zeros in the new ones, so the warm-started net computes what the source did and
ignores the new inputs until training teaches it to use them. Any other mismatch is an error.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np


def _path_name(path) -> str:
    return jax.tree_util.keystr(path, simple=True, separator="/")


def graft_params(target: Any, source: Any) -> tuple[Any, dict[str, int]]:
    """`target`'s pytree with every leaf taken from `source` (same structure); returns (params, counts).

    counts: {"copied": leaves copied whole, "grown": kernels whose extra input rows were zeroed}.
    """
    src = {_path_name(p): v for p, v in jax.tree_util.tree_flatten_with_path(source)[0]}
    tgt_names = {_path_name(p) for p, _ in jax.tree_util.tree_flatten_with_path(target)[0]}
    if missing := sorted(tgt_names - src.keys()):
        raise ValueError(f"warm start: the source checkpoint has no parameters {missing[:5]} (and others?)")
    if extra := sorted(src.keys() - tgt_names):
        raise ValueError(
            f"warm start: the source checkpoint has parameters the new policy lacks: {extra[:5]}"
        )
    counts = {"copied": 0, "grown": 0}

    def take(path, t):
        name = _path_name(path)
        s = np.asarray(src[name])
        if s.shape == t.shape:
            counts["copied"] += 1
            return np.asarray(s, dtype=t.dtype)
        if s.ndim == 2 and t.ndim == 2 and s.shape[1] == t.shape[1] and s.shape[0] < t.shape[0]:
            counts["grown"] += 1
            out = np.zeros(t.shape, dtype=t.dtype)
            out[: s.shape[0]] = s
            return out
        raise ValueError(
            f"warm start: parameter {name} has shape {s.shape} in the source checkpoint and {t.shape} in "
            "the new policy; only equal shapes or a Dense kernel with more input rows can be carried over"
        )

    params = jax.tree_util.tree_map_with_path(take, target)
    return jax.tree.map(jax.numpy.asarray, params), counts


def new_rows_mask(target: Any, source: Any) -> Any:
    """1.0 where `graft_params(target, source)` put fresh zeros (a grown kernel's extra rows), 0.0 elsewhere.

    Multiplying the optimizer's updates by it trains only what the warm start added (e.g. the student's
    context rows) and keeps every weight carried over from `source` as it was.
    """
    shapes = {_path_name(p): np.shape(v) for p, v in jax.tree_util.tree_flatten_with_path(source)[0]}

    def mask(path, t):
        out = np.zeros(t.shape, np.float32)
        rows = shapes[_path_name(path)]
        if rows != t.shape:
            out[rows[0] :] = 1.0
        return jax.numpy.asarray(out)

    return jax.tree_util.tree_map_with_path(mask, target)
