"""`train` on folders that already hold a run: other settings or other data are refused (a deliberate
change is a new run with a new id), a resumed run keeps each metrics step once, a damaged latest state
is one clear error, a missing best/ is announced, and a second run on a folder is refused by its lock."""

import json
import os
import shutil
import warnings
from pathlib import Path

import pytest
from conftest import write_circle_demos

from experiments.configs import pusht_teacher
from s2l_jax.io.lock import LOCK_FILE, LockHeld
from s2l_jax.train.checkpoint import CheckpointFallback, restore_policy
from s2l_jax.train.loop import train_and_evaluate


def _config(data: str):
    c = pusht_teacher.get_config("smoke")
    c.data.path = data
    c.eval.val_episodes = 0
    return c


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(config, a run folder trained 10 of its 40 steps, as a killed run leaves it)."""
    tmp = tmp_path_factory.mktemp("train_reuse")
    c = _config(write_circle_demos(tmp / "demos.zarr"))
    train_and_evaluate(c, tmp / "run", stop_at=10)
    return c, tmp / "run"


def _copy(run: Path, tmp_path: Path) -> Path:
    dest = tmp_path / "run"
    shutil.copytree(run, dest)
    return dest


def _recipe(folder: Path) -> dict:
    return json.loads((folder / "ckpt" / "policy.json").read_text())


def test_other_settings_or_other_data_are_refused_naming_them_and_keep_the_recipe(run, tmp_path):
    c, original = run
    folder = _copy(original, tmp_path)
    before = (folder / "ckpt" / "policy.json").read_bytes()
    changed = _config(c.data.path)
    changed.train.lr = 3 * c.train.lr
    with pytest.raises(ValueError, match=r"holds a run trained with other settings \(train\.lr differ\)"):
        train_and_evaluate(changed, folder)
    # other data under the same path would replace the normalizers the saved weights were trained with
    more = write_circle_demos(tmp_path / "more.zarr", num_episodes=4)
    with pytest.raises(ValueError, match=r"\(data \(3 episodes of 90 steps, now 4 of 120\) differ\)"):
        train_and_evaluate(_config(more), folder)
    assert (folder / "ckpt" / "policy.json").read_bytes() == before  # id and normalizers kept
    assert not (folder / LOCK_FILE).exists()  # the lock goes with the refusal


def test_a_new_run_moves_the_old_one_aside_and_gets_a_new_id(run, tmp_path):
    c, original = run
    folder = _copy(original, tmp_path)
    old = _recipe(folder)
    changed = _config(c.data.path)
    changed.train.lr = 3 * c.train.lr
    summary = train_and_evaluate(changed, folder, stop_at=0, new_run=True)  # (stopped before its 1st step)
    assert summary["resumed_from"] == summary["steps"] == 0  # it starts afresh, not from the old state
    new = _recipe(folder)
    assert new["id"] != old["id"] and new["config"]["train"]["lr"] == changed.train.lr
    kept = folder / "replaced" / old["id"]
    assert json.loads((kept / "ckpt" / "policy.json").read_text()) == old
    assert [json.loads(line)["step"] for line in open(kept / "metrics.jsonl")] == [10]
    assert (kept / "ckpt" / "latest" / "10").is_dir() and not (folder / "ckpt" / "latest" / "10").exists()


def test_a_resumed_run_keeps_each_metrics_step_once(run, tmp_path):
    c, original = run
    folder = _copy(original, tmp_path)
    # a run killed after logging steps 20 and 30 but before their checkpoint (saved at 10): they are
    # trained again on resume, so their records go, as does a torn last line
    with open(folder / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"step": 20, "loss": 1.0}) + "\n" + json.dumps({"step": 30, "loss": 1.0}) + "\n")
        f.write('{"step": 4')
    train_and_evaluate(c, folder, stop_at=10)  # resumes at step 10 (and stops there)
    lines = (folder / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [10]


def test_resuming_from_a_damaged_latest_state_is_one_clear_error(run, tmp_path):
    c, original = run
    folder = _copy(original, tmp_path)
    for f in (folder / "ckpt" / "latest" / "10" / "default").rglob("d/*"):
        f.write_bytes(b"x" * 50)
    with pytest.raises(ValueError, match=r"cannot resume from .*latest/10: .*pass --new_run") as e:
        train_and_evaluate(c, folder, stop_at=20)
    assert "tensorstore_spec" not in str(e.value) and "\n" not in str(e.value)


def test_a_missing_best_checkpoint_is_announced(run):
    _, original = run
    with pytest.warns(
        CheckpointFallback, match=r"no best/ checkpoint, so latest/10 is used: no validation ran"
    ):
        restored = restore_policy(original / "ckpt")
    assert restored.restored == {"which": "latest", "step": 10}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        restore_policy(original / "ckpt", which="latest")  # asked for: no warning


def test_a_second_run_on_a_folder_is_refused_naming_the_holder(run, tmp_path):
    c, original = run
    folder = _copy(original, tmp_path)
    holder = {"pid": os.getppid(), "host": os.uname().nodename, "started": "2026-01-01T00:00:00+00:00"}
    (folder / LOCK_FILE).write_text(json.dumps({**holder, "command": "train"}))
    with pytest.raises(LockHeld, match=rf"in use by train \(pid {holder['pid']} on .*, started 2026-01-01"):
        train_and_evaluate(c, folder, stop_at=20)
    assert _recipe(folder) == _recipe(original)


def test_the_tensorboard_writer_records_training_metrics(run, tmp_path):
    pytest.importorskip("tensorboardX")
    from test_robustness_io import read_scalars

    c, _ = run
    c2 = _config(c.data.path)
    c2.train.writers = ("jsonl", "tensorboard")
    train_and_evaluate(c2, tmp_path / "run", stop_at=10)
    scalars = read_scalars(tmp_path / "run" / "tensorboard")
    assert [step for step, _ in scalars["train/loss"]] == [10]
    jsonl = [json.loads(line) for line in open(tmp_path / "run" / "metrics.jsonl")]
    assert scalars["train/loss"][0][1] == pytest.approx(jsonl[-1]["loss"], rel=1e-6)
    # where metrics go does not make it another run: a resume with JSONL only is not refused
    c2.train.writers = ("jsonl",)
    assert train_and_evaluate(c2, tmp_path / "run", stop_at=10)["resumed_from"] == 10
