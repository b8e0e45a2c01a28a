"""Gradient tuning of filter parameters: optax Adam on log-parametrised noise scales.

Parameters and objective
------------------------
The tuned vector θ holds one log-multiplier per named parameter (the names of
:data:`jaxnav.sweep.PARAM_PATHS`): the parameter is ``base · exp(θ)``, so every value stays
positive, per-axis ratios of the base are kept (a Q *scale* per sensor and noise kind), and a step
in θ is a relative change.  Typical choices: ``sigma_w_acc``, ``sigma_w_gyr`` (Q, white noise),
``sigma_b_acc``, ``sigma_b_gyr`` (Q, bias drive), ``sigma_r`` (R), ``tau_b_acc``, ``tau_b_gyr``
(bias correlation time).

Objectives:

* ``nll`` — the innovation negative log-likelihood per range, ``Σ ½(log 2πS + min(NIS, cap))/N``
  (the prediction-error decomposition of the likelihood; no truth needed; the cap makes outliers
  weigh the same under every hypothesis — as in :func:`jaxnav.calibrate.innovation_nll`); with the
  LOS / NLOS mixture update on (``nlos_prob`` set), the mixture's own uncapped likelihood
  (:func:`jaxnav.sweep.step_stats`);
* ``truth`` — the mean 3-D position error against truth [m] over the truth-valid steps.

Memory: √T rematerialisation
----------------------------
Reverse-mode through a T-step scan stores every step's residuals (≈ 76 KB per step for the
26-state model: 915 MB for 12 000 steps).  :func:`blocked_stats` instead cuts the flight into
``B ≈ √T`` blocks of ``L ≈ √T`` steps and runs an outer ``lax.scan`` over the blocks whose body —
one call of the engine :func:`jaxnav.filter.run` on the block, started from the carried
``(x, P, since)`` — is wrapped in ``jax.checkpoint``.  The backward pass stores only the B block carries
and recomputes one block at a time, so memory grows like ``B·n² + L·(residuals per step)``
∝ √T, for ≈ one extra forward pass of compute.

Forward or reverse mode
-----------------------
The gradient of a scalar objective costs about the same in reverse mode whatever the number P of
entries of θ: on the 120 s, 100 Hz benchmark flight ``value_and_grad`` took 4.5× the objective
alone for P = 1, 3 and 6.  Forward mode (one ``jax.jvp`` per entry of θ, vmapped over the basis
so that the primal run is shared) costs about 1 + 1.4·P times the objective — 2.6× for P = 1,
3.9× for P = 2, 5.4× for P = 3 — keeps no residuals for a reverse pass (its memory is that of
the objective's own blocks, no rematerialisation) and compiled in 3.5–4.8 s against 10–14 s.
``grad="auto"``, the default, takes forward mode for θ of at most :data:`FORWARD_MODE_MAX`
entries and reverse mode above.  Both give the same gradient to rounding
(``tests/test_batch.py``).

How the carry crosses a block boundary: each block is one call of :func:`jaxnav.filter.run`
with ``return_carry=True``, started from the previous block's final carry — the prior
``(x_pred, P_pred)`` at the block's end and the re-acquisition clock ``since`` of
``params.recover_after`` (``since0``) — and given the next block's first time (``t_next``) so that
its last prediction spans the true step.  The chain therefore equals the single ``run`` to
rounding (``tests/test_fast_paths.py``).  The flight is padded to ``B·L + 1`` steps with
:func:`jaxnav.sweep.pad_flight` (the padded steps measure nothing and count in no metric).
"""

from __future__ import annotations

import math
import time
from functools import partial
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import filter as kf
from jaxnav.errors import InputError
from jaxnav.flight import Flight
from jaxnav.models.base import FilterParams, Model
from jaxnav.sweep import (
    PER_COLUMN,
    Batch,
    Prepared,
    _check_name,
    get_param,
    initial,
    make_batch,
    pad_flight,
    reduce_stats,
    scale_param,
    set_param,
    step_stats,
    time_leaves,
)

