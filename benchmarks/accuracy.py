"""Accuracy of every method on every real flight in ../shared/data (or $JAXNAV_DATA).

Usage: ``python benchmarks/accuracy.py [--json] [--out FILE.json] [--methods m1,m2] [--flights substr]
[--set JSON] [--placement stamp|nearest]``

The JSON object (every method's metrics per flight, the machine) is written to ``--out``, by default
``benchmarks/results/accuracy.json`` (the committed file that docs/real_data.md's table quotes);
``--out -`` writes none.

``--set '{"use_height": false}'`` overrides fields of every preset (an ablation, e.g. of
docs/real_data.md; lists become tuples, so ``{"latency_h": [0, 0.1]}`` works).

Converts each recording to the canonical layout in a temporary directory, runs every method with
the one preset of its sensor kind (nothing tuned per flight, nothing taken from truth), and prints a
markdown table of mean 3-D error [m] (and, with ``--json``, one JSON object with everything).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from jaxnav.config import kind_of, preset  # noqa: E402
from jaxnav.io.convert_aer1513 import convert_aer1513  # noqa: E402
from jaxnav.io.convert_miluv import convert_miluv  # noqa: E402
from jaxnav.io.dataset import to_flight  # noqa: E402
from jaxnav.pipeline import METHODS, run_methods, summarize  # noqa: E402
from jaxnav.report import self_calibration_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def finite_json(x):
    """NaN and ±inf as null (strict JSON): e.g. ``uwb_only`` on a flight where it has no fix."""
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if isinstance(x, dict):
        return {k: finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_json(v) for v in x]
    return x


def data_root() -> Path:
    env = os.environ.get("JAXNAV_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


def flights(root: Path, tmp: Path):
    for mat in sorted((root / "aer1513_crazyflie_twr" / "data").glob("*.mat")):
        yield f"aer1513/{mat.stem}", lambda mat=mat: convert_aer1513(mat, tmp / mat.stem)
    exp = root / "miluv_cirObstacles_3_random_0" / "data" / "source_data" / "miluv" / "cirObstacles_3_random_0"
    for robot in ("ifo001", "ifo002", "ifo003"):
        yield f"miluv/{robot}", lambda robot=robot: convert_miluv(exp, tmp / robot, robot=robot)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--out",
        default=str(RESULTS / "accuracy.json"),
        help="write the JSON object to this file (default benchmarks/results/accuracy.json; '-': none)",
    )
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--flights", default="", help="only flights whose name contains this")
    ap.add_argument("--set", default="{}", help="JSON object of RunConfig fields to override (ablations)")
    ap.add_argument("--placement", default="stamp", choices=("stamp", "nearest"), help="to_flight's reading placement")
    ap.add_argument(
        "--kind",
        default="",
        help="run every flight with this preset instead of its own (generic: as a recording of unknown kind, self-calibrated)",
    )
    args = ap.parse_args(argv)
    override = {k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(args.set).items()}
    methods = tuple(m for m in args.methods.split(",") if m)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, load in flights(data_root(), Path(tmp)):
            if args.flights not in name:
                continue
            t0 = time.perf_counter()
            ds = load()
            fl = to_flight(ds, placement=args.placement)
            kind = args.kind or kind_of(ds.meta)
            res, info = run_methods(fl, methods, preset(kind)._replace(**override))
            s = summarize(fl, res)
            rows[name] = {
                "kind": kind,
                "latency_s": info.latency_s,
                "delays": info.delays,
                "range_offset_m": info.calibration.bias0,
                "self_calibration": self_calibration_json(info),
                "seconds": time.perf_counter() - t0,
                "methods": s,
            }
            print(f"{name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    obj = {
        "command": "python benchmarks/accuracy.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "flights": rows,
        "override": override,
        "machine": {
            "python": platform.python_version(),
            "jax": jax.__version__,
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_avg_1_5_15min": [round(x, 2) for x in os.getloadavg()],
            "device": str(jax.devices()[0]),
        },
    }
    obj = finite_json(obj)
    if args.out and args.out != "-":
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(obj, indent=1) + "\n")
    if args.json:
        print(json.dumps(obj))
    else:
        head = "| flight | " + " | ".join(methods) + " |"
        print(head)
        print("|" + "---|" * (len(methods) + 1))
        for name, r in rows.items():
            vals = [r["methods"][m].get("mean_error_m", float("nan")) for m in methods]
            print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
