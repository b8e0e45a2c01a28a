"""The engine's fast paths against the dense formulas they replace.

* the O(n²) Joseph update (:func:`jaxnav.kalman.joseph`) against ``(I−KH)P(I−KH)ᵀ + KRKᵀ``, and the
  whole scalar update (gate, Huber, reset) against the previous dense implementation;
* the models' structured ``predict_cov`` / ``reset_block`` / two-level injection against the dense
  ``F P Fᵀ + G Q Gᵀ``, ``J P Jᵀ``, ``T P Tᵀ`` of their reference Jacobians, for every model and for
  range-bias-augmented ones; a model copied with extra states falls back to the dense path;
* a whole run on the fast path against the same run forced onto the dense path;
* runs chained through ``return_carry`` / ``since0`` / ``t_next`` (what :mod:`jaxnav.tune`'s
  checkpointed blocks do) against one run;
* the prediction factors against ``predict_cov``, and the fused-products run against the dots run.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import filter as kf
from jaxnav import kalman
from jaxnav import sweep as sw
from jaxnav import tune as tn
from jaxnav.measurements import RANGE, observe
from jaxnav.models import MODELS
from jaxnav.models.augment import with_latency, with_range_bias, with_range_gm
from jaxnav.models.base import default_params, predict_split
from jaxnav.models.two_level import _reset_jac
from jaxnav.sim import SimConfig, simulate


def _rand_cov(rng, n):
    A = rng.normal(size=(n, n))
    return jnp.asarray(A @ A.T / n + 0.1 * np.eye(n))


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _dense_scalar_update(model, params, x, P, z, present, h, H, R):
    """The engine's scalar update before the fast paths (dense Joseph form, dense reset)."""
    n = model.n_err
    PHt = P @ H
    S = H @ PHt + R
    y = jnp.where(present, z - h, 0.0)
    nis = y * y / S
    ok = present & (nis <= params.gate)
    K = PHt / S
    huber = jnp.isfinite(params.huber_k)
    Rh = R * kalman.huber_inflation(params.huber_k, jnp.abs(y) / jnp.sqrt(S))
    K = jnp.where(huber, PHt / (H @ PHt + Rh), K)
    R = jnp.where(huber, Rh, R)
    K = jnp.where(ok, K, 0.0)
    dx = K * y
    A = jnp.eye(n, dtype=x.dtype) - jnp.outer(K, H)
    P = kalman.symmetrize(A @ P @ A.T + jnp.outer(K, K) * R)
    if model.reset_jac is not None:
        J = model.reset_jac(x, dx)
        P = kalman.symmetrize(J @ P @ J.T)
    return model.plus(x, dx), P, ok


def _models():
    out = dict(MODELS)
    for name in ("two_level", "eskf", "two_level_paper"):
        out[name + "+bias"] = with_range_bias(MODELS[name], 4)
        out[name + "+shared_bias"] = with_range_bias(MODELS[name], 4, shared=True)
        out[name + "+common_bias"] = with_range_bias(MODELS[name], 4, common_only=True)
    out["two_level+bias+bias"] = with_range_bias(with_range_bias(MODELS["two_level"], 4), 2)
    out["eskf+shared_bias+latency"] = with_latency(with_range_bias(MODELS["eskf"], 4, shared=True), height=(0.0, 0.05))
    out["eskf+range_gm"] = with_range_gm(MODELS["eskf"], jnp.full(4, 0.05), 2.0)
    return out


MODELS_ALL = _models()


def _state(model, rng):
    """A state near a realistic one: the model's start plus noise (quaternion kept unit)."""
    params = default_params()._replace(range_bias_rw=jnp.asarray(0.01))
    q = rng.normal(size=4)
    x0, _ = model.init(
        params, jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=3)), jnp.asarray(q / np.linalg.norm(q))
    )
    x = np.asarray(x0) + 1e-2 * rng.normal(size=x0.shape)
    x[6:10] /= np.linalg.norm(x[6:10])
    return jnp.asarray(x), params


