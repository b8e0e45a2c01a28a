"""Allan-deviation identification of the mechanism error model (jaxnav.noise; paper eqs 18–22).

Identifiability (why these τ_b): for a first-order Gauss–Markov process observed for T seconds the
Cramér–Rao bound on the correlation time is std(ln τ̂_b) ≳ sqrt(2 τ_b / T) (more when white noise
hides the bias).  With T = 3 h this is 0.086 at τ_b = 20 s, 0.105 at 50 s, 0.15 at 100 s and 0.34
at 500 s, so a 30 % tolerance is a ≥ 3σ test only for τ_b ≲ 50 s, and only if the bias dominates
the white noise near τ_b (crossover τ_c = √3·σ_w/σ_b ≪ τ_b).  The 3 h "identifiable" sets below
use τ_b = 20–40 s and τ_c ≈ 3–6 s.  In 20-seed Monte-Carlo runs of exactly these parameters the
worst errors were 0.3 % (σ_w), 5 % (σ_b) and 25 % (τ_b); the committed tests use fixed seeds.

Table 1 of the paper is *not* identifiable to 30 % from 3 h: for accel x (τ_c ≈ 95 s) the
Whittle CRB of ln τ_b is ≥ 0.34 for every τ_b, for accel z (τ_c ≈ 480 s) the bias is below the
white noise for all τ < T/4.  The Table-1 test therefore uses 12 h (still "≥ 3 h") with the
library's default τ_b = 100 s (``table1_mpu6000``) and asserts σ_b, τ_b to 30 % on the y axis
(CRB 0.10), while on x and z it asserts σ_w and that the fitted model's ADEV matches the true
model's ADEV (the dotted prediction curves of Figure 6) within 20 % for τ ≤ T/10.
"""

from __future__ import annotations

import json
import math
import warnings

import allantools
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import chi2 as chi2_dist

import jaxnav.cli as cli
from jaxnav.errors import InputError
from jaxnav.io.imu_csv import write_imu_csv
from jaxnav.noise import (
    AXES,
    _chi2_log_stats,
    adev_model,
    allan_deviation,
    avar_flicker,
    avar_gauss_markov,
    avar_model,
    avar_rrw,
    avar_white,
    fit_axis,
    identify_imu,
    load_noise_json,
    save_noise_json,
    to_imu_noise,
)
from jaxnav.noise_model import imu_error, table1_mpu6000

RATE = 100.0
DT = 1.0 / RATE
N_3H = 3 * 3600 * 100  # 1.08 M samples
N_12H = 12 * 3600 * 100

# identifiable sets (see module docstring); units as jaxnav.noise_model
GYRO_LIKE = dict(sw=(1e-4, 2e-4, 1.5e-4), sb=(3e-5, 8e-5, 5e-5), tb=(20.0, 40.0, 30.0), seed=11)
ACCEL_LIKE = dict(sw=(2e-3, 3e-3, 1e-3), sb=(1e-3, 1.5e-3, 4e-4), tb=(30.0, 40.0, 25.0), seed=12)

TABLE1_SEED = 21
ZERO_BIAS_SEED = 31
_CACHE: dict = {}


def simulate(seed: int, n: int, sw, sb, tb) -> np.ndarray:
    """(n, 3) static IMU error from the library's simulator (white eq 20 + GM eqs 18–19)."""
    key = ("sim", seed, n, tuple(sw), tuple(sb), tuple(tb))
    if key not in _CACHE:
        e, _ = imu_error(
            jax.random.PRNGKey(seed), n, DT, jnp.asarray(sw, float), jnp.asarray(sb, float), jnp.asarray(tb, float)
        )
        _CACHE[key] = np.asarray(e)
    return _CACHE[key]


def fits(seed: int, n: int, sw, sb, tb) -> list[dict]:
    key = ("fit", seed, n, tuple(sw), tuple(sb), tuple(tb))
    if key not in _CACHE:
        x = simulate(seed, n, sw, sb, tb)
        _CACHE[key] = [fit_axis(x[:, i], RATE) for i in range(3)]
    return _CACHE[key]


def rel(a, b):
    return abs(a / b - 1.0)


