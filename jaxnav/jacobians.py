"""Check every model's analytic Jacobians against ``jax.jacfwd``, block by block.

For each model and each of many random states (including near-zero and large rotations, tiny
and large time steps), the analytic ``F = ∂f/∂x``, ``G = ∂f/∂w`` (the noise enters where the
model says: through the IMU inputs or the bias increments) and the injection Jacobian ``T`` are
compared with forward-mode autodiff of the model's own functions, and so is the ``H`` of every
registered measurement (:data:`jaxnav.measurements.MEASUREMENTS`: the ranges, the height, the
zero-velocity update, the position fix, a user's own), with the model's own terms
(:func:`jaxnav.measurements.observe`).
"""

from __future__ import annotations

from functools import partial
from typing import Any, Iterable

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import rotation as rot
from jaxnav.measurements import MEASUREMENTS, POSITION_FIX, RANGE, observe
from jaxnav.models.base import FilterParams, Model, default_params


def random_state(key, model: Model, scale_rot: float = 1.0):
    """A random state of ``model``: random position/velocity, a random attitude of angle up to
    ``scale_rot·π``, small error/bias states.  Returns (n,).

    Every model's state starts with ``p (3), v (3), q (4)`` (the nominal INS state).
    """
    n = model.dim
    k1, k2, k3 = jax.random.split(key, 3)
    x = jax.random.normal(k1, (n,)) * 0.3
    q = rot.quat_exp(jax.random.normal(k2, (3,)) * scale_rot)
    qs = dict((name, (a, b)) for name, a, b in model.blocks)
    x = x.at[6:10].set(q)
    x = x.at[0:3].set(jax.random.uniform(k3, (3,), minval=-3, maxval=3))
    if "dq" in qs:
        a, b = qs["dq"]
        x = x.at[a:b].multiply(0.05)
    return x


def _blockwise(name_rows, name_cols, A, B):
    """Worst absolute and relative difference per (row block, column block) over a batch.

    A, B : (S, r, c) analytic and autodiff matrices for S sample points.  The relative difference
    of a sample is its block's max |A − B| over the block's max |B| (or |A|); structurally zero
    blocks (zero in both) are left out.
    """
    A, B = np.asarray(A), np.asarray(B)
    out = {}
    for rn, ra, rb in name_rows:
        for cn, ca, cb in name_cols:
            a, b = A[:, ra:rb, ca:cb], B[:, ra:rb, ca:cb]
            if not (np.any(a) or np.any(b)):
                continue
            diff = np.abs(a - b).max(axis=(1, 2))
            scale = np.maximum(np.abs(a).max(axis=(1, 2)), np.abs(b).max(axis=(1, 2)))
            rel = np.where(scale > 0, diff / np.where(scale > 0, scale, 1.0), 0.0)
            out[f"{rn}/{cn}"] = (float(diff.max()), float(rel.max()))
    return out


def _merge(acc, new):
    for k, (d, r) in new.items():
        d0, r0 = acc.get(k, (0.0, 0.0))
        acc[k] = (max(d0, d), max(r0, r))


@partial(jax.jit, static_argnames=("model",))
def _matrices(model: Model, params: FilterParams, x, u, dt):
    F, G = model.jacobians(x, u, dt, params)
    d0 = jnp.zeros(model.n_err, x.dtype)
    fx = model.transition(x, u, dt, params)
    F_ad = jax.jacfwd(lambda d: model.minus(model.transition(model.plus(x, d), u, dt, params), fx))(d0)
    G_ad = noise_jacobian_autodiff(model, x, u, dt, params)
    T = model.inject_jac(x)
    Z = jnp.zeros((model.n_err, model.n_err), x.dtype)
    ix = model.inject(x, Z)[0]
    T_ad = jax.jacfwd(lambda d: model.minus(model.inject(model.plus(x, d), Z)[0], ix))(d0)
    if model.reset_jac is None:
        Rj = Rj_ad = jnp.eye(model.n_err, dtype=x.dtype)
    else:  # the error after injecting dx, relative to the new nominal: δ⁺ = (x ⊞ (dx + δ)) ⊟ (x ⊞ dx)
        dx = 0.1 * jnp.sin(jnp.arange(1, model.n_err + 1, dtype=x.dtype))
        x1 = model.plus(x, dx)
        Rj = model.reset_jac(x, dx)
        Rj_ad = jax.jacfwd(lambda d: model.minus(model.plus(x, dx + d), x1))(d0)
    return F, F_ad, G, G_ad, T, T_ad, Rj, Rj_ad


