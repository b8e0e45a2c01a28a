"""Model combinators of :mod:`jaxnav.models.augment` beyond the range biases: the sensor-delay
states, the Gauss–Markov range errors and the height noise that grows with the reading."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.jacobians import check_model
from jaxnav.measurements import HEIGHT, RANGE, height_transform, observe
from jaxnav.models import MODELS
from jaxnav.models.augment import with_height_noise_growth, with_latency, with_range_bias, with_range_gm


def _stack(name):
    m = with_range_bias(MODELS[name], 8, common_only=True)
    m = with_range_gm(m, np.linspace(0.02, 0.1, 8), 0.3)
    return with_height_noise_growth(with_latency(m, (0.0, 0.1), (0.0, 0.1)), 0.5)


@pytest.mark.parametrize("name", ["eskf", "two_level"])
def test_delay_and_height_noise_jacobians_agree_with_autodiff(name):
    m = _stack(name)
    rep = check_model(m, n_states=10, seed=2)
    for kind in ("F", "G", "H", "T", "R"):
        for blk, (d, r) in rep[kind].items():
            assert r <= 1e-9, f"{name} {kind} {blk}: rel {r:.2e} abs {d:.2e}"
    # the delay enters the range and the height rows, with the velocity
    assert {"range/latency_r", "range/v", "height/latency_h", "height/v", "range/range_gm"} <= set(rep["H"])
    assert "range_gm/range_gm" in rep["F"] and "range_gm/w_gm" in rep["G"]


def test_delayed_range_is_the_range_from_where_the_tag_was():
    """r(t) = |p(t − d) − a| to first order: the model's range at (p, v, d) matches the range from
    p − v d up to O(d²)."""
    m = with_latency(MODELS["eskf"], (0.0, 0.1))

    p, v, d = jnp.array([0.5, -0.3, 1.0]), jnp.array([1.2, 0.4, -0.5]), 0.05
    x = jnp.concatenate([p, v, jnp.array([1.0, 0, 0, 0]), jnp.zeros(6), jnp.array([d])])
    a = jnp.array([3.0, -2.0, 1.8])
    r = observe(RANGE, m, x, (a, jnp.zeros(3), 0))[0][0]
    exact = jnp.linalg.norm(p - v * d - a)
    assert abs(float(r - exact)) < 1.5 * float(jnp.sum(v * v)) * d * d / float(jnp.linalg.norm(p - a))
    assert abs(float(r - jnp.linalg.norm(p - a))) > 0.02  # the delay term is there (|v|·d ≈ 6.6 cm)


def test_height_transform_stabilises_a_noise_that_grows_with_the_reading():
    """Readings with 1-σ σ_h (1 + z/L) have the constant 1-σ σ_h after φ (delta method)."""
    rng = np.random.default_rng(0)
    L, s = 0.5, 0.01
    for z in (0.1, 0.6, 1.4):
        meas = z + s * (1 + z / L) * rng.standard_normal(20000)
        assert np.std(np.asarray(height_transform(meas, L))) == pytest.approx(s, rel=0.03)
    assert float(height_transform(-0.01, L)) == -0.01  # below the floor: identity, continuous slope


@pytest.mark.parametrize("ranges,height", [(None, (0.0, 0.1)), ((0.0, 0.1), None)])
def test_one_delay_alone_keeps_the_other_sensor_model_as_it_was(ranges, height):
    base = with_range_bias(MODELS["eskf"], 8, common_only=True)
    m = with_latency(base, ranges, height)
    x0, _ = base.init(
        __import__("jaxnav.models.base", fromlist=["default_params"]).default_params(),
        jnp.array([0.3, 0.2, 1.0]),
        jnp.array([0.5, -0.4, 0.3]),
        jnp.array([1.0, 0, 0, 0]),
    )
    x = jnp.concatenate([x0, jnp.array([0.07])])
    a = jnp.array([3.0, -2.0, 1.8])
    aux = (a, jnp.zeros(3), 2)
    (r,), Hr = observe(RANGE, m, x, aux)
    (z,), _ = observe(HEIGHT, m, x)
    r0, z0 = observe(RANGE, base, x0, aux)[0][0], observe(HEIGHT, base, x0)[0][0]
    if ranges is None:
        assert float(r) == pytest.approx(float(r0))
        assert float(z) == pytest.approx(float(z0) - 0.07 * 0.3)
    else:
        assert float(z) == pytest.approx(float(z0))
    assert Hr.shape == (1, m.n_err)


def test_gauss_markov_range_error_keeps_its_stationary_variance():
    """P ← φ² P + σ²(1 − φ²) leaves the stationary σ² unchanged at any step length, and the error
    decorrelates as exp(−Δt/τ)."""
    sig = np.array([0.05, 0.12])
    m = with_range_gm(MODELS["basic"], sig, 0.3)
    p = __import__("jaxnav.models.base", fromlist=["default_params"]).default_params()
    x0, P0 = m.init(p, jnp.zeros(3), jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))

    @jax.jit  # dt traced: one program for the three step lengths
    def predict(dt):
        F, G = m.jacobians(x0, jnp.array([0, 0, 9.81, 0, 0, 0.0]), dt, p)
        return F, F @ P0 @ F.T + G @ m.process_cov(p, dt) @ G.T

    for dt in (0.02, 0.03, 0.5):
        F, P1 = predict(dt)
        assert np.allclose(np.diag(P1)[-2:], sig**2)
        assert np.allclose(np.diag(F)[-2:], np.exp(-dt / 0.3))


def test_structured_prediction_of_the_stacked_model_equals_the_dense_formula():
    """The delay and GM combinators compose the base's structured ``predict_cov`` (two_level):
    ``P1 = F P Fᵀ + G Q Gᵀ`` and ``F C`` as the dense Jacobians give them."""
    from jaxnav.jacobians import sample_points
    from jaxnav.models.base import default_params

    m = _stack("two_level")
    st = m.structured()
    assert st is not None
    p = default_params()
    xs, us = sample_points(jax.random.PRNGKey(3), m, 3)
    A = jax.random.normal(jax.random.PRNGKey(4), (m.n_err, m.n_err))
    P = A @ A.T / m.n_err
    C = jax.random.normal(jax.random.PRNGKey(5), (m.n_err, 2))

    @jax.jit  # one program for the sample points (eager, each operation compiles its own)
    def both(x, u):
        F, G = m.jacobians(x, u, 0.02, p)
        P1, FC = st.predict_cov(x, u, 0.02, p, P, C)
        return P1, F @ P @ F.T + G @ m.process_cov(p, 0.02) @ G.T, FC, F @ C

    for x, u in zip(xs, us):
        P1, dense, FC, ref = both(x, u)
        assert np.allclose(P1, dense, atol=1e-10)
        assert np.allclose(FC, ref, atol=1e-10)
    e = _stack("eskf")
    assert e.structured() is not None and e.structured().reset_block is not None  # the base's reset block stays valid
