"""Strapdown INS mechanization in a local level frame (eqs 23–25 discretised as eqs 70–72).

Navigation frame: room-fixed, z up, constant gravity ``g = [0, 0, −g0]``.  The paper's ``g[p]``
(eq 24) depends on position; over a room it is constant, so ``∂g/∂p = 0`` in eqs 39, 41, 46, 68
(a documented simplification that every model shares).

One step from ``t_{k−1}`` to ``t_k`` with specific force ``a`` [m/s²] and rate ``w`` [rad/s]:

* ``v_k = v + (C(q) a + g) Δt``                      (eq 71)
* ``p_k = p + ½ (v + v_k) Δt``                        (eq 70, trapezoid)
* ``q_k = q ⊗ q{w Δt}``                              (eq 72)
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxnav import rotation as rot

GRAVITY = 9.80665  # m/s², standard gravity


def gravity_vector(g0=GRAVITY, dtype=None) -> Array:
    """``g`` in the navigation frame (z up) [m/s²]."""
    return jnp.array([0.0, 0.0, -g0], dtype=dtype)


class InsJacobians(NamedTuple):
    """Exact partial derivatives of :func:`ins_step` (the blocks used by every model's F and G).

    Shapes: ``dv_dq`` (3, 4), ``dv_da`` (3, 3), ``dq_dq`` (4, 4), ``dq_dw`` (4, 3).
    ``dp_dv = I Δt``, ``dp_dq = ½ Δt dv_dq``, ``dp_da = ½ Δt dv_da`` follow from eq 70.
    """

    dv_dq: Array
    dv_da: Array
    dq_dq: Array
    dq_dw: Array


def ins_step(p: Array, v: Array, q: Array, a: Array, w: Array, dt, g: Array):
    """One mechanization step, eqs 70–72.  Returns ``(p_k, v_k, q_k)``.

    ``q`` is not re-normalised here (``q{·}`` is a unit quaternion, so ``|q|`` is preserved); models
    normalise in their injection step.
    """
    v_k = v + (rot.rotate(q, a) + g) * dt
    p_k = p + 0.5 * (v + v_k) * dt
    q_k = rot.quat_mul(q, rot.quat_exp(w * dt))
    return p_k, v_k, q_k


def ins_jacobians(q: Array, a: Array, w: Array, dt) -> InsJacobians:
    """Analytic Jacobians of :func:`ins_step` (F_23, F_27, F_33, F_38 of eq 81 in full form)."""
    return InsJacobians(
        dv_dq=rot.d_rotate_dq(q, a) * dt,
        dv_da=rot.rotation_matrix(q) * dt,
        dq_dq=rot.quat_right(rot.quat_exp(w * dt)),
        dq_dw=rot.matmul_small(rot.quat_left(q), rot.d_quat_exp(w * dt)) * dt,
    )


def tangent_to_quat(q: Array) -> Array:
    """``∂(q ⊗ q{θ})/∂θ`` at θ = 0, i.e. ``½ L(q)[:, 1:]`` = ``Q(q)`` of eq 29, shape (4, 3).

    Used to express an attitude covariance given in radians on the 4-vector quaternion.
    """
    return rot.xi_matrix(q)


def normalize_jacobian(q: Array) -> Array:
    """Jacobian of ``q ↦ q/|q|`` (4, 4): ``(I − q̂ q̂ᵀ)/|q|``."""
    n = jnp.sqrt(jnp.sum(q * q))
    qh = q / n
    return (jnp.eye(4, dtype=q.dtype) - jnp.outer(qh, qh)) / n
