"""A corpus of broken recordings, each one realistic way a user's folder can be wrong, through
``jaxnav run DIR``: the contract of the input path.

Every case starts from one small valid simulated recording (20 s, 100 Hz IMU, 4 anchors at 10 Hz,
written once per module in the canonical layout) and breaks it one way.  The command must then
either

* exit 2 with exactly one line on stderr that names the broken file (and the field and the fix), or
* exit 0 with the repair reported: one ``repair: ...`` line on stderr in text mode and the same
  entry in the ``"repairs"`` list of ``--json``, and finite metrics and trajectories (``--out``
  TUM files) for every method,

and never let a Python exception escape.  A case that is not broken at all for the reader (a BOM,
Windows line endings, reordered columns) must run like the clean recording, with no extra repair.

Most cases fail in the reader before any filter runs; those that run use ``uwb_only`` unless the
break is in the IMU path, which only the INS (``eskf``) reads.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import numpy as np
import pytest

from jaxnav.cli import main
from jaxnav.io.dataset import make_dataset, write_dataset
from jaxnav.sim import SimConfig, simulate

DURATION = 20.0  # s


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory) -> Path:
    """The valid recording: the simulated flight in the canonical layout (truth with attitude)."""
    flight, truth = simulate(jax.random.PRNGKey(0), SimConfig(duration=DURATION))
    t = np.asarray(flight.t, float)
    k, j = np.nonzero(np.asarray(flight.range_mask))
    ds = make_dataset(
        list(range(flight.anchors.shape[0])),
        np.asarray(flight.anchors, float),
        t,
        np.asarray(flight.accel, float),
        np.asarray(flight.gyro, float),
        t[k],
        j,
        np.asarray(flight.ranges, float)[k, j],
        truth_t=t,
        truth_pos=np.asarray(truth.pos, float),
        truth_quat=np.asarray(truth.quat, float),
        meta={"name": "corpus", "source": "simulated"},
        report=[],
    )
    return write_dataset(ds, tmp_path_factory.mktemp("corpus") / "clean")


# ----------------------------------------------------------------------------------------------
# editing helpers: a recording's CSV as header + rows of text cells


def _read(path: Path) -> tuple[list[str], list[list[str]]]:
    lines = path.read_text().splitlines()
    return lines[0].split(","), [ln.split(",") for ln in lines[1:]]


def _write(path: Path, header: list[str], rows: list[list[str]], sep: str = ",", eol: str = "\n") -> None:
    path.write_text(eol.join(sep.join(r) for r in [header, *rows]) + eol)


def _map(path: Path, column: str, fn: Callable[[float], float]) -> None:
    """Apply ``fn`` to every value of a numeric column."""
    header, rows = _read(path)
    j = header.index(column)
    for r in rows:
        r[j] = repr(float(fn(float(r[j]))))
    _write(path, header, rows)


def _map_time(d: Path, fn: Callable[[float], float]) -> None:
    """The same change of time base in every file with a time column."""
    for name in ("imu.csv", "ranges.csv", "truth.csv", "height.csv"):
        if (d / name).is_file():
            _map(d / name, "t", fn)


def _scale_cols(path: Path, columns: str, f: float) -> None:
    for c in columns.split(","):
        _map(path, c, lambda v: v * f)


def _edit_rows(path: Path, fn: Callable[[list[str], list[list[str]]], list[list[str]]]) -> None:
    header, rows = _read(path)
    _write(path, header, fn(header, rows))


def _set_cells(path: Path, row_ids, column: str, value: str) -> None:
    def fn(header, rows):
        for i in row_ids:
            rows[i][header.index(column)] = value
        return rows

    _edit_rows(path, fn)


def _meta(d: Path, **kv) -> None:
    meta = json.loads((d / "meta.json").read_text())
    meta.update(kv)
    (d / "meta.json").write_text(json.dumps(meta))


def _height_from_truth(d: Path, sign: float = 1.0) -> None:
    """A downward range sensor at 10 Hz: the truth height (z) every 10th truth row."""
    header, rows = _read(d / "truth.csv")
    z = header.index("z")
    (d / "height.csv").write_text("t,height\n" + "".join(f"{r[0]},{sign * float(r[z])!r}\n" for r in rows[::10]))


def _drop_anchor(d: Path, anchor: str, from_ranges: bool = True, from_anchors: bool = True) -> None:
    if from_anchors:
        _edit_rows(d / "anchors.csv", lambda h, rows: [r for r in rows if r[0] != anchor])
    if from_ranges:
        _edit_rows(d / "ranges.csv", lambda h, rows: [r for r in rows if r[1] != anchor])


def _replace_text(path: Path, old: str, new: str) -> None:
    path.write_text(path.read_text().replace(old, new))


# ----------------------------------------------------------------------------------------------
# the corpus


class Case(NamedTuple):
    break_it: Callable[[Path], None]
    #: "error": exit 2 naming ``file``; "repair": exit 0 with a repair containing ``expect``;
    #: "clean": exit 0 with the clean recording's repairs only
    outcome: str
    file: str = ""
    expect: tuple[str, ...] = ()  # words the error line or one repair line must contain
    methods: str = "uwb_only"
    kind: str | None = "sim"  # --kind; None: the kind meta.json declares


def _header(d, new):
    _replace_text(d / "imu.csv", "t,ax,ay,az,gx,gy,gz\n", new)


def _delimiter(d, sep):
    header, rows = _read(d / "imu.csv")
    _write(d / "imu.csv", header, rows, sep=sep)


def _decimal_comma(d):
    header, rows = _read(d / "imu.csv")
    _write(d / "imu.csv", header, [[c.replace(".", ",") for c in r] for r in rows], sep=";")


def _joined(d):
    """Two logs concatenated with ``cat``: the second one's header sits among the rows."""
    lines = (d / "imu.csv").read_text().splitlines(keepends=True)
    (d / "imu.csv").write_text("".join(lines[:1001] + lines[:1] + lines[1001:]))


