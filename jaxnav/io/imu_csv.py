"""IMU CSV files: header ``t,ax,ay,az,gx,gy,gz`` (s, specific force m/s², angular rate rad/s)."""
from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxnav.errors import InputError

IMU_COLUMNS = ("t", "ax", "ay", "az", "gx", "gy", "gz")


class ImuData(NamedTuple):
    """IMU samples as NumPy arrays: ``t`` (N,) s, ``accel`` (N, 3) m/s², ``gyro`` (N, 3) rad/s."""

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray


def read_imu_csv(path: str | Path) -> ImuData:
    """Read and validate an IMU CSV.

    Rows are sorted by time; exact duplicate time stamps are rejected with the row numbers (the
    caller decides, never this reader silently).  Raises :class:`jaxnav.errors.InputError` naming
    the file, the column and the fix for missing files/columns, empty files, non-numeric or
    non-finite values.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found; give the path of a CSV with header " + ",".join(IMU_COLUMNS), path)
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError("file is empty; expected header " + ",".join(IMU_COLUMNS), path) from None
        header = [h.strip() for h in header]
        missing = [c for c in IMU_COLUMNS if c not in header]
        if missing:
            raise InputError(
                f"missing column(s) {','.join(missing)}; the header must contain " + ",".join(IMU_COLUMNS),
                path,
                "header",
            )
        cols = [header.index(c) for c in IMU_COLUMNS]
        rows = []
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            try:
                rows.append([float(row[c]) for c in cols])
            except (ValueError, IndexError):
                raise InputError(
                    "non-numeric or missing value; every row needs 7 numbers", path, f"row {lineno}"
                ) from None
    if not rows:
        raise InputError("no data rows after the header", path)
    a = np.asarray(rows, dtype=float)
    bad = ~np.isfinite(a)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InputError(
            f"non-finite value ({a[r, c]}) in {int(bad.any(axis=1).sum())} row(s); remove or repair them",
            path,
            f"row {r + 2}, column {IMU_COLUMNS[c]}",
        )
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    dup = np.flatnonzero(np.diff(a[:, 0]) <= 0)
    if dup.size:
        raise InputError(
            f"{dup.size} duplicate time stamp(s), first t={a[dup[0], 0]!r}; de-duplicate the rows",
            path,
            "column t",
        )
    return ImuData(a[:, 0], a[:, 1:4], a[:, 4:7])


def write_imu_csv(path: str | Path, t, accel, gyro) -> None:
    """Write an IMU CSV with header ``t,ax,ay,az,gx,gy,gz`` at full float precision."""
    data = np.column_stack([np.asarray(t, float), np.asarray(accel, float), np.asarray(gyro, float)])
    np.savetxt(path, data, delimiter=",", header=",".join(IMU_COLUMNS), comments="", fmt="%.17g")