OBJECTIVES = ("nll", "truth")
GRAD_MODES = ("auto", "forward", "reverse")
#: largest θ (entries) for which ``grad="auto"`` takes forward mode: forward mode's cost grows by
#: about 1.4 objective evaluations per entry, reverse mode's is about 4.5 evaluations for any size
FORWARD_MODE_MAX = 2
#: default tuned parameters: Q white-noise scales per sensor and R
DEFAULT_PARAMS = ("sigma_w_acc", "sigma_w_gyr", "sigma_r")


def block_length(T: int) -> int:
    """≈ √T steps per checkpointed block."""
    return max(1, int(math.ceil(math.sqrt(T))))


def _blocks(flight: Flight, L: int) -> tuple[Flight, jnp.ndarray, int]:
    """(B, L)-shaped blocks of the time-indexed leaves (block b holds steps b·L … b·L+L−1) and the
    (B,) times of the step after each block (``t_next`` of :func:`jaxnav.filter.run`)."""
    T = flight.t.shape[0]
    B = int(math.ceil(T / L))
    fl = pad_flight(flight, B * L + 1)
    idx = np.arange(B)[:, None] * L + np.arange(L)[None, :]
    blk = {k: getattr(fl, k)[idx] for k in time_leaves(fl)}
    return fl._replace(**blk), fl.t[(np.arange(B) + 1) * L], B


def blocked_stats(
    model: Model,
    params: FilterParams,
    flight: Flight,
    x0,
    P0,
    block: int | None = None,
    cap: float = 16.0,
    checkpoint: bool = True,
    p0_reduced: bool | None = None,
) -> dict:
    """Totals of :func:`jaxnav.sweep.step_stats` over the flight, computed block by block with
    ``jax.checkpoint`` (see the module docstring).  ``block`` steps per block (default ≈ √T);
    ``block=0`` is the plain single run (no blocks); ``checkpoint=False`` keeps the blocks but
    stores every step for reverse mode (for comparisons).  ``flight`` must have its optional leaves
    filled (:func:`jaxnav.sweep.pad_flight` does it).  ``p0_reduced`` as in
    :func:`jaxnav.filter.run` (a P0 from ``model.init`` may pass True: each block then compiles one
    step body, not two; the blocks after the first start from a carry, in reduced form)."""
    T = flight.t.shape[0]
    if block == 0:  # the plain single run (reverse mode then stores every step)
        est = kf.run(model, params, flight, x0, P0, p0_reduced=p0_reduced)
        s = step_stats(est, flight, cap, params)
        return {k: (jnp.all(v) if k == "healthy" else jnp.sum(v)) for k, v in s.items()}
    L = block_length(T) if block is None else min(int(block), T)
    blocks, t_next, B = _blocks(flight, L)

    def body(carry, blk):
        x, P, since = carry
        tn = blk.pop("t_next")
        f = blocks._replace(**blk)
        est, carry = kf.run(model, params, f, x, P, since0=since, t_next=tn, return_carry=True, p0_reduced=p0_reduced)
        s = step_stats(est, f, cap, params)
        tot = {k: (jnp.all(v) if k == "healthy" else jnp.sum(v)) for k, v in s.items()}
        return carry, tot

    if checkpoint:
        body = jax.checkpoint(body, prevent_cse=False)
    xs = {k: getattr(blocks, k) for k in time_leaves(blocks)}
    xs["t_next"] = t_next
    _, tot = jax.lax.scan(body, (x0, P0, jnp.zeros((), x0.dtype)), xs)
    return {k: (jnp.all(v) if k == "healthy" else jnp.sum(v)) for k, v in tot.items()}


def theta_sizes(params: FilterParams, names: Sequence[str]) -> tuple[int, ...]:
    """Length of each name's block of θ: 1, or the number of range columns for the per-column
    names of :data:`jaxnav.sweep.PER_COLUMN` (``sigma_r_col``: one multiplier per anchor/tag column)."""
    out = []
    for n in names:
        if n in PER_COLUMN:
            v = jnp.asarray(get_param(params, n))
            out.append(int(v.shape[-1]) if v.ndim else 1)
        else:
            out.append(1)
    return tuple(out)


