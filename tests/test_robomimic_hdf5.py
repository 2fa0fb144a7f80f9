"""robomimic hdf5: export → import round trip, a file laid out like a real low_dim.hdf5, clear errors."""

import json
import os

import h5py
import numpy as np
import pytest

from s2l_jax.data.replay_store import ReplayWriter, StoreError, load_replay
from s2l_jax.data.robomimic_hdf5 import (
    DEFAULT_OBS_KEYS,
    episodes_from_replay,
    read_robomimic_hdf5,
    write_robomimic_hdf5,
)

ENV_ARGS = {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20, "robots": ["Panda"]}}
OBJECT_DIM = {"Lift": 10, "PickPlaceCan": 14}


def _episode(rng, n, object_dim=10):
    obs = {
        "object": rng.normal(size=(n, object_dim)),
        "robot0_eef_pos": rng.normal(size=(n, 3)),
        "robot0_eef_quat": rng.normal(size=(n, 4)),
        "robot0_gripper_qpos": rng.normal(size=(n, 2)),
    }
    return {"obs": obs, "actions": rng.uniform(-1, 1, (n, 7)), "states": rng.normal(size=(n, 32))}


def write_real_layout(path, lengths, env_name="Lift", masks=None, drop=None):
    """A file laid out like robomimic's released low_dim.hdf5, written with h5py directly.

    Each step's obs/object[:, 0] holds 1000·demo index + step, so tests can check the read order.
    """
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({**ENV_ARGS, "env_name": env_name})
        data.attrs["total"] = int(sum(lengths))
        for i, n in enumerate(lengths):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = n
            g.attrs["model_file"] = "<mujoco model='x'/>"
            ep = _episode(rng, n, OBJECT_DIM[env_name])
            ep["obs"]["object"][:, 0] = 1000 * i + np.arange(n)
            for k, v in ep["obs"].items():
                if (i, f"obs/{k}") != drop:
                    g.create_dataset(f"obs/{k}", data=v)
                g.create_dataset(f"next_obs/{k}", data=v)
            for k in ("actions", "states"):
                g.create_dataset(k, data=ep[k])
            g.create_dataset("rewards", data=np.zeros(n))
            g.create_dataset("dones", data=np.eye(n)[-1])
        for k, v in (masks or {}).items():
            f.create_dataset(f"mask/{k}", data=np.array([f"demo_{i}" for i in v], dtype="S"))
    return str(path)


