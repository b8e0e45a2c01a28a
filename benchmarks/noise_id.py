"""Monte-Carlo of IMU noise identification: Allan-curve fit vs maximum likelihood (docs table).

Each record is a simulated static IMU of ``--hours`` hours at 100 Hz, six axes, from the
library's own noise model (:func:`jaxnav.noise_model.imu_error`: white σ_w + first-order
Gauss–Markov bias σ_b, τ_b, eqs 18–20).  Parameters are drawn per axis and record:

* σ_w = Table 1's value of that axis × a log-uniform factor in [0.7, 1.4];
* τ_b log-uniform in [30, 300] s;
* σ_b = √3·σ_w/τ_c with the crossover time τ_c (where the bias's +½ line meets the white −½ line)
  log-uniform in [10, 60] s — Table 1's accelerometer y has τ_c = 29 s.  (Table 1's x and z
  accelerometer biases, τ_c = 95 s and 480 s, and its zero gyro biases carry no τ_b that any
  estimator can recover from 3 h; see docs/noise_identification.md.)

Both estimators see the same records: :func:`jaxnav.noise.fit_axis` (the paper's Allan fit) and
:func:`jaxnav.noise_ml.identify_axes_ml` started from it.  Reported per parameter: median absolute
relative error and the share of the 1-σ intervals θ̂ ± sd that contain the truth (ML: observed
Fisher information; Allan fit: its GLS Gauss–Newton information), and per record the worst axis's
τ_b error.  The Allan fit's diagonal-weight (WLS) solution, from which its GLS fit starts, is
reported beside it.

Usage::

    python benchmarks/noise_id.py [--records 20] [--hours 3] [--seed 0] [--json PATH]
    python benchmarks/noise_id.py --summarize      # the summary and table again from the JSON's rows
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxnav.noise import fit_axis  # noqa: E402
from jaxnav.noise_ml import identify_axes_ml  # noqa: E402
from jaxnav.noise_model import imu_error, table1_mpu6000  # noqa: E402

RATE = 100.0
PARAMS = ("sigma_w", "sigma_b", "tau_b")


def draw(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """(6,) σ_w, σ_b, τ_b of one record (accel x, y, z, gyro x, y, z); see module docstring."""
    nz = table1_mpu6000()
    sw0 = np.r_[np.asarray(nz.sigma_w_acc), np.asarray(nz.sigma_w_gyr)]
    sw = sw0 * np.exp(rng.uniform(math.log(0.7), math.log(1.4), 6))
    tau_c = np.exp(rng.uniform(math.log(10.0), math.log(60.0), 6))
    tb = np.exp(rng.uniform(math.log(30.0), math.log(300.0), 6))
    return {"sigma_w": sw, "sigma_b": math.sqrt(3.0) * sw / tau_c, "tau_b": tb}


def record(seed: int, n: int, p: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 6) static IMU errors (accel then gyro) of one record."""
    ka, kg = jax.random.split(jax.random.PRNGKey(seed))
    out = []
    for k, sl in ((ka, slice(0, 3)), (kg, slice(3, 6))):
        e, _ = imu_error(k, n, 1.0 / RATE, *(jnp.asarray(p[q][sl]) for q in PARAMS))
        out.append(np.asarray(e))
    return np.concatenate(out, axis=1)