def split_theta(names: Sequence[str], sizes: Sequence[int], theta) -> dict:
    """θ cut into its per-name blocks: name → float (size 1) or list of floats."""
    th = np.asarray(theta, float).reshape(-1)
    out, i = {}, 0
    for n, k in zip(names, sizes):
        out[n] = float(th[i]) if k == 1 and n not in PER_COLUMN else th[i : i + k].tolist()
        i += k
    return out


#: Probabilities, tuned on the logit scale: ``value = σ(logit(base) + θ)`` stays in (0, 1).
LOGIT = frozenset({"nlos_prob"})


def apply_theta(params: FilterParams, names: Sequence[str], theta) -> FilterParams:
    """``params`` with each named parameter multiplied by ``exp(θ_block)``: one θ entry per name,
    or one per range column for the names of :data:`jaxnav.sweep.PER_COLUMN`; the probabilities
    of :data:`LOGIT` are moved by θ on the logit scale instead (``σ(logit(base) + θ)``)."""
    i = 0
    for n, k in zip(names, theta_sizes(params, names)):
        if n in LOGIT:
            b = jnp.asarray(get_param(params, n))
            params = set_param(params, n, jax.nn.sigmoid(jnp.log(b) - jnp.log1p(-b) + theta[i]))
        else:
            f = jnp.exp(theta[i]) if k == 1 and n not in PER_COLUMN else jnp.exp(theta[i : i + k])
            params = scale_param(params, n, f)
        i += k
    return params


def objective_value(stats: dict, objective: str):
    """Scalar objective from totals: per-range NLL or mean position error [m]."""
    r = reduce_stats(stats)
    return r["nll"] if objective == "nll" else r["mean_error_m"]


@partial(jax.jit, static_argnames=("model", "base_dim", "bias", "names", "objective", "block", "cap", "checkpoint"))
def objective(
    theta, model, base_dim, bias, names, objective, params, flights, starts, block=None, cap=16.0, checkpoint=True
):
    """Objective at θ averaged over the batch's flights (a Python loop inside jit: F is small)."""
    F = flights.t.shape[0]
    vals = []
    for f in range(F):
        fl = jax.tree_util.tree_map(lambda a: a[f], flights)
        p = apply_theta(jax.tree_util.tree_map(lambda a: a[f], params), names, theta)
        st = jax.tree_util.tree_map(lambda a: a[f], starts)
        x0, P0 = initial(model, base_dim, bias, p, st)  # P0 from model.init: in reduced form
        stats = blocked_stats(model, p, fl, x0, P0, block, cap, checkpoint, p0_reduced=True)
        vals.append(objective_value(stats, objective))
    return sum(vals) / F


def _batch_args(batch: Batch):
    return dict(model=batch.model, base_dim=batch.base_dim, bias=batch.bias)


def grad_mode(n_theta: int, grad: str = "auto") -> str:
    """The differentiation mode for a θ of ``n_theta`` entries: ``"forward"`` or ``"reverse"``
    (``grad="auto"``: forward up to :data:`FORWARD_MODE_MAX` entries; see the module docstring)."""
    if grad not in GRAD_MODES:
        raise InputError(f"unknown gradient mode {grad!r}; choose from {list(GRAD_MODES)}", field="--grad")
    if grad == "auto":
        return "forward" if n_theta <= FORWARD_MODE_MAX else "reverse"
    return grad


def value_and_grad_fwd(fun):
    """``jax.value_and_grad`` of a scalar ``fun(θ, *args)`` by forward mode.

    One ``jax.jvp`` per entry of θ, vmapped over the unit basis: the primal computation does not
    depend on the tangent, so vmap leaves it unbatched and it runs once.  Same signature and
    result as ``jax.value_and_grad(fun)`` for a 1-D θ.
    """

    def vg(theta, *args):
        basis = jnp.eye(theta.size, dtype=theta.dtype)
        val, g = jax.vmap(lambda v: jax.jvp(lambda t: fun(t, *args), (theta,), (v,)), out_axes=(None, 0))(basis)
        return val, g

    return vg


