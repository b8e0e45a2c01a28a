"""Error-state INS filter, RTS smoother and robust (gated / Huber / re-acquiring) range updates.

Monte-Carlo tests follow tests/test_consistency.py: vmapped simulated flights whose truth follows the
model, averaged NEES / NIS inside the 95 % χ² band at 20 evaluation times (≤ 3 outside allowed).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_filter_engine import _linear_model, _numpy_kf, linear_problem

from jaxnav import filter as kf
from jaxnav import rotation as rot
from jaxnav.flight import Flight
from jaxnav.jacobians import check_model
from jaxnav.metrics import chi2_band, nees
from jaxnav.models import MODELS, eskf
from jaxnav.models.augment import with_range_bias
from jaxnav.models.base import InitStd, default_params
from jaxnav.sim import SimConfig, default_sim_params, simulate
from jaxnav.smooth import rts_smooth, run_and_smooth

RUNS = 100
CFG = SimConfig(duration=30.0)
INIT = InitStd(
    pos=jnp.full(3, 0.3),
    vel=jnp.full(3, 0.1),
    att=jnp.full(3, 0.03),
    acc_bias=jnp.full(3, 0.05),
    gyr_bias=jnp.full(3, 0.005),
)
PARAMS = default_params(sigma_r=0.1, init=INIT)
SIM = default_sim_params(bias0_acc=INIT.acc_bias, bias0_gyr=INIT.gyr_bias)
EVAL = np.arange(1000, 3000, 100)  # every 1 s after the first 10 s
GATE_99 = 6.635  # χ²(1) 99 % quantile
M = eskf.MODEL


def _flights(n, seed, sp=SIM, cfg=CFG):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return jax.vmap(lambda k: simulate(k, cfg, sp))(keys)


def _start(model, params, k, tr):
    """Initial state: truth perturbed by the filter's own P0 (as in tests/test_consistency.py)."""
    x0, P0 = model.init(params, tr.pos[0], tr.vel[0], tr.quat[0])
    k1, k2, k3 = jax.random.split(k, 3)
    x0 = x0.at[0:3].add(jax.random.normal(k1, (3,)) * params.init.pos)
    x0 = x0.at[3:6].add(jax.random.normal(k2, (3,)) * params.init.vel)
    x0 = x0.at[6:10].set(rot.quat_mul(tr.quat[0], rot.quat_exp(jax.random.normal(k3, (3,)) * params.init.att)))
    return x0, P0


@functools.lru_cache(maxsize=None)
def _batch(model):
    """``(params, keys, flights, truth) -> Estimates`` of ``model``, jitted once per model (params
    are traced, so every robust-update variant reuses the compiled code)."""

    def one(params, k, fl, tr):
        x0, P0 = _start(model, params, k, tr)
        return kf.run(model, params, fl, x0, P0)

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


def _mean_errors(model, params, flights, truth, seed=1):
    """Mean 3-D position error [m] of each flight for ``model`` run with ``params``."""
    keys = jax.random.split(jax.random.PRNGKey(seed), flights.t.shape[0])
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, float), params)
    pos = _batch(model)(params, keys, flights, truth).position
    return np.linalg.norm(np.asarray(pos) - np.asarray(truth.pos), axis=-1).mean(-1)


def _check_band(an, dof, n):
    lo, hi = chi2_band(dof, n)
    outside = int(np.sum((an < lo) | (an > hi)))
    assert outside <= 3, (an.round(2), (lo, hi))


# --------------------------------------------------------------------------------------------
# Jacobians


@pytest.mark.parametrize("model", [M, with_range_bias(M, 4)], ids=["eskf", "eskf+bias"])
def test_eskf_jacobians_agree_with_autodiff_through_boxplus(model):
    rep = check_model(model, n_states=40, seed=1)
    for kind in ("F", "G", "H", "T", "R"):
        assert rep[kind], f"no {kind} block compared"
        for blk, (d, r) in rep[kind].items():
            assert r <= 1e-9, f"{kind} {blk}: rel {r:.2e} abs {d:.2e}"
    # the trapezoid and bias couplings are there, and the attitude reset block is compared
    assert {"p/theta", "p/b_a", "v/theta", "v/b_a", "theta/theta", "theta/b_g"} <= set(rep["F"])
    assert "theta/theta" in rep["R"]


