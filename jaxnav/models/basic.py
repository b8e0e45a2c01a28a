"""The paper's "basic EKF" baseline: nominal p, v, q driven by raw IMU with white-noise inputs.

State ``x = [p (3), v (3), q (4)]`` (10,).  Transition eqs 70–72 with the raw IMU
``u = [a_m, w_m]``; process noise is the IMU white noise entering through the inputs,
``w = [n_a, n_w]`` with ``E[n nᵀ] = σ_w²/Δt`` per sample (eq 20), ``G = ∂f/∂u``.
No sensor-error states: an IMU bias is not modelled (that is what the two-level model adds).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxnav import rotation as rot
from jaxnav.mechanization import gravity_vector, ins_jacobians, ins_step, normalize_jacobian
from jaxnav.models.base import FilterParams, Model, quat_cov_from_att, selection_nav_jac, white_dt

P, V, Q = slice(0, 3), slice(3, 6), slice(6, 10)
BLOCKS = (("p", 0, 3), ("v", 3, 6), ("q", 6, 10))


def transition(x, u, dt, params: FilterParams):
    p, v, q = ins_step(x[P], x[V], x[Q], u[:3], u[3:], dt, gravity_vector(params.g0, x.dtype))
    return jnp.concatenate([p, v, q])


def transition_noise(x, u, w, dt, params: FilterParams):
    """f with the IMU white noise ``w = [n_a, n_w]`` added to the inputs."""
    return transition(x, u + w, dt, params)


def jacobians(x, u, dt, params: FilterParams):
    q = x[Q]
    J = ins_jacobians(q, u[:3], u[3:], dt)
    eye, z = jnp.eye(3, dtype=x.dtype), jnp.zeros((3, 3), x.dtype)
    F = jnp.block(
        [
            [eye, eye * dt, 0.5 * dt * J.dv_dq],
            [z, eye, J.dv_dq],
            [jnp.zeros((4, 3), x.dtype), jnp.zeros((4, 3), x.dtype), J.dq_dq],
        ]
    )
    G = jnp.block(
        [
            [0.5 * dt * J.dv_da, z],
            [J.dv_da, z],
            [jnp.zeros((4, 3), x.dtype), J.dq_dw],
        ]
    )
    return F, G


def process_cov(params: FilterParams, dt):
    n = params.noise
    return jnp.diag(jnp.concatenate([n.sigma_w_acc**2, n.sigma_w_gyr**2]) / white_dt(dt))


def inject(x, Pm):
    """Re-normalise q after an update; P is mapped through the normalisation Jacobian."""
    J = inject_jac(x)
    return x.at[Q].set(rot.quat_normalize(x[Q])), J @ Pm @ J.T


def inject_jac(x):
    return jnp.eye(10, dtype=x.dtype).at[Q, Q].set(normalize_jacobian(x[Q]))


def init(params: FilterParams, p0, v0, q0):
    s = params.init
    x0 = jnp.concatenate([p0, v0, q0])
    P0 = jnp.zeros((10, 10), x0.dtype)
    P0 = P0.at[P, P].set(jnp.diag(s.pos**2)).at[V, V].set(jnp.diag(s.vel**2))
    P0 = P0.at[Q, Q].set(quat_cov_from_att(q0, s.att))
    return x0, P0


MODEL = Model(
    name="basic",
    dim=10,
    noise_dim=6,
    blocks=BLOCKS,
    noise_blocks=(("n_a", 0, 3), ("n_w", 3, 6)),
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
    nav_jac=selection_nav_jac(P, V, Q, 10),
)
