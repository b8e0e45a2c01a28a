"""Self-calibration: what a preset sets by hand, chosen from the recording itself (never truth).

A recording with no sensor-kind preset (``kind generic``) does not know its IMU's noise, whether
its ranges carry a common offset, or how far the accelerometer bias may start from zero.  The
run picks them from the data: a first pass of the error-state filter (``eskf``) under each
candidate of :data:`GRID`, and the candidate whose range innovations are the most likely wins
(the LOS / NLOS mixture negative log-likelihood per range, :func:`jaxnav.calibrate.mixture_nll`).

The innovations are one-step-ahead predictions of readings the filter has not yet used, so
their likelihood is a prequential score: a candidate with more freedom (a range-offset state,
a looser IMU) wins only if it predicts the next ranges better, not because it fits more.  The
candidates of one range model share one compiled program, vmapped over their parameters; the
cost is reported as a multiple of one ``eskf`` run.
"""

from __future__ import annotations

import itertools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.config import RunConfig
from jaxnav.flight import Flight

#: the candidate settings: range model (``RunConfig.bias``), accelerometer white noise density
#: ``sigma_w_acc`` [m/s²/√Hz] and bias instability ``sigma_b_acc`` (units of
#: :class:`jaxnav.noise_model.ImuNoise`), initial accelerometer-bias 1-σ [m/s²], gyro white noise
#: density [rad/s/√Hz].  The ranges span a tactical-grade IMU on a quiet
#: platform to a consumer MEMS on a vibrating multirotor.
GRID = {
    "bias": ("none", "common"),
    "sigma_w_acc": (0.01, 0.03, 0.1, 0.3),
    "sigma_b_acc": (1e-3, 1e-2),
    "acc_bias0": (0.01, 0.2),
    "sigma_w_gyr": (1e-3, 1e-2),
}


class SelfCalibration(NamedTuple):
    """The outcome of :func:`self_calibrate`.

    Attributes
    ----------
    config : RunConfig
        The run configuration with the chosen values (``self_calibrate`` off).
    chosen : dict
        The chosen candidate, by :data:`GRID`'s names.
    nll_per_range : float
        Its mixture NLL per range [nats].
    given_nll_per_range : float
        That of the configuration as given (the preset's own values).
    candidates : list
        Every candidate with its NLL per range (dicts).
    seconds : float
        Wall time of the selection [s].
    one_run_s : float
        That of one ``eskf`` run of the flight after compilation (the cost's unit).
    """

    config: RunConfig
    chosen: dict
    nll_per_range: float
    given_nll_per_range: float
    candidates: list
    seconds: float
    one_run_s: float

    def message(self) -> str:
        """One line for the terminal and the report."""
        c = self.chosen
        return (
            f"self-calibration: range offset {c['bias']}, accelerometer σ_w {c['sigma_w_acc']:g} m/s²/√Hz and "
            f"σ_b {c['sigma_b_acc']:g}, initial accelerometer bias 1-σ {c['acc_bias0']:g} m/s², gyro σ_w "
            f"{c['sigma_w_gyr']:g} rad/s/√Hz: the most likely range innovations of {len(self.candidates)} candidates "
            f"({self.nll_per_range:.3f} nats per range, the preset's {self.given_nll_per_range:.3f}); "
            f"{self.seconds:.1f} s, {self.seconds / max(self.one_run_s, 1e-9):.0f}× one eskf run"
        )


def _with(cfg: RunConfig, cand: dict) -> RunConfig:
    """``cfg`` with one candidate's values."""
    n = cfg.noise
    noise = n._replace(
        sigma_w_acc=jnp.full(3, float(cand["sigma_w_acc"])),
        sigma_b_acc=jnp.full(3, float(cand["sigma_b_acc"])),
        sigma_w_gyr=jnp.full(3, float(cand["sigma_w_gyr"])),
    )
    init = cfg.init._replace(acc_bias=jnp.full(3, float(cand["acc_bias0"])))
    return cfg._replace(bias=cand["bias"], noise=noise, init=init)


