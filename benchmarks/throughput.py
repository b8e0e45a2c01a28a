"""Throughput of the 26-state two-level EKF: jaxnav against a NumPy loop, filterpy, dynamax and a
plain dense JAX EKF, single runs and batches, forward and gradient.

Problem: the simulator's circle flight (``jaxnav.sim``), 100 Hz IMU, 4 anchors at 10 Hz, 120 s
(12 000 steps), the sound two-level model ``MODELS["two_level"]`` with the ``sim`` preset
(Table 1 noise, σ_r = 0.1 m, no gate), raw IMU.

Implementations (every one runs the same model and the same numbers):

* ``numpy``      — a plain NumPy port of the model and of the engine's step (sequential scalar
  Joseph updates, injection when a range was used, predict), one Python loop; the reference for
  the position differences;
* ``filterpy``   — ``filterpy.kalman.ExtendedKalmanFilter`` driven in a loop: one scalar
  ``update`` per present range (filterpy's Joseph form), ``F``/``Q`` set per step, ``predict_x``
  overridden with the model transition, the injection done on ``ekf.x``/``ekf.P`` in between;
* ``dynamax``    — ``dynamax.nonlinear_gaussian_ssm.extended_kalman_filter`` (jitted).  It has no
  hook for the injection, no missing-measurement mask and only a precomputed process covariance,
  so it runs the equivalent formulation: the injection is folded into the dynamics
  (``f(x, u) = transition(inject(x), u)``, its Jacobian by ``jacfwd`` = ``F·T``, the same as injecting
  P then predicting — exact up to rounding, since the injection is the identity when no range
  was used), absent ranges enter as rows with ``h = 0`` and ``y = 0`` (``H`` row 0, zero gain), the
  update is dynamax's batch update of all 4 ranges at once (not sequential), and the
  state-dependent ``G Q Gᵀ`` is precomputed per step along the NumPy reference trajectory (given
  to dynamax as a (T, n, n) array; that preparation is not timed);
* ``dense_jax``  — a plain dense JAX EKF written for this model without jaxnav's engine: one
  jitted ``lax.scan`` of :func:`dense_run`, every covariance an (n, n) matrix, in each of the
  forms a JAX user would try (``DENSE_SINGLE``): its update of all ranges at once (``batch``: H
  (4, n), a 4 × 4 ``solve``, Joseph form; linearised once per step, so its positions differ from
  the sequential reference's by ~1e-2 m) or sequential scalar updates re-linearised after each
  (``seq``: the dense Joseph form ``A P Aᵀ + σ² K Kᵀ``; ``joseph``: its O(n²) form
  ``P − K bᵀ − b Kᵀ + S K Kᵀ``, the positions of the reference to rounding), ``jax.jacfwd``
  Jacobians or the model's analytic ones (``model.jacobians``, ``model.inject_jac``,
  ``nav_jac``), the update under a ``lax.cond`` at the steps with a range or at every step
  (``dense_jax_nocond_f64``), the products as dots or as multiply-reduces
  (``dense_jax_joseph_fused_f64``).  ``dense_jax_f64`` (the headline, in ``single``,
  ``single_ratio`` and ``max_position_diff_m``) is the fastest of them, named in
  ``dense_best["single_f64"]``, even where it is a batch form;
  ``dense_best["single_f64_same_positions"]`` names the fastest form with the reference's
  positions (within ``SAME_POSITIONS_M``);
* ``jaxnav``     — :func:`jaxnav.filter.run` (float64 and float32) as a user calls it: step by
  step, its covariance products fused (``products="fused"``, the default), so that XLA compiles
  the step loop into one kernel (the loop-kernel setting below); ``jaxnav_f64_dots`` step by step
  with ``products="dots"`` (the form the batches run); ``jaxnav_dense_f64`` the same engine on the
  model with ``structure=None`` (its dense prediction), ``jaxnav_fullcov_f64`` on the model's
  ``Structure`` without its reduced block (structured prediction on the full 26 × 26 P);
  and batched through :func:`jaxnav.sweep.sweep`'s vmapped kernel (points = σ_r values around
  0.1 m; B > 64 as a ``lax.map`` over vmapped chunks of 64 points, ``INNER_CHUNK``, the chunk
  of :func:`jaxnav.sweep.sweep`);
* gradient       — value and gradient of the truth objective (mean position error) with respect
  to log-multipliers of ``sigma_r`` and ``sigma_w_acc`` through :mod:`jaxnav.tune`, against the
  objective alone (the same program without its derivative), in both modes
  (``grad_over_forward_by_mode``): reverse (``jax.value_and_grad`` through the √T checkpointed
  blocks) and forward (:func:`jaxnav.tune.value_and_grad_fwd`, one tangent per entry).
  ``grad_over_forward`` is the mode that ``tune`` takes for these two entries (``grad_mode``,
  :func:`jaxnav.tune.grad_mode`); ``grad_max_abs_diff_modes`` compares the two gradients.
  ``grad_temp_mb`` is XLA's temporary buffer size of the reverse-mode function (and, for
  comparison, of the plain un-checkpointed gradient; ``grad_forward_mode_temp_mb`` of the forward
  mode's); ``grad_temp_mb_1h`` the same three for a 1 h, 100 Hz flight (compiled, not run).

Timings exclude compilation (each jitted function is run once first).  Every figure is the
median of ``--repeat`` interleaved rounds (A B C … A B C …, the Python loops included), so that
a change of load on the machine hits every implementation alike; ``single_ratio``,
``batch_ratio`` and ``grad_over_forward_spread`` give the round-by-round ratios' median, minimum
and maximum.  Steps/s of a batch count every run's steps (B·T / seconds).

The dense peer's B = 1024 batch (σ_r values as jaxnav's) is timed in each form of
``DENSE_BATCH``, vmapped whole and in ``lax.map`` chunks of ``INNER_CHUNK`` (jaxnav's own batch
layout); ``dense_vmap_*`` reports the fastest form in its fastest layout (named in
``dense_best["batch_f64"]``, every one in ``batch_dense_detail``; ``batch_mean_error_diff_m``
compares each one's mean position errors with jaxnav's, point by point).

**Where the speed comes from** (``ablation``, :data:`ABLATION`): a ladder of single runs, timed
in the same interleaved rounds, from the plain dense EKF (``jacfwd``, batch update at every step)
through the dense peer's improvements (``lax.cond``; sequential scalar updates; their O(n²)
Joseph form; analytic Jacobians) to jaxnav's engine without its structure, with its structured
prediction on the full P, with the reduced (16, 16) covariance and with fused products; each
rung with its steps/s, ``jaxnav_f64 ÷ it`` and ``it ÷ the rung above`` (round by round) and
its position difference from the NumPy reference.  What each rung changes is in
:data:`ABLATION`.

``--grid`` runs the whole benchmark once per XLA setting of :data:`GRID` (threads 1 or one per
core × loop kernels on (``LOOP_KERNEL_BYTES``) or off (XLA's 1 kB) × library fusions dots only or
XLA's default), each in a fresh process (8× the run time), and writes one JSON whose headline
figures take each implementation's best setting (``best_setting``); every setting's whole result
is under ``grid``.  Ratios between two implementations whose best settings differ are the ratio
of their medians (``paired: false``, the range from the extremes), the ablation stays in the
default setting (its rounds paired).

Usage::

    python benchmarks/throughput.py [--json] [--out FILE.json] [--quick] [--repeat 3] [--threads 1]
                                    [--loop-kernels 1000000] [--library-fusions dot] [--grid]

The JSON object (every timing, all repeats under ``timings_s``, the machine and its load average)
is written to ``--out``, by default ``benchmarks/results/throughput.json``, the file BENCHMARKS.md
quotes; ``--out -`` writes none.

``--threads N`` sizes XLA's CPU thread pool for the whole process (``PJRT_NPROC``, see
:mod:`jaxnav.runtime`), so every JAX implementation (jaxnav, dynamax, the dense EKF) runs with the
same pool; 1 (the default, what the ``jaxnav`` command line uses) or 0 for XLA's default of one
thread per core.  An explicit ``PJRT_NPROC`` in the environment wins.  ``--loop-kernels BYTES``
likewise sets XLA's loop-kernel threshold for the whole process
(:func:`jaxnav.runtime.set_cpu_loop_kernels`, the ``jaxnav`` command line's default of 1 000 000;
0 leaves XLA's 1 kB): every JAX peer runs under the same setting.  ``--library-fusions TYPES``
(:func:`jaxnav.runtime.set_cpu_library_fusions`, the command line's default ``dot``; ``xla``
leaves XLA's default) chooses what XLA hands to YNNPACK, again for every JAX implementation, and
``--fusion-emitters elemental|mlir|xla`` (:func:`jaxnav.runtime.set_cpu_fusion_emitters`, the
command line's default ``elemental``) the code generator of XLA's fused loops.  A setting already
in ``XLA_FLAGS`` wins.

``--quick`` (a smoke run): a 5 s flight for the single runs, 10-step runs for the batches, batch
sizes 1 and 1024 in float64 only (the float32 batches and B = 16, 128 are reported as null);
each jitted program costs 5–25 s of XLA compilation on a 2-core CPU, which is most of its time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

if __name__ == "__main__":  # pool size and loop kernels are read once, when JAX starts its backend: first
    from jaxnav.runtime import (
        LIBRARY_FUSIONS,
        LOOP_KERNEL_BYTES,
        set_cpu_fusion_emitters,
        set_cpu_library_fusions,
        set_cpu_loop_kernels,
    )

    _pre = argparse.ArgumentParser(add_help=False)
    _pre.add_argument("--threads", type=int, default=1)
    _pre.add_argument("--loop-kernels", type=int, default=LOOP_KERNEL_BYTES)
    _pre.add_argument("--library-fusions", default=LIBRARY_FUSIONS)
    _pre.add_argument("--fusion-emitters", default="elemental")
    _pre.add_argument("--grid", action="store_true")
    _pa = _pre.parse_known_args()[0]
    if not _pa.grid:  # --grid sets them per subprocess
        if _pa.threads > 0:
            os.environ.setdefault("PJRT_NPROC", str(_pa.threads))
        set_cpu_loop_kernels(_pa.loop_kernels)
        set_cpu_library_fusions(None if _pa.library_fusions == "xla" else _pa.library_fusions)
        set_cpu_fusion_emitters({"elemental": False, "mlir": True}.get(_pa.fusion_emitters))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxnav import filter as kf  # noqa: E402
from jaxnav import sweep as sw  # noqa: E402
from jaxnav import tune as tn  # noqa: E402
from jaxnav.flight import with_dtype  # noqa: E402
from jaxnav.models import MODELS  # noqa: E402
from jaxnav.runtime import LIBRARY_FUSIONS, LOOP_KERNEL_BYTES  # noqa: E402
from jaxnav.sim import SimConfig, simulate  # noqa: E402

# ------------------------------------------------------------------------------------------------
# NumPy port of the sound two-level model (jaxnav/models/two_level.py, TwoLevelConfig.sound())

_P, _V, _Q = slice(0, 3), slice(3, 6), slice(6, 10)
_DP, _DV, _DQ, _DA, _DW = slice(10, 13), slice(13, 16), slice(16, 20), slice(20, 23), slice(23, 26)
_N = 26
_I3, _I4 = np.eye(3), np.eye(4)


def np_cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def np_skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def np_qmul(p, q):
    w = p[0] * q[0] - p[1:] @ q[1:]
    v = p[0] * q[1:] + q[0] * p[1:] + np_cross(p[1:], q[1:])
    return np.concatenate([[w], v])


def np_qleft(q):
    q0, q1, q2, q3 = q
    return np.array([[q0, -q1, -q2, -q3], [q1, q0, -q3, q2], [q2, q3, q0, -q1], [q3, -q2, q1, q0]])


def np_qright(q):
    q0, q1, q2, q3 = q
    return np.array([[q0, -q1, -q2, -q3], [q1, q0, q3, -q2], [q2, -q3, q0, q1], [q3, q2, -q1, q0]])


def np_rotmat(q):
    q0, q1, q2, q3 = q
    return np.array(
        [
            [q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 - q0 * q3), 2 * (q0 * q2 + q1 * q3)],
            [2 * (q0 * q3 + q1 * q2), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 - q0 * q1)],
            [2 * (q1 * q3 - q0 * q2), 2 * (q0 * q1 + q2 * q3), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3],
        ]
    )


def np_drot(q, a):
    """∂(C(q) a)/∂q, (3, 4)."""
    q0, qv = q[0], q[1:]
    c0 = 2.0 * (q0 * a + np_cross(qv, a))
    cv = 2.0 * ((qv @ a) * _I3 + np.outer(qv, a) - np.outer(a, qv) - q0 * np_skew(a))
    return np.column_stack([c0, cv])


def np_omega(w):
    return 0.5 * np_qright(np.concatenate([[0.0], w]))


def np_xi(q):
    return 0.5 * np_qleft(q)[:, 1:]


def _half(theta):
    n2 = theta @ theta
    if n2 < 1e-6:
        return 1.0 - n2 / 8.0 + n2 * n2 / 384.0, 0.5 - n2 / 48.0 + n2 * n2 / 3840.0, -1.0 / 24.0 + n2 / 960.0
    n = np.sqrt(n2)
    c, s = np.cos(0.5 * n), np.sin(0.5 * n)
    return c, s / n, (0.5 * c * n - s) / (n2 * n)


def np_qexp(theta):
    c, f1, _ = _half(theta)
    return np.concatenate([[c], f1 * theta])


def np_dqexp(theta):
    _, f1, f2 = _half(theta)
    return np.vstack([-0.5 * f1 * theta[None, :], f1 * _I3 + f2 * np.outer(theta, theta)])


def np_normjac(q):
    n = np.sqrt(q @ q)
    qh = q / n
    return (_I4 - np.outer(qh, qh)) / n


class NumpyTwoLevel:
    """The sound two-level model in NumPy (same equations as ``jaxnav.models.two_level``)."""

    def __init__(self, noise, g0):
        self.sw_a, self.sb_a, self.tau_a = (
            np.asarray(noise.sigma_w_acc),
            np.asarray(noise.sigma_b_acc),
            np.asarray(noise.tau_b_acc),
        )
        self.sw_g, self.sb_g, self.tau_g = (
            np.asarray(noise.sigma_w_gyr),
            np.asarray(noise.sigma_b_gyr),
            np.asarray(noise.tau_b_gyr),
        )
        self.g = np.array([0.0, 0.0, -float(g0)])

    def raw(self, x, u, dt):
        a, w = u[:3], u[3:]
        p, v, q, dp, dv, dq, da, dw = x[_P], x[_V], x[_Q], x[_DP], x[_DV], x[_DQ], x[_DA], x[_DW]
        C = np_rotmat(q)
        v1 = v + (C @ a + self.g) * dt
        p1 = p + 0.5 * (v + v1) * dt
        q1 = np_qmul(q, np_qexp(w * dt))
        dv1 = dv + (np_drot(q, a) @ dq) * dt + (C @ da) * dt
        dp1 = dp + 0.5 * (dv + dv1) * dt
        dq1 = dq + (np_omega(w) @ dq + np_xi(q) @ dw) * dt
        return np.concatenate([p1, v1, q1, dp1, dv1, dq1, (1 - dt / self.tau_a) * da, (1 - dt / self.tau_g) * dw])

    @staticmethod
    def reset(x):
        q = x[_Q] + x[_DQ]
        x = x.copy()
        x[_P] += x[_DP]
        x[_V] += x[_DV]
        x[_Q] = q / np.sqrt(q @ q)
        x[10:20] = 0.0
        return x

    @staticmethod
    def reset_jac(x):
        Nq = np_normjac(x[_Q] + x[_DQ])
        T = np.eye(_N)
        T[_P, _DP] = _I3
        T[_V, _DV] = _I3
        T[_Q, _Q] = Nq
        T[_Q, _DQ] = Nq
        T[10:20, 10:20] = 0.0
        return T

    def transition(self, x, u, dt):
        return self.reset(self.raw(x, u, dt))

    def jacobians(self, x, u, dt):
        a, w = u[:3], u[3:]
        q, dq, da, dw = x[_Q], x[_DQ], x[_DA], x[_DW]
        C = np_rotmat(q)
        dv_dq_n = np_drot(q, a) * dt
        dv_da_n = C * dt
        dq_dq_n = np_qright(np_qexp(w * dt))
        dq_dw_n = np_qleft(q) @ np_dqexp(w * dt) * dt
        F = np.zeros((_N, _N))
        F[_P, _P] = _I3
        F[_P, _V] = _I3 * dt
        F[_P, _Q] = 0.5 * dt * dv_dq_n
        F[_V, _V] = _I3
        F[_V, _Q] = dv_dq_n
        F[_Q, _Q] = dq_dq_n
        dv_q = (np_drot(dq, a) + np_drot(q, da)) * dt
        dv_dq = np_drot(q, a) * dt
        F[_DV, _DV] = _I3
        F[_DV, _Q] = dv_q
        F[_DV, _DQ] = dv_dq
        F[_DV, _DA] = C * dt
        F[_DP, _DP] = _I3
        F[_DP, _DV] = _I3 * dt
        F[_DP, _Q] = 0.5 * dt * dv_q
        F[_DP, _DQ] = 0.5 * dt * dv_dq
        F[_DP, _DA] = 0.5 * dt * C * dt
        F[_DQ, _DQ] = _I4 + np_omega(w) * dt
        F[_DQ, _DW] = np_xi(q) * dt
        F[_DQ, _Q] = np_omega(dw) * dt
        F[_DA, _DA] = np.diag((1 - dt / self.tau_a) * np.ones(3))
        F[_DW, _DW] = np.diag((1 - dt / self.tau_g) * np.ones(3))
        G = np.zeros((_N, 12))
        M = np.stack([np_drot(q, e) @ dq for e in _I3], axis=1) * dt  # M[i, j] = ∂(drot(q, a) dq)_i/∂a_j
        G[_P, 0:3] = 0.5 * dt * dv_da_n
        G[_V, 0:3] = dv_da_n
        G[_DV, 0:3] = M
        G[_DP, 0:3] = 0.5 * dt * M
        G[_Q, 3:6] = dq_dw_n
        G[_DQ, 3:6] = np_xi(dq) * dt
        G[_DA, 6:9] = _I3
        G[_DW, 9:12] = _I3
        T = self.reset_jac(self.raw(x, u, dt))
        return T @ F, T @ G

    def process_cov(self, dt):
        return np.diag(np.concatenate([self.sw_a**2 / dt, self.sw_g**2 / dt, dt * self.sb_a**2, dt * self.sb_g**2]))

    @staticmethod
    def measure(x, anchor):
        d = x[_P] - anchor
        r = np.sqrt(d @ d)
        H = np.zeros(_N)
        H[_P] = d / r
        return r, H

    def inject(self, x, P):
        T = self.reset_jac(x)
        return self.reset(x), T @ P @ T.T


def _inputs(flight):
    t = np.asarray(flight.t)
    dt = np.concatenate([np.diff(t), [np.median(np.diff(t))]])
    u = np.concatenate([np.asarray(flight.accel), np.asarray(flight.gyro)], axis=1)
    return u, dt, np.asarray(flight.ranges), np.asarray(flight.range_mask), np.asarray(flight.anchors)


def numpy_ekf(m: NumpyTwoLevel, flight, x0, P0, sigma_r):
    """The engine's step in NumPy: sequential scalar Joseph updates, injection, predict."""
    u, dt, z, mask, anchors = _inputs(flight)
    x, P = np.array(x0), np.array(P0)
    R = float(sigma_r) ** 2
    eye = np.eye(_N)
    out = np.empty((len(dt), 3))
    for k in range(len(dt)):
        used = False
        for j in np.flatnonzero(mask[k]):
            h, H = m.measure(x, anchors[j])
            PHt = P @ H
            S = H @ PHt + R
            K = PHt / S
            A = eye - np.outer(K, H)
            P = A @ P @ A.T + np.outer(K, K) * R
            P = 0.5 * (P + P.T)
            x = x + K * (z[k, j] - h)
            used = True
        if used:
            x, P = m.inject(x, P)
        out[k] = x[_P]
        F, G = m.jacobians(x, u[k], dt[k])
        x = m.transition(x, u[k], dt[k])
        P = F @ P @ F.T + G @ m.process_cov(dt[k]) @ G.T
        P = 0.5 * (P + P.T)
    return out


