"""The MILUV study of docs/real_data.md: the px4 noise grid with and without height, and the NLOS runs.

Usage: ``python benchmarks/miluv_study.py [grid|nlos|coop|tune_nlos|profile|all] [--json]``

``grid``: one vmapped ``jaxnav.sweep`` (eskf, the ``px4`` preset) over σ_w,a × σ_b,a on the three
robots, once with height and once without; prints, per grid point, each robot's mean 3-D error and
the innovation NLL per range, and how often height lowers the error.  The NLL (no truth) is how
the preset's noise was chosen.

``nlos``: eskf / eskf_smoothed with the preset's mixture off (``OFF``: the gate alone), without
the gate and the re-acquisition, with Huber k = 2, with the LOS / NLOS mixture range update (the
preset: ``MIXTURE``, the NLOS model of the simulator — 20 % of the ranges longer by
0.5…2 m, uniform — not fitted to these flights; its innovation NLL per range is reported beside
it), and oracle references built from mocap (evaluation only; the oracle never feeds a run on
the recorded ranges): ``clean`` (gate alone) and ``clean_mixture`` — ranges whose error against
the mocap tag–anchor distance exceeds 0.3 m replaced by that distance plus an error drawn from
the other ranges' errors; ``dropped`` — those ranges removed.

``coop``: the cooperative runs of :mod:`jaxnav.cooperative` (solo pass, then the peer pass with the
robot-to-robot ranges, κ from ``KAPPA`` by the NLL), with the gate alone and with the mixture, on
the ranges as recorded and oracle-cleaned (anchor and robot-to-robot ranges, as for ``nlos``).

``tune_nlos``: the NLOS model (π, μ, s) tuned by gradient on the mixture likelihood (no truth,
:func:`jaxnav.tune.tune`) on the three robots and with each robot left out in turn, and the eskf /
eskf_smoothed errors of each tuned model on the recorded and the oracle-clean ranges (about 20
min here).

``profile``: where the NLOS ranges fall (the oracle's; evaluation only): each robot's largest
count of NLOS ranges in a 12 s window of its range times, the 10 s profile of the eskf and
eskf_smoothed errors (the preset) on the recorded and the oracle-clean ranges, and basic, denoised
and eskf on both (about 3 min).

Reads ``../shared/data`` (or ``$JAXNAV_DATA``) like ``benchmarks/accuracy.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import data_root  # noqa: E402

from jaxnav import rotation as rot  # noqa: E402
from jaxnav import sweep as sw  # noqa: E402
from jaxnav.calibrate import mixture_nll as _mixture_nll  # noqa: E402
from jaxnav.config import preset  # noqa: E402
from jaxnav.io.convert_miluv import convert_miluv  # noqa: E402
from jaxnav.io.dataset import to_flight  # noqa: E402
from jaxnav.metrics import position_errors  # noqa: E402
from jaxnav.pipeline import run_methods, summarize  # noqa: E402

ROBOTS = ("ifo001", "ifo002", "ifo003")
#: the NLOS model of the mixture update: π = 0.2, excess uniform on 0.5…2 m (mean 1.25 m, 1-σ 0.43 m)
MIXTURE = dict(nlos_prob=0.2, nlos_mean=1.25, nlos_sd=1.5 / np.sqrt(12.0))  # the px4 preset's
#: the preset with the mixture off: the gate alone
OFF = dict(nlos_prob=0.0)
#: the grid of κ (peer covariance inflation) of the cooperative runs; the NLL picks one
KAPPA = (1.0, 2.0, 4.0, 8.0)
GRID = {"sigma_w_acc": [0.03, 0.05, 0.07, 0.1, 0.14, 0.2], "sigma_b_acc": [3e-4, 1e-3, 3e-3, 1e-2]}


def _experiment() -> Path:
    return data_root() / "miluv_cirObstacles_3_random_0" / "data" / "source_data" / "miluv" / "cirObstacles_3_random_0"


def datasets(tmp: Path) -> dict:
    return {r: convert_miluv(_experiment(), tmp / r, robot=r) for r in ROBOTS}


def grid(dss: dict) -> dict:
    values = sw.grid_points(GRID)
    out = {}
    for h in (False, True):
        cfg = preset("px4")._replace(use_height=h, **OFF)  # as the preset's noise was chosen: mixture off
        prep = [sw.prepare(to_flight(ds), "eskf", cfg, name=r) for r, ds in dss.items()]
        res = sw.sweep(sw.make_batch(prep), tuple(GRID), values)
        out["height" if h else "no_height"] = {k: np.asarray(res.metrics[k]).tolist() for k in ("mean_error_m", "nll")}
    e0, e1 = np.asarray(out["no_height"]["mean_error_m"]), np.asarray(out["height"]["mean_error_m"])
    n1 = np.asarray(out["height"]["nll"])
    best = int(np.argmin(n1.mean(1)))
    out.update(
        points=values.tolist(),
        names=list(GRID),
        robots=list(dss),
        height_better_fraction=(e1 < e0).mean(0).tolist(),
        all_better_fraction=float(np.all(e1 < e0, 1).mean()),
        median_ratio=np.median(e1 / e0, 0).tolist(),
        nll_best_point=values[best].tolist(),
    )
    return out


def tag_truth(ds, tags, t) -> np.ndarray:
    """Mocap position (N, 3) of the robot's tags ``tags`` (N,) at times ``t`` (N,) [m]: the body
    position interpolated, the attitude of the next mocap sample, the tag's lever arm rotated."""
    p = np.stack([np.interp(t, ds.truth_t, ds.truth_pos[:, j]) for j in range(3)], -1)
    i = np.searchsorted(ds.truth_t, t).clip(0, len(ds.truth_t) - 1)
    arms = np.asarray([ds.meta["tags"][str(k)] for k in tags], float)
    return p + np.asarray(jax.vmap(rot.rotate)(ds.truth_quat[i], arms))


