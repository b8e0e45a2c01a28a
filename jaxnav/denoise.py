"""SURE-Shrink wavelet denoising of IMU data (Li et al., Sensors 2023, Section 2.2, eqs 7–14).

The method (Section 2.2 and Figure 2 of the paper) is, per signal (one IMU axis):

1. ``levels``-level discrete wavelet decomposition (Mallat filter bank, Figure 1);
2. noise level σ_n from the median absolute deviation of the finest detail level (eq 14);
3. one SURE-Shrink threshold per detail sub-band: the hybrid rule of eqs 9–12 choosing between
   the universal threshold (eq 12) and the SURE-minimising threshold (eq 13);
4. soft thresholding (eq 8) of the detail coefficients; the approximation is left untouched;
5. inverse transform, trimmed to the input length.

Two routes compute it:

* :func:`denoise_signal` — pure JAX, periodized DWT (:func:`wavedec`, :func:`waverec`), jittable
  and vmappable; this is what :func:`denoise_imu` and :func:`denoise_file` use.
* :func:`denoise_signal_pywt` — the PyWavelets reference (``pywt.wavedec`` / ``pywt.waverec``,
  any extension mode).  With ``mode="periodization"`` it equals :func:`denoise_signal` to
  rounding (≈1e-15 in float64; the tests ask for 1e-10).

Deviations from the paper as printed
------------------------------------
* **Eq 13** prints the SURE risk with ``max{Y_i, T²}``; that is a typo.  Stein's unbiased risk
  estimate for soft thresholding (Donoho & Johnstone 1995) is
  ``SURE(T) = N·σ² − 2σ²·#{|Y_i| ≤ T} + Σ_i min(Y_i², T²)``;
  see :func:`sure_threshold`.
* **Eq 9** prints the hybrid with its branches swapped (T_sure when S_N² ≤ η_N/√N).  Donoho &
  Johnstone's SureShrink uses the *universal* threshold when the sub-band is sparse
  (S_N² ≤ η_N/√N: SURE is unreliable there) and the SURE threshold, capped at the universal one,
  otherwise.  ``rule="dj"`` (default) is the published SureShrink, ``rule="paper"`` eq 9 as
  printed; see :func:`sure_shrink_threshold`.

Default wavelet: ``db4``
------------------------
The paper names no wavelet.  ``db4`` (Daubechies, 4 vanishing moments, 8 taps) is the default:

* 4 vanishing moments make the detail coefficients of locally cubic motion (smooth specific force
  and angular rate) vanish, so the thresholds act on noise rather than on manoeuvres;
* its support is short (7 samples; 22 at level 2), so a step in the motion or a shock only
  smears over ~0.1 s at 200 Hz, and two levels are valid from 28 samples on
  (``pywt.dwt_max_level``), which keeps short flights and windows usable;
* it is the most common choice in the MEMS-IMU wavelet denoising literature, which keeps results
  comparable.  Longer, more symmetric filters (``sym8``, as in Donoho & Johnstone's simulations)
  are available through ``wavelet=``.

Frequency bands: with sampling rate f_s, detail level j covers roughly [f_s/2^{j+1}, f_s/2^j],
so the paper's two levels threshold the band above f_s/8 and keep the approximation below it
untouched.

Every function is NaN-safe: a zero noise level (a constant or noise-free signal) gives zero
thresholds and returns the input (to rounding), never NaN.
"""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pywt
from jax import Array

from jaxnav.errors import InputError

#: MAD → standard deviation of a Gaussian (eq 14): Φ⁻¹(3/4) ≈ 0.6745.
MAD_TO_SIGMA = 0.6745

RULES = ("dj", "paper")
BASELINES = ("visu", "bayes", "universal_hard")


# --------------------------------------------------------------------------------------------
# Thresholding functions (eqs 7, 8) and noise level (eq 14)
# --------------------------------------------------------------------------------------------


