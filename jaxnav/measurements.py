"""Measurement plug-ins: a sensor that the engine fuses without knowing it.

A sensor kind is a :class:`Measurement`: its name, the dimension of one reading, the prediction
``h(model, x, aux)``, its analytic Jacobian ``H(model, x, aux)`` with respect to the model's error
state, and its gating.  Its readings travel in ``Flight.readings[name]`` as :class:`Readings`
(value, covariance, mask on the flight's grid, and any per-reading ``aux``); the filter engine
(:func:`jaxnav.filter.run`) looks each name up in :data:`MEASUREMENTS` and applies the readings
present at a step after the built-in kinds, as sequential scalar EKF updates of the whitened
reading (``L⁻¹ z`` with ``R = L Lᵀ``: independent unit-variance components, each re-linearised at
the state the previous one left, the same Joseph-form :func:`jaxnav.filter.scalar_update` as the
ranges).  ``jaxnav check-jacobians`` compares every
registered measurement's ``H`` with ``jax.jacfwd`` of its ``h`` through the model's ``⊞``.

:data:`RANGE` (UWB ranges to the anchors, one scalar update per anchor column, its own
``update``), :data:`HEIGHT` (a downward range finder) and :data:`ZUPT` (the zero-velocity update
at rest) are the built-in instances: their readings come from ``Flight`` fields and their noise
from the run's parameters, so that ``sweep`` and ``tune`` reach it.  :data:`POSITION_FIX` is the
first plug-in: a 3-D position of the body origin in the navigation frame with its covariance (a
UWB system's own tag solution, motion capture, a GNSS-like fix).
docs/extending.md walks through it as the template for a new sensor.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax.numpy as jnp
from jax import Array

from jaxnav import rotation as rot


class Readings(NamedTuple):
    """One sensor's readings on a flight's grid (T steps, d components).

    value : (T, d) reading [the sensor's unit].  cov : (T, d, d) its noise covariance (positive
    definite where ``mask``; ignored elsewhere).  mask : (T,) bool, a reading at that step.
    aux : optional (T, k) per-reading data the prediction needs (e.g. a reference point), or None.
    """

    value: Array
    cov: Optional[Array]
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
    gate : float or None
        χ² gate on each (whitened) component's normalised innovation squared; inf: none; None: the
        run's own gate ``FilterParams.gate``.
    variance : callable or None
        ``variance(params, aux) -> (d,)``: independent components whose noise variances come from
        the run's :class:`~jaxnav.models.base.FilterParams` (so that ``sweep``/``tune`` reach them);
        :attr:`Readings.cov` is then unused.  None: the readings carry their covariance.
    robust : bool
        Whether the run's Huber reweighting (``FilterParams.huber_k``) applies to its components.
    supports : callable or None
        ``supports(model) -> bool``: whether a state model can predict this reading (None: every
        model); a flight's readings of a kind its model does not support are not fused.
    update : callable or None
        ``update(model, params, spec, x, P, r, const, red) -> (x, P, y, S, nis, ok)``, each report
        (k,) for the k slots of a step's readings: a kind's own update of one step, where the
        engine's generic :func:`jaxnav.filter.plugin_update` does not fit (the ranges: one scalar
        update per anchor column, with the LOS / NLOS mixture).  None: the generic update.
    locks : bool
        Whether the re-acquisition clock (``FilterParams.recover_after``) watches this kind: the
        time since one of its readings was last accepted (the ranges, which hold the position).
    """

    name: str
    dim: int
    predict: Callable
    jacobian: Callable
    gate: Optional[float] = float("inf")
    variance: Optional[Callable] = None
    robust: bool = False
    supports: Optional[Callable] = None
    update: Optional[Callable] = None
    locks: bool = False


def range_and_jac(p: Array, q: Array, anchor: Array, lever: Array):
    """Range from the tag at ``p + C(q) ℓ`` to an anchor and its gradients (eqs 84, 87, 88).

    Returns ``(r, dr_dp (3,), dr_dq (4,))``.  The norm is NaN-safe at zero distance.
    """
    d = p + rot.rotate(q, lever) - anchor
    r2 = jnp.sum(d * d)
    r = jnp.sqrt(jnp.where(r2 > 0, r2, 1.0))
    u = jnp.where(r2 > 0, d / r, jnp.zeros_like(d))
    r = jnp.where(r2 > 0, r, 0.0)
    return r, u, jnp.sum(u[:, None] * rot.d_rotate_dq(q, lever), axis=0)


