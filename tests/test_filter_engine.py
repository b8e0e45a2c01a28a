"""The shared EKF engine against an independent plain Kalman filter, masks and health flags."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import filter as kf
from jaxnav.flight import Flight
from jaxnav.models.base import Model, Term, default_params


def linear_range_term(n):
    """A model :class:`~jaxnav.models.base.Term` that makes the range of 'anchor' a the linear
    measurement aᵀ x[:3] (it replaces the sensor's prediction and its H)."""

    def linear(x, aux, h, H):
        a = aux[0]
        return (a @ x[:3])[None], jnp.zeros_like(H).at[..., :3].set(a)

    return Term("range", linear)


def _linear_model(A, B, n):
    """A linear-Gaussian model run through the engine: x' = A x + B w, range 'anchor' a gives
    the linear measurement aᵀ x[:3] (so the EKF must reproduce the Kalman filter exactly);
    p = x[:3], v = x[3:6]."""

    def transition(x, u, dt, params):
        return A @ x

    def transition_noise(x, u, w, dt, params):
        return A @ x + B @ w

    def jacobians(x, u, dt, params):
        return A, B

    def process_cov(params, dt):
        return jnp.diag(params.noise.sigma_w_acc**2)

    return Model(
        name="linear",
        dim=n,
        noise_dim=B.shape[1],
        blocks=(("x", 0, n),),
        noise_blocks=(("w", 0, B.shape[1]),),
        transition=transition,
        transition_noise=transition_noise,
        jacobians=jacobians,
        process_cov=process_cov,
        inject=lambda x, P: (x, P),
        inject_jac=lambda x: jnp.eye(n, dtype=x.dtype),
        init=None,
        position=lambda x: x[:3],
        velocity=lambda x: x[3:6],
        attitude=lambda x: jnp.array([1.0, 0.0, 0.0, 0.0], x.dtype),
        nav_jac=lambda x: (jnp.eye(n, dtype=x.dtype)[:3], jnp.eye(n, dtype=x.dtype)[3:6], jnp.zeros((4, n), x.dtype)),
        terms=(linear_range_term(n),),
    )


def _numpy_kf(A, B, Qw, x0, P0, Hs, zs, masks, r, return_priors=False):
    """Textbook KF (batch update of the present measurements, eqs 58–62), NumPy.

    Hs : (M, 3), or (T, M, 3) for measurement rows that change per step; r : (M,) or (T, M).
    Returns posteriors (x (T, n), P (T, n, n)), and with ``return_priors`` also the priors of the
    next step (for an RTS reference)."""
    x, P = x0.copy(), P0.copy()
    out_x, out_P, pri_x, pri_P = [], [], [], []
    for k, (z, m) in enumerate(zip(zs, masks)):
        Hk = Hs[k] if Hs.ndim == 3 else Hs
        rk = r[k] if r.ndim == 2 else r
        if m.any():
            H = np.hstack([Hk[m], np.zeros((m.sum(), len(x) - 3))])
            S = H @ P @ H.T + np.diag(rk[m] ** 2)
            K = P @ H.T @ np.linalg.inv(S)
            x = x + K @ (z[m] - H @ x)
            P = (np.eye(len(x)) - K @ H) @ P
        out_x.append(x.copy())
        out_P.append(P.copy())
        x = A @ x
        P = A @ P @ A.T + B @ Qw @ B.T
        pri_x.append(x.copy())
        pri_P.append(P.copy())
    if return_priors:
        return np.array(out_x), np.array(out_P), np.array(pri_x), np.array(pri_P)
    return np.array(out_x), np.array(out_P)


def linear_problem(seed=3, n=6, T=300, M=4, dt=0.1):
    """A random constant-velocity problem with linear 'range' measurements aᵀ p, some masked:
    returns (A, B, Hs, r, zs, masks, params, flight, x0, P0) for the engine and a NumPy reference."""
    rng = np.random.default_rng(seed)
    A = np.eye(n)
    A[:3, 3:] = dt * np.eye(3)
    B = np.vstack([0.5 * dt**2 * np.eye(3), dt * np.eye(3)])
    Hs = rng.normal(size=(M, 3))
    r = np.array([0.1, 0.2, 0.15, 0.3])[:M]
    x_true = np.zeros(n)
    zs, masks = [], []
    for _ in range(T):
        masks.append(rng.random(M) < 0.4)
        zs.append(Hs @ x_true[:3] + r * rng.normal(size=M))
        x_true = A @ x_true + B @ (0.3 * rng.normal(size=3))
    zs, masks = np.array(zs), np.array(masks)
    params = default_params()._replace(sigma_r=jnp.asarray(r))
    params = params._replace(noise=params.noise._replace(sigma_w_acc=jnp.full(3, 0.3)))
    flight = Flight(
        t=jnp.arange(T) * dt,
        accel=jnp.zeros((T, 3)),
        gyro=jnp.zeros((T, 3)),
        ranges=jnp.asarray(zs * masks),
        range_mask=jnp.asarray(masks),
        anchors=jnp.asarray(Hs),
    )
    x0 = rng.normal(size=n)
    P0 = np.diag(rng.uniform(0.5, 2.0, n))
    return A, B, Hs, r, zs, masks, params, flight, x0, P0


def test_linear_special_case_matches_plain_kalman_filter():
    n = 6
    A, B, Hs, r, zs, masks, params, flight, x0, P0 = linear_problem(n=n)
    model = _linear_model(jnp.asarray(A), jnp.asarray(B), n)
    est = kf.run(model, params, flight, jnp.asarray(x0), jnp.asarray(P0), full_cov=True)
    xr, Pr = _numpy_kf(A, B, 0.09 * np.eye(3), x0, P0, Hs, zs, masks, r)
    np.testing.assert_allclose(est.x, xr, rtol=0, atol=1e-11)
    np.testing.assert_allclose(est.P, Pr, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(est.accepted, masks)
    assert bool(est.healthy.all())
    # innovations are logged only where a range exists, and NIS = y²/S there
    assert np.all(np.asarray(est.innovation)[~masks] == 0)
    nz = masks
    np.testing.assert_allclose(
        np.asarray(est.nis)[nz], np.asarray(est.innovation)[nz] ** 2 / np.asarray(est.innovation_var)[nz]
    )


def test_moving_anchors_and_per_range_noise_match_plain_kalman_filter():
    """``Flight.anchor_track`` (per-step anchors) and ``Flight.range_sd`` (per-range 1-σ) against the
    NumPy KF with per-step measurement rows and noise."""
    n, T, M = 6, 300, 4
    A, B, Hs, r, zs, masks, params, flight, x0, P0 = linear_problem(n=n, T=T, M=M)
    rng = np.random.default_rng(11)
    Hk = Hs[None] + 0.3 * rng.normal(size=(T, M, 3))  # the linear model's "anchor" is its H row
    rk = np.broadcast_to(r, (T, M)) * rng.uniform(0.5, 3.0, size=(T, M))
    rk[:, 1] = 0.0  # 0: this column keeps params.sigma_r
    xs_true = np.array(zs)  # re-drawn below with the moving rows
    x_true = np.zeros(n)
    for k in range(T):
        xs_true[k] = Hk[k] @ x_true[:3] + np.where(rk[k] > 0, rk[k], r) * rng.normal(size=M)
        x_true = A @ x_true + B @ (0.3 * rng.normal(size=3))
    fl = flight._replace(ranges=jnp.asarray(xs_true * masks), anchor_track=jnp.asarray(Hk), range_sd=jnp.asarray(rk))
    model = _linear_model(jnp.asarray(A), jnp.asarray(B), n)
    est = kf.run(model, params, fl, jnp.asarray(x0), jnp.asarray(P0), full_cov=True)
    r_used = np.where(rk > 0, rk, r)
    xr, Pr = _numpy_kf(A, B, 0.09 * np.eye(3), x0, P0, Hk, xs_true, masks, r_used)
    np.testing.assert_allclose(est.x, xr, rtol=0, atol=1e-11)
    np.testing.assert_allclose(est.P, Pr, rtol=0, atol=1e-11)
    # the fixed anchors are not what was used: the same flight without the track differs
    est_fixed = kf.run(model, params, fl._replace(anchor_track=None), jnp.asarray(x0), jnp.asarray(P0))
    assert float(np.max(np.abs(np.asarray(est_fixed.x) - xr))) > 1e-2


def test_range_sd_equal_to_sigma_r_changes_nothing():
    A, B, Hs, r, zs, masks, params, flight, x0, P0 = linear_problem()
    model = _linear_model(jnp.asarray(A), jnp.asarray(B), 6)
    a = kf.run(model, params, flight, jnp.asarray(x0), jnp.asarray(P0))
    sd = jnp.broadcast_to(jnp.asarray(r), flight.ranges.shape)
    sd = sd.at[::7, 0].set(jnp.nan).at[::5, 2].set(-1.0)  # not finite / not positive: sigma_r
    b = kf.run(model, params, flight._replace(range_sd=sd), jnp.asarray(x0), jnp.asarray(P0))
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))
    c = kf.run(
        model,
        params,
        flight._replace(anchor_track=jnp.broadcast_to(flight.anchors, (300, 4, 3))),
        jnp.asarray(x0),
        jnp.asarray(P0),
    )
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(c.x))


