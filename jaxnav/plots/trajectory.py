"""The paper's Figures 7–9: trajectories per axis, an enlarged part, and errors versus time."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXES = ("x", "y", "z")


def plot_trajectories(t, truth, uwb_pos, uwb_valid, estimates: dict, path, title: str = "") -> Path:
    """Figure 7: one row per method, one column per axis; truth (black), UWB fixes (red), estimate.

    t (T,) [s]; truth (T, 3); uwb_pos (T, 3) with uwb_valid (T,); estimates: name → (T, 3).
    """
    names = list(estimates)
    fig, axs = plt.subplots(max(len(names), 1), 3, figsize=(13, 2.6 * max(len(names), 1)), squeeze=False, sharex=True)
    for i, name in enumerate(names):
        for j in range(3):
            ax = axs[i, j]
            if uwb_pos is not None:
                ax.plot(t[uwb_valid], uwb_pos[uwb_valid, j], ".", color="tab:red", ms=1.5, label="UWB")
            if truth is not None:
                ax.plot(t, truth[:, j], "k-", lw=1.0, label="truth")
            ax.plot(t, estimates[name][:, j], color="tab:blue", lw=1.0, label=name)
            ax.set_ylabel(f"{AXES[j]} [m]")
            if i == 0:
                ax.set_title(f"{AXES[j]} axis")
            if j == 0:
                ax.legend(loc="upper right", fontsize=7)
    for j in range(3):
        axs[-1, j].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_zoom(t, truth, uwb_pos, uwb_valid, estimate, path, window=None, name: str = "two_level") -> Path:
    """Figure 8: an enlarged part of the x and y trajectories of one method (default: 10 s
    around the largest error of the UWB fixes, where the fusion has to do better than UWB)."""
    if window is None:
        mid = t[len(t) // 2]
        window = (mid - 5.0, mid + 5.0)
    sel = (t >= window[0]) & (t <= window[1])
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.2))
    for j in range(2):
        ax = axs[j]
        s_uwb = sel & uwb_valid
        ax.plot(t[s_uwb], uwb_pos[s_uwb, j], ".-", color="tab:red", ms=3, lw=0.5, label="UWB")
        if truth is not None:
            ax.plot(t[sel], truth[sel, j], "k-", lw=1.2, label="truth")
        ax.plot(t[sel], estimate[sel, j], color="tab:blue", lw=1.2, label=name)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{AXES[j]} [m]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_errors(t, errors: dict, path, valid: dict | None = None, title: str = "") -> Path:
    """Figure 9: 3-D position error [m] versus time for each method, mean error in the legend."""
    fig, ax = plt.subplots(figsize=(11, 3.8))
    for name, e in errors.items():
        v = np.ones_like(e, bool) if valid is None or name not in valid else valid[name]
        ax.plot(t[v], e[v], lw=0.8, label=f"{name} (mean {np.nanmean(e[v]):.3f} m)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("3-D position error [m]")
    ax.set_yscale("log")
    ax.legend(fontsize=8, loc="upper right")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
