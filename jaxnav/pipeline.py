"""Run the paper's methods (and ours) on one flight: the job behind ``jaxnav demo`` and ``run``.

Methods
-------
uwb_only         per-epoch least-squares multilateration (:mod:`jaxnav.multilateration`)
basic            the basic EKF (:mod:`jaxnav.models.basic`) on raw IMU
denoised         the basic EKF on IMU denoised by SURE-Shrink (:mod:`jaxnav.denoise`)
two_level        the two-level model, consistent ("sound") configuration, on denoised IMU
two_level_paper  the two-level model as printed (+ the reset it needs), on denoised IMU

The paper's pipeline denoises first and then runs the two-level EKF (Section 4.3: the two-level
gain is reported on top of the denoising gain), so both two-level methods take denoised IMU.
"""
from __future__ import annotations

import time
from typing import NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

from jaxnav import filter as kf
from jaxnav.flight import Flight
from jaxnav.initial import initial_guess
from jaxnav.metrics import position_errors
from jaxnav.models import MODELS
from jaxnav.models.base import FilterParams, default_params
from jaxnav.multilateration import multilaterate

METHODS = ("uwb_only", "basic", "denoised", "two_level", "two_level_paper")
_FILTER_METHODS = {
    "basic": ("basic", False),
    "denoised": ("basic", True),
    "two_level": ("two_level", True),
    "two_level_raw": ("two_level", False),
    "two_level_paper": ("two_level_paper", True),
    "two_level_verbatim": ("two_level_verbatim", True),
}
ALL_METHODS = ("uwb_only",) + tuple(_FILTER_METHODS)


class MethodResult(NamedTuple):
    """position (T, 3) [m]; valid (T,) where an estimate exists; estimates (filters only);
    seconds of wall time (compilation included); first_bad step (−1 if healthy)."""

    position: np.ndarray
    valid: np.ndarray
    estimates: Optional[kf.Estimates]
    seconds: float
    first_bad: int


def denoise_flight(flight: Flight, wavelet: str = "db4", levels: int = 2) -> Flight:
    """The flight with its IMU denoised by SURE-Shrink (eqs 7–14), per axis, offline."""
    from jaxnav.denoise import denoise_imu

    acc, gyr = denoise_imu(np.asarray(flight.accel), np.asarray(flight.gyro), wavelet=wavelet, levels=levels)
    return flight._replace(accel=jnp.asarray(acc, flight.accel.dtype), gyro=jnp.asarray(gyr, flight.gyro.dtype))


def run_methods(flight: Flight, methods=METHODS, params: FilterParams | None = None,
                progress=None) -> dict[str, MethodResult]:
    """Run each method on ``flight``; filters start from :func:`jaxnav.initial.initial_guess`.

    ``progress`` is an optional callable ``progress(method_name)`` called before each method.
    """
    params = default_params() if params is None else params
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown:
        from jaxnav.errors import InputError

        raise InputError(f"unknown method(s) {unknown}; choose from {list(ALL_METHODS)}", field="--methods")
    dtype = flight.accel.dtype
    guess = None
    denoised = None
    out = {}
    for name in methods:
        if progress is not None:
            progress(name)
        t0 = time.perf_counter()
        if name == "uwb_only":
            fx = multilaterate(flight)
            pos = np.asarray(fx.position)
            out[name] = MethodResult(pos, np.asarray(fx.valid), None, time.perf_counter() - t0, -1)
            continue
        model_name, use_denoised = _FILTER_METHODS[name]
        model = MODELS[model_name]
        if guess is None:
            guess = initial_guess(flight)
        if use_denoised and denoised is None:
            denoised = denoise_flight(flight)
        fl = denoised if use_denoised else flight
        x0, P0 = model.init(params, jnp.asarray(guess.p0, dtype), jnp.asarray(guess.v0, dtype),
                            jnp.asarray(guess.q0, dtype))
        est = kf.run(model, params, fl, x0, P0)
        pos = np.asarray(est.position)
        out[name] = MethodResult(pos, np.ones(pos.shape[0], bool), est, time.perf_counter() - t0,
                                 kf.first_unhealthy(est))
    return out


def summarize(flight: Flight, results: dict[str, MethodResult]) -> dict:
    """Error statistics of each method against the flight's truth (where truth is valid)."""
    truth = np.asarray(flight.truth_pos)
    tv = np.ones(truth.shape[0], bool) if flight.truth_valid is None else np.asarray(flight.truth_valid)
    rows = {}
    for name, r in results.items():
        s = position_errors(r.position, truth, r.valid & tv)
        s["seconds"] = r.seconds
        s["healthy"] = r.first_bad < 0
        if r.first_bad >= 0:
            s["first_bad_step"] = r.first_bad
        rows[name] = s
    return rows