def _truncate_last(d):
    text = (d / "imu.csv").read_text().rstrip("\n")
    (d / "imu.csv").write_text(text[: text.rfind(",", 0, len(text) - 30)])


def _reorder(d):
    header, rows = _read(d / "imu.csv")
    order = [0, 4, 5, 6, 1, 2, 3]
    _write(d / "imu.csv", [header[i] for i in order], [[r[i] for i in order] for r in rows])


def _extra_column(d):
    header, rows = _read(d / "imu.csv")
    _write(d / "imu.csv", [*header, "temp"], [[*r, "25.0"] for r in rows])


def _crlf(d):
    for name in ("imu.csv", "ranges.csv", "anchors.csv"):
        header, rows = _read(d / name)
        _write(d / name, header, rows, eol="\r\n")


def _bom(d):
    for name in ("imu.csv", "ranges.csv", "anchors.csv"):
        (d / name).write_bytes(b"\xef\xbb\xbf" + (d / name).read_bytes())


def _duplicate_rows(d):
    _edit_rows(d / "ranges.csv", lambda h, rows: rows[:50] + rows[40:50] + rows[50:])


def _backwards_once(d):
    def fn(h, rows):
        rows[500], rows[501] = rows[501], rows[500]
        return rows

    _edit_rows(d / "imu.csv", fn)


def _imu_gap(d):
    _edit_rows(d / "imu.csv", lambda h, rows: [r for r in rows if not 8.0 <= float(r[0]) < 13.0])


def _string_ids(d):
    _edit_rows(d / "anchors.csv", lambda h, rows: [[f"AN{r[0]}", *r[1:]] for r in rows])
    _edit_rows(d / "ranges.csv", lambda h, rows: [[r[0], f"AN{r[1]}", *r[2:]] for r in rows])


def _identical_anchors(d):
    _edit_rows(d / "anchors.csv", lambda h, rows: [*rows[:3], [rows[3][0], *rows[2][1:]]])


def _collinear(d):
    _edit_rows(d / "anchors.csv", lambda h, rows: [[r[0], repr(2.0 * i), "0.0", "1.5"] for i, r in enumerate(rows)])


def _shift_ranges(d, dt):
    _map(d / "ranges.csv", "t", lambda v: v + dt)


def _unreadable_dir(d):
    (d / "imu.csv").unlink()
    (d / "imu.csv").mkdir()


def _dangling(d):
    (d / "ranges.csv").unlink()
    (d / "ranges.csv").symlink_to(d / "no-such-file.csv")


def _quat_partial(d):
    header, rows = _read(d / "truth.csv")
    _write(d / "truth.csv", header[:5], [r[:5] for r in rows])


def _quat_drop(d):
    header, rows = _read(d / "truth.csv")
    _write(d / "truth.csv", header[:4], [r[:4] for r in rows])


