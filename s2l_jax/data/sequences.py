"""Vectorised training windows over concatenated episodes: DP sequence windows and student contexts."""

from __future__ import annotations

import numpy as np


def _episode_bounds(episode_ends: np.ndarray, num_steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(starts, lengths) of each episode, validating that ends are strictly increasing and positive."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    if ends.ndim != 1:
        raise ValueError(f"episode_ends must be 1-D, got shape {ends.shape}")
    lengths = np.diff(ends, prepend=0)
    if np.any(lengths <= 0):
        raise ValueError(f"episode_ends must be strictly increasing and positive, got {ends}")
    if num_steps is not None and len(ends) and ends[-1] != num_steps:
        raise ValueError(f"episode_ends[-1] = {ends[-1]} but the array has {num_steps} steps")
    return ends - lengths, lengths


def make_window_indices(
    episode_ends: np.ndarray,
    horizon: int,
    pad_before: int = 0,
    pad_after: int = 0,
    episode_mask: np.ndarray | None = None,
) -> np.ndarray:
    """All length-``horizon`` windows over the episodes, DP SequenceSampler style.

    For each (unmasked) episode of length L, window starts run from ``-pad_before`` to
    ``L - horizon + pad_after`` relative to the episode start (none if that range is empty). Pads are
    clamped to ``[0, horizon - 1]`` like DP, so every window holds at least one real frame.

    Returns:
      ``(M, 4)`` int64 rows ``[buffer_start, buffer_end, sample_start, sample_end]``: the real frames
      ``buffer[buffer_start:buffer_end]`` fill window slots ``sample_start:sample_end``; slots before/after
      repeat the first/last real frame (see ``gather_windows``). Windows are ordered by episode, then start.
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    pad_before = min(max(pad_before, 0), horizon - 1)
    pad_after = min(max(pad_after, 0), horizon - 1)
    starts, lengths = _episode_bounds(episode_ends)
    if episode_mask is not None:
        keep = np.asarray(episode_mask, dtype=bool)
        if keep.shape != starts.shape:
            raise ValueError(f"episode_mask has shape {keep.shape}, expected {starts.shape}")
        starts, lengths = starts[keep], lengths[keep]
    counts = np.maximum(lengths - horizon + pad_after + pad_before + 1, 0)
    first_window = np.cumsum(counts) - counts
    ep_start, ep_len = np.repeat(starts, counts), np.repeat(lengths, counts)
    # start of each window relative to its episode, possibly negative (left padding)
    rel = np.arange(counts.sum(), dtype=np.int64) - np.repeat(first_window, counts) - pad_before
    buffer_start = np.maximum(rel, 0) + ep_start
    buffer_end = np.minimum(rel + horizon, ep_len) + ep_start
    sample_start = buffer_start - (rel + ep_start)
    sample_end = horizon - ((rel + horizon + ep_start) - buffer_end)
    return np.stack([buffer_start, buffer_end, sample_start, sample_end], axis=1).astype(np.int64)


def window_source_indices(indices: np.ndarray, horizon: int) -> np.ndarray:
    """``(M, horizon)`` buffer row of every window slot, with padding slots pointing at the edge frames."""
    indices = np.asarray(indices, dtype=np.int64)
    buffer_start, buffer_end, sample_start = indices[:, 0:1], indices[:, 1:2], indices[:, 2:3]
    virtual = buffer_start - sample_start + np.arange(horizon, dtype=np.int64)  # row each slot would read
    return np.clip(virtual, buffer_start, buffer_end - 1)


def gather_windows(array: np.ndarray, indices: np.ndarray, horizon: int) -> np.ndarray:
    """``(M, horizon, ...)`` windows of ``array`` (N, ...) for ``make_window_indices`` rows.

    Padding slots repeat the episode's first frame (before ``sample_start``) or last frame (from
    ``sample_end``), which is what DP's sampler does. One fancy-indexing gather, no Python loop.
    """
    return np.asarray(array)[window_source_indices(indices, horizon)]


def context_windows(
    actions: np.ndarray, episode_ends: np.ndarray, context: int, horizon: int, offset: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Student training windows: one per env step t, over the commanded action stream.

    Args:
      actions: ``(N, A)`` commanded actions of all episodes, concatenated.
      episode_ends: ``(E,)`` cumulative ends, ``episode_ends[-1] == N``.
      context: c, the number of previous actions given to the student (0 allowed).
      horizon: h, the number of actions in the label.
      offset: the label's slot of the current step's action (``PolicySpec.action_offset``, the slot a
        policy executes first): the label starts ``offset`` steps before t, as a DP chunk window does.

    Returns:
      ``ctx (N, c, A)``: ``a_{t-c} .. a_{t-1}``; slots before the episode start repeat the episode's first
      action and are False in ``ctx_mask (N, c)``. ``label (N, h, A)``: ``a_{t-offset} .. a_{t-offset+h-1}``,
      so ``label[:, offset]`` is ``a_t``; slots before the episode start repeat its first action and slots
      past its end its last (no mask, as DP pads its action targets). Row m is step m, so observations
      pair up as ``obs[m]``.
    """
    if context < 0 or horizon < 1:
        raise ValueError(f"need context >= 0 and horizon >= 1, got context={context}, horizon={horizon}")
    if not 0 <= offset < horizon:
        raise ValueError(f"need 0 <= offset < horizon, got offset={offset}, horizon={horizon}")
    actions = np.asarray(actions)
    starts, lengths = _episode_bounds(episode_ends, num_steps=len(actions))
    step_start = np.repeat(starts, lengths)[:, None]
    step_last = np.repeat(starts + lengths - 1, lengths)[:, None]
    t = np.arange(len(actions), dtype=np.int64)[:, None]
    ctx_idx = t - context + np.arange(context, dtype=np.int64)
    ctx_mask = ctx_idx >= step_start
    ctx = actions[np.maximum(ctx_idx, step_start)]
    label_idx = t - offset + np.arange(horizon, dtype=np.int64)
    label = actions[np.clip(label_idx, step_start, step_last)]
    return ctx, ctx_mask, label


def still_steps(positions: np.ndarray, episode_ends: np.ndarray, steps: int, min_motion: float) -> np.ndarray:
    """``(N,)`` bool: True where the point ``positions`` (N, D) moves less than ``min_motion`` between step
    t and step t + ``steps`` of the same episode (hovering). Steps closer than ``steps`` to their episode's
    end are never flagged: an episode that ends on success stops there, and that is not hovering."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    positions = np.asarray(positions, np.float64)
    starts, lengths = _episode_bounds(episode_ends, num_steps=len(positions))
    last = np.repeat(starts + lengths - 1, lengths)
    t = np.arange(len(positions), dtype=np.int64)
    ahead = t + steps
    full = ahead <= last
    moved = np.linalg.norm(positions[np.minimum(ahead, last)] - positions, axis=-1)
    return full & (moved < min_motion)
