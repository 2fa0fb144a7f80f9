"""Replay store: round trip, crash safety (SIGKILL mid-append), resume, validation, DP's Push-T layout."""

import contextlib
import json
import os
import runpy
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from s2l_jax.data import replay_store
from s2l_jax.data.replay_store import ReplayWriter, StoreError, load_replay

REPO = Path(__file__).resolve().parents[1]

# A generator that is killed in the tests. make_episode is deterministic per seed, so contents can be checked.
GENERATOR = r'''
import os, signal, sys, time
import numpy as np
from s2l_jax.data import replay_store

CURRENT = {"seed": None, "calls": 0}

def make_episode(seed):
    rng = np.random.default_rng(seed)
    t = 3 + seed % 5
    steps = {
        "action": rng.uniform(0, 512, (t, 2)).astype(np.float32),
        "state": rng.normal(size=(t, 5)).astype(np.float32),
        "keypoint": rng.normal(size=(t, 9, 2)).astype(np.float32),
        "n_contacts": rng.integers(0, 3, (t, 1)).astype(np.float32),
    }
    extras = {"chunks": rng.normal(size=(seed % 3, 8, 2)).astype(np.float32)}  # may be empty
    meta = {"seed": seed, "success": bool(seed % 2), "score": seed / 10, "source": "test"}
    return steps, extras, meta

def generate(path, n):
    with replay_store.ReplayWriter(path) as writer:
        done = writer.completed_seeds()
        for seed in range(n):
            if seed not in done:
                CURRENT["seed"], CURRENT["calls"] = seed, 0
                steps, extras, meta = make_episode(seed)
                writer.append(steps, meta, extras=extras)

def install_hook(mode):
    """'slow': every array write sleeps; 'rows:K' / 'commit:K': SIGKILL inside the append of seed K."""
    kind, _, k = mode.partition(":")
    write_rows, replace_json = replay_store._write_rows, replay_store._replace_json
    def slow_or_dying_rows(*args):
        CURRENT["calls"] += 1
        if kind == "rows" and CURRENT["seed"] == int(k) and CURRENT["calls"] == 3:
            os.kill(os.getpid(), signal.SIGKILL)  # some arrays grown and written, others not
        write_rows(*args)
        if kind == "slow":
            time.sleep(0.01)
    def dying_commit(path, obj):
        if kind == "commit" and CURRENT["seed"] == int(k):
            os.kill(os.getpid(), signal.SIGKILL)  # all data and ends written, record not replaced
        replace_json(path, obj)
    replay_store._write_rows, replay_store._replace_json = slow_or_dying_rows, dying_commit

if __name__ == "__main__":
    install_hook(sys.argv[3])
    generate(sys.argv[1], int(sys.argv[2]))
'''


@pytest.fixture
def generator(tmp_path):
    script = tmp_path / "generate.py"
    script.write_text(GENERATOR)
    return script, runpy.run_path(str(script), run_name="generator_module")


def _run_generator(script, store, n, mode):
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen([sys.executable, str(script), str(store), str(n), mode], env=env)


def _check_prefix(store, make_episode, expect=None):
    """Every committed episode is complete and equal to make_episode(seed); seeds are 0..E-1 once each."""
    replay = load_replay(store)
    seeds = replay.meta_values("seed")
    assert seeds == list(range(replay.num_episodes)), seeds
    if expect is not None:
        assert replay.num_episodes == expect
    for i, seed in enumerate(seeds):
        steps, extras, meta = make_episode(seed)
        episode = replay.episode(i)
        assert replay.episodes[i] == meta
        for k, v in {**steps, **extras}.items():
            np.testing.assert_array_equal(episode[k], v, err_msg=f"episode {i} key {k}")
    return replay


def _assert_dp_strict(store):
    """What DP's ReplayBuffer asserts: every data array has exactly episode_ends[-1] rows."""
    root = zarr.open_group(store, mode="r")
    ends = root["meta"]["episode_ends"][:]
    for k in root["data"].array_keys():
        assert root["data"][k].shape[0] == ends[-1], k


def _check_prefix_loose(store, make_episode):
    """Like _check_prefix but ignores metadata values that the round-trip test decorated."""
    replay = load_replay(store)
    for i in range(replay.num_episodes):
        steps, extras, _ = make_episode(i)
        for k, v in {**steps, **extras}.items():
            np.testing.assert_array_equal(replay.episode(i)[k], v)
    return replay


