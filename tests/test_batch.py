"""Batched and differentiable runs: vmapped sweeps, padding, sharding, gradients, tuning, CLI."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import filter as kf
from jaxnav import sweep as sw
from jaxnav import tune as tn
from jaxnav.cli import main
from jaxnav.errors import InputError
from jaxnav.sim import SimConfig, simulate

ROOT = Path(__file__).resolve().parents[1]


def _sim(duration, seed=0):
    return simulate(jax.random.PRNGKey(seed), SimConfig(duration=duration))[0]


def _head(flight, n):
    return flight._replace(**{k: getattr(flight, k)[:n] for k in sw.time_leaves(flight)})


@pytest.fixture(scope="module")
def sim30():
    """The 30 s simulated circle flight (seed 0); shorter tests take its first steps."""
    return _sim(30.0)


def test_sweep_minimum_is_the_simulators_tau_b_and_sigma_r():
    # 240 s flight, raw IMU (the simulator's noise is then the filter's true noise): on a 3 × 3 grid
    # the mean position error is least at the simulator's τ_b,a = 100 s and σ_r = 0.1 m.  A 60 s
    # flight does not separate τ_b,a = 100 from 1000 s by its error (ties within 1 % on some
    # seeds and jax random streams, docs/reliability.md §4); 240 s did on all 8 flights tried.
    prep = sw.prepare(_sim(240.0), "two_level_raw", name="sim240")
    batch = sw.make_batch([prep])
    spec = {"tau_b_acc": [10.0, 100.0, 1000.0], "sigma_r": [0.03, 0.1, 0.3]}
    res = sw.sweep(batch, tuple(spec), sw.grid_points(spec), chunk=9, progress=False, spec=spec)
    best = sw.best(res)
    assert (best["tau_b_acc"], best["sigma_r"]) == (100.0, 0.1)
    assert all(r["healthy"] for r in sw.rows(res))
    # the innovation likelihood (no truth) picks the same σ_r
    assert sw.best(res, by="nll")["sigma_r"] == 0.1


@pytest.fixture(scope="module")
def nlos60():
    """60 s simulated flight with 20 % NLOS ranges (longer by U(0.5, 2) m: mean 1.25 m, 1-σ 0.43 m)."""
    from jaxnav.sim import default_sim_params

    fl, tr = simulate(jax.random.PRNGKey(4), SimConfig(duration=60.0), default_sim_params(nlos_prob=jnp.asarray(0.2)))
    assert 0.15 < float(tr.nlos.sum() / fl.range_mask.sum()) < 0.25
    return fl


def test_sweep_of_a_mixture_filter_scores_the_mixture_likelihood_and_finds_the_simulators_nlos_model(nlos60):
    # With the mixture update on, the sweep's NLL is the mixture's own likelihood
    # (jaxnav.calibrate.mixture_nll of the same run, per range) and, over a grid of NLOS
    # probabilities and means, it is least at the simulator's values: the likelihood the filter
    # assumes identifies its NLOS model (no truth).
    from jaxnav.calibrate import mixture_nll
    from jaxnav.config import preset

    fl = nlos60
    mix = dict(nlos_prob=0.2, nlos_mean=1.25, nlos_sd=1.5 / np.sqrt(12.0))
    prep = sw.prepare(fl, "eskf", preset("sim")._replace(**mix), name="nlos20")
    batch = sw.make_batch([prep])
    spec = {"nlos_prob": [0.05, 0.2, 0.5], "nlos_mean": [0.5, 1.25, 2.5]}
    res = sw.sweep(batch, tuple(spec), sw.grid_points(spec), progress=False)
    best = sw.best(res, by="nll")
    assert (best["nlos_prob"], best["nlos_mean"]) == (0.2, 1.25), sw.rows(res)
    # the reference: the same run, scored by calibrate.mixture_nll
    x0, P0 = sw.initial(batch.model, batch.base_dim, batch.bias, prep.params, prep.start)
    est = kf.run(batch.model, prep.params, sw.pad_flight(fl, fl.t.shape[0]), x0, P0)
    ref = float(mixture_nll(est, fl.range_mask, **mix)) / int(fl.range_mask.sum())
    k = [i for i, v in enumerate(np.asarray(res.values)) if tuple(v) == (0.2, 1.25)][0]
    np.testing.assert_allclose(float(res.metrics["nll"][k, 0]), ref, rtol=1e-10)
    # with the mixture off, the capped Gaussian NLL as before
    off = sw.prepare(fl, "eskf", preset("sim"), name="gauss")
    assert off.params.nlos_prob is None
    r_off = sw.sweep(sw.make_batch([off]), ("sigma_r",), np.array([[0.1]]), progress=False)
    est0 = kf.run(
        batch.model,
        off.params._replace(sigma_r=jnp.full_like(off.params.sigma_r, 0.1)),
        sw.pad_flight(fl, fl.t.shape[0]),
        *sw.initial(batch.model, batch.base_dim, batch.bias, off.params, off.start),
    )
    s = sw.reduce_stats(sw.step_stats(est0, sw.pad_flight(fl, fl.t.shape[0])))
    np.testing.assert_allclose(float(r_off.metrics["nll"][0, 0]), float(s["nll"]), rtol=1e-10)


@pytest.mark.slow
def test_tuning_the_nlos_model_by_nll_recovers_the_simulators(nlos60):
    # From a wrong NLOS model (π 0.05 instead of 0.2, excess mean 0.5 instead of 1.25 m), Adam on the
    # mixture likelihood (no truth) recovers both within 30 %.  The probability moves on the logit
    # scale (tune.LOGIT), so it stays in (0, 1) at every step.
    from jaxnav.config import preset

    cfg = preset("sim")._replace(nlos_prob=0.05, nlos_mean=0.5, nlos_sd=1.5 / np.sqrt(12.0))
    batch = sw.make_batch([sw.prepare(nlos60, "eskf", cfg, name="nlos20")])
    res = tn.tune(batch, ("nlos_prob", "nlos_mean"), "nll", steps=30)
    assert res.start == {"nlos_prob": 0.05, "nlos_mean": 0.5}
    assert abs(res.final["nlos_prob"] / 0.2 - 1) < 0.3, res.final
    assert abs(res.final["nlos_mean"] / 1.25 - 1) < 0.3, res.final
    assert res.history[-1] < res.history[0]
    # θ → values: σ(logit(0.05) + θ) for the probability, 0.5·exp(θ) for the mean
    th = np.asarray(res.theta)
    np.testing.assert_allclose(res.final["nlos_prob"], 1 / (1 + 19 * np.exp(-th[0])), rtol=1e-12)
    np.testing.assert_allclose(res.final["nlos_mean"], 0.5 * np.exp(th[1]), rtol=1e-12)
    # the gradient through the logit parameter and the mixture update, as the tuning computed it
    # (the same objective and program): central finite differences
    f, f_and_grad = tn.make_objective(batch, ("nlos_prob", "nlos_mean"), "nll")
    theta, h = jnp.array([0.7, 0.5]), 1e-5
    g = np.asarray(f_and_grad(theta)[1])
    fd = np.array([(float(f(theta + h * e)) - float(f(theta - h * e))) / (2 * h) for e in np.eye(2)])
    assert np.all(np.abs(g) > 0)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=0)


def test_tuning_a_probability_needs_a_start_inside_0_1(sim30):
    from jaxnav.errors import InputError

    batch = sw.make_batch([sw.prepare(_head(sim30, 50), "basic")])  # mixture off: nlos_prob None
    with pytest.raises(InputError, match="nlos_prob is tuned on the logit scale"):
        tn.tune(batch, ("nlos_prob",), "nll", steps=1)


def test_padded_run_equals_unpadded_on_the_common_prefix(sim30):
    # padding is model-independent: the 10-state basic model keeps this test fast
    full, short = _head(sim30, 500), _head(_sim(30.0, seed=3), 321)
    p_full, p_short = sw.prepare(full, "basic"), sw.prepare(short, "basic")
    batch = sw.make_batch([p_full, p_short])
    assert batch.flights.t.shape == (2, 500) and batch.n_steps == (500, 321)
    model = batch.model
    x0, P0 = sw.initial(model, batch.base_dim, batch.bias, p_short.params, p_short.start)
    filled = sw.pad_flight(short, 321)  # optional leaves filled in, no step added
    ref = kf.run(model, p_short.params, filled, x0, P0)
    padded = jax.tree_util.tree_map(lambda a: a[1], batch.flights)
    est = kf.run(model, p_short.params, padded, x0, P0)
    for f in ("x", "P_diag", "position", "innovation", "innovation_var", "nis", "accepted", "healthy"):
        np.testing.assert_array_equal(np.asarray(getattr(est, f))[:321], np.asarray(getattr(ref, f)), err_msg=f)
    assert bool(jnp.all(est.healthy))
    # the padded steps change (almost) nothing and count in no metric
    assert float(jnp.max(jnp.abs(est.x[-1] - est.x[320]))) < 1e-6
    assert not bool(jnp.any(padded.range_mask[321:])) and not bool(jnp.any(padded.truth_valid[321:]))
    # padded range columns (mask always False) change nothing either
    wide = sw.pad_flight(short, 321, n_cols=6)
    pw = p_short.params._replace(sigma_r=jnp.concatenate([p_short.params.sigma_r, jnp.full(2, 0.1)]))
    est_w = kf.run(model, pw, wide, x0, P0)
    np.testing.assert_array_equal(np.asarray(est_w.x), np.asarray(ref.x))
    np.testing.assert_array_equal(np.asarray(est_w.P_diag), np.asarray(ref.P_diag))
    # per-range noise and moving anchors (jaxnav.cooperative) pad the same way: steps and columns
    T0, M0 = 321, int(short.anchors.shape[0])
    sd = jnp.full((T0, M0), 0.2).at[::3].set(0.0)
    trk = jnp.broadcast_to(short.anchors, (T0, M0, 3)) + 0.05 * jnp.sin(jnp.arange(T0))[:, None, None]
    moving = short._replace(range_sd=sd, anchor_track=trk)
    ref_m = kf.run(model, p_short.params, sw.pad_flight(moving, T0), x0, P0)
    est_m = kf.run(model, pw, sw.pad_flight(moving, 500, n_cols=6), x0, P0)
    np.testing.assert_array_equal(np.asarray(est_m.x)[:T0], np.asarray(ref_m.x))
    assert float(jnp.max(jnp.abs(ref_m.x - ref.x))) > 1e-3  # and they are used
    filled = sw.pad_flight(short, T0, range_sd=True, anchor_track=True)  # absent → sigma_r, fixed anchors
    np.testing.assert_array_equal(np.asarray(kf.run(model, p_short.params, filled, x0, P0).x), np.asarray(ref.x))
    # the batched sweep's metrics of the padded flight equal those of its unpadded run
    res = sw.sweep(batch, ("sigma_r",), np.array([[float(p_short.params.sigma_r[0])]]), progress=False)
    single = sw.reduce_stats(sw.step_stats(ref, filled))
    for k in ("mean_error_m", "nll", "n_truth", "n_ranges"):
        np.testing.assert_allclose(res.metrics[k][0, 1], float(single[k]), rtol=1e-12, err_msg=k)


def _sum_position(params, acc, est, row):
    """A fold that totals the positions where the row's flag is set and counts unhealthy steps."""
    return (acc[0] + jnp.where(row, est.position, 0.0), acc[1] + (~est.healthy).astype(jnp.int32))


