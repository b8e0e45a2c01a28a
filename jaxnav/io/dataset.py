"""The canonical on-disk dataset layout, its reader (the validation boundary) and writer.

A dataset is a directory holding plain CSV files (see ``docs/datasets.md`` for the full spec):

``imu.csv``            ``t,ax,ay,az,gx,gy,gz``  s, specific force m/s², angular rate rad/s (body frame)
``ranges.csv``         ``t,anchor,range[,tag]`` s, anchor id (string), m; one row per range
``anchors.csv``        ``anchor,x,y,z``         anchor id, m (navigation frame, z up)
``truth.csv``          ``t,x,y,z[,qw,qx,qy,qz]`` optional: s, m, unit quaternion body → navigation
``height.csv``         ``t,height``             optional: s, m above the floor
``uwb_positions.csv``  ``t,x,y,z``              optional: positions computed by a UWB system, m
``meta.json``          optional: name, source, lever_arm, tags, notes, time_offsets, imu, report

:func:`read_dataset` is the one place where input is validated.  Every user-caused problem raises
:class:`jaxnav.errors.InputError` naming the file, the line/column and the fix; every repair it makes
(dropping NaN rows, sorting, de-duplicating, normalising quaternions, dropping implausible ranges)
is appended to :attr:`Dataset.report` — never silent.  The converters (``convert_*``) build their
datasets with :func:`make_dataset`, which runs exactly the same checks on in-memory arrays.

Repair policy (the same for files and arrays)
---------------------------------------------
* Rows with NaN/inf in any used column of a time series (IMU, ranges, truth, height, UWB
  positions) are dropped and counted.  Non-finite anchor coordinates are an error.
* Rows are sorted by time (stable); the number of backward time steps is reported.
* A repeated time stamp (for ranges: the same time, anchor and tag) whose values are identical is a
  re-sent packet: dropped and counted.  A repeated stamp with *different* values is ambiguous and
  raises, naming both lines.
* Ranges ``< 0``, ``== 0`` (the "no measurement" value of many logs) or ``> MAX_RANGE_M``
  (1000 m) are dropped and counted; if more than half of the rows are implausible the file is rejected
  (wrong units or wrong column).  Ranges of one tag to two anchors within ``PAIR_DT_S`` that differ
  by more than the anchors' distance (median excess over ``RANGE_PAIR_EXCESS_M``) are not metres
  in the anchors' frame (centimetres, or mismatched anchor ids): an error; so are pairs that sum to
  less than the anchors' distance (anchor coordinates in millimetres).
* A cut-off last line of a CSV (fewer fields than the header: the logger stopped mid-line) is
  dropped and reported; a short row elsewhere is an error.  Columns the reader does not use are
  named in the report.  A file whose header is one field holding ``;``, tab, ``|`` or spaces is not
  comma-separated: an error saying so.
* Truth quaternions with ``| |q| - 1 | > 1e-12`` are normalised and counted (float32 sources show
  ~1e-7); zero quaternions are dropped like NaN rows.
* A range naming an anchor that ``anchors.csv`` lacks, fewer than 3 anchors, duplicate anchor ids,
  two anchors at one position (within ``MIN_ANCHOR_SPREAD_M``), anchors that lie on one line,
  heights whose median is below ``MIN_MEDIAN_HEIGHT_M`` (a z-down sensor) or more than
  ``MAX_HEIGHT_ABOVE_ANCHORS_M`` above the highest anchor (not metres), anchor coordinates beyond
  ``MAX_ANCHOR_M`` (not a local frame), missing files/columns, empty files, non-numeric cells and
  time spans that do not overlap the IMU span (or ranges of which most lie outside it) are errors.
* IMU units (see :mod:`jaxnav.io.imu_csv`): an accelerometer whose median ``|a|`` says g or milli-g, or a
  gyro whose rate statistics say deg/s, is an error naming the fix — unless ``meta.json`` declares
  ``"units": {"accel": "g", "gyro": "deg/s"}``, in which case the reader converts and reports it
  (and the declaration is rewritten to the SI units of the converted arrays).  IMU rows with a
  component beyond ``MAX_ACCEL_MS2`` / ``MAX_GYRO_RADS`` are corrupt: dropped and counted; if more
  than half are, the file is rejected.
* IMU clock: a backward step of more than ``MAX_BACKWARD_S`` (0.5 s) in file order is a clock
  reset or two joined recordings: an error naming the line (smaller backward steps are sorted and
  reported).  A median step over 1 s (time not in seconds) and a forward gap over
  ``MAX_IMU_GAP_S`` (10 s) are errors; gaps over max(0.25 s, 20 median steps) are reported.
  Absolute (epoch) time stamps are reported; :func:`to_flight` re-bases them to the first IMU
  stamp when the Flight dtype cannot resolve the IMU step at that magnitude (float32).
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import numpy as np

from jaxnav.errors import InputError
from jaxnav.io import imu_csv as _imu
from jaxnav.io.imu_csv import IMU_COLUMNS, write_imu_csv

#: Ranges above this [m] are physically implausible for UWB (wrong units or a corrupt row).
MAX_RANGE_M = 1000.0
#: Heights with an absolute value above this [m] are dropped as implausible.
MAX_HEIGHT_M = 1000.0
#: Quaternions whose norm differs from 1 by more than this are normalised (and counted); the
#: tolerance sits above float64 round-off so that a written, normalised file reads back unchanged.
QUAT_NORM_TOL = 1e-12
#: Anchor coordinates beyond this [m] are not in a local navigation frame (e.g. ECEF): an error.
MAX_ANCHOR_M = 1.0e4
#: Anchors whose second principal extent is below this [m] lie on one line (or coincide): an error.
MIN_ANCHOR_SPREAD_M = 0.01
#: Ranges of one tag to two anchors within this [s] of each other are compared by the triangle
#: inequality ``|r_i - r_j| <= |a_i - a_j|`` (see _check_range_scale) ...
PAIR_DT_S = 0.1
#: ... in at least this many pairs, and a median excess above this [m] means not metres.
MIN_RANGE_PAIRS = 20
RANGE_PAIR_EXCESS_M = 1.0
#: Heights whose median is below this [m] are measured downwards (z down): an error.
MIN_MEDIAN_HEIGHT_M = -0.1
#: Heights whose median lies this far [m] above the highest anchor are not metres: an error.
MAX_HEIGHT_ABOVE_ANCHORS_M = 100.0
#: Declarable IMU units (meta.json "units") and their factor to SI.
ACCEL_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "g": _imu.G0, "mg": _imu.G0 / 1000.0}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "dps": math.pi / 180.0}

FILES = {
    "imu": "imu.csv",
    "ranges": "ranges.csv",
    "anchors": "anchors.csv",
    "truth": "truth.csv",
    "height": "height.csv",
    "uwb_positions": "uwb_positions.csv",
    "meta": "meta.json",
}
RANGE_COLUMNS = ("t", "anchor", "range")
ANCHOR_COLUMNS = ("anchor", "x", "y", "z")
TRUTH_COLUMNS = ("t", "x", "y", "z")
QUAT_COLUMNS = ("qw", "qx", "qy", "qz")
HEIGHT_COLUMNS = ("t", "height")
UWB_POS_COLUMNS = ("t", "x", "y", "z")


class Dataset(NamedTuple):
    """A whole recording as NumPy arrays (see the module docstring for the files and units).

    Attributes
    ----------
    anchor_ids : (M,) str — anchor ids, in the order of ``anchors`` (the range anchor index).
    anchors : (M, 3) float — anchor positions [m], navigation frame (z up).
    imu_t : (N,) float — IMU time stamps [s], strictly increasing (empty when there is no IMU).
    accel : (N, 3) float — specific force [m/s²], body frame.
    gyro : (N, 3) float — angular rate [rad/s], body frame.
    range_t : (R,) float — range time stamps [s], sorted.
    range_anchor : (R,) int — index into ``anchor_ids`` per range row.
    range_m : (R,) float — measured tag–anchor distance [m].
    range_tag : (R,) str or None — the tag that measured each range (multi-tag robots).
    truth_t, truth_pos, truth_quat : (K,), (K, 3) [m], (K, 4) ``[w, x, y, z]`` or None.
    height_t, height_m : (H,) [s], (H,) [m above floor] or None.
    uwb_pos_t, uwb_pos : ``(P,)`` [s], ``(P, 3)`` [m] — positions computed by a UWB system, or None.
    meta : dict — ``meta.json`` content (``name``, ``source``, ``lever_arm``, ``tags``, ``notes``,
        ``time_offsets``, ``imu``, ``report`` of earlier conversions).
    report : list of str — every repair made while building/reading this dataset.
    """

    anchor_ids: np.ndarray
    anchors: np.ndarray
    imu_t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    range_t: np.ndarray
    range_anchor: np.ndarray
    range_m: np.ndarray
    range_tag: Optional[np.ndarray] = None
    truth_t: Optional[np.ndarray] = None
    truth_pos: Optional[np.ndarray] = None
    truth_quat: Optional[np.ndarray] = None
    height_t: Optional[np.ndarray] = None
    height_m: Optional[np.ndarray] = None
    uwb_pos_t: Optional[np.ndarray] = None
    uwb_pos: Optional[np.ndarray] = None
    meta: Optional[dict] = None
    report: Optional[list] = None

    @property
    def has_imu(self) -> bool:
        """Whether the dataset carries IMU samples (an INS run is possible)."""
        return self.imu_t.shape[0] > 0 and bool((self.meta or {}).get("imu", True))

    @property
    def n_anchors(self) -> int:
        return int(self.anchors.shape[0])

    @property
    def lever_arm(self) -> np.ndarray:
        """Tag position in the body frame [m], (3,).

        ``meta["lever_arm"]`` if given; else the mean of ``meta["tags"]`` over the tags that appear
        in ``range_tag`` (all tags when there is no tag column); else zeros.
        """
        meta = self.meta or {}
        if meta.get("lever_arm") is not None:
            return np.asarray(meta["lever_arm"], float)
        tags = meta.get("tags") or {}
        if tags:
            used = set(np.unique(self.range_tag).tolist()) if self.range_tag is not None else set(tags)
            arms = [tags[k] for k in tags if k in used] or list(tags.values())
            return np.mean(np.asarray(arms, float), axis=0)
        return np.zeros(3)

    @property
    def name(self) -> str:
        return str((self.meta or {}).get("name", "dataset"))


# ----------------------------------------------------------------------------------------------
# Row provenance: which file/array and which line/row each value came from (for error messages).


class _Src(NamedTuple):
    label: str  # printed at the start of report lines, e.g. "imu.csv" or "circle_xy.mat: imu"
    path: Optional[str]  # the InputError path
    lines: np.ndarray  # (N,) int, line (file) or row (array) number of each row
    word: str = "line"
    prefix: str = ""  # field prefix for array sources, e.g. "imu "

    def at(self, i: int) -> str:
        return f"{self.prefix}{self.word} {int(self.lines[i])}"

    def take(self, idx) -> "_Src":
        return self._replace(lines=self.lines[idx])


def _array_src(label: str, n: int, path: Optional[str] = None, lines=None) -> _Src:
    """Provenance for in-memory arrays (rows numbered from 1, as in MATLAB and spreadsheets).

    A label naming a CSV file (converters reading CSVs) numbers by file line instead.
    """
    ln = np.arange(1, n + 1) if lines is None else np.asarray(lines, dtype=np.int64)
    word = "line" if ".csv" in label else "row"
    return _Src(label, path if path is not None else label, ln, word, "")


# ----------------------------------------------------------------------------------------------
# CSV parsing


def _read_csv(
    path: Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    strings: Sequence[str] = (),
    allow_no_rows: bool = False,
    report: Optional[list] = None,
) -> tuple[dict, np.ndarray, list]:
    """Read a CSV with a header line into columns.

    Returns ``(columns, line_numbers, header)``: numeric columns as float arrays (empty cells → NaN),
    ``strings`` columns as arrays of stripped str.  Optional columns absent from the header are
    absent from ``columns``.  Blank lines and lines starting with ``#`` are skipped.  With a
    ``report`` list, a cut-off last row of a time series (fewer fields than the header) is dropped
    and the columns the reader does not use are named there; otherwise a short row is an error.
    """
    spec = ",".join(required)
    if path.is_dir():
        raise InputError(f"is a directory, not a file; {path.name} must be a CSV with header {spec}", path)
    if not path.is_file():
        raise InputError(f"file not found; expected a CSV with header {spec}", path)
    header = None
    header_line = 0
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            for row in reader:
                if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                    continue
                if header is None:
                    header = [h.strip() for h in row]
                    header_line = reader.line_num
                    continue
                rows.append(row)
                lines.append(reader.line_num)
    except UnicodeDecodeError as exc:
        raise InputError(
            f"not a UTF-8 text file (byte {exc.start}); save it as plain UTF-8 CSV with header {spec}", path
        ) from None
    except (csv.Error, OSError) as exc:
        raise InputError(f"unreadable CSV ({exc}); expected header {spec}", path) from None
    if header is None:
        raise InputError(f"file is empty; expected the header {spec} and data rows", path)
    seen = set()
    for h in header:
        if h in seen and h in (*required, *optional):
            raise InputError(f"column {h!r} appears twice in the header; keep one", path, "header")
        seen.add(h)
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(
            f"missing column(s) {','.join(missing)} (header is {','.join(header)!r}); the header must contain {spec}"
            + _imu.header_hint(header, required),
            path,
            f"line {header_line}",
        )
    if not rows and not allow_no_rows:
        raise InputError(f"no data rows after the header; a {path.name} needs at least one row", path)
    width = len(header)
    if report is not None and "t" in required and rows and len(rows[-1]) < width:
        # a logger stopped mid-line: the last row of a time series is cut off (a short row
        # elsewhere, or in the anchors file, is an error)
        report.append(
            f"{path.name}: dropped the truncated last line {lines[-1]} ({len(rows[-1])} of {width} fields; "
            "the recording was cut off there)"
        )
        rows, lines = rows[:-1], lines[:-1]
        if not rows and not allow_no_rows:
            raise InputError(f"no complete data rows after the header; a {path.name} needs at least one row", path)
    unknown = [h for h in header if h and h not in (*required, *optional)]
    if report is not None and unknown:
        report.append(
            f"{path.name}: ignored column(s) {','.join(unknown)} (jaxnav reads {','.join((*required, *optional))})"
        )
    for row, ln in zip(rows, lines):
        if len(row) < width:
            raise InputError(
                f"row has {len(row)} field(s) but the header has {width}; fill or remove the row",
                path,
                f"line {ln}",
            )
        if len(row) > width and any(c.strip() for c in row[width:]):
            raise InputError(
                f"row has {len(row)} fields but the header has {width}; remove the extra fields",
                path,
                f"line {ln}",
            )
    cols: dict[str, np.ndarray] = {}
    for name in (*required, *optional):
        if name not in header:
            continue
        j = header.index(name)
        raw = [row[j].strip() for row in rows]
        if name in strings:
            cols[name] = np.asarray(raw, dtype=str) if raw else np.zeros(0, dtype=str)
            continue
        cells = [c if c else "nan" for c in raw]
        try:
            cols[name] = np.asarray(cells, dtype=float) if cells else np.zeros(0)
        except (ValueError, OverflowError):
            for c, ln, row in zip(cells, lines, rows):
                try:
                    float(c)
                except (ValueError, OverflowError):
                    if [v.strip() for v in row[:width]] == header:
                        raise InputError(
                            "the header line repeats here (two files joined?); remove this line, or split "
                            "the file there if the recordings differ",
                            path,
                            f"line {ln}",
                        ) from None
                    raise InputError(
                        f"non-numeric value {c[:40]!r}; write a number (use nan for a missing value)",
                        path,
                        f"line {ln}, column {name}",
                    ) from None
            raise InputError("non-numeric value", path, f"column {name}") from None  # pragma: no cover
    return cols, np.asarray(lines, dtype=np.int64), header


def _norm_id(s: Any) -> str:
    """Canonical anchor/tag id: stripped text; integer-valued numbers lose their ``.0``/sign noise.

    ``1``, ``"1"``, ``"1.0"`` and ``" 1 "`` all become ``"1"``; ``"AN0"`` stays ``"AN0"``.
    """
    if isinstance(s, (bool, np.bool_)):
        return str(s)
    if isinstance(s, (int, np.integer)):
        return str(int(s))
    if isinstance(s, (float, np.floating)):
        if math.isfinite(s) and float(s).is_integer():
            return str(int(s))
        return repr(float(s))
    text = str(s).strip()
    if re.fullmatch(r"[+-]?\d+(\.0*)?", text):
        return str(int(float(text)))
    return text


# ----------------------------------------------------------------------------------------------
# Cleaning (shared by read_dataset and make_dataset)


def _drop_nonfinite(src: _Src, t, vals, names, report, what) -> tuple:
    bad = ~np.isfinite(t) | ~np.isfinite(vals).all(axis=1)
    if not bad.any():
        return t, vals, src, bad
    i = int(np.flatnonzero(bad)[0])
    col = names[0] if not np.isfinite(t[i]) else names[1 + int(np.flatnonzero(~np.isfinite(vals[i]))[0])]
    report.append(
        f"{src.label}: dropped {int(bad.sum())} of {len(t)} {what} row(s) with NaN/inf values "
        f"(first at {src.at(i)}, column {col})"
    )
    keep = ~bad
    return t[keep], vals[keep], src.take(keep), bad


def _sort_dedupe(src: _Src, keys: list, vals: np.ndarray, report: list, what: str, group=None):
    """Sort rows by ``keys`` (time first), drop exact duplicates, raise on conflicting duplicates.

    Returns the index array selecting the kept rows in sorted order.
    """
    t = keys[0]
    n = t.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    # backward time steps in the original order (per group, e.g. per anchor)
    if group is None:
        back = np.flatnonzero(np.diff(t) < 0)
    else:
        g_order = np.argsort(group, kind="stable")
        gt, gg = t[g_order], group[g_order]
        steps = np.flatnonzero((np.diff(gt) < 0) & (gg[1:] == gg[:-1]))
        back = g_order[steps]
    order = np.lexsort(tuple(reversed(keys)))
    if back.size:
        report.append(
            f"{src.label}: sorted {what} rows by time ({back.size} backward time step(s), "
            f"first after {src.at(int(back[0]))})"
        )
    if n < 2:
        return order
    ks = [k[order] for k in keys]
    vs = vals[order]
    same_key = np.ones(n - 1, dtype=bool)
    for k in ks:
        same_key &= k[1:] == k[:-1]
    same_val = (vs[1:] == vs[:-1]).all(axis=1)
    conflict = np.flatnonzero(same_key & ~same_val)
    if conflict.size:
        i = int(conflict[0])
        a, b = int(order[i]), int(order[i + 1])
        raise InputError(
            f"{conflict.size} repeated time stamp(s) with different values, first t={float(ks[0][i])!r} "
            f"at {src.at(a)} and {src.at(b)}; keep one of the rows (or fix the time stamps)",
            src.path,
            f"{src.at(b)}, column t",
        )
    dup = same_key & same_val
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        report.append(
            f"{src.label}: dropped {int(dup.sum())} exact duplicate {what} row(s) "
            f"(first t={float(ks[0][i])!r} at {src.at(int(order[i + 1]))})"
        )
    keep = np.concatenate([[True], ~dup])
    return order[keep]


def _clean_series(src: _Src, t, vals, names, report, what, min_rows=1):
    """NaN-drop, sort and de-duplicate one time series; returns ``(t, vals, src)``."""
    t = np.asarray(t, float).reshape(-1)
    vals = np.asarray(vals, float).reshape(t.shape[0], -1)
    n0 = t.shape[0]
    t, vals, src, _ = _drop_nonfinite(src, t, vals, names, report, what)
    if t.shape[0] < min_rows:
        raise InputError(
            f"only {t.shape[0]} usable {what} row(s) of {n0} (need at least {min_rows}); supply finite numbers",
            src.path,
        )
    idx = _sort_dedupe(src, [t], vals, report, what)
    return t[idx], vals[idx], src.take(idx)


def _check_overlap(label: str, path, t: np.ndarray, t_ref: np.ndarray, what: str) -> None:
    if t.size == 0 or t_ref.size == 0:
        return
    if t[-1] < t_ref[0] or t[0] > t_ref[-1]:
        raise InputError(
            f"{what} time span [{t[0]:.6g}, {t[-1]:.6g}] s does not overlap the IMU span "
            f"[{t_ref[0]:.6g}, {t_ref[-1]:.6g}] s{_time_base_hint(t, t_ref)}; put all files on one time base "
            "(seconds)",
            path,
            "column t",
        )


def _clean_meta(meta: Any, path) -> dict:
    if meta is None:
        return {}
    if not isinstance(meta, dict):
        raise InputError("meta.json must hold a JSON object ({...})", path)
    meta = dict(meta)
    if meta.get("lever_arm") is not None:
        meta["lever_arm"] = _vec3(meta["lever_arm"], path, "lever_arm")
    if meta.get("tags") is not None:
        tags = meta["tags"]
        if not isinstance(tags, dict):
            raise InputError('"tags" must map tag id → [x, y, z] lever arm in m', path, "tags")
        meta["tags"] = {_norm_id(k): _vec3(v, path, f"tags.{k}") for k, v in tags.items()}
    if "imu" in meta and not isinstance(meta["imu"], bool):
        raise InputError('"imu" must be true or false', path, "imu")
    rep = meta.get("report")
    if rep is not None and not (isinstance(rep, list) and all(isinstance(r, str) for r in rep)):
        raise InputError('"report" must be a list of strings (the repairs of earlier conversions)', path, "report")
    if meta.get("time_offsets") is not None and not isinstance(meta["time_offsets"], dict):
        raise InputError('"time_offsets" must be an object {name: seconds}', path, "time_offsets")
    units = meta.get("units")
    if units is not None:
        if not isinstance(units, dict):
            raise InputError('"units" must be an object like {"accel": "g", "gyro": "deg/s"}', path, "units")
        for key, table in (("accel", ACCEL_UNITS), ("gyro", GYRO_UNITS)):
            u = units.get(key)
            if u is not None and u not in table:
                raise InputError(f'"units.{key}" must be one of {", ".join(table)}, got {u!r}', path, f"units.{key}")
    return meta


def _vec3(v, path, field) -> list:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise InputError(f"expected [x, y, z] (3 finite numbers, m, body frame), got {v!r}", path, field)
    return [float(x) for x in a]


def make_dataset(
    anchor_ids,
    anchors,
    imu_t=None,
    accel=None,
    gyro=None,
    range_t=None,
    range_anchor=None,
    range_m=None,
    range_tag=None,
    truth_t=None,
    truth_pos=None,
    truth_quat=None,
    height_t=None,
    height_m=None,
    uwb_pos_t=None,
    uwb_pos=None,
    meta: Optional[dict] = None,
    report: Optional[list] = None,
    *,
    labels: Optional[dict] = None,
    rows: Optional[dict] = None,
    require_imu: bool = True,
) -> Dataset:
    """Validate and repair arrays into a :class:`Dataset` (the checks of :func:`read_dataset`).

    Parameters
    ----------
    anchor_ids : (M,) anchor ids (str or int; normalised with the same rule as the CSV reader).
    anchors : (M, 3) anchor positions [m], navigation frame.
    imu_t, accel, gyro : (N,), (N, 3) [m/s²], (N, 3) [rad/s]; may be None when ``require_imu`` is
        False (ground-station recordings).
    range_t, range_anchor, range_m : (R,) time [s], anchor *id* per row, range [m].
    range_tag : (R,) tag id per row, optional.
    truth_t, truth_pos, truth_quat : (K,), (K, 3) [m], (K, 4) [w, x, y, z], optional.
    height_t, height_m : (H,) [s], (H,) [m], optional.
    uwb_pos_t, uwb_pos : (P,) [s], (P, 3) [m], optional.
    meta : meta.json content.
    report : repairs made so far (appended to).
    labels : per table (``"imu"``, ``"ranges"``, ``"anchors"``, ``"truth"``, ``"height"``,
        ``"uwb_positions"``) the name printed in reports/errors, e.g. ``"flight.mat: uwb1"``.
    rows : per table, the source row number of each row (default 1..N).
    require_imu : raise if there are no IMU samples.

    Raises
    ------
    InputError
        On every rule in the module docstring.
    """
    labels = dict(labels or {})
    rows = dict(rows or {})
    report = [] if report is None else report

    def src(key, n):
        return _array_src(labels.get(key, key), n, lines=rows.get(key))

    meta = _clean_meta(meta, labels.get("meta", "meta"))
    ids = np.asarray([_norm_id(a) for a in np.asarray(anchor_ids).reshape(-1)], dtype=str)
    with np.errstate(all="ignore"):  # corrupt huge values: handled by the checks, not warned about
        return _assemble(
            anchor_ids=ids,
            anchors=np.asarray(anchors, float),
            anchor_src=src("anchors", ids.shape[0]),
            imu=None if imu_t is None else (imu_t, accel, gyro),
            imu_src=None if imu_t is None else src("imu", np.asarray(imu_t).reshape(-1).shape[0]),
            ranges=None if range_t is None else (range_t, range_anchor, range_m, range_tag),
            range_src=None if range_t is None else src("ranges", np.asarray(range_t).reshape(-1).shape[0]),
            truth=None if truth_t is None else (truth_t, truth_pos, truth_quat),
            truth_src=None if truth_t is None else src("truth", np.asarray(truth_t).reshape(-1).shape[0]),
            height=None if height_t is None else (height_t, height_m),
            height_src=None if height_t is None else src("height", np.asarray(height_t).reshape(-1).shape[0]),
            uwb=None if uwb_pos_t is None else (uwb_pos_t, uwb_pos),
            uwb_src=None if uwb_pos_t is None else src("uwb_positions", np.asarray(uwb_pos_t).reshape(-1).shape[0]),
            meta=meta,
            report=report,
            require_imu=require_imu,
        )


def _clean_imu(src: _Src, t, acc, gyr, meta: dict, report: list):
    """The IMU rules of the module docstring: NaN rows, clock resets, sorting, duplicates, units,
    corrupt rows, time units, gaps and epoch stamps.  Returns ``(t, accel, gyro, src)``.

    ``meta["units"]`` (declared units) is rewritten to SI after a conversion."""
    vals = np.hstack([acc, gyr])
    n0 = t.shape[0]
    t, vals, src, _ = _drop_nonfinite(src, t, vals, IMU_COLUMNS, report, "IMU")
    if t.shape[0] < 2:
        raise InputError(
            f"only {t.shape[0]} usable IMU row(s) of {n0} (need at least 2); supply finite numbers", src.path
        )
    # a clock reset first (its stamps may collide with earlier ones): file order, re-sent rows aside
    kept = np.sort(np.unique(np.column_stack([t, vals]), axis=0, return_index=True)[1])
    jump = _imu.backward_jump(t[kept])
    if jump is not None:
        i, size, n = jump
        fs = src.take(kept)
        tk = t[kept]
        raise InputError(
            f"IMU time goes back by {size:.6g} s (t={float(tk[i])!r} after t={float(tk[i - 1])!r} at "
            f"{fs.at(i - 1)}; {n} later row(s) repeat that past): the clock was reset or two "
            "recordings were joined; split the recording there into two datasets or fix the time "
            "stamps",
            src.path,
            f"{fs.at(i)}, column t",
        )
    idx = _sort_dedupe(src, [t], vals, report, "IMU")  # raises on conflicting duplicates
    t, vals, src = t[idx], vals[idx], src.take(idx)
    acc, gyr = vals[:, :3], vals[:, 3:]

    # units: declared (converted, reported) or detected (an error naming the fix)
    units = dict(meta.get("units") or {})
    for key, table, _cols in (("accel", ACCEL_UNITS, "ax,ay,az"), ("gyro", GYRO_UNITS, "gx,gy,gz")):
        u = units.get(key)
        if u is None:
            continue
        f = table[u]
        if f != 1.0:
            if key == "accel":
                acc = acc * f
            else:
                gyr = gyr * f
            report.append(
                f"{src.label}: converted {key} from {u} to {'m/s^2' if key == 'accel' else 'rad/s'} "
                f'(x {f:.8g}) as meta.json "units" declares'
            )
        units[key] = "m/s^2" if key == "accel" else "rad/s"
    if meta.get("units") is not None:
        meta["units"] = units
    # the canonical file may declare its units; a converter must convert from its source's units
    fix = (
        ' (or declare {"units": {"%s": "%s"}} in meta.json to have the reader convert)'
        if src.label == FILES["imu"]
        else "%.0s%.0s"
    )
    if "accel" not in units:
        prob = _imu.accel_unit_problem(acc)
        if prob is not None and prob[0] in ("g", "mg"):
            raise InputError(prob[1] + fix % ("accel", prob[0]), src.path, "columns ax,ay,az")
        if prob is not None:
            report.append(f"{src.label}: warning: {prob[1]}")
    if "gyro" not in units:
        msg = _imu.gyro_unit_problem(gyr)
        if msg is not None:
            raise InputError(msg + fix % ("gyro", "deg/s"), src.path, "columns gx,gy,gz")

    # corrupt rows
    absurd = _imu.implausible_imu_rows(acc, gyr)
    if absurd.any():
        i = int(np.flatnonzero(absurd)[0])
        what = (
            f"{int(absurd.sum())} of {absurd.size} IMU row(s) with |accel| > {_imu.MAX_ACCEL_MS2:g} m/s² or "
            f"|gyro| > {_imu.MAX_GYRO_RADS:g} rad/s"
        )
        if absurd.sum() * 2 > absurd.size:
            raise InputError(f"{what}; check the units (accel m/s², gyro rad/s)", src.path, f"{src.at(i)}")
        report.append(f"{src.label}: dropped {what} (corrupt; first at {src.at(i)})")
        ok = ~absurd
        t, acc, gyr, src = t[ok], acc[ok], gyr[ok], src.take(ok)
        if t.shape[0] < 2:
            raise InputError("fewer than 2 plausible IMU rows remain", src.path)

    # clock
    err, notes = _imu.clock_problems(t)
    if err is not None:
        raise InputError(err[0], src.path, f"{src.at(err[1])}, column t")
    for msg, i in notes:
        report.append(f"{src.label}: {msg} (at {src.at(i)})")
    if abs(t[0]) > 1e6:
        report.append(
            f"{src.label}: warning: time stamps start at {t[0]:.10g} s{_imu.epoch_note(float(t[0]))}; "
            "fine in float64, and to_flight re-bases them for float32"
        )
    return t, acc, gyr, src


def _time_base_hint(t: np.ndarray, t_ref: np.ndarray) -> str:
    """Why two time spans may disagree: absolute epoch vs relative stamps, or another time unit."""
    a, b = float(np.median(np.abs(t))), float(np.median(np.abs(t_ref)))
    ea, eb = a >= _imu.EPOCH_S, b >= _imu.EPOCH_S
    if ea != eb:
        which = (
            "these stamps are absolute (Unix epoch) and the IMU's are relative"
            if ea
            else "the IMU stamps are absolute (Unix epoch) and these are relative"
        )
        return f"; {which}: subtract the IMU start time (meta.json time_offsets records it)"
    span, ref_span = float(np.ptp(t)), float(np.ptp(t_ref))
    steps = np.diff(np.unique(t))
    # stamps in ms or finer step by more than 0.5 "s"; a short IMU log is no unit problem
    if ref_span > 0 and span > 0 and steps.size and float(np.median(steps)) > 0.5:
        r = span / ref_span
        for unit, f in (("milliseconds", 1e3), ("microseconds", 1e6), ("nanoseconds", 1e9)):
            if 0.3 * f < r < 3 * f:
                return f"; these stamps span {r:.3g}x the IMU span: are they in {unit}?"
    return ""


def _check_inside(label: str, src: _Src, t: np.ndarray, t_ref: np.ndarray, what: str) -> None:
    """Most rows of a stream must lie within the IMU span (else the time bases differ)."""
    if t.size == 0 or t_ref.size < 2:
        return
    half = 0.5 * float(np.median(np.diff(t_ref)))
    inside = (t >= t_ref[0] - half) & (t <= t_ref[-1] + half)
    if inside.sum() * 2 < t.size:
        i = int(np.flatnonzero(~inside)[0])
        raise InputError(
            f"only {int(inside.sum())} of {t.size} {what} rows lie within the IMU span "
            f"[{t_ref[0]:.6g}, {t_ref[-1]:.6g}] s (first outside: t={float(t[i])!r}){_time_base_hint(t, t_ref)}; "
            "put all files on one time base (seconds), or check that the IMU log covers the flight",
            src.path,
            f"{src.at(i)}, column t",
        )


def _check_range_scale(src: _Src, t, anchor, r, tag, anchors, anchor_path) -> None:
    """Ranges must be metres in the anchors' frame: two ranges of one tag to anchors i and j taken
    within ``PAIR_DT_S`` differ by at most the anchors' distance (triangle inequality; motion,
    noise and NLOS add little).  Where the median excess over such pairs is above
    ``RANGE_PAIR_EXCESS_M``, the ranges are in another unit (cm) or do not belong to these anchors;
    where two such ranges sum to less than the anchors' distance (the same median rule), the
    anchor coordinates are in another unit (mm)."""
    if t.shape[0] < 2:
        return
    nxt = np.arange(1, t.shape[0])
    pair = (anchor[1:] != anchor[:-1]) & (t[1:] - t[:-1] <= PAIR_DT_S)
    if tag is not None:
        pair &= tag[1:] == tag[:-1]
    if pair.sum() < MIN_RANGE_PAIRS:
        return
    i, j = nxt[pair] - 1, nxt[pair]
    d = np.linalg.norm(anchors[anchor[i]] - anchors[anchor[j]], axis=1)
    deficit = d - (r[i] + r[j])  # the other side of the triangle: r_i + r_j >= |a_i - a_j|
    med = float(np.median(deficit))
    if med > RANGE_PAIR_EXCESS_M:
        k = int(j[np.argmax(deficit > RANGE_PAIR_EXCESS_M)])
        raise InputError(
            f"ranges to two anchors taken within {PAIR_DT_S:g} s sum to less than the anchors' distance "
            f"(median shortfall {med:.3g} m over {i.size} pairs), which no position allows: the anchor "
            f"coordinates are not in metres (millimetres? divide x,y,z by 1000) or the ranges are not (e.g. "
            f"{src.label} {src.at(k)})",
            anchor_path,
            "columns x,y,z",
        )
    excess = np.abs(r[i] - r[j]) - d
    med = float(np.median(excess))
    if med > RANGE_PAIR_EXCESS_M:
        k = int(j[np.argmax(excess > RANGE_PAIR_EXCESS_M)])
        raise InputError(
            f"ranges to two anchors taken within {PAIR_DT_S:g} s differ by more than the anchors' distance "
            f"(median excess {med:.3g} m over {i.size} pairs), which no position allows: the ranges are not "
            "in metres (centimetres? divide by 100) or the anchor ids/coordinates do not match anchors.csv",
            src.path,
            f"{src.at(k)}, column range",
        )


def _shape_check(x, shape_tail, label, what):
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 + len(shape_tail) or tuple(x.shape[1:]) != tuple(shape_tail):
        raise InputError(f"{what} has shape {x.shape}, expected (N, {', '.join(map(str, shape_tail))})", label)
    return x


def _assemble(
    anchor_ids,
    anchors,
    anchor_src,
    imu,
    imu_src,
    ranges,
    range_src,
    truth,
    truth_src,
    height,
    height_src,
    uwb,
    uwb_src,
    meta,
    report,
    require_imu,
) -> Dataset:
    # ---- anchors -------------------------------------------------------------------------
    anchors = np.asarray(anchors, float)
    if anchors.ndim != 2 or anchors.shape[1] != 3 or anchors.shape[0] != anchor_ids.shape[0]:
        raise InputError(f"anchors must be (M, 3) with one id each, got {anchors.shape}", anchor_src.path)
    for i, a in enumerate(anchor_ids):
        if a == "":
            raise InputError(
                "empty anchor id; give every anchor a name or number",
                anchor_src.path,
                f"{anchor_src.at(i)}, column anchor",
            )
    uniq, first, counts = np.unique(anchor_ids, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = uniq[counts > 1][0]
        rows_ = [anchor_src.at(i) for i in np.flatnonzero(anchor_ids == dup)]
        raise InputError(
            f"anchor id {str(dup)!r} appears more than once ({', '.join(rows_)}); ids must be unique",
            anchor_src.path,
            f"{rows_[-1]}, column anchor",
        )
    bad = ~np.isfinite(anchors).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"anchor {str(anchor_ids[i])!r} has a non-finite coordinate {anchors[i].tolist()}; give x, y, z in m",
            anchor_src.path,
            f"{anchor_src.at(i)}, columns x,y,z",
        )
    if anchors.shape[0] < 3:
        raise InputError(
            f"only {anchors.shape[0]} anchor(s); UWB positioning needs at least 3 (add anchors to the anchors file)",
            anchor_src.path,
        )
    far = np.abs(anchors).max(axis=1) > MAX_ANCHOR_M
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise InputError(
            f"anchor {str(anchor_ids[i])!r} lies {np.abs(anchors[i]).max():.4g} m from the origin; "
            f"anchors must be in a local navigation frame (z up, within {MAX_ANCHOR_M:g} m), not "
            "e.g. ECEF: subtract a local origin",
            anchor_src.path,
            f"{anchor_src.at(i)}, columns x,y,z",
        )
    dist = np.linalg.norm(anchors[:, None] - anchors[None], axis=-1)
    same = np.argwhere(np.triu(dist < MIN_ANCHOR_SPREAD_M, k=1))
    if same.size:
        i, j = (int(v) for v in same[0])
        raise InputError(
            f"anchors {str(anchor_ids[i])!r} ({anchor_src.at(i)}) and {str(anchor_ids[j])!r} ({anchor_src.at(j)}) "
            f"have the same position {anchors[i].tolist()} m; two anchors cannot stand in one place: fix the "
            "copied coordinates (or remove the duplicate anchor and its ranges)",
            anchor_src.path,
            f"{anchor_src.at(j)}, columns x,y,z",
        )
    spread = np.linalg.svd(anchors - anchors.mean(axis=0), compute_uv=False)
    if spread[1] / math.sqrt(anchors.shape[0]) < MIN_ANCHOR_SPREAD_M:
        raise InputError(
            f"the {anchors.shape[0]} anchors {'coincide' if spread[0] < 1e-9 else 'lie on one line'} "
            f"(second principal spread {spread[1] / math.sqrt(anchors.shape[0]):.3g} m); ranges "
            "cannot fix a position: check the anchor coordinates",
            anchor_src.path,
            "columns x,y,z",
        )

    # ---- IMU -----------------------------------------------------------------------------
    if imu is None:
        if require_imu:
            raise InputError("no IMU samples; an INS run needs imu.csv (t,ax,ay,az,gx,gy,gz)", anchor_src.path)
        imu_t, accel, gyro = np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    else:
        t, acc, gyr = imu
        t = np.asarray(t, float).reshape(-1)
        acc = _shape_check(acc, (3,), imu_src.path, "accel")
        gyr = _shape_check(gyr, (3,), imu_src.path, "gyro")
        if acc.shape[0] != t.shape[0] or gyr.shape[0] != t.shape[0]:
            raise InputError(
                f"IMU arrays disagree in length: t {t.shape[0]}, accel {acc.shape[0]}, gyro {gyr.shape[0]}",
                imu_src.path,
            )
        imu_t, accel, gyro, imu_src = _clean_imu(imu_src, t, acc, gyr, meta, report)

    # ---- ranges --------------------------------------------------------------------------
    if ranges is None:
        if require_imu:
            raise InputError("no range rows; an INS+UWB run needs ranges.csv (t,anchor,range)", anchor_src.path)
        range_t, range_anchor, range_m, range_tag = np.zeros(0), np.zeros(0, np.int64), np.zeros(0), None
    else:
        rt, ra, rr, rtag = ranges
        rt = np.asarray(rt, float).reshape(-1)
        rr = np.asarray(rr, float).reshape(-1)
        ra = np.asarray([_norm_id(a) for a in np.asarray(ra).reshape(-1)], dtype=str)
        if not (rt.shape[0] == rr.shape[0] == ra.shape[0]):
            raise InputError(
                f"range arrays disagree in length: t {rt.shape[0]}, anchor {ra.shape[0]}, range {rr.shape[0]}",
                range_src.path,
            )
        lookup = {a: i for i, a in enumerate(anchor_ids)}
        idx = np.empty(ra.shape[0], dtype=np.int64)
        for i, a in enumerate(ra):
            j = lookup.get(a)
            if a == "":
                raise InputError(
                    "empty anchor id; fill the anchor column on every row (or remove the row)",
                    range_src.path,
                    f"{range_src.at(i)}, column anchor",
                )
            if j is None:
                known = ", ".join(anchor_ids[:12].tolist()) + (" ..." if len(anchor_ids) > 12 else "")
                raise InputError(
                    f"range names unknown anchor {str(a)!r} (known anchors: {known}); add it to the "
                    "anchors file or fix the id",
                    range_src.path,
                    f"{range_src.at(i)}, column anchor",
                )
            idx[i] = j
        tags = None
        if rtag is not None:
            tags = np.asarray([_norm_id(x) for x in np.asarray(rtag).reshape(-1)], dtype=str)
            if tags.shape[0] != rt.shape[0]:
                raise InputError("range tag array length differs from the range rows", range_src.path)
            empty = np.flatnonzero(tags == "")
            if empty.size:
                raise InputError(
                    "empty tag id; fill the tag column on every row (or drop the column)",
                    range_src.path,
                    f"{range_src.at(int(empty[0]))}, column tag",
                )
            known_tags = meta.get("tags")
            if known_tags:
                for i, tg in enumerate(tags):
                    if tg not in known_tags:
                        raise InputError(
                            f'range names tag {str(tg)!r} that meta.json "tags" lacks '
                            f"(known: {', '.join(known_tags)}); add its lever arm",
                            range_src.path,
                            f"{range_src.at(i)}, column tag",
                        )
        n0 = rt.shape[0]
        # NaN / inf
        rt2, vals, src2, bad = _drop_nonfinite(range_src, rt, rr[:, None], ("t", "range"), report, "range")
        keep = ~bad
        idx, tags = idx[keep], (None if tags is None else tags[keep])
        rr2 = vals[:, 0]
        # implausible values; an exact 0 is the "no measurement" value of many logs
        zero = rr2 == 0
        implaus = (rr2 < 0) | (rr2 > MAX_RANGE_M)
        bad = zero | implaus
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            if bad.sum() * 2 > rr2.shape[0]:
                raise InputError(
                    f"{int(bad.sum())} of {rr2.shape[0]} ranges are zero, negative or above "
                    f"{MAX_RANGE_M:g} m (e.g. {float(rr2[i])!r}); ranges must be in metres",
                    src2.path,
                    f"{src2.at(i)}, column range",
                )
            if implaus.any():
                k = int(np.flatnonzero(implaus)[0])
                report.append(
                    f"{src2.label}: dropped {int(implaus.sum())} implausible range(s) < 0 or > "
                    f"{MAX_RANGE_M:g} m (first {float(rr2[k])!r} at {src2.at(k)})"
                )
            if zero.any():
                report.append(
                    f"{src2.label}: dropped {int(zero.sum())} range(s) of exactly 0 m (a logger's "
                    f'"no measurement" value; first at {src2.at(int(np.flatnonzero(zero)[0]))})'
                )
            ok = ~bad
            rt2, rr2, idx, src2 = rt2[ok], rr2[ok], idx[ok], src2.take(ok)
            tags = None if tags is None else tags[ok]
        if rt2.shape[0] == 0 and require_imu:
            raise InputError(f"no usable range rows (of {n0}); supply finite ranges in metres", range_src.path)
        tag_code = np.unique(tags, return_inverse=True)[1] if tags is not None else np.zeros_like(idx)
        group = idx * (int(tag_code.max(initial=0)) + 1) + tag_code
        order = _sort_dedupe(src2, [rt2, idx, tag_code], rr2[:, None], report, "range", group=group)
        range_t, range_anchor, range_m = rt2[order], idx[order], rr2[order]
        range_tag = None if tags is None else tags[order]
        _check_range_scale(src2.take(order), range_t, range_anchor, range_m, range_tag, anchors, anchor_src.path)
        if imu_t.size:
            _check_overlap(src2.label, src2.path, range_t, imu_t, "range")
            _check_inside(src2.label, src2.take(order), range_t, imu_t, "range")

    # ---- truth ---------------------------------------------------------------------------
    truth_t = truth_pos = truth_quat = None
    if truth is not None:
        tt, tp, tq = truth
        tt = np.asarray(tt, float).reshape(-1)
        tp = _shape_check(tp, (3,), truth_src.path, "truth position")
        names = list(TRUTH_COLUMNS)
        vals = tp
        if tq is not None:
            tq = _shape_check(tq, (4,), truth_src.path, "truth quaternion")
            vals = np.hstack([tp, tq])
            names += list(QUAT_COLUMNS)
            n = np.linalg.norm(tq, axis=1)
            zero = np.isfinite(n) & (n < 1e-9)
            if zero.any():
                vals = vals.copy()
                vals[zero, 3:] = np.nan  # dropped with the NaN rows below
                report.append(
                    f"{truth_src.label}: {int(zero.sum())} zero quaternion(s) treated as missing "
                    f"(first at {truth_src.at(int(np.flatnonzero(zero)[0]))})"
                )
        if vals.shape[0] != tt.shape[0]:
            raise InputError("truth arrays disagree in length", truth_src.path)
        truth_t, vals, tsrc = _clean_series(truth_src, tt, vals, names, report, "truth")
        truth_pos = vals[:, :3]
        if tq is not None:
            q = vals[:, 3:]
            n = np.linalg.norm(q, axis=1)
            off = np.abs(n - 1.0) > QUAT_NORM_TOL
            truth_quat = q.copy()
            if off.any():
                report.append(
                    f"{tsrc.label}: normalised {int(off.sum())} non-unit quaternion(s) "
                    f"(max | |q| - 1 | = {np.max(np.abs(n - 1.0)):.3g})"
                )
                truth_quat[off] = q[off] / n[off, None]
        if imu_t.size:
            _check_overlap(tsrc.label, tsrc.path, truth_t, imu_t, "truth")

    # ---- height --------------------------------------------------------------------------
    height_t = height_m = None
    if height is not None:
        ht, hm = height
        hm = np.asarray(hm, float).reshape(-1, 1)
        height_t, vals, hsrc = _clean_series(height_src, ht, hm, HEIGHT_COLUMNS, report, "height")
        height_m = vals[:, 0]
        absurd = np.abs(height_m) > MAX_HEIGHT_M
        if absurd.any():
            report.append(
                f"{hsrc.label}: dropped {int(absurd.sum())} implausible height(s) beyond "
                f"±{MAX_HEIGHT_M:g} m (first at {hsrc.at(int(np.flatnonzero(absurd)[0]))})"
            )
            height_t, height_m = height_t[~absurd], height_m[~absurd]
        if height_t.size and float(np.median(height_m)) < MIN_MEDIAN_HEIGHT_M:
            raise InputError(
                f"the heights are negative (median {float(np.median(height_m)):.3g} m); height is metres "
                "above the floor (z up): negate the column if the sensor logs z down",
                hsrc.path,
                "column height",
            )
        top = float(anchors[:, 2].max()) + MAX_HEIGHT_ABOVE_ANCHORS_M
        if height_t.size and float(np.median(height_m)) > top:
            raise InputError(
                f"the median height {float(np.median(height_m)):.4g} m lies more than "
                f"{MAX_HEIGHT_ABOVE_ANCHORS_M:g} m above the highest anchor: heights must be metres "
                "(millimetres? divide by 1000; centimetres? divide by 100)",
                hsrc.path,
                "column height",
            )
        if height_t.size == 0:
            height_t = height_m = None

    # ---- UWB-system positions --------------------------------------------------------------
    uwb_pos_t = uwb_pos = None
    if uwb is not None:
        ut, up = uwb
        up = _shape_check(up, (3,), uwb_src.path, "UWB positions")
        uwb_pos_t, uwb_pos, _ = _clean_series(uwb_src, ut, up, UWB_POS_COLUMNS, report, "UWB position")

    meta = dict(meta)
    meta["imu"] = bool(imu_t.size) and bool(meta.get("imu", True))
    return Dataset(
        anchor_ids=anchor_ids,
        anchors=anchors,
        imu_t=imu_t,
        accel=accel,
        gyro=gyro,
        range_t=range_t,
        range_anchor=range_anchor,
        range_m=range_m,
        range_tag=range_tag,
        truth_t=truth_t,
        truth_pos=truth_pos,
        truth_quat=truth_quat,
        height_t=height_t,
        height_m=height_m,
        uwb_pos_t=uwb_pos_t,
        uwb_pos=uwb_pos,
        meta=meta,
        report=report,
    )


# ----------------------------------------------------------------------------------------------
# Reader


def _no_imu_error(path: Path, meta: dict) -> InputError:
    src = meta.get("source", "this recording")
    return InputError(
        f'this dataset has no IMU (meta.json "imu": false; source: {src}); no INS run is possible. '
        "Use its truth.csv / uwb_positions.csv / anchors.csv for UWB-only evaluation, or read it with "
        "read_dataset(..., allow_no_imu=True)",
        path,
        "imu",
    )


def read_dataset(path: str | Path, *, allow_no_imu: bool = False) -> Dataset:
    """Read and validate a canonical dataset directory.

    Parameters
    ----------
    path : the directory (``imu.csv``, ``ranges.csv``, ``anchors.csv`` and the optional files).
    allow_no_imu : accept a dataset whose ``meta.json`` says ``"imu": false`` (e.g. the TIERS
        ground-station recordings); its IMU arrays are empty and it cannot be turned into a Flight.

    Returns
    -------
    Dataset
        With ``report`` listing every repair the reader made (see the module docstring).

    Raises
    ------
    InputError
        For a missing directory/file/column, an empty file, a non-numeric cell, conflicting
        duplicate time stamps, unknown anchors, fewer than 3 anchors, implausible ranges (majority),
        non-overlapping time spans, a malformed meta.json or (unless ``allow_no_imu``) no IMU.
    """
    root = Path(path)
    if root.is_file():
        raise InputError(
            "is a file, not a dataset directory; give the folder that holds imu.csv, ranges.csv and "
            "anchors.csv (see docs/datasets.md)",
            root,
        )
    if not root.is_dir():
        raise InputError(
            "dataset directory not found; give a folder with imu.csv, ranges.csv and anchors.csv "
            "(see docs/datasets.md)",
            root,
        )
    report: list[str] = []
    meta_path = root / FILES["meta"]
    meta: dict = {}
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise InputError(f"cannot read meta.json ({exc.strerror or exc})", meta_path) from None
        except UnicodeDecodeError:
            raise InputError("not a UTF-8 text file; meta.json must be UTF-8 JSON", meta_path) from None
        except json.JSONDecodeError as exc:
            raise InputError(
                f"invalid JSON ({exc.msg}); fix the syntax", meta_path, f"line {exc.lineno}, column {exc.colno}"
            ) from None
        meta = _clean_meta(meta, meta_path)
    has_imu = meta.get("imu", True)
    if not has_imu and not allow_no_imu:
        raise _no_imu_error(root, meta)

    def fsrc(p: Path, lines) -> _Src:
        return _Src(p.name, str(p), lines, "line", "")

    # anchors
    p = root / FILES["anchors"]
    cols, lines, _ = _read_csv(p, ANCHOR_COLUMNS, strings=("anchor",), report=report)
    anchor_ids = np.asarray([_norm_id(a) for a in cols["anchor"]], dtype=str)
    anchors = np.column_stack([cols["x"], cols["y"], cols["z"]])
    anchor_src = fsrc(p, lines)

    imu = imu_src = None
    p = root / FILES["imu"]
    if has_imu:
        cols, lines, _ = _read_csv(p, IMU_COLUMNS, report=report)
        imu = (
            cols["t"],
            np.column_stack([cols[c] for c in IMU_COLUMNS[1:4]]),
            np.column_stack([cols[c] for c in IMU_COLUMNS[4:7]]),
        )
        imu_src = fsrc(p, lines)

    ranges = range_src = None
    p = root / FILES["ranges"]
    if has_imu or p.is_file():
        cols, lines, _ = _read_csv(
            p, RANGE_COLUMNS, optional=("tag",), strings=("anchor", "tag"), allow_no_rows=not has_imu, report=report
        )
        ranges = (cols["t"], cols["anchor"], cols["range"], cols.get("tag"))
        range_src = fsrc(p, lines)

    truth = truth_src = None
    p = root / FILES["truth"]
    if p.is_file():
        cols, lines, header = _read_csv(p, TRUTH_COLUMNS, optional=QUAT_COLUMNS, report=report)
        present = [c for c in QUAT_COLUMNS if c in cols]
        if present and len(present) != 4:
            raise InputError(
                f"quaternion columns incomplete (have {','.join(present)}); give all of "
                f"{','.join(QUAT_COLUMNS)} or none",
                p,
                "header",
            )
        quat = np.column_stack([cols[c] for c in QUAT_COLUMNS]) if present else None
        truth = (cols["t"], np.column_stack([cols[c] for c in ("x", "y", "z")]), quat)
        truth_src = fsrc(p, lines)

    height = height_src = None
    p = root / FILES["height"]
    if p.is_file():
        cols, lines, _ = _read_csv(p, HEIGHT_COLUMNS, report=report)
        height = (cols["t"], cols["height"])
        height_src = fsrc(p, lines)

    uwb = uwb_src = None
    p = root / FILES["uwb_positions"]
    if p.is_file():
        cols, lines, _ = _read_csv(p, UWB_POS_COLUMNS, report=report)
        uwb = (cols["t"], np.column_stack([cols[c] for c in ("x", "y", "z")]))
        uwb_src = fsrc(p, lines)

    with np.errstate(all="ignore"):  # corrupt huge values: handled by the checks, not warned about
        return _assemble(
            anchor_ids=anchor_ids,
            anchors=anchors,
            anchor_src=anchor_src,
            imu=imu,
            imu_src=imu_src,
            ranges=ranges,
            range_src=range_src,
            truth=truth,
            truth_src=truth_src,
            height=height,
            height_src=height_src,
            uwb=uwb,
            uwb_src=uwb_src,
            meta=meta,
            report=report,
            require_imu=bool(has_imu),
        )


# ----------------------------------------------------------------------------------------------
# Writer


def _fmt(x: float) -> str:
    return repr(float(x))


def _write_rows(path: Path, header: Sequence[str], columns: Sequence) -> None:
    """Write columns (float arrays formatted losslessly, or str arrays) as a CSV."""
    n = len(columns[0]) if columns else 0
    conv = []
    for c in columns:
        c = np.asarray(c)
        if c.dtype.kind in "fiu":
            conv.append([_fmt(v) for v in c.tolist()])
        else:
            conv.append([str(v) for v in c.tolist()])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for i in range(n):
            w.writerow([col[i] for col in conv])


def write_dataset(ds: Dataset, out_dir: str | Path) -> Path:
    """Write ``ds`` in the canonical layout (full float precision) and return the directory.

    Canonical files that ``ds`` does not carry (e.g. a stale ``height.csv`` from an earlier
    conversion into the same folder) are removed, so that :func:`read_dataset` reads back exactly
    ``ds``.  ``meta.json`` gets ``"imu"`` and the accumulated ``"report"`` (earlier entries first).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("output path exists and is not a directory; choose a folder name", out)
    try:
        return _write_dataset(ds, out)
    except OSError as exc:
        raise InputError(
            f"cannot write the dataset ({exc.strerror or exc}); choose a writable folder",
            getattr(exc, "filename", None) or out,
        ) from None


