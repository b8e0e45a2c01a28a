"""Start-up calibration (:mod:`jaxnav.calibrate`): pieces on synthetic data, and the sparse-ranging
start on MILUV."""

import jax
import numpy as np
import pytest

from jaxnav.calibrate import calibrate, shift_ranges, static_duration, static_gyro_bias
from jaxnav.sim import SimConfig, simulate


def test_shift_ranges_moves_ranges_both_ways_and_empties_the_wrapped_rows():
    flight, _ = simulate(jax.random.PRNGKey(0), SimConfig(duration=2.0))
    r, m = np.asarray(flight.ranges), np.asarray(flight.range_mask)
    for k in (3, -3):
        s = shift_ranges(flight, k)
        rs, ms = np.asarray(s.ranges), np.asarray(s.range_mask)
        if k > 0:  # earlier: the range of step i + k now sits at step i; the last k rows are empty
            assert np.array_equal(rs[:-k], r[k:]) and np.array_equal(ms[:-k], m[k:])
            assert not ms[-k:].any()
        else:  # later
            assert np.array_equal(rs[-k:], r[:k]) and np.array_equal(ms[-k:], m[:k])
            assert not ms[:-k].any()
        assert ms.sum() <= m.sum()
    assert shift_ranges(flight, 0) is flight


def test_static_duration_ends_when_the_imu_starts_moving():
    rng = np.random.default_rng(0)
    t = np.arange(0, 6, 0.01)
    acc = rng.normal([0, 0, 9.81], 0.02, (t.size, 3))
    gyr = rng.normal(0, 0.002, (t.size, 3))
    moving = t >= 3.0
    acc[moving] += rng.normal(0, 1.0, (moving.sum(), 3))  # motors on: vibration
    d = static_duration(t, acc, gyr)
    assert 2.5 <= d <= 3.0  # whole 0.25 s windows up to the first moving one
    assert static_duration(t, acc[::-1], gyr) == 0.0


def test_static_gyro_bias_and_the_stationary_steps():
    """At rest the gyro reads its bias: the mean over the static prefix (less the detector's last
    window) recovers it within 4 standard errors, and the prefix is what ``mark_stationary``
    marks; a start shorter than 1 s gives no estimate and no stationary steps."""
    from jaxnav.pipeline import mark_stationary

    rng = np.random.default_rng(2)
    t = np.arange(0, 8, 0.004)
    bias = np.array([2e-3, -1e-3, 3e-3])
    gyr = bias + rng.normal(0, 0.003, (t.size, 3))
    acc = rng.normal([0, 0, 9.81], 0.02, (t.size, 3))
    moving = t >= 4.0
    acc[moving] += rng.normal(0, 1.0, (moving.sum(), 3))
    gyr[moving] += rng.normal(0, 0.5, (moving.sum(), 3))
    d = static_duration(t, acc, gyr)
    b, sem = static_gyro_bias(t, gyr, d)
    n = int((t < t[0] + d - 0.25).sum())
    np.testing.assert_allclose(sem, 0.003 / np.sqrt(n), rtol=0.1)
    assert np.all(np.abs(b - bias) < 4 * sem)
    flight, _ = simulate(jax.random.PRNGKey(0), SimConfig(duration=8.0, imu_rate=250.0))
    fl = mark_stationary(flight, d)
    st = np.asarray(fl.stationary)
    tt = np.asarray(fl.t)
    assert st.any() and np.array_equal(st, tt < tt[0] + d - 0.25)
    assert np.all(static_gyro_bias(t, gyr, 1.1)[1] == 0) and mark_stationary(flight, 0.2).stationary is None


@pytest.mark.parametrize("robot", ["ifo001", "ifo002", "ifo003"])
def test_sparse_ranging_static_start_gives_a_good_initial_position(shared_data, tmp_path, robot):
    """MILUV ranges about once a second: no epoch holds 4 fresh ranges, but each robot stands
    still for ~7 s; the start position from all ranges of that period lies horizontally within
    the tag lever arms (≤ 0.24 m) + NLOS/noise of the truth (the first-epoch fix over 5 s windows
    was 2.8 m off on ifo001) — z only within 0.6 m: the anchors span 0.3 m in height, so z is
    weakly observable — and the static period ends before mocap sees the robot move."""
    from jaxnav.config import preset
    from jaxnav.io.convert_miluv import convert_miluv
    from jaxnav.io.dataset import to_flight

    ds = convert_miluv(shared_data / "miluv_cirObstacles_3_random_0", tmp_path / robot, robot=robot)
    fl = to_flight(ds)
    d = static_duration(np.asarray(fl.t), np.asarray(fl.accel), np.asarray(fl.gyro))
    tp = np.asarray(ds.truth_pos)
    t_move = ds.truth_t[np.argmax(np.linalg.norm(tp - tp[0], axis=1) > 0.05)]
    assert 3.0 < d and fl.t[0] + d <= t_move
    cal = calibrate(fl, preset("px4"))
    assert cal.static_start
    err = np.asarray(cal.p0) - np.asarray(fl.truth_pos)[0]
    assert np.linalg.norm(err[:2]) < 0.35 and abs(err[2]) < 0.6, err
