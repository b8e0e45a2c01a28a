"""Tables, JSON objects and figure sets shared by ``jaxnav demo`` and ``jaxnav run``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxnav.flight import Flight
from jaxnav.metrics import error_norm
from jaxnav.plots.trajectory import plot_errors, plot_trajectories, plot_zoom


def result_json(dataset: str, flight: Flight, summary: dict) -> dict:
    """The one JSON object printed by ``--json``:
    ``{"dataset", "n_imu", "methods": {name: {"mean_error_m", "rmse_m", "max_error_m", ...}}}``."""
    return {"dataset": dataset, "n_imu": int(flight.t.shape[0]), "methods": summary}


def table(summary: dict) -> str:
    """Plain-text table of mean 3-D error, RMSE, max and per-axis mean errors [m]."""
    head = f"{'method':<20}{'mean':>8}{'rmse':>8}{'max':>8}{'x':>8}{'y':>8}{'z':>8}{'time s':>9}"
    lines = [head, "-" * len(head)]
    for name, s in summary.items():
        ax = s["mean_abs_axis_m"]
        flag = "" if s.get("healthy", True) else f"  DIVERGED at step {s.get('first_bad_step')}"
        lines.append(f"{name:<20}{s['mean_error_m']:>8.3f}{s['rmse_m']:>8.3f}{s['max_error_m']:>8.3f}"
                     f"{ax[0]:>8.3f}{ax[1]:>8.3f}{ax[2]:>8.3f}{s['seconds']:>9.2f}{flag}")
    return "\n".join(lines)


def write_figures(out: Path, flight: Flight, results: dict, title: str = "") -> list[Path]:
    """Figures 7, 8 and 9 as PNG files in ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(flight.t)
    truth = None if flight.truth_pos is None else np.asarray(flight.truth_pos)
    uwb = results.get("uwb_only")
    uwb_pos = None if uwb is None else uwb.position
    uwb_valid = None if uwb is None else uwb.valid
    filters = {k: r.position for k, r in results.items() if r.estimates is not None}
    paths = []
    if filters:
        paths.append(plot_trajectories(t, truth, uwb_pos, uwb_valid, filters, out / "fig7_trajectories.png", title))
        best = "two_level" if "two_level" in filters else next(iter(filters))
        if uwb is not None:
            paths.append(plot_zoom(t, truth, uwb_pos, uwb_valid, filters[best], out / "fig8_zoom.png", name=best))
    if truth is not None:
        tv = np.ones(len(t), bool) if flight.truth_valid is None else np.asarray(flight.truth_valid)
        errs = {k: error_norm(r.position, truth) for k, r in results.items()}
        valid = {k: r.valid & tv for k, r in results.items()}
        paths.append(plot_errors(t, errs, out / "fig9_errors.png", valid, title))
    return paths
