"""``jaxnav check-jacobians``: analytic F, G, H, T of every model versus ``jax.jacfwd``."""

from __future__ import annotations

import json


def add_parser(sub):
    p = sub.add_parser("check-jacobians", help="compare analytic Jacobians with jax.jacfwd, block by block")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--states", type=int, default=64, help="random states per model (default 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=1e-9, help="relative tolerance for the exit status")
    p.set_defaults(func=run)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxnav.jacobians import check_all, worst
    from jaxnav.models import MODELS

    rep = check_all(MODELS, n_states=args.states, seed=args.seed)
    ok = all(worst(r)[1] <= args.tol for r in rep.values())
    if args.json:
        out = {
            name: {
                kind: {blk: {"abs": d, "rel": r} for blk, (d, r) in r_[kind].items()}
                for kind in ("F", "G", "H", "T", "R")
            }
            | {"n_states": r_["n_states"], "worst_abs": worst(r_)[0], "worst_rel": worst(r_)[1]}
            for name, r_ in rep.items()
        }
        print(json.dumps({"tolerance_rel": args.tol, "ok": ok, "models": out}))
    else:
        for name, r_ in rep.items():
            print(f"{name}: worst abs {worst(r_)[0]:.2e}, worst rel {worst(r_)[1]:.2e} over {r_['n_states']} states")
            for kind in ("F", "G", "H", "T", "R"):
                for blk, (d, r) in sorted(r_.get(kind, {}).items()):
                    print(f"  {kind} {blk:<14} abs {d:.2e}  rel {r:.2e}")
        print("OK" if ok else f"FAILED: some block exceeds {args.tol:g} relative")
    return 0 if ok else 1
