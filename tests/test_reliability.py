"""Reliability: every bad input gives one clear error line, no NaN escapes a filter, long and
float32 runs stay sound.

* a generated corpus of bad inputs (written here into tmp_path; no third-party data), each
  through the CLI (``jaxnav run`` for the canonical layout, ``jaxnav convert`` for the three
  converters, ``jaxnav allan`` / ``jaxnav denoise`` for IMU CSVs): exit status 2 and exactly one
  stderr line that names the problem and holds no traceback; repairs are reported;
* hypothesis fuzzing (truncation / byte flips of small valid files) of the CSV readers and the
  converters: an InputError or a valid Dataset, never another exception;
* the health check and its policies (``jaxnav.health``, ``run_methods(..., health=...)``);
* hypothesis: small valid datasets → read_dataset → to_flight → run_methods never give a silent NaN;
* a 1 h, 100 Hz flight in float32 against float64 (``slow``);
* the bucket lengths flights are padded to, and the padded run against the unpadded one.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxnav import cli, health
from jaxnav import filter as kf
from jaxnav.errors import FilterHealthError, InputError, JaxnavError
from jaxnav.flight import Flight
from jaxnav.io.dataset import Dataset, make_dataset, read_dataset, to_flight, write_dataset
from jaxnav.io.imu_csv import read_imu_csv, write_imu_csv

# ---------------------------------------------------------------------------------------------
# generators of small valid inputs

ANCHORS = {"0": (-3.0, -3.0, 1.7), "1": (3.0, -3.0, 1.9), "2": (3.0, 3.0, 1.75), "3": (-3.0, 3.0, 2.3)}


def _traj(t):
    return np.column_stack([1.5 * np.cos(0.3 * t), 1.5 * np.sin(0.3 * t), 1.0 + 0.0 * t])


def good_dataset(n_imu: int = 200, rate: float = 100.0, seed: int = 0, t0: float = 0.0) -> Dataset:
    """2 s at 100 Hz, 4 anchors ranged at 10 Hz each (consistent with the truth), truth at 50 Hz."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n_imu) / rate
    accel = rng.normal([0.0, 0.0, 9.81], 0.05, (n_imu, 3))
    gyro = rng.normal(0.0, 0.005, (n_imu, 3))
    ids = list(ANCHORS)
    A = np.asarray(list(ANCHORS.values()))
    rt = np.repeat(t[::10], 4) + np.tile(np.arange(4) * 1e-3, n_imu // 10)
    ra = np.tile(ids, n_imu // 10)
    rr = np.linalg.norm(_traj(rt - t0) - A[np.tile(np.arange(4), n_imu // 10)], axis=1) + rng.normal(0, 0.05, rt.size)
    tt = t[::2]
    return make_dataset(
        ids,
        A,
        t,
        accel,
        gyro,
        rt,
        ra,
        rr,
        truth_t=tt,
        truth_pos=_traj(tt - t0),
        meta={"name": "good", "source": "test_reliability"},
    )


def lines_of(p: Path) -> list[str]:
    return p.read_text().splitlines()


def put(p: Path, lines: list[str]) -> None:
    p.write_text("\n".join(lines) + "\n")


def edit_csv(p: Path, fn) -> None:
    """Apply ``fn(header, rows)`` (rows as lists of str) → rows to a CSV in place."""
    L = lines_of(p)
    header, rows = L[0], [r.split(",") for r in L[1:]]
    put(p, [header] + [",".join(map(str, r)) for r in fn(header.split(","), rows)])


def scale_cols(cols: tuple[int, ...], f: float):
    def fn(header, rows):
        return [[repr(float(v) * f) if j in cols else v for j, v in enumerate(r)] for r in rows]

    return fn


def shift_t(f=lambda i, t: t):
    def fn(header, rows):
        return [[repr(f(i, float(r[0])))] + r[1:] for i, r in enumerate(rows)]

    return fn


# ---------------------------------------------------------------------------------------------
# the CLI: exit status 2, one stderr line naming the problem, no traceback


def cli_error(capsys, argv: list[str], *needles: str) -> str:
    rc = cli.main(argv)
    out = capsys.readouterr()
    assert rc == 2, (rc, out.out[-500:], out.err[-2000:])
    err = out.err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err and err.startswith(f"jaxnav {argv[0]}: error: "), err
    for n in needles:
        assert n in err, (n, err)
    return err


def cli_ok(capsys, argv: list[str]) -> str:
    rc = cli.main(argv)
    out = capsys.readouterr()
    assert rc == 0, out.err[-2000:]
    assert "Traceback" not in out.err
    return out.out


# ---------------------------------------------------------------------------------------------
# 1. the canonical layout through `jaxnav run DIR`


def _imu_col(name):
    return ("t", "ax", "ay", "az", "gx", "gy", "gz").index(name)


def _two_anchors(d):
    put(d / "anchors.csv", lines_of(d / "anchors.csv")[:3])


def _colinear(d):
    put(d / "anchors.csv", ["anchor,x,y,z"] + [f"{i},{i}.0,{2 * i}.0,1.5" for i in range(4)])


def _ecef(d):
    put(
        d / "anchors.csv",
        ["anchor,x,y,z"] + [f"{a},{4.1e6 + x},{6.5e5 + y},{4.8e6 + z}" for a, (x, y, z) in ANCHORS.items()],
    )


def _ranges_epoch(d):
    edit_csv(d / "ranges.csv", shift_t(lambda i, t: t + 1.7e9))


def _ranges_ms(d):
    edit_csv(d / "ranges.csv", shift_t(lambda i, t: t * 1000.0))


RUN_CASES = {
    # missing / empty / malformed files
    "missing imu": (lambda d: (d / "imu.csv").unlink(), "imu.csv", "file not found"),
    "missing column": (
        lambda d: put(d / "imu.csv", [lines_of(d / "imu.csv")[0].replace("gz", "wz")] + lines_of(d / "imu.csv")[1:]),
        "imu.csv",
        "missing column(s) gz",
    ),
    "empty ranges": (lambda d: (d / "ranges.csv").write_text(""), "ranges.csv", "file is empty"),
    "header only": (lambda d: put(d / "anchors.csv", lines_of(d / "anchors.csv")[:1]), "anchors.csv", "no data rows"),
    "not utf8": (
        lambda d: (d / "imu.csv").write_bytes(b"t,ax,ay,az,gx,gy,gz\n0,\xff,0,9.8,0,0,0\n"),
        "imu.csv",
        "UTF-8",
    ),
    "non-numeric": (
        lambda d: edit_csv(d / "imu.csv", lambda h, R: R[:4] + [[R[4][0], "abc"] + R[4][2:]] + R[5:]),
        "imu.csv",
        "[line 6, column ax]",
        "non-numeric",
    ),
    "bad json": (lambda d: (d / "meta.json").write_text('{"name": "x",}'), "meta.json", "invalid JSON"),
    "bad units": (lambda d: (d / "meta.json").write_text('{"units": {"gyro": "rpm"}}'), "meta.json", "units.gyro"),
    # NaN / inf rows
    "all imu nan": (
        lambda d: edit_csv(d / "imu.csv", lambda h, R: [[r[0], "nan"] + r[2:] for r in R]),
        "imu.csv",
        "usable IMU row",
    ),
    # stamps
    "conflicting stamps": (
        lambda d: edit_csv(d / "imu.csv", lambda h, R: R + [[R[5][0]] + ["1"] * 6]),
        "imu.csv",
        "repeated time stamp",
        "line 7",
    ),
    "clock reset": (
        lambda d: edit_csv(d / "imu.csv", shift_t(lambda i, t: t - 1.5 if i >= 120 else t)),
        "imu.csv",
        "goes back by 1.49",
        "clock was reset",
        "[line 122, column t]",
    ),
    "clock jump forward": (
        lambda d: edit_csv(d / "imu.csv", shift_t(lambda i, t: t + 30.0 if i >= 100 else t)),
        "imu.csv",
        "jumps forward by 30",
        "split the recording",
    ),
    "time in ms": (lambda d: edit_csv(d / "imu.csv", shift_t(lambda i, t: t * 1000.0)), "imu.csv", "milliseconds"),
    "ranges epoch, imu relative": (_ranges_epoch, "ranges.csv", "absolute (Unix epoch)", "subtract the IMU start"),
    "ranges in ms": (_ranges_ms, "ranges.csv", "within the IMU span", "milliseconds"),
    # units
    "gyro deg/s": (
        lambda d: edit_csv(
            d / "imu.csv", lambda h, R: [r[:4] + [repr(float(v) * 57.3 + 40.0) for v in r[4:]] for r in R]
        ),
        "imu.csv",
        "deg/s",
        "pi/180",
        "columns gx,gy,gz",
    ),
    "accel in g": (
        lambda d: edit_csv(d / "imu.csv", scale_cols((1, 2, 3), 1 / 9.80665)),
        "imu.csv",
        "units of g",
        "9.80665",
        '"units": {"accel": "g"}',
    ),
    "accel in mg": (lambda d: edit_csv(d / "imu.csv", scale_cols((1, 2, 3), 1000 / 9.80665)), "imu.csv", "milli-g"),
    "corrupt imu": (
        lambda d: edit_csv(
            d / "imu.csv", lambda h, R: [[r[0], "1e7"] + r[2:] if i % 3 else r for i, r in enumerate(R)]
        ),
        "imu.csv",
        "|accel| > 2000",
    ),
    # anchors and ranges
    "two anchors": (_two_anchors, "anchors.csv", "at least 3"),
    "colinear anchors": (_colinear, "anchors.csv", "lie on one line"),
    "ecef anchors": (_ecef, "anchors.csv", "local navigation frame"),
    "unknown anchor": (
        lambda d: edit_csv(d / "ranges.csv", lambda h, R: R[:4] + [[R[4][0], "Z9", "3.0"]] + R[4:]),
        "ranges.csv",
        "unknown anchor 'Z9'",
        "[line 6, column anchor]",
    ),
    "ranges in mm": (lambda d: edit_csv(d / "ranges.csv", scale_cols((2,), 1000.0)), "ranges.csv", "metres"),
    "no imu dataset": (lambda d: (d / "meta.json").write_text('{"imu": false}'), "no INS run is possible"),
}


@pytest.fixture()
def good_dir(tmp_path) -> Path:
    d = tmp_path / "ds"
    write_dataset(good_dataset(), d)
    return d


@pytest.mark.parametrize("case", sorted(RUN_CASES))
def test_cli_run_rejects_bad_dataset(good_dir, capsys, case):
    mutate, *needles = RUN_CASES[case]
    mutate(good_dir)
    cli_error(capsys, ["run", str(good_dir), "--json", "--methods", "uwb_only"], *needles)


def test_cli_run_missing_directory(tmp_path, capsys):
    cli_error(capsys, ["run", str(tmp_path / "nope"), "--json"], "nope")


def test_repairs_are_reported_and_accepted_data_runs(good_dir, capsys):
    """NaN rows, out-of-order rows, exact duplicates, implausible ranges, an IMU gap and epoch
    stamps are repaired or flagged in ``ds.report``; the repaired dataset runs through the CLI."""

    def imu(h, R):
        R = [list(r) for r in R]
        R[10][1] = "nan"
        R[20][5] = "inf"
        R[30], R[31] = R[31], R[30]
        R.append(R[40])
        return R

    edit_csv(good_dir / "imu.csv", imu)
    edit_csv(good_dir / "ranges.csv", lambda h, R: R[:3] + [[R[3][0], R[3][1], "-1.0"]] + R[3:])
    ds = read_dataset(good_dir)
    rep = " | ".join(ds.report)
    assert "dropped 2 of 201 IMU row(s) with NaN/inf values (first at line 12, column ax)" in rep
    assert "sorted IMU rows by time (2 backward time step(s)" in rep
    assert "dropped 1 exact duplicate IMU row(s)" in rep
    assert "dropped 1 implausible range(s)" in rep
    out = json.loads(cli_ok(capsys, ["run", str(good_dir), "--json", "--methods", "uwb_only"]))
    assert out["n_imu"] == 198


def test_imu_gap_and_epoch_are_reported(tmp_path):
    ds = good_dataset(t0=1.7e9)
    t = ds.imu_t.copy()
    t[100:] += 0.8  # a 0.8 s IMU gap
    d = tmp_path / "gap"
    write_dataset(ds._replace(imu_t=t, report=[]), d)
    back = read_dataset(d)
    rep = " | ".join(back.report)
    assert "1 IMU gap(s) longer than 0.25 s (largest 0.81 s" in rep
    assert "absolute Unix time, 2023-11-14" in rep
    f, msgs = to_flight(back, dtype=jnp.float32, return_report=True)
    assert any("re-based by 1700000000.0 s" in m for m in msgs)
    assert float(f.t[0]) == 0.0 and np.all(np.diff(np.asarray(f.t)) > 0)
    f64 = to_flight(back)
    assert float(f64.t[0]) == 1.7e9  # float64 keeps the stamps as they are


def test_declared_units_are_converted_and_reported(good_dir, capsys):
    edit_csv(good_dir / "imu.csv", scale_cols((1, 2, 3), 1 / 9.80665))
    edit_csv(
        good_dir / "imu.csv", lambda h, R: [r[:4] + [repr(math.degrees(float(v)) + 30.0) for v in r[4:]] for r in R]
    )
    (good_dir / "meta.json").write_text('{"name": "units", "units": {"accel": "g", "gyro": "deg/s"}}')
    ds = read_dataset(good_dir)
    assert any("converted accel from g to m/s^2 (x 9.80665)" in r for r in ds.report)
    assert any("converted gyro from deg/s to rad/s" in r for r in ds.report)
    np.testing.assert_allclose(np.median(np.linalg.norm(ds.accel, axis=1)), 9.81, atol=0.05)
    assert ds.meta["units"] == {"accel": "m/s^2", "gyro": "rad/s"}
    write_dataset(ds, good_dir / "again")  # the written dataset is SI and says so: no second conversion
    again = read_dataset(good_dir / "again")
    np.testing.assert_array_equal(again.accel, ds.accel)
    assert again.report == []
    cli_ok(capsys, ["run", str(good_dir), "--json", "--methods", "uwb_only"])


# ---------------------------------------------------------------------------------------------
# 2. the single-file IMU tools (strict reader) through `jaxnav allan` / `jaxnav denoise`


def _imu_csv(path: Path, n=300, seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    write_imu_csv(path, t, rng.normal([0, 0, 9.81], 0.02, (n, 3)), rng.normal(0, 0.01, (n, 3)))


IMU_CASES = {
    "missing": (lambda p: p.unlink(), "file not found"),
    "empty": (lambda p: p.write_text(""), "file is empty"),
    "header only": (lambda p: put(p, lines_of(p)[:1]), "no data rows"),
    "missing column": (lambda p: put(p, ["t,ax,ay,az,gx,gy"] + lines_of(p)[1:]), "missing column(s) gz"),
    "nan row": (
        lambda p: edit_csv(p, lambda h, R: R[:7] + [[R[7][0], "nan"] + R[7][2:]] + R[8:]),
        "[line 9, column ax]",
        "non-finite",
    ),
    "short row": (lambda p: put(p, lines_of(p)[:5] + ["0.5,1,2"] + lines_of(p)[6:]), "[line 6]", "field"),
    "out of order": (
        lambda p: edit_csv(p, lambda h, R: R[:10] + [R[11], R[10]] + R[12:]),
        "out of time order",
        "[line 13, column t]",
    ),
    "duplicate": (lambda p: edit_csv(p, lambda h, R: R[:10] + [R[9]] + R[10:]), "duplicate time stamp"),
    "clock reset": (
        lambda p: edit_csv(p, shift_t(lambda i, t: t - 2.0 if i >= 200 else t)),
        "goes back by 1.99",
        "[line 202, column t]",
    ),
    "clock jump": (lambda p: edit_csv(p, shift_t(lambda i, t: t + 60.0 if i >= 200 else t)), "jumps forward by 60"),
    "time in ms": (lambda p: edit_csv(p, shift_t(lambda i, t: t * 1000.0)), "milliseconds"),
    "accel in g": (lambda p: edit_csv(p, scale_cols((1, 2, 3), 1 / 9.80665)), "units of g"),
    "gyro deg/s": (
        lambda p: edit_csv(p, lambda h, R: [r[:4] + [repr(float(v) * 57.3 + 45.0) for v in r[4:]] for r in R]),
        "deg/s",
    ),
    "not utf8": (lambda p: p.write_bytes(p.read_bytes()[:200] + b"\xff\xfe" + p.read_bytes()[200:]), "UTF-8"),
}


@pytest.mark.parametrize("case", sorted(IMU_CASES))
@pytest.mark.parametrize("command", ["allan", "denoise"])
def test_cli_imu_tools_reject_bad_csv(tmp_path, capsys, case, command):
    p = tmp_path / "imu.csv"
    _imu_csv(p)
    mutate, *needles = IMU_CASES[case]
    mutate(p)
    argv = ["allan", str(p), "--json"] if command == "allan" else ["denoise", str(p), str(tmp_path / "out.csv")]
    cli_error(capsys, argv, "imu.csv", *needles)


# ---------------------------------------------------------------------------------------------
# 3. the converters through `jaxnav convert`

# ---- MILUV: a synthetic experiment tree


def write_miluv(root: Path, *, anchors: dict | None = None, n_imu: int = 400, seed: int = 0) -> Path:
    """``root/config/...`` and ``root/data/exp1/ifo001/*.csv`` in the MILUV layout (250 Hz IMU)."""
    rng = np.random.default_rng(seed)
    anchors = ANCHORS if anchors is None else anchors
    (root / "config" / "uwb").mkdir(parents=True, exist_ok=True)
    (root / "config" / "height").mkdir(parents=True, exist_ok=True)
    (root / "config" / "uwb" / "anchors.yaml").write_text(
        '"0":\n' + "".join(f'    "{a}": "[{x}, {y}, {z}]"\n' for a, (x, y, z) in anchors.items())
    )
    (root / "config" / "uwb" / "tags.yaml").write_text(
        'ifo001:\n  "10": "[0.1, -0.1, 0.0]"\n  "11": "[-0.1, 0.1, 0.0]"\n'
    )
    (root / "config" / "height" / "bias.yaml").write_text('ifo001:\n  "-0.05"\n')
    (root / "config" / "experiments.csv").write_text("experiment,anchor_constellation\nexp1,0\n")
    rd = root / "data" / "exp1" / "ifo001"
    rd.mkdir(parents=True, exist_ok=True)
    t = 0.2 + np.arange(n_imu) * 0.004
    gyr = rng.normal(0, 0.002, (n_imu, 3))
    acc = rng.normal([0, 0, 9.81], 0.03, (n_imu, 3))
    rows = [
        "timestamp,angular_velocity.x,angular_velocity.y,angular_velocity.z,linear_acceleration.x,"
        "linear_acceleration.y,linear_acceleration.z"
    ]
    rows += [",".join(repr(float(v)) for v in (ti, *g, *a)) for ti, g, a in zip(t, gyr, acc)]
    put(rd / "imu_px4.csv", rows)
    tm = t[::4]
    p = _traj(tm)
    put(
        rd / "mocap.csv",
        [
            "timestamp,pose.position.x,pose.position.y,pose.position.z,pose.orientation.x,"
            "pose.orientation.y,pose.orientation.z,pose.orientation.w"
        ]
        + [f"{ti!r},{x!r},{y!r},{z!r},0.0,0.0,0.0,1.0" for ti, (x, y, z) in zip(tm.tolist(), p.tolist())],
    )
    A = np.asarray(list(anchors.values()))
    ids = list(anchors)
    rng_rows = ["range,from_id,to_id,gt_range,timestamp"]
    for k, ti in enumerate(t[::10].tolist()):
        for j, a in enumerate(ids):
            tj = ti + 0.001 * j
            r = float(np.linalg.norm(_traj(np.array([tj]))[0] - A[j]) + rng.normal(0, 0.05))
            rng_rows.append(f"{r!r},{10 + (k % 2)},{a},{r!r},{tj!r}")
    put(rd / "uwb_range.csv", rng_rows)
    put(rd / "height.csv", ["timestamp,range"] + [f"{ti!r},1.05" for ti in t[::8].tolist()])
    return rd


@pytest.fixture()
def miluv(tmp_path) -> tuple[Path, Path]:
    root = tmp_path / "miluv"
    return root, write_miluv(root)


def _miluv_argv(root: Path, tmp_path: Path) -> list[str]:
    return ["convert", "miluv", str(root), str(tmp_path / "out")]


MILUV_CASES = {
    "missing mocap": (lambda rd: (rd / "mocap.csv").unlink(), "mocap.csv", "file not found"),
    "empty imu": (lambda rd: (rd / "imu_px4.csv").write_text(""), "imu_px4.csv", "file is empty"),
    "missing column": (
        lambda rd: put(
            rd / "imu_px4.csv",
            [lines_of(rd / "imu_px4.csv")[0].replace("angular_velocity.z", "angular_velocity.q")]
            + lines_of(rd / "imu_px4.csv")[1:],
        ),
        "imu_px4.csv",
        "missing column(s) angular_velocity.z",
    ),
    "truncated file": (
        lambda rd: put(rd / "imu_px4.csv", lines_of(rd / "imu_px4.csv")[:20] + [lines_of(rd / "imu_px4.csv")[20][:30]]),
        "imu_px4.csv",
        "[line 21]",
        "truncated",
    ),
    "not utf8": (lambda rd: (rd / "uwb_range.csv").write_bytes(b"\xff" * 40), "uwb_range.csv", "UTF-8"),
    "gyro deg/s": (
        lambda rd: edit_csv(
            rd / "imu_px4.csv", lambda h, R: [[r[0]] + [repr(float(v) * 57.3 + 60) for v in r[1:4]] + r[4:] for r in R]
        ),
        "imu_px4.csv",
        "deg/s",
    ),
    "accel in g": (lambda rd: edit_csv(rd / "imu_px4.csv", scale_cols((4, 5, 6), 1 / 9.80665)), "units of g"),
    "clock reset": (
        lambda rd: edit_csv(rd / "imu_px4.csv", shift_t(lambda i, t: t - 1.0 if i >= 300 else t)),
        "imu_px4.csv",
        "goes back by 0.996",
        "[line 302, column t]",
    ),
    "ranges in mm": (lambda rd: edit_csv(rd / "uwb_range.csv", scale_cols((0,), 1000.0)), "uwb_range.csv", "metres"),
    "conflicting stamps": (
        lambda rd: edit_csv(rd / "mocap.csv", lambda h, R: R + [[R[3][0], "9"] + R[3][2:]]),
        "mocap.csv",
        "repeated time stamp",
    ),
    "non-numeric": (
        lambda rd: edit_csv(rd / "height.csv", lambda h, R: R[:2] + [[R[2][0], "high"]] + R[3:]),
        "height.csv",
        "[line 4, column range]",
    ),
}


@pytest.mark.parametrize("case", sorted(MILUV_CASES))
def test_cli_convert_miluv_rejects(miluv, tmp_path, capsys, case):
    root, rd = miluv
    mutate, *needles = MILUV_CASES[case]
    mutate(rd)
    cli_error(capsys, _miluv_argv(root, tmp_path), *needles)


def test_cli_convert_miluv_too_few_anchors_and_repairs(tmp_path, capsys):
    root = tmp_path / "m2"
    write_miluv(root, anchors={"0": ANCHORS["0"], "1": ANCHORS["1"]})
    cli_error(capsys, _miluv_argv(root, tmp_path), "anchors.yaml", "at least 3")
    root = tmp_path / "m3"
    rd = write_miluv(root)
    edit_csv(rd / "imu_px4.csv", lambda h, R: R[:5] + [[R[5][0], "nan"] + R[5][2:]] + R[6:])
    edit_csv(rd / "uwb_range.csv", lambda h, R: R[:2] + [["-3.0"] + R[2][1:]] + R[3:])
    out = cli_ok(capsys, _miluv_argv(root, tmp_path))
    assert "dropped 1 of 400 IMU row(s) with NaN/inf values (first at line 7" in out
    assert "dropped 1 implausible range(s)" in out


# ---- AER1513: a synthetic .mat


def aer_mat(n: int = 300, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    t = (np.arange(n) * 0.02)[:, None]
    A = np.asarray(list(ANCHORS.values()) * 2).T + rng.normal(0, 0.3, (3, 8))
    p = _traj(t[:, 0])
    d = np.linalg.norm(p[:, None, :] - A.T[None], axis=2) + rng.normal(0, 0.05, (n, 8))
    imu = np.column_stack([rng.normal([0, 0, 1.0], 0.01, (n, 3)), rng.normal(0, 0.3, (n, 3))])  # g, deg/s
    return dict(
        anchor_pos=A,
        imu=imu,
        t_imu=t,
        uwb1=d[:, :4],
        t_uwb1=t + 0.001,
        uwb2=d[:, 4:],
        t_uwb2=t + 0.011,
        pos_vicon=p,
        t_vicon=t,
        flowdeck=np.column_stack([np.zeros((n, 2)), p[:, 2]]),
        t_flow=t,
    )


@pytest.fixture(scope="module")
def mat_bytes(tmp_path_factory) -> bytes:
    import scipy.io

    p = tmp_path_factory.mktemp("mat") / "flight.mat"
    scipy.io.savemat(p, aer_mat())
    return p.read_bytes()


def test_cli_convert_aer1513_corrupt_and_truncated(tmp_path, capsys, mat_bytes):
    import scipy.io

    good = tmp_path / "good.mat"
    good.write_bytes(mat_bytes)
    out = cli_ok(capsys, ["convert", "aer1513", str(good), str(tmp_path / "o1")])
    assert "8 anchors" in out
    half = tmp_path / "half.mat"
    half.write_bytes(mat_bytes[: len(mat_bytes) // 2])
    cli_error(capsys, ["convert", "aer1513", str(half), str(tmp_path / "o2")], "half.mat", "truncated")
    junk = tmp_path / "junk.mat"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    cli_error(capsys, ["convert", "aer1513", str(junk), str(tmp_path / "o3")], "junk.mat", "not a readable MATLAB")
    cli_error(capsys, ["convert", "aer1513", str(tmp_path / "none.mat"), str(tmp_path / "o4")], "file not found")
    m = aer_mat()
    m["imu"] = np.array(["not", "numbers"], dtype=object)
    scipy.io.savemat(tmp_path / "cell.mat", m)
    cli_error(
        capsys,
        ["convert", "aer1513", str(tmp_path / "cell.mat"), str(tmp_path / "o5")],
        "[imu]",
        "not a numeric matrix",
    )
    m = aer_mat()
    m["imu"][:, 3:] = 900.0  # 900 deg/s = 15.7 rad/s sustained: not a flight in deg/s either
    scipy.io.savemat(tmp_path / "fast.mat", m)
    cli_error(capsys, ["convert", "aer1513", str(tmp_path / "fast.mat"), str(tmp_path / "o6")], "fast.mat: imu")
    # an output folder that cannot be written: one line, not an OSError traceback
    (tmp_path / "file").write_text("x")
    cli_error(capsys, ["convert", "aer1513", str(good), str(tmp_path / "file" / "sub")], "cannot write")


# ---- TIERS: a synthetic ROS1 bag


def write_bag(path: Path, *, anchors: dict | None = None, range_anchors=None, duration: float = 2.0) -> None:
    """UAV-layout bag: IMU 100 Hz, anchor positions and ranges at 10 Hz, mocap at 50 Hz."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q, P = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]
    Pose, PoseStamped = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseStamped"]
    Imu, F64 = T["sensor_msgs/msg/Imu"], T["std_msgs/msg/Float64"]
    anchors = {f"AN{a}": xyz for a, xyz in ANCHORS.items()} if anchors is None else anchors
    range_anchors = list(anchors) if range_anchors is None else range_anchors
    t0 = 1_600_000_000_000_000_000
    rng = np.random.default_rng(2)

    def hdr(ns, seq):
        return Header(seq=seq, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base_link")

    msgs = []
    for k in range(int(duration * 100)):
        ns = t0 + k * 10_000_000
        a, w = rng.normal([0, 0, 9.81], 0.05), rng.normal(0, 0.01, 3)
        msgs.append(
            (
                ns,
                "/mavros/imu/data_raw",
                "sensor_msgs/msg/Imu",
                Imu(
                    header=hdr(ns, k),
                    orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.zeros(9),
                    angular_velocity=V3(x=w[0], y=w[1], z=w[2]),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=V3(x=a[0], y=a[1], z=a[2]),
                    linear_acceleration_covariance=np.zeros(9),
                ),
            )
        )
    for k in range(int(duration * 10)):
        ns = t0 + 1_000_000 + k * 100_000_000
        for j, (a, xyz) in enumerate(anchors.items()):
            msgs.append(
                (
                    ns + j,
                    f"/dwm1001/anchor/{a}/position",
                    "geometry_msgs/msg/Pose",
                    Pose(position=P(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
                )
            )
        for j, a in enumerate(range_anchors):
            tr = ns + 100_000 + j * 1_000_000
            xyz = np.asarray(anchors.get(a, (9.0, 9.0, 2.0)))
            r = float(np.linalg.norm(_traj(np.array([(tr - t0) * 1e-9]))[0] - xyz))
            msgs.append((tr, f"/dwm1001/tag/drone/to/anchor/{a}/distance", "std_msgs/msg/Float64", F64(data=r)))
    for k in range(int(duration * 50)):
        ns = t0 + k * 20_000_000
        p = _traj(np.array([k * 0.02]))[0]
        msgs.append(
            (
                ns,
                "/vrpn_client_node/drone/pose",
                "geometry_msgs/msg/PoseStamped",
                PoseStamped(
                    header=hdr(ns, k),
                    pose=Pose(position=P(x=p[0], y=p[1], z=p[2]), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
                ),
            )
        )
    msgs.sort(key=lambda m: m[0])
    with Writer(path) as w:
        conns = {}
        for ns, topic, typ, m in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], ns, ts.serialize_ros1(m, typ))


@pytest.fixture(scope="module")
def bag_bytes(tmp_path_factory) -> bytes:
    p = tmp_path_factory.mktemp("bag") / "uav.bag"
    write_bag(p, duration=1.0)
    return p.read_bytes()


def test_cli_convert_tiers_corrupt_truncated_and_unknown_anchor(tmp_path, capsys, bag_bytes):
    good = tmp_path / "good.bag"
    good.write_bytes(bag_bytes)
    assert "4 anchors" in cli_ok(capsys, ["convert", "tiers", str(good), str(tmp_path / "o1")])
    half = tmp_path / "half.bag"
    half.write_bytes(bag_bytes[: len(bag_bytes) // 2])
    cli_error(capsys, ["convert", "tiers", str(half), str(tmp_path / "o2")], "half.bag", "truncated")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(np.random.default_rng(1).bytes(4096))
    cli_error(capsys, ["convert", "tiers", str(junk), str(tmp_path / "o3")], "junk.bag", "not a readable ROS bag")
    unk = tmp_path / "unknown.bag"
    write_bag(unk, range_anchors=["AN0", "AN1", "AN2", "AN3", "AN9"], duration=0.5)
    cli_error(capsys, ["convert", "tiers", str(unk), str(tmp_path / "o4")], "AN9", "have no position")
    few = tmp_path / "few.bag"
    write_bag(few, anchors={"AN0": ANCHORS["0"], "AN1": ANCHORS["1"]}, duration=0.5)
    cli_error(capsys, ["convert", "tiers", str(few), str(tmp_path / "o5")], "at least 3")


# ---------------------------------------------------------------------------------------------
# 4. fuzzing: truncation and byte flips of small valid files


def _mangle(data: bytes, cut: float, flips: list[tuple[float, int]]) -> bytes:
    b = bytearray(data[: max(0, int(len(data) * cut))])
    for pos, val in flips:
        if b:
            b[int(pos * (len(b) - 1))] = val
    return bytes(b)


_mangles = dict(
    cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=6)
)


def _valid(ds: Dataset) -> None:
    assert ds.anchors.shape[0] >= 3 and np.isfinite(ds.anchors).all()
    assert ds.imu_t.size >= 2 and np.all(np.diff(ds.imu_t) > 0)
    assert np.isfinite(ds.accel).all() and np.isfinite(ds.gyro).all()
    assert np.all(np.diff(ds.range_t) >= 0) and ((ds.range_m >= 0) & (ds.range_m <= 1000)).all()
    assert (ds.range_anchor >= 0).all() and (ds.range_anchor < ds.n_anchors).all()


@pytest.fixture(scope="module")
def imu_bytes(tmp_path_factory) -> bytes:
    p = tmp_path_factory.mktemp("imu") / "imu.csv"
    _imu_csv(p, n=60)
    return p.read_bytes()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(**_mangles)
def test_fuzz_read_imu_csv(imu_bytes, cut, flips):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "imu.csv"
        p.write_bytes(_mangle(imu_bytes, cut, flips))
        try:
            d = read_imu_csv(p)
        except InputError:
            return
        assert d.t.size >= 1 and np.all(np.diff(d.t) > 0) and np.isfinite(d.accel).all()


_CANON = ("imu.csv", "ranges.csv", "anchors.csv", "truth.csv", "meta.json")


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(_CANON), **_mangles)
def test_fuzz_canonical_truncation_and_flips(which, cut, flips):
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "ds"
        write_dataset(good_dataset(n_imu=40), d)
        p = d / which
        p.write_bytes(_mangle(p.read_bytes(), cut, flips))
        try:
            ds = read_dataset(d)
        except InputError:
            return
        _valid(ds)


_MILUV_FILES = ("imu_px4.csv", "mocap.csv", "uwb_range.csv", "height.csv")


@pytest.fixture(scope="module")
def miluv_tree(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("miluv_src")
    write_miluv(root, n_imu=120)
    return root


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(which=st.sampled_from(_MILUV_FILES), **_mangles)
def test_fuzz_convert_miluv(miluv_tree, which, cut, flips):
    from jaxnav.io.convert_miluv import convert_miluv

    src = miluv_tree / "data" / "exp1" / "ifo001" / which
    orig = src.read_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        try:
            src.write_bytes(_mangle(orig, cut, flips))
            try:
                ds = convert_miluv(miluv_tree, Path(tmp) / "out")
            except InputError:
                return
            _valid(ds)
        finally:
            src.write_bytes(orig)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(**_mangles)
def test_fuzz_convert_aer1513(mat_bytes, cut, flips):
    from jaxnav.io.convert_aer1513 import convert_aer1513

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "f.mat"
        p.write_bytes(_mangle(mat_bytes, max(cut, 0.5) if flips else cut, flips))
        try:
            ds = convert_aer1513(p, Path(tmp) / "out")
        except InputError:
            return
        _valid(ds)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(**_mangles)
def test_fuzz_convert_tiers(bag_bytes, cut, flips):
    from jaxnav.io.convert_tiers import convert_tiers

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "f.bag"
        p.write_bytes(_mangle(bag_bytes, max(cut, 0.5) if flips else cut, flips))
        try:
            ds = convert_tiers(p, Path(tmp) / "out")
        except InputError:
            return
        _valid(ds)


# ---------------------------------------------------------------------------------------------
# 5. the health check and its policies


def _linear_model(n: int = 4, q_bad_dt: float = np.inf):
    """x' = x (random walk); range column j measures e_jᵀ x.  ``process_cov`` is indefinite for a
    step longer than ``q_bad_dt``: without ranges P loses positive definiteness there while its
    diagonal stays positive (what only the full check sees)."""
    from test_filter_engine import linear_range_term

    from jaxnav.models.base import Model

    eye = jnp.eye(n)

    def process_cov(params, dt):
        good = 0.01 * jnp.eye(n)
        bad = 0.01 * jnp.eye(n) + 5.0 * (jnp.ones((n, n)) - jnp.eye(n))
        return jnp.where(dt > q_bad_dt, bad, good)

    return Model(
        name="linear",
        dim=n,
        noise_dim=n,
        blocks=(("x", 0, n),),
        noise_blocks=(("w", 0, n),),
        transition=lambda x, u, dt, p: x,
        transition_noise=lambda x, u, w, dt, p: x + w,
        jacobians=lambda x, u, dt, p: (eye.astype(x.dtype), eye.astype(x.dtype)),
        process_cov=process_cov,
        inject=lambda x, P: (x, P),
        inject_jac=lambda x: jnp.eye(n, dtype=x.dtype),
        init=None,
        position=lambda x: x[:3],
        velocity=lambda x: jnp.zeros(3, x.dtype),
        attitude=lambda x: jnp.array([1.0, 0.0, 0.0, 0.0], x.dtype),
        nav_jac=lambda x: (jnp.eye(n, dtype=x.dtype)[:3], jnp.zeros((3, n), x.dtype), jnp.zeros((4, n), x.dtype)),
        terms=(linear_range_term(n),),
    )


def _linear_flight(T: int = 60, bad_step: int | None = None) -> Flight:
    t = np.arange(T) * 0.1
    if bad_step is not None:
        t[bad_step + 1 :] += 1.0  # one long step bad_step → bad_step + 1
    z = jnp.zeros((T, 3))
    return Flight(
        t=jnp.asarray(t),
        accel=jnp.zeros((T, 3)),
        gyro=jnp.zeros((T, 3)),
        ranges=z,
        range_mask=jnp.zeros((T, 3), bool),
        anchors=jnp.eye(3),
    )


def test_health_check_covariance_locates_non_psd_and_repair_restores_it():
    from jaxnav.models.base import default_params

    model = _linear_model(q_bad_dt=0.5)
    params = default_params(sigma_r=0.1)
    fl = _linear_flight(bad_step=30)
    x0, P0 = jnp.zeros(4), jnp.eye(4)
    est = kf.run(model, params, fl, x0, P0)
    cheap = health.check(est, fl, model, name="linear")
    assert cheap["healthy"] and cheap["checks"]["psd"] is None  # a positive diagonal hides it
    full = health.check_covariance(model, params, fl, x0, P0, chunk=16)  # re-run across chunk borders
    assert int(np.argmax(full["psd"])) == 31 and full["psd"].sum() >= 1 and not full["symmetry"].any()
    assert full["min_eig_rel"][31] < 0 < full["min_eig_rel"][30]
    with_P = kf.run(model, params, fl, x0, P0, full_cov=True)
    rep = health.check(with_P, fl, model, name="linear")
    assert rep["first_bad"] == 31 and rep["checks"]["psd"] == 31 and "positive semi-definite" in rep["problem"]
    assert rep["time_s"] == pytest.approx(4.1)
    with pytest.raises(FilterHealthError) as exc:
        health.run_checked(model, params, fl, x0, P0, policy="raise", full_check=True, name="linear")
    msg = str(exc.value)
    assert "\n" not in msg and "linear: filter unhealthy at step 31 (t = 4.1 s)" in msg
    est2, rep2 = health.run_checked(
        model, params, fl, x0, P0, policy="repair", full_check=True, name="linear", chunk=16
    )
    assert rep2["healthy"] and rep2["healthy_after_repair"] and rep2["first_bad"] == 31
    assert rep2["repairs"][0]["step"] == 31 and np.isfinite(np.asarray(est2.x)).all()
    est3, rep3 = health.run_checked(model, params, fl, x0, P0, policy="repair", full_cov=True, name="linear")
    assert [r["step"] for r in rep3["repairs"]] == [31, 31]  # propagated P0 is still indefinite: held instead
    sym, psd = health.covariance_flags(np.asarray(est3.P))
    assert est3.P.shape == (60, 4, 4) and not sym.any() and not psd.any()


def test_health_policies_on_a_nan_imu_sample():
    from jaxnav.models import MODELS
    from jaxnav.models.base import default_params
    from jaxnav.sim import SimConfig, simulate

    flight, truth = simulate(jax.random.PRNGKey(1), SimConfig(duration=12.0))
    params = default_params()
    m = MODELS["eskf"]
    x0, P0 = m.init(params, truth.pos[0], truth.vel[0], truth.quat[0])
    bad = flight._replace(accel=flight.accel.at[500].set(jnp.nan), ranges=flight.ranges.at[800, 1].set(jnp.nan))
    est, rep = health.run_checked(m, params, bad, x0, P0, policy="report", name="eskf")
    assert not rep["healthy"] and rep["first_bad"] == 501 and rep["time_s"] == pytest.approx(5.01)
    assert "non-finite" in rep["problem"] and rep["n_bad_steps"] == 1200 - 501
    assert not np.isfinite(np.asarray(est.position)).all()  # the report policy keeps the run as it is
    est, rep = health.run_checked(m, params, bad, x0, P0, policy="repair", name="eskf")
    assert rep["healthy_after_repair"] and [r["step"] for r in rep["repairs"]] == [501, 800, 800]
    assert "unusable" in rep["repairs"][0]["restart"] and "left out" in rep["repairs"][2]["restart"]
    pos = np.asarray(est.position)
    assert np.isfinite(pos).all() and bool(np.asarray(est.healthy).all())
    err = np.linalg.norm(pos - np.asarray(truth.pos), axis=1)
    assert err[900:].mean() < 0.3  # re-converged after the resets
    with pytest.raises(InputError, match="health policy"):
        health.run_checked(m, params, bad, x0, P0, policy="ignore")


def test_run_methods_health_policies():
    from jaxnav.pipeline import run_methods
    from jaxnav.sim import SimConfig, simulate

    flight, _ = simulate(jax.random.PRNGKey(2), SimConfig(duration=12.0))
    ok, _ = run_methods(flight, ("uwb_only", "eskf", "eskf_smoothed"))
    assert all(r.health["healthy"] for r in ok.values())
    assert ok["eskf_smoothed"].health["checks"]["psd"] == -1  # the full check ran (the smoother keeps P)
    bad = flight._replace(accel=flight.accel.at[600].set(jnp.inf))
    res, _ = run_methods(bad, ("eskf", "eskf_smoothed"))
    for name in ("eskf", "eskf_smoothed"):
        h = res[name].health
        assert not h["healthy"] and h["first_bad"] == 601 and res[name].first_bad == 601, h
    with pytest.raises(FilterHealthError, match=r"eskf: filter unhealthy at step 601 \(t = 6.01 s\)"):
        run_methods(bad, ("eskf",), health="raise")
    rep, _ = run_methods(bad, ("eskf", "eskf_smoothed"), health="repair")
    for name in ("eskf", "eskf_smoothed"):
        r = rep[name]
        assert np.isfinite(r.position).all() and r.first_bad == -1 and r.health["repairs"], name
    with pytest.raises(InputError, match="health"):
        run_methods(flight, ("eskf",), health="nope")


# ---------------------------------------------------------------------------------------------
# 6. no silent NaN: small random valid datasets through the reader and every filter

_T, _RATE = 150, 100.0
_PIPE_METHODS = ("uwb_only", "basic", "two_level", "eskf")


@st.composite
def small_datasets(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    spread = draw(st.sampled_from([0.05, 1.0, 10.0, 200.0]))  # anchors: tight cluster .. far apart
    A = rng.normal(0.0, spread, (4, 3)) + draw(st.floats(-500, 500))
    t = np.arange(_T) / _RATE + np.sort(rng.uniform(0, 0.5 / _RATE, _T)) * draw(st.booleans())
    acc_sd, gyr_sd = draw(st.sampled_from([0.0, 0.5, 20.0])), draw(st.sampled_from([0.0, 0.1, 3.0]))
    accel = rng.normal([0.0, 0.0, draw(st.sampled_from([9.81, 6.0, 25.0]))], acc_sd + 1e-9, (_T, 3))
    gyro = rng.normal(0.0, gyr_sd + 1e-9, (_T, 3))
    n_r = draw(st.integers(8, 120))
    rt = np.sort(rng.uniform(t[0], t[-1], n_r))
    ra = rng.integers(0, 4, n_r)
    p = rng.normal(0.0, 2.0, 3)
    rr = np.linalg.norm(p - A[ra], axis=1) + rng.normal(0, draw(st.sampled_from([0.01, 0.3, 5.0])), n_r)
    rr = np.where(rng.random(n_r) < draw(st.sampled_from([0.0, 0.2])), rng.uniform(0, 1000, n_r), rr)
    rr = np.clip(rr, 0.0, 999.0)
    return t, accel, gyro, A, rt, ra, rr


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_datasets())
@pytest.mark.slow
def test_no_silent_nan_from_any_accepted_dataset(data):
    from jaxnav.pipeline import run_methods

    t, accel, gyro, A, rt, ra, rr = data
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "ds"
        try:
            ds = make_dataset(["a", "b", "c", "d"], A, t, accel, gyro, rt, np.asarray(list("abcd"))[ra], rr)
        except InputError:
            return
        write_dataset(ds, d)
        try:
            ds = read_dataset(d)
        except InputError:
            return
        assert ds.imu_t.size == _T  # the generator makes clean IMU rows: one compiled shape
        flight = to_flight(ds)
        try:
            res, _ = run_methods(flight, _PIPE_METHODS)
        except JaxnavError:
            return  # e.g. no 4-anchor window to start from: a clear error, not a NaN
    for name, r in res.items():
        finite = np.isfinite(r.position[r.valid]).all()
        assert finite or not r.health["healthy"], (name, r.health)
        if not finite:
            assert r.health["problem"] and r.health["first_bad"] >= 0


# ---------------------------------------------------------------------------------------------
# 7. numerics: a 1 h, 100 Hz flight in float32 versus float64


@pytest.mark.slow
def test_one_hour_float32_flight_stays_sound():
    from jaxnav.flight import with_dtype
    from jaxnav.models import MODELS
    from jaxnav.models.base import default_params
    from jaxnav.sim import SimConfig, simulate

    flight, truth = simulate(jax.random.PRNGKey(0), SimConfig(duration=3600.0))
    assert flight.t.shape == (360_000,)
    truth_pos = np.asarray(truth.pos)
    params = default_params()
    f32 = with_dtype(flight, jnp.float32)
    p32 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params)
    for name in ("eskf", "two_level"):
        m = MODELS[name]
        x0, P0 = m.init(params, truth.pos[0], truth.vel[0], truth.quat[0])
        e64 = kf.run(m, params, flight, x0, P0)
        e32 = kf.run(m, p32, f32, x0.astype(jnp.float32), P0.astype(jnp.float32))
        assert e32.x.dtype == jnp.float32
        rmse64 = float(np.sqrt(np.mean(np.sum((np.asarray(e64.position) - truth_pos) ** 2, axis=1))))
        err32 = np.linalg.norm(np.asarray(e32.position, float) - truth_pos, axis=1)
        assert np.isfinite(err32).all(), name
        rmse32 = float(np.sqrt(np.mean(err32**2)))
        assert rmse32 < 2.0 * rmse64, (name, rmse32, rmse64)
        last = slice(-60_000, None)  # the last 10 minutes: no slow drift in float32
        assert np.sqrt(np.mean(err32[last] ** 2)) < 2.0 * np.sqrt(
            np.mean(np.sum((np.asarray(e64.position)[last] - truth_pos[last]) ** 2, axis=1))
        )
        q = np.asarray(jax.vmap(m.attitude)(e32.x), float)
        assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < 1e-6, name
        rep = health.check(e32, f32, m, name=name)
        assert rep["healthy"] and rep["min_variance"] >= 0.0, rep


# ---------------------------------------------------------------------------------------------
# bucket lengths: flights padded so that similar lengths share one compiled program


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 10**7))
def test_bucket_length_holds_the_flight_within_a_quarter(T):
    from jaxnav.flight import MIN_BUCKET

    L = health.bucket_length(T)
    assert T <= L <= max(1.25 * T, MIN_BUCKET)  # short runs share the one shortest length
    base = 1 << (L.bit_length() - 1)
    assert L * 4 % base == 0 and L * 4 // base in (4, 5, 6, 7)  # 2^k · {1, 1.25, 1.5, 1.75}
    assert health.bucket_length(L) == L


def test_padded_run_equals_the_flight_filtered_and_smoothed():
    """The padded steps carry no reading: the filter (causal) and the smoother (zero gain where a
    prediction meets no reading) give the real steps the estimates of the unpadded run."""
    from jaxnav.models import MODELS
    from jaxnav.models.base import default_params
    from jaxnav.sim import SimConfig, simulate

    flight, truth = simulate(jax.random.PRNGKey(3), SimConfig(duration=9.0))
    T = int(flight.t.shape[0])
    padded = health.pad_to_bucket(flight)
    assert padded.t.shape[0] == health.bucket_length(T) > T
    model, params = MODELS["eskf"], default_params(sigma_r=0.1)
    x0, P0 = model.init(params, truth.pos[0], truth.vel[0], truth.quat[0])
    for smoothed in (False, True):
        a = health.run_filter(model, params, flight, x0, P0, smoothed=smoothed)
        b = health.head(health.run_filter(model, params, padded, x0, P0, smoothed=smoothed), T)
        np.testing.assert_allclose(b[1], a[1], rtol=0, atol=1e-9)  # positions
        np.testing.assert_allclose(b[0].x, a[0].x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b[4], a[4], rtol=0, atol=1e-12)  # attitudes
