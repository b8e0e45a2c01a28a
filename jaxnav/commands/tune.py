"""``jaxnav tune``: gradient tuning (optax Adam) of log-parametrised Q scales, R and τ_b by the
innovation likelihood (no truth) or the mean position error (truth), with optional evaluation of
the tuned multipliers on other flights (cross-validation)."""

from __future__ import annotations

import json


def add_parser(sub):
    p = sub.add_parser("tune", help="tune noise parameters by gradient (innovation NLL or truth error)")
    p.add_argument(
        "flights",
        nargs="+",
        metavar="DIR_OR_demo",
        help="dataset directories (canonical layout) or 'demo' to tune on (objective averaged)",
    )
    p.add_argument(
        "--objective",
        choices=("nll", "truth"),
        default="nll",
        help="nll: innovation negative log-likelihood per range (no truth); truth: mean position error",
    )
    p.add_argument("--steps", type=int, default=25, help="Adam steps (default 25)")
    p.add_argument(
        "--lr",
        type=float,
        default=0.3,
        help="Adam step on the log-multipliers, cosine-decayed to 5%% over the steps (default 0.3)",
    )
    p.add_argument(
        "--params",
        default=",".join(("sigma_w_acc", "sigma_w_gyr", "sigma_r")),
        help="comma-separated parameters to tune (default sigma_w_acc,sigma_w_gyr,sigma_r; "
        "also sigma_b_acc, sigma_b_gyr, tau_b_acc, tau_b_gyr, sigma_r_col (one multiplier "
        "per range column: per-anchor noise learned from the innovations), nlos_prob "
        "(on the logit scale), nlos_mean, nlos_sd (the NLOS model of the mixture update), ...)",
    )
    p.add_argument(
        "--start",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="start a parameter from VALUE instead of the preset (repeat)",
    )
    p.add_argument(
        "--eval",
        nargs="+",
        default=[],
        metavar="DIR_OR_demo",
        help="flights to evaluate the tuned multipliers on (cross-validation)",
    )
    p.add_argument("--method", default="two_level", help="filter method of jaxnav.pipeline (default two_level)")
    p.add_argument(
        "--block", type=int, default=None, help="steps per checkpointed block (default ≈ √T; 0: no checkpointing)"
    )
    p.add_argument(
        "--grad",
        choices=("auto", "forward", "reverse"),
        default="auto",
        help="gradient mode: forward (one tangent per tuned entry; cheaper for 1-2 entries, no "
        "rematerialisation), reverse (√T-checkpointed; cost independent of the number of entries), "
        "auto (forward for up to 2 entries; default)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--kind", default=None, help="sensor kind preset (default: from meta.json; demo: sim)")
    p.add_argument("--seed", type=int, default=0, help="seed of the demo flight (default 0; --eval demo uses seed+1)")
    p.add_argument("--duration", type=float, default=60.0, help="demo flight length [s] (default 60)")
    p.set_defaults(func=run)


def run(args) -> int:
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)

    from jaxnav import sweep as sw
    from jaxnav import tune as tn
    from jaxnav.errors import InputError

    names = tuple(n.strip() for n in args.params.split(",") if n.strip())
    if not names:
        raise InputError("give at least one parameter in --params", field="--params")
    for n in names:
        sw._check_name(n, "--params")
    if args.steps < 0:
        raise InputError(f"--steps must be >= 0 (got {args.steps})", field="--steps")
    if not args.lr > 0:
        raise InputError(f"--lr must be positive (got {args.lr})", field="--lr")
    start = {}
    for s in args.start:
        if "=" not in s:
            raise InputError(f"expected NAME=VALUE, got {s!r}", field="--start")
        n, v = s.split("=", 1)
        sw._check_name(n.strip(), "--start")
        try:
            start[n.strip()] = float(v)
        except ValueError:
            raise InputError(f"value of {n.strip()} must be a number, got {v!r}", field="--start") from None
        if not start[n.strip()] > 0:
            raise InputError(f"value of {n.strip()} must be positive, got {v!r}", field="--start")
    sw.method_model(args.method)

    def load(specs, seed):
        out = []
        for s in specs:
            fl, cfg, name = sw.load_flight(s, kind=args.kind, seed=seed, duration=args.duration)
            out.append(sw.prepare(fl, args.method, cfg, name=name))
        return out

    train = load(args.flights, args.seed)
    batch = tn.prepare_batch(train, start)
    res = tn.tune(
        batch,
        names,
        args.objective,
        steps=args.steps,
        lr=args.lr,
        block=args.block,
        progress=not args.json,
        grad=args.grad,
    )
    p0 = jax.tree_util.tree_map(lambda a: a[0], batch.params)
    obj = {
        "objective": args.objective,
        "method": args.method,
        "params": list(names),
        "steps": len(res.history) - 1,
        "lr": args.lr,
        "start": res.start,
        "final": res.final,
        # exp(θ): the value's multiplier (for the probabilities of tune.LOGIT, the odds' multiplier)
        "multipliers": {
            n: (float(np.exp(v)) if np.isscalar(v) else np.exp(v).tolist())
            for n, v in tn.split_theta(names, tn.theta_sizes(p0, names), res.theta).items()
        },
        "objective_start": res.history[0],
        "objective_final": res.history[-1],
        "history": res.history,
        "seconds": res.seconds,
        "grad": res.grad,
        "flights": list(batch.names),
    }

    def report(b):
        before = tn.evaluate(b)
        after = tn.evaluate(b, names, res.theta)
        return [{"flight": n, "before": x, "after": y} for n, x, y in zip(b.names, before, after)]

    obj["train"] = report(batch)
    if args.eval:
        obj["eval"] = report(tn.prepare_batch(load(args.eval, args.seed + 1), start))
    if args.json:
        print(json.dumps(obj))
    else:
        print(
            f"tuned {', '.join(names)} by {args.objective} on {', '.join(batch.names)} "
            f"({obj['steps']} Adam steps, {res.grad}-mode gradient, {res.seconds:.1f} s): "
            f"{res.history[0]:.4f} → {res.history[-1]:.4f}"
        )
        for n in names:
            a, b = res.start[n], res.final[n]
            fmt = lambda v: ", ".join(f"{x:.4g}" for x in (v if isinstance(v, list) else [v]))  # noqa: E731
            what = "odds ×" if n in tn.LOGIT else "×"  # a probability moves on the logit scale
            print(f"  {n:<14} {fmt(a)}  →  {fmt(b)}   ({what} {fmt(obj['multipliers'][n])})")
        for part in ("train", "eval"):
            for r in obj.get(part, []):
                e0, e1 = r["before"]["mean_error_m"], r["after"]["mean_error_m"]
                print(
                    f"  {part} {r['flight']}: mean error {e0:.4f} → {e1:.4f} m, "
                    f"NLL/range {r['before']['nll']:.4f} → {r['after']['nll']:.4f}"
                )
    return 0
