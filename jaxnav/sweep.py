"""Batched filter runs: ``jax.vmap`` over a grid of :class:`~jaxnav.models.base.FilterParams`
values and over several flights, sharded over every JAX device.

The one engine :func:`jaxnav.filter.run` is called unchanged inside ``vmap(vmap(run))``: the outer
axis is the parameter point (chunked to fit memory, sharded over devices), the inner axis the
flights (padded to a common length, replicated on every device).

Parameter names
---------------
A swept (or tuned, :mod:`jaxnav.tune`) parameter is a name mapped to one or more paths in
:class:`~jaxnav.models.base.FilterParams` (:data:`PARAM_PATHS`).  A scalar value is broadcast to
the leaf's shape: all 3 axes of an IMU noise vector, every range column of ``sigma_r``.

==================  =====================================================  ==================
name                FilterParams path(s)                                   unit
==================  =====================================================  ==================
``sigma_w_acc``     ``noise.sigma_w_acc``                                  m/s²/√Hz
``sigma_b_acc``     ``noise.sigma_b_acc``                                  m/s³/√Hz
``tau_b_acc``       ``noise.tau_b_acc``                                    s
``sigma_w_gyr``     ``noise.sigma_w_gyr``                                  rad/s/√Hz
``sigma_b_gyr``     ``noise.sigma_b_gyr``                                  rad/s²/√Hz
``tau_b_gyr``       ``noise.tau_b_gyr``                                    s
``sigma_w``         ``noise.sigma_w_acc`` and ``noise.sigma_w_gyr``        (both; rarely useful)
``sigma_b``         ``noise.sigma_b_acc`` and ``noise.sigma_b_gyr``
``tau_b``           ``noise.tau_b_acc`` and ``noise.tau_b_gyr``            s
``sigma_r``         ``sigma_r`` (every range column)                       m
``init_pos``        ``init.pos``                                           m
``init_vel``        ``init.vel``                                           m/s
``init_att``        ``init.att``                                           rad
``init_acc_bias``   ``init.acc_bias``                                      m/s²
``init_gyr_bias``   ``init.gyr_bias``                                      rad/s
``gate``            ``gate`` (χ²(1) NIS gate)                              —
``huber_k``         ``huber_k``                                            —
``range_bias0``     ``range_bias0``                                        m
``range_bias_dev``  ``range_bias_dev``                                     m
``range_bias_rw``   ``range_bias_rw``                                      m/√s
``sigma_h``         ``sigma_h`` (height sensor, flights with heights)      m
``sigma_zupt``      ``sigma_zupt`` (zero-velocity update at rest)          m/s
``nlos_prob``       ``nlos_prob`` (LOS / NLOS mixture range update)        —
``nlos_mean``       ``nlos_mean`` (mean NLOS excess length)                m
``nlos_sd``         ``nlos_sd`` (its 1-σ)                                  m
==================  =====================================================  ==================

The initial covariance ``P0`` is rebuilt from the (swept) ``init`` inside the batch, so the
``init_*`` names act as they should.

Padding (flights of different lengths)
--------------------------------------
:func:`pad_flight` appends steps **after** the last real step: ranges (and heights) 0 with their
masks False, truth invalid, IMU held at the last sample, and time advancing by a tiny ``dt`` (1e-9 s, or 16 ulp of
the last time stamp, 16·eps·``|t|``, if that is larger — so that ``dt`` is never 0, which would make the white-noise
variance ``σ_w²/dt`` infinite).  The scan is causal, so the estimates on the real steps are
*exactly* those of the unpadded run (the one number that changes is the final prediction after the
last real step, which is never output); the padded steps themselves move the state by
``|v|·1e-9 m`` per step, add no measurement and count in no metric.  Range columns are padded the
same way (mask always False, anchor at the origin), so flights with different anchor counts batch
together.

Sharding (one CPU, several GPUs, several hosts)
-----------------------------------------------
The parameter-point axis is laid out with ``NamedSharding(Mesh(jax.devices(), ("batch",)),
PartitionSpec("batch"))``; flights and base parameters are replicated (``PartitionSpec()``).  The
jitted batch function is the same for every layout — XLA partitions it from the input shardings
— so the code runs unchanged on

* one CPU (a 1-device mesh; ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` splits the CPU
  into N devices — useful for testing, rarely faster);
* several GPUs of one host (``jax.devices()`` lists them all);
* several hosts: start the same program on every host and call, before anything else,
  ``jax.distributed.initialize(coordinator_address="host0:1234", num_processes=P, process_id=i)``
  (on SLURM / TPU pods / Kubernetes with the usual variables, ``jax.distributed.initialize()`` with
  no arguments).  ``jax.devices()`` is then the global device list, every process builds the same
  grid (it is deterministic, and ``--samples`` uses a fixed ``--seed``), inputs are assembled with
  ``jax.make_array_from_callback`` (each process supplies its own shards) and the results are
  gathered with ``multihost_utils.process_allgather``; every process gets the full table.
  See ``docs/batch.md``.

The chunk size is rounded up to a multiple of the device count (the last chunk is padded by
repeating its last point, whose results are dropped), so every chunk has the same shape and
compiles once.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
from functools import partial
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxnav import filter as kf
from jaxnav.calibrate import mixture_loglik
from jaxnav.config import RunConfig, kind_of, preset
from jaxnav.errors import InputError
from jaxnav.flight import Flight
from jaxnav.models import MODELS
from jaxnav.models.base import FilterParams, Model

#: nested parameter groups whose fields keep their own names (``sigma_w_acc``, ``sigma_r``, ``gate`` …);
#: the fields of other groups are named ``<group>_<field>`` (``init_pos`` …)
FLAT_GROUPS = frozenset({"noise", "ranges", "robust", "height", "zupt"})

#: names that set several leaves at once, or one leaf per range column (see :data:`PER_COLUMN`)
ALIASES: dict[str, tuple[str, ...]] = {
    "sigma_w": ("sigma_w_acc", "sigma_w_gyr"),
    "sigma_b": ("sigma_b_acc", "sigma_b_gyr"),
    "tau_b": ("tau_b_acc", "tau_b_gyr"),
    "sigma_r_col": ("sigma_r",),
}


def _derive_paths() -> dict[str, tuple[tuple[str, ...], ...]]:
    """Every numeric leaf of :class:`~jaxnav.models.base.FilterParams` by name, from its fields
    (nested NamedTuples by the :data:`FLAT_GROUPS` rule), plus the :data:`ALIASES`."""
    from jaxnav.models.base import default_params

    p = default_params()
    paths: dict[str, tuple[tuple[str, ...], ...]] = {}
    for f in FilterParams._fields:
        v = getattr(p, f)
        if hasattr(v, "_fields"):
            for g in v._fields:
                paths[g if f in FLAT_GROUPS else f"{f}_{g}"] = ((f, g),)
        else:
            paths[f] = ((f,),)
    for alias, members in ALIASES.items():
        paths[alias] = tuple(path for m in members for path in paths[m])
    return paths


#: name → FilterParams paths (see the module docstring), derived from the fields of FilterParams
PARAM_PATHS: dict[str, tuple[tuple[str, ...], ...]] = _derive_paths()

#: Parameters that :mod:`jaxnav.tune` scales by one multiplier per range column (a vector θ
#: block of the leaf's length) instead of one for the whole leaf; in a sweep ``sigma_r_col=v``
#: sets every column to v, like ``sigma_r``.
PER_COLUMN = frozenset({"sigma_r_col"})

#: Tiny step length [s] of padded steps (see :func:`pad_flight`).
PAD_DT = 1e-9


# ---------------------------------------------------------------------------------------------
# parameters by name


def _check_name(name: str, field: str = "--param") -> None:
    if name not in PARAM_PATHS:
        raise InputError(f"unknown parameter {name!r}; choose from {', '.join(PARAM_PATHS)}", field=field)


def _get_path(params, path):
    v = params
    for p in path:
        v = getattr(v, p)
    return v


def _set_path(params, path, value):
    if len(path) == 1:
        return params._replace(**{path[0]: value})
    sub = getattr(params, path[0])
    return params._replace(**{path[0]: _set_path(sub, path[1:], value)})


def get_param(params: FilterParams, name: str):
    """The value of a named parameter (its first path; an array of the leaf's shape)."""
    _check_name(name)
    return _get_path(params, PARAM_PATHS[name][0])


def set_param(params: FilterParams, name: str, value) -> FilterParams:
    """``params`` with the named parameter set to ``value`` (broadcast to each leaf's shape).

    Works on traced values (inside ``jit``/``vmap``/``grad``)."""
    _check_name(name)
    for path in PARAM_PATHS[name]:
        leaf = _get_path(params, path)
        if leaf is None:  # an option that is off (nlos_prob): setting it turns it on
            params = _set_path(params, path, jnp.asarray(value, jnp.asarray(params.sigma_r).dtype))
            continue
        old = jnp.asarray(leaf)
        new = jnp.broadcast_to(jnp.asarray(value, old.dtype), old.shape)
        params = _set_path(params, path, new)
    return params


def scale_param(params: FilterParams, name: str, factor) -> FilterParams:
    """``params`` with the named parameter multiplied by ``factor`` (keeps per-axis ratios)."""
    _check_name(name)
    for path in PARAM_PATHS[name]:
        leaf = _get_path(params, path)
        if leaf is None:
            raise InputError(
                f"{name} is off (None) in these parameters: give it a base value to scale "
                f"(e.g. jaxnav run --nlos, or RunConfig.{name})",
                field=name,
            )
        old = jnp.asarray(leaf)
        params = _set_path(params, path, old * jnp.asarray(factor, old.dtype))
    return params


def parse_param(spec: str) -> tuple[str, list[float]]:
    """``"tau_b_acc=1,10,100"`` → ``("tau_b_acc", [1.0, 10.0, 100.0])`` (``InputError`` if bad)."""
    if "=" not in spec:
        raise InputError(f"expected NAME=V1,V2,... (e.g. sigma_r=0.05,0.1,0.2), got {spec!r}", field="--param")
    name, vals = spec.split("=", 1)
    name = name.strip()
    _check_name(name)
    try:
        values = [float(v) for v in vals.split(",") if v.strip()]
    except ValueError:
        raise InputError(
            f"values of {name} must be numbers separated by commas, got {vals!r}", field="--param"
        ) from None
    if not values:
        raise InputError(f"no values given for {name}", field="--param")
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise InputError(f"values of {name} must be finite and positive, got {vals!r}", field="--param")
    return name, values


def grid_points(spec: dict[str, Sequence[float]]) -> np.ndarray:
    """Cartesian product of the value lists, shape (G, K) in the order of ``spec``."""
    return np.array(list(itertools.product(*spec.values())), dtype=float).reshape(-1, len(spec))


def random_points(spec: dict[str, Sequence[float]], n: int, seed: int = 0) -> np.ndarray:
    """``n`` log-uniform samples between the smallest and largest value given for each name, (n, K)."""
    rng = np.random.default_rng(seed)
    lo = np.log([min(v) for v in spec.values()])
    hi = np.log([max(v) for v in spec.values()])
    return np.exp(lo + (hi - lo) * rng.random((n, len(spec))))


# ---------------------------------------------------------------------------------------------
# flights: preparation, padding, stacking


class Start(NamedTuple):
    """Initial values of a flight from its calibration: p0, v0 (3,), q0 (4,), bias0 () [m]."""

    p0: jax.Array
    v0: jax.Array
    q0: jax.Array
    bias0: jax.Array


class Prepared(NamedTuple):
    """One flight ready for a method: the flight as the method sees it (denoised and/or shifted
    by the estimated UWB latency), its calibrated base parameters and start, the configuration."""

    name: str
    flight: Flight
    params: FilterParams
    start: Start
    cfg: RunConfig
    model_name: str
    latency_s: float


def method_model(method: str) -> tuple[str, bool]:
    """(model name, denoised IMU?) of a filter method of :mod:`jaxnav.pipeline`."""
    from jaxnav.pipeline import _FILTER_METHODS

    if method not in _FILTER_METHODS or _FILTER_METHODS[method][2]:
        ok = [m for m, v in _FILTER_METHODS.items() if not v[2]]
        raise InputError(f"method {method!r} cannot be swept; choose a filter method from {ok}", field="--method")
    name, den, _ = _FILTER_METHODS[method]
    return name, den


def prepare(
    flight: Flight, method: str = "two_level", cfg: RunConfig | None = None, name: str = "flight", dtype=None
) -> Prepared:
    """Calibrate a flight exactly as :func:`jaxnav.pipeline.run_methods` does for ``method``
    (:func:`jaxnav.pipeline.prepare_flight`: heights on/off, start-up calibration, shock clipping,
    configuration parameters, UWB latency if the preset searches one, height transform), then
    IMU denoising for the denoised methods."""
    from jaxnav.flight import with_dtype
    from jaxnav.pipeline import denoise_flight, prepare_flight

    cfg = preset("sim") if cfg is None else cfg
    model_name, denoised = method_model(method)
    if dtype is not None:
        flight = with_dtype(flight, dtype)
    dtype = flight.accel.dtype
    prep = prepare_flight(flight, cfg)
    flight, cal, params, latency = prep[:4]
    cfg = cfg if prep.config is None else prep.config  # self-calibration may have chosen it
    if denoised:
        flight = denoise_flight(flight)
    start = Start(
        jnp.asarray(cal.p0, dtype),
        jnp.asarray(cal.v0, dtype),
        jnp.asarray(cal.q0, dtype),
        jnp.asarray(cal.bias0, dtype),
    )
    return Prepared(name, flight, params, start, cfg, model_name, float(latency))


def load_flight(
    spec: str, *, kind: str | None = None, seed: int = 0, duration: float = 60.0, trajectory: str = "circle"
) -> tuple[Flight, RunConfig, str]:
    """``"demo"`` (the simulator's flight; preset ``sim``) or a dataset directory (canonical
    layout; preset from ``--kind`` or ``meta.json``).  Returns (flight, configuration, name)."""
    if spec == "demo":
        from jaxnav.sim import SimConfig, simulate

        if duration <= 1.0:
            raise InputError(f"--duration must exceed 1 s (got {duration})", field="--duration")
        flight, _ = simulate(jax.random.PRNGKey(seed), SimConfig(trajectory=trajectory, duration=duration))
        return flight, preset(kind or "sim"), f"sim:{trajectory}:{duration:g}s:seed{seed}"
    from pathlib import Path

    from jaxnav.io.dataset import read_dataset, to_flight

    if not Path(spec).is_dir():
        raise InputError("not a dataset directory; give 'demo' or a folder in the canonical layout", spec)
    ds = read_dataset(spec)
    return to_flight(ds), preset(kind or kind_of(ds.meta)), ds.name


#: Flight leaves that are not indexed by time.
STATIC_LEAVES = ("anchors", "lever_arm")
#: Time-indexed leaves padded by repeating the last sample (the rest get zeros / False).
EDGE_LEAVES = ("accel", "gyro", "truth_pos")


def time_leaves(flight: Flight) -> tuple:
    """Names of the time-indexed leaves present (every field but anchors and lever arm)."""
    return tuple(k for k in flight._fields if k not in STATIC_LEAVES and getattr(flight, k) is not None)


def _filled(
    flight: Flight,
    height: bool = False,
    stationary: bool = False,
    range_sd: bool = False,
    anchor_track: bool = False,
    held: bool = False,
) -> Flight:
    """The flight with its optional leaves present (no truth → zeros, invalid; no lever → 0;
    with ``height``, no height → zeros with the mask False; with ``stationary``, no stationary
    mask → all False; with ``range_sd``, none → zeros, i.e. ``sigma_r`` everywhere; with
    ``anchor_track``, none → the fixed anchors at every step; with ``held``, no held IMU steps →
    zeros, every step measured)."""
    T = flight.t.shape[0]
    dt = flight.accel.dtype
    tp = jnp.zeros((T, 3), dt) if flight.truth_pos is None else jnp.asarray(flight.truth_pos, dt)
    if flight.truth_valid is not None:
        tv = jnp.asarray(flight.truth_valid, bool)
    else:
        tv = jnp.full(T, flight.truth_pos is not None)
    lever = jnp.zeros(3, dt) if flight.lever_arm is None else jnp.asarray(flight.lever_arm, dt)
    lever = jnp.broadcast_to(lever, flight.anchors.shape)  # (M, 3): padded columns get 0
    fl = flight._replace(truth_pos=tp, truth_valid=tv, lever_arm=lever)
    if "height" in fl._fields and (height or fl.height is not None):
        if fl.height is None:
            fl = fl._replace(height=jnp.zeros(T, dt), height_mask=jnp.zeros(T, bool))
        elif fl.height_mask is None:
            fl = fl._replace(height_mask=jnp.ones(T, bool))
    if stationary and fl.stationary is None:
        fl = fl._replace(stationary=jnp.zeros(T, bool))
    if range_sd and fl.range_sd is None:
        fl = fl._replace(range_sd=jnp.zeros(fl.ranges.shape, dt))
    if anchor_track and fl.anchor_track is None:
        fl = fl._replace(anchor_track=jnp.broadcast_to(jnp.asarray(fl.anchors, dt), (T,) + fl.anchors.shape))
    if held and fl.imu_held is None:
        fl = fl._replace(imu_held=jnp.zeros(T, dt))
    if fl.imu_step is None:  # every step an IMU sample; padded steps are not (metrics skip them)
        fl = fl._replace(imu_step=jnp.ones(T, bool))
    return fl


def pad_flight(
    flight: Flight,
    n_steps: int,
    n_cols: int | None = None,
    height: bool = False,
    stationary: bool = False,
    range_sd: bool = False,
    anchor_track: bool = False,
    held: bool = False,
) -> Flight:
    """Pad a flight to ``n_steps`` IMU steps (and ``n_cols`` range columns) with steps that change
    nothing (see the module docstring).  Optional leaves are filled in (truth invalid, lever 0;
    with ``height``, an absent height sensor becomes one that never reads; with ``stationary``, an
    absent stationary mask becomes all False; padded steps are never stationary; with ``range_sd``,
    an absent per-range 1-σ becomes zeros, i.e. ``sigma_r``; with ``anchor_track``, an absent track
    becomes the fixed anchors; padded steps and columns of a track hold zeros, never read; with
    ``held``, absent held-IMU flags become zeros, and padded steps are measured).  Traceable."""
    fl = _filled(flight, height, stationary, range_sd, anchor_track, held)
    T, M = fl.t.shape[0], fl.anchors.shape[0]
    n_cols = M if n_cols is None else n_cols
    if n_steps < T or n_cols < M:
        raise ValueError(f"cannot pad a flight of {T} steps × {M} columns to {n_steps} × {n_cols}")
    n = n_steps - T
    if n:
        t_last = fl.t[-1]
        eps = jnp.finfo(fl.t.dtype).eps
        step = jnp.maximum(jnp.asarray(PAD_DT, fl.t.dtype), 16 * eps * jnp.abs(t_last))
        rep: dict[str, Any] = {"t": jnp.concatenate([fl.t, t_last + step * jnp.arange(1, n + 1, dtype=fl.t.dtype)])}
        for k in time_leaves(fl):
            if k == "t":
                continue
            edge = k in EDGE_LEAVES

            def pad(a, edge=edge):  # plug-in readings are a pytree: padded leaf by leaf, never present
                tail = jnp.repeat(a[-1:], n, axis=0) if edge else jnp.zeros((n,) + a.shape[1:], a.dtype)
                return jnp.concatenate([a, tail])

            rep[k] = jax.tree_util.tree_map(pad, getattr(fl, k))
        fl = fl._replace(**rep)
    if n_cols > M:
        k = n_cols - M
        cols = lambda a: jnp.concatenate([a, jnp.zeros(a.shape[:-1] + (k,), a.dtype)], axis=-1)  # noqa: E731
        rows = lambda a: jnp.concatenate([a, jnp.zeros((k,) + a.shape[1:], a.dtype)])  # noqa: E731
        fl = fl._replace(
            ranges=cols(fl.ranges),
            range_mask=cols(fl.range_mask),
            anchors=rows(fl.anchors),
            lever_arm=rows(fl.lever_arm),
        )
        if fl.range_sd is not None:
            fl = fl._replace(range_sd=cols(fl.range_sd))
        if fl.anchor_track is not None:
            a = fl.anchor_track
            fl = fl._replace(anchor_track=jnp.concatenate([a, jnp.zeros(a.shape[:1] + (k, 3), a.dtype)], axis=1))
    return fl


def _pad_params(params: FilterParams, n_cols: int, fill: float) -> FilterParams:
    s = jnp.atleast_1d(jnp.asarray(params.sigma_r))
    if s.shape[0] == 1:
        return params
    if s.shape[0] < n_cols:
        s = jnp.concatenate([s, jnp.full(n_cols - s.shape[0], fill, s.dtype)])
    return params._replace(sigma_r=s)


def stack(trees):
    """Stack equal-structure pytrees along a new leading axis."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)


class Batch(NamedTuple):
    """Several prepared flights padded to one shape and stacked (leading axis F)."""

    names: tuple
    model: Model
    base_dim: int
    bias: str
    flights: Flight
    params: FilterParams
    starts: Start
    n_steps: tuple
    cfg: RunConfig


def make_batch(prepared: Sequence[Prepared]) -> Batch:
    """Pad and stack prepared flights; they must share one configuration kind and model."""
    from jaxnav.pipeline import build_model

    if not prepared:
        raise InputError("no flight given")
    kinds = {p.cfg.kind for p in prepared}
    models = {p.model_name for p in prepared}
    if len(kinds) > 1 or len(models) > 1:
        raise InputError(f"flights of one sweep must share one sensor kind and model; got kinds {sorted(kinds)}")
    cfg = prepared[0].cfg
    T = max(p.flight.t.shape[0] for p in prepared)
    M = max(p.flight.anchors.shape[0] for p in prepared)
    model = build_model(prepared[0].model_name, cfg, M)
    height = any(getattr(p.flight, "height", None) is not None for p in prepared)
    still = any(getattr(p.flight, "stationary", None) is not None for p in prepared)
    rsd = any(getattr(p.flight, "range_sd", None) is not None for p in prepared)
    trk = any(getattr(p.flight, "anchor_track", None) is not None for p in prepared)
    held = any(getattr(p.flight, "imu_held", None) is not None for p in prepared)
    kinds_read = {tuple(sorted(p.flight.readings or {})) for p in prepared}
    if len(kinds_read) > 1:
        raise InputError(
            f"flights of one sweep must carry the same plug-in readings (Flight.readings); got {sorted(kinds_read)}"
        )
    flights = stack([pad_flight(p.flight, T, M, height, still, rsd, trk, held) for p in prepared])
    params = stack([_pad_params(p.params, M, cfg.sigma_r) for p in prepared])
    starts = stack([p.start for p in prepared])
    return Batch(
        tuple(p.name for p in prepared),
        model,
        MODELS[prepared[0].model_name].dim,
        cfg.bias,
        flights,
        params,
        starts,
        tuple(p.flight.t.shape[0] for p in prepared),
        cfg,
    )


# ---------------------------------------------------------------------------------------------
# one run → metrics


def initial(model: Model, base_dim: int, bias: str, params: FilterParams, start: Start):
    """x0, P0 from the parameters (``init``) and a flight's start (traceable)."""
    x0, P0 = model.init(params, start.p0, start.v0, start.q0)
    if bias in ("shared", "common"):
        x0 = x0.at[base_dim].set(start.bias0)
    elif bias == "per_anchor":
        x0 = x0.at[base_dim:].set(start.bias0)
    return x0, P0


def safe_norm(d):
    """Euclidean norm over the last axis with a finite gradient at 0."""
    d2 = jnp.sum(d * d, axis=-1)
    ok = d2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, d2, 1.0)), 0.0)