# ------------------------------------------------------------------------------------------------
# recovery of known parameters
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", [GYRO_LIKE, ACCEL_LIKE], ids=["gyro_like_3h", "accel_like_3h"])
def test_recovers_identifiable_parameters(case):
    res = fits(case["seed"], N_3H, case["sw"], case["sb"], case["tb"])
    for i, r in enumerate(res):
        assert not r["bias_negligible"]
        assert rel(r["sigma_w"], case["sw"][i]) < 0.10, (i, r)
        assert rel(r["sigma_b"], case["sb"][i]) < 0.30, (i, r)
        assert rel(r["tau_b"], case["tb"][i]) < 0.30, (i, r)
        # the recommended keys are the GLS fit; the alternatives are present under their own keys
        assert r["method"] == "gls-fit"
        assert (r["sigma_w"], r["sigma_b"], r["tau_b"]) == (r["sigma_w_fit"], r["sigma_b_fit"], r["tau_b_fit"])
        for k in ("sigma_w_readoff", "sigma_b_readoff", "tau_b_acf", "bias_instability", "tau_b_wls"):
            assert k in r
        assert rel(r["sigma_w_readoff"], case["sw"][i]) < 0.10
        assert r["tau_b_acf"] is not None and rel(r["tau_b_acf"], case["tb"][i]) < 0.5
        # GLS: the model's covariance explains the curve (χ² inside its 99.8 % band) and the
        # reported 1-σ uncertainties are consistent with the truth (|error| < 3.5 sd)
        dof = r["fit_n_tau"] - 3
        assert chi2_dist.ppf(0.001, dof) < r["fit_chi2"] < chi2_dist.ppf(0.999, dof), (i, r["fit_chi2"], dof)
        for q, true in (("sigma_w", case["sw"][i]), ("sigma_b", case["sb"][i]), ("tau_b", case["tb"][i])):
            sd_log = r[f"{q}_fit_sd"] / r[f"{q}_fit"]
            assert abs(math.log(r[f"{q}_fit"] / true)) < 3.5 * sd_log, (i, q, r[f"{q}_fit"], true, sd_log)
        # an identifiable τ_b (see the module docstring) is determined to well under 30 %
        assert r["tau_b_fit_sd"] / r["tau_b_fit"] < 0.15, (i, r["tau_b_fit_sd"])


@pytest.mark.slow
def test_table1_accelerometer_12h():
    nz = table1_mpu6000()  # τ_b = 100 s (the library's stated assumption; Table 1 prints none)
    sw, sb, tb = (tuple(np.asarray(v).tolist()) for v in (nz.sigma_w_acc, nz.sigma_b_acc, nz.tau_b_acc))
    res = fits(TABLE1_SEED, N_12H, sw, sb, tb)
    for i, r in enumerate(res):
        assert rel(r["sigma_w"], sw[i]) < 0.10, (i, r)
        tt = np.logspace(-2, math.log10(N_12H * DT / 10), 60)
        fitted = adev_model(tt, sigma_w=r["sigma_w"], sigma_b=r["sigma_b"], tau_b=r["tau_b"] or math.inf)
        true = adev_model(tt, sigma_w=sw[i], sigma_b=sb[i], tau_b=tb[i])
        assert np.max(np.abs(fitted / true - 1.0)) < 0.20, (i, r)
    y = res[1]  # the only Table-1 accel axis whose bias is identifiable (see module docstring)
    assert not y["bias_negligible"]
    assert rel(y["sigma_b"], sb[1]) < 0.30, y
    assert rel(y["tau_b"], tb[1]) < 0.30, y
    assert not res[0]["bias_negligible"]  # x: bias detected, though σ_b/τ_b are only loosely fixed


def test_table1_gyro_zero_bias_is_negligible():
    nz = table1_mpu6000()
    sw = tuple(np.asarray(nz.sigma_w_gyr).tolist())
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division by zero / log(0) anywhere for σ_b = 0
        x = simulate(ZERO_BIAS_SEED, N_3H, sw, (0.0, 0.0, 0.0), (100.0, 100.0, 100.0))
        res = [fit_axis(x[:, i], RATE) for i in range(3)]
    for i, r in enumerate(res):
        assert rel(r["sigma_w"], sw[i]) < 0.10
        assert r["bias_negligible"] is True
        assert r["sigma_b"] == 0.0 and r["tau_b"] is None
        assert r["delta_chi2"] < 100.0  # the GM term does not improve on white noise alone
        assert all(v is None or not isinstance(v, float) or math.isfinite(v) for v in r.values())
        json.dumps(r, allow_nan=False)