def _write_dataset(ds: Dataset, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    written = set()

    def mark(key):
        written.add(FILES[key])
        return out / FILES[key]

    _write_rows(mark("anchors"), ANCHOR_COLUMNS, [ds.anchor_ids, ds.anchors[:, 0], ds.anchors[:, 1], ds.anchors[:, 2]])
    if ds.imu_t.shape[0]:
        write_imu_csv(mark("imu"), ds.imu_t, ds.accel, ds.gyro)
    if ds.range_t.shape[0] or ds.imu_t.shape[0]:
        cols = [ds.range_t, ds.anchor_ids[ds.range_anchor], ds.range_m]
        header = list(RANGE_COLUMNS)
        if ds.range_tag is not None:
            cols.append(ds.range_tag)
            header.append("tag")
        _write_rows(mark("ranges"), header, cols)
    if ds.truth_t is not None:
        cols = [ds.truth_t, *ds.truth_pos.T]
        header = list(TRUTH_COLUMNS)
        if ds.truth_quat is not None:
            cols += list(ds.truth_quat.T)
            header += list(QUAT_COLUMNS)
        _write_rows(mark("truth"), header, cols)
    if ds.height_t is not None:
        _write_rows(mark("height"), HEIGHT_COLUMNS, [ds.height_t, ds.height_m])
    if ds.uwb_pos_t is not None:
        _write_rows(mark("uwb_positions"), UWB_POS_COLUMNS, [ds.uwb_pos_t, *ds.uwb_pos.T])
    meta = dict(ds.meta or {})
    meta["imu"] = bool(ds.has_imu)
    old = list(meta.get("report") or [])
    meta["report"] = old + [r for r in (ds.report or []) if r not in old]
    with open(mark("meta"), "w", encoding="utf-8") as fh:
        json.dump(meta, fh, indent=2, sort_keys=False, default=_json_default)
        fh.write("\n")
    for name in FILES.values():
        if name not in written and (out / name).is_file():
            (out / name).unlink()
    return out


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")


# ----------------------------------------------------------------------------------------------
# To the in-memory Flight


def range_columns(ds: Dataset) -> list[tuple[str | None, str]]:
    """The (tag, anchor id) pair of each range column of :func:`to_flight`'s Flight."""
    msgs: list[str] = []
    return _range_columns(ds, msgs, labels=True)


def _range_columns(ds: Dataset, msgs: list, labels: bool = False):
    """Range columns of the Flight: one per anchor, or one per (tag, anchor) pair when the
    dataset names the tag of each range and ``meta["tags"]`` gives each tag its lever arm.

    Returns ``(anchors (C, 3), lever (3,) or (C, 3), column index per range row (R,))``.
    """
    tags = (ds.meta or {}).get("tags") or {}
    arms = {tuple(np.round(np.asarray(v, float), 9)) for v in tags.values()}
    if ds.range_tag is None or len(arms) <= 1:
        if labels:
            return [(None, str(a)) for a in ds.anchor_ids]
        return ds.anchors, ds.lever_arm, ds.range_anchor
    row_tag = np.asarray(ds.range_tag).astype(str)
    missing = sorted(set(row_tag.tolist()) - set(tags))
    if missing:
        raise InputError(
            f"ranges name tag(s) {missing} that meta.json 'tags' does not list; add their lever "
            "arms [x, y, z] m to meta.json 'tags'",
            "meta.json",
            "tags",
        )
    pairs = sorted(set(zip(row_tag.tolist(), ds.range_anchor.tolist())), key=lambda p: (p[1], p[0]))
    index = {p: i for i, p in enumerate(pairs)}
    col = np.array([index[(tg, a)] for tg, a in zip(row_tag.tolist(), ds.range_anchor.tolist())], dtype=int)
    if labels:
        return [(tg, str(ds.anchor_ids[a])) for tg, a in pairs]
    anchors = ds.anchors[[a for _, a in pairs]]
    lever = np.asarray([tags[tg] for tg, _ in pairs], float)
    msgs.append(f"to_flight: {len(pairs)} range columns, one per (tag, anchor) pair, each with its tag's lever arm")
    return anchors, lever, col


PLACEMENTS = ("stamp", "nearest")

#: share of a recording's range stamps carrying several anchors of one tag above which the stamps
#: are taken for log times (see :func:`logged_range_times`)
LOGGED_SHARED_FRACTION = 0.5


def logged_range_times(t: np.ndarray, col: np.ndarray, group: np.ndarray | None = None):
    """Measurement times of ranges whose stamps are log times, and which rows are new readings.

    Two-way ranging measures one anchor at a time, so where most stamps carry ranges to several
    anchors of one tag (more than :data:`LOGGED_SHARED_FRACTION` of them), the stamps are the
    times a logger sampled the latest range of each anchor, not the times of the ranges: each was
    measured after its column's previous log and before its own.  Its time is taken as the
    midpoint of that interval (the unbiased estimate for a time uniform in it; the column's median
    interval where the previous log is farther than three of them).  Every range is kept: a value
    equal to its column's previous one may be the same measurement logged again, or a new one of a
    quantised sensor at rest, which the log cannot tell apart.

    Parameters
    ----------
    t, col : (R,) sorted stamps [s] and range column per row.
    group : (R,) tag per row (stamps are compared within a tag), or None (one tag).

    Returns
    -------
    ``(times (R,), message or None)``: unchanged times and None when the stamps are not log times.
    """
    t = np.asarray(t, float)
    R = t.shape[0]
    if R < 8:
        return t, None
    g = np.zeros(R, int) if group is None else np.unique(np.asarray(group).astype(str), return_inverse=True)[1]
    stamps, inv = np.unique(np.stack([t, g.astype(float)], 1), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n_anchor = np.zeros(stamps.shape[0], int)
    pairs = np.unique(np.stack([inv, col], 1), axis=0)
    np.add.at(n_anchor, pairs[:, 0], 1)
    shared = float(np.mean(n_anchor >= 2))
    if shared <= LOGGED_SHARED_FRACTION:
        return t, None
    times = t.copy()
    for c in np.unique(col):
        i = np.flatnonzero(col == c)
        if i.size < 2:
            continue
        d = np.diff(t[i])
        med = float(np.median(d)) if d.size else 0.0
        span = np.concatenate([[med], np.where(d > 3 * med, med, d)])
        times[i] = t[i] - 0.5 * span
    lag = float(np.median(t - times))
    msg = (
        f"to_flight: {100 * shared:.0f}% of the range stamps carry several anchors of one tag, so they are "
        f"log times (two-way ranging measures one anchor at a time): each range was placed at the midpoint "
        f"of its anchor's log interval ({1e3 * lag:.3g} ms before its stamp, median)"
    )
    return times, msg


def _position_fixes(T: int, steps: np.ndarray, ds: Dataset, sd: float, msgs: list):
    """The UWB system's positions as :class:`jaxnav.measurements.Readings` on a grid of T steps: of
    the tag, at :attr:`Dataset.lever_arm` in the body frame (the fix's ``aux``)."""
    import jax.numpy as jnp

    from jaxnav.measurements import Readings

    ok = steps >= 0
    value = np.zeros((T, 3))
    mask = np.zeros(T, bool)
    value[steps[ok]] = ds.uwb_pos[ok]
    mask[steps[ok]] = True
    cov = np.broadcast_to(np.eye(3) * sd**2, (T, 3, 3)).copy()
    lever = np.asarray(ds.lever_arm, float).reshape(3)
    msgs.append(
        f"to_flight: {int(mask.sum())} of {steps.shape[0]} UWB-system positions fused as position fixes "
        f"(1-σ {sd:g} m per axis) of the tag at lever arm {np.round(lever, 4).tolist()} m"
    )
    aux = np.broadcast_to(lever, (T, 3))
    return Readings(jnp.asarray(value), jnp.asarray(cov), jnp.asarray(mask), jnp.asarray(aux))


def to_flight(
    ds: Dataset, dtype=None, *, return_report: bool = False, placement: str = "stamp", positions_sd: float | None = None
):
    """Put a dataset on one time grid as a :class:`jaxnav.flight.Flight`.

    Gaps in the IMU log are bridged with held steps at its median rate
    (:func:`jaxnav.flight.bridge_imu_gaps`, ``Flight.imu_held``).  With ``placement="stamp"``
    (default) every range and height reading inside the IMU span keeps its own time: the grid holds
    the IMU stamps and the reading stamps (:func:`jaxnav.flight.reading_grid`, ``Flight.imu_step``),
    so none is dropped and each is predicted at its stamp; where the stamps are log times (ranges to
    several anchors under one stamp) each range's time is estimated from them first
    (:func:`logged_range_times`).  ``placement="nearest"`` puts each
    reading on the nearest IMU step instead, keeping one per (column, step) (the later one; the
    others are counted in the report): a grid of IMU steps only.  Truth positions are
    interpolated onto the grid with :func:`jaxnav.flight.interpolate_truth` and additionally marked
    invalid at steps farther than ``max(0.1 s, 5 × median truth step)`` from any truth sample
    (gaps).  With one tag the Flight has one range column per anchor and the lever arm
    :attr:`Dataset.lever_arm`; with several tags (``range_tag`` + ``meta["tags"]``) it has one
    column per (tag, anchor) pair, each with its own anchor position and lever arm (see
    :func:`range_columns`).

    Parameters
    ----------
    ds : the dataset (must have IMU).
    dtype : optional floating dtype for the Flight leaves (e.g. ``jnp.float32``).
    return_report : also return the list of messages this placement produced.
    placement : ``"stamp"`` or ``"nearest"`` (see above).
    positions_sd : fuse the UWB system's own positions (``uwb_positions.csv``) as 3-D position
        fixes (:data:`jaxnav.measurements.POSITION_FIX`, ``Flight.readings["position"]``) with
        this 1-σ per axis [m]; None (default): they stay for comparison only.

    Returns
    -------
    Flight, or ``(Flight, list[str])`` with ``return_report``.  The messages (readings outside the
    IMU span, readings merged by the nearest placement, truth gaps, lever-arm choice) are also
    appended to ``ds.report``.

    Raises
    ------
    InputError
        If the dataset has no IMU, or ``placement`` is unknown.
    """
    import jax.numpy as jnp

    from jaxnav.flight import Flight, bridge_imu_gaps, interpolate_truth, place_ranges, reading_grid, with_dtype

    if not ds.has_imu:
        raise _no_imu_error(Path(str((ds.meta or {}).get("name", "dataset"))), ds.meta or {})
    if placement not in PLACEMENTS:
        raise InputError(f"placement must be one of {list(PLACEMENTS)} (got {placement!r})", field="placement")
    msgs: list[str] = []
    t_imu, accel, gyro, held, bridged = bridge_imu_gaps(ds.imu_t, ds.accel, ds.gyro)
    msgs += [f"to_flight: {m}" for m in bridged]
    anchors, lever, col = _range_columns(ds, msgs)
    M = anchors.shape[0]
    has_h = ds.height_t is not None and ds.height_t.shape[0] > 0
    height = height_mask = imu_step = None
    fuse = positions_sd is not None and ds.uwb_pos_t is not None and ds.uwb_pos_t.shape[0] > 0
    if positions_sd is not None and not (np.isfinite(positions_sd) and positions_sd > 0):
        raise InputError(
            f"positions_sd must be a positive number of metres (got {positions_sd!r})", field="positions_sd"
        )
    if positions_sd is not None and not fuse:
        raise InputError(
            "positions_sd asks to fuse the UWB system's positions, but the dataset has no uwb_positions.csv",
            field="uwb_positions.csv",
        )
    fix_steps = None
    if placement == "stamp" and t_imu.shape[0] >= 2:
        range_t, logged = logged_range_times(ds.range_t, col, ds.range_tag)
        if logged:
            msgs.append(logged)
            # a range logged inside the IMU span stays inside it
            range_t = np.maximum(range_t, np.minimum(ds.range_t, t_imu[0]))
        streams = [(range_t, col)] + ([(ds.height_t, np.zeros(ds.height_t.shape[0], int))] if has_h else [])
        if fuse:
            streams.append((ds.uwb_pos_t, np.zeros(ds.uwb_pos_t.shape[0], int)))
        grid = reading_grid(t_imu, streams)
        if fuse:
            fix_steps = grid.steps[-1]
        t = grid.t
        accel, gyro = accel[grid.imu_index], gyro[grid.imu_index]
        held = None if held is None else held[grid.imu_index]
        ranges = np.zeros((t.shape[0], M))
        mask = np.zeros((t.shape[0], M), bool)
        ok = grid.steps[0] >= 0
        ranges[grid.steps[0][ok], col[ok]] = ds.range_m[ok]
        mask[grid.steps[0][ok], col[ok]] = True
        if has_h:
            okh = grid.steps[1] >= 0
            hv = np.zeros(t.shape[0])
            hv[grid.steps[1][okh]] = ds.height_m[okh]
            hm_ = np.zeros(t.shape[0], bool)
            hm_[grid.steps[1][okh]] = True
            height, height_mask = jnp.asarray(hv), jnp.asarray(hm_)
        if not grid.imu_step.all():
            imu_step = jnp.asarray(grid.imu_step)
        coll = 0
    else:
        t = t_imu
        ranges, mask, coll = place_ranges(t, ds.range_t, col, ds.range_m, M)
        if fuse:
            j = np.clip(np.searchsorted(t, ds.uwb_pos_t), 1, t.shape[0] - 1)
            j = np.where(np.abs(ds.uwb_pos_t - t[j - 1]) <= np.abs(t[j] - ds.uwb_pos_t), j - 1, j)
            fix_steps = np.where((ds.uwb_pos_t >= t[0]) & (ds.uwb_pos_t <= t[-1]), j, -1)
        if has_h:
            hv, hm_, hcoll = place_ranges(t, ds.height_t, np.zeros(ds.height_t.shape[0], int), ds.height_m, 1)
            height, height_mask = jnp.asarray(hv[:, 0]), jnp.asarray(hm_[:, 0])
            if hcoll:
                msgs.append(
                    f"to_flight: {hcoll} height reading(s) fell on an IMU step already holding one "
                    "(the later one was kept; placement='stamp' keeps every one)"
                )
    t_flight = t
    if dtype is not None and np.dtype(dtype).kind == "f" and t.shape[0] > 1:
        # a low-precision Flight cannot hold absolute stamps: re-base them to the first IMU stamp
        eps = float(np.finfo(np.dtype(dtype)).eps)
        step = float(np.median(np.diff(t_imu)))
        if np.abs(t).max() * eps > 1e-3 * step and t[0] != 0.0:
            t_flight = t - t[0]
            msgs.append(
                f"to_flight: IMU times re-based by {float(t[0])!r} s (t = 0 at the first IMU sample) so that "
                f"{np.dtype(dtype).name} resolves the {step * 1e3:.3g} ms step"
            )
        res = float(np.abs(t_flight).max()) * eps
        if res > 0.01 * step:
            msgs.append(
                f"to_flight: warning: {np.dtype(dtype).name} resolves t only to {res:.2g} s at the end of "
                f"the flight ({100 * res / step:.2g}% of the IMU step)"
            )
    half0 = 0.5 * (t_imu[1] - t_imu[0])
    half1 = 0.5 * (t_imu[-1] - t_imu[-2])
    rt_used = range_t if placement == "stamp" and t_imu.shape[0] >= 2 else ds.range_t
    outside = int(((rt_used < t_imu[0] - half0) | (rt_used > t_imu[-1] + half1)).sum())
    if outside:
        msgs.append(
            f"to_flight: {outside} of {ds.range_t.shape[0]} range(s) lie outside the IMU span "
            f"[{t_imu[0]:.3f}, {t_imu[-1]:.3f}] s and were left out"
        )
    if coll:
        msgs.append(
            f"to_flight: {coll} range(s) fell on an IMU step already holding a range to the same "
            "anchor (the later one was kept; placement='stamp' keeps every one)"
        )
    truth_pos = truth_valid = None
    if ds.truth_t is not None and ds.truth_t.shape[0] >= 1:
        if ds.truth_t.shape[0] == 1:
            truth_pos = np.repeat(ds.truth_pos, t.shape[0], axis=0)
            truth_valid = np.isclose(t, ds.truth_t[0])
        else:
            truth_pos, truth_valid = interpolate_truth(t, ds.truth_t, ds.truth_pos)
            gap = max(0.1, 5.0 * float(np.median(np.diff(ds.truth_t))))
            j = np.clip(np.searchsorted(ds.truth_t, t), 1, ds.truth_t.shape[0] - 1)
            near = np.minimum(np.abs(t - ds.truth_t[j - 1]), np.abs(ds.truth_t[j] - t))
            in_gap = truth_valid & (near > gap)
            if in_gap.any():
                msgs.append(
                    f"to_flight: {int(in_gap.sum())} step(s) lie in truth gaps > {gap:.3g} s "
                    "and are marked truth-invalid"
                )
            truth_valid = truth_valid & ~in_gap
    flight = Flight(
        t=jnp.asarray(t_flight),
        accel=jnp.asarray(accel),
        gyro=jnp.asarray(gyro),
        ranges=jnp.asarray(ranges),
        range_mask=jnp.asarray(mask),
        anchors=jnp.asarray(anchors),
        truth_pos=None if truth_pos is None else jnp.asarray(truth_pos),
        truth_valid=None if truth_valid is None else jnp.asarray(truth_valid),
        lever_arm=jnp.asarray(lever),
        height=height,
        height_mask=height_mask,
        imu_held=None if held is None else jnp.asarray(held),
        imu_step=imu_step,
        readings=None
        if fix_steps is None
        else {"position": _position_fixes(t.shape[0], fix_steps, ds, positions_sd, msgs)},
    )
    if dtype is not None:
        flight = with_dtype(flight, dtype)
    if ds.report is not None:
        ds.report.extend(msgs)
    return (flight, msgs) if return_report else flight


# ----------------------------------------------------------------------------------------------
# Human-readable summary (used by ``jaxnav convert``)


def _rate(t: np.ndarray) -> float:
    return float(1.0 / np.median(np.diff(t))) if t is not None and t.shape[0] > 1 else float("nan")


def summary(ds: Dataset) -> str:
    """One paragraph: durations, rates, anchors, ranges and every repair made."""
    parts = [f"{ds.name}"]
    src = (ds.meta or {}).get("source")
    if src:
        parts[0] += f" ({src})"
    parts[0] += ":"
    if ds.imu_t.shape[0]:
        d = np.diff(ds.imu_t)
        med = float(np.median(d))
        n_gap = int((d > 5 * med).sum())
        s = f"IMU {ds.imu_t.shape[0]} samples over {ds.imu_t[-1] - ds.imu_t[0]:.2f} s ({1 / med:.1f} Hz median"
        s += f", {n_gap} gap(s) > {5 * med * 1e3:.0f} ms, max {d.max() * 1e3:.0f} ms)" if n_gap else ")"
        parts.append(s + ";")
    else:
        parts.append("no IMU (no INS run possible);")
    parts.append(f"{ds.n_anchors} anchors ({', '.join(ds.anchor_ids.tolist())});")
    if ds.range_t.shape[0]:
        span = max(ds.range_t[-1] - ds.range_t[0], 1e-9)
        per = np.bincount(ds.range_anchor, minlength=ds.n_anchors)
        s = (
            f"{ds.range_t.shape[0]} ranges over {span:.2f} s ({ds.range_t.shape[0] / span:.1f} Hz total, "
            f"{per.min()}–{per.max()} per anchor"
        )
        if ds.range_tag is not None:
            s += f", tags {', '.join(np.unique(ds.range_tag).tolist())}"
        parts.append(s + ");")
    if ds.truth_t is not None:
        parts.append(
            f"truth {ds.truth_t.shape[0]} samples at {_rate(ds.truth_t):.0f} Hz"
            f"{' with attitude' if ds.truth_quat is not None else ' (position only)'};"
        )
    if ds.height_t is not None:
        parts.append(f"height {ds.height_t.shape[0]} samples at {_rate(ds.height_t):.0f} Hz;")
    if ds.uwb_pos_t is not None:
        parts.append(f"UWB-system positions {ds.uwb_pos_t.shape[0]} samples at {_rate(ds.uwb_pos_t):.0f} Hz;")
    parts.append(f"lever arm {np.round(ds.lever_arm, 4).tolist()} m.")
    rep = list(ds.report or [])
    parts.append("Repairs/notes: " + ("; ".join(rep) + "." if rep else "none."))
    return " ".join(parts)