def test_round_trip_with_metadata_and_extras(tmp_path, generator):
    make_episode = generator[1]["make_episode"]
    store = tmp_path / "demo.zarr"
    with ReplayWriter(store) as writer:
        for seed in range(5):
            steps, extras, meta = make_episode(seed)
            meta = {**meta, "score": np.float32(meta["score"]), "extra": {"density": np.arange(2)}}
            assert writer.append(steps, meta, extras=extras) == seed
        assert writer.completed_seeds() == set(range(5)) and writer.num_episodes == 5
    replay = _check_prefix_loose(store, make_episode)
    assert replay.episodes[3]["extra"] == {"density": [0, 1]} and replay.episodes[0]["source"] == "test"
    assert replay.episode_lengths.tolist() == [3, 4, 5, 6, 7]
    assert replay.episode_slice(1) == slice(3, 7) and replay.num_steps == 25
    assert replay.extra_ends["chunks"].tolist() == [0, 1, 3, 3, 4]
    # zarr v2 metadata with a standard codec, no zarr v3 files, chunks of at most 1000 steps
    zarray = json.loads((store / "data" / "keypoint" / ".zarray").read_text())
    assert zarray["zarr_format"] == 2 and zarray["compressor"]["id"] == "blosc"
    assert zarray["chunks"][0] <= 1000 and zarray["dtype"] == "<f4"
    assert not list(store.rglob("zarr.json"))
    _assert_dp_strict(store)
    subset = load_replay(store, keys=["action"])
    assert set(subset.data) == {"action"} and not subset.extras


def test_reopen_resumes_and_rejects_mismatched_episodes(tmp_path, generator):
    make_episode = generator[1]["make_episode"]
    store = tmp_path / "demo.zarr"
    steps, extras, meta = make_episode(0)
    with ReplayWriter(store) as writer:
        writer.append(steps, meta, extras=extras)
        with pytest.raises(RuntimeError, match="another ReplayWriter"):
            ReplayWriter(store)
        with pytest.raises(RuntimeError, match="another ReplayWriter"):
            ReplayWriter(store, overwrite=True)
    with ReplayWriter(store) as writer:
        assert writer.completed_seeds() == {0} and writer.num_steps == 3
        bad = {**steps, "keypoint": np.zeros((3, 9, 3), np.float32)}
        with pytest.raises(ValueError, match=r"'keypoint'.*\(3, 9, 3\)"):
            writer.append(bad, meta, extras=extras)
        with pytest.raises(ValueError, match=r"missing \['n_contacts'\]"):
            writer.append({k: v for k, v in steps.items() if k != "n_contacts"}, meta, extras=extras)
        with pytest.raises(ValueError, match="common length"):
            writer.append({**steps, "action": steps["action"][:2]}, meta, extras=extras)
        with pytest.raises(ValueError, match=r"'n_contacts'.*dtype"):
            writer.append({**steps, "n_contacts": steps["n_contacts"].astype(complex)}, meta, extras=extras)
        with pytest.raises(ValueError, match="JSON"):
            writer.append(steps, {"seed": 1, "bad": object()}, extras=extras)
        writer.append({k: v.astype(np.float64) for k, v in steps.items()}, {**meta, "seed": 1}, extras=extras)
    assert load_replay(store).num_episodes == 2
    with ReplayWriter(store, overwrite=True) as writer:
        assert writer.num_episodes == 0
    assert load_replay(store).num_episodes == 0 and load_replay(store).data == {}


def test_failed_append_is_ignored_and_retried(tmp_path, generator, monkeypatch):
    make_episode = generator[1]["make_episode"]
    store = tmp_path / "demo.zarr"
    writer = ReplayWriter(store)
    for seed in range(2):
        steps, extras, meta = make_episode(seed)
        writer.append(steps, meta, extras=extras)
    calls, write_rows = [], replay_store._write_rows

    def failing(*args):
        calls.append(1)
        if len(calls) == 3:  # after two arrays were grown and written
            raise OSError("disk full")
        write_rows(*args)

    monkeypatch.setattr(replay_store, "_write_rows", failing)
    steps, extras, meta = make_episode(2)
    with pytest.raises(OSError):
        writer.append(steps, meta, extras=extras)
    monkeypatch.undo()
    _check_prefix(store, make_episode, expect=2)  # grown arrays past the commit are ignored by readers
    writer.append(steps, meta, extras=extras)  # the same writer can retry
    writer.close()
    _check_prefix(store, make_episode, expect=3)
    _assert_dp_strict(store)


@pytest.mark.parametrize("mode", ["rows:2", "commit:3"])
def test_sigkill_inside_append_then_resume(tmp_path, generator, mode):
    script, module = generator
    store = tmp_path / "demo.zarr"
    proc = _run_generator(script, store, 8, mode)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    killed_at = int(mode.split(":")[1])
    replay = _check_prefix(store, module["make_episode"], expect=killed_at)
    root = zarr.open_group(store, mode="r")
    torn = {k for k in root["data"].array_keys() if root["data"][k].shape[0] > replay.num_steps}
    assert torn == ({"action", "state"} if mode.startswith("rows") else set(replay.data))  # a real torn tail
    ReplayWriter(store).close()  # reopening truncates the torn tail so DP's strict reader accepts it
    _assert_dp_strict(store)
    assert not list(store.rglob("*.partial"))
    module["generate"](str(store), 8)
    _check_prefix(store, module["make_episode"], expect=8)


