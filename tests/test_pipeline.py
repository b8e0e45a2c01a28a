"""End to end: ``jaxnav demo`` on the simulated flight and ``jaxnav run`` on the real flights."""

import json

import numpy as np
import pytest

from jaxnav.cli import main

AER = ["circle_xy", "circle_xy_fast", "circle_xy_log30hz", "sine_xyz", "sine_xyz_fast_log30hz", "sine_xyz_log30hz"]


def test_demo_json_is_one_object_and_two_level_beats_the_baselines(capsys, tmp_path):
    assert main(["demo", "--json", "--duration", "60", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    obj = json.loads(out)  # exactly one JSON object on stdout
    assert out.strip().count("\n") == 0
    assert obj["n_imu"] == 6000 and obj["dataset"].startswith("sim:circle")
    m = obj["methods"]
    assert set(m) == {"uwb_only", "basic", "denoised", "two_level", "two_level_paper", "eskf", "eskf_smoothed"}
    for s in m.values():
        assert {"mean_error_m", "rmse_m", "max_error_m"} <= set(s) and s["healthy"]
    # Figure 9's ordering on the simulated flight (IMU with turn-on biases, σ_r = 0.1 m)
    assert m["two_level"]["mean_error_m"] < 0.5 * m["basic"]["mean_error_m"]
    assert m["two_level"]["mean_error_m"] < 0.5 * m["uwb_only"]["mean_error_m"]
    assert m["two_level"]["mean_error_m"] < 0.1
    for f in ("fig7_trajectories.png", "fig8_zoom.png", "fig9_errors.png"):
        assert (tmp_path / f).stat().st_size > 10_000


def test_demo_accepts_an_allan_noise_file(capsys, tmp_path):
    """The identified σ_w, σ_b, τ_b (``jaxnav allan --json``) feed the two-level model's Q."""
    import jax

    from jaxnav.noise import identify_imu, save_noise_json
    from jaxnav.noise_model import imu_error, table1_mpu6000

    nz = table1_mpu6000()
    n = 100 * 600
    ea, _ = imu_error(jax.random.PRNGKey(3), n, 0.01, nz.sigma_w_acc, nz.sigma_b_acc, nz.tau_b_acc)
    eg, _ = imu_error(jax.random.PRNGKey(4), n, 0.01, nz.sigma_w_gyr, nz.sigma_b_gyr, nz.tau_b_gyr)
    path = tmp_path / "noise.json"
    save_noise_json(identify_imu(np.asarray(ea), np.asarray(eg), 100.0), path)
    assert main(["demo", "--json", "--duration", "60", "--methods", "two_level", "--noise", str(path)]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["methods"]["two_level"]["healthy"] and obj["methods"]["two_level"]["mean_error_m"] < 0.2


def test_demo_table_mentions_every_method(capsys):
    assert main(["demo", "--duration", "60", "--methods", "uwb_only,two_level"]) == 0
    out = capsys.readouterr().out
    assert "uwb_only" in out and "two_level" in out and "mean" in out


def test_demo_rejects_bad_duration(capsys):
    assert main(["demo", "--duration", "0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--duration" in err and "Traceback" not in err


@pytest.fixture(scope="module")
def aer_dirs(tmp_path_factory, shared_data):
    from jaxnav.io.convert_aer1513 import convert_aer1513

    root = tmp_path_factory.mktemp("aer")
    out = {}
    for name in AER:
        out[name] = root / name
        convert_aer1513(shared_data / "aer1513_crazyflie_twr" / "data" / f"{name}.mat", out[name])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", AER)
def test_crazyflie_flight_meets_the_accuracy_target(name, aer_dirs):
    """Issue 8 targets: ``eskf`` ≤ 0.10 m and ``eskf_smoothed`` ≤ 0.07 m mean 3-D error (no
    alignment) on every flight, with the one ``crazyflie`` configuration (nothing tuned per flight,
    nothing taken from truth); ``two_level`` better than ``uwb_only``; the flight stays locked on its
    height sensor after touchdown (the landing shock is clipped, docs/real_data.md)."""
    from jaxnav.config import preset
    from jaxnav.io.dataset import read_dataset, to_flight
    from jaxnav.pipeline import run_methods, summarize

    flight = to_flight(read_dataset(aer_dirs[name]))
    res, info = run_methods(flight, ("uwb_only", "two_level", "eskf", "eskf_smoothed"), preset("crazyflie"))
    s = summarize(flight, res)
    assert all(v["healthy"] for v in s.values())
    assert s["eskf"]["mean_error_m"] <= 0.10, s
    assert s["eskf_smoothed"]["mean_error_m"] <= 0.07, s
    assert s["two_level"]["mean_error_m"] < s["uwb_only"]["mean_error_m"], s
    assert -0.45 < info.calibration.bias0 < 0.0  # the antenna-delay offset the provenance reports
    # the ToF height delay is estimated online and reported; where the flight moves vertically (and
    # the delay is observable) it is a positive tens of ms (ranging time + logging)
    d = info.delays["latency_h"]
    assert d["method"] == "eskf" and d["sd"] < 0.03
    if name.startswith("sine"):
        assert 0.02 < d["s"] < 0.2, d
    est = res["eskf"].estimates
    hm = np.asarray(flight.height_mask)
    last = hm & (np.asarray(flight.t) > float(flight.t[-1]) - 5.0)  # on the floor after landing
    assert np.asarray(est.height_accepted)[last].mean() > 0.9


def test_clip_impacts_bounds_the_specific_force_and_leaves_flight_samples_alone():
    """A touchdown shock (one sample at 3.7 g) is scaled down to the limit along its own
    direction; samples inside the thrust envelope are untouched."""
    import jax
    import jax.numpy as jnp

    from jaxnav.pipeline import clip_impacts
    from jaxnav.sim import SimConfig, simulate

    flight, _ = simulate(jax.random.PRNGKey(0), SimConfig(duration=2.0))
    acc = flight.accel.at[50].set(jnp.array([0.5, -0.7, 36.3]))
    out = clip_impacts(flight._replace(accel=acc), 2.5 * 9.81)
    a = np.asarray(out.accel)
    assert np.linalg.norm(a[50]) == pytest.approx(2.5 * 9.81)
    assert np.allclose(a[50] / np.linalg.norm(a[50]), np.asarray(acc[50]) / np.linalg.norm(np.asarray(acc[50])))
    keep = np.arange(a.shape[0]) != 50
    assert np.array_equal(a[keep], np.asarray(acc)[keep])
    assert clip_impacts(flight, float("inf")) is flight


def test_run_cli_on_a_real_flight(aer_dirs, tmp_path, capsys):
    out = tmp_path / "out"
    assert (
        main(
            [
                "run",
                str(aer_dirs["sine_xyz"]),
                "--methods",
                "uwb_only,two_level,eskf_smoothed",
                "--json",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    obj = json.loads(capsys.readouterr().out)
    assert obj["kind"] == "crazyflie" and set(obj["methods"]) == {"uwb_only", "two_level", "eskf_smoothed"}
    assert obj["methods"]["eskf_smoothed"]["mean_error_m"] < obj["methods"]["uwb_only"]["mean_error_m"]
    text = (out / "report.md").read_text()
    assert "no alignment" in text and "eskf_smoothed" in text
    assert json.loads((out / "results.json").read_text())["n_imu"] == obj["n_imu"]
    # the Crazyflie stands still ~1.9 s before take-off: the run says what it took from that
    assert 1.0 < obj["at_rest_s"] < 3.0 and len(obj["static_gyro_bias_rad_s"]) == 3
    assert "zero-velocity updates" in text and "gyro bias removed" in text
    # --no-rest turns both off (an ablation) and the report says so
    out2 = tmp_path / "out2"
    assert main(["run", str(aer_dirs["sine_xyz"]), "--methods", "eskf", "--no-rest", "--out", str(out2)]) == 0
    capsys.readouterr()
    text2 = (out2 / "report.md").read_text()
    assert "no zero-velocity updates" in text2 and "gyro bias not removed" in text2
    for f in ("fig7_trajectories.png", "fig9_errors.png"):
        assert (out / f).is_file()


def test_run_cli_reports_a_missing_dataset(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "imu.csv" in err


@pytest.mark.slow
def test_miluv_runs_end_to_end_without_nan(shared_data, tmp_path):
    """MILUV's sparse ranging (≈ 0.8 Hz per robot) is hard; the run must still finish finite and
    report every method (accuracy is documented in docs/real_data.md, not asserted here: it moves
    by metres between neighbouring noise settings)."""
    from jaxnav.config import kind_of, preset
    from jaxnav.io.convert_miluv import convert_miluv
    from jaxnav.io.dataset import to_flight
    from jaxnav.pipeline import run_methods, summarize

    src = shared_data / "miluv_cirObstacles_3_random_0" / "data" / "source_data" / "miluv" / "cirObstacles_3_random_0"
    ds = convert_miluv(src, tmp_path / "m1", robot="ifo001")
    flight = to_flight(ds)
    res, info = run_methods(flight, ("uwb_only", "eskf"), preset(kind_of(ds.meta)))
    s = summarize(flight, res)
    assert s["eskf"]["healthy"] and np.isfinite(s["eskf"]["mean_error_m"])
    assert np.all(np.isfinite(res["eskf"].position))
    # the robot stands still for ~7 s: zero-velocity updates hold v at σ_zupt (0.01 m/s) there, where
    # the 0.8 Hz ranges alone let its 1-σ grow to 0.3–0.4 m/s before take-off (docs/real_data.md)
    t = np.asarray(flight.t)
    k = int(np.searchsorted(t, t[0] + info.calibration.static_s - 0.25)) - 1
    assert info.calibration.static_s > 5.0
    est = res["eskf"].estimates
    assert np.sqrt(np.asarray(est.P_diag)[k, 3:6]).max() < 0.02
    assert np.abs(np.asarray(est.x)[k, 3:6]).max() < 0.05


def test_sweep_and_tune_see_the_flight_the_run_filters(aer_dirs):
    """``sweep.prepare`` (behind ``jaxnav sweep`` and ``tune``) goes through the same
    ``pipeline.prepare_flight`` as ``run_methods``: on the flight with a 3.7 g touchdown shock the
    prepared IMU is clipped to the preset's thrust envelope, and calibration and params agree."""
    import jax

    from jaxnav.config import preset
    from jaxnav.io.dataset import read_dataset, to_flight
    from jaxnav.pipeline import prepare_flight
    from jaxnav.sweep import prepare

    cfg = preset("crazyflie")
    flight = to_flight(read_dataset(aer_dirs["sine_xyz_fast_log30hz"]))
    raw = np.linalg.norm(np.asarray(flight.accel), axis=1)
    assert raw.max() > cfg.accel_limit  # the shock is there
    fl, cal, params, *_ = prepare_flight(flight, cfg)
    prep = prepare(flight, "eskf", cfg)
    acc = np.asarray(prep.flight.accel)
    assert np.linalg.norm(acc, axis=1).max() <= cfg.accel_limit * (1 + 1e-12)
    np.testing.assert_array_equal(acc, np.asarray(fl.accel))
    np.testing.assert_array_equal(np.asarray(prep.start.p0), np.asarray(cal.p0))
    for a, b in zip(jax.tree_util.tree_leaves(prep.params), jax.tree_util.tree_leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_run_nlos_option_parses_and_rejects_bad_values():
    """``jaxnav run --nlos PROB,MEAN,SD`` sets the mixture update; malformed or out-of-range values
    raise an InputError that names the option."""
    from jaxnav.commands.run import parse_nlos
    from jaxnav.errors import InputError

    assert parse_nlos("0.2,1.25,0.43") == dict(nlos_prob=0.2, nlos_mean=1.25, nlos_sd=0.43)
    assert parse_nlos("off") == dict(nlos_prob=0.0)  # the px4 preset has it on: this turns it off
    from types import SimpleNamespace

    from jaxnav.config import preset
    from jaxnav.pipeline import build_params

    cal = SimpleNamespace(sigma_r=0.1)  # build_params reads only the calibrated σ_r
    assert float(build_params(preset("px4"), cal, float).nlos_prob) > 0
    assert build_params(preset("px4")._replace(**parse_nlos("off")), cal, float).nlos_prob is None
    for bad in ("0.2,1.25", "a,b,c", "1.0,1,0.4", "0.2,1,0"):
        with pytest.raises(InputError, match="--nlos"):
            parse_nlos(bad)