def filterpy_ekf(m: NumpyTwoLevel, flight, x0, P0, sigma_r):
    """filterpy's ExtendedKalmanFilter in a loop (scalar updates, injection between calls)."""
    from filterpy.kalman import ExtendedKalmanFilter

    u, dt, z, mask, anchors = _inputs(flight)

    class EKF(ExtendedKalmanFilter):
        def predict_x(self, uk=0):
            self.x = m.transition(self.x, uk, self._dt)

    ekf = EKF(dim_x=_N, dim_z=1)
    ekf.x = np.array(x0)
    ekf.P = np.array(P0)
    R = np.array([[float(sigma_r) ** 2]])
    out = np.empty((len(dt), 3))
    for k in range(len(dt)):
        used = False
        for j in np.flatnonzero(mask[k]):
            a = anchors[j]
            ekf.update(
                np.array([z[k, j]]),
                HJacobian=lambda x, a=a: m.measure(x, a)[1][None, :],
                Hx=lambda x, a=a: np.array([m.measure(x, a)[0]]),
                R=R,
            )
            used = True
        if used:
            ekf.x, ekf.P = m.inject(ekf.x, ekf.P)
        out[k] = ekf.x[_P]
        F, G = m.jacobians(ekf.x, u[k], dt[k])
        ekf.F = F
        ekf.Q = G @ m.process_cov(dt[k]) @ G.T
        ekf._dt = dt[k]
        ekf.predict(u[k])
    return out


