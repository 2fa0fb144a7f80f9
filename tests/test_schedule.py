"""Schedule values against hand-computed cosine/linear betas and the DDPM posterior formulas."""

import math

import jax
import numpy as np
import pytest

from s2l_jax.diffusion import make_schedule


def _alpha_bar(s: float) -> float:
    return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2


def test_cosine_betas_match_hand_values():
    s = make_schedule(100, "squaredcos_cap_v2")
    betas = np.asarray(s.betas)
    assert betas.shape == (100,)
    # β_0 = 1 − cos²(0.018/1.008·π/2)/cos²(0.008/1.008·π/2), worked out by hand.
    assert betas[0] == pytest.approx(6.312816e-4, rel=1e-5)
    assert betas[1] == pytest.approx(1.116937e-3, rel=1e-5)
    assert betas[50] == pytest.approx(3.154634e-2, rel=1e-5)
    # At t = 99 the raw beta is 1 − ᾱ(1)/ᾱ(0.99) ≈ 1, so the 0.999 cap binds.
    assert betas[99] == pytest.approx(0.999, abs=1e-7)
    for t in (0, 17, 64, 98):
        expected = min(1 - _alpha_bar((t + 1) / 100) / _alpha_bar(t / 100), 0.999)
        assert betas[t] == pytest.approx(expected, rel=1e-6)


def test_cosine_alphas_cumprod_telescopes():
    s = make_schedule(100, "squaredcos_cap_v2")
    ab = np.asarray(s.alphas_cumprod)
    # Uncapped, the product of (1 − β_i) telescopes to ᾱ((t+1)/T)/ᾱ(0).
    for t in (0, 1, 50, 98):
        assert ab[t] == pytest.approx(_alpha_bar((t + 1) / 100) / _alpha_bar(0.0), rel=2e-5)
    assert ab[50] == pytest.approx(0.4782646, rel=2e-5)
    # The capped last step multiplies by 1 − 0.999.
    assert ab[99] == pytest.approx(2.4285723e-4 * 1e-3, rel=2e-4)
    betas = np.asarray(s.betas, np.float64)
    for t in (3, 42, 99):
        assert ab[t] == pytest.approx(math.prod(1 - b for b in betas[: t + 1]), rel=1e-5)
    np.testing.assert_allclose(np.asarray(s.alphas), 1 - betas, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s.alphas_cumprod_prev)[1:], ab[:-1], rtol=1e-6)
    assert float(s.alphas_cumprod_prev[0]) == 1.0
    np.testing.assert_allclose(np.asarray(s.sqrt_alphas_cumprod) ** 2, ab, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(s.sqrt_one_minus_alphas_cumprod) ** 2, 1 - ab, rtol=1e-5)


def test_posterior_matches_explicit_formulas():
    s = make_schedule(100)
    betas = np.asarray(s.betas, np.float64)
    ab = np.cumprod(1 - betas)
    for t in (1, 2, 30, 77, 99):
        beta, ab_t, ab_prev = betas[t], ab[t], ab[t - 1]
        var = beta * (1 - ab_prev) / (1 - ab_t)
        c0 = beta * math.sqrt(ab_prev) / (1 - ab_t)
        ct = math.sqrt(1 - beta) * (1 - ab_prev) / (1 - ab_t)
        assert float(s.posterior_variance[t]) == pytest.approx(var, rel=1e-4)
        assert float(s.posterior_mean_coef_x0[t]) == pytest.approx(c0, rel=1e-4)
        assert float(s.posterior_mean_coef_xt[t]) == pytest.approx(ct, rel=1e-4)
        # Noise-free x_t = sqrt(ᾱ_t)·x_0 must map to a posterior mean of sqrt(ᾱ_{t−1})·x_0.
        mean = float(s.posterior_mean_coef_x0[t]) + float(s.posterior_mean_coef_xt[t]) * math.sqrt(ab_t)
        assert mean == pytest.approx(math.sqrt(ab_prev), rel=1e-4)
    # t = 0: the posterior collapses onto x_0; diffusers clamps the zero variance at 1e-20.
    assert float(s.posterior_variance[0]) == pytest.approx(1e-20, rel=1e-6)
    assert float(s.posterior_mean_coef_x0[0]) == pytest.approx(1.0, abs=1e-6)
    assert float(s.posterior_mean_coef_xt[0]) == pytest.approx(0.0, abs=1e-7)


def test_linear_schedule():
    s = make_schedule(100, "linear")
    betas = np.asarray(s.betas)
    assert betas[0] == pytest.approx(1e-4, rel=1e-6)
    assert betas[99] == pytest.approx(0.02, rel=1e-6)
    assert betas[33] == pytest.approx(1e-4 + 33 * (0.02 - 1e-4) / 99, rel=1e-6)
    assert float(s.alphas_cumprod[1]) == pytest.approx((1 - 1e-4) * (1 - 1e-4 - 0.0199 / 99), rel=1e-6)
    s2 = make_schedule(10, "linear", beta_start=0.1, beta_end=0.2)
    assert float(s2.betas[5]) == pytest.approx(0.1 + 5 * 0.1 / 9, rel=1e-6)


def test_unknown_schedule_and_pytree():
    with pytest.raises(ValueError, match="squaredcos_cap_v2"):
        make_schedule(100, "cosine")
    s = make_schedule(50)
    assert s.num_train_steps == 50
    # A pytree: passes through jit, and T stays static inside.
    out = jax.jit(lambda sch: sch.alphas_cumprod[sch.num_train_steps - 1])(s)
    assert float(out) == pytest.approx(float(s.alphas_cumprod[-1]))
    assert len(jax.tree.leaves(s)) == 9
