"""Training-data filters on teacher rollouts: stalled episodes lose their no-progress tail, hovering
steps their windows."""

import numpy as np
import pytest

from experiments.configs import pusht_teacher
from s2l_jax.data.replay_store import ReplayWriter
from s2l_jax.data.sequences import still_steps
from s2l_jax.train.data import drop_still_windows, load_demos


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


def test_still_steps_flag_hovering_within_each_episode():
    # episode 0 (6 steps): moves 3/step, then holds at x=9 from step 3; episode 1 (4 steps): holds at 100
    x = np.array([0, 3, 6, 9, 9, 9, 100, 100, 100, 100], np.float64)
    pos = np.stack([x, np.zeros_like(x)], axis=1)
    still = still_steps(pos, np.array([6, 10]), steps=2, min_motion=1.0)
    # step t is judged on pos[t + 2] - pos[t] within its episode; the last 2 steps of an episode never are
    assert still.tolist() == [False, False, False, True, False, False, True, True, False, False]
    with pytest.raises(ValueError, match="steps must be"):
        still_steps(pos, np.array([6, 10]), steps=0, min_motion=1.0)


def test_drop_still_windows_keeps_the_moving_steps_of_student_windows(tmp_path):
    n = 40
    obs = np.zeros((n, 20), np.float32)
    obs[:20, 18] = 2.0 * np.arange(20)  # the agent moves 2 px a step for 20 steps, then stops at x=38
    obs[20:, 18] = 38.0
    data = {"obs": np.arange(n)[:, None].astype(np.float32), "action": np.zeros((n, 1, 2), np.float32)}
    cfg = _config("unused", drop_still_px=5.0, still_steps=4, still_dims=(18, 19))
    kept, dropped = drop_still_windows(data, obs, np.array([n]), cfg.data)
    # steps 0..16 move >= 5 px in 4 steps (16: 38 - 32 = 6); 17..35 are still (17: 38 - 34 = 4 < 5);
    # 36..39 lie within 4 steps of the end and are not judged
    assert dropped == 19 and kept["obs"][:, 0].tolist() == [*range(17), 36, 37, 38, 39]
    assert kept["action"].shape == (21, 1, 2)
    off, none = drop_still_windows(data, obs, np.array([n]), _config("unused").data)
    assert none == 0 and off is data
    with pytest.raises(ValueError, match="still_dims"):
        drop_still_windows(
            data, obs, np.array([n]), _config("unused", drop_still_px=5.0, still_dims=(20,)).data
        )
    with pytest.raises(ValueError, match="per-step"):
        drop_still_windows({"obs": data["obs"][:10]}, obs, np.array([n]), cfg.data)
