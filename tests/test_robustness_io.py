"""The leaf pieces that make the commands trustworthy: the run-folder lock, the metric writers (local
files only), the replay store's refusal of a store that lost its record, and the CLI's one-line errors."""

import errno
import json
import os
import socket
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from s2l_jax.data.replay_store import MARKER_KEY, ReplayWriter, StoreError, UncheckedStore, load_replay
from s2l_jax.io.lock import LOCK_FILE, FolderLock, LockHeld, read_holder
from s2l_jax.io.writers import check_writers, dedupe_jsonl, open_writers

# ------------------------------------------------------------------------------------------------ lock


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_second_holder_is_refused_naming_the_first(tmp_path):
    with FolderLock(tmp_path / "run", "pipeline") as first:
        holder = read_holder(first.path)
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        with pytest.raises(LockHeld) as e:
            FolderLock(tmp_path / "run", "train").acquire()
        msg = str(e.value)
        assert f"in use by pipeline (pid {os.getpid()} on {socket.gethostname()}, started " in msg
        assert holder["started"] in msg and "\n" not in msg
    assert not (tmp_path / "run" / LOCK_FILE).exists()
    with FolderLock(tmp_path / "run", "train"):  # free again
        pass


def test_a_stale_lock_of_a_dead_process_is_taken_over(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    stale = {"pid": _dead_pid(), "host": socket.gethostname(), "started": "then", "command": "train"}
    (folder / LOCK_FILE).write_text(json.dumps(stale))
    said = []
    with FolderLock(folder, "pipeline", log=said.append) as lock:
        assert lock.took_over == stale and read_holder(lock.path)["pid"] == os.getpid()
    assert said == [
        f"{folder}: taking over the lock of train (pid {stale['pid']} on {stale['host']}, started then), which is gone"
    ]
    # a lock file killed before its body was written: taken over once it is old enough
    (folder / LOCK_FILE).write_text("")
    old = time.time() - 60
    os.utime(folder / LOCK_FILE, (old, old))
    with FolderLock(folder, "train", log=said.append) as lock:
        assert lock.took_over == {}


def test_a_lock_from_another_host_is_not_taken_over(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    other = {"pid": _dead_pid(), "host": "elsewhere", "started": "then", "command": "train"}
    (folder / LOCK_FILE).write_text(json.dumps(other))
    with pytest.raises(LockHeld, match=rf"pid {other['pid']} on elsewhere.*delete .*{LOCK_FILE}\)"):
        FolderLock(folder).acquire()


def test_a_lock_leaves_no_folder_it_created_for_nothing(tmp_path):
    with FolderLock(tmp_path / "a" / "run"):
        assert (tmp_path / "a" / "run").is_dir()
    assert not (tmp_path / "a").exists()


# ------------------------------------------------------------------------------------------------ writers


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value)]} of the scalar summaries in the TensorBoard event files under `logdir`
    (TFRecord framing: length, its CRC, the Event proto, its CRC)."""
    from tensorboardX.proto import event_pb2

    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        data = path.read_bytes()
        i = 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i : i + 8])
            event = event_pb2.Event.FromString(data[i + 12 : i + 12 + n])
            i += 12 + n + 4
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out


def test_dedupe_keeps_each_step_once_up_to_the_resumed_step(tmp_path):
    path = tmp_path / "metrics.jsonl"
    lines = [
        {"step": 10, "loss": 3},
        {"step": 20, "loss": 2},
        {"step": 20, "loss": 1},
        {"step": 30, "loss": 0},
    ]
    path.write_text("".join(json.dumps(x) + "\n" for x in lines) + '{"step": 4')
    assert dedupe_jsonl(path, 20) == 3  # the earlier step 20, step 30, the torn line
    assert [json.loads(x) for x in path.read_text().splitlines()] == [
        {"step": 10, "loss": 3},
        {"step": 20, "loss": 1},
    ]
    assert dedupe_jsonl(path, 20) == 0 and dedupe_jsonl(tmp_path / "none.jsonl", 0) == 0


def test_unknown_or_missing_writers_are_named(monkeypatch):
    import importlib.util

    assert check_writers(["jsonl"]) == []
    assert check_writers(["tb"]) == ["unknown writer 'tb'; valid: ('jsonl', 'tensorboard', 'wandb')"]
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "wandb" else real(n, *a))
    (problem,) = check_writers(["jsonl", "wandb"])
    assert "wandb (wandb) is not installed: pip install -e '.[loggers]'" in problem


def test_the_tensorboard_writer_writes_event_files(tmp_path):
    pytest.importorskip("tensorboardX")
    with open_writers(("jsonl", "tensorboard"), tmp_path) as w:
        w.write({"loss": 0.5, "time": 1.0}, 10)
        w.write({"loss": 0.25, "val_score": 0.75}, 20)
        w.write({"mean_score": 0.6, "note": "text"}, 20, prefix="eval/teacher/bid1/")
    scalars = read_scalars(tmp_path / "tensorboard")
    assert scalars["train/loss"] == [(10, 0.5), (20, 0.25)] and scalars["train/val_score"] == [(20, 0.75)]
    assert scalars["eval/teacher/bid1/mean_score"] == [(20, pytest.approx(0.6))]
    records = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert records[0] == {"step": 10, "loss": 0.5, "time": 1.0}


def test_the_wandb_writer_logs_offline_to_local_files(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    for var in ("WANDB_MODE", "WANDB_API_KEY", "WANDB_BASE_URL"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(tmp_path / "wandb_config"))
    with open_writers(("wandb",), tmp_path, run_id="abc123", run_name="smoke", jsonl=False) as w:
        w.write({"loss": 0.5}, 10)
        w.write({"loss": 0.25}, 20)
    (run_dir,) = (tmp_path / "wandb").glob("offline-run-*-abc123")
    (log,) = run_dir.glob("run-abc123.wandb")
    assert b"train/loss" in log.read_bytes()
    assert not (tmp_path / "metrics.jsonl").exists()


# ------------------------------------------------------------------------------------------------ stores


def _store(path, n=2):
    with ReplayWriter(path) as w:
        for i in range(n):
            w.append({"action": np.full((5, 2), i + 1, np.float32)}, {"seed": i})
    return path


def test_a_store_that_lost_its_record_is_refused(tmp_path):
    store = _store(tmp_path / "s.zarr")
    assert json.loads((store / ".zattrs").read_text())[MARKER_KEY]
    os.unlink(store / "meta" / ".zattrs")
    os.unlink(store / "data" / "action" / "0.0")  # would read as zeros without the record's checks
    with pytest.raises(StoreError, match=r"record \(meta/\.zattrs.*\) is missing, though ReplayWriter made"):
        load_replay(store)
    with pytest.raises(StoreError, match="is missing, though ReplayWriter made"):
        ReplayWriter(store)  # resuming would adopt it without its seeds and collect them again


def test_a_store_without_record_or_marker_warns_of_missing_chunks(tmp_path):
    store = _store(tmp_path / "s.zarr")
    for f in (store / ".zattrs", store / "meta" / ".zattrs", store / "data" / "action" / "0.0"):
        os.unlink(f)  # as a store written before records and markers, or DP's
    with pytest.warns(UncheckedStore, match=r"data/action: chunk file 0\.0 .* is missing: it reads as zeros"):
        replay = load_replay(store)
    assert replay.num_episodes == 2 and not replay.data["action"].any()


def test_a_second_writer_on_a_store_is_refused_as_a_held_lock(tmp_path):
    store = _store(tmp_path / "s.zarr")
    with ReplayWriter(store), pytest.raises(LockHeld, match="another ReplayWriter holds"):
        ReplayWriter(store)


# ------------------------------------------------------------------------------------------------ errors


def test_user_errors_and_faults_are_one_line_and_bugs_keep_their_traceback():
    from experiments.__main__ import _missing_field, error_line

    assert error_line(LockHeld("x is in use by train (pid 1 on h, started t)")) == (
        "error: x is in use by train (pid 1 on h, started t)"
    )
    assert error_line(ValueError("two\nlines")) == "error: two lines"
    missing = ModuleNotFoundError("No module named 'torch'", name="torch")
    assert error_line(missing, "import_dp") == (
        "error: `import_dp` needs the optional package torch, which is not installed: pip install -e '.[import]'"
    )
    assert error_line(ModuleNotFoundError("No module named 'nosuch'", name="nosuch")) is None
    full = OSError(errno.ENOSPC, "No space left on device", "/run/rollouts.zarr/data/obs/3.0")
    wrapped = RuntimeError("zarr write failed")
    wrapped.__cause__ = full
    assert error_line(wrapped) == (
        "error: No space left on device (/run/rollouts.zarr/data/obs/3.0): free some space, then run the "
        "same command again (finished work is kept)"
    )
    assert error_line(RuntimeError("a bug")) is None and error_line(KeyError("k")) is None
    assert _missing_field(AttributeError(KeyError('\'lrr\'\nDid you mean "lr" instead of "lrr"?'))) == (
        "lrr",
        "lr",
    )
    assert _missing_field(KeyError("'nosuch'")) == ("nosuch", "")


def test_warnings_print_as_one_line(capsys):
    from experiments.__main__ import _one_line_warnings

    with warnings.catch_warnings():
        warnings.showwarning = _one_line_warnings
        warnings.warn("store keeps all 8", UserWarning, stacklevel=1)
    assert capsys.readouterr().err == "warning: store keeps all 8\n"