def test_right_jacobian_closed_form_and_zero_rotation():
    th = jnp.array([0.3, -1.1, 0.7])
    n = jnp.linalg.norm(th)
    K = rot.skew(th)
    ref = jnp.eye(3) - (1 - jnp.cos(n)) / n**2 * K + (n - jnp.sin(n)) / n**3 * K @ K
    np.testing.assert_allclose(eskf.right_jacobian(th), ref, atol=1e-14)
    np.testing.assert_allclose(eskf.right_jacobian(jnp.zeros(3)), jnp.eye(3), atol=0)
    g = jax.jacfwd(lambda t: eskf.right_jacobian(t).sum())(jnp.zeros(3))
    assert bool(jnp.all(jnp.isfinite(g)))
    x = jnp.concatenate([jnp.ones(6), rot.quat_exp(th), jnp.zeros(6)])
    dx = jnp.arange(15.0) * 0.01
    np.testing.assert_allclose(eskf.boxminus(eskf.boxplus(x, dx), x), dx, atol=1e-14)


# --------------------------------------------------------------------------------------------
# Monte-Carlo consistency


#: the Monte-Carlo's parameters: a 0.15 m initial height 1-σ, so that no start reaches the anchor
#: plane 0.7–0.9 m above the flight (4.7 σ), where the ranges fit the mirrored height as well and
#: the filter can lock onto it (a different, global failure: test_anchor_plane_mirror_… below).
#: With 0.3 m, a 2.7 σ start does that in about 30 % of 100-run sets (docs/reliability.md §4).
MC_PARAMS = PARAMS._replace(init=INIT._replace(pos=jnp.array([0.3, 0.3, 0.15])))


@pytest.fixture(scope="module")
def monte_carlo():
    flights, truth = _flights(RUNS, 42)

    def one(k, fl, tr):
        x0, P0 = _start(M, MC_PARAMS, k, tr)
        return kf.run(M, MC_PARAMS, fl, x0, P0, full_cov=(0, 9))

    est = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(43), RUNS), flights, truth)
    return est, truth


def test_eskf_is_consistent_nees_and_nis(monte_carlo):
    est, truth = monte_carlo
    assert bool(est.healthy.all())
    x = np.asarray(est.x)
    P = np.asarray(est.P)
    e_pv = x[:, :, 0:6] - np.concatenate([truth.pos, truth.vel], -1)
    e_th = np.asarray(eskf.attitude_error(est.x[:, :, 6:10], truth.quat))
    an_pv = nees(e_pv[:, EVAL], P[:, EVAL, 0:6, 0:6]).mean(0)
    an_th = nees(e_th[:, EVAL], P[:, EVAL, 6:9, 6:9]).mean(0)
    nis = np.asarray(est.nis)[:, EVAL]  # ranges every 10 steps: present at every EVAL step
    assert bool(np.asarray(est.accepted)[:, EVAL].all())
    an_nis = nis.mean(axis=(0, 2))
    print(
        f"\nESKF mean NEES p,v {an_pv.mean():.2f} (6 dof, band {chi2_band(6, RUNS)}), "
        f"attitude {an_th.mean():.2f} (3 dof, band {chi2_band(3, RUNS)}), "
        f"NIS {an_nis.mean():.3f} (1 dof, band {chi2_band(1, 4 * RUNS)})"
    )
    _check_band(an_pv, 6, RUNS)
    _check_band(an_th, 3, RUNS)
    _check_band(an_nis, 1, 4 * RUNS)
    # bias estimates converge to the truth (same sign convention: a_m = a + b_a + n_a)
    ba_err = x[:, -1, 10:13] - np.asarray(truth.acc_bias[:, -1])
    assert np.sqrt(np.mean(ba_err**2)) < 0.3 * float(INIT.acc_bias[0])


