"""DP robomimic low-dim checkpoints (Lift, Can, Square; delta and absolute actions) imported onto our tasks."""

import importlib.util

import jax
import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("dill")
pytest.importorskip("omegaconf")

from test_dp_import import BASE, make_cfg, robomimic_task_cfg, save_dp_ckpt

from s2l_jax.envs import robomimic_tasks
from s2l_jax.envs.registry import task_spec
from s2l_jax.pipeline.dp_import import DP_ROBOMIMIC_OBS_KEYS, config_from_dp_cfg, import_dp
from s2l_jax.train.checkpoint import load_policy

TINY = (8,)  # one U-Net level (DP's ConditionalUnet1D allows it): the cheapest compile
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
# (DP task, abs_action, obs_dim, action_dim, our task); obs = object (10 Lift / 14 Can, Square) + 9 robot dims
CASES = {
    "lift": ("lift", False, 19, 7, "lift"),
    "can_abs": ("can", True, 23, 10, "can_abs"),
    "square_abs": ("square", True, 23, 10, "square_abs"),
}


def test_obs_layout_matches_dp():
    """DP's robomimic low-dim obs: object, eef pos (3), eef quat (4), gripper qpos (2), in this order."""
    assert DP_ROBOMIMIC_OBS_KEYS == ("object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
    assert robomimic_tasks.ROBOT_KEYS == DP_ROBOMIMIC_OBS_KEYS[1:]  # the env's obs: object keys, then these
    if importlib.util.find_spec("h5py") is not None:  # the robomimic hdf5 reader's default keys
        from s2l_jax.data.robomimic_hdf5 import DEFAULT_OBS_KEYS

        assert DEFAULT_OBS_KEYS == DP_ROBOMIMIC_OBS_KEYS
    for name, dims in {"lift": 19, "can": 23, "square": 23}.items():
        assert robomimic_tasks.TASKS[name].obs_dim == task_spec(name).obs_dim == dims
    for name in ("lift", "can", "square"):
        assert task_spec(name).action_dim == 7 and task_spec(f"{name}_abs").action_dim == 10


def _import(tmp_path, case, **task_kw):
    task, abs_action, obs_dim, action_dim, _ = CASES[case]
    node = robomimic_task_cfg(task, obs_dim, action_dim, abs_action=abs_action, **task_kw)
    path = tmp_path / f"{case}.ckpt"
    save_dp_ckpt(path, obs_dim, action_dim, down_dims=TINY, task=node, num_inference_steps=2)
    return import_dp(path, tmp_path / case, BASE)


@pytest.mark.parametrize("case", list(CASES))
def test_robomimic_import_round_trip(tmp_path, case):
    _, abs_action, obs_dim, action_dim, ours = CASES[case]
    result = _import(tmp_path, case)
    assert (result.task, result.abs_action) == (ours, abs_action)
    policy, params, config = load_policy(result)
    spec = task_spec(config.task)
    assert config.task == ours and bool(config.data.abs_action) == abs_action
    # the base config's demos are Push-T's, so the recipe names DP's dataset instead
    assert config.data.format == "robomimic_hdf5"
    assert config.data.path.endswith("low_dim_abs.hdf5" if abs_action else "low_dim.hdf5")
    assert (
        (policy.spec.obs_dim, policy.spec.action_dim)
        == (spec.obs_dim, spec.action_dim)
        == (obs_dim, action_dim)
    )
    obs = np.zeros((2, policy.spec.n_obs_steps, obs_dim), np.float32)
    # policy.predict, compiled without LLVM's optimisations: ~4 s instead of ~28 s on the busy 2-core CPU
    predict = (
        jax.jit(policy.predict).lower(params, obs, jax.random.key(0)).compile(compiler_options=FAST_COMPILE)
    )
    chunk = predict(params, obs, jax.random.key(0))
    assert chunk.shape == (2, 16, action_dim) and np.isfinite(np.asarray(chunk)).all()


def _cfg(task, obs_dim, action_dim, **task_kw):
    node = robomimic_task_cfg(task, obs_dim, action_dim, **task_kw)
    return make_cfg(obs_dim, action_dim, down_dims=TINY, task=node)


@pytest.mark.parametrize(
    "task_kw,action_dim,expected",
    [
        (
            dict(abs_action=True, name="square_lowdim_abs", with_abs_field=False),
            10,
            "square_abs",
        ),  # name says _abs
        (dict(abs_action=False, with_abs_field=False), 7, "square"),  # no abs field: 7-D actions are deltas
        (dict(abs_action=True, with_abs_field=False), 10, "square_abs"),  # the dataset path says low_dim_abs
        (dict(abs_action=False), 7, "square"),
    ],
)
def test_dp_square_task_names_map_onto_ours(task_kw, action_dim, expected):
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(_cfg("square", 23, action_dim, **task_kw), resolve=False)
    config = config_from_dp_cfg(cfg, BASE)
    assert config.task == expected and bool(config.data.abs_action) == expected.endswith("_abs")


def test_dp_task_mismatches_are_errors():
    from omegaconf import OmegaConf

    plain = lambda c: OmegaConf.to_container(c, resolve=False)
    with pytest.raises(ValueError, match=r"our task 'square' has 23 and 7"):  # abs_action False, 10-D actions
        config_from_dp_cfg(plain(_cfg("square", 23, 10, abs_action=False)), BASE)
    with pytest.raises(ValueError, match="maps to none of our tasks"):
        config_from_dp_cfg(plain(_cfg("tool_hang", 53, 10)), BASE)
    cfg = plain(_cfg("can", 23, 10))
    cfg["task"]["obs_keys"] = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
    with pytest.raises(ValueError, match="obs_keys"):
        config_from_dp_cfg(cfg, BASE)


@pytest.mark.slow
def test_imported_lift_policy_runs_in_robosuite(tmp_path):
    """One Lift episode of an imported (untrained) DP policy in the real env (robosuite, ~10 s to build)."""
    pytest.importorskip("robosuite")
    from s2l_jax.envs.noise import NoiseConfig
    from s2l_jax.eval.run import EvalSetup, evaluate_policy

    policy, params, config = load_policy(_import(tmp_path, "lift"))
    report = evaluate_policy(policy, params, EvalSetup(config.task, num_episodes=1), NoiseConfig())
    assert report["n_episodes"] == 1 and report["seeds"] == [task_spec("lift").test_seed_start]
    assert 0 < report["mean_length"] <= robomimic_tasks.MAX_STEPS
