"""What a state model is: a value holding static functions, plus the numeric parameters it reads.

A :class:`Model` is closed over by the filter engine (never traced as data); a
:class:`FilterParams` is a pytree of arrays only, so ``jit``, ``vmap`` and ``grad`` act on it.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from jaxnav import rotation as rot
from jaxnav.mechanization import GRAVITY
from jaxnav.noise_model import ImuNoise, table1_mpu6000


class InitStd(NamedTuple):
    """Initial 1-σ uncertainties, each (3,): position [m], velocity [m/s], attitude [rad],
    accelerometer bias [m/s²], gyro bias [rad/s]."""

    pos: Array
    vel: Array
    att: Array
    acc_bias: Array
    gyr_bias: Array


def default_init_std(dtype=float) -> InitStd:
    """A broad start: 0.5 m, 0.2 m/s, 5° roll/pitch and 20° yaw, 0.1 m/s², 0.01 rad/s."""
    f = lambda *v: jnp.asarray(v, dtype=dtype)  # noqa: E731
    return InitStd(
        pos=f(0.5, 0.5, 0.5),
        vel=f(0.2, 0.2, 0.2),
        att=f(0.087, 0.087, 0.35),
        acc_bias=f(0.1, 0.1, 0.1),
        gyr_bias=f(0.01, 0.01, 0.01),
    )


class RangeParams(NamedTuple):
    """The UWB ranges' parameters (:data:`jaxnav.measurements.RANGE`).

    sigma_r : range noise 1-σ [m], scalar or (M,) per column.

    range_bias0 : 1-σ of the initial per-column (or shared) range bias [m] (bias models only).

    range_bias_rw : random-walk density of the range biases [m/√s] (0: random constants).

    range_bias_dev : 1-σ of the per-column deviations from the shared bias [m].
    """

    sigma_r: ArrayLike = 0.1
    range_bias0: ArrayLike = 0.3
    range_bias_rw: ArrayLike = 0.0
    range_bias_dev: ArrayLike = 0.1


class HeightParams(NamedTuple):
    """The height sensor's parameters (:data:`jaxnav.measurements.HEIGHT`).

    sigma_h : noise 1-σ [m] (used only when the flight carries heights).
    """

    sigma_h: ArrayLike = 0.05


class ZuptParams(NamedTuple):
    """The zero-velocity update's parameters (:data:`jaxnav.measurements.ZUPT`).

    sigma_zupt : 1-σ [m/s] of each velocity component at the steps the flight marks
        ``stationary`` (used only when it marks some).
    """

    sigma_zupt: ArrayLike = 0.01


class RobustParams(NamedTuple):
    """Gating, reweighting and re-acquisition (beyond the paper).

    gate : χ²(1) innovation gate on the normalised squared innovation (NIS) of the ranges and
        heights; ``inf`` disables.

    huber_k : Huber threshold on the normalised innovation ``|y|/√S``; a range or height beyond
        it has its R inflated by ``(|y|/√S)/k`` (its weight ``k/(|y|/√S)``); ``inf`` disables.

    recover_after : [s] when no range has been accepted for longer than this and the ranges of a
        step are all rejected, the position–velocity covariance is inflated (re-acquisition);
        ``inf`` disables.

    recover_inflate : variance factor of that inflation on the p, v block (σ × √factor).

    nlos_prob, nlos_mean, nlos_sd : the range error as a two-component mixture: with probability
        ``nlos_prob`` a non-line-of-sight range, longer by ``N(nlos_mean, nlos_sd²)`` [m]; each
        range update is then the moment-matched mixture of the two Kalman updates
        (:func:`jaxnav.kalman.mixture_gain`).  ``nlos_prob = None`` (default) disables it
        statically (nothing compiled); a value, even 0, compiles it under one ``lax.cond``.
    """

    gate: ArrayLike = float("inf")
    huber_k: ArrayLike = float("inf")
    recover_after: ArrayLike = float("inf")
    recover_inflate: ArrayLike = 100.0
    nlos_prob: ArrayLike | None = None
    nlos_mean: ArrayLike = 0.8
    nlos_sd: ArrayLike = 0.5


class _FilterParams(NamedTuple):
    noise: ImuNoise
    init: InitStd
    g0: Array
    ranges: RangeParams
    robust: RobustParams
    height: HeightParams = HeightParams()
    zupt: ZuptParams = ZuptParams()


#: the groups of :class:`FilterParams` whose fields are also read and replaced by their own names
PARAM_GROUPS = ("ranges", "robust", "height", "zupt")
_GROUP_OF: dict[str, str] = {
    **dict.fromkeys(RangeParams._fields, "ranges"),
    **dict.fromkeys(RobustParams._fields, "robust"),
    **dict.fromkeys(HeightParams._fields, "height"),
    **dict.fromkeys(ZuptParams._fields, "zupt"),
}


class FilterParams(_FilterParams):
    """Numeric parameters of a filter run (arrays only), nested by concern.

    noise : IMU noise (σ_w, σ_b, τ_b per axis, eqs 18–22, 76–79; see :mod:`jaxnav.noise_model`
        for units).

    init : initial uncertainties (:class:`InitStd`).

    g0 : gravity magnitude [m/s²].

    ranges : :class:`RangeParams` (σ_r, range-bias priors).  height : :class:`HeightParams`.
    zupt : :class:`ZuptParams`.  robust : :class:`RobustParams` (χ² gate, Huber, re-acquisition,
    LOS / NLOS mixture).

    Each group's fields are also attributes of the parameters (``params.sigma_r`` is
    ``params.ranges.sigma_r``), and ``_replace`` takes them by name (``params._replace(gate=9.0)``
    replaces ``params.robust.gate``): a parameter has one place, and one name, which is also its
    name in :mod:`jaxnav.sweep` and :mod:`jaxnav.tune`.
    """

    __slots__ = ()

    def _replace(self, **kw) -> FilterParams:  # type: ignore[override]
        own = {k: v for k, v in kw.items() if k in _FilterParams._fields}
        for k in kw:
            if k not in own and k not in _GROUP_OF:
                raise TypeError(f"FilterParams has no parameter {k!r}")
        for g in PARAM_GROUPS:
            sub = {k: v for k, v in kw.items() if _GROUP_OF.get(k) == g}
            if sub:
                own[g] = own.get(g, getattr(self, g))._replace(**sub)
        return FilterParams(*_FilterParams._replace(self, **own))

    @property
    def sigma_r(self) -> ArrayLike:
        """``ranges.sigma_r``."""
        return self.ranges.sigma_r

    @property
    def range_bias0(self) -> ArrayLike:
        """``ranges.range_bias0``."""
        return self.ranges.range_bias0

    @property
    def range_bias_rw(self) -> ArrayLike:
        """``ranges.range_bias_rw``."""
        return self.ranges.range_bias_rw

    @property
    def range_bias_dev(self) -> ArrayLike:
        """``ranges.range_bias_dev``."""
        return self.ranges.range_bias_dev

    @property
    def gate(self) -> ArrayLike:
        """``robust.gate``."""
        return self.robust.gate

    @property
    def huber_k(self) -> ArrayLike:
        """``robust.huber_k``."""
        return self.robust.huber_k

    @property
    def recover_after(self) -> ArrayLike:
        """``robust.recover_after``."""
        return self.robust.recover_after

    @property
    def recover_inflate(self) -> ArrayLike:
        """``robust.recover_inflate``."""
        return self.robust.recover_inflate

    @property
    def nlos_prob(self) -> ArrayLike | None:
        """``robust.nlos_prob``."""
        return self.robust.nlos_prob

    @property
    def nlos_mean(self) -> ArrayLike:
        """``robust.nlos_mean``."""
        return self.robust.nlos_mean

    @property
    def nlos_sd(self) -> ArrayLike:
        """``robust.nlos_sd``."""
        return self.robust.nlos_sd

    @property
    def sigma_h(self) -> ArrayLike:
        """``height.sigma_h``."""
        return self.height.sigma_h

    @property
    def sigma_zupt(self) -> ArrayLike:
        """``zupt.sigma_zupt``."""
        return self.zupt.sigma_zupt


def default_params(
    sigma_r: float = 0.1, noise: ImuNoise | None = None, gate: float = jnp.inf, init: InitStd | None = None
) -> FilterParams:
    """Table 1 noise (τ_b = 100 s), σ_r = 0.1 m, the broad initial uncertainty, no gating."""
    return FilterParams(
        noise=table1_mpu6000() if noise is None else noise,
        init=default_init_std() if init is None else init,
        g0=jnp.asarray(GRAVITY),
        ranges=RangeParams(sigma_r=jnp.asarray(sigma_r, dtype=float)),
        robust=RobustParams(gate=jnp.asarray(gate, dtype=float)),
    )


class Structure(NamedTuple):
    """The optional structured-covariance hook of a :class:`Model`: faster forms of the engine's
    dense covariance formulas, the same matrices to rounding.

    Attributes
    ----------
    dims : tuple
        ``(dim, n_err)`` of the model it was written for.
    predict_cov : callable
        ``predict_cov(x, u, dt, params, P, C=None) -> (P1, FC)``: ``P1 = F P Fᵀ + G Q Gᵀ``
        (eq 59) from the block structure of F and G, and ``FC = F C`` for a cross-covariance C
        (n_err, k) with states outside the model (None without C), so that combinators can
        compose it.
    reset_block : callable or None
        ``reset_block(x, dx) -> (s, J_b)``: ``reset_jac`` is the identity except the square block
        ``[s:s+k, s:s+k] = J_b`` (so ``J P Jᵀ`` touches k rows and columns only).
    factors : callable or None
        ``factors(x, u, dt, params) -> (top, phi, GQG)`` with ``predict_cov(..., P)[0] ==
        predict_split(top, phi, P, GQG)``: the prediction's factors, independent of P, from
        which the engine writes a single run's fused products.
    reduced : ReducedCov or None
        For models whose covariance after any prediction lives on a fixed subset of its rows and
        columns (zero elsewhere): the engine then carries only that block.
    """

    dims: tuple
    predict_cov: Callable
    reset_block: Callable | None = None
    factors: Callable | None = None
    reduced: ReducedCov | None = None


class Term(NamedTuple):
    """A state model's own part of a sensor's prediction: states it carries for that sensor (a
    range bias, a sensor delay) or a transform of its reading (a height noise that grows).

    Attributes
    ----------
    kind : str
        The :class:`~jaxnav.measurements.Measurement` name it applies to (``"range"``, ``"height"``…).
    apply : callable
        ``apply(x, aux, h, H) -> (h, H)``: the prediction (d,) and its Jacobian (d, n_err) with the
        term applied, from those of the sensor alone (or of the terms before it); ``aux`` is the
        reading's auxiliary data (the ranges: ``(anchor (3,), lever (3,), column)``; None for the
        height and the zero-velocity update).
    """

    kind: str
    apply: Callable


class Model(NamedTuple):
    """A state model: every function is pure; ``x`` is the (n,) state, ``u = [a_m, w_m]`` (6,).

    Its functions::

        transition(x, u, dt, params) -> x'                       discrete f (eq 50)
        transition_noise(x, u, w, dt, params) -> x'              f with process noise w (m,) entering
                                                                 as the model declares (G = ∂/∂w at 0)
        jacobians(x, u, dt, params) -> (F (n, n), G (n, m))       analytic ∂f/∂x, ∂f/∂w (eq 53)
        process_cov(params, dt) -> Q (m, m)                        covariance of w (eqs 78–79)
        inject(x, P) -> (x, P)                                     after an update (Algorithm 1, 7–8)
        inject_jac(x) -> J (n, n)                                  ∂inject/∂x, applied as J P Jᵀ
        init(params, p0, v0, q0) -> (x0, P0)
        position(x) -> (3,) [m], velocity(x) -> (3,) [m/s] (navigation frame),
        attitude(x) -> (4,) body-to-navigation quaternion
        nav_jac(x) -> (Jp (3, n_err), Jv (3, n_err), Jq (4, n_err))
                                                                 ∂(p, v, q)(x ⊞ δ)/∂δ at δ = 0

    A model knows no sensor: every measurement (:mod:`jaxnav.measurements`: the ranges, the height,
    the zero-velocity update, a position fix, a user's own) predicts its reading from the
    navigation state ``(p, v, q)`` and gets its ``H`` by the chain rule through ``nav_jac``.

    Error-state models (covariance on a tangent space of dimension ``err_dim`` < ``dim``) also give
    ``boxplus(x, dx) -> x`` (the retraction used by the update, ``x ⊞ K y``), ``boxminus(x1, x0) -> dx``
    and ``reset_jac(x, dx) -> J`` (the reset applied to P after an injection, ``P ← J P Jᵀ``).  For
    additive models these default to ``+``, ``−`` and the identity; F, G, H are then Jacobians with
    respect to the error ``dx`` and the checker differentiates through ``⊞``/``⊟``.

    blocks : (name, start, stop) of each state block, for reports and the Jacobian checker.

    noise_blocks : (name, start, stop) of each block of the noise vector w.

    terms : the model's own parts of sensor predictions (:class:`Term`), applied in order after
    the sensor's: the states a combinator appends for a sensor (:mod:`jaxnav.models.augment`).

    structure : the one optional speed hook, a :class:`Structure` (the engine's dense formulas are
    the reference and the fallback).  It is written for this model; a combinator that changes the
    state, the transition or the injection gives its own or None (the engine checks only that its
    ``dims`` are the model's).
    """

    name: str
    dim: int
    noise_dim: int
    blocks: tuple
    noise_blocks: tuple
    transition: Callable
    transition_noise: Callable
    jacobians: Callable
    process_cov: Callable
    inject: Callable
    inject_jac: Callable
    init: Callable
    position: Callable
    velocity: Callable
    attitude: Callable
    nav_jac: Callable
    err_dim: int = -1
    boxplus: Callable | None = None
    boxminus: Callable | None = None
    reset_jac: Callable | None = None
    terms: tuple = ()
    structure: Structure | None = None

    def structured(self) -> Structure | None:
        """The model's :class:`Structure` where its ``dims`` are the model's, else None."""
        st = self.structure
        return st if st is not None and st.dims == (self.dim, self.n_err) else None

    @property
    def n_err(self) -> int:
        """Dimension of the covariance (``dim`` for additive models)."""
        return self.dim if self.err_dim < 0 else self.err_dim

    def plus(self, x, dx):
        """``x ⊞ dx`` (``x + dx`` for additive models)."""
        return x + dx if self.boxplus is None else self.boxplus(x, dx)

    def minus(self, x1, x0):
        """``x1 ⊟ x0`` (``x1 − x0`` for additive models)."""
        return x1 - x0 if self.boxminus is None else self.boxminus(x1, x0)


class ReducedCov(NamedTuple):
    """The covariance of a model on the r rows/columns that its prediction can make non-zero.

    If ``P`` is zero outside those rows and columns ("reduced form"), so are the scalar updates'
    ``P − K bᵀ − b Kᵀ + S K Kᵀ`` (``b = P Hᵀ`` vanishes there for *any* H), the injection and the
    prediction; the engine then carries the (r, r) block ``core`` alone, exactly.

    take(v (n,)) -> (r,);  expand(v (r,)) -> (n,) zero-padded;  take_cov(P) -> core (r, r);
    expand_cov(core) -> (n, n);  predict_cov(x, u, dt, params, core) -> core1 (that block of
    ``F P Fᵀ + G Q Gᵀ``, before symmetrisation);  inject(x, core) -> (x, core) (``T P Tᵀ``).
    factors(x, u, dt, params) -> (top, phi, GQG) : optional, the prediction's factors, with
    ``predict_cov(x, u, dt, params, core) == predict_split(top, phi, core, GQG)`` (for the fused
    products of a single run).

    A model with this block gives its ``init`` covariance in reduced form: the sweeps and the
    tuning start the engine from it on the block (``p0_reduced`` of :func:`jaxnav.filter.run`).
    """

    dim: int
    take: Callable
    expand: Callable
    take_cov: Callable
    expand_cov: Callable
    predict_cov: Callable
    inject: Callable
    factors: Callable | None = None


#: [s] the shortest step a white-noise density is discretised over: a zero-length step (two
#: readings of one column at one stamp, :func:`jaxnav.flight.reading_grid`) has ``G = 0`` on the
#: white terms, and the floor keeps its ``σ_w²/Δt`` finite so that ``0 · σ_w²/Δt`` is 0, not NaN
MIN_WHITE_DT = 1e-6


def white_dt(dt):
    """``max(dt, MIN_WHITE_DT)``: the step of the white-noise terms ``σ_w²/Δt`` (eq 20)."""
    return jnp.maximum(dt, MIN_WHITE_DT)


def predict_split(top: Array, phi: Array, P: Array, GQG: Array, fused: bool = False) -> Array:
    """``Φ P Φᵀ + Γ Q Γᵀ`` for ``Φ = [[Φ_t], [0, diag(φ)]]`` (eq 59): the first r rows ``Φ_t``
    (r, n) couple the states, the last n − r rows (the Gauss–Markov biases, eqs 76–77) only scale
    their own state by ``φ`` (n − r,).  Two (r, n) products instead of two (n, n) ones; ``GQG``
    (n, n) is the noise term, given.  A dense ``F P Fᵀ + G Q Gᵀ`` is the case r = n (φ empty).

    ``fused`` writes the two products as multiply-reduces, which XLA fuses with their neighbours:
    faster for one run on a CPU (a dot's fixed cost outweighs its flops at n ≤ 26), slower under
    ``vmap`` (a batched dot beats the broadcast); see ``products`` of :func:`jaxnav.filter.run`."""
    r = top.shape[0]
    if fused:
        A = jnp.sum(top[:, :, None] * P[None, :, :], axis=1)
        AT = jnp.sum(A[:, None, :] * top[None, :, :], axis=2)
    else:
        A = top @ P
        AT = A @ top.T
    tb = A[:, r:] * phi  # Φ_t P Φ_bᵀ with Φ_b = [0, diag(φ)]
    return (
        jnp.concatenate(
            [jnp.concatenate([AT, tb], axis=1), jnp.concatenate([tb.T, P[r:, r:] * jnp.outer(phi, phi)], axis=1)]
        )
        + GQG
    )


def selection_nav_jac(p: slice, v: slice, q: slice, n_err: int) -> Callable:
    """``nav_jac`` of a model whose error state holds p, v and q itself at ``p``, ``v``, ``q``
    (additive models: ``x ⊞ δ = x + δ``): rows of the identity (n_err,)."""

    def nav_jac(x):
        eye = jnp.eye(n_err, dtype=x.dtype)
        return eye[p], eye[v], eye[q]

    return nav_jac


def quat_cov_from_att(q: Array, att_std: Array) -> Array:
    """4×4 covariance of q for attitude 1-σ ``att_std`` [rad] about the body axes (right-perturbed)."""
    X = rot.xi_matrix(q)  # ∂(q ⊗ q{θ})/∂θ at θ = 0 is ½ L(q)[:, 1:] = Q(q) (eq 29)
    return X @ jnp.diag(att_std**2) @ X.T