def test_anchor_plane_mirror_fits_the_ranges_and_height_aiding_removes_it():
    """The simulator's anchors are nearly coplanar (z 1.70–1.90 m) and the flight is 0.8 m below
    them: the height mirrored through their plane fits the ranges almost as well.  Started there
    (with PARAMS' 0.3 m position 1-σ), eskf stays on the mirror for the whole flight while its
    ranges look consistent (mean NIS near 1).  A height reading (σ 0.05 m at 10 Hz, what a ToF
    ranger gives) brings it to the truth."""
    fl, tr = simulate(jax.random.PRNGKey(4), CFG, SIM)
    za = float(np.mean(np.asarray(fl.anchors)[:, 2]))
    x0, P0 = M.init(PARAMS, tr.pos[0], tr.vel[0], tr.quat[0])
    x0 = x0.at[2].set(2 * za - tr.pos[0, 2])  # the mirror of the true start
    late = np.arange(T := int(fl.t.shape[0])) >= 1000  # after 10 s
    est = kf.run(M, PARAMS, fl, x0, P0)
    z = np.asarray(est.position)[:, 2]
    mirror = 2 * za - np.asarray(tr.pos)[:, 2]
    m = np.asarray(fl.range_mask)
    nis = np.asarray(est.nis)[late][m[late]].mean()
    assert np.abs(z - mirror)[late].mean() < 0.1, np.abs(z - mirror)[late].mean()
    assert np.abs(z - np.asarray(tr.pos)[:, 2])[late].min() > 1.0
    assert nis < 2.0, nis  # the ranges hardly object: 1 dof, near 1
    # with a height reading every 10 steps, the same start converges
    hm = (np.arange(T) % 10) == 5
    noise = 0.05 * np.asarray(jax.random.normal(jax.random.PRNGKey(5), (T,)))
    fh = fl._replace(height=jnp.asarray(np.asarray(tr.pos)[:, 2] + noise), height_mask=jnp.asarray(hm))
    eh = kf.run(M, PARAMS._replace(sigma_h=jnp.asarray(0.05)), fh, x0, P0)
    err = np.linalg.norm(np.asarray(eh.position) - np.asarray(tr.pos), axis=1)
    assert err[late].mean() < 0.1, err[late].mean()
    # the runs warn of it: these anchors are flat, and the note goes away with heights
    from jaxnav.multilateration import FLAT_ANCHORS, anchor_flatness, mirror_note

    assert anchor_flatness(fl.anchors) < FLAT_ANCHORS
    assert "mirror" in mirror_note(fl, uses_height=False)
    assert mirror_note(fh, uses_height=True) is None


def test_anchor_flatness():
    """0 for coplanar anchors, 1 for a cube's corners, NaN below 3 distinct anchors; a tilted
    plane is as flat as a level one."""
    from jaxnav.multilateration import anchor_flatness

    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    np.testing.assert_allclose(anchor_flatness(cube), 1.0)
    plane = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [4, 4, 0], [2, 1, 0]], float)
    assert anchor_flatness(plane) < 1e-12
    c, s = np.cos(0.7), np.sin(0.7)
    tilt = plane @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T + 5.0
    assert anchor_flatness(tilt) < 1e-12
    assert np.isnan(anchor_flatness(plane[:2]))
    assert np.isnan(anchor_flatness(np.repeat(plane[:1], 4, axis=0)))


# --------------------------------------------------------------------------------------------
# RTS smoother


def _numpy_rts(A, B, Qw, x0, P0, Hs, zs, masks, r):
    """Textbook KF (batch update) followed by the textbook RTS smoother, NumPy."""
    xf, Pf, xp, Pp = _numpy_kf(A, B, Qw, x0, P0, Hs, zs, masks, r, return_priors=True)
    xs, Ps = [xf[-1]], [Pf[-1]]
    for k in range(len(zs) - 2, -1, -1):
        C = Pf[k] @ A.T @ np.linalg.inv(Pp[k])
        xs.append(xf[k] + C @ (xs[-1] - xp[k]))
        Ps.append(Pf[k] + C @ (Ps[-1] - Pp[k]) @ C.T)
    return np.array(xs[::-1]), np.array(Ps[::-1])


