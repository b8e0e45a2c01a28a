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


def simulate(key: Array, cfg: SimConfig = SimConfig(), sp: SimParams | None = None,
             g0: float = GRAVITY) -> tuple[Flight, SimTruth]:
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
