"""The canonical dataset layout: round trip, validation corpus, fuzzing, converters on real data, CLI."""

from __future__ import annotations

import csv
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxnav.errors import InputError
from jaxnav.io.dataset import Dataset, make_dataset, range_columns, read_dataset, summary, to_flight, write_dataset

# ---------------------------------------------------------------------------------------------
# helpers


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Body → navigation rotation of unit quaternions ``[w, x, y, z]``, (..., 3, 3)."""
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def interp_pose(t, tt, pos, quat=None):
    p = np.stack([np.interp(t, tt, pos[:, j]) for j in range(3)], -1)
    if quat is None:
        return p, None
    q = quat.copy()
    flip = np.cumsum(np.concatenate([[0], (np.sum(q[1:] * q[:-1], 1) < 0).astype(int)])) % 2 == 1
    q[flip] *= -1
    qi = np.stack([np.interp(t, tt, q[:, j]) for j in range(4)], -1)
    return p, qi / np.linalg.norm(qi, axis=1, keepdims=True)


def synthetic(n_imu=200, rate=100.0, seed=0, tags=True) -> Dataset:
    rng = np.random.default_rng(seed)
    t = np.arange(n_imu) / rate
    accel = rng.normal([0, 0, 9.81], 0.1, (n_imu, 3))
    gyro = rng.normal(0, 0.01, (n_imu, 3))
    ids = ["A0", "A1", "7", "far"]
    anchors = rng.uniform(-5, 5, (4, 3))
    rt = np.sort(rng.uniform(t[0], t[-1], 60))
    ra = rng.choice(ids, 60)
    rr = rng.uniform(1, 8, 60)
    rtag = rng.choice(["10", "11"], 60) if tags else None
    tt = np.arange(0, t[-1], 0.02)
    tq = rng.normal(size=(tt.size, 4))
    tq /= np.linalg.norm(tq, axis=1, keepdims=True)
    meta = {"name": "synthetic", "source": "test", "notes": ["hello"]}
    if tags:
        meta["tags"] = {"10": [0.1, -0.2, 0.0], "11": [-0.1, 0.2, 0.05]}
    return make_dataset(
        ids,
        anchors,
        t,
        accel,
        gyro,
        rt,
        ra,
        rr,
        rtag,
        truth_t=tt,
        truth_pos=rng.normal(size=(tt.size, 3)),
        truth_quat=tq,
        height_t=tt[::3],
        height_m=rng.uniform(0, 2, tt[::3].size),
        uwb_pos_t=tt[::5],
        uwb_pos=rng.normal(size=(tt[::5].size, 3)),
        meta=meta,
    )


def assert_same(a: Dataset, b: Dataset) -> None:
    for f in Dataset._fields:
        x, y = getattr(a, f), getattr(b, f)
        if f in ("meta", "report"):
            continue
        if x is None or y is None:
            assert x is None and y is None, f
            continue
        np.testing.assert_array_equal(x, y, err_msg=f)


@pytest.fixture()
def good_dir(tmp_path) -> Path:
    d = tmp_path / "ds"
    write_dataset(synthetic(), d)
    return d


def lines_of(p: Path) -> list[str]:
    return p.read_text().splitlines()


def put(p: Path, lines: list[str]) -> None:
    p.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# round trip


def test_round_trip_is_exact(tmp_path):
    ds = synthetic()
    write_dataset(ds, tmp_path / "a")
    back = read_dataset(tmp_path / "a")
    assert back.report == []
    assert_same(ds, back)
    assert back.meta["tags"] == ds.meta["tags"] and back.meta["notes"] == ["hello"] and back.meta["imu"] is True
    np.testing.assert_allclose(back.lever_arm, [0.0, 0.0, 0.025])
    # a second write → read is a fixed point, and stale optional files disappear
    nometa = ds._replace(height_t=None, height_m=None)
    write_dataset(nometa, tmp_path / "a")
    assert not (tmp_path / "a" / "height.csv").exists()
    assert read_dataset(tmp_path / "a").height_t is None


def test_to_flight_places_ranges_and_truth(tmp_path):
    ds = synthetic(tags=False)
    f, msgs = to_flight(ds, return_report=True, placement="nearest")
    T, M = ds.imu_t.size, ds.n_anchors
    assert f.ranges.shape == (T, M) and f.range_mask.shape == (T, M) and f.anchors.shape == (M, 3)
    k = np.abs(ds.imu_t[:, None] - ds.range_t[None, :]).argmin(0)
    got = np.asarray(f.ranges)[k, ds.range_anchor]
    # every range landed on its nearest step (collisions: the later row wins)
    assert int(np.asarray(f.range_mask).sum()) + sum(int(m.split()[1]) for m in msgs if "fell on" in m) == 60
    assert np.isin(got, ds.range_m).all()
    assert f.truth_pos.shape == (T, 3) and bool(np.asarray(f.truth_valid)[1:-10].all())
    np.testing.assert_array_equal(np.asarray(f.lever_arm), 0.0)
    f32 = to_flight(ds, dtype=np.float32)
    assert f32.accel.dtype == np.float32 and f32.range_mask.dtype == bool
    # at their own stamps (the default): every range kept, the truth interpolated at each step
    fs = to_flight(ds)
    assert int(np.asarray(fs.range_mask).sum()) == 60 and fs.truth_pos.shape == (fs.t.shape[0], 3)


def test_to_flight_reports_collisions_outside_and_per_tag_columns():
    t = np.arange(10) * 0.1
    ds = make_dataset(
        ["a", "b", "c"],
        np.eye(3),
        t,
        np.tile([0, 0, 9.8], (10, 1)),
        np.zeros((10, 3)),
        [0.30, 0.31, 0.5, 5.0],
        ["a", "a", "b", "c"],
        [1.0, 2.0, 3.0, 4.0],
        ["1", "1", "1", "2"],
        meta={"tags": {"1": [0.2, 0, 0], "2": [0, 0.2, 0]}},
    )
    f, msgs = to_flight(ds, return_report=True, placement="nearest")
    text = " | ".join(msgs)
    assert "1 range(s) fell on an IMU step" in text
    assert "1 of 4 range(s) lie outside the IMU span" in text
    assert "one per (tag, anchor) pair" in text and msgs[-1] in ds.report
    assert range_columns(ds) == [("1", "a"), ("1", "b"), ("2", "c")]
    np.testing.assert_allclose(np.asarray(f.lever_arm), [[0.2, 0, 0], [0.2, 0, 0], [0, 0.2, 0]])
    np.testing.assert_allclose(np.asarray(f.anchors), np.eye(3))
    assert float(f.ranges[3, 0]) == 2.0  # later row wins
    # at their own stamps both ranges to "a" are kept, at 0.30 and 0.31 s
    fs = to_flight(ds)
    t_a = np.asarray(fs.t)[np.asarray(fs.range_mask)[:, 0]]
    np.testing.assert_allclose(t_a, [0.30, 0.31])


# ---------------------------------------------------------------------------------------------
# validation corpus: every rule raises InputError naming the file and the field


def _edit(d: Path, name: str, fn) -> None:
    p = d / name
    put(p, fn(lines_of(p)))


BAD_CASES = {
    "missing imu": (lambda d: (d / "imu.csv").unlink(), "imu.csv", "not found"),
    "missing anchors": (lambda d: (d / "anchors.csv").unlink(), "anchors.csv", "not found"),
    "empty imu": (lambda d: (d / "imu.csv").write_text(""), "imu.csv", "empty"),
    "header only ranges": (lambda d: _edit(d, "ranges.csv", lambda L: L[:1]), "ranges.csv", "no data rows"),
    "missing column": (
        lambda d: _edit(d, "imu.csv", lambda L: [L[0].replace(",gz", ",gzz")] + L[1:]),
        "imu.csv",
        "missing column(s) gz",
    ),
    "non-numeric": (
        lambda d: _edit(d, "imu.csv", lambda L: L[:2] + ["0.01,abc,0,9.8,0,0,0"] + L[3:]),
        "imu.csv",
        "[line 3, column ax]",
    ),
    "short row": (lambda d: _edit(d, "imu.csv", lambda L: L[:3] + ["0.02,1,2"] + L[4:]), "imu.csv", "[line 4]"),
    "long row": (lambda d: _edit(d, "anchors.csv", lambda L: L[:2] + [L[2] + ",9"] + L[3:]), "anchors.csv", "[line 3]"),
    "unknown anchor": (
        lambda d: _edit(d, "ranges.csv", lambda L: L[:5] + ["0.5,Z9,3.0,10"] + L[5:]),
        "ranges.csv",
        "[line 6, column anchor]",
        "'Z9'",
    ),
    "two anchors": (lambda d: _edit(d, "anchors.csv", lambda L: L[:3]), "anchors.csv", "at least 3"),
    "duplicate anchor": (
        lambda d: _edit(d, "anchors.csv", lambda L: L + [L[1]]),
        "anchors.csv",
        "column anchor",
        "more than once",
    ),
    "nan anchor": (
        lambda d: _edit(d, "anchors.csv", lambda L: L[:2] + ["A1,1,nan,2"] + L[3:]),
        "anchors.csv",
        "columns x,y,z",
    ),
    "conflicting stamp": (
        lambda d: _edit(d, "imu.csv", lambda L: L + [L[5].split(",")[0] + ",1,2,3,4,5,6"]),
        "imu.csv",
        "column t",
        "line 6",
    ),
    "millimetres": (
        lambda d: _edit(
            d,
            "ranges.csv",
            lambda L: (
                L[:1]
                + [
                    ",".join([r.split(",")[0], r.split(",")[1], str(float(r.split(",")[2]) * 1000), r.split(",")[3]])
                    for r in L[1:]
                ]
            ),
        ),
        "ranges.csv",
        "column range",
        "metres",
    ),
    "partial quaternion": (
        lambda d: _edit(d, "truth.csv", lambda L: [",".join(r.split(",")[:5]) for r in L]),
        "truth.csv",
        "header",
        "qw",
    ),
    "bad json": (
        lambda d: (d / "meta.json").write_text('{"name": "x",\n  "lever_arm": [1, 2,]}'),
        "meta.json",
        "line 2",
    ),
    "lever arm length": (lambda d: (d / "meta.json").write_text('{"lever_arm": [1, 2]}'), "meta.json", "[lever_arm]"),
    "unknown tag": (
        lambda d: _edit(d, "ranges.csv", lambda L: L[:4] + [L[4].rsplit(",", 1)[0] + ",99"] + L[5:]),
        "ranges.csv",
        "[line 5, column tag]",
        "'99'",
    ),
    "time bases differ": (
        lambda d: _edit(
            d,
            "ranges.csv",
            lambda L: L[:1] + [str(float(r.split(",")[0]) + 1.7e9) + "," + r.split(",", 1)[1] for r in L[1:]],
        ),
        "ranges.csv",
        "column t",
        "overlap",
    ),
    "no imu": (
        lambda d: (d / "meta.json").write_text('{"imu": false, "source": "a GS bag"}'),
        "ds",
        "[imu]",
        "no INS run is possible",
    ),
    "not utf8": (lambda d: (d / "height.csv").write_bytes(b"t,height\n\xff\xfe,1\n"), "height.csv", "UTF-8"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_validation_rule_raises_input_error(good_dir, case):
    mutate, fname, *needles = BAD_CASES[case]
    mutate(good_dir)
    with pytest.raises(InputError) as exc:
        read_dataset(good_dir)
    msg = str(exc.value)
    assert fname in msg, msg
    for n in needles:
        assert n in msg, msg


def test_not_a_directory(tmp_path):
    with pytest.raises(InputError, match="directory not found"):
        read_dataset(tmp_path / "nope")


def test_repairs_are_reported(good_dir):
    imu = lines_of(good_dir / "imu.csv")
    rows = imu[1:]
    rows[3] = "nan,0,0,9.8,0,0,0"
    rows[7] = rows[7].split(",")[0] + ",inf,0,9.8,0,0,0"
    rows[10], rows[11] = rows[11], rows[10]  # one backward step
    rows.append(rows[20])  # an exact duplicate packet
    put(good_dir / "imu.csv", imu[:1] + rows)
    rng = lines_of(good_dir / "ranges.csv")
    parts = rng[2].split(",")
    rng.insert(3, ",".join([parts[0], parts[1], "-0.5", parts[3]]))
    rng.insert(3, ",".join([parts[0] + "1", parts[1], "1234.5", parts[3]]))
    put(good_dir / "ranges.csv", rng)
    tr = lines_of(good_dir / "truth.csv")
    p = tr[5].split(",")
    tr[5] = ",".join(p[:4] + [str(2 * float(v)) for v in p[4:]])
    put(good_dir / "truth.csv", tr)
    ds = read_dataset(good_dir)
    rep = " | ".join(ds.report)
    assert "imu.csv: dropped 2 of 201 IMU row(s) with NaN/inf" in rep and "line 5, column t" in rep
    assert "imu.csv: sorted IMU rows by time (2 backward time step(s), first after line 12)" in rep
    assert "imu.csv: dropped 1 exact duplicate IMU row(s)" in rep
    assert "ranges.csv: dropped 2 implausible range(s)" in rep
    assert "truth.csv: normalised 1 non-unit quaternion(s)" in rep
    assert ds.imu_t.size == 198 and np.all(np.diff(ds.imu_t) > 0)
    assert ds.range_t.size == 60 and (ds.range_m >= 0).all() and (ds.range_m <= 1000).all()
    np.testing.assert_allclose(np.linalg.norm(ds.truth_quat, axis=1), 1.0)


def test_ids_are_normalised(tmp_path):
    ds = make_dataset([1, "2.0", " 3 "], np.eye(3), [0, 1], np.zeros((2, 3)), np.zeros((2, 3)), [0.5], ["3"], [1.0])
    assert ds.anchor_ids.tolist() == ["1", "2", "3"] and ds.range_anchor.tolist() == [2]
    assert any("looks like units of g" in r for r in ds.report) is False


# ---------------------------------------------------------------------------------------------
# fuzzing the CSV reader: garbage gives InputError or a valid Dataset, never another exception

_cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 2000).map(str),
    st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=5),
    st.sampled_from(["", "nan", "1e400", "-0", " 3 ", "A0", "far", "7", "#", '"', "1,2"]),
)
_rows = st.lists(st.lists(_cell, min_size=0, max_size=9), max_size=8)
_FILES = ("imu.csv", "ranges.csv", "anchors.csv", "truth.csv", "height.csv")


def _check_valid(ds: Dataset) -> None:
    assert ds.anchors.shape[0] >= 3 and np.isfinite(ds.anchors).all()
    assert ds.imu_t.size >= 2 and np.all(np.diff(ds.imu_t) > 0)
    assert np.isfinite(ds.accel).all() and np.isfinite(ds.gyro).all()
    assert np.all(np.diff(ds.range_t) >= 0) and ((ds.range_m >= 0) & (ds.range_m <= 1000)).all()
    assert (ds.range_anchor >= 0).all() and (ds.range_anchor < ds.n_anchors).all()
    if ds.truth_quat is not None:
        np.testing.assert_allclose(np.linalg.norm(ds.truth_quat, axis=1), 1.0, atol=1e-9)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.sampled_from(_FILES), keep_header=st.booleans(), rows=_rows, n_keep=st.integers(0, 6))
def test_fuzz_csv_rows(which, keep_header, rows, n_keep):
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "ds"
        write_dataset(synthetic(n_imu=20, tags=False), d)
        old = lines_of(d / which)
        with open(d / which, "w", newline="") as fh:
            if keep_header:
                fh.write("\n".join(old[: 1 + n_keep]) + "\n")
            csv.writer(fh).writerows(rows)
        try:
            ds = read_dataset(d)
        except InputError:
            return
        _check_valid(ds)


@settings(max_examples=40, deadline=None)
@given(which=st.sampled_from(_FILES + ("meta.json",)), blob=st.binary(max_size=200))
def test_fuzz_raw_bytes(which, blob):
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "ds"
        write_dataset(synthetic(n_imu=20, tags=False), d)
        (d / which).write_bytes(blob)
        try:
            ds = read_dataset(d)
        except InputError:
            return
        _check_valid(ds)


# ---------------------------------------------------------------------------------------------
# AER1513 Crazyflie .mat files

AER_FILES = (
    "circle_xy",
    "circle_xy_fast",
    "circle_xy_log30hz",
    "sine_xyz",
    "sine_xyz_fast_log30hz",
    "sine_xyz_log30hz",
)


@pytest.mark.parametrize("stem", AER_FILES)
def test_aer1513_real(shared_data, tmp_path, stem):
    from jaxnav.io.convert_aer1513 import convert_aer1513

    src = shared_data / "aer1513_crazyflie_twr" / "data" / f"{stem}.mat"
    ds = convert_aer1513(src, tmp_path / stem)
    back = read_dataset(tmp_path / stem)
    assert back.report == []  # the converter already repaired everything
    assert_same(ds, back)
    rate = 33.3 if "log30hz" in stem else 50.0
    assert abs(1 / np.median(np.diff(back.imu_t)) - rate) < 0.5
    assert back.n_anchors == 8 and back.anchor_ids.tolist() == [str(i) for i in range(1, 9)]
    per_anchor = np.bincount(back.range_anchor, minlength=8)
    span = back.range_t[-1] - back.range_t[0]
    assert np.all(np.abs(per_anchor / span - rate) < 0.15 * rate)
    assert any("exact duplicate IMU row" in r for r in ds.report)
    # gravity at rest (first 0.5 s on the ground) after the unit conversion
    rest = back.imu_t < back.imu_t[0] + 0.5
    g = np.linalg.norm(back.accel[rest].mean(0))
    assert 9.6 < g < 10.0, g
    assert np.abs(back.gyro[rest]).max() < 0.1  # rad/s, not deg/s
    # ranges vs Vicon
    p, _ = interp_pose(back.range_t, back.truth_t, back.truth_pos)
    res = back.range_m - np.linalg.norm(p - back.anchors[back.range_anchor], axis=1)
    assert np.median(np.abs(res)) < 0.5
    assert back.truth_quat is None and back.height_t is not None
    assert 0.0 <= np.median(back.height_m) < 1.6
    f, msgs = to_flight(back, return_report=True)
    assert f.ranges.shape == (f.t.shape[0], 8) and int(np.asarray(f.imu_step).sum()) == back.imu_t.size
    # four anchors per stamp: log times, each range moved into its log interval (a few ms, less
    # than one log interval); every range inside the IMU span is used
    (logged,) = [m for m in msgs if "log times" in m]
    lag_ms = float(re.search(r"\(([0-9.]+) ms before its stamp", logged).group(1))
    assert 0.0 < lag_ms < 1e3 / rate
    outside = sum(int(m.split()[1]) for m in msgs if "outside the IMU span" in m)
    assert int(np.asarray(f.range_mask).sum()) == back.range_t.size - outside


def test_aer1513_bad_input(tmp_path, shared_data):
    from jaxnav.io.convert_aer1513 import convert_aer1513

    with pytest.raises(InputError, match="not found"):
        convert_aer1513(tmp_path / "missing.mat", tmp_path / "o")
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(InputError, match="junk.mat"):
        convert_aer1513(junk, tmp_path / "o")
    import scipy.io

    m = scipy.io.loadmat(shared_data / "aer1513_crazyflie_twr" / "data" / "circle_xy_fast.mat")
    del m["uwb2"]
    scipy.io.savemat(tmp_path / "cut.mat", {k: v for k, v in m.items() if not k.startswith("__")})
    with pytest.raises(InputError, match=r"\[uwb2\]"):
        convert_aer1513(tmp_path / "cut.mat", tmp_path / "o")


# ---------------------------------------------------------------------------------------------
# MILUV


@pytest.mark.parametrize("robot", ["ifo001", "ifo002", "ifo003"])
def test_miluv_real(shared_data, tmp_path, robot):
    from jaxnav.io.convert_miluv import convert_miluv

    root = shared_data / "miluv_cirObstacles_3_random_0"
    ds = convert_miluv(root, tmp_path / robot, robot=robot)
    back = read_dataset(tmp_path / robot)
    assert back.report == []
    assert_same(ds, back)
    n = int(robot[-1])
    assert back.anchor_ids.tolist() == [str(i) for i in range(6)]
    assert sorted(back.meta["tags"]) == [f"{n}0", f"{n}1"]
    assert set(back.range_tag.tolist()) <= {f"{n}0", f"{n}1"}
    assert 55 <= back.range_t.size <= 70
    assert abs(1 / np.median(np.diff(back.imu_t)) - 249) < 3
    np.testing.assert_allclose(back.lever_arm, np.mean(list(back.meta["tags"].values()), axis=0))
    # own reconstruction: mocap pose (w,x,y,z after conversion) + per-tag lever arm → anchor distance
    p, q = interp_pose(back.range_t, back.truth_t, back.truth_pos, back.truth_quat)
    arms = np.asarray([back.meta["tags"][tg] for tg in back.range_tag])
    tag_pos = p + np.einsum("nij,nj->ni", quat_to_matrix(q), arms)
    d = np.linalg.norm(tag_pos - back.anchors[back.range_anchor], axis=1)
    assert np.median(np.abs(back.range_m - d)) < 0.1
    # and it reproduces MILUV's own gt_range column
    src = next(root.glob(f"**/{robot}/uwb_range.csv"))
    with open(src, newline="") as fh:
        gt = {(float(r["timestamp"]), float(r["range"])): float(r["gt_range"]) for r in csv.DictReader(fh)}
    gt_d = np.asarray([gt[(t, r)] for t, r in zip(back.range_t, back.range_m)])
    assert np.median(np.abs(d - gt_d)) < 1e-3
    # height = range − bias agrees with mocap z in flight
    z = np.interp(back.height_t, back.truth_t, back.truth_pos[:, 2])
    assert abs(np.median(back.height_m - z)) < 0.06
    # readings clipped at the laser's minimum (on the ground it reads ~0.25 m above mocap z) are
    # left out: none is kept at the laser's minimum, and the first kept ones (the climb) are
    # far closer to mocap than the clipped ones were (~0.25 m above it on the ground)
    assert any("left out of height.csv" in m for m in ds.report)
    with open(src.parent / "height.csv", newline="") as fh:
        raw = np.asarray([float(r["range"]) for r in csv.DictReader(fh)])
    floor = raw.min()
    assert back.height_t.size == int(np.sum(raw > floor + 1e-6))
    first = back.height_t < back.height_t[0] + 1.0
    assert np.median(np.abs(back.height_m[first] - z[first])) < 0.1
    g = np.linalg.norm(back.accel[:100].mean(0))
    assert 9.7 < g < 9.9


def test_miluv_errors(shared_data, tmp_path):
    from jaxnav.io.convert_miluv import convert_miluv, parse_simple_yaml

    root = shared_data / "miluv_cirObstacles_3_random_0"
    with pytest.raises(InputError, match="ifo009"):
        convert_miluv(root, tmp_path / "o", robot="ifo009")
    with pytest.raises(InputError, match="constellation 'zz'"):
        convert_miluv(root, tmp_path / "o", constellation="zz")
    robot_dir = next(root.glob("**/ifo001/imu_px4.csv")).parent
    with pytest.raises(InputError, match="overwrite"):
        convert_miluv(root, robot_dir, robot="ifo001")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a:\n  - 1\n  - 2\n")
    with pytest.raises(InputError, match="line 2"):
        parse_simple_yaml(bad)
    assert parse_simple_yaml(root / "config" / "height" / "bias.yaml")["ifo003"] == "-0.1207"


# ---------------------------------------------------------------------------------------------
# TIERS bags: the real ground-station bags and a synthetic UAV-layout bag


@pytest.mark.parametrize("flight,n_truth", [("flight01", 9056), ("flight02", 9522)])
def test_tiers_gs_real(shared_data, tmp_path, flight, n_truth):
    from jaxnav.io.convert_tiers import convert_tiers

    bag = shared_data / "tiers_uwb_drone_gs" / "anchors_in_room_corners" / "ANCHORS_4_TAG_1" / f"{flight}.bag"
    ds = convert_tiers(bag, tmp_path / flight)
    assert not ds.has_imu and ds.meta["imu"] is False
    assert ds.anchor_ids.tolist() == ["AN0", "AN1", "AN2", "AN3"]
    np.testing.assert_allclose(
        ds.anchors, [[-3.63, 4.67, 1.63], [-2.48, -4.46, 1.57], [6.97, 4.61, 1.59], [6.92, -4.53, 1.53]]
    )
    assert ds.truth_t.size == n_truth and ds.truth_quat is not None and ds.truth_t[0] >= 0
    assert (tmp_path / flight / "uwb_positions.csv").is_file()
    assert not (tmp_path / flight / "imu.csv").exists()
    with pytest.raises(InputError, match="no INS run is possible"):
        read_dataset(tmp_path / flight)
    with pytest.raises(InputError, match="no INS run is possible"):
        to_flight(ds)
    back = read_dataset(tmp_path / flight, allow_no_imu=True)
    assert_same(ds, back)
    # DRTLS positions follow mocap with the ~0.4 s lag the dataset README mentions
    p, _ = interp_pose(back.uwb_pos_t - 0.4, back.truth_t, back.truth_pos)
    assert np.median(np.linalg.norm((back.uwb_pos - p)[:, :2], axis=1)) < 0.25
    assert "no INS run" in summary(ds)


def _write_uav_bag(path: Path, *, with_ranges=True, duration=3.0) -> dict:
    """A small UAV-layout bag: IMU 100 Hz, 4 anchors 10 Hz, ranges 10 Hz, mocap 50 Hz, TFmini 20 Hz."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q, P = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]
    Pose, PoseStamped = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseStamped"]
    Imu, F64, Rng = T["sensor_msgs/msg/Imu"], T["std_msgs/msg/Float64"], T["sensor_msgs/msg/Range"]
    t0 = 1_600_000_000_000_000_000
    anchors = {"AN0": (-3.6, 4.7, 1.6), "AN1": (-2.5, -4.5, 1.6), "AN2": (7.0, 4.6, 1.6), "AN3": (6.9, -4.5, 1.5)}

    def hdr(ns, seq):
        return Header(seq=seq, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base_link")

    def pos(t):
        return np.array([np.cos(t), np.sin(t), 1.0 + 0.1 * t])

    def quat(t):
        a = 0.2 * t
        return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])

    rng = np.random.default_rng(1)
    out = {"imu": [], "ranges": [], "truth": [], "height": [], "t0": t0}
    msgs = []  # (bag_ns, topic, type, msg)
    for k in range(int(duration * 100)):
        ns = t0 + 5_000_000 + k * 10_000_000
        a, w = rng.normal([0, 0, 9.81], 0.2), rng.normal(0, 0.05, 3)
        m = Imu(
            header=hdr(ns - 2_000_000, k),
            orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=V3(x=w[0], y=w[1], z=w[2]),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V3(x=a[0], y=a[1], z=a[2]),
            linear_acceleration_covariance=np.zeros(9),
        )
        msgs.append((ns, "/mavros/imu/data_raw", "sensor_msgs/msg/Imu", m))
        out["imu"].append((ns - 2_000_000, *a, *w))
    for k in range(int(duration * 10)):
        ns = t0 + 20_000_000 + k * 100_000_000
        for j, (a, xyz) in enumerate(anchors.items()):
            xyz_rep = xyz if k != 3 else (0.0, 0.0, 0.0)  # one glitch per anchor: the median ignores it
            msgs.append(
                (
                    ns + j * 1000,
                    f"/dwm1001/anchor/{a}/position",
                    "geometry_msgs/msg/Pose",
                    Pose(
                        position=P(x=xyz_rep[0], y=xyz_rep[1], z=xyz_rep[2]), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)
                    ),
                )
            )
            if with_ranges:
                tr = ns + 50_000 + j * 2_000_000
                r = float(np.linalg.norm(pos((tr - t0) * 1e-9) - np.array(xyz)))
                msgs.append((tr, f"/dwm1001/tag/drone/to/anchor/{a}/distance", "std_msgs/msg/Float64", F64(data=r)))
                out["ranges"].append((tr, a, r))
    for k in range(int(duration * 50)):
        ns = t0 + k * 20_000_000
        p, q = pos(k * 0.02), quat(k * 0.02)
        m = PoseStamped(
            header=hdr(ns, k),
            pose=Pose(position=P(x=p[0], y=p[1], z=p[2]), orientation=Q(x=q[1], y=q[2], z=q[3], w=q[0])),
        )
        msgs.append((ns + 1_000_000, "/vrpn_client_node/drone/pose", "geometry_msgs/msg/PoseStamped", m))
        out["truth"].append((ns, *p, *q))
    for k in range(int(duration * 20)):
        ns = t0 + 7_000_000 + k * 50_000_000
        r = float("inf") if k == 5 else 1.0 + 0.005 * k
        m = Rng(header=hdr(ns, k), radiation_type=1, field_of_view=0.04, min_range=0.3, max_range=12.0, range=r)
        msgs.append((ns, "/tfmini_ros_node/TFmini", "sensor_msgs/msg/Range", m))
        if k != 5:
            out["height"].append((ns, r))
    msgs.sort(key=lambda x: x[0])
    with Writer(path) as w:
        conns = {}
        for ns, topic, typ, m in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], ns, ts.serialize_ros1(m, typ))
    out["anchors"] = anchors
    return out


