"""The paper's Figure 6: Allan deviation of the six IMU axes with the fitted mechanism error model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxnav.errors import InputError  # noqa: E402
from jaxnav.noise import AXES, UNITS, adev_model  # noqa: E402

_COLORS = {"x": "tab:red", "y": "tab:green", "z": "tab:blue"}
_TITLES = {"accel": "Accelerometer", "gyro": "Gyroscope"}


def _model_params(d: dict[str, Any], suffix: str = "") -> dict[str, float]:
    """(σ_w, σ_b, τ_b) of one axis (keys ``sigma_w{suffix}`` …) as keyword arguments of :func:`adev_model`."""
    tau_b = d.get("tau_b" + suffix)
    sigma_b = float(d.get("sigma_b" + suffix) or 0.0)
    return {
        "sigma_w": float(d["sigma_w" + suffix]),
        "sigma_b": sigma_b if tau_b is not None else 0.0,
        "tau_b": float(tau_b) if tau_b is not None else float("inf"),
        "k_rrw": float((d.get("rrw") if suffix == "" and d.get("method") == "ml" else d.get("rrw_fit")) or 0.0),
    }


def plot_allan(result: dict[str, Any], path: str | Path, dpi: int = 120) -> Path:
    """Draw measured ADEV (solid, 68 % CI band) and the fitted model (dotted) for the six axes.

    Parameters
    ----------
    result : :func:`jaxnav.noise.identify_imu` result computed with ``return_curves=True``: for each
        sensor ("accel", "gyro") and axis ("x", "y", "z") a dict with the recommended ``sigma_w``,
        ``sigma_b``, ``tau_b`` and ``curve`` = {tau (M,) [s], adev (M,), adev_lo (M,), adev_hi (M,)}.
    path : output PNG file.
    dpi : resolution.

    Returns
    -------
    The path written.  Two log-log panels (accelerometer [m/s²], gyroscope [rad/s]) as in Figure 6
    of the paper; the dotted lines are the closed-form ADEV of white + Gauss–Markov noise
    (eqs 18–22, :func:`jaxnav.noise.avar_model`) with the reported parameters.
    """
    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax_plot, sensor in zip(axes, ("accel", "gyro")):
        if sensor not in result:
            raise InputError(f"result has no '{sensor}' entry", field=sensor)
        unit = result.get("units", UNITS).get(sensor, UNITS[sensor]).get("signal", UNITS[sensor]["signal"])
        for axis in AXES:
            d = result[sensor][axis]
            c = d.get("curve")
            if c is None:
                raise InputError(
                    f"'{sensor}.{axis}' has no 'curve'; call identify_imu(..., return_curves=True)",
                    field=f"{sensor}.{axis}.curve",
                )
            tau = np.asarray(c["tau"], float)
            col = _COLORS[axis]
            ax_plot.loglog(tau, c["adev"], "-", color=col, lw=1.4, label=f"{axis} measured")
            ax_plot.fill_between(tau, c["adev_lo"], c["adev_hi"], color=col, alpha=0.18, lw=0)
            tt = np.logspace(np.log10(tau[0]), np.log10(tau[-1]), 200)
            fits = [("", "ML" if d.get("method") == "ml" else "Allan fit", "--" if d.get("method") == "ml" else ":")]
            if "sigma_w_allan" in d:  # maximum likelihood merged in: overlay the Allan fit as well
                fits.append(("_allan", "Allan fit", ":"))
            for suffix, name, style in fits:
                p = _model_params(d, suffix)
                lab = f"{axis} {name} σw={p['sigma_w']:.3g}"
                lab += f", σb={p['sigma_b']:.3g}, τb={p['tau_b']:.3g}s" if p["sigma_b"] > 0 else ", σb=0"
                ax_plot.loglog(tt, adev_model(tt, **p), style, color=col, lw=2.0 if style == ":" else 1.2, label=lab)
        ax_plot.set_title(f"{_TITLES[sensor]} Allan deviation")
        ax_plot.set_xlabel("averaging time τ [s]")
        ax_plot.set_ylabel(f"Allan deviation [{unit}]")
        ax_plot.grid(True, which="both", alpha=0.3)
        ax_plot.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
