"""The command line under user errors and faults: one `error:` line naming the problem, never a
traceback (unless --debug asks for it)."""

import json
import os
import shutil
import socket
import subprocess
import sys

import pytest
from conftest import run_cli, write_circle_demos

from experiments import commands
from experiments.configs import pusht_teacher
from s2l_jax.io.lock import LOCK_FILE
from s2l_jax.train.loop import train_and_evaluate

SMOKE = "--config=experiments/configs/pusht_teacher.py:smoke"


def _error_line(out: subprocess.CompletedProcess) -> str:
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr[-3000:]
    assert "exception was never retrieved" not in out.stderr
    (line,) = [x for x in out.stderr.splitlines() if x.startswith("error:")]
    return line


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli_run")
    c = pusht_teacher.get_config("smoke")
    c.data.path = write_circle_demos(tmp / "demos.zarr")
    c.eval.val_episodes = 0
    train_and_evaluate(c, tmp / "run", stop_at=10)
    return c.data.path, tmp / "run"


def test_a_misspelled_field_is_named_with_its_flag_and_the_likely_one():
    out = run_cli("train", SMOKE, "--config.train.lrr=0.1")
    assert (
        _error_line(out) == "error: the config has no field 'lrr' (in --config.train.lrr); did you mean 'lr'?"
    )


def test_train_on_a_folder_in_use_names_the_holder(run, tmp_path):
    data, original = run
    folder = tmp_path / "run"
    shutil.copytree(original, folder)
    holder = {"pid": os.getppid(), "host": socket.gethostname(), "started": "2026-01-01T00:00:00+00:00"}
    (folder / LOCK_FILE).write_text(json.dumps({**holder, "command": "pipeline"}))
    out = run_cli(
        "train", SMOKE, f"--config.data.path={data}", "--config.eval.val_episodes=0", "--out", str(folder)
    )
    assert _error_line(out).startswith(
        f"error: {folder} is in use by pipeline (pid {holder['pid']} on {holder['host']}, started 2026-01-01"
    )


def test_resuming_a_damaged_latest_state_is_one_line(run, tmp_path):
    data, original = run
    folder = tmp_path / "run"
    shutil.copytree(original, folder)
    for f in (folder / "ckpt" / "latest" / "10" / "default").rglob("d/*"):
        f.write_bytes(b"x" * 50)
    args = (
        "train",
        SMOKE,
        f"--config.data.path={data}",
        "--config.eval.val_episodes=0",
        "--out",
        str(folder),
    )
    line = _error_line(run_cli(*args))  # nor the abandoned reads' asyncio reports
    assert (
        line.startswith(f"error: cannot resume from {folder}/ckpt/latest/10: ") and "pass --new_run" in line
    )


def test_debug_shows_the_traceback_of_a_user_error(tmp_path):
    # (the same error's one line: test_a_train_config_is_checked_against_its_data_and_folder, error_line)
    debug = run_cli("train", SMOKE, "--config.train.lr=-1", "--out", str(tmp_path / "out"), "--debug")
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "train.lr must be > 0" in debug.stderr
    assert not any(line.startswith("error:") for line in debug.stderr.splitlines())


def test_import_dp_names_a_missing_path_and_the_missing_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # as without the [import] extra
    with pytest.raises(FileNotFoundError, match=r"no DP checkpoint at /nonexistent/epoch=0010\.ckpt"):
        commands.import_dp_checkpoint(None, "/nonexistent/epoch=0010.ckpt", str(tmp_path / "out"), {})
    ckpt = tmp_path / "epoch=0010.ckpt"
    ckpt.write_bytes(b"PK")
    with pytest.raises(
        SystemExit,
        match=r"`import_dp` reads .* with torch, which is not installed: pip install -e '\.\[import\]'",
    ):
        commands.import_dp_checkpoint(None, str(ckpt), str(tmp_path / "out"), {})