# ------------------------------------------------------------------------------------------------
# JAX peers


#: the dense JAX peer's update forms (:func:`dense_run`)
DENSE_UPDATES = ("batch", "seq", "joseph")
#: the dense JAX peer's Jacobians (:func:`dense_run`)
DENSE_JACOBIANS = ("jacfwd", "analytic")


def dense_run(
    model,
    params,
    flight,
    x0,
    P0,
    skip_empty: bool = True,
    update: str = "batch",
    jac: str = "jacfwd",
    products: str = "dots",
):
    """A plain dense EKF step, scanned (positions (T, 3)); every covariance product is an n × n one.

    skip_empty : the update and the injection run under a ``lax.cond`` only at steps with a range
        (9 in 10 steps have none), as a JAX user writes it; False runs them at every step, their
        result discarded by a select where no range is present.
    update : ``"batch"``, all present ranges at once (H (M, n), ``S = H P Hᵀ + R`` (M, M),
        ``K = (S⁻¹ H P)ᵀ`` by ``solve``, absent rows zeroed, ``P ← A P Aᵀ + K R Kᵀ`` with
        ``A = I − K H``: linearised once per step, so its positions differ from the sequential
        reference's by the re-linearisation, ~1e-2 m); ``"seq"``, one scalar update per present
        range re-linearised after each (the NumPy reference's order), in the dense Joseph form
        ``P ← A P Aᵀ + σ² K Kᵀ`` (two n × n × n products per range); ``"joseph"``, the same
        sequential updates in the O(n²) Joseph form ``P ← P − K bᵀ − b Kᵀ + S K Kᵀ`` with
        ``b = P hᵀ``, ``S = hᵀ b + σ²``, ``K = b/S`` (no n × n × n product in the update).
    jac : ``"jacfwd"``, every Jacobian by ``jax.jacfwd`` (F, G of the transition and its noise
        input, H of the ranges, J of the injection); ``"analytic"``, the model's own: ``(F, G) =
        model.jacobians(x, u, dt, params)``, ``J = model.inject_jac(x)``, ``H_j = (d_j/|d_j|)ᵀ Jp``
        with ``d_j = p − a_j`` and ``Jp = model.nav_jac(x)[0]``.
    products : ``"dots"``, the covariance products as ``@``; ``"fused"``, the products of the
        sequential update, the injection and the prediction as multiply-reduces (jaxnav's
        ``products="fused"``), which XLA can fuse into a loop kernel (not with ``update="batch"``,
        whose ``solve`` stays a library call, nor ``jac="analytic"``, whose model Jacobians hold
        dots).

    The injection (where a range was used) is ``x ← inject(x)``, ``P ← J P Jᵀ``, the prediction
    ``P ← F P Fᵀ + G Q Gᵀ``, symmetrised, in every form."""
    if update not in DENSE_UPDATES or jac not in DENSE_JACOBIANS or products not in kf.PRODUCTS:
        raise ValueError(f"update: one of {DENSE_UPDATES}, jac: one of {DENSE_JACOBIANS}, products: {kf.PRODUCTS}")
    if products == "fused":

        def mm(A, B):
            return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)

        def mv(A, v):
            return jnp.sum(A * v[None, :], axis=1)

    else:
        mm, mv = jnp.matmul, jnp.matmul
    dtype = x0.dtype
    anchors = flight.anchors.astype(dtype)
    M = anchors.shape[0]
    n = x0.shape[0]
    eye = jnp.eye(n, dtype=dtype)
    sig = jnp.broadcast_to(jnp.asarray(params.sigma_r, dtype), (M,))
    R = jnp.diag(sig**2)
    hx = lambda x: jax.vmap(lambda a: jnp.linalg.norm(model.position(x) - a))(anchors)  # noqa: E731
    inj = lambda x: model.inject(x, eye)[0]  # noqa: E731  (its P output is dead code)
    f = lambda x, u, dt: model.transition(x, u, dt, params)  # noqa: E731
    fw = lambda w, x, u, dt: model.transition_noise(x, u, w, dt, params)  # noqa: E731
    w0 = jnp.zeros(model.noise_dim, dtype)

    if jac == "jacfwd":
        range_jac = jax.jacfwd(hx)  # (M, n)
        inject_jac = jax.jacfwd(inj)

        def trans_jac(x, u, dt):
            return jax.jacfwd(f)(x, u, dt), jax.jacfwd(fw)(w0, x, u, dt)

    else:

        def range_jac(x):
            d = model.position(x)[None, :] - anchors
            return (d / jnp.linalg.norm(d, axis=1, keepdims=True)) @ model.nav_jac(x)[0]

        inject_jac = model.inject_jac

        def trans_jac(x, u, dt):
            return model.jacobians(x, u, dt, params)

    def inject(x, P):
        J = inject_jac(x)
        return inj(x), mm(mm(J, P), J.T)

    def batch_update(x, P, z, m):
        H = range_jac(x) * m[:, None]
        y = jnp.where(m, z - hx(x), 0.0)
        S = H @ P @ H.T + R
        K = jnp.linalg.solve(S, H @ P).T
        x = x + K @ y
        A = eye - K @ H
        return x, A @ P @ A.T + K @ R @ K.T

    def seq_update(x, P, z, m):
        for j in range(M):  # static: one scalar update per anchor column, re-linearised after each
            h, H = hx(x)[j], range_jac(x)[j]
            b = mv(P, H)
            S = jnp.sum(H * b) + sig[j] ** 2
            K = jnp.where(m[j], b / S, 0.0)
            x = x + K * jnp.where(m[j], z[j] - h, 0.0)
            if update == "seq":
                A = eye - jnp.outer(K, H)
                P = mm(mm(A, P), A.T) + sig[j] ** 2 * jnp.outer(K, K)
            else:
                P = P - jnp.outer(K, b) - jnp.outer(b, K) + S * jnp.outer(K, K)
            P = 0.5 * (P + P.T)
        return x, P

    def correct(x, P, z, m):
        x, P = (batch_update if update == "batch" else seq_update)(x, P, z, m)
        return inject(x, P)

    def step(carry, inp):
        x, P = carry
        u, dt, z, m = inp
        anym = jnp.any(m)
        if skip_empty:
            x, P = jax.lax.cond(anym, lambda: correct(x, P, z, m), lambda: (x, P))
        else:
            xu, Pu = correct(x, P, z, m)
            x, P = jnp.where(anym, xu, x), jnp.where(anym, Pu, P)
        pos = model.position(x)
        F, G = trans_jac(x, u, dt)
        x = f(x, u, dt)
        P = mm(mm(F, P), F.T) + mm(mm(G, model.process_cov(params, dt)), G.T)
        return (x, 0.5 * (P + P.T)), pos

    t = flight.t
    dt = jnp.concatenate([jnp.diff(t), jnp.median(jnp.diff(t))[None]]).astype(dtype)
    u = jnp.concatenate([flight.accel, flight.gyro], axis=-1).astype(dtype)
    _, pos = jax.lax.scan(step, (x0, P0), (u, dt, flight.ranges.astype(dtype), flight.range_mask))
    return pos


