"""Convert one robot of a MILUV experiment (decargroup/miluv CSV layout) to the canonical layout.

Inputs (see ``shared/data/miluv_*/PROVENANCE.md``), for robot ``R`` (``ifo001``…) of experiment ``E``:

* ``…/E/R/imu_px4.csv``: ``timestamp, angular_velocity.{x,y,z}`` [rad/s],
  ``linear_acceleration.{x,y,z}`` [m/s²] (PX4 IMU, body frame z up, specific force, ~250 Hz);
* ``…/E/R/mocap.csv``: ``timestamp, pose.position.{x,y,z}`` [m], ``pose.orientation.{x,y,z,w}``
  (body → Vicon) — written to ``truth.csv`` as ``qw,qx,qy,qz``;
* ``…/E/R/uwb_range.csv``: DS-TWR rows; only rows between one of the robot's tags (ids 10, 11 for
  ifo001, 20, 21 for ifo002, …) and an anchor (ids of the constellation, 0–5) are kept, with the
  calibrated ``range`` column; robot-to-robot rows are counted and left out
  (:func:`miluv_peer_ranges` reads them, for :mod:`jaxnav.cooperative`);
* ``…/E/R/height.csv``: ``timestamp, range`` [m] downward laser → ``height = range − bias``;
* ``config/uwb/anchors.yaml`` (constellation from ``config/experiments.csv``, default ``"0"``),
  ``config/uwb/tags.yaml`` (per-tag lever arms, body frame), ``config/height/bias.yaml``.

All ``timestamp`` columns are seconds on the experiment's shared time base (``E/timeshift.yaml``
gives its Unix epoch); they are kept as they are, so the robots of one experiment stay aligned.

Multi-tag robots: ``ranges.csv`` gets a ``tag`` column and ``meta.json["tags"]`` maps each tag id to
its lever arm; ``meta.json["lever_arm"]`` is their mean (what a single-lever-arm Flight uses).

The config files are a small YAML subset (nested ``key: value`` maps of quoted scalars, comments);
they are read with :func:`parse_simple_yaml`, so PyYAML is not needed.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import Any

import numpy as np

from jaxnav.errors import InputError
from jaxnav.io.dataset import Dataset, make_dataset, write_dataset

IMU_COLS = (
    "timestamp",
    "linear_acceleration.x",
    "linear_acceleration.y",
    "linear_acceleration.z",
    "angular_velocity.x",
    "angular_velocity.y",
    "angular_velocity.z",
)
MOCAP_COLS = (
    "timestamp",
    "pose.position.x",
    "pose.position.y",
    "pose.position.z",
    "pose.orientation.x",
    "pose.orientation.y",
    "pose.orientation.z",
    "pose.orientation.w",
)
UWB_COLS = ("timestamp", "range", "from_id", "to_id")
HEIGHT_COLS = ("timestamp", "range")


# ----------------------------------------------------------------------------------------------
# minimal YAML


def _unquote(s: str) -> str:
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'":
        return s[1:-1]
    return s


def parse_simple_yaml(path: str | Path) -> dict:
    """Parse the YAML subset of the MILUV config files into nested dicts of strings.

    Supports ``key: value`` and ``key:`` (opening a nested block by indentation), quoted or bare
    keys and scalars, ``#`` comments, and a block whose only content is one scalar line
    (``ifo001:\\n  "-0.0924"`` → ``{"ifo001": "-0.0924"}``).  Values stay strings.

    Raises
    ------
    InputError
        On a missing file or a line outside this subset (naming the line).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("config file not found; point --config at the MILUV config/ folder", path)
    root: dict = {}
    stack: list[tuple[int, Any]] = [(-1, root)]  # (indent, container); a pending key holds None
    pending: list = [None]  # (parent dict, key) of the last "key:" line awaiting a block
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", path) from None
    except OSError as exc:
        raise InputError(f"cannot read the config file ({exc.strerror or exc})", path) from None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split(" #")[0] if not raw.lstrip().startswith("#") else ""
        if not line.strip():
            continue
        if "\t" in line[: len(line) - len(line.lstrip())]:
            raise InputError("tab indentation; indent YAML with spaces", path, f"line {lineno}")
        indent = len(line) - len(line.lstrip())
        body = line.strip()
        m = re.fullmatch(r"(\"[^\"]*\"|'[^']*'|[^:\"']+?)\s*:(?:\s+(.*))?", body)
        while stack and indent <= stack[-1][0]:
            stack.pop()
        parent = stack[-1][1]
        if body.startswith("- ") or body == "-" or body[0] in "{[&*!|>":
            raise InputError(
                f"unsupported YAML line {body!r} (lists, flow maps, anchors and block "
                "scalars are not supported); use 'key: \"value\"'",
                path,
                f"line {lineno}",
            )
        if m is None:
            # a lone scalar: the value of the pending "key:" block
            if pending[0] is None or not isinstance(parent, dict) or parent:
                raise InputError(f"unsupported YAML line {body!r}; expected 'key: value'", path, f"line {lineno}")
            owner, key = pending[0]
            owner[key] = _unquote(body)
            pending[0] = None
            continue
        key, value = _unquote(m.group(1)), m.group(2)
        if not isinstance(parent, dict):
            raise InputError(f"unsupported YAML structure at {body!r}", path, f"line {lineno}")
        if value is None or value.strip() == "":
            child: dict = {}
            parent[key] = child
            stack.append((indent, child))
            pending[0] = (parent, key)
        else:
            parent[key] = _unquote(value)
            pending[0] = None
    return root