def _enable_x64():
    """Context manager turning float64 on: ``jax.enable_x64(True)`` where jax has it, else the older
    ``jax.experimental.enable_x64()`` (jax 0.4.x; the package supports jax ≥ 0.4.30)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64

    return enable_x64()


def hard_threshold(x: Array, T: Array) -> Array:
    """Hard thresholding, eq 7: 0 where ``|x|`` ≤ T, x elsewhere.

    Parameters
    ----------
    x : (...,) coefficients.
    T : threshold ≥ 0, broadcastable against ``x`` (same units as ``x``).
    """
    x = jnp.asarray(x)
    return jnp.where(jnp.abs(x) > T, x, jnp.zeros_like(x))


def soft_threshold(x: Array, T: Array) -> Array:
    """Soft thresholding, eq 8: 0 where ``|x|`` ≤ T, sgn(x)(``|x|`` − T) elsewhere.

    Parameters
    ----------
    x : (...,) coefficients.
    T : threshold ≥ 0, broadcastable against ``x`` (same units as ``x``).
    """
    x = jnp.asarray(x)
    return jnp.sign(x) * jnp.maximum(jnp.abs(x) - T, 0.0)


@jax.jit
def mad_sigma(d_finest: Array) -> Array:
    """Noise standard deviation from the finest detail level, eq 14.

    σ_n = median(``|d − median(d)|``) / 0.6745, along the last axis.

    Parameters
    ----------
    d_finest : (..., N) detail coefficients of the finest level (level 1).

    Returns
    -------
    (...,) σ_n, in the units of the coefficients (= the signal's units for an orthogonal
    wavelet).  0 for a constant / noise-free signal.
    """
    d = jnp.asarray(d_finest)
    med = jnp.median(d, axis=-1, keepdims=True)
    return jnp.median(jnp.abs(d - med), axis=-1) / MAD_TO_SIGMA


def universal_threshold(sigma: Array, n: int) -> Array:
    """Universal (VisuShrink) threshold, eq 12: σ·√(2 ln n).

    Parameters
    ----------
    sigma : noise standard deviation σ_n (≥ 0).
    n : number of coefficients the threshold is for (a sub-band length in eq 12; the signal
        length for classical VisuShrink).
    """
    return jnp.asarray(sigma) * math.sqrt(2.0 * math.log(max(int(n), 1)))


# --------------------------------------------------------------------------------------------
# SURE threshold (eq 13) and the SURE-Shrink hybrid (eqs 9–12)
# --------------------------------------------------------------------------------------------
def _safe_sigma(sigma: Array) -> tuple[Array, Array]:
    """(σ with non-positive entries replaced by 1, mask of σ > 0): guards every y/σ."""
    sigma = jnp.asarray(sigma)
    ok = sigma > 0
    return jnp.where(ok, sigma, jnp.ones_like(sigma)), ok


def _sure_threshold_1d(y: Array, sigma: Array) -> Array:
    n = y.shape[-1]
    s, ok = _safe_sigma(sigma)
    a = jnp.sort(jnp.abs(y))  # candidates |Y_i| ascending, original scale
    x2 = (a / s) ** 2  # normalized x_i² (x = Y/σ); division by σ > 0 keeps the order
    k = jnp.arange(1, n + 1, dtype=a.dtype)
    # SURE₁ at t = |x|_(k), counting the first k sorted entries as "≤ t".  With ties this
    # over-estimates the risk by 2·(#ties after k) except at the last member of a tie group,
    # where it is exact, so the minimum over k equals the exact minimum over the candidates.
    risk = (n - 2.0 * k) + jnp.cumsum(x2) + (n - k) * x2
    risk = jnp.concatenate([jnp.full((1,), float(n), dtype=a.dtype), risk])  # t = 0: risk N
    cand = jnp.concatenate([jnp.zeros((1,), dtype=a.dtype), a])
    # First minimiser → the smallest optimal threshold.  The candidate is returned exactly as
    # |Y_i| (not σ·(|Y_i|/σ), which can round below |Y_i| and drop it from #{|Y| ≤ T}).
    t = cand[jnp.argmin(risk)]
    return jnp.where(ok, t, jnp.zeros_like(t))


@jax.jit
def sure_threshold(y: Array, sigma: Array) -> Array:
    """SURE-minimising soft threshold of one sub-band, eq 13 (corrected).

    Eq 13 as printed, ``Σ max{Y_i, T²}``, is a typo.  The risk minimised is Stein's unbiased risk
    estimate for soft thresholding (Donoho & Johnstone 1995), in the original scale::

        SURE(T) = N·σ² − 2σ²·#{i : |Y_i| ≤ T} + Σ_i min(Y_i², T²),

    equivalently σ²·SURE₁(T/σ) on the normalized coefficients x = Y/σ.  SURE(T) increases between
    consecutive ``|Y_i|`` and is constant beyond ``max|Y_i|``, so its minimum over T ≥ 0 is attained on
    the candidates {0} ∪ {``|Y_i|``}; after one sort all candidates' risks follow from a cumulative
    sum, O(N log N).  Ties are exact (see the comment in the code); where several candidates
    share the minimum the smallest is returned.

    Parameters
    ----------
    y : (..., N) detail coefficients of one sub-band (last axis), signal units.
    sigma : (...,) or scalar noise standard deviation σ_n (eq 14).

    Returns
    -------
    (...,) threshold T_sure ≥ 0 in the units of ``y``; 0 where σ ≤ 0.

    Jittable and vmappable (batch dimensions are vectorized).
    """
    y = jnp.asarray(y)
    if not jnp.issubdtype(y.dtype, jnp.floating):
        y = y.astype(float)
    sigma = jnp.asarray(sigma, dtype=y.dtype)
    return jnp.vectorize(_sure_threshold_1d, signature="(n),()->()")(y, sigma)


def sure_risk(y: Array, sigma: Array, T: Array) -> Array:
    """Stein's unbiased risk estimate of soft thresholding at T (see :func:`sure_threshold`).

    Parameters
    ----------
    y : (N,) sub-band coefficients; sigma : σ_n; T : (...,) thresholds.  Returns (...,) risks in
    squared signal units (direct O(N) evaluation per threshold; for checks and plots).
    """
    y = jnp.asarray(y)
    T = jnp.asarray(T, dtype=y.dtype)[..., None]
    s2 = jnp.asarray(sigma, dtype=y.dtype) ** 2
    n = y.shape[-1]
    return n * s2 - 2.0 * s2 * jnp.sum(jnp.abs(y) <= T, axis=-1) + jnp.sum(jnp.minimum(y * y, T * T), axis=-1)


def _sparse_1d(y: Array, sigma: Array) -> Array:
    n = y.shape[-1]
    s, _ = _safe_sigma(sigma)
    x = y / s
    s2 = jnp.sum(x * x - 1.0) / n  # eq 11 on normalized coefficients
    eta = math.log2(n) ** 1.5 if n > 1 else 0.0  # eq 10
    return s2 <= eta / math.sqrt(n)


@jax.jit
def sure_shrink_is_sparse(y: Array, sigma: Array) -> Array:
    """The sparsity test of eqs 9–11: S_N² ≤ η_N/√N.

    With x = Y/σ, S_N² = Σ(x_t² − 1)/N (eq 11) and η_N = log2(N)^{3/2} (eq 10).  True means the
    sub-band's energy is indistinguishable from noise (few or no significant coefficients).

    Parameters
    ----------
    y : (..., N) sub-band; sigma : (...,) or scalar σ_n.  Returns (...,) bool.
    """
    y = jnp.asarray(y)
    if not jnp.issubdtype(y.dtype, jnp.floating):
        y = y.astype(float)
    sigma = jnp.asarray(sigma, dtype=y.dtype)
    return jnp.vectorize(_sparse_1d, signature="(n),()->()")(y, sigma)


@partial(jax.jit, static_argnames=("rule",))
def sure_shrink_threshold(y: Array, sigma: Array, rule: str = "dj") -> Array:
    """SURE-Shrink (hybrid) threshold of one sub-band, eqs 9–13.

    With x = Y/σ, S_N² = Σ(x_t² − 1)/N (eq 11), η_N = log2(N)^{3/2} (eq 10) and
    T_univ = σ√(2 ln N) (eq 12), N the sub-band length:

    * ``rule="dj"`` (default; Donoho & Johnstone 1995, "Adapting to unknown smoothness via
      wavelet shrinkage", JASA 90:1200): T = T_univ if S_N² ≤ η_N/√N (sparse sub-band: SURE is
      noisy when few coefficients are significant, so the fixed threshold is used), else
      T = min(T_sure, T_univ) — the form of the authors' WaveLab ``HybridThresh`` (and MATLAB's
      ``heursure``).
    * ``rule="paper"``: eq 9 exactly as printed, T = T_sure if S_N² ≤ η_N/√N, else T_univ.  The
      branches are swapped with respect to SureShrink (it would apply the SURE threshold exactly
      where Donoho & Johnstone show it fails); kept only to reproduce the paper literally.

    Parameters
    ----------
    y : (..., N) detail coefficients of one sub-band, signal units.
    sigma : (...,) or scalar noise level σ_n (eq 14).
    rule : ``"dj"`` or ``"paper"`` (static).

    Returns
    -------
    (...,) threshold ≥ 0 in the units of ``y``; 0 where σ ≤ 0.
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    y = jnp.asarray(y)
    if not jnp.issubdtype(y.dtype, jnp.floating):
        y = y.astype(float)
    sigma = jnp.asarray(sigma, dtype=y.dtype)
    _, ok = _safe_sigma(sigma)
    t_univ = jnp.where(ok, universal_threshold(sigma, y.shape[-1]), 0.0)
    t_sure = sure_threshold(y, sigma)
    sparse = sure_shrink_is_sparse(y, sigma)
    if rule == "dj":
        return jnp.where(sparse, t_univ, jnp.minimum(t_sure, t_univ))
    return jnp.where(sparse, t_sure, t_univ)


