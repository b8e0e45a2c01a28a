"""The one filter engine shared by every state model: a jitted EKF step scanned over a flight.

Per IMU step ``k`` (times ``t_k``), with the carry holding the prior at ``t_k``:

1. **update** with the ranges present at step k (``range_mask[k]``): one scalar EKF update per
   anchor in turn (eqs 60–62 with the Joseph form ``P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ``, evaluated
   in O(n²) as the rank-2 update of :func:`joseph`), re-linearising after each; a range whose
   normalised innovation squared exceeds the χ² gate is rejected (its NIS is still logged).
   Missing anchors have K = 0, which leaves P unchanged bit for bit; a step with no reading at
   all skips steps 1–2 (one ``lax.cond``, exact; a select of both under a vmap over flights).
   Optionally (``params.huber_k`` finite) a range whose normalised innovation ``|y|/√S`` exceeds
   k is down-weighted by the Huber weight: its R is inflated by ``(|y|/√S)/k`` (see :func:`update`).
2. **inject** the model's error states if any range was accepted (Algorithm 1, steps 7–8).
   **Recovery** (``params.recover_after`` finite): the carry holds the time since the last accepted
   range; when it exceeds ``recover_after`` at a step whose present ranges were all rejected, the
   position–velocity block of P is inflated by ``recover_inflate`` (variance factor) and the clock
   restarts, so a filter that has lost lock re-acquires within a few ``recover_after``.
3. **record** the posterior at ``t_k``.
4. **predict** to ``t_{k+1}`` with the IMU sample ``u_k`` (eqs 58–59, Algorithm 1 steps 1–3):
   ``x ← f(x, u_k)``, ``P ← F P Fᵀ + G Q Gᵀ``, symmetrised; through the model's structured
   ``predict_cov`` where it has one (same matrix, fewer flops), else densely (:func:`predict`).

Models with a ``reduced`` hook (the reset two-level models: after any prediction P is zero outside
16 of its 26 rows and columns) carry only that (16, 16) block from the second step on; the first
step runs on the full P0, the outputs are expanded back to 26 states (exact, see
:class:`~jaxnav.models.base.ReducedCov`).

With ``block=(L, first)`` (see :func:`run`, :func:`auto_block`) the scan runs over blocks of L
steps from step ``first`` on: a block whose readings are all at its first step does step 1–2 there,
then the L nominal steps, the L steps' prediction factors at once (``vmap``, independent of P) and
the covariance chain on them; any other block runs its steps one by one.  Same estimates.

Everything is a pure function of ``(model, params, flight)``; ``jax.vmap`` over params or flights
and ``jax.grad`` through :func:`run` work unchanged.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxnav import rotation as rot
from jaxnav.flight import Flight, step_lengths
from jaxnav.measurements import Measurement, Readings, lookup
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


def _sym(P):
    return 0.5 * (P + P.T)


def _huber_inflation(k, r):
    """R inflation ``max(r, k)/k`` = 1/w of the Huber weight ``w = min(1, k/r)``; 1 for k = inf."""
    k = jnp.asarray(k, r.dtype)
    finite = jnp.isfinite(k)
    ks = jnp.where(finite, k, 1.0)
    return jnp.where(finite, jnp.maximum(r, ks) / ks, 1.0)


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


def joseph(P, K, b, S):
    """Joseph-form covariance update (eq 62) in O(n²).

    For ``b = P Hᵀ`` (n,) and ``S = H b + R`` (the R actually used), and *any* gain K (n,):
    ``(I − K H) P (I − K H)ᵀ + K R Kᵀ = P − K bᵀ − b Kᵀ + S K Kᵀ`` (expand, ``H P Hᵀ = H b``),
    a symmetric rank-2 correction, so a zero gain (rejected or absent range) returns P exactly.
    """
    return _sym(P - jnp.outer(K, b) - jnp.outer(b, K) + S * jnp.outer(K, K))


def joseph_dense(P, K, H, R):
    """The dense Joseph form ``(I − K H) P (I − K H)ᵀ + K R Kᵀ`` (O(n³)); reference for :func:`joseph`."""
    A = jnp.eye(P.shape[0], dtype=P.dtype) - jnp.outer(K, H)
    return _sym(A @ P @ A.T + jnp.outer(K, K) * R)


def reset_cov(model: Model, x, dx, P):
    """Error-state reset ``P ← J P Jᵀ`` with ``J = model.reset_jac(x, dx)``.

    With ``model.reset_block`` (``(x, dx) -> (s, J_b)``: J is the identity except the square block
    ``J[s:s+k, s:s+k] = J_b``) only those k rows and columns are touched, O(k n²)."""
    if model.reset_block is None or not model.structured():
        assert model.reset_jac is not None, f"{model.name}: an error-state reset needs reset_jac"
        J = model.reset_jac(x, dx)
        return _sym(J @ P @ J.T)
    s, Jb = model.reset_block(x, dx)
    k = Jb.shape[0]
    # k × k products as multiply-reduces: a dot here would keep XLA from compiling the step loop
    # into one kernel (see ``products`` in :func:`run`)
    P = P.at[s : s + k, :].set(rot.matmul_small(Jb, P[s : s + k, :]))
    P = P.at[:, s : s + k].set(rot.matmul_small(P[:, s : s + k], Jb.T))
    return _sym(P)


def _mixture_gain(params: FilterParams, y, S):
    """The LOS / NLOS mixture update of one range as ``(g, c)``: ``dx = g b`` and ``P ← P − c b bᵀ``
    (``b = P Hᵀ``).  Hypotheses j: LOS (error ``N(0, R)``) and NLOS (longer by ``N(μ, s²)``), with
    innovations ``y_j = y − μ_j`` and variances ``S_j = S + s_j²``; posterior weights
    ``w_j ∝ π_j N(y_j; 0, S_j)``.  Each hypothesis alone is the Kalman update ``dx_j = b y_j/S_j``,
    ``P_j = P − b bᵀ/S_j``; their moment-matched mixture is ``g = Σ w_j y_j/S_j`` and
    ``c = Σ w_j/S_j − (Σ w_j (y_j/S_j)² − g²)`` (all its terms lie along b)."""
    pi = jnp.asarray(params.nlos_prob, y.dtype)
    mu = jnp.asarray(params.nlos_mean, y.dtype)
    S1 = S + jnp.asarray(params.nlos_sd, y.dtype) ** 2
    y1 = y - mu
    l0 = jnp.log1p(-pi) - 0.5 * (jnp.log(S) + y * y / S)
    l1 = jnp.log(jnp.where(pi > 0, pi, 1.0)) - 0.5 * (jnp.log(S1) + y1 * y1 / S1)
    w1 = jnp.where(pi > 0, jax.nn.sigmoid(l1 - l0), 0.0)
    w0 = 1.0 - w1
    r0, r1 = y / S, y1 / S1
    g = w0 * r0 + w1 * r1
    c = w0 / S + w1 / S1 - (w0 * r0 * r0 + w1 * r1 * r1 - g * g)
    return g, c


def scalar_update(model: Model, params: FilterParams, x, P, z, present, h, H, R, red=None, mixture: bool = False):
    """One scalar EKF update (Joseph form, χ² gate, optional Huber reweighting, error-state reset).

    z, h : measured and predicted value; H : (n_err,) Jacobian; R : noise variance; present : bool.
    Returns ``(x, P, y, S, nis, accepted)`` with y, S, NIS zero where nothing is present.
    ``b = P Hᵀ``, ``S = H b + R`` (eq 61), ``K = b/S`` (eq 60), ``x ← x ⊞ K y`` (eq 59), P by
    :func:`joseph` (eq 62); with Huber, S and K use the inflated R.
    ``red`` (a :class:`~jaxnav.models.base.ReducedCov`): P is the reduced block and H the full
    row; H is taken and the gain expanded (the same update, since P is zero elsewhere).
    ``mixture`` (static; the range updates): where ``params.nlos_prob > 0`` the update is the
    LOS / NLOS mixture of :func:`_mixture_gain` instead (no Huber; the gate and the reported y, S,
    NIS are the LOS ones); elsewhere the plain update, bit for bit.
    """
    if red is not None:
        H = red.take(H)
    PHt = jnp.sum(P * H[None, :], axis=1)  # P Hᵀ as a multiply-reduce: fuses, where a matrix-vector dot would not
    HPH = H @ PHt
    S = HPH + R
    y = jnp.where(present, z - h, 0.0)  # a NaN in an absent cell must not reach x through K·y
    nis = y * y / S
    ok = present & (nis <= params.gate)
    huber = jnp.isfinite(params.huber_k)
    Rh = R * _huber_inflation(params.huber_k, jnp.abs(y) / jnp.sqrt(S))
    Su = jnp.where(huber, HPH + Rh, S)  # the S of the R actually used
    K = jnp.where(ok, PHt / Su, 0.0)
    if mixture and params.nlos_prob is not None:
        mix = ok & (jnp.asarray(params.nlos_prob) > 0)
        g, c = _mixture_gain(params, y, S)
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
            h = model.measure(x, aj, lj, j)
            H = model.measure_jac(x, aj, lj, j)
            x, P, y, S, nis, ok = scalar_update(model, params, x, P, zj, mj, h, H, sj * sj, red, mixture=mixture)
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


def plugin_update(model: Model, params: FilterParams, spec: Measurement, x, P, r: Readings, red=None):
    """The readings of one plug-in measurement at one step (:mod:`jaxnav.measurements`).

    With ``R = L Lᵀ`` (Cholesky), the whitened reading ``L⁻¹ z`` has independent unit-variance
    components, predicted by ``L⁻¹ h(x)`` with Jacobian ``L⁻¹ H``; each is one
    :func:`scalar_update` (Joseph form, ``spec.gate`` on its NIS, no Huber), re-linearised at the
    state the previous component left.  r : the step's :class:`~jaxnav.measurements.Readings` row
    (value (d,), cov (d, d), mask ()).  Returns ``(x, P, nis (d,), any accepted)``."""
    d = spec.dim
    eye = jnp.eye(d, dtype=x.dtype)
    cov = jnp.where(r.mask, r.cov.astype(x.dtype), eye)  # a safe factor where nothing is read
    L = jnp.linalg.cholesky(cov)
    zw = jax.scipy.linalg.solve_triangular(L, r.value.astype(x.dtype), lower=True)
    gp = params._replace(gate=jnp.asarray(spec.gate, x.dtype), huber_k=jnp.asarray(jnp.inf, x.dtype))
    nis, acc = [], jnp.zeros((), bool)
    for i in range(d):  # sequential: each component at the state the previous one left
        h = jax.scipy.linalg.solve_triangular(L, spec.predict(model, x, r.aux), lower=True)
        H = jax.scipy.linalg.solve_triangular(L, spec.jacobian(model, x, r.aux), lower=True)
        x, P, _, _, ni, oki = scalar_update(model, gp, x, P, zw[i], r.mask, h[i], H[i], jnp.ones((), x.dtype), red)
        nis.append(ni)
        acc = acc | oki
    return x, P, jnp.stack(nis), acc


def predict_cov_dense(model: Model, params: FilterParams, x, P, u, dt):
    """``F P Fᵀ + G Q Gᵀ`` (eq 59) with the dense ``model.jacobians``; returns (P1, F)."""
    F, G = model.jacobians(x, u, dt, params)
    Qd = model.process_cov(params, dt)
    return _sym(F @ P @ F.T + G @ Qd @ G.T), F


def prediction_factors(model: Model, params: FilterParams, red=None):
    """``(x, u, dt) -> (top, phi, GQG)``, the prediction's factors at a step, independent of P:
    ``P1 = predict_split(top, phi, P, GQG)`` (eq 59; see :func:`~jaxnav.models.base.predict_split`).

    From ``red.factors`` when P is carried as the reduced block ``red``, else from the model's
    ``predict_factors`` (while :meth:`~jaxnav.models.base.Model.factors_ok`), else dense:
    ``(F, (), G Q Gᵀ)``, the product of :func:`predict_cov_dense` with r = n."""
    if red is not None:
        return lambda x, u, dt: red.factors(x, u, dt, params)
    factors = model.predict_factors
    if model.factors_ok() and factors is not None:
        return lambda x, u, dt: factors(x, u, dt, params)

    def dense(x, u, dt):
        F, G = model.jacobians(x, u, dt, params)
        return F, jnp.zeros((0,), x.dtype), G @ model.process_cov(params, dt) @ G.T

    return dense


def predict(model: Model, params: FilterParams, x, P, u, dt):
    """EKF prediction (eqs 58–59): ``x ← f(x, u)``, ``P ← F P Fᵀ + G Q Gᵀ``.  Returns (x, P, F).

    P through ``model.predict_cov`` when the model has it (the same matrix from F's block structure;
    F itself, for the smoother, still comes from ``model.jacobians`` and is dead code when unused),
    else :func:`predict_cov_dense`."""
    x1 = model.transition(x, u, dt, params)
    if model.predict_cov is None or not model.structured():
        P1, F = predict_cov_dense(model, params, x, P, u, dt)
        return x1, P1, F
    P1, _ = model.predict_cov(x, u, dt, params, P)
    F, _ = model.jacobians(x, u, dt, params)
    return x1, _sym(P1), F


PRODUCTS = ("auto", "fused", "dots")


def _batched(*trees) -> bool:
    """Whether any leaf is being traced by ``jax.vmap`` (a batching tracer, seen at trace time)."""
    try:
        from jax._src.interpreters.batching import BatchTracer
    except ImportError:  # pragma: no cover - a JAX without the private module: assume a batch
        return True
    return any(isinstance(a, BatchTracer) for a in jax.tree_util.tree_leaves(trees))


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
    block: tuple | None = None,
    products: str = "auto",
):
    """Run the EKF of ``model`` over a whole flight in one ``lax.scan``.

    Parameters
    ----------
    model : a :class:`~jaxnav.models.base.Model` (static).
    params : :class:`~jaxnav.models.base.FilterParams` (traced: vmap/grad act here).
    flight : :class:`~jaxnav.flight.Flight` with T IMU steps and M anchors.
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
    unroll : ``lax.scan`` unroll factor over the IMU steps (static; results identical).
    block : ``(L, first)`` (static) or None: from step ``first`` on, scan over blocks of L steps
        instead of single steps.  A block whose readings (ranges, height, rest) are all at its
        first step — every block, when UWB epochs are L IMU steps apart and ``first`` is one of
        them — runs the update, then the L nominal steps, the L steps' prediction factors at once
        (a ``vmap``, off the serial covariance chain) and the L covariance products as fused
        multiply-reduces; any other block runs its steps one by one (``lax.cond``).  The same
        estimates to rounding (≲ 1e-12 m), fewer serial kernels: a single run on a CPU under
        XLA's default is faster (with loop kernels, :func:`jaxnav.runtime.set_cpu_loop_kernels`,
        the plain step loop is the faster one).  Batches keep ``None``: under a ``vmap`` over
        flights the ``cond`` becomes a select of both paths, and even over parameters alone the
        blocked run measured 2× slower (docs/design_notes.md).  :func:`auto_block` picks it from a
        flight's masks.
    products : how the covariance prediction's two small matrix products are written (static;
        the same estimates to rounding, ≲ 1e-12 m): ``"fused"`` as multiply-reduces, which XLA
        fuses with their neighbours, so that the step loop can be compiled into one kernel
        (:func:`jaxnav.runtime.set_cpu_loop_kernels`): the fastest single run on a CPU;
        ``"dots"`` as dot products, which win under ``vmap`` (a batched dot beats the
        broadcast); ``"auto"`` (default) picks ``"dots"`` when it sees ``run`` called under a
        ``vmap`` (its arguments are batching tracers) and ``"fused"`` otherwise.  A ``vmap`` of a
        function already jitted around ``run`` hides the batch from it: pass ``"dots"`` there.
        Models without structured prediction factors always use their dense product.

    Returns
    -------
    :class:`Estimates`, or ``(Estimates, carry)`` with ``return_carry``.
    """
    if products not in PRODUCTS:
        raise ValueError(f"products must be one of {PRODUCTS} (got {products!r})")
    if products == "auto":
        products = "dots" if _batched(params, flight, x0, P0, since0, t_next) else "fused"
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
        block=block,
        fused=products == "fused",
    )


@partial(
    jax.jit, static_argnames=("model", "full_cov", "store_predictions", "return_carry", "unroll", "block", "fused")
)
def _run(
    model, params, flight, x0, P0, full_cov, store_predictions, since0, t_next, return_carry, unroll, block, fused
):
    """:func:`run`, jitted; ``fused`` (static) is its ``products == "fused"``."""
    if t_next is None:
        dt = step_lengths(flight.t).astype(x0.dtype)
    else:
        tt = jnp.concatenate([flight.t, jnp.asarray(t_next, flight.t.dtype)[None]])
        dt = jnp.diff(tt).astype(x0.dtype)
    u = jnp.concatenate([flight.accel, flight.gyro], axis=-1).astype(x0.dtype)
    anchors = flight.anchors.astype(x0.dtype)
    lever = jnp.zeros(3, x0.dtype) if flight.lever_arm is None else flight.lever_arm.astype(x0.dtype)
    lever = jnp.broadcast_to(lever, anchors.shape)

    use_height = flight.height is not None and model.measure_height is not None
    T = flight.t.shape[0]
    hz = flight.height.astype(x0.dtype) if use_height else jnp.zeros(T, x0.dtype)
    hm = flight.height_mask if use_height else jnp.zeros(T, bool)
    use_zupt = flight.stationary is not None and model.measure_velocity is not None
    st = flight.stationary if use_zupt else jnp.zeros(T, bool)
    use_sd = flight.range_sd is not None  # static switch, like the heights
    rsd = flight.range_sd if use_sd else jnp.zeros((T, 0), x0.dtype)
    moving = flight.anchor_track is not None  # static switch: per-step anchor positions
    trk = flight.anchor_track.astype(x0.dtype) if moving else jnp.zeros((T, 0), x0.dtype)
    held = flight.imu_held is not None  # static switch: steps bridging an IMU gap
    hq = flight.imu_held.astype(x0.dtype) if held else jnp.zeros((T, 0), x0.dtype)
    # plug-in measurements (jaxnav.measurements), in a fixed order; static: their names
    rd = {} if flight.readings is None else dict(flight.readings)
    specs = tuple(lookup(name) for name in sorted(rd))
    # the zero-velocity update is a known state, not a sensor: never gated or reweighted
    zparams = params._replace(gate=jnp.asarray(jnp.inf, x0.dtype), huber_k=jnp.asarray(jnp.inf, x0.dtype))

    def anything_at(mk, hmk, sk, rk=None):  # whether a step has any reading (the static switches as below)
        a = jnp.any(mk, axis=-1)
        for spec in specs:
            a = a | rk[spec.name].mask
        if use_height:  # static switches: a flight without heights or rest steps keeps the old program
            a = a | hmk
        if use_zupt:
            a = a | sk
        return a

    def make_correct(red):  # red: the ReducedCov when P is carried as its reduced block, else None
        def correct(x, P, since, inp):
            """Steps 1–2 at one IMU step: ``(x, P, since, y, S, nis, ok, h_nis, h_ok, r_nis)``."""
            uk, dtk, zk, mk, hk, hmk, sk, sdk, ak = inp[:9]
            rk = inp[10]

            def measured(xPs):  # steps 1–2: range, height and zero-velocity updates, injection, recovery
                x, P, since = xPs
                x, P, y, S, nis, ok = update(
                    model,
                    params,
                    x,
                    P,
                    zk.astype(x.dtype),
                    mk,
                    ak if moving else anchors,
                    lever,
                    red,
                    sdk if use_sd else None,
                )
                h_ok = jnp.zeros((), bool)
                h_nis = jnp.zeros((), x.dtype)
                if use_height:  # the height sensor, after the ranges (static switch: no cost when absent)
                    sh = jnp.asarray(params.sigma_h, x.dtype)
                    x, P, _, _, h_nis, h_ok = scalar_update(
                        model, params, x, P, hk, hmk, model.measure_height(x), model.measure_height_jac(x), sh * sh, red
                    )
                if use_zupt:  # at rest: v = 0, one scalar update per axis (static switch)
                    sz = jnp.asarray(params.sigma_zupt, x.dtype)
                    for i in range(3):  # sequential: each axis at the state the previous one left
                        x, P, *_ = scalar_update(
                            model,
                            zparams,
                            x,
                            P,
                            jnp.zeros((), x.dtype),
                            sk,
                            model.measure_velocity(x)[i],
                            model.measure_velocity_jac(x)[i],
                            sz * sz,
                            red,
                        )
                r_nis, r_ok = {}, jnp.zeros((), bool)
                for spec in specs:  # plug-in measurements, each whitened into scalar updates
                    x, P, r_nis[spec.name], oki = plugin_update(model, params, spec, x, P, rk[spec.name], red)
                    r_ok = r_ok | oki
                xi, Pi = model.inject(x, P) if red is None else red.inject(x, P)
                any_ok = (jnp.any(ok) | h_ok | sk) if use_zupt else (jnp.any(ok) | h_ok)
                any_ok = any_ok | r_ok
                x = jnp.where(any_ok, xi, x)
                P = jnp.where(any_ok, Pi, P)
                P, since = _recover(params, P, since, jnp.any(mk), jnp.any(ok), dtk)
                return x, P, since, y, S, nis, ok, h_nis, h_ok, r_nis

            def quiet(xPs):  # nothing measured: K = 0 everywhere, no injection, no recovery, clock runs
                x, P, since = xPs
                z = jnp.zeros(mk.shape, x.dtype)
                return (
                    x,
                    P,
                    since + dtk,
                    z,
                    z,
                    z,
                    jnp.zeros(mk.shape, bool),
                    jnp.zeros((), x.dtype),
                    jnp.zeros((), bool),
                    {s.name: jnp.zeros((s.dim,), x.dtype) for s in specs},
                )

            # Steps without any reading (9 in 10 at 100 Hz IMU / 10 Hz UWB) skip steps 1–2 exactly.  A
            # real branch for one flight or a vmap over parameters only; where the flights (so the
            # masks) are batched, vmap turns it into a select of both branches.
            return jax.lax.cond(anything_at(mk, hmk, sk, rk), measured, quiet, (x, P, since))

        return correct

    def outputs(red, x, P, y, S, nis, ok, h_nis, h_ok, xp, Pp, F, r_nis=None):
        full, P_diag = (
            ((lambda M: M), jnp.diagonal(P)) if red is None else (red.expand_cov, red.expand(jnp.diagonal(P)))
        )
        healthy = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(P))
        out = dict(
            x=x,
            P_diag=P_diag,
            position=model.position(x),
            innovation=y,
            innovation_var=S,
            nis=nis,
            accepted=ok,
            healthy=healthy,
            height_nis=h_nis,
            height_accepted=h_ok,
        )
        if specs:
            out["reading_nis"] = r_nis
        if full_cov is True:
            out["P"] = full(P)
        elif full_cov:
            a, b = full_cov
            out["P"] = full(P)[a:b, a:b]
        if store_predictions:
            out.update(x_pred=xp, P_pred=full(Pp), F=F)
        return out

    def make_step(red):
        correct = make_correct(red)
        # fused products from the model's factors, where it has them (the reduced block or eskf's)
        has_factors = (red.factors is not None) if red is not None else model.factors_ok()

        def step(carry, inp):
            x, P, since = carry
            uk, dtk = inp[0], inp[1]
            x, P, since, y, S, nis, ok, h_nis, h_ok, r_nis = correct(x, P, since, inp)
            # a held IMU sample (a step bridging a gap in the log) is no measurement: its white
            # noise densities are raised to those of the unknown motion (Flight.imu_held)
            xp, Pp, F = predict_step(x, P, uk, dtk, held_params(params, inp[9]) if held else params)
            return (xp, Pp, since), outputs(red, x, P, y, S, nis, ok, h_nis, h_ok, xp, Pp, F, r_nis)

        def predict_step(x, P, uk, dtk, params):
            factors = prediction_factors(model, params, red) if fused and has_factors else None
            if factors is not None:
                xp = model.transition(x, uk, dtk, params)
                top, phi, gqg = factors(x, uk, dtk)
                Pp = _sym(predict_split(top, phi, P, gqg, fused=True))
                F = model.jacobians(x, uk, dtk, params)[0] if store_predictions else None
            elif red is None:
                xp, Pp, F = predict(model, params, x, P, uk, dtk)
            else:  # the reduced block: the prediction on it, the outputs expanded to n_err
                xp = model.transition(x, uk, dtk, params)
                Pp = _sym(red.predict_cov(x, uk, dtk, params, P))
                F = model.jacobians(x, uk, dtk, params)[0] if store_predictions else None
            return xp, Pp, F

        # reverse mode: rematerialise each step's intermediates from its carry (saving only the
        # small dots) instead of stacking them for the whole scan.  No effect on a forward run;
        # the gradient is the same and ~30 % faster on a CPU, the residuals staying in cache
        return jax.checkpoint(step, policy=_STEP_REMAT)

    def make_block(red):
        """One block of L steps whose readings are all at its first step (else the steps one by
        one): the update at step 0, the nominal chain x_0 … x_L, the prediction factors of all L
        steps at once (``vmap``, off the serial chain), then the covariance chain on them."""
        correct, step = make_correct(red), make_step(red)
        factors = prediction_factors(model, params, red)

        def fast(carry, inp):
            x, P, since = carry
            ub, dtb = inp[0], inp[1]
            x, P, since, y, S, nis, ok, h_nis, h_ok, _ = correct(
                x, P, since, jax.tree_util.tree_map(lambda a: a[0], inp)
            )
            since = since + jnp.sum(dtb[1:])  # the quiet steps' clock
            xL, xb = jax.lax.scan(lambda xk, i: (model.transition(xk, i[0], i[1], params), xk), x, (ub, dtb))
            fac = jax.vmap(factors)(xb, ub, dtb)
            PL, Pb = jax.lax.scan(lambda Pk, f: (_sym(predict_split(f[0], f[1], Pk, f[2], fused=True)), Pk), P, fac)
            L = dtb.shape[0]

            def first_row(v):  # step 0's reading, zeros at the quiet steps
                return jnp.concatenate([v[None], jnp.zeros((L - 1,) + v.shape, v.dtype)])

            xp = jnp.concatenate([xb[1:], xL[None]])
            Pp = jnp.concatenate([Pb[1:], PL[None]])
            F = (
                jax.vmap(lambda a, b, c: model.jacobians(a, b, c, params)[0])(xb, ub, dtb)
                if store_predictions
                else None
            )
            out = jax.vmap(lambda *a: outputs(red, *a), in_axes=(0,) * 10 + (None if F is None else 0,))(
                xb,
                Pb,
                first_row(y),
                first_row(S),
                first_row(nis),
                first_row(ok),
                first_row(h_nis),
                first_row(h_ok),
                xp,
                Pp,
                F,
            )
            return (xL, PL, since), out

        fast = jax.checkpoint(fast, policy=_STEP_REMAT)  # as the steps (see make_step)

        def slow(carry, inp):
            return jax.lax.scan(step, carry, inp, unroll=unroll)

        def blk(carry, inp):
            quiet_after = ~jnp.any(anything_at(inp[3], inp[5], inp[6])[1:])
            return jax.lax.cond(quiet_after, fast, slow, carry, inp)

        return blk

    since0 = jnp.zeros((), x0.dtype) if since0 is None else jnp.asarray(since0, x0.dtype)
    xs = (u, dt, flight.ranges, flight.range_mask, hz, hm, st, rsd, trk, hq, rd)
    red = model.reduced if model.reduced_ok() else None
    if held or specs:
        block = None  # the blocked path's covariance chain has no held steps nor plug-in readings
    tm = jax.tree_util.tree_map
    pieces = []  # per-step outputs of consecutive pieces of the flight, concatenated at the end
    carry, k = (x0, P0, since0), 0
    if red is not None and T >= 2:
        # the first step on the full P0 (any P0); its prediction leaves P in reduced form, and the
        # other steps carry the reduced block only (exact: P is zero outside it)
        (x1, P1, s1), out0 = make_step(None)((x0, P0, since0), tm(lambda a: a[0], xs))
        pieces.append(tm(lambda a: a[None], out0))
        carry, k = (x1, red.take_cov(P1), s1), 1
    elif red is not None:
        red = None  # a one-step flight: the full P throughout
    if block is not None and (red is None or red.factors is not None) and int(block[0]) > 1:
        L, first = int(block[0]), int(block[1])
        first = first if first >= k else first + L * (-(-(k - first) // L))  # keep the alignment
        nb = max(0, (T - first) // L)
        if nb > 0:
            if first > k:  # the steps before the first block, one by one
                carry, out = jax.lax.scan(make_step(red), carry, tm(lambda a: a[k:first], xs), unroll=unroll)
                pieces.append(out)
            bx = tm(lambda a: a[first : first + nb * L].reshape((nb, L) + a.shape[1:]), xs)
            carry, out = jax.lax.scan(make_block(red), carry, bx)
            pieces.append(tm(lambda a: a.reshape((nb * L,) + a.shape[2:]), out))
            k = first + nb * L
    if k < T:  # the (remaining) steps one by one
        carry, out = jax.lax.scan(make_step(red), carry, tm(lambda a: a[k:], xs), unroll=unroll)
        pieces.append(out)
    out = pieces[0] if len(pieces) == 1 else tm(lambda *a: jnp.concatenate(a), *pieces)
    if red is not None:
        carry = (carry[0], red.expand_cov(carry[1]), carry[2])
    return (Estimates(**out), carry) if return_carry else Estimates(**out)


def auto_block(flight: Flight, min_len: int = 4, min_fast: float = 0.75) -> tuple | None:
    """The ``block`` argument of :func:`run` for a flight, chosen on the host from its masks.

    L is the most common number of IMU steps between range epochs, ``first`` the first epoch;
    returns ``(L, first)`` when ``L ≥ min_len`` and at least ``min_fast`` of the blocks from
    ``first`` on have all their readings (ranges, height, rest) at their first step, else None
    (also for a flight whose masks are traced, e.g. inside ``jit`` or ``vmap``).  Any choice gives
    the same estimates to rounding; this one only decides how fast the run is.  The blocked path
    compiles a second program (a few seconds), which pays for itself over repeated single runs of
    the same flight (benchmarks), not in one short run nor under a ``vmap`` (see :func:`run`).
    """
    masks = [flight.range_mask, flight.height_mask, flight.stationary]
    if any(isinstance(m, jax.core.Tracer) for m in masks):
        return None
    T = int(np.shape(flight.t)[0])
    ranges = np.asarray(flight.range_mask, bool).reshape(T, -1).any(axis=1)
    idx = np.flatnonzero(ranges)
    if idx.size < 2:
        return None
    L, first = int(np.argmax(np.bincount(np.diff(idx)))), int(idx[0])
    if L < min_len or (T - first) // L < 1:
        return None
    m = np.array(ranges, dtype=bool)
    for extra in masks[1:]:
        if extra is not None:
            m |= np.asarray(extra, bool).reshape(T)
    nb = (T - first) // L
    rel = np.flatnonzero(m[first : first + nb * L])
    slow = np.unique(rel[rel % L != 0] // L).size
    return (L, first) if 1.0 - slow / nb >= min_fast else None


def first_unhealthy(est: Estimates) -> int:
    """Index of the first step whose state or covariance is non-finite, or −1 if none."""
    bad = ~jnp.asarray(est.healthy)
    return int(jnp.argmax(bad)) if bool(jnp.any(bad)) else -1
