"""Start-up calibration from the data itself (never from truth).

* initial position and common range offset from robust multilateration of the first second of
  fixes; zero initial velocity when the IMU shows a static start, else the slope of the fixes;
  with sparse ranging (no epoch of 4 fresh ranges) and a static start, the position is instead
  one robust fix from every range of the static period (:func:`static_duration`,
  :func:`jaxnav.multilateration.static_fix`);
* roll and pitch by gravity alignment (:func:`jaxnav.initial.gravity_alignment`);
* a range-noise 1-σ per range column from the robust (MAD) spread of the multilateration
  residuals, de-biased for the degrees of freedom the fit absorbs;
* the UWB latency by profile likelihood: the filter is run (vmapped) on copies of the flight with
  the ranges moved earlier by each candidate delay, and the delay of least innovation NLL wins.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import filter as kf
from jaxnav.config import RunConfig
from jaxnav.errors import InputError
from jaxnav.flight import Flight, imu_samples
from jaxnav.initial import gravity_alignment
from jaxnav.multilateration import Fixes, multilaterate, static_fix


class Calibration(NamedTuple):
    """p0 (3,) [m], v0 (3,) [m/s], q0 (4,); sigma_r (M,) [m]; bias0 the common range offset [m];
    static_start (bool); n_fixes used; fixes (the multilateration run); static_s: length [s] of
    the IMU-static prefix taken as rest (:func:`static_duration`, :func:`at_rest_prefix`; 0 when
    the start is not at rest); gyro_bias0,
    gyro_bias_sem (3,) [rad/s]: the mean gyro reading over that prefix (less its last window) and
    the standard error of that mean (zeros when the prefix is shorter than 1 s)."""

    p0: np.ndarray
    v0: np.ndarray
    q0: np.ndarray
    sigma_r: np.ndarray
    bias0: float
    static_start: bool
    n_fixes: int
    fixes: Fixes
    static_s: float = 0.0
    gyro_bias0: np.ndarray = np.zeros(3)
    gyro_bias_sem: np.ndarray = np.zeros(3)

    @property
    def rest_s(self) -> float:
        """Length [s] of the rest used (zero-velocity updates, gyro bias): ``static_s`` less the
        detector's last window :data:`REST_MARGIN_S` (0 without a rest)."""
        return max(self.static_s - REST_MARGIN_S, 0.0)

    @property
    def gyro_bias_found(self) -> bool:
        """Whether the rest was long enough (≥ 1 s) for :attr:`gyro_bias0` to be an estimate."""
        return bool(np.any(np.asarray(self.gyro_bias_sem) > 0))


#: [s] the static-window length of :func:`static_duration`: motion may begin inside the last window
#: it accepted, so the rest used for zero-velocity updates and the gyro bias ends this much earlier
REST_MARGIN_S = 0.25


def static_gyro_bias(t: np.ndarray, gyro: np.ndarray, static_s: float, margin_s: float = REST_MARGIN_S):
    """Mean gyro reading [rad/s] over the static prefix ``t < t₀ + static_s − margin_s`` (at rest the
    gyro reads its bias; the Earth rate, ≤ 7.3e-5 rad/s, is below every MEMS bias) and the standard
    error of that mean, each (3,); zeros when that prefix is shorter than 1 s."""
    t = np.asarray(t)
    sel = t < t[0] + static_s - margin_s
    if static_s - margin_s < 1.0 or sel.sum() < 10:
        return np.zeros(3), np.zeros(3)
    g = np.asarray(gyro, float)[sel]
    return g.mean(0), g.std(0) / np.sqrt(sel.sum())


def is_static(accel: np.ndarray, gyro: np.ndarray, acc_std: float = 0.15, gyr_std: float = 0.03) -> bool:
    """Whether an IMU window is at rest: small spread of specific force [m/s²] and rate [rad/s]."""
    return bool(np.all(np.std(accel, 0) < acc_std) and np.all(np.std(gyro, 0) < gyr_std))


def static_duration(t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, window_s: float = REST_MARGIN_S) -> float:
    """Length [s] of the static prefix of a recording: consecutive ``window_s`` windows that
    :func:`is_static` accepts, from the first sample on (0 when the first window moves)."""
    t = np.asarray(t)
    if t.shape[0] < 4:
        return 0.0
    w = max(2, int(round(window_s / float(np.median(np.diff(t))))))
    n = 0
    for i in range(0, t.shape[0] - w + 1, w):
        if not is_static(accel[i : i + w], gyro[i : i + w]):
            break
        n = i + w
    return float(t[n - 1] - t[0]) if n else 0.0