@pytest.mark.parametrize("solver", ["solve", "cholesky", "pinv"])
def test_smoother_on_linear_model_equals_numpy_rts(solver):
    n, dt = 6, 0.1
    A, B, Hs, r, zs, masks, params, flight, x0, P0 = linear_problem(seed=11, n=n, T=200, dt=dt)
    model = _linear_model(jnp.asarray(A), jnp.asarray(B), n)
    est, sm = run_and_smooth(model, params, flight, jnp.asarray(x0), jnp.asarray(P0), solver=solver, full_cov=True)
    xr, Pr = _numpy_rts(A, B, 0.09 * np.eye(3), x0, P0, Hs, zs, masks, r)
    np.testing.assert_allclose(sm.x, xr, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sm.P, Pr, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sm.P_diag, np.diagonal(Pr, axis1=1, axis2=2), rtol=0, atol=1e-10)
    np.testing.assert_allclose(sm.x[-1], est.x[-1], rtol=0, atol=0)
    # one diagonal block of the smoothed covariance: that block of the NumPy reference
    blk = rts_smooth(model, est, solver=solver, full_cov=(1, 4))
    np.testing.assert_allclose(blk.P, Pr[:, 1:4, 1:4], rtol=0, atol=1e-10)
    np.testing.assert_allclose(blk.x, xr, rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="full_cov"):
        rts_smooth(model, est, full_cov=(2, n + 1))


def test_smoother_needs_stored_predictions():
    T = 5
    est = kf.Estimates(
        x=jnp.zeros((T, 16)),
        P_diag=jnp.zeros((T, 15)),
        position=jnp.zeros((T, 3)),
        innovation=jnp.zeros((T, 4)),
        innovation_var=jnp.zeros((T, 4)),
        nis=jnp.zeros((T, 4)),
        accepted=jnp.zeros((T, 4), bool),
        healthy=jnp.ones(T, bool),
    )
    with pytest.raises(ValueError, match="store_predictions"):
        rts_smooth(M, est)
    with pytest.raises(ValueError, match="full"):
        rts_smooth(
            M,
            est._replace(P=jnp.zeros((T, 6, 6)), x_pred=est.x, P_pred=jnp.zeros((T, 15, 15)), F=jnp.zeros((T, 15, 15))),
        )


@pytest.mark.slow
def test_smoother_beats_filter_and_the_other_models():
    """Same 8 simulated 30 s flights (Table 1 IMU with turn-on biases) for every estimator."""
    flights, truth = _flights(8, 7, default_sim_params())
    keys = jax.random.split(jax.random.PRNGKey(8), 8)
    res, grow = {}, {}
    for name, model in (("basic", MODELS["basic"]), ("two_level", MODELS["two_level"]), ("eskf", M)):

        def one(k, fl, tr, model=model):
            x0, P0 = _start(model, PARAMS, k, tr)
            est, sm = run_and_smooth(model, PARAMS, fl, x0, P0)
            Pf = jnp.diagonal(est.P, axis1=-2, axis2=-1)
            # worst relative increase of a p, v variance by smoothing (0 in exact arithmetic)
            g = jnp.max((sm.P_diag[:, :6] - Pf[:, :6]) / Pf[:, :6])
            # every coordinate for the ESKF (the additive models' 4-vector q has its smoothed and
            # filtered covariances on different tangent planes)
            k_all = model.n_err if model.err_dim > 0 else 6
            ok = jnp.all(sm.P_diag[:, :k_all] <= Pf[:, :k_all] * (1 + 1e-9) + 1e-15)
            return est.position, sm.position, ok, g

        # two flights at a time: the stored covariances of all 8 at once took the worker past 2 GB
        pf, ps, shrink, g = jax.jit(lambda *a: jax.lax.map(lambda b: one(*b), a, batch_size=2))(keys, flights, truth)
        ef = np.linalg.norm(np.asarray(pf) - truth.pos, axis=-1).mean()
        es = np.linalg.norm(np.asarray(ps) - truth.pos, axis=-1).mean()
        res[name], grow[name] = (ef, es), float(np.max(g))
        assert np.isfinite(es), name
        if name != "two_level":
            assert bool(np.all(shrink)), name  # smoothing never increases the variances
    print(
        "\nmean position error [m] filter / RTS smoother: "
        + ", ".join(f"{k} {f:.4f} / {s:.4f}" for k, (f, s) in res.items())
        + f"; worst p,v variance growth by smoothing {grow}"
    )
    for name in ("two_level", "eskf"):
        assert res[name][1] < 0.6 * res[name][0], res
    assert res["basic"][1] < res["basic"][0], res  # no bias states: the smoother cannot fix that
    assert res["eskf"][0] < 0.5 * res["basic"][0], res
    assert res["eskf"][1] <= res["two_level"][1], res
    # the ESKF and the (sound) two-level model are the same filter in other coordinates
    assert abs(res["eskf"][0] - res["two_level"][0]) < 0.02 * res["eskf"][0], res