def test_gate_rejects_outlier_but_logs_its_nis():
    n, T = 6, 3
    A = jnp.eye(n)
    B = jnp.zeros((n, 3))
    model = _linear_model(A, B, n)
    params = default_params(sigma_r=0.1, gate=9.0)  # 3-σ gate
    z = jnp.array([[0.05], [5.0], [0.0]])
    m = jnp.array([[True], [True], [False]])
    flight = Flight(
        t=jnp.arange(T) * 0.1,
        accel=jnp.zeros((T, 3)),
        gyro=jnp.zeros((T, 3)),
        ranges=z,
        range_mask=m,
        anchors=jnp.array([[1.0, 0.0, 0.0]]),
    )
    est = kf.run(model, params, flight, jnp.zeros(n), jnp.eye(n) * 0.01)
    assert bool(est.accepted[0, 0]) and not bool(est.accepted[1, 0]) and not bool(est.accepted[2, 0])
    assert float(est.nis[1, 0]) > 9.0
    np.testing.assert_allclose(est.x[1], est.x[0])  # the outlier moved nothing


def test_health_flag_locates_first_non_finite_step():
    n, T = 6, 10
    model = _linear_model(jnp.eye(n), jnp.zeros((n, 3)), n)
    params = default_params(sigma_r=0.1)
    z = jnp.zeros((T, 1)).at[6, 0].set(jnp.nan)
    m = jnp.zeros((T, 1), bool).at[6, 0].set(True)
    flight = Flight(
        t=jnp.arange(T) * 0.1,
        accel=jnp.zeros((T, 3)),
        gyro=jnp.zeros((T, 3)),
        ranges=z,
        range_mask=m,
        anchors=jnp.array([[1.0, 0.0, 0.0]]),
    )
    est = kf.run(model, params, flight, jnp.zeros(n), jnp.eye(n))
    assert kf.first_unhealthy(est) == 6


