"""Training demos from any supported on-disk format, selected by ``config.data.format``.

Formats: ``replay`` (this project's store, the default), ``dp_zarr`` (DP's ``pusht_cchi_v7_replay.zarr``)
and ``robomimic_hdf5`` (robomimic's ``low_dim.hdf5``). Each yields a ``Replay`` whose data holds ``obs``
(N, O) and ``action`` (N, A) float32, with per-episode metadata for the loader's filters.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from s2l_jax.data.replay_store import Replay, load_replay
from s2l_jax.data.robomimic_hdf5 import DEFAULT_OBS_KEYS, read_robomimic_hdf5
from s2l_jax.data.training_set import pusht_obs
from s2l_jax.geometry.rotation6d import axis_angle_action_to_rot6d

FORMATS = ("replay", "dp_zarr", "robomimic_hdf5")
ROBOMIMIC_TASKS = ("lift", "can", "square")
# DP's Push-T zarr: only these arrays are read (img alone is ~1 GB for the full dataset)
_DP_PUSHT_SHAPES = {"action": (2,), "state": (5,), "keypoint": (9, 2)}


def _obs_action_replay(replay: Replay, obs: np.ndarray, actions: np.ndarray) -> Replay:
    data = {"obs": np.asarray(obs, np.float32), "action": np.asarray(actions, np.float32)}
    return Replay(data, replay.episode_ends, replay.episodes)


def _robomimic(data_cfg: Mapping[str, Any]) -> Replay:
    obs_keys = tuple(data_cfg.get("obs_keys", None) or DEFAULT_OBS_KEYS)
    filter_key = data_cfg.get("filter_key", None) or None
    action_key = data_cfg.get("action_key", None) or "actions"
    if not data_cfg.get("abs_action", False):
        return read_robomimic_hdf5(data_cfg["path"], obs_keys, filter_key, action_key).to_replay()
    if action_key != "actions":  # a file that already stores absolute (pos, axis-angle, gripper) actions
        demos = read_robomimic_hdf5(data_cfg["path"], obs_keys, filter_key, action_key)
        return _obs_action_replay(demos.to_replay(), demos.obs, axis_angle_action_to_rot6d(demos.actions))
    from s2l_jax.data.robomimic_abs_actions import delta_to_abs_actions  # needs robosuite

    demos = read_robomimic_hdf5(data_cfg["path"], obs_keys, filter_key, load_states=True)
    replay = demos.to_replay()
    abs_actions = [
        delta_to_abs_actions(demos.states[sl], demos.actions[sl], demos.env_args)
        for sl in (replay.episode_slice(i) for i in range(replay.num_episodes))
    ]
    return _obs_action_replay(replay, demos.obs, np.concatenate(abs_actions))


def load_training_replay(data_cfg: Mapping[str, Any]) -> Replay:
    """The demos of ``data_cfg`` (a ``config.data``) as a Replay with ``obs`` and ``action`` arrays.

    Fields: ``path``; ``format`` (default ``replay``); for ``robomimic_hdf5`` also ``obs_keys`` (default
    DP's low-dim keys), ``filter_key`` (a ``mask/`` split, default all demos), ``abs_action`` (convert the
    delta actions to DP's 10-D absolute ones by replaying the states, which needs robosuite) and
    ``action_key`` (read already-absolute 7-D actions from that dataset instead of converting).
    """
    fmt = data_cfg.get("format", None) or "replay"
    if fmt == "replay":
        replay = load_replay(data_cfg["path"])
        return _obs_action_replay(replay, pusht_obs(replay), replay.data["action"])
    if fmt == "dp_zarr":
        replay = load_replay(data_cfg["path"], keys=list(_DP_PUSHT_SHAPES), expected_shapes=_DP_PUSHT_SHAPES)
        return _obs_action_replay(replay, pusht_obs(replay), replay.data["action"])
    if fmt == "robomimic_hdf5":
        return _robomimic(data_cfg)
    raise ValueError(f"unknown data.format {fmt!r}; valid: {FORMATS}")


def normalizer_family(config: Mapping[str, Any]) -> str:
    """``data.normalizer`` if set, else ``robomimic`` for robomimic data or tasks, else ``pusht``."""
    data_cfg = config["data"]
    if family := data_cfg.get("normalizer", None):
        return family
    task = str(config.get("task", ""))
    robomimic = data_cfg.get("format", None) == "robomimic_hdf5" or task in ROBOMIMIC_TASKS
    return "robomimic" if robomimic or task.startswith("robomimic") else "pusht"