# ------------------------------------------------------------------------------------------------
# closed-form Allan variance
# ------------------------------------------------------------------------------------------------
def test_closed_form_limits():
    sw, sb, tb = 2e-3, 4e-5, 100.0
    t = np.array([1e-3, 1e-2, 0.1])
    np.testing.assert_allclose(avar_white(t, sw), sw**2 / t, rtol=1e-15)
    np.testing.assert_allclose(avar_gauss_markov(t, sb, tb), sb**2 * t / 3, rtol=1e-3)  # τ ≪ τ_b
    tl = np.array([1e5, 1e6])
    np.testing.assert_allclose(avar_gauss_markov(tl, sb, tb), sb**2 * tb**2 / tl, rtol=2e-3)  # τ ≫ τ_b
    tt = np.logspace(-3, 5, 50)
    np.testing.assert_allclose(avar_gauss_markov(tt, sb, math.inf), sb**2 * tt / 3, rtol=1e-14)
    assert np.all(avar_gauss_markov(tt, 0.0, tb) == 0.0)
    assert np.all(avar_gauss_markov(tt, 0.0, math.inf) == 0.0)
    # the small-x series and the closed expression agree where they meet (x = 0.5)
    x = np.array([0.5 - 1e-9, 0.5 + 1e-9]) * tb
    np.testing.assert_allclose(*avar_gauss_markov(x, sb, tb), rtol=1e-8)
    np.testing.assert_allclose(avar_rrw(tt, 3.0), 3.0 * tt, rtol=1e-15)
    np.testing.assert_allclose(np.sqrt(avar_flicker(tt, 1.0)), 0.664, atol=5e-4)
    np.testing.assert_allclose(avar_model(tt, sw, sb, tb), avar_white(tt, sw) + avar_gauss_markov(tt, sb, tb))


def test_closed_form_matches_autocovariance_integral():
    """σ²(τ) = (2/τ²)∫₀^τ(τ−s)R(s)ds − (1/τ²)∫_{−τ}^{τ}(τ−|s|)R(s+τ)ds with R = q e^{−|s|/τ_b}."""
    sb, tb = 3e-5, 40.0
    q = sb**2 * tb / 2
    R = lambda s: q * math.exp(-abs(s) / tb)  # noqa: E731
    for T in (0.5, 10.0, 40.0, 75.0, 400.0, 5000.0):
        var = 2 / T**2 * quad(lambda s: (T - s) * R(s), 0, T)[0]
        cov = quad(lambda s: (T - abs(s)) * R(s + T), -T, T, points=[-T, 0.0])[0] / T**2
        assert avar_gauss_markov(np.array([T]), sb, tb)[0] == pytest.approx(var - cov, rel=1e-7)


def test_closed_form_matches_empirical_allan_variance():
    """Independent check on simulated data: the closed form with the TRUE parameters vs oadev."""
    c = GYRO_LIKE
    x = simulate(c["seed"], N_3H, c["sw"], c["sb"], c["tb"])
    for i in range(3):
        ad = allan_deviation(x[:, i], RATE)
        true = avar_model(ad["tau"], c["sw"][i], c["sb"][i], c["tb"][i])
        off, sd = _chi2_log_stats(ad["edf"])
        z = (np.log(ad["adev"] ** 2) - np.log(true) - off) / sd
        # every point within 5σ of the χ² law of its Greenhall EDF (mean and std of log χ²_ν/ν);
        # over 120 simulated 3 h records max|z| (over ~55 correlated τ) had median 2.2, max 4.1–4.6
        assert np.all(np.abs(z) < 5.0), (i, z)
        assert abs(np.mean(z)) < 1.5, (i, z)  # no systematic offset (observed range −1.2 … 0.8)
        # the CI is not degenerate: the 68 % band brackets the formula on a good share of points
        inside = (ad["adev_lo"] <= np.sqrt(true)) & (np.sqrt(true) <= ad["adev_hi"])
        assert inside.mean() > 0.3, (i, inside.mean())  # neighbours are strongly correlated
        well = ad["edf"] > 3000  # τ ≲ 30 s: the empirical curve is within a few % of the formula
        assert well.sum() > 20
        assert np.max(np.abs(ad["adev"][well] / np.sqrt(true[well]) - 1)) < 0.05


