"""Allan deviation analysis and identification of the mechanism error model (eqs 15–22).

The paper (Section 3.1.2 and Section 4.2, Table 1, Figure 6) identifies, per IMU axis, the
parameters θ = {σ_w, σ_b, τ_b} of the discrete mechanism error model

    x_{k+1} = (1 − Δt/τ_b)·x_k + w_k,   E[w_k²] = Δt·σ_b²      (eqs 18–19, 22)
    y_k     = x_k + v_k,                 E[v_k²] = σ_w²/Δt       (eq 20)

from a long static recording: σ_w and σ_b are "read off" the Allan deviation plot (the slope −1/2
and +1/2 lines), τ_b is "the correlation time of the output signals".  This module implements that
recipe and a better-conditioned alternative:

* :func:`allan_deviation` — overlapping Allan deviation (``allantools.oadev``, ``data_type="freq"``)
  on log-spaced τ with χ² confidence intervals whose equivalent degrees of freedom come from
  Greenhall's algorithm (``allantools.edf_greenhall``, overlapping ADEV, power-law noise type taken
  from the local slope of the curve) and ``allantools.confidence_interval``.
* :func:`avar_white`, :func:`avar_gauss_markov`, :func:`avar_rrw`, :func:`avar_flicker`,
  :func:`avar_model` — closed-form Allan variances of the model's components.
* :func:`fit_axis` — per-axis identification: the paper's read-off values, τ_b from the
  autocorrelation of the block-averaged signal (method a) and a generalised least-squares fit of
  the closed-form AVAR of white + GM (+ RRW) to the whole curve in log space, weighted by the
  covariance of the curve's points (method b).  The **recommended** values (keys ``sigma_w``,
  ``sigma_b``, ``tau_b``) are those of the fit (method b), with 1-σ uncertainties; the alternatives
  are under explicit keys (``*_readoff``, ``tau_b_acf``, ``*_wls``).
* :func:`phase_structure_function`, :func:`avar_covariance`, :func:`log_avar_covariance` — the
  covariance matrix of the overlapping AVAR estimates between τ values under the model (the GLS
  weighting).
* :func:`identify_imu`, :func:`to_imu_noise`, :func:`save_noise_json`, :func:`load_noise_json` —
  the six-axis result as a JSON-able dict, its conversion to :class:`jaxnav.noise_model.ImuNoise`
  and the noise-file format accepted by the CLI's ``--noise FILE``.

Units (per axis, same as :mod:`jaxnav.noise_model`): accelerometer σ_w [m/s²/√Hz], σ_b [m/s³/√Hz],
τ_b [s], bias instability [m/s²]; gyroscope σ_w [rad/s/√Hz], σ_b [rad/s²/√Hz], τ_b [s], bias
instability [rad/s].  The Allan deviation itself has the unit of the signal (m/s² or rad/s).

Everything here is offline analysis in NumPy/SciPy; nothing is differentiated or jitted.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import allantools
import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import least_squares, nnls
from scipy.special import digamma, polygamma

from jaxnav.errors import InputError
from jaxnav.noise_model import ImuNoise

AXES = ("x", "y", "z")
SENSORS = ("accel", "gyro")
PARAM_KEYS = ("sigma_w", "sigma_b", "tau_b")
UNITS: dict[str, dict[str, str]] = {
    "accel": {
        "signal": "m/s^2",
        "sigma_w": "m/s^2/sqrt(Hz)",
        "sigma_b": "m/s^3/sqrt(Hz)",
        "tau_b": "s",
        "bias_instability": "m/s^2",
        "rrw": "m/s^3/sqrt(Hz)",
    },
    "gyro": {
        "signal": "rad/s",
        "sigma_w": "rad/s/sqrt(Hz)",
        "sigma_b": "rad/s^2/sqrt(Hz)",
        "tau_b": "s",
        "bias_instability": "rad/s",
        "rrw": "rad/s^2/sqrt(Hz)",
    },
}
#: ADEV of a flicker (bias-instability) floor is sqrt(2 ln2 / π)·B ≈ 0.664·B (IEEE Std 952).
FLICKER_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
#: Minimum improvement Δχ² of the white + GM fit over a white-only fit (see :func:`fit_axis`) for the
#: GM bias to be reported.  The overlapping-ADEV points are strongly correlated, so Δχ² is inflated
#: ~10× over its nominal χ² law; calibrated on 60 white-noise-only records of 3 h at 100 Hz with the
#: default τ grid (10 per decade): median 11, maximum 65 (see docs/noise_identification.md).
DELTA_CHI2_MIN = 100.0


# ----------------------------------------------------------------------------------------------
# Allan deviation of measured data
# ----------------------------------------------------------------------------------------------
def default_taus(n: int, rate_hz: float, per_decade: int = 10, max_fraction: float = 0.25) -> np.ndarray:
    """Log-spaced averaging times τ = m·Δt, m integer, from one sample to ``max_fraction`` of the record.

    Parameters
    ----------
    n : number of samples.  rate_hz : sample rate [Hz].
    per_decade : points per decade of τ.  max_fraction : largest τ as a fraction of the record length.

    Returns
    -------
    (M,) strictly increasing τ [s] (integer multiples of Δt, duplicates removed).
    """
    m_max = max(1, int(max_fraction * n))
    m_max = min(m_max, (n - 1) // 2)
    if m_max < 1:
        return np.asarray([], dtype=float)
    k = max(2, int(math.ceil(per_decade * math.log10(max(m_max, 1)))) + 1)
    m = np.unique(np.round(np.logspace(0.0, math.log10(m_max), k)).astype(np.int64))
    return m / float(rate_hz)


def local_slope(tau: np.ndarray, dev: np.ndarray, half_width: int = 2) -> np.ndarray:
    """Log-log slope d log(dev)/d log(τ) by local linear regression over ±``half_width`` points.

    Parameters
    ----------
    tau, dev : (M,) positive τ [s] and deviation.

    Returns
    -------
    (M,) slope (dimensionless); −1/2 for white noise, +1/2 for a random walk.
    """
    lt, ld = np.log(tau), np.log(dev)
    out = np.empty_like(lt)
    for i in range(lt.size):
        lo, hi = max(0, i - half_width), min(lt.size, i + half_width + 1)
        if hi - lo < 2:
            out[i] = np.nan
            continue
        x = lt[lo:hi] - lt[lo:hi].mean()
        out[i] = float(np.dot(x, ld[lo:hi] - ld[lo:hi].mean()) / np.dot(x, x))
    return out


def _alpha_from_slope(slope: np.ndarray) -> np.ndarray:
    """Power-law exponent α of S_y(f) ∝ f^α from the ADEV slope s: AVAR ∝ τ^(−α−1) → α = −2s − 1.

    Rounded to the integers {−2, −1, 0} (random-walk, flicker and white rate noise — the noise types
    of the IMU model; Greenhall's EDF for AVAR accepts −2…2).  Phase-type noise (α = 1, 2: ADEV
    slope −1, e.g. quantisation) is deliberately mapped to α = 0: a noisy negative slope in the
    long-τ tail would otherwise give EDFs of 10⁵ and absurdly narrow intervals; α = 0 gives the
    smaller (conservative) EDF where the slope really is −1.
    """
    a = np.rint(-2.0 * np.nan_to_num(slope, nan=-0.5) - 1.0)
    return np.clip(a, -2, 0).astype(int)


def _edf(alpha: np.ndarray, tau: np.ndarray, n: int, rate_hz: float) -> np.ndarray:
    """Equivalent degrees of freedom of overlapping ADEV (Greenhall), one per τ."""
    out = np.empty(tau.size)
    for i, (a, t) in enumerate(zip(alpha, tau)):
        m = int(round(t * rate_hz))
        try:
            e = float(allantools.edf_greenhall(alpha=int(a), d=2, m=m, N=n, overlapping=True))
        except Exception:  # pragma: no cover - defensive: fall back to the simple estimate
            e = float(allantools.edf_simple(n, m, int(a)))
        out[i] = e if np.isfinite(e) and e > 0 else 1.0
    return out


def allan_deviation(
    x: np.ndarray,
    rate_hz: float,
    taus: np.ndarray | None = None,
    ci: float = 0.6826894921370859,
    alpha: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Overlapping Allan deviation of a rate signal with χ² confidence intervals.

    Computed by ``allantools.oadev(x, rate, data_type="freq", taus)``.  The confidence interval of
    each point is the χ² interval of ``allantools.confidence_interval`` with the equivalent degrees
    of freedom ν of Greenhall's algorithm (``allantools.edf_greenhall``, overlapping AVAR, d = 2).
    ν depends on the noise type; unless ``alpha`` is given it is taken from the local log-log slope
    s of the measured curve, α = −2s − 1 rounded to {−2, −1, 0} (white noise α = 0, random walk
    α = −2; see :func:`_alpha_from_slope`).

    Parameters
    ----------
    x : (N,) rate samples (m/s² or rad/s) at ``rate_hz``.
    rate_hz : sample rate [Hz].
    taus : (M,) requested averaging times [s]; default :func:`default_taus` (10 per decade, up to a
        quarter of the record).  allantools rounds them to integer multiples of Δt.
    ci : two-sided confidence level of the interval (default 1σ ≈ 0.683).
    alpha : optional (M,) integer noise exponents to use for the EDF instead of the slope estimate.

    Returns
    -------
    dict with (M',) arrays ``tau`` [s], ``adev`` (signal unit), ``adev_lo``, ``adev_hi`` (CI bounds),
    ``edf`` (ν), ``n_pairs`` (allantools' count) and ``alpha``.
    """
    x = np.asarray(x, dtype=float).ravel()
    n = x.size
    if taus is None:
        taus = default_taus(n, rate_hz)
    taus = np.asarray(taus, dtype=float)
    if n < 3 or taus.size == 0:
        raise InputError(f"need at least 3 samples and one τ for an Allan deviation, got N={n}", field="taus")
    tau, adev, _err, npairs = allantools.oadev(x, rate=float(rate_hz), data_type="freq", taus=taus)
    tau, adev, npairs = np.asarray(tau, float), np.asarray(adev, float), np.asarray(npairs)
    keep = np.isfinite(adev) & (adev > 0)
    tau, adev, npairs = tau[keep], adev[keep], npairs[keep]
    if alpha is None or np.size(alpha) != tau.size:
        alpha = _alpha_from_slope(local_slope(tau, adev)) if tau.size >= 2 else np.zeros(tau.size, int)
    edf = _edf(np.asarray(alpha), tau, n, rate_hz)
    lo = np.empty_like(adev)
    hi = np.empty_like(adev)
    for i in range(adev.size):
        lo[i], hi[i] = allantools.confidence_interval(adev[i], edf[i], ci=ci)
    return {"tau": tau, "adev": adev, "adev_lo": lo, "adev_hi": hi, "edf": edf, "n_pairs": npairs, "alpha": alpha}


