"""Demonstration stores, loaders, sequence windows and normalizers."""

from s2l_jax.data.normalizer import Normalizer, concat, global_abs_max, identity, min_max
from s2l_jax.data.replay_store import Replay, ReplayWriter, StoreError, load_replay
from s2l_jax.data.sequences import (
    context_windows,
    gather_windows,
    make_window_indices,
    window_source_indices,
)

__all__ = [
    "Normalizer",
    "Replay",
    "ReplayWriter",
    "StoreError",
    "concat",
    "context_windows",
    "gather_windows",
    "global_abs_max",
    "identity",
    "load_replay",
    "make_window_indices",
    "min_max",
    "window_source_indices",
]