def run(records: int, hours: float, seed: int) -> dict:
    n = int(round(hours * 3600 * RATE))
    rows = []
    t_allan = t_ml = 0.0
    for r in range(records):
        rng = np.random.default_rng([seed, r])
        p = draw(rng)
        x = record(seed * 100_003 + r, n, p)
        t0 = time.perf_counter()
        allan = [fit_axis(x[:, i], RATE) for i in range(6)]
        t1 = time.perf_counter()
        start = np.array([[a["sigma_w_fit"], a["sigma_b_fit"], a["tau_b_fit"]] for a in allan])
        ml = identify_axes_ml(x.T, RATE, start)
        t2 = time.perf_counter()
        t_allan += t1 - t0
        t_ml += t2 - t1
        for i in range(6):
            row = {"record": r, "axis": i, "true": {q: float(p[q][i]) for q in PARAMS}}
            row["allan"] = {q: allan[i][f"{q}_fit"] for q in PARAMS}
            row["allan_sd"] = {q: allan[i][f"{q}_fit_sd"] for q in PARAMS}
            row["allan_wls"] = {q: allan[i][f"{q}_wls"] for q in PARAMS}
            row["allan_chi2"] = allan[i]["fit_chi2"]
            row["allan_n_tau"] = allan[i]["fit_n_tau"]
            row["allan_negligible"] = allan[i]["bias_negligible"]
            row["ml"] = {q: ml[i][f"{q}_mle"] for q in PARAMS}
            lsd = ml[i]["log_sd"]  # delta method on the unconstrained maximiser
            row["ml_sd"] = {q: lsd[j] * ml[i][f"{q}_mle"] if lsd[j] is not None else None for j, q in enumerate(PARAMS)}
            row["ml_negligible"] = ml[i]["bias_negligible"]
            row["ml_converged"] = ml[i]["converged"]
            rows.append(row)
        print(f"record {r + 1}/{records}: Allan {t1 - t0:.1f} s, ML {t2 - t1:.1f} s", file=sys.stderr, flush=True)
    return {
        "records": records,
        "hours": hours,
        "rate_hz": RATE,
        "seed": seed,
        "rows": rows,
        "seconds_allan_total": round(t_allan, 1),
        "seconds_ml_total": round(t_ml, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 0),
        "load_average_1min_at_end": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
    }


def ideal_bound(rows: list[dict], records: int, hours: float, tol: float = 0.5) -> dict:
    """What an ideal τ_b estimator can promise on these axes: the chance of a |relative error| ≤ ``tol``.

    The bias observed alone (no white noise), sampled far faster than τ_b, bounds the spread of any
    unbiased estimator of its log correlation time by sd(ln τ̂_b) ≥ √(2τ_b/T) (the Cramér–Rao bound
    of an Ornstein–Uhlenbeck rate over T seconds).  With ln τ̂_b Gaussian at that bound, per axis
    P = Φ(ln(1 + tol)/sd) − Φ(ln(1 − tol)/sd), taken at every axis's true τ_b.
    """
    t = hours * 3600.0
    phi = lambda z: 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))  # noqa: E731
    p_axis = {}
    for r in rows:
        sd = math.sqrt(2.0 * r["true"]["tau_b"] / t)
        p_axis[(r["record"], r["axis"])] = phi(math.log1p(tol) / sd) - phi(math.log1p(-tol) / sd)
    p_rec = [math.prod(v for (rec, _), v in p_axis.items() if rec == k) for k in range(records)]
    return {
        "tolerance": tol,
        "axis_within_mean": float(np.mean(list(p_axis.values()))),
        "record_within_mean": float(np.mean(p_rec)),
        "all_records_within": float(math.prod(p_rec)),
        "expected_records_outside": float(sum(1.0 - p for p in p_rec)),
    }


def summarize(res: dict) -> dict:
    """Median absolute relative errors, ML coverage and the Allan fit's per-record worst τ_b error."""
    rows = res["rows"]
    out: dict = {}
    for est in ("allan", "allan_wls", "ml"):
        out[est] = {}
        for q in PARAMS:
            e = np.array([abs(r[est][q] / r["true"][q] - 1.0) for r in rows])
            out[est][q] = {
                "median_abs_rel_err": float(np.median(e)),
                "p90_abs_rel_err": float(np.quantile(e, 0.9)),
                "max_abs_rel_err": float(np.max(e)),
            }
    for est in ("allan", "ml"):
        for q in PARAMS:
            have = [r for r in rows if r[f"{est}_sd"][q] is not None]
            cov = [abs(r[est][q] - r["true"][q]) <= r[f"{est}_sd"][q] for r in have]
            out[est][q]["coverage_1sd_log"] = float(
                np.mean([abs(math.log(r[est][q] / r["true"][q])) <= r[f"{est}_sd"][q] / r[est][q] for r in have])
            )
            out[est][q]["coverage_1sd"] = float(np.mean(cov))
            out[est][q]["n_intervals"] = len(cov)
    chi2 = np.array([r["allan_chi2"] for r in rows])
    dof = np.array([r["allan_n_tau"] - 3 for r in rows])
    out["allan"]["gls_chi2_per_dof_mean"] = float(np.mean(chi2 / dof))
    for est in ("allan", "allan_wls", "ml"):
        worst = []
        for r in range(res["records"]):
            worst.append(max(abs(x[est]["tau_b"] / x["true"]["tau_b"] - 1.0) for x in rows if x["record"] == r))
        out[est]["worst_axis_tau_b"] = {
            "median": float(np.median(worst)),
            "max": float(np.max(worst)),
            "per_record": [float(w) for w in worst],
            "records_within_50pct": int(np.sum(np.asarray(worst) <= 0.5)),
        }
    out["ideal_bound"] = ideal_bound(rows, res["records"], res["hours"])
    out["ml"]["converged"] = int(sum(r["ml_converged"] for r in rows))
    out["negligible"] = {
        "allan": int(sum(r["allan_negligible"] for r in rows)),
        "ml": int(sum(r["ml_negligible"] for r in rows)),
    }
    return out


