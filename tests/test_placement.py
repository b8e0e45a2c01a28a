"""Readings at their own time: the flight grid of IMU and reading stamps, and what it gains.

The grid (:func:`jaxnav.flight.reading_grid`) is checked against its definition on random stamps;
zero-length steps against the flight without them; the IMU-statistics helpers against the IMU
samples themselves; and the gain on a low-rate IMU with fast asynchronous UWB (the simulator's
20 Hz IMU / 8 × 50 Hz ranges) against the nearest-step placement.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxnav import filter as kf
from jaxnav.config import preset
from jaxnav.flight import eval_steps, imu_samples, reading_grid, with_imu
from jaxnav.io.dataset import make_dataset, to_flight
from jaxnav.models import MODELS
from jaxnav.models.base import default_params
from jaxnav.pipeline import denoise_flight, run_methods, summarize
from jaxnav.sim import AsyncSimConfig, SimConfig, simulate, simulate_async


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n_imu=st.integers(3, 40),
    rate=st.sampled_from([20.0, 33.3, 100.0]),
    n_read=st.integers(0, 120),
    n_cols=st.integers(1, 5),
    seed=st.integers(0, 2**31 - 1),
    on_grid=st.floats(0.0, 1.0),
)
def test_reading_grid_definition(n_imu, rate, n_read, n_cols, seed, on_grid):
    """Every reading inside the span gets a step of its own at its stamp (snapped within 1e-3 of a
    step to the IMU stamp, clamped to the first one before it); no two readings of one column
    share a step; the IMU steps are marked and each step is driven by the last IMU sample at or
    before it; nothing inside the span is lost."""
    rng = np.random.default_rng(seed)
    t_imu = 5.0 + np.arange(n_imu) / rate
    span = (t_imu[0] - 0.6 / rate, t_imu[-1] + 0.6 / rate)
    tr = rng.uniform(*span, n_read)
    snap = rng.random(n_read) < on_grid  # some readings exactly on (or within a clock tick of) a stamp
    near = t_imu[rng.integers(0, n_imu, n_read)] + rng.uniform(-1e-4, 1e-4, n_read) / rate
    tr = np.where(snap, near, tr)
    tr[: n_read // 4] = np.round(tr[: n_read // 4], 2)  # repeated stamps, also within one column
    col = rng.integers(0, n_cols, n_read)
    th = rng.uniform(*span, 7)
    g = reading_grid(t_imu, [(tr, col), (th, np.zeros(7, int))])
    step = float(np.median(np.diff(t_imu)))
    assert np.all(np.diff(g.t) >= 0)
    np.testing.assert_array_equal(g.t[g.imu_step], t_imu)
    np.testing.assert_array_equal(g.imu_index, np.searchsorted(t_imu, g.t, side="right") - 1)
    for times, cols, st_ in ((tr, col, g.steps[0]), (th, np.zeros(7, int), g.steps[1])):
        inside = (times >= t_imu[0] - 0.5 * step) & (times <= t_imu[-1] + 0.5 * step)
        # within a hair of the boundary the half-step is the local one: only test clear cases
        clear = np.abs(times - (t_imu[0] - 0.5 * step)) > 1e-9
        np.testing.assert_array_equal((st_ >= 0)[clear], inside[clear])
        ok = st_ >= 0
        want = np.maximum(times[ok], t_imu[0])
        j = np.abs(want[:, None] - t_imu[None, :]).argmin(1)
        want = np.where(np.abs(want - t_imu[j]) <= 1e-3 * step, t_imu[j], want)
        np.testing.assert_allclose(g.t[st_[ok]], want, rtol=0, atol=1e-12)
        pairs = set(zip(st_[ok].tolist(), cols[ok].tolist()))
        assert len(pairs) == int(ok.sum()), "two readings of one column on one step"


def _dataset(t_imu, range_t, range_anchor, range_m, truth=True):
    n = t_imu.shape[0]
    rng = np.random.default_rng(1)
    anchors = np.array([[0.0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 3], [5, 5, 3]])
    return make_dataset(
        [f"A{i}" for i in range(5)],
        anchors,
        imu_t=t_imu,
        accel=rng.normal([0, 0, 9.81], 0.05, (n, 3)),
        gyro=rng.normal(0, 0.01, (n, 3)),
        range_t=range_t,
        range_anchor=np.array([f"A{i}" for i in range_anchor]),
        range_m=range_m,
        truth_t=t_imu if truth else None,
        truth_pos=np.zeros((n, 3)) + [1.0, 1.0, 1.0] if truth else None,
    )


def test_to_flight_keeps_every_range():
    """Placement by stamp keeps every range inside the IMU span, at its own time; the nearest
    placement keeps one per (anchor, step) and says how many it merged."""
    t_imu = np.arange(100) / 20.0
    rng = np.random.default_rng(0)
    rt = np.sort(rng.uniform(0.0, t_imu[-1], 600))
    ra = rng.integers(0, 5, 600)
    rm = rng.uniform(1, 6, 600)
    ds = _dataset(t_imu, rt, ra, rm)
    fl, msgs = to_flight(ds, return_report=True)
    mask = np.asarray(fl.range_mask)
    assert mask.sum() == 600 and not any("kept" in m for m in msgs)
    t = np.asarray(fl.t)
    steps, cols = np.nonzero(mask)
    got = sorted(zip(cols, np.asarray(fl.ranges)[steps, cols], t[steps]))
    want = sorted(zip(ra, rm, rt))
    assert [g[:2] for g in got] == [w[:2] for w in want], "a range changed or was lost"
    # each at its stamp, to the snapping tolerance (1e-3 of the IMU step: a clock's rounding)
    np.testing.assert_allclose([g[2] for g in got], [w[2] for w in want], rtol=0, atol=1e-3 / 20.0 + 1e-12)
    assert np.asarray(fl.imu_step).sum() == 100
    near, msgs_n = to_flight(_dataset(t_imu, rt, ra, rm), return_report=True, placement="nearest")
    kept = int(np.asarray(near.range_mask).sum())
    merged = [m for m in msgs_n if "already holding a range" in m]
    assert kept < 600 and merged and merged[0].startswith(f"to_flight: {600 - kept} range(s)")
    # readings all on IMU stamps: the same flight as the nearest placement, no extra step
    on = to_flight(_dataset(t_imu, t_imu[::3], np.arange(34) % 5, np.full(34, 2.0)))
    ref = to_flight(_dataset(t_imu, t_imu[::3], np.arange(34) % 5, np.full(34, 2.0)), placement="nearest")
    assert on.imu_step is None
    np.testing.assert_array_equal(np.asarray(on.range_mask), np.asarray(ref.range_mask))


@pytest.mark.parametrize("name", ["eskf", "two_level"])
def test_zero_length_steps_change_nothing(name):
    """Steps of zero length without a reading (a stamp repeated) leave the filter's estimates at
    the other steps as they are: the prediction over dt = 0 is the identity on x and P (the white
    noise ``σ_w²/Δt`` enters through ``G ∝ Δt``, so its floor ``MIN_WHITE_DT`` gives exactly 0)."""
    fl, _ = simulate(jax.random.PRNGKey(3), SimConfig(duration=4.0))
    T = fl.t.shape[0]
    dup = np.sort(np.concatenate([np.arange(T), [5, 17, 17, 120]]))  # repeat four steps
    first = np.concatenate([[True], dup[1:] != dup[:-1]])
    take = lambda a: None if a is None else jnp.asarray(np.asarray(a)[dup])  # noqa: E731
    fl2 = fl._replace(
        **{k: take(getattr(fl, k)) for k in ("t", "accel", "gyro", "truth_pos", "truth_valid")},
        ranges=jnp.asarray(np.where(first[:, None], np.asarray(fl.ranges)[dup], 0.0)),
        range_mask=jnp.asarray(np.asarray(fl.range_mask)[dup] & first[:, None]),
        imu_step=jnp.asarray(first),
    )
    model = MODELS[name]
    params = default_params()
    x0, P0 = model.init(params, fl.truth_pos[0], jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    a = kf.run(model, params, fl, x0, P0)
    b = kf.run(model, params, fl2, x0, P0)
    np.testing.assert_allclose(np.asarray(b.x)[first], np.asarray(a.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.P_diag)[first], np.asarray(a.P_diag), rtol=1e-12, atol=1e-18)


def test_imu_statistics_use_the_imu_samples():
    """Denoising and the IMU helpers see the IMU samples, not the repeats on reading steps: the
    denoised IMU of a stamp-placed flight equals that of the same recording on its IMU grid."""
    t_imu = np.arange(256) / 50.0
    rng = np.random.default_rng(2)
    rt = np.sort(rng.uniform(0, t_imu[-1], 900))
    ds = _dataset(t_imu, rt, rng.integers(0, 5, 900), rng.uniform(1, 6, 900))
    fl = to_flight(ds)
    ref = to_flight(ds, placement="nearest")
    assert fl.t.shape[0] > 3 * ref.t.shape[0]
    t, a, g = imu_samples(fl)
    np.testing.assert_array_equal(t, np.asarray(ref.t))
    np.testing.assert_array_equal(a, np.asarray(ref.accel))
    d, dr = denoise_flight(fl), denoise_flight(ref)
    np.testing.assert_allclose(imu_samples(d)[1], np.asarray(dr.accel), rtol=0, atol=1e-12)
    np.testing.assert_allclose(imu_samples(d)[2], np.asarray(dr.gyro), rtol=0, atol=1e-12)
    # the repeats follow their IMU sample; errors are evaluated at the IMU steps only
    idx = np.cumsum(np.asarray(fl.imu_step)) - 1
    np.testing.assert_array_equal(np.asarray(with_imu(fl, a * 2, g).accel), (a * 2)[idx])
    assert eval_steps(fl).sum() == ref.t.shape[0]


@pytest.fixture(scope="module")
def async_flight():
    """The simulator's 20 Hz IMU with 8 anchors ranging at 50 Hz each, stamps off the IMU grid."""
    return simulate_async(jax.random.PRNGKey(0), AsyncSimConfig(duration=24.0))


