"""Measurement plug-ins: a sensor that the engine fuses without knowing it.

A sensor kind is a :class:`Measurement`: its name, the dimension of one reading, the prediction
``h(model, x, aux)``, its analytic Jacobian ``H(model, x, aux)`` with respect to the model's error
state, and its gating.  Its readings travel in ``Flight.readings[name]`` as :class:`Readings`
(value, covariance, mask on the flight's grid, and any per-reading ``aux``); the filter engine
(:func:`jaxnav.filter.run`) looks each name up in :data:`MEASUREMENTS` and applies the readings
present at a step after the ranges, height and zero-velocity updates, as sequential scalar EKF
updates of the whitened reading (``L⁻¹ z`` with ``R = L Lᵀ``: independent unit-variance
components, each re-linearised at the state the previous one left, the same Joseph-form
:func:`jaxnav.filter.scalar_update` as the ranges).  ``jaxnav check-jacobians`` compares every
registered measurement's ``H`` with ``jax.jacfwd`` of its ``h`` through the model's ``⊞``.

:data:`POSITION_FIX` is the one written here: a 3-D position of the body origin in the navigation
frame with its covariance (a UWB system's own tag solution, motion capture, a GNSS-like fix).
docs/extending.md walks through it as the template for a new sensor.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax.numpy as jnp
from jax import Array


class Readings(NamedTuple):
    """One sensor's readings on a flight's grid (T steps, d components).

    value : (T, d) reading [the sensor's unit].  cov : (T, d, d) its noise covariance (positive
    definite where ``mask``; ignored elsewhere).  mask : (T,) bool, a reading at that step.
    aux : optional (T, k) per-reading data the prediction needs (e.g. a reference point), or None.
    """

    value: Array
    cov: Array
    mask: Array
    aux: Optional[Array] = None


class Measurement(NamedTuple):
    """A sensor kind (static: every field hashable, so that it can key a jitted program).

    Attributes
    ----------
    name : str
        The key of its readings in ``Flight.readings`` and of :data:`MEASUREMENTS`.
    dim : int
        d, components per reading.
    predict : callable
        ``predict(model, x, aux) -> (d,)``, the predicted reading at state x; ``aux`` is the step's
        row of :attr:`Readings.aux`, or None.
    jacobian : callable
        ``jacobian(model, x, aux) -> (d, n_err)``, ``∂ predict(model, x ⊞ δ, aux)/∂δ`` at δ = 0,
        analytic.
    gate : float
        χ² gate on each whitened component's normalised innovation squared (inf: none).
    """

    name: str
    dim: int
    predict: Callable
    jacobian: Callable
    gate: float = float("inf")


def _position(model, x, aux=None):
    """The body-origin position of the state, ``model.position(x)`` (3,) [m]."""
    return model.position(x)


def _position_jac(model, x, aux=None):
    """``∂p/∂δ`` (3, n_err): the identity on the first three error coordinates — every model's
    error state starts with δp, ``x ⊞ δ`` moving the position by δp (checked for every model by
    ``jaxnav check-jacobians``)."""
    n = model.n_err
    return jnp.eye(3, n, dtype=x.dtype)


#: a 3-D position fix of the body origin (navigation frame) with its covariance
POSITION_FIX = Measurement("position", 3, _position, _position_jac)

#: the registry the engine reads: name → :class:`Measurement`
MEASUREMENTS: dict[str, Measurement] = {POSITION_FIX.name: POSITION_FIX}


def register(m: Measurement) -> Measurement:
    """Add a sensor kind to :data:`MEASUREMENTS` (its readings then go in ``Flight.readings[m.name]``)."""
    if not isinstance(m, Measurement):
        raise TypeError(f"register() takes a Measurement, got {type(m).__name__}")
    MEASUREMENTS[m.name] = m
    return m


def lookup(name: str) -> Measurement:
    """The registered :class:`Measurement` of ``name``; a clear error naming the registered ones."""
    try:
        return MEASUREMENTS[name]
    except KeyError:
        raise KeyError(
            f"Flight.readings has {name!r}, which is no registered measurement ({sorted(MEASUREMENTS)}); "
            "register it with jaxnav.measurements.register"
        ) from None


def position_readings(t_grid, t_fix, pos, cov, snap: float = 1e-9) -> Readings:
    """Position fixes on a flight's grid: each fix on the grid step at its stamp.

    Parameters
    ----------
    t_grid : (T,) the flight's grid times [s] (each fix stamp must be one of them — build the
        grid with the fixes as a stream of :func:`jaxnav.flight.reading_grid`, or give fixes at
        grid times, e.g. every k-th IMU step).
    t_fix : (K,) fix times [s].  pos : (K, 3) [m].  cov : (K, 3, 3) [m²] or (K,) / scalar 1-σ [m].

    Returns
    -------
    :class:`Readings` with (T, 3) values, (T, 3, 3) covariances and the (T,) mask.

    Raises
    ------
    ValueError
        If a fix time is not on the grid.
    """
    import numpy as np

    t_grid = np.asarray(t_grid, float)
    t_fix = np.asarray(t_fix, float).reshape(-1)
    K = t_fix.shape[0]
    pos = np.asarray(pos, float).reshape(K, 3)
    c = np.asarray(cov, float)
    if c.ndim <= 1:
        sd = np.broadcast_to(c, (K,))
        c = (sd**2)[:, None, None] * np.eye(3)[None]
    idx = np.searchsorted(t_grid, t_fix)
    idx = np.clip(idx, 0, t_grid.shape[0] - 1)
    off = np.abs(t_grid[idx] - t_fix)
    if np.any(off > snap):
        k = int(np.argmax(off))
        raise ValueError(
            f"position fix at t = {t_fix[k]:.6f} s is not on the flight's grid (nearest step {off[k]:.3g} s away): "
            "build the grid with the fix times as a reading stream"
        )
    T = t_grid.shape[0]
    value = np.zeros((T, 3))
    covs = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    mask = np.zeros(T, bool)
    value[idx], covs[idx], mask[idx] = pos, c, True
    return Readings(jnp.asarray(value), jnp.asarray(covs), jnp.asarray(mask))
