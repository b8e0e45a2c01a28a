"""Maximum-likelihood identification of the IMU noise model through an exact Kalman likelihood.

Per axis, a static IMU record (mean removed) is the output of the state-space model of the
mechanism error (eqs 18–20, the discrete form the filters use, :mod:`jaxnav.noise_model`)

    b_{k+1} = φ·b_k + w_k,   φ = 1 − Δt/τ_b,   E[w_k²] = Q = Δt·σ_b²          (eqs 18, 19, 22)
    r_{k+1} = r_k + u_k,     E[u_k²] = Δt·K²          (optional rate random walk K)
    y_k     = b_k (+ r_k) + v_k,                       E[v_k²] = R = σ_w²/Δt  (eq 20)

and its exact Gaussian log-likelihood is the prediction-error decomposition of a Kalman filter,

    log L(θ) = −½ Σ_k [ log(2π S_k) + e_k² / S_k ],   e_k = y_k − ŷ_k|k−1,  S_k = Var(e_k).

The bias starts from its stationary law N(0, Q/(1 − φ²)).  Maximising log L over
θ = (log σ_w, log σ_b, log τ_b [, log K]) is the efficient estimator of the model's parameters
(Nikolic et al., the paper's reference [33]); :mod:`jaxnav.noise` fits the Allan curve instead.

Computation (exact, in float64).  The covariances S_k and gains do not depend on the data.

* GM only (one state): the scalar Riccati recursion P_{k+1} = ((φ²R + Q)P_k + QR)/(P_k + R) is a
  Möbius map; with its fixed points p > 0 > q and κ = (q + R)/(p + R) ∈ (0, 1),
  (P_k − p)/(P_k − q) = κ^k (P_0 − p)/(P_0 − q), so every P_k has a closed form.  The state
  estimate then obeys the linear recurrence x_{k+1} = φR/(P_k + R)·x_k + φP_k/(P_k + R)·y_k,
  evaluated in blocks of 32 samples by two cumulative sums, the blocks chained by
  ``lax.associative_scan`` (:func:`linear_recurrence`): no step-by-step loop over the samples.
* With the random walk (two states) the 2×2 Riccati recursion is run by ``lax.scan`` for its first
  ``riccati_steps`` steps and held at its last value afterwards (it converges geometrically), and
  the state recurrence is the associative scan of 2×2 affine maps.  This path is slower.

The record streams through an outer ``lax.scan`` over chunks of ``chunk`` samples.  Derivatives
are forward-mode (``jax.jacfwd``, twice for the Hessian), which stores no trajectory, so memory is
O(chunk) per axis whatever the record length and the number of iterations.  Everything is
``vmap``-ed over the axes.  The optimiser (:func:`maximize_likelihood`) takes damped Newton steps
from the Allan fit's values.  1-σ uncertainties come from the observed Fisher information, the
Hessian of −log L in the log-parameters at the optimum: sd(log θ_i) = √[(H⁻¹)_ii] and, by the
delta method, sd(θ_i) = θ_i·sd(log θ_i).

Units as :mod:`jaxnav.noise`: accelerometer σ_w [m/s²/√Hz], σ_b [m/s³/√Hz], K [m/s³/√Hz],
τ_b [s]; gyroscope σ_w [rad/s/√Hz], σ_b [rad/s²/√Hz], K [rad/s²/√Hz].
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

#: Likelihood-ratio statistic 2Δlog L of white + GM over white noise alone below which the GM
#: bias is reported negligible.  Under the null σ_b = 0 lies on the boundary and τ_b is then not
#: identified, so 2Δlog L is a mixture of χ² laws with at most 2 degrees of freedom; 13.8 is the
#: 0.1 % point of χ²₂ (a conservative bound on the mixture's).
LR_MIN = 13.8
#: Default chunk length [samples] of the outer scan over the record.
CHUNK = 65536
#: Riccati steps run explicitly in the two-state (random-walk) model before it is held constant.
RICCATI_STEPS = 65536


# ----------------------------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------------------------
def _params(logp: Array, dt: float | Array) -> tuple[Array, Array, Array, Array]:
    """(φ, Q, R, Q_rw) from log-parameters (log σ_w, log σ_b, log τ_b [, log K])."""
    sw, sb, tb = jnp.exp(logp[0]), jnp.exp(logp[1]), jnp.exp(logp[2])
    phi = 1.0 - dt / tb
    q = dt * sb**2
    r = sw**2 / dt
    qrw = dt * jnp.exp(2.0 * logp[3]) if logp.shape[0] > 3 else jnp.zeros_like(q)
    return phi, q, r, qrw


def _affine_combine(a, b):
    """Compose affine maps x → A x + u (earlier ``a``, later ``b``); scalar or (…, n, n)."""
    a_m, a_u = a
    b_m, b_u = b
    if a_m.ndim == a_u.ndim:  # scalar state
        return b_m * a_m, b_m * a_u + b_u
    return b_m @ a_m, jnp.einsum("...ij,...j->...i", b_m, a_u) + b_u


# ----------------------------------------------------------------------------------------------
# one-state model: white + Gauss–Markov
# ----------------------------------------------------------------------------------------------
def riccati_gm(logp: Array, k: Array, dt: float | Array) -> Array:
    """Closed-form predicted bias variance P_k (k = 0, 1, …) of the white + GM model.

    Parameters
    ----------
    logp : (3,) log σ_w, log σ_b, log τ_b.  k : integer time indices (any shape).  dt : Δt [s].

    Returns
    -------
    P_k with the shape of ``k`` [signal unit²]; P_0 = Q/(1 − φ²) (stationary bias).
    """
    phi, q, r, _ = _params(logp, dt)
    a, b = phi**2 * r + q, q * r  # P' = (a P + b) / (P + r)
    h = a - r
    s = jnp.sqrt(h * h + 4.0 * b)
    # roots of P² − hP − b = 0 without cancellation: p q = −b
    big = jnp.where(h >= 0, 0.5 * (h + s), 0.5 * (h - s))
    p = jnp.where(h >= 0, big, -b / big)
    qn = jnp.where(h >= 0, -b / big, big)
    kappa = (qn + r) / (p + r)
    p0 = q / (1.0 - phi**2)
    w0 = (p0 - p) / (p0 - qn)
    w = w0 * jnp.exp(jnp.asarray(k, p.dtype) * jnp.log(kappa))
    return (p - qn * w) / (1.0 - w)


def linear_recurrence(a: Array, u: Array, x0: Array, block: int = 32) -> tuple[Array, Array]:
    """x_{i+1} = a_i x_i + u_i for i < N from x_0, vectorised over time in blocks.

    Within a block of ``block`` samples, with S_i = Σ_{m<i} log a_m,
    x_i = e^{S_i}·(x_0 + Σ_{j<i} u_j e^{−S_{j+1}}) (two cumulative sums; the exponents stay within
    ``block·|log a|``); the blocks' affine end maps are then chained by ``lax.associative_scan``.

    Parameters
    ----------
    a : (N,) coefficients in (0, 1].  u : (N,) inputs.  x0 : scalar initial state.
    block : block length; N must be a multiple of it.

    Returns
    -------
    ((N,) states x_0 … x_{N−1}, scalar x_N).
    """
    n = a.shape[0]
    nb = n // block
    la = jnp.log(a).reshape(nb, block)
    ub = u.reshape(nb, block)
    s_inc = jnp.cumsum(la, axis=1)  # S_{i+1}
    g_inv = jnp.exp(-s_inc)  # e^{−S_{i+1}}
    w = ub * g_inv
    z_inc = jnp.cumsum(w, axis=1)
    g_end = 1.0 / g_inv[:, -1]
    cm, cu = jax.lax.associative_scan(_affine_combine, (g_end, g_end * z_inc[:, -1]))
    x_start = jnp.concatenate([x0[None], cm[:-1] * x0 + cu[:-1]])  # state entering each block
    # e^{S_i} = 1 / (a_i e^{−S_{i+1}})
    x = (x_start[:, None] + z_inc - w) / (a.reshape(nb, block) * g_inv)
    return x.reshape(n), cm[-1] * x0 + cu[-1]


def _nll_gm_chunk(logp: Array, dt: float | Array, x_in: Array, y: Array, k: Array, mask: Array) -> tuple[Array, Array]:
    """−log L of one chunk of the one-state model.

    ``y`` (C,) data at time indices ``k`` (C,), ``mask`` (C,) marks real (unpadded) samples,
    ``x_in`` the predicted bias x̂_{k0|k0−1} entering the chunk.  Returns (x̂ after the chunk, −log L).
    """
    phi, _, r, _ = _params(logp, dt)
    pk = riccati_gm(logp, k, dt)
    s = pk + r
    # x̂_{k+1|k} = φ(1 − K_k) x̂_{k|k−1} + φ K_k y_k with K_k = P_k / S_k.  a_k ≥ 1e-9 keeps the
    # block exponents (32·|log a|) finite; a smaller a_k needs a bias step variance P_k above 10⁹
    # times the white variance R, far outside any IMU, where the clip changes the innovations by
    # less than 1e-9 of x̂.
    a = jnp.maximum(phi * r / s, 1e-9)
    x_pred, x_out = linear_recurrence(a, phi * pk / s * y, x_in)
    e = y - x_pred
    return x_out, 0.5 * jnp.sum(jnp.where(mask, jnp.log(2.0 * jnp.pi * s) + e * e / s, 0.0))


# ----------------------------------------------------------------------------------------------
# two-state model: white + Gauss–Markov + rate random walk
# ----------------------------------------------------------------------------------------------
def _riccati_2(logp, dt, p0, n_steps):
    """Predicted 2×2 covariances P_k, k < n_steps, of the GM + RW model, and the last change."""
    phi, q, r, qrw = _params(logp, dt)
    f = jnp.diag(jnp.stack([phi, jnp.ones_like(phi)]))
    qm = jnp.diag(jnp.stack([q, qrw]))
    hv = jnp.ones(2, p0.dtype)

    def step(p, _):
        s = hv @ p @ hv + r
        kg = p @ hv / s
        pu = p - jnp.outer(kg, kg) * s
        pn = f @ pu @ f.T + qm
        return 0.5 * (pn + pn.T), p

    p_last, ps = jax.lax.scan(step, p0, None, length=n_steps)
    change = jnp.max(jnp.abs(p_last - ps[-1])) / jnp.max(jnp.abs(p_last))
    return ps, change


def _nll_rw_chunk(logp: Array, dt: float | Array, x_in: Array, y: Array, pk: Array, mask: Array) -> tuple[Array, Array]:
    """−log L of one chunk of the two-state model; ``pk`` (C, 2, 2) predicted covariances, ``x_in`` (2,)."""
    phi, _, r, _ = _params(logp, dt)
    f = jnp.diag(jnp.stack([phi, jnp.ones_like(phi)]))
    s = pk[:, 0, 0] + 2.0 * pk[:, 0, 1] + pk[:, 1, 1] + r
    kg = (pk[:, :, 0] + pk[:, :, 1]) / s[:, None]  # (C, 2)
    # x_{k+1} = F (I − K h^T) x_k + F K y_k
    ikh = jnp.eye(2) - kg[:, :, None] * jnp.ones((1, 1, 2))
    am = jnp.einsum("ij,cjk->cik", f, ikh)
    u = (kg @ f.T) * y[:, None]
    cm, cu = jax.lax.associative_scan(_affine_combine, (am, u))
    x_next = jnp.einsum("cij,j->ci", cm, x_in) + cu
    x_pred = jnp.concatenate([x_in[None], x_next[:-1]])
    e = y - x_pred.sum(axis=1)
    return x_next[-1], 0.5 * jnp.sum(jnp.where(mask, jnp.log(2.0 * jnp.pi * s) + e * e / s, 0.0))


# ----------------------------------------------------------------------------------------------
# full-record likelihood
# ----------------------------------------------------------------------------------------------
def _pad(y: Array, chunk: int) -> tuple[Array, Array]:
    """Pad (T,) to a multiple of ``chunk``; returns (n_chunks, chunk) data and a validity mask."""
    t = y.shape[0]
    nc = -(-t // chunk)
    pad = nc * chunk - t
    yp = jnp.concatenate([y, jnp.zeros(pad, y.dtype)]).reshape(nc, chunk)
    m = (jnp.arange(nc * chunk) < t).reshape(nc, chunk)
    return yp, m


def neg_log_likelihood(
    logp: Array,
    y: Array,
    dt: float | Array,
    chunk: int = CHUNK,
    riccati_steps: int = RICCATI_STEPS,
    p0_rw: float | None = None,
) -> Array:
    """Exact −log L of one axis' zero-mean record under white + GM (+ RW) noise.

    Parameters
    ----------
    logp : (3,) log σ_w, log σ_b, log τ_b, or (4,) with log K (rate random walk) appended.
    y : (T,) zero-mean static rate samples [m/s² or rad/s] at period ``dt`` [s].
    chunk : samples per chunk of the outer scan (memory O(chunk) under forward-mode derivatives).
    riccati_steps : explicit Riccati steps of the two-state model (ignored for three parameters).
    p0_rw : prior variance of the random-walk state at k = 0 (two-state model; default 100·Var(y)).

    Returns
    -------
    Scalar −log L [nats].  Differentiable in ``logp``; jit with ``chunk`` and ``riccati_steps``
    static (``dt`` may be traced).
    """
    t = y.shape[0]
    chunk = int(min(chunk, -(-t // 32) * 32))  # a multiple of linear_recurrence's block
    yp, m = _pad(y, chunk)
    ks = jnp.arange(yp.size).reshape(yp.shape)
    if logp.shape[0] == 3:

        def body(x, inp):
            return _nll_gm_chunk(logp, dt, x, *inp)

        _, parts = jax.lax.scan(body, jnp.zeros((), y.dtype), (yp, ks, m))
        return jnp.sum(parts)
    phi, q, _, _ = _params(logp, dt)
    v_rw = 100.0 * jnp.var(y) if p0_rw is None else jnp.asarray(p0_rw, y.dtype)
    p0 = jnp.diag(jnp.stack([q / (1.0 - phi**2), v_rw]))
    n_r = int(min(riccati_steps, yp.size))
    ps, _ = _riccati_2(logp, dt, p0, n_r)

    def body2(x, inp):
        yc, kc, mc = inp
        pk = jnp.where((kc < n_r)[:, None, None], ps[jnp.minimum(kc, n_r - 1)], ps[-1])
        return _nll_rw_chunk(logp, dt, x, yc, pk, mc)

    _, parts = jax.lax.scan(body2, jnp.zeros(2, y.dtype), (yp, ks, m))
    return jnp.sum(parts)


# ----------------------------------------------------------------------------------------------
# maximisation over the axes
# ----------------------------------------------------------------------------------------------
@partial(jax.jit, static_argnames=("chunk",))
def _nll_axes(logp: Array, y: Array, dt: Array, chunk: int = CHUNK) -> Array:
    """(A,) −log L of A axes; ``logp`` (A, P), ``y`` (A, T), ``dt`` () traced (records of one
    length share the program whatever their rate)."""
    return jax.vmap(lambda lp, yy: neg_log_likelihood(lp, yy, dt, chunk))(logp, y)


@partial(jax.jit, static_argnames=("chunk",))
def _nll_grad_hess_axes(logp: Array, y: Array, dt: Array, chunk: int = CHUNK) -> tuple[Array, Array, Array]:
    """(A,) −log L, (A, P) gradient and (A, P, P) Hessian in the log-parameters (``dt`` traced, as
    :func:`_nll_axes`).

    Forward-mode derivatives (``jax.jacfwd`` twice) keep no trajectory, so memory stays
    O(chunk · P²) per axis whatever the record length.
    """

    def one(lp, yy):
        f = lambda lq: neg_log_likelihood(lq, yy, dt, chunk)  # noqa: E731

        def g_aux(lq):
            g = jax.jacfwd(f)(lq)
            return g, g

        h, g = jax.jacfwd(g_aux, has_aux=True)(lp)
        return f(lp), g, 0.5 * (h + h.T)

    return jax.vmap(one)(logp, y)


def _bounds(n_params: int, dt: float, duration: float, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, P) lower and upper bounds of the log-parameters (τ_b within [10Δt, 100·T])."""
    lo = np.stack([np.log(scale) - 25.0] * n_params, axis=1)
    hi = np.stack([np.log(scale) + 25.0] * n_params, axis=1)
    lo[:, 2], hi[:, 2] = math.log(10.0 * dt), math.log(100.0 * duration)
    return lo, hi


