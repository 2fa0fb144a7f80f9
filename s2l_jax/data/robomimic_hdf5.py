"""robomimic's hdf5 demonstration layout: atomic export of episodes and validated import to training arrays.

Layout (one file)::

    data/                  attrs: env_args (JSON: env_name, type, env_kwargs), total (number of steps)
    data/demo_<i>/         attrs: num_samples, optionally model_file (the episode's MJCF XML)
        obs/<key>          (T, ...) observation before each action
        next_obs/<key>     (T, ...) observation after each action
        actions            (T, A)
        states             (T, S) flattened MuJoCo states (optional here)
        rewards, dones     (T,)
    mask/<filter>          (K,) byte strings naming demos, e.g. mask/train, mask/valid

Demos are ordered by their integer index (demo_10 after demo_9), as robomimic's loaders order them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import uuid
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import h5py
import numpy as np

from s2l_jax.data.replay_store import Replay, StoreError

# DP's low-dim RoboMimic observation, in this order (19-D Lift, 23-D Can and Square)
DEFAULT_OBS_KEYS = ("object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
_DEMO = re.compile(r"demo_(\d+)")
_ENV_ARGS_KEYS = ("env_name", "type", "env_kwargs")

Episode = Mapping[str, Any]  # {"obs": {key: (T, ...)}, "actions": (T, A), optional "next_obs", "states", ...}


@dataclasses.dataclass
class RobomimicDemos:
    """Demos read from a robomimic file: concatenated step arrays plus what identifies each demo."""

    obs: np.ndarray  # (N, O) float32, the configured obs keys concatenated in order
    actions: np.ndarray  # (N, A) float32
    episode_ends: np.ndarray  # (E,) int64
    demo_names: list[str]
    env_args: dict[str, Any]
    obs_dims: dict[str, int]  # width of each obs key inside `obs`
    states: np.ndarray | None = None  # (N, S) float64 when loaded

    def to_replay(self) -> Replay:
        """The same demos as an in-memory ``Replay`` (data ``obs``, ``action``; one metadata dict per demo)."""
        data = {"obs": self.obs, "action": self.actions}
        if self.states is not None:
            data["states"] = self.states
        return Replay(data, self.episode_ends, [{"demo": n} for n in self.demo_names])


# ---------------------------------------------------------------------------------------------- export


def episodes_from_replay(
    replay: Replay,
    obs_keys: Sequence[str] | Mapping[str, str],
    action_key: str = "action",
    state_key: str | None = None,
) -> list[dict[str, Any]]:
    """Episodes of a replay store as ``write_robomimic_hdf5`` takes them.

    ``obs_keys`` names the ``replay.data`` arrays written under ``obs/`` (a mapping renames store key →
    robomimic key); ``state_key`` names flattened sim states, if the store has them. Rewards, dones and
    success flags come from per-episode metadata where present.
    """
    rename = dict(obs_keys) if isinstance(obs_keys, Mapping) else {k: k for k in obs_keys}
    episodes = []
    for i in range(replay.num_episodes):
        ep = replay.episode(i)
        out: dict[str, Any] = {
            "obs": {dst: ep[src] for src, dst in rename.items()},
            "actions": ep[action_key],
        }
        if state_key is not None:
            out["states"] = ep[state_key]
        if "model_file" in replay.episodes[i]:
            out["model_file"] = replay.episodes[i]["model_file"]
        episodes.append(out)
    return episodes


def _next_obs(obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """obs shifted one step; the last step repeats the final observation (the one after it is unknown)."""
    return {k: np.concatenate([v[1:], v[-1:]]) for k, v in obs.items()}


def _check_episode(i: int, ep: Episode) -> int:
    if "obs" not in ep or "actions" not in ep or not ep["obs"]:
        raise ValueError(f"episode {i} needs 'actions' and a non-empty 'obs' dict, got keys {sorted(ep)}")
    n = len(ep["actions"])
    if n == 0:
        raise ValueError(f"episode {i} has no steps")
    arrays = {f"obs/{k}": v for k, v in ep["obs"].items()}
    arrays.update({f"next_obs/{k}": v for k, v in (ep.get("next_obs") or {}).items()})
    arrays.update({k: ep[k] for k in ("states", "rewards", "dones") if ep.get(k) is not None})
    for name, v in arrays.items():
        if len(v) != n:
            raise ValueError(f"episode {i}: {name} has {len(v)} rows but actions has {n}")
    return n


def write_robomimic_hdf5(
    path: str | os.PathLike,
    episodes: Iterable[Episode],
    env_args: Mapping[str, Any],
    masks: Mapping[str, Sequence[int | str]] | None = None,
    overwrite: bool = False,
    compression: str | None = "gzip",
) -> str:
    """Writes episodes (dicts, see ``Episode``) to ``path`` in robomimic's layout, as ``demo_0`` onwards.

    ``env_args`` is robomimic's env metadata (``env_name``, ``type``, ``env_kwargs``); ``masks`` maps a
    filter name to the demos it selects (episode indices or demo names). Missing ``next_obs`` is the obs
    shifted by one step, missing ``rewards`` are 0 and missing ``dones`` are 1 at the last step only. The
    file is written next to ``path`` and moved into place, so readers never see a partial file.
    """
    path = os.fspath(path)
    if missing := [k for k in _ENV_ARGS_KEYS if k not in env_args]:
        raise ValueError(f"env_args lacks {missing} (robomimic needs env_name, type and env_kwargs)")
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    episodes = list(episodes)
    if not episodes:
        raise ValueError("no episodes to write")
    lengths = [_check_episode(i, ep) for i, ep in enumerate(episodes)]
    names = [f"demo_{i}" for i in range(len(episodes))]
    mask_names = {
        k: [names[m] if isinstance(m, int | np.integer) else m for m in v] for k, v in (masks or {}).items()
    }
    for k, v in mask_names.items():
        if unknown := sorted(set(v) - set(names)):
            raise ValueError(f"mask {k!r} names demos that are not written: {unknown[:5]}")
    tmp = os.path.join(
        os.path.dirname(os.path.abspath(path)), f".{os.path.basename(path)}.{uuid.uuid4().hex}.partial"
    )
    try:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            data.attrs["env_args"] = json.dumps(dict(env_args))
            data.attrs["total"] = int(sum(lengths))
            for name, ep, n in zip(names, episodes, lengths, strict=True):
                _write_demo(data.create_group(name), ep, n, compression)
            for k, v in mask_names.items():
                f.create_dataset(f"mask/{k}", data=np.array(v, dtype="S"))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _write_demo(g: h5py.Group, ep: Episode, n: int, compression: str | None) -> None:
    put = lambda name, v: g.create_dataset(name, data=np.asarray(v), compression=compression)
    for k, v in ep["obs"].items():
        put(f"obs/{k}", v)
    for k, v in (ep.get("next_obs") or _next_obs(ep["obs"])).items():
        put(f"next_obs/{k}", v)
    put("actions", ep["actions"])
    if ep.get("states") is not None:
        put("states", ep["states"])
    put("rewards", ep["rewards"] if ep.get("rewards") is not None else np.zeros(n))
    dones = np.zeros(n, np.int64)
    dones[-1] = 1
    put("dones", ep["dones"] if ep.get("dones") is not None else dones)
    g.attrs["num_samples"] = n
    if ep.get("model_file") is not None:
        g.attrs["model_file"] = ep["model_file"]


# ---------------------------------------------------------------------------------------------- import


def demo_names(data: h5py.Group) -> list[str]:
    """``demo_<i>`` groups of ``data/`` ordered by i (other members are ignored)."""
    found = [
        (int(m.group(1)), k) for k in data if (m := _DEMO.fullmatch(k)) and isinstance(data[k], h5py.Group)
    ]
    return [k for _, k in sorted(found)]


def _open(path: str) -> h5py.File:
    if not os.path.exists(path):
        raise FileNotFoundError(f"robomimic dataset not found: {path}")
    if not h5py.is_hdf5(path):
        raise StoreError(f"{path} is not an HDF5 file (no HDF5 signature: wrong file or corrupt)")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise StoreError(f"{path} cannot be opened as HDF5 (corrupt or truncated?): {e}") from e


def _select(f: h5py.File, path: str, names: list[str], filter_key: str | None) -> list[str]:
    if filter_key is None:
        return names
    if "mask" not in f:
        raise StoreError(f"{path}: filter key {filter_key!r} requested but the file has no mask/ group")
    if filter_key not in f["mask"]:
        raise StoreError(f"{path}: unknown filter key {filter_key!r}; mask/ has {sorted(f['mask'])}")
    chosen = {m.decode() if isinstance(m, bytes) else str(m) for m in f["mask"][filter_key][()]}
    if unknown := sorted(chosen - set(names)):
        raise StoreError(f"{path}: mask/{filter_key} names demos missing from data/: {unknown[:5]}")
    return [n for n in names if n in chosen]


def _read_demo(g: h5py.Group, where: str, obs_keys: Sequence[str], action_key: str, states: bool):
    def get(key: str) -> np.ndarray:
        if key not in g:
            have = sorted(g["obs"]) if key.startswith("obs/") and "obs" in g else sorted(g)
            raise StoreError(f"{where} has no {key!r} (it has {have})")
        return np.asarray(g[key][()])

    actions = get(action_key)
    n = len(actions)
    parts = [get(f"obs/{k}") for k in obs_keys]
    arrays = {action_key: actions, **{f"obs/{k}": p for k, p in zip(obs_keys, parts, strict=True)}}
    if states:
        arrays["states"] = get("states")
    for name, v in arrays.items():
        if v.ndim == 0 or len(v) != n:
            raise StoreError(
                f"{where}: {name} has {len(v) if v.ndim else 'no'} rows but {action_key} has {n}"
            )
    declared = g.attrs.get("num_samples")
    if declared is not None and int(declared) != n:
        raise StoreError(f"{where}: attribute num_samples = {int(declared)} but {action_key} has {n} rows")
    if n == 0:
        raise StoreError(f"{where} has no steps")
    return [p.reshape(n, -1) for p in parts], actions.reshape(n, -1), arrays.get("states")


def read_robomimic_hdf5(
    path: str | os.PathLike,
    obs_keys: Sequence[str] = DEFAULT_OBS_KEYS,
    filter_key: str | None = None,
    action_key: str = "actions",
    load_states: bool = False,
) -> RobomimicDemos:
    """Reads a robomimic ``low_dim.hdf5`` into concatenated training arrays, validating every demo.

    Args:
      path: the hdf5 file.
      obs_keys: ``obs/<key>`` arrays concatenated (flattened per step) into ``obs``, in this order.
      filter_key: a ``mask/<filter_key>`` split (e.g. ``train``); None reads every demo.
      action_key: the per-demo action dataset (robomimic's converted files also carry ``actions_abs``).
      load_states: also read ``states`` (needed to convert delta actions to absolute ones).
    """
    path = os.fspath(path)
    with _open(path) as f:
        try:
            return _read(f, path, tuple(obs_keys), filter_key, action_key, load_states)
        except (OSError, KeyError, RuntimeError) as e:  # h5py's errors for unreadable parts of a bad file
            raise StoreError(f"{path}: cannot read the file (corrupt or truncated?): {e}") from e


def _read(f: h5py.File, path: str, obs_keys, filter_key, action_key, load_states) -> RobomimicDemos:
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise StoreError(f"{path} has no 'data' group (a robomimic file holds data/demo_<i>/...)")
    if not obs_keys:
        raise ValueError("obs_keys is empty")
    names = _select(f, path, demo_names(f["data"]), filter_key)
    if not names:
        what = f"mask/{filter_key} selects no demos" if filter_key else "data/ holds no demo_<i> groups"
        raise StoreError(f"{path}: empty dataset ({what})")
    try:
        env_args = json.loads(f["data"].attrs.get("env_args", "{}"))
    except json.JSONDecodeError as e:
        raise StoreError(f"{path}: data.attrs['env_args'] is not valid JSON: {e}") from e
    obs, actions, states, dims = [], [], [], None
    for name in names:
        parts, act, st = _read_demo(
            f["data"][name], f"{path}: data/{name}", obs_keys, action_key, load_states
        )
        widths = {k: p.shape[1] for k, p in zip(obs_keys, parts, strict=True)}
        dims = dims or widths
        first_width = actions[0].shape[1] if actions else act.shape[1]
        if widths != dims or act.shape[1] != first_width:
            raise StoreError(
                f"{path}: data/{name} has obs widths {widths} and action width {act.shape[1]}, unlike the "
                f"first demo's {dims} and {first_width}"
            )
        obs.append(np.concatenate(parts, axis=1).astype(np.float32))
        actions.append(act.astype(np.float32))
        if load_states:
            states.append(np.asarray(st, np.float64))
    return RobomimicDemos(
        obs=np.concatenate(obs),
        actions=np.concatenate(actions),
        episode_ends=np.cumsum([len(a) for a in actions]).astype(np.int64),
        demo_names=names,
        env_args=env_args,
        obs_dims=dict(dims),
        states=np.concatenate(states) if load_states else None,
    )