def make_objective(
    batch: Batch,
    names: Sequence[str],
    objective_kind: str = "nll",
    block: int | None = None,
    cap: float = 16.0,
    checkpoint: bool = True,
    grad: str = "auto",
):
    """``f(θ)`` and ``f_and_grad(θ) = (f(θ), ∇f(θ))`` for a batch (both jitted).

    ``grad``: ``"reverse"`` (``jax.value_and_grad`` through the √T-checkpointed blocks),
    ``"forward"`` (:func:`value_and_grad_fwd`; no checkpointing needed) or ``"auto"``
    (:func:`grad_mode` by the size of θ).
    """
    names = tuple(names)
    if objective_kind not in OBJECTIVES:
        raise InputError(f"unknown objective {objective_kind!r}; choose from {list(OBJECTIVES)}", field="--objective")
    p0 = jax.tree_util.tree_map(lambda a: a[0], batch.params)
    mode = grad_mode(sum(theta_sizes(p0, names)), grad)
    kw = dict(_batch_args(batch), names=names, objective=objective_kind, block=block, cap=cap, checkpoint=checkpoint)
    data = (batch.params, batch.flights, batch.starts)

    def f(theta):
        return objective(
            jnp.asarray(theta, batch.flights.accel.dtype), params=data[0], flights=data[1], starts=data[2], **kw
        )

    if mode == "reverse":
        vg = jax.jit(jax.value_and_grad(lambda th, p, fl, st: objective(th, params=p, flights=fl, starts=st, **kw)))
    else:  # forward mode stores no residuals: the blocks' checkpoints would only cost compile time
        kw_f = dict(kw, checkpoint=False)
        vg = jax.jit(value_and_grad_fwd(lambda th, p, fl, st: objective(th, params=p, flights=fl, starts=st, **kw_f)))

    def f_and_grad(theta):
        return vg(jnp.asarray(theta, batch.flights.accel.dtype), *data)

    return f, f_and_grad


class TuneResult(NamedTuple):
    """names; start and final values (per name: the leaf as a list); θ (log-multipliers from the
    start, the names' blocks concatenated: one entry per name, one per range column for
    ``sigma_r_col``; :func:`split_theta`); objective history (steps+1 values, the last at the final
    θ); seconds; the gradient's mode (``"forward"`` or ``"reverse"``, :func:`grad_mode`)."""

    names: tuple
    objective: str
    start: dict
    final: dict
    theta: np.ndarray
    history: list
    grad_norm: list
    seconds: float
    grad: str


def _values(params: FilterParams, names) -> dict:
    return {n: np.asarray(get_param(params, n)).tolist() for n in names}


