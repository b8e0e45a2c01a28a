"""Figure 5 of the paper: raw vs SURE-Shrink-denoised IMU data and their amplitude spectra."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXIS_LABELS = (
    ("ax", "m/s²"),
    ("ay", "m/s²"),
    ("az", "m/s²"),
    ("gx", "rad/s"),
    ("gy", "rad/s"),
    ("gz", "rad/s"),
)

#: Most points drawn per curve; longer records are reduced for display only (see below).
MAX_POINTS = 20000


def amplitude_spectrum(x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum of a real signal (mean removed).

    Parameters
    ----------
    x : (N,) signal, any units U.  rate_hz : sampling rate [Hz].

    Returns
    -------
    (freq (N//2+1,) [Hz], amplitude (N//2+1,) [U]): |X_k|·2/N (DC and Nyquist bins ·1/N), so a
    sinusoid of amplitude A shows a peak of height A.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    if n == 0:
        return np.zeros(0), np.zeros(0)
    amp = np.abs(np.fft.rfft(x - x.mean())) / n
    amp[1:] *= 2.0
    if n % 2 == 0 and amp.size > 1:
        amp[-1] /= 2.0
    return np.fft.rfftfreq(n, d=1.0 / rate_hz), amp


def _reduce_time(t: np.ndarray, *ys: np.ndarray):
    """Stride to at most MAX_POINTS samples (time series are dense; shape is preserved)."""
    step = max(1, int(np.ceil(t.shape[0] / MAX_POINTS)))
    return (t[::step],) + tuple(y[::step] for y in ys)


def _reduce_peak(f: np.ndarray, a: np.ndarray):
    """Block maxima to at most MAX_POINTS bins, so spectral peaks survive the reduction."""
    step = max(1, int(np.ceil(f.shape[0] / MAX_POINTS)))
    if step == 1:
        return f, a
    m = (f.shape[0] // step) * step
    fb = f[:m].reshape(-1, step).mean(axis=1)
    ab = a[:m].reshape(-1, step).max(axis=1)
    return fb, ab


def plot_denoise(
    t,
    raw,
    clean,
    path: str | Path,
    rate_hz: float | None = None,
    title: str | None = None,
) -> Path:
    """Save the paper's Figure 5 for all six IMU axes (PNG, Agg backend).

    One row per axis (ax, ay, az, gx, gy, gz); left: raw and denoised time series; right: their
    amplitude spectra (log scale; :func:`amplitude_spectrum`).  Curves longer than
    ``MAX_POINTS`` are reduced for display only (stride in time, block maxima in frequency).

    Parameters
    ----------
    t : (N,) time [s].
    raw, clean : (N, 6) raw and denoised ``ax, ay, az`` [m/s²] and ``gx, gy, gz`` [rad/s].
    path : output PNG path.
    rate_hz : sampling rate [Hz]; default ``1/median(diff(t))``.
    title : optional figure title.

    Returns
    -------
    The path written.
    """
    t = np.asarray(t, dtype=float)
    raw = np.asarray(raw, dtype=float)
    clean = np.asarray(clean, dtype=float)
    if raw.shape != clean.shape or raw.ndim != 2 or raw.shape[1] != 6 or raw.shape[0] != t.shape[0]:
        raise ValueError(f"expected t (N,), raw and clean (N, 6); got {t.shape}, {raw.shape}, {clean.shape}")
    if rate_hz is None:
        dt = np.diff(t)
        rate_hz = float(1.0 / np.median(dt)) if dt.size and np.median(dt) > 0 else 1.0
    path = Path(path)
    fig, axes = plt.subplots(6, 2, figsize=(13, 15), constrained_layout=True)
    for i, (name, unit) in enumerate(AXIS_LABELS):
        ax_t, ax_f = axes[i]
        tt, r, c = _reduce_time(t, raw[:, i], clean[:, i])
        ax_t.plot(tt, r, lw=0.6, color="0.6", label="raw")
        ax_t.plot(tt, c, lw=0.9, color="C0", label="SURE-Shrink")
        ax_t.set_ylabel(f"{name} [{unit}]")
        f, ar = amplitude_spectrum(raw[:, i], rate_hz)
        _, ac = amplitude_spectrum(clean[:, i], rate_hz)
        fr, ar = _reduce_peak(f, ar)
        _, ac = _reduce_peak(f, ac)
        tiny = np.finfo(float).tiny  # log axis: exact zeros would vanish from the plot
        ax_f.semilogy(fr[1:], np.maximum(ar[1:], tiny), lw=0.6, color="0.6", label="raw")
        ax_f.semilogy(fr[1:], np.maximum(ac[1:], tiny), lw=0.8, color="C0", label="SURE-Shrink")
        both = np.concatenate([ar[1:], ac[1:]])
        pos = both[both > 0]
        if pos.size:  # keep numerically-zero bins (exactly removed bands) from squashing the axis
            top = pos.max()
            ax_f.set_ylim(max(pos.min(), top * 1e-8) * 0.5, top * 2.0)
        ax_f.set_ylabel(f"|{name}| [{unit}]")
        if i == 0:
            ax_t.set_title("time series")
            ax_f.set_title("amplitude spectrum")
            ax_t.legend(loc="upper right", fontsize=8)
            ax_f.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("frequency [Hz]")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
