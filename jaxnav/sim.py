"""Simulated UAV flights (pure JAX: deterministic per PRNG key, ``vmap`` over keys).

The paper-like set-up of Section 4.1: a UAV in a room with 4 UWB anchors in the corners at about
1.8 m (the TIERS ``anchors_in_room_corners`` geometry), a 100 Hz MEMS IMU with the Table 1 noise
(white σ_w and Gauss–Markov bias σ_b, τ_b per axis, eqs 18–20) and 10 Hz ranges with noise σ_r.

Truth is generated so that the estimators' process model holds exactly: the true specific force
and angular rate come from an analytic path (quadrotor attitude: thrust along the body z axis,
slowly varying yaw), sampled at mid-step, and the true p, v, q are the discrete mechanization
(eqs 70–72) of those samples.  The IMU reads the truth plus errors, ``a_m = a + b_a + n_a`` (so the
paper's δa = a − a_m of eq 34 is ``−(b_a + n_a)``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxnav import rotation as rot
from jaxnav.flight import Flight
from jaxnav.mechanization import GRAVITY, gravity_vector, ins_step
from jaxnav.noise_model import ImuNoise, imu_error, table1_mpu6000


class SimConfig(NamedTuple):
    """Static simulation settings (hashable).

    trajectory : ``"circle"`` (constant height) or ``"figure8"`` (3-D figure-eight with a z sine).
    duration [s], imu_rate [Hz], range_every : ranges every this many IMU steps (10 → 10 Hz).
    """

    trajectory: str = "circle"
    duration: float = 120.0
    imu_rate: float = 100.0
    range_every: int = 10


class SimParams(NamedTuple):
    """Numeric simulation parameters (arrays; vmap/grad friendly).

    noise : IMU noise (Table 1 by default).  sigma_r : range noise 1-σ [m].
    anchors : (M, 3) [m].  bias0_acc, bias0_gyr : (3,) 1-σ of the initial (turn-on) bias, which
    then evolves as the Gauss–Markov process.  dropout : probability that a range is lost.
    nlos_prob : probability of a non-line-of-sight range, which gets a positive error uniform
    in ``nlos_range`` [m].  lever : (3,) tag lever arm in the body frame [m].
    vib_acc, vib_gyr : (3,) RMS [m/s², rad/s] of rotor vibration added to the IMU samples
    (:func:`rotor_vibration`; zero — the default — adds exactly nothing).  vib_freq : rotor
    fundamental [Hz] of a hovering small multirotor, sampled without an anti-alias filter, so it
    aliases into the logged band.
    """

    noise: ImuNoise
    sigma_r: Array
    anchors: Array
    bias0_acc: Array
    bias0_gyr: Array
    dropout: Array
    nlos_prob: Array
    nlos_range: Array
    lever: Array
    vib_acc: Array = jnp.zeros(3)
    vib_gyr: Array = jnp.zeros(3)
    vib_freq: Array = jnp.asarray(170.0)


class SimTruth(NamedTuple):
    """True states on the IMU grid: pos, vel (T, 3), quat (T, 4), acc_bias, gyr_bias (T, 3),
    true specific force and rate (T, 3), and the NLOS flags of the ranges (T, M)."""

    pos: Array
    vel: Array
    quat: Array
    acc_bias: Array
    gyr_bias: Array
    accel: Array
    gyro: Array
    nlos: Array


def tiers_anchors() -> Array:
    """Four anchors in the corners of a 6 m × 6 m room at about 1.8 m (Section 4.1 set-up)."""
    return jnp.array([[-3.0, -3.0, 1.70], [3.0, -3.0, 1.90], [3.0, 3.0, 1.75], [-3.0, 3.0, 1.85]])


def default_sim_params(**kw) -> SimParams:
    """Table 1 noise with τ_b = 100 s, σ_r = 0.1 m, TIERS-like anchors, turn-on biases of
    0.05 m/s² and 0.005 rad/s (1-σ; typical residuals of a factory-calibrated MPU6000 — an assumption,
    since Table 1 gives only σ_w, σ_b), no dropouts, no NLOS, no lever arm."""
    base = dict(
        noise=table1_mpu6000(),
        sigma_r=jnp.asarray(0.1),
        anchors=tiers_anchors(),
        bias0_acc=jnp.full(3, 0.05),
        bias0_gyr=jnp.full(3, 0.005),
        dropout=jnp.asarray(0.0),
        nlos_prob=jnp.asarray(0.0),
        nlos_range=jnp.array([0.5, 2.0]),
        lever=jnp.zeros(3),
    )
    base.update(kw)
    return SimParams(**base)


#: Relative amplitudes of the rotor harmonics 1×, 2× (blade pass of two-blade propellers), 3×.
VIB_HARMONICS = (1.0, 0.7, 0.3)


def rotor_vibration(key: Array, t: Array, rms: Array, f0: Array) -> Array:
    """Rotor vibration of a multirotor IMU: harmonics of a wandering rotor speed, point-sampled.

    Per axis, x(t) = A·(1 + m(t))·Σ_h c_h sin(h·θ(t) + ψ_h), with θ the phase of a rotor speed
    f(t) = f0·(1 + 0.03 sin(2πt/7 s + ψ) + 0.02 sin(2πt/2.3 s + ψ')) (thrust changes of a flying
    vehicle), harmonic weights :data:`VIB_HARMONICS`, random phases ψ_h, and a narrowband
    amplitude modulation m(t) (a sum of slow random sinusoids, ``|m| ≤ 0.3``: the spread of the
    four rotors' speeds beating).  Sampling at the IMU times with no anti-alias filter folds
    every harmonic into the logged band (170 Hz at 100 Hz sampling → 30 Hz).

    Parameters
    ----------
    key : PRNG key.  t : (T,) sample times [s].  rms : (3,) RMS per axis (the signal's unit).
    f0 : rotor fundamental [Hz].

    Returns
    -------
    (T, 3) vibration, scaled so that its RMS over a long record is ``rms`` per axis.
    """
    k_ph, k_mod, k_sp = jax.random.split(key, 3)
    c = jnp.asarray(VIB_HARMONICS)
    sp = jax.random.uniform(k_sp, (2,), maxval=2 * jnp.pi)
    # rotor phase θ(t) = 2π ∫ f: integral of the two speed sinusoids in closed form
    w1, w2 = 2 * jnp.pi / 7.0, 2 * jnp.pi / 2.3
    theta = (
        2
        * jnp.pi
        * f0
        * (
            t
            - 0.03 / w1 * (jnp.cos(w1 * t + sp[0]) - jnp.cos(sp[0]))
            - 0.02 / w2 * (jnp.cos(w2 * t + sp[1]) - jnp.cos(sp[1]))
        )
    )
    ph = jax.random.uniform(k_ph, (3, c.size), maxval=2 * jnp.pi)
    tone = jnp.einsum(
        "h,tah->ta", c, jnp.sin(jnp.arange(1, c.size + 1)[None, None, :] * theta[:, None, None] + ph[None])
    )
    fm = jax.random.uniform(k_mod, (3, 3), minval=0.05, maxval=0.5)  # modulation frequencies [Hz]
    pm = jax.random.uniform(jax.random.fold_in(k_mod, 1), (3, 3), maxval=2 * jnp.pi)
    mod = 0.1 * jnp.sum(jnp.sin(2 * jnp.pi * fm[None] * t[:, None, None] + pm[None]), axis=-1)
    # mean square of (1 + m)·Σ c_h sin(·): (1 + E m²)·Σ c_h²/2 with E m² = 3·0.1²/2
    norm = jnp.sqrt((1.0 + 0.015) * jnp.sum(c**2) / 2.0)
    return jnp.asarray(rms)[None, :] * (1.0 + mod) * tone / norm


def _path(kind: str, t):
    """Analytic position [m] and yaw [rad] at time t."""
    if kind == "circle":
        w = 2 * jnp.pi / 20.0
        pos = jnp.stack([1.5 * jnp.cos(w * t), 1.5 * jnp.sin(w * t), 1.0 + 0.0 * t])
    elif kind == "figure8":
        w = 2 * jnp.pi / 30.0
        pos = jnp.stack([1.5 * jnp.sin(w * t), 1.0 * jnp.sin(2 * w * t), 1.0 + 0.3 * jnp.sin(1.5 * w * t)])
    else:
        raise ValueError(f"unknown trajectory {kind!r}; use 'circle' or 'figure8'")
    yaw = 0.3 * jnp.sin(0.2 * t)
    return pos, yaw


def _attitude(kind: str, t, g0):
    """Quadrotor attitude: body z along the thrust ``a + g0 ẑ``, with the path's yaw."""
    acc = jax.jacfwd(jax.jacfwd(lambda s: _path(kind, s)[0]))(t)
    _, yaw = _path(kind, t)
    f = acc + jnp.array([0.0, 0.0, g0])
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    fx, fy, fz = cy * f[0] + sy * f[1], -sy * f[0] + cy * f[1], f[2]
    pitch = jnp.arctan2(fx, fz)
    roll = jnp.arctan2(-fy, jnp.sqrt(fx * fx + fz * fz))
    return rot.quat_from_euler(roll, pitch, yaw)


def true_imu(kind: str, t, g0=GRAVITY):
    """True specific force (body) [m/s²] and angular rate (body) [rad/s] at time t."""
    acc = jax.jacfwd(jax.jacfwd(lambda s: _path(kind, s)[0]))(t)
    q, qdot = jax.jvp(lambda s: _attitude(kind, s, g0), (t,), (jnp.ones_like(t),))
    w = 2.0 * rot.quat_mul(rot.quat_conj(q), qdot)[1:]
    f_b = rot.rotation_matrix(q).T @ (acc + jnp.array([0.0, 0.0, g0]))
    return f_b, w


def simulate(
    key: Array, cfg: SimConfig = SimConfig(), sp: SimParams | None = None, g0: float = GRAVITY
) -> tuple[Flight, SimTruth]:
    """Simulate one flight (jitted; ``cfg`` and ``g0`` are static).  See :func:`_simulate`."""
    sp = default_sim_params() if sp is None else sp
    return _simulate_jit(key, cfg, sp, g0)


def _simulate(key: Array, cfg: SimConfig, sp: SimParams, g0: float) -> tuple[Flight, SimTruth]:
    """Simulate one flight.  Deterministic per ``key``; ``jax.vmap(simulate, (0, None, None))``
    gives a batch of independent flights.

    Returns the :class:`~jaxnav.flight.Flight` the estimators see and the :class:`SimTruth`.
    """
    n = int(round(cfg.duration * cfg.imu_rate))
    dt = 1.0 / cfg.imu_rate
    t = jnp.arange(n) * dt
    f_true, w_true = jax.vmap(lambda s: true_imu(cfg.trajectory, s, g0))(t + 0.5 * dt)

    p0, _ = _path(cfg.trajectory, t[0])
    v0 = jax.jacfwd(lambda s: _path(cfg.trajectory, s)[0])(t[0])
    q0 = _attitude(cfg.trajectory, t[0], g0)
    g = gravity_vector(g0)

    def integ(c, inp):
        p, v, q = c
        a, w = inp
        nxt = ins_step(p, v, q, a, w, dt, g)
        return (nxt[0], nxt[1], rot.quat_normalize(nxt[2])), (p, v, q)

    _, (pos, vel, quat) = jax.lax.scan(integ, (p0, v0, q0), (f_true, w_true))

    k_ba0, k_bg0, k_ea, k_eg, k_r, k_drop, k_nlos, k_nlos_mag = jax.random.split(key, 8)
    nz = sp.noise
    b0a = jax.random.normal(k_ba0, (3,)) * sp.bias0_acc
    b0g = jax.random.normal(k_bg0, (3,)) * sp.bias0_gyr
    err_a, bias_a = imu_error(k_ea, n, dt, nz.sigma_w_acc, nz.sigma_b_acc, nz.tau_b_acc, b0a)
    err_g, bias_g = imu_error(k_eg, n, dt, nz.sigma_w_gyr, nz.sigma_b_gyr, nz.tau_b_gyr, b0g)
    # vibration from a key of its own, so flights without it keep every other draw
    k_va, k_vg = jax.random.split(jax.random.fold_in(key, 0x56494221))
    err_a = err_a + rotor_vibration(k_va, t, sp.vib_acc, sp.vib_freq)
    err_g = err_g + rotor_vibration(k_vg, t, sp.vib_gyr, sp.vib_freq)

    anchors = sp.anchors
    M = anchors.shape[0]
    tag = pos + jnp.einsum("tij,j->ti", rot.rotation_matrix(quat), sp.lever)
    true_r = jnp.linalg.norm(tag[:, None, :] - anchors[None], axis=-1)
    has = (jnp.arange(n) % cfg.range_every == 0)[:, None] & jnp.ones((1, M), bool)
    keep = jax.random.uniform(k_drop, (n, M)) >= sp.dropout
    nlos = jax.random.uniform(k_nlos, (n, M)) < sp.nlos_prob
    nlos_err = jax.random.uniform(k_nlos_mag, (n, M), minval=sp.nlos_range[0], maxval=sp.nlos_range[1])
    meas = true_r + sp.sigma_r * jax.random.normal(k_r, (n, M)) + jnp.where(nlos, nlos_err, 0.0)
    mask = has & keep
    ranges = jnp.where(mask, meas, 0.0)

    flight = Flight(
        t=t,
        accel=f_true + err_a,
        gyro=w_true + err_g,
        ranges=ranges,
        range_mask=mask,
        anchors=anchors,
        truth_pos=pos,
        truth_valid=jnp.ones(n, bool),
        lever_arm=sp.lever,
    )
    truth = SimTruth(pos, vel, quat, bias_a, bias_g, f_true, w_true, nlos & mask)
    return flight, truth


_simulate_jit = jax.jit(_simulate, static_argnames=("cfg", "g0"))


class AsyncSimConfig(NamedTuple):
    """Static settings of :func:`simulate_async` (hashable).

    trajectory, duration [s] : as :class:`SimConfig`.  imu_rate [Hz] : the logged IMU rate (a ROS
    topic throttled to 20 Hz, say).  uwb_rate [Hz] : ranges per anchor per second; each anchor
    has its own phase and every range a jitter uniform in ``±jitter/2`` of the UWB period, so the
    stamps are not on the IMU grid.  oversample : truth steps per IMU step (the motion is
    integrated on that finer grid; each IMU sample is the mean of the true specific force and rate
    over its interval, as an integrating IMU reports).
    """

    trajectory: str = "circle"
    duration: float = 60.0
    imu_rate: float = 20.0
    uwb_rate: float = 50.0
    oversample: int = 20
    jitter: float = 0.5


def box_anchors() -> Array:
    """Eight anchors at the corners of a 7 m × 7 m × 2.4 m box (a typical LinkTrack / Loco room set-up)."""
    xy = jnp.array([[-3.5, -3.5], [3.5, -3.5], [3.5, 3.5], [-3.5, 3.5]])
    low = jnp.concatenate([xy, jnp.full((4, 1), 0.2)], axis=1)
    high = jnp.concatenate([xy[jnp.array([1, 2, 3, 0])], jnp.full((4, 1), 2.6)], axis=1)
    return jnp.concatenate([low, high])


def simulate_async(
    key: Array, cfg: AsyncSimConfig = AsyncSimConfig(), sp: SimParams | None = None, g0: float = GRAVITY
):
    """A low-rate IMU with fast, asynchronous multi-anchor UWB, as a recording.

    The motion of :func:`simulate` is integrated at ``imu_rate × oversample``; the IMU log holds
    one sample per IMU interval (the interval's mean true specific force and rate, plus the IMU
    errors of ``sp.noise`` at the IMU rate: white, Gauss–Markov bias, turn-on bias); every anchor
    ranges at ``uwb_rate`` with its own phase and jitter (see :class:`AsyncSimConfig`), the true
    range taken at the range's own stamp (truth interpolated from the fine grid) plus
    ``sp.sigma_r`` noise, NLOS errors and dropouts as in :func:`simulate`.

    Returns
    -------
    A :class:`jaxnav.io.dataset.Dataset` (truth on the fine grid), to be put on a grid by
    :func:`jaxnav.io.dataset.to_flight` like any recording.
    """
    import numpy as np

    from jaxnav.io.dataset import make_dataset

    sp = default_sim_params(anchors=box_anchors()) if sp is None else sp
    fine_rate = cfg.imu_rate * cfg.oversample
    k_fine, k_ba0, k_bg0, k_ea, k_eg, k_ph, k_jit, k_r, k_drop, k_nlos, k_mag = jax.random.split(key, 11)
    quiet = sp._replace(
        noise=sp.noise._replace(
            sigma_w_acc=jnp.zeros(3), sigma_b_acc=jnp.zeros(3), sigma_w_gyr=jnp.zeros(3), sigma_b_gyr=jnp.zeros(3)
        ),
        bias0_acc=jnp.zeros(3),
        bias0_gyr=jnp.zeros(3),
        vib_acc=jnp.zeros(3),
        vib_gyr=jnp.zeros(3),
    )
    fine_cfg = SimConfig(cfg.trajectory, cfg.duration, fine_rate, 10**9)
    fine, truth = simulate(k_fine, fine_cfg, quiet, g0)
    os_ = int(cfg.oversample)
    n = int(fine.t.shape[0]) // os_
    dt = 1.0 / cfg.imu_rate
    t_imu = np.arange(n) * dt
    f_mean = np.asarray(truth.accel)[: n * os_].reshape(n, os_, 3).mean(1)
    w_mean = np.asarray(truth.gyro)[: n * os_].reshape(n, os_, 3).mean(1)
    nz = sp.noise
    b0a = jax.random.normal(k_ba0, (3,)) * sp.bias0_acc
    b0g = jax.random.normal(k_bg0, (3,)) * sp.bias0_gyr
    err_a, _ = imu_error(k_ea, n, dt, nz.sigma_w_acc, nz.sigma_b_acc, nz.tau_b_acc, b0a)
    err_g, _ = imu_error(k_eg, n, dt, nz.sigma_w_gyr, nz.sigma_b_gyr, nz.tau_b_gyr, b0g)

    anchors = np.asarray(sp.anchors, float)
    M = anchors.shape[0]
    period = 1.0 / cfg.uwb_rate
    per = int(np.floor((t_imu[-1] - period) / period))
    phase = np.asarray(jax.random.uniform(k_ph, (M,), maxval=period))
    jit = np.asarray(jax.random.uniform(k_jit, (per, M), minval=-0.5, maxval=0.5)) * cfg.jitter * period
    tr = (phase[None, :] + period * np.arange(per)[:, None] + jit).reshape(-1)
    anchor = np.tile(np.arange(M), per)
    inside = (tr >= 0.0) & (tr <= t_imu[-1])
    tr, anchor = tr[inside], anchor[inside]
    tf = np.asarray(fine.t, float)
    pos = np.asarray(truth.pos, float)
    p_at = np.stack([np.interp(tr, tf, pos[:, j]) for j in range(3)], axis=-1)
    q_near = np.asarray(truth.quat)[np.clip(np.rint(tr * fine_rate).astype(int), 0, tf.shape[0] - 1)]
    C = np.asarray(jax.vmap(rot.rotation_matrix)(jnp.asarray(q_near)))
    tag = p_at + C @ np.asarray(sp.lever, float)
    true_r = np.linalg.norm(tag - anchors[anchor], axis=-1)
    R = tr.shape[0]
    nlos = np.asarray(jax.random.uniform(k_nlos, (R,))) < float(sp.nlos_prob)
    mag = np.asarray(jax.random.uniform(k_mag, (R,), minval=sp.nlos_range[0], maxval=sp.nlos_range[1]))
    meas = true_r + float(sp.sigma_r) * np.asarray(jax.random.normal(k_r, (R,))) + np.where(nlos, mag, 0.0)
    keep = np.asarray(jax.random.uniform(k_drop, (R,))) >= float(sp.dropout)
    order = np.argsort(tr[keep], kind="stable")
    return make_dataset(
        [f"A{j}" for j in range(M)],
        anchors,
        imu_t=t_imu,
        accel=f_mean + np.asarray(err_a),
        gyro=w_mean + np.asarray(err_g),
        range_t=tr[keep][order],
        range_anchor=np.array([f"A{j}" for j in anchor[keep][order]]),
        range_m=meas[keep][order],
        truth_t=tf,
        truth_pos=pos,
        truth_quat=np.asarray(truth.quat, float),
        meta={
            "name": f"sim-async:{cfg.trajectory}:{cfg.imu_rate:g}Hz-imu:{M}x{cfg.uwb_rate:g}Hz-uwb",
            "source": "jaxnav.sim.simulate_async",
            "lever_arm": [float(v) for v in np.asarray(sp.lever)],
        },
    )
