"""UWB-only positioning: per-epoch least-squares multilateration (the ``uwb_only`` method).

At every IMU step where a new range arrives, the latest range of each anchor no older than
``max_age`` is used; with at least ``min_anchors`` of them the position minimises
``Σ_i ρ(|p − a_i| − r_i)`` (ρ: Cauchy loss, robust to NLOS ranges) by damped, iteratively
reweighted Gauss–Newton started from the previous fix.  Pure JAX (one ``lax.scan``), so it jits, vmaps and differentiates like the filters.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxnav.flight import Flight, bucket_length, head, pad_steps, pad_times


class Fixes(NamedTuple):
    """Multilateration output on the IMU grid.

    position : (T, 3) [m], the latest fix (held between epochs).
    valid : (T,) bool, a fresh fix was computed at this step.
    n_used : (T,) int, anchors used.  residual_rms : (T,) robustly weighted RMS residual [m].
    common_bias : (T,) [m], the shared range offset (zeros unless ``common_bias=True``).
    """

    position: Array
    valid: Array
    n_used: Array
    residual_rms: Array
    common_bias: Array


def _solve(p, anchors, r, w, iters: int, damping: float, cauchy: float = jnp.inf, bias=None):
    """Damped Gauss–Newton on Σ w_i ρ((|p − a_i| + b − r_i)); ρ quadratic, or Cauchy with scale
    ``cauchy`` [m] by iteratively reweighted least squares.  ``bias`` (scalar) is estimated jointly
    (a range offset common to all anchors) when given, else fixed at 0."""
    est_b = bias is not None
    b0 = jnp.zeros((), p.dtype) if bias is None else jnp.asarray(bias, p.dtype)

    def residual(p, b):
        d = p - anchors
        rho = jnp.sqrt(jnp.maximum(jnp.sum(d * d, -1), 1e-12))
        return d / rho[:, None], rho + b - r

    def it(c, _):
        p, b = c
        J, res = residual(p, b)
        rw = w / (1.0 + (res / cauchy) ** 2)  # IRLS weights (1 when cauchy = inf)
        if est_b:
            J = jnp.concatenate([J, jnp.ones_like(J[:, :1])], 1)
        JW = J * rw[:, None]
        A = JW.T @ J + damping * jnp.eye(J.shape[1], dtype=p.dtype)
        step = jnp.linalg.solve(A, JW.T @ res)
        return (p - step[:3], b - step[3] if est_b else b), None

    (p, b), _ = jax.lax.scan(it, (p, b0), None, length=iters)
    _, res = residual(p, b)
    rw = w / (1.0 + (res / cauchy) ** 2)
    rms = jnp.sqrt(jnp.sum(rw * res * res) / jnp.maximum(jnp.sum(rw), 1e-12))
    return p, b, rms


def multilaterate(
    flight: Flight,
    p_start: Array | None = None,
    max_age: float = 0.15,
    min_anchors: int = 4,
    iters: int = 15,
    damping: float = 1e-6,
    cauchy: float = 0.3,
    common_bias: bool = False,
) -> Fixes:
    """Least-squares fixes over a flight (see module docstring).

    The scan runs over the flight padded to :func:`jaxnav.flight.bucket_length` with steps that
    hold no range (no fix is made there, and the fixes of the real steps are causal), so that
    flights of similar length share one compiled program; the fixes are cut back to ``T``.

    Parameters
    ----------
    flight : the flight (ranges on the IMU grid).
    p_start : (3,) first guess [m]; default: anchor centroid, 1 m below the lowest anchor
        when the anchors are nearly coplanar in z (z spread < 1 m).  With coplanar anchors every
        fix is kept on the side of the anchor plane where ``p_start`` lies (mirror ambiguity).
    max_age : oldest range [s] combined into one epoch.
    min_anchors : fewest anchors for a fix (4 resolves 3-D position without a prior).
    cauchy : scale [m] of the Cauchy loss that down-weights NLOS ranges (``inf``: plain least
        squares).  One blocked anchor (a +1…2.5 m range on the floor, say) then moves the fix by
        centimetres instead of decimetres.
    common_bias : also estimate one range offset shared by all anchors (antenna delay), carried
        from epoch to epoch; needs one more anchor than ``min_anchors`` to be meaningful.
    """
    T = flight.t.shape[0]
    L = bucket_length(T)
    dtype = flight.anchors.dtype
    steps = (pad_times(flight.t, 0, L), pad_steps(flight.ranges, 0, L), pad_steps(flight.range_mask, 0, L))
    scalars = tuple(jnp.asarray(v, dtype) for v in (max_age, damping, cauchy))
    fixes = _multilaterate(flight.anchors, *steps, p_start, *scalars, min_anchors, iters, common_bias)
    return head(fixes, T)


@partial(jax.jit, static_argnames=("min_anchors", "iters", "common_bias"))
def _multilaterate(anchors, t, ranges, range_mask, p_start, max_age, damping, cauchy, min_anchors, iters, common_bias):
    """:func:`multilaterate` on the (padded) time grid ``t`` (T,), ``ranges`` and ``range_mask`` (T, M)."""
    dtype = anchors.dtype
    M = anchors.shape[0]
    if p_start is None:
        c = jnp.mean(anchors, 0)
        spread_z = jnp.max(anchors[:, 2]) - jnp.min(anchors[:, 2])
        z0 = jnp.where(spread_z < 1.0, jnp.min(anchors[:, 2]) - 1.0, c[2])
        p_start = c.at[2].set(z0)

    z_plane = jnp.mean(anchors[:, 2])
    coplanar = (jnp.max(anchors[:, 2]) - jnp.min(anchors[:, 2])) < 1.0
    side = jnp.sign(p_start[2] - z_plane)

    def step(carry, inp):
        p_prev, b_prev, last_r, last_t = carry
        t, z, m = inp
        last_r = jnp.where(m, z, last_r)
        last_t = jnp.where(m, t, last_t)
        fresh = (t - last_t) <= max_age
        n = jnp.sum(fresh)
        w = fresh.astype(dtype)
        new = jnp.any(m) & (n >= min_anchors)
        b_in = b_prev if common_bias else None

        def solve(_):
            p_new, b_new, rms = _solve(p_prev, anchors, last_r, w, iters, damping, cauchy, b_in)
            # Nearly coplanar anchors leave a mirror ambiguity about their plane: take the side of
            # the first guess (below ceiling-mounted anchors) by re-solving from the reflection.
            flip = coplanar & ((p_new[2] - z_plane) * side < 0)
            p_ref = p_new.at[2].set(2 * z_plane - p_new[2])

            def mirror(_):
                p_alt, b_alt, rms_alt = _solve(p_ref, anchors, last_r, w, iters, damping, cauchy, b_in)
                # if the re-solve climbs back over the plane, keep the mirror image itself (for
                # nearly coplanar anchors it fits the ranges almost as well)
                alt_ok = (p_alt[2] - z_plane) * side >= 0
                return jnp.where(alt_ok, p_alt, p_ref), jnp.where(alt_ok, b_alt, b_new), jnp.where(alt_ok, rms_alt, rms)

            return jax.lax.cond(flip, mirror, lambda _: (p_new, b_new, rms), None)

        # the solves run only at the steps where a fix is made (a real branch for one flight; a
        # select of both under a vmap over flights): most IMU steps hold no new range
        p_new, b_new, rms = jax.lax.cond(new, solve, lambda _: (p_prev, b_prev, jnp.zeros((), dtype)), None)
        ok = new & jnp.all(jnp.isfinite(p_new)) & jnp.isfinite(b_new)
        p = jnp.where(ok, p_new, p_prev)
        b = jnp.where(ok, b_new, b_prev)
        return (p, b, last_r, last_t), (p, ok, n, jnp.where(ok, rms, 0.0), b)

    init = (p_start.astype(dtype), jnp.zeros((), dtype), jnp.zeros(M, dtype), jnp.full(M, -jnp.inf, dtype))
    _, (pos, ok, n, rms, b) = jax.lax.scan(step, init, (t.astype(dtype), ranges.astype(dtype), range_mask))
    return Fixes(pos, ok, n, rms, b)


def static_fix(
    flight: Flight, t_end: float, p_start: Array | None = None, iters: int = 30, cauchy: float = 0.3
) -> tuple[np.ndarray, int, int]:
    """One robust position fix from every range taken while the vehicle stands still.

    Sparse ranging (MILUV: about one range per second in all) never holds four fresh ranges in
    one epoch, but a vehicle that stands still for its first seconds sees the same position in
    all of them: every range with ``t ≤ t_end`` becomes one row of a single Cauchy-weighted
    Gauss–Newton solve (:func:`_solve`), the anchor-plane mirror resolved as in
    :func:`multilaterate`.  The tag lever arms are left out (the yaw is unknown at rest); they
    bias the fix by at most their length.

    Returns ``(p (3,) [m], ranges used, distinct range columns used)``; p is NaN when fewer than
    4 distinct columns are in the window.
    """
    t = np.asarray(flight.t)
    mask = np.asarray(flight.range_mask) & (t <= t_end)[:, None]
    k, j = np.nonzero(mask)
    anchors_all = np.asarray(flight.anchors)
    n_cols = len(np.unique(j))
    if n_cols < 4:
        return np.full(3, np.nan), int(k.size), n_cols
    a = jnp.asarray(anchors_all[j])
    r = jnp.asarray(np.asarray(flight.ranges)[k, j])
    w = jnp.ones(k.size, a.dtype)
    if p_start is None:
        c = jnp.mean(jnp.asarray(anchors_all), 0)
        spread_z = anchors_all[:, 2].max() - anchors_all[:, 2].min()
        p_start = c.at[2].set(anchors_all[:, 2].min() - 1.0 if spread_z < 1.0 else c[2])
    p, _, _ = _solve(jnp.asarray(p_start, a.dtype), a, r, w, iters, 1e-6, cauchy)
    z_plane = anchors_all[:, 2].mean()
    if anchors_all[:, 2].max() - anchors_all[:, 2].min() < 1.0 and (p[2] - z_plane) * (p_start[2] - z_plane) < 0:
        p = p.at[2].set(2 * z_plane - p[2])
        p, _, _ = _solve(p, a, r, w, iters, 1e-6, cauchy)
    return np.asarray(p, float), int(k.size), n_cols


#: anchors flatter than this (smallest / largest singular value of their centred positions) leave
#: the height across their plane weakly observed (docs/reliability.md §4)
FLAT_ANCHORS = 0.1


def anchor_flatness(anchors) -> float:
    """How far the anchors are from one plane: the smallest over the largest singular value of the
    centred anchor positions (M, 3) [m] (0: coplanar; 1 for a cube's corners).  NaN for
    fewer than 3 distinct anchors."""
    A = np.unique(np.asarray(anchors, float).reshape(-1, 3), axis=0)
    if A.shape[0] < 3:
        return float("nan")
    s = np.linalg.svd(A - A.mean(0), compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else float("nan")


def mirror_note(flight: Flight, uses_height: bool) -> str | None:
    """A one-line warning when the anchors are nearly coplanar (:func:`anchor_flatness` below
    ``FLAT_ANCHORS``) and the run has no height readings (``uses_height`` False): the ranges then
    fit the position mirrored through the anchors' plane almost as well as the true one, and a
    filter whose height reaches that plane can settle on the mirror with consistent-looking
    innovations (docs/reliability.md §4).  None otherwise, and for moving anchors."""
    if uses_height or flight.anchor_track is not None:
        return None
    f = anchor_flatness(flight.anchors)
    if not f < FLAT_ANCHORS:
        return None
    return (
        f"note: the anchors lie nearly in one plane (flatness {f:.3f} < {FLAT_ANCHORS}) and this run has no "
        "height readings, so the height across that plane is weakly observed and a filter can settle on its "
        "mirror image (docs/reliability.md §4); height aiding or anchors at different heights remove it"
    )
