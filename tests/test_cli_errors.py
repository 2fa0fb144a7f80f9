"""Bad input ends in one line that names the problem: damaged checkpoints, unknown tasks and backends."""

import json
import shutil
from pathlib import Path

import pytest
from conftest import run_cli

from experiments.configs import pusht_s2l, pusht_teacher
from s2l_jax.pipeline.main_job import check_pipeline_config
from s2l_jax.train.checkpoint import load_policy, restore_policy, saved_step
from s2l_jax.train.loop import train_and_evaluate


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from conftest import write_circle_demos

    tmp = tmp_path_factory.mktemp("ckpt")
    c = pusht_teacher.get_config("smoke")
    c.data.path = write_circle_demos(tmp / "demos.zarr")
    c.eval.val_episodes = 0
    train_and_evaluate(c, tmp / "run", stop_at=20)
    return tmp / "run" / "ckpt"


def _damaged(checkpoint: Path, tmp_path: Path, damage) -> Path:
    copy = tmp_path / "ckpt"
    shutil.copytree(checkpoint, copy)
    damage(copy)
    return copy


@pytest.mark.slow  # tests/test_robustness_cli.py keeps a fast damaged-checkpoint case
def test_damaged_checkpoints_name_the_problem(checkpoint, tmp_path):
    assert load_policy(checkpoint, which="latest")[2].task == "pusht"
    # no validation ran, so "best" falls back to the latest state, as load_policy does
    assert saved_step(checkpoint) == saved_step(checkpoint, "latest") == {"which": "latest", "step": 20}
    assert saved_step(tmp_path) is None
    assert restore_policy(checkpoint).restored == {"which": "latest", "step": 20}
    recipe = json.loads((checkpoint / "policy.json").read_text())

    as_list = _damaged(checkpoint, tmp_path / "a", lambda c: (c / "policy.json").write_text("[1, 2]"))
    with pytest.raises(
        ValueError, match=r"corrupt checkpoint recipe .*policy\.json: no config, obs_norm, action_norm"
    ):
        load_policy(as_list)
    no_norms = _damaged(
        checkpoint,
        tmp_path / "b",
        lambda c: (c / "policy.json").write_text(json.dumps({"config": recipe["config"]})),
    )
    with pytest.raises(ValueError, match=r"policy\.json: no obs_norm, action_norm"):
        load_policy(no_norms)
    no_state = _damaged(checkpoint, tmp_path / "c", lambda c: shutil.rmtree(c / "latest" / "20" / "default"))
    with pytest.raises(
        ValueError, match=r"damaged checkpoint .*latest/20: its state folder default/ is missing"
    ):
        load_policy(no_state, which="latest")

    def garble(c: Path) -> None:
        for f in (c / "latest" / "20" / "default").rglob("d/*"):
            f.write_bytes(b"x" * 50)

    garbled = _damaged(checkpoint, tmp_path / "d", garble)
    with pytest.raises(ValueError, match=r"cannot restore .*latest/20: "):
        load_policy(garbled, which="latest")

    # the command line prints such errors as one line, without a traceback
    out = run_cli("eval", "--checkpoint", str(as_list))
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("error: corrupt checkpoint recipe")
    # nor do the abandoned reads of a failed restore print theirs ("Event loop is closed")
    out = run_cli("eval", "--checkpoint", str(garbled))
    assert out.returncode == 1 and "Traceback" not in out.stderr and "Event loop" not in out.stderr
    (line,) = [x for x in out.stderr.splitlines() if x.startswith("error:")]
    assert line.startswith(f"error: cannot restore {garbled}/latest/20: ") and "tensorstore_spec" not in line


def test_overrides_without_a_config_file_are_named():
    out = run_cli("eval", "--checkpoint", "somewhere", "--config.eval.num_episodes=3")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip() == (
        "error: --config.eval.num_episodes overrides a field of a --config file, and none was given; add one, "
        "e.g. --config experiments/configs/pusht_teacher.py:cpu (for eval: only its eval/env fields apply)"
    )


