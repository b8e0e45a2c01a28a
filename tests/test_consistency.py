"""Monte-Carlo consistency (NEES) over vmapped simulated flights, and two_level versus basic.

When the simulated truth follows a model exactly, the average NEES of that model's filter must lie
inside its 95 % χ² band.  The paper's own configuration is measured and reported (docs/paper_notes.md).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import filter as kf
from jaxnav import rotation as rot
from jaxnav.metrics import chi2_band, nees
from jaxnav.models import MODELS
from jaxnav.models.base import InitStd, default_params
from jaxnav.sim import SimConfig, default_sim_params, simulate

RUNS = 50
CFG = SimConfig(duration=60.0)
INIT = InitStd(
    pos=jnp.full(3, 0.3),
    vel=jnp.full(3, 0.1),
    att=jnp.full(3, 0.03),
    acc_bias=jnp.full(3, 0.05),
    gyr_bias=jnp.full(3, 0.005),
)
PARAMS = default_params(sigma_r=0.1, init=INIT)


def _monte_carlo(model_name, sim_params, seed=42):
    """Runs ``RUNS`` flights; the filter starts from truth perturbed by its own P0."""
    m = MODELS[model_name]
    keys = jax.random.split(jax.random.PRNGKey(seed), RUNS)
    flights, truth = jax.vmap(lambda k: simulate(k, CFG, sim_params))(keys)

    def one(k, fl, tr):
        x0, P0 = m.init(PARAMS, tr.pos[0], tr.vel[0], tr.quat[0])
        k1, k2, k3 = jax.random.split(k, 3)
        x0 = x0.at[0:3].add(jax.random.normal(k1, (3,)) * INIT.pos)
        x0 = x0.at[3:6].add(jax.random.normal(k2, (3,)) * INIT.vel)
        x0 = x0.at[6:10].set(rot.quat_mul(tr.quat[0], rot.quat_exp(jax.random.normal(k3, (3,)) * INIT.att)))
        return kf.run(m, PARAMS, fl, x0, P0, full_cov=(0, 6))

    est = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed + 1), RUNS), flights, truth)
    err = np.asarray(est.x[:, :, 0:6]) - np.concatenate([truth.pos, truth.vel], -1)
    return est, err, truth


def _anees(est, err, idx):
    return nees(err[:, idx], np.asarray(est.P)[:, idx]).mean(0)


EVAL = np.arange(1000, 6000, 250)  # every 2.5 s after the first 10 s of convergence


def _check_band(an, dof):
    lo, hi = chi2_band(dof, RUNS)
    outside = int(np.sum((an < lo) | (an > hi)))
    # each time falls outside with probability 5 %; ≥ 4 of 20 outside has probability < 2 %
    assert outside <= 3, (an.round(2), (lo, hi))


def test_basic_is_consistent_when_the_imu_has_no_bias():
    sp = default_sim_params(
        bias0_acc=jnp.zeros(3), bias0_gyr=jnp.zeros(3), noise=PARAMS.noise._replace(sigma_b_acc=jnp.zeros(3))
    )
    est, err, _ = _monte_carlo("basic", sp)
    assert bool(est.healthy.all())
    _check_band(_anees(est, err, EVAL), 6)


def test_two_level_is_consistent_on_its_own_model():
    sp = default_sim_params(bias0_acc=INIT.acc_bias, bias0_gyr=INIT.gyr_bias)
    est, err, truth = _monte_carlo("two_level", sp)
    assert bool(est.healthy.all())
    _check_band(_anees(est, err, EVAL), 6)
    # the bias states converge to the true (negated, eq 34) biases
    da_err = np.asarray(est.x[:, -1, 20:23]) + np.asarray(truth.acc_bias[:, -1])
    assert np.sqrt(np.mean(da_err**2)) < 0.2 * float(INIT.acc_bias[0])


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", ["circle", "figure8"])
def test_two_level_beats_basic_as_in_figure_9(trajectory):
    """With IMU biases (turn-on + Gauss–Markov), the two-level model beats the basic EKF by far
    and beats UWB-only multilateration; both filters see the same flights.

    The anchors are at heights of 0.30–2.40 m (flatness 0.34).  The simulator's default set lies
    nearly in one plane (flatness 0.025), where a position mirrored through it fits the ranges as
    well: 1 in 32 such figure-8 flights settles there (docs/reliability.md §4, and
    ``test_eskf.py::test_anchor_plane_mirror_fits_the_ranges_and_height_aiding_removes_it``), a
    separate failure mode that would decide this comparison by the seed."""
    from jaxnav.multilateration import anchor_flatness, multilaterate

    anchors = jnp.array([[-3.0, -3.0, 0.30], [3.0, -3.0, 2.40], [3.0, 3.0, 0.35], [-3.0, 3.0, 2.35]])
    assert float(anchor_flatness(anchors)) > 0.3
    sp = default_sim_params(anchors=anchors)
    keys = jax.random.split(jax.random.PRNGKey(7), 8)
    cfg = SimConfig(trajectory=trajectory, duration=60.0)
    flights, truth = jax.vmap(lambda k: simulate(k, cfg, sp))(keys)
    means = {}
    for name in ("basic", "two_level"):
        m = MODELS[name]

        def one(fl, tr):
            x0, P0 = m.init(PARAMS, tr.pos[0], tr.vel[0], tr.quat[0])
            return kf.run(m, PARAMS, fl, x0, P0).position

        pos = jax.jit(jax.vmap(one))(flights, truth)
        means[name] = float(np.linalg.norm(np.asarray(pos) - truth.pos, axis=-1).mean())
    fixes = jax.vmap(multilaterate)(flights)
    e_uwb = np.linalg.norm(np.asarray(fixes.position) - truth.pos, axis=-1)[np.asarray(fixes.valid)].mean()
    assert means["two_level"] < 0.5 * means["basic"], means
    assert means["two_level"] < 0.5 * e_uwb, (means, e_uwb)
    # bound from the noise: the fused error is well below σ_r = 0.1 m per range
    assert means["two_level"] < 0.1, means