def test_smoother_is_consistent():
    """Smoothed NEES (p, v joint and attitude) over 40 simulated 20 s flights, in the 95 % band."""
    runs, cfg = 40, SimConfig(duration=20.0)
    flights, truth = _flights(runs, 31, SIM, cfg)
    idx = np.arange(100, 2000, 95)  # 20 times

    def one(k, fl, tr):
        x0, P0 = _start(M, PARAMS, k, tr)
        _, sm = run_and_smooth(M, PARAMS, fl, x0, P0, full_cov=True)
        return sm.x[idx], sm.P[idx][:, :9, :9]

    keys = jax.random.split(jax.random.PRNGKey(32), runs)
    # in chunks of 8 flights: the stored covariances of all 40 at once take a worker near 2 GB
    xs, Ps = jax.jit(lambda *a: jax.lax.map(lambda b: one(*b), a, batch_size=8))(keys, flights, truth)
    xs, Ps = np.asarray(xs), np.asarray(Ps)
    e_pv = xs[..., 0:6] - np.concatenate([truth.pos, truth.vel], -1)[:, idx]
    e_th = np.asarray(eskf.attitude_error(jnp.asarray(xs[..., 6:10]), truth.quat[:, idx]))
    an_pv = nees(e_pv, Ps[..., 0:6, 0:6]).mean(0)
    an_th = nees(e_th, Ps[..., 6:9, 6:9]).mean(0)
    print(
        f"\nRTS smoothed mean NEES p,v {an_pv.mean():.2f} (6 dof, band {chi2_band(6, runs)}), "
        f"attitude {an_th.mean():.2f} (3 dof, band {chi2_band(3, runs)})"
    )
    _check_band(an_pv, 6, runs)
    _check_band(an_th, 3, runs)


def test_gradient_through_filter_and_smoother_is_finite_and_right():
    fl, tr = simulate(jax.random.PRNGKey(2), SimConfig(duration=4.0), SIM)

    def loss(log_sr, huber_k):
        p = PARAMS._replace(sigma_r=jnp.exp(log_sr), huber_k=huber_k)
        x0, P0 = M.init(p, tr.pos[0], tr.vel[0], tr.quat[0])
        _, sm = run_and_smooth(M, p, fl, x0, P0)
        return jnp.mean(jnp.sum((sm.position - tr.pos) ** 2, -1))

    f = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    x = jnp.log(0.1)
    for k in (jnp.inf, 1.5):
        _, (g, gk) = f(x, k)
        assert bool(jnp.isfinite(g)) and float(g) != 0.0
        assert bool(jnp.isfinite(gk))
    h = 1e-5
    fd = (f(x + h, jnp.inf)[0] - f(x - h, jnp.inf)[0]) / (2 * h)
    np.testing.assert_allclose(f(x, jnp.inf)[1][0], fd, rtol=1e-5)


# --------------------------------------------------------------------------------------------
# Robust updates


MIXTURE = dict(nlos_prob=0.2, nlos_mean=1.25, nlos_sd=1.5 / np.sqrt(12.0))


