"""Convert an AER1513 Crazyflie flight (MATLAB .mat, github msorocky/AER1513_Project) to the canonical layout.

The .mat holds (see ``shared/data/aer1513_crazyflie_twr/PROVENANCE.md``):

* ``imu`` (N, 6), ``t_imu`` (N, 1): accelerometer in **g** (→ × 9.80665 m/s²), gyro in **deg/s**
  (→ rad/s), body frame z up, specific force;
* ``uwb1`` / ``uwb2`` (N, 4) with their own ``t_uwb1`` / ``t_uwb2``: two-way-ranging distances [m]
  to anchors 1–4 and 5–8 (two separate log packets, not simultaneous);
* ``anchor_pos`` (3, 8): anchor positions in the Vicon frame [m], columns = anchors 1..8;
* ``pos_vicon`` (N, 3), ``t_vicon``: Vicon position [m], ~200 Hz, **no attitude**;
* ``flowdeck`` (N, 3), ``t_flow``: column 3 is the ToF z-ranger height [m] → ``height.csv``.

All streams share one time base (t = 0 at log start).  The Crazyflie log stamps repeat some
packets verbatim; sorting and de-duplication are done (and reported) by
:func:`jaxnav.io.dataset.make_dataset`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from jaxnav.errors import InputError
from jaxnav.io.dataset import Dataset, make_dataset, write_dataset

#: Standard gravity [m/s²] used to convert the accelerometer from g.
G0 = 9.80665
REQUIRED = ("anchor_pos", "imu", "t_imu", "uwb1", "t_uwb1", "uwb2", "t_uwb2", "pos_vicon", "t_vicon")


def _numeric(m: dict, name: str, path: Path) -> np.ndarray:
    """``m[name]`` as a real float array; InputError for cells, structs, strings or complex data."""
    v = m[name]
    if isinstance(v, np.ndarray) and v.dtype.kind == "c":
        raise InputError(f"variable holds complex numbers ({v.dtype}); expected a real matrix", path, name)
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        kind = getattr(v, "dtype", type(v).__name__)
        raise InputError(f"variable is not a numeric matrix ({kind}); expected real numbers", path, name) from None


def _var(m: dict, name: str, path: Path, cols: int | None = None) -> np.ndarray:
    if name not in m:
        raise InputError(f"variable {name!r} missing; an AER1513 .mat must hold {', '.join(REQUIRED)}", path, name)
    a = _numeric(m, name, path)
    if cols is not None:
        if a.ndim != 2 or a.shape[1] != cols:
            raise InputError(f"expected an N×{cols} matrix, got shape {a.shape}", path, name)
    else:
        a = a.reshape(-1)
    return a


def _stamps(m: dict, tname: str, dname: str, path: Path, cols: int) -> tuple[np.ndarray, np.ndarray]:
    t = _var(m, tname, path)
    x = _var(m, dname, path, cols)
    if t.shape[0] != x.shape[0]:
        raise InputError(f"{tname} has {t.shape[0]} rows but {dname} has {x.shape[0]}; they must match", path, tname)
    return t, x


def convert_aer1513(src: str | Path, out_dir: str | Path, *, name: str | None = None) -> Dataset:
    """Convert one AER1513 .mat flight and write the canonical dataset to ``out_dir``.

    Parameters
    ----------
    src : path of the ``.mat`` file.
    out_dir : output directory (created; canonical files in it are replaced).
    name : dataset name for ``meta.json`` (default: the file stem).

    Returns
    -------
    Dataset
        The converted dataset; ``report`` lists every repair (duplicate packets, sorting).

    Raises
    ------
    InputError
        If the file is missing, not a MAT-file (or truncated), or lacks/misshapes a required variable
        (or it is not numeric); and every rule of :func:`jaxnav.io.dataset.make_dataset`.
    """
    import scipy.io

    path = Path(src)
    if not path.is_file():
        raise InputError("file not found; give an AER1513 flight .mat (e.g. circle_xy.mat)", path)
    if Path(out_dir).resolve() == path.parent.resolve():
        raise InputError("output directory is the source folder; choose a new folder", out_dir)
    report: list[str] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = scipy.io.loadmat(str(path))
    except NotImplementedError:  # MATLAB v7.3 files are HDF5
        raise InputError(
            "MATLAB v7.3 (HDF5) .mat files are not supported; re-save it in MATLAB with save(..., '-v7')", path
        ) from None
    except Exception as exc:  # scipy raises ValueError/TypeError/OSError/… for non-MAT or truncated input
        detail = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
        raise InputError(
            f"not a readable MATLAB .mat file, or truncated ({detail}); re-export or re-download it", path
        ) from None
    for w in caught:
        report.append(f"{path.name}: scipy.io.loadmat warning: {' '.join(str(w.message).split())[:200]}")
    name = name or path.stem
    label = path.name

    _var(m, "anchor_pos", path)
    anchor_pos = _numeric(m, "anchor_pos", path)
    if anchor_pos.shape != (3, 8):
        raise InputError(f"expected a 3×8 matrix (x,y,z × anchors 1..8), got {anchor_pos.shape}", path, "anchor_pos")
    anchor_ids = [str(i) for i in range(1, 9)]

    t_imu, imu = _stamps(m, "t_imu", "imu", path, 6)
    with np.errstate(all="ignore"):  # corrupt huge values become inf, dropped by make_dataset
        accel = imu[:, 0:3] * G0
        gyro = np.deg2rad(imu[:, 3:6])

    # ranges: one row per (packet, column); uwb1 → anchors 1..4, uwb2 → anchors 5..8
    rt, ra, rr, rows = [], [], [], []
    for block, first in (("uwb1", 1), ("uwb2", 5)):
        t, x = _stamps(m, f"t_{block}", block, path, 4)
        for j in range(4):
            rt.append(t)
            ra.append(np.full(t.shape[0], str(first + j)))
            rr.append(x[:, j])
            rows.append(np.arange(1, t.shape[0] + 1))
    # (backward time steps are counted per anchor by make_dataset, i.e. per log stream)
    range_t = np.concatenate(rt)
    range_a = np.concatenate(ra)
    range_m = np.concatenate(rr)
    range_rows = np.concatenate(rows)

    t_vicon, pos_vicon = _stamps(m, "t_vicon", "pos_vicon", path, 3)

    height_t = height_m = None
    if "flowdeck" in m and "t_flow" in m:
        height_t, flow = _stamps(m, "t_flow", "flowdeck", path, 3)
        height_m = flow[:, 2]

    meta = {
        "name": name,
        "source": f"AER1513 Crazyflie .mat ({label}; github msorocky/AER1513_Project)",
        "lever_arm": [0.0, 0.0, 0.0],
        "notes": [
            "accel converted from g (x 9.80665 m/s^2), gyro from deg/s to rad/s; body frame z up, specific force",
            "uwb1 columns = anchors 1-4, uwb2 columns = anchors 5-8 (separate packets with their own stamps)",
            "truth is Vicon position only (no attitude); Vicon frame = navigation frame",
            "lever arm Vicon marker -> UWB antenna unknown (a few cm on a Crazyflie): set to zero",
            "UWB reads ~0.2-0.35 m short on most anchors (per-anchor bias -0.39..+0.02 m); UWB-Vicon lag <= 0.1 s",
            "height.csv = flowdeck column 3 (ToF z-ranger) [m]",
        ],
        "time_offsets": {"applied_s": 0.0, "note": "all streams share the log time base (t = 0 at log start)"},
        "units_conversion": {"accel": "g * 9.80665", "gyro": "deg/s * pi/180"},
    }
    ds = make_dataset(
        anchor_ids,
        anchor_pos.T,
        t_imu,
        accel,
        gyro,
        range_t,
        range_a,
        range_m,
        truth_t=t_vicon,
        truth_pos=pos_vicon,
        height_t=height_t,
        height_m=height_m,
        meta=meta,
        report=report,
        labels={
            "imu": f"{label}: imu",
            "ranges": f"{label}: uwb1/uwb2",
            "anchors": f"{label}: anchor_pos",
            "truth": f"{label}: pos_vicon",
            "height": f"{label}: flowdeck",
            "meta": label,
        },
        rows={"ranges": range_rows},
    )
    write_dataset(ds, out_dir)
    return ds
