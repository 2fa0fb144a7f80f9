"""Training from public layouts (DP's Push-T zarr, robomimic hdf5) via `data.format`; normalizer rules."""

import numpy as np
import pytest
import zarr

from experiments.configs import pusht_teacher
from s2l_jax.data.dataset_formats import load_training_replay, normalizer_family
from s2l_jax.data.normalizer_rules import fit_family_normalizers, robomimic_normalizers
from s2l_jax.data.robomimic_hdf5 import write_robomimic_hdf5
from s2l_jax.train.checkpoint import load_policy
from s2l_jax.train.data import load_demos
from s2l_jax.train.loop import train_and_evaluate

ENV_ARGS = {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}}


def test_robomimic_rule_hand_computed():
    obs = np.array([[1.0, -4.0, 0.5], [2.0, 3.0, -0.5]])
    delta = np.array([[0.5, -1.0], [0.0, 1.0]])
    obs_norm, act_norm = robomimic_normalizers(obs, delta)
    np.testing.assert_allclose(obs_norm.scale, [0.25, 0.25, 0.25])  # one scale: 1 / max|x| = 1/4
    np.testing.assert_allclose(obs_norm.offset, [0, 0, 0])
    np.testing.assert_allclose(obs_norm.normalize(obs[1]), [0.5, 0.75, -0.125])
    np.testing.assert_allclose(act_norm.scale, [1, 1])
    np.testing.assert_allclose(act_norm.offset, [0, 0])
    # absolute: position x ∈ [0, 2], y ∈ [−1, 3], z constant 5 → scale 1, 0.5, 1; offset −1, −0.5, −5
    rot6d = np.array([[1.0, 0, 0, 0, 1, 0], [0, -1, 0, 1, 0, 0]])
    abs10 = np.concatenate([[[0.0, -1.0, 5.0], [2.0, 3.0, 5.0]], rot6d, [[-1.0], [1.0]]], axis=1)
    _, abs_norm = robomimic_normalizers(obs, abs10, abs_action=True)
    np.testing.assert_allclose(abs_norm.scale, [1, 0.5, 1] + [1] * 7)
    np.testing.assert_allclose(abs_norm.offset, [-1, -0.5, -5] + [0] * 7)
    np.testing.assert_allclose(abs_norm.normalize(abs10[1]), [1, 1, 0, 0, -1, 0, 1, 0, 0, 1])
    with pytest.raises(ValueError, match="10 dims per arm"):
        robomimic_normalizers(obs, delta, abs_action=True)
    pusht_obs_norm, _ = fit_family_normalizers(obs, delta, "pusht")
    np.testing.assert_allclose(pusht_obs_norm.scale, [2.0, 2 / 7, 2.0])  # per-dim min-max instead


def test_family_follows_format_task_and_override():
    c = pusht_teacher.get_config("smoke")
    assert normalizer_family(c) == "pusht"
    c.data.format = "robomimic_hdf5"
    assert normalizer_family(c) == "robomimic"
    c.data.format, c.task = "replay", "lift"
    assert normalizer_family(c) == "robomimic"
    c.data.normalizer = "pusht"
    assert normalizer_family(c) == "pusht"
    c.data.format = "csv"
    with pytest.raises(ValueError, match=r"unknown data\.format 'csv'"):
        load_training_replay(c.data)


def _dp_pusht_zarr(path, ends, rng):
    """DP's pusht_cchi_v7_replay.zarr layout (zarr format 2), written with zarr directly."""
    n = ends[-1]
    root = zarr.open_group(path, mode="w", zarr_format=2)
    arrays = {
        "action": rng.uniform(0, 512, (n, 2)).astype(np.float32),
        "state": rng.uniform(0, 512, (n, 5)).astype(np.float32),
        "keypoint": rng.uniform(0, 512, (n, 9, 2)).astype(np.float32),
        "n_contacts": np.zeros((n, 1), np.float32),
        "img": np.zeros((n, 96, 96, 3), np.float32),
    }
    for k, v in arrays.items():
        root.require_group("data").create_array(k, shape=v.shape, dtype=v.dtype)[:] = v
    root.require_group("meta").create_array("episode_ends", shape=(len(ends),), dtype=np.int64)[:] = ends
    return str(path), arrays