def test_tiers_uav_synthetic_round_trip(tmp_path):
    from jaxnav.io.convert_tiers import convert_tiers

    bag = tmp_path / "uav.bag"
    ref = _write_uav_bag(bag)
    ds = convert_tiers(bag, tmp_path / "out")
    back = read_dataset(tmp_path / "out")
    assert back.report == [] and back.has_imu
    assert_same(ds, back)
    t0 = ref["t0"]  # the first stamp used is the first mocap header stamp
    assert back.meta["time_offsets"]["t0_unix_ns"] == t0
    imu = np.asarray(ref["imu"], float)
    imu_ns = np.asarray([r[0] for r in ref["imu"]], dtype=np.int64)
    np.testing.assert_allclose(back.imu_t, (imu_ns - t0) * 1e-9, atol=1e-12)  # header stamps
    np.testing.assert_array_equal(back.accel, imu[:, 1:4])
    np.testing.assert_array_equal(back.gyro, imu[:, 4:7])
    assert back.anchor_ids.tolist() == sorted(ref["anchors"])
    np.testing.assert_allclose(back.anchors, np.asarray([ref["anchors"][a] for a in back.anchor_ids]))
    assert any("differ from the median" in r for r in ds.report)
    rr = sorted(ref["ranges"])
    np.testing.assert_allclose(back.range_t, [(r[0] - t0) * 1e-9 for r in rr], atol=1e-12)
    np.testing.assert_array_equal(back.range_m, [r[2] for r in rr])
    assert back.anchor_ids[back.range_anchor].tolist() == [r[1] for r in rr]
    tr = np.asarray(ref["truth"], float)
    np.testing.assert_allclose(back.truth_pos, tr[:, 1:4])
    np.testing.assert_allclose(back.truth_quat, tr[:, 4:8], atol=1e-12)
    assert back.height_t.size == len(ref["height"]) and any("outside [min_range, max_range]" in r for r in ds.report)
    # ranges are consistent with the truth used to make them
    p, _ = interp_pose(back.range_t, back.truth_t, back.truth_pos)
    res = back.range_m - np.linalg.norm(p - back.anchors[back.range_anchor], axis=1)
    assert np.max(np.abs(res)) < 1e-3
    f = to_flight(back)
    assert int(np.asarray(f.range_mask).sum()) == len(rr)


