"""IMU CSV files: header ``t,ax,ay,az,gx,gy,gz`` (s, specific force m/s², angular rate rad/s).

Also the IMU plausibility checks shared with :mod:`jaxnav.io.dataset` (units of the sensors, the
clock).  :func:`read_imu_csv` is the *strict* reader of the single-file tools (``jaxnav allan``,
``jaxnav denoise``): it repairs nothing — a NaN, an out-of-order or repeated stamp, a unit that
looks wrong or a clock jump is an :class:`~jaxnav.errors.InputError` naming the line and the fix.
The dataset reader (:func:`jaxnav.io.dataset.read_dataset`) applies the same checks but repairs
what can be repaired, and reports it.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import NamedTuple, Optional, Sequence

import numpy as np

from jaxnav.errors import InputError

IMU_COLUMNS = ("t", "ax", "ay", "az", "gx", "gy", "gz")

#: Standard gravity [m/s²].
G0 = 9.80665
#: Median ``|accel|`` [m/s²] accepted as specific force in m/s² (gravity plus flight dynamics).
ACCEL_MS2_BAND = (5.0, 30.0)
#: Median ``|accel|`` band that means the file is in units of g (≈ 1 at rest).
ACCEL_G_BAND = (0.3, 3.0)
#: Median ``|accel|`` band that means milli-g (≈ 1000 at rest).
ACCEL_MG_BAND = (300.0, 3000.0)
#: Below this median ``|accel|`` [m/s²] the accelerometer shows no gravity (gravity removed / dead).
ACCEL_NO_GRAVITY = 0.3
#: The usual MEMS gyro full scale, ±2000 °/s = 34.9 rad/s: a rad/s reading cannot exceed it.
GYRO_FULL_SCALE_RADS = 35.0
#: Median ``|gyro|`` [rad/s] above which a recording is taken to be in deg/s (1.6 rev/s sustained).
GYRO_MEDIAN_MAX_RADS = 10.0
#: Components beyond these are corrupt rows (≈ 200 g, ≈ 5700 °/s).
MAX_ACCEL_MS2 = 2000.0
MAX_GYRO_RADS = 100.0
#: A backward IMU time step larger than this [s] is a clock reset / joined recordings: an error.
MAX_BACKWARD_S = 0.5
#: A forward IMU gap larger than this [s] cannot be bridged by dead reckoning: an error.
MAX_IMU_GAP_S = 10.0
#: A forward IMU gap larger than max(this [s], GAP_REPORT_STEPS × median step) is reported.
GAP_REPORT_S = 0.25
GAP_REPORT_STEPS = 20.0
#: The median IMU step may not exceed this [s] (an IMU slower than 1 Hz: time not in seconds).
MAX_MEDIAN_STEP_S = 1.0
#: Time stamps above this [s] are absolute (Unix epoch, after 1973).
EPOCH_S = 1e8


class ImuData(NamedTuple):
    """IMU samples as NumPy arrays: ``t`` (N,) s, ``accel`` (N, 3) m/s², ``gyro`` (N, 3) rad/s."""

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray


# ----------------------------------------------------------------------------------------------
# shared plausibility checks (used by read_imu_csv and by jaxnav.io.dataset)


def imu_unit_stats(accel: np.ndarray, gyro: np.ndarray) -> dict:
    """Statistics the unit checks read: median ``|accel|`` [file units] and ``|gyro|`` median / 95th pct."""
    a = np.linalg.norm(np.asarray(accel, float), axis=1)
    w = np.linalg.norm(np.asarray(gyro, float), axis=1)
    with np.errstate(all="ignore"):
        return {
            "accel_median": float(np.median(a)) if a.size else float("nan"),
            "gyro_median": float(np.median(w)) if w.size else float("nan"),
            "gyro_p95": float(np.percentile(w, 95)) if w.size else float("nan"),
        }


def accel_unit_problem(accel: np.ndarray) -> Optional[tuple[str, str]]:
    """``(kind, message)`` if the accelerometer is not in m/s² with gravity, else None.

    ``kind`` is ``"g"`` or ``"mg"`` (a unit error: convert), ``"no_gravity"`` or ``"implausible"``
    (warnings: the data may be gravity-compensated, dead or very dynamic).
    """
    g = imu_unit_stats(accel, np.zeros_like(accel))["accel_median"]
    if not math.isfinite(g):
        return None
    if ACCEL_G_BAND[0] <= g < ACCEL_G_BAND[1]:
        return "g", (
            f"median |accel| is {g:.4g}, which is gravity in units of g (at rest it reads 1); "
            f"accel must be m/s²: multiply ax,ay,az by {G0}"
        )
    if ACCEL_MG_BAND[0] <= g < ACCEL_MG_BAND[1]:
        return "mg", (
            f"median |accel| is {g:.4g}, which is gravity in milli-g (at rest it reads 1000); "
            f"accel must be m/s²: multiply ax,ay,az by {G0 / 1000}"
        )
    if g < ACCEL_NO_GRAVITY:
        return "no_gravity", (
            f"median |accel| is {g:.3g} m/s²: the accelerometer shows no gravity "
            "(gravity removed, or a dead sensor); the INS needs specific force including gravity"
        )
    if not (ACCEL_MS2_BAND[0] <= g <= ACCEL_MS2_BAND[1]):
        return "implausible", (
            f"median |accel| is {g:.3g} m/s², far from gravity (9.81); check the accelerometer units"
        )
    return None


def gyro_unit_problem(gyro: np.ndarray) -> Optional[str]:
    """A message if the gyro looks like deg/s (rate statistics), else None.

    deg/s is diagnosed when the median ``|gyro|`` exceeds ``GYRO_MEDIAN_MAX_RADS`` or the 95th
    percentile exceeds the MEMS full scale ``GYRO_FULL_SCALE_RADS`` (no rad/s gyro can read
    that).  A slow recording in deg/s (``|gyro|`` of a few deg/s) cannot be told from rad/s by rates.
    """
    s = imu_unit_stats(np.zeros_like(gyro), gyro)
    w50, w95 = s["gyro_median"], s["gyro_p95"]
    if not (math.isfinite(w50) and math.isfinite(w95)):
        return None
    if w50 > GYRO_MEDIAN_MAX_RADS or w95 > GYRO_FULL_SCALE_RADS:
        return (
            f"|gyro| median {w50:.3g}, 95th percentile {w95:.3g}: beyond what a gyro in rad/s reads "
            f"(full scale ~{GYRO_FULL_SCALE_RADS:g} rad/s), so this looks like deg/s; gyro must be rad/s: "
            "multiply gx,gy,gz by pi/180 = 0.0174533"
        )
    return None


def implausible_imu_rows(accel: np.ndarray, gyro: np.ndarray) -> np.ndarray:
    """(N,) bool: rows with a component beyond ``MAX_ACCEL_MS2`` / ``MAX_GYRO_RADS`` (corrupt)."""
    return (np.abs(accel) > MAX_ACCEL_MS2).any(axis=1) | (np.abs(gyro) > MAX_GYRO_RADS).any(axis=1)


def backward_jump(t: np.ndarray, min_rows: int = 2) -> Optional[tuple[int, float, int]]:
    """The first clock reset in file order: ``(i, size, n)`` where ``t[i] < t[i-1] - MAX_BACKWARD_S``
    and ``n >= min_rows`` rows from ``i`` on lie that far before ``t[i-1]`` (the clock carried on
    from the earlier time).  A single stray row is out of order, not a reset: None."""
    t = np.asarray(t, float)
    d = np.diff(t)
    for k in np.flatnonzero(d < -MAX_BACKWARD_S):
        i = int(k) + 1
        n = int((t[i:] < t[i - 1] - MAX_BACKWARD_S).sum())
        if n >= min_rows:
            return i, float(-d[k]), n
    return None


def time_unit_hint(median_step: float) -> str:
    """Which unit makes a median IMU step of ``median_step`` a plausible 1 Hz–5 kHz rate."""
    for unit, f in (("milliseconds", 1e-3), ("microseconds", 1e-6), ("nanoseconds", 1e-9)):
        if 1.0 / 5000.0 <= median_step * f <= 1.0:
            return f"; they look like {unit} (divide t by {1 / f:g})"
    return ""


def clock_problems(t: np.ndarray) -> tuple[Optional[tuple[str, int]], list[tuple[str, int]]]:
    """Checks of a sorted, de-duplicated IMU clock.

    Returns ``(error, notes)``: ``error`` is ``(message, row index)`` for a median step over
    ``MAX_MEDIAN_STEP_S`` (time not in seconds) or a forward gap over ``MAX_IMU_GAP_S`` (a clock
    jump), else None; ``notes`` lists ``(message, row index)`` for gaps worth reporting.
    """
    t = np.asarray(t, float)
    if t.shape[0] < 2:
        return None, []
    d = np.diff(t)
    med = float(np.median(d))
    if med > MAX_MEDIAN_STEP_S:
        return (
            f"median IMU time step is {med:.4g} s ({1 / med:.3g} Hz); time stamps must be in "
            f"seconds{time_unit_hint(med)}",
            1,
        ), []
    big = np.flatnonzero(d > MAX_IMU_GAP_S)
    if big.size:
        i = int(big[0])
        return (
            f"IMU time jumps forward by {d[i]:.6g} s (t={float(t[i])!r} to t={float(t[i + 1])!r}; median step "
            f"{med * 1e3:.3g} ms): the clock jumped or recordings were joined, and the INS cannot "
            "dead-reckon across it; split the recording there into two datasets or fix the time stamps",
            i + 1,
        ), []
    thr = max(GAP_REPORT_S, GAP_REPORT_STEPS * med)
    gaps = np.flatnonzero(d > thr)
    notes = []
    if gaps.size:
        j = int(gaps[np.argmax(d[gaps])])
        notes.append(
            (
                f"warning: {gaps.size} IMU gap(s) longer than {thr:.3g} s (largest {d[j]:.4g} s, "
                f"after t={float(t[j])!r}); to_flight bridges each with held steps at the IMU rate",
                j + 1,
            )
        )
    return None, notes


def epoch_note(t0: float) -> str:
    """`` (absolute Unix time, YYYY-MM-DDTHH:MM:SSZ)`` for an absolute stamp, else ``""``."""
    if not (EPOCH_S <= t0 < 4.2e9):
        return ""
    import datetime

    d = datetime.datetime.fromtimestamp(t0, tz=datetime.timezone.utc)
    return f" (absolute Unix time, {d:%Y-%m-%dT%H:%M:%SZ})"


# ----------------------------------------------------------------------------------------------
# the strict reader


def header_hint(header: list, required: Sequence[str] = ()) -> str:
    """Why a header lacks its ``required`` columns, as a clause to append to the error: the file
    is not comma-separated (e.g. a spreadsheet's export with ``;`` between fields and ``,`` as the
    decimal mark), or the names differ in case.  Empty when neither applies."""
    lower = [h.lower() for h in header]
    if required and all(c in lower for c in required):
        return "; column names are lower case"
    if len(header) != 1:
        return ""
    for sep, name in ((";", "';'"), ("\t", "tab"), ("|", "'|'"), (" ", "space")):
        if sep in header[0].strip():
            return (
                f"; the file separates fields with {name}, but jaxnav reads comma-separated values: "
                "save it as CSV with ',' between fields and '.' as the decimal mark"
            )
    return ""


def read_imu_csv(path: str | Path) -> ImuData:
    """Read and validate an IMU CSV strictly (no repairs).

    Raises :class:`jaxnav.errors.InputError` naming the file, the line/column and the fix for: a
    missing file, a missing column, an empty file, a non-UTF-8 file, a short row, a non-numeric or
    non-finite value, rows out of time order (a backward jump of more than ``MAX_BACKWARD_S`` is
    called a clock reset), a repeated time stamp, a median step over 1 s (time not in seconds),
    a forward gap over ``MAX_IMU_GAP_S``, an accelerometer in g / milli-g, a gyro in deg/s, and
    values beyond ``MAX_ACCEL_MS2`` / ``MAX_GYRO_RADS``.
    """
    path = Path(path)
    spec = ",".join(IMU_COLUMNS)
    if path.is_dir():
        raise InputError("is a directory, not a file; give the path of a CSV with header " + spec, path)
    if not path.is_file():
        raise InputError("file not found; give the path of a CSV with header " + spec, path)
    rows: list[list[float]] = []
    lines: list[int] = []
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = None
            for row in reader:
                if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                    continue
                if header is None:
                    header = [h.strip() for h in row]
                    missing = [c for c in IMU_COLUMNS if c not in header]
                    if missing:
                        raise InputError(
                            f"missing column(s) {','.join(missing)}; the header must contain "
                            + spec
                            + header_hint(header, IMU_COLUMNS),
                            path,
                            f"line {reader.line_num}, header",
                        )
                    cols = [header.index(c) for c in IMU_COLUMNS]
                    continue
                try:
                    rows.append([float(row[c]) for c in cols])
                except IndexError:
                    raise InputError(
                        f"row has {len(row)} field(s) but the header has {len(header)}; every row "
                        "needs t and 6 numbers",
                        path,
                        f"line {reader.line_num}",
                    ) from None
                except ValueError:
                    bad = next((IMU_COLUMNS[k] for k, c in enumerate(cols) if not _isfloat(row[c])), "?")
                    raise InputError(
                        "non-numeric value; write a number in every column",
                        path,
                        f"line {reader.line_num}, column {bad}",
                    ) from None
                lines.append(reader.line_num)
    except UnicodeDecodeError as exc:
        raise InputError(
            f"not a UTF-8 text file (byte {exc.start}); save it as plain UTF-8 CSV with header {spec}", path
        ) from None
    except (csv.Error, OSError) as exc:
        raise InputError(f"unreadable CSV ({' '.join(str(exc).split())}); expected header {spec}", path) from None
    if header is None:
        raise InputError("file is empty; expected header " + spec, path)
    if not rows:
        raise InputError("no data rows after the header", path)
    a = np.asarray(rows, dtype=float)
    ln = np.asarray(lines)
    bad = ~np.isfinite(a)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InputError(
            f"non-finite value ({a[r, c]}) in {int(bad.any(axis=1).sum())} row(s); remove or repair them",
            path,
            f"line {ln[r]}, column {IMU_COLUMNS[c]}",
        )
    t = a[:, 0]
    jump = backward_jump(t)
    if jump is not None:
        i, size, _ = jump
        raise InputError(
            f"time goes back by {size:.6g} s (t={float(t[i])!r} after t={float(t[i - 1])!r} on line {ln[i - 1]}): "
            "the clock was reset or two recordings were joined; split the file there or fix the "
            "time stamps",
            path,
            f"line {ln[i]}, column t",
        )
    d = np.diff(t)
    if (d < 0).any():
        i = int(np.flatnonzero(d < 0)[0]) + 1
        raise InputError(
            f"rows out of time order (t={float(t[i])!r} after t={float(t[i - 1])!r}); sort the file by t",
            path,
            f"line {ln[i]}, column t",
        )
    dup = np.flatnonzero(d == 0)
    if dup.size:
        i = int(dup[0]) + 1
        raise InputError(
            f"{dup.size} duplicate time stamp(s), first t={float(t[i])!r} (also on line {ln[i - 1]}); de-duplicate the rows",
            path,
            f"line {ln[i]}, column t",
        )
    err, _ = clock_problems(t)
    if err is not None:
        raise InputError(err[0], path, f"line {ln[err[1]]}, column t")
    acc, gyr = a[:, 1:4], a[:, 4:7]
    prob = accel_unit_problem(acc)
    if prob is not None and prob[0] in ("g", "mg"):
        raise InputError(prob[1], path, "columns ax,ay,az")
    msg = gyro_unit_problem(gyr)
    if msg is not None:
        raise InputError(msg, path, "columns gx,gy,gz")
    absurd = implausible_imu_rows(acc, gyr)
    if absurd.any():
        i = int(np.flatnonzero(absurd)[0])
        raise InputError(
            f"{int(absurd.sum())} row(s) with |accel| > {MAX_ACCEL_MS2:g} m/s² or |gyro| > "
            f"{MAX_GYRO_RADS:g} rad/s (corrupt rows); remove or repair them",
            path,
            f"line {ln[i]}",
        )
    return ImuData(t, acc, gyr)


def _isfloat(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def write_imu_csv(path: str | Path, t, accel, gyro) -> None:
    """Write an IMU CSV with header ``t,ax,ay,az,gx,gy,gz`` at full float precision."""
    data = np.column_stack([np.asarray(t, float), np.asarray(accel, float), np.asarray(gyro, float)])
    np.savetxt(path, data, delimiter=",", header=",".join(IMU_COLUMNS), comments="", fmt="%.17g")