def test_folded_run_equals_the_stacked_estimates_reduced(sim30):
    """``fold`` reduces step by step what a run would stack: the same totals (to rounding) for the
    reduced-block model from a reduced or a full P0, the same carry, and a P0 vouched for as
    reduced that is not marks the run unhealthy as the stacked run's step 0 does."""
    fl = sw.pad_flight(_head(sim30, 300), 300)
    prep = sw.prepare(fl, "two_level_raw")
    model, p = sw.make_batch([prep]).model, prep.params
    x0, P0 = sw.initial(model, model.dim, "none", p, prep.start)
    flags = jnp.arange(300) % 3 == 0
    fold = kf.Fold(_sum_position, (jnp.zeros(3), jnp.zeros((), jnp.int32)), flags)
    for reduced in (True, False):
        est, c_ref = kf.run(model, p, fl, x0, P0, p0_reduced=reduced, return_carry=True)
        (tot, bad), c = kf.run(model, p, fl, x0, P0, p0_reduced=reduced, return_carry=True, fold=fold)
        ref = jnp.sum(jnp.where(flags[:, None], est.position, 0.0), axis=0)
        np.testing.assert_allclose(np.asarray(tot), np.asarray(ref), rtol=1e-13, atol=0)
        assert int(bad) == 0
        for a, b in zip(c, c_ref):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-18)
        stats = sw.stats_fold(fl, x0.dtype)
        folded = sw.reduce_stats(kf.run(model, p, fl, x0, P0, p0_reduced=reduced, products="dots", fold=stats))
        stacked = sw.reduce_stats(sw.step_stats(est, fl, 16.0, p))
        for k in ("mean_error_m", "nll", "n_truth", "n_ranges"):
            np.testing.assert_allclose(float(folded[k]), float(stacked[k]), rtol=1e-11, err_msg=k)
        assert bool(folded["healthy"])
    bad_P0 = P0.at[12, 12].set(1.0)  # outside the reduced block
    est = kf.run(model, p, fl, x0, bad_P0, p0_reduced=True)
    _, bad = kf.run(model, p, fl, x0, bad_P0, p0_reduced=True, fold=fold)
    assert not bool(est.healthy[0]) and int(bad) == int(jnp.sum(~est.healthy)) == 1