CASES = {
    # ---- the header
    "imu_header_missing": Case(lambda d: _header(d, ""), "error", "imu.csv", ("missing column", "header")),
    "imu_header_renamed": Case(
        lambda d: _header(d, "time,ax,ay,az,gx,gy,gz\n"), "error", "imu.csv", ("missing column", "t")
    ),
    "imu_header_upper_case": Case(
        lambda d: _header(d, "T,AX,AY,AZ,GX,GY,GZ\n"), "error", "imu.csv", ("missing column", "lower case")
    ),
    "imu_two_files_joined": Case(_joined, "error", "imu.csv", ("line 1002", "header line repeats")),
    "imu_extra_column": Case(_extra_column, "repair", "imu.csv", ("ignored", "temp")),
    "imu_columns_reordered": Case(_reorder, "clean", methods="eskf"),
    "ranges_header_duplicated_column": Case(
        lambda d: _replace_text(d / "ranges.csv", "t,anchor,range\n", "t,anchor,range,range\n"),
        "error",
        "ranges.csv",
        ("twice",),
    ),
    # ---- the text format
    "imu_semicolon_delimiter": Case(lambda d: _delimiter(d, ";"), "error", "imu.csv", ("';'", "comma")),
    "imu_tab_delimiter": Case(lambda d: _delimiter(d, "\t"), "error", "imu.csv", ("tab", "comma")),
    "imu_decimal_comma": Case(_decimal_comma, "error", "imu.csv", ("';'", "decimal")),
    "imu_text_in_cell": Case(
        lambda d: _set_cells(d / "imu.csv", [99], "ay", "n/a"), "error", "imu.csv", ("line 101", "ay")
    ),
    "imu_empty_file": Case(lambda d: (d / "imu.csv").write_text(""), "error", "imu.csv", ("empty",)),
    "ranges_header_only": Case(
        lambda d: (d / "ranges.csv").write_text("t,anchor,range\n"), "error", "ranges.csv", ("no data rows",)
    ),
    "imu_truncated_last_line": Case(_truncate_last, "repair", "imu.csv", ("truncated", "line 2001")),
    "anchors_truncated_last_line": Case(
        lambda d: (d / "anchors.csv").write_text((d / "anchors.csv").read_text()[:-8]),
        "error",
        "anchors.csv",
        ("line 5", "field"),
    ),
    "bom": Case(_bom, "clean"),
    "windows_line_endings": Case(_crlf, "clean"),
    "imu_not_utf8": Case(
        lambda d: (d / "imu.csv").write_bytes((d / "imu.csv").read_bytes().replace(b"gz\n", b"gz \xb5\n", 1)),
        "error",
        "imu.csv",
        ("UTF-8",),
    ),
    "dir_is_a_file": Case(
        lambda d: (shutil.rmtree(d), d.write_text("t,ax\n")), "error", "", ("not a dataset directory",)
    ),
    "imu_is_a_directory": Case(_unreadable_dir, "error", "imu.csv", ("directory",)),
    "ranges_dangling_symlink": Case(_dangling, "error", "ranges.csv", ("not found",)),
    # ---- values and rows
    "imu_nan_inf_rows": Case(
        lambda d: (_set_cells(d / "imu.csv", [10, 20], "gx", "nan"), _set_cells(d / "imu.csv", [30], "az", "inf")),
        "repair",
        "imu.csv",
        ("dropped 3", "NaN/inf"),
        "eskf",
    ),
    "ranges_duplicated_rows": Case(_duplicate_rows, "repair", "ranges.csv", ("dropped 10 exact duplicate",)),
    "imu_time_backwards_once": Case(_backwards_once, "repair", "imu.csv", ("sorted", "1 backward"), "eskf"),
    "imu_corrupt_spike_rows": Case(
        lambda d: _set_cells(d / "imu.csv", [700, 900], "az", "65504.0"),
        "repair",
        "imu.csv",
        ("dropped 2", "corrupt"),
        "eskf",
    ),
    "imu_gravity_removed": Case(
        lambda d: _map(d / "imu.csv", "az", lambda a: a - 9.80665), "repair", "imu.csv", ("no gravity",), "eskf"
    ),
    "imu_conflicting_duplicate_stamp": Case(
        lambda d: _set_cells(d / "imu.csv", [300], "t", "2.99"), "error", "imu.csv", ("line 302", "different values")
    ),
    "imu_clock_reset": Case(
        lambda d: _map(d / "imu.csv", "t", lambda t: t - 10.0 if t >= 10.0 else t), "error", "imu.csv", ("clock",)
    ),
    "imu_5s_gap": Case(_imu_gap, "repair", "imu.csv", ("gap",), "eskf"),
    "imu_10hz": Case(lambda d: _edit_rows(d / "imu.csv", lambda h, rows: rows[::10]), "clean", methods="eskf"),
    # ---- time base
    "time_in_ms": Case(lambda d: _map_time(d, lambda t: t * 1e3), "error", "imu.csv", ("milliseconds",)),
    "time_in_us": Case(lambda d: _map_time(d, lambda t: t * 1e6), "error", "imu.csv", ("microseconds",)),
    "time_in_ns": Case(lambda d: _map_time(d, lambda t: t * 1e9), "error", "imu.csv", ("nanoseconds",)),
    "ranges_time_in_ms": Case(
        lambda d: _map(d / "ranges.csv", "t", lambda t: t * 1e3), "error", "ranges.csv", ("milliseconds",)
    ),
    "time_absolute_epoch": Case(
        lambda d: _map_time(d, lambda t: t + 1.7e9), "repair", "imu.csv", ("1700000000", "absolute")
    ),
    "imu_only_first_10ms": Case(
        lambda d: _edit_rows(d / "imu.csv", lambda h, rows: rows[:2]), "error", "ranges.csv", ("IMU span [0, 0.01]",)
    ),
    "ranges_outside_imu_span": Case(lambda d: _shift_ranges(d, 100.0), "error", "ranges.csv", ("overlap",)),
    "ranges_partly_after_imu_end": Case(lambda d: _shift_ranges(d, 5.0), "repair", "", ("outside the IMU span",)),
    # ---- IMU units
    "imu_accel_in_g": Case(
        lambda d: _scale_cols(d / "imu.csv", "ax,ay,az", 1 / 9.80665), "error", "imu.csv", ("units of g",)
    ),
    "imu_accel_in_g_declared": Case(
        lambda d: (_scale_cols(d / "imu.csv", "ax,ay,az", 1 / 9.80665), _meta(d, units={"accel": "g"})),
        "repair",
        "imu.csv",
        ("converted accel from g",),
        "eskf",
    ),
    "imu_accel_in_mg": Case(
        lambda d: _scale_cols(d / "imu.csv", "ax,ay,az", 1000 / 9.80665), "error", "imu.csv", ("milli-g",)
    ),
    "imu_gyro_in_deg_s": Case(
        lambda d: _scale_cols(d / "imu.csv", "gx,gy,gz", 180 / math.pi), "error", "imu.csv", ("deg/s",), "eskf"
    ),
    "imu_gyro_in_deg_s_declared": Case(
        lambda d: (_scale_cols(d / "imu.csv", "gx,gy,gz", 180 / math.pi), _meta(d, units={"gyro": "deg/s"})),
        "repair",
        "imu.csv",
        ("converted gyro from deg/s",),
        "eskf",
    ),
    # ---- anchors
    "ranges_unknown_anchor": Case(
        lambda d: _drop_anchor(d, "3", from_ranges=False), "error", "ranges.csv", ("unknown anchor '3'",)
    ),
    "anchor_ids_as_strings": Case(_string_ids, "clean"),
    "anchor_ids_mismatched_strings": Case(
        lambda d: _edit_rows(d / "anchors.csv", lambda h, rows: [[f"AN{r[0]}", *r[1:]] for r in rows]),
        "error",
        "ranges.csv",
        ("unknown anchor", "AN0"),
    ),
    "anchors_two_identical": Case(_identical_anchors, "error", "anchors.csv", ("same position",)),
    "anchors_in_mm": Case(
        lambda d: _scale_cols(d / "anchors.csv", "x,y,z", 1e3), "error", "anchors.csv", ("millimetres",)
    ),
    "anchors_row_duplicated": Case(
        lambda d: _edit_rows(d / "anchors.csv", lambda h, rows: [*rows, rows[0]]),
        "error",
        "anchors.csv",
        ("more than once",),
    ),
    "anchors_collinear": Case(_collinear, "error", "anchors.csv", ("one line",)),
    "only_3_anchors": Case(lambda d: _drop_anchor(d, "3"), "error", "ranges.csv", ("4 distinct anchors",)),
    "anchor_without_ranges": Case(
        lambda d: _drop_anchor(d, "3", from_anchors=False), "error", "ranges.csv", ("4 distinct anchors",)
    ),
    # ---- range values
    "ranges_empty_anchor_cell": Case(
        lambda d: _set_cells(d / "ranges.csv", [7], "anchor", ""), "error", "ranges.csv", ("line 9", "empty anchor id")
    ),
    "ranges_tag_unknown": Case(
        lambda d: (
            _edit_rows(d / "ranges.csv", lambda h, rows: [[*r, "B"] for r in rows]),
            _replace_text(d / "ranges.csv", "t,anchor,range\n", "t,anchor,range,tag\n"),
            _meta(d, tags={"A": [0.0, 0.0, 0.0]}),
        ),
        "error",
        "ranges.csv",
        ("'B'",),
    ),
    "ranges_some_negative": Case(
        lambda d: _set_cells(d / "ranges.csv", range(0, 400, 20), "range", "-1.0"),
        "repair",
        "ranges.csv",
        ("dropped 20",),
    ),
    "ranges_some_zero": Case(
        lambda d: _set_cells(d / "ranges.csv", range(0, 400, 20), "range", "0.0"),
        "repair",
        "ranges.csv",
        ("dropped 20", "exactly 0 m"),
    ),
    "ranges_some_huge": Case(
        lambda d: _set_cells(d / "ranges.csv", range(0, 400, 40), "range", "1e9"),
        "repair",
        "ranges.csv",
        ("dropped 10",),
    ),
    "ranges_in_mm": Case(lambda d: _scale_cols(d / "ranges.csv", "range", 1e3), "error", "ranges.csv", ("metres",)),
    "ranges_in_cm": Case(
        lambda d: _scale_cols(d / "ranges.csv", "range", 1e2), "error", "ranges.csv", ("centimetres",)
    ),
    # ---- meta.json
    "meta_invalid_json": Case(
        lambda d: (d / "meta.json").write_text('{"name": "x",}'), "error", "meta.json", ("invalid JSON",)
    ),
    "meta_lever_arm_wrong_type": Case(lambda d: _meta(d, lever_arm="0.1,0,0"), "error", "meta.json", ("lever_arm",)),
    "meta_units_wrong_type": Case(lambda d: _meta(d, units="g"), "error", "meta.json", ("units",)),
    "meta_not_an_object": Case(lambda d: (d / "meta.json").write_text("[1, 2]"), "error", "meta.json", ("object",)),
    "meta_sensor_kind_unknown": Case(
        lambda d: _meta(d, sensor_kind="crazyflie2"), "error", "meta.json", ("sensor_kind", "crazyflie2"), kind=None
    ),
    "meta_sensor_kind_wrong_type": Case(
        lambda d: _meta(d, sensor_kind=["sim"]), "error", "meta.json", ("sensor_kind",), kind=None
    ),
    "meta_imu_wrong_type": Case(lambda d: _meta(d, imu="yes"), "error", "meta.json", ("imu",)),
    "meta_time_offsets_wrong_type": Case(lambda d: _meta(d, time_offsets=[1]), "error", "meta.json", ("time_offsets",)),
    # ---- truth and height
    "truth_nan_rows": Case(
        lambda d: _set_cells(d / "truth.csv", [5, 6, 7], "x", "nan"), "repair", "truth.csv", ("dropped 3",)
    ),
    "truth_non_unit_quaternion": Case(
        lambda d: _scale_cols(d / "truth.csv", "qw,qx,qy,qz", 1.01), "repair", "truth.csv", ("normalised 2000",)
    ),
    "truth_quaternion_incomplete": Case(_quat_partial, "error", "truth.csv", ("qw",)),
    "truth_without_quaternion": Case(_quat_drop, "clean"),
    "uwb_positions_header_renamed": Case(
        lambda d: (d / "uwb_positions.csv").write_text("time,x,y,z\n0.0,1.5,0.0,1.0\n"),
        "error",
        "uwb_positions.csv",
        ("t",),
    ),
    "height_in_mm": Case(
        lambda d: (_height_from_truth(d), _scale_cols(d / "height.csv", "height", 1e3)),
        "error",
        "height.csv",
        ("millimetres",),
    ),
    "height_negative": Case(lambda d: _height_from_truth(d, -1.0), "error", "height.csv", ("negative",)),
}