def tag_errors(ds) -> np.ndarray:
    """Range error against the mocap tag–anchor distance (evaluation only)."""
    idx = {a: k for k, a in enumerate(ds.anchor_ids)}
    A = ds.anchors[[idx[str(a)] for a in ds.range_anchor]]
    gt = np.linalg.norm(tag_truth(ds, ds.range_tag, ds.range_t) - A, axis=1)
    return ds.range_m - gt, gt


def mixture_nll(est, nlos_prob, nlos_mean, nlos_sd) -> float:
    """Innovation NLL per range under the LOS / NLOS mixture (no truth; :func:`jaxnav.calibrate.mixture_nll`)."""
    mask = np.asarray(est.innovation_var) > 0
    return float(_mixture_nll(est, mask, nlos_prob, nlos_mean, nlos_sd)) / max(int(mask.sum()), 1)


def clean_ranges(ds):
    """The oracle reference (evaluation only): ``(dataset with its NLOS ranges made clean, error,
    NLOS flags)`` — ranges whose error against the mocap tag–anchor distance exceeds 0.3 m replaced
    by that distance plus an error drawn from the other ranges' errors."""
    err, gt = tag_errors(ds)
    bad = np.abs(err) > 0.3
    clean = ds.range_m.copy()
    clean[bad] = gt[bad] + np.random.default_rng(0).choice(err[~bad], bad.sum())
    return ds._replace(range_m=clean), err, bad


def nlos(dss: dict) -> dict:
    out = {}
    for r, ds in dss.items():
        clean_d, err, bad = clean_ranges(ds)
        clean = clean_d.range_m
        cfg = preset("px4")._replace(**MIXTURE)
        off = cfg._replace(**OFF)
        keep = ~bad
        runs = {
            "gated": (off, ds),
            "no_gate": (off._replace(gate=float("inf"), recover_after=float("inf")), ds),
            "huber2": (off._replace(huber_k=2.0), ds),
            "mixture": (cfg, ds),
            "clean": (off, ds._replace(range_m=clean)),
            "clean_mixture": (cfg, ds._replace(range_m=clean)),
            "dropped": (
                off,
                ds._replace(
                    range_t=ds.range_t[keep],
                    range_anchor=ds.range_anchor[keep],
                    range_m=ds.range_m[keep],
                    range_tag=ds.range_tag[keep],
                ),
            ),
        }
        ref = to_flight(ds)
        row = {"n_ranges": int(err.size), "n_nlos": int(bad.sum()), "max_error_m": float(err.max())}
        for name, (c, d) in runs.items():
            res, _ = run_methods(to_flight(d), ("eskf", "eskf_smoothed"), c)
            s = summarize(ref, res)
            row[name] = [s["eskf"]["mean_error_m"], s["eskf_smoothed"]["mean_error_m"]]
            if name == "mixture":
                row["mixture_nll"] = mixture_nll(res["eskf"].estimates, **MIXTURE)
        out[r] = row
        print(r, {k: (np.round(v, 3).tolist() if isinstance(v, list) else v) for k, v in row.items()}, file=sys.stderr)
    return out