# ----------------------------------------------------------------------------------------------
# Closed-form Allan variances of the model components
# ----------------------------------------------------------------------------------------------
def avar_white(tau: np.ndarray, sigma_w: float) -> np.ndarray:
    """AVAR of white noise of density σ_w (eq 20): σ²(τ) = σ_w²/τ.

    Exact for the discrete model at τ = mΔt (the mean of m samples of variance σ_w²/Δt).
    ``tau`` (M,) [s] → (M,) AVAR [signal unit²].
    """
    tau = np.asarray(tau, dtype=float)
    return sigma_w**2 / tau


def _gm_h(x: np.ndarray) -> np.ndarray:
    """h(x) = (2x − 3 + 4e^{−x} − e^{−2x}) / x³, with h(0) = 2/3 (series for small x, no 0/0)."""
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    small = x < 0.5
    xs = x[small]
    # series: 2x − 3 + 4e^{−x} − e^{−2x} = Σ_{n≥3} (−1)^n (4 − 2^n) x^n / n!
    acc = np.zeros_like(xs)
    for k in range(3, 16):
        acc += ((-1) ** k) * (4.0 - 2.0**k) / math.factorial(k) * xs ** (k - 3)
    out[small] = acc
    xl = x[~small]
    out[~small] = (2.0 * xl - 3.0 + 4.0 * np.exp(-xl) - np.exp(-2.0 * xl)) / xl**3
    return out


def avar_gauss_markov(tau: np.ndarray, sigma_b: float, tau_b: float) -> np.ndarray:
    """AVAR of the first-order Gauss–Markov bias of eqs 18–19 (driving density σ_b, time constant τ_b).

    The continuous equivalent ḃ = −b/τ_b + σ_b·ξ(t) (eq 15 with β = 1/τ_b) has stationary variance
    q_c = σ_b²τ_b/2 and autocovariance R(s) = q_c·e^{−|s|/τ_b}.  With
    σ²(τ) = Var(ȳ_τ) − Cov(ȳ_τ,k, ȳ_τ,k+1) = (2/τ²)∫₀^τ (τ−s)R(s)ds − (1/τ²)∫_{−τ}^{τ}(τ−|s|)R(s+τ)ds
    one obtains, with x = τ/τ_b,

        σ²_GM(τ) = (q_c τ_b² / τ²)·(2x − 3 + 4e^{−x} − e^{−2x}) = ½ σ_b² τ · h(x),

    h(x) = (2x − 3 + 4e^{−x} − e^{−2x})/x³.  Limits: τ ≪ τ_b → σ_b²τ/3 (the random-walk line of
    slope +1/2 in ADEV, read at τ = 3 s it equals σ_b); τ ≫ τ_b → σ_b²τ_b²/τ (white-like, density
    σ_b τ_b).  Valid for Δt ≪ τ_b (the discrete factor 1 − Δt/τ_b ≈ e^{−Δt/τ_b}).

    Parameters
    ----------
    tau : (M,) averaging times [s].  sigma_b : driving density (accel m/s³/√Hz, gyro rad/s²/√Hz);
        0 gives 0.  tau_b : correlation time [s]; ``inf`` gives the random walk σ_b²τ/3.

    Returns
    -------
    (M,) AVAR [signal unit²]; never NaN for σ_b = 0 or τ_b = inf.
    """
    tau = np.asarray(tau, dtype=float)
    if not sigma_b:
        return np.zeros_like(tau)
    x = tau / tau_b if np.isfinite(tau_b) else np.zeros_like(tau)
    return 0.5 * sigma_b**2 * tau * _gm_h(x)