def tune(
    batch: Batch,
    names: Sequence[str] = DEFAULT_PARAMS,
    objective_kind: str = "nll",
    steps: int = 50,
    lr: float = 0.3,
    block: int | None = None,
    cap: float = 16.0,
    progress: bool = False,
    decay: bool = True,
    b1: float = 0.5,
    grad: str = "auto",
) -> TuneResult:
    """Adam (optax) on θ = log-multipliers of ``names`` from the batch's base parameters.

    ``lr`` is the step size on the log-multipliers (0.3 ≈ 35 % per step at first); with ``decay``
    it follows a cosine schedule down to 5 % of ``lr`` at the last step.  ``b1 = 0.5`` (less
    momentum than Adam's 0.9) and the decay damp the overshoot on the sharply identified σ_r:
    with them ~15–20 steps converge from a 10× wrong start (with b1 = 0.9 and a constant step,
    σ_r still oscillates by ±30 % after 30 steps).  ``grad``: the gradient's mode
    (:func:`make_objective`; ``"auto"`` takes forward mode for up to :data:`FORWARD_MODE_MAX`
    entries of θ)."""
    import optax

    names = tuple(names)
    for n in names:
        _check_name(n, "--params")
    if steps < 0:
        raise InputError(f"--steps must be >= 0 (got {steps})", field="--steps")
    if objective_kind == "truth" and not bool(np.any(np.asarray(batch.flights.truth_valid))):
        raise InputError("objective 'truth' needs a flight with truth; use --objective nll", field="--objective")
    p0 = jax.tree_util.tree_map(lambda a: a[0], batch.params)
    for n in names:
        if n in LOGIT:
            b = get_param(p0, n)
            if b is None or not bool(np.all((np.asarray(b) > 0) & (np.asarray(b) < 1))):
                raise InputError(
                    f"{n} is tuned on the logit scale and needs a start strictly between 0 and 1 "
                    f"(got {None if b is None else np.asarray(b).tolist()}); start it with "
                    f"jaxnav tune --start {n}=0.2 (or RunConfig.{n})",
                    field="--params",
                )
    theta = jnp.zeros(sum(theta_sizes(p0, names)), batch.flights.accel.dtype)
    mode = grad_mode(int(theta.size), grad)
    _, f_and_grad = make_objective(batch, names, objective_kind, block, cap, grad=mode)
    sched = optax.cosine_decay_schedule(lr, max(int(steps), 1), alpha=0.05) if decay else lr
    opt = optax.adam(sched, b1=b1)
    state = opt.init(theta)
    hist, gn = [], []
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=steps, desc="tune", unit="step", file=sys.stderr, leave=False)
    t0 = time.perf_counter()
    for _ in range(steps):
        v, g = f_and_grad(theta)
        if not (np.isfinite(float(v)) and np.all(np.isfinite(np.asarray(g)))):
            break
        hist.append(float(v))
        gn.append(float(jnp.linalg.norm(g)))
        upd, state = opt.update(g, state, theta)
        theta = optax.apply_updates(theta, upd)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{objective_kind}={float(v):.4f}")
    v, _ = f_and_grad(theta)
    hist.append(float(v))
    if bar is not None:
        bar.close()
    return TuneResult(
        names,
        objective_kind,
        _values(p0, names),
        _values(apply_theta(p0, names, theta), names),
        np.asarray(theta),
        hist,
        gn,
        time.perf_counter() - t0,
        mode,
    )


def tuned_params(params: FilterParams, res: TuneResult) -> FilterParams:
    """Apply a tuning result's multipliers to (another flight's) parameters."""
    return apply_theta(params, res.names, jnp.asarray(res.theta))


def evaluate(batch: Batch, names: Sequence[str] = (), theta=None) -> list[dict]:
    """Per-flight metrics (mean error, NLL, …) of the single engine run at θ (default 0)."""
    out = []
    F = batch.flights.t.shape[0]
    for f in range(F):
        fl = jax.tree_util.tree_map(lambda a: a[f], batch.flights)
        p = jax.tree_util.tree_map(lambda a: a[f], batch.params)
        if theta is not None and len(names):
            p = apply_theta(p, tuple(names), jnp.asarray(theta, fl.accel.dtype))
        st = jax.tree_util.tree_map(lambda a: a[f], batch.starts)
        m = _eval_jit(batch.model, batch.base_dim, batch.bias, p, fl, st)
        out.append({k: float(v) for k, v in m.items()})
    return out


@partial(jax.jit, static_argnames=("model", "base_dim", "bias"))
def _eval_jit(model, base_dim, bias, params, flight, start):
    from jaxnav.sweep import run_metrics

    return run_metrics(model, base_dim, bias, (), jnp.zeros(0), params, flight, start)


def prepare_batch(prepared: Sequence[Prepared], start_values: dict | None = None) -> Batch:
    """A batch whose base parameters have ``start_values`` (name → value) set first."""
    if start_values:
        prepared = [p._replace(params=_set_all(p.params, start_values)) for p in prepared]
    return make_batch(prepared)


def _set_all(params, values: dict):
    from jaxnav.sweep import set_param

    for n, v in values.items():
        _check_name(n, "--start")
        params = set_param(params, n, v)
    return params