def test_sigkill_at_arbitrary_time_then_resume(tmp_path, generator):
    script, module = generator
    store = tmp_path / "demo.zarr"
    proc = _run_generator(script, store, 400, "slow")  # ~50 ms per append, mostly inside it
    deadline = time.time() + 60
    while time.time() < deadline:
        with contextlib.suppress(FileNotFoundError, StoreError):  # store not created yet
            if load_replay(store).num_episodes >= 3:
                break
        time.sleep(0.02)
    time.sleep(0.023)  # land somewhere inside an append
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    replay = _check_prefix(store, module["make_episode"])
    committed = replay.num_episodes
    assert 3 <= committed < 400
    module["generate"](str(store), committed + 4)
    _check_prefix(store, module["make_episode"], expect=committed + 4)
    _assert_dp_strict(store)


def _write_dp_store(path, ends, arrays, ends_dtype=np.int64):
    """A store laid out exactly like DP's pusht_cchi_v7_replay.zarr, written with zarr directly."""
    root = zarr.open_group(path, mode="w", zarr_format=2)
    data, meta = root.require_group("data"), root.require_group("meta")
    for k, v in arrays.items():
        data.create_array(k, shape=v.shape, chunks=(min(len(v), 100) or 1, *v.shape[1:]), dtype=v.dtype)[
            :
        ] = v
    if ends is not None:
        meta.create_array("episode_ends", shape=(len(ends),), dtype=ends_dtype)[:] = np.asarray(ends)
    return path


def _pusht_arrays(n, rng):
    return {
        "action": rng.uniform(0, 512, (n, 2)).astype(np.float32),
        "state": rng.uniform(0, 512, (n, 5)).astype(np.float32),
        "keypoint": rng.uniform(0, 512, (n, 9, 2)).astype(np.float32),
        "n_contacts": rng.integers(0, 3, (n, 1)).astype(np.float32),
        "img": rng.integers(0, 255, (n, 96, 96, 3)).astype(np.uint8),
    }


def test_reads_dp_pusht_layout_and_can_extend_it(tmp_path):
    rng = np.random.default_rng(0)
    arrays = _pusht_arrays(30, rng)
    store = _write_dp_store(tmp_path / "pusht_cchi_v7_replay.zarr", [10, 18, 30], arrays)
    shapes = {"action": (2,), "state": (5,), "keypoint": (9, 2), "n_contacts": (1,), "img": (96, 96, 3)}
    replay = load_replay(store, required_keys=list(shapes), expected_shapes=shapes)
    assert replay.num_episodes == 3 and replay.episodes == [{}, {}, {}]
    np.testing.assert_array_equal(replay.episode(1)["img"], arrays["img"][10:18])
    np.testing.assert_array_equal(replay.data["keypoint"], arrays["keypoint"])
    # a writer adopts the DP store (empty metadata) and appends after it
    more = _pusht_arrays(4, rng)
    with ReplayWriter(store) as writer:
        assert writer.num_episodes == 3 and writer.completed_seeds() == set()
        writer.append(more, {"seed": 7})
    replay = load_replay(store)
    assert replay.episode_ends.tolist() == [10, 18, 30, 34] and replay.episodes[-1] == {"seed": 7}
    np.testing.assert_array_equal(replay.episode(3)["action"], more["action"])