@jax.jit
def bayes_threshold(y: Array, sigma: Array) -> Array:
    """BayesShrink threshold (Chang, Yu & Vetterli 2000) of one sub-band: T = σ_n²/σ_x.

    σ_x = √max(mean(Y²) − σ_n², 0) is the signal standard deviation in the sub-band.  Where
    σ_x = 0 (the sub-band is all noise) T = max|Y| (every coefficient is killed); where σ_n = 0,
    T = 0.

    Parameters
    ----------
    y : (..., N) sub-band; sigma : (...,) or scalar σ_n.  Returns (...,) thresholds.
    """
    y = jnp.asarray(y)
    sigma = jnp.asarray(sigma, dtype=y.dtype)
    var_x = jnp.maximum(jnp.mean(y * y, axis=-1) - sigma**2, 0.0)
    sx = jnp.sqrt(var_x)
    has_x = sx > 0
    t = jnp.where(has_x, sigma**2 / jnp.where(has_x, sx, 1.0), jnp.max(jnp.abs(y), axis=-1))
    return jnp.where(sigma > 0, t, 0.0)


# --------------------------------------------------------------------------------------------
# Pure-JAX periodized DWT / IDWT (matches pywt mode="periodization")
# --------------------------------------------------------------------------------------------
class _Filters(NamedTuple):
    dec_lo: np.ndarray
    dec_hi: np.ndarray
    rec_lo: np.ndarray
    rec_hi: np.ndarray