#: the dense peer's single-run forms, key → (skip_empty, update, jac[, products]) of :func:`dense_run`
DENSE_SINGLE = {
    "dense_jax_nocond_f64": (False, "batch", "jacfwd"),
    "dense_jax_cond_f64": (True, "batch", "jacfwd"),
    "dense_jax_seq_f64": (True, "seq", "jacfwd"),
    "dense_jax_joseph_f64": (True, "joseph", "jacfwd"),
    "dense_jax_analytic_f64": (True, "batch", "analytic"),
    "dense_jax_seq_analytic_f64": (True, "seq", "analytic"),
    "dense_jax_joseph_analytic_f64": (True, "joseph", "analytic"),
    "dense_jax_joseph_fused_f64": (True, "joseph", "jacfwd", "fused"),
}
#: the dense peer's forms timed in the B = 1024 batch, name → (skip_empty, update, jac)
DENSE_BATCH = {
    "cond": (True, "batch", "jacfwd"),
    "analytic": (True, "batch", "analytic"),
    "seq_analytic": (True, "seq", "analytic"),
    "joseph_analytic": (True, "joseph", "analytic"),
}

#: the feature ladder from a plain dense JAX EKF to jaxnav's engine: (single-run key, rung, what
#: it changes with respect to the rung above); every rung runs the same model on the same flight
ABLATION = (
    (
        "dense_jax_nocond_f64",
        "plain dense JAX EKF",
        "jacfwd Jacobians; batch update of all ranges (M × M solve, Joseph form A P Aᵀ + K R Kᵀ) "
        "and injection J P Jᵀ at every step, discarded by a select where no range is present",
    ),
    (
        "dense_jax_cond_f64",
        "+ skip reading-free steps",
        "the update and the injection under a lax.cond, run only at the 1 in 10 steps with a range",
    ),
    (
        "dense_jax_seq_f64",
        "+ sequential scalar updates",
        "one scalar update per range, re-linearised after each (the reference's order), still the "
        "dense Joseph form (two n × n × n products per range)",
    ),
    (
        "dense_jax_joseph_f64",
        "+ O(n²) scalar Joseph",
        "P − K bᵀ − b Kᵀ + S K Kᵀ with b = P hᵀ: no n × n × n product in the update",
    ),
    (
        "dense_jax_joseph_analytic_f64",
        "+ analytic Jacobians",
        "F, G from model.jacobians, J from model.inject_jac, H from nav_jac instead of jax.jacfwd",
    ),
    (
        "jaxnav_dense_f64",
        "jaxnav engine, no structure",
        "jaxnav.filter.run on the model with structure=None: dense F P Fᵀ + G Q Gᵀ from "
        "model.jacobians, the model's O(n²) injection, the range updates as a scan over the anchor "
        "columns, the engine's gate and outputs",
    ),
    (
        "jaxnav_fullcov_f64",
        "+ structured prediction",
        "the model's Structure without its reduced block: the prediction from the block structure "
        "of F and G on the full 26 × 26 P",
    ),
    (
        "jaxnav_f64_dots",
        "+ reduced covariance",
        "the (16, 16) block that is non-zero after a reset carried alone; products as dots",
    ),
    ("jaxnav_f64", "+ fused products", "the prediction's products as multiply-reduces (products='fused')"),
)


#: [m] the dense forms whose positions are within this of the NumPy reference's (f64) compute
#: the reference's estimate; the batch-update forms differ by their one linearisation per step
SAME_POSITIONS_M = 1e-6


def fastest_matching(single: dict, res: dict) -> str | None:
    """The fastest dense form whose positions are within :data:`SAME_POSITIONS_M` of the reference's."""
    ok = [k for k in DENSE_SINGLE if (res["max_position_diff_m"].get(k) or np.inf) <= SAME_POSITIONS_M]
    return max(ok, key=single.get) if ok else None


def ablation(single: dict, diffs: dict, prefix: str = "single") -> list:
    """The rungs of :data:`ABLATION` with their steps/s, round-by-round speed ratios to jaxnav
    (``jaxnav_f64 ÷ it``) and to the rung above (``it ÷ above``), and position differences."""
    out, above = [], None
    for key, rung, change in ABLATION:
        out.append(
            {
                "key": key,
                "rung": rung,
                "change": change,
                "steps_per_s": single[key],
                "jaxnav_over_it": ratio_spread("jaxnav_f64", key, prefix),
                "it_over_above": None if above is None else ratio_spread(key, above, prefix),
                "max_position_diff_m": diffs[key],
            }
        )
        above = key
    return out


