"""Gross-outlier screening of UWB ranges before any estimator sees them.

A UWB system occasionally reports a range that is tens of metres off (a mis-detected first path,
a corrupted packet, a multipath echo far behind the direct one).  Such a range is no NLOS
excess of a metre or two, which the range models handle (Cauchy multilateration, χ² gate,
LOS/NLOS mixture); it is a reading that cannot be the distance to the vehicle.  Unscreened, it
can throw the start-up calibration and the multilateration far away before any gate has a
covariance small enough to reject it.

The test is temporal consistency per range column: the vehicle moves at most ``v_max`` [m/s],
so a range cannot differ from the median of its own column's neighbouring ranges (``k`` on
each side, itself and the ranges already flagged excluded; a few passes) by more than ``floor_m + v_max · span``, where ``span`` [s] is the
largest time between it and those neighbours.  A median of ``2k`` neighbours tolerates up to
``k − 1`` gross ranges among them, so the screen holds for outlier fractions well above 20 %
at any ranging rate where ``v_max · span`` stays small against the outliers (at 10 Hz per anchor
and ``k = 4`` the bound is ``floor_m + 0.4 s · v_max``).  Where a column has fewer than
``min_neighbours`` neighbours the reading is kept (the filters' gates then decide).

Every dropped range is counted per column and reported; nothing is dropped silently.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxnav.flight import Flight


class Screening(NamedTuple):
    """Result of :func:`screen_ranges`.

    dropped : (M,) int, ranges removed per column.  checked : (M,) int, ranges tested per column
    (those with enough neighbours).  tolerance_m : (M,) float, the median bound applied [m] (NaN
    where nothing was tested).  messages : one line per column with drops, for the run's repairs.
    """

    dropped: np.ndarray
    checked: np.ndarray
    tolerance_m: np.ndarray
    messages: list


def gross_outliers(
    t: np.ndarray,
    r: np.ndarray,
    k: int = 4,
    min_neighbours: int = 4,
    floor_m: float = 3.0,
    v_max: float = 5.0,
    iterations: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Flag the gross outliers of one range column.

    Parameters
    ----------
    t, r : (N,) sorted stamps [s] and ranges [m] of one column.
    k : neighbours on each side in the median (by order, the reading itself excluded).
    min_neighbours : fewest neighbours for a reading to be tested.
    floor_m : tolerance at zero time separation [m] (above the range noise and NLOS excess).
    v_max : fastest range rate the vehicle can produce [m/s].
    iterations : passes; each pass leaves the readings flagged by the previous one out of the
        medians (and the spans), so that a cluster of outliers does not shield itself.

    Returns
    -------
    bad : (N,) bool, gross outliers.  tested : (N,) bool.  tol : (N,) tolerance [m] (NaN untested).
    dev : (N,) signed difference from the neighbours' median [m] (NaN untested).
    """
    t = np.asarray(t, float)
    r = np.asarray(r, float)
    n = r.shape[0]
    if n == 0:
        z = np.zeros(0, bool)
        return z, z, np.zeros(0), np.zeros(0)
    nb = np.delete(np.arange(2 * k + 1), k)  # the neighbours, the centre excluded
    bad = np.zeros(n, bool)
    for _ in range(iterations):
        # neighbours flagged by the previous pass are left out of the median
        pad_r = np.concatenate([np.full(k, np.nan), np.where(bad, np.nan, r), np.full(k, np.nan)])
        pad_t = np.concatenate([np.full(k, np.nan), np.where(bad, np.nan, t), np.full(k, np.nan)])
        nr = np.lib.stride_tricks.sliding_window_view(pad_r, 2 * k + 1)[:, nb]
        nt = np.lib.stride_tricks.sliding_window_view(pad_t, 2 * k + 1)[:, nb]
        tested = np.sum(np.isfinite(nr), axis=1) >= min_neighbours
        fin = np.isfinite(nr)
        med = _nanmedian_rows(nr, tested)
        span = np.max(np.where(fin, np.abs(nt - t[:, None]), 0.0), axis=1)
        tol = np.where(tested, floor_m + v_max * np.nan_to_num(span), np.nan)
        dev = np.where(tested, r - med, np.nan)
        new = tested & (np.abs(dev) > tol)
        if np.array_equal(new, bad):
            break
        bad = new
    return bad, tested, tol, dev


def _nanmedian_rows(a: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Row-wise median of the finite entries of ``a`` where ``rows`` (at least one finite), else 0."""
    out = np.zeros(a.shape[0])
    if rows.any():
        out[rows] = np.nanmedian(a[rows], axis=1)
    return out


def screen_ranges(
    flight: Flight, k: int = 4, min_neighbours: int = 4, floor_m: float = 3.0, v_max: float = 5.0
) -> tuple[Flight, Screening]:
    """The flight with its gross-outlier ranges unmasked (see the module docstring).

    Columns with moving anchors (``flight.anchor_track``) are left as they are (their ranges
    change with two vehicles' motion).  Returns ``(flight, Screening)``.
    """
    mask = np.asarray(flight.range_mask, bool)
    M = mask.shape[1]
    dropped = np.zeros(M, int)
    checked = np.zeros(M, int)
    tol_med = np.full(M, np.nan)
    if flight.anchor_track is not None:
        return flight, Screening(dropped, checked, tol_med, [])
    t = np.asarray(flight.t, float)
    ranges = np.asarray(flight.ranges, float)
    new_mask = mask.copy()
    msgs = []
    for j in range(M):
        idx = np.flatnonzero(mask[:, j])
        bad, tested, tol, dev = gross_outliers(t[idx], ranges[idx, j], k, min_neighbours, floor_m, v_max)
        dropped[j], checked[j] = int(bad.sum()), int(tested.sum())
        if tested.any():
            tol_med[j] = float(np.median(tol[tested]))
        if bad.any():
            new_mask[idx[bad], j] = False
            msgs.append(
                f"screen_ranges: range column {j}: dropped {int(bad.sum())} of {idx.size} ranges as gross "
                f"outliers (more than {tol_med[j]:.2g} m from the median of their neighbours; median "
                f"excess {float(np.median(np.abs(dev[bad]))):.3g} m; first at t = {t[idx[bad][0]]:.3f} s)"
            )
    if not dropped.any():
        return flight, Screening(dropped, checked, tol_med, msgs)
    return flight._replace(range_mask=jnp.asarray(new_mask)), Screening(dropped, checked, tol_med, msgs)