def test_tiers_errors(tmp_path):
    from jaxnav.io.convert_tiers import convert_tiers

    bag = tmp_path / "noranges.bag"
    _write_uav_bag(bag, with_ranges=False, duration=1.0)
    with pytest.raises(InputError, match="no ranges to fuse"):
        convert_tiers(bag, tmp_path / "o")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(InputError, match="junk.bag"):
        convert_tiers(junk, tmp_path / "o")
    with pytest.raises(InputError, match="not found"):
        convert_tiers(tmp_path / "none.bag", tmp_path / "o")


# ---------------------------------------------------------------------------------------------
# the CLI


def _cli(argv: list[str]) -> int:
    """The real ``jaxnav`` entry point (every command is registered)."""
    import jaxnav.cli as cli

    return cli.main(argv)


def test_cli_convert(shared_data, tmp_path, capsys):
    mat = shared_data / "aer1513_crazyflie_twr" / "data" / "circle_xy_fast.mat"
    assert _cli(["convert", "aer1513", str(mat), str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "IMU 2495 samples" in out and "8 anchors" in out and "exact duplicate" in out
    assert (
        _cli(
            [
                "convert",
                "miluv",
                str(shared_data / "miluv_cirObstacles_3_random_0"),
                str(tmp_path / "m"),
                "--robot",
                "ifo002",
            ]
        )
        == 0
    )
    assert "tags 20, 21" in capsys.readouterr().out
    gs = shared_data / "tiers_uwb_drone_gs" / "anchors_in_room_corners" / "ANCHORS_4_TAG_1" / "flight01.bag"
    assert _cli(["convert", "tiers", str(gs), str(tmp_path / "g")]) == 0
    assert "no INS run is possible" in capsys.readouterr().out
    # user errors: one line on stderr, exit 2
    assert _cli(["convert", "aer1513", str(tmp_path / "none.mat"), str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "none.mat" in err and "error" in err
    assert _cli(["convert", "tiers", str(gs), str(tmp_path / "g2"), "--robot", "ifo001"]) == 2
    assert "miluv" in capsys.readouterr().err
    assert (
        _cli(
            [
                "convert",
                "miluv",
                str(shared_data / "miluv_cirObstacles_3_random_0"),
                str(tmp_path / "m2"),
                "--robot",
                "nobody",
            ]
        )
        == 2
    )
    with pytest.raises(SystemExit):
        _cli(["convert", "rosbag2", "x", "y"])
