"""MSE of wavelet shrinkage rules on the Donoho–Johnstone test signals (docs/denoising.md table).

Signals ``pywt.data.demo_signal(name, n)`` for Blocks, Bumps, HeaviSine, Doppler are rescaled to
standard deviation SNR and observed in N(0, 1) white noise (Donoho & Johnstone's convention:
σ = 1, SNR = sd(f)/σ), so the MSE is in units of σ².  Every rule uses the same periodized DWT
(:func:`jaxnav.denoise.wavedec`) and the same MAD noise estimate σ_n of the finest level (eq 14);
MSE = mean over samples and over ``--reps`` noise realisations of (f̂ − f)².

Rules: SURE-Shrink (Donoho–Johnstone hybrid, the jaxnav default), SURE-Shrink with eq 9 as
printed in the paper, VisuShrink (soft, σ_n√(2 ln n)), BayesShrink (soft, σ_n²/σ_x per sub-band),
universal hard threshold (hard, σ_n√(2 ln n)).

Usage::

    python benchmarks/denoise_table.py [--n 2048] [--wavelet sym8] [--levels 5]
                                       [--snr 3 5 7 10] [--reps 20] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pywt  # noqa: E402

from jaxnav.denoise import denoise_signal, denoise_signal_baseline  # noqa: E402

SIGNALS = ("Blocks", "Bumps", "HeaviSine", "Doppler")
METHODS = {
    "SURE-Shrink (DJ)": lambda y, w, L: denoise_signal(y, w, L, "dj"),
    "SURE-Shrink (eq 9 as printed)": lambda y, w, L: denoise_signal(y, w, L, "paper"),
    "VisuShrink": lambda y, w, L: denoise_signal_baseline(y, "visu", w, L),
    "BayesShrink": lambda y, w, L: denoise_signal_baseline(y, "bayes", w, L),
    "universal hard": lambda y, w, L: denoise_signal_baseline(y, "universal_hard", w, L),
}


def dj_signals(n: int, snr: float) -> np.ndarray:
    """(4, n) clean DJ signals scaled to standard deviation ``snr`` (noise σ = 1)."""
    out = []
    for name in SIGNALS:
        f = np.asarray(pywt.data.demo_signal(name, n), dtype=float)
        out.append(f / np.std(f) * snr)
    return np.stack(out)


def mse_table(n: int, wavelet: str, levels: int, snrs: list[float], reps: int, seed: int) -> dict:
    """MSE[method][signal][snr] (mean over reps), plus the set-up, as a JSON-able dict."""
    rng = np.random.default_rng(seed)
    clean = np.stack([dj_signals(n, s) for s in snrs])  # (S, 4, n)
    noisy = clean[:, :, None, :] + rng.standard_normal((len(snrs), len(SIGNALS), reps, n))  # (S, 4, R, n)
    res: dict = {m: {sig: {} for sig in SIGNALS} for m in METHODS}
    for m, fn in METHODS.items():
        est = np.asarray(fn(noisy, wavelet, levels))
        err = np.mean((est - clean[:, :, None, :]) ** 2, axis=(-1, -2))  # (S, 4)
        for i, s in enumerate(snrs):
            for j, sig in enumerate(SIGNALS):
                res[m][sig][f"{s:g}"] = float(err[i, j])
    noisy_mse = float(np.mean((noisy - clean[:, :, None, :]) ** 2))
    return {
        "n": n,
        "wavelet": wavelet,
        "levels": levels,
        "mode": "periodization",
        "snr": [float(s) for s in snrs],
        "reps": reps,
        "seed": seed,
        "noise_sigma": 1.0,
        "noisy_mse": noisy_mse,
        "mse": res,
    }


def to_markdown(t: dict) -> str:
    """Markdown table: one row per (signal, SNR), one column per rule; best of each row in bold."""
    methods = list(t["mse"])
    lines = [
        f"n = {t['n']}, {t['wavelet']}, {t['levels']} levels ({t['mode']}), σ = 1, "
        f"mean over {t['reps']} noise realisations (seed {t['seed']}); MSE of the noisy data ≈ {t['noisy_mse']:.3f}",
        "",
        "| signal | SNR | " + " | ".join(methods) + " |",
        "|---|---:|" + "---:|" * len(methods),
    ]
    for sig in SIGNALS:
        for s in t["snr"]:
            key = f"{s:g}"
            vals = [t["mse"][m][sig][key] for m in methods]
            best = min(vals)
            cells = [f"**{v:.4f}**" if v == best else f"{v:.4f}" for v in vals]
            lines.append(f"| {sig} | {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2048)
    p.add_argument("--wavelet", default="sym8")
    p.add_argument("--levels", type=int, default=5)
    p.add_argument("--snr", type=float, nargs="+", default=[3.0, 5.0, 7.0, 10.0])
    p.add_argument("--reps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    t = mse_table(a.n, a.wavelet, a.levels, a.snr, a.reps, a.seed)
    t["seconds"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(t, indent=2) if a.json else to_markdown(t))
    return 0


if __name__ == "__main__":
    sys.exit(main())
