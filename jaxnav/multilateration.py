"""UWB-only positioning: per-epoch least-squares multilateration (the ``uwb_only`` method).

At every IMU step where a new range arrives, the latest range of each anchor no older than
``max_age`` is used; with at least ``min_anchors`` of them the position minimises
``Σ_i (|p − a_i| − r_i)²`` by damped Gauss–Newton (Levenberg–Marquardt) started from the
previous fix.  Pure JAX (one ``lax.scan``), so it jits, vmaps and differentiates like the filters.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxnav.flight import Flight


class Fixes(NamedTuple):
    """Multilateration output on the IMU grid.

    position : (T, 3) [m], the latest fix (held between epochs).
    valid : (T,) bool, a fresh fix was computed at this step.
    n_used : (T,) int, anchors used.  residual_rms : (T,) [m].
    """

    position: Array
    valid: Array
    n_used: Array
    residual_rms: Array


def _solve(p, anchors, r, w, iters: int, damping: float):
    def it(p, _):
        d = p - anchors
        rho = jnp.sqrt(jnp.maximum(jnp.sum(d * d, -1), 1e-12))
        J = d / rho[:, None]
        res = (rho - r) * w
        JW = J * w[:, None]
        A = JW.T @ JW + damping * jnp.eye(3, dtype=p.dtype)
        step = jnp.linalg.solve(A, JW.T @ res)
        return p - step, None

    p, _ = jax.lax.scan(it, p, None, length=iters)
    d = p - anchors
    res = (jnp.sqrt(jnp.sum(d * d, -1)) - r) * w
    return p, jnp.sqrt(jnp.sum(res * res) / jnp.maximum(jnp.sum(w), 1.0))


@partial(jax.jit, static_argnames=("min_anchors", "iters"))
def multilaterate(flight: Flight, p_start: Array | None = None, max_age: float = 0.15,
                  min_anchors: int = 4, iters: int = 15, damping: float = 1e-6) -> Fixes:
    """Least-squares fixes over a flight (see module docstring).

    Parameters
    ----------
    flight : the flight (ranges on the IMU grid).
    p_start : (3,) first guess [m]; default: anchor centroid, 1 m below the lowest anchor
        when the anchors are nearly coplanar in z (z spread < 1 m).  With coplanar anchors every
        fix is kept on the side of the anchor plane where ``p_start`` lies (mirror ambiguity).
    max_age : oldest range [s] combined into one epoch.
    min_anchors : fewest anchors for a fix (4 resolves 3-D position without a prior).
    """
    anchors = flight.anchors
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
        p_prev, last_r, last_t = carry
        t, z, m = inp
        last_r = jnp.where(m, z, last_r)
        last_t = jnp.where(m, t, last_t)
        fresh = (t - last_t) <= max_age
        n = jnp.sum(fresh)
        w = fresh.astype(dtype)
        new = jnp.any(m) & (n >= min_anchors)
        p_new, rms = _solve(p_prev, anchors, last_r, w, iters, damping)
        # Nearly coplanar anchors leave a mirror ambiguity about their plane: take the side of
        # the first guess (below ceiling-mounted anchors) by re-solving from the reflection.
        flip = coplanar & ((p_new[2] - z_plane) * side < 0)
        p_ref = p_new.at[2].set(2 * z_plane - p_new[2])
        p_alt, rms_alt = _solve(p_ref, anchors, last_r, w, iters, damping)
        # if the re-solve climbs back over the plane, keep the mirror image itself (for nearly
        # coplanar anchors it fits the ranges almost as well)
        alt_ok = (p_alt[2] - z_plane) * side >= 0
        p_new = jnp.where(flip, jnp.where(alt_ok, p_alt, p_ref), p_new)
        rms = jnp.where(flip & alt_ok, rms_alt, rms)
        ok = new & jnp.all(jnp.isfinite(p_new))
        p = jnp.where(ok, p_new, p_prev)
        return (p, last_r, last_t), (p, ok, n, jnp.where(ok, rms, 0.0))

    init = (p_start.astype(dtype), jnp.zeros(M, dtype), jnp.full(M, -jnp.inf, dtype))
    _, (pos, ok, n, rms) = jax.lax.scan(step, init, (flight.t.astype(dtype), flight.ranges.astype(dtype),
                                                      flight.range_mask))
    return Fixes(pos, ok, n, rms)