def test_joseph_rank2_equals_dense_for_any_gain():
    rng = np.random.default_rng(0)
    for n in (6, 15, 26):
        P, H = _rand_cov(rng, n), jnp.asarray(rng.normal(size=n))
        R = 0.3
        b = P @ H
        S = H @ b + R
        for K in (b / S, jnp.asarray(rng.normal(size=n)), jnp.zeros(n)):
            assert _rel(kalman.joseph(P, K, b, S), kalman.joseph_dense(P, K, H, R)) < 1e-13
        np.testing.assert_array_equal(kalman.joseph(P, jnp.zeros(n), b, S), P)  # zero gain: P bit for bit


@pytest.mark.parametrize("name", ["two_level", "eskf", "eskf+shared_bias", "basic"])
def test_scalar_update_equals_dense_reference(name):
    model = MODELS_ALL[name]
    rng = np.random.default_rng(1)
    x, params = _state(model, rng)
    P = _rand_cov(rng, model.n_err) * 0.01
    anchor, lever = jnp.asarray([3.0, -2.0, 2.5]), jnp.asarray([0.02, 0.0, 0.05])
    (h,), (H,) = observe(RANGE, model, x, (anchor, lever, 1))
    for gate, huber, dz, present in (
        (jnp.inf, jnp.inf, 0.05, True),
        (9.0, jnp.inf, 0.05, True),
        (9.0, jnp.inf, 50.0, True),
        (jnp.inf, 1.5, 0.4, True),
        (9.0, 1.5, 0.2, False),
    ):
        p = params._replace(gate=jnp.asarray(gate), huber_k=jnp.asarray(huber))
        fast = kf.scalar_update(model, p, x, P, h + dz, jnp.asarray(present), h, H, 0.01)
        ref = _dense_scalar_update(model, p, x, P, h + dz, jnp.asarray(present), h, H, 0.01)
        assert bool(fast[5]) == bool(ref[2])
        np.testing.assert_allclose(fast[0], ref[0], rtol=1e-13, atol=1e-15)
        assert _rel(fast[1], ref[1]) < 1e-13
    # a NaN in an absent cell never reaches the state
    nan = kf.scalar_update(model, params, x, P, jnp.nan, jnp.asarray(False), h, H, 0.01)
    assert bool(jnp.all(jnp.isfinite(nan[0]))) and bool(jnp.all(jnp.isfinite(nan[1])))


@pytest.mark.parametrize("name", sorted(MODELS_ALL))
def test_structured_predict_cov_equals_dense(name):
    model = MODELS_ALL[name]
    rng = np.random.default_rng(2)
    x, params = _state(model, rng)
    u = jnp.asarray(np.concatenate([rng.normal(size=3) + [0, 0, 9.8], 0.5 * rng.normal(size=3)]))
    dt = 0.01
    P = _rand_cov(rng, model.n_err)
    ref, F = kf.predict_cov_dense(model, params, x, P, u, dt)
    _, P1, F1 = kf.predict(model, params, x, P, u, dt)
    assert _rel(P1, ref) < 1e-12, name
    np.testing.assert_array_equal(F1, F)  # F for the smoother still comes from model.jacobians
    st = model.structured()
    if st is not None:
        C = jnp.asarray(rng.normal(size=(model.n_err, 3)))
        _, FC = st.predict_cov(x, u, dt, params, P, C)
        assert _rel(FC, F @ C) < 1e-12


def test_hooks_of_a_base_are_not_used_on_a_model_with_extra_states():
    base = MODELS["two_level"]
    assert base.structured() is not None
    copied = base._replace(dim=base.dim + 1)  # a combinator that forgot the hook: its dims differ
    assert copied.structured() is None
    assert with_range_bias(base, 4).structured() is not None  # composed there
    assert with_range_bias(base._replace(structure=None), 4).structured() is None
    # the base's reduced block does not describe the new states; its factors are extended (the
    # two-level models have them on their reduced block only, eskf on the whole)
    st = with_range_bias(base, 4).structured()
    assert st.factors is None and st.reduced is None
    for m in (with_range_bias(MODELS["eskf"], 4), with_latency(with_range_bias(MODELS["eskf"], 4, shared=True))):
        assert m.structured().factors is not None and m.structured().reduced is None