@pytest.mark.slow
def test_nlos_outliers_gated_huber_and_ungated():
    """20 % NLOS ranges (+0.5…2 m): the 99 % χ²(1) gate keeps the error within 1.2× of the clean
    run; without it the error is much worse; Huber (k = 1.5) alone is in between; the LOS / NLOS
    mixture update with the simulator's NLOS model stays within 1.2× too, and costs little on the
    clean flights.  (A 3-σ gate,
    9.0, lets early outliers through while √S is still ~0.3 m: see docs/eskf.md.)"""
    n = 8
    clean_f, clean_t = _flights(n, 5)
    nlos_f, nlos_t = _flights(n, 5, SIM._replace(nlos_prob=jnp.asarray(0.2)))
    np.testing.assert_array_equal(clean_t.pos, nlos_t.pos)
    assert 0.15 < float(np.asarray(nlos_t.nlos).sum() / np.asarray(nlos_f.range_mask).sum()) < 0.25
    gated = PARAMS._replace(gate=jnp.asarray(GATE_99))
    e = {
        "clean, gated": _mean_errors(M, gated, clean_f, clean_t).mean(),
        "nlos, gated": _mean_errors(M, gated, nlos_f, nlos_t).mean(),
        "nlos, ungated": _mean_errors(M, PARAMS, nlos_f, nlos_t).mean(),
        "nlos, huber 1.5": _mean_errors(M, PARAMS._replace(huber_k=1.5), nlos_f, nlos_t).mean(),
        "nlos, gated + huber": _mean_errors(M, gated._replace(huber_k=1.5), nlos_f, nlos_t).mean(),
        # the simulator's own NLOS model: 20 %, excess uniform on 0.5…2 m (mean 1.25, 1-σ 0.43 m)
        "nlos, gated + mixture": _mean_errors(M, gated._replace(**MIXTURE), nlos_f, nlos_t).mean(),
        "clean, gated + mixture": _mean_errors(M, gated._replace(**MIXTURE), clean_f, clean_t).mean(),
    }
    print("\nNLOS mean position error [m]: " + ", ".join(f"{k} {v:.4f}" for k, v in e.items()))
    assert e["nlos, gated"] < 1.2 * e["clean, gated"], e
    assert e["nlos, ungated"] > 2.0 * e["nlos, gated"], e
    assert e["nlos, huber 1.5"] < e["nlos, ungated"], e
    assert e["nlos, gated + mixture"] < 1.2 * e["clean, gated"], e
    assert e["clean, gated + mixture"] < 1.2 * e["clean, gated"], e  # little cost where there is no NLOS


def test_recovery_reacquires_a_lost_filter():
    """Start 2.5 m off with a confident P0: the gate then rejects every range for ever; with
    ``recover_after = 1 s`` the p, v covariance is inflated until the ranges pass again."""
    fl, tr = simulate(jax.random.PRNGKey(4), CFG, SIM)
    params = PARAMS._replace(gate=jnp.asarray(GATE_99))
    x0, P0 = M.init(params, tr.pos[0], tr.vel[0], tr.quat[0])
    x0 = x0.at[0:3].add(jnp.array([2.0, -1.5, 0.3]))
    P0 = P0.at[0:3, 0:3].set(jnp.eye(3) * 0.05**2)
    lost = kf.run(M, params, fl, x0, P0)
    rec = kf.run(M, params._replace(recover_after=1.0), fl, x0, P0)
    e_lost = np.linalg.norm(np.asarray(lost.position) - tr.pos, axis=-1)
    e_rec = np.linalg.norm(np.asarray(rec.position) - tr.pos, axis=-1)
    has = np.asarray(fl.range_mask)
    first = int(np.argmax(np.asarray(rec.accepted).any(-1)))
    print(
        f"\nrecovery: first accepted range at {float(fl.t[first]):.2f} s; final error "
        f"{e_rec[-1]:.3f} m (without recovery {e_lost[-1]:.2f} m, "
        f"{np.asarray(lost.accepted).sum()} of {has.sum()} ranges accepted)"
    )
    assert np.asarray(lost.accepted).sum() < 0.05 * has.sum() and e_lost[-1] > 1.0
    assert first * float(fl.t[1]) < 5.0
    assert e_rec[1000:].mean() < 0.1
    assert np.asarray(rec.accepted)[1000:][has[1000:]].mean() > 0.95
    # with recovery enabled, a filter that never loses lock is unchanged
    x1, P1 = _start(M, params, jax.random.PRNGKey(9), tr)
    a = kf.run(M, params, fl, x1, P1)
    b = kf.run(M, params._replace(recover_after=1.0), fl, x1, P1)
    np.testing.assert_array_equal(a.x, b.x)