def test_unknown_command_is_named():
    out = run_cli("evaluate")
    assert (
        out.returncode == 1
        and "error: unknown command 'evaluate'" in out.stderr
        and "Traceback" not in out.stderr
    )


def test_pipeline_config_is_checked_before_any_stage():
    c = pusht_s2l.get_config("smoke")
    check_pipeline_config(c)
    for field, value, match in (
        ("task", "foo", r"unknown task 'foo'; known tasks: \[.*'pusht'"),
        ("env.backend", "foo", r"unknown env\.backend 'foo'"),
        ("env.physics", "iterations=10", r"env\.physics='iterations=10' only applies to env\.backend='mjx'"),
    ):
        bad = pusht_s2l.get_config("smoke")
        parent, _, leaf = field.rpartition(".")
        setattr(bad[parent] if parent else bad, leaf, value)
        with pytest.raises(ValueError, match=match):
            check_pipeline_config(bad)
    lift = pusht_s2l.get_config("smoke")
    lift.task, lift.env.backend = "lift", "mjx"
    with pytest.raises(ValueError, match="has only Push-T, not task 'lift'"):
        check_pipeline_config(lift)
    for field, value, match in (
        ("eval.noise_kind", "nope", r"eval\.noise_kind / noise_level\(s\): unknown noise kind 'nope'"),
        ("eval.noise_levels", (0.0, -1.0), r"eval\.noise_kind / noise_level\(s\): noise level must be >= 0"),
        ("collect.noise_kind", "nope", r"collect\.noise_kind / noise_level\(s\): unknown noise kind 'nope'"),
        (
            "collect.sampler.method",
            "nope",
            r"collect\.rule / sampler: unknown sampler method 'nope'; valid: \('ddpm', 'ddim'\)",
        ),
        (
            "collect.rule.mode_coef",
            1.5,
            r"collect\.rule / sampler: mode_coef d must lie in \[-1, 1\], got 1\.5",
        ),
        ("student.eval.rule.pick", "nearest", r"student\.eval\.rule / sampler: unknown pick 'nearest'"),
    ):
        bad = pusht_s2l.get_config("smoke")
        parent, _, leaf = field.rpartition(".")
        setattr(bad[parent], leaf, value)
        with pytest.raises(ValueError, match=match):
            check_pipeline_config(bad)
    sharded = pusht_s2l.get_config("smoke")
    sharded.env.backend, sharded.collect.mesh.enabled = "mjx", True
    with pytest.raises(ValueError, match=r"the MJX collection \(env\.backend='mjx'\) runs on one device"):
        check_pipeline_config(sharded)


@pytest.mark.parametrize(
    "config_args,line",
    [
        (
            ["--config=experiments/configs/pusht_teacher.py:cpu", "--config.train.nosuch=3"],
            "error: the config has no field 'nosuch' (in --config.train.nosuch)",
        ),
        (
            ["--config=experiments/configs/pusht_teacher.py:nosuch"],
            "error: flag --config=experiments/configs/pusht_teacher.py:nosuch: Error whilst parsing config file: "
            "ValueError: unknown variant 'nosuch'; valid: ('paper', 'gpu', 'cpu', 'cpu_mlp', 'smoke')",
        ),
        (
            ["--config=experiments/configs/nosuch.py:cpu"],
            "error: cannot load --config: [Errno 2] No such file or directory: 'experiments/configs/nosuch.py'",
        ),
        (
            ["--config=experiments/configs/pusht_teacher.py:cpu", "--config.train.num_steps=abc"],
            "error: flag --config.train.num_steps=abc: invalid literal for int() with base 10: 'abc'",
        ),
    ],
)
def test_bad_config_flags_are_one_line(config_args, line):
    out = run_cli("train", *config_args, "--out", "/nonexistent/never_written")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1] == line