@pytest.mark.parametrize("name", ["eskf", "eskf+shared_bias"])
def test_structured_reset_equals_dense(name):
    model = MODELS_ALL[name]
    rng = np.random.default_rng(3)
    x, _ = _state(model, rng)
    P = _rand_cov(rng, model.n_err)
    dx = jnp.asarray(0.05 * rng.normal(size=model.n_err))
    J = model.reset_jac(x, dx)
    assert _rel(kf.reset_cov(model, x, dx, P), kalman.symmetrize(J @ P @ J.T)) < 1e-13


@pytest.mark.parametrize("name", ["two_level", "two_level_paper", "two_level+bias"])
def test_two_level_structured_injection_equals_dense(name):
    model = MODELS_ALL[name]
    rng = np.random.default_rng(4)
    x, _ = _state(model, rng)
    x = x.at[10:20].set(jnp.asarray(1e-3 * rng.normal(size=10)))  # non-zero errors to inject
    P = _rand_cov(rng, model.n_err)
    T = model.inject_jac(x)
    _, Pi = model.inject(x, P)
    assert _rel(Pi, T @ P @ T.T) < 1e-13
    np.testing.assert_array_equal(_reset_jac(x[:26]), T[:26, :26])


@pytest.fixture(scope="module")
def sim():
    flight, truth = simulate(jax.random.PRNGKey(5), SimConfig(duration=8.0))
    prep = sw.prepare(flight, "two_level_raw")
    return flight, prep


@pytest.mark.parametrize("name", ["two_level", "eskf+shared_bias"])
def test_fast_run_equals_dense_run(sim, name):
    flight, prep = sim
    model = MODELS_ALL[name]
    x0, P0 = sw.initial(MODELS[name.split("+")[0]], MODELS[name.split("+")[0]].dim, "none", prep.params, prep.start)
    if model.dim > x0.shape[0]:
        x0, P0 = model.init(prep.params, x0[:3], x0[3:6], x0[6:10])
    p = prep.params._replace(gate=jnp.asarray(9.0), recover_after=jnp.asarray(0.3))
    fast = kf.run(model, p, flight, x0, P0)
    dense = kf.run(model._replace(structure=None), p, flight, x0, P0)
    np.testing.assert_array_equal(fast.accepted, dense.accepted)
    for f in ("x", "P_diag", "innovation", "innovation_var"):
        assert _rel(getattr(fast, f), getattr(dense, f)) < 1e-11, f


def test_chained_runs_equal_one_run(sim):
    flight, prep = sim
    model = MODELS["eskf"]
    x0, P0 = sw.initial(model, model.dim, "none", prep.params, prep.start)
    # gate + a short recovery time: the re-acquisition clock must cross the block boundaries
    p = prep.params._replace(gate=jnp.asarray(2.0), recover_after=jnp.asarray(0.15))
    one, c_one = kf.run(model, p, flight, x0, P0, return_carry=True)
    T, L = flight.t.shape[0], 97
    carry, parts = (x0, P0, jnp.zeros(())), []
    for a in range(0, T, L):
        sl = slice(a, min(a + L, T))
        piece = flight._replace(**{k: getattr(flight, k)[sl] for k in sw.time_leaves(flight)})
        tn_ = flight.t[sl.stop] if sl.stop < T else None
        est, carry = kf.run(model, p, piece, *carry[:2], since0=carry[2], t_next=tn_, return_carry=True)
        parts.append(est)
    assert int(jnp.sum(one.accepted)) < int(jnp.sum(flight.range_mask))  # some rejected: recovery acts
    for f in ("x", "P_diag", "nis"):
        assert _rel(jnp.concatenate([getattr(e, f) for e in parts]), getattr(one, f)) < 1e-12, f
    np.testing.assert_array_equal(jnp.concatenate([e.accepted for e in parts]), one.accepted)
    for a, b in zip(carry, c_one):
        assert _rel(a, b) < 1e-12
    # tune's checkpointed blocks chain the same way
    fl = sw.pad_flight(flight, T)
    tot = tn.blocked_stats(model, p, fl, x0, P0, block=L)
    ref = tn.blocked_stats(model, p, fl, x0, P0, block=0)
    for k in ("err", "nll", "n_ranges"):
        np.testing.assert_allclose(tot[k], ref[k], rtol=1e-12, err_msg=k)


