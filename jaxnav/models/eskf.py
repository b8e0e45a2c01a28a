"""Error-state (indirect) Kalman filter model: nominal INS + biases, covariance on the tangent space.

Beyond the paper.  The two-level model (Section 3.3.2) carries the nominal ``p, v, q`` *and* the
errors ``δp, δv, δq`` in one 26-vector; once the error is injected and reset after every step
(the only configuration that works, see :mod:`jaxnav.models.two_level`) the error rows are
identically zero and the covariance is singular.  The error-state filter (Solà, *Quaternion
kinematics for the error-state Kalman filter*, 2017, §5–7) keeps the nominal state on the manifold
and the covariance on its 15-dimensional tangent space instead.

Nominal state, shape (16,)::

    x = [p (3), v (3), q (4), b_a (3), b_g (3)]

Error state, shape (15,) (``err_dim = 15``), right (body-frame) attitude error::

    δx = [δp, δv, δθ, δb_a, δb_g],   p_t = p + δp, …,  q_t = q ⊗ q{δθ},  b_t = b + δb

IMU model: ``a_m = a + b_a + n_a``, ``w_m = w + b_g + n_w`` (so the paper's δa, δw of eq 34 are
``−(b_a + n_a)``, ``−(b_g + n_w)``).  One step (``â = a_m − b_a``, ``ŵ = w_m − b_g``, ``C = C(q)``):

* ``v_k = v + (C â + g) Δt``,  ``p_k = p + ½ (v + v_k) Δt``,  ``q_k = q ⊗ q{ŵ Δt}``  (eqs 70–72 with
  the bias-corrected IMU, :func:`jaxnav.mechanization.ins_step`; q re-normalised);
* ``b_a,k = φ_a b_a``, ``b_g,k = φ_g b_g``, ``φ = 1 − Δt/τ_b`` (eqs 76–77; τ_b = inf: random walk).

Process noise ``w = [n_a, n_w, w_ba, w_bg]`` (12,): IMU white noise through the inputs with
variance σ_w²/Δt per sample (eq 20) and bias increments with variance Δt·σ_b² (eq 19) — the two
parts of the paper's lumped w̄ (eqs 21, 78–79) kept apart.

Exact discrete error-state Jacobians (what ``jax.jacfwd`` of ``f(x ⊞ δx) ⊟ f(x)`` gives at 0),
with ``Ω = ŵ Δt``, ``E = q{Ω}``, ``J_r`` the right Jacobian of ``q{·}`` (:func:`right_jacobian`)::

    F = [ I   IΔt   −½Δt² C[â]×   −½Δt² C    0         ]
        [ 0   I     −Δt C[â]×     −Δt C      0         ]
        [ 0   0     C(E)ᵀ          0        −Δt J_r(Ω) ]
        [ 0   0     0              φ_a I     0         ]
        [ 0   0     0              0         φ_g I     ]

    G = [ −½Δt² C   0            0   0 ]
        [ −Δt C     0            0   0 ]
        [ 0         −Δt J_r(Ω)   0   0 ]
        [ 0         0            I   0 ]
        [ 0         0            0   I ]

(the paper's F_23 = (∂C/∂q)·a_m Δt of eq 74 becomes ``−Δt C[â]×`` on the tangent space; the
Δt² terms of the p row come from the trapezoid of eq 70 and are exact, not approximations).

Range (eq 84 with the lever arm ℓ): ``r = |p + C(q) ℓ − a|``; with ``u`` the unit line of sight,
``H = [uᵀ, 0, −uᵀ C [ℓ]×, 0, 0]`` (eqs 86–88 on the tangent space).

Reset (after each scalar update the engine injects ``dx`` with ``x ← x ⊞ dx`` and maps
``P ← J P Jᵀ``): ``J = blockdiag(I, I, J_r(dθ), I, I)``, whose first-order form is Solà's
``I − ½[dθ]×``; the exact ``J_r`` is used so that the checker agrees to 1e-9.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxnav import rotation as rot
from jaxnav.mechanization import gravity_vector, ins_step
from jaxnav.models.base import (
    FilterParams,
    Model,
    Structure,
    predict_split,
    white_dt,
)
from jaxnav.noise_model import gm_phi

# nominal-state slices (16,)
P, V, Q, BA, BG = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 16)
# error-state slices (15,)
EP, EV, ET, EBA, EBG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
N, NE = 16, 15
BLOCKS = (("p", 0, 3), ("v", 3, 6), ("theta", 6, 9), ("b_a", 9, 12), ("b_g", 12, 15))
NOISE_BLOCKS = (("n_a", 0, 3), ("n_w", 3, 6), ("w_ba", 6, 9), ("w_bg", 9, 12))


def right_jacobian(theta: Array) -> Array:
    """Right Jacobian of the quaternion exponential, (..., 3) → (..., 3, 3).

    ``log(q{θ}* ⊗ q{θ + ε}) = J_r(θ) ε + O(ε²)``; computed exactly from eq 72's ``q{·}`` and its
    Jacobian as ``J_r(θ) = 2 · [L(q{θ}*) ∂q{θ}/∂θ]_{1:4}`` (``d log = 2 d q_v`` at the identity),
    which equals ``I − (1 − cos|θ|)/|θ|² [θ]× + (|θ| − sin|θ|)/|θ|³ [θ]×²``.  NaN-safe at θ = 0
    (where it is ``I``); first order ``I − ½[θ]×``.
    """
    E = rot.quat_exp(theta)
    return 2.0 * (rot.quat_left(rot.quat_conj(E)) @ rot.d_quat_exp(theta))[..., 1:, :]


def boxplus(x: Array, dx: Array) -> Array:
    """``x ⊞ δx`` (16,) ⊞ (15,) → (16,): additive on p, v, biases, ``q ⊗ q{δθ}`` on attitude."""
    q = rot.quat_mul(x[Q], rot.quat_exp(dx[ET]))
    return jnp.concatenate([x[P] + dx[EP], x[V] + dx[EV], q, x[BA] + dx[EBA], x[BG] + dx[EBG]])


def boxminus(x1: Array, x0: Array) -> Array:
    """``x1 ⊟ x0`` (16,), (16,) → (15,): differences, and ``log(q0* ⊗ q1)`` [rad] for attitude."""
    dth = rot.quat_log(rot.quat_mul(rot.quat_conj(x0[Q]), x1[Q]))
    return jnp.concatenate([x1[P] - x0[P], x1[V] - x0[V], dth, x1[BA] - x0[BA], x1[BG] - x0[BG]])


def reset_jac(x: Array, dx: Array) -> Array:
    """Reset Jacobian (15, 15) after injecting ``dx``: ``∂[(x ⊞ (dx + δ)) ⊟ (x ⊞ dx)]/∂δ`` at 0.

    Identity except the attitude block ``J_r(dθ)`` (Solà's ``I − ½[dθ]×`` to first order).
    """
    return jnp.eye(NE, dtype=x.dtype).at[ET, ET].set(right_jacobian(dx[ET]))


def reset_block(x: Array, dx: Array):
    """:func:`reset_jac` as ``(6, J_r(dθ))``: the identity except its attitude block (rows/cols 6:9)."""
    return 6, right_jacobian(dx[ET])


def _phis(params: FilterParams, dt, dtype):
    n = params.noise
    ones = jnp.ones(3, dtype)
    return gm_phi(n.tau_b_acc, dt) * ones, gm_phi(n.tau_b_gyr, dt) * ones


def transition_noise(x: Array, u: Array, w: Array, dt, params: FilterParams) -> Array:
    """Nominal step with the process noise ``w = [n_a, n_w, w_ba, w_bg]`` (12,) entering the
    IMU inputs (``a = a_m − b_a − n_a``, eq 20) and the bias increments (eqs 19, 76–77)."""
    a = u[:3] - x[BA] - w[0:3]
    om = u[3:] - x[BG] - w[3:6]
    p1, v1, q1 = ins_step(x[P], x[V], x[Q], a, om, dt, gravity_vector(params.g0, x.dtype))
    phi_a, phi_g = _phis(params, dt, x.dtype)
    return jnp.concatenate([p1, v1, rot.quat_normalize(q1), phi_a * x[BA] + w[6:9], phi_g * x[BG] + w[9:12]])


def transition(x: Array, u: Array, dt, params: FilterParams) -> Array:
    """Noise-free nominal step (eqs 70–72 with the bias-corrected IMU, 76–77)."""
    return transition_noise(x, u, jnp.zeros(12, x.dtype), dt, params)


def _blocks(x: Array, u: Array, dt, params: FilterParams):
    """The non-trivial blocks of F and G (see the module docstring): ``dv_dth``, ``dv_dba``,
    ``dth_dth`` = R(ω Δt)ᵀ, ``dth_dbg`` (3, 3) and the Gauss–Markov factors ``phi_a``, ``phi_g`` (3,)."""
    a = u[:3] - x[BA]
    Om = (u[3:] - x[BG]) * dt
    C = rot.rotation_matrix(x[Q])
    phi_a, phi_g = _phis(params, dt, x.dtype)
    return dict(
        dv_dth=-dt * rot.matmul_small(C, rot.skew(a)),
        dv_dba=-dt * C,
        dth_dth=rot.rotation_matrix(rot.quat_exp(Om)).T,
        dth_dbg=-dt * right_jacobian(Om),
        phi_a=phi_a,
        phi_g=phi_g,
    )


def jacobians(x: Array, u: Array, dt, params: FilterParams):
    """Exact error-state ``F`` (15, 15) and ``G`` (15, 12) of one step (see the module docstring)."""
    dtype = x.dtype
    b = _blocks(x, u, dt, params)
    eye = jnp.eye(3, dtype=dtype)
    F = jnp.zeros((NE, NE), dtype)
    F = F.at[EP, EP].set(eye).at[EP, EV].set(eye * dt)
    F = F.at[EP, ET].set(0.5 * dt * b["dv_dth"]).at[EP, EBA].set(0.5 * dt * b["dv_dba"])
    F = F.at[EV, EV].set(eye).at[EV, ET].set(b["dv_dth"]).at[EV, EBA].set(b["dv_dba"])
    F = F.at[ET, ET].set(b["dth_dth"]).at[ET, EBG].set(b["dth_dbg"])
    F = F.at[EBA, EBA].set(jnp.diag(b["phi_a"])).at[EBG, EBG].set(jnp.diag(b["phi_g"]))
    G = jnp.zeros((NE, 12), dtype)
    G = G.at[EP, 0:3].set(0.5 * dt * b["dv_dba"]).at[EV, 0:3].set(b["dv_dba"])
    G = G.at[ET, 3:6].set(b["dth_dbg"]).at[EBA, 6:9].set(eye).at[EBG, 9:12].set(eye)
    return F, G


def predict_factors(x: Array, u: Array, dt, params: FilterParams):
    """``(top (9, 15), φ (6,), G Q Gᵀ (15, 15))`` of one step from the blocks of :func:`jacobians`:
    F's 9 rows δp, δv, δθ couple the states, its 6 bias rows only scale them, and ``G Q Gᵀ`` is
    block-diagonal (δp, δv on the accelerometer noise, δθ on the gyro noise, the biases on their
    increments).  ``F P Fᵀ + G Q Gᵀ = predict_split(top, φ, P, G Q Gᵀ)``."""
    dtype = x.dtype
    b = _blocks(x, u, dt, params)
    eye = jnp.eye(3, dtype=dtype)
    z = lambda r, c: jnp.zeros((r, c), dtype)  # noqa: E731
    top = jnp.concatenate(
        [
            jnp.concatenate([eye, eye * dt, 0.5 * dt * b["dv_dth"], 0.5 * dt * b["dv_dba"], z(3, 3)], axis=1),
            jnp.concatenate([z(3, 3), eye, b["dv_dth"], b["dv_dba"], z(3, 3)], axis=1),
            jnp.concatenate([z(3, 6), b["dth_dth"], z(3, 3), b["dth_dbg"]], axis=1),
        ]
    )
    phi = jnp.concatenate([b["phi_a"], b["phi_g"]])
    q = process_var(params, dt)
    g_pv = jnp.concatenate([0.5 * dt * b["dv_dba"], b["dv_dba"]])  # (6, 3) on the accel noise
    pv = rot.matmul_small(g_pv * q[0:3], g_pv.T)
    th = rot.matmul_small(b["dth_dbg"] * q[3:6], b["dth_dbg"].T)
    GQG = jnp.concatenate(
        [
            jnp.concatenate([pv, z(6, 9)], axis=1),
            jnp.concatenate([z(3, 6), th, z(3, 6)], axis=1),
            jnp.concatenate([z(6, 9), jnp.diag(q[6:12])], axis=1),
        ]
    )
    return top, phi, GQG


def predict_cov(x: Array, u: Array, dt, params: FilterParams, P: Array, C: Array | None = None):
    """``F P Fᵀ + G Q Gᵀ`` from the factors of :func:`predict_factors`
    (:func:`~jaxnav.models.base.predict_split`).  With a cross-covariance C (15, k) also returns
    ``F C``."""
    top, phi, GQG = predict_factors(x, u, dt, params)
    FC = None if C is None else jnp.concatenate([top @ C, phi[:, None] * C[9:]])
    return predict_split(top, phi, P, GQG), FC


def process_var(params: FilterParams, dt) -> Array:
    """The diagonal of :func:`process_cov` (12,): (σ_w,a²/Δt, σ_w,g²/Δt, Δt σ_b,a², Δt σ_b,g²).

    The structured prediction reads it directly: taking the diagonal of ``Q`` would put a
    scatter-add in reverse mode, which keeps XLA from compiling the step loop into one kernel."""
    n = params.noise
    w = white_dt(dt)  # a zero-length step: 0, not 0 · inf (base.MIN_WHITE_DT)
    return jnp.concatenate([n.sigma_w_acc**2 / w, n.sigma_w_gyr**2 / w, dt * n.sigma_b_acc**2, dt * n.sigma_b_gyr**2])


def process_cov(params: FilterParams, dt) -> Array:
    """``Q`` (12, 12) = diag(σ_w,a²/Δt, σ_w,g²/Δt, Δt σ_b,a², Δt σ_b,g²) (eqs 20 and 19)."""
    return jnp.diag(process_var(params, dt))


def nav_jac(x: Array):
    """``∂(p, v, q)(x ⊞ δ)/∂δ``: the δp and δv rows, and ``∂(q ⊗ q{δθ})/∂δθ = Q(q)`` (eq 29) on δθ."""
    eye = jnp.eye(NE, dtype=x.dtype)
    return eye[EP], eye[EV], jnp.zeros((4, NE), x.dtype).at[:, ET].set(rot.xi_matrix(x[Q]))


def inject(x: Array, Pm: Array):
    """After the updates of a step: re-normalise q (the error is already injected and reset by
    the engine's ``x ⊞ K y`` / ``P ← J P Jᵀ``), P unchanged."""
    return x.at[Q].set(rot.quat_normalize(x[Q])), Pm


def inject_jac(x: Array) -> Array:
    """Identity (15, 15): normalising a unit quaternion moves nothing on the tangent space."""
    return jnp.eye(NE, dtype=x.dtype)


def init(params: FilterParams, p0: Array, v0: Array, q0: Array):
    """``x0 = [p0, v0, q0, 0, 0]`` and ``P0 = diag(σ_p², σ_v², σ_θ², σ_ba², σ_bg²)`` (15, 15);
    the attitude σ is about the body axes (right error), as :func:`quat_cov_from_att` uses."""
    s = params.init
    z = jnp.zeros(3, p0.dtype)
    x0 = jnp.concatenate([p0, v0, q0, z, z])
    P0 = jnp.diag(jnp.concatenate([s.pos**2, s.vel**2, s.att**2, s.acc_bias**2, s.gyr_bias**2]).astype(p0.dtype))
    return x0, P0


def attitude_error(q_est: Array, q_true: Array) -> Array:
    """Right attitude error δθ [rad] with ``q_true = q_est ⊗ q{δθ}``, (..., 4) → (..., 3)."""
    return rot.quat_log(rot.quat_mul(rot.quat_conj(q_est), q_true))


def make_model(name: str = "eskf") -> Model:
    """Build the error-state :class:`~jaxnav.models.base.Model` (``dim = 16``, ``err_dim = 15``)."""
    return Model(
        name=name,
        dim=N,
        noise_dim=12,
        blocks=BLOCKS,
        noise_blocks=NOISE_BLOCKS,
        transition=transition,
        transition_noise=transition_noise,
        jacobians=jacobians,
        process_cov=process_cov,
        inject=inject,
        inject_jac=inject_jac,
        init=init,
        position=lambda x: x[P],
        velocity=lambda x: x[V],
        attitude=lambda x: x[Q],
        nav_jac=nav_jac,
        err_dim=NE,
        boxplus=boxplus,
        boxminus=boxminus,
        reset_jac=reset_jac,
        structure=Structure((N, NE), predict_cov, reset_block=reset_block, factors=predict_factors),
    )


MODEL = make_model()