def test_quiet_hook_drops_only_closed_loop_errors():
    from types import SimpleNamespace

    from experiments.__main__ import _quiet_abandoned_io

    seen = []
    quiet = _quiet_abandoned_io(seen.append)
    closed, other = RuntimeError("Event loop is closed"), RuntimeError("something else")
    for exc in (closed, other, ValueError("Event loop is closed")):
        quiet(SimpleNamespace(exc_value=exc))
    assert [u.exc_value for u in seen] == [other, seen[1].exc_value]
    assert isinstance(seen[1].exc_value, ValueError)


def test_asyncio_filter_drops_only_unretrieved_tensorstore_reads():
    import logging

    from experiments.__main__ import abandoned_read_filter

    def record(msg: str, exc: BaseException | None) -> logging.LogRecord:
        info = (type(exc), exc, None) if exc is not None else None
        return logging.LogRecord("asyncio", logging.ERROR, "base_events.py", 1, msg, None, info)

    read = ValueError('OUT_OF_RANGE: Error reading "x" [tensorstore_spec=\'{"driver":"zarr"}\']')
    assert not abandoned_read_filter(record("Task exception was never retrieved\nfuture: <Task>", read))
    assert not abandoned_read_filter(record("Future exception was never retrieved\nfuture: <Future>", read))
    # another failure never retrieved, any other asyncio error, or a record without an exception: kept
    assert abandoned_read_filter(record("Task exception was never retrieved", ValueError("other")))
    assert abandoned_read_filter(record("Unclosed client session", read))
    assert abandoned_read_filter(record("Task exception was never retrieved", None))


@pytest.mark.slow
def test_render_and_gifs_refuse_tasks_they_cannot_draw():
    from s2l_jax.eval.run import EvalSetup, evaluate_policy

    out = run_cli("render", "--config", "experiments/configs/lift.py:smoke")
    assert (
        out.returncode == 1
        and out.stderr.strip() == "error: render draws Push-T only; the config's task is 'lift'"
    )
    with pytest.raises(ValueError, match=r"GIFs \(gif_episodes\) are drawn for Push-T only, not task 'lift'"):
        evaluate_policy(None, None, EvalSetup("lift", num_episodes=1), gifs=1)


def test_help_lists_the_flags():
    out = run_cli("--help")
    text = out.stdout + out.stderr
    assert "pipeline       the S2L main job" in text  # (absl exits 1 after --help)
    assert all(f"--{name}:" in text for name in ("config", "checkpoint", "out"))


@pytest.mark.parametrize(
    "command",
    [
        "pipeline",
        pytest.param("eval", marks=pytest.mark.slow),
        pytest.param("collect_demos", marks=pytest.mark.slow),
    ],
)
def test_out_on_a_file_is_refused_before_any_work(command, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("kept")
    config = {"pipeline": "pusht_s2l.py:smoke", "eval": "eval.py", "collect_demos": "pusht.py:default"}[
        command
    ]
    args = [command, f"--config=experiments/configs/{config}", "--checkpoint", str(tmp_path / "ckpt")]
    for out, line in (
        (afile, f"error: --out {afile} is a file; pass a folder"),
        (afile / "sub", f"error: --out {afile / 'sub'} lies under {afile}, which is a file; pass a folder"),
    ):
        done = run_cli(*args, "--out", str(out))
        assert done.returncode == 1 and "Traceback" not in done.stderr
        assert done.stderr.strip().splitlines()[-1] == line
    assert afile.read_text() == "kept"


def test_restore_errors_drop_tensorstore_specs_of_either_form():
    from s2l_jax.train.checkpoint import _root_cause

    for spec in (' [tensorstore_spec=\'{"driver": "zarr"}\']', " [tensorstore_spec[1]='{\"base\": {}}']"):
        inner = ValueError(f"OUT_OF_RANGE: Error reading: size 50{spec}")
        outer = RuntimeError("restore failed")
        outer.__cause__ = inner
        assert _root_cause(outer) == "ValueError: OUT_OF_RANGE: Error reading: size 50"