_SHARD_SCRIPT = textwrap.dedent("""
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jaxnav import sweep as sw
    from jaxnav.sim import SimConfig, simulate
    assert len(jax.devices()) == 2, jax.devices()
    fl = [simulate(jax.random.PRNGKey(s), SimConfig(duration=3.0))[0] for s in (0, 1)]
    fl[1] = fl[1]._replace(**{k: getattr(fl[1], k)[:200] for k in sw.time_leaves(fl[1])})  # padded batch
    batch = sw.make_batch([sw.prepare(f, "basic") for f in fl])
    spec = {"sigma_r": [0.05, 0.1, 0.2], "sigma_w_acc": [0.003, 0.03]}
    v = sw.grid_points(spec)
    a = sw.sweep(batch, tuple(spec), v, chunk=3, shard=True, progress=False)
    b = sw.sweep(batch, tuple(spec), v, chunk=3, shard=False, progress=False)
    assert a.n_devices == 2 and a.chunk == 4 and b.n_devices == 1
    for k in a.metrics:
        assert a.metrics[k].shape == (6, 2), a.metrics[k].shape
        if k in ("n_truth", "n_ranges", "healthy"):
            assert np.array_equal(a.metrics[k], b.metrics[k]), k
        else:  # XLA compiles the partitioned program differently: equal to a few ulp, not bitwise
            np.testing.assert_allclose(a.metrics[k], b.metrics[k], rtol=1e-12, atol=0, err_msg=k)
    print("SHARDED_EQUAL", max(float(np.max(np.abs(a.metrics[k] / b.metrics[k] - 1))) for k in ("mean_error_m", "nll")))
""")


