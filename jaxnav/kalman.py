"""Kalman blocks: the pure, model-free formulas every filter of jaxnav is built from.

Each block is a function of arrays only (no state model, no flight), so that it can be read and
tested against its textbook form on its own (``tests/test_kalman.py``):

* :func:`predict_cov` — the covariance prediction ``F P Fᵀ + G Q Gᵀ`` (eq 59);
* :func:`scalar_gain` — one scalar measurement's gain, innovation variance, NIS, χ² gate and
  Huber reweighting (eqs 60–61);
* :func:`joseph` — the Joseph-form covariance update (eq 62) in O(n²), with
  :func:`joseph_dense` its O(n³) reference;
* :func:`chi2_accept` — the χ² innovation gate;
* :func:`huber_inflation` — the Huber M-estimator's R inflation;
* :func:`mixture_gain` — the LOS / NLOS two-component mixture update of one scalar reading.

The engine (:mod:`jaxnav.filter`) composes them with a state model's ⊞ and reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


def symmetrize(P: Array) -> Array:
    """``(P + Pᵀ)/2``: removes the rounding asymmetry of a covariance product."""
    return 0.5 * (P + P.T)


def predict_cov(F: Array, P: Array, G: Array, Q: Array) -> Array:
    """Covariance prediction ``F P Fᵀ + G Q Gᵀ`` (eq 59), symmetrised.

    F : (n, n) transition Jacobian; P : (n, n); G : (n, m) noise Jacobian; Q : (m, m) discrete
    process-noise covariance.  Returns (n, n)."""
    return symmetrize(F @ P @ F.T + G @ Q @ G.T)


def joseph(P: Array, K: Array, b: Array, S: ArrayLike) -> Array:
    """Joseph-form covariance update (eq 62) in O(n²).

    For ``b = P Hᵀ`` (n,) and ``S = H b + R`` (the R actually used), and *any* gain K (n,):
    ``(I − K H) P (I − K H)ᵀ + K R Kᵀ = P − K bᵀ − b Kᵀ + S K Kᵀ`` (expand, ``H P Hᵀ = H b``),
    a symmetric rank-2 correction, so a zero gain (rejected or absent reading) returns P exactly.
    """
    return symmetrize(P - jnp.outer(K, b) - jnp.outer(b, K) + S * jnp.outer(K, K))


def joseph_dense(P: Array, K: Array, H: Array, R: ArrayLike) -> Array:
    """The dense Joseph form ``(I − K H) P (I − K H)ᵀ + K R Kᵀ`` (O(n³)); reference for :func:`joseph`."""
    A = jnp.eye(P.shape[0], dtype=P.dtype) - jnp.outer(K, H)
    return symmetrize(A @ P @ A.T + jnp.outer(K, K) * R)


def chi2_accept(nis: Array, gate: ArrayLike, present: ArrayLike) -> Array:
    """The χ² innovation gate: a present reading is used when its normalised innovation squared
    ``y²/S`` is at most ``gate`` (a χ²(1) quantile; ``inf`` accepts every present reading)."""
    return jnp.asarray(present) & (nis <= gate)


def huber_inflation(k: ArrayLike, r: Array) -> Array:
    """R inflation ``max(r, k)/k`` = 1/w of the Huber weight ``w = min(1, k/r)`` for the normalised
    innovation ``r = |y|/√S``; 1 for ``k = inf``.

    Using the reading with ``R' = R/w`` is one iteration of the iteratively-reweighted form of
    Huber's M-estimator: the gain is continuous in the data and its gradient finite everywhere."""
    k = jnp.asarray(k, r.dtype)
    finite = jnp.isfinite(k)
    ks = jnp.where(finite, k, 1.0)
    return jnp.where(finite, jnp.maximum(r, ks) / ks, 1.0)


def scalar_gain(P: Array, H: Array, R: ArrayLike, y: Array, present: ArrayLike, gate: ArrayLike, huber_k: ArrayLike):
    """The gain of one scalar reading with innovation ``y = z − h(x)`` (eqs 60–61).

    P : (n, n); H : (n,) Jacobian row; R : noise variance; present : bool.
    Returns ``(K (n,), b (n,), Su, S, nis, ok)`` with ``b = P Hᵀ``, ``S = H b + R`` (eq 61), its
    NIS ``y²/S``, ``ok`` the χ² gate on it (:func:`chi2_accept`), ``Su = H b + R'`` the innovation
    variance of the R' actually used (Huber-inflated, :func:`huber_inflation`; ``Su = S`` for
    ``huber_k = inf``) and ``K = b/Su`` where accepted, else 0 (eq 60).  The posterior is
    ``dx = K y``, ``P ← joseph(P, K, b, Su)``.
    """
    b = jnp.sum(P * H[None, :], axis=1)  # P Hᵀ as a multiply-reduce: fuses, where a matrix-vector dot would not
    HPH = H @ b
    S = HPH + R
    nis = y * y / S
    ok = chi2_accept(nis, gate, present)
    huber = jnp.isfinite(huber_k)
    Su = jnp.where(huber, HPH + R * huber_inflation(huber_k, jnp.abs(y) / jnp.sqrt(S)), S)
    K = jnp.where(ok, b / Su, 0.0)
    return K, b, Su, S, nis, ok


def mixture_gain(prob: ArrayLike, mean: ArrayLike, sd: ArrayLike, y: Array, S: Array):
    """The LOS / NLOS mixture update of one scalar reading as ``(g, c)``: ``dx = g b`` and
    ``P ← P − c b bᵀ`` (``b = P Hᵀ``).

    Hypotheses j: LOS (error ``N(0, R)``, prior weight ``1 − prob``) and NLOS (longer by
    ``N(mean, sd²)``, weight ``prob``), with innovations ``y_j = y − μ_j`` and variances
    ``S_j = S + s_j²``; posterior weights ``w_j ∝ π_j N(y_j; 0, S_j)``.  Each hypothesis alone is
    the Kalman update ``dx_j = b y_j/S_j``, ``P_j = P − b bᵀ/S_j``; their moment-matched mixture
    is ``g = Σ w_j y_j/S_j`` and ``c = Σ w_j/S_j − (Σ w_j (y_j/S_j)² − g²)`` (all its terms lie
    along b).  ``prob = 0`` gives the plain Kalman update ``(y/S, 1/S)``."""
    pi = jnp.asarray(prob, y.dtype)
    mu = jnp.asarray(mean, y.dtype)
    S1 = S + jnp.asarray(sd, y.dtype) ** 2
    y1 = y - mu
    l0 = jnp.log1p(-pi) - 0.5 * (jnp.log(S) + y * y / S)
    l1 = jnp.log(jnp.where(pi > 0, pi, 1.0)) - 0.5 * (jnp.log(S1) + y1 * y1 / S1)
    w1 = jnp.where(pi > 0, jax.nn.sigmoid(l1 - l0), 0.0)
    w0 = 1.0 - w1
    r0, r1 = y / S, y1 / S1
    g = w0 * r0 + w1 * r1
    c = w0 / S + w1 / S1 - (w0 * r0 * r0 + w1 * r1 * r1 - g * g)
    return g, c