def _run(
    d: Path, methods: str, json_mode: bool, capsys, kind: str | None = "sim", out: Path | None = None
) -> tuple[int, str, str]:
    argv = ["run", str(d), "--methods", methods] + (["--kind", kind] if kind else [])
    argv += (["--json"] if json_mode else []) + (["--out", str(out)] if out is not None else [])
    try:
        code = main(argv)
    except BaseException as exc:  # what would reach the user as a traceback
        pytest.fail(f"jaxnav {' '.join(argv)} raised {type(exc).__name__}: {exc}")
    out, err = capsys.readouterr()
    return code, out, err


def _finite(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return all(_finite(v) for v in obj)
    return True


def _one_line(err: str) -> str:
    """The one line a terminal shows on stderr (a cleared progress bar leaves only carriage returns)."""
    lines = [ln.rsplit("\r", 1)[-1] for ln in err.split("\n")]
    lines = [ln for ln in lines if ln.strip()]
    assert len(lines) == 1, f"stderr has {len(lines)} lines: {err[-2000:]}"
    assert "Traceback" not in lines[0]
    return lines[0]


def _repair_lines(err: str) -> list[str]:
    return [ln[len("repair: ") :] for ln in err.splitlines() if ln.startswith("repair: ")]


@pytest.fixture(scope="module")
def clean_repairs(base_dir):
    """Per methods, the repairs a run of the unbroken recording reports (the placement note of its
    stamps): what a broken case reports beyond these is its own."""
    found: dict = {}

    def get(methods: str) -> list[str]:
        if methods not in found:
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
                assert main(["run", str(base_dir), "--methods", methods, "--kind", "sim", "--json"]) == 0
            found[methods] = json.loads(buf.getvalue())["repairs"]
        return found[methods]

    return get


@pytest.mark.parametrize("name", list(CASES))
def test_broken_recording(name, base_dir, clean_repairs, tmp_path, capsys):
    case = CASES[name]
    d = tmp_path / name
    shutil.copytree(base_dir, d)
    case.break_it(d)
    code, out, err = _run(d, case.methods, False, capsys, case.kind)
    if case.outcome == "error":
        assert code == 2, f"exit {code}, stderr: {err[-2000:]}"
        line = _one_line(err)
        assert str(d / case.file) in line, line
        for word in case.expect:
            assert word in line, f"{word!r} not in: {line}"
        code, out, err_json = _run(d, case.methods, True, capsys, case.kind)
        assert code == 2 and out == "" and _one_line(err_json) == line
        return
    assert code == 0, f"exit {code}, stderr: {err[-2000:]}"
    text_repairs = _repair_lines(err)
    code, out, err_json = _run(d, case.methods, True, capsys, case.kind, out=tmp_path / "out")
    assert code == 0, err_json
    obj = json.loads(out)
    assert text_repairs == obj["repairs"]
    methods = case.methods.split(",")
    assert sorted(obj["methods"]) == sorted(methods)
    for m, s in obj["methods"].items():
        assert s["healthy"] and s["n"] > 0, (m, s)
        assert _finite(s), (m, s)
        poses = np.loadtxt(tmp_path / "out" / f"{m}.tum", ndmin=2)  # t x y z qx qy qz qw per row
        assert poses.shape[0] > 0 and np.isfinite(poses).all(), m
    clean = clean_repairs(case.methods)
    new = [r for r in obj["repairs"] if r not in clean]
    if case.outcome == "clean":
        assert new == [], new
        return
    hits = [r for r in new if (not case.file or r.startswith(case.file)) and all(w in r for w in case.expect)]
    assert hits, f"no repair with {case.expect} among {new}"


@pytest.mark.parametrize(
    "text, words",
    [
        ("t;ax;ay;az;gx;gy;gz\n0;0;0;9.8;0;0;0\n", ("';'", "comma-separated")),
        ("T,AX,AY,AZ,GX,GY,GZ\n0,0,0,9.8,0,0,0\n", ("lower case",)),
    ],
    ids=["semicolon", "upper_case"],
)
def test_strict_imu_reader_names_the_header_problem(tmp_path, text, words):
    """The single-file tools (``jaxnav allan``, ``denoise``) read IMU CSVs with the same header hints."""
    from jaxnav.errors import InputError
    from jaxnav.io.imu_csv import read_imu_csv

    p = tmp_path / "imu.csv"
    p.write_text(text)
    with pytest.raises(InputError, match="missing column") as exc:
        read_imu_csv(p)
    assert str(p) in str(exc.value) and all(w in str(exc.value) for w in words)
    with pytest.raises(InputError, match="is a directory"):
        read_imu_csv(tmp_path)