def _filters(wavelet: str) -> _Filters:
    """Filter bank of a discrete PyWavelets wavelet, as NumPy constants (trace time)."""
    w = _wavelet(wavelet)
    f = _Filters(*(np.asarray(v, dtype=np.float64) for v in (w.dec_lo, w.dec_hi, w.rec_lo, w.rec_hi)))
    if len(f.dec_lo) % 2:
        raise ValueError(f"wavelet {wavelet!r}: odd filter length {len(f.dec_lo)} is not supported")
    return f


def _wavelet(wavelet: str) -> pywt.Wavelet:
    if wavelet not in pywt.wavelist(kind="discrete"):
        raise InputError(
            f"unknown discrete wavelet {wavelet!r}; choose one of pywt.wavelist(kind='discrete'), e.g. db4, sym8, coif3",
            field="wavelet",
        )
    return pywt.Wavelet(wavelet)


def max_levels(n: int, wavelet: str) -> int:
    """Deepest decomposition level for ``n`` samples: ``pywt.dwt_max_level(n, filter_len)``."""
    return int(pywt.dwt_max_level(int(n), _wavelet(wavelet).dec_len))


def check_levels(n: int, wavelet: str, levels: int) -> None:
    """Raise :class:`InputError` unless 1 ≤ ``levels`` ≤ ``pywt.dwt_max_level(n, filter_len)``."""
    flen = _wavelet(wavelet).dec_len
    if int(levels) != levels or levels < 1:
        raise InputError(f"levels must be an integer ≥ 1, got {levels!r}", field="levels")
    lmax = pywt.dwt_max_level(int(n), flen)
    if levels > lmax:
        need = (flen - 1) * 2 ** int(levels)
        raise InputError(
            f"{levels} level(s) of {wavelet} (filter length {flen}) need at least {need} samples, the signal "
            f"has {n} (at most {lmax} level(s) possible); lower --levels or use a shorter wavelet",
            field="levels",
        )


