"""``jaxnav sweep``: vmapped filter runs over a grid (or random samples) of parameter values on
one or several flights; a table of mean error per point, JSON, CSV and a heat map."""

from __future__ import annotations

import json


def add_parser(sub):
    p = sub.add_parser("sweep", help="vmap the filter over a grid of noise parameters (sharded over devices)")
    p.add_argument(
        "flights",
        nargs="+",
        metavar="DIR_OR_demo",
        help="dataset directories (canonical layout) or 'demo' (the simulator's flight)",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=V1,V2,...",
        help="a swept parameter and its values (repeat; names: see jaxnav.sweep.PARAM_PATHS, "
        "e.g. tau_b_acc, sigma_w_acc, sigma_b_gyr, sigma_r, init_pos)",
    )
    p.add_argument(
        "--method",
        default="two_level",
        help="filter method of jaxnav.pipeline (default two_level: denoised IMU; two_level_raw: raw)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=None,
        help="N log-uniform random points between each parameter's smallest and largest value instead of the grid",
    )
    p.add_argument("--chunk", type=int, default=64, help="parameter points per device call (default 64)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--csv", metavar="FILE", help="write the table as CSV")
    p.add_argument("--plot", metavar="FILE.png", help="heat map of mean error over the first two parameters")
    p.add_argument("--kind", default=None, help="sensor kind preset (default: from meta.json; demo: sim)")
    p.add_argument("--seed", type=int, default=0, help="seed of the demo flight and of --samples (default 0)")
    p.add_argument("--duration", type=float, default=60.0, help="demo flight length [s] (default 60)")
    p.add_argument("--trajectory", choices=("circle", "figure8"), default="circle")
    p.add_argument("--float32", action="store_true", help="run the filters in float32")
    p.add_argument("--no-shard", action="store_true", help="run on the default device only")
    p.set_defaults(func=run)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxnav import sweep as sw
    from jaxnav.errors import InputError

    if not args.param:
        raise InputError(
            "give at least one --param NAME=V1,V2,... (e.g. --param sigma_r=0.05,0.1,0.2)", field="--param"
        )
    spec = {}
    for s in args.param:
        name, values = sw.parse_param(s)
        if name in spec:
            raise InputError(f"parameter {name} given twice", field="--param")
        spec[name] = values
    if args.chunk < 1:
        raise InputError(f"--chunk must be >= 1 (got {args.chunk})", field="--chunk")
    if args.samples is not None and args.samples < 1:
        raise InputError(f"--samples must be >= 1 (got {args.samples})", field="--samples")
    sw.method_model(args.method)
    dtype = jnp.float32 if args.float32 else None
    prepared = []
    for spec_f in args.flights:
        flight, cfg, name = sw.load_flight(
            spec_f, kind=args.kind, seed=args.seed, duration=args.duration, trajectory=args.trajectory
        )
        prepared.append(sw.prepare(flight, args.method, cfg, name=name, dtype=dtype))
    batch = sw.make_batch(prepared)
    if args.samples is None:
        values, grid = sw.grid_points(spec), True
    else:
        values, grid = sw.random_points(spec, args.samples, args.seed), False
    res = sw.sweep(
        batch,
        tuple(spec),
        values,
        chunk=args.chunk,
        shard=not args.no_shard,
        progress=not args.json,
        spec=spec,
        grid=grid,
    )
    if args.csv:
        sw.write_csv(res, args.csv)
    if args.plot:
        sw.plot(res, args.plot, title=f"{args.method} on {', '.join(batch.names)}")
    if args.json:
        obj = sw.to_json(res)
        obj["method"] = args.method
        obj["kind"] = batch.cfg.kind
        print(json.dumps(obj))
    else:
        print(
            f"{len(values)} points × {len(batch.names)} flight(s) ({', '.join(batch.names)}), method {args.method}, "
            f"{res.n_devices} device(s), {res.seconds:.1f} s"
        )
        print(sw.table(res))
        b = sw.best(res)
        print("best: " + ", ".join(f"{n}={b[n]:.4g}" for n in res.names))
        for f in (args.csv, args.plot):
            if f:
                print(f"wrote {f}")
    return 0