def dynamax_setup(model, params, flight, x0, P0, ref_post):
    """Arguments of dynamax's EKF for the folded formulation (see the module docstring)."""
    dtype = x0.dtype
    anchors = flight.anchors.astype(dtype)
    M = anchors.shape[0]
    eye = jnp.eye(x0.shape[0], dtype=dtype)
    t = flight.t
    dt = jnp.concatenate([jnp.diff(t), jnp.median(jnp.diff(t))[None]]).astype(dtype)
    u = jnp.concatenate([flight.accel, flight.gyro], axis=-1).astype(dtype)
    mask = flight.range_mask.astype(dtype)
    # inputs[t] = [u_{t-1}, dt_{t-1}, mask_t]: dynamax predicts t → t+1 with inputs[t+1]
    u_prev = jnp.concatenate([jnp.zeros((1, 6), dtype), u[:-1]])
    dt_prev = jnp.concatenate([jnp.ones((1,), dtype) * dt[0], dt[:-1]])
    inputs = jnp.concatenate([u_prev, dt_prev[:, None], mask], axis=1)

    def f(x, inp):
        xi = model.inject(x, eye)[0]
        return model.transition(xi, inp[:6], inp[6], params)

    def h(x, inp):
        r = jax.vmap(lambda a: jnp.linalg.norm(model.position(x) - a))(anchors)
        return jnp.where(inp[7 : 7 + M] > 0, r, 0.0)

    y = jnp.where(flight.range_mask, flight.ranges.astype(dtype), 0.0)
    sig = jnp.broadcast_to(jnp.asarray(params.sigma_r, dtype), (M,))

    # Q_t for the step into t (dynamax reads dynamics_covariance[t+1] when predicting t → t+1)
    def gqg(x, uk, dk):
        _, G = model.jacobians(x, uk, dk, params)
        return G @ model.process_cov(params, dk) @ G.T

    Qs = jax.jit(jax.vmap(gqg))(ref_post, u, dt)
    Qs = jnp.concatenate([Qs[:1], Qs[:-1]])
    return (f, h), (x0, P0, Qs, jnp.diag(sig**2), y, inputs)


def dynamax_run_fn(fns):
    """Jitted dynamax EKF over the arrays of :func:`dynamax_setup` → injected positions (T, 3)."""
    from dynamax.nonlinear_gaussian_ssm import ParamsNLGSSM, extended_kalman_filter

    f, h = fns

    def run(m0, S0, Qs, R, y, inputs):
        dparams = ParamsNLGSSM(
            initial_mean=m0,
            initial_covariance=S0,
            dynamics_function=f,
            dynamics_covariance=Qs,
            emission_function=h,
            emission_covariance=R,
        )
        post = extended_kalman_filter(dparams, y, inputs=inputs, output_fields=["filtered_means"])
        xm = post.filtered_means
        return xm[:, 0:3] + xm[:, 10:13]  # the injected position p + δp

    return jax.jit(run)


# ------------------------------------------------------------------------------------------------


COMPILE_S: dict = {}
#: jaxnav batches above this many points run as a lax.map over vmapped chunks of it (sweep.py)
INNER_CHUNK = 64


def warm(name, fn):
    """First call (compilation + one run), timed into COMPILE_S."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    COMPILE_S[name] = time.perf_counter() - t0


#: every timed repeat [s] per timing label, written to the JSON as ``timings_s`` (the spread)
TIMES: dict[str, list[float]] = {}


def interleaved(fns: dict, rounds: int, prefix: str) -> dict:
    """Median seconds per call of each function, timed in interleaved rounds (A B C A B C …) so
    that a change of load hits every implementation alike; every time goes to ``TIMES``."""
    ts: dict = {k: [] for k in fns}
    out: dict = {}
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            out[k] = jax.block_until_ready(fn())
            ts[k].append(time.perf_counter() - t0)
    for k, v in ts.items():
        TIMES[f"{prefix}/{k}"] = v
    return {k: float(np.median(v)) for k, v in ts.items()}, out


def ratio_spread(a: str, b: str, prefix: str) -> dict:
    """Round-by-round ratio speed(a) / speed(b) = time(b) / time(a): median, min and max."""
    r = np.asarray(TIMES[f"{prefix}/{b}"]) / np.asarray(TIMES[f"{prefix}/{a}"])
    return {"median": float(np.median(r)), "min": float(r.min()), "max": float(r.max())}


def machine_info():
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    vers = {}
    for mod in ("jax", "jaxlib", "numpy", "filterpy", "dynamax", "optax"):
        try:
            vers[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001
            vers[mod] = None
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_avg_1_5_15min": load,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "devices": [str(d) for d in jax.devices()],
        "backend": jax.default_backend(),
        "versions": vers,
        "xla_cpu_threads": os.environ.get("PJRT_NPROC", "default (one per core)"),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


#: the XLA settings of ``--grid``: (name, threads, loop-kernel bytes, library fusions); threads 0
#: is XLA's default pool of one thread per core, loop kernels 0 XLA's default 1 kB threshold,
#: library fusions "xla" XLA's default set of YNNPACK fusions
GRID = tuple(
    (f"threads={tn},loop_kernels={ln},library_fusions={fn}", t, lk, f)
    for tn, t in (("1", 1), ("per_core", 0))
    for ln, lk in (("on", LOOP_KERNEL_BYTES), ("off", 0))
    for fn, f in (("dot", LIBRARY_FUSIONS), ("xla", "xla"))
)


def _clean_env(threads: int, loop_bytes: int) -> dict:
    """The environment of one grid subprocess: this process's, with the pool size, the
    loop-kernel threshold, the library fusions and the fusion emitters removed (the subprocess
    sets its own)."""
    from jaxnav.runtime import EMITTER_OPTION, ENV, LIBRARY_OPTION, LOOP_OPTION, XLA_ENV

    env = dict(os.environ)
    env.pop(ENV, None)
    if threads > 0:
        env[ENV] = str(threads)
    flags = []
    for f in env.get(XLA_ENV, "").split():
        if f.startswith("--xla_backend_extra_options="):
            opts = [o for o in f.split("=", 1)[1].split(",") if o and not o.startswith(LOOP_OPTION + "=")]
            if not opts:
                continue
            f = "--xla_backend_extra_options=" + ",".join(opts)
        if not f.startswith((f"--{LIBRARY_OPTION}=", f"--{EMITTER_OPTION}=")):
            flags.append(f)
    env[XLA_ENV] = " ".join(flags)
    return env


def _spread(ta: list, tb: list) -> dict:
    """Speed of a over b from two timing lists [s]: the ratio of their medians, and as min / max
    the ratios of the extremes (slowest a over fastest b, fastest a over slowest b), for timings
    from different processes, whose rounds are not paired."""
    return {
        "median": float(np.median(tb) / np.median(ta)),
        "min": float(min(tb) / max(ta)),
        "max": float(max(tb) / min(ta)),
        "paired": False,
    }


def run_grid(args) -> int:
    """``--grid``: the benchmark once per setting of :data:`GRID`, each in a fresh process (XLA
    reads the settings when it starts); one JSON whose headline figures (``single``,
    ``batch_total``, the dense peer's best form, the gradient) take each implementation's best
    setting (``best_setting``), every setting's whole result under ``grid``."""
    import subprocess
    import tempfile

    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))  # noqa: E731
    t_start = time.perf_counter()
    runs: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, threads, lk, lib in GRID:
            out = Path(tmp) / f"{name}.json"
            cmd = [sys.executable, str(Path(__file__).resolve()), "--threads", str(threads), "--loop-kernels", str(lk)]
            cmd += ["--library-fusions", lib, "--fusion-emitters", args.fusion_emitters]
            cmd += ["--out", str(out)]
            for flag, v in (
                ("--repeat", args.repeat),
                ("--duration", args.duration),
                ("--batch-steps", args.batch_steps),
            ):
                if v is not None:
                    cmd += [flag, str(v)]
            if args.quick:
                cmd.append("--quick")
            if args.cache:
                cmd += ["--cache", args.cache]
            log(f"grid: {name} ...")
            t0 = time.perf_counter()
            p = subprocess.run(cmd, env=_clean_env(threads, lk), stdout=subprocess.DEVNULL)
            if p.returncode != 0:
                print(f"throughput.py --grid: the run under {name} failed (exit {p.returncode})", file=sys.stderr)
                return 1
            runs[name] = json.loads(out.read_text())
            log(f"grid: {name} done in {time.perf_counter() - t0:.0f} s")
    res = combine_grid(runs)
    res["command"] = "python benchmarks/throughput.py " + " ".join(sys.argv[1:])
    res["seconds_total"] = time.perf_counter() - t_start
    return emit(res, args)


