"""``jaxnav denoise IN.csv OUT.csv``: SURE-Shrink wavelet denoising of an IMU CSV (Section 2.2)."""

from __future__ import annotations

import argparse
import json

from jaxnav.errors import InputError


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the ``denoise`` sub-command on an ``argparse`` sub-parsers object."""
    p = sub.add_parser(
        "denoise",
        help="SURE-Shrink wavelet denoising of an IMU CSV (t,ax,ay,az,gx,gy,gz)",
        description=(
            "Denoise each IMU axis by SURE-Shrink soft thresholding of its detail wavelet "
            "coefficients (Li et al. 2023, Section 2.2, eqs 7-14; Donoho-Johnstone hybrid rule). "
            "Writes OUT.csv with the same time stamps."
        ),
    )
    p.add_argument("input", metavar="IN.csv", help="IMU CSV with header t,ax,ay,az,gx,gy,gz")
    p.add_argument("output", metavar="OUT.csv", help="denoised IMU CSV to write")
    p.add_argument("--wavelet", default="db4", help="PyWavelets discrete wavelet (default db4)")
    p.add_argument("--levels", type=int, default=2, help="decomposition levels (default 2, as in the paper)")
    p.add_argument(
        "--rule",
        choices=("dj", "paper"),
        default="dj",
        help="hybrid rule: dj = Donoho-Johnstone SureShrink (default), paper = eq 9 as printed",
    )
    p.add_argument("--plot", metavar="FILE.png", default=None, help="save the raw-vs-denoised figure (Fig. 5)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the command; user errors raise :class:`jaxnav.errors.InputError`."""
    from jaxnav.denoise import denoise_file  # noqa: PLC0415  (keeps `jaxnav --help` fast)

    if args.levels < 1:
        raise InputError(f"--levels must be ≥ 1, got {args.levels}", field="--levels")
    if args.plot is not None and not str(args.plot).lower().endswith(".png"):
        raise InputError("--plot must name a .png file", args.plot, "--plot")
    summary = denoise_file(args.input, args.output, args.wavelet, args.levels, args.plot, args.rule)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(
        f"denoised {summary['samples']} samples ({summary['wavelet']}, {summary['levels']} levels, "
        f"rule {summary['rule']}) -> {summary['output']}"
    )
    print("axis   sigma_n        thresholds (level 1..L)           removed RMS")
    for name, a in summary["axes"].items():
        thr = " ".join(f"{v:.4g}{'u' if b == 'universal' else 's'}" for v, b in zip(a["thresholds"], a["branch"]))
        print(f"{name:<5}  {a['sigma_n']:<13.4g}  {thr:<32}  {a['removed_rms']:.4g}")
    s_means = "min(T_sure, T_univ)" if summary["rule"] == "dj" else "T_sure"
    print(f"(u = universal threshold, s = {s_means}; accel in m/s^2, gyro in rad/s)")
    if summary["plot"]:
        print(f"figure: {summary['plot']}")
    return 0
