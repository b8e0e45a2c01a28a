"""Trajectories in the TUM RGB-D format, the plain-text format that ``evo`` reads.

One pose per line, space separated::

    timestamp tx ty tz qx qy qz qw

timestamp in seconds, position in metres, and the unit quaternion of the body → navigation
rotation with the **scalar last** (TUM's order; jaxnav's quaternions are scalar first, so the
writer reorders).  Lines starting with ``#`` are comments.  ``evo_ape tum truth.tum est.tum``
associates poses by timestamp (``--t_max_diff``, default 10 ms) and, without ``-a``/``-s``, applies
no alignment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxnav.errors import InputError


def write_tum(path, t, position, quat_wxyz=None, valid=None, header: str | None = None) -> Path:
    """Write a trajectory as a TUM file.

    Parameters
    ----------
    path : output file.
    t : (T,) timestamps [s] (strictly increasing where valid).
    position : (T, 3) [m].
    quat_wxyz : (T, 4) body → navigation unit quaternions, scalar first (normalised here); None
        writes the identity (a position-only trajectory, e.g. multilateration or truth without
        attitude).
    valid : (T,) bool, rows to write (default: every row with a finite pose).
    header : optional comment line(s) written first, each prefixed by ``#``.

    Returns the path.  Rows with a non-finite pose are never written.
    """
    t = np.asarray(t, float).reshape(-1)
    p = np.asarray(position, float).reshape(t.shape[0], 3)
    if quat_wxyz is None:
        q = np.tile([1.0, 0.0, 0.0, 0.0], (t.shape[0], 1))
    else:
        q = np.asarray(quat_wxyz, float).reshape(t.shape[0], 4)
        n = np.linalg.norm(q, axis=1, keepdims=True)
        q = q / np.where(n > 0, n, 1.0)
    keep = np.ones(t.shape[0], bool) if valid is None else np.asarray(valid, bool).copy()
    keep &= np.isfinite(t) & np.isfinite(p).all(1) & np.isfinite(q).all(1)
    if quat_wxyz is not None:
        keep &= n[:, 0] > 0
    rows = np.column_stack([t, p, q[:, 1:], q[:, :1]])[keep]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        if header:
            for line in str(header).splitlines():
                f.write(f"# {line}\n")
        np.savetxt(f, rows, fmt=["%.6f"] + ["%.6f"] * 3 + ["%.9f"] * 4)
    return path


def read_tum(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM file: ``(t (K,), position (K, 3), quat_wxyz (K, 4))``.

    Raises :class:`~jaxnav.errors.InputError` naming the file and the line for a row that does not
    have 8 numbers.
    """
    path = Path(path)
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            vals = []
        if len(vals) != 8:
            raise InputError(f"line {i}: expected 8 numbers 't x y z qx qy qz qw', got {s[:60]!r}", path)
        rows.append(vals)
    a = np.asarray(rows, float).reshape(-1, 8)
    return a[:, 0], a[:, 1:4], np.column_stack([a[:, 7], a[:, 4:7]])