@pytest.mark.parametrize("name", ["two_level", "two_level_paper"])
def test_reduced_covariance_run_equals_full_run(sim, name):
    """The two-level models carry only P's (16, 16) KEEP block after the first step; a P0 that is
    non-zero everywhere (the first step runs on it in full), the outputs expanded to 26 states, the
    predictions and the carry equal the full-covariance engine's."""
    flight, prep = sim
    model = MODELS[name]
    assert model.structured().reduced is not None
    full = model._replace(structure=model.structure._replace(reduced=None))
    assert with_range_bias(model, 4).structured().reduced is None  # extra states: the full path
    x0, P0 = sw.initial(model, model.dim, "none", prep.params, prep.start)
    P0 = P0 + 1e-4 * _rand_cov(np.random.default_rng(6), model.n_err)
    p = prep.params._replace(gate=jnp.asarray(9.0), recover_after=jnp.asarray(0.3))
    a, ca = kf.run(model, p, flight, x0, P0, full_cov=True, store_predictions=True, return_carry=True)
    b, cb = kf.run(full, p, flight, x0, P0, full_cov=True, store_predictions=True, return_carry=True)
    np.testing.assert_array_equal(a.accepted, b.accepted)
    for f in ("x", "P_diag", "P", "innovation", "innovation_var", "nis", "x_pred", "P_pred", "F"):
        assert _rel(getattr(a, f), getattr(b, f)) < 1e-12, f
    for u, v in zip(ca, cb):
        assert _rel(u, v) < 1e-12
    np.testing.assert_array_equal(a.P[1:, 10:20], 0.0)  # the reduced form: zero outside KEEP
    blk = kf.run(model, p, flight, x0, P0, full_cov=(0, 6))
    assert _rel(blk.P, b.P[:, :6, :6]) < 1e-12


def test_every_reduced_model_initialises_in_reduced_form():
    """``model.init`` gives P0 zero outside the reduced block (what the sweeps and the tuning
    start the engine from on the block), for random initial uncertainties and attitudes."""
    rng = np.random.default_rng(11)
    names = [n for n, m in MODELS.items() if m.structured() is not None and m.structured().reduced is not None]
    assert {"two_level", "two_level_paper"} <= set(names)
    for name in names:
        model = MODELS[name]
        p = default_params()
        for _ in range(3):
            s = p.init
            p = p._replace(
                init=s._replace(**{f: jnp.asarray(rng.uniform(0.01, 2.0, np.shape(v))) for f, v in zip(s._fields, s)})
            )
            q0 = rng.normal(size=4)
            x0, P0 = model.init(p, jnp.asarray(rng.normal(size=3)), jnp.zeros(3), jnp.asarray(q0 / np.linalg.norm(q0)))
            assert kf._concretely_reduced(model, P0), name
            assert float(jnp.max(jnp.abs(P0))) > 0