def calibrate(flight: Flight, cfg: RunConfig, window_s: float = 1.0) -> Calibration:
    """Initial state, range noise and common offset of a flight (see module docstring)."""
    M = int(flight.anchors.shape[0])
    common = cfg.bias != "none" and M >= 5
    t = np.asarray(flight.t)
    # Sparse ranging (e.g. ~1 Hz in all): widen the window that combines ranges into one fix,
    # as far as 5 s, for the initial position only (the vehicle is assumed slow at the start).
    for max_age in (0.15, 0.5, 2.0, 5.0):
        # a common offset is only separable from the position with many simultaneous ranges
        common = common and max_age <= 0.15
        fx = multilaterate(flight, common_bias=common, max_age=max_age)
        valid = np.asarray(fx.valid)
        if valid.any():
            break
    if not valid.any():
        raise InputError(
            "no 5 s window holds ranges to 4 distinct anchors: cannot initialise the position; "
            "check that ranges.csv names at least 4 anchors",
            field="ranges",
        )
    t1 = t[valid][0]
    sel = valid & (t <= t1 + window_s)
    pos = np.asarray(fx.position)
    # the IMU's own statistics from its samples (a flight's reading steps repeat them)
    t_imu, acc_imu, gyr_imu = imu_samples(flight)
    n_align = max(2, int(np.searchsorted(t_imu, t_imu[0] + cfg.align_s)))
    acc, gyr = acc_imu[:n_align], gyr_imu[:n_align]
    static = is_static(acc, gyr)
    p0 = np.median(pos[sel], axis=0)
    t_still = static_duration(t_imu, acc_imu, gyr_imu) if static else 0.0
    if static and max_age > 0.15:
        # sparse ranging: the first "fix" mixes ranges seconds apart, possibly after take-off;
        # a vehicle standing still sees one position in all of its ranges — solve for it
        p_still, n_used, _ = static_fix(flight, t[0] + t_still)
        if np.all(np.isfinite(p_still)) and n_used >= 5:
            p0 = p_still
    if static or sel.sum() < 3:
        v0 = np.zeros(3)
    else:
        tt = t[sel] - t[0]
        A = np.column_stack([np.ones_like(tt), tt])
        coef, *_ = np.linalg.lstsq(A, pos[sel], rcond=None)
        p0, v0 = coef[0], coef[1]
    q0 = gravity_alignment(acc)
    bias = np.asarray(fx.common_bias)
    bias0 = float(np.median(bias[valid & (t <= t1 + 10.0)])) if common else 0.0
    # an offset far outside the prior is a failed fit, not an antenna delay: start from zero
    if abs(bias0) > 5.0 * cfg.range_bias0:
        bias0 = 0.0
    sigma = np.full(M, cfg.sigma_r)
    if cfg.calibrate_sigma_r:
        r = np.asarray(flight.ranges)
        mask = np.asarray(flight.range_mask)
        anchors = np.asarray(flight.anchors)
        dof = 3 + int(common)
        inflate = np.sqrt(M / max(M - dof, 1))
        for j in range(M):
            s = mask[:, j] & valid
            if s.sum() < 10:
                continue
            res = r[s, j] - np.linalg.norm(pos[s] - anchors[j], axis=1) - bias[s]
            mad = 1.4826 * np.median(np.abs(res - np.median(res)))
            sigma[j] = max(mad * inflate, cfg.sigma_r_floor)
    rest = at_rest_prefix(t_imu, gyr_imu, t_still)
    return Calibration(
        np.asarray(p0, float),
        np.asarray(v0, float),
        np.asarray(q0, float),
        sigma,
        bias0,
        static,
        int(sel.sum()),
        fx,
        rest,
        *static_gyro_bias(t_imu, gyr_imu, rest),
    )


