"""The Kalman blocks of :mod:`jaxnav.kalman` against their textbook forms.

* the covariance prediction against NumPy ``F P Fᵀ + G Q Gᵀ``;
* the O(n²) Joseph form against the dense ``(I − K H) P (I − K H)ᵀ + K R Kᵀ`` for any gain, and,
  with the optimal gain, against the standard ``(I − K H) P``;
* the scalar gain against NumPy's ``P Hᵀ / (H P Hᵀ + R)``, its NIS and gate;
* the χ² gate's acceptance rate on consistent innovations against its χ²(1) level (Monte-Carlo);
* the Huber inflation against the Huber weight ``min(1, k/r)``, and its gradient finite;
* the LOS / NLOS mixture update against the posterior mean and variance of the two-component
  mixture likelihood, integrated numerically on a grid (an independent reference).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.integrate import trapezoid

from jaxnav import kalman


def _cov(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T / n + 0.1 * np.eye(n)


def test_predict_cov_equals_numpy():
    rng = np.random.default_rng(0)
    n, m = 7, 4
    F, G, P, Q = rng.normal(size=(n, n)), rng.normal(size=(n, m)), _cov(rng, n), _cov(rng, m)
    ref = F @ P @ F.T + G @ Q @ G.T
    np.testing.assert_allclose(kalman.predict_cov(*map(jnp.asarray, (F, P, G, Q))), ref, rtol=1e-13, atol=1e-13)


def test_joseph_equals_dense_and_standard_form():
    rng = np.random.default_rng(1)
    n = 9
    for _ in range(5):
        P, H, R = _cov(rng, n), rng.normal(size=n), 0.3
        b = P @ H
        S = H @ b + R
        K_any = rng.normal(size=n)  # the Joseph form holds for any gain
        dense = (np.eye(n) - np.outer(K_any, H)) @ P @ (np.eye(n) - np.outer(K_any, H)).T + R * np.outer(K_any, K_any)
        np.testing.assert_allclose(kalman.joseph(P, K_any, b, S), dense, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(kalman.joseph_dense(P, K_any, H, R), dense, rtol=1e-12, atol=1e-12)
        K = b / S  # the optimal gain: the Joseph form equals (I − K H) P
        np.testing.assert_allclose(kalman.joseph(P, K, b, S), (np.eye(n) - np.outer(K, H)) @ P, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(kalman.joseph(jnp.asarray(P), jnp.zeros(n), b, S), kalman.symmetrize(P))


def test_scalar_gain_equals_textbook():
    rng = np.random.default_rng(2)
    n = 6
    P, H, R = _cov(rng, n), rng.normal(size=n), 0.04
    S = H @ P @ H + R
    y = 0.7 * np.sqrt(S)
    K, b, Su, S_, nis, ok = kalman.scalar_gain(jnp.asarray(P), jnp.asarray(H), R, jnp.asarray(y), True, 9.0, jnp.inf)
    np.testing.assert_allclose(K, P @ H / S, rtol=1e-13)
    np.testing.assert_allclose(b, P @ H, rtol=1e-13)
    assert np.isclose(float(S_), S, rtol=1e-13) and np.isclose(float(Su), S, rtol=1e-13)
    assert np.isclose(float(nis), y * y / S, rtol=1e-13) and bool(ok)
    # beyond the gate: zero gain; absent: zero gain
    K2, *_, ok2 = kalman.scalar_gain(jnp.asarray(P), jnp.asarray(H), R, jnp.asarray(4 * np.sqrt(S)), True, 9.0, jnp.inf)
    assert not bool(ok2) and np.all(np.asarray(K2) == 0)
    K3, *_, ok3 = kalman.scalar_gain(jnp.asarray(P), jnp.asarray(H), R, jnp.asarray(y), False, 9.0, jnp.inf)
    assert not bool(ok3) and np.all(np.asarray(K3) == 0)


def test_scalar_gain_huber_is_the_reweighted_update():
    """With Huber's k, a reading at normalised innovation r > k is used with ``R/w``,
    ``w = min(1, k/r)``: the textbook gain of that inflated R."""
    rng = np.random.default_rng(3)
    n, k = 5, 1.5
    P, H, R = _cov(rng, n), rng.normal(size=n), 0.09
    S = H @ P @ H + R
    for r in (0.5, 1.5, 3.0, 8.0):
        y = r * np.sqrt(S)
        w = min(1.0, k / r)
        Ku = P @ H / (H @ P @ H + R / w)
        K, _, Su, S_, nis, ok = kalman.scalar_gain(jnp.asarray(P), jnp.asarray(H), R, jnp.asarray(y), True, jnp.inf, k)
        np.testing.assert_allclose(K, Ku, rtol=1e-12)
        assert np.isclose(float(Su), H @ P @ H + R / w, rtol=1e-12) and np.isclose(float(S_), S, rtol=1e-13)


def test_huber_inflation_weight_and_gradient():
    r = jnp.linspace(0.0, 6.0, 61)
    for k in (0.5, 1.345, 3.0):
        np.testing.assert_allclose(kalman.huber_inflation(k, r), 1.0 / np.minimum(1.0, k / np.maximum(r, 1e-300)))
    np.testing.assert_array_equal(kalman.huber_inflation(jnp.inf, r), np.ones_like(r))
    g = jax.vmap(jax.grad(lambda rr: kalman.huber_inflation(1.345, rr)))(r)
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("alpha", [0.05, 0.01])
def test_chi2_gate_accepts_its_level(alpha):
    """Consistent innovations y ~ N(0, S): the gate at the χ²(1) (1 − α) quantile accepts 1 − α of
    them (within 4 binomial standard errors over 20 000 draws)."""
    rng = np.random.default_rng(4)
    N, S = 20000, 0.3
    y = rng.normal(scale=np.sqrt(S), size=N)
    gate = stats.chi2.ppf(1 - alpha, 1)
    rate = float(np.mean(np.asarray(kalman.chi2_accept(jnp.asarray(y * y / S), gate, True))))
    assert abs(rate - (1 - alpha)) < 4 * np.sqrt(alpha * (1 - alpha) / N)


@pytest.mark.parametrize("y", [-0.4, 0.1, 0.6, 1.5, 3.0])
def test_mixture_gain_equals_the_numerical_posterior_moments(y):
    """A scalar state with prior N(0, P) and a reading ``z = x + e``, ``e`` LOS ``N(0, R)`` with
    probability 1 − π or NLOS ``N(μ, R + s²)`` with probability π: the moment-matched update
    ``dx = g P``, ``P ← P − c P²`` has the mean and variance of the exact mixture posterior,
    integrated on a fine grid."""
    P, R, pi, mu, sd = 0.25, 0.01, 0.2, 0.8, 0.5
    S = P + R
    g, c = kalman.mixture_gain(pi, mu, sd, jnp.asarray(y), jnp.asarray(S))
    x = np.linspace(-6.0, 6.0, 400001)
    lik = (1 - pi) * stats.norm.pdf(y - x, 0.0, np.sqrt(R)) + pi * stats.norm.pdf(y - x, mu, np.sqrt(R + sd**2))
    post = stats.norm.pdf(x, 0.0, np.sqrt(P)) * lik
    post /= trapezoid(post, x)
    mean = trapezoid(x * post, x)
    var = trapezoid((x - mean) ** 2 * post, x)
    assert np.isclose(float(g) * P, mean, rtol=1e-6, atol=1e-9)
    assert np.isclose(P - float(c) * P * P, var, rtol=1e-6, atol=1e-9)


def test_mixture_gain_without_nlos_is_the_kalman_update():
    S = jnp.asarray(0.3)
    g, c = kalman.mixture_gain(0.0, 0.8, 0.5, jnp.asarray(0.4), S)
    assert np.isclose(float(g), 0.4 / 0.3) and np.isclose(float(c), 1 / 0.3)
