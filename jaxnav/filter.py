"""The one filter engine shared by every state model: a jitted EKF step scanned over a flight.

The step is built from the model-free blocks of :mod:`jaxnav.kalman` (gain, gate, Huber,
LOS/NLOS mixture, Joseph form) and a state model's transition, Jacobians, ⊞ and reset.

Per step ``k`` of the flight's grid (times ``t_k``), with the carry holding the prior at ``t_k``:

1. **update** with each measurement kind of the flight in turn
   (:func:`~jaxnav.measurements.flight_readings`, a static loop: the ranges, the height sensor, the
   zero-velocity update at rest, plug-ins such as a position fix).  Every reading component is one
   scalar EKF update (eqs 60–62 with the Joseph form ``P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ``,
   evaluated in O(n²) as the rank-2 update of :func:`~jaxnav.kalman.joseph`), re-linearised after
   each; a component whose normalised innovation squared exceeds its χ² gate is rejected (its NIS is
   still logged).  The ranges are one update per anchor column (:func:`update`); the other kinds
   go through :func:`plugin_update`.  Missing readings have K = 0, which leaves P unchanged bit for
   bit; a step with no reading at all skips steps 1–2 (one ``lax.cond``, exact; a select of both
   under a vmap over flights).  Optionally (``params.huber_k`` finite) a range or height whose
   normalised innovation ``|y|/√S`` exceeds k is down-weighted by the Huber weight: its R is
   inflated by ``(|y|/√S)/k`` (see :func:`update`).
2. **inject** the model's error states if any reading was accepted (Algorithm 1, steps 7–8).
   **Recovery** (``params.recover_after`` finite): the carry holds the time since the last accepted
   range; when it exceeds ``recover_after`` at a step whose present ranges were all rejected, the
   position–velocity block of P is inflated by ``recover_inflate`` (variance factor) and the clock
   restarts, so a filter that has lost lock re-acquires within a few ``recover_after``.
3. **record** the posterior at ``t_k`` (or, with ``fold``, reduce it into an accumulator carried
   through the scan, :class:`Fold`).
4. **predict** to ``t_{k+1}`` with the IMU sample ``u_k`` (eqs 58–59, Algorithm 1 steps 1–3):
   ``x ← f(x, u_k)``, ``P ← F P Fᵀ + G Q Gᵀ``, symmetrised; through the model's structured
   ``predict_cov`` where it has one (same matrix, fewer flops), else densely (:func:`predict`).

Models with a ``reduced`` hook (the reset two-level models: after any prediction P is zero outside
16 of its 26 rows and columns) carry only that (16, 16) block, the outputs expanded back to 26
states (exact, see :class:`~jaxnav.models.base.ReducedCov`).  A P0 that is already in that form (as
``model.init`` gives it, or the carry of a previous run) is carried reduced from the first step;
any other P0 gets its first step on the full matrix (``p0_reduced`` of :func:`run`).

Everything is a pure function of ``(model, params, flight)``; ``jax.vmap`` over params or flights
and ``jax.grad`` through :func:`run` work unchanged.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import Array

from jaxnav import kalman
from jaxnav import rotation as rot
from jaxnav.flight import Flight, step_lengths
from jaxnav.kalman import joseph
from jaxnav.kalman import symmetrize as _sym
from jaxnav.measurements import BUILTIN, HEIGHT, RANGE, Measurement, Readings, flight_readings, observe
from jaxnav.models.base import FilterParams, Model, predict_split


class Estimates(NamedTuple):
    """Outputs of :func:`run`, one row per IMU step (posterior at ``t_k``).

    x : (T, n) state.  P_diag : (T, n) covariance diagonal.  position : (T, 3) [m].

    innovation, innovation_var, nis : (T, M) range innovation [m], its variance S [m²] and
        ``y²/S``; zero where no range.  accepted : (T, M) bool, range used.

    healthy : (T,) bool, state and covariance finite at that step.

    height_nis, height_accepted : (T,) NIS and use of the height reading (zero / False without one).

    P : (T, n, n) full covariance, only with ``full_cov=True``; else None.

    x_pred, P_pred : priors at ``t_{k+1}`` (for smoothing), only with ``store_predictions=True``.

    F : (T, n, n) transition Jacobians of each step, only with ``store_predictions=True``.

    reading_nis : name → (T, d) NIS of each whitened component of the plug-in readings
        (``Flight.readings``, :mod:`jaxnav.measurements`), zero where none; None without them.
    """

    x: Array
    P_diag: Array
    position: Array
    innovation: Array
    innovation_var: Array
    nis: Array
    accepted: Array
    healthy: Array
    height_nis: Optional[Array] = None
    height_accepted: Optional[Array] = None
    P: Optional[Array] = None
    x_pred: Optional[Array] = None
    P_pred: Optional[Array] = None
    F: Optional[Array] = None
    reading_nis: Optional[dict] = None


#: what reverse mode keeps of a step's intermediates (the rest is recomputed from the carry)
_STEP_REMAT = jax.checkpoint_policies.dots_with_no_batch_dims_saveable


def _recover(params: FilterParams, P, since, present, accepted, dt):
    """Re-acquisition rule: inflate the p, v block of P (first 6 error coordinates of every model)
    by ``recover_inflate`` when no range has been accepted for ``> recover_after`` seconds and the
    ranges present now were all rejected.  Returns ``(P, since)`` with the clock advanced by dt."""
    lost = present & ~accepted & (since > params.recover_after)
    n = P.shape[0]
    s = jnp.sqrt(jnp.asarray(params.recover_inflate, P.dtype))
    d = jnp.where(jnp.arange(n) < 6, s, 1.0).astype(P.dtype)
    P = jnp.where(lost, d[:, None] * P * d[None, :], P)
    since = jnp.where(accepted | lost, 0.0, since) + dt
    return P, since


def held_params(params: FilterParams, held) -> FilterParams:
    """The parameters of one prediction step whose IMU sample is held (``held``: scalar, the
    step's ``Flight.imu_held`` acceleration density [m/s²/√Hz], 0 on a measured step): the white
    accelerometer density raised to it and the gyro's to ``held × HOLD_GYRO_PER_ACCEL``."""
    from jaxnav.flight import HOLD_GYRO_PER_ACCEL

    n = params.noise
    h = jnp.asarray(held, n.sigma_w_acc.dtype)
    return params._replace(
        noise=n._replace(
            sigma_w_acc=jnp.maximum(n.sigma_w_acc, h), sigma_w_gyr=jnp.maximum(n.sigma_w_gyr, h * HOLD_GYRO_PER_ACCEL)
        )
    )


def reset_cov(model: Model, x, dx, P):
    """Error-state reset ``P ← J P Jᵀ`` with ``J = model.reset_jac(x, dx)``.

    With the structure's ``reset_block`` (``(x, dx) -> (s, J_b)``: J is the identity except the
    square block ``J[s:s+k, s:s+k] = J_b``) only those k rows and columns are touched, O(k n²)."""
    st = model.structured()
    if st is None or st.reset_block is None:
        assert model.reset_jac is not None, f"{model.name}: an error-state reset needs reset_jac"
        J = model.reset_jac(x, dx)
        return _sym(J @ P @ J.T)
    s, Jb = st.reset_block(x, dx)
    k = Jb.shape[0]
    # k × k products as multiply-reduces: a dot here would keep XLA from compiling the step loop
    # into one kernel (see ``products`` in :func:`run`)
    P = P.at[s : s + k, :].set(rot.matmul_small(Jb, P[s : s + k, :]))
    P = P.at[:, s : s + k].set(rot.matmul_small(P[:, s : s + k], Jb.T))
    return _sym(P)


def scalar_update(model: Model, params: FilterParams, x, P, z, present, h, H, R, red=None, mixture: bool = False):
    """One scalar EKF update (Joseph form, χ² gate, optional Huber reweighting, error-state reset).

    z, h : measured and predicted value; H : (n_err,) Jacobian; R : noise variance; present : bool.
    Returns ``(x, P, y, S, nis, accepted)`` with y, S, NIS zero where nothing is present.
    ``b = P Hᵀ``, ``S = H b + R`` (eq 61), ``K = b/S`` (eq 60), ``x ← x ⊞ K y`` (eq 59), P by
    :func:`~jaxnav.kalman.joseph` (eq 62); with Huber, S and K use the inflated R.
    ``red`` (a :class:`~jaxnav.models.base.ReducedCov`): P is the reduced block and H the full
    row; H is taken and the gain expanded (the same update, since P is zero elsewhere).
    ``mixture`` (static; the range updates): where ``params.nlos_prob > 0`` the update is the
    LOS / NLOS mixture of :func:`~jaxnav.kalman.mixture_gain` instead (no Huber; the gate and the reported y, S,
    NIS are the LOS ones); elsewhere the plain update, bit for bit.
    """
    if red is not None:
        H = red.take(H)
    y = jnp.where(present, z - h, 0.0)  # a NaN in an absent cell must not reach x through K·y
    K, PHt, Su, S, nis, ok = kalman.scalar_gain(P, H, R, y, present, params.gate, params.huber_k)
    if mixture and params.nlos_prob is not None:
        mix = ok & (jnp.asarray(params.nlos_prob) > 0)
        g, c = kalman.mixture_gain(params.nlos_prob, params.nlos_mean, params.nlos_sd, y, S)
        dx_k = jnp.where(mix, g * PHt, K * y)
        dx = dx_k if red is None else red.expand(dx_k)
        P = jnp.where(mix, _sym(P - c * jnp.outer(PHt, PHt)), joseph(P, K, PHt, Su))
    else:
        dx = K * y if red is None else red.expand(K * y)
        P = joseph(P, K, PHt, Su)
    if model.reset_jac is not None:  # error-state models: reset after injecting dx
        P = reset_cov(model, x, dx, P)
    x = model.plus(x, dx)
    return (x, P, jnp.where(present, y, 0.0), jnp.where(present, S, 0.0), jnp.where(present, nis, 0.0), ok)


def update(model: Model, params: FilterParams, x, P, z, mask, anchors, lever, red=None, sd=None):
    """Sequential scalar range updates (Joseph form) for the anchors flagged in ``mask``.

    z, mask : (M,) ranges [m] and presence; anchors (M, 3); lever (M, 3) tag lever arm per column.
    Returns ``(x, P, innovation (M,), S (M,), nis (M,), accepted (M,))``; S and NIS are those of the
    model (``S = H P Hᵀ + R``), before any Huber reweighting.

    Huber reweighting (``params.huber_k = k`` finite): with ``r = |y|/√S`` the range is used with
    ``R' = R · max(r, k)/k`` (weight ``w = min(1, k/r)``, ``R' = R/w``), i.e. the M-estimator of
    Huber's loss in its iteratively-reweighted form, one iteration.  The gain is continuous in the
    data (no hard accept/reject) and its gradient is finite everywhere.  With ``k = inf`` R is
    untouched (bit-identical to the plain update).

    ``sd`` (M,) or None: per-range 1-σ [m] (``Flight.range_sd``) replacing ``params.sigma_r`` where
    finite and positive.
    """
    sigma_r = jnp.broadcast_to(params.sigma_r, mask.shape).astype(x.dtype)
    if sd is not None:
        sd = sd.astype(x.dtype)
        sigma_r = jnp.where(jnp.isfinite(sd) & (sd > 0), sd, sigma_r)

    def columns(mixture):
        def one(carry, inp):
            x, P = carry
            zj, mj, aj, lj, sj, j = inp
            h, H = observe(RANGE, model, x, (aj, lj, j))
            x, P, y, S, nis, ok = scalar_update(model, params, x, P, zj, mj, h[0], H[0], sj * sj, red, mixture=mixture)
            return (x, P), (y, S, nis, ok)

        cols = jnp.arange(mask.shape[0])
        # a scan, not an unrolled chain: the same compiled body for every column, so results do not
        # depend on how many (padded, never present) columns follow — sweep.py pads with such columns
        (x1, P1), (y, S, nis, ok) = jax.lax.scan(one, (x, P), (z, mask, anchors, lever, sigma_r, cols))
        return x1, P1, y, S, nis, ok

    if params.nlos_prob is None:  # off (the default): the plain update alone is compiled
        return columns(False)
    # on: one branch per epoch, so a zero nlos_prob costs what the plain update does (a select of
    # both under a vmap over nlos_prob)
    return jax.lax.cond(jnp.any(jnp.asarray(params.nlos_prob) > 0), lambda: columns(True), lambda: columns(False))


def plugin_update(model: Model, params: FilterParams, spec: Measurement, x, P, r: Readings, const=None, red=None):
    """The readings of one measurement kind at one step (:mod:`jaxnav.measurements`).

    Components with variances from the parameters (``spec.variance``) are independent scalar
    updates with those variances.  Readings with their own covariance ``R = L Lᵀ`` (Cholesky) are
    whitened: ``L⁻¹ z`` has independent unit-variance components, predicted by ``L⁻¹ h(x)`` with
    Jacobian ``L⁻¹ H``.  Each component is one :func:`scalar_update` (Joseph form; the χ² gate
    ``spec.gate``, or the run's ``params.gate`` where it is None; Huber only where
    ``spec.robust``), re-linearised at the state the previous component left.  r : the step's
    :class:`~jaxnav.measurements.Readings` row (value (d,), cov (d, d) or None, mask ()); const :
    unused (the signature of ``Measurement.update``).  Returns ``(x, P, y, S, nis, accepted)``,
    each (d,), of the (whitened) components."""
    d = spec.dim
    gate = params.gate if spec.gate is None else jnp.asarray(spec.gate, x.dtype)
    huber = params.huber_k if spec.robust else jnp.asarray(jnp.inf, x.dtype)
    gp = params._replace(gate=gate, huber_k=huber)
    if spec.variance is not None:
        var = jnp.broadcast_to(spec.variance(params, r.aux), (d,)).astype(x.dtype)
        z = r.value.astype(x.dtype)

        def comps(x):
            return observe(spec, model, x, r.aux)

    else:
        if r.cov is None:
            raise ValueError(f"readings of {spec.name!r} need a covariance (Readings.cov) or a Measurement.variance")
        eye = jnp.eye(d, dtype=x.dtype)
        cov = jnp.where(r.mask, r.cov.astype(x.dtype), eye)  # a safe factor where nothing is read
        L = jnp.linalg.cholesky(cov)
        z = jax.scipy.linalg.solve_triangular(L, r.value.astype(x.dtype), lower=True)
        var = jnp.ones((d,), x.dtype)

        def comps(x):
            h, H = observe(spec, model, x, r.aux)
            solve = jax.scipy.linalg.solve_triangular
            return solve(L, h, lower=True), solve(L, H, lower=True)

    rep = []
    for i in range(d):  # sequential: each component at the state the previous one left
        h, H = comps(x)
        x, P, *ri = scalar_update(model, gp, x, P, z[i], r.mask, h[i], H[i], var[i], red)
        rep.append(ri)
    y, S, nis, ok = (jnp.stack(c) for c in zip(*rep))
    return x, P, y, S, nis, ok


def predict_cov_dense(model: Model, params: FilterParams, x, P, u, dt):
    """``F P Fᵀ + G Q Gᵀ`` (eq 59) with the dense ``model.jacobians``; returns (P1, F)."""
    F, G = model.jacobians(x, u, dt, params)
    return kalman.predict_cov(F, P, G, model.process_cov(params, dt)), F


def prediction_factors(model: Model, params: FilterParams, red=None):
    """``(x, u, dt) -> (top, phi, GQG)``, the prediction's factors at a step, independent of P:
    ``P1 = predict_split(top, phi, P, GQG)`` (eq 59; see :func:`~jaxnav.models.base.predict_split`).

    From ``red.factors`` when P is carried as the reduced block ``red``, else from the model's
    :class:`~jaxnav.models.base.Structure` ``factors``, else dense:
    ``(F, (), G Q Gᵀ)``, the product of :func:`predict_cov_dense` with r = n."""
    if red is not None:
        return lambda x, u, dt: red.factors(x, u, dt, params)
    st = model.structured()
    if st is not None and st.factors is not None:
        factors = st.factors
        return lambda x, u, dt: factors(x, u, dt, params)

    def dense(x, u, dt):
        F, G = model.jacobians(x, u, dt, params)
        return F, jnp.zeros((0,), x.dtype), G @ model.process_cov(params, dt) @ G.T

    return dense


def predict(model: Model, params: FilterParams, x, P, u, dt):
    """EKF prediction (eqs 58–59): ``x ← f(x, u)``, ``P ← F P Fᵀ + G Q Gᵀ``.  Returns (x, P, F).

    P through the structure's ``predict_cov`` when the model has one (the same matrix from F's block structure;
    F itself, for the smoother, still comes from ``model.jacobians`` and is dead code when unused),
    else :func:`predict_cov_dense`."""
    x1 = model.transition(x, u, dt, params)
    st = model.structured()
    if st is None:
        P1, F = predict_cov_dense(model, params, x, P, u, dt)
        return x1, P1, F
    P1, _ = st.predict_cov(x, u, dt, params, P)
    F, _ = model.jacobians(x, u, dt, params)
    return x1, _sym(P1), F


PRODUCTS = ("fused", "dots")


def run(
    model: Model,
    params: FilterParams,
    flight: Flight,
    x0: Array,
    P0: Array,
    full_cov: bool | tuple = False,
    store_predictions: bool = False,
    since0: Array | None = None,
    t_next: Array | None = None,
    return_carry: bool = False,
    unroll: int = 1,
    products: str = "fused",
    p0_reduced: bool | None = None,
    fold: Fold | None = None,
):
    """Run the EKF of ``model`` over a whole flight in one ``lax.scan``.

    Parameters
    ----------
    model : a :class:`~jaxnav.models.base.Model` (static).
    params : :class:`~jaxnav.models.base.FilterParams` (traced: vmap/grad act here).
    flight : :class:`~jaxnav.flight.Flight` with T steps and M anchors.
    x0, P0 : initial state (n,) and covariance (n, n) at ``t_0`` (see :func:`initial_state`).
    full_cov : also return the posterior covariances: ``True`` gives (T, n, n) (memory: T·n²
        floats); a ``(start, stop)`` pair gives only that diagonal block, e.g. ``(0, 6)`` for the
        position–velocity covariance needed by a NEES.
    store_predictions : also return priors and transition Jacobians for the RTS smoother.
    since0 : initial value of the re-acquisition clock [s] (time since the last accepted range;
        default 0).
    t_next : time of the step after the flight's last one; the last prediction then spans
        ``t_next − t[T−1]`` (default: the median step, :func:`~jaxnav.flight.step_lengths`).
    return_carry : also return the carry after the last step, the prior at ``t_T``:
        ``(est, (x_pred (n,), P_pred (n, n), since ()))``.  Chaining runs over consecutive pieces of
        a flight with ``x0, P0, since0 = carry`` and ``t_next`` = the next piece's first time gives
        the single run's results (to rounding).
    unroll : ``lax.scan`` unroll factor over the steps (static; results identical).
    products : how the covariance prediction's two small matrix products are written (static;
        the same estimates to rounding, ≲ 1e-12 m): ``"fused"`` (default) as multiply-reduces,
        which XLA fuses with their neighbours, so that the step loop can be compiled into one
        kernel (:func:`jaxnav.runtime.set_cpu_loop_kernels`): the fastest single run on a CPU;
        ``"dots"`` as dot products, which win under ``vmap`` (a batched dot beats the broadcast):
        pass it when you ``vmap`` the run, as :mod:`jaxnav.sweep` does.  Models without
        structured prediction factors always use their dense product.
    p0_reduced : for a model with a reduced covariance block (``model.structured().reduced``):
        whether P0 is zero outside that block, so that the run carries the block alone from its
        first step (one step body compiled instead of two: about half the compile time of a run,
        and of its gradient).  ``None`` (default): checked when P0 is a concrete array; a traced P0
        (under ``jit``/``vmap``/``grad``) gets its first step on the full matrix, exact for any P0.
        ``True``: the caller vouches for it (a P0 from ``model.init``, or a previous run's carry);
        a P0 with entries outside the block then marks step 0 unhealthy (``Estimates.healthy``)
        instead of losing them silently.  ``False``: always the full first step.  Estimates equal
        to rounding either way.  Ignored for models without the block.
    fold : a :class:`Fold`: reduce the estimates step by step into an accumulator carried through
        the scan instead of stacking them (memory O(1) in T instead of O(T); for a sweep's metrics,
        :func:`jaxnav.sweep.run_metrics`).  The run then returns the final accumulator in place of
        the :class:`Estimates`.

    Returns
    -------
    :class:`Estimates`, or ``(Estimates, carry)`` with ``return_carry``; with ``fold`` the
    accumulator in place of the Estimates.
    """
    if products not in PRODUCTS:
        raise ValueError(f"products must be one of {PRODUCTS} (got {products!r})")
    if p0_reduced is None:
        p0_reduced = _concretely_reduced(model, P0)
    return _run(
        model,
        params,
        flight,
        x0,
        P0,
        full_cov=full_cov,
        store_predictions=store_predictions,
        since0=since0,
        t_next=t_next,
        return_carry=return_carry,
        unroll=unroll,
        fused=products == "fused",
        p0_reduced=bool(p0_reduced),
        fold_fn=None if fold is None else fold.fn,
        fold_init=None if fold is None else fold.init,
        fold_xs=None if fold is None else fold.xs,
    )


def _reduced_block(model: Model, T: int):
    """The model's :class:`~jaxnav.models.base.ReducedCov` where the engine carries it (exact for a
    model without an error-state reset, whose reset is the injection), else None."""
    st = model.structured()
    return st.reduced if st is not None and model.reset_jac is None and T >= 2 else None


def _off_block(red, P0: Array) -> Array:
    """Largest |entry| of P0 outside the reduced block (0 for a P0 in reduced form)."""
    return jnp.max(jnp.abs(P0 - red.expand_cov(red.take_cov(P0))))


def _concretely_reduced(model: Model, P0) -> bool:
    """Whether a concrete P0 is in the model's reduced form (False for a traced P0, or a model
    without the block)."""
    st = model.structured()
    if st is None or st.reduced is None or isinstance(P0, jax.core.Tracer):
        return False
    return bool(_off_block(st.reduced, jnp.asarray(P0)) == 0)


class Fold(NamedTuple):
    """A step-by-step reduction of a run's estimates (``fold`` of :func:`run`).

    fn : ``(params, acc, est_k, extra_k) -> acc``, static: hashable and compared by value
        (a module-level function or a frozen dataclass instance; a new ``functools.partial``
        compiles anew).  ``est_k`` is one step's row of the :class:`Estimates` (the fields a
        run stores, each without its time axis), ``extra_k`` the step's row of ``xs``.

    init : the accumulator before the first step (a pytree of arrays).

    xs : a pytree of (T, ...) arrays, read one row per step (e.g. the truth).
    """

    fn: Callable
    init: Any
    xs: Any


class _Step(NamedTuple):
    """One step's inputs of the scan (time-indexed leaves of the flight, cast to the run's dtype)."""

    u: Array  # (6,) IMU sample [a_m, w_m]
    dt: Array  # () step to the next time [s]
    held: Array  # () or (0,) held-IMU density
    readings: tuple  # the step's row of each measurement kind's Readings


class _Report(NamedTuple):
    """One measurement kind's report at one step, each (k,) over its k slots (range columns,
    whitened components): innovation, its variance S, NIS, accepted."""

    y: Array
    S: Array
    nis: Array
    ok: Array


@partial(
    jax.jit,
    static_argnames=(
        "model",
        "full_cov",
        "store_predictions",
        "return_carry",
        "unroll",
        "fused",
        "p0_reduced",
        "fold_fn",
    ),
)
def _run(
    model,
    params,
    flight,
    x0,
    P0,
    full_cov,
    store_predictions,
    since0,
    t_next,
    return_carry,
    unroll,
    fused,
    p0_reduced,
    fold_fn=None,
    fold_init=None,
    fold_xs=None,
):
    """:func:`run`, jitted; ``fused`` (static) is its ``products == "fused"``, ``fold_*`` its
    ``fold`` (the function static, the accumulator and its inputs traced)."""
    dtype = x0.dtype
    if t_next is None:
        dt = step_lengths(flight.t).astype(dtype)
    else:
        tt = jnp.concatenate([flight.t, jnp.asarray(t_next, flight.t.dtype)[None]])
        dt = jnp.diff(tt).astype(dtype)
    T = flight.t.shape[0]
    held = flight.imu_held is not None  # static switch: a flight without it compiles no code for it
    # every measurement kind of the flight, in the order fused (ranges, height, rest, plug-ins)
    kinds = flight_readings(model, flight, dtype)
    specs, consts = tuple(m for m, _, _ in kinds), tuple(c for _, _, c in kinds)
    user = tuple(m.name for m in specs if m not in BUILTIN)  # reported in Estimates.reading_nis
    xs = _Step(
        u=jnp.concatenate([flight.accel, flight.gyro], axis=-1).astype(dtype),
        dt=dt,
        held=flight.imu_held.astype(dtype) if held else jnp.zeros((T, 0), dtype),
        readings=tuple(r for _, r, _ in kinds),
    )
    folding = fold_fn is not None
    if folding:  # the fold's per-step inputs travel with the step's inputs
        xs = (xs, fold_xs)

    def correct(red, x, P, since, k: _Step):
        """Steps 1–2 at one step: ``(x, P, since, reports)``, one :class:`_Report` per kind."""

        def measured(xPs):  # each kind's updates in turn; injection, recovery
            x, P, since = xPs
            reps = []
            for spec, r, c in zip(specs, k.readings, consts):
                x, P, *rep = (spec.update or plugin_update)(model, params, spec, x, P, r, c, red)
                reps.append(_Report(*rep))
            xi, Pi = model.inject(x, P) if red is None else red.inject(x, P)
            any_ok = _any_of([jnp.any(rp.ok) for rp in reps])
            x = jnp.where(any_ok, xi, x)
            P = jnp.where(any_ok, Pi, P)
            locks = [(r, rp) for s, r, rp in zip(specs, k.readings, reps) if s.locks]
            if locks:  # the re-acquisition clock watches the kinds that hold the position
                present = _any_of([jnp.any(r.mask) for r, _ in locks])
                P, since = _recover(params, P, since, present, _any_of([jnp.any(rp.ok) for _, rp in locks]), k.dt)
            return x, P, since, tuple(reps)

        def quiet(xPs):  # nothing measured: K = 0 everywhere, no injection, no recovery, clock runs
            x, P, since = xPs
            zero = [jnp.zeros(r.value.shape[-1:], x.dtype) for r in k.readings]
            reps = tuple(_Report(z, z, z, jnp.zeros(z.shape, bool)) for z in zero)
            return x, P, since + k.dt, reps

        anything = _any_of([jnp.any(r.mask) for r in k.readings])
        # Steps without any reading (9 in 10 at 100 Hz IMU / 10 Hz UWB) skip steps 1–2 exactly.  A
        # real branch for one flight or a vmap over parameters only; where the flights (so the
        # masks) are batched, vmap turns it into a select of both branches.
        return jax.lax.cond(anything, measured, quiet, (x, P, since))

    def outputs(red, x, P, reps, xp, Pp, F):
        full, P_diag = (
            ((lambda M: M), jnp.diagonal(P)) if red is None else (red.expand_cov, red.expand(jnp.diagonal(P)))
        )
        by_name = dict(zip((s.name for s in specs), reps))
        rg = by_name[RANGE.name]
        hz = by_name.get(HEIGHT.name, _Report(*(jnp.zeros((1,), x.dtype),) * 3, jnp.zeros((1,), bool)))
        out = dict(
            x=x,
            P_diag=P_diag,
            position=model.position(x),
            innovation=rg.y,
            innovation_var=rg.S,
            nis=rg.nis,
            accepted=rg.ok,
            healthy=jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(P)),
            height_nis=hz.nis[0],
            height_accepted=hz.ok[0],
        )
        if user:
            out["reading_nis"] = {name: by_name[name].nis for name in user}
        if full_cov is True:
            out["P"] = full(P)
        elif full_cov:
            a, b = full_cov
            out["P"] = full(P)[a:b, a:b]
        if store_predictions:
            out.update(x_pred=xp, P_pred=full(Pp), F=F)
        return out

    def predict_step(red, x, P, uk, dtk, p):
        """Step 4: ``(x_{k+1}, P_{k+1}, F_k)`` (F only with ``store_predictions``)."""
        st = model.structured()
        has_factors = (red.factors is not None) if red is not None else (st is not None and st.factors is not None)
        if fused and has_factors:  # fused products from the model's factors (the reduced block or eskf's)
            xp = model.transition(x, uk, dtk, p)
            top, phi, gqg = prediction_factors(model, p, red)(x, uk, dtk)
            Pp = _sym(predict_split(top, phi, P, gqg, fused=True))
        elif red is None:
            xp, Pp, F = predict(model, p, x, P, uk, dtk)
            return xp, Pp, F
        else:  # the reduced block: the prediction on it, the outputs expanded to n_err
            xp = model.transition(x, uk, dtk, p)
            Pp = _sym(red.predict_cov(x, uk, dtk, p, P))
        F = model.jacobians(x, uk, dtk, p)[0] if store_predictions else None
        return xp, Pp, F

    def make_step(red):  # red: the ReducedCov when P is carried as its reduced block, else None
        def step(carry, k: _Step):
            if folding:
                (carry, acc), (k, extra) = carry, k  # type: ignore[misc]
            x, P, since = carry
            x, P, since, reps = correct(red, x, P, since, k)
            # a held IMU sample (a step bridging a gap in the log) is no measurement: its white
            # noise densities are raised to those of the unknown motion (Flight.imu_held)
            xp, Pp, F = predict_step(red, x, P, k.u, k.dt, held_params(params, k.held) if held else params)
            out = outputs(red, x, P, reps, xp, Pp, F)
            if folding:  # reduced now; nothing is stacked
                extra, is_first = extra
                est = Estimates(**out)
                est = est._replace(healthy=est.healthy & (vouched | ~is_first))
                return ((xp, Pp, since), fold_fn(params, acc, est, extra)), None
            return (xp, Pp, since), out

        # reverse mode: rematerialise each step's intermediates from its carry (saving only the
        # small dots) instead of stacking them for the whole scan.  No effect on a forward run;
        # the gradient is the same and ~30 % faster on a CPU, the residuals staying in cache
        return jax.checkpoint(step, policy=_STEP_REMAT)

    since0 = jnp.zeros((), dtype) if since0 is None else jnp.asarray(since0, dtype)
    red = _reduced_block(model, T)
    tm = jax.tree_util.tree_map
    carry, pieces = (x0, P0, since0), []
    # a P0 vouched for as reduced but not in reduced form leaves step 0 unsound (healthy False)
    vouched = jnp.asarray(True) if red is None or not p0_reduced else _off_block(red, P0) == 0
    if red is not None and p0_reduced:
        carry = (x0, red.take_cov(P0), since0)
    if folding:  # the soundness of P0 enters through the accumulator's first step
        carry = (carry, fold_init)
        xs = (xs[0], (xs[1], jnp.arange(T) == 0))
    if red is not None and not p0_reduced:
        # the first step on the full P0 (any P0); its prediction leaves P in reduced form, and the
        # other steps carry the reduced block only (exact: P is zero outside it)
        c1, out0 = make_step(None)(carry, tm(lambda a: a[0], xs))
        if not folding:
            pieces.append(tm(lambda a: a[None], out0))
        take = lambda c: (c[0], red.take_cov(c[1]), c[2])  # noqa: E731
        carry, xs = ((take(c1[0]), c1[1]) if folding else take(c1)), tm(lambda a: a[1:], xs)
    carry, out = jax.lax.scan(make_step(red), carry, xs, unroll=unroll)
    if folding:
        carry, out = carry
    else:
        pieces.append(out)
        out = pieces[0] if len(pieces) == 1 else tm(lambda *a: jnp.concatenate(a), *pieces)
        if red is not None and p0_reduced:
            out["healthy"] = out["healthy"].at[0].set(out["healthy"][0] & vouched)
        out = Estimates(**out)
    if red is not None:
        carry = (carry[0], red.expand_cov(carry[1]), carry[2])
    return (out, carry) if return_carry else out


def _any_of(flags: list) -> Array:
    """``flags[0] | flags[1] | …`` (scalar bools)."""
    out = flags[0]
    for f in flags[1:]:
        out = out | f
    return out


def first_unhealthy(est: Estimates) -> int:
    """Index of the first step whose state or covariance is non-finite, or −1 if none."""
    bad = ~jnp.asarray(est.healthy)
    return int(jnp.argmax(bad)) if bool(jnp.any(bad)) else -1