def height_and_jac(p: Array, q: Array):
    """Height-sensor model: a range sensor along the body −z axis over a flat floor at z = 0 reads
    ``d = p_z / C₃₃(q)`` (tilt correction; C₃₃ = q0² − q1² − q2² + q3², eq 26).

    Returns ``(d, dd_dp (3,), dd_dq (4,))``; guarded where the body is tilted beyond ~84°.
    """
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    c33 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    c = jnp.where(c33 > 0.1, c33, 0.1)
    d = p[2] / c
    dc = jnp.stack([2 * q0, -2 * q1, -2 * q2, 2 * q3]) * (c33 > 0.1)
    dd_dp = jnp.zeros(3, p.dtype).at[2].set(1.0 / c)
    return d, dd_dp, -p[2] / (c * c) * dc


def height_transform(z, length):
    """``φ(z) = L log(1 + z/L)`` for ``z ≥ 0`` (``z`` below the floor: ``φ = z``), the
    variance-stabilising transform of a height reading whose 1-σ grows like ``σ_h (1 + z/L)``
    (see :func:`jaxnav.models.augment.with_height_noise_growth`); ``φ'(z) = 1/(1 + max(z, 0)/L)``."""
    z = jnp.asarray(z)
    zp = jnp.maximum(z, 0.0)
    return jnp.where(z > 0, length * jnp.log1p(zp / length), z)


def _chain(dp: Array, Jp: Array, dq: Array, Jq: Array) -> Array:
    """``dp Jp + dq Jq`` (n_err,): a scalar reading's H by the chain rule through the model's
    ``nav_jac``, as multiply-reduces (no dot: XLA fuses them into the update, and reverse mode does
    not store them per step)."""
    return jnp.sum(dp[:, None] * Jp, axis=0) + jnp.sum(dq[:, None] * Jq, axis=0)


def observe(spec: Measurement, model, x, aux=None):
    """A reading's prediction and Jacobian at state ``x``: the sensor's own
    (``spec.predict``, ``spec.jacobian``), then the model's :class:`~jaxnav.models.base.Term` s of
    that kind in order (states the model carries for the sensor).

    Returns ``(h (d,), H (d, n_err))``."""
    h, H = spec.predict(model, x, aux), spec.jacobian(model, x, aux)
    for term in model.terms:
        if term.kind == spec.name:
            h, H = term.apply(x, aux, h, H)
    return h, H


def _position(model, x, aux=None):
    """The position (3,) [m] of the fixed point: the body origin ``p``, or with a lever arm
    ``aux = ℓ`` (3,) [m, body frame] the point ``p + C(q) ℓ`` (a tag, a marker, an antenna)."""
    p = model.position(x)
    return p if aux is None else p + rot.rotate(model.attitude(x), aux.astype(x.dtype))


def _position_jac(model, x, aux=None):
    """(3, n_err) by the chain rule through the model's ``nav_jac``: ``Jp`` (and
    ``∂(C(q) ℓ)/∂q · Jq`` with a lever arm)."""
    Jp, _, Jq = model.nav_jac(x)
    if aux is None:
        return Jp
    return Jp + rot.matmul_small(rot.d_rotate_dq(model.attitude(x), aux.astype(x.dtype)), Jq)


#: a 3-D position fix (navigation frame) with its covariance, of the body origin or, with a lever
#: arm in :attr:`Readings.aux` (:func:`position_readings`), of a point fixed to the body
POSITION_FIX = Measurement("position", 3, _position, _position_jac)


def _range(model, x, aux):
    anchor, lever, _ = aux
    return range_and_jac(model.position(x), model.attitude(x), anchor, lever)[0][None]


def _range_jac(model, x, aux):
    anchor, lever, _ = aux
    _, dp, dq = range_and_jac(model.position(x), model.attitude(x), anchor, lever)
    Jp, _, Jq = model.nav_jac(x)
    return _chain(dp, Jp, dq, Jq)[None]


def _range_update(model, params, spec, x, P, r: Readings, const, red=None):
    """The ranges of one step: :func:`jaxnav.filter.update` (one scalar update per anchor
    column in turn).  r.value / r.mask (M,); r.cov (M,) per-range 1-σ [m] or None; r.aux (M, 3)
    anchor positions at this step (moving anchors) or None; const = (anchors (M, 3), lever (M, 3))."""
    from jaxnav.filter import update

    anchors, lever = const
    a = anchors if r.aux is None else r.aux.astype(x.dtype)
    sd = None if r.cov is None else r.cov
    return update(model, params, x, P, r.value.astype(x.dtype), r.mask, a, lever, red, sd)


#: UWB ranges to the flight's anchors (eq 84, from the tag at ``p + C(q) ℓ``; H eqs 86–88 through
#: the model's ``nav_jac``): readings ``Flight.ranges`` / ``range_mask`` (T, M), aux
#: ``(anchor, lever, column)``, per-range 1-σ ``Flight.range_sd`` or ``FilterParams.sigma_r``,
#: moving anchors ``Flight.anchor_track``; the run's χ² gate, Huber weight and LOS / NLOS mixture;
#: one scalar update per column (its own ``update``); the re-acquisition clock watches it.
RANGE = Measurement("range", 1, _range, _range_jac, gate=None, robust=True, update=_range_update, locks=True)


