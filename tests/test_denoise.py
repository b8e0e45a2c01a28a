"""SURE-Shrink wavelet denoising (jaxnav.denoise, Section 2.2 eqs 7–14): thresholds against
independent NumPy brute force, JAX DWT against PyWavelets, the Donoho–Johnstone benchmark claim,
and the ``jaxnav denoise`` command."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import pywt
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxnav import cli
from jaxnav import denoise as D
from jaxnav.errors import InputError
from jaxnav.io import read_imu_csv, write_imu_csv


# ---------------------------------------------------------------------------------------------
# Independent NumPy reference (direct, O(N²); shares no code with jaxnav.denoise)
# ---------------------------------------------------------------------------------------------
def np_sure_risk(y: np.ndarray, sigma: float, T: float) -> float:
    """Donoho–Johnstone SURE of soft thresholding at T, original scale, evaluated directly."""
    y = np.asarray(y, float)
    return float(y.size * sigma**2 - 2 * sigma**2 * np.count_nonzero(np.abs(y) <= T) + np.sum(np.minimum(y**2, T**2)))


def np_brute_sure(y: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """All candidate thresholds {0} ∪ {|y_i|} and their exact SURE risks."""
    cands = np.concatenate([[0.0], np.abs(np.asarray(y, float))])
    return cands, np.array([np_sure_risk(y, sigma, T) for T in cands])


def np_sure_threshold(y: np.ndarray, sigma: float) -> float:
    """Smallest minimiser of SURE over the candidates (brute force)."""
    if sigma <= 0:
        return 0.0
    cands, risks = np_brute_sure(y, sigma)
    rstar = risks.min()
    return float(cands[risks <= rstar + 1e-12 * max(1.0, abs(rstar))].min())


def np_sure_shrink(y: np.ndarray, sigma: float, rule: str) -> float:
    """Hybrid rule of eqs 9–12: 'dj' = Donoho–Johnstone, 'paper' = eq 9 as printed."""
    if sigma <= 0:
        return 0.0
    n = y.size
    x = np.asarray(y, float) / sigma
    s2 = np.sum(x**2 - 1.0) / n
    sparse = s2 <= math.log2(n) ** 1.5 / math.sqrt(n)
    t_univ = sigma * math.sqrt(2 * math.log(n))
    t_sure = np_sure_threshold(y, sigma)
    if rule == "dj":
        return t_univ if sparse else min(t_sure, t_univ)
    return t_sure if sparse else t_univ


def check_sure(y: np.ndarray, sigma: float, exact_threshold: bool = True) -> float:
    """JAX SURE threshold is a candidate and attains the brute-force minimum risk (1e-12)."""
    T = float(D.sure_threshold(jnp.asarray(y), sigma))
    cands, risks = np_brute_sure(y, sigma)
    rstar = risks.min()
    assert np_sure_risk(y, sigma, T) <= rstar + 1e-12 * max(1.0, abs(rstar))
    assert np.min(np.abs(cands - T)) <= 1e-12 * max(1.0, T)
    if exact_threshold:
        assert abs(T - np_sure_threshold(y, sigma)) <= 1e-12 * max(1.0, T)
    return T


def subbands(rng: np.random.Generator) -> dict[str, tuple[np.ndarray, float]]:
    """Named test sub-bands: Gaussian, sparse spikes + noise, heavy ties, zeros, tiny sizes."""
    spikes = rng.normal(0, 0.5, 256)
    spikes[rng.choice(256, 12, replace=False)] += rng.choice([-1, 1], 12) * rng.uniform(2, 8, 12)
    ties = np.round(rng.normal(0, 1.5, 96) * 2) / 2  # multiples of 0.5: many exact ties, zeros
    dense = rng.normal(0, 1, 200) * 3.0 + rng.normal(0, 1, 200)
    return {
        "gaussian": (rng.normal(0, 1.3, 257), 1.3),
        "spikes+noise": (spikes, 0.5),
        "ties": (ties, 0.7),
        "ties-repeated-block": (np.repeat(np.array([0.0, 0.3, 1.2, -1.2, 2.5]), 7), 1.0),
        "dense": (dense, 1.0),
        "one": (np.array([2.0]), 1.0),
        "all-equal": (np.full(24, -3.0), 2.9375),  # σ·(|y|/σ) rounds below 3 (found by Hypothesis)
        "two": (np.array([0.1, -3.0]), 1.0),
    }


# ---------------------------------------------------------------------------------------------
# Thresholds
# ---------------------------------------------------------------------------------------------
def test_hard_soft_mad():
    x = jnp.array([-3.0, -1.0, -0.5, 0.0, 0.5, 1.0, 3.0])
    np.testing.assert_array_equal(D.hard_threshold(x, 1.0), [-3.0, 0, 0, 0, 0, 0, 3.0])  # eq 7: |x| ≤ T → 0
    np.testing.assert_array_equal(D.soft_threshold(x, 1.0), [-2.0, 0, 0, 0, 0, 0, 2.0])  # eq 8
    d = np.random.default_rng(3).normal(2.0, 0.8, 1001)
    expect = np.median(np.abs(d - np.median(d))) / 0.6745  # eq 14
    assert abs(float(D.mad_sigma(jnp.asarray(d))) - expect) < 1e-14
    assert float(D.mad_sigma(jnp.zeros(16))) == 0.0


@pytest.mark.parametrize("name", list(subbands(np.random.default_rng(0))))
def test_sure_threshold_equals_brute_force(name):
    y, sigma = subbands(np.random.default_rng(0))[name]
    T = check_sure(y, sigma)
    # scale equivariance: thresholding y·c with σ·c gives T·c
    assert abs(float(D.sure_threshold(jnp.asarray(3.0 * y), 3.0 * sigma)) - 3.0 * T) <= 1e-12 * max(1.0, 3 * T)


def test_sure_threshold_random_gaussian_many():
    rng = np.random.default_rng(11)
    for _ in range(10):
        sigma = float(rng.uniform(0.2, 3.0))
        y = rng.normal(0, sigma, 100) + (rng.uniform(size=100) < 0.1) * rng.normal(0, 6 * sigma, 100)
        check_sure(y, sigma)


@settings(max_examples=60, deadline=None)
@given(
    y=hnp.arrays(np.float64, 24, elements=st.sampled_from([i / 4 for i in range(-12, 13)])),
    sigma=st.floats(0.05, 3.0),
)
def test_sure_threshold_property_ties(y, sigma):
    # Quantized values: ties everywhere; exact risk ties between distinct thresholds are possible,
    # so the property is "a candidate attaining the minimum risk", not a unique threshold.
    check_sure(y, sigma, exact_threshold=False)


def test_sure_jit_vmap_against_numpy():
    rng = np.random.default_rng(5)
    rows = []
    sig = []
    for i in range(8):
        s = 0.5 + 0.25 * i
        y = rng.normal(0, s, 128)
        if i % 2:  # dense, strong signal → non-sparse branch
            y = y + rng.normal(0, 4 * s, 128)
        rows.append(y)
        sig.append(s)
    Y, S = np.stack(rows), np.array(sig)
    t_sure = jax.jit(jax.vmap(D.sure_threshold))(jnp.asarray(Y), jnp.asarray(S))
    np.testing.assert_allclose(t_sure, [np_sure_threshold(y, s) for y, s in zip(Y, S)], rtol=1e-12, atol=1e-12)
    sparse = np.asarray(jax.vmap(D.sure_shrink_is_sparse)(jnp.asarray(Y), jnp.asarray(S)))
    assert sparse.any() and (~sparse).any()  # both branches of eq 9 are exercised
    for rule in D.RULES:
        t = jax.jit(jax.vmap(lambda y, s: D.sure_shrink_threshold(y, s, rule)))(jnp.asarray(Y), jnp.asarray(S))
        np.testing.assert_allclose(t, [np_sure_shrink(y, s, rule) for y, s in zip(Y, S)], rtol=1e-12, atol=1e-12)
    # batched call without vmap gives the same
    np.testing.assert_allclose(D.sure_threshold(jnp.asarray(Y), jnp.asarray(S)), t_sure, rtol=0, atol=0)


def test_hybrid_rule_branches():
    rng = np.random.default_rng(8)
    n = 512
    t_univ = math.sqrt(2 * math.log(n))
    noise = rng.normal(0, 1, n)  # sparse (pure noise): DJ uses the universal threshold
    assert bool(D.sure_shrink_is_sparse(noise, 1.0))
    assert abs(float(D.sure_shrink_threshold(noise, 1.0, "dj")) - t_univ) < 1e-12
    assert abs(float(D.sure_shrink_threshold(noise, 1.0, "paper")) - np_sure_threshold(noise, 1.0)) < 1e-12
    dense = noise + rng.normal(0, 3, n)  # not sparse: DJ uses min(T_sure, T_univ), eq 9 as printed T_univ
    assert not bool(D.sure_shrink_is_sparse(dense, 1.0))
    assert abs(float(D.sure_shrink_threshold(dense, 1.0, "dj")) - min(np_sure_threshold(dense, 1.0), t_univ)) < 1e-12
    assert abs(float(D.sure_shrink_threshold(dense, 1.0, "paper")) - t_univ) < 1e-12
    with pytest.raises(ValueError):
        D.sure_shrink_threshold(noise, 1.0, "nope")


def test_nan_safety():
    z = jnp.zeros(64)
    for f in (D.sure_threshold, D.sure_shrink_threshold, D.bayes_threshold):
        assert float(f(z, 0.0)) == 0.0
        assert float(f(jnp.ones(64), 0.0)) == 0.0
    assert np.isfinite(float(D.bayes_threshold(jnp.full(64, 0.1), 1.0)))  # σ_x = 0 → T = max|Y|
    for x in (np.full(1000, 3.25), np.zeros(1000)):
        info = D.denoise_signal_info(jnp.asarray(x), "db4", 2)
        assert np.all(np.isfinite(np.asarray(info.clean)))
        np.testing.assert_allclose(info.clean, x, atol=1e-12)
        np.testing.assert_allclose(D.denoise_signal_pywt(x, "db4", 2), x, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# JAX DWT and denoiser against PyWavelets (periodization)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("wavelet,n,levels", [("bior3.5", 203, 3), ("sym8", 128, 2)])
def test_wavedec_waverec_match_pywt(wavelet, n, levels):
    x = np.random.default_rng(1).normal(size=n)
    ours = jax.jit(lambda v: D.wavedec(v, wavelet, levels))(jnp.asarray(x))
    ref = pywt.wavedec(x, wavelet, mode="periodization", level=levels)
    assert [c.shape for c in ours] == [c.shape for c in ref]
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)
    rec = jax.jit(lambda c: D.waverec(c, wavelet))(ours)
    np.testing.assert_allclose(rec, pywt.waverec(ref, wavelet, mode="periodization"), atol=1e-12, rtol=0)
    # perfect reconstruction, as exact as PyWavelets' own (sym8's stored taps limit both to ~1e-12)
    own = np.max(np.abs(pywt.waverec(ref, wavelet, mode="periodization")[:n] - x))
    assert np.max(np.abs(np.asarray(rec[:n]) - x)) <= max(1e-13, 2 * own)


def test_denoise_jax_matches_pywt_jit_vmap():
    rng = np.random.default_rng(2)
    n = 1000
    tt = np.arange(n) / 100.0
    X = np.stack(
        [
            np.sin(2 * np.pi * f * tt) * a + rng.normal(0, s, n)
            for f, a, s in [(1, 1, 0.1), (3, 2, 0.5), (0.5, 0.2, 0.05), (7, 1, 0.3)]
        ]
    )
    f = jax.jit(jax.vmap(lambda v: D.denoise_signal(v, "db4", 2)))
    ours = np.asarray(f(jnp.asarray(X)))
    ref = np.stack([D.denoise_signal_pywt(x, "db4", 2, mode="periodization") for x in X])
    assert np.max(np.abs(ours - ref)) < 1e-10
    assert np.max(np.abs(ours - X)) > 1e-3  # something was actually removed
    # odd lengths at every level, deeper decomposition, the as-printed rule
    x = rng.normal(size=777) + np.cumsum(rng.normal(size=777)) * 0.1
    np.testing.assert_allclose(
        D.denoise_signal(x, "sym4", 4, "paper"), D.denoise_signal_pywt(x, "sym4", 4, rule="paper"), atol=1e-10, rtol=0
    )


def test_denoise_imu_per_axis():
    rng = np.random.default_rng(4)
    n = 1000  # same sub-band lengths as above: the jitted thresholds are reused
    acc = rng.normal(size=(n, 3)) + np.array([0.0, 0.0, 9.81])
    gyr = 0.01 * rng.normal(size=(n, 3))
    a, g = D.denoise_imu(jnp.asarray(acc), jnp.asarray(gyr), "db4", 2)
    assert a.shape == (n, 3) and g.shape == (n, 3)
    for k in range(3):
        np.testing.assert_allclose(a[:, k], D.denoise_signal_pywt(acc[:, k], "db4", 2), atol=1e-10, rtol=0)
        np.testing.assert_allclose(g[:, k], D.denoise_signal_pywt(gyr[:, k], "db4", 2), atol=1e-10, rtol=0)


def test_levels_validation():
    with pytest.raises(InputError, match="at least"):
        D.check_levels(20, "db4", 2)  # db4, 2 levels need 28 samples
    D.check_levels(28, "db4", 2)
    with pytest.raises(InputError, match="≥ 1"):
        D.check_levels(100, "db4", 0)
    with pytest.raises(InputError, match="unknown discrete wavelet"):
        D.check_levels(100, "morl", 1)


# ---------------------------------------------------------------------------------------------
# Donoho–Johnstone test signals: SURE-Shrink vs VisuShrink
# ---------------------------------------------------------------------------------------------
def test_sureshrink_beats_visushrink_on_dj_signals():
    """Donoho & Johnstone (1995): SureShrink has lower MSE than VisuShrink on Blocks, Bumps,
    HeaviSine and Doppler (σ = 1, SNR = sd(f)/σ = 7 in their simulations).  Checked here at
    n = 2048, sym8 (their Symmlet 8), 5 levels, SNR 5, 7 and 10, mean over 8 noise draws.  (At
    SNR 3 HeaviSine is a near tie and not asserted; see docs/denoising.md.)"""
    n, reps, snrs = 2048, 8, (5.0, 7.0, 10.0)
    names = ("Blocks", "Bumps", "HeaviSine", "Doppler")
    rng = np.random.default_rng(2023)
    f = np.stack([[np.asarray(pywt.data.demo_signal(s, n)) for s in names]] * len(snrs))  # (3, 4, n)
    f = f / f.std(axis=-1, keepdims=True) * np.asarray(snrs)[:, None, None]
    y = jnp.asarray(f[:, :, None, :] + rng.standard_normal((len(snrs), len(names), reps, n)))
    mse = lambda e: np.mean((np.asarray(e) - f[:, :, None, :]) ** 2, axis=(-1, -2))  # noqa: E731
    sure = mse(D.denoise_signal(y, "sym8", 5))
    visu = mse(D.denoise_signal_baseline(y, "visu", "sym8", 5))
    for i, snr in enumerate(snrs):
        for j, name in enumerate(names):
            assert sure[i, j] < visu[i, j], f"{name} SNR {snr}: SURE {sure[i, j]:.4f} ≥ Visu {visu[i, j]:.4f}"
    assert np.all(sure < 1.0)  # well below the noisy data's MSE of σ² = 1


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------
def _imu_file(path, n=600, rate=100.0, seed=7):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    acc_true = np.column_stack([np.sin(2 * np.pi * 0.5 * t), 0.5 * np.cos(2 * np.pi * 0.3 * t), 9.81 + 0 * t])
    gyr_true = np.column_stack([0.2 * np.sin(2 * np.pi * 0.2 * t), 0 * t, 0.1 * np.cos(2 * np.pi * 0.4 * t)])
    acc = acc_true + rng.normal(0, 0.05, (n, 3))
    gyr = gyr_true + rng.normal(0, 0.01, (n, 3))
    write_imu_csv(path, t, acc, gyr)
    return t, np.column_stack([acc_true, gyr_true]), np.column_stack([acc, gyr])


def test_cli_denoise_writes_csv_and_png(tmp_path, capsys):
    src, dst, png = tmp_path / "imu.csv", tmp_path / "clean.csv", tmp_path / "fig5.png"
    t, truth, raw = _imu_file(src)
    assert cli.main(["denoise", str(src), str(dst), "--plot", str(png)]) == 0
    out = read_imu_csv(dst)
    np.testing.assert_array_equal(out.t, t)
    clean = np.column_stack([out.accel, out.gyro])
    assert clean.shape == raw.shape and np.all(np.isfinite(clean))
    err_raw = np.mean((raw - truth) ** 2, axis=0)
    err_clean = np.mean((clean - truth) ** 2, axis=0)
    assert np.all(err_clean < err_raw)  # closer to the truth on every axis
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert "removed RMS" in capsys.readouterr().out
    # --json: a machine-readable summary with per-axis σ_n, thresholds and removed RMS
    assert cli.main(["denoise", str(src), str(dst), "--json", "--levels", "2", "--wavelet", "db4"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["levels"] == 2 and summary["samples"] == t.size and summary["wavelet"] == "db4"
    for name in ("ax", "ay", "az", "gx", "gy", "gz"):
        a = summary["axes"][name]
        assert len(a["thresholds"]) == 2 and all(v >= 0 for v in a["thresholds"])
        assert len(a["branch"]) == 2 and set(a["branch"]) <= {"universal", "sure"}
        assert a["sigma_n"] > 0 and a["removed_rms"] > 0


def _one_line_error(capsys, argv, needle):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("jaxnav denoise: error:") and needle in err, err
    return err


def test_cli_denoise_user_errors(tmp_path, capsys):
    out = str(tmp_path / "out.csv")
    _one_line_error(capsys, ["denoise", str(tmp_path / "missing.csv"), out], "file not found")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,ax,ay,az,gx,gy\n0,0,0,0,0,0\n")
    _one_line_error(capsys, ["denoise", str(bad), out], "missing column")
    short = tmp_path / "short.csv"
    _imu_file(short, n=40)
    _one_line_error(capsys, ["denoise", str(short), out, "--levels", "3"], "levels")
    _one_line_error(capsys, ["denoise", str(short), out, "--wavelet", "nope"], "unknown discrete wavelet")
    _one_line_error(capsys, ["denoise", str(short), str(short)], "output path equals the input")
    ok = tmp_path / "ok.csv"
    _imu_file(ok)  # same length as above: the compiled denoiser is reused
    _one_line_error(capsys, ["denoise", str(ok), str(tmp_path / "no" / "dir" / "o.csv")], "cannot write")
