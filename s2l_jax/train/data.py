"""A training run's data: the configured store's selected episodes (plus any extra stores), and the
per-step windows left after dropping those where the agent hovers."""

from __future__ import annotations

import ml_collections
import numpy as np

from s2l_jax.data.dataset_formats import load_training_replay
from s2l_jax.data.sequences import still_steps


def load_demos(config: ml_collections.ConfigDict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs (N, O), actions (N, A), episode_ends) of the configured store's selected episodes.

    `data.format` picks the reader (see `load_training_replay`). `data.min_score` keeps episodes whose
    recorded score reaches it; `data.max_episodes` keeps the first n. `data.stall_tail_steps` drops that
    many final steps of every episode flagged `stalled` (teacher rollouts stopped by the stall rule end in
    exactly `stall_patience` decisions without progress, which a student should not imitate); an
    episode left shorter than `data.min_episode_steps` is dropped. `data.extra_paths` names further
    stores of the same format whose episodes are appended whole, unfiltered (a student trained on the
    teacher's rollouts plus the expert demos, say).
    """
    obs, actions, ends = _load_selected(config)
    extra = tuple(config.data.extra_paths)
    if not extra:
        return obs, actions, ends
    obs_parts, action_parts, lengths = [obs], [actions], [np.diff(ends, prepend=0)]
    for path in extra:
        replay = load_training_replay({**config.data.to_dict(), "path": path})
        obs_parts.append(replay.data["obs"])
        action_parts.append(replay.data["action"])
        lengths.append(np.diff(replay.episode_ends, prepend=0))
    return np.concatenate(obs_parts), np.concatenate(action_parts), np.cumsum(np.concatenate(lengths))


def _load_selected(config: ml_collections.ConfigDict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    replay = load_training_replay(config.data)
    obs, actions = replay.data["obs"], replay.data["action"]
    keep = np.arange(replay.num_episodes)
    min_score = config.data.min_score
    if min_score is not None:
        keep = np.array([i for i in keep if replay.episodes[i].get("score", 1.0) >= min_score], np.int64)
    n = config.data.max_episodes or len(keep)
    keep = keep[:n]
    if len(keep) == 0:
        raise ValueError(f"no episodes of {config.data.path} pass the data filters (min_score={min_score})")
    slices = [replay.episode_slice(int(i)) for i in keep]
    tail = int(config.data.stall_tail_steps)
    if tail:
        min_len = int(config.data.min_episode_steps)
        stalled = [bool(replay.episodes[int(i)].get("stalled", False)) for i in keep]
        slices = [slice(sl.start, sl.stop - tail) if st else sl for sl, st in zip(slices, stalled)]
        slices = [sl for sl in slices if sl.stop - sl.start >= min_len]
        if not slices:
            raise ValueError(
                f"no episodes of {config.data.path} are left after trimming stalled tails ({tail} steps)"
            )
    ends = np.cumsum([sl.stop - sl.start for sl in slices])
    return np.concatenate([obs[sl] for sl in slices]), np.concatenate([actions[sl] for sl in slices]), ends


def drop_still_windows(
    data: dict[str, np.ndarray],
    obs: np.ndarray,
    ends: np.ndarray,
    data_config: ml_collections.ConfigDict,
) -> tuple[dict[str, np.ndarray], int]:
    """Drops per-step training windows where the agent hovers; returns the kept windows and the count dropped.

    `data.drop_still_px` > 0 turns it on: the windows of steps t after which the point at obs dims
    `data.still_dims` (Push-T's agent: 18 and 19)
    moves less than that many units over the next `data.still_steps` steps (see `sequences.still_steps`).
    Only per-step (student) windows are filtered.
    """
    min_motion = float(data_config.drop_still_px)
    if min_motion <= 0:
        return data, 0
    dims = list(data_config.still_dims)
    if not dims or max(dims) >= obs.shape[1]:
        raise ValueError(
            f"data.drop_still_px needs data.still_dims within the obs's {obs.shape[1]} dims, got {dims}"
        )
    n = next(iter(data.values())).shape[0]
    if n != len(obs):
        raise ValueError(
            f"data.drop_still_px filters per-step (student) windows, one per step; got {n} windows for {len(obs)} steps"
        )
    keep = ~still_steps(obs[:, dims], ends, int(data_config.still_steps), min_motion)
    if not keep.any():
        raise ValueError(f"data.drop_still_px={min_motion} drops every training window")
    return {k: v[keep] for k, v in data.items()}, int(n - keep.sum())
