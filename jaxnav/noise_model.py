"""IMU noise parameters of the mechanism error model (eqs 15–22, 76–79) and their discrete forms.

Units (eqs 19–21), per axis:

* ``sigma_w`` — white-noise density: accel [m/s²/√Hz] (velocity random walk), gyro [rad/s/√Hz]
  (angle random walk).  One IMU sample of period Δt carries white noise of variance σ_w²/Δt (eq 20).
* ``sigma_b`` — bias driving density: accel [m/s³/√Hz], gyro [rad/s²/√Hz].  One step adds a bias
  increment of variance Δt·σ_b² (eq 19).
* ``tau_b`` — correlation time [s] of the first-order Gauss–Markov bias; ``inf`` gives a random walk.
  The discrete bias obeys b_{k+1} = (1 − Δt/τ_b)·b_k + w_k (eqs 18, 22, 76–77).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array


class ImuNoise(NamedTuple):
    """Per-axis noise parameters; every field has shape (3,) (x, y, z)."""

    sigma_w_acc: Array
    sigma_b_acc: Array
    tau_b_acc: Array
    sigma_w_gyr: Array
    sigma_b_gyr: Array
    tau_b_gyr: Array


def table1_mpu6000(tau_b_acc: float = 100.0, tau_b_gyr: float = 100.0) -> ImuNoise:
    """Table 1 of the paper (MPU6000 static test), σ_w and σ_b per axis.

    The paper does not print τ_b; 100 s is our default (an assumption, stated wherever used).
    Table 1 gives σ_b = 0 for the gyro axes.
    """
    f = lambda *v: jnp.asarray(v, dtype=float)  # noqa: E731
    return ImuNoise(
        sigma_w_acc=f(2.419e-3, 2.725e-3, 3.9e-3),
        sigma_b_acc=f(4.402e-5, 1.63e-4, 1.403e-5),
        tau_b_acc=f(tau_b_acc, tau_b_acc, tau_b_acc),
        sigma_w_gyr=f(1.52e-4, 8.2e-5, 1.02e-4),
        sigma_b_gyr=f(0.0, 0.0, 0.0),
        tau_b_gyr=f(tau_b_gyr, tau_b_gyr, tau_b_gyr),
    )


def gm_phi(tau_b: Array, dt) -> Array:
    """Discrete Gauss–Markov factor 1 − Δt/τ_b (eqs 18, 76–77); 1 for τ_b = inf."""
    return 1.0 - dt / tau_b


def gauss_markov(key: Array, n: int, dt: float, sigma_b: Array, tau_b: Array, b0: Array | None = None) -> Array:
    """Sample a first-order Gauss–Markov bias sequence, eq 18 with eq 19's increment variance.

    Parameters
    ----------
    key : PRNG key.  n : number of samples.  dt : sample period [s].
    sigma_b, tau_b : (3,) driving density and correlation time (see module docstring).
    b0 : (3,) initial bias (default zero).

    Returns
    -------
    (n, 3) bias sequence, b[0] = b0.
    """
    sigma_b = jnp.asarray(sigma_b)
    phi = gm_phi(jnp.asarray(tau_b), dt)
    w = jax.random.normal(key, (n, 3), dtype=sigma_b.dtype) * (jnp.sqrt(dt) * sigma_b)
    b0 = jnp.zeros(3, sigma_b.dtype) if b0 is None else jnp.asarray(b0, sigma_b.dtype)

    def step(b, wk):
        return phi * b + wk, b

    _, bs = jax.lax.scan(step, b0, w)
    return bs


def imu_error(
    key: Array, n: int, dt: float, sigma_w: Array, sigma_b: Array, tau_b: Array, b0: Array | None = None
) -> tuple[Array, Array]:
    """White noise (variance σ_w²/Δt per sample, eq 20) plus a Gauss–Markov bias (eqs 18–19).

    Returns ``(total_error (n, 3), bias (n, 3))``.
    """
    kw, kb = jax.random.split(key)
    bias = gauss_markov(kb, n, dt, sigma_b, tau_b, b0)
    white = jax.random.normal(kw, (n, 3), dtype=bias.dtype) * (jnp.asarray(sigma_w) / jnp.sqrt(dt))
    return white + bias, bias
