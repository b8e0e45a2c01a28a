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
    ("dense_jax_f64", "dense `jacfwd` JAX EKF"),
    ("jaxnav_f64", "**jaxnav `kf.run`, float64**"),
    ("jaxnav_f64_dots", 'jaxnav, `products="dots"`'),
    ("jaxnav_f32", "jaxnav, float32"),
)


def _spread(times: list[float], steps: int) -> str:
    """Best, median and worst repeat as steps/s."""
    if not times:
        return ""
    rates = sorted(steps / t for t in times)
    if len(rates) == 1:
        return f"{rates[0]:,.0f}"
    return f"{rates[-1]:,.0f} / {statistics.median(rates):,.0f} / {rates[0]:,.0f}"


def throughput(path: Path) -> str:
    r = json.loads(path.read_text())
    T = r["problem"]["steps"]
    times = r.get("timings_s", {})
    single = r["single"]
    ref = {k: single.get(k) for k in ("filterpy", "dynamax")}
    rows = [
        "| single run, 12 000 steps | steps/s: best / median / worst | × filterpy | × dynamax | max \\|Δp\\| vs NumPy [m] |",
        "|---|---:|---:|---:|---:|",
    ]
    for key, label in SINGLE:
        v = single.get(key)
        if v is None:
            continue
        spread = _spread(times.get(f"single/{key}", []), T) or f"{v:,.0f}"
        fx = f"{v / ref['filterpy']:.3g}×" if ref["filterpy"] else "–"
        dx = f"{v / ref['dynamax']:.3g}×" if ref["dynamax"] else "–"
        d = r["max_position_diff_m"].get(key)
        rows.append(f"| {label} | {spread} | {fx} | {dx} | {'ref' if key == 'numpy' else f'{d:.1e}'} |")
    B = r["problem"]["batch_steps"]
    rows += [
        "",
        f"| B runs of {B} steps, total steps/s (best / median / worst) | B = 1 | B = 16 | B = 128 | B = 1024 |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in ("jaxnav_f64", "jaxnav_f32", "dense_vmap_f64", "dense_vmap_f32"):
        cells = []
        for b in ("1", "16", "128", "1024"):
            ts = times.get(f"batch/{name}/{b}", [])
            cells.append(_spread(ts, int(b) * B) if ts else "–")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    m = r["machine"]
    g = r.get("grad_temp_mb_1h") or {}
    rows += [
        "",
        f"Gradient (`value_and_grad` of the mean position error w.r.t. two noise scales, √T checkpointed): "
        f"{r['grad_seconds']:.3f} s, {r['grad_over_forward']:.1f}× the forward run; XLA temporaries "
        f"{r['grad_temp_mb']:.1f} MB"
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