def test_round_trip_from_a_replay_store(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [_episode(rng, n) for n in (5, 8, 3)]
    with ReplayWriter(tmp_path / "demos.zarr") as w:
        for ep in episodes:
            w.append({**ep["obs"], "action": ep["actions"], "states": ep["states"]}, {"seed": 1})
    replay = load_replay(tmp_path / "demos.zarr")
    out = write_robomimic_hdf5(
        tmp_path / "low_dim.hdf5",
        episodes_from_replay(replay, DEFAULT_OBS_KEYS, state_key="states"),
        ENV_ARGS,
        masks={"train": [0, 2], "valid": ["demo_1"]},
    )
    demos = read_robomimic_hdf5(out, load_states=True)
    expected_obs = np.concatenate(
        [np.concatenate([ep["obs"][k] for k in DEFAULT_OBS_KEYS], 1) for ep in episodes]
    )
    np.testing.assert_array_equal(demos.obs, expected_obs.astype(np.float32))
    np.testing.assert_array_equal(demos.actions, replay.data["action"].astype(np.float32))
    np.testing.assert_array_equal(demos.states, replay.data["states"])
    assert demos.episode_ends.tolist() == [5, 13, 16] and demos.obs.shape == (16, 19)
    assert demos.env_args == ENV_ARGS
    assert demos.obs_dims == {
        "object": 10,
        "robot0_eef_pos": 3,
        "robot0_eef_quat": 4,
        "robot0_gripper_qpos": 2,
    }
    train = read_robomimic_hdf5(out, filter_key="train")
    assert train.demo_names == ["demo_0", "demo_2"] and train.episode_ends.tolist() == [5, 8]
    with h5py.File(out) as f:
        assert f["data"].attrs["total"] == 16 and f["data/demo_1"].attrs["num_samples"] == 8
        assert f["mask/valid"][()].tolist() == [b"demo_1"]
        # next_obs is obs shifted by one, the last step repeating the final observation
        pos = episodes[0]["obs"]["robot0_eef_pos"]
        np.testing.assert_array_equal(
            f["data/demo_0/next_obs/robot0_eef_pos"][()], np.concatenate([pos[1:], pos[-1:]])
        )
        assert f["data/demo_2/dones"][()].tolist() == [0, 0, 1]
    assert sorted(os.listdir(tmp_path)) == ["demos.zarr", "low_dim.hdf5"]  # no temp file left behind


def test_export_refuses_to_overwrite_and_validates(tmp_path):
    rng = np.random.default_rng(0)
    path = write_robomimic_hdf5(tmp_path / "a.hdf5", [_episode(rng, 4)], ENV_ARGS)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_robomimic_hdf5(path, [_episode(rng, 4)], ENV_ARGS)
    write_robomimic_hdf5(path, [_episode(rng, 6)], ENV_ARGS, overwrite=True)
    assert read_robomimic_hdf5(path).episode_ends.tolist() == [6]
    bad = _episode(rng, 4)
    bad["states"] = bad["states"][:3]
    with pytest.raises(ValueError, match="episode 0: states has 3 rows but actions has 4"):
        write_robomimic_hdf5(tmp_path / "b.hdf5", [bad], ENV_ARGS)
    with pytest.raises(ValueError, match="env_args lacks"):
        write_robomimic_hdf5(tmp_path / "b.hdf5", [_episode(rng, 4)], {"env_name": "Lift"})
    assert not (tmp_path / "b.hdf5").exists()


@pytest.mark.parametrize(("env_name", "obs_dim"), [("Lift", 19), ("PickPlaceCan", 23)])
def test_real_layout_orders_demos_numerically(tmp_path, env_name, obs_dim):
    lengths = [3 + (i % 4) for i in range(12)]  # demo_0 .. demo_11
    path = write_real_layout(tmp_path / "low_dim.hdf5", lengths, env_name, masks={"train": [11, 2, 10, 9]})
    demos = read_robomimic_hdf5(path)
    assert demos.demo_names == [f"demo_{i}" for i in range(12)]  # demo_10 after demo_9, not after demo_1
    assert demos.obs.shape == (sum(lengths), obs_dim) and demos.actions.shape == (sum(lengths), 7)
    assert demos.episode_ends.tolist() == np.cumsum(lengths).tolist()
    starts = np.concatenate([[0], demos.episode_ends[:-1]])
    np.testing.assert_array_equal(demos.obs[starts, 0], 1000 * np.arange(12))
    assert demos.env_args["env_name"] == env_name
    train = read_robomimic_hdf5(path, filter_key="train")
    assert train.demo_names == ["demo_2", "demo_9", "demo_10", "demo_11"]
    np.testing.assert_array_equal(
        train.obs[np.concatenate([[0], train.episode_ends[:-1]]), 0], [2000, 9000, 10000, 11000]
    )
    replay = train.to_replay()
    assert replay.num_episodes == 4 and replay.episodes[2] == {"demo": "demo_10"}


def test_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="robomimic dataset not found"):
        read_robomimic_hdf5(tmp_path / "nothing.hdf5")

    missing = write_real_layout(tmp_path / "missing.hdf5", [3, 4, 5], drop=(1, "obs/robot0_eef_quat"))
    with pytest.raises(StoreError, match=r"data/demo_1 has no 'obs/robot0_eef_quat'"):
        read_robomimic_hdf5(missing)

    with h5py.File(tmp_path / "nodata.hdf5", "w") as f:
        f.create_group("mask")
    with pytest.raises(StoreError, match="has no 'data' group"):
        read_robomimic_hdf5(tmp_path / "nodata.hdf5")

    with h5py.File(tmp_path / "empty.hdf5", "w") as f:
        f.create_group("data").attrs["env_args"] = json.dumps(ENV_ARGS)
    with pytest.raises(StoreError, match="empty dataset"):
        read_robomimic_hdf5(tmp_path / "empty.hdf5")

    good = write_real_layout(tmp_path / "good.hdf5", [3, 4], masks={"train": [0]})
    with pytest.raises(StoreError, match=r"unknown filter key 'valid'; mask/ has \['train'\]"):
        read_robomimic_hdf5(good, filter_key="valid")

    with h5py.File(good, "a") as f:
        del f["data/demo_1/actions"]
        f["data/demo_1/actions"] = np.zeros((5, 7))
    with pytest.raises(StoreError, match="data/demo_1: obs/object has 4 rows but actions has 5"):
        read_robomimic_hdf5(good)

    with h5py.File(good, "a") as f:
        f["data"].attrs["env_args"] = "{'env_name': 'Lift'"
    with pytest.raises(StoreError, match=r"env_args'\] is not valid JSON"):
        read_robomimic_hdf5(good)

    (tmp_path / "text.hdf5").write_text("not an hdf5 file")
    with pytest.raises(StoreError, match="is not an HDF5 file"):
        read_robomimic_hdf5(tmp_path / "text.hdf5")

    whole = open(write_real_layout(tmp_path / "whole.hdf5", [30, 40]), "rb").read()
    (tmp_path / "cut.hdf5").write_bytes(whole[: len(whole) // 2])  # signature intact, rest truncated
    with pytest.raises(StoreError, match="corrupt or truncated"):
        read_robomimic_hdf5(tmp_path / "cut.hdf5")