def test_a_p0_in_reduced_form_is_carried_reduced_from_the_first_step(sim):
    """A P0 in reduced form (from ``model.init``) runs on the block from step 0: the same estimates
    as the full-covariance engine and as the full first step, with one step body compiled instead
    of two; a traced P0 keeps the full first step unless vouched for, and a P0 vouched for but not
    in that form marks step 0 unhealthy.  (The same runs as the test above: shared programs.)"""
    flight, prep = sim
    model = MODELS["two_level"]
    full = model._replace(structure=model.structure._replace(reduced=None))
    x0, P0 = sw.initial(model, model.dim, "none", prep.params, prep.start)
    p = prep.params._replace(gate=jnp.asarray(9.0), recover_after=jnp.asarray(0.3))
    kw = dict(full_cov=True, store_predictions=True, return_carry=True)
    ref, c_ref = kf.run(full, p, flight, x0, P0, **kw)
    assert kf._concretely_reduced(model, P0)
    for p0_reduced in (None, False):  # None: checked, so carried reduced
        est, carry = kf.run(model, p, flight, x0, P0, p0_reduced=p0_reduced, **kw)
        assert bool(jnp.all(est.healthy))
        np.testing.assert_array_equal(est.accepted, ref.accepted)
        for f in ("x", "P_diag", "P", "nis", "x_pred", "P_pred", "F"):
            assert _rel(getattr(est, f), getattr(ref, f)) < 1e-12, (p0_reduced, f)
        for u, v in zip(carry, c_ref):
            assert _rel(u, v) < 1e-12, p0_reduced

    def traced_is_reduced(P):
        assert not kf._concretely_reduced(model, P)  # unknown under a trace: the full first step
        return P

    jax.make_jaxpr(traced_is_reduced)(P0)

    def lines(p0_reduced):
        fn = jax.jit(lambda P: kf.run(model, p, flight, x0, P, p0_reduced=p0_reduced).x)
        return fn.lower(P0).as_text().count("\n")

    assert lines(True) < 0.75 * lines(False)  # the full first step is a second copy of the step
    bad = P0.at[10:13, 10:13].add(0.01 * jnp.eye(3))  # δp variance: outside the block
    assert not kf._concretely_reduced(model, bad)
    vouched = kf.run(model, p, flight, x0, bad, p0_reduced=True, **kw)[0]
    assert not bool(vouched.healthy[0]) and bool(jnp.all(vouched.healthy[1:]))
    auto, checked = kf.run(model, p, flight, x0, bad, **kw)[0], kf.run(full, p, flight, x0, bad, **kw)[0]
    assert bool(jnp.all(auto.healthy)) and _rel(auto.x, checked.x) < 1e-12


@pytest.mark.parametrize("name", ["two_level", "two_level_paper"])
def test_reduced_prediction_equals_dense_block(name):
    """The reduced prediction (Φ's p, v, q rows and diagonal bias rows, Γ Q Γᵀ from its blocks)
    equals the dense ``F P Fᵀ + G Q Gᵀ`` of :func:`jaxnav.filter.predict_cov_dense` on the
    expanded P, for a state whose error states are all non-zero (every block of F and G live)."""
    model = MODELS[name]
    rng = np.random.default_rng(7)
    x, params = _state(model, rng)
    x = x.at[10:26].set(jnp.asarray(1e-2 * rng.normal(size=16)))
    u = jnp.asarray(np.concatenate([rng.normal(size=3) + [0, 0, 9.8], 0.5 * rng.normal(size=3)]))
    core = _rand_cov(rng, 16)
    red = model.structure.reduced
    for dt in (0.004, 0.01, 0.05):
        ref, _ = kf.predict_cov_dense(model, params, x, red.expand_cov(core), u, dt)
        got = red.predict_cov(x, u, dt, params, core)
        assert _rel(red.expand_cov(got), ref) < 1e-13, dt


@pytest.mark.parametrize("name", sorted(MODELS_ALL))
def test_prediction_factors_give_the_prediction(name):
    """``predict_split`` of :func:`jaxnav.filter.prediction_factors` (the model's own, or dense
    ``(F, (), G Q Gᵀ)``) equals the dense prediction, with the products as dots or fused; the
    reduced block's factors equal its ``predict_cov``."""
    model = MODELS_ALL[name]
    rng = np.random.default_rng(8)
    x, params = _state(model, rng)
    u = jnp.asarray(np.concatenate([rng.normal(size=3) + [0, 0, 9.8], 0.5 * rng.normal(size=3)]))
    P = _rand_cov(rng, model.n_err)
    ref, _ = kf.predict_cov_dense(model, params, x, P, u, 0.01)
    st = model.structured()
    if name.startswith("eskf"):  # eskf's factors, composed by every combinator
        assert st is not None and st.factors is not None
    top, phi, GQG = kf.prediction_factors(model, params)(x, u, 0.01)
    for fused in (False, True):
        assert _rel(predict_split(top, phi, P, GQG, fused=fused), ref) < 1e-12, fused
    red = None if model.structured() is None else model.structured().reduced
    if red is not None:
        core = _rand_cov(rng, red.dim)
        t, ph, g = kf.prediction_factors(model, params, red)(x, u, 0.01)
        assert _rel(predict_split(t, ph, core, g, fused=True), red.predict_cov(x, u, 0.01, params, core)) < 1e-13