def _vector(text: str, path: Path, field: str) -> list[float]:
    nums = re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", str(text))
    if len(nums) != 3:
        raise InputError(f"expected '[x, y, z]' (3 numbers, m), got {text!r}", path, field)
    return [float(x) for x in nums]


# ----------------------------------------------------------------------------------------------
# CSV helpers


def _read_cols(path: Path, cols: tuple[str, ...], strings: tuple[str, ...] = ()) -> dict:
    """Columns ``cols`` of a MILUV CSV (numeric ones as float, empty cells NaN); key ``"_lines"``
    holds the file line number of each row.  InputError for every malformed input."""
    if not path.is_file():
        raise InputError(f"file not found; a MILUV robot folder holds this file with columns {','.join(cols)}", path)
    out: dict[str, list] = {c: [] for c in cols}
    lines: list[int] = []
    header = None
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            for row in reader:
                if not row or all(not c.strip() for c in row):
                    continue
                if header is None:
                    header = [h.strip() for h in row]
                    missing = [c for c in cols if c not in header]
                    if missing:
                        raise InputError(
                            f"missing column(s) {','.join(missing)}; a MILUV file has {','.join(cols)}",
                            path,
                            f"line {reader.line_num}, header",
                        )
                    idx = [header.index(c) for c in cols]
                    continue
                if len(row) < len(header):
                    raise InputError(
                        f"row has {len(row)} fields, header has {len(header)}; the file is truncated or corrupt",
                        path,
                        f"line {reader.line_num}",
                    )
                for c, j in zip(cols, idx):
                    out[c].append(row[j].strip())
                lines.append(reader.line_num)
    except UnicodeDecodeError as exc:
        raise InputError(f"not a UTF-8 text file (byte {exc.start}); a MILUV CSV is plain text", path) from None
    except (csv.Error, OSError) as exc:
        raise InputError(f"unreadable CSV ({' '.join(str(exc).split())})", path) from None
    if header is None:
        raise InputError(f"file is empty; expected a header with {','.join(cols)} and data rows", path)
    res: dict = {"_lines": np.asarray(lines, dtype=np.int64)}
    for c in cols:
        if c in strings:
            res[c] = np.asarray(out[c], dtype=str)
            continue
        vals = np.empty(len(out[c]))
        for i, v in enumerate(out[c]):
            try:
                vals[i] = float(v) if v else np.nan
            except (ValueError, OverflowError):
                raise InputError(
                    f"non-numeric value {v[:40]!r}; write a number", path, f"line {lines[i]}, column {c}"
                ) from None
        res[c] = vals
    if not lines:
        raise InputError("no data rows after the header", path)
    return res


# ----------------------------------------------------------------------------------------------
# locating the files


def _find_robot_dir(src: Path, robot: str) -> Path:
    if (src / robot / "imu_px4.csv").is_file():
        return src / robot
    if src.name == robot and (src / "imu_px4.csv").is_file():
        return src
    hits = sorted(p.parent for p in src.glob(f"**/{robot}/imu_px4.csv"))
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise InputError(
            f"no {robot}/imu_px4.csv below this folder; give the MILUV experiment folder "
            "(or the repository root holding config/ and data/) and a --robot that flew in it",
            src,
        )
    raise InputError(
        f"several experiments hold {robot}/imu_px4.csv ({', '.join(str(h) for h in hits[:4])}); "
        "give the experiment folder itself",
        src,
    )


def _find_config(start: Path) -> Path:
    for d in [start, *start.parents][:7]:
        if (d / "config" / "uwb" / "anchors.yaml").is_file():
            return d / "config"
    raise InputError(
        "no config/uwb/anchors.yaml found above the experiment folder; pass config_dir "
        "(--config) pointing at the MILUV config/ folder",
        start,
    )


