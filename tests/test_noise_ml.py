"""Maximum-likelihood noise identification (jaxnav.noise_ml) against independent references.

* the Kalman likelihood equals the dense multivariate-normal log-density (SciPy) of short records
  under the exact covariance matrix of white + Gauss–Markov (+ random-walk) noise (eqs 18–20);
* the closed-form Riccati sequence and the blocked linear recurrence equal plain loops;
* the forward-mode gradient and Hessian equal central differences of the dense reference;
* on simulated records the estimates fall within a few reported 1-σ of the truth, and the
  reported sd of ln τ_b is at least the bound √(2τ_b/T) of a Gauss–Markov process seen without
  white noise (no estimator does better).
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

import jaxnav.cli as cli
from jaxnav.noise import load_noise_json
from jaxnav.noise_ml import (
    _nll_grad_hess_axes,
    identify_axes_ml,
    linear_recurrence,
    neg_log_likelihood,
    riccati_gm,
)
from jaxnav.noise_model import imu_error

DT = 0.01


def dense_nll(logp: np.ndarray, y: np.ndarray, dt: float = DT) -> float:
    """−log N(y; 0, C) with the exact covariance of the model (SciPy, no Kalman filter)."""
    sw, sb, tb = np.exp(logp[:3])
    phi, q, r = 1.0 - dt / tb, dt * sb**2, sw**2 / dt
    k = np.arange(y.size)
    c = q / (1.0 - phi**2) * phi ** np.abs(k[:, None] - k[None, :]) + r * np.eye(y.size)
    if logp.size > 3:  # random walk from N(0, 100·Var y), increments of variance Δt·K²
        c = c + 100.0 * np.var(y) + dt * np.exp(2.0 * logp[3]) * np.minimum(k[:, None], k[None, :])
    return float(-multivariate_normal(np.zeros(y.size), c).logpdf(y))


CASES = [
    (3e-3, 1e-3, 0.5),  # bias comparable to the white noise per step, fast
    (3e-3, 1e-4, 3.0),  # weak bias
    (3e-3, 1e-1, 3.0),  # bias dominates
    (1e-4, 5e-6, 40.0),  # gyro-like
]


@pytest.fixture(scope="module")
def short_y():
    return np.random.default_rng(7).standard_normal(300) * 0.03


@pytest.mark.parametrize("sw, sb, tb", CASES)
def test_likelihood_equals_dense_gaussian(short_y, sw, sb, tb):
    lp = np.log([sw, sb, tb])
    for chunk in (64, 1024):  # several chunks with padding, and one chunk
        got = float(neg_log_likelihood(jnp.asarray(lp), jnp.asarray(short_y), DT, chunk=chunk))
        assert got == pytest.approx(dense_nll(lp, short_y), abs=1e-8, rel=1e-12)


def test_likelihood_with_random_walk_equals_dense_gaussian(short_y):
    lp = np.log([3e-3, 1e-3, 0.5, 2e-3])
    got = float(neg_log_likelihood(jnp.asarray(lp), jnp.asarray(short_y), DT, chunk=64, riccati_steps=300))
    assert got == pytest.approx(dense_nll(lp, short_y), abs=1e-8, rel=1e-12)


def test_riccati_closed_form_and_linear_recurrence_equal_loops():
    lp = jnp.log(jnp.array([3e-3, 2e-4, 5.0]))
    sw, sb, tb = np.exp(np.asarray(lp))
    phi, q, r = 1 - DT / tb, DT * sb**2, sw**2 / DT
    p = q / (1 - phi**2)
    ref = []
    for _ in range(2000):
        ref.append(p)
        p = phi**2 * p * r / (p + r) + q
    np.testing.assert_allclose(np.asarray(riccati_gm(lp, jnp.arange(2000), DT)), ref, rtol=1e-12)
    rng = np.random.default_rng(3)
    a, u = rng.uniform(0.2, 1.0, 256), rng.standard_normal(256)
    x, xs = 0.7, []
    for ak, uk in zip(a, u):
        xs.append(x)
        x = ak * x + uk
    got, last = linear_recurrence(jnp.asarray(a), jnp.asarray(u), jnp.asarray(0.7))
    np.testing.assert_allclose(np.asarray(got), xs, rtol=1e-12, atol=1e-12)
    assert float(last) == pytest.approx(x, rel=1e-12)


def test_gradient_and_hessian_equal_finite_differences_of_dense(short_y):
    lp = np.log([3e-3, 1e-3, 0.5])
    f, g, h = (np.asarray(v)[0] for v in _nll_grad_hess_axes(jnp.asarray(lp)[None], jnp.asarray(short_y)[None], DT, 64))
    eps = 1e-4
    e = np.eye(3) * eps
    g_fd = np.array([(dense_nll(lp + e[i], short_y) - dense_nll(lp - e[i], short_y)) / (2 * eps) for i in range(3)])
    h_fd = np.array(
        [
            [
                (
                    dense_nll(lp + e[i] + e[j], short_y)
                    - dense_nll(lp + e[i] - e[j], short_y)
                    - dense_nll(lp - e[i] + e[j], short_y)
                    + dense_nll(lp - e[i] - e[j], short_y)
                )
                / (4 * eps**2)
                for j in range(3)
            ]
            for i in range(3)
        ]
    )
    assert f == pytest.approx(dense_nll(lp, short_y), rel=1e-12)
    np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(h, h_fd, rtol=1e-3, atol=1e-3)


# ------------------------------------------------------------------------------------------------
# statistical check on simulated records
# ------------------------------------------------------------------------------------------------
# six axes (accelerometer-like, then gyro-like) and one record length for every ML test below, so
# the jitted likelihood, gradient and Hessian compile once for the module
SW = np.array([2e-3, 3e-3, 2.5e-3, 1e-4, 1.5e-4, 1.2e-4])
SB = np.array([1e-3, 6e-4, 8e-4, 3e-5, 5e-5, 4e-5])
TB = np.array([10.0, 20.0, 12.0, 15.0, 10.0, 20.0])
N_SIM = 60_000  # 10 min at 100 Hz: T/τ_b = 30–60


def six_axes(seed: int, sw, sb, tb) -> np.ndarray:
    """(6, N_SIM) static errors: two 3-axis draws of the library's simulator (eqs 18–20)."""
    out = []
    for j, sl in enumerate((slice(0, 3), slice(3, 6))):
        e, _ = imu_error(
            jax.random.PRNGKey(seed + j), N_SIM, DT, *(jnp.asarray(np.asarray(v)[sl], float) for v in (sw, sb, tb))
        )
        out.append(np.asarray(e))
    return np.concatenate(out, axis=1).T


