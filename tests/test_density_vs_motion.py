"""benchmarks/density_vs_motion.py: per-decision candidate motion and its rank correlation with density."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from s2l_jax.data.replay_store import ReplayWriter

_spec = importlib.util.spec_from_file_location(
    "density_vs_motion", Path(__file__).parents[1] / "benchmarks" / "density_vs_motion.py"
)
dvm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dvm)


def test_spearman_rows_is_one_for_monotone_rows_and_minus_one_for_reversed():
    a = np.array([[1.0, 5.0, 2.0, 9.0], [0.3, 0.1, 0.2, 0.4]])
    np.testing.assert_allclose(dvm.spearman_rows(a, a**3), [1.0, 1.0])
    np.testing.assert_allclose(dvm.spearman_rows(a, -a), [-1.0, -1.0])
    # one swapped pair of 4: 1 - 6 * 2 / (4 * 15) = 0.8
    np.testing.assert_allclose(
        dvm.spearman_rows(np.array([[1.0, 2, 3, 4]]), np.array([[2.0, 1, 3, 4]])), [0.8]
    )


def test_decision_motion_measures_from_the_agent_at_each_decision(tmp_path):
    # one episode of 5 steps, decisions every 2 steps (3 decisions), agent at obs dims (0, 1)
    obs = np.zeros((5, 3), np.float32)
    obs[:, 0] = [0, 1, 10, 11, 20]  # agent x at steps 0..4; decisions see x = 0, 10, 20
    cands = np.zeros((3, 2, 4, 2), np.float32)  # (decision, candidate, horizon, action)
    cands[:, 0, 2] = [[3, 4], [10, 1], [20, 0]]  # candidate 0's slot-2 target
    cands[:, 1, 2] = [[0, 0], [16, 8], [26, 8]]  # candidate 1's
    z = np.array([[0.1, 0.2], [0.3, 0.1], [0.5, 0.4]], np.float32)
    with ReplayWriter(tmp_path / "r.zarr") as w:
        w.append(
            {"obs": obs, "action": np.zeros((5, 2), np.float32)},
            {"seed": 0},
            {"candidates": cands, "density": z},
        )
    motion, dens = dvm.decision_motion(tmp_path / "r.zarr", n_exec=2, agent_dims=(0, 1), slot=2)
    np.testing.assert_allclose(motion, [[5.0, 0.0], [1.0, 10.0], [0.0, 10.0]])
    np.testing.assert_array_equal(dens, z)


def test_a_workdir_of_other_settings_is_not_resumed(tmp_path):
    settings = {"checkpoint": "/t/ckpt", "variant": "cpu", "mode_coef": 0.0}
    dvm.check_workdir(tmp_path / "w", settings)  # fresh: recorded
    dvm.check_workdir(tmp_path / "w", settings)  # the same: resumed
    with pytest.raises(SystemExit, match="differing: mode_coef"):
        dvm.check_workdir(tmp_path / "w", settings | {"mode_coef": 0.5})
    (tmp_path / "old" / "rollouts.zarr").mkdir(parents=True)  # a store from before settings were recorded
    with pytest.raises(SystemExit, match="without recorded settings"):
        dvm.check_workdir(tmp_path / "old", settings)