def _constellation(config: Path, experiment: str, report: list) -> str:
    table = config / "experiments.csv"
    if table.is_file():
        try:
            with open(table, newline="", encoding="utf-8-sig") as fh:
                for row in csv.DictReader(fh):
                    if (row.get("experiment") or "").strip() == experiment and row.get("anchor_constellation"):
                        return str(row["anchor_constellation"]).strip()
        except (UnicodeDecodeError, csv.Error, OSError) as exc:
            raise InputError(
                f"unreadable CSV ({' '.join(str(exc).split())[:120]}); pass --constellation", table
            ) from None
    report.append(f"{table.name}: experiment {experiment!r} not listed; assumed anchor constellation '0'")
    return "0"


# ----------------------------------------------------------------------------------------------


def convert_miluv(
    src: str | Path,
    out_dir: str | Path,
    *,
    robot: str = "ifo001",
    config_dir: str | Path | None = None,
    constellation: str | None = None,
    name: str | None = None,
) -> Dataset:
    """Convert one robot of a MILUV experiment and write the canonical dataset to ``out_dir``.

    Parameters
    ----------
    src : the experiment folder (holding ``<robot>/imu_px4.csv``) or any folder above it.
    out_dir : output directory (must not be the robot's own folder).
    robot : robot name, ``ifo001`` / ``ifo002`` / ``ifo003``.
    config_dir : the MILUV ``config/`` folder (default: searched upwards from ``src``).
    constellation : anchor constellation key of ``anchors.yaml`` (default: from
        ``config/experiments.csv``, else ``"0"``).
    name : dataset name (default ``<experiment>_<robot>``).

    Returns
    -------
    Dataset
        Ranges carry a ``tag`` column, ``meta["tags"]`` the per-tag lever arms [m, body frame] and
        ``meta["lever_arm"]`` their mean.

    Raises
    ------
    InputError
        Missing files/columns, unknown robot, no anchor ranges, bad config entries.
    """
    src = Path(src)
    if not src.is_dir():
        raise InputError("MILUV experiment folder not found", src)
    robot_dir = _find_robot_dir(src, robot)
    experiment = robot_dir.parent.name
    out = Path(out_dir)
    if out.resolve() in (robot_dir.resolve(), robot_dir.parent.resolve()):
        raise InputError(
            "output directory is inside the MILUV source tree (it would overwrite height.csv); choose a new folder", out
        )
    config = Path(config_dir) if config_dir is not None else _find_config(robot_dir.parent)
    report: list[str] = []

    # ---- config ---------------------------------------------------------------------------
    anchors_yaml = config / "uwb" / "anchors.yaml"
    tags_yaml = config / "uwb" / "tags.yaml"
    bias_yaml = config / "height" / "bias.yaml"
    constellations = parse_simple_yaml(anchors_yaml)
    key = constellation or _constellation(config, experiment, report)
    if key not in constellations or not isinstance(constellations[key], dict):
        raise InputError(
            f"constellation {key!r} not in the file (have {', '.join(constellations)}); "
            "pass constellation=/--constellation",
            anchors_yaml,
            key,
        )
    anchor_ids = list(constellations[key])
    anchors = np.asarray([_vector(constellations[key][a], anchors_yaml, f"{key}.{a}") for a in anchor_ids])
    tags_all = parse_simple_yaml(tags_yaml)
    if robot not in tags_all or not isinstance(tags_all[robot], dict):
        raise InputError(
            f"robot {robot!r} not in the file (have {', '.join(tags_all)}); check --robot", tags_yaml, robot
        )
    tags = {str(k): _vector(v, tags_yaml, f"{robot}.{k}") for k, v in tags_all[robot].items()}

    # ---- IMU ------------------------------------------------------------------------------
    imu_path = robot_dir / "imu_px4.csv"
    imu = _read_cols(imu_path, IMU_COLS)
    imu_t = imu["timestamp"]
    accel = np.column_stack([imu[c] for c in IMU_COLS[1:4]])
    gyro = np.column_stack([imu[c] for c in IMU_COLS[4:7]])

    # ---- truth ----------------------------------------------------------------------------
    mocap = _read_cols(robot_dir / "mocap.csv", MOCAP_COLS)
    truth_pos = np.column_stack([mocap[c] for c in MOCAP_COLS[1:4]])
    qx, qy, qz, qw = (mocap[c] for c in MOCAP_COLS[4:8])
    truth_quat = np.column_stack([qw, qx, qy, qz])

    # ---- UWB ranges -----------------------------------------------------------------------
    uwb_path = robot_dir / "uwb_range.csv"
    uwb = _read_cols(uwb_path, UWB_COLS, strings=("from_id", "to_id"))
    fr = np.asarray([_id(x) for x in uwb["from_id"]], dtype=str)
    to = np.asarray([_id(x) for x in uwb["to_id"]], dtype=str)
    tag_set, anchor_set = set(tags), set(anchor_ids)
    fwd = np.isin(fr, list(tag_set)) & np.isin(to, list(anchor_set))
    rev = np.isin(to, list(tag_set)) & np.isin(fr, list(anchor_set))
    keep = fwd | rev
    if not keep.any():
        raise InputError(
            f"no rows between {robot}'s tags ({', '.join(sorted(tag_set))}) and the anchors "
            f"({', '.join(anchor_ids)}); check --robot and the constellation",
            uwb_path,
            "from_id/to_id",
        )
    n_other = int((~keep).sum())
    if n_other:
        report.append(
            f"{uwb_path.name}: left out {n_other} of {keep.size} rows that are not {robot}-tag ↔ anchor "
            "(robot-to-robot ranges)"
        )
    range_t = uwb["timestamp"][keep]
    range_m = uwb["range"][keep]
    range_tag = np.where(fwd, fr, to)[keep]
    range_anchor = np.where(fwd, to, fr)[keep]
    range_rows = uwb["_lines"][keep]  # CSV line numbers

    # ---- height ---------------------------------------------------------------------------
    height_t = height_m = None
    h_path = robot_dir / "height.csv"
    bias = None
    if h_path.is_file():
        h = _read_cols(h_path, HEIGHT_COLS)
        biases = parse_simple_yaml(bias_yaml) if bias_yaml.is_file() else {}
        if robot in biases:
            try:
                bias = float(biases[robot])
            except (TypeError, ValueError):
                raise InputError(f"bias for {robot} is not a number: {biases[robot]!r}", bias_yaml, robot) from None
        else:
            bias = 0.0
            report.append(f"{bias_yaml.name}: no height bias for {robot}; used 0")
        finite = h["range"][np.isfinite(h["range"])]
        floor = float(finite.min()) if finite.size else float("nan")
        clipped = h["range"] <= floor + 1e-6
        n_floor = int(np.sum(clipped))
        # A reading at the sensor minimum only says "at most this high" (on the ground the laser
        # reads ~0.25 m above the true height): it is not a measurement of the height, so it is left
        # out rather than fed to the filter as one.  Heights above the minimum are kept as they are.
        # (a series that never leaves its minimum is a constant, not a clipped one: kept)
        drop = n_floor >= 2 and bool(np.any(np.isfinite(h["range"]) & ~clipped))
        keep_h = ~clipped if drop else np.ones(h["range"].shape[0], bool)
        height_t, height_m = h["timestamp"][keep_h], h["range"][keep_h] - bias
        report.append(
            f"{h_path.name}: height = range − bias ({bias:+.4f} m); {n_floor} reading(s) sit at the "
            f"sensor minimum {floor:.3f} m (robot on the ground, the reading is clipped there)"
            + (" and were left out of height.csv" if drop else "")
        )

    timeshift = {}
    ts_path = robot_dir.parent / "timeshift.yaml"
    if ts_path.is_file():
        try:
            timeshift = parse_simple_yaml(ts_path)
        except InputError:
            timeshift = {}
    t_epoch = None
    if "timeshift_s" in timeshift:
        try:
            t_epoch = int(timeshift["timeshift_s"]) + int(timeshift.get("timeshift_ns", 0)) * 1e-9
        except (TypeError, ValueError):
            t_epoch = None
            report.append(f"{ts_path.name}: timeshift_s/timeshift_ns are not integers; epoch not recorded")

    lever = np.mean(np.asarray(list(tags.values())), axis=0).tolist()
    meta = {
        "name": name or f"{experiment}_{robot}",
        "source": f"MILUV {experiment} / {robot}",
        "lever_arm": lever,
        "tags": tags,
        "constellation": key,
        "height_bias_m": bias,
        "notes": [
            "imu.csv from imu_px4.csv (PX4 IMU, body frame z up, specific force m/s^2, rad/s)",
            "truth.csv from mocap.csv: body pose in the Vicon frame, quaternion reordered x,y,z,w -> w,x,y,z",
            f"ranges.csv from uwb_range.csv 'range' (calibrated DS-TWR) between tags {', '.join(tags)} and "
            f"anchors of constellation {key}; the tag column selects the lever arm in meta tags",
            "lever_arm = mean of the tag lever arms (Flight carries one lever arm)",
            "height.csv = height.csv range minus config/height/bias.yaml",
            "heavy-tailed range errors (NLOS from obstacles); mocap stamps are jittery (interpolate)",
        ],
        "time_offsets": {
            "applied_s": 0.0,
            "epoch_unix_s": t_epoch,
            "note": "times kept on the experiment's shared base (seconds since epoch_unix_s)",
        },
    }
    label = f"{experiment}/{robot}"
    ds = make_dataset(
        anchor_ids,
        anchors,
        imu_t,
        accel,
        gyro,
        range_t,
        range_anchor,
        range_m,
        range_tag,
        truth_t=mocap["timestamp"],
        truth_pos=truth_pos,
        truth_quat=truth_quat,
        height_t=height_t,
        height_m=height_m,
        meta=meta,
        report=report,
        labels={
            "imu": f"{label}/imu_px4.csv",
            "ranges": f"{label}/uwb_range.csv",
            "anchors": f"{anchors_yaml} [{key}]",
            "truth": f"{label}/mocap.csv",
            "height": f"{label}/height.csv",
            "meta": str(tags_yaml),
        },
        rows={
            "imu": imu["_lines"],
            "ranges": range_rows,
            "truth": mocap["_lines"],
            "height": None if height_t is None else h["_lines"],
        },
    )
    write_dataset(ds, out)
    return ds