@pytest.mark.slow
def test_sharded_equals_unsharded_on_two_host_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, "-c", _SHARD_SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED_EQUAL" in out.stdout


@pytest.mark.slow
def test_gradients_match_central_finite_differences(sim30):
    # both objectives through the √T-checkpointed blocks, float64, at an off-nominal point
    prep = sw.prepare(_head(sim30, 300), "two_level_raw")
    batch = sw.make_batch([prep])
    names = ("sigma_r", "sigma_w_acc", "tau_b_acc")
    p0 = jax.tree_util.tree_map(lambda a: a[0], batch.params)
    fl = jax.tree_util.tree_map(lambda a: a[0], batch.flights)
    st = jax.tree_util.tree_map(lambda a: a[0], batch.starts)

    def both(theta, block=None):
        p = tn.apply_theta(p0, names, theta)
        x0, P0 = sw.initial(batch.model, batch.base_dim, batch.bias, p, st)
        s = tn.blocked_stats(batch.model, p, fl, x0, P0, block, p0_reduced=True)  # as tune.objective
        return jnp.stack([tn.objective_value(s, "nll"), tn.objective_value(s, "truth")])

    theta = jnp.array([0.3, -0.4, 0.2])
    f = jax.jit(both)
    J = np.asarray(jax.jit(jax.jacrev(both))(theta))
    # forward mode (tune's choice for small θ) through the same blocks: the same Jacobian
    np.testing.assert_allclose(np.asarray(jax.jit(jax.jacfwd(both))(theta)), J, rtol=1e-10, atol=0)
    # blocks (⌈√300⌉ = 18 steps) reproduce the single run
    np.testing.assert_allclose(np.asarray(f(theta)), np.asarray(jax.jit(lambda t: both(t, 0))(theta)), rtol=1e-12)
    h = 1e-5
    fd = np.stack([(np.asarray(f(theta + h * e)) - np.asarray(f(theta - h * e))) / (2 * h) for e in np.eye(3)], axis=1)
    assert np.all(np.abs(J) > 0)
    np.testing.assert_allclose(J, fd, rtol=1e-4, atol=0)