# ------------------------------------------------------------------------------------------------
# covariance of the curve's points and the GLS fit
# ------------------------------------------------------------------------------------------------
def _oavar_batch(y: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(R, M) overlapping AVAR of R records (R, N) at factors m, allantools' estimator in NumPy."""
    x = np.concatenate([np.zeros((y.shape[0], 1)), np.cumsum(y - y.mean(1, keepdims=True), axis=1) * DT], axis=1)
    n1 = x.shape[1]
    return np.stack(
        [
            np.mean((x[:, 2 * k :] - 2 * x[:, k : n1 - k] + x[:, : n1 - 2 * k]) ** 2, axis=1) / (2 * (k * DT) ** 2)
            for k in m
        ],
        axis=1,
    )


@pytest.mark.parametrize("sigma_b", [0.0, 1e-3], ids=["white", "white+gm"])
def test_avar_covariance_matches_monte_carlo(sigma_b):
    """avar_covariance (Isserlis + lag quadrature) vs the sample covariance of 2000 simulated records.

    Short records (N = 3000 at 100 Hz, τ_b = 1 s, τ up to N/4) so that every τ has few independent
    averages and neighbouring points share most of their data.  Each entry must agree within 5
    standard errors of the sample covariance (the SE estimated from the same samples).
    """
    from scipy.signal import lfilter

    from jaxnav.noise import avar_covariance, default_taus

    n, reps, sw, tb = 3000, 2000, 2e-3, 1.0
    m = np.rint(default_taus(n, RATE, per_decade=5) * RATE).astype(int)
    rng = np.random.default_rng(7)
    y = rng.standard_normal((reps, n)) * sw / math.sqrt(DT)
    if sigma_b:
        phi, burn = 1.0 - DT / tb, 2000
        w = rng.standard_normal((reps, n + burn)) * math.sqrt(DT) * sigma_b
        y += lfilter([1.0], [1.0, -phi], w, axis=1)[:, burn:]
    a = _oavar_batch(y, m)
    t, ad, _, _ = allantools.oadev(y[0], rate=RATE, data_type="freq", taus=m * DT)
    np.testing.assert_allclose(ad**2, a[0], rtol=1e-10)  # the batch estimator is allantools'
    c = avar_covariance(m, n, DT, sw, sigma_b, tb)
    dev = a - a.mean(0)
    prod = dev[:, :, None] * dev[:, None, :]
    emp, se = prod.mean(0), prod.std(0) / math.sqrt(reps)
    assert np.all(np.abs(emp - c) < 5 * se), np.max(np.abs(emp - c) / se)
    # the point the fit must know: neighbouring τ are strongly, positively correlated
    d = np.sqrt(np.diag(c))
    rho = np.diag(c / np.outer(d, d), 1)
    assert np.all(rho[1:] > 0.5) and np.all(np.linalg.eigvalsh(c) > 0)


def test_gls_weighting_is_positive_definite_with_exact_marginals():
    """ln-AVAR covariance of the default 3 h grid: symmetric positive definite, its diagonal ψ′(ν/2)
    of the EDF ν = 2 AVAR²/Var(Â), and that EDF equals independent references: for white noise at
    m = 1 the exact ν = 2L²/(3L − 1) of the L = N − 1 first differences (an MA(1) sequence with
    ρ = −½: Var Σd² = σ⁴(12L − 4) for E Σd² = 2Lσ²), and
    Greenhall's EDF (allantools) for white (α = 0) and random-walk (α = −2) rate noise where his
    algorithm is exact (m ≥ 40; below it, allantools' version approximates by up to 15 %)."""
    from scipy.special import polygamma

    from jaxnav.noise import default_taus, log_avar_covariance

    n = N_3H
    tau = default_taus(n, RATE)
    m = np.rint(tau * RATE).astype(int)
    off, cov, edf = log_avar_covariance(tau, n, RATE, 1e-4, 3e-5, 30.0)
    np.testing.assert_array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0
    np.testing.assert_allclose(np.diag(cov), polygamma(1, edf / 2), rtol=1e-12)
    assert np.all(edf[1:] < edf[:-1])  # longer τ: fewer independent averages
    _, _, edf_w = log_avar_covariance(tau, n, RATE, 1e-4)
    big_l = n - 1
    assert edf_w[0] == pytest.approx(2 * big_l**2 / (3 * big_l - 1), rel=1e-12)
    _, _, edf_rw = log_avar_covariance(tau, n, RATE, 1e-12, 1e-3, 1e12)  # GM with τ_b ≫ T: rate RW
    big = m >= 40
    for alpha, e in ((0, edf_w), (-2, edf_rw)):
        ref = np.array(
            [allantools.edf_greenhall(alpha=alpha, d=2, m=int(k), N=n + 1, overlapping=True) for k in m[big]]
        )
        np.testing.assert_allclose(e[big], ref, rtol=0.01)


def test_gls_reduces_to_wls_for_uncorrelated_points(monkeypatch):
    """With a diagonal weighting matrix (independent points) the GLS fit is the WLS fit."""
    import jaxnav.noise as nm

    c = GYRO_LIKE
    x = simulate(c["seed"], N_3H, c["sw"], c["sb"], c["tb"])[:, 0]
    ad = allan_deviation(x, RATE)
    tau, avar, edf = ad["tau"], ad["adev"] ** 2, ad["edf"]

    def diagonal(tau_, n_, rate_, *params):
        off, sd = _chi2_log_stats(edf)
        return off, np.diag(sd**2), edf

    monkeypatch.setattr(nm, "log_avar_covariance", diagonal)
    lower = (math.log(c["sw"][0]) - 30.0,) * 3
    bounds = (2 * DT, 100 * N_3H * DT)
    start = (c["sw"][0] * 1.1, c["sb"][0] * 0.8, c["tb"][0] * 1.5, 0.0)
    p0 = np.log(start[:3])
    r_w, (sw, sb, tb, _) = nm._fit_model(tau, avar, edf, p0, False, bounds, lower)
    r_g, (sw_g, sb_g, tb_g, _), _ = nm._fit_model_gls(tau, avar, N_3H, RATE, start, False, bounds, lower)
    np.testing.assert_allclose([sw_g, sb_g, tb_g], [sw, sb, tb], rtol=1e-5)
    assert r_g.cost == pytest.approx(r_w.cost, rel=1e-8)


# ------------------------------------------------------------------------------------------------
# JSON noise file
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_result():
    """Six-axis result of a 10-minute static recording (fast; parameters need not be accurate)."""
    n = 60_000
    nz = table1_mpu6000(tau_b_acc=30.0)
    ea, _ = imu_error(jax.random.PRNGKey(41), n, DT, nz.sigma_w_acc, nz.sigma_b_acc * 50, nz.tau_b_acc)
    eg, _ = imu_error(jax.random.PRNGKey(42), n, DT, nz.sigma_w_gyr, nz.sigma_b_gyr, nz.tau_b_gyr)
    return identify_imu(np.asarray(ea), np.asarray(eg), RATE)


def test_identify_imu_shape_and_units(short_result):
    r = short_result
    assert set(r) >= {"accel", "gyro", "units"}
    for s in ("accel", "gyro"):
        assert set(r[s]) == set(AXES)
        for ax in AXES:
            assert {"sigma_w", "sigma_b", "tau_b", "bias_instability"} <= set(r[s][ax])
    assert r["units"]["accel"]["sigma_w"] == "m/s^2/sqrt(Hz)"
    assert r["units"]["accel"]["sigma_b"] == "m/s^3/sqrt(Hz)"
    assert r["units"]["gyro"]["sigma_w"] == "rad/s/sqrt(Hz)"
    assert r["units"]["gyro"]["sigma_b"] == "rad/s^2/sqrt(Hz)"
    assert r["units"]["gyro"]["tau_b"] == "s"


def test_json_round_trip(short_result, tmp_path):
    p = tmp_path / "noise.json"
    save_noise_json(short_result, p)
    json.loads(p.read_text())  # strict JSON (no NaN / Infinity)
    a = load_noise_json(p)
    b = to_imu_noise(short_result)
    for fa, fb in zip(a, b):
        assert fa.shape == (3,)
        np.testing.assert_array_equal(np.asarray(fa), np.asarray(fb))
    np.testing.assert_allclose(np.asarray(a.sigma_w_acc), [short_result["accel"][ax]["sigma_w"] for ax in AXES], rtol=0)
    # gyro σ_b = 0 → negligible → tau_b null in the file → inf (random walk with zero driving noise)
    gz = short_result["gyro"]["z"]
    if gz["tau_b"] is None:
        assert float(a.tau_b_gyr[2]) == math.inf and float(a.sigma_b_gyr[2]) == 0.0


@pytest.mark.parametrize(
    "drop, field",
    [(("gyro", "z", "tau_b"), "gyro.z.tau_b"), (("accel", "y", "sigma_w"), "accel.y.sigma_w"), (("gyro",), "gyro")],
)
def test_json_missing_key_raises(short_result, tmp_path, drop, field):
    data = json.loads(json.dumps({k: v for k, v in short_result.items()}))
    d = data
    for k in drop[:-1]:
        d = d[k]
    del d[drop[-1]]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(data))
    with pytest.raises(InputError) as ei:
        load_noise_json(p)
    assert ei.value.field == field
    assert field in str(ei.value) and str(p) in str(ei.value)


