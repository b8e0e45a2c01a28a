"""``jaxnav team MILUV_EXPERIMENT``: cooperative positioning of a MILUV team from its anchor and
robot-to-robot ranges (:mod:`jaxnav.cooperative`: a solo pass, then a pass with the peers'
smoothed tags as moving anchors, κ chosen by the innovation NLL, and per robot the pass that
explains its own anchor ranges better kept)."""

from __future__ import annotations

import json


def add_parser(sub):
    p = sub.add_parser("team", help="cooperative run of a MILUV team with the robot-to-robot ranges")
    p.add_argument("src", help="MILUV experiment folder (holding <robot>/imu_px4.csv), or a folder above it")
    p.add_argument("--robots", default="ifo001,ifo002,ifo003", help="comma-separated robots (default all three)")
    p.add_argument("--config", default=None, help="the MILUV config/ folder (default: searched upwards)")
    p.add_argument(
        "--kappa",
        default="1,2,4,8",
        help="comma-separated κ (peer covariance inflation, ≥ 1 sensible); the least NLL is kept",
    )
    p.add_argument(
        "--nlos",
        default=None,
        metavar="PROB,MEAN,SD",
        help="LOS / NLOS mixture range update for every column, or 'off', as in 'jaxnav run' "
        "(default: the preset's; on for px4)",
    )
    p.add_argument("--kind", default=None, help="sensor kind preset (default: from the datasets, px4)")
    p.add_argument(
        "--out",
        default=None,
        help="directory for OUT/<robot>/{eskf,eskf_smoothed}.tum (the pass kept), "
        "{eskf,eskf_smoothed}_{solo,peers}.tum, truth.tum and results.json",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys
    import tempfile
    from pathlib import Path

    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)

    from jaxnav.commands.run import parse_nlos
    from jaxnav.config import kind_of, preset
    from jaxnav.cooperative import run_team
    from jaxnav.errors import InputError
    from jaxnav.flight import eval_steps
    from jaxnav.io.convert_miluv import convert_miluv, miluv_peer_ranges
    from jaxnav.io.dataset import to_flight
    from jaxnav.metrics import position_errors

    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    if len(robots) < 2:
        raise InputError(f"a team needs at least two robots (got {args.robots!r})", field="--robots")
    try:
        kappa = [float(k) for k in args.kappa.split(",") if k.strip()]
    except ValueError:
        raise InputError(
            f"--kappa takes comma-separated numbers (got {args.kappa!r}), e.g. 1,2,4", field="--kappa"
        ) from None
    if not kappa or min(kappa) <= 0:
        raise InputError(f"--kappa values must be > 0 (got {args.kappa!r})", field="--kappa")
    with tempfile.TemporaryDirectory() as tmp:
        dss = {r: convert_miluv(args.src, Path(tmp) / r, robot=r, config_dir=args.config) for r in robots}
    peers = {r: miluv_peer_ranges(args.src, r, config_dir=args.config) for r in robots}
    kind = args.kind or kind_of(dss[robots[0]].meta)
    cfg = preset(kind)
    if args.nlos:
        cfg = cfg._replace(**parse_nlos(args.nlos))
    # the team's robots on their IMU grids: the peer tracks and the exported trajectories are
    # indexed by IMU step (cooperative.py places the robot-to-robot ranges on them)
    flights = {r: to_flight(ds, placement="nearest") for r, ds in dss.items()}
    progress = None if args.json else (lambda s: print(f"  {s} ...", file=sys.stderr, flush=True))
    res = run_team(flights, peers, {r: ds.meta["tags"] for r, ds in dss.items()}, cfg, kappa, progress=progress)
    obj = {"kind": kind, "kappa": res.inflate, "nll_per_range": {str(k): v for k, v in res.nll.items()}, "robots": {}}
    for r, f in flights.items():
        team_rows = np.isin(peers[r].peer, robots)
        row = {
            "anchor_ranges": int(dss[r].range_t.size),
            "peer_ranges": int(peers[r].t.size),
            "peer_ranges_used": int(team_rows.sum()),
        }  # rows to robots outside --robots have no track
        if f.truth_pos is not None:

            def ev(p, f=f):
                return position_errors(np.asarray(p), np.asarray(f.truth_pos), eval_steps(f))["mean_error_m"]

            for name, rr in (("solo", res.solo[r]), ("peers", res.peer[r])):
                row[name] = {"eskf_m": ev(rr.est.position), "eskf_smoothed_m": ev(rr.smoothed.position)}
        row["healthy"] = bool(res.solo[r].healthy and res.peer[r].healthy)
        row["chosen"] = res.chosen[r]
        row["anchor_nll_per_range"] = {"solo": res.solo[r].anchor_nll, "peers": res.peer[r].anchor_nll}
        obj["robots"][r] = row
    if args.out:
        obj["trajectories"] = _write(Path(args.out), dss, res)
        (Path(args.out) / "results.json").write_text(json.dumps(obj, indent=1))
    if args.json:
        print(json.dumps(obj))
        return 0
    print(
        f"kind {kind}; κ = {res.inflate:g} (innovation NLL per range, summed over the robots: "
        + ", ".join(f"{k:g}: {sum(v.values()):.3f}" for k, v in res.nll.items())
        + ")"
    )
    print("robot    ranges (anchor + peer used)   solo eskf / smoothed [m]   with peers eskf / smoothed [m]   kept")
    for r, row in obj["robots"].items():
        s, p = row.get("solo"), row.get("peers")
        err = (
            (f"{s['eskf_m']:.3f} / {s['eskf_smoothed_m']:.3f}", f"{p['eskf_m']:.3f} / {p['eskf_smoothed_m']:.3f}")
            if s
            else ("no truth", "no truth")
        )
        print(
            f"{r:8s} {row['anchor_ranges']:6d} + {row['peer_ranges_used']:<6d}               {err[0]:>17s}          {err[1]:>17s}"
            f"   {row['chosen']}" + ("" if row["healthy"] else "   (unhealthy: see jaxnav.health)")
        )
    print("kept: the pass with the lower innovation NLL per anchor range (no truth)")
    return 0


def _write(out, dss, res) -> dict:
    """TUM files of every robot's four trajectories and its truth; returns robot → name → path."""
    from jaxnav.io.tum import write_tum

    paths = {}
    for r, ds in dss.items():
        d, paths[r] = out / r, {}
        for name, rr in (("solo", res.solo[r]), ("peers", res.peer[r]), ("", res.best(r))):
            label = name or f"kept: {res.chosen[r]}"
            for method, pos, att in (
                ("eskf", rr.est.position, rr.attitude),
                ("eskf_smoothed", rr.smoothed.position, rr.smoothed_attitude),
            ):
                key = f"{method}_{name}" if name else method
                paths[r][key] = str(
                    write_tum(
                        d / f"{key}.tum",
                        ds.imu_t,
                        pos,
                        att,
                        header=f"jaxnav team {r} {method} ({label}): t x y z qx qy qz qw (body -> navigation)",
                    )
                )
        if ds.truth_t is not None:
            paths[r]["truth"] = str(
                write_tum(
                    d / "truth.tum",
                    ds.truth_t,
                    ds.truth_pos,
                    ds.truth_quat,
                    header=f"truth {r}: t x y z qx qy qz qw (body -> navigation)",
                )
            )
    return paths
