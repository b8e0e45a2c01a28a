"""Initial state from the data itself (never from truth): position and velocity from the first
multilateration fixes, roll and pitch from gravity in the first accelerometer samples."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxnav import rotation as rot
from jaxnav.errors import InputError
from jaxnav.flight import Flight, imu_samples
from jaxnav.multilateration import multilaterate


class InitialGuess(NamedTuple):
    """p0 (3,) [m], v0 (3,) [m/s], q0 (4,) at ``t[0]``, and the multilateration fixes used."""

    p0: np.ndarray
    v0: np.ndarray
    q0: np.ndarray
    n_fixes: int


def gravity_alignment(accel: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """Unit quaternion whose roll/pitch put the mean specific force ``accel`` (N, 3) along +z.

    At rest an accelerometer reads ``C(q)ᵀ [0, 0, g]``, so roll = atan2(a_y, a_z) and
    pitch = atan2(−a_x, √(a_y² + a_z²)).  Yaw is unobservable from gravity and is set to ``yaw``.
    """
    a = np.mean(np.asarray(accel, float), axis=0)
    roll = np.arctan2(a[1], a[2])
    pitch = np.arctan2(-a[0], np.hypot(a[1], a[2]))
    return np.asarray(rot.quat_from_euler(jnp.asarray(roll), jnp.asarray(pitch), jnp.asarray(yaw)))


def initial_guess(flight: Flight, align_s: float = 0.5, vel_window_s: float = 2.0, yaw: float = 0.0) -> InitialGuess:
    """Initial p, v, q for a filter started at ``flight.t[0]``.

    Position: the fixes of the first ``vel_window_s`` seconds, fitted by a straight line evaluated
    at ``t[0]``, whose slope is the initial velocity.  Attitude: gravity alignment over the first
    ``align_s`` seconds with the given yaw.
    """
    fx = multilaterate(flight)
    t = np.asarray(flight.t)
    valid = np.asarray(fx.valid)
    if not valid.any():
        raise InputError("no epoch with ranges to at least 4 anchors: cannot initialise the position", field="ranges")
    t_first = t[valid][0]
    sel = valid & (t <= t_first + vel_window_s)
    tt = t[sel] - t[0]
    pp = np.asarray(fx.position)[sel]
    if sel.sum() >= 3 and np.ptp(tt) > 0:
        A = np.column_stack([np.ones_like(tt), tt])
        coef, *_ = np.linalg.lstsq(A, pp, rcond=None)
        p0, v0 = coef[0], coef[1]
    else:
        p0, v0 = pp[0], np.zeros(3)
    t_imu, acc_imu, _ = imu_samples(flight)
    n_align = max(1, int(np.searchsorted(t_imu, t_imu[0] + align_s)))
    q0 = gravity_alignment(acc_imu[:n_align], yaw)
    return InitialGuess(np.asarray(p0), np.asarray(v0), q0, int(sel.sum()))