def test_json_bad_value_and_missing_file(tmp_path):
    p = tmp_path / "n.json"
    good = {s: {ax: {"sigma_w": 1e-3, "sigma_b": 1e-5, "tau_b": 50.0} for ax in AXES} for s in ("accel", "gyro")}
    good["accel"]["x"]["tau_b"] = -1.0
    p.write_text(json.dumps(good))
    with pytest.raises(InputError, match=r"accel\.x\.tau_b"):
        load_noise_json(p)
    with pytest.raises(InputError, match="not found"):
        load_noise_json(tmp_path / "nope.json")


# ------------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------------
@pytest.fixture
def allan_only_cli(monkeypatch):
    """Build the CLI with only the ``allan`` sub-command, so this test does not depend on the other
    sub-command modules (developed separately) being importable."""
    assert "allan" in cli.COMMANDS  # registered in the real CLI
    monkeypatch.setattr(cli, "COMMANDS", ("allan",))
    return cli


def _write_static_csv(path, n, seed=51):
    nz = table1_mpu6000(tau_b_acc=30.0)
    ea, _ = imu_error(jax.random.PRNGKey(seed), n, DT, nz.sigma_w_acc, nz.sigma_b_acc * 50, nz.tau_b_acc)
    eg, _ = imu_error(jax.random.PRNGKey(seed + 1), n, DT, nz.sigma_w_gyr, nz.sigma_b_gyr, nz.tau_b_gyr)
    t = np.arange(n) * DT
    accel = np.asarray(ea) + np.array([0.0, 0.0, 9.80665])  # static: gravity on z
    write_imu_csv(path, t, accel, np.asarray(eg))


