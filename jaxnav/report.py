"""Tables, JSON objects and figure sets shared by ``jaxnav demo`` and ``jaxnav run``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxnav.flight import Flight
from jaxnav.metrics import error_norm
from jaxnav.plots.trajectory import plot_errors, plot_trajectories, plot_zoom


def result_json(dataset: str, flight: Flight, summary: dict) -> dict:
    """The one JSON object printed by ``--json``:
    ``{"dataset", "n_imu", "n_steps", "methods": {name: {"mean_error_m", "rmse_m", "max_error_m", ...}}}``
    (``n_imu`` IMU steps, ``n_steps`` grid steps: the IMU steps and the reading times between them)."""
    T = int(flight.t.shape[0])
    n_imu = T if flight.imu_step is None else int(np.sum(np.asarray(flight.imu_step)))
    return {"dataset": dataset, "n_imu": n_imu, "n_steps": T, "methods": summary}


def table(summary: dict) -> str:
    """Plain-text table of mean 3-D error, RMSE, max and per-axis mean errors [m]."""
    head = f"{'method':<20}{'mean':>8}{'rmse':>8}{'max':>8}{'x':>8}{'y':>8}{'z':>8}{'time s':>9}"
    lines = [head, "-" * len(head)]
    for name, s in summary.items():
        ax = s["mean_abs_axis_m"]
        flag = "" if s.get("healthy", True) else f"  DIVERGED at step {s.get('first_bad_step')}"
        lines.append(
            f"{name:<20}{s['mean_error_m']:>8.3f}{s['rmse_m']:>8.3f}{s['max_error_m']:>8.3f}"
            f"{ax[0]:>8.3f}{ax[1]:>8.3f}{ax[2]:>8.3f}{s['seconds']:>9.2f}{flag}"
        )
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


def write_trajectories(out: Path, t, results: dict, truth=None) -> dict[str, Path]:
    """Each method's trajectory as ``out/<method>.tum`` and the truth as ``out/truth.tum``
    (TUM format, :mod:`jaxnav.io.tum`), so that ``evo_ape tum out/truth.tum out/eskf.tum`` works.

    t : (T,) timestamps of the estimates [s] in the time base of the truth (the dataset's own
    stamps, not a re-based float32 clock).  results : method → :class:`~jaxnav.pipeline.MethodResult`
    (rows where ``valid``; filters carry their attitude, multilateration is position only and gets
    the identity quaternion).  truth : optional ``(t (K,), position (K, 3), quat_wxyz (K, 4) or None)``
    at the truth's own rate, not interpolated.  Returns name → path.
    """
    from jaxnav.io.tum import write_tum

    out = Path(out)
    paths = {}
    for name, r in results.items():
        note = "" if r.attitude is not None else "; position only (identity quaternion)"
        paths[name] = write_tum(
            out / f"{name}.tum",
            t,
            r.position,
            r.attitude,
            r.valid,
            header=f"jaxnav {name}: t x y z qx qy qz qw (body -> navigation){note}",
        )
    if truth is not None:
        tt, tp, tq = truth
        note = "" if tq is not None else "; no attitude recorded (identity quaternion)"
        paths["truth"] = write_tum(
            out / "truth.tum", tt, tp, tq, header=f"truth: t x y z qx qy qz qw (body -> navigation){note}"
        )
    return paths


def time_offset(flight: Flight, results: dict, window: float = 0.3) -> dict:
    """Constant time offset [s] between truth and each estimate that minimises the mean error,
    searched over ±``window`` in whole IMU steps (on the IMU steps of the flight) — reported only;
    the metrics use no alignment."""
    keep = np.ones(np.shape(flight.t)[0], bool) if flight.imu_step is None else np.asarray(flight.imu_step, bool)
    t = np.asarray(flight.t)[keep]
    truth = np.asarray(flight.truth_pos)[keep]
    tv = np.ones(len(t), bool) if flight.truth_valid is None else np.asarray(flight.truth_valid)[keep]
    dt = float(np.median(np.diff(t)))
    shifts = np.arange(-int(window / dt), int(window / dt) + 1)
    out = {}
    for name, r in results.items():
        best, best_e = 0.0, np.inf
        valid, pos = np.asarray(r.valid)[keep], np.asarray(r.position)[keep]  # host arrays: no compile per shift
        for s in shifts.tolist():
            a = slice(max(0, s), len(t) + min(0, s))
            b = slice(max(0, -s), len(t) + min(0, -s))
            v = valid[b] & tv[a]
            if v.sum() < 10:
                continue
            e = np.linalg.norm(pos[b][v] - truth[a][v], axis=1).mean()
            if e < best_e:
                best, best_e = float(s * dt), float(e)
        out[name] = best
    return out


def _rest_line(info) -> str:
    """What the run took from the rest period before take-off (zero-velocity updates, gyro bias)."""
    cal, cfg = info.calibration, info.config
    if cal.static_s <= 0:
        return "- at rest at the start: not detected (no zero-velocity updates, no static gyro bias)"
    zupt = (
        f"zero-velocity updates (σ {cfg.sigma_zupt:g} m/s) on its first {cal.rest_s:.2f} s"
        if cfg.zupt and cal.rest_s > 0
        else "no zero-velocity updates"
    )
    gyro = (
        f"gyro bias removed {np.round(np.asarray(cal.gyro_bias0) * 1e3, 3).tolist()} mrad/s"
        if cfg.static_gyro_bias_sd is not None and cal.gyro_bias_found
        else "gyro bias not removed"
    )
    return f"- at rest at the start for {cal.static_s:.2f} s: {zupt}; {gyro}"


def _latency_line(info) -> str:
    """How the UWB latency was obtained: profile search, delay state, or neither."""
    if info.latency_profile:
        return (
            f"- UWB latency {info.latency_s * 1e3:.0f} ms (profile innovation NLL per range: "
            + ", ".join(f"{k * 1e3:.0f} ms → {v:.4f}" for k, v in info.latency_profile.items())
            + ")"
        )
    if "latency_r" in getattr(info, "delays", {}):
        return f"- UWB latency {info.latency_s * 1e3:.0f} ms (range-delay state, see below)"
    return "- UWB latency: not estimated by this sensor kind's preset (ranges used at their stamps)"


def _delay_lines(info) -> list[str]:
    """The delay states estimated online (final filter estimate ± 1σ)."""
    names = {"latency_r": "UWB range delay", "latency_h": "height-sensor delay"}
    return [
        f"- {names.get(k, k)} state: {d['s'] * 1e3:+.0f} ± {d['sd'] * 1e3:.0f} ms (final estimate of `{d['method']}`)"
        for k, d in getattr(info, "delays", {}).items()
    ]


def self_calibration_json(info) -> dict | None:
    """The run's :class:`~jaxnav.selfcal.SelfCalibration` for ``--json`` (None when the
    configuration was not chosen from the data)."""
    sc = getattr(info, "self_calibration", None)
    if sc is None:
        return None
    return {
        "chosen": sc.chosen,
        "nll_per_range": sc.nll_per_range,
        "preset_nll_per_range": sc.given_nll_per_range,
        "n_candidates": len(sc.candidates),
        "seconds": sc.seconds,
        "one_eskf_run_s": sc.one_run_s,
        "message": sc.message(),
    }


def repairs(reader: list | None, info=None, results: dict | None = None) -> list[str]:
    """Every change made to the data or to a filter run, one line each, in the order they were
    made: the reader's (``Dataset.report``: dropped and converted rows, placements), the run's
    preparation (:attr:`jaxnav.pipeline.RunInfo.repairs`: screened ranges) and each method's
    health repairs (covariance resets and re-acquisitions after a lost lock,
    :func:`jaxnav.health.run_checked`).  The command line prints them on stderr, puts them in
    ``--json`` as ``"repairs"`` and in report.md."""
    out = list(reader or [])
    if info is not None:
        out += list(getattr(info, "repairs", ()))
    for name, r in (results or {}).items():
        for rep in (r.health or {}).get("repairs") or []:
            if not rep.get("changed", True):  # a lost lock that no restart explained: in the health report only
                continue
            out.append(
                f"{name}: {rep.get('kind', 'covariance reset')} at step {rep.get('step')} "
                f"(t = {float(rep.get('time_s', 0.0)):.3f} s): {rep.get('problem')}; {rep.get('restart')}"
            )
    return out


def write_report(path: Path, ds, flight: Flight, summary: dict, info, obj: dict, figures) -> Path:
    """``report.md``: the table of every method, what the run decided from the data, and the
    figures; it states that the metrics use no alignment (no time shift, no transform)."""
    path = Path(path)
    cfg = info.config
    lines = [
        f"# jaxnav run: {ds.name}",
        "",
        f"Source: {(ds.meta or {}).get('source', 'unknown')}",
        "",
        f"IMU steps: {flight.t.shape[0]}, range columns: {flight.anchors.shape[0]}, "
        f"duration {float(flight.t[-1] - flight.t[0]):.1f} s",
        "",
        "## Configuration (one per sensor kind; a recording of unknown kind chooses its own, below)",
        "",
        f"- sensor kind: `{cfg.kind}`; range-bias model: `{cfg.bias}`; χ² gate {cfg.gate:g}; "
        f"re-acquisition after {cfg.recover_after:g} s",
        f"- IMU white noise σ_w: accel {float(cfg.noise.sigma_w_acc[0]):g} m/s²/√Hz, gyro "
        f"{float(cfg.noise.sigma_w_gyr[0]):g} rad/s/√Hz; τ_b {float(cfg.noise.tau_b_acc[0]):g} s",
        "",
        "## Calibrated from the data itself (never from truth)",
        "",
        f"- initial position {np.round(info.calibration.p0, 3).tolist()} m, static start: "
        f"{info.calibration.static_start}",
        f"- common range offset {info.calibration.bias0:+.3f} m; per-column σ_r "
        f"{np.round(info.calibration.sigma_r, 3).tolist()} m",
        _rest_line(info),
        _latency_line(info),
        *_delay_lines(info),
        *([f"- {info.self_calibration.message()}"] if getattr(info, "self_calibration", None) is not None else []),
        "",
        "## Errors against truth [m]",
        "",
        "Metrics use **no alignment**: no time offset and no rigid transform are applied. "
        "The constant truth–estimate time offset that would minimise each method's error is "
        "reported for information only.",
        "",
        "| method | mean 3-D | RMSE | max | x | y | z | best time offset [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    offs = obj.get("truth_time_offset_s", {})
    for name, s in summary.items():
        if "mean_error_m" not in s:
            continue
        ax = s["mean_abs_axis_m"]
        lines.append(
            f"| {name} | {s['mean_error_m']:.3f} | {s['rmse_m']:.3f} | {s['max_error_m']:.3f} | "
            f"{ax[0]:.3f} | {ax[1]:.3f} | {ax[2]:.3f} | {offs.get(name, float('nan')):+.2f} |"
        )
    tum = obj.get("trajectories")
    if tum:
        lines += [
            "",
            "## Trajectories (TUM format, for evo)",
            "",
            "Each method's trajectory is in `<method>.tum` (`t x y z qx qy qz qw`, the dataset's own "
            "time stamps); `truth.tum` holds the truth samples at their own rate (not interpolated). "
            "`evo_ape tum truth.tum eskf.tum` without `-a`/`-s` applies no alignment either, so it "
            "reproduces the table above up to evo's timestamp association (nearest pose within 10 ms).",
            "",
            ", ".join(f"`{Path(v).name}`" for v in tum.values()),
        ]
    lines += ["", "## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    fixes = obj.get("repairs", ds.report)
    if fixes:
        lines += ["", "## What was repaired", ""] + [f"- {m}" for m in fixes]
    path.write_text("\n".join(lines) + "\n")
    return path