def maximize_likelihood(
    y: np.ndarray, rate_hz: float, start: np.ndarray, max_iter: int = 30, tol: float = 1e-6, chunk: int = CHUNK
) -> dict[str, np.ndarray]:
    """Maximum-likelihood log-parameters of A axes by damped Newton steps on the exact −log L.

    Each iteration evaluates −log L, its gradient and Hessian for all axes at once (vmapped), takes
    per axis the Levenberg–Marquardt step δ = −(H + λ·diag|H|)⁻¹ g (λ shrinks on success and grows
    until −log L decreases), clipped to the bounds of :func:`_bounds`.  An axis stops when the
    predicted decrease −g·δ/2 is below ``tol`` nats.

    Parameters
    ----------
    y : (A, T) zero-mean records.  rate_hz : sample rate [Hz].
    start : (A, P) starting log-parameters (log σ_w, log σ_b, log τ_b [, log K]).

    Returns
    -------
    dict: ``logp`` (A, P), ``nll`` (A,), ``grad`` (A, P), ``hess`` (A, P, P) at the optimum,
    ``iterations`` (A,) and ``converged`` (A,) bool.
    """
    dt = 1.0 / float(rate_hz)
    yj = jnp.asarray(y, dtype=jnp.float64)
    dtj = jnp.asarray(dt, dtype=jnp.float64)
    a_n, t = yj.shape
    x = np.array(start, dtype=float)
    scale = np.exp(x[:, 0])
    lo, hi = _bounds(x.shape[1], dt, t * dt, scale)
    x = np.clip(x, lo + 1e-9, hi - 1e-9)
    lam = np.full(a_n, 1e-3)
    done = np.zeros(a_n, bool)
    its = np.zeros(a_n, int)
    f, g, h = (np.asarray(v) for v in _nll_grad_hess_axes(jnp.asarray(x), yj, dtj, chunk))
    for _ in range(max_iter):
        if done.all():
            break
        step = np.zeros_like(x)
        for i in np.flatnonzero(~done):
            its[i] += 1
            for _try in range(12):
                d = np.abs(np.diag(h[i])) + 1e-12
                try:
                    s = -np.linalg.solve(h[i] + lam[i] * np.diag(d), g[i])
                except np.linalg.LinAlgError:
                    lam[i] *= 10.0
                    continue
                if -g[i] @ s > 0:  # a descent direction
                    break
                lam[i] *= 10.0
            step[i] = np.clip(x[i] + s, lo[i], hi[i]) - x[i]
        pred = -np.einsum("ap,ap->a", g, step) - 0.5 * np.einsum("ap,apq,aq->a", step, h, step)
        trial = x + step
        f_new = np.asarray(_nll_axes(jnp.asarray(trial), yj, dtj, chunk))
        ok = (f_new <= f + 1e-9 * np.abs(f)) & ~done
        finished = ~done & ((np.abs(pred) < tol) | (np.abs(f - f_new) < tol) & ok)
        lam = np.where(ok, np.maximum(lam / 10.0, 1e-9), lam * 10.0)
        x = np.where(ok[:, None], trial, x)
        done |= finished
        if ok.any():
            f2, g2, h2 = (np.asarray(v) for v in _nll_grad_hess_axes(jnp.asarray(x), yj, dtj, chunk))
            f, g, h = (
                np.where(ok.reshape((-1,) + (1,) * (v.ndim - 1)), v2, v) for v, v2 in ((f, f2), (g, g2), (h, h2))
            )
    return {"logp": x, "nll": f, "grad": g, "hess": h, "iterations": its, "converged": done}


