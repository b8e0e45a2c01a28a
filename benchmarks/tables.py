"""Print the markdown tables of BENCHMARKS.md and docs/real_data.md from the committed JSON.

Usage::

    python benchmarks/tables.py throughput [benchmarks/results/throughput.json]
    python benchmarks/tables.py accuracy [benchmarks/results/accuracy.json]
    python benchmarks/tables.py generic [benchmarks/results/accuracy_generic.json]

The JSON files are written by ``benchmarks/throughput.py`` and ``benchmarks/accuracy.py``; this
script only formats them, so a table in the docs can always be checked against its raw numbers.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

SINGLE = (
    ("numpy", "NumPy loop (the reference)"),
    ("filterpy", "filterpy `ExtendedKalmanFilter` loop"),
    ("dynamax", "dynamax `extended_kalman_filter` (jitted)"),
    ("dense_jax_f64", "dense `jacfwd` JAX EKF, update under `lax.cond`"),
    ("dense_jax_nocond_f64", "dense `jacfwd` JAX EKF, update at every step"),
    ("jaxnav_f64", "**jaxnav `kf.run`, float64**"),
    ("jaxnav_f64_dots", 'jaxnav, `products="dots"`'),
    ("jaxnav_f32", "jaxnav, float32"),
)


def _rates(times: list[float], steps: int) -> str:
    """Median steps/s and the range over the timed rounds."""
    if not times:
        return "–"
    rates = sorted(steps / t for t in times)
    if len(rates) == 1:
        return f"{rates[0]:,.0f}"
    return f"{statistics.median(rates):,.0f} ({rates[0]:,.0f}–{rates[-1]:,.0f})"


def _ratio(times_a: list[float], times_b: list[float]) -> str:
    """Speed of a over speed of b, round by round: median (min–max)."""
    if not times_a or not times_b:
        return "–"
    r = sorted(tb / ta for ta, tb in zip(times_a, times_b))
    if len(r) == 1:
        return f"{r[0]:.3g}×"
    return f"{statistics.median(r):.3g}× ({r[0]:.3g}–{r[-1]:.3g})"


def throughput(path: Path) -> str:
    r = json.loads(path.read_text())
    T = r["problem"]["steps"]
    n = r["problem"]["repeat"]
    times = r.get("timings_s", {})
    single = r["single"]
    ours = times.get("single/jaxnav_f64", [])
    rows = [
        f"| single run, {T:,} steps | steps/s: median (min–max of {n} rounds) | jaxnav f64 ÷ it, per round "
        "| max \\|Δp\\| vs NumPy [m] |",
        "|---|---:|---:|---:|",
    ]
    for key, label in SINGLE:
        if single.get(key) is None:
            continue
        ts = times.get(f"single/{key}", [])
        ratio = "1×" if key == "jaxnav_f64" else _ratio(ours, ts)
        d = r["max_position_diff_m"].get(key)
        rows.append(f"| {label} | {_rates(ts, T)} | {ratio} | {'ref' if key == 'numpy' else f'{d:.1e}'} |")
    B = r["problem"]["batch_steps"]
    rows += [
        "",
        f"| B runs of {B} steps, total steps/s: median (min–max) | B = 1 | B = 16 | B = 128 | B = 1024 "
        "| jaxnav ÷ dense vmap at B = 1024 |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    detail = r.get("batch_dense_detail", {})
    for d in ("f64", "f32"):
        if f"batch_{d}/jaxnav_B1024" not in times:
            continue
        cells = [_rates(times.get(f"batch_{d}/jaxnav_B{b}", []), int(b) * B) for b in ("1", "16", "128", "1024")]
        best = max(detail[d], key=detail[d].get)
        ratio = _ratio(times[f"batch_{d}/jaxnav_B1024"], times[f"batch_{d}/{best}"])
        rows.append(f"| jaxnav {d} | " + " | ".join(cells) + f" | {ratio} |")
        form = "chunked" if "chunked" in best else "whole"
        dense = _rates(times[f"batch_{d}/{best}"], 1024 * B)
        rows.append(f"| dense vmap {d} ({form}, the faster form) | – | – | – | {dense} | |")
    m = r["machine"]
    g = r.get("grad_temp_mb_1h") or {}
    gs = r.get("grad_over_forward_spread")
    spread = f" ({gs[0]:.2f}–{gs[1]:.2f} over the rounds)" if gs else ""
    rows += [
        "",
        f"Gradient (`value_and_grad` of the mean position error w.r.t. two noise scales, √T checkpointed): "
        f"{r['grad_seconds']:.3f} s, {r['grad_over_forward']:.2f}× the forward of the same program{spread}; "
        f"XLA temporaries {r['grad_temp_mb']:.1f} MB"
        + (f", for a 1 h, 100 Hz flight {g['checkpointed']:.0f} MB (unchecked {g['unchecked']:.0f} MB)." if g else "."),
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['platform']}, Python {m['python']}, "
        + ", ".join(f"{k} {v}" for k, v in m["versions"].items() if v)
        + f"; XLA CPU threads {m['xla_cpu_threads']}; load average (1, 5, 15 min) at the end "
        f"{', '.join(str(x) for x in m['load_avg_1_5_15min'])}.",
    ]
    return "\n".join(rows)


def accuracy(path: Path) -> str:
    r = json.loads(path.read_text())
    flights = r["flights"]
    methods = list(next(iter(flights.values()))["methods"])
    rows = ["| flight | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    for name, f in flights.items():
        vals = []
        for meth in methods:
            v = f["methods"][meth].get("mean_error_m")
            vals.append("–" if v is None or v != v else f"{v:.3f}")
        rows.append(f"| {name} | " + " | ".join(vals) + " |")
    m = r["machine"]
    rows += [
        "",
        f"Machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}, jax {m['jax']}, {m['device']}; "
        f"load average (1, 5, 15 min) at the end {', '.join(str(x) for x in m.get('load_avg_1_5_15min', []))}.",
    ]
    return "\n".join(rows)


def generic(path: Path, own: Path = RESULTS / "accuracy.json") -> str:
    """Each flight run as a recording of unknown kind (self-calibrated ``generic``) against its
    own preset (the committed accuracy table) and the ranges alone."""
    r, o = json.loads(path.read_text()), json.loads(own.read_text())["flights"]
    rows = [
        "| flight | eskf, no preset | eskf, own preset | ratio | uwb_only | better than uwb_only by | chosen: offset, σ_w,a, σ_b,a, b_a0, σ_w,g | self-calibration [s] |",
        "|---|---:|---:|---:|---:|---:|---|---:|",
    ]
    for name, f in r["flights"].items():
        g = f["methods"]["eskf"]["mean_error_m"]
        p = o.get(name, {}).get("methods", {}).get("eskf", {}).get("mean_error_m")
        u = f["methods"].get("uwb_only", {}).get("mean_error_m")
        u = None if u is None or u != u else u
        sc = f.get("self_calibration") or {}
        c = sc.get("chosen", {})
        chosen = ", ".join(f"{c[k]:g}" if isinstance(c[k], float) else str(c[k]) for k in c) if c else "–"
        rows.append(
            f"| {name} | {g:.3f} | {'–' if p is None else f'{p:.3f}'} | {'–' if p is None else f'{g / p:.2f}'} | "
            f"{'–' if u is None else f'{u:.3f}'} | {'–' if u is None else f'{1 - g / u:+.0%}'} | {chosen} | "
            f"{sc.get('seconds', float('nan')):.0f} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("throughput", "accuracy", "generic"):
        print(__doc__, file=sys.stderr)
        return 2
    name = "accuracy_generic" if argv[0] == "generic" else argv[0]
    path = Path(argv[1]) if len(argv) > 1 else RESULTS / f"{name}.json"
    print({"throughput": throughput, "accuracy": accuracy, "generic": generic}[argv[0]](path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