def _height(model, x, aux=None):
    return height_and_jac(model.position(x), model.attitude(x))[0][None]


def _height_jac(model, x, aux=None):
    _, dp, dq = height_and_jac(model.position(x), model.attitude(x))
    Jp, _, Jq = model.nav_jac(x)
    return _chain(dp, Jp, dq, Jq)[None]


def _height_var(params, aux=None):
    return jnp.reshape(jnp.asarray(params.height.sigma_h) ** 2, (1,))


#: the height sensor (a downward range finder, :func:`height_and_jac`), readings
#: ``Flight.height`` / ``height_mask``: σ ``FilterParams.sigma_h``, the run's χ² gate and Huber weight
HEIGHT = Measurement("height", 1, _height, _height_jac, gate=None, variance=_height_var, robust=True)


def _velocity(model, x, aux=None):
    return model.velocity(x)


def _velocity_jac(model, x, aux=None):
    return model.nav_jac(x)[1]


def _zupt_var(params, aux=None):
    s = jnp.asarray(params.zupt.sigma_zupt)
    return jnp.broadcast_to(s * s, (3,))


#: the zero-velocity update at the steps ``Flight.stationary`` marks (reading v = 0, σ
#: ``FilterParams.sigma_zupt`` per axis): a known state, not a sensor, so never gated or reweighted
ZUPT = Measurement("zupt", 3, _velocity, _velocity_jac, gate=float("inf"), variance=_zupt_var)

#: the kinds whose readings the engine builds from ``Flight`` fields, in the order they are fused
BUILTIN = (RANGE, HEIGHT, ZUPT)

#: the registry the engine reads: name → :class:`Measurement`
MEASUREMENTS: dict[str, Measurement] = {m.name: m for m in (*BUILTIN, POSITION_FIX)}


def flight_readings(model, flight, dtype=None) -> tuple[tuple[Measurement, Readings, object], ...]:
    """The readings a run of ``model`` fuses at each step, in order: the built-in kinds from the
    flight's fields (:data:`RANGE` from ``ranges``/``range_mask``, :data:`HEIGHT` from
    ``height``/``height_mask``, :data:`ZUPT` from ``stationary``), then ``flight.readings`` by
    name; a kind the model does not support is left out.

    Returns ``((Measurement, Readings, const), ...)``: ``Readings`` with a leading time axis,
    ``const`` the kind's constants of the whole flight (the ranges: anchors and lever arm, (M, 3)
    each, in ``dtype``; None for the others)."""
    dtype = flight.accel.dtype if dtype is None else dtype
    anchors = flight.anchors.astype(dtype)
    lever = jnp.zeros(3, dtype) if flight.lever_arm is None else flight.lever_arm.astype(dtype)
    out: list = [
        (
            RANGE,
            Readings(flight.ranges, flight.range_sd, flight.range_mask, flight.anchor_track),
            (anchors, jnp.broadcast_to(lever, anchors.shape)),
        )
    ]
    if flight.height is not None:
        out.append((HEIGHT, Readings(flight.height[:, None], None, flight.height_mask), None))
    if flight.stationary is not None:
        T = flight.stationary.shape[0]
        out.append((ZUPT, Readings(jnp.zeros((T, 3), dtype), None, flight.stationary), None))
    for name in sorted(flight.readings or {}):
        if name in {m.name for m in BUILTIN}:
            raise ValueError(
                f"Flight.readings[{name!r}]: {name!r} is built from the flight's own fields; "
                f"give those fields instead, or register the sensor under another name"
            )
        out.append((lookup(name), flight.readings[name], None))
    return tuple((m, r, c) for m, r, c in out if m.supports is None or m.supports(model))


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


def position_readings(t_grid, t_fix, pos, cov, snap: float = 1e-9, lever=None) -> Readings:
    """Position fixes on a flight's grid: each fix on the grid step at its stamp.

    Parameters
    ----------
    t_grid : (T,) the flight's grid times [s] (each fix stamp must be one of them — build the
        grid with the fixes as a stream of :func:`jaxnav.flight.reading_grid`, or give fixes at
        grid times, e.g. every k-th IMU step).
    t_fix : (K,) fix times [s].  pos : (K, 3) [m].  cov : (K, 3, 3) [m²] or (K,) / scalar 1-σ [m].
    lever : (3,) [m] or None: the fixed point in the body frame (the fix is of ``p + C(q) ℓ``);
        None: the body origin.

    Returns
    -------
    :class:`Readings` with (T, 3) values, (T, 3, 3) covariances, the (T,) mask and, with a lever
    arm, ``aux`` (T, 3) holding it.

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
    aux = None if lever is None else jnp.asarray(np.broadcast_to(np.asarray(lever, float).reshape(3), (T, 3)))
    return Readings(jnp.asarray(value), jnp.asarray(covs), jnp.asarray(mask), aux)