def step_stats(est: kf.Estimates, flight: Flight, cap: float = 16.0, params: FilterParams | None = None) -> dict:
    """Per-step terms of the objectives: position error × truth-valid, truth-valid count, innovation
    NLL terms summed over the ranges present, range count.  (T,) each.

    The NLL terms are the capped Gaussian ``½(log 2πS + min(NIS, cap))``, or, where ``params``
    has the LOS / NLOS mixture on (``nlos_prob`` not None), the mixture's own
    ``−log[(1 − π) N(y; 0, S) + π N(y; μ, S + s²)]`` (uncapped: its NLOS component is what bounds
    an outlier's cost), so that a sweep or a tuning run of a mixture filter scores the likelihood
    that filter assumes (:func:`jaxnav.calibrate.mixture_nll`)."""
    valid, truth = flight.truth_valid, flight.truth_pos
    assert valid is not None and truth is not None, "step_stats needs a padded flight (truth_valid and truth_pos set)"
    if flight.imu_step is not None:  # errors at the IMU steps (jaxnav.flight.eval_steps)
        valid = valid & flight.imu_step
    err = jnp.where(valid, safe_norm(est.position - truth.astype(est.position.dtype)), 0.0)
    m = flight.range_mask
    S = jnp.where(m, est.innovation_var, 1.0)
    if params is not None and params.nlos_prob is not None:
        nll = -jnp.sum(
            mixture_loglik(est.innovation, est.innovation_var, m, params.nlos_prob, params.nlos_mean, params.nlos_sd),
            axis=-1,
        )
    else:
        nll = 0.5 * jnp.sum(jnp.where(m, jnp.log(2 * jnp.pi * S) + jnp.minimum(est.nis, cap), 0.0), axis=-1)
    return dict(
        err=err,
        n_truth=valid.astype(err.dtype),
        nll=nll,
        n_ranges=jnp.sum(m, -1).astype(err.dtype),
        healthy=est.healthy,
    )