def test_float32_run_is_close_to_float64():
    from jaxnav.flight import with_dtype
    from jaxnav.models import MODELS
    from jaxnav.sim import SimConfig, simulate

    flight, truth = simulate(jax.random.PRNGKey(5), SimConfig(duration=30.0))
    params = default_params()
    m = MODELS["two_level"]
    x0, P0 = m.init(params, truth.pos[0], truth.vel[0], truth.quat[0])
    e64 = np.linalg.norm(kf.run(m, params, flight, x0, P0).position - truth.pos, axis=1).mean()
    f32 = with_dtype(flight, jnp.float32)
    p32 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params)
    est32 = kf.run(m, p32, f32, x0.astype(jnp.float32), P0.astype(jnp.float32))
    assert est32.x.dtype == jnp.float32
    e32 = np.linalg.norm(np.asarray(est32.position, float) - truth.pos, axis=1).mean()
    assert bool(est32.healthy.all())
    assert e32 < 2.0 * e64, (e32, e64)


def _numpy_kf_zupt(A, B, Qw, x0, P0, Hs, zs, masks, r, still, sz):
    """:func:`_numpy_kf` with the rows ``v = 0`` (H = [0 I], R = sz² I) added to the batch of every
    stationary step."""
    x, P = x0.copy(), P0.copy()
    n = len(x)
    out_x, out_P = [], []
    for z, m, s in zip(zs, masks, still):
        rows = [np.hstack([Hs[m], np.zeros((m.sum(), n - 3))])]
        zz, rr = [z[m]], [r[m]]
        if s:
            rows.append(np.eye(n)[3:6])
            zz.append(np.zeros(3))
            rr.append(np.full(3, sz))
        H, zz, rr = np.vstack(rows), np.concatenate(zz), np.concatenate(rr)
        if len(zz):
            S = H @ P @ H.T + np.diag(rr**2)
            K = P @ H.T @ np.linalg.inv(S)
            x = x + K @ (zz - H @ x)
            P = (np.eye(n) - K @ H) @ P
        out_x.append(x.copy())
        out_P.append(P.copy())
        x = A @ x
        P = A @ P @ A.T + B @ Qw @ B.T
    return np.array(out_x), np.array(out_P)