@partial(jax.jit, static_argnames=("model", "spec"))
def _measurement_matrices(model: Model, spec, x, aux):
    """A measurement's analytic H (with the model's terms, :func:`~jaxnav.measurements.observe`)
    and ``jax.jacfwd`` of its prediction through ``⊞``."""
    d0 = jnp.zeros(model.n_err, x.dtype)
    H = observe(spec, model, x, aux)[1]
    H_ad = jax.jacfwd(lambda d: observe(spec, model, model.plus(x, d), aux)[0])(d0)
    return H, H_ad


def sample_points(key, model: Model, n_states: int):
    """States and inputs for the check: near-zero (1e-7 rad), small, moderate, large (π-ish)
    rotations of the state and of the gyro increment; every third input almost zero."""
    xs, us = [], []
    for i, k in enumerate(jax.random.split(key, n_states)):
        scale = (1e-7, 1e-3, 0.3, 1.5, 3.0)[i % 5]
        kx, ku = jax.random.split(k)
        xs.append(random_state(kx, model, scale_rot=scale))
        u = jax.random.normal(ku, (6,)) * jnp.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
        u = u * (1e-6 if i % 3 == 0 else 1.0) * (30.0 if i % 7 == 6 else 1.0)
        us.append(u.at[2].add(9.81))
    return jnp.stack(xs), jnp.stack(us)


def check_model(
    model: Model,
    params: FilterParams | None = None,
    n_states: int = 64,
    seed: int = 0,
    dts: Iterable[float] = (1e-3, 0.01, 0.1),
) -> dict:
    """Compare analytic F, G, H and injection Jacobians of ``model`` with ``jax.jacfwd``.

    G is compared with ``∂/∂w`` of ``model.transition_noise`` (the noise entering where the
    model declares it: IMU inputs, bias increments, or the paper's lumped w̄ through eq 82).

    Returns ``{"F": {block: (abs, rel)}, "G": {...}, "H": {...}, "T": {...}, "R": {...},
    "n_states": int}`` (``R``: the error-state reset Jacobian, empty for additive models)
    with the worst difference over all sampled states and time steps; ``rel`` is relative to the
    largest entry of the block.
    """
    params = default_params() if params is None else params
    res: dict[str, Any] = {"F": {}, "G": {}, "H": {}, "T": {}, "R": {}}
    xs, us = sample_points(jax.random.PRNGKey(seed), model, n_states)
    anchor = jnp.array([3.0, -2.0, 1.8])
    lever = jnp.array([0.05, -0.03, 0.02])
    rows = model.blocks
    batched = jax.vmap(_matrices, in_axes=(None, None, 0, 0, None))
    for dt in dts:
        F, F_ad, G, G_ad, T, T_ad, Rj, Rj_ad = batched(model, params, xs, us, dt)
        _merge(res["F"], _blockwise(rows, rows, F, F_ad))
        _merge(res["G"], _blockwise(rows, model.noise_blocks, G, G_ad))
        _merge(res["T"], _blockwise(rows, rows, T, T_ad))
        if model.reset_jac is not None:
            _merge(res["R"], _blockwise(rows, rows, Rj, Rj_ad))
    xh = xs.at[:, 2].set(jnp.abs(xs[:, 2]) + 0.5)  # above the floor, for the height sensor
    for spec in MEASUREMENTS.values():  # every registered measurement kind (jaxnav.measurements)
        if spec.supports is not None and not spec.supports(model):
            continue
        # the ranges' aux: an anchor, a lever arm and column 1 (a column's own bias states); the
        # position fix's: its lever arm
        aux = (anchor, lever, 1) if spec is RANGE else (lever if spec is POSITION_FIX else None)
        H, H_ad = jax.vmap(lambda x, spec=spec, aux=aux: _measurement_matrices(model, spec, x, aux))(xh)
        _merge(res["H"], _blockwise(((spec.name, 0, spec.dim),), rows, H, H_ad))
    res["n_states"] = n_states
    return res


def noise_jacobian_autodiff(model: Model, x, u, dt, params):
    """∂f/∂w at w = 0 by forward-mode autodiff of ``model.transition_noise``."""
    w0 = jnp.zeros(model.noise_dim, x.dtype)
    fx = model.transition(x, u, dt, params)
    return jax.jacfwd(lambda w: model.minus(model.transition_noise(x, u, w, dt, params), fx))(w0)


def check_all(models: dict, **kw) -> dict:
    """:func:`check_model` for every model in ``models`` (name → Model)."""
    return {name: check_model(m, **kw) for name, m in models.items()}


def worst(report: dict) -> tuple[float, float]:
    """Worst (absolute, relative) difference over every block of a :func:`check_model` report."""
    w_abs = w_rel = 0.0
    for kind in ("F", "G", "H", "T", "R"):
        for d, r in report.get(kind, {}).values():
            w_abs, w_rel = max(w_abs, d), max(w_rel, r)
    return w_abs, w_rel
