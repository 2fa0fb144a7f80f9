"""Normalizers: min-max limits, DP's constant-dim rule, global abs-max, concat and serialisation."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.data.normalizer import Normalizer, concat, global_abs_max, identity, min_max


def test_min_max_maps_limits_and_round_trips():
    data = np.array([[0.0, -2.0], [10.0, 2.0], [5.0, 0.0]])
    norm = min_max(data)
    np.testing.assert_allclose(norm.scale, [0.2, 0.5])
    np.testing.assert_allclose(norm.offset, [-1.0, 0.0])
    np.testing.assert_allclose(norm.normalize(data.min(0)), [-1, -1], atol=1e-6)
    np.testing.assert_allclose(norm.normalize(data.max(0)), [1, 1], atol=1e-6)
    np.testing.assert_allclose(norm.normalize(data), [[-1, -1], [1, 1], [0, 0]], atol=1e-6)
    np.testing.assert_allclose(norm.unnormalize(norm.normalize(data)), data, atol=1e-5)
    np.testing.assert_allclose(norm.input_mean, [5.0, 0.0])
    np.testing.assert_allclose(norm.input_std, [5.0, 2.0])  # ddof=1 like torch.std


def test_min_max_out_range_and_leading_axes():
    keypoints = np.stack([np.zeros((9, 2)), np.full((9, 2), 4.0)])  # (N=2, 9, 2): stats over N and 9
    norm = min_max(keypoints, out_range=(0.0, 1.0))
    assert norm.dim == 2
    np.testing.assert_allclose(norm.normalize(keypoints[1]), np.ones((9, 2)))
    with pytest.raises(ValueError, match="out_range"):
        min_max(keypoints, out_range=(1.0, 0.0))


def test_min_max_constant_dim_follows_dp():
    data = np.array([[1.0, 5.0], [3.0, 5.0]])
    norm = min_max(data)
    # constant dim: scale 1, offset = mid(out_range) - min, so the constant maps to 0
    np.testing.assert_allclose(norm.scale, [1.0, 1.0])
    np.testing.assert_allclose(norm.offset, [-2.0, -5.0])
    np.testing.assert_allclose(norm.normalize(np.array([3.0, 5.0])), [1.0, 0.0])
    np.testing.assert_allclose(norm.unnormalize(np.array([0.0, 0.5])), [2.0, 5.5])


def test_global_abs_max():
    data = np.array([[1.0, -4.0], [2.0, 3.0]])
    norm = global_abs_max(data)
    np.testing.assert_allclose(norm.scale, [0.25, 0.25])
    np.testing.assert_allclose(norm.offset, [0.0, 0.0])
    np.testing.assert_allclose(norm.normalize(data), data / 4)
    np.testing.assert_allclose(global_abs_max(np.zeros((3, 2))).scale, [1.0, 1.0])


def test_identity_and_concat_for_abs_actions():
    actions = np.array([[0.0, 10.0, -1.0, 0.3, -0.7], [2.0, 20.0, 1.0, 0.1, 0.9]])  # pos(3) + 2 other dims
    norm = concat([min_max(actions[:, :3]), identity(data=actions[:, 3:])])
    np.testing.assert_allclose(norm.scale, [1.0, 0.2, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(norm.offset, [-1.0, -3.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(norm.normalize(actions[1]), [1.0, 1.0, 1.0, 0.1, 0.9], atol=1e-6)
    np.testing.assert_allclose(norm.input_max, actions.max(0), atol=1e-6)
    blank = identity(3)
    assert blank.dim == 3 and np.all(np.isnan(blank.input_min))
    np.testing.assert_array_equal(blank.normalize(np.array([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        identity()


def test_dict_round_trip_and_dp_params():
    norm = min_max(np.array([[0.0, 1.0], [4.0, 3.0]]))
    d = json.loads(json.dumps(norm.to_dict()))
    assert set(d) == {"scale", "offset", "input_stats"} and set(d["input_stats"]) == {
        "min",
        "max",
        "mean",
        "std",
    }
    back = Normalizer.from_dict(d)
    for field in ("scale", "offset", "input_min", "input_max", "input_mean", "input_std"):
        np.testing.assert_array_equal(getattr(back, field), getattr(norm, field))
    dp_like = Normalizer.from_dict({"scale": np.array([2.0]), "offset": np.array([1.0])})  # no input_stats
    assert np.isnan(dp_like.input_mean).all()
    np.testing.assert_allclose(dp_like.unnormalize(np.array([3.0])), [1.0])


def test_works_as_jax_pytree_under_jit():
    norm = min_max(np.array([[0.0, -2.0], [10.0, 2.0]]))
    x = jnp.array([[5.0, 1.0]])
    y = jax.jit(lambda n, v: n.normalize(v))(norm, x)
    assert isinstance(y, jax.Array)
    np.testing.assert_allclose(y, [[0.0, 0.5]], atol=1e-6)
    back = jax.jit(lambda n, v: n.unnormalize(v))(jax.device_put(norm), y)
    np.testing.assert_allclose(back, x, atol=1e-5)
    assert len(jax.tree_util.tree_leaves(norm)) == 6
