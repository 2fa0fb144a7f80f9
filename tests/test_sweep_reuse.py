"""Which stored teacher rollouts a collection sweep may reuse or extend (pipeline.sweep)."""

import json

import ml_collections
import numpy as np

from experiments.configs import pusht_s2l
from s2l_jax.data.replay_store import ReplayWriter
from s2l_jax.pipeline.lineage import check_inputs
from s2l_jax.pipeline.stages import collection_inputs
from s2l_jax.pipeline.sweep import (
    COLLECT_RECORD,
    _base_store,
    _copy_atomic,
    _extends,
    _is_run_collection,
    derived_student,
)


def _config(run_dir, num_episodes=3, num_envs=3):
    collect = {"seed_start": 10, "num_episodes": num_episodes, "num_envs": num_envs, "mode_coef": 0.5}
    return ml_collections.ConfigDict(
        {"run_dir": str(run_dir), "task": "pusht", "teacher": {}, "collect": collect}
    )


def _store(run_dir, seeds):
    """The run's `seeds` stored as rollouts, beside a teacher checkpoint recipe of the run."""
    teacher = run_dir / "teacher" / "ckpt"
    teacher.mkdir(parents=True, exist_ok=True)
    (teacher / "policy.json").write_text(json.dumps({"id": "t" * 32, "config": {"train": {"lr": 1e-3}}}))
    store = run_dir / "rollouts" / "rollouts.zarr"
    with ReplayWriter(store) as w:
        for s in seeds:
            w.append({"obs": np.full((2, 1), s, np.float32)}, {"seed": int(s)})
    return store


def test_only_a_complete_store_of_the_recorded_collection_counts_as_the_runs(tmp_path):
    cut = _store(tmp_path / "cut", [10, 11])  # an interrupted collection: 2 of 3 seeds
    assert not _is_run_collection(_config(tmp_path / "cut"), cut)
    whole = _store(tmp_path / "whole", [10, 11, 12])
    assert _is_run_collection(_config(tmp_path / "whole"), whole)
    assert not _is_run_collection(_config(tmp_path / "whole", num_episodes=4), whole)  # one seed short
    # the run recorded other settings: its store is not this config's collection
    other = _config(tmp_path / "whole").collect.to_dict() | {"mode_coef": 1.0}
    (tmp_path / "whole" / "report.json").write_text(json.dumps({"config": {"collect": other}}))
    assert not _is_run_collection(_config(tmp_path / "whole"), whole)
    assert not _is_run_collection(
        _config(tmp_path / "none"), tmp_path / "none" / "rollouts" / "rollouts.zarr"
    )
    # a store recorded as collected by another teacher, or on another env backend, is not the run's
    config = _config(tmp_path / "whole")
    (tmp_path / "whole" / "report.json").unlink()
    for field, value in (("teacher", {"id": "other"}), ("env", {"backend": "mjx", "physics": ""})):
        check_inputs(whole.parent, collection_inputs(config, config.collect) | {field: value}, "rollouts")
        assert not _is_run_collection(config, whole)
        (whole.parent / "inputs.json").unlink()
    check_inputs(whole.parent, collection_inputs(config, config.collect), "rollouts")
    assert _is_run_collection(config, whole)


def test_extends_needs_the_same_settings_more_episodes_and_whole_batches():
    base = _config("r").collect
    assert _extends(base, _config("r", num_episodes=9).collect)
    assert not _extends(base, _config("r", num_episodes=2).collect)
    assert not _extends(base, _config("r", num_episodes=9, num_envs=2).collect)
    assert not _extends(_config("r", num_envs=2).collect, _config("r", num_episodes=9, num_envs=2).collect)


def test_copy_atomic_replaces_a_leftover_partial_copy(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.txt").write_text("whole")
    leftover = tmp_path / "dest.copying"  # what an interrupted copy leaves behind
    leftover.mkdir()
    (leftover / "junk").write_text("x")
    _copy_atomic(src, tmp_path / "dest")
    assert sorted(p.name for p in (tmp_path / "dest").iterdir()) == ["a.txt"]
    assert not leftover.exists()


def _value_store(sweep_dir, value, num_episodes, seeds):
    """A sweep value's store of `seeds` with its collection settings recorded."""
    folder = sweep_dir / str(value)
    _store(folder, seeds)
    record = _config("r", num_episodes=num_episodes).collect.to_dict()
    (folder / "rollouts" / COLLECT_RECORD).write_text(json.dumps(record))
    return folder / "rollouts"


def test_base_store_is_the_largest_complete_collection_the_value_extends(tmp_path):
    run = tmp_path / "run"
    _store(run, [10, 11, 12])
    config = _config(run)
    sweep_dir = run / "sweep_collect.num_episodes"
    want = _config(run, num_episodes=9).collect
    # only the run's 3 episodes so far
    assert _base_store(config, want, sweep_dir, run_is_base=True) == run / "rollouts"
    assert _base_store(config, want, sweep_dir, run_is_base=False) is None
    # a finished 6-episode value beats the run's 3
    six = _value_store(sweep_dir, 6, 6, range(10, 16))
    assert _base_store(config, want, sweep_dir, run_is_base=True) == six
    # an interrupted copy-and-grow (the record copied from its 6-episode base, 7 episodes held) is no
    # base, and neither is a collection larger than the one asked for
    _value_store(sweep_dir, 8, 6, range(10, 17))
    _value_store(sweep_dir, 12, 12, range(10, 22))
    assert _base_store(config, want, sweep_dir, run_is_base=True) == six
    # other settings do not extend
    other = ml_collections.ConfigDict(want.to_dict() | {"mode_coef": 1.0})
    assert _base_store(config, other, sweep_dir, run_is_base=True) is None
    # nor does a value's store that records another env backend (a sweep of the run on MJX, say)
    inputs = collection_inputs(config, _config(run, num_episodes=6).collect)
    check_inputs(six, inputs | {"env": {"backend": "mjx", "physics": ""}}, "rollouts")
    assert _base_store(config, want, sweep_dir, run_is_base=True) == run / "rollouts"


def test_a_collection_value_leaves_the_students_stall_tail_and_the_run_config_as_they_were():
    config = pusht_s2l.get_config("cpu_plus")  # the variant whose student drops the stalled tails
    assert config.collect.stall_patience == 15 and config.teacher.policy.n_action_steps == 8
    assert config.student.data.stall_tail_steps == 120
    assert derived_student(config, "rule.mode_coef", 1.0).data.stall_tail_steps == 120
    assert derived_student(config, None, 5).data.stall_tail_steps == 120
    assert config.collect.stall_patience == 15  # the run's config is left as it was
    # smoke sets its tail to 0 outright, and a patience value keeps it
    assert derived_student(pusht_s2l.get_config("smoke"), "stall_patience", 5).data.stall_tail_steps == 0


def test_a_stall_patience_value_derives_the_students_stall_tail():
    config = pusht_s2l.get_config("cpu_plus")
    assert derived_student(config, "stall_patience", 5).data.stall_tail_steps == 40
    assert config.student.data.stall_tail_steps == 120  # the run's config is left as it was
    # a command-line style override of the patience moves the tail too
    config.collect.stall_patience = 4
    assert config.student.data.stall_tail_steps == 32