def combine_grid(runs: dict) -> dict:
    """One result from the per-setting results ``runs`` (name → the JSON of one run): each
    implementation's figures from its fastest setting; ratios between implementations whose best
    settings differ are :func:`_spread` of their timings (unpaired)."""
    import copy

    base_name = GRID[0][0]
    res = copy.deepcopy(runs[base_name])
    names = list(runs)
    best: dict = {"single": {}, "batch_total": {}}
    times: dict = {}

    def pick(rate_of):
        """The setting with the highest rate (None where no setting has one)."""
        got = {n: rate_of(runs[n]) for n in names}
        got = {n: v for n, v in got.items() if v is not None}
        return max(got, key=got.get) if got else None

    # single runs: each implementation and each dense form in its best setting
    for k in runs[base_name]["single"]:
        if k == "dense_jax_f64":
            continue
        n = pick(lambda r, k=k: r["single"].get(k))
        if n is None:
            continue
        best["single"][k] = n
        res["single"][k] = runs[n]["single"][k]
        times[f"single/{k}"] = runs[n]["timings_s"][f"single/{k}"]
        res["max_position_diff_m"][k] = runs[n]["max_position_diff_m"].get(k)
    dense = max(DENSE_SINGLE, key=lambda k: res["single"][k])
    res["dense_best"] = {"single_f64": dense, "single_f64_same_positions": fastest_matching(res["single"], res)}
    res["single"]["dense_jax_f64"] = res["single"][dense]
    best["single"]["dense_jax_f64"] = best["single"][dense]
    res["max_position_diff_m"]["dense_jax_f64"] = res["max_position_diff_m"][dense]

    def ratio(prefix: str, ka: str, kb: str, sa: str, sb: str) -> dict:
        """Speed of ``ka`` under setting ``sa`` over ``kb`` under ``sb`` (paired rounds if the same)."""
        ta, tb = runs[sa]["timings_s"][f"{prefix}/{ka}"], runs[sb]["timings_s"][f"{prefix}/{kb}"]
        if sa == sb:
            r = np.asarray(tb) / np.asarray(ta)
            return {"median": float(np.median(r)), "min": float(r.min()), "max": float(r.max()), "paired": True}
        return _spread(ta, tb)

    sj = best["single"]["jaxnav_f64"]
    res["single_ratio"] = {}
    for k in res["single"]:
        if k == "jaxnav_f64" or res["single"][k] is None:
            continue
        kk = dense if k == "dense_jax_f64" else k
        res["single_ratio"][f"jaxnav_f64/{k}"] = ratio("single", "jaxnav_f64", kk, sj, best["single"][kk])

    # batches: jaxnav per B, the dense peer over its forms × layouts, each in its best setting
    res["batch_dense_detail"], res["dense_best"]["batch_setting"] = {}, {}
    for d in ("f64", "f32"):
        if runs[base_name]["batch_total"][f"jaxnav_{d}"]["1024"] is None:
            continue
        for B in res["batch_total"][f"jaxnav_{d}"]:
            n = pick(lambda r, d=d, B=B: r["batch_total"][f"jaxnav_{d}"][B])
            if n is None:
                continue
            res["batch_total"][f"jaxnav_{d}"][B] = runs[n]["batch_total"][f"jaxnav_{d}"][B]
            best["batch_total"][f"jaxnav_{d}/{B}"] = n
            times[f"batch_{d}/jaxnav_B{B}"] = runs[n]["timings_s"][f"batch_{d}/jaxnav_B{B}"]
        detail = {}
        for form in runs[base_name]["batch_dense_detail"][d]:
            n = pick(lambda r, d=d, form=form: r["batch_dense_detail"][d][form])
            detail[form] = (runs[n]["batch_dense_detail"][d][form], n)
        form = max(detail, key=lambda f: detail[f][0])
        n = detail[form][1]
        res["batch_dense_detail"][d] = {f: v for f, (v, _) in detail.items()}
        res["dense_best"][f"batch_{d}"] = form
        res["dense_best"]["batch_setting"][d] = {f: s for f, (_, s) in detail.items()}
        res["batch_total"][f"dense_vmap_{d}"]["1024"] = detail[form][0]
        best["batch_total"][f"dense_vmap_{d}/1024"] = n
        lab = "dense_" + form.replace("/", "_") + "_B1024"
        times[f"batch_{d}/{lab}"] = runs[n]["timings_s"][f"batch_{d}/{lab}"]
        res["batch_ratio"][f"jaxnav_{d}/dense_vmap_{d} B=1024"] = ratio(
            f"batch_{d}", "jaxnav_B1024", lab, best["batch_total"][f"jaxnav_{d}/1024"], n
        )

    # the gradient: the setting where value_and_grad is fastest
    n = min(names, key=lambda n: runs[n]["grad_seconds"])
    best["grad"] = n
    for k in (
        "grad_over_forward",
        "grad_over_forward_spread",
        "grad_seconds",
        "grad_temp_mb",
        "grad_mode",
        "grad_over_forward_by_mode",
    ):
        res[k] = runs[n].get(k)
    for k in ("grad/forward", "grad/value_and_grad", "grad/value_and_grad_forward_mode"):
        if k in runs[n]["timings_s"]:
            times[k] = runs[n]["timings_s"][k]

    # the ablation stays within one setting (its rounds are paired); each rung's best setting is
    # added to it
    for rung in res["ablation"]:
        n = best["single"][rung["key"]]
        rung["best_setting"] = {"setting": n, "steps_per_s": res["single"][rung["key"]]}
    res["ablation_setting"] = base_name
    res["best_setting"] = best
    res["timings_s"] = times
    res["grid"] = runs
    res["machine"]["load_avg_1_5_15min"] = runs[names[-1]]["machine"]["load_avg_1_5_15min"]
    res["machine"]["xla_cpu_threads"] = "grid (best_setting)"
    res["machine"]["xla_flags"] = "grid (best_setting)"
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument(
        "--out",
        default=None,
        help="write the JSON object to this file (default benchmarks/results/throughput.json, with "
        "--quick benchmarks/results/throughput_quick.json, so that a smoke run leaves the committed "
        "result alone; '-': none)",
    )
    ap.add_argument(
        "--quick", action="store_true", help="short problem sizes (a smoke run: its time is mostly compilation)"
    )
    ap.add_argument("--repeat", type=int, default=None, help="interleaved timing rounds (medians; default 5, quick 1)")
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="XLA CPU threads for every JAX implementation (PJRT_NPROC; 0: one per core; default 1)",
    )
    ap.add_argument(
        "--loop-kernels",
        type=int,
        default=None,
        metavar="BYTES",
        help="XLA's loop-kernel threshold for every JAX implementation (jaxnav.runtime."
        "set_cpu_loop_kernels; 0: XLA's default of 1 kB; default 1000000)",
    )
    ap.add_argument(
        "--library-fusions",
        default=LIBRARY_FUSIONS,
        metavar="TYPES",
        help="the operations XLA may hand to YNNPACK, for every JAX implementation (jaxnav.runtime."
        "set_cpu_library_fusions; 'xla': XLA's default; default 'dot')",
    )
    ap.add_argument(
        "--fusion-emitters",
        choices=("elemental", "mlir", "xla"),
        default="elemental",
        help="the code generator of XLA's fused loops, for every JAX implementation (jaxnav.runtime."
        "set_cpu_fusion_emitters; 'xla': XLA's default, 'mlir'; default 'elemental')",
    )
    ap.add_argument("--duration", type=float, default=None, help="flight length [s] (default 120, quick 5)")
    ap.add_argument(
        "--batch-steps", type=int, default=None, help="steps per run in the batched timings (default 1000, quick 10)"
    )
    ap.add_argument(
        "--cache",
        default=os.environ.get("JAX_COMPILATION_CACHE_DIR"),
        help="persistent XLA compilation cache directory (default $JAX_COMPILATION_CACHE_DIR; "
        "timings never include compilation, the cache only shortens the wall time)",
    )
    ap.add_argument(
        "--grid",
        action="store_true",
        help="run the whole benchmark under each XLA setting (threads 1 / one per core × loop kernels "
        "on / off) in subprocesses; the headline figures take each implementation's best setting",
    )
    args = ap.parse_args(argv)
    if args.grid:
        return run_grid(args)
    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    quick = args.quick
    repeat = args.repeat or (1 if quick else 5)
    duration = args.duration or (5.0 if quick else 120.0)
    batch_steps = args.batch_steps or (10 if quick else 1000)
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))  # noqa: E731
    t_start = time.perf_counter()

    flight, truth = simulate(jax.random.PRNGKey(0), SimConfig(duration=duration))
    prep = sw.prepare(flight, "two_level_raw")
    model = MODELS["two_level"]
    params = prep.params
    x0, P0 = sw.initial(model, model.dim, "none", params, prep.start)
    T = int(flight.t.shape[0])
    sigma_r = float(np.asarray(params.sigma_r).ravel()[0])
    res = {
        "problem": {
            "duration_s": duration,
            "steps": T,
            "anchors": int(flight.anchors.shape[0]),
            "imu_hz": 100,
            "range_hz": 10,
            "model": "two_level (26 states)",
            "batch_steps": batch_steps,
            "repeat": repeat,
            "quick": quick,
        }
    }
    single, pos = {}, {}

    npm = NumpyTwoLevel(params.noise, float(params.g0))
    fns: dict = {"numpy": lambda: numpy_ekf(npm, flight, x0, P0, sigma_r)}
    try:
        import filterpy  # noqa: F401

        fns["filterpy"] = lambda: filterpy_ekf(npm, flight, x0, P0, sigma_r)
    except ImportError:
        pass
    f32 = with_dtype(flight, jnp.float32)
    p32 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params)
    x32, P32 = x0.astype(jnp.float32), P0.astype(jnp.float32)
    fns["jaxnav_f64"] = lambda: kf.run(model, params, flight, x0, P0).position
    fns["jaxnav_f64_dots"] = lambda: kf.run(model, params, flight, x0, P0, products="dots").position
    fns["jaxnav_f32"] = lambda: kf.run(model, p32, f32, x32, P32).position
    # the engine without its speed hooks: the same model with no Structure (dense prediction), and
    # with its Structure but not the reduced block (structured prediction on the full 26 × 26 P)
    m_dense = model._replace(structure=None)
    m_full = model._replace(structure=model.structure._replace(reduced=None))
    fns["jaxnav_dense_f64"] = lambda: kf.run(m_dense, params, flight, x0, P0).position
    fns["jaxnav_fullcov_f64"] = lambda: kf.run(m_full, params, flight, x0, P0).position
    dense = jax.jit(dense_run, static_argnums=(0, 5, 6, 7, 8))
    for key, form in DENSE_SINGLE.items():
        fns[key] = lambda form=form: dense(model, params, flight, x0, P0, *form)
    try:
        # reference posteriors (after injection) for dynamax's precomputed G Q Gᵀ
        ref_post = kf.run(model, params, flight, x0, P0).x
        fns_d, dargs = dynamax_setup(model, params, flight, x0, P0, ref_post)
        dyn = dynamax_run_fn(fns_d)
        fns["dynamax"] = lambda: dyn(*dargs)
    except ImportError:
        pass
    for k, fn in fns.items():
        if k not in ("numpy", "filterpy"):
            log(f"compiling {k} ...")
            warm(k, fn)
    log(f"single runs ({T} steps), {repeat} interleaved rounds ...")
    med, pos = interleaved(fns, repeat, "single")
    single = {k: T / v for k, v in med.items()}
    single.setdefault("filterpy", None)
    single.setdefault("dynamax", None)
    res["single"] = single
    res["single_ratio"] = {f"jaxnav_f64/{k}": ratio_spread("jaxnav_f64", k, "single") for k in fns if k != "jaxnav_f64"}

    ref = pos["numpy"]
    res["max_position_diff_m"] = {
        k: float(np.max(np.abs(np.asarray(v, float) - ref))) for k, v in pos.items() if k != "numpy"
    }
    # the headline dense peer: the fastest of its forms (a skeptic's choice), even one whose batch
    # update gives other positions; the fastest that gives the reference's is named as well
    best = max(DENSE_SINGLE, key=single.get)
    res["dense_best"] = {"single_f64": best, "single_f64_same_positions": fastest_matching(single, res)}
    single["dense_jax_f64"] = single[best]
    res["single_ratio"]["jaxnav_f64/dense_jax_f64"] = res["single_ratio"][f"jaxnav_f64/{best}"]
    res["max_position_diff_m"]["dense_jax_f64"] = res["max_position_diff_m"][best]
    res["ablation"] = ablation(single, res["max_position_diff_m"])
    late = np.asarray(flight.t) >= 5.0  # after the start-up transient
    if late.any():
        res["max_position_diff_after_5s_m"] = {
            k: float(np.max(np.abs(np.asarray(v, float)[late] - ref[late]))) for k, v in pos.items() if k != "numpy"
        }
    res["mean_error_m"] = {
        k: float(np.mean(np.linalg.norm(np.asarray(v, float) - np.asarray(truth.pos), axis=1))) for k, v in pos.items()
    }

    # batches: B runs of `batch_steps` steps, σ_r spread around its value
    log("batches ...")
    fb = jax.tree_util.tree_map(lambda a: a, flight)
    short = fb._replace(**{k: getattr(fb, k)[:batch_steps] for k in sw.time_leaves(fb)})
    # --quick skips B = 16, 128 and the float32 batches (reported as null): compilation dominates
    batch_total = {
        "jaxnav_f64": dict.fromkeys(("1", "16", "128", "1024")),
        "jaxnav_f32": dict.fromkeys(("1", "16", "128", "1024")),
        "dense_vmap_f64": {"1024": None},
        "dense_vmap_f32": {"1024": None},
    }
    sizes = (1, 1024) if quick else (1, 16, 128, 1024)
    res["batch_dense_detail"] = {}
    res["batch_mean_error_diff_m"] = {}
    res["batch_ratio"] = {}
    for dname, dt_ in (("f64", jnp.float64),) if quick else (("f64", jnp.float64), ("f32", jnp.float32)):
        pr = sw.prepare(short, "two_level_raw", dtype=dt_)
        b = sw.make_batch([pr])
        bfns: dict = {}
        for B in sizes:
            vals = (sigma_r * np.exp(np.linspace(-0.5, 0.5, B)))[:, None].astype(np.dtype(dt_))

            def fn(b=b, vals=vals):
                return sw._batch_metrics(
                    b.model,
                    b.base_dim,
                    b.bias,
                    ("sigma_r",),
                    jnp.asarray(vals),
                    b.params,
                    b.flights,
                    b.starts,
                    inner=INNER_CHUNK,
                )["mean_error_m"]

            bfns[f"jaxnav_B{B}"] = fn
        # the dense peer at B = 1024 in each of its DENSE_BATCH forms: vmapped whole, and in lax.map
        # chunks of INNER_CHUNK as jaxnav's batch
        fl_d = sw.pad_flight(pr.flight, batch_steps)
        p_d = jax.tree_util.tree_map(lambda a: a[0], b.params)
        xd, Pd = sw.initial(model, model.dim, "none", p_d, pr.start)
        B = 1024
        vals = jnp.asarray((sigma_r * np.exp(np.linspace(-0.5, 0.5, B))).astype(np.dtype(dt_)))
        dkeys = {}
        for form, args_ in DENSE_BATCH.items():

            def dense_err(s, fl_d=fl_d, p_d=p_d, xd=xd, Pd=Pd, args_=args_):
                pos_ = dense_run(model, p_d._replace(sigma_r=s), fl_d, xd, Pd, *args_)
                return jnp.mean(sw.safe_norm(pos_ - fl_d.truth_pos))

            dv = jax.jit(jax.vmap(dense_err))
            dvc = jax.jit(lambda v, e=dense_err: jax.lax.map(jax.vmap(e), v.reshape(-1, INNER_CHUNK)).reshape(-1))
            for layout, fn_ in (("whole", dv), ("chunked", dvc)):
                dkeys[f"{form}/{layout}"] = f"dense_{form}_{layout}_B1024"
                bfns[f"dense_{form}_{layout}_B1024"] = lambda fn_=fn_, vals=vals: fn_(vals)
        for k, fn in bfns.items():
            log(f"compiling {dname} {k} ...")
            warm(f"{dname}_{k}", fn)
        log(f"batches {dname}, {repeat} interleaved rounds ...")
        bmed, bout = interleaved(bfns, repeat, f"batch_{dname}")
        # the same mean position errors: every dense form against jaxnav's batch, point by point
        ours = np.asarray(bout["jaxnav_B1024"], float).ravel()
        res["batch_mean_error_diff_m"][dname] = {
            k: float(np.max(np.abs(np.asarray(bout[t], float).ravel() - ours))) for k, t in dkeys.items()
        }
        for B in sizes:
            batch_total[f"jaxnav_{dname}"][str(B)] = B * batch_steps / bmed[f"jaxnav_B{B}"]
        # every form in both layouts; the headline dense_vmap is the fastest of them
        detail = {k: 1024 * batch_steps / bmed[t] for k, t in dkeys.items()}
        res["batch_dense_detail"][dname] = detail
        best = max(detail, key=detail.get)
        res["dense_best"][f"batch_{dname}"] = best
        batch_total[f"dense_vmap_{dname}"]["1024"] = detail[best]
        res["batch_ratio"][f"jaxnav_{dname}/dense_vmap_{dname} B=1024"] = ratio_spread(
            "jaxnav_B1024", dkeys[best], f"batch_{dname}"
        )
        log(
            f"  {dname}: "
            + ", ".join(f"{k} {1024 * batch_steps / v:.3g}" for k, v in bmed.items() if k.endswith("1024"))
        )
    res["batch_total"] = batch_total

    # gradient vs forward on the full flight
    log("gradient ...")
    bt = sw.make_batch([prep])
    names = ("sigma_r", "sigma_w_acc")
    th = jnp.zeros(2)
    vg = jax.jit(
        jax.value_and_grad(
            lambda th_, p_, fl_, st_: tn.objective(th_, bt.model, bt.base_dim, bt.bias, names, "truth", p_, fl_, st_)
        )
    )
    t0 = time.perf_counter()
    vg_c = vg.lower(th, bt.params, bt.flights, bt.starts).compile()
    COMPILE_S["value_and_grad"] = time.perf_counter() - t0
    mem = vg_c.memory_analysis()
    fwd = jax.jit(
        lambda th_, p_, fl_, st_: tn.objective(th_, bt.model, bt.base_dim, bt.bias, names, "truth", p_, fl_, st_)
    )
    warm("objective", lambda: fwd(th, bt.params, bt.flights, bt.starts))
    # forward mode, tune's choice for these two entries (tune.grad_mode): one tangent per entry
    vgf = jax.jit(
        tn.value_and_grad_fwd(
            lambda th_, p_, fl_, st_: tn.objective(
                th_, bt.model, bt.base_dim, bt.bias, names, "truth", p_, fl_, st_, checkpoint=False
            )
        )
    )
    t0 = time.perf_counter()
    vgf_c = vgf.lower(th, bt.params, bt.flights, bt.starts).compile()
    COMPILE_S["value_and_grad_forward_mode"] = time.perf_counter() - t0
    memf = vgf_c.memory_analysis()
    gmed, gout = interleaved(
        {
            "forward": lambda: fwd(th, bt.params, bt.flights, bt.starts),
            "value_and_grad": lambda: vg_c(th, bt.params, bt.flights, bt.starts),
            "value_and_grad_forward_mode": lambda: vgf_c(th, bt.params, bt.flights, bt.starts),
        },
        repeat,
        "grad",
    )
    # the same objective with and without its derivative, round by round
    fwd_t = np.asarray(TIMES["grad/forward"])
    g = np.asarray(TIMES["grad/value_and_grad"]) / fwd_t
    gf = np.asarray(TIMES["grad/value_and_grad_forward_mode"]) / fwd_t
    res["grad_mode"] = tn.grad_mode(len(names))
    res["grad_over_forward_by_mode"] = {
        "reverse": {"median": float(np.median(g)), "min": float(g.min()), "max": float(g.max())},
        "forward": {"median": float(np.median(gf)), "min": float(gf.min()), "max": float(gf.max())},
    }
    res["grad_max_abs_diff_modes"] = float(
        np.max(np.abs(np.asarray(gout["value_and_grad"][1]) - np.asarray(gout["value_and_grad_forward_mode"][1])))
    )
    res["grad_forward_mode_temp_mb"] = None if memf is None else memf.temp_size_in_bytes / 2**20
    # the headline: the gradient tune computes for this θ (grad="auto")
    gm = gf if res["grad_mode"] == "forward" else g
    res["grad_over_forward"] = float(np.median(gm))
    res["grad_over_forward_spread"] = [float(gm.min()), float(gm.max())]
    res["grad_seconds"] = gmed["value_and_grad_forward_mode" if res["grad_mode"] == "forward" else "value_and_grad"]
    res["grad_temp_mb"] = None if mem is None else mem.temp_size_in_bytes / 2**20
    if not quick:
        vg0 = jax.jit(
            jax.value_and_grad(
                lambda th_, p_, fl_, st_: tn.objective(
                    th_, bt.model, bt.base_dim, bt.bias, names, "truth", p_, fl_, st_, block=0
                )
            )
        )
        mem0 = vg0.lower(th, bt.params, bt.flights, bt.starts).compile().memory_analysis()
        res["grad_temp_mb_unchecked"] = None if mem0 is None else mem0.temp_size_in_bytes / 2**20
        # the memory of an hour of data: a 1 h, 100 Hz flight (compiled only, XLA's temporary buffers)
        log("gradient memory of a 1 h flight (compile only) ...")
        f1h, _ = simulate(jax.random.PRNGKey(0), SimConfig(duration=3600.0))
        b1h = sw.make_batch([sw.prepare(f1h, "two_level_raw")])
        res["grad_temp_mb_1h"] = {}
        for key, blk in (("checkpointed", None), ("unchecked", 0)):
            vgh = jax.jit(
                jax.value_and_grad(
                    lambda th_, p_, fl_, st_, blk=blk: tn.objective(
                        th_, b1h.model, b1h.base_dim, b1h.bias, names, "truth", p_, fl_, st_, block=blk
                    )
                )
            )
            m1h = vgh.lower(th, b1h.params, b1h.flights, b1h.starts).compile().memory_analysis()
            res["grad_temp_mb_1h"][key] = None if m1h is None else m1h.temp_size_in_bytes / 2**20
        vgh = jax.jit(
            tn.value_and_grad_fwd(
                lambda th_, p_, fl_, st_: tn.objective(
                    th_, b1h.model, b1h.base_dim, b1h.bias, names, "truth", p_, fl_, st_, checkpoint=False
                )
            )
        )
        m1h = vgh.lower(th, b1h.params, b1h.flights, b1h.starts).compile().memory_analysis()
        res["grad_temp_mb_1h"]["forward_mode"] = None if m1h is None else m1h.temp_size_in_bytes / 2**20
    res["compile_s"] = dict(COMPILE_S)
    res["timings_s"] = dict(TIMES)
    res["command"] = "python benchmarks/throughput.py " + " ".join(argv if argv is not None else sys.argv[1:])
    res["machine"] = machine_info()
    res["seconds_total"] = time.perf_counter() - t_start
    return emit(res, args)