def at_rest_prefix(
    t: np.ndarray, gyro: np.ndarray, t_still: float, onset_s: float = 1.0, max_rate: float = 0.03
) -> float:
    """``t_still`` (a :func:`static_duration`) if that prefix can be taken as *at rest*, else 0.

    A low spread of the IMU readings also holds in smooth flight (a simulated circle at constant
    speed and turn rate looks "static" for its whole length): inertial sensors cannot tell rest from
    uniform motion.  The prefix counts as rest only when the motion onset is seen (the static part
    ends at least ``onset_s`` [s] before the recording does: a take-off) and the mean rate stays
    below ``max_rate`` [rad/s] on every axis (a turning vehicle is not at rest; MEMS gyro biases
    are well below it)."""
    t = np.asarray(t)
    if t_still <= 0 or t_still > (t[-1] - t[0]) - onset_s:
        return 0.0
    sel = t <= t[0] + t_still
    if np.any(np.abs(np.asarray(gyro)[sel].mean(0)) >= max_rate):
        return 0.0
    return float(t_still)


def shift_ranges(flight: Flight, steps: int) -> Flight:
    """Move every range ``steps`` IMU steps earlier (a UWB latency of ``steps·Δt``; negative:
    later).  The rows that wrap around are emptied."""
    if steps == 0:
        return flight
    cut = slice(-steps, None) if steps > 0 else slice(0, -steps)
    r = jnp.roll(flight.ranges, -steps, axis=0).at[cut].set(0.0)
    m = jnp.roll(flight.range_mask, -steps, axis=0).at[cut].set(False)
    return flight._replace(ranges=r, range_mask=m)


def innovation_nll(est: kf.Estimates, mask, gate: float = 16.0) -> jax.Array:
    """Robust innovation negative log-likelihood ``Σ ½(log 2πS + min(NIS, gate))`` over the
    ranges present (capped so that outliers weigh the same under every hypothesis)."""
    S = jnp.where(mask, est.innovation_var, 1.0)
    return 0.5 * jnp.sum(jnp.where(mask, jnp.log(2 * jnp.pi * S) + jnp.minimum(est.nis, gate), 0.0))


def mixture_loglik(y, S, m, nlos_prob, nlos_mean, nlos_sd) -> jax.Array:
    """Per-range log-likelihood ``log[(1 − π) N(y; 0, S) + π N(y; μ, S + s²)]`` of innovations ``y``
    with variances ``S`` under the LOS / NLOS range mixture of :func:`jaxnav.filter.update`; 0
    where ``m`` is False (any shape, broadcast).  ``π = 0`` is the Gaussian term alone."""
    S = jnp.where(m, S, 1.0)
    y = jnp.where(m, y, 0.0)
    pi = jnp.asarray(nlos_prob, S.dtype)
    S1 = S + jnp.asarray(nlos_sd, S.dtype) ** 2
    l0 = jnp.log1p(-pi) - 0.5 * (jnp.log(2 * jnp.pi * S) + y * y / S)
    l1 = jnp.where(pi > 0, jnp.log(jnp.where(pi > 0, pi, 1.0)), -jnp.inf) - 0.5 * (
        jnp.log(2 * jnp.pi * S1) + (y - nlos_mean) ** 2 / S1
    )
    return jnp.where(m, jnp.logaddexp(l0, l1), 0.0)


def mixture_nll(est: kf.Estimates, mask, nlos_prob, nlos_mean, nlos_sd) -> jax.Array:
    """Innovation negative log-likelihood under the LOS / NLOS range mixture of
    :func:`jaxnav.filter.update`, ``−Σ log[(1 − π) N(y; 0, S) + π N(y; μ, S + s²)]`` over the ranges
    present (no cap: the NLOS component is what keeps an outlier's cost finite)."""
    m = jnp.asarray(mask) & (jnp.asarray(est.innovation_var) > 0)
    return -jnp.sum(mixture_loglik(est.innovation, est.innovation_var, m, nlos_prob, nlos_mean, nlos_sd))


