"""Which stored teacher rollouts a collection sweep may reuse or extend (distill.sweep)."""

import json

import ml_collections
import numpy as np

from s2l_jax.data.replay_store import ReplayWriter
from s2l_jax.distill.sweep import _copy_atomic, _extends, _is_run_collection


def _config(run_dir, num_episodes=3, num_envs=3):
    collect = {"seed_start": 10, "num_episodes": num_episodes, "num_envs": num_envs, "mode_coef": 0.5}
    return ml_collections.ConfigDict({"run_dir": str(run_dir), "collect": collect})


def _store(run_dir, seeds):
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
