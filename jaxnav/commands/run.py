"""``jaxnav run DIR``: every method on a recorded flight (canonical layout), with the paper's
Figures 7–9, a report and the same JSON object as ``jaxnav demo --json``."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def add_parser(sub):
    p = sub.add_parser("run", help="run every method on a dataset directory (canonical layout)")
    p.add_argument("dir", help="dataset directory (imu.csv, ranges.csv, anchors.csv[, truth.csv])")
    p.add_argument("--methods", default=None, help="comma-separated methods (default: all)")
    p.add_argument("--out", help="directory for figures, report.md, results.json and <method>.tum / truth.tum")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--kind", default=None, help="sensor kind preset (default: from meta.json)")
    p.add_argument("--float32", action="store_true", help="run the filters in float32")
    p.add_argument(
        "--placement",
        choices=("stamp", "nearest"),
        default="stamp",
        help="readings at their own time stamps (default) or on the nearest IMU step, one per anchor and step",
    )
    p.add_argument(
        "--fuse-positions",
        type=float,
        default=None,
        metavar="SD",
        help="fuse uwb_positions.csv (the UWB system's own solution) as 3-D position fixes with this 1-σ [m]",
    )
    p.add_argument("--noise", default=None, help="IMU noise JSON (the output of `jaxnav allan --json`)")
    p.add_argument("--no-height", action="store_true", help="ignore height.csv (ablation)")
    p.add_argument(
        "--no-rest",
        action="store_true",
        help="no zero-velocity updates and no static gyro bias from the rest before take-off (ablation)",
    )
    p.add_argument(
        "--nlos",
        default=None,
        metavar="PROB,MEAN,SD",
        help="LOS / NLOS mixture range update: probability of an NLOS range and the mean and 1-σ [m] "
        "of its excess length, e.g. 0.2,1.25,0.43, or 'off' (default: the preset's; on for px4)",
    )
    p.set_defaults(func=run)


def parse_nlos(text: str) -> dict:
    """``"PROB,MEAN,SD"`` → the RunConfig fields of the mixture update (``"off"``: probability 0);
    a clear error otherwise."""
    from jaxnav.errors import InputError

    if text.strip().lower() == "off":
        return dict(nlos_prob=0.0)
    try:
        prob, mean, sd = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(
            f"--nlos takes three numbers PROB,MEAN,SD (got {text!r}), e.g. 0.2,1.25,0.43", field="--nlos"
        ) from None
    if not (0.0 <= prob < 1.0) or sd <= 0.0:
        raise InputError(f"--nlos needs 0 <= PROB < 1 and SD > 0 (got {text!r})", field="--nlos")
    return dict(nlos_prob=prob, nlos_mean=mean, nlos_sd=sd)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from jaxnav.config import PRESETS, kind_of, preset
    from jaxnav.io.dataset import read_dataset, to_flight
    from jaxnav.pipeline import METHODS, run_methods, summarize
    from jaxnav.report import (
        repairs,
        result_json,
        self_calibration_json,
        table,
        time_offset,
        write_figures,
        write_report,
        write_trajectories,
    )

    ds = read_dataset(args.dir)
    flight = to_flight(
        ds, dtype=jnp.float32 if args.float32 else None, placement=args.placement, positions_sd=args.fuse_positions
    )
    declared = (ds.meta or {}).get("sensor_kind")
    if args.kind is None and declared is not None and not (isinstance(declared, str) and declared in PRESETS):
        from jaxnav.errors import InputError

        raise InputError(
            f'"sensor_kind" must be one of {", ".join(sorted(PRESETS))} (got {declared!r}); fix it, remove it '
            '(the kind is then guessed from "source") or pass --kind',
            Path(args.dir) / "meta.json",
            "sensor_kind",
        )
    kind = args.kind or kind_of(ds.meta)
    cfg = preset(kind)
    if args.noise:
        from jaxnav.noise import load_noise_json

        cfg = cfg._replace(noise=load_noise_json(args.noise))  # σ_w, σ_b, τ_b → eqs 76–79
    if args.no_height:
        cfg = cfg._replace(use_height=False)
    if args.no_rest:
        cfg = cfg._replace(zupt=False, static_gyro_bias_sd=None)
    if args.nlos:
        cfg = cfg._replace(**parse_nlos(args.nlos))
    methods = METHODS if args.methods is None else tuple(m.strip() for m in args.methods.split(",") if m.strip())
    bar = None
    if not args.json:
        from tqdm import tqdm

        stages = len(methods) + (1 if cfg.latency_grid else 0) + (1 if cfg.self_calibrate else 0)
        bar = tqdm(total=stages, desc=ds.name, file=sys.stderr, unit="stage")
    started: list = []

    def progress(name):
        if bar is not None:
            bar.set_postfix_str(name)
            bar.update(1 if started else 0)  # each stage advances the bar when the next begins
            started.append(name)

    from jaxnav.errors import InputError, JaxnavError
    from jaxnav.multilateration import mirror_note

    try:
        results, info = run_methods(flight, methods, cfg, progress=progress)
    except JaxnavError as e:
        if bar is not None:  # clear the bar's line: the error is the one line left on stderr
            bar.leave = False
            bar.close()
        # a check of the preparation that names a canonical file: name its path
        first, _, rest = (getattr(e, "field", None) or "").partition(" ")
        name = {"imu": "imu.csv", "ranges": "ranges.csv"}.get(first, first)
        if isinstance(e, InputError) and e.path is None and name in ("imu.csv", "ranges.csv"):
            raise InputError(str(e).split("] ", 1)[-1], Path(args.dir) / name, rest or None) from None
        raise
    if bar is not None:
        bar.update(bar.total - bar.n)
        bar.close()
    summary = summarize(flight, results)
    obj = result_json(ds.name, flight, summary)
    obj["kind"] = kind
    obj["latency_s"] = info.latency_s
    obj["delays"] = info.delays
    obj["range_offset_m"] = info.calibration.bias0
    obj["at_rest_s"] = info.calibration.static_s
    obj["static_gyro_bias_rad_s"] = [float(v) for v in info.calibration.gyro_bias0]
    note = mirror_note(flight, uses_height=cfg.use_height and flight.height is not None)
    obj["notes"] = [note] if note else []
    obj["repairs"] = repairs(ds.report, info, results)
    obj["self_calibration"] = self_calibration_json(info)
    if not args.json:  # where the user looks: one line per repair on stderr
        for line in obj["repairs"]:
            print(f"repair: {line}", file=sys.stderr)
        if obj["self_calibration"] is not None:
            print(obj["self_calibration"]["message"], file=sys.stderr)
    if flight.truth_pos is not None:
        obj["truth_time_offset_s"] = time_offset(flight, results)
    if args.out:
        out = Path(args.out)
        figs = write_figures(out, flight, results, title=ds.name)
        truth = None if ds.truth_t is None else (ds.truth_t, ds.truth_pos, ds.truth_quat)
        # the grid's times in the dataset's time base (a float32 flight's clock starts at 0)
        t_grid = np.asarray(flight.t, float)
        if ds.imu_t.shape[0] and abs(t_grid[0] - ds.imu_t[0]) > 1e-6:
            t_grid = t_grid - t_grid[0] + ds.imu_t[0]
        # filters at the IMU steps, the times their errors are evaluated at; fixes where they are
        imu = np.ones(t_grid.shape[0], bool) if flight.imu_step is None else np.asarray(flight.imu_step, bool)
        at_eval = {k: r if r.estimates is None else r._replace(valid=r.valid & imu) for k, r in results.items()}
        tum = write_trajectories(out, t_grid, at_eval, truth)
        obj["trajectories"] = {k: str(v) for k, v in tum.items()}
        write_report(out / "report.md", ds, flight, summary, info, obj, figs)
        (out / "results.json").write_text(json.dumps(obj, indent=1))
    if args.json:
        print(json.dumps(obj))
    else:
        print(
            f"dataset {ds.name}: {obj['n_imu']} IMU steps ({obj['n_steps']} with the reading times), "
            f"{flight.anchors.shape[0]} range columns, "
            f"kind {kind}, UWB latency {info.latency_s * 1e3:.0f} ms, common range offset {info.calibration.bias0:+.3f} m"
        )
        print(table(summary))
        if note:
            print(note)
        if args.out:
            print(f"wrote {Path(args.out) / 'report.md'}")
    return 0
