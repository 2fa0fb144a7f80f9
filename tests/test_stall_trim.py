"""Training-data filters on teacher rollouts: stalled episodes lose their no-progress tail."""

import numpy as np
import pytest

from experiments.configs import pusht_teacher
from s2l_jax.data.replay_store import ReplayWriter
from s2l_jax.train.loop import load_demos


def _store(path, lengths, stalled):
    rng = np.random.default_rng(0)
    with ReplayWriter(path) as w:
        for seed, (n, st) in enumerate(zip(lengths, stalled)):
            steps = {"obs": rng.normal(size=(n, 20)).astype(np.float32), "action": rng.normal(size=(n, 2)).astype(np.float32)}  # fmt: skip
            w.append(steps, {"seed": seed, "score": 0.5, "stalled": st})
    return str(path)


def _config(path, **data):
    c = pusht_teacher.get_config("smoke")
    c.data.path, c.data.format = path, "replay"
    c.data.update(data)
    return c


def test_stalled_tails_are_dropped(tmp_path):
    path = _store(tmp_path / "r.zarr", [50, 40, 130, 30], [False, True, True, True])
    obs_all, act_all, ends_all = load_demos(_config(path))
    assert ends_all.tolist() == [50, 90, 220, 250]
    obs, act, ends = load_demos(_config(path, stall_tail_steps=25, min_episode_steps=10))
    # 50 kept whole; 40 -> 15; 130 -> 105; 30 -> 5 < 10 dropped
    assert ends.tolist() == [50, 65, 170]
    np.testing.assert_array_equal(obs[50:65], obs_all[50:65])  # the head of episode 1
    np.testing.assert_array_equal(act[65:170], act_all[90:195])  # the head of episode 2
    with pytest.raises(ValueError, match="trimming stalled tails"):
        load_demos(_config(_store(tmp_path / "s.zarr", [20], [True]), stall_tail_steps=20))


def test_extra_paths_join_whole_after_the_filtered_store(tmp_path):
    path = _store(tmp_path / "r.zarr", [50, 40], [False, True])
    demos = _store(tmp_path / "d.zarr", [30, 20], [True, True])  # flags are ignored for extra stores
    obs_r, act_r, _ = load_demos(_config(path, stall_tail_steps=25, min_episode_steps=10))
    obs_d, act_d, _ = load_demos(_config(demos))
    obs, act, ends = load_demos(
        _config(path, stall_tail_steps=25, min_episode_steps=10, extra_paths=(demos,))
    )
    assert ends.tolist() == [50, 65, 95, 115]
    np.testing.assert_array_equal(obs, np.concatenate([obs_r, obs_d]))
    np.testing.assert_array_equal(act[:65], act_r)
    np.testing.assert_array_equal(act[65:], act_d)