def miluv_peer_ranges(src: str | Path, robot: str = "ifo001", *, config_dir: str | Path | None = None):
    """The robot-to-robot rows of one robot's ``uwb_range.csv`` (those :func:`convert_miluv` leaves
    out) as :class:`jaxnav.cooperative.PeerRanges`: rows between one of ``robot``'s tags and a tag
    of another robot of ``config/uwb/tags.yaml``, on the experiment's time base (as the converted
    datasets).  The same exchange appears in both robots' files; each robot reads its own.

    Raises :class:`InputError` for a missing file, column or robot, or a robot without such rows.
    """
    from jaxnav.cooperative import PeerRanges

    src = Path(src)
    if not src.is_dir():
        raise InputError("MILUV experiment folder not found", src)
    robot_dir = _find_robot_dir(src, robot)
    config = Path(config_dir) if config_dir is not None else _find_config(robot_dir.parent)
    tags_yaml = config / "uwb" / "tags.yaml"
    tags_all = parse_simple_yaml(tags_yaml)
    if robot not in tags_all or not isinstance(tags_all[robot], dict):
        raise InputError(
            f"robot {robot!r} not in the file (have {', '.join(tags_all)}); check --robot", tags_yaml, robot
        )
    owner = {str(k): str(r) for r, tg in tags_all.items() if isinstance(tg, dict) for k in tg}
    uwb_path = robot_dir / "uwb_range.csv"
    uwb = _read_cols(uwb_path, UWB_COLS, strings=("from_id", "to_id"))
    fr = np.asarray([_id(x) for x in uwb["from_id"]], dtype=str)
    to = np.asarray([_id(x) for x in uwb["to_id"]], dtype=str)
    who_fr = np.asarray([owner.get(x, "") for x in fr], dtype=str)
    who_to = np.asarray([owner.get(x, "") for x in to], dtype=str)
    fwd = (who_fr == robot) & (who_to != "") & (who_to != robot)
    rev = (who_to == robot) & (who_fr != "") & (who_fr != robot)
    keep = fwd | rev
    if not keep.any():
        raise InputError(f"no rows between {robot}'s tags and another robot's tags", uwb_path, "from_id/to_id")
    bad = keep & ~(np.isfinite(uwb["timestamp"]) & np.isfinite(uwb["range"]))
    if bad.any():
        import warnings

        lines = ", ".join(str(int(n)) for n in uwb["_lines"][bad][:5])
        warnings.warn(
            f"{uwb_path}: left out {int(bad.sum())} robot-to-robot row(s) with a non-finite timestamp "
            f"or range (CSV line(s) {lines})",
            stacklevel=2,
        )
        keep &= ~bad
    return PeerRanges(
        t=uwb["timestamp"][keep],
        tag=np.where(fwd, fr, to)[keep],
        peer=np.where(fwd, who_to, who_fr)[keep],
        peer_tag=np.where(fwd, to, fr)[keep],
        range_m=uwb["range"][keep],
    )


def _id(x: str) -> str:
    x = x.strip()
    return str(int(float(x))) if re.fullmatch(r"[+-]?\d+(\.0*)?", x) else x
