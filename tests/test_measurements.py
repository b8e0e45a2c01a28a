"""Plug-in measurements (jaxnav.measurements): the position fix, written only through the interface.

The whitened sequential update is checked against the textbook vector Kalman update (a linear
measurement, where the two must agree exactly); the fix's Jacobian against ``jax.jacfwd`` for
every model; its fusion on simulated flights against physical expectations (the error falls with
the fix rate and stays below the fix's own noise; the NIS of the whitened components has mean 1
within its χ² band); padding and the recording path (``uwb_positions.csv``) end to end.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import filter as kf
from jaxnav import rotation as rot
from jaxnav.jacobians import _measurement_matrices, random_state
from jaxnav.measurements import MEASUREMENTS, POSITION_FIX, Measurement, Readings, position_readings, register
from jaxnav.models import MODELS
from jaxnav.models.base import default_params
from jaxnav.sim import SimConfig, simulate


def test_whitened_update_equals_the_vector_kalman_update():
    """For a linear measurement (the position of the additive basic model) with a correlated R,
    the sequential scalar updates of the whitened reading give the vector update
    ``K = P Hᵀ (H P Hᵀ + R)⁻¹``, ``x + K (z − H x)``, ``(I − K H) P`` to rounding."""
    model = MODELS["basic"]
    params = default_params()
    rng = np.random.default_rng(0)
    n = model.n_err
    A = rng.normal(size=(n, n))
    P = A @ A.T + n * np.eye(n)
    x = np.asarray(random_state(jax.random.PRNGKey(0), model))
    B = rng.normal(size=(3, 3))
    R = B @ B.T + 0.5 * np.eye(3)
    z = x[:3] + rng.normal(size=3)
    r = Readings(jnp.asarray(z), jnp.asarray(R), jnp.asarray(True))
    x1, P1, _, _, nis, ok = kf.plugin_update(model, params, POSITION_FIX, jnp.asarray(x), jnp.asarray(P), r)
    H = np.eye(3, n)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(np.asarray(x1), x + K @ (z - H @ x), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(P1), (np.eye(n) - K @ H) @ P, rtol=0, atol=1e-9)
    # the whitened NIS add up to the vector NIS y' S⁻¹ y
    y = z - H @ x
    assert bool(np.all(ok)) and np.isclose(float(np.sum(nis)), y @ np.linalg.solve(S, y), rtol=1e-9)
    # nothing present: nothing changes, bit for bit
    x2, P2, _, _, nis2, ok2 = kf.plugin_update(
        model, params, POSITION_FIX, jnp.asarray(x), jnp.asarray(P), r._replace(mask=jnp.asarray(False))
    )
    assert not bool(np.any(ok2)) and np.array_equal(np.asarray(x2), x) and np.array_equal(np.asarray(P2), P)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_position_fix_jacobian_matches_autodiff(name):
    """The analytic H of the fix, of the body origin and of a point at a lever arm, equals
    ``jax.jacfwd`` of its prediction through each model's ⊞."""
    model = MODELS[name]
    for i in range(4):
        x = random_state(jax.random.PRNGKey(i), model, scale_rot=(1e-7, 0.3, 1.5, 3.0)[i])
        for aux in (None, jnp.array([0.3, -0.1, 0.05])):
            H, H_ad = _measurement_matrices(model, POSITION_FIX, x, aux)
            np.testing.assert_allclose(np.asarray(H), np.asarray(H_ad), rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def flight():
    fl, truth = simulate(jax.random.PRNGKey(0), SimConfig(duration=30.0))
    return fl, truth


def _run(fl, truth, fixes=None, name="eskf"):
    model, params = MODELS[name], default_params()
    x0, P0 = model.init(params, fl.truth_pos[0], jnp.zeros(3), truth.quat[0])
    f = fl if fixes is None else fl._replace(readings={"position": fixes})
    est = kf.run(model, params, f, x0, P0)
    return est, float(np.linalg.norm(np.asarray(est.position) - np.asarray(truth.pos), axis=1).mean())


def test_position_fix_error_falls_with_its_rate(flight):
    """Fixes of σ = 5 cm fused with the ranges: the error falls as the fixes get more frequent
    (none, 1 Hz, 5 Hz, 20 Hz) and, at 20 Hz, stays below the fix's own 1-σ; the whitened NIS of
    the fixes has mean 1 within its 3-σ χ² band."""
    fl, truth = flight
    T, sd = fl.t.shape[0], 0.05
    rng = np.random.default_rng(1)
    errs = [_run(fl, truth)[1]]
    for every in (100, 20, 5):
        idx = np.arange(0, T, every)
        pos = np.asarray(truth.pos)[idx] + rng.normal(0, sd, (idx.size, 3))
        est, e = _run(fl, truth, position_readings(fl.t, np.asarray(fl.t)[idx], pos, sd))
        errs.append(e)
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < sd, errs
    nis = np.asarray(est.reading_nis["position"])[idx[10:]].reshape(-1)  # after the start-up transient
    assert abs(nis.mean() - 1.0) < 3 * np.sqrt(2.0 / nis.size), nis.mean()


def test_position_fix_of_a_point_at_a_lever_arm(flight):
    """Fixes (σ = 2 cm, 20 Hz) of a point 0.4 m from the body origin: given its lever arm, the body
    origin is estimated below the fix's own 1-σ; taken for fixes of the origin, the estimate is
    pulled towards the point, off by a large part of the 0.41 m arm."""
    fl, truth = flight
    T, sd = fl.t.shape[0], 0.02
    lever = np.array([0.4, 0.0, 0.1])
    idx = np.arange(0, T, 5)
    q = np.asarray(truth.quat)[idx]
    point = np.asarray(truth.pos)[idx] + np.asarray(jax.vmap(rot.rotate, in_axes=(0, None))(jnp.asarray(q), lever))
    pos = point + np.random.default_rng(2).normal(0, sd, point.shape)
    t_fix = np.asarray(fl.t)[idx]
    _, with_arm = _run(fl, truth, position_readings(fl.t, t_fix, pos, sd, lever=lever))
    _, without = _run(fl, truth, position_readings(fl.t, t_fix, pos, sd))
    assert with_arm < sd, with_arm
    assert without > 0.2, without


def test_a_new_sensor_through_the_interface_alone(flight):
    """A sensor written only through :class:`Measurement` (a 1-D fix of x, with its analytic
    Jacobian) is fused without touching the engine, and pulls x toward its readings."""
    fl, truth = flight

    def pred(model, x, aux):
        return model.position(x)[:1]

    def jac(model, x, aux):
        return jnp.eye(1, model.n_err, dtype=x.dtype)

    register(Measurement("x_fix", 1, pred, jac))
    try:
        T = fl.t.shape[0]
        m = np.zeros(T, bool)
        m[::10] = True
        val = np.asarray(truth.pos)[:, :1] + 0.5  # every reading 0.5 m off in x
        r = Readings(jnp.asarray(val), jnp.full((T, 1, 1), 0.01**2), jnp.asarray(m))
        model, params = MODELS["eskf"], default_params()
        x0, P0 = model.init(params, fl.truth_pos[0], jnp.zeros(3), truth.quat[0])
        est = kf.run(model, params, fl._replace(readings={"x_fix": r}), x0, P0)
        dx = np.asarray(est.position)[T // 2 :, 0] - np.asarray(truth.pos)[T // 2 :, 0]
        assert 0.3 < dx.mean() < 0.55  # pulled most of the way by the 1 cm readings
    finally:
        MEASUREMENTS.pop("x_fix")


def test_padding_keeps_the_readings_inert(flight):
    """A flight with fixes padded (sweep.pad_flight) gives the same estimates on its own steps."""
    from jaxnav.sweep import pad_flight

    fl, truth = flight
    fl = jax.tree_util.tree_map(lambda a: a[:800], fl)
    idx = np.arange(0, 800, 10)
    fx = position_readings(fl.t, np.asarray(fl.t)[idx], np.asarray(truth.pos)[idx], 0.1)
    a, _ = _run(fl, truth._replace(pos=truth.pos[:800]), fx)
    f2 = pad_flight(fl._replace(readings={"position": fx}), 900)
    model, params = MODELS["eskf"], default_params()
    x0, P0 = model.init(params, fl.truth_pos[0], jnp.zeros(3), truth.quat[0])
    b = kf.run(model, params, f2, x0, P0)
    np.testing.assert_allclose(np.asarray(b.x)[:800], np.asarray(a.x), rtol=0, atol=1e-12)


@pytest.mark.slow
def test_uwb_system_positions_fused_from_a_recording():
    """``to_flight(..., positions_sd=σ)`` fuses a recording's uwb_positions.csv (here truth plus
    σ = 3 cm noise at 10 Hz, off the IMU grid): eskf gets more accurate than on ranges alone;
    without uwb_positions.csv the request is a clear error."""
    from jaxnav.config import preset
    from jaxnav.errors import InputError
    from jaxnav.io.dataset import to_flight
    from jaxnav.pipeline import run_methods, summarize
    from jaxnav.sim import AsyncSimConfig, simulate_async

    ds = simulate_async(jax.random.PRNGKey(4), AsyncSimConfig(duration=16.0, uwb_rate=10.0))
    with pytest.raises(InputError, match="uwb_positions"):
        to_flight(ds, positions_sd=0.03)
    rng = np.random.default_rng(0)
    tp = np.arange(0.013, 15.9, 0.1)
    pos = np.stack([np.interp(tp, ds.truth_t, ds.truth_pos[:, j]) for j in range(3)], -1)
    ds = ds._replace(uwb_pos_t=tp, uwb_pos=pos + rng.normal(0, 0.03, pos.shape))
    res = {}
    for sd in (None, 0.03):
        fl = to_flight(ds, positions_sd=sd)
        out, _ = run_methods(fl, ("eskf",), preset("sim"))
        res[sd] = summarize(fl, out)["eskf"]["mean_error_m"]
        if sd is not None:
            assert int(np.asarray(fl.readings["position"].mask).sum()) == tp.size
    assert res[0.03] < 0.8 * res[None], res


def test_flight_kinds_in_order_and_builtin_names_refused(flight):
    """A flight's measurement kinds are fused in a fixed order (ranges, height, rest, plug-ins by
    name); a kind the model cannot predict is left out; the built-in names cannot be given as
    plug-in readings (they come from the flight's own fields)."""
    from jaxnav.measurements import HEIGHT, RANGE, ZUPT, flight_readings

    fl, truth = flight
    T = fl.t.shape[0]
    fix = position_readings(fl.t, np.asarray(fl.t)[::50], np.asarray(truth.pos)[::50], 0.05)
    f = fl._replace(height=jnp.asarray(truth.pos)[:, 2], height_mask=jnp.ones(T, bool), stationary=jnp.zeros(T, bool))
    kinds = flight_readings(MODELS["eskf"], f._replace(readings={"position": fix}))
    assert [m.name for m, _, _ in kinds] == [RANGE.name, HEIGHT.name, ZUPT.name, POSITION_FIX.name]
    # a kind a model does not support (``Measurement.supports``) is left out for that model
    only_basic = POSITION_FIX._replace(name="fix_basic_only", supports=lambda model: model.name == "basic")
    register(only_basic)
    try:
        g = f._replace(readings={"fix_basic_only": fix})
        assert [m.name for m, _, _ in flight_readings(MODELS["eskf"], g)] == [RANGE.name, HEIGHT.name, ZUPT.name]
        assert [m.name for m, _, _ in flight_readings(MODELS["basic"], g)][-1] == "fix_basic_only"
    finally:
        MEASUREMENTS.pop("fix_basic_only")
    with pytest.raises(ValueError, match="built from the flight's own fields"):
        flight_readings(MODELS["eskf"], fl._replace(readings={"height": fix}))
