"""Errors against truth and filter consistency statistics (NEES, NIS)."""

from __future__ import annotations

import numpy as np
from scipy import stats


def position_errors(est: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> dict:
    """Position error statistics over the steps where ``valid`` is True.

    est, truth : (T, 3) [m]; valid : (T,) bool.
    Returns mean 3-D error, RMSE, max, median, and per-axis mean absolute error [m], plus the
    number of steps evaluated.
    """
    est, truth, valid = np.asarray(est), np.asarray(truth), np.asarray(valid, bool)
    if not valid.any():
        nan = float("nan")
        return dict(mean_error_m=nan, rmse_m=nan, max_error_m=nan, median_error_m=nan, mean_abs_axis_m=[nan] * 3, n=0)
    d = est[valid] - truth[valid]
    e = np.linalg.norm(d, axis=1)
    return dict(
        mean_error_m=float(e.mean()),
        rmse_m=float(np.sqrt(np.mean(e**2))),
        max_error_m=float(e.max()),
        median_error_m=float(np.median(e)),
        mean_abs_axis_m=[float(v) for v in np.abs(d).mean(axis=0)],
        n=int(valid.sum()),
    )


def error_norm(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """3-D error per step [m], (T,)."""
    return np.linalg.norm(np.asarray(est) - np.asarray(truth), axis=-1)


def nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``eᵀ P⁻¹ e`` for (..., d) errors and (..., d, d) covariances."""
    err = np.asarray(err)
    sol = np.linalg.solve(np.asarray(cov), err[..., None])[..., 0]
    return np.sum(err * sol, axis=-1)


def chi2_band(dof: int, n_runs: int, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided ``prob`` band of the average of ``n_runs`` χ²(dof) variables (the averaged NEES)."""
    a = (1 - prob) / 2
    lo = stats.chi2.ppf(a, dof * n_runs) / n_runs
    hi = stats.chi2.ppf(1 - a, dof * n_runs) / n_runs
    return float(lo), float(hi)
