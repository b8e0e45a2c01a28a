"""Start-up calibration (:mod:`jaxnav.calibrate`): pieces on synthetic data, and the sparse-ranging
start on MILUV."""
import jax
import numpy as np
import pytest

from jaxnav.calibrate import calibrate, shift_ranges, static_duration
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
