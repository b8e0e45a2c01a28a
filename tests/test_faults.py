"""Runs that survive faults: gross range outliers, a gap in the IMU log; every repair reported.

The flights are simulated (100 Hz IMU with Table 1 noise, 4 anchors at 10 Hz, σ_r = 0.1 m) and go
through the canonical layout (:func:`jaxnav.io.dataset.make_dataset` → ``to_flight``), the path a
recording takes.  The physical expectation: a fault that the preparation detects costs little —
the faulty run's mean error stays within 1.5× the clean run's.
"""

import json

import jax
import numpy as np
import pytest

from jaxnav.cli import main
from jaxnav.config import preset
from jaxnav.io.dataset import make_dataset, to_flight, write_dataset
from jaxnav.metrics import position_errors
from jaxnav.pipeline import run_methods
from jaxnav.screening import gross_outliers
from jaxnav.sim import SimConfig, simulate

DURATION = 60.0  # s, a typical indoor flight; the 5 s gap is a twelfth of it


def _brute_force(t, r, k, min_nb, floor_m, v_max, passes=3):
    """The screen's rule, one reading at a time (independent of the vectorised version)."""
    bad = np.zeros(r.size, bool)
    for _ in range(passes):
        new = np.zeros(r.size, bool)
        for i in range(r.size):
            nb = [j for j in range(i - k, i + k + 1) if j != i and 0 <= j < r.size and not bad[j]]
            if len(nb) < min_nb:
                continue
            med = np.median(r[nb])
            span = max(abs(t[j] - t[i]) for j in nb)
            new[i] = abs(r[i] - med) > floor_m + v_max * span
        if (new == bad).all():
            break
        bad = new
    return bad


def test_gross_outlier_rule_equals_brute_force():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.01, 0.3, 300))
    r = 5.0 + np.sin(t) + 0.1 * rng.standard_normal(t.size)
    hit = rng.random(t.size) < 0.2
    r[hit] += rng.choice([-1.0, 1.0], hit.sum()) * rng.uniform(10, 50, hit.sum())
    for k, mn in ((4, 4), (2, 3), (6, 8)):
        bad, tested, _, _ = gross_outliers(t, r, k, mn, 3.0, 5.0)
        np.testing.assert_array_equal(bad, _brute_force(t, r, k, mn, 3.0, 5.0))
    bad, tested, _, _ = gross_outliers(t, r)
    # every gross range whose neighbours span < 1 s (bound 3 + 5 m < 10 m) is caught, nothing else is
    span_ok = tested & np.array([t[min(i + 4, t.size - 1)] - t[max(i - 4, 0)] < 1.0 for i in range(t.size)])
    assert bad[hit & span_ok].all()
    assert not bad[~hit].any()


@pytest.fixture(scope="module")
def sim():
    flight, truth = simulate(jax.random.PRNGKey(5), SimConfig(duration=DURATION))
    t = np.asarray(flight.t, float)
    k, j = np.nonzero(np.asarray(flight.range_mask))
    return dict(
        t=t,
        accel=np.asarray(flight.accel, float),
        gyro=np.asarray(flight.gyro, float),
        range_t=t[k],
        range_anchor=j,
        range_m=np.asarray(flight.ranges, float)[k, j],
        anchors=np.asarray(flight.anchors, float),
        pos=np.asarray(truth.pos, float),
    )


def _dataset(s, imu_keep=None, ranges=None):
    keep = np.ones(s["t"].size, bool) if imu_keep is None else imu_keep
    return make_dataset(
        list(range(s["anchors"].shape[0])),
        s["anchors"],
        s["t"][keep],
        s["accel"][keep],
        s["gyro"][keep],
        s["range_t"],
        s["range_anchor"],
        s["range_m"] if ranges is None else ranges,
        truth_t=s["t"],
        truth_pos=s["pos"],
        meta={"name": "faults", "source": "simulated"},
        report=[],
    )


def _eskf_error(ds):
    flight = to_flight(ds)
    res, info = run_methods(flight, ("eskf",), preset("sim"))
    r = res["eskf"]
    assert r.first_bad < 0 and np.isfinite(r.position).all()
    err = position_errors(r.position, np.asarray(flight.truth_pos), np.asarray(flight.truth_valid))
    return err["mean_error_m"], info, flight, r.position


@pytest.fixture(scope="module")
def clean(sim):
    return _eskf_error(_dataset(sim))[0]


def _outliers(s, frac=0.2, seed=1):
    rng = np.random.default_rng(seed)
    r = s["range_m"].copy()
    hit = rng.random(r.size) < frac
    r[hit] += rng.choice([-1.0, 1.0], hit.sum()) * rng.uniform(10.0, 50.0, hit.sum())
    return r, hit