def test_zero_velocity_update_matches_plain_kalman_filter():
    """Steps marked ``stationary`` add the pseudo-measurement v = 0 (H = [0 I], R = σ_zupt² I),
    after the ranges: on the linear problem the engine must still be the textbook KF with those
    rows in its batch, and a flight without the mask is unchanged."""
    n = 6
    A, B, Hs, r, zs, masks, params, flight, x0, P0 = linear_problem(n=n)
    T = zs.shape[0]
    still = np.zeros(T, bool)
    still[:40] = True
    still[200:230] = True
    model = _linear_model(jnp.asarray(A), jnp.asarray(B), n)
    params = params._replace(sigma_zupt=jnp.asarray(0.02))
    est = kf.run(
        model, params, flight._replace(stationary=jnp.asarray(still)), jnp.asarray(x0), jnp.asarray(P0), full_cov=True
    )
    xr, Pr = _numpy_kf_zupt(A, B, 0.09 * np.eye(3), x0, P0, Hs, zs, masks, r, still, 0.02)
    np.testing.assert_allclose(est.x, xr, rtol=0, atol=1e-11)
    np.testing.assert_allclose(est.P, Pr, rtol=0, atol=1e-11)
    # at rest the velocity 1-σ is held near σ_zupt; without the mask the run is the plain KF
    assert np.sqrt(np.asarray(est.P)[39, 3:6, 3:6].diagonal()).max() < 0.02
    plain = kf.run(model, params, flight, jnp.asarray(x0), jnp.asarray(P0))
    x_plain, _ = _numpy_kf(A, B, 0.09 * np.eye(3), x0, P0, Hs, zs, masks, r)
    np.testing.assert_allclose(plain.x, x_plain, rtol=0, atol=1e-11)


def test_zero_velocity_update_is_never_gated():
    """A vehicle known at rest is not an outlier: with a gate that rejects every range the
    zero-velocity update still pulls a wrong 1 m/s start to rest: with no process noise, P_vv = 1
    and σ² = 0.01, after k updates v = 1 / (1 + 100 k) (information adds up)."""
    n, T = 6, 5
    A = np.eye(n)
    model = _linear_model(jnp.asarray(A), jnp.zeros((n, 3)), n)
    params = default_params(sigma_r=0.1, gate=1e-9)._replace(sigma_zupt=jnp.asarray(0.1))
    flight = Flight(
        t=jnp.arange(T) * 0.1,
        accel=jnp.zeros((T, 3)),
        gyro=jnp.zeros((T, 3)),
        ranges=jnp.full((T, 1), 5.0),
        range_mask=jnp.ones((T, 1), bool),
        anchors=jnp.array([[1.0, 0.0, 0.0]]),
        stationary=jnp.ones(T, bool),
    )
    x0 = jnp.zeros(n).at[3].set(1.0)
    est = kf.run(model, params, flight, x0, jnp.eye(n))
    assert not bool(np.asarray(est.accepted).any())  # every range rejected
    k = np.arange(1, T + 1)
    np.testing.assert_allclose(np.asarray(est.x[:, 3]), 1.0 / (1.0 + 100.0 * k), rtol=1e-10)


