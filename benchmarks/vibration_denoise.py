"""When does the SURE-Shrink prefilter help the basic EKF?  Simulated flights with rotor vibration.

Flights: :func:`jaxnav.sim.simulate` (the paper-like 4-anchor room, 100 Hz IMU with Table 1 noise,
10 Hz ranges with σ_r = 0.1 m), ``--seeds`` seeds per row, both trajectories.  Vibration:
:func:`jaxnav.sim.rotor_vibration` (rotor harmonics 1×, 2×, 3× of a wandering rotor speed
``--freq`` Hz, point-sampled at 100 Hz, so folded into the logged band) at the RMS levels of
:data:`LEVELS`.  Methods: ``basic`` (EKF on raw IMU) and ``denoised`` (the same EKF on IMU
denoised by SURE-Shrink, db4, 2 levels), both with the ``sim`` preset (the filter's IMU noise
model is Table 1 and knows nothing of the vibration), and ``basic`` with the white density
inflated to cover the vibration (``basic_inflated``: σ_w² + RMS²·Δt per axis, the effective
white density of an unmodelled tone spread over the band).  Reported: mean and RMS position
error [m], mean over seeds.

Usage::

    python benchmarks/vibration_denoise.py [--seeds 5] [--duration 120] [--freq 170] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxnav.config import preset  # noqa: E402
from jaxnav.pipeline import run_methods, summarize  # noqa: E402
from jaxnav.sim import SimConfig, default_sim_params, simulate  # noqa: E402

#: (name, accel RMS [m/s²], gyro RMS [rad/s]).  ArduPilot's vibration guide (Copter, "Measuring
#: Vibration", VIBE message) calls accelerometer vibration below 30 m/s/s normally acceptable and
#: above 60 m/s/s a problem for position hold; a well-damped autopilot logs a few m/s².
LEVELS = (("none", 0.0, 0.0), ("light", 0.5, 0.02), ("moderate", 2.0, 0.08), ("strong", 5.0, 0.2))


def run(seeds: int, duration: float, freq: float) -> dict:
    rows = []
    base_cfg = preset("sim")
    for traj in ("circle", "figure8"):
        for name, va, vg in LEVELS:
            sp = default_sim_params(vib_acc=jnp.full(3, va), vib_gyr=jnp.full(3, vg), vib_freq=jnp.asarray(freq))
            dt = 1.0 / 100.0
            nz = base_cfg.noise
            inflated = base_cfg._replace(
                noise=nz._replace(
                    sigma_w_acc=jnp.sqrt(nz.sigma_w_acc**2 + va**2 * dt),
                    sigma_w_gyr=jnp.sqrt(nz.sigma_w_gyr**2 + vg**2 * dt),
                )
            )
            acc: dict[str, list] = {}
            for seed in range(seeds):
                flight, _ = simulate(jax.random.PRNGKey(seed), SimConfig(trajectory=traj, duration=duration), sp)
                res, _ = run_methods(flight, ("basic", "denoised"), base_cfg)
                s = summarize(flight, res)
                res2, _ = run_methods(flight, ("basic",), inflated)
                s["basic_inflated"] = summarize(flight, res2)["basic"]
                for m, v in s.items():
                    acc.setdefault(m, []).append((v["mean_error_m"], v["rmse_m"]))
            row = {"trajectory": traj, "vibration": name, "vib_acc_rms": va, "vib_gyr_rms": vg}
            for m, v in acc.items():
                a = np.asarray(v)
                row[m] = {
                    "mean": float(a[:, 0].mean()),
                    "rmse": float(a[:, 1].mean()),
                    "per_seed_mean": a[:, 0].tolist(),
                }
            rows.append(row)
            print(f"{traj} {name}: " + ", ".join(f"{m} {row[m]['mean']:.3f}" for m in acc), file=sys.stderr, flush=True)
    return {"seeds": seeds, "duration_s": duration, "rotor_freq_hz": freq, "imu_rate_hz": 100.0, "rows": rows}


def to_markdown(res: dict) -> str:
    lines = [
        f"{res['seeds']} seeds × {res['duration_s']:g} s per row, rotor {res['rotor_freq_hz']:g} Hz sampled at "
        f"{res['imu_rate_hz']:g} Hz; mean position error [m] (RMS in brackets), mean over seeds",
        "",
        "| trajectory | vibration (accel, gyro RMS) | basic | denoised | denoised vs basic | basic, inflated σ_w |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in res["rows"]:
        b, d, bi = r["basic"], r["denoised"], r["basic_inflated"]
        lines.append(
            f"| {r['trajectory']} | {r['vibration']} ({r['vib_acc_rms']:g} m/s², {r['vib_gyr_rms']:g} rad/s) | "
            f"{b['mean']:.3f} ({b['rmse']:.3f}) | {d['mean']:.3f} ({d['rmse']:.3f}) | "
            f"{d['mean'] / b['mean'] - 1.0:+.1%} | {bi['mean']:.3f} ({bi['rmse']:.3f}) |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--freq", type=float, default=170.0)
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "vibration_denoise.json"))
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = run(a.seeds, a.duration, a.freq)
    res["seconds"] = round(time.perf_counter() - t0, 1)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    print(to_markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