def _readings_flight(flight):
    """The simulator's flight (ranges every 10 steps from step 0) with readings that make some
    blocks slow: extra ranges off the epochs in [3 s, 4 s), heights at the epochs from 2 s and off
    them in [5 s, 5.5 s), and rest steps in the first 0.3 s."""
    t = np.asarray(flight.t)
    T = t.shape[0]
    k = np.arange(T)
    mask = np.asarray(flight.range_mask).copy()
    extra = (t >= 3.0) & (t < 4.0) & (k % 10 == 4)
    mask[extra, 1] = True
    ranges = np.asarray(flight.ranges).copy()
    ix = np.flatnonzero(extra)
    ranges[ix, 1] = ranges[ix - 4, 1]  # a plausible value (the epoch's, 40 ms earlier)
    hm = ((t >= 2.0) & (k % 10 == 0)) | ((t >= 5.0) & (t < 5.5) & (k % 10 == 5))
    h = np.where(hm, 1.0 + 0.02 * np.sin(t), 0.0)
    return flight._replace(
        ranges=jnp.asarray(ranges),
        range_mask=jnp.asarray(mask),
        height=jnp.asarray(h),
        height_mask=jnp.asarray(hm),
        stationary=jnp.asarray(t < 0.3),
    )


def _readings_run(sim, name):
    """``(model, params, flight, x0, P0)`` for a run with every reading path live (ranges with
    gaps, height, rest steps; a gate and a short recovery time)."""
    flight, prep = sim
    flight = _readings_flight(flight)
    model = MODELS_ALL[name]
    base = MODELS[name.split("+")[0]]
    x0, P0 = sw.initial(base, base.dim, "none", prep.params, prep.start)
    if model.dim > x0.shape[0]:
        x0, P0 = model.init(prep.params, x0[:3], x0[3:6], x0[6:10])
    p = prep.params._replace(gate=jnp.asarray(9.0), recover_after=jnp.asarray(0.3), sigma_h=jnp.asarray(0.05))
    return model, p, flight, x0, P0


@pytest.mark.parametrize("name", ["two_level", "eskf", "eskf+shared_bias", "basic"])
def test_fused_products_run_equals_dots_run(sim, name):
    """``products="fused"`` (multiply-reduces, what a single run uses) and ``"dots"`` (what the
    batches use) give the same run to rounding: every output, the covariances, predictions and F,
    with the height, rest and recovery paths live."""
    model, p, flight, x0, P0 = _readings_run(sim, name)
    kw = dict(full_cov=True, store_predictions=True, return_carry=True)
    dots, cd = kf.run(model, p, flight, x0, P0, products="dots", **kw)
    assert bool(jnp.any(dots.height_accepted)) and int(jnp.sum(dots.accepted)) > 0
    for products in ("fused",):
        est, c = kf.run(model, p, flight, x0, P0, products=products, **kw)
        np.testing.assert_array_equal(est.accepted, dots.accepted)
        for f in ("x", "P_diag", "P", "innovation", "innovation_var", "nis", "height_nis", "x_pred", "P_pred", "F"):
            assert _rel(getattr(est, f), getattr(dots, f)) < 1e-11, (products, f)
        for a, b in zip(c, cd):
            assert _rel(a, b) < 1e-11, products


def test_products_unknown_value_refused(sim):
    """A ``products`` value other than ``"fused"`` / ``"dots"`` is refused with a clear error."""
    flight, prep = sim
    model = MODELS["two_level"]
    x0, P0 = sw.initial(model, model.dim, "none", prep.params, prep.start)
    with pytest.raises(ValueError, match="products"):
        kf.run(model, prep.params, flight, x0, P0, products="matmul")