def _moment_matched_pair(P, H, R, y, pi, mu, sd):
    """Reference for the LOS / NLOS mixture update: the two Kalman updates in dense Joseph form
    (LOS: innovation y, noise R; NLOS: y − μ, R + s²), weighted by their posterior probabilities
    and collapsed to one Gaussian (mean and covariance of the mixture)."""
    P, H = np.asarray(P, float), np.asarray(H, float)
    n = P.shape[0]
    out = []
    for prior, shift, r in ((1.0 - pi, 0.0, R), (pi, mu, R + sd * sd)):
        S = H @ P @ H + r
        K = P @ H / S
        A = np.eye(n) - np.outer(K, H)
        v = y - shift
        out.append((prior * np.exp(-0.5 * v * v / S) / np.sqrt(2 * np.pi * S), K * v, A @ P @ A.T + r * np.outer(K, K)))
    w = np.array([o[0] for o in out])
    w = w / w.sum()
    dx = sum(wi * o[1] for wi, o in zip(w, out))
    Pm = sum(wi * (o[2] + np.outer(o[1] - dx, o[1] - dx)) for wi, o in zip(w, out))
    return dx, Pm, w


def test_mixture_update_is_the_moment_matched_pair_of_kalman_updates():
    """``scalar_update(mixture=True)`` with ``nlos_prob > 0`` equals the collapsed mixture of a LOS
    and an NLOS Kalman update, for innovations from clearly LOS to clearly NLOS; with
    ``nlos_prob = 0`` it is the plain update bit for bit; a gated or absent range changes nothing."""
    n = 6
    model = _linear_model(jnp.eye(n), jnp.zeros((n, 3)), n)
    rng = np.random.default_rng(11)
    A = rng.normal(size=(n, n))
    P = jnp.asarray(A @ A.T / n * 0.1 + 0.01 * np.eye(n))
    H = jnp.asarray(rng.normal(size=n))
    x = jnp.asarray(rng.normal(size=n))
    R, pi, mu, sd = 0.01, 0.2, 1.25, 0.43
    params = default_params(sigma_r=0.1)._replace(nlos_prob=pi, nlos_mean=mu, nlos_sd=sd)
    weights = []
    for y in (-0.3, 0.0, 0.2, 0.6, 1.2, 2.0):
        h = jnp.asarray(0.5)
        x1, P1, yy, S, nis, ok = kf.scalar_update(model, params, x, P, h + y, True, h, H, R, mixture=True)
        dx, Pm, w = _moment_matched_pair(P, H, R, y, pi, mu, sd)
        weights.append(w[1])
        np.testing.assert_allclose(np.asarray(x1) - np.asarray(x), dx, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(P1, Pm, rtol=1e-10, atol=1e-14)
        assert bool(ok) and np.isclose(float(S), float(H @ P @ H) + R)  # y, S, NIS: the LOS ones
    assert weights[0] < 0.05 and weights[-1] > 0.95  # the mixture does discriminate
    plain = kf.scalar_update(model, params._replace(nlos_prob=0.0), x, P, 1.3, True, 0.5, H, R)
    off = kf.scalar_update(model, params._replace(nlos_prob=0.0), x, P, 1.3, True, 0.5, H, R, mixture=True)
    for a, b in zip(plain, off):
        np.testing.assert_array_equal(a, b)
    for present, gate in ((False, jnp.inf), (True, 1e-6)):
        x2, P2, *_ = kf.scalar_update(model, params._replace(gate=gate), x, P, 1.3, present, 0.5, H, R, mixture=True)
        np.testing.assert_array_equal(x2, x)
        np.testing.assert_array_equal(P2, P)


def test_mixture_off_by_default_is_not_compiled_and_can_be_set():
    """``nlos_prob = None`` (the default) leaves the mixture out of the program; setting it by name
    (a sweep) turns it on; scaling an option that is off says what to do."""
    import pytest

    from jaxnav import sweep as sw
    from jaxnav.errors import InputError

    n = 6
    model = _linear_model(jnp.eye(n), jnp.zeros((n, 3)), n)
    p = default_params(sigma_r=0.1)
    assert p.nlos_prob is None
    args = (
        jnp.zeros(n),
        jnp.eye(n) * 0.01,
        jnp.array([0.3]),
        jnp.array([True]),
        jnp.array([[1.0, 0, 0]]),
        jnp.zeros((1, 3)),
    )

    def ops(params):
        return len(jax.make_jaxpr(lambda *a: kf.update(model, params, *a))(*args).eqns)

    on = sw.set_param(p, "nlos_prob", 0.2)
    assert float(on.nlos_prob) == 0.2
    assert ops(p) < ops(on)  # the off program has no cond and no mixture branch
    with pytest.raises(InputError, match="nlos_prob"):
        sw.scale_param(p, "nlos_prob", 2.0)