def emit(res: dict, args) -> int:
    """Write the result to ``--out`` (unless ``-``) and print it: one JSON object with ``--json``,
    else the summary."""
    if args.out is None:
        name = "throughput_quick.json" if getattr(args, "quick", False) else "throughput.json"
        args.out = str(Path(__file__).resolve().parent / "results" / name)
    if args.out != "-":
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    if args.json:
        print(json.dumps(res))
    else:
        print_summary(res)
    return 0


def print_summary(res: dict) -> None:
    """The figures of a result, as plain text on stdout."""
    T, duration, batch_steps = res["problem"]["steps"], res["problem"]["duration_s"], res["problem"]["batch_steps"]
    single, batch_total = res["single"], res["batch_total"]
    print(
        f"problem: {T} steps ({duration:g} s, 100 Hz IMU, 4 anchors at 10 Hz), two_level 26 states; "
        f"batches of {batch_steps}-step runs"
    )
    w = max(len(k) for k in single) + 2
    print(f"{'single run':<{w}}{'steps/s':>12}{'max |Δp| vs numpy [m]':>26}")
    for k, v in single.items():
        d = res["max_position_diff_m"].get(k)
        print(f"{k:<{w}}{'n/a' if v is None else f'{v:12.4g}':>12}{'ref' if k == 'numpy' else f'{d:.2e}':>26}")
    print(f"dense peer's fastest forms: {res['dense_best']}")
    print("ablation (single run, f64):")
    for r in res["ablation"]:
        up = r["it_over_above"]
        print(
            f"  {r['rung']:<30}{r['steps_per_s']:12.4g} steps/s   jaxnav ÷ it {r['jaxnav_over_it']['median']:6.3g}"
            + ("" if up is None else f"   it ÷ above {up['median']:.3g}")
        )
    print("batched (total steps/s):")
    for k, d in batch_total.items():
        print(f"  {k:<16}" + "  ".join(f"B={b}: " + ("n/a" if v is None else f"{v:.4g}") for b, v in d.items()))
    if "grad_over_forward_by_mode" in res:
        bm = res["grad_over_forward_by_mode"]
        print(
            f"value and gradient / objective alone: forward mode {bm['forward']['median']:.2f}, "
            f"reverse mode {bm['reverse']['median']:.2f} (tune takes {res['grad_mode']} mode here)"
        )
    print(
        f"gradient / objective alone: {res['grad_over_forward']:.2f}   reverse-mode grad temp: "
        f"{res['grad_temp_mb']:.1f} MB"
        + (f" (unchecked: {res['grad_temp_mb_unchecked']:.1f} MB)" if "grad_temp_mb_unchecked" in res else "")
    )
    if "grad_temp_mb_1h" in res:
        print("grad temp, 1 h flight: " + ", ".join(f"{k} {v:.1f} MB" for k, v in res["grad_temp_mb_1h"].items()))
    if "best_setting" in res:
        print(f"best XLA settings: {res['best_setting']}")
    print(f"total {res['seconds_total']:.1f} s on {res['machine']['cpu']} ({res['machine']['cores']} cores)")


if __name__ == "__main__":
    sys.exit(main())