def reduce_stats(s: dict) -> dict:
    """Totals → ``mean_error_m`` (NaN without truth), ``nll`` per range, counts, ``healthy``."""
    n_t = jnp.sum(s["n_truth"])
    n_r = jnp.sum(s["n_ranges"])
    return dict(
        mean_error_m=jnp.where(n_t > 0, jnp.sum(s["err"]) / jnp.maximum(n_t, 1), jnp.nan),
        nll=jnp.sum(s["nll"]) / jnp.maximum(n_r, 1),
        n_truth=n_t,
        n_ranges=n_r,
        healthy=jnp.all(s["healthy"]),
    )


class _StepTruth(NamedTuple):
    """The fields of a flight that :func:`step_stats` reads, one row per step."""

    truth_valid: Array
    truth_pos: Array
    imu_step: Array | None
    range_mask: Array


@dataclasses.dataclass(frozen=True)
class _AddStats:
    """One step's :func:`step_stats` added to the totals ``acc`` (``fn`` of a
    :class:`~jaxnav.filter.Fold`; a frozen dataclass, so equal caps compile once)."""

    cap: float

    def __call__(self, params, acc: dict, est: kf.Estimates, row: _StepTruth) -> dict:
        s = step_stats(est, row, self.cap, params)  # type: ignore[arg-type]
        return {k: (acc[k] & s[k]) if k == "healthy" else acc[k] + s[k] for k in acc}


