"""Lost lock and re-acquisition (:mod:`jaxnav.acquire`): a start at an unknown heading, and a
start far from the fix, with and without re-acquisition.

Usage: ``python benchmarks/reacquire.py [--out FILE.json]`` (default
``benchmarks/results/reacquire.json``; ``--out -``: none).

The flight is the simulated one of ``tests/test_faults.py`` (60 s, 100 Hz IMU with Table 1 noise,
4 anchors at one height, 10 Hz ranges, σ_r = 0.1 m) in the canonical layout.  *Heading*: the IMU
turned about its z axis, so that the vehicle starts facing a direction the preset does not
assume; ``run_methods`` with ``reacquire`` off and on.  *Start offset*: the filter started that far
from the calibrated fix (:func:`jaxnav.health.run_checked` without and with a
:class:`~jaxnav.acquire.Reacquirer`), under the simulator's preset (no gate) and the Crazyflie
preset (gate, re-acquisition clock, common range offset).  Mean 3-D error [m] of ``eskf``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxnav.acquire import Reacquirer  # noqa: E402
from jaxnav.config import preset  # noqa: E402
from jaxnav.health import run_checked  # noqa: E402
from jaxnav.io.dataset import make_dataset, to_flight  # noqa: E402
from jaxnav.metrics import position_errors  # noqa: E402
from jaxnav.models import MODELS  # noqa: E402
from jaxnav.pipeline import build_model, initial_state, prepare_flight, run_methods, white_sigma_r  # noqa: E402
from jaxnav.sim import SimConfig, simulate  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def dataset(heading_deg: float = 0.0):
    flight, truth = simulate(jax.random.PRNGKey(5), SimConfig(duration=60.0))
    t = np.asarray(flight.t, float)
    k, j = np.nonzero(np.asarray(flight.range_mask))
    c, s = np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return make_dataset(
        list(range(flight.anchors.shape[0])),
        np.asarray(flight.anchors, float),
        t,
        np.asarray(flight.accel, float) @ R.T,
        np.asarray(flight.gyro, float) @ R.T,
        t[k],
        j,
        np.asarray(flight.ranges, float)[k, j],
        truth_t=t,
        truth_pos=np.asarray(truth.pos, float),
        meta={"name": "reacquire", "source": "simulated"},
        report=[],
    )


def error(flight, position) -> float:
    return float(
        position_errors(position, np.asarray(flight.truth_pos), np.asarray(flight.truth_valid))["mean_error_m"]
    )


def headings(degs) -> dict:
    rows = {}
    for deg in degs:
        fl = to_flight(dataset(deg))
        row = {}
        for on in (False, True):
            t0 = time.perf_counter()
            res, _ = run_methods(fl, ("eskf",), preset("sim")._replace(reacquire=on))
            notes = [r for r in res["eskf"].health["repairs"] if r.get("kind") == "re-acquisition" and r["changed"]]
            row["on" if on else "off"] = {
                "mean_error_m": error(fl, res["eskf"].position),
                "seconds": time.perf_counter() - t0,
                "restarts": [n["restart"] for n in notes],
            }
        rows[str(deg)] = row
        print(
            f"heading {deg:4.0f}°: off {row['off']['mean_error_m']:.3f} m, on {row['on']['mean_error_m']:.3f} m",
            file=sys.stderr,
        )
    return rows


def offsets(kind: str, offs) -> dict:
    cfg = preset(kind)._replace(self_calibrate=False)
    prep = prepare_flight(to_flight(dataset()), cfg)
    fl, cal, params = prep.flight, prep.calibration, prep.params
    model = build_model("eskf", cfg, int(fl.anchors.shape[0]), heights=True, sigma_r=cal.sigma_r)
    rp = white_sigma_r(cfg, params)

    def make_state(p, v, q):
        return initial_state(model, MODELS["eskf"].dim, params, cal._replace(p0=p, v0=v, q0=q), cfg, fl.accel.dtype)

    rows = {}
    for off in offs:
        x0, P0 = make_state(cal.p0 + np.asarray(off, float), cal.v0, cal.q0)
        row = {}
        for on in (False, True):
            relock = Reacquirer(model, rp, fl, make_state, cal.fixes) if on else None
            t0 = time.perf_counter()
            est, rep = run_checked(model, rp, fl, x0, P0, reacquire=relock)
            notes = [r for r in rep["repairs"] if r.get("kind") == "re-acquisition" and r["changed"]]
            row["on" if on else "off"] = {
                "mean_error_m": error(fl, est.position),
                "seconds": time.perf_counter() - t0,
                "restarts": [n["restart"] for n in notes],
            }
        key = ",".join(f"{v:g}" for v in off)
        rows[key] = row
        print(
            f"{kind} offset ({key}) m: off {row['off']['mean_error_m']:.3f} m, on {row['on']['mean_error_m']:.3f} m",
            file=sys.stderr,
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(RESULTS / "reacquire.json"))
    args = ap.parse_args(argv)
    offs = ((0, 0, 0), (10, 5, 0), (-8, -6, 0), (-20, 0, 0), (3, 3, 1))
    obj = {
        "command": "python benchmarks/reacquire.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "heading_deg": headings((0, 30, 60, 90, 135, 180)),
        "start_offset_m": {kind: offsets(kind, offs) for kind in ("sim", "crazyflie")},
        "machine": {"platform": platform.platform(), "jax": jax.__version__},
    }
    text = json.dumps(obj, indent=1)
    print(text)
    if args.out != "-":
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