def _static_flight(params, T=2000, dt=0.01, seed=1):
    """A vehicle standing level at p = (1, 2, 0.5) m for T·dt s: IMU white noise at the params'
    densities, ranges to 4 anchors at 1 Hz with σ_r = 0.1 m."""
    rng = np.random.default_rng(seed)
    nz = params.noise
    p_true = np.array([1.0, 2.0, 0.5])
    anchors = np.array([[0, 0, 2.0], [5, 0, 0.2], [0, 5, 2.5], [5, 5, 0.5]])
    acc = np.array([0, 0, float(params.g0)]) + rng.normal(size=(T, 3)) * np.asarray(nz.sigma_w_acc) / np.sqrt(dt)
    gyr = rng.normal(size=(T, 3)) * np.asarray(nz.sigma_w_gyr) / np.sqrt(dt)
    mask = np.zeros((T, 4), bool)
    mask[::100] = True
    r = np.linalg.norm(p_true - anchors, axis=1) + 0.1 * rng.normal(size=(T, 4))
    fl = Flight(
        t=jnp.arange(T) * dt,
        accel=jnp.asarray(acc),
        gyro=jnp.asarray(gyr),
        ranges=jnp.asarray(r * mask),
        range_mask=jnp.asarray(mask),
        anchors=jnp.asarray(anchors, float),
    )
    return fl, p_true


@pytest.mark.parametrize("name", ["eskf", "two_level", "basic"])
def test_zero_velocity_update_holds_a_vehicle_at_rest(name):
    """20 s at rest, ranges at 1 Hz.  Marked ``stationary``, every INS model holds its velocity
    1-σ at the steady state of a random walk (per-step variance q = σ_w,a² dt) observed with
    R = σ_zupt² every step, √P ≈ (q R)^¼ ≈ 2 mm/s, and the velocity estimate inside 4.5 σ; only
    the ranges bound it without the mask (≥ 5× larger).  Knowing v = 0 also lets the ranges
    average into one position: its 1-σ ends at under half of the unmarked run's."""
    params = default_params(sigma_r=0.1, init=INIT)._replace(sigma_zupt=jnp.asarray(0.01))
    dt = 0.01
    fl, p_true = _static_flight(params, dt=dt)
    T = fl.t.shape[0]
    m = MODELS[name]
    x0, P0 = m.init(params, jnp.asarray(p_true + [0.2, -0.1, 0.1]), jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    still = kf.run(m, params, fl._replace(stationary=jnp.ones(T, bool)), x0, P0)
    free = kf.run(m, params, fl, x0, P0)
    sd_v = np.sqrt(np.asarray(still.P_diag)[:, 3:6])
    q = float(np.max(np.asarray(params.noise.sigma_w_acc))) ** 2 * dt
    assert sd_v[-1].max() <= 1.5 * (q * 0.01**2) ** 0.25
    assert (np.abs(np.asarray(still.x)[100:, 3:6]) / sd_v[100:]).max() < 4.5
    assert np.sqrt(np.asarray(free.P_diag)[-1, 3:6]).max() >= 5 * sd_v[-1].max()
    sd_p = np.sqrt(np.asarray(still.P_diag)[-1, :3])
    assert sd_p.max() < 0.5 * np.sqrt(np.asarray(free.P_diag)[-1, :3]).max()
    assert np.all(np.abs(np.asarray(still.position)[-1] - p_true) < 4 * sd_p)
