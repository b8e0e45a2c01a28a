"""The in-memory flight: one pytree holding IMU, readings on one time grid, anchors and truth.

A :class:`Flight` is what every estimator scans over.  It is multi-rate and asynchronous by
construction.  Its time grid ``t`` (shape ``(T,)``) holds every IMU sample time and every reading
time (:func:`reading_grid`): a range or height taken between two IMU samples gets a grid step of
its own at its stamp, so that the filter predicts to the stamp with the IMU sample that covers it
(zero-order hold, the mechanization's own assumption) and applies the reading there, exactly.
Several ranges to one anchor between two IMU samples are all used; two at the same stamp get two
steps with a zero-length prediction between them.  ``range_mask`` says which of the ``M`` columns
have a range at a step; several anchors may arrive at one step.  ``imu_step`` marks the steps that
are IMU samples; the others repeat the IMU sample before them.  A flight built with
``placement="nearest"`` (:func:`jaxnav.io.dataset.to_flight`), or by the simulator, has only IMU
steps and readings on the nearest one.

Conventions
-----------
* ``accel``: specific force in the body frame [m/s²] (an accelerometer at rest, z up, reads +g on z).
* ``gyro``: angular rate in the body frame [rad/s].
* ``anchors``: anchor positions in the navigation frame (z up) [m], shape ``(M, 3)``.
* ``ranges``: measured tag–anchor distance [m], shape ``(T, M)``; entries where ``range_mask`` is
  False are ignored (they hold 0, never NaN, so that gradients stay finite).
* ``truth_pos``: optional truth position on the IMU grid [m], shape ``(T, 3)``; ``truth_valid``
  ``(T,)`` says where truth exists (outside the truth span, or where no truth was recorded, False).
* ``height``, ``height_mask``: optional height above the floor [m] from a downward range sensor
  (ToF / lidar along the body −z axis) on the IMU grid, shape ``(T,)``, and where it exists.
* ``lever_arm``: tag position in the body frame [m], shape ``(3,)``, or ``(M, 3)`` when each range
  column has its own tag (a robot with several tags: one column per tag–anchor pair, so
  ``anchors`` then repeats an anchor once per tag).  Zero when unknown.
* ``stationary``: optional ``(T,)`` bool, steps at which the vehicle is known to be at rest (from
  the IMU, e.g. :func:`jaxnav.calibrate.static_duration`); the filters apply a zero-velocity update
  there.  None: no such knowledge.
* ``range_sd``: optional ``(T, M)`` per-range noise 1-σ [m].  Where it is finite and positive it
  replaces the filter's ``sigma_r`` for that range (a sensor's own quality figure, or the
  range to another robot whose position is only estimated); elsewhere ``sigma_r`` applies.
* ``anchor_track``: optional ``(T, M, 3)`` anchor positions per step [m], for columns whose
  "anchor" moves (another robot's tag, :mod:`jaxnav.cooperative`); where given, the filters use it
  instead of ``anchors`` (which then holds a representative position, e.g. the mean).
* ``imu_step``: optional ``(T,)`` bool, True at the steps that are IMU samples (the first step of
  each IMU stamp); the other steps are reading times, whose ``accel``/``gyro`` repeat the IMU
  sample before them.  None: every step is an IMU sample.  Statistics of the IMU itself (rest
  detection, gravity alignment, denoising) use :func:`imu_samples`; errors against truth are
  evaluated on the IMU steps (:func:`eval_steps`), the same times whatever the readings.
* ``imu_held``: optional ``(T,)`` accelerometer white-noise density [m/s²/√Hz] of the unknown
  motion, non-zero on the steps that bridge a gap in the IMU log (:func:`bridge_imu_gaps`): their
  IMU sample is a hold, not a measurement, so the filters predict them with the accelerometer and
  gyro densities raised to it (:func:`jaxnav.filter.held_params`) and follow the ranges across the
  gap.  None: every step is measured.
* ``readings``: optional dict, sensor name → :class:`jaxnav.measurements.Readings` on the grid
  (value ``(T, d)``, covariance ``(T, d, d)``, mask ``(T,)``): plug-in measurements such as a
  position fix, fused by the engine through their :class:`~jaxnav.measurements.Measurement`.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array


class Flight(NamedTuple):
    """One flight on the IMU-rate grid (see module docstring for units and shapes)."""

    t: Array  # (T,) s
    accel: Array  # (T, 3) m/s², specific force, body frame
    gyro: Array  # (T, 3) rad/s, body frame
    ranges: Array  # (T, M) m
    range_mask: Array  # (T, M) bool
    anchors: Array  # (M, 3) m, navigation frame
    truth_pos: Optional[Array] = None  # (T, 3) m
    truth_valid: Optional[Array] = None  # (T,) bool
    lever_arm: Optional[Array] = None  # (3,) or (M, 3) m, body frame
    height: Optional[Array] = None  # (T,) m above the floor
    height_mask: Optional[Array] = None  # (T,) bool
    stationary: Optional[Array] = None  # (T,) bool, vehicle at rest (zero-velocity update)
    range_sd: Optional[Array] = None  # (T, M) m, per-range 1-σ replacing sigma_r where finite and > 0
    anchor_track: Optional[Array] = None  # (T, M, 3) m, per-step anchor positions (moving anchors)
    imu_held: Optional[Array] = None  # (T,) m/s²/√Hz, noise of the held steps bridging an IMU gap
    imu_step: Optional[Array] = None  # (T,) bool, step is an IMU sample (else a reading time)
    readings: Optional[dict] = None  # name -> jaxnav.measurements.Readings, plug-in sensors

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[-1])

    @property
    def n_anchors(self) -> int:
        return int(self.anchors.shape[-2])

    @property
    def dt(self) -> Array:
        """Step lengths ``dt[k] = t[k+1] - t[k]`` [s], shape ``(T,)``; the last repeats the median."""
        return step_lengths(self.t)


def step_lengths(t: Array) -> Array:
    """Step lengths of an IMU time grid, shape ``(T,)``; the last entry repeats the median step."""
    d = jnp.diff(t)
    return jnp.concatenate([d, jnp.median(d)[None]])


#: the unknown acceleration across an IMU gap, as a white-noise density [m/s²/√Hz]: after 1 s without
#: IMU the velocity 1-σ has grown by 3 m/s, as much as a small multirotor changes in a second
HOLD_ACCEL_SD = 3.0
#: the unknown rotation rate across a gap per unit of ``HOLD_ACCEL_SD`` [rad/s/√Hz per m/s²/√Hz]:
#: 0.5 rad/s/√Hz, an attitude 1-σ of about 30° after a second without gyro
HOLD_GYRO_PER_ACCEL = 0.5 / 3.0


def bridge_imu_gaps(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    min_gap_s: float = 0.25,
    min_gap_steps: float = 20.0,
    side_s: float = 0.1,
    accel_sd: float = HOLD_ACCEL_SD,
):
    """Fill the gaps of an IMU log with held steps at its median rate.

    A gap longer than ``max(min_gap_s, min_gap_steps × median step)`` gets grid steps at the
    median step, so that the readings taken during it (ranges, heights) keep their own times
    instead of piling onto the two samples beside it.  The held IMU values are interpolated
    between the means of the samples within ``side_s`` [s] on either side; the steps (and the last
    sample before the gap, whose interval is unmeasured too) are flagged with the density
    ``accel_sd`` (``Flight.imu_held``), since the motion across the gap is unknown.

    Returns ``(t, accel, gyro, imu_held (T',) [m/s²/√Hz], messages)``; ``imu_held`` is None and the
    inputs are returned unchanged when there is no such gap.
    """
    t = np.asarray(t, float)
    if t.shape[0] < 3:
        return t, accel, gyro, None, []
    d = np.diff(t)
    step = float(np.median(d))
    limit = max(min_gap_s, min_gap_steps * step)
    gaps = np.flatnonzero(d > limit)
    if gaps.size == 0:
        return t, accel, gyro, None, []
    accel, gyro = np.asarray(accel, float), np.asarray(gyro, float)
    pieces: list[tuple] = []  # (t, accel, gyro, held) of each measured run and each bridge
    start = 0
    msgs = []
    for g in gaps:
        held_run = np.zeros(g + 1 - start)
        # the sample before the gap predicts into the first held step: its interval is unmeasured too
        held_run[-1] = accel_sd
        pieces.append((t[start : g + 1], accel[start : g + 1], gyro[start : g + 1], held_run))
        n = int(np.ceil((t[g + 1] - t[g]) / step)) - 1
        tf = t[g] + (t[g + 1] - t[g]) * np.arange(1, n + 1) / (n + 1)
        before = (t >= t[g] - side_s) & (t <= t[g])
        after = (t >= t[g + 1]) & (t <= t[g + 1] + side_s)
        w = ((tf - t[g]) / (t[g + 1] - t[g]))[:, None]
        a0, a1 = accel[before].mean(0), accel[after].mean(0)
        g0, g1 = gyro[before].mean(0), gyro[after].mean(0)
        pieces.append((tf, (1 - w) * a0 + w * a1, (1 - w) * g0 + w * g1, np.full(n, accel_sd)))
        msgs.append(
            f"IMU gap of {t[g + 1] - t[g]:.3g} s after t = {t[g]:.3f} s bridged with {n} held step(s) at "
            f"{1 / step:.3g} Hz (IMU interpolated between its two sides; motion unknown there, "
            f"acceleration noise {accel_sd:g} m/s²/√Hz): the readings inside keep their own times"
        )
        start = g + 1
    pieces.append((t[start:], accel[start:], gyro[start:], np.zeros(t.shape[0] - start)))
    ts, As, Gs, Hs = (list(p) for p in zip(*pieces))
    return np.concatenate(ts), np.concatenate(As), np.concatenate(Gs), np.concatenate(Hs), msgs


class Grid(NamedTuple):
    """A flight's time grid built by :func:`reading_grid`.

    t : (T,) grid times [s], non-decreasing (a stamp repeats where one column has several
        readings at it).  imu_index : (T,) int, the IMU sample whose interval holds each step
        (its ``u`` drives the step's prediction).  imu_step : (T,) bool, the step is that IMU
        sample itself (its first copy).  steps : one (R_s,) int array per stream, the grid step
        of each reading (−1: outside the IMU span).
    """

    t: np.ndarray
    imu_index: np.ndarray
    imu_step: np.ndarray
    steps: list


def reading_grid(t_imu: np.ndarray, streams, snap_frac: float = 1e-3) -> Grid:
    """The time grid of a flight whose readings keep their own stamps.

    Every IMU stamp and every reading stamp inside the IMU span becomes a grid step.  A reading
    within ``snap_frac`` of the median IMU step of an IMU stamp is put on it (a clock's rounding,
    not a different time).  Readings up to half a step before the first IMU sample go onto it,
    readings up to half a step after the last one get their own steps (driven by the last
    sample); farther ones are left out (step −1).  Where one column of a stream has ``k``
    readings at one stamp, the stamp gets ``k`` consecutive steps (zero-length predictions between
    them), one reading on each: nothing is dropped.

    Parameters
    ----------
    t_imu : (N,) strictly increasing IMU times [s], N ≥ 2.
    streams : sequence of ``(t (R,), column (R,) int)``, e.g. the ranges with their column
        index and the heights with column 0.  Columns of different streams never collide.
    snap_frac : snapping tolerance as a fraction of the median IMU step.

    Returns
    -------
    :class:`Grid`.
    """
    t_imu = np.asarray(t_imu, float)
    N = t_imu.shape[0]
    step = float(np.median(np.diff(t_imu)))
    lo = t_imu[0] - 0.5 * (t_imu[1] - t_imu[0])
    hi = t_imu[-1] + 0.5 * (t_imu[-1] - t_imu[-2])
    times, keys, which = [], [], []
    for s, (tr, col) in enumerate(streams):
        tr = np.asarray(tr, float).reshape(-1)
        col = np.asarray(col, np.int64).reshape(-1)
        inside = (tr >= lo) & (tr <= hi)
        tt = np.maximum(tr[inside], t_imu[0])
        j = np.clip(np.searchsorted(t_imu, tt), 1, N - 1)
        j = np.where(np.abs(tt - t_imu[j - 1]) <= np.abs(t_imu[j] - tt), j - 1, j)
        tt = np.where(np.abs(tt - t_imu[j]) <= snap_frac * step, t_imu[j], tt)
        times.append(tt)
        keys.append(col[inside] * len(streams) + s)
        which.append(np.flatnonzero(inside))
    rt = np.concatenate(times) if times else np.zeros(0)
    key = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    # rank of each reading among the readings of its column at its stamp
    order = np.lexsort((np.arange(rt.shape[0]), key, rt))
    rs, ks = rt[order], key[order]
    new = np.ones(rs.shape[0], bool)
    new[1:] = (rs[1:] != rs[:-1]) | (ks[1:] != ks[:-1])
    start = np.maximum.accumulate(np.where(new, np.arange(rs.shape[0]), 0))
    rank = np.empty(rt.shape[0], np.int64)
    rank[order] = np.arange(rs.shape[0]) - start
    stamps = np.union1d(t_imu, rt)
    mult = np.ones(stamps.shape[0], np.int64)
    at = np.searchsorted(stamps, rt)
    np.maximum.at(mult, at, rank + 1)
    first = np.concatenate([[0], np.cumsum(mult)[:-1]])
    t = np.repeat(stamps, mult)
    imu_step = np.zeros(t.shape[0], bool)
    imu_step[first[np.searchsorted(stamps, t_imu)]] = True
    imu_index = np.cumsum(imu_step) - 1
    pos = first[at] + rank
    out, k = [], 0
    for s, (tr, _) in enumerate(streams):
        n = np.asarray(tr).reshape(-1).shape[0]
        st = np.full(n, -1, np.int64)
        m = which[s].shape[0]
        st[which[s]] = pos[k : k + m]
        k += m
        out.append(st)
    return Grid(t, imu_index, imu_step, out)


def imu_samples(flight: Flight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The IMU samples of a flight, without the reading steps: ``(t (N,), accel (N, 3), gyro (N, 3))``
    as NumPy arrays."""
    t, a, g = (np.asarray(v) for v in (flight.t, flight.accel, flight.gyro))
    if flight.imu_step is None:
        return t, a, g
    m = np.asarray(flight.imu_step, bool)
    return t[m], a[m], g[m]


def with_imu(flight: Flight, accel, gyro) -> Flight:
    """The flight with new IMU samples ``accel``, ``gyro`` (N, 3) (one row per IMU step, as from
    :func:`imu_samples`), repeated onto the reading steps that follow each."""
    dt_a, dt_g = flight.accel.dtype, flight.gyro.dtype
    if flight.imu_step is not None:
        idx = np.cumsum(np.asarray(flight.imu_step, bool)) - 1
        accel, gyro = np.asarray(accel)[idx], np.asarray(gyro)[idx]
    return flight._replace(accel=jnp.asarray(accel, dt_a), gyro=jnp.asarray(gyro, dt_g))


def eval_steps(flight: Flight) -> np.ndarray:
    """(T,) bool: the steps where an estimate is compared with truth — the IMU steps with valid
    truth, so that a flight's errors are evaluated at the same times however its readings are
    placed."""
    T = int(np.shape(flight.t)[0])
    m = np.ones(T, bool) if flight.truth_valid is None else np.asarray(flight.truth_valid, bool)
    if flight.truth_pos is None:
        m = np.zeros(T, bool)
    if flight.imu_step is not None:
        m = m & np.asarray(flight.imu_step, bool)
    return m


def place_ranges(
    t_imu: np.ndarray,
    t_range: np.ndarray,
    anchor_index: np.ndarray,
    rng: np.ndarray,
    n_anchors: int,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Put asynchronous range rows on the IMU grid (nearest step).

    Parameters
    ----------
    t_imu : (T,) sorted IMU times [s].
    t_range, anchor_index, rng : (R,) range time [s], anchor index (0..M-1) and range [m] per row.
    n_anchors : M.

    Returns
    -------
    ranges : (T, M) float, range_mask : (T, M) bool, n_collisions : int
        ``n_collisions`` counts rows that landed on a grid cell already taken by the same anchor
        (the later row wins); it is reported, never silently dropped.
    """
    t_imu = np.asarray(t_imu, dtype=float)
    T = t_imu.shape[0]
    idx = np.searchsorted(t_imu, t_range)
    idx = np.clip(idx, 1, T - 1)
    left = t_imu[idx - 1]
    right = t_imu[idx]
    idx = np.where(np.abs(t_range - left) <= np.abs(right - t_range), idx - 1, idx)
    inside = (t_range >= t_imu[0] - 0.5 * (t_imu[1] - t_imu[0])) & (
        t_range <= t_imu[-1] + 0.5 * (t_imu[-1] - t_imu[-2])
    )
    ranges = np.zeros((T, n_anchors))
    mask = np.zeros((T, n_anchors), dtype=bool)
    collisions = 0
    for i, a, r, ok in zip(idx, anchor_index, rng, inside):
        if not ok:
            continue
        if mask[i, a]:
            collisions += 1
        ranges[i, a] = r
        mask[i, a] = True
    return ranges, mask, collisions


def interpolate_truth(t_imu: np.ndarray, t_truth: np.ndarray, pos: np.ndarray):
    """Linearly interpolate truth positions onto the IMU grid.

    Returns ``(truth_pos (T, 3), truth_valid (T,))``; steps outside the truth span are invalid
    (their position is held at the nearest truth sample, never NaN).
    """
    t_imu = np.asarray(t_imu, float)
    out = np.stack([np.interp(t_imu, t_truth, pos[:, j]) for j in range(3)], axis=-1)
    valid = (t_imu >= t_truth[0]) & (t_imu <= t_truth[-1])
    return out, valid


def with_dtype(flight: Flight, dtype) -> Flight:
    """Cast the floating-point leaves of a flight to ``dtype`` (e.g. ``jnp.float32``)."""

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, flight)


# ----------------------------------------------------------------------------------------------
# padding to shared lengths: one compiled program for flights of similar length

#: Flight leaves that are not per step (never sliced).
_STATIC_LEAVES = ("anchors", "lever_arm")
#: Per-step value leaves padded by repeating the last sample (the others are padded with zeros).
_REPEAT_LEAVES = ("accel", "gyro", "truth_pos")
#: The shortest padded length: runs this short cost microseconds a step, a compilation seconds.
MIN_BUCKET = 512


def bucket_length(T: int) -> int:
    """The length a run of ``T`` steps is padded to: :data:`MIN_BUCKET` for short runs, else the
    least of ``2^k · {1, 1.25, 1.5, 1.75}`` that holds it (at most 25 % longer), so that flights
    of similar length share one compiled program (a compilation costs seconds, a padded step
    microseconds)."""
    if T <= MIN_BUCKET:
        return MIN_BUCKET
    base = 1 << (int(T).bit_length() - 1)
    for f in (4, 5, 6, 7, 8):
        if base * f // 4 >= T:
            return base * f // 4
    raise AssertionError("unreachable")


def _is_traced(a) -> bool:
    return isinstance(a, jax.core.Tracer)


def pad_steps(a, start: int, length: int, repeat: bool = False):
    """Rows ``[start, start + length)`` of a per-step array, padded past its end with zeros (or
    with its last row, ``repeat=True``).  Arrays in host memory are cut and padded by NumPy (no
    compiled program per shape); traced ones, and arrays on an accelerator (no round trip to the
    host), with ``jax.numpy``."""
    stop = min(start + length, a.shape[0])
    pad = length - (stop - start)
    if not _on_host(a):
        a = a[start:stop]
        if pad <= 0:
            return a
        tail = jnp.repeat(a[-1:], pad, axis=0) if repeat else jnp.zeros((pad,) + a.shape[1:], a.dtype)
        return jnp.concatenate([a, tail], axis=0)
    h = np.asarray(a)[start:stop]
    if pad > 0:
        fill = np.repeat(h[-1:], pad, axis=0) if repeat else np.zeros((pad,) + h.shape[1:], h.dtype)
        h = np.concatenate([h, fill], axis=0)
    return jnp.asarray(h)


def pad_times(t, start: int, length: int):
    """Times ``[start, start + length)`` of a grid, continued past its end at the median step
    (host arrays by NumPy, others by ``jax.numpy``, as :func:`pad_steps`)."""
    T = t.shape[0]
    stop = min(start + length, T)
    pad = length - (stop - start)
    xp = np if _on_host(t) else jnp
    out = xp.asarray(t)[start:stop]
    if pad > 0:
        dt = xp.median(xp.diff(xp.asarray(t))) if T > 1 else xp.asarray(1.0, out.dtype)
        out = xp.concatenate([out, out[-1] + dt * xp.arange(1, pad + 1, dtype=out.dtype)])
    return jnp.asarray(out)


def pad_slice(flight: Flight, start: int, length: int) -> Flight:
    """Steps ``[start, start + length)`` of the flight; past its end, padded with masked steps
    (last IMU sample repeated, time continuing at the median step, masks False, values 0).
    Every per-step leaf is cut, whatever the Flight holds (ranges, height, truth…)."""
    T = flight.t.shape[0]
    new = {}
    for name in Flight._fields:
        a = getattr(flight, name)
        if name == "readings" and a is not None:  # plug-in readings: every leaf is per step
            new[name] = jax.tree_util.tree_map(lambda v: pad_steps(v, start, length), a)
            continue
        if a is None or name in _STATIC_LEAVES or name == "t" or a.ndim == 0 or a.shape[0] != T:
            continue
        new[name] = pad_steps(a, start, length, repeat=name in _REPEAT_LEAVES)
    return flight._replace(t=pad_times(flight.t, start, length), **new)


def pad_to_bucket(flight: Flight) -> Flight:
    """The flight padded with masked steps to :func:`bucket_length` (unchanged when it is one).
    The filter is causal and a padded step carries no reading, so the estimates of the real steps
    are those of the unpadded run, filtered and smoothed (the smoother's gain is zero where the
    prediction meets no reading); cut them back with :func:`head`."""
    T = int(flight.t.shape[0])
    L = bucket_length(T)
    return flight if L == T else pad_slice(flight, 0, L)


def _on_host(a) -> bool:
    """A concrete array in host memory (NumPy, or a JAX array on the CPU)."""
    if isinstance(a, np.ndarray):
        return True
    if _is_traced(a) or not isinstance(a, jax.Array):
        return False
    return all(d.platform == "cpu" for d in a.devices())


def head(tree, T: int):
    """Every per-step array of a pytree (Estimates, positions…) cut to its first ``T`` steps
    (arrays in host memory are cut by NumPy: no compiled program per shape)."""

    def cut(a):
        if getattr(a, "ndim", 0) == 0:
            return a
        return jnp.asarray(np.asarray(a)[:T]) if _on_host(a) else a[:T]

    return jax.tree_util.tree_map(cut, tree)