def test_twenty_percent_gross_outliers_cost_little_and_are_reported(sim, clean):
    r, hit = _outliers(sim)
    ds = _dataset(sim, ranges=r)
    err, info, *_ = _eskf_error(ds)
    assert err <= 1.5 * clean, (err, clean)
    # the negative ones are dropped by the reader, the long ones by the screen; each says so
    negative = int((r < 0).sum())
    assert any(f"dropped {negative} implausible range(s) < 0" in m for m in ds.report)
    screened = sum(int(m.split("dropped ")[1].split(" ")[0]) for m in info.repairs if m.startswith("screen_ranges"))
    gross = int(hit.sum()) - negative
    # at least 95 % of the gross ones; at most 1 % of the good ones as well
    assert 0.95 * gross <= screened <= gross + 0.01 * (r.size - hit.sum())


def test_imu_gap_of_five_seconds_is_bridged_and_reported(sim, clean):
    """Inside the gap the held steps leave the position to the ranges (4 anchors, σ_r = 0.1 m, 10 Hz):
    decimetres, not the metres of dead-reckoning on one held sample; after it the filter is back."""
    t = sim["t"]
    keep = ~((t > 20.0) & (t < 25.0))
    ds = _dataset(sim, imu_keep=keep)
    err, info, flight, pos = _eskf_error(ds)
    assert flight.imu_held is not None and int((np.asarray(flight.imu_held) > 0).sum()) >= 490
    # every range of the gap kept at its own step: no range lost to a crowded step
    assert int(np.asarray(flight.range_mask).sum()) == sim["range_t"].size
    assert err <= 1.5 * clean, (err, clean)
    assert any("IMU gap of 5" in m and "bridged" in m for m in ds.report)
    tt = np.asarray(flight.t)
    e = np.linalg.norm(pos - np.asarray(flight.truth_pos), axis=1)
    assert e[(tt > 20.0) & (tt < 25.0)].mean() < 5 * 0.1