def avar_rrw(tau: np.ndarray, k_rrw: float) -> np.ndarray:
    """AVAR of a rate random walk of density K: σ²(τ) = K²τ/3 (IEEE Std 952).  (M,) → (M,)."""
    return k_rrw**2 * np.asarray(tau, dtype=float) / 3.0


def avar_flicker(tau: np.ndarray, b_inst: float) -> np.ndarray:
    """AVAR floor of flicker noise of bias-instability coefficient B: (2 ln2/π)·B² (IEEE Std 952)."""
    return np.full(np.shape(tau), FLICKER_FACTOR**2 * b_inst**2)


def avar_model(
    tau: np.ndarray,
    sigma_w: float,
    sigma_b: float = 0.0,
    tau_b: float = math.inf,
    k_rrw: float = 0.0,
    b_inst: float = 0.0,
) -> np.ndarray:
    """AVAR of white (eq 20) + Gauss–Markov bias (eqs 18–19) + optional RRW K and flicker floor B.

    Independent components add in AVAR.  ``tau`` (M,) [s] → (M,) AVAR [signal unit²].
    """
    tau = np.asarray(tau, dtype=float)
    return (
        avar_white(tau, sigma_w)
        + avar_gauss_markov(tau, sigma_b, tau_b)
        + (avar_rrw(tau, k_rrw) if k_rrw else 0.0)
        + (avar_flicker(tau, b_inst) if b_inst else 0.0)
    )


def adev_model(tau: np.ndarray, **params: float) -> np.ndarray:
    """sqrt of :func:`avar_model`; keyword arguments as there.  (M,) → (M,) [signal unit]."""
    return np.sqrt(avar_model(tau, **params))


# ----------------------------------------------------------------------------------------------
# Covariance of the overlapping AVAR estimates between τ values
# ----------------------------------------------------------------------------------------------
_D2 = np.array([1.0, -2.0, 1.0])  # second difference of the phase: x_{k+2m} − 2x_{k+m} + x_k
#: Gauss–Legendre rule for the long pieces of the lag sum in :func:`avar_covariance`.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)
#: Multiples of τ_b at which the lag sum is split on both sides of every kink (the GM part of the
#: covariance of second differences decays like e^{−|lag|/τ_b} away from a kink).
_GM_SPLITS = np.array([0.5, 2.0, 8.0, 25.0])
#: Pieces of the lag sum up to this many lags are summed exactly, longer ones by quadrature.
_SHORT_PIECE = 16


def phase_structure_function(
    s: np.ndarray, sigma_w: float, sigma_b: float = 0.0, tau_b: float = math.inf, k_rrw: float = 0.0
) -> np.ndarray:
    """D(s) = Var(X(t+s) − X(t)) of the phase X(t) = ∫ y of white + GM (+ RRW) rate noise.

    With a = abs(s): white noise (eq 20): σ_w²·a.  GM bias (eqs 18–19, autocovariance
    q_c e^{−a/τ_b}, q_c = σ_b²τ_b/2): 2q_c τ_b²(x − 1 + e^{−x}) = σ_b²τ_b³(x − 1 + e^{−x}),
    x = a/τ_b.  Rate random walk K: the generalised structure function −K²a³/6 (its phase has no
    stationary first increments, but every second difference below sums coefficients to zero,
    which is all that is needed).  With these, (4D(τ) − D(2τ))/(2τ²) is exactly :func:`avar_model`.

    ``s`` (...) lag [s] → (...) [signal unit²·s²].  τ_b = inf (with σ_b > 0) is not allowed here;
    callers clamp it (:func:`avar_covariance`).
    """
    a = np.abs(np.asarray(s, dtype=float))
    d = sigma_w**2 * a
    if sigma_b > 0.0:
        x = a / tau_b
        small = x < 1e-3
        xs = np.where(small, 0.0, x)
        core = np.where(small, x * x * (0.5 - x / 6.0 + x * x / 24.0), xs - 1.0 + np.exp(-xs))
        d = d + sigma_b**2 * tau_b**3 * core
    if k_rrw:
        d = d - k_rrw**2 * a**3 / 6.0
    return d


def _expm_remainder3(x: np.ndarray) -> np.ndarray:
    """e^{−x} − 1 + x − x²/2 = Σ_{k≥3} (−x)^k/k! for x ≥ 0, without cancellation for small x.

    Series (6 terms, relative error < 1e-12) below x = 0.05, the expm1 form above (≤ 3.5 digits
    lost there).  (...) → (...).
    """
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    small = x < 0.05
    xs = x[small]
    out[small] = (
        -(xs**3) / 6.0 * (1.0 - xs / 4.0 * (1.0 - xs / 5.0 * (1.0 - xs / 6.0 * (1.0 - xs / 7.0 * (1.0 - xs / 8.0)))))
    )
    xl = x[~small]
    out[~small] = np.expm1(-xl) + xl - 0.5 * xl * xl
    return out


def _d2_covariance(h, mi, mj, dt, sigma_w, sigma_b, tau_b, k_rrw):
    """g(h) = Cov(d_k(m_i), d_{k+h}(m_j)) of phase second differences, vectorised over points.

    Equal to −½ Σ_a Σ_b c_a c_b D((h + b m_j − a m_i)Δt) (c = (1, −2, 1), D =
    :func:`phase_structure_function`), evaluated without the cancellation of that sum: a double
    second difference annihilates every polynomial of degree ≤ 3 in the lag, so
    * where all nine lags have one sign (outside the kinks) the white and RRW parts vanish and the
      GM part factorises: −½σ_b²τ_b³ e^{−d/τ_b} expm1(−u)² expm1(−v)², u, v = m_iΔt/τ_b, m_jΔt/τ_b,
      d the smallest absolute lag;
    * inside, the GM part uses x − 1 + e^{−x} minus the annihilated x²/2 when every x ≤ 1 (for
      τ_b ≫ τ it is −x³/6 + …, the rate-random-walk limit, instead of a difference of τ_b a² terms).

    ``h``, ``mi``, ``mj`` : (P,) lags and averaging factors (samples).  Returns (P,) [unit²·s²].
    """
    h, mi, mj = (np.asarray(v, dtype=float) for v in (h, mi, mj))
    ab = np.arange(3.0)
    s = (h[:, None, None] + ab[None, None, :] * mj[:, None, None] - ab[None, :, None] * mi[:, None, None]) * dt
    cc = _D2[:, None] * _D2[None, :]
    smin, smax = s.min(axis=(1, 2)), s.max(axis=(1, 2))
    inside = (smin < 0.0) & (smax > 0.0)
    g = np.zeros(h.size)
    a_in = np.abs(s[inside])
    poly = sigma_w**2 * a_in
    if k_rrw:
        poly = poly - k_rrw**2 * a_in**3 / 6.0
    g_in = -0.5 * np.sum(cc * poly, axis=(1, 2))
    if sigma_b > 0.0:
        x = a_in / tau_b
        rem = x.max(axis=(1, 2)) <= 1.0
        core = np.empty_like(x)
        core[rem] = _expm_remainder3(x[rem])
        core[~rem] = x[~rem] + np.expm1(-x[~rem])
        g_in += -0.5 * sigma_b**2 * tau_b**3 * np.sum(cc * core, axis=(1, 2))
        out = ~inside
        u, v = mi[out] * dt / tau_b, mj[out] * dt / tau_b
        # all lags ≥ 0: e^{−hΔt/τ_b} expm1(u)² expm1(−v)² = e^{−s_min/τ_b} expm1(−u)² expm1(−v)²
        # (s_min = hΔt − 2m_iΔt); all ≤ 0: the mirror image with |s_max|; no overflow for any τ_b
        near = np.where(smin[out] >= 0.0, smin[out], -smax[out])
        g[out] = -0.5 * sigma_b**2 * tau_b**3 * np.exp(-near / tau_b) * np.expm1(-u) ** 2 * np.expm1(-v) ** 2
    g[inside] = g_in
    return g


