"""``jaxnav allan IMU.csv [--rate HZ] [--method allan|ml|both] [--json] [--plot FILE.png] [--rrw]``.

Identification of the mechanism error model (σ_w, σ_b, τ_b per axis; paper Section 3.1.2,
Section 4.2, Table 1, Figure 6) from a static IMU recording: the Allan-deviation fit (default, the
paper's method) or the maximum likelihood of :mod:`jaxnav.noise_ml` started from it.  ``--json``
prints one JSON object (the :func:`jaxnav.noise.identify_imu` shape, accepted later by
``--noise FILE``; with ``ml``/``both`` its recommended values are the ML ones, with ``*_sd``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from jaxnav.errors import InputError
from jaxnav.io.imu_csv import read_imu_csv

#: Shortest recording accepted [s]: σ_b is read at τ = 3 s and τ runs up to a quarter of the record.
MIN_DURATION_S = 12.0


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``allan`` sub-command on an ``argparse`` sub-parsers object."""
    p = sub.add_parser(
        "allan",
        help="identify IMU noise parameters (sigma_w, sigma_b, tau_b) from a static recording (Allan deviation)",
        description=(
            "Allan deviation of the six axes of a static IMU CSV (header t,ax,ay,az,gx,gy,gz) and the "
            "fit of white noise + first-order Gauss-Markov bias (paper eqs 18-22). Record > 3 h for a "
            "usable tau_b."
        ),
    )
    p.add_argument("imu", help="static IMU CSV (t [s], accel [m/s^2], gyro [rad/s])")
    p.add_argument("--rate", type=float, default=None, help="sample rate [Hz] (default: 1 / median time step)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--plot", metavar="FILE.png", default=None, help="write the Allan deviation figure (Figure 6)")
    p.add_argument("--rrw", action="store_true", help="also fit a rate random walk term (K^2 tau / 3)")
    p.add_argument(
        "--method",
        choices=("allan", "ml", "both"),
        default="allan",
        help="allan: fit of the Allan curve (the paper's, default); ml: maximum likelihood through an exact "
        "Kalman likelihood, with 1-sigma uncertainties (recommended values in the JSON); both: ml, and the "
        "table shows the Allan fit beside it",
    )
    p.set_defaults(func=run)
    return p


def _rate(t: np.ndarray, rate: float | None, path: str) -> float:
    if rate is not None:
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"--rate must be a positive number of Hz, got {rate!r}", field="--rate")
        return float(rate)
    if t.size < 2:
        raise InputError("need at least 2 samples to infer the sample rate; give --rate", path, "column t")
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise InputError("cannot infer the sample rate from the time stamps; give --rate", path, "column t")
    return 1.0 / dt


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.4g}"


def _table(res: dict[str, Any]) -> str:
    meta = res["meta"]
    lines = [
        f"Allan identification: {meta['n_samples']} samples, {meta['duration_s']:.1f} s at {meta['rate_hz']:.6g} Hz",
        "recommended = generalised least-squares fit of white + Gauss-Markov AVAR (covariance between tau values);"
        " read-off = paper's Figure 6 lines;"
        " tau_b_acf = 1/e autocorrelation time",
    ]
    cols = ("sigma_w", "sigma_b", "tau_b", "bias_instability", "sigma_w_readoff", "sigma_b_readoff", "tau_b_acf")
    for sensor in ("accel", "gyro"):
        u = res["units"][sensor]
        lines.append("")
        lines.append(
            f"{sensor}: sigma_w [{u['sigma_w']}], sigma_b [{u['sigma_b']}], tau_b [s], "
            f"bias_instability [{u['bias_instability']}]"
        )
        lines.append("axis " + "".join(f"{c:>18s}" for c in cols) + "   bias negligible")
        for axis in ("x", "y", "z"):
            d = res[sensor][axis]
            lines.append(
                f"{axis:4s} " + "".join(f"{_fmt(d[c]):>18s}" for c in cols) + f"   {_fmt(d['bias_negligible'])}"
            )
    return "\n".join(lines)


def _table_ml(res: dict[str, Any], both: bool) -> str:
    meta = res["meta"]
    lines = [
        f"Maximum-likelihood identification: {meta['n_samples']} samples, {meta['duration_s']:.1f} s at "
        f"{meta['rate_hz']:.6g} Hz (exact Kalman likelihood of white + Gauss-Markov noise; +- is 1 sigma "
        "from the observed Fisher information)" + ("; *_allan = the Allan-curve fit" if both else "")
    ]
    for sensor in ("accel", "gyro"):
        u = res["units"][sensor]
        lines.append("")
        lines.append(f"{sensor}: sigma_w [{u['sigma_w']}], sigma_b [{u['sigma_b']}], tau_b [s]")
        head = "axis " + "".join(f"{c:>24s}" for c in ("sigma_w", "sigma_b", "tau_b"))
        if both:
            head += "".join(f"{c:>14s}" for c in ("sigma_w_allan", "sigma_b_allan", "tau_b_allan"))
        lines.append(head + "   bias negligible")
        for axis in ("x", "y", "z"):
            d = res[sensor][axis]
            cells = []
            for k in ("sigma_w", "sigma_b", "tau_b"):
                sd = d.get(f"{k}_sd")
                cells.append(f"{_fmt(d[k])} +- {_fmt(sd)}" if d[k] is not None and sd is not None else _fmt(d[k]))
            row = f"{axis:4s} " + "".join(f"{c:>24s}" for c in cells)
            if both:
                row += "".join(f"{_fmt(d[k + '_allan']):>14s}" for k in ("sigma_w", "sigma_b", "tau_b"))
            lines.append(row + f"   {_fmt(d['bias_negligible'])}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Read the CSV, identify the noise model, print JSON or a table, optionally plot; returns 0."""
    from jaxnav.noise import identify_imu, strip_curves

    path = str(args.imu)
    data = read_imu_csv(path)
    rate = _rate(data.t, args.rate, path)
    n = data.t.size
    duration = n / rate
    if duration < MIN_DURATION_S:
        raise InputError(
            f"recording too short ({duration:.3g} s): the Allan analysis reads sigma_b at tau = 3 s and "
            f"needs at least {MIN_DURATION_S:g} s; record a longer static run (the paper uses > 3 h)",
            path,
            "column t",
        )
    if args.rate is None and n > 2:
        dts = np.diff(data.t)
        irregular = np.mean(np.abs(dts * rate - 1.0) > 0.1)
        if irregular > 0.01:
            print(
                f"jaxnav allan: warning: {irregular:.1%} of the time steps differ by >10 % from the median; "
                "the Allan deviation assumes uniform sampling",
                file=sys.stderr,
            )
    res = identify_imu(data.accel, data.gyro, rate, include_rrw=args.rrw, return_curves=args.plot is not None)
    method = getattr(args, "method", "allan")
    if method in ("ml", "both"):
        import jax

        jax.config.update("jax_enable_x64", True)  # the likelihood sums 10⁶ terms
        from jaxnav.noise_ml import identify_imu_ml, merge_ml

        res = merge_ml(res, identify_imu_ml(data.accel, data.gyro, rate, res, include_rrw=args.rrw))
    if args.plot is not None:
        from jaxnav.plots.allan import plot_allan

        plot_allan(res, args.plot)
    out = strip_curves(res)
    if args.json:
        print(json.dumps(out, allow_nan=False))
    elif method in ("ml", "both"):
        print(_table_ml(out, both=method == "both"))
    else:
        print(_table(out))
        if args.plot is not None:
            print(f"\nfigure written to {args.plot}")
    return 0