def test_forward_mode_gradient_equals_finite_differences_and_is_the_choice_for_small_theta(sim30):
    # tune's gradient for θ of ≤ FORWARD_MODE_MAX entries: one tangent per entry through the same
    # objective program; central differences of that objective are the independent reference
    assert (tn.grad_mode(1), tn.grad_mode(2), tn.grad_mode(3)) == ("forward", "forward", "reverse")
    assert tn.grad_mode(5, "forward") == "forward" and tn.grad_mode(1, "reverse") == "reverse"
    with pytest.raises(InputError, match="gradient mode"):
        tn.grad_mode(2, "backward")
    batch = sw.make_batch([sw.prepare(_head(sim30, 300), "two_level_raw")])
    names = ("sigma_r", "sigma_w_acc")
    f, f_and_grad = tn.make_objective(batch, names, "nll", grad="auto")
    theta, h = jnp.array([0.3, -0.4]), 1e-5
    v, g = (np.asarray(a) for a in f_and_grad(theta))
    np.testing.assert_allclose(v, float(f(theta)), rtol=1e-12)
    fd = np.array([(float(f(theta + h * e)) - float(f(theta - h * e))) / (2 * h) for e in np.eye(2)])
    assert g.shape == (2,) and np.all(np.abs(g) > 0)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=0)