def test_cli_prints_each_repair_on_stderr_and_in_json(sim, tmp_path, capsys):
    r, _ = _outliers(sim)
    d = write_dataset(_dataset(sim, ranges=r), tmp_path / "faulty")
    assert main(["run", str(d), "--methods", "uwb_only", "--kind", "sim"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("repair: screen_ranges")]
    assert len(lines) == sim["anchors"].shape[0]  # one per range column
    assert main(["run", str(d), "--methods", "uwb_only", "--kind", "sim", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert [f"repair: {m}" for m in obj["repairs"] if m.startswith("screen_ranges")] == lines
    assert obj["methods"]["uwb_only"]["mean_error_m"] < 0.5


def _turned(s, deg):
    """The flight with its IMU turned about the body z axis by ``deg``: the vehicle starts facing a
    heading the filter does not know (gravity gives roll and pitch only; every preset starts at
    heading 0 with a 1-σ of 20–30°)."""
    c, sn = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    return dict(s, accel=s["accel"] @ R.T, gyro=s["gyro"] @ R.T)


def test_a_start_at_an_unknown_heading_is_reacquired_and_reported(sim, clean, tmp_path, capsys):
    """Facing 135° away from the assumed heading, the filter integrates the first accelerations
    the wrong way: without re-acquisition it ends several times the clean error.  Its range
    innovations show the lost lock; the most likely of the headings re-starts the run, and the
    run lands within 1.5× the clean one, saying so on stderr and in the JSON."""
    ds = _dataset(_turned(sim, 135.0))
    flight = to_flight(ds)
    res, _ = run_methods(flight, ("eskf",), preset("sim")._replace(reacquire=False))
    truth, tv = np.asarray(flight.truth_pos), np.asarray(flight.truth_valid)
    lost = position_errors(res["eskf"].position, truth, tv)["mean_error_m"]
    assert lost > 3.0 * clean, (lost, clean)
    d = write_dataset(ds, tmp_path / "turned")
    assert main(["run", str(d), "--methods", "eskf", "--kind", "sim"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "re-acquisition" in ln]
    assert len(err) == 1 and err[0].startswith("repair: eskf: re-acquisition") and "heading turned by" in err[0], err
    assert main(["run", str(d), "--methods", "eskf", "--kind", "sim", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert [f"repair: {m}" for m in obj["repairs"] if "re-acquisition" in m] == err
    assert obj["methods"]["eskf"]["mean_error_m"] <= 1.5 * clean, (obj["methods"]["eskf"], clean)


def test_a_filter_started_far_from_its_fix_is_reacquired(sim, clean):
    """Started 10 m from where the ranges put it, the filter locks onto a wrong solution (with 4
    anchors at one height the ranges admit more than one): its innovations say so, and the
    multilateration fix restarts it, within 1.5× the clean run."""
    from jaxnav.acquire import Reacquirer
    from jaxnav.health import run_checked
    from jaxnav.models import MODELS
    from jaxnav.pipeline import build_model, initial_state, prepare_flight
    from jaxnav.smooth import rts_smooth

    cfg = preset("sim")
    prep = prepare_flight(to_flight(_dataset(sim)), cfg)
    fl, cal, params = prep.flight, prep.calibration, prep.params
    model = build_model("eskf", cfg, int(fl.anchors.shape[0]))

    def make_state(p, v, q):
        return initial_state(model, MODELS["eskf"].dim, params, cal._replace(p0=p, v0=v, q0=q), cfg, fl.accel.dtype)

    x0, P0 = make_state(cal.p0 + np.array([-8.0, -6.0, 0.0]), cal.v0, cal.q0)
    truth, tv = np.asarray(fl.truth_pos), np.asarray(fl.truth_valid)
    est, rep = run_checked(model, params, fl, x0, P0)
    assert position_errors(est.position, truth, tv)["mean_error_m"] > 10 * clean
    relock = Reacquirer(model, params, fl, make_state, cal.fixes)
    est, rep = run_checked(model, params, fl, x0, P0, reacquire=relock, full_cov=True, store_predictions=True)
    filtered = position_errors(est.position, truth, tv)["mean_error_m"]
    assert filtered <= 1.5 * clean
    (note,) = [r for r in rep["repairs"] if r["kind"] == "re-acquisition"]
    assert note["changed"] and "multilateration fix" in note["restart"], note
    # the smoother sees the restart as a new start: nothing of the lost piece leaks into the rest
    smoothed = position_errors(np.asarray(rts_smooth(model, est).position), truth, tv)["mean_error_m"]
    assert np.isfinite(smoothed) and smoothed < filtered, (smoothed, filtered)


def test_gyro_in_deg_s_is_an_exit_2_error_naming_the_file(sim, tmp_path, capsys):
    """A gyro logged in deg/s whose rates alone look possible in rad/s (the simulated flight's
    |ω| of a few tenths of a rad/s becomes a few "rad/s"): the ranges contradict the attitude it
    implies, and the run stops with one line naming imu.csv and the fix."""
    s = dict(sim, gyro=sim["gyro"] * 180.0 / np.pi)
    d = write_dataset(_dataset(s), tmp_path / "degs")
    assert main(["run", str(d), "--methods", "eskf", "--kind", "sim", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "imu.csv" in err[0] and "deg/s" in err[0] and "pi/180" in err[0], err


def test_gyro_unit_likelihood_prefers_the_true_unit(sim):
    """The same check on the correct flight: the ranges support rad/s by a wide margin."""
    from jaxnav.calibrate import calibrate, gyro_unit_likelihoods
    from jaxnav.models import MODELS
    from jaxnav.pipeline import build_params

    flight = to_flight(_dataset(sim))
    cfg = preset("sim")
    cal = calibrate(flight, cfg)
    params = build_params(cfg, cal, flight.accel.dtype)
    model = MODELS["eskf"]
    x0, P0 = model.init(params, cal.p0, cal.v0, cal.q0)
    nll = gyro_unit_likelihoods(model, params, flight, x0, P0, window_s=30.0)
    assert nll["rad/s"] < nll["deg/s"] - 0.5, nll


@pytest.mark.slow
def test_a_recording_without_a_preset_beats_the_ranges_alone(shared_data, tmp_path, capsys):
    """A Crazyflie flight whose meta.json names no sensor kind runs as ``generic``: the error-state
    filter must still be at least 30 % better than UWB-only multilateration on the same flight."""
    from jaxnav.io.convert_aer1513 import convert_aer1513

    d = tmp_path / "anon"
    convert_aer1513(shared_data / "aer1513_crazyflie_twr" / "data" / "circle_xy_log30hz.mat", d)
    meta = json.loads((d / "meta.json").read_text())
    meta.pop("sensor_kind", None)
    meta["source"] = "an unknown recording"
    (d / "meta.json").write_text(json.dumps(meta))
    assert main(["run", str(d), "--methods", "uwb_only,eskf", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["kind"] == "generic"
    m = obj["methods"]
    assert m["eskf"]["healthy"] and m["eskf"]["mean_error_m"] <= 0.7 * m["uwb_only"]["mean_error_m"], m


def test_a_recording_of_unknown_kind_calibrates_itself(sim, clean, tmp_path, capsys):
    """The simulated flight run as ``generic`` (no preset): its hand-set values (a common range
    offset, a consumer IMU's noise) are 0.7 m off on this 4-anchor flight; self-calibration picks
    from the recording itself, without truth, and the run lands within 1.5× of the simulator's own
    preset, ≥ 30 % better than the ranges alone.  The choice and its cost are on stderr and in
    results.json."""
    d = write_dataset(_dataset(sim), tmp_path / "unknown")
    out = tmp_path / "out"
    assert main(["run", str(d), "--methods", "uwb_only,eskf", "--kind", "generic", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    line = [ln for ln in err.splitlines() if ln.startswith("self-calibration:")]
    assert len(line) == 1 and "candidates" in line[0] and "× one eskf run" in line[0], err
    obj = json.loads((out / "results.json").read_text())
    sc = obj["self_calibration"]
    assert sc["nll_per_range"] <= sc["preset_nll_per_range"] and sc["n_candidates"] >= 16
    m = obj["methods"]
    assert m["eskf"]["mean_error_m"] <= 1.5 * clean, (m, clean)
    assert m["eskf"]["mean_error_m"] <= 0.7 * m["uwb_only"]["mean_error_m"], m
    assert "self-calibration" in (out / "report.md").read_text()