@pytest.fixture(scope="module")
def ml_fits():
    start = np.stack([SW * 1.1, SB * 0.6, TB * 2.0], axis=1)  # a poor start, as a rough Allan fit gives
    return identify_axes_ml(six_axes(61, SW, SB, TB), 100.0, start)


def test_ml_recovers_parameters_within_reported_uncertainty(ml_fits):
    t = N_SIM * DT
    for i, d in enumerate(ml_fits):
        assert d["converged"] and not d["bias_negligible"], d
        for name, true in (("sigma_w", SW[i]), ("sigma_b", SB[i]), ("tau_b", TB[i])):
            lsd = d["log_sd"][("sigma_w", "sigma_b", "tau_b").index(name)]
            # 4σ in the log-parameters (6 axes × 3 parameters: a false alarm has probability ~1e-3)
            assert abs(math.log(d[name] / true)) < 4.0 * lsd, (i, name, d)
            assert d[f"{name}_sd"] == pytest.approx(d[name] * lsd)
        # no estimator beats the Gauss–Markov bound observed without white noise
        assert d["log_sd"][2] >= 0.9 * math.sqrt(2.0 * TB[i] / t), d
        json.dumps(d, allow_nan=False)


def test_ml_white_noise_only_is_negligible():
    y = six_axes(63, np.full(6, 2e-3), np.zeros(6), np.full(6, 50.0))
    fits = identify_axes_ml(y, 100.0, np.tile([2e-3, 1e-5, 50.0], (6, 1)))
    for d in fits:
        assert d["bias_negligible"] and d["sigma_b"] == 0.0 and d["tau_b"] is None, d
        assert abs(d["sigma_w"] / 2e-3 - 1.0) < 4.0 * d["sigma_w_sd"] / 2e-3
        json.dumps(d, allow_nan=False)


@pytest.mark.slow
def test_cli_method_both_json_is_a_noise_file(tmp_path, capsys, monkeypatch):
    import jaxnav.noise as noise_mod
    import jaxnav.noise_ml as ml_mod
    from jaxnav.io.imu_csv import write_imu_csv

    monkeypatch.setattr(cli, "COMMANDS", ("allan",))
    # the two calls print one identification two ways: it is computed once (the first call), and
    # the text call goes through the same command with its result
    done: dict = {}

    def once(name, fn):
        def call(*a, **k):
            if name not in done:
                done[name] = fn(*a, **k)
            return done[name]

        return call

    monkeypatch.setattr(noise_mod, "identify_imu", once("allan", noise_mod.identify_imu))
    monkeypatch.setattr(ml_mod, "identify_imu_ml", once("ml", ml_mod.identify_imu_ml))
    n = N_SIM
    y = six_axes(64, SW, np.r_[SB[:3], 0.0, 0.0, 0.0], TB)  # gyro without bias
    csv = tmp_path / "static.csv"
    write_imu_csv(csv, np.arange(n) * DT, y[:3].T + [0.0, 0.0, 9.81], y[3:].T)
    png = tmp_path / "allan.png"
    rc = cli.main(["allan", str(csv), "--method", "both", "--json", "--plot", str(png)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    res = json.loads(out.out)
    for s in ("accel", "gyro"):
        for ax in ("x", "y", "z"):
            d = res[s][ax]
            assert d["method"] == "ml" and "sigma_w_allan" in d and d["sigma_w_sd"] > 0
    assert res["accel"]["y"]["tau_b_sd"] > 0 and res["gyro"]["x"]["bias_negligible"]
    p = tmp_path / "noise.json"
    p.write_text(out.out)
    nz = load_noise_json(p)
    assert float(nz.sigma_w_acc[0]) == res["accel"]["x"]["sigma_w"]
    assert png.is_file() and png.stat().st_size > 10_000
    rc = cli.main(["allan", str(csv), "--method", "both"])
    out = capsys.readouterr()
    assert rc == 0 and "+-" in out.out and "tau_b_allan" in out.out
    assert set(done) == {"allan", "ml"}