@pytest.mark.slow
def test_tuning_by_nll_recovers_sigma_r_and_sigma_w_acc_from_10x_wrong():
    # 30 s, raw IMU: σ_r (R) and the accelerometer white noise σ_w,a (Q) both started 10× too large.
    # The IMU's σ_w,a is 30× Table 1's (0.07–0.12 m/s²/√Hz, an in-flight level: the px4 preset's is
    # 0.14).  With Table 1's own σ_w,a (0.002–0.004) the NLL per range changes by under 0.003 nats
    # between 0.5× and 5× σ_w,a: the ranges cannot see it, and recovering it was the optimiser's
    # luck (2.4× on jax 0.4.30's random stream; docs/reliability.md §4).  Here the NLL has a clear
    # minimum at the true σ_w,a, and 6 flights tried (two random streams) gave 0.99–1.16×.
    from jaxnav.config import preset
    from jaxnav.noise_model import table1_mpu6000
    from jaxnav.sim import default_sim_params

    nz = table1_mpu6000()
    nz = nz._replace(sigma_w_acc=30.0 * nz.sigma_w_acc)
    flight = simulate(jax.random.PRNGKey(0), SimConfig(duration=30.0), default_sim_params(noise=nz))[0]
    prep = sw.prepare(flight, "two_level_raw", preset("sim")._replace(noise=nz))
    names = ("sigma_r", "sigma_w_acc")
    true = {n: np.asarray(sw.get_param(prep.params, n)) for n in names}
    batch = tn.prepare_batch([prep], {n: 10 * float(np.mean(true[n])) for n in names})
    res = tn.tune(batch, names, "nll", steps=16)
    assert res.grad == "forward"  # two entries: grad="auto" takes forward mode
    for n in names:
        ratio = np.mean(res.final[n]) / np.mean(true[n])
        assert 0.7 < ratio < 1.3, (n, ratio)
    assert res.history[-1] < res.history[0]


@pytest.mark.slow
def test_tuning_sigma_r_col_by_nll_learns_each_anchors_noise():
    # 30 s simulated flight whose 4 anchors range with σ_r = 0.05, 0.1, 0.2, 0.3 m, filtered from
    # one σ_r = 0.1 m for all: one multiplier per range column, tuned by the innovation likelihood
    # (no truth), recovers each anchor's σ_r within 30 % (≈ 300 ranges each: ±4 % 1-σ) and
    # lowers the position error
    from jaxnav.sim import default_sim_params

    sig = np.array([0.05, 0.1, 0.2, 0.3])
    flight = simulate(jax.random.PRNGKey(3), SimConfig(duration=30.0), default_sim_params(sigma_r=jnp.asarray(sig)))[0]
    prep = sw.prepare(flight, "two_level_raw")
    batch = tn.prepare_batch([prep])
    res = tn.tune(batch, ("sigma_r_col",), "nll", steps=20)
    final = np.asarray(res.final["sigma_r_col"])
    assert final.shape == (4,) and np.allclose(res.start["sigma_r_col"], 0.1)
    assert np.all(np.abs(final / sig - 1) < 0.3), final
    assert res.theta.shape == (4,)
    before, after = tn.evaluate(batch)[0], tn.evaluate(batch, ("sigma_r_col",), res.theta)[0]
    assert after["mean_error_m"] < before["mean_error_m"]


def _one_json(capsys):
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    return json.loads(out[0])


def test_cli_sweep_and_tune_json(capsys, tmp_path):
    csv, png = tmp_path / "s.csv", tmp_path / "s.png"
    rc = main(
        [
            "sweep",
            "demo",
            "--duration",
            "3",
            "--method",
            "basic",
            "--param",
            "sigma_r=0.05,0.2",
            "--param",
            "tau_b=10,100",
            "--chunk",
            "3",
            "--json",
            "--csv",
            str(csv),
            "--plot",
            str(png),
        ]
    )
    assert rc == 0
    obj = _one_json(capsys)
    assert obj["n_points"] == 4 and obj["params"] == ["sigma_r", "tau_b"] and obj["mode"] == "grid"
    assert obj["best"]["mean_error_m"] is not None
    assert csv.read_text().count("\n") == 5 and png.stat().st_size > 1000
    rc = main(
        [
            "sweep",
            "demo",
            "--duration",
            "3",
            "--method",
            "basic",
            "--param",
            "sigma_r=0.05,0.2",
            "--param",
            "tau_b=10,100",
            "--chunk",
            "3",
            "--samples",
            "5",
            "--json",
        ]
    )
    obj = _one_json(capsys)
    assert rc == 0 and obj["mode"] == "samples" and obj["n_points"] == 5
    assert all(0.05 <= r["sigma_r"] <= 0.2 and 10 <= r["tau_b"] <= 100 for r in obj["rows"])
    rc = main(
        [
            "tune",
            "demo",
            "--duration",
            "3",
            "--method",
            "basic",
            "--params",
            "sigma_r",
            "--steps",
            "2",
            "--objective",
            "truth",
            "--json",
        ]
    )
    assert rc == 0
    obj = _one_json(capsys)
    assert obj["steps"] == 2 and len(obj["history"]) == 3 and obj["train"][0]["after"]["mean_error_m"] > 0
    assert obj["grad"] == "forward"  # one tuned entry