def peer_errors(dss: dict, r: str, peers) -> tuple[np.ndarray, np.ndarray]:
    """Robot-to-robot range error against the mocap tag–tag distance (evaluation only)."""
    other = np.empty((peers.t.size, 3))
    for q in set(peers.peer.tolist()):
        k = peers.peer == q
        other[k] = tag_truth(dss[str(q)], peers.peer_tag[k], peers.t[k])
    gt = np.linalg.norm(tag_truth(dss[r], peers.tag, peers.t) - other, axis=1)
    return peers.range_m - gt, gt


def coop(dss: dict) -> dict:
    """Solo and peer passes (:func:`jaxnav.cooperative.run_team`, κ from the NLL), gated preset and
    mixture, on the ranges as recorded and with the oracle-cleaned anchor and peer ranges."""
    from jaxnav.cooperative import run_team
    from jaxnav.io.convert_miluv import miluv_peer_ranges

    peers = {r: miluv_peer_ranges(_experiment(), r) for r in dss}
    tags = {r: ds.meta["tags"] for r, ds in dss.items()}
    clean_ds, clean_peers, info = {}, {}, {}
    for r, ds in dss.items():
        clean_ds[r], err, bad = clean_ranges(ds)
        perr, pgt = peer_errors(dss, r, peers[r])
        pbad = np.abs(perr) > 0.3
        pc = peers[r].range_m.copy()
        pc[pbad] = pgt[pbad] + np.random.default_rng(1).choice(err[~bad], pbad.sum())
        clean_peers[r] = peers[r]._replace(range_m=pc)
        info[r] = {"n_peer": int(perr.size), "n_peer_nlos": int(pbad.sum()), "peer_max_error_m": float(perr.max())}
    out = {"robots": info}
    for cname, cfg in (("gated", preset("px4")._replace(**OFF)), ("mixture", preset("px4")._replace(**MIXTURE))):
        for vname, d, pr in (("recorded", dss, peers), ("clean", clean_ds, clean_peers)):
            fl = {r: to_flight(ds) for r, ds in d.items()}
            res = run_team(fl, pr, tags, cfg, inflate=KAPPA)
            row = {"kappa": res.inflate, "nll": {str(k): v for k, v in res.nll.items()}}
            for r in d:
                ref = to_flight(dss[r])

                def ev(p, ref=ref):
                    return position_errors(np.asarray(p), np.asarray(ref.truth_pos), np.asarray(ref.truth_valid))[
                        "mean_error_m"
                    ]

                row[r] = {
                    "solo": [ev(res.solo[r].est.position), ev(res.solo[r].smoothed.position)],
                    "peer": [ev(res.peer[r].est.position), ev(res.peer[r].smoothed.position)],
                    "kept": res.chosen[r],
                    "anchor_nll": [res.solo[r].anchor_nll, res.peer[r].anchor_nll],
                }
            out[f"{cname}_{vname}"] = row
            print(cname, vname, {k: v for k, v in row.items() if k != "nll"}, file=sys.stderr)
    return out


def tune_nlos(dss: dict, steps: int = 25) -> dict:
    """The NLOS model (π, μ, s) tuned by gradient on the mixture's innovation likelihood (no
    truth; :func:`jaxnav.tune.tune`, eskf, the preset with height, from its π 0.2, μ 1.25 m,
    s 0.43 m), on all three robots and leaving each robot out in turn; each tuned model's eskf /
    eskf_smoothed errors on the recorded and on the oracle-clean ranges (evaluation only)."""
    from jaxnav import tune as tn

    names = ("nlos_prob", "nlos_mean", "nlos_sd")
    prep = {r: sw.prepare(to_flight(ds), "eskf", preset("px4"), name=r) for r, ds in dss.items()}
    clean = {r: clean_ranges(ds)[0] for r, ds in dss.items()}
    out = {}
    for held in (None,) + tuple(dss):
        train = [r for r in dss if r != held]
        res = tn.tune(sw.make_batch([prep[r] for r in train]), names, "nll", steps=steps)
        cfg = preset("px4")._replace(**res.final)
        row = {
            "trained_on": train,
            "final": res.final,
            "nll": [res.history[0], res.history[-1]],
            "seconds": res.seconds,
        }
        for r, ds in dss.items():
            ref = to_flight(ds)
            for vname, d in (("recorded", ds), ("clean", clean[r])):
                s = summarize(ref, run_methods(to_flight(d), ("eskf", "eskf_smoothed"), cfg)[0])
                row.setdefault(r, {})[vname] = [s["eskf"]["mean_error_m"], s["eskf_smoothed"]["mean_error_m"]]
        out["all" if held is None else f"without_{held}"] = row
        print(held, row, file=sys.stderr, flush=True)
    return out