def test_cli_json_and_plot(allan_only_cli, tmp_path, capsys):
    csv_path = tmp_path / "static.csv"
    png = tmp_path / "allan.png"
    _write_static_csv(csv_path, 18_000)  # 3 minutes at 100 Hz
    rc = allan_only_cli.main(["allan", str(csv_path), "--json", "--plot", str(png)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    res = json.loads(out.out)  # exactly one JSON object on stdout
    assert set(res) >= {"accel", "gyro", "units"}
    for s in ("accel", "gyro"):
        for ax in AXES:
            d = res[s][ax]
            assert d["sigma_w"] > 0 and d["sigma_b"] >= 0 and "curve" not in d
    assert res["units"]["accel"]["sigma_w"] == "m/s^2/sqrt(Hz)"
    assert res["units"]["gyro"]["tau_b"] == "s"
    assert res["meta"]["rate_hz"] == pytest.approx(100.0)
    assert png.is_file() and png.stat().st_size > 10_000
    # the JSON printed by the CLI is a valid noise file
    p = tmp_path / "noise.json"
    p.write_text(out.out)
    assert load_noise_json(p).sigma_w_acc.shape == (3,)
    # table output
    rc = allan_only_cli.main(["allan", str(csv_path), "--rate", "100"])
    out = capsys.readouterr()
    assert rc == 0 and "sigma_w" in out.out and "m/s^2/sqrt(Hz)" in out.out


def test_cli_missing_file_and_too_short(allan_only_cli, tmp_path, capsys):
    rc = allan_only_cli.main(["allan", str(tmp_path / "missing.csv"), "--json"])
    out = capsys.readouterr()
    assert rc == 2 and out.out == ""
    assert len(out.err.strip().splitlines()) == 1 and "not found" in out.err
    short = tmp_path / "short.csv"
    _write_static_csv(short, 500)  # 5 s: too short for τ = 3 s
    rc = allan_only_cli.main(["allan", str(short), "--json"])
    out = capsys.readouterr()
    assert rc == 2 and out.out == ""
    assert len(out.err.strip().splitlines()) == 1 and "too short" in out.err
