"""Demonstration store in Diffusion Policy's zarr layout, with atomic, resumable appends.

On-disk layout (a zarr format-2 directory store, so DP's zarr-2 ``ReplayBuffer`` reads it as is)::

    X.zarr/data/<key>          (N, ...)  step-aligned arrays, episodes concatenated on axis 0 (DP layout)
    X.zarr/meta/episode_ends   (E,) int64 cumulative ends of the episodes in data/ (DP layout)
    X.zarr/extra/<key>         (N_key, ...) per-episode arrays whose length is not the step count
                               (chosen chunk per decision, candidates), concatenated on axis 0
    X.zarr/meta/<key>_ends     (E,) int64 cumulative ends of extra/<key> (non-decreasing: may be empty)
    X.zarr/meta/.zattrs        {"s2l_replay": record}, the commit record:
                               {"format", "version", "spec": {"data"|"extra": {key: {"dtype", "shape"}}},
                                "episodes": [per-episode metadata dict, one per committed episode],
                                "all_chunks": true when every chunk was written, zeros included}

``extra/`` lives outside ``data/`` because DP's ReplayBuffer asserts every ``data/`` array has
``episode_ends[-1]`` rows. Per-episode metadata (seed, success, score, source, anything JSON-serializable)
sits in the record. Arrays are Blosc/zstd-compressed (numcodecs ``blosc``, a zarr-v2 standard codec) in
chunks of at most ``chunk_steps`` rows and about ``chunk_bytes`` bytes.

Commit protocol of ``ReplayWriter.append``: (1) validate everything in memory; (2) grow each array and
write the new rows after the committed ends; (3) append to the ``*_ends`` arrays; (4) replace
``meta/.zattrs`` with a record listing the new episode, by write-temp-then-``os.replace``. Step 4 is the
commit: the number of committed episodes E is the record's episode count, and only ``ends[:E]`` and the
rows before ``ends[E-1]`` count. A process killed before step 4 leaves rows/ends past the committed
lengths; readers ignore them and the next writer truncates them. Steps 2–3 rewrite the chunk shared with
the last committed episode, which is safe because zarr >= 3.1.3's LocalStore replaces every chunk and
``.zarray`` file atomically (temp file + rename): a chunk holds either its old or its new bytes, and both
contain the committed prefix. This protects against process death, not power loss (nothing is fsynced).
After a crash, ``ReplayWriter(path).close()`` truncates the tail so DP's strict reader accepts the store.

zarr reads a missing chunk as its fill value, so a deleted chunk file would pass for rows of zeros. Stores
this writer created write every chunk (zeros included) and say so in the record (``all_chunks``);
``load_replay`` then checks that each chunk under the committed rows is on disk. Stores written before
that, and DP's, cannot be checked this way: ``load_replay`` warns (``UncheckedStore``) of each array of
theirs with a missing chunk file. The writer also marks the store's root ``.zattrs`` (``MARKER_KEY``) with
its first record, so a store of ours whose record was lost is refused as damaged rather than read as DP's.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import re
import shutil
import uuid
import warnings
from collections.abc import Iterable, Mapping
from typing import Any

import numcodecs
import numpy as np
import zarr

from s2l_jax.io.lock import LockHeld

RECORD_KEY = "s2l_replay"
# in the store's root .zattrs, written with its first record: a store this writer made, so that a store
# whose record (meta/.zattrs) is gone is told from DP's (which has none) and refused as damaged
MARKER_KEY = "s2l_replay_store"
_VERSION = 1
_ALLOWED_KINDS = "biuf"  # plain numeric/bool: anything else needs codecs DP's readers may lack


class StoreError(ValueError):
    """A replay store on disk is malformed (missing node, inconsistent lengths, wrong shapes)."""


# ------------------------------------------------------------------------------------------------ reading


@dataclasses.dataclass
class Replay:
    """An in-memory replay: step arrays, their episode ends, metadata, and optional ragged extras."""

    data: dict[str, np.ndarray]
    episode_ends: np.ndarray
    episodes: list[dict[str, Any]]
    extras: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    extra_ends: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def num_steps(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_ends, prepend=0)

    def episode_slice(self, i: int) -> slice:
        """Rows of ``data`` that belong to episode ``i`` (negative ``i`` counts from the end)."""
        return _slice(self.episode_ends, i)

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """Step arrays and extras of episode ``i``, keyed by name (step and extra names are disjoint)."""
        out = {k: v[self.episode_slice(i)] for k, v in self.data.items()}
        out.update({k: v[_slice(self.extra_ends[k], i)] for k, v in self.extras.items()})
        return out

    def meta_values(self, key: str, default: Any = None) -> list[Any]:
        """One metadata field over all episodes (``default`` where an episode lacks it)."""
        return [ep.get(key, default) for ep in self.episodes]


def _slice(ends: np.ndarray, i: int) -> slice:
    i = range(len(ends))[i]  # raises IndexError and resolves negative indices
    return slice(int(ends[i - 1]) if i > 0 else 0, int(ends[i]))


def _open_group(path: str | os.PathLike, mode: str) -> zarr.Group:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"replay store not found: {path}")
    try:
        return zarr.open_group(path, mode=mode)
    except Exception as e:  # zarr raises several types for "not a group"; one error type for callers
        raise StoreError(f"{path} is not a zarr store ({type(e).__name__}: {e})") from e


def _check_chunks_on_disk(arr: zarr.Array, folder: str, rows: int, what: str) -> None:
    """Raises a StoreError naming the first chunk file under the first `rows` rows of `arr` that is missing."""
    if not os.path.isdir(folder) or rows == 0:
        return
    grid = [range(-(-rows // arr.chunks[0]))] + [
        range(-(-s // c)) for s, c in zip(arr.shape[1:], arr.chunks[1:])
    ]
    for coords in itertools.product(*grid):
        key = arr.metadata.encode_chunk_key(coords)
        if not os.path.exists(os.path.join(folder, key)):
            first = coords[0] * arr.chunks[0]
            raise StoreError(
                f"{what}: chunk file {key} (rows {first}..{min(rows, first + arr.chunks[0]) - 1}) is missing; "
                "the store is damaged"
            )


def _read_record(root: zarr.Group, where: str = "") -> dict[str, Any] | None:
    record = dict(root["meta"].attrs).get(RECORD_KEY) if "meta" in root else None
    if record is not None and record.get("version") != _VERSION:
        raise StoreError(f"unsupported replay record version {record.get('version')!r}")
    if record is None and dict(root.attrs).get(MARKER_KEY):
        raise StoreError(
            f"{where or root.store}: its record (meta/.zattrs, key {RECORD_KEY!r}) is missing, though "
            "ReplayWriter made this store: its episodes' metadata and its damage checks are lost, so the "
            "store is damaged; restore meta/.zattrs from a copy, or collect it again"
        )
    return record


def _warn_unchecked_chunks(root: zarr.Group, where: str, group: str, k: str, rows: int) -> None:
    """A store without a record (DP's, or one made before records) cannot say whether all its chunks were
    written: a missing chunk file reads as zeros. Warns once per array that has one."""
    try:
        _check_chunks_on_disk(root[group][k], os.path.join(where, group, k), rows, f"{where}: {group}/{k}")
    except StoreError as e:
        warnings.warn(
            f"{e.args[0].removesuffix('; the store is damaged')}: it reads as zeros (the store has no record "
            "saying every chunk was written, so this may be an all-zero chunk or damage)",
            UncheckedStore,
            stacklevel=4,
        )


class UncheckedStore(UserWarning):
    """A replay store without a record holds rows that read as fill values from missing chunk files."""


def _read_ends(meta: zarr.Group, name: str, committed: int | None, strict: bool, where: str) -> np.ndarray:
    """Ends array ``meta/<name>``; ``committed`` episodes if a record says so, else all of it."""
    if name not in meta:
        raise StoreError(f"{where}: meta/{name} is missing (a replay store needs cumulative episode ends)")
    ends = np.asarray(meta[name][:])
    if ends.ndim != 1 or ends.dtype.kind not in "iu":
        raise StoreError(f"{where}: meta/{name} must be a 1-D integer array, got {ends.dtype} {ends.shape}")
    if committed is not None:
        if len(ends) < committed:
            raise StoreError(f"{where}: meta/{name} has {len(ends)} entries, the record commits {committed}")
        ends = ends[:committed]
    steps = np.diff(ends, prepend=0)
    bad = np.flatnonzero(steps <= 0 if strict else steps < 0)
    if bad.size:
        rule = "strictly increasing and positive" if strict else "non-decreasing and non-negative"
        raise StoreError(
            f"{where}: meta/{name} must be {rule}; entry {bad[0]} is {ends[bad[0]]} after "
            f"{ends[bad[0] - 1] if bad[0] else 0}"
        )
    return ends.astype(np.int64)


def _check_length(arr: zarr.Array, name: str, end: int, tail_ok: bool, where: str) -> None:
    n = arr.shape[0] if arr.ndim else 0
    if n < end or (n > end and not tail_ok):
        raise StoreError(
            f"{where}: {name} has {n} rows but the episode ends say {end} (truncated or inconsistent store)"
        )


def load_replay(
    path: str | os.PathLike,
    keys: Iterable[str] | None = None,
    *,
    required_keys: Iterable[str] = (),
    expected_shapes: Mapping[str, tuple[int | None, ...]] | None = None,
) -> Replay:
    """Loads a replay store (ours or DP's) into memory, validating its structure.

    Args:
      path: the ``X.zarr`` directory.
      keys: names to load from ``data/`` or ``extra/`` (default: all); a missing one is an error.
      required_keys: names that must exist, whether loaded or not.
      expected_shapes: trailing (per-step) shape per key; ``None`` entries match any size.
    """
    where = os.fspath(path)
    root = _open_group(path, mode="r")
    for group in ("data", "meta"):
        if group not in root:
            raise StoreError(f"{where}: group {group}/ is missing (need data/<key> and meta/episode_ends)")
    record = _read_record(root, where)
    committed = None if record is None else len(record["episodes"])
    if "episode_ends" in root["meta"]:
        # episode ends are positive, so no chunk of them is ever left unwritten as all fill value: a
        # missing one is damage in any store (ours or DP's), which zarr would read as zeros
        arr = root["meta"]["episode_ends"]
        rows = committed if committed is not None else (arr.shape[0] if arr.ndim else 0)
        _check_chunks_on_disk(
            arr, os.path.join(where, "meta", "episode_ends"), rows, f"{where}: meta/episode_ends"
        )
    ends = _read_ends(root["meta"], "episode_ends", committed, strict=True, where=where)
    if record is None:
        step_keys = sorted(root["data"].array_keys())
        extra_keys: list[str] = []
        episodes: list[dict[str, Any]] = [{} for _ in range(len(ends))]
    else:
        spec = record["spec"] or {"data": {}, "extra": {}}
        step_keys, extra_keys = sorted(spec["data"]), sorted(spec["extra"])
        episodes = [dict(ep) for ep in record["episodes"]]
    available = set(step_keys) | set(extra_keys)
    wanted = set(keys) if keys is not None else available
    if missing := sorted((wanted | set(required_keys)) - available):
        raise StoreError(f"{where}: required key {missing[0]!r} is missing (store has {sorted(available)})")

    def check(group: str, k: str, end: int) -> zarr.Array:
        try:
            arr = root[group][k]
        except KeyError:
            raise StoreError(f"{where}: {group}/{k} is missing (the store's record lists it)") from None
        except Exception as e:  # a corrupt .zarray, say
            raise StoreError(f"{where}: cannot open {group}/{k} ({type(e).__name__}: {e})") from e
        _check_length(arr, f"{group}/{k}", end, tail_ok=record is not None, where=where)
        if record is not None and record.get("all_chunks"):
            _check_chunks_on_disk(arr, os.path.join(where, group, k), end, f"{where}: {group}/{k}")
        elif record is None:
            _warn_unchecked_chunks(root, where, group, k, end)
        want, got = (expected_shapes or {}).get(k), tuple(arr.shape[1:])
        if want is not None and (len(want) != len(got) or any(w not in (None, g) for w, g in zip(want, got))):
            raise StoreError(f"{where}: {group}/{k} has trailing shape {got}, expected {tuple(want)}")
        return arr

    # every array is checked (metadata only), so a truncated store fails even if that key is not loaded
    n = int(ends[-1]) if len(ends) else 0
    data = {k: check("data", k, n) for k in step_keys}
    extra_ends = {k: _read_ends(root["meta"], f"{k}_ends", committed, False, where) for k in extra_keys}
    extra_n = {k: int(e[-1]) if len(e) else 0 for k, e in extra_ends.items()}
    extras = {k: check("extra", k, extra_n[k]) for k in extra_keys}

    def read(arr: zarr.Array, end: int) -> np.ndarray:
        try:
            return np.asarray(arr[:end])
        except Exception as e:  # undecodable chunk bytes
            raise StoreError(
                f"{where}: cannot read {arr.path} ({type(e).__name__}: {e}); the store is damaged"
            ) from e

    return Replay(
        data={k: read(a, n) for k, a in data.items() if k in wanted},
        episode_ends=ends,
        episodes=episodes,
        extras={k: read(a, extra_n[k]) for k, a in extras.items() if k in wanted},
        extra_ends={k: e for k, e in extra_ends.items() if k in wanted},
    )


# ------------------------------------------------------------------------------------------------ writing


def _require_atomic_zarr() -> None:
    version = tuple(int(p) for p in re.findall(r"\d+", zarr.__version__)[:3])
    if version < (3, 1, 3):
        raise RuntimeError(
            f"ReplayWriter needs zarr >= 3.1.3 (atomic chunk writes in LocalStore); found {zarr.__version__}"
        )


def _to_json(meta: Mapping[str, Any]) -> dict[str, Any]:
    def convert(x: Any) -> Any:
        if isinstance(x, np.generic | np.ndarray):
            return x.tolist()
        raise TypeError(f"{type(x).__name__} is not JSON-serializable")

    if not isinstance(meta, Mapping) or not all(isinstance(k, str) for k in meta):
        raise ValueError(f"episode metadata must be a dict with str keys, got {meta!r}")
    try:
        return json.loads(json.dumps(dict(meta), default=convert))
    except (TypeError, ValueError) as e:
        raise ValueError(f"episode metadata is not JSON-serializable: {e}") from e


def _make_spec(arrays: Mapping[str, np.ndarray], what: str) -> dict[str, dict[str, Any]]:
    spec = {}
    for k, a in arrays.items():
        if not k or "/" in k or k.startswith(".") or k == "episode":
            raise ValueError(f"{what} key {k!r} is not a valid array name")
        if a.ndim < 1 or a.dtype.kind not in _ALLOWED_KINDS:
            raise ValueError(
                f"{what} key {k!r}: need a numeric array with a time axis, got {a.dtype} {a.shape}"
            )
        spec[k] = {"dtype": a.dtype.str, "shape": list(a.shape[1:])}
    return spec


def _conform(arrays: Mapping[str, np.ndarray], spec: Mapping[str, Any], what: str) -> dict[str, np.ndarray]:
    missing, unexpected = sorted(set(spec) - set(arrays)), sorted(set(arrays) - set(spec))
    if missing or unexpected:
        raise ValueError(f"{what} keys differ from the store's: missing {missing}, unexpected {unexpected}")
    out = {}
    for k, s in spec.items():
        a, dtype, trail = arrays[k], np.dtype(s["dtype"]), tuple(s["shape"])
        if a.ndim < 1 or a.shape[1:] != trail:
            raise ValueError(f"{what} key {k!r}: shape {a.shape} does not match the store's (T, *{trail})")
        if not np.can_cast(a.dtype, dtype, "same_kind"):
            raise ValueError(f"{what} key {k!r}: dtype {a.dtype} cannot be stored as the store's {dtype}")
        out[k] = a.astype(dtype, copy=False)
    return out


class ReplayWriter:
    """Appends episodes to a replay store atomically; reopening resumes after the last committed one.

    Not safe for concurrent writers: an exclusive ``flock`` on the store directory enforces one at a time.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        overwrite: bool = False,
        chunk_steps: int = 1000,
        chunk_bytes: int = 8 << 20,
        compressor: numcodecs.abc.Codec | None = None,
    ):
        _require_atomic_zarr()
        self.path = os.fspath(path)
        self._chunk_steps, self._chunk_bytes = chunk_steps, chunk_bytes
        self._compressor = compressor or numcodecs.Blosc(
            cname="zstd", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE
        )
        if overwrite and os.path.exists(self.path):
            os.close(self._lock())  # refuse to delete a store another writer is filling
            shutil.rmtree(self.path)
        fresh = not os.path.exists(self.path) or (os.path.isdir(self.path) and not os.listdir(self.path))
        if fresh:
            root = zarr.open_group(self.path, mode="w", zarr_format=2)
            for name in ("data", "meta", "extra"):
                root.require_group(name)
            self._new_array(root["meta"], "episode_ends", np.dtype(np.int64), ())
        self._lock_fd = self._lock()
        try:
            self._root = _open_group(self.path, mode="r+")
            self._marked = bool(dict(self._root.attrs).get(MARKER_KEY))
            meta_attrs = self._root["meta"].attrs.items() if "meta" in self._root else []
            self._meta_attrs = {k: v for k, v in meta_attrs if k != RECORD_KEY}  # kept across commits
            self._spec, self._episodes = self._load_or_adopt()
            self._repair()
        except BaseException:
            self.close()
            raise

    # -- public API

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def num_steps(self) -> int:
        return self._n

    def completed(self, key: str = "seed") -> set[Any]:
        """Values of metadata field ``key`` over committed episodes (episodes without it are skipped)."""
        return {ep[key] for ep in self._episodes if key in ep}

    def completed_seeds(self) -> set[int]:
        """Seeds of committed episodes, so a generator can skip work that is already stored."""
        return {int(s) for s in self.completed("seed")}

    def append(
        self,
        episode: Mapping[str, np.ndarray],
        meta: Mapping[str, Any] | None = None,
        extras: Mapping[str, np.ndarray] | None = None,
    ) -> int:
        """Stores one episode and commits it; returns its index. Once this returns, the episode survives.

        Args:
          episode: step-aligned arrays (T, ...) with T >= 1, the same key set/dtype/trailing shape as the
            first episode (dtypes are cast within their kind, e.g. float64 -> float32).
          meta: JSON-serializable per-episode metadata (by convention seed, success, score, source).
          extras: arrays with their own length (may be 0), e.g. chosen chunks (D, H, A) per decision.
        """
        if self._lock_fd is None:
            raise ValueError(f"ReplayWriter for {self.path} is closed")
        steps = {k: np.asarray(v) for k, v in episode.items()}
        extra = {k: np.asarray(v) for k, v in (extras or {}).items()}
        record_meta = _to_json(meta or {})
        spec = self._spec or {"data": _make_spec(steps, "episode"), "extra": _make_spec(extra, "extras")}
        if not spec["data"]:
            raise ValueError("an episode needs at least one step-aligned array")
        if clash := sorted(set(spec["data"]) & set(spec["extra"])):
            raise ValueError(f"names used both as step and extra keys: {clash}")
        steps = _conform(steps, spec["data"], "episode")
        extra = _conform(extra, spec["extra"], "extras")
        lengths = {k: v.shape[0] for k, v in steps.items()}
        if len(set(lengths.values())) != 1 or min(lengths.values()) < 1:
            raise ValueError(f"step arrays need one common length T >= 1, got {lengths}")
        if self._spec is None:  # the first episode fixes the arrays; create (or recreate) them now
            for group, sub in (("data", steps), ("extra", extra)):
                for k, v in sub.items():
                    self._new_array(self._root[group], k, v.dtype, v.shape[1:])
            for k in extra:
                self._new_array(self._root["meta"], f"{k}_ends", np.dtype(np.int64), ())
            self._extra_n = dict.fromkeys(extra, 0)

        e = len(self._episodes)
        t = next(iter(lengths.values()))
        with zarr.config.set({"array.write_empty_chunks": True}):  # every chunk on disk (`all_chunks`)
            for k, v in steps.items():
                _write_rows(self._root["data"][k], self._n, v)
            for k, v in extra.items():
                _write_rows(self._root["extra"][k], self._extra_n[k], v)
            _write_rows(self._root["meta"]["episode_ends"], e, np.array([self._n + t], np.int64))
            for k, v in extra.items():
                ends = np.array([self._extra_n[k] + len(v)], np.int64)
                _write_rows(self._root["meta"][f"{k}_ends"], e, ends)
        self._commit(spec, [*self._episodes, record_meta])
        # in-memory state changes only after the commit, so a failed append can simply be retried
        self._spec, self._episodes = spec, [*self._episodes, record_meta]
        self._n += t
        for k, v in extra.items():
            self._extra_n[k] += len(v)
        return e

    def close(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> ReplayWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals

    def _lock(self) -> int:
        fd = os.open(self.path, os.O_RDONLY)
        try:
            import fcntl  # POSIX only; elsewhere concurrent writers are simply not detected

            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:
            pass
        except BlockingIOError:
            os.close(fd)
            raise LockHeld(
                f"another ReplayWriter holds {self.path} (another process is writing to it); wait for it to "
                "finish, or pass another --out"
            ) from None
        return fd

    def _load_or_adopt(self) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
        record = _read_record(self._root, self.path)
        if record is not None:
            self._all_chunks = bool(record.get("all_chunks", False))
            return record["spec"], [dict(ep) for ep in record["episodes"]]
        # no record: a fresh store, one killed before its first record, or DP's (adopted, empty metadata)
        replay = load_replay(self.path, keys=[])  # validates ends against every data/ array
        spec = None
        if replay.num_episodes:
            data = self._root["data"]
            spec = {"data": {k: {"dtype": data[k].dtype.str, "shape": list(data[k].shape[1:])}
                             for k in data.array_keys()}, "extra": {}}  # fmt: skip
            self._root.require_group("extra")
        episodes: list[dict[str, Any]] = [{} for _ in range(replay.num_episodes)]
        self._all_chunks = replay.num_episodes == 0  # an adopted store's chunks were written by another
        self._commit(spec, episodes)
        return spec, episodes

    def _repair(self) -> None:
        """Drops whatever a killed append left after the committed lengths."""
        for dirpath, _, files in os.walk(self.path):
            for f in files:
                if f.endswith(".partial"):  # temp files of interrupted atomic writes
                    os.unlink(os.path.join(dirpath, f))
        e, meta = len(self._episodes), self._root["meta"]
        if self._spec is None:  # nothing committed: arrays of a killed first append are garbage
            for group in ("data", "extra", "meta"):
                for k in [k for k in self._root[group].array_keys() if k != "episode_ends"]:
                    shutil.rmtree(os.path.join(self.path, group, k))
            self._n, self._extra_n = 0, {}
            _truncate(meta["episode_ends"], 0)
            return
        last = lambda name: int(_read_ends(meta, name, e, name == "episode_ends", self.path)[-1]) if e else 0
        self._n = last("episode_ends")
        self._extra_n = {k: last(f"{k}_ends") for k in self._spec["extra"]}
        lengths = [("meta", "episode_ends", e)] + [("data", k, self._n) for k in self._spec["data"]]
        for k, n in self._extra_n.items():
            lengths += [("meta", f"{k}_ends", e), ("extra", k, n)]
        for group, name, end in lengths:
            arr = self._root[group][name]
            _check_length(arr, f"{group}/{name}", end, tail_ok=True, where=self.path)
            _truncate(arr, end)

    def _commit(self, spec: dict[str, Any] | None, episodes: list[dict[str, Any]]) -> None:
        record = {
            "format": "s2l_jax.replay",
            "version": _VERSION,
            "spec": spec,
            "episodes": episodes,
            "all_chunks": self._all_chunks,
        }
        _replace_json(os.path.join(self.path, "meta", ".zattrs"), {**self._meta_attrs, RECORD_KEY: record})
        if not self._marked:  # after the record: a store killed in between has a record and no marker
            root_attrs = os.path.join(self.path, ".zattrs")
            attrs = {}
            if os.path.exists(root_attrs):
                with open(root_attrs) as f:
                    attrs = json.load(f)
            _replace_json(root_attrs, {**attrs, MARKER_KEY: {"format": "s2l_jax.replay"}})
            self._marked = True

    def _new_array(self, group: zarr.Group, name: str, dtype: np.dtype, trail: tuple[int, ...]) -> None:
        row_bytes = max(1, int(np.prod(trail, dtype=np.int64)) * np.dtype(dtype).itemsize)
        rows = int(np.clip(self._chunk_bytes // row_bytes, 1, self._chunk_steps))
        group.create_array(
            name, shape=(0, *trail), chunks=(rows, *trail), dtype=dtype,
            compressors=self._compressor, fill_value=0, overwrite=True,
        )  # fmt: skip


def _write_rows(arr: zarr.Array, start: int, rows: np.ndarray) -> None:
    """Writes ``rows`` at ``start``, resizing to end exactly after them (drops any stale tail)."""
    arr.resize((start + len(rows), *arr.shape[1:]))
    if len(rows):
        arr[start : start + len(rows)] = rows


def _truncate(arr: zarr.Array, n: int) -> None:
    if arr.shape[0] != n:
        arr.resize((n, *arr.shape[1:]))


def _replace_json(path: str, obj: Any) -> None:
    tmp = f"{path}.{uuid.uuid4().hex}.partial"
    with open(tmp, "w") as f:
        json.dump(obj, f)
    os.replace(tmp, path)  # atomic on POSIX: readers see the old or the new record, never a mix
