"""The paper's 26-state two-level error model (Section 3.3.2, eqs 63–88, Appendix A, Algorithm 1).

State (eq 63), shape (26,)::

    x = [p (3), v (3), q (4), δp (3), δv (3), δq (4), δa (3), δw (3)]

Transition (``u = [a_m, w_m]``; ``C = C(q)`` of eq 26, ``Ω`` eq 28, ``Q(q)`` eq 29):

* nominal p, v, q: eqs 70–72 driven by ``a_m + δa``, ``w_m + δw``;
* ``δv_k = δv + (∂C/∂q · a_m) Δt δq + C δa Δt``            (eq 74)
* ``δp_k = δp + ½ (δv + δv_k) Δt``                          (eq 73)
* ``δq_k = δq + (Ω(w_m) δq + Q(q) δw) Δt``                  (eq 75, corrected — see below)
* ``δa_k = (1 − Δt/τ_b,a) δa``, ``δw_k = (1 − Δt/τ_b,w) δw`` (eqs 76–77)

Deviations from the printed paper (each one needed for the model to work at all):

1. **Eq 75 / Appendix A F_66, F_68.**  Printed: ``δq_k = Q(q) δw + Ω(w_m) δq``, i.e.
   ``F_66 = Ω(w_m)``, ``F_68 = Q(q)``.  Without the identity and Δt this is not a discretisation of
   eq 69 (δq would be multiplied by a matrix of norm ~|w|/2 every step and vanish or explode).
   Euler discretisation of eq 69 gives ``F_66 = I + Ω(w_m) Δt``, ``F_68 = Q(q) Δt``, used here.
2. **Appendix A F_78.**  Printed ``F_78 = I − Δt/τ_b,a``; eq 81 has no F_78 block but an F_88, and
   eq 77 gives ``F_88 = I − Δt/τ_b,w``.  F_78 is a typo for F_88.
3. **The zero blocks of eq 81.**  The trapezoid of eqs 70 and 73 makes p depend on q and δa (and
   δp on δq, δa, q) at order Δt²; eq 81 drops these (F_13, F_17, F_43, F_46, F_47 = 0) and also
   omits the second-order couplings of eqs 74–75 on the nominal q (F_63, F_53).  We keep the
   exact Jacobian of eqs 70–77, so that F is what ``jax.jacfwd`` of the transition gives.
4. **Algorithm 1, step 7 writes ``q ⊗ δq``**, but δq is defined additively (eq 33, ``q = q_m + δq``)
   and linearised additively (eqs 42–44), so δq ≈ 0, and ``q ⊗ 0 = 0`` would annihilate the
   attitude.  We inject additively, ``q ← (q + δq)/|q + δq|``.
5. **∂g/∂p = 0** (constant gravity over a room), in eqs 68/74.

Two configurations (:class:`TwoLevelConfig`):

* ``verbatim`` — as written: nominal driven by the corrected IMU (eqs 71–72), the lumped noise of
  eqs 78–79 entering δa, δw through ``G = I Δt`` (eq 82), and step 7 injecting the error states into
  the nominal after each update while keeping them in the state (step 8).  Step 8 keeps δp, δv, δq
  after they have been added to p, v, q, so the same error is injected again at every later update,
  and the covariance never learns of it: on the simulated flights this diverges within ~10 s.
* ``paper`` — ``verbatim`` with δp, δv, δq reset to zero after the injection (``P ← T P Tᵀ``): the
  smallest change that works.  The bias estimate still drives both the nominal (eq 71) and δv
  (eq 74), i.e. it is counted twice; the filter compensates by estimating half the bias.
* ``sound`` — the same 26-state vector made consistent: the nominal is driven by the raw IMU (the
  bias acts once, through eqs 74–75), IMU white noise enters through the inputs (σ_w²/Δt, eq 20) and
  bias increments through δa, δw (Δt·σ_b², eq 19), and after every step the error is injected and
  reset to zero with the reset Jacobian applied to P (``P ← T P Tᵀ``).  Then δp, δv, δq are identically
  zero with zero covariance: the 26-state vector is redundant (rank ≤ 16), which is why the
  error-state filter keeps the covariance on the tangent space instead.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxnav import rotation as rot
from jaxnav.mechanization import gravity_vector, ins_jacobians, ins_step, normalize_jacobian
from jaxnav.models.base import (
    FilterParams,
    Model,
    ReducedCov,
    Structure,
    predict_split,
    quat_cov_from_att,
    selection_nav_jac,
    white_dt,
)
from jaxnav.noise_model import gm_phi

P, V, Q = slice(0, 3), slice(3, 6), slice(6, 10)
DP, DV, DQ = slice(10, 13), slice(13, 16), slice(16, 20)
DA, DW = slice(20, 23), slice(23, 26)
BLOCKS = (
    ("p", 0, 3),
    ("v", 3, 6),
    ("q", 6, 10),
    ("dp", 10, 13),
    ("dv", 13, 16),
    ("dq", 16, 20),
    ("da", 20, 23),
    ("dw", 23, 26),
)
N = 26


class TwoLevelConfig(NamedTuple):
    """Static switches of the two-level model (hashable; closed over, never traced).

    bias_in_nominal : drive p, v, q with ``a_m + δa``, ``w_m + δw`` (eqs 71–72) rather than raw IMU.

    reset : inject and zero δp, δv, δq after every step, with ``P ← T P Tᵀ``.

    noise : ``"paper"`` (eqs 78–79 lumped noise through G = IΔt, eq 82) or ``"split"``
        (white noise σ_w²/Δt through the IMU inputs, bias increments Δt σ_b² into δa, δw).
    """

    bias_in_nominal: bool = False
    reset: bool = True
    noise: str = "split"

    @staticmethod
    def verbatim() -> "TwoLevelConfig":
        """Exactly as printed (errors kept after injection, step 8): diverges — see docs/paper_notes.md."""
        return TwoLevelConfig(bias_in_nominal=True, reset=False, noise="paper")

    @staticmethod
    def paper() -> "TwoLevelConfig":
        """As printed, with the one change needed to work: reset δp, δv, δq after injection."""
        return TwoLevelConfig(bias_in_nominal=True, reset=True, noise="paper")

    @staticmethod
    def sound() -> "TwoLevelConfig":
        return TwoLevelConfig(bias_in_nominal=False, reset=True, noise="split")


def _inputs(x, u, cfg):
    a_m, w_m = u[:3], u[3:]
    if cfg.bias_in_nominal:
        return a_m + x[DA], w_m + x[DW]
    return a_m, w_m


def _raw_transition(x, u, dt, params, cfg, w=None):
    """Eqs 70–77; ``w`` is the process noise as it enters the model (see ``G``)."""
    if w is not None and cfg.noise != "paper":
        u = u + w[:6]
    a_m, w_m = u[:3], u[3:]
    a_n, w_n = _inputs(x, u, cfg)
    q = x[Q]
    p1, v1, q1 = ins_step(x[P], x[V], q, a_n, w_n, dt, gravity_vector(params.g0, x.dtype))
    dq, da, dw = x[DQ], x[DA], x[DW]
    dv1 = x[DV] + rot.matvec(rot.d_rotate_dq(q, a_m), dq) * dt + rot.rotate(q, da) * dt  # eq 74
    dp1 = x[DP] + 0.5 * (x[DV] + dv1) * dt  # eq 73
    dq1 = dq + (rot.matvec(rot.omega_matrix(w_m), dq) + rot.matvec(rot.xi_matrix(q), dw)) * dt  # eq 75 (corrected)
    n = params.noise
    da1 = gm_phi(n.tau_b_acc, dt) * da  # eq 76
    dw1 = gm_phi(n.tau_b_gyr, dt) * dw  # eq 77
    if w is not None:
        if cfg.noise == "paper":  # eq 82: the lumped w̄ enters through G = I·Δt
            da1, dw1 = da1 + w[0:3] * dt, dw1 + w[3:6] * dt
        else:  # bias increments, eqs 19, 76–77
            da1, dw1 = da1 + w[6:9], dw1 + w[9:12]
    return jnp.concatenate([p1, v1, q1, dp1, dv1, dq1, da1, dw1])


def _jac_blocks(x, u, dt, params, cfg) -> dict:
    """The non-trivial blocks of F and G of eqs 70–77 (before the reset), shared by the dense
    assembly (:func:`_raw_jacobians`) and the reduced one (:func:`_reduced_phi_gamma`).

    Keys (shapes): ``dp_dq``, ``dv_dq`` (3, 4) nominal p, v on q; ``dp_da``, ``dv_da`` (3, 3) nominal
    on δa (``bias_in_nominal`` only, else None); ``dq_dq`` (4, 4), ``dq_dw`` (4, 3) nominal q (the
    latter ``bias_in_nominal`` only); ``ev_q`` (3, 4), ``ev_dq`` (3, 4), ``ev_da`` (3, 3) δv (eq 74);
    ``eq_q``, ``eq_dq`` (4, 4), ``eq_dw`` (4, 3) δq (eq 75 corrected); ``phi_a``, ``phi_w`` scalars
    (eqs 76–77); for G (``noise="split"``): ``g_pa``, ``g_va`` (3, 3) nominal p, v on the accel
    noise, ``g_qw`` (4, 3) nominal q on the gyro noise, ``g_ea`` (3, 3) δv on the accel noise, ``g_eq``
    (4, 3) δq on the gyro noise.  δp rows are ``½ Δt`` times the δv rows (eq 73).
    """
    dtype = x.dtype
    a_m, w_m = u[:3], u[3:]
    a_n, w_n = _inputs(x, u, cfg)
    q, dq, da, dw = x[Q], x[DQ], x[DA], x[DW]
    J = ins_jacobians(q, a_n, w_n, dt)
    bn = cfg.bias_in_nominal  # F_27, F_38 (+ F_17)
    n = params.noise
    b = dict(
        # nominal (eqs 70–72): F_22, F_23, F_33 (+ F_13, the Δt² trapezoid term)
        dp_dq=0.5 * dt * J.dv_dq,
        dv_dq=J.dv_dq,
        dq_dq=J.dq_dq,
        dp_da=0.5 * dt * J.dv_da if bn else None,
        dv_da=J.dv_da if bn else None,
        dq_dw=J.dq_dw if bn else None,
        # δv (eq 74): F_55, F_56, F_57 and the second-order coupling to q
        ev_q=(rot.d_rotate_dq(dq, a_m) + rot.d_rotate_dq(q, da)) * dt,
        ev_dq=rot.d_rotate_dq(q, a_m) * dt,
        ev_da=rot.rotation_matrix(q) * dt,
        # δq (eq 75 corrected): F_66 = I + Ω(w_m)Δt, F_68 = Q(q)Δt, and ∂(Q(q)δw)/∂q = Ω(δw)
        eq_q=rot.omega_matrix(dw) * dt,
        eq_dq=jnp.eye(4, dtype=dtype) + rot.omega_matrix(w_m) * dt,
        eq_dw=rot.xi_matrix(q) * dt,
        # mechanism error model (eqs 76–77): F_77, F_88 (Appendix A's "F_78" is F_88)
        phi_a=gm_phi(n.tau_b_acc, dt) * jnp.ones((), dtype),
        phi_w=gm_phi(n.tau_b_gyr, dt) * jnp.ones((), dtype),
    )
    if cfg.noise != "paper":
        eye3 = jnp.eye(3, dtype=dtype)
        # ∂f/∂a_m: nominal (eq 71) and δv (eq 74: (∂C/∂q · a_m) δq is linear in a_m)
        M = jnp.sum(rot.d_rotate_dq(jnp.broadcast_to(q, (3, 4)), eye3) * dq, axis=-1).T * dt  # M_ij = Σ_k D_jik δq_k
        # ∂f/∂w_m: nominal (eq 72) and δq (eq 75: Ω(w_m) δq = Q(δq) w_m)
        b.update(g_pa=0.5 * dt * J.dv_da, g_va=J.dv_da, g_qw=J.dq_dw, g_ea=M, g_eq=rot.xi_matrix(dq) * dt)
    return b


def _raw_jacobians(x, u, dt, params, cfg):
    """F (26, 26) and G (26, m) of eqs 70–77 (before the reset), assembled from their blocks by
    concatenation (one fused op rather than a chain of scatters)."""
    dtype = x.dtype
    b = _jac_blocks(x, u, dt, params, cfg)
    eye3 = jnp.eye(3, dtype=dtype)
    z = lambda r, c: jnp.zeros((r, c), dtype)  # noqa: E731
    o = lambda blk, r, c: z(r, c) if blk is None else blk  # noqa: E731
    rows = [  # columns: p, v, q, δp, δv, δq, δa, δw
        [eye3, eye3 * dt, b["dp_dq"], z(3, 3), z(3, 3), z(3, 4), o(b["dp_da"], 3, 3), z(3, 3)],
        [z(3, 3), eye3, b["dv_dq"], z(3, 3), z(3, 3), z(3, 4), o(b["dv_da"], 3, 3), z(3, 3)],
        [z(4, 3), z(4, 3), b["dq_dq"], z(4, 3), z(4, 3), z(4, 4), z(4, 3), o(b["dq_dw"], 4, 3)],
        # δp (eq 73): F_44, F_45 (+ ½Δt times the δv rows)
        [
            z(3, 3),
            z(3, 3),
            0.5 * dt * b["ev_q"],
            eye3,
            eye3 * dt,
            0.5 * dt * b["ev_dq"],
            0.5 * dt * b["ev_da"],
            z(3, 3),
        ],
        [z(3, 3), z(3, 3), b["ev_q"], z(3, 3), eye3, b["ev_dq"], b["ev_da"], z(3, 3)],
        [z(4, 3), z(4, 3), b["eq_q"], z(4, 3), z(4, 3), b["eq_dq"], z(4, 3), b["eq_dw"]],
        [z(3, 20), b["phi_a"] * eye3, z(3, 3)],
        [z(3, 23), b["phi_w"] * eye3],
    ]
    F = jnp.concatenate([jnp.concatenate(r, axis=1) for r in rows])

    if cfg.noise == "paper":  # eq 82: G = [0 … I Δt 0; 0 … 0 I Δt]ᵀ
        G = jnp.concatenate(
            [z(20, 6), jnp.concatenate([eye3 * dt, z(3, 3)], axis=1), jnp.concatenate([z(3, 3), eye3 * dt], axis=1)]
        )
    else:  # columns: accel noise, gyro noise, bias increments (eqs 19, 76–77)
        G = jnp.concatenate(
            [
                jnp.concatenate([b["g_pa"], z(3, 9)], axis=1),
                jnp.concatenate([b["g_va"], z(3, 9)], axis=1),
                jnp.concatenate([z(4, 3), b["g_qw"], z(4, 6)], axis=1),
                jnp.concatenate([0.5 * dt * b["g_ea"], z(3, 9)], axis=1),
                jnp.concatenate([b["g_ea"], z(3, 9)], axis=1),
                jnp.concatenate([z(4, 3), b["g_eq"], z(4, 6)], axis=1),
                jnp.concatenate([z(3, 6), eye3, z(3, 3)], axis=1),
                jnp.concatenate([z(3, 9), eye3], axis=1),
            ]
        )
    return F, G


def _reduced_phi_gamma(x, u, dt, params, cfg, Nq, q):
    """The reset transition and its noise on the KEEP rows and columns, straight from the blocks
    (no 26 × 26 F).

    ``Φ = (T F)[KEEP, KEEP]`` has the form ``[[Φ_t], [0, diag(φ)]]``: its 10 rows p, v, q
    (``Φ_t`` (10, 16)) carry the couplings, its 6 bias rows are the Gauss–Markov factors ``φ`` (6,)
    (eqs 76–77).  ``Γ = (T G)[KEEP]`` (16, m) is block-diagonal: the p, v rows see only the
    accelerometer noise, the q rows only the gyro noise, the bias rows only their own increments
    (``noise="split"``; with the paper's lumped noise, eq 82, only the bias rows see any), so
    ``Γ diag(q) Γᵀ`` (q (m,), the diagonal of Q) is assembled from those blocks.  Returns
    ``(Φ_t, φ, Γ Q Γᵀ (16, 16))``, the same numbers as :func:`_take_keep` of :func:`_reset_rows`
    of :func:`_raw_jacobians`.
    """
    dtype = x.dtype
    b = _jac_blocks(x, u, dt, params, cfg)
    eye3 = jnp.eye(3, dtype=dtype)
    z = lambda r, c: jnp.zeros((r, c), dtype)  # noqa: E731
    o = lambda blk, r, c: z(r, c) if blk is None else blk  # noqa: E731
    mm = rot.matmul_small
    # reset rows: p + δp, v + δv, Nq (q + δq) (see _reset_rows); columns p, v, q, δa, δw
    dpa = 0.5 * dt * b["ev_da"] + o(b["dp_da"], 3, 3)
    top = jnp.concatenate(
        [
            jnp.concatenate([eye3, eye3 * dt, b["dp_dq"] + 0.5 * dt * b["ev_q"], dpa, z(3, 3)], axis=1),
            jnp.concatenate([z(3, 3), eye3, b["dv_dq"] + b["ev_q"], b["ev_da"] + o(b["dv_da"], 3, 3), z(3, 3)], axis=1),
            jnp.concatenate(
                [z(4, 6), mm(Nq, b["dq_dq"] + b["eq_q"]), z(4, 3), mm(Nq, b["eq_dw"] + o(b["dq_dw"], 4, 3))], axis=1
            ),
        ]
    )
    phi = jnp.concatenate([jnp.broadcast_to(b["phi_a"], (3,)), jnp.broadcast_to(b["phi_w"], (3,))])
    if cfg.noise == "paper":  # eq 82: Γ = [0; I Δt] on the bias rows only
        GQG = jnp.concatenate([jnp.zeros((10, 16), dtype), jnp.concatenate([z(6, 10), jnp.diag(dt * dt * q)], axis=1)])
    else:  # Γ rows: p, v on the accel noise; q on the gyro noise; the biases on their increments
        g_pv = jnp.concatenate([b["g_pa"] + 0.5 * dt * b["g_ea"], b["g_va"] + b["g_ea"]])  # (6, 3)
        g_q = mm(Nq, b["g_qw"] + b["g_eq"])  # (4, 3)
        pv = mm(g_pv * q[0:3], g_pv.T)
        qq = mm(g_q * q[3:6], g_q.T)
        GQG = jnp.concatenate(
            [
                jnp.concatenate([pv, z(6, 10)], axis=1),
                jnp.concatenate([z(4, 6), qq, z(4, 6)], axis=1),
                jnp.concatenate([z(6, 10), jnp.diag(q[6:12])], axis=1),
            ]
        )
    return top, phi, GQG


def _reset(x):
    """Injection of Algorithm 1 step 7 followed by a reset of δp, δv, δq to zero."""
    qn = rot.quat_normalize(x[Q] + x[DQ])
    x = x.at[P].add(x[DP]).at[V].add(x[DV]).at[Q].set(qn)
    return x.at[DP].set(0.0).at[DV].set(0.0).at[DQ].set(0.0)


def _reset_jac(x):
    eye3 = jnp.eye(3, dtype=x.dtype)
    Nq = normalize_jacobian(x[Q] + x[DQ])
    T = jnp.eye(N, dtype=x.dtype)
    T = T.at[P, DP].set(eye3).at[V, DV].set(eye3).at[Q, Q].set(Nq).at[Q, DQ].set(Nq)
    return T.at[DP, DP].set(0.0).at[DV, DV].set(0.0).at[DQ, DQ].set(0.0)


#: rows/columns of P that a reset (T) leaves non-zero: p, v, q, δa, δw (δp, δv, δq rows of T are 0)
KEEP = tuple(range(0, 10)) + tuple(range(20, 26))


def _reset_rows(M, Nq):
    """``(T M)[KEEP]`` for the reset Jacobian T of :func:`_reset_jac` (normalisation Jacobian Nq):
    rows p + δp, v + δv, Nq (q + δq), δa, δw of M (26, k) → (16, k); the other rows of T M are 0."""
    return jnp.concatenate([M[P] + M[DP], M[V] + M[DV], Nq @ (M[Q] + M[DQ]), M[DA], M[DW]])


def _scatter_keep(core, n_cols=None):
    """(16, 16) on KEEP × KEEP (or (16, k) on KEEP rows with ``n_cols=k``) → zero-padded (26, ·)."""
    if n_cols is None:  # concatenations (cheaper than a scatter); KEEP = [0:10] ∪ [20:26]
        z = jnp.zeros((16, 10), core.dtype)
        core = jnp.concatenate([core[:, :10], z, core[:, 10:]], axis=1)
    z = jnp.zeros((10, core.shape[1]), core.dtype)
    return jnp.concatenate([core[:10], z, core[10:]])


def _take_keep(M):
    """Rows KEEP of M (26, ...) → (16, ...)."""
    return jnp.concatenate([M[:10], M[20:]])


def _take_keep_cov(Pm):
    """``P[KEEP][:, KEEP]`` (26, 26) → (16, 16)."""
    return _take_keep(_take_keep(Pm).T).T


def _reset_core(x, core):
    """``(T P Tᵀ)[KEEP, KEEP]`` for P zero outside KEEP × KEEP (block ``core``): there T is
    blockdiag(I₆, Nq, I₆), so only the 4 q rows and columns change."""
    Nq = normalize_jacobian(x[Q] + x[DQ])
    core = jnp.concatenate([core[:6], rot.matmul_small(Nq, core[6:10]), core[10:]])
    return jnp.concatenate([core[:, :6], rot.matmul_small(core[:, 6:10], Nq.T), core[:, 10:]], axis=1)


def _reset_cov(x, Pm):
    """``T P Tᵀ`` of the reset (Algorithm 1 step 8 with the reset) in O(n²): T's rows are sums of
    identity rows (and Nq on q), so ``T P Tᵀ = R(R(P)ᵀ)`` with R = :func:`_reset_rows`."""
    Nq = normalize_jacobian(x[Q] + x[DQ])
    return _scatter_keep(_reset_rows(_reset_rows(Pm, Nq).T, Nq))


def _inject_keep(x):
    """Algorithm 1 steps 7–8 as written: add the errors to the nominal and keep them in x."""
    qn = rot.quat_normalize(x[Q] + x[DQ])
    return x.at[P].add(x[DP]).at[V].add(x[DV]).at[Q].set(qn)


def _inject_keep_jac(x):
    eye3 = jnp.eye(3, dtype=x.dtype)
    Nq = normalize_jacobian(x[Q] + x[DQ])
    T = jnp.eye(N, dtype=x.dtype)
    return T.at[P, DP].set(eye3).at[V, DV].set(eye3).at[Q, Q].set(Nq).at[Q, DQ].set(Nq)


def make_model(cfg: TwoLevelConfig = TwoLevelConfig.sound(), name: str | None = None) -> Model:
    """Build the two-level :class:`~jaxnav.models.base.Model` for a configuration."""

    def transition(x, u, dt, params: FilterParams):
        x1 = _raw_transition(x, u, dt, params, cfg)
        return _reset(x1) if cfg.reset else x1

    def transition_noise(x, u, w, dt, params: FilterParams):
        x1 = _raw_transition(x, u, dt, params, cfg, w)
        return _reset(x1) if cfg.reset else x1

    def jacobians(x, u, dt, params: FilterParams):
        F, G = _raw_jacobians(x, u, dt, params, cfg)
        if cfg.reset:
            T = _reset_jac(_raw_transition(x, u, dt, params, cfg))
            return T @ F, T @ G
        return F, G

    def process_var(params: FilterParams, dt):  # the diagonal of Q (read directly: see eskf.process_var)
        n = params.noise
        w = white_dt(dt)  # a zero-length step: finite (base.MIN_WHITE_DT)
        if cfg.noise == "paper":  # eqs 78–79
            return jnp.concatenate(
                [dt * n.sigma_b_acc**2 + n.sigma_w_acc**2 / w, dt * n.sigma_b_gyr**2 + n.sigma_w_gyr**2 / w]
            )
        return jnp.concatenate(
            [
                n.sigma_w_acc**2 / w,
                n.sigma_w_gyr**2 / w,  # eqs 20 and 19, kept apart
                dt * n.sigma_b_acc**2,
                dt * n.sigma_b_gyr**2,
            ]
        )

    def process_cov(params: FilterParams, dt):
        return jnp.diag(process_var(params, dt))

    predict_cov = None
    if cfg.reset:

        def inject(x, Pm):  # T P Tᵀ with T = _reset_jac(x), structured
            return _reset(x), _reset_cov(x, Pm)

        def predict_cov(x, u, dt, params: FilterParams, Pm, C=None):
            """``(T F) P (T F)ᵀ + (T G) Q (T G)ᵀ`` (eq 59 with the reset) on the 16 rows/columns
            T keeps, Q diagonal; equals the dense product of :func:`jacobians`."""
            F, G = _raw_jacobians(x, u, dt, params, cfg)
            x1 = _raw_transition(x, u, dt, params, cfg)
            Nq = normalize_jacobian(x1[Q] + x1[DQ])
            Phi, Gam = _reset_rows(F, Nq), _reset_rows(G, Nq)  # (16, 26), (16, m)
            q = process_var(params, dt)
            core = Phi @ Pm @ Phi.T + (Gam * q) @ Gam.T
            FC = None if C is None else _scatter_keep(Phi @ C, C.shape[1])
            return _scatter_keep(core), FC

        def core_factors(x, u, dt, params: FilterParams):
            """``(Φ_t (10, 16), φ (6,), Γ Q Γᵀ (16, 16))`` of :func:`_reduced_phi_gamma` at this step:
            the prediction of the block is ``predict_split`` of them (no dependence on P)."""
            x1 = _raw_transition(x, u, dt, params, cfg)
            q = process_var(params, dt)
            return _reduced_phi_gamma(x, u, dt, params, cfg, normalize_jacobian(x1[Q] + x1[DQ]), q)

        def predict_core(x, u, dt, params: FilterParams, core):
            """``predict_cov`` for P zero outside KEEP × KEEP (block ``core`` (16, 16)); returns the
            (16, 16) block.  Φ from :func:`_reduced_phi_gamma`: its 6 bias rows are diagonal, so
            only the 10 × 16 rows p, v, q go through matrix products."""
            top, phi, GQG = core_factors(x, u, dt, params)
            return predict_split(top, phi, core, GQG)

        def inject_core(x, core):
            return _reset(x), _reset_core(x, core)

        inject_jac = _reset_jac
    else:

        def inject(x, Pm):  # P̂_k is returned unchanged by Algorithm 1 (step 6 → 9)
            return _inject_keep(x), Pm

        inject_jac = _inject_keep_jac

    def init(params: FilterParams, p0, v0, q0):
        s = params.init
        z = jnp.zeros(3, p0.dtype)
        x0 = jnp.concatenate([p0, v0, q0, z, z, jnp.zeros(4, p0.dtype), z, z])
        P0 = jnp.zeros((N, N), p0.dtype)
        P0 = P0.at[P, P].set(jnp.diag(s.pos**2)).at[V, V].set(jnp.diag(s.vel**2))
        P0 = P0.at[Q, Q].set(quat_cov_from_att(q0, s.att))
        P0 = P0.at[DA, DA].set(jnp.diag(s.acc_bias**2)).at[DW, DW].set(jnp.diag(s.gyr_bias**2))
        return x0, P0

    reduced = None
    if cfg.reset:
        # the reset zeroes the δp, δv, δq rows of T F and T G: from the first prediction on, P is
        # zero outside KEEP × KEEP, and the engine carries the (16, 16) block alone
        reduced = ReducedCov(
            dim=len(KEEP),
            take=_take_keep,
            expand=lambda v: _scatter_keep(v[:, None], 1)[:, 0],
            take_cov=_take_keep_cov,
            expand_cov=_scatter_keep,
            predict_cov=predict_core,
            inject=inject_core,
            factors=core_factors,
        )
    return Model(
        name=name or ("two_level" if cfg == TwoLevelConfig.sound() else f"two_level[{cfg}]"),
        dim=N,
        noise_dim=6 if cfg.noise == "paper" else 12,
        blocks=BLOCKS,
        noise_blocks=(("wbar_a", 0, 3), ("wbar_w", 3, 6))
        if cfg.noise == "paper"
        else (("n_a", 0, 3), ("n_w", 3, 6), ("w_ba", 6, 9), ("w_bw", 9, 12)),
        transition=transition,
        transition_noise=transition_noise,
        jacobians=jacobians,
        process_cov=process_cov,
        inject=inject,
        inject_jac=inject_jac,
        init=init,
        position=lambda x: x[P],  # the nominal p, v, q: the sensors see them (eq 86)
        velocity=lambda x: x[V],
        attitude=lambda x: x[Q],
        nav_jac=selection_nav_jac(P, V, Q, N),
        structure=None if predict_cov is None else Structure((N, N), predict_cov, reduced=reduced),
    )


MODEL = make_model(TwoLevelConfig.sound(), "two_level")
PAPER_MODEL = make_model(TwoLevelConfig.paper(), "two_level_paper")
VERBATIM_MODEL = make_model(TwoLevelConfig.verbatim(), "two_level_verbatim")