def identify_axes_ml(
    y: np.ndarray,
    rate_hz: float,
    start: np.ndarray,
    include_rrw: bool = False,
    chunk: int = CHUNK,
) -> list[dict[str, Any]]:
    """Maximum-likelihood σ_w, σ_b, τ_b (, K) with 1-σ uncertainties for A axes.

    Parameters
    ----------
    y : (A, T) static rate samples per axis (the mean of each axis is removed here).
    rate_hz : sample rate [Hz].
    start : (A, 3) starting values (σ_w, σ_b, τ_b) in their units (e.g. the Allan fit's).
    include_rrw : also fit a rate random walk K (two-state model; start K = σ_b·10⁻²).

    Returns
    -------
    One dict per axis (JSON-able): ``sigma_w``, ``sigma_b``, ``tau_b`` (, ``rrw``) and their
    ``*_sd`` (delta method on the observed Fisher information), ``log_sd`` (1-σ of the
    log-parameters, same order), ``*_mle`` (the maximiser itself, also where the bias is negligible), ``loglik`` [nats], ``lr_bias`` (2Δlog L over white noise alone),
    ``bias_negligible`` (``lr_bias`` < :data:`LR_MIN`: then σ_b = 0, τ_b = None and σ_w is the
    white-only estimate), ``iterations``, ``converged``, ``method`` = ``"ml"``.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim != 2:
        raise ValueError(f"y must be (axes, samples), got {y.shape}")
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError("identify_axes_ml needs float64: jax.config.update('jax_enable_x64', True)")
    dt = 1.0 / float(rate_hz)
    y = y - y.mean(axis=1, keepdims=True)
    start = np.asarray(start, dtype=float)
    x0 = np.log(np.maximum(start, 1e-300))
    if include_rrw:
        x0 = np.concatenate([x0, x0[:, 1:2] + math.log(1e-2)], axis=1)
    res = maximize_likelihood(y, rate_hz, x0, chunk=chunk)
    t = y.shape[1]
    # white noise alone: R̂ = mean(y²), −log L = T/2·(log 2πR̂ + 1)
    r_white = np.mean(y * y, axis=1)
    nll_white = 0.5 * t * (np.log(2.0 * np.pi * r_white) + 1.0)
    names = ["sigma_w", "sigma_b", "tau_b"] + (["rrw"] if include_rrw else [])
    out = []
    for i in range(y.shape[0]):
        vals = np.exp(res["logp"][i])
        try:
            cov = np.linalg.inv(res["hess"][i])
            log_sd = np.sqrt(np.diag(cov)) if np.all(np.diag(cov) > 0) else np.full(len(names), np.nan)
        except np.linalg.LinAlgError:
            log_sd = np.full(len(names), np.nan)
        lr = float(2.0 * (nll_white[i] - res["nll"][i]))
        negligible = lr < LR_MIN
        d: dict[str, Any] = {"method": "ml"}
        for j, nm in enumerate(names):
            d[nm] = float(vals[j])
            d[f"{nm}_sd"] = float(vals[j] * log_sd[j]) if np.isfinite(log_sd[j]) else None
            d[f"{nm}_mle"] = float(vals[j])  # the unconstrained maximiser, kept when the bias is negligible
        d["log_sd"] = [float(v) if np.isfinite(v) else None for v in log_sd]
        if negligible:
            d.update(sigma_w=float(math.sqrt(r_white[i] * dt)), sigma_b=0.0, tau_b=None, sigma_b_sd=None, tau_b_sd=None)
            d["sigma_w_sd"] = float(d["sigma_w"] / math.sqrt(2.0 * t))  # sd of √(mean y²)
        d.update(
            loglik=float(-res["nll"][i]),
            lr_bias=lr,
            bias_negligible=bool(negligible),
            iterations=int(res["iterations"][i]),
            converged=bool(res["converged"][i]),
        )
        out.append(d)
    return out


def identify_imu_ml(
    accel: np.ndarray, gyro: np.ndarray, rate_hz: float, allan: dict[str, Any], include_rrw: bool = False
) -> dict[str, dict[str, dict[str, Any]]]:
    """Six-axis maximum-likelihood identification started from an Allan result.

    Parameters
    ----------
    accel, gyro : (N, 3) static samples [m/s², rad/s].  rate_hz : [Hz].
    allan : :func:`jaxnav.noise.identify_imu` result; its fitted ``sigma_w_fit``, ``sigma_b_fit``,
        ``tau_b_fit`` start the optimisation (also on axes where the Allan fit calls the bias
        negligible).

    Returns
    -------
    ``{"accel": {"x": {...}, …}, "gyro": {...}}`` with :func:`identify_axes_ml` dicts.
    """
    from jaxnav.noise import AXES

    y = np.concatenate([np.asarray(accel, float), np.asarray(gyro, float)], axis=1).T
    start = np.array(
        [
            [allan[s][ax][k] for k in ("sigma_w_fit", "sigma_b_fit", "tau_b_fit")]
            for s in ("accel", "gyro")
            for ax in AXES
        ]
    )
    fits = identify_axes_ml(y, rate_hz, start, include_rrw=include_rrw)
    return {s: {ax: fits[3 * j + i] for i, ax in enumerate(AXES)} for j, s in enumerate(("accel", "gyro"))}


def merge_ml(allan: dict[str, Any], ml: dict[str, dict[str, dict[str, Any]]]) -> dict[str, Any]:
    """An Allan result whose recommended values are the maximum-likelihood ones.

    Per axis, ``sigma_w``, ``sigma_b``, ``tau_b``, ``bias_negligible`` and ``method`` become the ML
    values (plus ``*_sd``, ``loglik``, ``lr_bias``, …); the Allan fit's recommended values move to
    ``sigma_w_allan``, ``sigma_b_allan``, ``tau_b_allan``, ``bias_negligible_allan``; every Allan
    diagnostic (``*_fit``, ``*_readoff``, ``curve``) is kept.  The result is a valid noise file.
    """
    out = dict(allan)
    for s in ("accel", "gyro"):
        out[s] = {}
        for ax, d in allan[s].items():
            m = ml[s][ax]
            nd = dict(d)
            for k in ("sigma_w", "sigma_b", "tau_b", "bias_negligible"):
                nd[f"{k}_allan"] = d[k]
            nd.update(m)
            out[s][ax] = nd
    meta = dict(allan.get("meta", {}))
    meta["recommended"] = (
        "ml: maximum likelihood of white + Gauss-Markov noise (exact Kalman likelihood), 1-sigma from the "
        "observed Fisher information; *_allan: the Allan-curve fit"
    )
    out["meta"] = meta
    return out
