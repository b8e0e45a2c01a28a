"""Readings at their own time against the nearest IMU step: accuracy and ranges used.

Usage: ``python benchmarks/placement.py [--seeds N] [--duration S] [--flights substr] [--out FILE.json]``

Two set-ups, each run with ``to_flight(..., placement="nearest")`` (each reading on the nearest IMU
step, one per column and step) and ``placement="stamp"`` (every reading at its own time):

* the simulator's low-rate IMU with fast asynchronous UWB (:func:`jaxnav.sim.simulate_async`:
  20 Hz IMU, 8 anchors at 50 Hz each, preset ``sim``), ``--seeds`` flights of ``--duration`` s;
* the shared recordings of benchmarks/accuracy.py, each with its sensor kind's preset.

Prints a markdown table of mean 3-D error [m] and ranges used, and writes the JSON object to
``--out`` (default ``benchmarks/results/placement.json``; ``-``: none).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import RESULTS, data_root, finite_json, flights  # noqa: E402

from jaxnav.config import kind_of, preset  # noqa: E402
from jaxnav.io.dataset import to_flight  # noqa: E402
from jaxnav.pipeline import run_methods, summarize  # noqa: E402
from jaxnav.sim import AsyncSimConfig, simulate_async  # noqa: E402

METHODS = ("uwb_only", "eskf", "eskf_smoothed")


def compare(ds, cfg) -> dict:
    """Both placements of one recording: per placement, the ranges in the recording and used,
    the grid's steps, and each method's mean 3-D error [m]."""
    out = {}
    for placement in ("nearest", "stamp"):
        fl = to_flight(ds, placement=placement)
        res, _ = run_methods(fl, METHODS, cfg)
        s = summarize(fl, res)
        out[placement] = {
            "ranges": int(ds.range_t.shape[0]),
            "ranges_used": int(np.asarray(fl.range_mask).sum()),
            "steps": int(fl.t.shape[0]),
            **{m: s[m]["mean_error_m"] for m in METHODS},
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--flights", default="", help="only recordings whose name contains this ('none': none)")
    ap.add_argument("--out", default=str(RESULTS / "placement.json"))
    args = ap.parse_args(argv)
    rows = {}
    for seed in range(args.seeds):
        ds = simulate_async(jax.random.PRNGKey(seed), AsyncSimConfig(duration=args.duration))
        rows[f"sim-async/seed{seed}"] = compare(ds, preset("sim"))
        print(f"sim seed {seed} done", file=sys.stderr, flush=True)
    if args.flights != "none":
        with tempfile.TemporaryDirectory() as tmp:
            for name, load in flights(data_root(), Path(tmp)):
                if args.flights not in name:
                    continue
                ds = load()
                rows[name] = compare(ds, preset(kind_of(ds.meta)))
                print(f"{name} done", file=sys.stderr, flush=True)
    obj = finite_json({"command": "python benchmarks/placement.py " + " ".join(argv or sys.argv[1:]), "rows": rows})
    if args.out != "-":
        Path(args.out).write_text(json.dumps(obj, indent=1) + "\n")
    print("| recording | ranges used, nearest / stamp | " + " | ".join(f"{m} nearest / stamp" for m in METHODS) + " |")
    print("|---|---|" + "---|" * len(METHODS))
    for name, r in rows.items():
        n, s = r["nearest"], r["stamp"]
        cells = [f"{n['ranges_used']} / {s['ranges_used']} of {s['ranges']}"]
        cells += [f"{n[m]:.3f} / {s[m]:.3f}" for m in METHODS]
        print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