def stats_fold(flight: Flight, dtype, cap: float = 16.0) -> kf.Fold:
    """The :class:`~jaxnav.filter.Fold` that sums :func:`step_stats` over a run step by step: the
    totals of :func:`reduce_stats`'s input without storing the (T, ...) estimates.  ``flight``
    padded (:func:`pad_flight`)."""
    assert flight.truth_valid is not None and flight.truth_pos is not None, "stats_fold needs a padded flight"
    z = jnp.zeros((), dtype)
    init = dict(err=z, n_truth=z, nll=z, n_ranges=z, healthy=jnp.asarray(True))
    rows = _StepTruth(flight.truth_valid, flight.truth_pos, flight.imu_step, flight.range_mask)
    return kf.Fold(_AddStats(float(cap)), init, rows)


def run_metrics(model, base_dim, bias, names, values, params, flight, start, cap=16.0) -> dict:
    """Set the named parameters to ``values`` (K,), run the engine, reduce to metrics.

    The run folds the per-step terms into totals as it goes (:func:`stats_fold`): a sweep's memory
    does not grow with the flight's length."""
    for i, name in enumerate(names):
        params = set_param(params, name, values[i])
    x0, P0 = initial(model, base_dim, bias, params, start)
    # vmapped: batched dots; P0 from model.init is in reduced form (one step body compiled)
    tot = kf.run(
        model, params, flight, x0, P0, products="dots", p0_reduced=True, fold=stats_fold(flight, x0.dtype, cap)
    )
    return reduce_stats(tot)


