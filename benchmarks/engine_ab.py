"""Engine speed, one source tree against another, interleaved: does a change to the engine cost speed?

Each round runs one fresh process per tree, in the order A B A B …, on the same machine, each
with ``PYTHONPATH`` pointing at its tree (so each imports its own ``jaxnav``).  A process times,
after compilation, the same program through the public API of both trees (one XLA thread, loop
kernels on, as the CLI runs):

* ``single_f64`` / ``single_f32`` — :func:`jaxnav.filter.run` of the sound two-level model on a
  120 s simulated flight (100 Hz IMU, 4 anchors at 10 Hz, 12 000 steps), median of ``--repeat``;
* ``batch1024_f64`` — 1024 runs of 200 steps vmapped over σ_r (:mod:`jaxnav.sweep`'s kernel, chunks
  of 128), total steps/s;
* ``grad_f64`` — ``value_and_grad`` of the truth objective through :mod:`jaxnav.tune` (√T
  checkpointed blocks) on the 120 s flight, steps/s.

The summary is the median over rounds per tree and the ratio after/before (≥ 1: after is faster),
with the min–max spread of the per-round ratios.  The estimates of the two trees are compared too
(max |Δp| of the single f64 run).

Usage::

    git worktree add /tmp/before <commit>
    python benchmarks/engine_ab.py --before /tmp/before [--after .] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

WORKER = r"""
import json, os, statistics, sys, time
os.environ.setdefault("PJRT_NPROC", "1")
from jaxnav.runtime import set_cpu_loop_kernels
set_cpu_loop_kernels(warn=False)
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
from jaxnav import filter as kf, sweep as sw, tune as tn
from jaxnav.flight import with_dtype
from jaxnav.models import MODELS
from jaxnav.sim import SimConfig, simulate

repeat = int(sys.argv[1])
def med(fn):
    jax.block_until_ready(fn())
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter(); jax.block_until_ready(fn()); ts.append(time.perf_counter() - t0)
    return statistics.median(ts)
flight, truth = simulate(jax.random.PRNGKey(0), SimConfig(duration=120.0))
prep = sw.prepare(flight, "two_level_raw")
model, params = MODELS["two_level"], prep.params
x0, P0 = sw.initial(model, model.dim, "none", params, prep.start)
T = int(flight.t.shape[0])
out = {}
run64 = lambda: kf.run(model, params, flight, x0, P0).position
out["single_f64"] = T / med(run64)
pos = np.asarray(run64())
f32 = with_dtype(flight, jnp.float32)
p32 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params)
x32, P32 = x0.astype(jnp.float32), P0.astype(jnp.float32)
out["single_f32"] = T / med(lambda: kf.run(model, p32, f32, x32, P32).position)
steps = 200
short = flight._replace(**{k: getattr(flight, k)[:steps] for k in sw.time_leaves(flight)})
b = sw.make_batch([sw.prepare(short, "two_level_raw")])
sig = float(np.asarray(params.sigma_r).ravel()[0])
vals = jnp.asarray((sig * np.exp(np.linspace(-0.5, 0.5, 1024)))[:, None])
bf = lambda: sw._batch_metrics(b.model, b.base_dim, b.bias, ("sigma_r",), vals, b.params, b.flights, b.starts,
                               inner=128)["mean_error_m"]
out["batch1024_f64"] = 1024 * steps / med(bf)
bt = sw.make_batch([prep])
names = ("sigma_r", "sigma_w_acc")
vg = jax.jit(jax.value_and_grad(lambda th, p, fl, st: tn.objective(th, bt.model, bt.base_dim, bt.bias, names,
                                                                  "truth", p, fl, st)))
th = jnp.zeros(2)
out["grad_f64"] = T / med(lambda: vg(th, bt.params, bt.flights, bt.starts))
out["load_avg_1min"] = os.getloadavg()[0]
np.save(sys.argv[2], pos)
print("RESULT " + json.dumps(out))
"""

KEYS = ("single_f64", "single_f32", "batch1024_f64", "grad_f64")


def run_tree(tree: Path, repeat: int, pos_file: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    p = subprocess.run(
        [sys.executable, "-c", WORKER, str(repeat), str(pos_file)],
        env=env,
        cwd=str(tree),
        capture_output=True,
        text=True,
        check=False,
    )
    line = [s for s in p.stdout.splitlines() if s.startswith("RESULT ")]
    if p.returncode != 0 or not line:
        raise RuntimeError(f"worker for {tree} failed:\n{p.stderr[-3000:]}")
    return json.loads(line[-1][len("RESULT ") :])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", required=True, help="source tree of the code before (a git worktree)")
    ap.add_argument("--after", default=str(Path(__file__).resolve().parents[1]), help="source tree after")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=5, help="timed repeats per process (median)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "engine_ab.json"))
    args = ap.parse_args(argv)
    trees = {"before": Path(args.before).resolve(), "after": Path(args.after).resolve()}
    import numpy as np

    rows: dict[str, list[dict]] = {"before": [], "after": []}
    t0 = time.perf_counter()
    tmp = Path(args.out).with_suffix(".pos")
    tmp.mkdir(parents=True, exist_ok=True)
    for r in range(args.rounds):
        for name, tree in trees.items():
            res = run_tree(tree, args.repeat, tmp / f"{name}.npy")
            rows[name].append(res)
            print(f"round {r + 1} {name}: " + "  ".join(f"{k} {res[k]:,.0f}" for k in KEYS), file=sys.stderr)
    dp = float(np.max(np.abs(np.load(tmp / "before.npy") - np.load(tmp / "after.npy"))))
    for f in tmp.iterdir():
        f.unlink()
    tmp.rmdir()
    summary = {}
    for k in KEYS:
        b = [row[k] for row in rows["before"]]
        a = [row[k] for row in rows["after"]]
        ratios = [x / y for x, y in zip(a, b)]
        summary[k] = {
            "before_median": statistics.median(b),
            "after_median": statistics.median(a),
            "ratio_median": statistics.median(ratios),
            "ratio_min": min(ratios),
            "ratio_max": max(ratios),
        }
    res = {
        "summary": summary,
        "max_position_diff_m": dp,
        "rounds": rows,
        "trees": {k: str(v) for k, v in trees.items()},
        "command": "python benchmarks/engine_ab.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
        "seconds_total": time.perf_counter() - t0,
    }
    print(f"{'':16}{'before':>12}{'after':>12}{'after/before':>14}  (min-max over rounds)")
    for k, s in summary.items():
        print(
            f"{k:16}{s['before_median']:12,.0f}{s['after_median']:12,.0f}{s['ratio_median']:14.3f}"
            f"  ({s['ratio_min']:.3f}-{s['ratio_max']:.3f})"
        )
    print(f"max |Δp| between the trees' single f64 runs: {dp:.2e} m")
    if args.out != "-":
        Path(args.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