@pytest.mark.slow
def test_async_uwb_own_time_beats_nearest(async_flight):
    """On a 20 Hz IMU with 8 × 50 Hz asynchronous ranges, the nearest-step placement uses about
    2 of every 5 ranges, each up to 25 ms off its time; the stamp placement uses all of them at
    their time, so eskf and its smoother are more accurate with it — and both beat
    multilateration, whose σ_r = 0.1 m ranges give about 0.1 m."""
    ds = async_flight
    rows = {}
    for placement in ("nearest", "stamp"):
        fl = to_flight(ds, placement=placement)
        res, _ = run_methods(fl, ("uwb_only", "eskf", "eskf_smoothed"), preset("sim"))
        rows[placement] = {k: v["mean_error_m"] for k, v in summarize(fl, res).items()}
        rows[placement]["used"] = int(np.asarray(fl.range_mask).sum())
    near, own = rows["nearest"], rows["stamp"]
    assert own["used"] == ds.range_t.shape[0] and near["used"] < 0.5 * own["used"]
    assert own["eskf"] < 0.85 * near["eskf"], rows
    assert own["eskf_smoothed"] < 0.85 * near["eskf_smoothed"], rows
    assert own["eskf_smoothed"] < own["eskf"] < 0.5 * own["uwb_only"], rows
