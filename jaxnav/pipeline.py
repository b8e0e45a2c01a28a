"""Run the paper's methods (and ours) on one flight: the job behind ``jaxnav demo`` and ``run``.

Methods
-------
uwb_only         per-epoch robust least-squares multilateration (:mod:`jaxnav.multilateration`)
basic            the basic EKF (:mod:`jaxnav.models.basic`) on raw IMU
denoised         the basic EKF on IMU denoised by SURE-Shrink (:mod:`jaxnav.denoise`)
two_level        the two-level model, consistent ("sound") configuration, on denoised IMU
two_level_paper  the two-level model as printed (+ the reset it needs), on denoised IMU
eskf             the error-state filter (:mod:`jaxnav.models.eskf`) on raw IMU
eskf_smoothed    the same, followed by the RTS smoother (:mod:`jaxnav.smooth`)

The paper's pipeline denoises first and then runs the two-level EKF (Section 4.3 reports the
two-level gain on top of the denoising gain), so both two-level methods take denoised IMU;
``two_level_raw`` is the sound two-level model on raw IMU.  All INS methods share one start-up
calibration (:mod:`jaxnav.calibrate`) and, on real data, the same range-bias model and gate of the
sensor kind's :class:`~jaxnav.config.RunConfig` — the comparison differs only in the model.
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

from jaxnav import filter as kf
from jaxnav import health as _health
from jaxnav.acquire import Reacquirer
from jaxnav.calibrate import (
    REST_MARGIN_S,
    Calibration,
    calibrate,
    estimate_latency,
    gyro_unit_error,
    gyro_unit_likelihoods,
    shift_ranges,
)
from jaxnav.config import RunConfig, preset
from jaxnav.errors import InputError
from jaxnav.flight import Flight, eval_steps, imu_samples, with_imu
from jaxnav.measurements import height_transform
from jaxnav.metrics import position_errors
from jaxnav.models import MODELS
from jaxnav.models.augment import with_height_noise_growth, with_latency, with_range_bias, with_range_gm
from jaxnav.models.base import FilterParams, Model, default_params
from jaxnav.multilateration import multilaterate
from jaxnav.screening import screen_ranges

METHODS = ("uwb_only", "basic", "denoised", "two_level", "two_level_paper", "eskf", "eskf_smoothed")
PAPER_METHODS = ("uwb_only", "basic", "denoised", "two_level", "two_level_paper")
# method -> (model name, denoised IMU?, smoothed?)
_FILTER_METHODS = {
    "basic": ("basic", False, False),
    "denoised": ("basic", True, False),
    "two_level": ("two_level", True, False),
    "two_level_raw": ("two_level", False, False),
    "two_level_paper": ("two_level_paper", True, False),
    "two_level_verbatim": ("two_level_verbatim", True, False),
    "eskf": ("eskf", False, False),
    "eskf_smoothed": ("eskf", False, True),
}
ALL_METHODS = ("uwb_only",) + tuple(_FILTER_METHODS)
#: the methods watched for a lost lock and re-acquired (``RunConfig.reacquire``, :mod:`jaxnav.acquire`);
#: the paper's methods run as published, so that the comparison with the paper stays its own
REACQUIRED = ("eskf", "eskf_smoothed")


class MethodResult(NamedTuple):
    """position (T, 3) [m]; valid (T,) where an estimate exists; estimates (filters only);
    seconds of wall time (compilation included); first_bad step (−1 if healthy); health: the
    :mod:`jaxnav.health` report dict (first bad step, time, problem, repairs); attitude (T, 4)
    body → navigation quaternion ``[w, x, y, z]`` (filters only, else None)."""

    position: np.ndarray
    valid: np.ndarray
    estimates: Optional[kf.Estimates]
    seconds: float
    first_bad: int
    health: Optional[dict] = None
    attitude: Optional[np.ndarray] = None


class RunInfo(NamedTuple):
    """What the run decided from the data: the calibration, the UWB latency [s] (and its NLL
    profile, when searched), the configuration used; ``delays``: the delay states estimated online
    (``latency_r`` / ``latency_h`` → ``{"method", "s", "sd"}``, final filter estimate of ``eskf``,
    else of the first filter method run), ``latency_s`` is then the range delay."""

    config: RunConfig
    calibration: Calibration
    latency_s: float
    latency_profile: dict
    delays: dict = {}
    repairs: tuple = ()
    self_calibration: object = None  # a jaxnav.selfcal.SelfCalibration, when the run chose its configuration


class Prepared(NamedTuple):
    """What :func:`prepare_flight` gives the filters: the prepared flight, the start-up
    calibration, the filter parameters, the UWB latency [s] and its NLL profile, ``repairs``, one
    line per change made to the data (screened ranges), for the run's report, the configuration
    the filters run with and, when it was chosen from the data, the
    :class:`~jaxnav.selfcal.SelfCalibration`."""

    flight: Flight
    calibration: Calibration
    params: FilterParams
    latency_s: float
    latency_profile: dict
    repairs: tuple = ()
    config: RunConfig | None = None
    self_calibration: object = None


def denoise_flight(flight: Flight, wavelet: str = "db4", levels: int = 2) -> Flight:
    """The flight with its IMU denoised by SURE-Shrink (eqs 7–14), per axis, offline."""
    from jaxnav.denoise import denoise_imu

    _, a, g = imu_samples(flight)  # the IMU samples themselves: the reading steps repeat them
    acc, gyr = denoise_imu(a, g, wavelet=wavelet, levels=levels)
    return with_imu(flight, acc, gyr)


def build_model(name: str, cfg: RunConfig, n_cols: int, heights: bool = False, sigma_r=None) -> Model:
    """The state model of ``name`` with the configuration's range-bias states appended, then its
    Gauss–Markov range errors (``cfg.range_gm_tau > 0`` and the calibrated ``sigma_r`` (M,) given:
    stationary 1-σ ``√frac·σ_r``; the params' white σ_r must then be :func:`white_sigma_r`), then its
    delay states (``cfg.latency_r``, ``cfg.latency_h``).  ``heights=True``: the height noise grows
    with the reading (``cfg.sigma_h_length``); the flight's heights must then be passed through
    :func:`prepare_heights`.

    The same arguments give the same :class:`~jaxnav.models.base.Model` object: the model is a
    static argument of the jitted filters, so a second run (another robot, another method on the
    same flight) reuses their compiled programs instead of tracing and compiling them again."""
    gm = cfg.range_gm_tau > 0 and sigma_r is not None
    gm_sigma = (
        tuple(float(v) for v in np.broadcast_to(np.sqrt(cfg.range_gm_frac) * np.asarray(sigma_r, float), (n_cols,)))
        if gm
        else None
    )

    def key(v):  # a latency setting, None or (prior mean, prior 1-σ), as hashable floats
        return None if v is None else tuple(float(a) for a in np.ravel(v))

    return _build_model(
        name,
        int(n_cols),
        cfg.bias,
        gm_sigma,
        float(cfg.range_gm_tau),
        key(cfg.latency_r),
        key(cfg.latency_h),
        float(cfg.sigma_h_length) if heights else None,
    )


@functools.lru_cache(maxsize=128)
def _build_model(name, n_cols, bias, gm_sigma, gm_tau, latency_r, latency_h, sigma_h_length) -> Model:
    """:func:`build_model` on hashable arguments (memoised)."""
    m = MODELS[name]
    if bias != "none":
        m = with_range_bias(m, n_cols, shared=bias == "shared", common_only=bias == "common")
    if gm_sigma is not None:
        m = with_range_gm(m, np.asarray(gm_sigma), gm_tau)
    if latency_r is not None or latency_h is not None:
        m = with_latency(m, latency_r, latency_h)
    if sigma_h_length is not None:
        m = with_height_noise_growth(m, sigma_h_length)
    return m


def white_sigma_r(cfg: RunConfig, params: FilterParams) -> FilterParams:
    """Params whose σ_r keeps only the white part ``√(1 − frac)·σ_r`` when the configuration
    carries Gauss–Markov range errors (``build_model(..., sigma_r=...)``); unchanged otherwise."""
    if cfg.range_gm_tau <= 0:
        return params
    return params._replace(sigma_r=params.sigma_r * jnp.sqrt(1.0 - cfg.range_gm_frac))


def prepare_heights(flight: Flight, cfg: RunConfig) -> Flight:
    """The flight with its heights variance-stabilised for ``build_model(..., heights=True)``
    (``φ(z) = L log(1 + z/L)``, :func:`jaxnav.measurements.height_transform`); unchanged when the
    noise does not grow (``L = inf``) or the flight has no heights."""
    if flight.height is None or not np.isfinite(cfg.sigma_h_length):
        return flight
    return flight._replace(height=height_transform(flight.height, cfg.sigma_h_length).astype(flight.height.dtype))


def mark_stationary(flight: Flight, static_s: float, margin_s: float = REST_MARGIN_S) -> Flight:
    """The flight with ``stationary`` set on the steps of its static prefix of ``static_s`` [s]
    (:attr:`jaxnav.calibrate.Calibration.static_s`) less ``margin_s`` (the detector's window: motion
    may begin inside the last window it accepted); unchanged (None) when that leaves nothing."""
    t = np.asarray(flight.t)
    if not static_s > margin_s:
        return flight._replace(stationary=None)
    return flight._replace(stationary=jnp.asarray(t < t[0] + static_s - margin_s))


def clip_impacts(flight: Flight, limit: float) -> Flight:
    """The flight with every accelerometer sample whose magnitude exceeds ``limit`` [m/s²] scaled
    down to it.  A multirotor's specific force stays within its thrust envelope (a Crazyflie's
    thrust-to-weight ratio is about 2); what the log shows beyond it are touchdown and bump shocks
    of a few ms caught by one 20–30 ms sample (2–4 g), which the INS would integrate as if they
    lasted the whole sample (+0.3…0.8 m/s at a landing)."""
    if not np.isfinite(limit):
        return flight
    a = flight.accel
    nrm = jnp.linalg.norm(a, axis=-1, keepdims=True)
    return flight._replace(accel=jnp.where(nrm > limit, a * (limit / nrm), a).astype(a.dtype))


def _delay_estimates(model: Model, est, name: str) -> dict:
    """Final estimate and 1-σ of the delay states of a filter run (``{}`` when it has none)."""
    out = {}
    for blk, a, _ in model.blocks:
        if blk in ("latency_r", "latency_h"):
            i = model.dim - (model.n_err - a)  # delay states are appended: same offset from the end
            out[blk] = {"method": name, "s": float(est.x[-1, i]), "sd": float(np.sqrt(est.P_diag[-1, a]))}
    return out


def build_params(cfg: RunConfig, cal: Calibration, dtype) -> FilterParams:
    """Filter parameters of a configuration, with the calibrated per-column range noise."""
    p = default_params(sigma_r=cfg.sigma_r, noise=cfg.noise, gate=cfg.gate, init=cfg.init)
    p = p._replace(
        sigma_r=jnp.asarray(cal.sigma_r),
        range_bias0=cfg.range_bias0,
        range_bias_dev=cfg.range_bias_dev,
        huber_k=cfg.huber_k,
        recover_after=cfg.recover_after,
        sigma_h=cfg.sigma_h,
        sigma_zupt=cfg.sigma_zupt,
        nlos_prob=cfg.nlos_prob if cfg.nlos_prob > 0 else None,
        nlos_mean=cfg.nlos_mean,
        nlos_sd=cfg.nlos_sd,
    )
    import jax

    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), p)


def initial_state(model: Model, base_dim: int, params: FilterParams, cal: Calibration, cfg: RunConfig, dtype):
    """x0, P0 of a (bias-augmented) model from the calibration; the shared bias starts at the
    common range offset that the multilateration found."""
    x0, P0 = model.init(params, jnp.asarray(cal.p0, dtype), jnp.asarray(cal.v0, dtype), jnp.asarray(cal.q0, dtype))
    if cfg.bias in ("shared", "common"):
        x0 = x0.at[base_dim].set(cal.bias0)
    elif cfg.bias == "per_anchor":
        x0 = x0.at[base_dim:].set(cal.bias0)
    return x0, P0


def check_gyro_units(flight: Flight, cfg: RunConfig, cal: Calibration, params: FilterParams) -> None:
    """Raise an :class:`~jaxnav.errors.InputError` (exit 2) when the gyro reads like deg/s: rates few
    vehicles reach, which the ranges contradict (:func:`jaxnav.calibrate.gyro_unit_error`, an
    ``eskf`` run of the first minute under both units, only for such rates)."""

    def likelihoods():
        model = MODELS["eskf"]
        dtype = flight.accel.dtype
        x0, P0 = model.init(params, jnp.asarray(cal.p0, dtype), jnp.asarray(cal.v0, dtype), jnp.asarray(cal.q0, dtype))
        return gyro_unit_likelihoods(model, params, flight, x0, P0)

    msg = gyro_unit_error(imu_samples(flight)[2], likelihoods)
    if msg is not None:
        raise InputError(msg, field="imu.csv columns gx,gy,gz")


def _prepare(flight: Flight, cfg: RunConfig, progress=None) -> Prepared:
    """The stages of :func:`prepare_flight` with one configuration, in order (see there).

    Returns a :class:`Prepared`.
    """
    dtype = flight.accel.dtype
    repairs: list[str] = []
    if not cfg.use_height:
        flight = flight._replace(height=None, height_mask=None)
    if np.isfinite(cfg.screen_floor_m):
        flight, scr = screen_ranges(flight, floor_m=cfg.screen_floor_m, v_max=cfg.screen_v_max)
        repairs += scr.messages
    cal = calibrate(flight, cfg)
    flight = clip_impacts(flight, cfg.accel_limit)
    params = build_params(cfg, cal, dtype)
    check_gyro_units(flight, cfg, cal, params)
    if cfg.static_gyro_bias_sd is not None and cal.gyro_bias_found:
        flight = flight._replace(
            gyro=(flight.gyro - jnp.asarray(cal.gyro_bias0, flight.gyro.dtype)).astype(flight.gyro.dtype)
        )
        sd = np.sqrt(cal.gyro_bias_sem**2 + cfg.static_gyro_bias_sd**2)
        params = params._replace(init=params.init._replace(gyr_bias=jnp.asarray(sd, dtype)))
    latency = 0.0
    profile: dict = {}
    if cfg.latency_grid:
        if progress is not None:
            progress("latency")
        ref = build_model("two_level", cfg, int(flight.anchors.shape[0]))
        x0, P0 = initial_state(ref, MODELS["two_level"].dim, params, cal, cfg, dtype)
        latency, profile = estimate_latency(ref, params, flight, x0, P0, cfg.latency_grid)
        dt = float(np.median(np.diff(np.asarray(flight.t))))
        flight = shift_ranges(flight, int(round(latency / dt)))
    flight = prepare_heights(flight, cfg)
    flight = mark_stationary(flight, cal.static_s if cfg.zupt else 0.0)
    return Prepared(flight, cal, params, latency, profile, tuple(repairs), cfg)


def prepare_flight(flight: Flight, cfg: RunConfig, progress=None) -> Prepared:
    """Everything a run does to a flight before its filters, shared by :func:`run_methods` and
    :func:`jaxnav.sweep.prepare` so that sweeps and tuning see the same data, as one list of
    stages (:func:`_prepare`): drop the heights when the configuration does not use them,
    gross-outlier screening of the ranges (:func:`jaxnav.screening.screen_ranges`), start-up
    calibration (:func:`jaxnav.calibrate.calibrate`, on the raw IMU), shock clipping
    (:func:`clip_impacts`), the configuration's parameters, the gyro unit check
    (:func:`check_gyro_units`), the static gyro bias removed (``cfg.static_gyro_bias_sd``), the
    profile-likelihood UWB latency and range shift (when the preset searches one), the height
    transform (:func:`prepare_heights`) and the zero-velocity steps (:func:`mark_stationary`,
    ``cfg.zupt``); then, with ``cfg.self_calibrate``, self-calibration
    (:func:`jaxnav.selfcal.self_calibrate`) and the stages again with the chosen configuration.

    Returns a :class:`Prepared` (``config``: the configuration the filters run with).
    """
    if not cfg.self_calibrate:
        return _prepare(flight, cfg, progress)
    from jaxnav.selfcal import self_calibrate

    if progress is not None:
        progress("self-calibration")
    sc = self_calibrate(flight, cfg)
    return _prepare(flight, sc.config, progress)._replace(self_calibration=sc)


def run_methods(
    flight: Flight, methods=METHODS, cfg: RunConfig | None = None, progress=None, health: str = "report"
) -> tuple[dict[str, MethodResult], RunInfo]:
    """Run each method on ``flight`` with one configuration (default: the simulator's preset).

    ``progress`` is an optional callable ``progress(method_name)`` called before each method.
    ``health`` is the policy for a run that goes bad (non-finite, or a covariance that is not
    positive semi-definite): ``"report"`` (default; ``MethodResult.health`` says where),
    ``"raise"`` (:class:`~jaxnav.errors.FilterHealthError`) or ``"repair"`` (covariance reset at the
    bad step); see :mod:`jaxnav.health`.  With ``cfg.reacquire`` the methods of :data:`REACQUIRED`
    are also watched for a lost lock and re-acquired (:mod:`jaxnav.acquire`); each restart is in
    ``MethodResult.health["repairs"]``.
    Returns ``(results by method, RunInfo)``.
    """
    _health.check_policy(health)
    cfg = preset("sim") if cfg is None else cfg
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown:
        raise InputError(f"unknown method(s) {unknown}; choose from {list(ALL_METHODS)}", field="--methods")
    dtype = flight.accel.dtype
    M = int(flight.anchors.shape[0])
    prep = prepare_flight(flight, cfg, progress)
    flight, cal, params, latency, profile, repairs = prep[:6]
    cfg = cfg if prep.config is None else prep.config  # self-calibration may have chosen it
    denoised = None
    delays: dict = {}
    out = {}
    for name in methods:
        if progress is not None:
            progress(name)
        t0 = time.perf_counter()
        if name == "uwb_only":
            fx = multilaterate(flight, common_bias=cfg.bias != "none" and M >= 5)
            fpos = np.asarray(fx.position)
            valid, hrep = _health.check_positions(fpos, np.asarray(fx.valid), flight.t, policy=health, name=name)
            out[name] = MethodResult(fpos, valid, None, time.perf_counter() - t0, -1, hrep)
            continue
        model_name, use_denoised, smoothed = _FILTER_METHODS[name]
        model = build_model(model_name, cfg, M, heights=True, sigma_r=cal.sigma_r)
        if use_denoised and denoised is None:
            denoised = denoise_flight(flight)
        fl = denoised if use_denoised and denoised is not None else flight
        x0, P0 = initial_state(model, MODELS[model_name].dim, params, cal, cfg, dtype)
        run_params = white_sigma_r(cfg, params)
        T = int(fl.t.shape[0])
        fl = _health.pad_to_bucket(fl)  # flights of similar length share their compiled programs
        relock = None
        if cfg.reacquire and name in REACQUIRED:

            def make_state(p, v, q, model=model, base=MODELS[model_name].dim):
                return initial_state(model, base, params, cal._replace(p0=p, v0=v, q0=q), cfg, dtype)

            relock = Reacquirer(model, run_params, fl, make_state, cal.fixes)
        est, pos, bad, hrep, att = _health.run_filter(
            model, run_params, fl, x0, P0, policy=health, name=name, smoothed=smoothed, reacquire=relock
        )
        est, pos, att = _health.head((est, pos, att), T)
        pos, att = np.asarray(pos), None if att is None else np.asarray(att)  # host arrays, as documented
        hrep["n_steps"] = T
        out[name] = MethodResult(pos, np.ones(pos.shape[0], bool), est, time.perf_counter() - t0, bad, hrep, att)
        if (not delays or name == "eskf") and est is not None and bad < 0:
            delays = _delay_estimates(model, est, name) or delays
    if "latency_r" in delays:
        latency = delays["latency_r"]["s"]
    return out, RunInfo(cfg, cal, latency, profile, delays, repairs, prep.self_calibration)


def summarize(flight: Flight, results: dict[str, MethodResult]) -> dict:
    """Error statistics of each method against the flight's truth: a filter's at the IMU steps
    where truth is valid (:func:`jaxnav.flight.eval_steps`), multilateration's at its fixes."""
    if flight.truth_pos is None:
        return {name: {"seconds": r.seconds, "healthy": r.first_bad < 0} for name, r in results.items()}
    truth = np.asarray(flight.truth_pos)
    tv = eval_steps(flight)
    # multilateration fixes exist at reading steps only: they are evaluated where they are
    tv_fix = eval_steps(flight._replace(imu_step=None))
    rows = {}
    for name, r in results.items():
        s = position_errors(r.position, truth, r.valid & (tv if r.estimates is not None else tv_fix))
        s["seconds"] = r.seconds
        s["healthy"] = r.first_bad < 0
        if r.first_bad >= 0:
            s["first_bad_step"] = r.first_bad
        rows[name] = s
    return rows
