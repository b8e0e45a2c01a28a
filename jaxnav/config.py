"""One default configuration per sensor kind (no parameter is tuned per flight).

A :class:`RunConfig` fixes everything a run needs that the data cannot tell by itself: the IMU
noise model, the range-noise floor, the innovation gate, the range-bias model and the start-up
calibration switches.  Presets (``PRESETS``) are chosen from ``meta.json["sensor_kind"]`` (the
converters write it) or ``--kind``:

``sim``        the simulator's own model (Table 1 noise, τ_b = 100 s, σ_r = 0.1 m, no range bias)
``crazyflie``  Crazyflie 2.x IMU (BMI088 logged at 33–50 Hz, propeller vibration) + LPS UWB TWR
``px4``        a PX4 / Pixhawk IMU (MPU6000-class, the paper's sensor) + DWM1000-class UWB
``generic``    conservative values for an unknown MEMS IMU and UWB system

The IMU noise values for real sensors are effective in-flight densities (vibration dominates the
white noise of a flying multirotor; a static Allan test under-states it several-fold), chosen once
per sensor kind from the physics or, for ``px4``, from the innovation likelihood of real flights
(no truth), never fitted to any flight's truth.

A noise file identified from a static log (``jaxnav allan IMU.csv --method ml --json > noise.json``,
:mod:`jaxnav.noise_ml`) replaces a preset's ``noise`` with ``jaxnav run DIR --kind KIND --noise
noise.json`` (or ``jaxnav demo --noise``); the rest of the preset is kept.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxnav.models.base import InitStd
from jaxnav.noise_model import ImuNoise, table1_mpu6000


def _noise(swa, sba, swg, sbg, tau=100.0) -> ImuNoise:
    f = lambda v: jnp.full(3, float(v))  # noqa: E731
    return ImuNoise(f(swa), f(sba), f(tau), f(swg), f(sbg), f(tau))


class RunConfig(NamedTuple):
    """Settings of a run (see module docstring).

    noise : IMU noise model.  sigma_r : range noise [m] when not calibrated from the data.

    calibrate_sigma_r : per-column σ_r from robust multilateration residuals (with ``sigma_r_floor``).

    bias : ``"none"``, ``"common"`` (one offset shared by all anchors), ``"per_anchor"`` or
        ``"shared"`` (common offset + per-column deviations with prior ``range_bias_dev``).

    range_bias0, range_bias_dev : prior 1-σ [m] of the (shared) bias and of the deviations.

    gate : χ²(1) NIS gate (``inf``: none).  huber_k, recover_after : see FilterParams.

    latency_grid : candidate UWB delays [s] searched by profile likelihood (empty: none — the
        default of every preset: on the Crazyflie flights the innovation NLL keeps falling past
        the grid's lower end, and on MILUV's 65 ranges per robot it picked 0, 20 and 100 ms on the
        three robots and made the height-aided runs worse; docs/design_notes.md).

    init : initial 1-σ.  align_s : gravity-alignment window [s].

    use_height : use the height sensor when the flight has one (``height.csv``).

    sigma_h : its noise 1-σ [m] (the χ² gate also rejects floor/obstacle jumps).

    sigma_h_length : L [m] of a height noise growing with the reading, ``σ_h (1 + z/L)``
        (``inf``: constant σ_h; :func:`jaxnav.models.augment.with_height_noise_growth`).

    accel_limit : [m/s²] specific-force magnitude beyond which IMU samples are clipped to it (the
        vehicle's thrust envelope; ``inf``: none) — see :func:`jaxnav.pipeline.clip_impacts`.

    range_gm_tau : τ [s] of a first-order Gauss–Markov range error per column (0: none), which
        takes the fraction ``range_gm_frac`` of each column's calibrated variance σ_r² (the white R
        keeps the rest; :func:`jaxnav.models.augment.with_range_gm`).

    latency_r, latency_h : ``(prior mean, prior 1-σ)`` [s] of a constant delay state of the ranges
        and of the height sensor (:func:`jaxnav.models.augment.with_latency`), or None (no state).

    zupt : zero-velocity updates (1-σ ``sigma_zupt`` [m/s] per axis) while the IMU shows the vehicle
        at rest before it moves (:func:`jaxnav.calibrate.static_duration`, less its last window);
        keeps the velocity, tilt and their correlations with the position from growing on the
        ground, where only ranges (sparse on MILUV: 0.8 Hz) would otherwise bound them.

    static_gyro_bias_sd : with a static start of at least 1 s, the mean gyro reading over it is
        removed from the gyro as its bias (:func:`jaxnav.calibrate.static_gyro_bias`) and the gyro
        bias state starts at zero with this 1-σ [rad/s] (root-sum-squared with the mean's standard
        error) instead of ``init.gyr_bias``; None: no static gyro calibration.  At rest nothing
        else observes the z-axis bias, and a 0.01 rad/s prior lets the filter explain sparse-range
        position errors by a yaw drift (MILUV, docs/design_notes.md).

    nlos_prob, nlos_mean, nlos_sd : the LOS / NLOS mixture range update (see FilterParams; the
        probability, mean [m] and 1-σ [m] of the NLOS excess length); ``nlos_prob = 0``: off.
    screen_floor_m, screen_v_max : gross-outlier screening of the ranges before every method
        (:func:`jaxnav.screening.screen_ranges`): a range farther than ``screen_floor_m +
        screen_v_max · span`` from the median of its column's neighbours is dropped and reported;
        ``screen_floor_m = inf``: no screening.
    self_calibrate : choose the range model (``bias``), the accelerometer and gyro noise and the
        initial accelerometer-bias 1-σ from the recording itself, by the likelihood of a first
        pass's range innovations (:func:`jaxnav.selfcal.self_calibrate`); on for ``generic``, the
        preset of a recording of unknown kind.
    reacquire : watch the ``eskf`` runs (:data:`jaxnav.pipeline.REACQUIRED`) for a lost lock (range
        innovations inconsistent with their predicted variance) and restart them from the most
        likely of a bank of headings and positions (:mod:`jaxnav.acquire`); costs nothing while
        lock holds.  The paper's methods run as published.
    """

    kind: str
    noise: ImuNoise
    sigma_r: float
    calibrate_sigma_r: bool
    sigma_r_floor: float
    bias: str
    range_bias0: float
    range_bias_dev: float
    gate: float
    huber_k: float
    recover_after: float
    latency_grid: tuple
    init: InitStd
    align_s: float = 0.5
    use_height: bool = True
    sigma_h: float = 0.05
    sigma_h_length: float = float("inf")
    latency_r: tuple | None = None
    latency_h: tuple | None = None
    accel_limit: float = float("inf")
    range_gm_tau: float = 0.0
    range_gm_frac: float = 0.5
    zupt: bool = True
    sigma_zupt: float = 0.01
    static_gyro_bias_sd: float | None = 1e-3
    nlos_prob: float = 0.0
    nlos_mean: float = 0.8
    nlos_sd: float = 0.5
    screen_floor_m: float = 3.0
    screen_v_max: float = 5.0
    self_calibrate: bool = False
    reacquire: bool = True


def _init(pos, vel, att_rp, att_yaw, ba, bg) -> InitStd:
    f = lambda *v: jnp.asarray(v, dtype=float)  # noqa: E731
    return InitStd(f(pos, pos, pos), f(vel, vel, vel), f(att_rp, att_rp, att_yaw), f(ba, ba, ba), f(bg, bg, bg))


PRESETS = {
    "sim": RunConfig(
        kind="sim",
        noise=table1_mpu6000(),
        sigma_r=0.1,
        calibrate_sigma_r=False,
        sigma_r_floor=0.02,
        bias="none",
        range_bias0=0.3,
        range_bias_dev=0.1,
        gate=float("inf"),
        huber_k=float("inf"),
        recover_after=float("inf"),
        latency_grid=(),
        init=_init(0.5, 0.2, 0.087, 0.35, 0.1, 0.01),
    ),
    # crazyflie: no UWB latency search or delay state (the ranges keep the IMU's time to ±20 ms; the
    # likelihood's "latency" is a model artefact, docs/design_notes.md); a ToF height delay state with
    # a 50 ± 30 ms prior (ranging time + flow-deck logging; observable in vertical motion);
    # accelerometer samples beyond 2.5 g (touchdown shocks) clipped.
    "crazyflie": RunConfig(
        kind="crazyflie",
        noise=_noise(0.05, 1e-3, 5e-3, 1e-4),
        sigma_r=0.15,
        calibrate_sigma_r=True,
        sigma_r_floor=0.03,
        bias="common",
        range_bias0=0.1,
        range_bias_dev=0.1,
        gate=16.0,
        huber_k=float("inf"),
        recover_after=2.0,
        latency_grid=(),
        init=_init(0.3, 0.05, 0.03, 0.5, 0.1, 0.01),
        sigma_h=0.03,
        accel_limit=2.5 * 9.81,
        latency_h=(0.05, 0.03),
    ),
    # px4: the accelerometer's in-flight white density 0.14 m/s²/√Hz and bias drive 0.01 m/s³/√Hz
    # (τ_b = 100 s) are the least innovation NLL (truth-free) of a 6 × 4 grid over σ_w,a
    # 0.03–0.2 and σ_b,a 3e-4–1e-2 on the three MILUV robots (docs/design_notes.md); the datasheet-like
    # values (0.05, 1e-3) are 0.22 nats per range worse and leave 0.1 m/s² of in-flight error unexplained.
    "px4": RunConfig(
        kind="px4",
        noise=_noise(0.14, 1e-2, 3e-3, 1e-4),
        sigma_r=0.15,
        calibrate_sigma_r=True,
        sigma_r_floor=0.05,
        bias="shared",
        range_bias0=0.1,
        range_bias_dev=0.1,
        gate=16.0,
        huber_k=float("inf"),
        recover_after=2.0,
        latency_grid=(),
        # initial accelerometer-bias 1-σ 0.01 m/s²: the least mixture NLL of 0.003, 0.01, 0.03 and
        # 0.1, averaged over the three MILUV robots with and without height (docs/design_notes.md)
        init=_init(0.3, 0.1, 0.03, 0.5, 0.01, 0.01),
        # the LOS / NLOS mixture with the simulator's NLOS model (20 % of the ranges longer by
        # 0.5…2 m, uniform: μ 1.25 m, 1-σ 1.5/√12 m), not fitted to MILUV; it beats the gate alone
        # on all three MILUV robots (docs/design_notes.md)
        nlos_prob=0.2,
        nlos_mean=1.25,
        nlos_sd=0.4330127018922193,
    ),
    # generic: the fewest assumptions about an unknown UWB system — one range offset common to all
    # anchors (per-anchor deviation states fit the ranges better and place the vehicle worse:
    # docs/design_notes.md) and NLOS admitted as a LOS / NLOS mixture rather than cut by the gate
    # alone (a hard gate starves a sparse-ranging filter once it drifts)
    "generic": RunConfig(
        kind="generic",
        noise=_noise(0.1, 1e-3, 0.01, 1e-4),
        sigma_r=0.2,
        calibrate_sigma_r=True,
        sigma_r_floor=0.05,
        bias="common",
        range_bias0=0.2,
        range_bias_dev=0.1,
        gate=16.0,
        huber_k=float("inf"),
        recover_after=2.0,
        latency_grid=(),
        init=_init(0.5, 0.2, 0.05, 0.5, 0.2, 0.02),
        nlos_prob=0.2,
        nlos_mean=1.25,
        nlos_sd=0.4330127018922193,
        self_calibrate=True,
    ),
}


def preset(kind: str) -> RunConfig:
    """The preset of a sensor kind (``InputError`` for an unknown kind)."""
    if kind not in PRESETS:
        from jaxnav.errors import InputError

        raise InputError(f"unknown sensor kind {kind!r}; choose from {sorted(PRESETS)}", field="--kind")
    return PRESETS[kind]


def kind_of(meta: dict | None) -> str:
    """The sensor kind of a dataset: ``meta["sensor_kind"]`` if set, else guessed from its
    ``source`` (Crazyflie → ``crazyflie``; MILUV, TIERS, PX4, Pixhawk → ``px4``), else ``generic``."""
    meta = meta or {}
    if meta.get("sensor_kind") in PRESETS:
        return meta["sensor_kind"]
    src = str(meta.get("source", "")).lower()
    if "crazyflie" in src:
        return "crazyflie"
    if any(k in src for k in ("miluv", "tiers", "px4", "pixhawk", "mavros")):
        return "px4"
    return "generic"
