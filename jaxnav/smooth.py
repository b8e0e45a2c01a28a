"""Rauch–Tung–Striebel fixed-interval smoother over a filter run, manifold-aware (beyond the paper).

Run the filter with ``full_cov=True, store_predictions=True`` (or use :func:`run_and_smooth`); then
for ``k = T−2 … 0``, with the posterior ``x_k, P_k``, the prior ``x̄_{k+1} = f(x_k), P̄_{k+1}`` and
the step Jacobian ``F_k`` stored by :func:`jaxnav.filter.run`::

    C_k   = P_k F_kᵀ P̄_{k+1}⁻¹                          (gain, by a linear solve, never an inverse)
    δ_k   = x^s_{k+1} ⊟ x̄_{k+1}                          (smoothed correction on the prior's tangent)
    x^s_k = x_k ⊞ C_k δ_k
    P^s_k = R_k [P_k + C_k (R̄_k⁻¹ P^s_{k+1} R̄_k⁻ᵀ − P̄_{k+1}) C_kᵀ] R_kᵀ

``R_k = reset_jac(x_k, C_k δ_k)`` moves the covariance from the tangent space at ``x_k`` to the one at
``x^s_k`` (as the engine does after an update) and ``R̄_k = reset_jac(x̄_{k+1}, δ_k)`` brings
``P^s_{k+1}`` (on the tangent at ``x^s_{k+1} = x̄_{k+1} ⊞ δ_k``) back to the prior's tangent.  For
additive models ``⊞ = +``, ``⊟ = −`` and ``R = I``: the textbook RTS smoother.  Each smoothed state
is finally passed through the model's ``inject`` (it re-normalises quaternions; a no-op for linear
models).  The backward pass is one ``lax.scan(reverse=True)``; it is differentiable.

Singular priors.  The two-level model in its reset configuration has ``P̄`` of rank 15 in 26
dimensions (δp, δv, δq rows identically zero, and no variance along q itself), so
``solver="solve"`` gives non-finite gains there; ``solver="pinv"`` (the Moore–Penrose inverse,
i.e. the smoother restricted to the range of ``P̄``) is what ``"auto"`` picks for additive models —
see docs/eskf.md.  The basic model's P̄ is singular too (rank 9: no variance along q).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jax import Array

from jaxnav.filter import Estimates, run
from jaxnav.models.base import Model

SOLVERS = ("auto", "solve", "cholesky", "pinv")


class SmoothedEstimates(NamedTuple):
    """Smoother output, one row per IMU step.

    x : (T, n) smoothed state.  P_diag : (T, n_err) diagonal of the smoothed covariance.
    position : (T, 3) [m].  P : (T, n_err, n_err) full smoothed covariance, only with
    ``full_cov=True`` (with a ``(start, stop)`` pair, that diagonal block only).
    """

    x: Array
    P_diag: Array
    position: Array
    P: Optional[Array] = None


def _sym(P):
    return 0.5 * (P + P.T)


def _gain(P: Array, F: Array, Pp: Array, solver: str, rtol: float) -> Array:
    """``C = P Fᵀ P̄⁻¹`` (n, n) as ``(P̄⁻¹ F P)ᵀ`` (P and P̄ symmetric)."""
    B = F @ P
    if solver == "solve":
        return jnp.linalg.solve(Pp, B).T
    if solver == "cholesky":
        return jsl.cho_solve(jsl.cho_factor(Pp, lower=True), B).T
    if solver == "pinv":
        return (jnp.linalg.pinv(Pp, rtol=rtol, hermitian=True) @ B).T
    raise ValueError(f"unknown solver {solver!r}; use one of {SOLVERS}")


def rts_smooth(
    model: Model, est: Estimates, solver: str = "auto", full_cov: bool | tuple = False, pinv_rtol: float = 1e-12
) -> SmoothedEstimates:
    """RTS smoother of a filter run (see the module docstring for the equations).

    Parameters
    ----------
    model : the :class:`~jaxnav.models.base.Model` the filter ran (static).
    est : :class:`~jaxnav.filter.Estimates` from ``run(..., full_cov=True, store_predictions=True)``:
        needs ``x`` (T, n), ``P`` (T, n_e, n_e), ``x_pred`` (T, n), ``P_pred`` and ``F`` (T, n_e, n_e).
    solver : how ``P̄⁻¹`` is applied: ``"solve"`` (LU), ``"cholesky"``, ``"pinv"`` (Moore–Penrose,
        ``jnp.linalg.pinv(hermitian=True)``, for a singular ``P̄``) or ``"auto"``: ``"solve"`` for
        error-state models (their tangent-space P̄ is regular), ``"pinv"`` for additive ones (a
        quaternion in the state makes P̄ singular: basic rank 9 of 10, two-level rank 15 of 26).
    full_cov : also return the smoothed covariances: ``True`` gives (T, n_e, n_e) (memory: T·n_e²
        floats); a ``(start, stop)`` pair gives only that diagonal block, e.g. ``(0, 3)`` for the
        position covariance of a track.
    pinv_rtol : relative singular-value cut-off of ``"pinv"``.

    Returns
    -------
    :class:`SmoothedEstimates`; the last row equals the filter's posterior (after ``inject``).
    """
    if est.P is None or est.x_pred is None or est.P_pred is None or est.F is None:
        raise ValueError("rts_smooth needs run(..., full_cov=True, store_predictions=True)")
    if est.P.shape[-1] != model.n_err or est.P.shape[-2] != model.n_err:
        raise ValueError(f"est.P must be the full (T, {model.n_err}, {model.n_err}) covariance, got {est.P.shape}")
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; use one of {SOLVERS}")
    if solver == "auto":
        solver = "solve" if model.reset_jac is not None else "pinv"
    if not isinstance(full_cov, bool):
        full_cov = tuple(int(i) for i in full_cov)
        if len(full_cov) != 2 or not 0 <= full_cov[0] < full_cov[1] <= model.n_err:
            raise ValueError(
                f"full_cov must be True, False or a (start, stop) pair with 0 <= start < stop <= {model.n_err}, "
                f"got {full_cov}"
            )
    return _smooth(model, est.x, est.P, est.x_pred, est.P_pred, est.F, solver, full_cov, pinv_rtol)


@partial(jax.jit, static_argnames=("model", "solver", "full_cov", "rtol"))
def _smooth(model, xs, Ps, xps, Pps, Fs, solver, full_cov, rtol):
    has_reset = model.reset_jac is not None
    T = xs.shape[0]

    def block(P):
        if full_cov is True:
            return P
        a, b = full_cov
        return P[a:b, a:b]

    def back(carry, inp):
        last, x, P, xp, Pp, F = inp  # filter at k, prior at k+1, F_k

        def final(_):  # the last step: the filter's posterior
            return model.inject(x, P)

        def smoothed(carry):
            xs1, Ps1 = carry  # smoothed at k+1
            C = _gain(P, F, Pp, solver, rtol)
            d = model.minus(xs1, xp)
            Pn = Ps1
            if has_reset:  # P^s_{k+1} lives on the tangent at xp ⊞ d: bring it to xp's tangent
                lu = jsl.lu_factor(model.reset_jac(xp, d))
                Pn = jsl.lu_solve(lu, jsl.lu_solve(lu, Ps1).T).T
            c = C @ d
            x_s = model.plus(x, c)
            P_s = _sym(P + C @ (Pn - Pp) @ C.T)
            if has_reset:
                R = model.reset_jac(x, c)
                P_s = _sym(R @ P_s @ R.T)
            return model.inject(x_s, P_s)

        # every step in one scan over the stored arrays (no sliced copies of them); the last one,
        # where the smoother starts, under a real branch
        x_s, P_s = jax.lax.cond(last, final, smoothed, carry)
        out = (x_s, jnp.diagonal(P_s), block(P_s) if full_cov else None)
        return (x_s, P_s), out

    init = (xs[-1], Ps[-1])  # replaced at the last step
    seq = (jnp.arange(T) == T - 1, xs, Ps, xps, Pps, Fs)
    _, (x_all, P_diag, P_all) = jax.lax.scan(back, init, seq, reverse=True)
    return SmoothedEstimates(
        x=x_all,
        P_diag=P_diag,
        position=jax.vmap(model.position)(x_all),
        P=P_all,
    )


def run_and_smooth(
    model: Model, params, flight, x0: Array, P0: Array, solver: str = "auto", full_cov: bool = False
) -> tuple[Estimates, SmoothedEstimates]:
    """:func:`jaxnav.filter.run` with everything the smoother needs, then :func:`rts_smooth`.

    Returns ``(filter estimates, smoothed estimates)``.  Memory: 3 · T · n_err² floats.
    """
    est = run(model, params, flight, x0, P0, full_cov=True, store_predictions=True)
    return est, rts_smooth(model, est, solver=solver, full_cov=full_cov)