def to_markdown(res: dict, s: dict) -> str:
    lines = [
        f"{res['records']} records × 6 axes, {res['hours']:g} h at 100 Hz each (seed {res['seed']}); "
        "median |relative error| (90th percentile in brackets); coverage = share of θ̂ ± 1σ containing the truth",
        "",
        "| parameter | Allan fit (GLS) | Allan fit, diagonal weights (WLS) | ML | Allan 1-σ coverage | ML 1-σ coverage |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for q in PARAMS:
        a, w, m = s["allan"][q], s["allan_wls"][q], s["ml"][q]
        lines.append(
            f"| {q} | {a['median_abs_rel_err']:.2%} ({a['p90_abs_rel_err']:.1%}) | "
            f"{w['median_abs_rel_err']:.2%} ({w['p90_abs_rel_err']:.1%}) | "
            f"{m['median_abs_rel_err']:.2%} ({m['p90_abs_rel_err']:.1%}) | {a['coverage_1sd']:.0%} | {m['coverage_1sd']:.0%} |"
        )
    wa, ww, wm = (s[e]["worst_axis_tau_b"] for e in ("allan", "allan_wls", "ml"))
    cell = lambda x: f"{x['median']:.1%} ({x['max']:.0%}); {x['records_within_50pct']}/{res['records']}"  # noqa: E731
    ib = s["ideal_bound"]
    lines += [
        f"| worst axis τ_b per record: median (max); records ≤ 50 % | {cell(wa)} | {cell(ww)} | {cell(wm)} | | |",
        "",
        f"an unbiased τ_b estimator at the Cramér–Rao bound of the bias alone, sd(ln τ̂_b) = √(2τ_b/T), on "
        f"these axes: within 50 % on {ib['axis_within_mean']:.1%} of the axes and {ib['record_within_mean']:.1%} "
        f"of the records; all {res['records']} records within with probability {ib['all_records_within']:.2f} "
        f"({ib['expected_records_outside']:.1f} records expected outside)",
        "",
        f"GLS χ²/dof of the Allan fit, mean over axes: {s['allan']['gls_chi2_per_dof_mean']:.2f}",
        "",
        f"time: Allan fit {res['seconds_allan_total']:.0f} s, ML {res['seconds_ml_total']:.0f} s in total "
        f"({res['seconds_ml_total'] / res['records']:.1f} s per 6-axis record, compilation included once); "
        f"peak RSS {res['peak_rss_mb']:.0f} MB; load average at the end {res['load_average_1min_at_end']:.1f} "
        f"on {res['cpu_count']} cores; ML converged on {s['ml']['converged']} of {len(res['rows'])} axes",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=20)
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "noise_id.json"))
    ap.add_argument(
        "--summarize", action="store_true", help="recompute the summary of the existing --json file's rows (no new run)"
    )
    a = ap.parse_args(argv)
    res = json.loads(Path(a.json).read_text()) if a.summarize else run(a.records, a.hours, a.seed)
    s = summarize(res)
    res["summary"] = s
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    print(to_markdown(res, s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
