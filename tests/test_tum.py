"""TUM trajectory export (issue 8): the files that ``jaxnav demo/run --out`` write are read by evo,
and evo's absolute pose error reproduces jaxnav's own metrics (no alignment on either side)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.tools import file_interface
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from jaxnav.cli import main
from jaxnav.errors import InputError
from jaxnav.io.tum import read_tum, write_tum


def _ape(ref_path, est_path, relation):
    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est)
    ape = metrics.APE(relation)
    ape.process_data((ref, est))
    return ape.get_all_statistics(), ref, est, ape.error


finite = st.floats(-1e3, 1e3, allow_nan=False, width=64)


@settings(max_examples=40, deadline=None)
@given(
    p=arrays(float, (7, 3), elements=finite),
    q=arrays(float, (7, 4), elements=st.floats(-1, 1, width=64)),
    drop=arrays(bool, (7,)),
)
def test_tum_round_trip_keeps_poses_and_the_quaternion_order(tmp_path_factory, p, q, drop):
    t = 1.7e9 + 0.01 * np.arange(7)  # epoch-like stamps must survive at 1 µs
    q[np.linalg.norm(q, axis=1) < 1e-3] = [1.0, 0.0, 0.0, 0.0]
    path = write_tum(tmp_path_factory.mktemp("tum") / "x.tum", t, p, q, valid=~drop, header="a\nb")
    t2, p2, q2 = read_tum(path)
    keep = ~drop
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    assert np.allclose(t2, t[keep], atol=1e-6, rtol=0)
    assert np.allclose(p2, p[keep], atol=1e-6, rtol=0)
    assert np.allclose(q2, qn[keep], atol=1e-8, rtol=0)
    lines = path.read_text().splitlines()
    assert lines[:2] == ["# a", "# b"]
    if keep.any():  # TUM order: qx qy qz qw (scalar last)
        assert np.allclose([float(v) for v in lines[2].split()[4:]], np.r_[qn[keep][0, 1:], qn[keep][0, 0]], atol=1e-8)


def test_tum_writer_never_writes_a_non_finite_pose_and_the_reader_names_a_bad_line(tmp_path):
    t = np.arange(4.0)
    p = np.zeros((4, 3))
    p[1, 2] = np.nan
    t2, _, q2 = read_tum(write_tum(tmp_path / "a.tum", t, p))
    assert t2.tolist() == [0.0, 2.0, 3.0] and np.allclose(q2, [1, 0, 0, 0])
    bad = tmp_path / "bad.tum"
    bad.write_text("# c\n0 1 2 3 0 0 0 1\n1 1 2 3 0 0 1\n")
    with pytest.raises(InputError, match=r"bad\.tum.*line 3"):
        read_tum(bad)


def test_demo_trajectories_give_evo_the_same_error_and_a_small_attitude_error(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--duration", "60", "--methods", "uwb_only,eskf", "--json", "--out", str(out)]) == 0
    obj = json.loads(capsys.readouterr().out)
    for name in ("uwb_only", "eskf", "truth"):
        assert (out / f"{name}.tum").is_file()
    stats, ref, est, _ = _ape(out / "truth.tum", out / "eskf.tum", metrics.PoseRelation.translation_part)
    assert ref.num_poses == est.num_poses == obj["n_imu"]  # same stamps: every pose associated
    assert stats["mean"] == pytest.approx(obj["methods"]["eskf"]["mean_error_m"], rel=1e-6, abs=1e-6)
    assert stats["rmse"] == pytest.approx(obj["methods"]["eskf"]["rmse_m"], rel=1e-6, abs=1e-6)
    # The exported attitude is the filter's, in TUM's order: once the yaw (prior 20°, observable
    # only through the motion) has converged, the attitude error of the simulated flight is about
    # a degree, whereas the conjugate (a scalar-first/last or frame mix-up) is off by tens.
    _, _, est, rot = _ape(out / "truth.tum", out / "eskf.tum", metrics.PoseRelation.rotation_angle_deg)
    late = est.timestamps > est.timestamps[-1] - 5.0
    assert np.median(rot[late]) < 2.0, np.median(rot[late])
    t, p, q = read_tum(out / "eskf.tum")
    write_tum(out / "conj.tum", t, p, q * np.array([1.0, -1.0, -1.0, -1.0]))
    _, _, _, rot_c = _ape(out / "truth.tum", out / "conj.tum", metrics.PoseRelation.rotation_angle_deg)
    assert np.median(rot_c[late]) > 5 * np.median(rot[late])
    # multilateration is position only: identity quaternions, fixes at the UWB epochs only
    s_u, _, est_u, _ = _ape(out / "truth.tum", out / "uwb_only.tum", metrics.PoseRelation.translation_part)
    assert est_u.num_poses < obj["n_imu"]
    assert s_u["mean"] == pytest.approx(obj["methods"]["uwb_only"]["mean_error_m"], rel=1e-6, abs=1e-6)


def test_evo_ape_command_line_runs_on_a_real_flight_export(shared_data, tmp_path, capsys):
    """``evo_ape tum OUT/truth.tum OUT/eskf.tum`` on ``jaxnav run --out`` of a Crazyflie flight: the
    evo mean differs from jaxnav's only by evo's nearest-stamp association (truth at 200 Hz against
    jaxnav's interpolation), bounded by the truth's top speed × half the truth step."""
    from jaxnav.io.convert_aer1513 import convert_aer1513

    ds_dir = tmp_path / "circle_xy"
    ds = convert_aer1513(shared_data / "aer1513_crazyflie_twr" / "data" / "circle_xy.mat", ds_dir)
    out = tmp_path / "out"
    assert main(["run", str(ds_dir), "--methods", "uwb_only,eskf", "--json", "--out", str(out)]) == 0
    obj = json.loads(capsys.readouterr().out)
    text = (out / "report.md").read_text()
    assert "truth.tum" in text
    # the crazyflie preset carries a ToF delay state: the report and the JSON give its estimate
    assert "height-sensor delay state" in text and "latency_h" in obj["delays"]
    res = tmp_path / "ape.zip"
    exe = shutil.which("evo_ape", path=str(Path(sys.executable).parent))  # the console script pip installed
    assert exe, "evo_ape not installed next to this Python (pip install -e '.[test]')"
    cmd = [exe, "tum", str(out / "truth.tum"), str(out / "eskf.tum"), "--save_results", str(res), "--no_warnings"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "not aligned" in proc.stdout  # evo confirms: no alignment, as jaxnav's metrics
    stats = file_interface.load_res_file(str(res)).stats
    tt, tp = ds.truth_t, ds.truth_pos
    vmax = np.max(np.linalg.norm(np.diff(tp, axis=0), axis=1) / np.diff(tt))
    bound = vmax * 0.5 * float(np.median(np.diff(tt)))
    assert abs(stats["mean"] - obj["methods"]["eskf"]["mean_error_m"]) <= bound, (stats, bound)
    t_est, _, q_est = read_tum(out / "eskf.tum")
    assert np.allclose(np.linalg.norm(q_est, axis=1), 1.0, atol=1e-8)
    assert t_est[0] >= ds.imu_t[0] - 1e-6 and t_est[-1] <= ds.imu_t[-1] + 1e-6  # the dataset's own clock