def _as_float(x) -> Array:
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(float)


def _wrap_pad(x: Array, left: int, right: int) -> Array:
    """Periodic extension of the last axis: result[i] = x[(i − left) mod N], length N+left+right."""
    pad = [(0, 0)] * (x.ndim - 1) + [(left, right)]
    return jnp.pad(x, pad, mode="wrap")


def _correlate(x: Array, kernels: np.ndarray, stride: int) -> Array:
    """out[..., o, k] = Σ_c Σ_m kernels[o, c, m]·x[..., c, stride·k + m] ("valid"), one XLA conv.

    x : (..., C, L); kernels : (O, C, F) NumPy constants.  Returns (..., O, (L − F)//stride + 1).
    """
    batch = x.shape[:-2]
    lhs = x.reshape((-1,) + x.shape[-2:])
    rhs = jnp.asarray(kernels, dtype=x.dtype)
    out = jax.lax.conv_general_dilated(
        lhs, rhs, window_strides=(stride,), padding="VALID", precision=jax.lax.Precision.HIGHEST
    )
    return out.reshape(batch + out.shape[-2:])


def dwt(x: Array, wavelet: str = "db4") -> tuple[Array, Array]:
    """One level of the periodized DWT along the last axis (= ``pywt.dwt(..., "periodization")``).

    An odd-length input is first extended by repeating its last sample, as PyWavelets does.
    With filter length F, c[k] = Σ_j h[j]·x[(2k + F/2 − j) mod N]: a stride-2 correlation of the
    periodic extension with the reversed filter (one XLA convolution for both filters).

    Parameters
    ----------
    x : (..., N) signal.  wavelet : a PyWavelets discrete wavelet name (static).

    Returns
    -------
    (cA, cD), each (..., ⌈N/2⌉).
    """
    x = _as_float(x)
    f = _filters(wavelet)
    if x.shape[-1] % 2:
        x = jnp.concatenate([x, x[..., -1:]], axis=-1)
    flen = len(f.dec_lo)
    xp = _wrap_pad(x, flen // 2 - 1, flen // 2 - 1)  # xp[i] = x[(i − F/2 + 1) mod N]
    kernels = np.stack([f.dec_lo[::-1], f.dec_hi[::-1]])[:, None, :]  # (2, 1, F)
    out = _correlate(xp[..., None, :], kernels, 2)
    return out[..., 0, :], out[..., 1, :]


def idwt(ca: Array, cd: Array, wavelet: str = "db4") -> Array:
    """Inverse of :func:`dwt` (= ``pywt.idwt(..., "periodization")``), length 2·M.

    Transposed index pattern of :func:`dwt` with the reconstruction filters g:
    x[n] = Σ_{k,j : 2k + F/2 − j ≡ n (mod 2M)} (cA[k]·g_lo[F−1−j] + cD[k]·g_hi[F−1−j]),
    i.e. the periodic convolution of the zero-upsampled coefficients with g (one XLA conv).

    Parameters
    ----------
    ca, cd : (..., M) approximation and detail coefficients.  Returns (..., 2M).
    """
    ca = _as_float(ca)
    cd = jnp.asarray(cd, dtype=ca.dtype)
    f = _filters(wavelet)
    flen = len(f.rec_lo)
    m = ca.shape[-1]
    c = jnp.stack([ca, cd], axis=-2)  # (..., 2, M)
    u = jnp.stack([c, jnp.zeros_like(c)], axis=-1).reshape(c.shape[:-1] + (2 * m,))  # u[2k] = c[k]
    up = _wrap_pad(u, flen // 2, flen // 2 - 1)  # up[i] = u[(i − F/2) mod 2M]
    kernels = np.stack([f.rec_lo[::-1], f.rec_hi[::-1]])[None, :, :]  # (1, 2, F)
    return _correlate(up, kernels, 1)[..., 0, :]


def wavedec(x: Array, wavelet: str = "db4", levels: int = 2) -> list[Array]:
    """Multilevel periodized DWT along the last axis (= ``pywt.wavedec(..., mode="periodization")``).

    Returns ``[cA_L, cD_L, ..., cD_1]`` (PyWavelets order: coarsest first, finest detail last).
    """
    a = _as_float(x)
    details = []
    for _ in range(int(levels)):
        a, d = dwt(a, wavelet)
        details.append(d)
    return [a] + details[::-1]


def waverec(coeffs: list[Array], wavelet: str = "db4") -> Array:
    """Inverse of :func:`wavedec` (= ``pywt.waverec(..., mode="periodization")``).

    At each level an approximation one longer than the detail (odd intermediate lengths) is
    trimmed, as PyWavelets does.  The result may be one sample longer than the original signal.
    """
    a = coeffs[0]
    for d in coeffs[1:]:
        if a.shape[-1] == d.shape[-1] + 1:
            a = a[..., : d.shape[-1]]
        a = idwt(a, d, wavelet)
    return a


# --------------------------------------------------------------------------------------------
# Denoising
# --------------------------------------------------------------------------------------------
class DenoiseInfo(NamedTuple):
    """Result of :func:`denoise_signal_info` (batch shape ``...`` of the input).

    clean : (..., N) denoised signal.

    sigma : (...,) σ_n of eq 14.

    thresholds : (..., L) threshold per detail level, index 0 = level 1 (finest).

    universal : (..., L) bool, True where the sparsity test chose the universal branch
        (rule "dj") — for rule "paper" True where eq 9 chose T_univ.
    """

    clean: Array
    sigma: Array
    thresholds: Array
    universal: Array


def _denoise_1d(x: Array, wavelet: str, levels: int, rule: str) -> DenoiseInfo:
    n = x.shape[-1]
    check_levels(n, wavelet, levels)
    coeffs = wavedec(x, wavelet, levels)
    sigma = mad_sigma(coeffs[-1])
    details = coeffs[1:][::-1]  # finest first
    thr = jnp.stack([sure_shrink_threshold(d, sigma, rule) for d in details])
    sparse = jnp.stack([sure_shrink_is_sparse(d, sigma) for d in details])
    universal = sparse if rule == "dj" else ~sparse
    shrunk = [soft_threshold(d, t) for d, t in zip(details, thr)]
    clean = waverec([coeffs[0]] + shrunk[::-1], wavelet)[..., :n]
    return DenoiseInfo(clean, sigma, thr, universal)


@partial(jax.jit, static_argnames=("wavelet", "levels", "rule"))
def denoise_signal_info(x: Array, wavelet: str = "db4", levels: int = 2, rule: str = "dj") -> DenoiseInfo:
    """:func:`denoise_signal` returning also σ_n, the thresholds and the branch taken.

    Parameters
    ----------
    x : (..., N) signal(s) along the last axis.  See :func:`denoise_signal`.

    Returns
    -------
    :class:`DenoiseInfo`.
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    x = _as_float(x)

    def one(v):
        return tuple(_denoise_1d(v, wavelet, levels, rule))

    out = jnp.vectorize(one, signature="(n)->(n),(),(l),(l)")(x)
    return DenoiseInfo(*out)


@partial(jax.jit, static_argnames=("wavelet", "levels", "rule"))
def denoise_signal(x: Array, wavelet: str = "db4", levels: int = 2, rule: str = "dj") -> Array:
    """SURE-Shrink wavelet denoising in pure JAX (Section 2.2, Figure 2), periodized DWT.

    Steps: :func:`wavedec` (``levels`` levels), σ_n by :func:`mad_sigma` of the finest detail
    level (eq 14), one :func:`sure_shrink_threshold` per detail sub-band (eqs 9–13), soft
    thresholding (eq 8), :func:`waverec`, trimmed to N.  Approximation coefficients untouched.
    Equals :func:`denoise_signal_pywt` with ``mode="periodization"`` to rounding.

    The default ``db4`` is justified in the module docstring; ``levels=2`` is the paper's choice.

    Parameters
    ----------
    x : (..., N) signal(s), denoised independently along the last axis (any units).
    wavelet : PyWavelets discrete wavelet name (static).
    levels : decomposition depth, 1 ≤ levels ≤ ``pywt.dwt_max_level(N, filter_len)`` (static).
    rule : ``"dj"`` (SureShrink, default) or ``"paper"`` (eq 9 as printed) (static).

    Returns
    -------
    (..., N) denoised signal(s), same units.  Jittable (it is jitted) and vmappable.
    """
    return denoise_signal_info(x, wavelet, levels, rule).clean


def _baseline_1d(x: Array, method: str, wavelet: str, levels: int) -> Array:
    n = x.shape[-1]
    check_levels(n, wavelet, levels)
    coeffs = wavedec(x, wavelet, levels)
    sigma = mad_sigma(coeffs[-1])
    out = [coeffs[0]]
    for d in coeffs[1:]:
        if method == "visu":
            out.append(soft_threshold(d, universal_threshold(sigma, n)))
        elif method == "universal_hard":
            out.append(hard_threshold(d, universal_threshold(sigma, n)))
        else:  # bayes
            out.append(soft_threshold(d, bayes_threshold(d, sigma)))
    return waverec(out, wavelet)[..., :n]


@partial(jax.jit, static_argnames=("method", "wavelet", "levels"))
def denoise_signal_baseline(x: Array, method: str, wavelet: str = "db4", levels: int = 2) -> Array:
    """Reference shrinkage rules on the same periodized DWT and σ_n (eq 14), for comparisons.

    ``method``:

    * ``"visu"`` — VisuShrink (Donoho & Johnstone 1994): soft, T = σ_n√(2 ln N), N = signal
      length, on every detail level;
    * ``"universal_hard"`` — the same universal threshold with hard thresholding (eq 7);
    * ``"bayes"`` — BayesShrink (Chang, Yu & Vetterli 2000): soft, T = σ_n²/σ_x per sub-band
      (:func:`bayes_threshold`).

    Parameters
    ----------
    x : (..., N) signal(s).  Returns (..., N).
    """
    if method not in BASELINES:
        raise ValueError(f"method must be one of {BASELINES}, got {method!r}")
    x = _as_float(x)
    return jnp.vectorize(lambda v: _baseline_1d(v, method, wavelet, levels), signature="(n)->(n)")(x)


def denoise_signal_pywt(
    x, wavelet: str = "db4", levels: int = 2, mode: str = "periodization", rule: str = "dj"
) -> np.ndarray:
    """SURE-Shrink denoising through PyWavelets (the reference for :func:`denoise_signal`).

    ``pywt.wavedec`` → σ_n by MAD of the finest detail level (eq 14) → SURE-Shrink threshold per
    detail sub-band (eqs 9–13, computed in float64) → soft thresholding (eq 8) → ``pywt.waverec``
    → trimmed to the input length.  Approximation coefficients untouched.

    Parameters
    ----------
    x : (N,) signal (NumPy-convertible).
    wavelet, levels, rule : as :func:`denoise_signal`.
    mode : PyWavelets signal extension mode.  ``"periodization"`` (default) is the mode of the
        JAX path and gives identical results; ``"symmetric"`` etc. change the sub-band lengths and
        the behaviour at the ends.

    Returns
    -------
    (N,) float64 NumPy array.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"denoise_signal_pywt expects a 1-D signal, got shape {x.shape}")
    check_levels(x.shape[0], wavelet, levels)
    coeffs = pywt.wavedec(x, wavelet, mode=mode, level=levels)
    with _enable_x64():
        sigma = float(mad_sigma(jnp.asarray(coeffs[-1])))
        out = [coeffs[0]]
        for d in coeffs[1:]:
            t = float(sure_shrink_threshold(jnp.asarray(d), sigma, rule))
            out.append(np.sign(d) * np.maximum(np.abs(d) - t, 0.0))
    return np.asarray(pywt.waverec(out, wavelet, mode=mode))[: x.shape[0]]


@partial(jax.jit, static_argnames=("wavelet", "levels", "rule"))
def denoise_imu(
    accel: Array, gyro: Array, wavelet: str = "db4", levels: int = 2, rule: str = "dj"
) -> tuple[Array, Array]:
    """Denoise IMU data per axis (:func:`denoise_signal` on each of the 6 columns).

    Parameters
    ----------
    accel : (N, 3) specific force [m/s²].  gyro : (N, 3) angular rate [rad/s].
    wavelet, levels, rule : see :func:`denoise_signal` (static).

    Returns
    -------
    (accel, gyro), (N, 3) each, same units.
    """
    a = denoise_signal(jnp.asarray(accel).T, wavelet, levels, rule).T
    g = denoise_signal(jnp.asarray(gyro).T, wavelet, levels, rule).T
    return a, g


AXES = ("ax", "ay", "az", "gx", "gy", "gz")


def denoise_file(
    in_csv: str | Path,
    out_csv: str | Path,
    wavelet: str = "db4",
    levels: int = 2,
    plot: str | Path | None = None,
    rule: str = "dj",
) -> dict:
    """Denoise an IMU CSV (``t,ax,ay,az,gx,gy,gz``) into another one; optionally plot Figure 5.

    Reads with :func:`jaxnav.io.read_imu_csv` (all validation there), denoises the six axes with
    :func:`denoise_signal_info` in float64, writes with :func:`jaxnav.io.write_imu_csv` (``t``
    unchanged) and, if ``plot`` is given, saves :func:`jaxnav.plots.denoise.plot_denoise`.

    Parameters
    ----------
    in_csv, out_csv : input and output paths (must differ).
    wavelet, levels, rule : see :func:`denoise_signal`; ``levels`` is checked against the length.
    plot : PNG path for the raw-vs-denoised figure, or None.

    Returns
    -------
    dict, JSON-serialisable: ``input``, ``output``, ``plot``, ``samples``, ``rate_hz``,
    ``wavelet``, ``levels``, ``rule``, ``mode`` and ``axes``: for each of ax..gz
    ``sigma_n`` (eq 14), ``thresholds`` (per detail level, finest first), ``branch`` per level
    (``"universal"`` / ``"sure"``), ``removed_rms`` (RMS of raw − denoised) and ``raw_rms``;
    accel entries in m/s², gyro entries in rad/s.

    Raises
    ------
    InputError : unreadable/malformed input, bad wavelet or levels, unwritable output.
    """
    from jaxnav.io import read_imu_csv, write_imu_csv  # noqa: PLC0415

    if rule not in RULES:
        raise InputError(f"rule must be one of {', '.join(RULES)}, got {rule!r}", field="rule")
    in_csv, out_csv = Path(in_csv), Path(out_csv)
    if in_csv.exists() and out_csv.exists() and in_csv.resolve() == out_csv.resolve():
        raise InputError("output path equals the input path; write the denoised data to a new file", out_csv)
    imu = read_imu_csv(in_csv)
    n = int(imu.t.shape[0])
    try:
        check_levels(n, wavelet, levels)
    except InputError as exc:
        raise InputError(str(exc), in_csv) from None
    raw = np.column_stack([imu.accel, imu.gyro])  # (N, 6)
    with _enable_x64():
        info = denoise_signal_info(jnp.asarray(raw.T, dtype=jnp.float64), wavelet, int(levels), rule)
        clean = np.asarray(info.clean, dtype=np.float64).T
        sig = np.asarray(info.sigma, dtype=np.float64)
        thr = np.asarray(info.thresholds, dtype=np.float64)
        univ = np.asarray(info.universal)
    try:
        write_imu_csv(out_csv, imu.t, clean[:, :3], clean[:, 3:])
    except OSError as exc:
        raise InputError(f"cannot write the output CSV ({exc.strerror or exc})", out_csv) from None
    dt = np.diff(imu.t)
    rate = float(1.0 / np.median(dt)) if dt.size and np.median(dt) > 0 else None
    if plot is not None:
        from jaxnav.plots.denoise import plot_denoise  # noqa: PLC0415

        try:
            plot_denoise(imu.t, raw, clean, plot, rate)
        except OSError as exc:
            raise InputError(f"cannot write the plot ({exc.strerror or exc})", plot) from None
    axes = {}
    for i, name in enumerate(AXES):
        axes[name] = {
            "sigma_n": float(sig[i]),
            "thresholds": [float(v) for v in thr[i]],
            "branch": ["universal" if u else "sure" for u in univ[i]],
            "removed_rms": float(np.sqrt(np.mean((raw[:, i] - clean[:, i]) ** 2))),
            "raw_rms": float(np.sqrt(np.mean(raw[:, i] ** 2))),
        }
    return {
        "input": str(in_csv),
        "output": str(out_csv),
        "plot": None if plot is None else str(plot),
        "samples": n,
        "rate_hz": rate,
        "wavelet": wavelet,
        "levels": int(levels),
        "rule": rule,
        "mode": "periodization",
        "axes": axes,
    }