def self_calibrate(flight: Flight, cfg: RunConfig, grid: dict | None = None) -> SelfCalibration:
    """Choose the candidate of ``grid`` (default :data:`GRID`) whose first-pass ``eskf`` run on
    ``flight`` (a flight as :func:`jaxnav.pipeline.prepare_flight` takes it) gives the least
    mixture NLL of the range innovations; the mixture is the configuration's own
    (``cfg.nlos_prob`` etc.; with ``nlos_prob = 0`` the Gaussian term alone)."""
    from jaxnav import filter as kf
    from jaxnav.calibrate import mixture_nll
    from jaxnav.models import MODELS
    from jaxnav.pipeline import build_model, initial_state, prepare_flight, white_sigma_r

    grid = GRID if grid is None else grid
    t0 = time.perf_counter()
    names = [k for k in grid if k != "bias"]
    rest = [dict(zip(names, v)) for v in itertools.product(*(grid[k] for k in names))]
    M = int(flight.anchors.shape[0])
    base_dim = MODELS["eskf"].dim
    rows: list[dict] = []
    one_run = np.inf
    for bias in grid["bias"]:
        cands = [{"bias": bias, **r} for r in rest]
        prep = prepare_flight(flight, _with(cfg, cands[0])._replace(self_calibrate=False))
        fl, cal, p0 = prep.flight, prep.calibration, prep.params
        cfg_b = _with(cfg, cands[0])
        model = build_model("eskf", cfg_b, M, heights=True, sigma_r=cal.sigma_r)
        n_r = float(np.asarray(fl.range_mask).sum())

        def params_of(c, p0=p0):
            p = p0._replace(noise=p0.noise._replace(sigma_w_acc=c[0], sigma_b_acc=c[1], sigma_w_gyr=c[3]))
            return p._replace(init=p.init._replace(acc_bias=c[2]))

        def nll(c, fl, cal=cal, cfg_b=cfg_b, model=model, params_of=params_of):
            p = white_sigma_r(cfg_b, params_of(c))
            x0, P0 = initial_state(model, base_dim, p, cal, cfg_b, fl.accel.dtype)
            est = kf.run(model, p, fl, x0, P0, products="dots")
            return mixture_nll(est, fl.range_mask, cfg.nlos_prob, cfg.nlos_mean, cfg.nlos_sd)

        dtype = fl.accel.dtype
        cols = [
            jnp.asarray([np.full(3, c[k]) for c in cands], dtype)
            for k in ("sigma_w_acc", "sigma_b_acc", "acc_bias0", "sigma_w_gyr")
        ]
        values = np.asarray(jax.jit(jax.vmap(nll, in_axes=(0, None)))(cols, fl)) / max(n_r, 1.0)
        if not np.isfinite(one_run):  # one run of the flight, compiled, for the cost's unit
            single = jax.jit(nll)
            c0 = [c[0] for c in cols]
            jax.block_until_ready(single(c0, fl))
            ts = time.perf_counter()
            jax.block_until_ready(single(c0, fl))
            one_run = time.perf_counter() - ts
        for c, v in zip(cands, values):
            rows.append({**c, "nll_per_range": float(v) if np.isfinite(v) else float("inf")})
    given = _given_nll(flight, cfg)
    best = min(rows, key=lambda r: r["nll_per_range"])
    chosen = {k: best[k] for k in grid}
    return SelfCalibration(
        _with(cfg, chosen)._replace(self_calibrate=False),
        chosen,
        best["nll_per_range"],
        given,
        rows,
        time.perf_counter() - t0,
        float(one_run),
    )


def _given_nll(flight: Flight, cfg: RunConfig) -> float:
    """The mixture NLL per range of the configuration as given (for the report)."""
    from jaxnav import filter as kf
    from jaxnav.calibrate import mixture_nll
    from jaxnav.models import MODELS
    from jaxnav.pipeline import build_model, initial_state, prepare_flight, white_sigma_r

    cfg = cfg._replace(self_calibrate=False)
    prep = prepare_flight(flight, cfg)
    fl, cal = prep.flight, prep.calibration
    model = build_model("eskf", cfg, int(fl.anchors.shape[0]), heights=True, sigma_r=cal.sigma_r)
    p = white_sigma_r(cfg, prep.params)
    x0, P0 = initial_state(model, MODELS["eskf"].dim, p, cal, cfg, fl.accel.dtype)
    est = kf.run(model, p, fl, x0, P0)
    v = float(mixture_nll(est, fl.range_mask, cfg.nlos_prob, cfg.nlos_mean, cfg.nlos_sd))
    return v / max(float(np.asarray(fl.range_mask).sum()), 1.0)