def nlos_window(ds, bad, window: float = 12.0) -> dict:
    """The 12 s window of range times with the largest share of the oracle-NLOS ranges ``bad``
    (:func:`clean_ranges`; ties: more NLOS ranges): ``{"start_s", "n_nlos", "n"}``, times from the
    first range (evaluation only)."""
    t = ds.range_t - ds.range_t[0]
    rows = [
        (int(bad[(t >= a) & (t < a + window)].sum()), int(((t >= a) & (t < a + window)).sum()), float(a)) for a in t
    ]
    k, n, a = max(rows, key=lambda r: (r[0] / max(r[1], 1), r[0]))
    return {"start_s": a, "n_nlos": k, "n": n}


def profile(dss: dict, step: float = 10.0) -> dict:
    """:func:`nlos_window` per robot; the eskf / eskf_smoothed error per ``step`` s of flight on the
    recorded and the oracle-clean ranges (the preset); basic, denoised and eskf on both."""
    out = {}
    methods = ("basic", "denoised", "eskf", "eskf_smoothed")
    for r, ds in dss.items():
        ref = to_flight(ds)
        t = np.asarray(ref.t) - float(ref.t[0])
        truth, tv = np.asarray(ref.truth_pos), np.asarray(ref.truth_valid)
        edges = np.arange(0.0, t[-1] + step, step)
        clean, _, bad = clean_ranges(ds)
        row = {"window": nlos_window(ds, bad), "edges_s": edges.tolist()}
        for vname, d in (("recorded", ds), ("clean", clean)):
            res = run_methods(to_flight(d), methods, preset("px4"))[0]
            s = summarize(ref, res)
            row[vname] = {m: s[m]["mean_error_m"] for m in methods}
            for m in ("eskf", "eskf_smoothed"):
                e = np.linalg.norm(res[m].position - truth, axis=1)
                row[vname][m + "_profile"] = [
                    float(e[(t >= a) & (t < b) & tv].mean()) if ((t >= a) & (t < b) & tv).any() else None
                    for a, b in zip(edges[:-1], edges[1:])
                ]
        out[r] = row
        print(
            r,
            row["window"],
            {v: {m: round(row[v][m], 3) for m in methods} for v in ("recorded", "clean")},
            file=sys.stderr,
            flush=True,
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", default="all", choices=("grid", "nlos", "coop", "tune_nlos", "profile", "all"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    obj = {}
    with tempfile.TemporaryDirectory() as tmp:
        dss = datasets(Path(tmp))
        if args.what in ("grid", "all"):
            obj["grid"] = grid(dss)
        if args.what in ("nlos", "all"):
            obj["nlos"] = nlos(dss)
        if args.what in ("coop", "all"):
            obj["coop"] = coop(dss)
        if args.what in ("tune_nlos", "all"):
            obj["tune_nlos"] = tune_nlos(dss)
        if args.what in ("profile", "all"):
            obj["profile"] = profile(dss)
    if args.json:
        print(json.dumps(obj))
        return 0
    if "grid" in obj:
        g = obj["grid"]
        e0, e1 = np.asarray(g["no_height"]["mean_error_m"]), np.asarray(g["height"]["mean_error_m"])
        n1 = np.asarray(g["height"]["nll"]).mean(1)
        print("| σ_w,a | σ_b,a | eskf error, no height | eskf error, height | NLL/range (height) |")
        print("|---|---|---|---|---|")
        for k, v in enumerate(g["points"]):
            print(
                f"| {v[0]:g} | {v[1]:g} | {np.round(e0[k], 2).tolist()} | {np.round(e1[k], 2).tolist()} | {n1[k]:.3f} |"
            )
        print(
            f"height better: {g['height_better_fraction']} of the points per robot, all three at "
            f"{g['all_better_fraction']:.2f}; median ratio {np.round(g['median_ratio'], 2).tolist()}; "
            f"NLL-best point {g['nll_best_point']}"
        )
    if "nlos" in obj:
        print(
            "| robot | NLOS | gated | no gate | Huber 2 | mixture (preset) | clean (oracle), gated | clean, mixture "
            "| dropped (oracle) | gated / clean | mixture / clean, mixture |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for r, row in obj["nlos"].items():
            f = lambda k: "{:.3f} / {:.3f}".format(*row[k])  # noqa: E731
            q = lambda k: "{:.2f} / {:.2f}".format(*(np.asarray(row[k]) / np.asarray(row["clean"])))  # noqa: E731
            qm = "{:.2f} / {:.2f}".format(*(np.asarray(row["mixture"]) / np.asarray(row["clean_mixture"])))
            print(
                f"| {r} | {row['n_nlos']}/{row['n_ranges']} | {f('gated')} | {f('no_gate')} | {f('huber2')} | "
                f"{f('mixture')} | {f('clean')} | {f('clean_mixture')} | {f('dropped')} | {q('gated')} | {qm} |"
            )
    if "coop" in obj:
        c = obj["coop"]
        print("| robot | peer rows (NLOS) | " + " | ".join(f"{k} solo | {k} peers" for k in c if k != "robots") + " |")
        print("|---|---|" + "---|---|" * (len(c) - 1))
        for r, inf in c["robots"].items():
            cells = [f"{r}", f"{inf['n_peer']} ({inf['n_peer_nlos']})"]
            for k, row in c.items():
                if k != "robots":
                    cells += ["{:.3f} / {:.3f}".format(*row[r]["solo"]), "{:.3f} / {:.3f}".format(*row[r]["peer"])]
            print("| " + " | ".join(cells) + " |")
        print("κ chosen by the NLL: " + ", ".join(f"{k} {row['kappa']:g}" for k, row in c.items() if k != "robots"))
        print(
            "pass kept by the anchor-range NLL: "
            + "; ".join(
                f"{k} " + ", ".join(f"{r} {row[r]['kept']}" for r in c["robots"])
                for k, row in c.items()
                if k != "robots"
            )
        )
    if "tune_nlos" in obj:
        print("| tuned on | π | μ [m] | s [m] | " + " | ".join(f"{r}: recorded | clean | ratio" for r in ROBOTS) + " |")
        print("|---|---|---|---|" + "---|---|---|" * len(ROBOTS))
        for row in obj["tune_nlos"].values():
            f = row["final"]
            cells = [
                ", ".join(row["trained_on"]),
                f"{f['nlos_prob']:.3f}",
                f"{f['nlos_mean']:.2f}",
                f"{f['nlos_sd']:.2f}",
            ]
            for r in ROBOTS:
                a, b = row[r]["recorded"], row[r]["clean"]
                cells += ["{:.3f} / {:.3f}".format(*a), "{:.3f} / {:.3f}".format(*b), f"{a[0] / b[0]:.2f}"]
            print("| " + " | ".join(cells) + " |")
    if "profile" in obj:
        p = obj["profile"]
        print(
            "| robot | most NLOS in 12 s | basic rec / clean | denoised rec / clean | eskf rec / clean | eskf ratio | basic ratio |"
        )
        print("|---|---|---|---|---|---|---|")
        for r, row in p.items():
            w, a, b = row["window"], row["recorded"], row["clean"]
            cells = [r, f"{w['n_nlos']} of {w['n']} from {w['start_s']:.1f} s"]
            cells += [f"{a[m]:.3f} / {b[m]:.3f}" for m in ("basic", "denoised", "eskf")]
            cells += [f"{a['eskf'] / b['eskf']:.2f}", f"{a['basic'] / b['basic']:.2f}"]
            print("| " + " | ".join(cells) + " |")
        for r, row in p.items():
            e = row["edges_s"]
            print(f"{r} per {e[1] - e[0]:g} s, eskf / eskf_smoothed, recorded → clean:")
            for k in range(len(e) - 1):
                f = lambda v, m: "—" if row[v][m + "_profile"][k] is None else f"{row[v][m + '_profile'][k]:.3f}"  # noqa: E731
                print(
                    f"  {e[k]:4.0f}–{e[k + 1]:4.0f} s: {f('recorded', 'eskf')} / {f('recorded', 'eskf_smoothed')} → "
                    f"{f('clean', 'eskf')} / {f('clean', 'eskf_smoothed')}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