def estimate_latency(model, params, flight: Flight, x0, P0, grid_s) -> tuple[float, dict]:
    """Profile-likelihood UWB latency [s] over ``grid_s`` (rounded to whole IMU steps).

    Returns ``(best delay [s], {delay: NLL per range})``; the filter runs are vmapped over the delays.
    A grid may hold negative delays (ranges moved later) so that a minimum at its lower end can be
    told from a boundary: on the Crazyflie flights the NLL keeps falling below 0 s (by ~0.005 nats
    per range per 75 ms, ~150 nats in all — small per range, not flat), towards delays no logged
    range can have, so a grid over [0, 100] ms returns its boundary 0 (docs/design_notes.md).
    """
    if flight.imu_step is not None:
        raise InputError(
            "the UWB latency search shifts readings by whole IMU steps, which needs readings on the IMU "
            "steps: convert with to_flight(..., placement='nearest'), or estimate the delay online with "
            "the configuration's latency_r instead of latency_grid",
            field="latency_grid",
        )
    dt = float(np.median(np.diff(np.asarray(flight.t))))
    steps = sorted({int(round(d / dt)) for d in grid_s})
    if len(steps) <= 1:
        d = steps[0] * dt if steps else 0.0
        return d, {}
    flights = [shift_ranges(flight, s) for s in steps]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *flights)

    def one(fl):
        est = kf.run(model, params, fl, x0, P0, products="dots")  # vmapped: batched dots
        return innovation_nll(est, fl.range_mask, 16.0) / jnp.maximum(jnp.sum(fl.range_mask), 1)

    nll = np.asarray(jax.jit(jax.vmap(one))(stacked))
    table = {round(s * dt, 4): float(v) for s, v in zip(steps, nll)}
    return steps[int(np.argmin(nll))] * dt, table


#: gyro rate statistics [rad/s] beyond which the units are checked against the ranges: a median
#: ``|ω|`` above 1 rad/s (57°/s all flight long) or a 95th percentile above 3 rad/s is rare for a
#: vehicle and common for a gyro logged in deg/s that is read as rad/s
GYRO_SUSPECT_MEDIAN = 1.0
GYRO_SUSPECT_P95 = 3.0


def head(flight: Flight, n: int) -> Flight:
    """The first ``n`` IMU steps of a flight (every per-step leaf cut, anchors and lever kept)."""
    keep = ("anchors", "lever_arm")
    cut: dict = {
        k: (v if k in keep or v is None else jax.tree_util.tree_map(lambda a: a[:n], v))
        for k, v in zip(flight._fields, flight)
    }
    return flight._replace(**cut)


def gyro_unit_likelihoods(model, params, flight: Flight, x0, P0, window_s: float = 60.0, gate: float = 16.0) -> dict:
    """Which gyro unit the ranges support: the robust innovation NLL per range
    (:func:`innovation_nll`) of ``model`` over the first ``window_s`` of the flight with the gyro
    as logged (``"rad/s"``) and multiplied by π/180 (``"deg/s"``).  A gyro in deg/s read as rad/s
    turns the attitude 57× too fast, which the ranges contradict within seconds; a gyro in rad/s
    scaled down loses the attitude changes the flight had.  Returns ``{unit: NLL per range}``."""
    t = np.asarray(flight.t)
    n = max(2, int(np.searchsorted(t, t[0] + window_s)))
    fl = head(flight, n)
    count = max(int(np.asarray(fl.range_mask).sum()), 1)
    out = {}
    for unit, f in (("rad/s", 1.0), ("deg/s", np.pi / 180.0)):
        est = kf.run(model, params, fl._replace(gyro=fl.gyro * f), x0, P0)
        out[unit] = float(innovation_nll(est, fl.range_mask, gate)) / count
    return out


def gyro_unit_error(gyro: np.ndarray, likelihoods, margin: float = 0.5) -> str | None:
    """The message of a gyro that reads like deg/s, or None: the rate statistics are suspicious
    (:data:`GYRO_SUSPECT_MEDIAN`, :data:`GYRO_SUSPECT_P95`) and the ranges prefer the deg/s reading
    by more than ``margin`` nats per range.  ``likelihoods`` is called only for suspicious rates
    (it returns :func:`gyro_unit_likelihoods`' dict), so an ordinary recording costs nothing."""
    w = np.linalg.norm(np.asarray(gyro, float), axis=1)
    med, p95 = float(np.median(w)), float(np.percentile(w, 95))
    if not (med > GYRO_SUSPECT_MEDIAN or p95 > GYRO_SUSPECT_P95):
        return None
    nll = likelihoods()
    if not nll["deg/s"] < nll["rad/s"] - margin:
        return None
    return (
        f"the gyro reads like deg/s: |gyro| median {med:.3g}, 95th percentile {p95:.3g} would be rad/s rates "
        f"few vehicles reach, and the ranges agree far better with gx,gy,gz x pi/180 (innovation NLL "
        f"{nll['deg/s']:.2f} against {nll['rad/s']:.2f} nats per range); gyro must be rad/s: multiply "
        'gx,gy,gz by pi/180 = 0.0174533, or declare {"units": {"gyro": "deg/s"}} in meta.json'
    )