@pytest.mark.parametrize(
    "argv",
    [
        ["sweep", "demo", "--param", "bogus=1,2"],
        ["sweep", "demo", "--param", "sigma_r=0.1,abc"],
        ["sweep", "demo", "--param", "sigma_r"],
        ["sweep", "demo", "--param", "sigma_r=-1"],
        ["sweep", "demo"],
        ["tune", "demo", "--params", "bogus"],
    ],
)
def test_cli_bad_param_exit_2_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxnav {argv[0]}: error:")


def test_parameter_names_cover_every_leaf():
    """The names sweeps and tuning accept are derived from FilterParams: every numeric leaf has
    one, and setting it by name changes that leaf alone."""
    import jax

    from jaxnav.models.base import default_params
    from jaxnav.sweep import ALIASES, PARAM_PATHS, set_param

    p = default_params()._replace(nlos_prob=jnp.asarray(0.1))
    leaves = {
        tuple(getattr(k, "name", getattr(k, "idx", k)) for k in path)
        for path, _ in jax.tree_util.tree_flatten_with_path(p)[0]
    }
    named = {path for name, paths in PARAM_PATHS.items() if name not in ALIASES for path in paths}
    assert named == leaves
    for name, paths in PARAM_PATHS.items():
        if name in ALIASES:
            continue
        q = set_param(p, name, 7.0)
        (path,) = paths
        changed = {
            tuple(getattr(k, "name", k) for k in kp)
            for (kp, a), (_, b) in zip(
                jax.tree_util.tree_flatten_with_path(p)[0], jax.tree_util.tree_flatten_with_path(q)[0]
            )
            if not np.array_equal(np.asarray(a), np.asarray(b))
        }
        assert changed == {path}, name


def test_filter_params_groups_keep_one_name_per_parameter():
    """FilterParams is nested by concern; a group's field is read by its own name, replaced by it
    (in its group, the other groups untouched), survives a pytree round trip, and a name no group
    has is refused."""
    from jaxnav.models.base import PARAM_GROUPS, FilterParams, default_params

    p = default_params()
    q = p._replace(gate=9.0, sigma_h=0.2, sigma_r=jnp.asarray([0.1, 0.2]))
    assert q.robust.gate == 9.0 and q.gate == 9.0 and q.height.sigma_h == 0.2
    assert q.ranges.range_bias0 == p.ranges.range_bias0 and q.zupt == p.zupt and q.noise is p.noise
    leaves, tree = jax.tree_util.tree_flatten(q)
    r = jax.tree_util.tree_unflatten(tree, leaves)
    assert type(r) is FilterParams and np.array_equal(r.sigma_r, [0.1, 0.2])
    with pytest.raises(TypeError, match="no parameter"):
        p._replace(sigma_rr=0.1)
    for g in PARAM_GROUPS:  # every field of a group is a sweep name of its own
        assert set(getattr(p, g)._fields) <= set(sw.PARAM_PATHS)