@partial(jax.jit, static_argnames=("model", "base_dim", "bias", "names", "cap", "inner"))
def _batch_metrics(model, base_dim, bias, names, values, params, flights, starts, cap=16.0, inner=None):
    """values (C, K) × flights (F, ...) → metrics (C, F).

    With one flight the flight axis is dropped inside (not vmapped): the masks then stay unbatched
    under the vmap over points, so the engine's skip of range-free steps stays a real branch.
    ``inner`` (static, dividing C): run the points as a ``lax.map`` over C/inner vmapped chunks, so
    that one chunk's covariances stay in cache (equal to rounding: compiled per chunk shape)."""
    C = values.shape[0]
    if inner is not None and C > inner and C % inner == 0:
        chunks = values.reshape((C // inner, inner) + values.shape[1:])
        out = jax.lax.map(
            lambda v: _batch_metrics(model, base_dim, bias, names, v, params, flights, starts, cap), chunks
        )
        return jax.tree_util.tree_map(lambda a: a.reshape((C,) + a.shape[2:]), out)
    if flights.t.shape[0] == 1:
        one = lambda t: jax.tree_util.tree_map(lambda a: a[0], t)  # noqa: E731
        p1, f1, s1 = one(params), one(flights), one(starts)
        out = jax.vmap(lambda v: run_metrics(model, base_dim, bias, names, v, p1, f1, s1, cap))(values)
        return jax.tree_util.tree_map(lambda a: a[:, None], out)
    per_flight = jax.vmap(
        lambda v, p, f, s: run_metrics(model, base_dim, bias, names, v, p, f, s, cap), in_axes=(None, 0, 0, 0)
    )
    return jax.vmap(per_flight, in_axes=(0, None, None, None))(values, params, flights, starts)


# ---------------------------------------------------------------------------------------------
# sharding


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"batch"`` over ``devices`` (default: every device of every process)."""
    devs = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devs), ("batch",))


def put(x, sharding: NamedSharding):
    """Place a host array (the same on every process) with ``sharding``; multi-process safe."""
    x = np.asarray(x)
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def fetch(x) -> np.ndarray:
    """A (possibly sharded, possibly multi-host) array as one host NumPy array."""
    if jax.process_count() > 1 and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


# ---------------------------------------------------------------------------------------------
# the sweep


class SweepResult(NamedTuple):
    """names (K,); values (G, K); metrics: dict of (G, F) arrays (mean_error_m, nll, n_truth,
    n_ranges, healthy); flights (F,) names; n_steps per flight; grid: True for a Cartesian grid
    (``spec`` then holds the value lists), False for random samples; seconds of wall time."""

    names: tuple
    values: np.ndarray
    metrics: dict
    flights: tuple
    n_steps: tuple
    grid: bool
    spec: dict
    seconds: float
    n_devices: int
    chunk: int


def sweep(
    batch: Batch,
    names: Sequence[str],
    values: np.ndarray,
    chunk: int = 64,
    shard: bool = True,
    progress: bool = True,
    cap: float = 16.0,
    devices=None,
    spec: dict | None = None,
    grid: bool = True,
) -> SweepResult:
    """Run the batch's flights at every parameter point ``values`` (G, K) of ``names``.

    ``chunk`` points run per device call (rounded up to a multiple of the device count);
    ``shard=False`` runs on the default device only, unsharded.  A tqdm bar on stderr counts
    points when ``progress``.
    """
    import time

    names = tuple(names)
    for n in names:
        _check_name(n)
    values = np.asarray(values, float).reshape(-1, len(names))
    G = values.shape[0]
    dtype = batch.flights.accel.dtype
    n_dev = len(jax.devices() if devices is None else devices) if shard else 1
    C = max(1, min(int(chunk), G))
    C = int(math.ceil(C / n_dev) * n_dev)
    if shard:
        mesh = batch_mesh(devices)
        vsh, rep = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())
        flights = jax.tree_util.tree_map(lambda a: put(a, rep), batch.flights)
        params = jax.tree_util.tree_map(lambda a: put(a, rep), batch.params)
        starts = jax.tree_util.tree_map(lambda a: put(a, rep), batch.starts)
    else:
        flights, params, starts = batch.flights, batch.params, batch.starts
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=G, desc="sweep", unit="pt", file=sys.stderr, leave=False)
    outs = []
    t0 = time.perf_counter()
    for i in range(0, G, C):
        v = values[i : i + C]
        k = v.shape[0]
        if k < C:
            v = np.concatenate([v, np.repeat(v[-1:], C - k, axis=0)])
        v = v.astype(dtype)
        vd = put(v, vsh) if shard else jnp.asarray(v)
        out = _batch_metrics(batch.model, batch.base_dim, batch.bias, names, vd, params, flights, starts, cap)
        outs.append({key: fetch(a)[:k] for key, a in out.items()})
        if bar is not None:
            bar.update(k)
    if bar is not None:
        bar.close()
    metrics = {key: np.concatenate([o[key] for o in outs]) for key in outs[0]}
    return SweepResult(
        names, values, metrics, batch.names, batch.n_steps, grid, dict(spec or {}), time.perf_counter() - t0, n_dev, C
    )


# ---------------------------------------------------------------------------------------------
# output


def _f(x):
    x = float(x)
    return None if not math.isfinite(x) else x


def rows(res: SweepResult) -> list[dict]:
    """One dict per parameter point: the values, ``mean_error_m`` (mean over flights of each
    flight's mean 3-D error, NaN-free flights only), ``nll`` per range (mean over flights),
    ``healthy`` (all flights), and per-flight lists."""
    out = []
    err, nll, ok = res.metrics["mean_error_m"], res.metrics["nll"], res.metrics["healthy"]
    for g in range(res.values.shape[0]):
        e = err[g]
        r: dict[str, Any] = {n: float(res.values[g, k]) for k, n in enumerate(res.names)}
        r["mean_error_m"] = _f(np.nanmean(e)) if np.isfinite(e).any() else None
        r["nll"] = _f(np.mean(nll[g]))
        r["healthy"] = bool(np.all(ok[g]))
        r["per_flight_error_m"] = [_f(x) for x in e]
        r["per_flight_nll"] = [_f(x) for x in nll[g]]
        out.append(r)
    return out


def best(res: SweepResult, by: str | None = None) -> dict:
    """The row of least ``mean_error_m`` (or ``nll`` when there is no truth, or ``by``)."""
    rs = rows(res)
    if by is None:
        by = "mean_error_m" if any(r["mean_error_m"] is not None for r in rs) else "nll"
    cand = [r for r in rs if r[by] is not None and r["healthy"]] or [r for r in rs if r[by] is not None]
    return min(cand, key=lambda r: r[by]) if cand else rs[0]


def to_json(res: SweepResult) -> dict:
    """The one JSON object of ``jaxnav sweep --json``."""
    rs = rows(res)
    by = "mean_error_m" if any(r["mean_error_m"] is not None for r in rs) else "nll"
    return {
        "params": list(res.names),
        "mode": "grid" if res.grid else "samples",
        "flights": list(res.flights),
        "n_steps": list(res.n_steps),
        "n_points": len(rs),
        "objective": by,
        "best": best(res, by),
        "rows": rs,
        "seconds": res.seconds,
        "devices": res.n_devices,
        "chunk": res.chunk,
    }


def write_csv(res: SweepResult, path) -> None:
    """CSV: one line per point — the values, mean_error_m, nll, healthy, then per-flight errors."""
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(res.names) + ["mean_error_m", "nll", "healthy"] + [f"error_m[{n}]" for n in res.flights])
        for r in rows(res):
            w.writerow(
                [r[n] for n in res.names] + [r["mean_error_m"], r["nll"], int(r["healthy"])] + r["per_flight_error_m"]
            )


def table(res: SweepResult, limit: int = 40) -> str:
    """Plain-text table (sorted by the objective; at most ``limit`` lines)."""
    rs = rows(res)
    by = "mean_error_m" if any(r["mean_error_m"] is not None for r in rs) else "nll"
    rs = sorted(rs, key=lambda r: (r[by] is None, r[by] if r[by] is not None else 0.0))
    head = "".join(f"{n:>14}" for n in res.names) + f"{'mean err m':>12}{'nll':>10}  ok"
    lines = [head, "-" * len(head)]
    for r in rs[:limit]:
        e = "nan" if r["mean_error_m"] is None else f"{r['mean_error_m']:.4f}"
        nl = "nan" if r["nll"] is None else f"{r['nll']:.4f}"
        lines.append("".join(f"{r[n]:>14.4g}" for n in res.names) + f"{e:>12}{nl:>10}  {'y' if r['healthy'] else 'N'}")
    if len(rs) > limit:
        lines.append(f"... {len(rs) - limit} more points")
    return "\n".join(lines)


def plot(res: SweepResult, path, title: str = ""):
    """Heat map of the objective over the first two swept parameters (grid: the best value over
    any further parameters; samples: a log-log scatter); one parameter: a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = rows(res)
    by = "mean_error_m" if any(r["mean_error_m"] is not None for r in rs) else "nll"
    z = np.array([np.nan if r[by] is None else r[by] for r in rs])
    label = "mean position error [m]" if by == "mean_error_m" else "innovation NLL per range"
    fig, ax = plt.subplots(figsize=(6, 4.8))
    names = res.names
    if len(names) == 1:
        order = np.argsort(res.values[:, 0])
        ax.semilogx(res.values[order, 0], z[order], "o-")
        ax.set_xlabel(names[0])
        ax.set_ylabel(label)
    elif res.grid and res.spec:
        a = sorted(set(res.values[:, 0]))
        b = sorted(set(res.values[:, 1]))
        Z = np.full((len(b), len(a)), np.nan)
        for (va, vb), zz in zip(res.values[:, :2], z):
            i, j = b.index(vb), a.index(va)
            if np.isfinite(zz) and not (zz >= Z[i, j]):
                Z[i, j] = zz
        im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(a)), [f"{v:.3g}" for v in a])
        ax.set_yticks(range(len(b)), [f"{v:.3g}" for v in b])
        mid = np.nanmean([np.nanmin(Z), np.nanmax(Z)]) if np.isfinite(Z).any() else 0.0
        for i in range(len(b)):
            for j in range(len(a)):
                if np.isfinite(Z[i, j]):
                    ax.text(
                        j,
                        i,
                        f"{Z[i, j]:.3g}",
                        ha="center",
                        va="center",
                        fontsize=8,
                        color="k" if Z[i, j] > mid else "w",
                    )
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        fig.colorbar(im, ax=ax, label=label + (" (best over other params)" if len(names) > 2 else ""))
    else:
        sc = ax.scatter(res.values[:, 0], res.values[:, 1], c=z, cmap="viridis", s=25)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        fig.colorbar(sc, ax=ax, label=label)
    bst = best(res, by)
    ax.set_title((title + "\n" if title else "") + "best: " + ", ".join(f"{n}={bst[n]:.3g}" for n in names), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
