"""Mode-seeking selection on hand-built candidate sets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.policies.mode_seeking import (
    farthest_kept,
    knn_density,
    num_kept,
    select,
    select_batch,
    selection_probs,
)

H, A = 4, 2


def _cluster(rng, centre, n, spread=0.05):
    return centre + spread * rng.standard_normal((n, H, A))


def _two_clusters(seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(np.concatenate([_cluster(rng, 0.0, 10), _cluster(rng, 1.0, 6)]), jnp.float32)


def test_density_hand_computed_in_one_dimension():
    # Six 1-step, 1-D chunks; N=6, 3 modes -> k=2: rho_i = mean of the two nearest distances.
    x = jnp.array([0.0, 1.0, 3.0, 6.0, 10.0, 15.0]).reshape(6, 1, 1)
    rho = np.array([(1 + 3) / 2, (1 + 2) / 2, (2 + 3) / 2, (3 + 4) / 2, (4 + 5) / 2, (5 + 9) / 2])
    phi = 1 / (rho + 1e-6)
    np.testing.assert_allclose(np.asarray(knn_density(x, n_modes=3)), phi / phi.sum(), rtol=1e-5)


def test_distance_is_mean_over_timesteps_of_l2():
    a = jnp.zeros((1, 2, 2))
    b = jnp.array([[[3.0, 4.0], [0.0, 1.0]]])  # per-step norms 5 and 1 -> mean 3
    z = knn_density(jnp.concatenate([a, b, b + 100.0]), n_modes=3)  # k = 1
    # rho: a -> 3, b -> 3, far -> |100| offsets: sqrt(2)*100 per step
    rho = np.array([3.0, 3.0, np.sqrt(2) * 100])
    phi = 1 / (rho + 1e-6)
    np.testing.assert_allclose(np.asarray(z), phi / phi.sum(), rtol=1e-4)


def test_num_kept():
    assert [int(num_kept(16, d)) for d in (0.0, 0.5, 1.0, -0.5, -1.0)] == [16, 9, 1, 9, 1]


def test_d_one_always_picks_the_big_cluster():
    cands = _two_clusters()
    for i in range(200):
        idx, chunk, _ = select(cands, jax.random.key(i), 1.0)
        assert int(idx) < 10
        np.testing.assert_array_equal(np.asarray(chunk), np.asarray(cands[idx]))
    # d = 0.5 keeps the 9 densest and never picks outside them
    kept = np.asarray(selection_probs(knn_density(cands), 0.5)) > 0
    picks = {int(select(cands, jax.random.key(i), 0.5)[0]) for i in range(200)}
    assert kept.sum() == 9 and all(kept[p] for p in picks) and len(picks) > 3


def test_d_minus_one_picks_the_outlier():
    rng = np.random.default_rng(1)
    cands = np.concatenate([_cluster(rng, 0.0, 10), _cluster(rng, 1.0, 5), _cluster(rng, 5.0, 1)])
    cands = jnp.asarray(cands, jnp.float32)
    assert {int(select(cands, jax.random.key(i), -1.0)[0]) for i in range(100)} == {15}


def test_d_zero_is_uniform_chi_square():
    cands = _two_clusters()
    keys = jax.random.split(jax.random.key(3), 16_000)
    picks = np.asarray(jax.vmap(lambda k: select(cands, k, 0.0)[0])(keys))
    counts = np.bincount(picks, minlength=16)
    chi2 = float(((counts - 1000.0) ** 2 / 1000.0).sum())
    assert chi2 < 37.70  # chi-square critical value, 15 degrees of freedom, p = 0.001


def test_positive_d_picks_proportionally_to_density():
    cands = _two_clusters()
    z = knn_density(cands)
    probs = np.asarray(selection_probs(z, 0.5))
    kept = probs > 0
    assert kept.sum() == 9
    np.testing.assert_allclose(probs[kept], np.asarray(z)[kept] / np.asarray(z)[kept].sum(), rtol=1e-5)


def test_same_key_same_choice_and_order_invariance():
    cands = _two_clusters(seed=4)
    key = jax.random.key(11)
    assert int(select(cands, key, 0.5)[0]) == int(select(cands, key, 0.5)[0])
    perm = np.random.default_rng(0).permutation(16)
    z, zp = knn_density(cands), knn_density(cands[perm])
    np.testing.assert_allclose(np.asarray(zp), np.asarray(z)[perm], rtol=1e-5)
    for d in (-0.5, 0.0, 0.5, 1.0):
        np.testing.assert_allclose(
            np.asarray(selection_probs(zp, d)), np.asarray(selection_probs(z, d))[perm], rtol=1e-5, atol=1e-7
        )
    i, ip = int(select(cands, key, 1.0)[0]), int(select(cands[perm], key, 1.0)[0])
    assert perm[ip] == i  # the deterministic (d = 1) pick is the same chunk whatever the order


def test_batched_selection_equals_per_env():
    rng = np.random.default_rng(5)
    cands = jnp.asarray(rng.standard_normal((100, 16, H, A)), jnp.float32)
    key = jax.random.key(7)
    idx, chunks, z = jax.jit(select_batch)(cands, key, 0.5)
    assert idx.shape == (100,) and chunks.shape == (100, H, A) and z.shape == (100, 16)
    keys = jax.random.split(key, 100)
    for b in range(100):
        i, c, zb = select(cands[b], keys[b], 0.5)
        assert int(i) == int(idx[b])
        np.testing.assert_allclose(np.asarray(zb), np.asarray(z[b]), rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(c), np.asarray(chunks[b]))


def test_too_few_candidates():
    with pytest.raises(ValueError, match="needs at least"):
        knn_density(jnp.zeros((2, H, A)), n_modes=1)


def test_farthest_kept_takes_the_largest_move_among_the_kept():
    # 4 candidates: densities z (the densest is index 2) and moves (the largest is index 2 too)
    z = jnp.asarray([[0.2, 0.1, 0.4, 0.3], [0.25, 0.25, 0.25, 0.25]], jnp.float32)
    moves = jnp.asarray([[5.0, 1.0, 9.0, 7.0], [0.0, 3.0, 2.0, 1.0]], jnp.float32)
    # d = 0 keeps all: the largest move wins
    np.testing.assert_array_equal(np.asarray(farthest_kept(moves, z, 0.0)), [2, 1])
    # d = -0.5 keeps the m = 4 - floor(1.5) = 3 sparsest: index 2 (the densest) is out, so 3 (move 7)
    np.testing.assert_array_equal(np.asarray(farthest_kept(moves[:1], z[:1], -0.5)), [3])
    # d = 1 keeps only the densest, whatever it moves
    np.testing.assert_array_equal(np.asarray(farthest_kept(moves[:1], z[:1], 1.0)), [2])