def _short_run(config):
    config.eval.val_episodes = 0  # no env in the loop: these tests are about the data path
    config.train.num_steps, config.train.steps_per_call = 20, 10
    config.train.eval_every = config.train.ckpt_every = 20
    return config


@pytest.mark.slow
def test_trains_from_dp_pusht_zarr(tmp_path):
    path, arrays = _dp_pusht_zarr(
        tmp_path / "pusht_cchi_v7_replay.zarr", [12, 30, 41], np.random.default_rng(0)
    )
    c = _short_run(pusht_teacher.get_config("smoke"))
    c.data.path, c.data.format = path, "dp_zarr"
    obs, actions, ends = load_demos(c)
    assert obs.shape == (41, 20) and ends.tolist() == [12, 30, 41]
    np.testing.assert_array_equal(actions, arrays["action"])
    np.testing.assert_array_equal(obs[:, :18], arrays["keypoint"].reshape(41, 18))
    np.testing.assert_array_equal(obs[:, 18:], arrays["state"][:, :2])
    summary = train_and_evaluate(c, tmp_path / "run")
    assert summary["finished"] and summary["num_episodes"] == 3
    policy, _, _ = load_policy(tmp_path / "run" / "ckpt", which="latest")
    np.testing.assert_allclose(policy.action_norm.input_max, arrays["action"].max(0))  # Push-T min-max rule
    np.testing.assert_allclose(policy.action_norm.scale, 2 / np.ptp(arrays["action"], axis=0), rtol=1e-5)


@pytest.mark.slow
def test_trains_from_robomimic_hdf5(tmp_path):
    rng = np.random.default_rng(0)
    episodes = []
    for n in (9, 14, 11, 10):
        obs = {"object": rng.normal(size=(n, 10)), "robot0_eef_pos": rng.normal(size=(n, 3)),
               "robot0_eef_quat": rng.normal(size=(n, 4)), "robot0_gripper_qpos": rng.normal(size=(n, 2))}  # fmt: skip
        episodes.append({"obs": obs, "actions": rng.uniform(-1, 1, (n, 7))})
    path = write_robomimic_hdf5(tmp_path / "low_dim.hdf5", episodes, ENV_ARGS, masks={"train": [0, 1, 3]})
    c = _short_run(pusht_teacher.get_config("smoke"))
    c.data.path, c.data.format, c.data.filter_key = path, "robomimic_hdf5", "train"
    obs, actions, ends = load_demos(c)
    assert obs.shape == (33, 19) and actions.shape == (33, 7) and ends.tolist() == [9, 23, 33]
    # the config's own fields (settable as --config.data.*): () = DP's obs keys, "" = every demo
    assert pusht_teacher.get_config("cpu").data.obs_keys == () and c.data.abs_action is False
    c.data.obs_keys = ("object", "robot0_eef_pos")
    assert load_demos(c)[0].shape == (33, 13)
    c.data.obs_keys, c.data.filter_key = (), ""
    assert load_demos(c)[2].tolist() == [9, 23, 34, 44]
    c.data.filter_key = "train"
    summary = train_and_evaluate(c, tmp_path / "run")
    assert summary["finished"] and summary["num_episodes"] == 3
    policy, _, _ = load_policy(tmp_path / "run" / "ckpt", which="latest")
    assert (policy.spec.obs_dim, policy.spec.action_dim) == (19, 7)
    np.testing.assert_allclose(policy.obs_norm.scale, np.full(19, 1 / np.abs(obs).max()), rtol=1e-6)
    np.testing.assert_allclose(policy.action_norm.scale, np.ones(7))
