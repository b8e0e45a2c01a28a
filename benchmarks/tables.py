"""Print the markdown tables of BENCHMARKS.md and docs/real_data.md from the committed JSON.

Usage::

    python benchmarks/tables.py throughput [benchmarks/results/throughput.json]
    python benchmarks/tables.py ablation [benchmarks/results/throughput.json]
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
    ("dense_jax_f64", "dense JAX EKF, its fastest form ({form})"),
    ("jaxnav_f64", "**jaxnav `kf.run`, float64**"),
    ("jaxnav_f64_dots", 'jaxnav, `products="dots"`'),
    ("jaxnav_f32", "jaxnav, float32"),
)

#: the dense JAX peer's forms (benchmarks/throughput.py, DENSE_SINGLE), each a jitted lax.scan
DENSE = (
    ("dense_jax_nocond_f64", "`jacfwd`, batch update at every step"),
    ("dense_jax_cond_f64", "`jacfwd`, batch update under `lax.cond`"),
    ("dense_jax_seq_f64", "`jacfwd`, sequential scalar updates, dense Joseph"),
    ("dense_jax_joseph_f64", "`jacfwd`, sequential scalar updates, O(n²) Joseph"),
    ("dense_jax_joseph_fused_f64", "`jacfwd`, O(n²) Joseph, products as multiply-reduces"),
    ("dense_jax_analytic_f64", "analytic Jacobians, batch update"),
    ("dense_jax_seq_analytic_f64", "analytic Jacobians, sequential scalar updates, dense Joseph"),
    ("dense_jax_joseph_analytic_f64", "analytic Jacobians, sequential scalar updates, O(n²) Joseph"),
)
_DENSE_LABEL = dict(DENSE)

#: the dense peer's batch forms (DENSE_BATCH) and layouts
DENSE_BATCH = {
    "cond": "`jacfwd`, batch update",
    "analytic": "analytic, batch update",
    "seq_analytic": "analytic, sequential, dense Joseph",
    "joseph_analytic": "analytic, sequential, O(n²) Joseph",
}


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


def _spread(sp: dict | None) -> str:
    """A ratio of the JSON (median, min, max; ``paired: False`` marks timings of different
    processes, ``--grid``: ratio of medians, the range from the extremes)."""
    if not sp:
        return "–"
    mark = "" if sp.get("paired", True) else "†"
    if sp["min"] == sp["max"]:
        return f"{sp['median']:.3g}×{mark}"
    return f"{sp['median']:.3g}×{mark} ({sp['min']:.3g}–{sp['max']:.3g})"


def _setting(r: dict, key: str) -> str:
    """`` [setting]`` where the result is a ``--grid`` one, else empty."""
    n = r.get("best_setting", {}).get("single", {}).get(key)
    return f" [{n}]" if n else ""


def throughput(path: Path) -> str:
    r = json.loads(path.read_text())
    T = r["problem"]["steps"]
    n = r["problem"]["repeat"]
    times = r.get("timings_s", {})
    single = r["single"]
    best = r.get("dense_best", {})
    grid = "grid" in r

    def key_of(k: str) -> str:  # the headline dense row is its fastest form
        return best.get("single_f64", k) if k == "dense_jax_f64" else k

    head = (
        f"| single run, {T:,} steps | steps/s: median (min–max of {n} rounds) | jaxnav f64 ÷ it, per round "
        "| max \\|Δp\\| vs NumPy [m] |"
    )
    rows = [head, "|---|---:|---:|---:|"]

    def row(key: str, label: str) -> str:
        ts = times.get(f"single/{key_of(key)}", [])
        ratio = "1×" if key == "jaxnav_f64" else _spread(r["single_ratio"].get(f"jaxnav_f64/{key}"))
        d = r["max_position_diff_m"].get(key)
        diff = "ref" if key == "numpy" else f"{d:.1e}"
        return f"| {label}{_setting(r, key)} | {_rates(ts, T)} | {ratio} | {diff} |"

    for key, label in SINGLE:
        if single.get(key) is None:
            continue
        form = _DENSE_LABEL.get(best.get("single_f64", ""))
        rows.append(row(key, label.format(form=form) if form else label.split(",")[0]))
        same = best.get("single_f64_same_positions")
        if key == "dense_jax_f64" and same and same != best.get("single_f64"):
            rows.append(
                row(same, f"dense JAX EKF, its fastest form with the reference's positions ({_DENSE_LABEL[same]})")
            )
    forms = [(k, lab) for k, lab in DENSE if single.get(k) is not None]
    if forms:
        rows += ["", head.replace("single run", "dense JAX EKF form, single run"), "|---|---:|---:|---:|"]
        rows += [row(k, lab) for k, lab in forms]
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
        ratio = _spread(r["batch_ratio"].get(f"jaxnav_{d}/dense_vmap_{d} B=1024"))
        rows.append(f"| jaxnav {d} | " + " | ".join(cells) + f" | {ratio} |")
        fastest = best.get(f"batch_{d}") or max(detail[d], key=detail[d].get)
        if "/" in fastest:  # form/layout
            form, layout = fastest.split("/")
            dense = _rates(times[f"batch_{d}/dense_{form}_{layout}_B1024"], 1024 * B)
            what = f"fastest of {len(detail[d])} forms × layouts ({DENSE_BATCH.get(form, form)}, {layout})"
        else:  # a result with one dense form, timed whole and chunked
            dense = _rates(times[f"batch_{d}/{fastest}"], 1024 * B)
            what = "chunked" if "chunked" in fastest else "whole"
        rows.append(f"| dense vmap {d}, {what} | – | – | – | {dense} | |")
    m = r["machine"]
    g = r.get("grad_temp_mb_1h") or {}
    gs = r.get("grad_over_forward_spread")
    spread = f" ({gs[0]:.2f}–{gs[1]:.2f} over the rounds)" if gs else ""
    bm = r.get("grad_over_forward_by_mode")
    if bm:  # both modes timed in the same rounds; the headline is tune's choice for two entries
        other = "reverse" if r["grad_mode"] == "forward" else "forward"
        o = bm[other]
        grad_line = (
            f"Gradient (value and gradient of the mean position error w.r.t. two noise scales, "
            f"{r['grad_mode']} mode, `tune`'s choice for two entries): {r['grad_seconds']:.3f} s, "
            f"{r['grad_over_forward']:.2f}× the objective alone{spread}; {other} mode "
            f"(√T checkpointed) {o['median']:.2f}× ({o['min']:.2f}–{o['max']:.2f}); the two gradients differ by "
            f"{r['grad_max_abs_diff_modes']:.1e}.  Reverse-mode XLA temporaries {r['grad_temp_mb']:.1f} MB"
            + (
                f", for a 1 h, 100 Hz flight {g['checkpointed']:.0f} MB (unchecked {g['unchecked']:.0f} MB)"
                if g
                else ""
            )
            + f"; forward mode's {r['grad_forward_mode_temp_mb']:.1f} MB"
            + (f" (1 h flight: {g['forward_mode']:.0f} MB)." if g.get("forward_mode") is not None else ".")
        )
    else:  # an older result: reverse mode only
        grad_line = (
            f"Gradient (`value_and_grad` of the mean position error w.r.t. two noise scales, √T checkpointed): "
            f"{r['grad_seconds']:.3f} s, {r['grad_over_forward']:.2f}× the forward of the same program{spread}; "
            f"XLA temporaries {r['grad_temp_mb']:.1f} MB"
            + (
                f", for a 1 h, 100 Hz flight {g['checkpointed']:.0f} MB (unchecked {g['unchecked']:.0f} MB)."
                if g
                else "."
            )
        )
    rows += [
        "",
        grad_line,
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['platform']}, Python {m['python']}, "
        + ", ".join(f"{k} {v}" for k, v in m["versions"].items() if v)
        + f"; XLA CPU threads {m['xla_cpu_threads']}; load average (1, 5, 15 min) at the end "
        f"{', '.join(str(x) for x in m['load_avg_1_5_15min'])}.",
    ]
    if grid:
        rows += [
            "",
            "`--grid`: each figure is its implementation's best of the XLA settings in brackets "
            "(threads 1 or one per core × loop kernels on or off, one process each); † a ratio of "
            "two settings' medians (their rounds are not paired), its range from the extremes.",
        ]
    return "\n".join(rows)


def ablation(path: Path) -> str:
    """The feature ladder from a plain dense JAX EKF to jaxnav's engine (``ablation`` of the
    throughput JSON): one row per rung, timed in the same interleaved rounds, then what each rung
    changes."""
    r = json.loads(path.read_text())
    if "ablation" not in r:
        raise SystemExit(f"{path}: no 'ablation' (an older result: rerun benchmarks/throughput.py)")
    T, n = r["problem"]["steps"], r["problem"]["repeat"]
    grid = "grid" in r
    times = r["grid"][r["ablation_setting"]]["timings_s"] if grid else r.get("timings_s", {})
    rows = [
        f"| rung (single run, {T:,} steps, f64) | steps/s: median (min–max of {n} rounds) "
        "| jaxnav ÷ it, per round | it ÷ the rung above, per round | max \\|Δp\\| vs NumPy [m] |"
        + (" its best XLA setting: steps/s |" if grid else ""),
        "|---|---:|---:|---:|---:|" + ("---:|" if grid else ""),
    ]
    for i, rung in enumerate(r["ablation"], 1):
        k = rung["key"]
        ratio = "1×" if k == "jaxnav_f64" else _spread(rung["jaxnav_over_it"])
        up = "–" if rung["it_over_above"] is None else _spread(rung["it_over_above"])
        cell = f"| {i}. {rung['rung']} | {_rates(times.get(f'single/{k}', []), T)} | {ratio} | {up} "
        cell += f"| {rung['max_position_diff_m']:.1e} |"
        if grid:
            bs = rung["best_setting"]
            cell += f" {bs['steps_per_s']:,.0f} [{bs['setting']}] |"
        rows.append(cell)
    rows += ["", "What each rung changes with respect to the one above:", ""]
    rows += [f"{i}. **{g['rung']}** (`{g['key']}`): {g['change']}." for i, g in enumerate(r["ablation"], 1)]
    if grid:
        rows += ["", f"Timed under {r['ablation_setting']} (the rounds of one process are paired)."]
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
    kinds = {"throughput": throughput, "ablation": ablation, "accuracy": accuracy, "generic": generic}
    if not argv or argv[0] not in kinds:
        print(__doc__, file=sys.stderr)
        return 2
    name = {"generic": "accuracy_generic", "ablation": "throughput"}.get(argv[0], argv[0])
    path = Path(argv[1]) if len(argv) > 1 else RESULTS / f"{name}.json"
    print(kinds[argv[0]](path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