def test_malformed_stores_raise_clear_errors(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {k: v for k, v in _pusht_arrays(7, rng).items() if k != "img"}

    missing_ends = _write_dp_store(tmp_path / "a.zarr", None, arrays)
    with pytest.raises(StoreError, match="meta/episode_ends is missing"):
        load_replay(missing_ends)

    # a DP store (no record of ours) whose episode-ends chunk file was deleted: zarr would read zeros
    lost_ends = _write_dp_store(tmp_path / "lost_ends.zarr", [3, 7], arrays)
    (lost_ends / "meta" / "episode_ends" / "0").unlink()
    with pytest.raises(StoreError, match=r"meta/episode_ends: chunk file 0 \(rows 0\.\.1\) is missing"):
        load_replay(lost_ends)

    truncated = _write_dp_store(tmp_path / "b.zarr", [3, 7], {**arrays, "state": arrays["state"][:5]})
    with pytest.raises(StoreError, match="data/state has 5 rows but the episode ends say 7"):
        load_replay(truncated)
    with pytest.raises(StoreError, match="data/state has 5 rows"):  # even when state is not loaded
        load_replay(truncated, keys=["action"])
    with pytest.raises(StoreError, match="data/state has 5 rows"):  # and the writer refuses to adopt it
        ReplayWriter(truncated)

    too_long = _write_dp_store(tmp_path / "c.zarr", [3, 6], arrays)
    with pytest.raises(StoreError, match="has 7 rows but the episode ends say 6"):
        load_replay(too_long)

    non_monotonic = _write_dp_store(tmp_path / "d.zarr", [3, 2, 7], arrays)
    with pytest.raises(StoreError, match=r"strictly increasing.*entry 1 is 2 after 3"):
        load_replay(non_monotonic)

    good = _write_dp_store(tmp_path / "e.zarr", [3, 7], arrays)
    with pytest.raises(StoreError, match="required key 'img' is missing"):
        load_replay(good, required_keys=["img"])
    with pytest.raises(StoreError, match="required key 'img' is missing"):
        load_replay(good, keys=["action", "img"])
    with pytest.raises(StoreError, match=r"data/keypoint has trailing shape \(9, 2\), expected \(9, 3\)"):
        load_replay(good, expected_shapes={"keypoint": (9, 3)})
    assert load_replay(good, expected_shapes={"keypoint": (9, None)}).num_steps == 7

    float_ends = _write_dp_store(tmp_path / "f.zarr", [3, 7], arrays, ends_dtype=np.float32)
    with pytest.raises(StoreError, match="integer"):
        load_replay(float_ends)

    with pytest.raises(FileNotFoundError, match=r"nowhere\.zarr"):
        load_replay(tmp_path / "nowhere.zarr")
    not_a_store = tmp_path / "plain_dir"
    not_a_store.mkdir()
    (not_a_store / "notes.txt").write_text("hello")
    with pytest.raises(StoreError, match="plain_dir is not a zarr store"):
        load_replay(not_a_store)
    with pytest.raises(StoreError, match="plain_dir is not a zarr store"):
        ReplayWriter(not_a_store)

    # our own store whose data was cut below the committed length
    ours = tmp_path / "g.zarr"
    with ReplayWriter(ours) as writer:
        writer.append({"action": np.zeros((4, 2), np.float32)}, {"seed": 0})
    zarr.open_group(ours, mode="r+")["data"]["action"].resize((2, 2))
    with pytest.raises(StoreError, match="data/action has 2 rows but the episode ends say 4"):
        load_replay(ours)
    with pytest.raises(StoreError, match="data/action has 2 rows"):
        ReplayWriter(ours)


def test_damaged_chunks_of_our_store_raise_clear_errors(tmp_path):
    """zarr reads a missing chunk as zeros; our writer writes every chunk (zeros too), so loss shows."""
    good = tmp_path / "good.zarr"
    with ReplayWriter(good, chunk_steps=4) as writer:  # 10 rows: chunks of rows 0-3, 4-7, 8-9
        writer.append(
            {"action": np.ones((6, 2), np.float32), "flag": np.zeros((6, 1), np.float32)}, {"seed": 0}
        )
        writer.append(
            {"action": np.ones((4, 2), np.float32), "flag": np.zeros((4, 1), np.float32)}, {"seed": 1}
        )
    assert sorted(os.listdir(good / "data" / "flag")) == [".zarray", ".zattrs", "0.0", "1.0", "2.0"]
    assert load_replay(good).data["flag"].shape == (10, 1)

    def damaged(name: str, damage) -> Path:
        path = tmp_path / name
        shutil.copytree(good, path)
        damage(path / "data" / "action")
        return path

    gone = damaged("gone.zarr", lambda a: (a / "1.0").unlink())
    with pytest.raises(StoreError, match=r"data/action: chunk file 1\.0 \(rows 4\.\.7\) is missing"):
        load_replay(gone)
    garbled = damaged("garbled.zarr", lambda a: (a / "0.0").write_bytes(b"not blosc" * 8))
    with pytest.raises(StoreError, match=r"cannot read data/action .*damaged"):
        load_replay(garbled)
    bad_header = damaged("header.zarr", lambda a: (a / ".zarray").write_text("{not json"))
    with pytest.raises(StoreError, match=r"cannot open data/action \(JSONDecodeError"):
        load_replay(bad_header)
    no_array = damaged("no_array.zarr", shutil.rmtree)
    with pytest.raises(StoreError, match=r"data/action is missing \(the store's record lists it\)"):
        load_replay(no_array)
    no_ends = damaged("no_ends.zarr", lambda a: (a.parent.parent / "meta" / "episode_ends" / "0").unlink())
    with pytest.raises(StoreError, match=r"meta/episode_ends: chunk file 0 \(rows 0\.\.1\) is missing"):
        load_replay(no_ends)