def avar_covariance(
    m: np.ndarray,
    n: int,
    dt: float,
    sigma_w: float,
    sigma_b: float = 0.0,
    tau_b: float = math.inf,
    k_rrw: float = 0.0,
) -> np.ndarray:
    """Covariance matrix of the overlapping AVAR estimates of one record at τ_i = m_i·Δt.

    The estimator is ``allantools.oadev``'s: from the phase x_k = Δt·Σ_{j<k} y_j (k = 0…N, so N+1
    points) with second differences d_k(m) = x_{k+2m} − 2x_{k+m} + x_k,
    Â(m) = Σ_{k<L} d_k(m)² / (2 (mΔt)² L), L = N + 1 − 2m.  For Gaussian noise (Isserlis)

        Cov(Â_i, Â_j) = 2 Σ_k Σ_l g_ij(l − k)² / ((2τ_i²L_i)(2τ_j²L_j)),
        g_ij(h) = Cov(d_k(m_i), d_{k+h}(m_j)) = −½ Σ_a Σ_b c_a c_b D((h + b m_j − a m_i)Δt),

    c = (1, −2, 1), D = :func:`phase_structure_function`.  The double sum is a sum over the lag h
    weighted by the number of index pairs at that lag.  g_ij is piecewise smooth with kinks at
    h = a m_i − b m_j; between kinks the sum is taken exactly over integers on short pieces and by
    Gauss–Legendre quadrature with the trapezoid end correction on long ones (the white part of g²
    is piecewise quadratic, the GM part is split at τ_b multiples around every kink).  Lags beyond
    25 τ_b outside the kinks contribute < e⁻⁵⁰ and are left out.  The result matches the sample
    covariance of simulated records (tests/test_noise.py); the quadrature is accurate to ~0.3 %.

    Neighbouring τ on the default grid (10 per decade) are correlated by 0.9–0.96: they share
    almost all of their data.  This is what a fit that weights the points as independent ignores.

    Parameters
    ----------
    m : (M,) integer averaging factors (τ = mΔt), each ≤ (N−1)/2.
    n : number of rate samples N.  dt : sample interval [s].
    sigma_w, sigma_b, tau_b, k_rrw : the noise model (units as :func:`avar_model`); τ_b = inf is
        treated as 10⁶ record lengths (a random walk over the record).

    Returns
    -------
    (M, M) symmetric positive semi-definite covariance [signal unit⁴].
    """
    m = np.asarray(m, dtype=np.int64).ravel()
    if m.size == 0 or np.any(m < 1) or np.any(2 * m > n):
        raise InputError(f"averaging factors must satisfy 1 ≤ m ≤ N/2 (N = {n})", field="taus")
    if sigma_b > 0.0 and not math.isfinite(tau_b):
        tau_b = 1e6 * n * dt
    params = (sigma_w, sigma_b, tau_b, k_rrw)
    big_l = n + 1 - 2 * m
    tail = 25.0 * tau_b / dt if sigma_b > 0.0 else 0.0
    ab = np.arange(3.0)
    splits = _GM_SPLITS * (tau_b / dt) if sigma_b > 0.0 else np.zeros(0)
    # For every pair i ≤ j (rows), the lags h and weights w with Σ_h f(h) ≈ Σ w·f(h); f = count·g²
    # is then evaluated for all pairs at once.
    pi, pj = np.triu_indices(m.size)
    mi, mj = m[pi].astype(float), m[pj].astype(float)
    li, lj = big_l[pi].astype(float), big_l[pj].astype(float)
    kinks = (mi[:, None, None] * ab[None, :, None] - mj[:, None, None] * ab[None, None, :]).reshape(pi.size, 9)
    lo = np.maximum(-(li - 1.0), np.floor(kinks.min(axis=1) - tail))
    hi = np.minimum(lj - 1.0, np.ceil(kinks.max(axis=1) + tail))
    near = (kinks[:, :, None] + np.concatenate([splits, -splits])[None, None, :]).reshape(pi.size, -1)
    br = np.concatenate([np.stack([lo, hi + 1.0, np.zeros_like(lo), lj - li], 1), kinks, kinks + 1.0, np.rint(near)], 1)
    br = np.sort(np.clip(br, lo[:, None], hi[:, None] + 1.0), axis=1)
    a, b = br[:, :-1], br[:, 1:]  # pieces [a, b), some empty (repeated break points)
    length = b - a
    # short pieces: every integer lag
    offs = np.arange(_SHORT_PIECE, dtype=float)
    take = ((length > 0) & (length <= _SHORT_PIECE))[:, :, None] & (offs[None, None, :] < length[:, :, None])
    h_s = (a[:, :, None] + offs[None, None, :])[take]
    lab_s = np.broadcast_to(np.arange(pi.size)[:, None, None], take.shape)[take]
    # long pieces: Σ_{h=a}^{b−1} f(h) ≈ ∫_a^b f dh + (f(a) − f(b))/2 (Gauss–Legendre + end correction)
    long_ = length > _SHORT_PIECE
    al, bl = a[long_], b[long_]
    lab_l = np.broadcast_to(np.arange(pi.size)[:, None], long_.shape)[long_]
    mid, half = 0.5 * (al + bl), 0.5 * (bl - al)
    h = np.concatenate([h_s, (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel(), al, bl])
    w = np.concatenate(
        [np.ones(h_s.size), (half[:, None] * _GL_W[None, :]).ravel(), np.full(al.size, 0.5), np.full(bl.size, -0.5)]
    )
    lab = np.concatenate([lab_s, np.repeat(lab_l, _GL_X.size), lab_l, lab_l])
    hmi, hmj, hli, hlj = mi[lab], mj[lab], li[lab], lj[lab]
    cnt = np.maximum(0.0, np.minimum(hli, hlj - h) - np.maximum(0.0, -h))
    g = _d2_covariance(h, hmi, hmj, dt, *params)
    total = np.bincount(lab, weights=w * cnt * g * g, minlength=pi.size)
    cov = np.empty((m.size, m.size))
    cov[pi, pj] = cov[pj, pi] = 2.0 * total / ((2.0 * (mi * dt) ** 2 * li) * (2.0 * (mj * dt) ** 2 * lj))
    return cov


def log_avar_covariance(
    tau: np.ndarray,
    n: int,
    rate_hz: float,
    sigma_w: float,
    sigma_b: float = 0.0,
    tau_b: float = math.inf,
    k_rrw: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean offset, covariance and EDF of ln Â(τ_i) under the model (the GLS weighting of the fit).

    Each Â_i is taken as AVAR_i·χ²_ν/ν with ν_i = 2 AVAR_i² / Var(Â_i) from :func:`avar_covariance`
    (the model's exact EDF, which replaces Greenhall's noise-type approximation in the fit).  Then
    E[ln Â_i] = ln AVAR_i + ψ(ν_i/2) − ln(ν_i/2) and sd(ln Â_i) = √ψ′(ν_i/2) exactly, and the
    correlation of ln Â_i, ln Â_j is taken equal to that of Â_i, Â_j (first order).

    Parameters
    ----------
    tau : (M,) averaging times [s], integer multiples of 1/rate_hz.  n : number of samples.
    rate_hz : sample rate [Hz].  sigma_w … k_rrw : the noise model (units as :func:`avar_model`).

    Returns
    -------
    ``(offset (M,), cov (M, M), edf (M,))`` — offset and covariance of ln Â, dimensionless.
    """
    tau = np.asarray(tau, dtype=float)
    dt = 1.0 / float(rate_hz)
    c = avar_covariance(np.rint(tau * rate_hz).astype(np.int64), n, dt, sigma_w, sigma_b, tau_b, k_rrw)
    var = np.diag(c)
    edf = 2.0 * avar_model(tau, sigma_w, sigma_b, tau_b, k_rrw) ** 2 / var
    off, sd = _chi2_log_stats(edf)
    corr = c / np.sqrt(np.outer(var, var))
    return off, corr * np.outer(sd, sd), edf


# ----------------------------------------------------------------------------------------------
# Per-axis identification
# ----------------------------------------------------------------------------------------------
def _chi2_log_stats(edf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean offset and std of log(AVAR_meas/AVAR_true) for AVAR_meas ~ AVAR·χ²_ν/ν."""
    h = 0.5 * np.maximum(edf, 0.5)
    return digamma(h) - np.log(h), np.sqrt(polygamma(1, h))


def _readoff_sigma_w(tau, adev, slope, edf, tol=0.1) -> float:
    """σ_w from the slope −1/2 line read at τ = 1 s (paper, Figure 6)."""
    cand = np.flatnonzero(np.abs(slope + 0.5) < tol)
    if cand.size == 0:
        cand = np.asarray([int(np.nanargmin(np.abs(slope + 0.5)))])
    # first contiguous run of white-noise points (shortest τ: most precise)
    run = [cand[0]]
    for c in cand[1:]:
        if c != run[-1] + 1:
            break
        run.append(c)
    run = np.asarray(run)
    w = edf[run]
    return float(np.exp(np.sum(w * (np.log(adev[run]) + 0.5 * np.log(tau[run]))) / np.sum(w)))


def _readoff_sigma_b(tau, adev, slope, edf, min_edf=5.0) -> tuple[float, float]:
    """σ_b from the slope +1/2 line read at τ = 3 s: through the point whose slope is closest to +1/2.

    Only the first contiguous run of rising points (slope > 0, ν ≥ ``min_edf``) is considered.  Returns
    ``(sigma_b, slope_used)``; (0, nan) when the curve never rises.
    """
    idx = np.flatnonzero((edf >= min_edf) & np.isfinite(slope) & (slope > 0.0))
    if idx.size == 0:
        return 0.0, float("nan")
    # first contiguous rising run (the bias bump), not a noisy rise in the long-τ tail
    stop = np.flatnonzero(np.diff(idx) != 1)
    idx = idx[: stop[0] + 1] if stop.size else idx
    j = idx[int(np.argmin(np.abs(slope[idx] - 0.5)))]
    return float(adev[j] * math.sqrt(3.0 / tau[j])), float(slope[j])


def tau_b_autocorrelation(
    x: np.ndarray, rate_hz: float, block_s: float | None = None, max_lag_fraction: float = 0.25
) -> tuple[float | None, float]:
    """Correlation time of the slowly varying component: lag at which its autocorrelation is 1/e.

    Method (a).  The signal is block-averaged over ``block_s`` seconds (a low-pass that keeps the GM
    bias when block_s ≪ τ_b).  The autocovariance C(k) of the block means is computed (mean removed,
    biased estimator, via FFT).  The white noise of eq 20 only adds to C(0), so the GM variance is
    extrapolated from lags 1 and 2, Ĉ(0) = C(1)²/C(2) (exact for an exponential), and τ_b is the
    lag where C(k)/Ĉ(0) first drops below 1/e (log-linear interpolation).  The block average does not
    change the decay rate of an exponential covariance at lags ≥ 1 block.

    Parameters
    ----------
    x : (N,) rate samples.  rate_hz : sample rate [Hz].
    block_s : block length [s]; default record/2000 (at least one sample).
    max_lag_fraction : largest lag searched, as a fraction of the record.

    Returns
    -------
    ``(tau_b or None, block_s)`` — None when the correlation is not resolvable (no positive decay
    from lag 1 to 2, or no 1/e crossing within the searched lags).
    """
    x = np.asarray(x, dtype=float).ravel()
    n = x.size
    dt = 1.0 / rate_hz
    if block_s is None:
        block_s = max(dt, n * dt / 2000.0)
    L = max(1, int(round(block_s * rate_hz)))
    nb = n // L
    if nb < 8:
        return None, L * dt
    y = x[: nb * L].reshape(nb, L).mean(axis=1)
    y = y - y.mean()
    nfft = 1 << int(math.ceil(math.log2(2 * nb)))
    f = np.fft.rfft(y, nfft)
    c = np.fft.irfft(f * np.conj(f), nfft)[:nb] / nb
    if not (c[1] > 0 and c[2] > 0 and c[1] > c[2]):
        return None, L * dt
    c0 = c[1] ** 2 / c[2]
    rho = c / c0
    kmax = max(3, int(max_lag_fraction * nb))
    below = np.flatnonzero(rho[1:kmax] < math.exp(-1.0))
    if below.size == 0:
        return None, L * dt
    k = int(below[0]) + 1
    if k == 1:
        # crossing within the first block: exponential through ρ(0) = 1 and ρ(1)
        lag = 1.0 / max(-math.log(max(rho[1], 1e-300)), 1e-300)
    else:
        r0, r1 = rho[k - 1], rho[k]
        if r0 > 0 and r1 > 0:
            lag = (k - 1) + (math.log(r0) + 1.0) / (math.log(r0) - math.log(r1))
        else:
            lag = (k - 1) + (r0 - math.exp(-1.0)) / (r0 - r1)
    return float(lag * L * dt), float(L * dt)


def _fit_model(tau, avar_meas, edf, p0, include_rrw, tb_bounds, lower_log):
    """Weighted least squares in log space; params log σ_w, log σ_b, log τ_b (, log K)."""
    off, sd = _chi2_log_stats(edf)
    la = np.log(avar_meas)

    def unpack(p):
        sw, sb, tb = np.exp(p[0]), np.exp(p[1]), np.exp(p[2])
        k = np.exp(p[3]) if include_rrw else 0.0
        return sw, sb, tb, k

    def resid(p):
        sw, sb, tb, k = unpack(p)
        m = avar_model(tau, sw, sb, tb, k)
        return (la - (np.log(m) + off)) / sd

    lo = [lower_log[0], lower_log[1], math.log(tb_bounds[0])] + ([lower_log[2]] if include_rrw else [])
    hi = [lower_log[0] + 60, lower_log[1] + 60, math.log(tb_bounds[1])] + ([lower_log[2] + 60] if include_rrw else [])
    p0 = np.clip(np.asarray(p0, float), np.asarray(lo) + 1e-9, np.asarray(hi) - 1e-9)
    r = least_squares(resid, p0, bounds=(lo, hi), method="trf", x_scale=1.0, max_nfev=2000)
    return r, unpack(r.x)


#: Outer iterations of the GLS fit: the weighting matrix is recomputed from the current estimate.
GLS_ITERATIONS = 2


def _whitener(cov: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of a covariance, with a relative diagonal jitter if it is singular."""
    for eps in (0.0, 1e-10, 1e-8, 1e-6):
        try:
            return np.linalg.cholesky(cov + eps * np.diag(np.diag(cov)))
        except np.linalg.LinAlgError:
            continue
    return np.diag(np.sqrt(np.diag(cov)))  # pragma: no cover - a diagonal weighting is the last resort


def _fit_model_gls(tau, avar_meas, n, rate_hz, start, include_rrw, tb_bounds, lower_log):
    """Generalised least squares in log AVAR with the model's covariance between τ values.

    Minimises r(θ)ᵀ Σ(θ̃)⁻¹ r(θ), r = ln Â − ln AVAR(θ) − offset(θ̃), where offset and Σ are
    :func:`log_avar_covariance` at the previous estimate θ̃ (iteratively reweighted,
    :data:`GLS_ITERATIONS` times, from the WLS solution ``start``; the first pass also tries τ_b
    halved and doubled).  Returns ``(result, (σ_w, σ_b, τ_b, K), log_sd)`` where ``log_sd`` are the
    standard deviations of the fitted log-parameters from the Gauss–Newton information JᵀJ of the
    whitened residuals.
    """
    la = np.log(avar_meas)
    npar = 4 if include_rrw else 3

    def unpack(p):
        return (
            float(np.exp(p[0])),
            float(np.exp(p[1])),
            float(np.exp(p[2])),
            float(np.exp(p[3])) if include_rrw else 0.0,
        )

    lo = np.array([lower_log[0], lower_log[1], math.log(tb_bounds[0])] + ([lower_log[2]] if include_rrw else []))
    hi = np.array(
        [lower_log[0] + 60, lower_log[1] + 60, math.log(tb_bounds[1])] + ([lower_log[2] + 60] if include_rrw else [])
    )
    sw, sb, tb, kr = start
    p = np.log(np.maximum([sw, sb, tb] + ([kr] if include_rrw else []), 1e-300))
    p = np.clip(p, lo + 1e-9, hi - 1e-9)
    r = None
    for it in range(GLS_ITERATIONS):
        off, cov, _ = log_avar_covariance(tau, n, rate_hz, *unpack(p))
        chol = _whitener(cov)

        def resid(q, off=off, chol=chol):
            return solve_triangular(chol, la - np.log(avar_model(tau, *unpack(q))) - off, lower=True)

        starts = [p]
        if it == 0:
            starts += [
                np.clip(p + np.r_[0.0, 0.0, math.log(f), [0.0] * (npar - 3)], lo + 1e-9, hi - 1e-9) for f in (0.5, 2.0)
            ]
        best = None
        for s0 in starts:
            rr = least_squares(resid, s0, bounds=(lo, hi), method="trf", x_scale=1.0, max_nfev=500)
            if best is None or rr.cost < best.cost:
                best = rr
        r, p = best, best.x
    info = r.jac.T @ r.jac
    try:
        log_sd = np.sqrt(np.maximum(np.diag(np.linalg.inv(info)), 0.0))
    except np.linalg.LinAlgError:
        log_sd = np.full(npar, np.inf)
    return r, unpack(p), log_sd


def _sd_or_none(value: float, log_sd: float) -> float | None:
    """Delta-method sd θ·sd(ln θ); None where the parameter is not determined (infinite sd)."""
    return float(value * log_sd) if np.isfinite(log_sd) and log_sd < 1e3 else None


def _white_only_cost(tau, avar_meas, edf) -> float:
    """Cost ½Σr² of the best white-noise-only model (closed form in log space)."""
    off, sd = _chi2_log_stats(edf)
    w = 1.0 / sd**2
    # log AVAR_meas = 2 log σ_w − log τ + off  → weighted mean for 2 log σ_w
    c = np.sum(w * (np.log(avar_meas) + np.log(tau) - off)) / np.sum(w)
    r = (np.log(avar_meas) - (c - np.log(tau) + off)) / sd
    return float(0.5 * np.sum(r**2))


def fit_axis(
    x: np.ndarray,
    rate_hz: float,
    taus: np.ndarray | None = None,
    include_rrw: bool = False,
    return_curve: bool = False,
) -> dict[str, Any]:
    """Identify θ = {σ_w, σ_b, τ_b} (eqs 18–22) of one static IMU axis from its Allan deviation.

    Values returned (units: see module docstring; ``signal`` below is m/s² or rad/s):

    * **recommended** — ``sigma_w``, ``sigma_b``, ``tau_b``: the generalised least-squares fit
      (method b, equal to ``*_fit``).  ``method`` names it.  When the GM bias is not significant
      (``bias_negligible``), ``sigma_b`` is 0.0 and ``tau_b`` is None (no correlation time exists).
    * read-off (the paper's Figure 6 procedure) — ``sigma_w_readoff``: the slope −1/2 line at τ = 1 s;
      ``sigma_b_readoff``: the slope +1/2 line at τ = 3 s through the point whose local slope is
      closest to +1/2 (``sigma_b_readoff_slope`` is that slope: far from 0.5 means the GM bias never
      shows a clean random-walk region and the read-off is biased low); ``bias_instability``:
      min ADEV / 0.664 at ``bias_instability_tau`` [s].
    * ``tau_b_acf`` — method (a), :func:`tau_b_autocorrelation` (block length ``acf_block_s``, chosen
      as a tenth of the fitted τ_b when available, else record/2000).
    * ``sigma_w_wls``, ``sigma_b_wls``, ``tau_b_wls`` (, ``rrw_wls``) — the first stage of method
      (b): the closed-form AVAR of white + GM (+ RRW) fitted to the whole curve by
      ``scipy.optimize.least_squares`` on log AVAR with diagonal weights, each residual standardised
      with the exact mean and std of log(χ²_ν/ν) for the Greenhall ν of its point.  Starting
      values come from a τ_b grid with non-negative linear least squares for σ_w², σ_b².
    * ``sigma_w_fit``, ``sigma_b_fit``, ``tau_b_fit`` (, ``rrw_fit``) — method (b): the GLS fit
      started from the WLS values, with the full covariance of ln Â between τ values under the
      current model (:func:`log_avar_covariance`, recomputed :data:`GLS_ITERATIONS` times).  The
      WLS treats the points as independent, but neighbouring points share most of their data
      (correlation 0.9–0.96 on the default grid), so it counts one fluctuation of the curve's
      long-τ end many times.  ``*_fit_sd`` are the 1-σ uncertainties θ·sd(ln θ) from the
      Gauss–Newton information of the whitened residuals (None if undetermined);
      ``fit_chi2`` is the GLS χ² (≈ χ² with ``fit_n_tau`` − 3 degrees of freedom when the model
      holds), ``wls_chi2`` the diagonal one.
    * ``delta_chi2`` — improvement of the WLS Σr² over the best white-noise-only model; below
      :data:`DELTA_CHI2_MIN` the bias is reported negligible (``bias_negligible``).
      ``gm_max_ratio`` — max over τ of AVAR_GM/AVAR_white of the fit (how far the bias lifts the
      curve above the white-noise line).

    Why the fit is recommended: the read-off lines assume each noise dominates somewhere; with the
    GM bias the +1/2 region is often short or absent (the GM curve turns over near τ ≈ 1.9 τ_b),
    so the +1/2 line under-reads σ_b, and the 1/e-crossing of a short record's autocorrelation is
    noisy and biased by the mean removal.  The fit uses every τ with its own uncertainty and the
    correlation between them.

    Parameters
    ----------
    x : (N,) static rate samples (m/s² or rad/s).  rate_hz : sample rate [Hz].
    taus : (M,) averaging times [s]; default :func:`default_taus`.
    include_rrw : also fit a rate random walk K (AVAR K²τ/3) → ``rrw_fit``.
    return_curve : add ``"curve"``: {tau, adev, adev_lo, adev_hi, edf} lists and ``adev_model``.

    Returns
    -------
    dict of floats (None where undefined), JSON-serialisable.

    Raises
    ------
    InputError
        if the record is too short for τ = 3 s (the σ_b read-off time) on at least a few points.
    """
    x = np.asarray(x, dtype=float).ravel()
    n = x.size
    dt = 1.0 / float(rate_hz)
    if not np.all(np.isfinite(x)):
        raise InputError("signal contains non-finite values", field="signal")
    duration = n * dt
    if duration < 4 * 3.0 or n < 64:
        raise InputError(
            f"recording too short ({duration:.3g} s, {n} samples): the Allan analysis reads σ_b at "
            "τ = 3 s and needs τ up to at least 3 s on a quarter of the record; record at least 12 s "
            "(the paper uses > 3 h of static data)",
            field="duration",
        )
    ad = allan_deviation(x, rate_hz, taus)
    tau, adev, edf = ad["tau"], ad["adev"], ad["edf"]
    if tau.size < 4:
        raise InputError(f"only {tau.size} Allan τ values; record longer static data", field="duration")
    slope = local_slope(tau, adev)
    sigma_w_ro = _readoff_sigma_w(tau, adev, slope, edf)
    sigma_b_ro, slope_b = _readoff_sigma_b(tau, adev, slope, edf)
    i_min = int(np.argmin(adev))
    b_inst = float(adev[i_min] / FLICKER_FACTOR)

    avar = adev**2
    tb_bounds = (max(2.0 * dt, tau[0] / 10.0), 100.0 * duration)
    scale = sigma_w_ro if sigma_w_ro > 0 else float(adev[0] * math.sqrt(tau[0]))
    lower_log = (math.log(scale) - 30.0, math.log(scale) - 30.0, math.log(scale) - 30.0)

    def fit_once(edf_):
        off, sd = _chi2_log_stats(edf_)
        wts = 1.0 / (sd * avar)  # relative weights in linear AVAR space for the NNLS start
        best = None
        for tb in np.logspace(math.log10(tb_bounds[0] * 5), math.log10(min(tb_bounds[1], 20 * duration)), 14):
            cols = [avar_white(tau, 1.0), avar_gauss_markov(tau, 1.0, tb)]
            if include_rrw:
                cols.append(avar_rrw(tau, 1.0))
            A = np.column_stack(cols) * wts[:, None]
            coef, _ = nnls(A, avar * wts / np.exp(off))
            sw = math.sqrt(max(coef[0], 1e-300)) if coef[0] > 0 else scale
            sb = math.sqrt(coef[1]) if coef[1] > 0 else scale * 1e-6
            p0 = [math.log(sw), math.log(sb), math.log(tb)]
            if include_rrw:
                p0.append(math.log(math.sqrt(coef[2])) if coef[2] > 0 else math.log(scale * 1e-6))
            r, vals = _fit_model(tau, avar, edf_, p0, include_rrw, tb_bounds, lower_log)
            if best is None or r.cost < best[0].cost:
                best = (r, vals)
        return best

    r, (sw, sb, tb, kr) = fit_once(edf)
    # refine the EDF with the noise type implied by the fitted (smooth) model, then refit
    alpha = _alpha_from_slope(local_slope(tau, np.sqrt(avar_model(tau, sw, sb, tb, kr))))
    edf = _edf(alpha, tau, n, rate_hz)
    lo = np.empty_like(adev)
    hi = np.empty_like(adev)
    for i in range(adev.size):
        lo[i], hi[i] = allantools.confidence_interval(adev[i], edf[i], ci=0.6826894921370859)
    r_wls, wls = fit_once(edf)
    # the significance test stays on the WLS cost, whose threshold is calibrated (DELTA_CHI2_MIN)
    dchi2 = 2.0 * (_white_only_cost(tau, avar, edf) - float(r_wls.cost))
    negligible = dchi2 < DELTA_CHI2_MIN
    # GLS refinement: the full covariance of the curve's points, started from the WLS solution
    r, (sw, sb, tb, kr), log_sd = _fit_model_gls(tau, avar, n, rate_hz, wls, include_rrw, tb_bounds, lower_log)

    m_tot = avar_model(tau, sw, sb, tb, kr)
    gm_ratio = float(np.max(avar_gauss_markov(tau, sb, tb) / avar_white(tau, sw)))

    tau_b_fit = None if negligible else float(tb)
    block = (tau_b_fit / 10.0) if tau_b_fit is not None else None
    if block is not None:
        block = min(max(block, dt), duration / 200.0)
    tau_b_acf, block_used = tau_b_autocorrelation(x, rate_hz, block)

    out: dict[str, Any] = {
        "sigma_w": float(sw),
        "sigma_b": 0.0 if negligible else float(sb),
        "tau_b": tau_b_fit,
        "bias_instability": b_inst,
        "bias_instability_tau": float(tau[i_min]),
        "method": "gls-fit",
        "bias_negligible": bool(negligible),
        "sigma_w_fit": float(sw),
        "sigma_b_fit": float(sb),
        "tau_b_fit": float(tb),
        "sigma_w_fit_sd": _sd_or_none(sw, log_sd[0]),
        "sigma_b_fit_sd": _sd_or_none(sb, log_sd[1]),
        "tau_b_fit_sd": _sd_or_none(tb, log_sd[2]),
        "sigma_w_wls": float(wls[0]),
        "sigma_b_wls": float(wls[1]),
        "tau_b_wls": float(wls[2]),
        "sigma_w_readoff": sigma_w_ro,
        "sigma_b_readoff": sigma_b_ro,
        "sigma_b_readoff_slope": None if not np.isfinite(slope_b) else slope_b,
        "tau_b_acf": tau_b_acf,
        "acf_block_s": block_used,
        "delta_chi2": float(dchi2),
        "gm_max_ratio": gm_ratio,
        "fit_chi2": float(2.0 * r.cost),
        "wls_chi2": float(2.0 * r_wls.cost),
        "fit_n_tau": int(tau.size),
        "fit_success": bool(r.success),
    }
    if include_rrw:
        out["rrw_fit"] = float(kr)
        out["rrw_wls"] = float(wls[3])
    if return_curve:
        out["curve"] = {
            "tau": tau.tolist(),
            "adev": adev.tolist(),
            "adev_lo": lo.tolist(),
            "adev_hi": hi.tolist(),
            "edf": edf.tolist(),
            "adev_model": np.sqrt(m_tot).tolist(),
        }
    return out


def identify_imu(
    accel: np.ndarray,
    gyro: np.ndarray,
    rate_hz: float,
    include_rrw: bool = False,
    return_curves: bool = False,
) -> dict[str, Any]:
    """Identify the mechanism error model of all six axes from a static recording (Section 4.2).

    Parameters
    ----------
    accel : (N, 3) specific force [m/s²].  gyro : (N, 3) angular rate [rad/s].
    rate_hz : sample rate [Hz].
    include_rrw, return_curves : passed to :func:`fit_axis` (curves are needed by
        :func:`jaxnav.plots.allan.plot_allan`).

    Returns
    -------
    ``{"accel": {"x": {...}, "y": {...}, "z": {...}}, "gyro": {...}, "units": {...}, "meta": {...}}``
    where each axis dict is :func:`fit_axis`'s result (``sigma_w``, ``sigma_b``, ``tau_b``,
    ``bias_instability``, …) and ``units`` maps sensor → key → unit string.
    """
    accel = np.asarray(accel, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    for name, a in (("accel", accel), ("gyro", gyro)):
        if a.ndim != 2 or a.shape[1] != 3:
            raise InputError(f"{name} must have shape (N, 3), got {a.shape}", field=name)
    if accel.shape[0] != gyro.shape[0]:
        raise InputError(f"accel and gyro lengths differ ({accel.shape[0]} vs {gyro.shape[0]})", field="gyro")
    res: dict[str, Any] = {}
    for name, a in (("accel", accel), ("gyro", gyro)):
        res[name] = {
            ax: fit_axis(a[:, i], rate_hz, include_rrw=include_rrw, return_curve=return_curves)
            for i, ax in enumerate(AXES)
        }
    res["units"] = {s: dict(u) for s, u in UNITS.items()}
    res["meta"] = {
        "rate_hz": float(rate_hz),
        "n_samples": int(accel.shape[0]),
        "duration_s": float(accel.shape[0] / rate_hz),
        "recommended": "gls-fit: generalised least-squares fit of white + Gauss-Markov AVAR with the covariance "
        "between tau values (tau_b null: bias negligible)",
        "ci": "Greenhall EDF (allantools.edf_greenhall, overlapping ADEV) + chi-square interval, 68.3 %",
    }
    return res


# ----------------------------------------------------------------------------------------------
# ImuNoise conversion and the noise JSON file
# ----------------------------------------------------------------------------------------------
def _validate(result: Any, path: str | None = None) -> None:
    """Raise InputError naming the first missing or invalid key of a noise dict."""
    if not isinstance(result, dict):
        raise InputError("noise file must contain a JSON object with keys 'accel' and 'gyro'", path)
    for s in SENSORS:
        if s not in result:
            raise InputError(f"missing key '{s}'", path, s)
        if not isinstance(result[s], dict):
            raise InputError(f"'{s}' must be an object with keys x, y, z", path, s)
        for ax in AXES:
            if ax not in result[s]:
                raise InputError(f"missing key '{s}.{ax}'", path, f"{s}.{ax}")
            d = result[s][ax]
            if not isinstance(d, dict):
                raise InputError(f"'{s}.{ax}' must be an object", path, f"{s}.{ax}")
            for k in PARAM_KEYS:
                key = f"{s}.{ax}.{k}"
                if k not in d:
                    raise InputError(f"missing key '{key}'", path, key)
                v = d[k]
                if v is None and k == "tau_b":
                    continue
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    raise InputError(f"'{key}' must be a finite non-negative number, got {v!r}", path, key)
                if k == "tau_b" and v <= 0:
                    raise InputError(f"'{key}' must be > 0 (or null when sigma_b = 0), got {v!r}", path, key)
            if d["tau_b"] is None and d["sigma_b"] != 0:
                raise InputError(
                    f"'{s}.{ax}.tau_b' is null but sigma_b = {d['sigma_b']!r}; give a correlation time",
                    path,
                    f"{s}.{ax}.tau_b",
                )


def to_imu_noise(result: dict[str, Any], tau_b_default: float = math.inf) -> ImuNoise:
    """Convert an :func:`identify_imu` result (or a loaded noise file) to :class:`ImuNoise`.

    Parameters
    ----------
    result : dict with ``result[sensor][axis]["sigma_w" | "sigma_b" | "tau_b"]``.
    tau_b_default : τ_b [s] used where ``tau_b`` is None (only allowed with σ_b = 0, where τ_b has
        no effect on the bias noise; ``inf`` = random walk with zero driving noise).

    Returns
    -------
    ImuNoise with (3,) float fields in x, y, z order.
    """
    import jax.numpy as jnp

    _validate(result)

    def col(s, k):
        vals = []
        for ax in AXES:
            v = result[s][ax][k]
            vals.append(tau_b_default if v is None else float(v))
        return jnp.asarray(vals, dtype=float)

    return ImuNoise(
        sigma_w_acc=col("accel", "sigma_w"),
        sigma_b_acc=col("accel", "sigma_b"),
        tau_b_acc=col("accel", "tau_b"),
        sigma_w_gyr=col("gyro", "sigma_w"),
        sigma_b_gyr=col("gyro", "sigma_b"),
        tau_b_gyr=col("gyro", "tau_b"),
    )


def strip_curves(result: dict[str, Any]) -> dict[str, Any]:
    """Copy of an :func:`identify_imu` result without the per-axis ``"curve"`` entries."""
    out = {}
    for k, v in result.items():
        if k in SENSORS and isinstance(v, dict):
            out[k] = {ax: {kk: vv for kk, vv in d.items() if kk != "curve"} for ax, d in v.items()}
        else:
            out[k] = v
    return out


def save_noise_json(result: dict[str, Any], path: str | Path) -> None:
    """Write a noise file (the :func:`identify_imu` shape, curves dropped, strict JSON)."""
    _validate(result, str(path))
    data = strip_curves(result)
    data.setdefault("units", {s: dict(u) for s, u in UNITS.items()})
    Path(path).write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


def load_noise_json(path: str | Path, tau_b_default: float = math.inf) -> ImuNoise:
    """Read and validate a noise file; returns :class:`ImuNoise` (see :func:`to_imu_noise`).

    The file must hold ``{"accel": {"x"|"y"|"z": {"sigma_w", "sigma_b", "tau_b"}}, "gyro": {...}}``
    in the units of :data:`UNITS` (extra keys are ignored).  Raises InputError naming the file and
    the missing/invalid key, e.g. ``[gyro.z.tau_b]``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("noise file not found; write one with `jaxnav allan IMU.csv --json > FILE`", path)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", path) from None
    _validate(data, str(path))
    return to_imu_noise(data, tau_b_default)
