"""``jaxnav demo``: simulate the paper-like 120 s flight and run every method on it."""

from __future__ import annotations

import json
import sys

import jax
import numpy as np

from jaxnav.errors import InputError


def add_parser(sub):
    p = sub.add_parser("demo", help="simulate a paper-like flight and compare the methods")
    p.add_argument(
        "--out", help="directory for the PNG figures (Figures 7–9) and the TUM trajectories (<method>.tum, truth.tum)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the simulation (default 0)")
    p.add_argument("--trajectory", choices=("circle", "figure8"), default="circle")
    p.add_argument("--duration", type=float, default=120.0, help="flight length [s] (default 120)")
    p.add_argument("--methods", default=None, help="comma-separated methods (default: all of the paper's)")
    p.add_argument("--float32", action="store_true", help="run the filters in float32")
    p.add_argument("--noise", default=None, help="IMU noise JSON (the output of `jaxnav allan --json`)")
    p.add_argument(
        "--vibration",
        default=None,
        metavar="ACC,GYR",
        help="rotor vibration RMS per axis: accelerometer [m/s^2], gyro [rad/s], e.g. 2,0.08 "
        "(170 Hz rotor sampled at 100 Hz; default none; docs/denoising.md)",
    )
    p.set_defaults(func=run)


def parse_vibration(text: str) -> tuple[float, float]:
    """``"ACC,GYR"`` → (accelerometer RMS [m/s²], gyro RMS [rad/s]); a clear error otherwise."""
    try:
        va, vg = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(
            f"--vibration takes two numbers ACC,GYR (got {text!r}), e.g. 2,0.08", field="--vibration"
        ) from None
    if not (va >= 0.0 and vg >= 0.0) or not all(map(np.isfinite, (va, vg))):
        raise InputError(f"--vibration needs finite RMS values >= 0 (got {text!r})", field="--vibration")
    return va, vg


def run(args) -> int:
    if args.duration <= 1.0:
        raise InputError(f"--duration must exceed 1 s (got {args.duration})", field="--duration")
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxnav.flight import with_dtype
    from jaxnav.pipeline import METHODS, run_methods, summarize
    from jaxnav.report import result_json, table, write_figures, write_trajectories
    from jaxnav.sim import SimConfig, default_sim_params, simulate

    methods = METHODS if args.methods is None else tuple(m.strip() for m in args.methods.split(",") if m.strip())
    cfg = SimConfig(trajectory=args.trajectory, duration=args.duration)
    sp = None
    if getattr(args, "vibration", None):
        va, vg = parse_vibration(args.vibration)
        sp = default_sim_params(vib_acc=jnp.full(3, va), vib_gyr=jnp.full(3, vg))
    flight, truth = simulate(jax.random.PRNGKey(args.seed), cfg, sp)
    if args.float32:
        flight = with_dtype(flight, jnp.float32)
    log = (lambda m: None) if args.json else (lambda m: print(f"  running {m} ...", file=sys.stderr))
    from jaxnav.config import preset

    cfg = preset("sim")
    if args.noise:
        from jaxnav.noise import load_noise_json

        cfg = cfg._replace(noise=load_noise_json(args.noise))  # eqs 76–79 from the Allan fit
    from jaxnav.multilateration import mirror_note

    results, info = run_methods(flight, methods, cfg, progress=log)
    from jaxnav.report import repairs

    fixes = repairs(None, info, results)
    summary = summarize(flight, results)
    name = f"sim:{args.trajectory}:{args.duration:g}s:seed{args.seed}"
    if args.out:
        paths = write_figures(args.out, flight, results, title=name)
        t = np.asarray(flight.t, float)
        tum = write_trajectories(args.out, t, results, (t, np.asarray(truth.pos), np.asarray(truth.quat)))
        paths += list(tum.values())
    note = mirror_note(flight, uses_height=flight.height is not None)
    if args.json:
        obj = result_json(name, flight, summary)
        obj["notes"] = [note] if note else []
        obj["repairs"] = fixes
        print(json.dumps(obj))
    else:
        print(f"dataset {name}: {flight.t.shape[0]} IMU steps at 100 Hz, 4 anchors, ranges at 10 Hz")
        print(table(summary))
        for line in fixes:
            print(f"repair: {line}", file=sys.stderr)
        if note:
            print(note)
        if args.out:
            for p in paths:
                print(f"wrote {p}")
    return 0
