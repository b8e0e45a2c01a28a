"""Generic ROS1 / ROS2 bag import: a TOML *topic map* says which topic holds what.

``jaxnav convert rosbag BAG DIR --map MAP.toml`` reads a ROS1 ``.bag`` or a ROS2 bag folder
(sqlite3 or mcap storage) with :mod:`rosbags` and writes the canonical dataset layout
(docs/datasets.md).  Message types come from the definitions stored in the bag, so a driver's own
messages (e.g. ``nlink_parser/LinktrackTagframe0``) parse without its packages; a ROS2 bag
without definitions takes a folder of ``.msg`` files from the map (``msg_dir``).

``jaxnav convert rosbag BAG --inspect`` lists the topics (type, count, rate) and prints a draft
map (:func:`suggest_map`) that a user edits instead of starting from a blank page.

The map (every key is documented in docs/datasets.md, "ROS bags"):

* ``[imu]``: a ``sensor_msgs/Imu`` topic, its body-frame axes (``frame = "FLU"`` or ``"FRD"``, or
  any right-handed three-letter code over F/B, L/R, U/D) and units (``accel_unit``,
  ``gyro_unit``).  The IMU is rotated into the canonical body frame FLU (x forward, y left, z up)
  and converted to m/s² and rad/s.
* ``[[ranges]]``: one entry per range source.  ``topic`` may hold placeholders: ``{anchor}`` (the
  anchor id is that topic-name segment), ``{tag}``, or any other ``{name}`` (a wildcard).  The range
  is the field path ``value``:

  - a scalar (``data`` of ``std_msgs/Float32/64``, ``range`` of ``sensor_msgs/Range``): one range
    per message; the anchor is ``anchor = "ID"`` or the topic's ``{anchor}`` segment;
  - an array indexed by anchor (``value = "dis_arr"``): ``anchors = [...]`` names the anchor of
    each index (default: the index); entries that are not positive are empty slots and are
    dropped (counted in the report);
  - a list of records (``value = "nodes[].dis"``, ``id = "nodes[].id"``): one range per record.
* ``[anchors]``: ``file`` (CSV ``anchor,x,y,z`` or YAML ``ID: [x, y, z]``), inline
  ``positions = {ID = [x, y, z]}``, or a ``topic`` (median of the reported positions per anchor).
* ``[truth]``: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``, ``TransformStamped``,
  ``tf2_msgs/TFMessage`` (``/tf``, with ``parent`` and ``child`` frames), ``nav_msgs/Odometry``,
  or a CSV ``file`` (``t,x,y,z[,qw,qx,qy,qz]``) with ``time_offset_s``.
* ``[height]``: ``sensor_msgs/Range`` (readings outside [min_range, max_range] are dropped).
* ``[uwb_positions]``: positions computed by a UWB system, for comparison.
* per section ``time = "header"`` (the header stamp where the message has one, the receive time
  otherwise) or ``"receive"`` (the bag's receive time).

Field paths: dotted field names; ``name[]`` iterates over a sequence; ``name[k]`` takes element k.

All times are seconds relative to the earliest stamp used; that origin (Unix ns) is
``meta.time_offsets.t0_unix_ns``.  Every user error raises :class:`jaxnav.errors.InputError`
naming the map key, topic or field and the fix.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any, NamedTuple, Optional

import numpy as np

from jaxnav.errors import InputError
from jaxnav.io.dataset import (
    ACCEL_UNITS,
    GYRO_UNITS,
    Dataset,
    _norm_id,
    make_dataset,
    write_dataset,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: A header stamp farther than this from the bag time [s] is treated as unset.
MAX_STAMP_SKEW_S = 3600.0
#: Reported anchor positions farther than this from their median [m] are counted as glitches.
ANCHOR_GLITCH_M = 0.05
#: Range units the map accepts, as factors to metres.
RANGE_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
TIME_SOURCES = ("header", "receive")

# ----------------------------------------------------------------------------------------------
# The map


class ImuMap(NamedTuple):
    """``[imu]``: topic (``sensor_msgs/Imu``), body axes code, units, time source."""

    topic: str
    frame: str = "FLU"
    accel_unit: str = "m/s^2"
    gyro_unit: str = "rad/s"
    time: str = "header"
    required: bool = True
    declared: tuple = ()  # the units the map states ("accel", "gyro"); the others are checked


class RangeMap(NamedTuple):
    """One ``[[ranges]]`` entry: where the ranges are and which shape they have.

    ``value``: field path of the range (scalar, array or ``[]`` records); ``id``: field path of the
    anchor id in records; ``anchor``: a fixed anchor id; ``anchors``: anchor id per array index;
    ``tag``: a fixed tag id (else the topic's ``{tag}``); ``unit``: m, cm or mm.
    """

    topic: str
    value: Optional[str] = None
    id: Optional[str] = None
    anchor: Optional[str] = None
    anchors: Optional[tuple] = None
    tag: Optional[str] = None
    unit: str = "m"
    time: str = "header"
    required: bool = True
    where: str = "ranges[0]"


class AnchorMap(NamedTuple):
    """``[anchors]``: a file, inline positions, or a topic (median per anchor).

    For a topic: ``position`` is the field path of the position (a ``Point``-like object or a
    3-array; default by message type), ``id`` the field path of the anchor id when one message
    holds many anchors (``nodes[].id`` with ``position = "nodes[].pos_3d"``), ``anchor`` a fixed id.
    """

    file: Optional[Path] = None
    positions: Optional[dict] = None
    topic: Optional[str] = None
    position: Optional[str] = None
    id: Optional[str] = None
    anchor: Optional[str] = None
    note: Optional[str] = None
    time: str = "header"


class PoseMap(NamedTuple):
    """``[truth]`` / ``[uwb_positions]``: a pose/position topic or (truth only) a CSV file.

    ``parent``/``child``: the frames to pick from ``tf2_msgs/TFMessage`` or ``TransformStamped``;
    ``position``/``orientation``: field paths overriding the per-type defaults; ``time_offset_s``:
    added to a CSV's ``t`` [s] to give Unix time (the bag clock).
    """

    topic: Optional[str] = None
    file: Optional[Path] = None
    time_offset_s: float = 0.0
    parent: Optional[str] = None
    child: Optional[str] = None
    position: Optional[str] = None
    orientation: Optional[str] = None
    note: Optional[str] = None
    time: str = "header"
    required: bool = True


class HeightMap(NamedTuple):
    """``[height]``: a downward range sensor (``sensor_msgs/Range``, or a scalar via ``value``)."""

    topic: str
    value: Optional[str] = None
    note: Optional[str] = None
    time: str = "header"
    required: bool = True


class BagMap(NamedTuple):
    """A parsed topic map (see the module docstring); ``source`` names it in errors."""

    imu: Optional[ImuMap] = None
    ranges: tuple = ()
    anchors: Optional[AnchorMap] = None
    truth: Optional[PoseMap] = None
    height: Optional[HeightMap] = None
    uwb_positions: Optional[PoseMap] = None
    name: Optional[str] = None
    source_text: Optional[str] = None
    lever_arm: Optional[tuple] = None
    msg_dir: Optional[Path] = None
    source: str = "map"


_KEYS = {
    "": {
        "name",
        "source",
        "lever_arm",
        "msg_dir",
        "time",
        "imu",
        "ranges",
        "anchors",
        "truth",
        "height",
        "uwb_positions",
    },
    "imu": {"topic", "frame", "accel_unit", "gyro_unit", "time", "required"},
    "ranges": {"topic", "value", "id", "anchor", "anchors", "tag", "unit", "time", "required"},
    "anchors": {"file", "positions", "topic", "position", "id", "anchor", "note", "time"},
    "truth": {
        "topic",
        "file",
        "time_offset_s",
        "parent",
        "child",
        "position",
        "orientation",
        "note",
        "time",
        "required",
    },
    "uwb_positions": {"topic", "position", "note", "time", "required", "parent", "child"},
    "height": {"topic", "value", "note", "time", "required"},
}


def _axes(frame: str, src: str) -> tuple[tuple[int, int, int], tuple[float, float, float]]:
    """Permutation and signs taking body axes named by ``frame`` (e.g. "FRD") to FLU.

    Returns ``(perm, sign)`` with ``v_flu[i] = sign[i] * v[perm[i]]``.
    """
    code = frame.strip().upper()
    letters = {"F": (0, 1.0), "B": (0, -1.0), "L": (1, 1.0), "R": (1, -1.0), "U": (2, 1.0), "D": (2, -1.0)}
    if len(code) != 3 or any(c not in letters for c in code):
        raise InputError(
            f"frame {frame!r} is not a body-axes code; use 'FLU' (x forward, y left, z up), 'FRD' "
            "(x forward, y right, z down) or another 3-letter code over F/B, L/R, U/D",
            src,
            "imu.frame",
        )
    C = np.zeros((3, 3))
    for j, c in enumerate(code):
        i, s = letters[c]
        C[i, j] = s
    if abs(abs(np.linalg.det(C)) - 1) > 1e-9:
        raise InputError(
            f"frame {frame!r} names an axis twice; each of forward/back, left/right, up/down must appear once",
            src,
            "imu.frame",
        )
    if np.linalg.det(C) < 0:
        raise InputError(
            f"frame {frame!r} is left-handed (an IMU frame is right-handed); check the axes "
            "(FLU and FRD are the usual ones)",
            src,
            "imu.frame",
        )
    perm = tuple(int(np.argmax(np.abs(C[i]))) for i in range(3))
    sign = tuple(float(C[i, perm[i]]) for i in range(3))
    return perm, sign


def _check_keys(d: dict, section: str, where: str, src: str) -> None:
    extra = sorted(set(d) - _KEYS[section])
    if extra:
        raise InputError(
            f"unknown key {extra[0]!r}; keys allowed here: {', '.join(sorted(_KEYS[section]))}",
            src,
            f"{where}.{extra[0]}" if where else extra[0],
        )


def _get(d: dict, key: str, kind, where: str, src: str, default=None):
    if key not in d:
        return default
    v = d[key]
    if kind is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if kind is str and isinstance(v, (int, float)) and not isinstance(v, bool) and key in ("anchor", "tag"):
        v = str(v)
    if not isinstance(v, kind):
        name = getattr(kind, "__name__", str(kind))
        raise InputError(f"expected a {name}, got {v!r}", src, f"{where}.{key}")
    return v


def _time(d: dict, where: str, src: str, default: str) -> str:
    t = _get(d, "time", str, where, src, default)
    if t not in TIME_SOURCES:
        raise InputError(
            f"time must be 'header' (header stamp, receive time where the message has no header) "
            f"or 'receive' (bag receive time), got {t!r}",
            src,
            f"{where}.time",
        )
    return t


def _topic(d: dict, where: str, src: str, required: bool = True) -> Optional[str]:
    t = _get(d, "topic", str, where, src)
    if t is None:
        if required:
            raise InputError(
                "missing 'topic' (the ROS topic name; run 'jaxnav convert rosbag BAG --inspect' to list them)",
                src,
                where,
            )
        return None
    if not t.startswith("/"):
        t = "/" + t
    _topic_regex(t, src, f"{where}.topic")
    return t


def _path(p: Optional[str], base: Path) -> Optional[Path]:
    if p is None:
        return None
    q = Path(p).expanduser()
    return q if q.is_absolute() else base / q


def parse_map(data: dict, *, base_dir: str | Path = ".", source: str = "map") -> BagMap:
    """Validate a map already loaded from TOML into a :class:`BagMap`.

    ``base_dir``: folder that relative file names are relative to (the map file's folder);
    ``source``: the name used in errors.
    """
    base = Path(base_dir)
    src = source
    if not isinstance(data, dict):
        raise InputError("a map is a TOML table", src)
    _check_keys(data, "", "", src)
    tdef = _time(data, "", src, "header")
    imu = None
    if "imu" in data:
        d = _get(data, "imu", dict, "", src)
        _check_keys(d, "imu", "imu", src)
        imu = ImuMap(
            topic=_topic(d, "imu", src),
            frame=_get(d, "frame", str, "imu", src, "FLU").upper(),
            accel_unit=_get(d, "accel_unit", str, "imu", src, "m/s^2"),
            gyro_unit=_get(d, "gyro_unit", str, "imu", src, "rad/s"),
            time=_time(d, "imu", src, tdef),
            required=_get(d, "required", bool, "imu", src, True),
            declared=tuple(k for k in ("accel", "gyro") if f"{k}_unit" in d),
        )
        _axes(imu.frame, src)
        if imu.accel_unit not in ACCEL_UNITS:
            raise InputError(
                f"unknown accel_unit {imu.accel_unit!r}; use one of {', '.join(ACCEL_UNITS)}", src, "imu.accel_unit"
            )
        if imu.gyro_unit not in GYRO_UNITS:
            raise InputError(
                f"unknown gyro_unit {imu.gyro_unit!r}; use one of {', '.join(GYRO_UNITS)}", src, "imu.gyro_unit"
            )
    ranges = []
    raw = data.get("ranges", [])
    if isinstance(raw, dict):
        raw = [raw]
    if not isinstance(raw, list):
        raise InputError("expected [[ranges]] tables", src, "ranges")
    for k, d in enumerate(raw):
        where = f"ranges[{k}]"
        if not isinstance(d, dict):
            raise InputError("expected a table", src, where)
        _check_keys(d, "ranges", where, src)
        anchors = _get(d, "anchors", list, where, src)
        r = RangeMap(
            topic=_topic(d, where, src),
            value=_get(d, "value", str, where, src),
            id=_get(d, "id", str, where, src),
            anchor=_get(d, "anchor", str, where, src),
            anchors=None if anchors is None else tuple(_norm_id(a) for a in anchors),
            tag=_get(d, "tag", str, where, src),
            unit=_get(d, "unit", str, where, src, "m"),
            time=_time(d, where, src, tdef),
            required=_get(d, "required", bool, where, src, True),
            where=where,
        )
        if r.unit not in RANGE_UNITS:
            raise InputError(
                f"unknown range unit {r.unit!r}; use one of {', '.join(RANGE_UNITS)}", src, f"{where}.unit"
            )
        names = _placeholders(r.topic)
        if r.anchor is not None and "anchor" in names:
            raise InputError("both 'anchor' and an {anchor} placeholder in the topic; keep one", src, f"{where}.anchor")
        if r.tag is not None and "tag" in names:
            raise InputError("both 'tag' and a {tag} placeholder in the topic; keep one", src, f"{where}.tag")
        if r.id is not None and (r.value is None or "[]" not in r.value or "[]" not in r.id):
            raise InputError(
                "'id' is for a list of records: give both as record paths, e.g. id = \"nodes[].id\" "
                'and value = "nodes[].dis"',
                src,
                f"{where}.id",
            )
        ranges.append(r)
    anchors = None
    if "anchors" in data:
        d = _get(data, "anchors", dict, "", src)
        _check_keys(d, "anchors", "anchors", src)
        pos = _get(d, "positions", dict, "anchors", src)
        if pos is not None:
            clean = {}
            for a, v in pos.items():
                if (
                    not isinstance(v, list)
                    or len(v) != 3
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                ):
                    raise InputError(f"expected [x, y, z] in m, got {v!r}", src, f"anchors.positions.{a}")
                clean[_norm_id(a)] = tuple(float(x) for x in v)
            pos = clean
        anchors = AnchorMap(
            file=_path(_get(d, "file", str, "anchors", src), base),
            positions=pos,
            topic=_topic(d, "anchors", src, required=False),
            position=_get(d, "position", str, "anchors", src),
            id=_get(d, "id", str, "anchors", src),
            anchor=_get(d, "anchor", str, "anchors", src),
            note=_get(d, "note", str, "anchors", src),
            time=_time(d, "anchors", src, tdef),
        )
        n_src = sum(x is not None for x in (anchors.file, anchors.positions, anchors.topic))
        if n_src != 1:
            raise InputError("give exactly one of 'file', 'positions' or 'topic'", src, "anchors")
    truth = None
    if "truth" in data:
        d = _get(data, "truth", dict, "", src)
        _check_keys(d, "truth", "truth", src)
        truth = PoseMap(
            topic=_topic(d, "truth", src, required=False),
            file=_path(_get(d, "file", str, "truth", src), base),
            time_offset_s=_get(d, "time_offset_s", float, "truth", src, 0.0),
            parent=_get(d, "parent", str, "truth", src),
            child=_get(d, "child", str, "truth", src),
            position=_get(d, "position", str, "truth", src),
            orientation=_get(d, "orientation", str, "truth", src),
            note=_get(d, "note", str, "truth", src),
            time=_time(d, "truth", src, tdef),
            required=_get(d, "required", bool, "truth", src, True),
        )
        if (truth.topic is None) == (truth.file is None):
            raise InputError("give exactly one of 'topic' or 'file'", src, "truth")
    uwb = None
    if "uwb_positions" in data:
        d = _get(data, "uwb_positions", dict, "", src)
        _check_keys(d, "uwb_positions", "uwb_positions", src)
        uwb = PoseMap(
            topic=_topic(d, "uwb_positions", src),
            position=_get(d, "position", str, "uwb_positions", src),
            parent=_get(d, "parent", str, "uwb_positions", src),
            child=_get(d, "child", str, "uwb_positions", src),
            note=_get(d, "note", str, "uwb_positions", src),
            time=_time(d, "uwb_positions", src, tdef),
            required=_get(d, "required", bool, "uwb_positions", src, True),
        )
    height = None
    if "height" in data:
        d = _get(data, "height", dict, "", src)
        _check_keys(d, "height", "height", src)
        height = HeightMap(
            topic=_topic(d, "height", src),
            value=_get(d, "value", str, "height", src),
            note=_get(d, "note", str, "height", src),
            time=_time(d, "height", src, tdef),
            required=_get(d, "required", bool, "height", src, True),
        )
    lever = _get(data, "lever_arm", list, "", src)
    if lever is not None:
        if len(lever) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in lever):
            raise InputError(
                f"expected [x, y, z] in m (tag position in the body frame), got {lever!r}", src, "lever_arm"
            )
        lever = tuple(float(x) for x in lever)
    if anchors is None:
        raise InputError(
            "missing [anchors] (file, positions or topic); the anchor positions are needed", src, "anchors"
        )
    return BagMap(
        imu=imu,
        ranges=tuple(ranges),
        anchors=anchors,
        truth=truth,
        height=height,
        uwb_positions=uwb,
        name=_get(data, "name", str, "", src),
        source_text=_get(data, "source", str, "", src),
        lever_arm=lever,
        msg_dir=_path(_get(data, "msg_dir", str, "", src), base),
        source=src,
    )


def load_map(path: str | Path) -> BagMap:
    """Read and validate a TOML topic map (relative file names are relative to its folder)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("map file not found; write one from 'jaxnav convert rosbag BAG --inspect'", p)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", p) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML ({exc}); fix the syntax", p) from None
    return parse_map(data, base_dir=p.parent, source=str(p))


# ----------------------------------------------------------------------------------------------
# Topic patterns and field paths


_PH = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")


def _placeholders(topic: str) -> list[str]:
    return _PH.findall(topic)


def _topic_regex(topic: str, src: str = "map", field: str = "topic") -> re.Pattern:
    """``/a/{anchor}/b`` → a regex with a named group per placeholder (one topic-name segment)."""
    out, pos, seen = [], 0, set()
    for m in _PH.finditer(topic):
        out.append(re.escape(topic[pos : m.start()]))
        name = m.group(1)
        if name in seen:
            raise InputError(f"placeholder {{{name}}} appears twice in {topic!r}", src, field)
        seen.add(name)
        out.append(f"(?P<{name}>[^/]+)")
        pos = m.end()
    out.append(re.escape(topic[pos:]))
    if "{" in topic[pos:] or "}" in topic[pos:]:
        raise InputError(f"bad placeholder in {topic!r}; write {{anchor}}, {{tag}} or {{name}}", src, field)
    return re.compile("^" + "".join(out) + "$")


def _label(topic: str) -> str:
    """The topic with each placeholder as ``*`` (used in reports)."""
    return _PH.sub("*", topic)


_SEG = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(\[\]|\[\d+\])?$")


def _split_path(path: str) -> list[tuple[str, Optional[str]]]:
    segs = []
    for s in path.split("."):
        m = _SEG.match(s.strip())
        if m is None:
            raise ValueError(f"bad segment {s!r}")
        segs.append((m.group(1), m.group(2)))
    return segs


def _fields(obj) -> list[str]:
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj) if not f.name.startswith("__")]
    return []


class _PathError(Exception):
    pass


def resolve(msg, path: str):
    """Resolve a field path on a message.

    ``a.b`` → attribute; ``a[k]`` → element k; ``a[]`` → one result per element (the rest of the
    path is applied to each).  Returns the value, or a list when the path holds ``[]``.
    Raises ``_PathError`` naming the failing segment and the fields available there.
    """
    if path.strip() == "":
        return msg
    try:
        segs = _split_path(path)
    except ValueError as exc:
        raise _PathError(
            f"{exc}; a path is dotted field names, with name[] for every element of a sequence or name[k] for element k"
        ) from None
    if sum(1 for _, ix in segs if ix == "[]") > 1:
        raise _PathError("only one [] per path is supported")

    def walk(obj, i: int):
        for j in range(i, len(segs)):
            name, ix = segs[j]
            if not hasattr(obj, name) or name.startswith("__"):
                typ = getattr(obj, "__msgtype__", type(obj).__name__)
                have = _fields(obj)
                raise _PathError(
                    f"{name!r} is not a field of {typ}"
                    + (f" (fields: {', '.join(have)})" if have else " (it has no fields)")
                )
            obj = getattr(obj, name)
            if ix is None:
                continue
            if isinstance(obj, (str, bytes)) or not hasattr(obj, "__len__"):
                raise _PathError(f"{name!r} is not a sequence, so {name}{ix} does not apply")
            if ix == "[]":
                return [walk(x, j + 1) for x in obj]
            k = int(ix[1:-1])
            if k >= len(obj):
                raise _PathError(f"{name}{ix} is out of range ({name} has {len(obj)} element(s))")
            obj = obj[k]
        return obj

    return walk(msg, 0)


def _xyz(v) -> Optional[tuple]:
    """(x, y, z) from a Point/Vector3-like object or a 3-sequence; None if neither."""
    if all(hasattr(v, c) for c in "xyz"):
        return float(v.x), float(v.y), float(v.z)
    if hasattr(v, "__len__") and not isinstance(v, (str, bytes)) and len(v) == 3:
        try:
            return tuple(float(x) for x in v)
        except (TypeError, ValueError):
            return None
    return None


def _quat(v) -> Optional[tuple]:
    """(w, x, y, z) from a Quaternion-like object; None otherwise."""
    if all(hasattr(v, c) for c in "wxyz"):
        return float(v.w), float(v.x), float(v.y), float(v.z)
    return None


def _short(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


#: Default field paths by message type: (position path, orientation path) of poses.
_POSE_PATHS = {
    "geometry_msgs/msg/PoseStamped": ("pose.position", "pose.orientation"),
    "geometry_msgs/msg/Pose": ("position", "orientation"),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose.pose.position", "pose.pose.orientation"),
    "geometry_msgs/msg/PoseWithCovariance": ("pose.position", "pose.orientation"),
    "nav_msgs/msg/Odometry": ("pose.pose.position", "pose.pose.orientation"),
    "geometry_msgs/msg/TransformStamped": ("transform.translation", "transform.rotation"),
    "geometry_msgs/msg/Transform": ("translation", "rotation"),
    "geometry_msgs/msg/PointStamped": ("point", None),
    "geometry_msgs/msg/Point": ("", None),
    "geometry_msgs/msg/Vector3Stamped": ("vector", None),
    "geometry_msgs/msg/Vector3": ("", None),
}
_SCALAR_PATHS = {
    "std_msgs/msg/Float64": "data",
    "std_msgs/msg/Float32": "data",
    "sensor_msgs/msg/Range": "range",
    "std_msgs/msg/Int32": "data",
    "std_msgs/msg/UInt16": "data",
    "std_msgs/msg/Int64": "data",
    "std_msgs/msg/UInt32": "data",
}
TF_TYPE = "tf2_msgs/msg/TFMessage"
#: Message types holding a list of TransformStamped (``/tf``; ``tf/tfMessage`` in older ROS1 bags).
TF_TYPES = (TF_TYPE, "tf/msg/tfMessage")


# ----------------------------------------------------------------------------------------------
# Reading


class _Texts(NamedTuple):
    """The wording a converter writes to meta.json (notes and report); a built-in map may reword."""

    source: str = "ROS bag {bag}"
    anchors_topic_note: str = "anchors = median of the positions reported on {label}"
    anchors_file_note: str = "anchors from {file}"
    glitch_hint: str = "the topic sometimes carries another position"
    height_note: str = "height.csv from {topic} (m)"
    uwb_note: str = "uwb_positions.csv = positions computed by the UWB system, from {topic}"
    no_imu_report: str = "no {imu}: exported {what} only; no INS run is possible (meta.json imu=false)"
    no_imu_note: str = "no IMU in the recording; no INS run is possible"
    time_note: str = "t = stamp - t0 (header stamps where present, bag time otherwise)"


def _stamp(msg, bag_ns: int, mode: str) -> tuple[int, bool]:
    """(time [ns], fell_back): header stamp if ``mode == "header"`` and usable, else bag time."""
    header = getattr(msg, "header", None)
    if mode == "receive" or header is None:
        return bag_ns, False
    st = header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))
    if ns == 0 or abs(ns - bag_ns) > MAX_STAMP_SKEW_S * 1e9:
        return bag_ns, True
    return ns, False


def _bag_paths(path: Path) -> tuple[list[Path], bool]:
    """The paths to give AnyReader and whether the bag is ROS2."""
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise InputError(
                "a ROS2 bag folder holds metadata.yaml next to its .db3/.mcap files; this folder has "
                "none (give the bag folder, or a ROS1 .bag file)",
                path,
            )
        return [path], True
    if not path.is_file():
        raise InputError("bag not found; give a ROS1 .bag file or a ROS2 bag folder", path)
    if path.suffix in (".db3", ".mcap"):
        if (path.parent / "metadata.yaml").is_file():
            return [path.parent], True
        raise InputError(
            "a ROS2 storage file without metadata.yaml beside it; give the bag folder "
            "('ros2 bag reindex' rebuilds a lost metadata.yaml)",
            path,
        )
    if path.suffix != ".bag":
        raise InputError(f"unknown bag type {path.suffix!r}; give a ROS1 .bag file or a ROS2 bag folder", path)
    return [path], False


def _msg_types(msg_dir: Path, src: str) -> dict:
    """Type definitions from every ``.msg`` file below ``msg_dir`` (``<pkg>/msg/<Name>.msg`` or
    ``<pkg>/<Name>.msg``)."""
    from rosbags.typesys import get_types_from_msg

    if not msg_dir.is_dir():
        raise InputError(
            "msg_dir is not a folder; give the folder holding <package>/msg/<Type>.msg files", src, "msg_dir"
        )
    typs: dict = {}
    for f in sorted(msg_dir.rglob("*.msg")):
        parts = f.relative_to(msg_dir).parts
        pkg = parts[-3] if len(parts) >= 3 and parts[-2] == "msg" else (parts[-2] if len(parts) >= 2 else None)
        if pkg is None:
            raise InputError(f"{f.name}: put .msg files in <package>/msg/ so the package name is known", src, "msg_dir")
        try:
            typs.update(get_types_from_msg(f.read_text(encoding="utf-8"), f"{pkg}/msg/{f.stem}"))
        except Exception as exc:
            raise InputError(
                f"{f}: not a valid .msg definition ({' '.join(str(exc).split())[:160]})", src, "msg_dir"
            ) from None
    if not typs:
        raise InputError("msg_dir holds no .msg files", src, "msg_dir")
    return typs


class _Bag:
    """An open bag: AnyReader plus the full typestore (bag definitions, standard types, msg_dir)."""

    def __init__(self, path: Path, msg_dir: Optional[Path] = None, src: str = "map"):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        paths, self.is2 = _bag_paths(path)
        self.path = path
        default = get_typestore(Stores.ROS2_HUMBLE if self.is2 else Stores.ROS1_NOETIC)
        self.reader = AnyReader(paths, default_typestore=default)
        self.reader.open()
        store = self.reader.typestore
        missing = {k: v for k, v in default.fielddefs.items() if k not in store.fielddefs}
        extra = _msg_types(msg_dir, src) if msg_dir is not None else {}
        for k, v in extra.items():
            if k not in store.fielddefs:
                missing[k] = v
        if missing:
            store.register(missing)
        self.topics = {c.topic: c.msgtype for c in self.reader.connections}
        self.counts: dict[str, int] = defaultdict(int)
        for c in self.reader.connections:
            self.counts[c.topic] += int(c.msgcount)

    def known(self, msgtype: str) -> bool:
        return msgtype in self.reader.typestore.fielddefs

    def close(self):
        self.reader.close()


def _bag_error(path: Path, exc: Exception) -> InputError:
    detail = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
    fix = (
        "a ROS1 bag cut short may be repaired with 'rosbag reindex'"
        if path.suffix == ".bag"
        else "a ROS2 bag cut short may be repaired with 'ros2 bag reindex', an .mcap file with 'mcap recover'"
    )
    return InputError(f"not a readable ROS bag, or truncated ({detail}); re-record or re-download it ({fix})", path)


def _match(bag: _Bag, topic: str) -> dict[str, dict]:
    """Bag topics matching a map topic (with placeholders) → their captured placeholder values."""
    rx = _topic_regex(topic)
    out = {}
    for t in sorted(bag.topics):
        m = rx.match(t)
        if m:
            out[t] = m.groupdict()
    return out


def _unknown_topic(bag: _Bag, topic: str, field: str, src: str, want: tuple = ()) -> InputError:
    cands = sorted(t for t, ty in bag.topics.items() if not want or ty in want)
    if want:
        hint = (
            f"topics of type {'/'.join(_short(w) for w in want[:3])}: {', '.join(cands)}"
            if cands
            else f"the bag has no {'/'.join(_short(w) for w in want[:3])} topic"
        )
    else:
        hint = f"topics: {', '.join(cands[:30])}"
    return InputError(
        f"topic {topic!r} is not in the bag ({hint}); fix the map's {field}.topic "
        "('jaxnav convert rosbag BAG --inspect' lists the topics)",
        src,
        field,
    )


def _check_path(bag: _Bag, msg, topic: str, path: Optional[str], field: str, src: str, key: str) -> Any:
    try:
        return resolve(msg, path or "")
    except _PathError as exc:
        raise InputError(
            f"field path {path!r} does not resolve on {topic} ({_short(bag.topics[topic])}): {exc}; "
            f"fix the map's {field}.{key}",
            src,
            f"{field}.{key}",
        ) from None


# ----------------------------------------------------------------------------------------------
# Conversion


class _Plan(NamedTuple):
    """One section bound to bag topics: kind, map entry, {topic: placeholder captures}."""

    kind: str
    spec: Any
    topics: dict
    field: str


def _bind(bag: _Bag, m: BagMap, report: list, label: str) -> list[_Plan]:
    """Match every section of the map to bag topics; unknown/empty required topics are errors."""
    src = m.source
    plans = []

    def bind(kind, spec, field, want=()):
        if spec is None or spec.topic is None:
            return
        hits = _match(bag, spec.topic)
        if not hits:
            if getattr(spec, "required", True):
                raise _unknown_topic(bag, spec.topic, field, src, want)
            return
        for t in hits:
            if bag.counts.get(t, 0) == 0 and getattr(spec, "required", True):
                raise InputError(f"topic {t!r} has no messages; record it, or remove {field} from the map", src, field)
        plans.append(_Plan(kind, spec, hits, field))

    bind("imu", m.imu, "imu", ("sensor_msgs/msg/Imu",))
    for r in m.ranges:
        bind("ranges", r, r.where)
    bind("anchors", m.anchors, "anchors")
    bind("truth", m.truth, "truth")
    bind("height", m.height, "height", ("sensor_msgs/msg/Range",))
    bind("uwb_positions", m.uwb_positions, "uwb_positions")
    return plans


def _first_choice(plan: _Plan, report: list, label: str) -> str:
    """For truth / uwb_positions / imu / height topics with placeholders: use the first match, report the rest."""
    names = sorted(plan.topics)
    if len(names) > 1:
        caps = [", ".join(plan.topics[t].values()) or t for t in names]
        report.append(f"{label}: several topics match {_label(plan.spec.topic)} ({', '.join(caps)}); used {caps[0]!r}")
    return names[0]


class _Extract(NamedTuple):
    imu: list
    ranges: list  # (ns, anchor, tag, value)
    anchor_pos: dict  # anchor -> [(ns, x, y, z)]
    truth: list  # (ns, x, y, z[, qw, qx, qy, qz])
    truth_topic: Optional[str]
    height: list
    uwb: list
    uwb_topic: Optional[str]
    uwb_caps: dict
    n_height_out: int
    n_empty_slots: dict
    n_fallback: dict
    warnings: list
    topics: dict


def _read(bag: _Bag, m: BagMap, plans: list[_Plan], report: list, label: str) -> _Extract:
    src = m.source
    by_topic: dict[str, list] = defaultdict(list)  # topic -> [(plan, captures)]
    truth_topic = uwb_topic = None
    for p in plans:
        if p.kind in ("imu", "truth", "height", "uwb_positions"):
            t = _first_choice(p, report, label)
            if p.kind == "truth":
                truth_topic = t
            elif p.kind == "uwb_positions":
                uwb_topic = t
            by_topic[t].append((p, p.topics[t]))
        else:
            for t, caps in p.topics.items():
                by_topic[t].append((p, caps))
    imu, ranges, truth, height, uwb = [], [], [], [], []
    anchor_pos: dict[str, list] = defaultdict(list)
    n_height_out = 0
    n_empty: dict[str, int] = defaultdict(int)
    n_fb: dict[str, int] = defaultdict(int)
    checked: set = set()
    perm, sign, fa, fg = (0, 1, 2), (1.0, 1.0, 1.0), 1.0, 1.0
    if m.imu is not None:
        perm, sign = _axes(m.imu.frame, src)
        fa, fg = ACCEL_UNITS[m.imu.accel_unit], GYRO_UNITS[m.imu.gyro_unit]
    for t in by_topic:
        typ = bag.topics[t]
        if not bag.known(typ):
            raise InputError(
                f"topic {t!r} has type {_short(typ)}, whose definition is neither in the bag nor in "
                "msg_dir; add its .msg file under msg_dir (<package>/msg/<Type>.msg)",
                src,
                by_topic[t][0][0].field,
            )
    wanted = [c for c in bag.reader.connections if c.topic in by_topic]
    uwb_caps = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            gen = bag.reader.messages(connections=wanted)
            for conn, bag_ns, raw in gen:
                topic = conn.topic
                msg = bag.reader.deserialize(raw, conn.msgtype)
                for plan, caps in by_topic[topic]:
                    spec, field = plan.spec, plan.field
                    ns, fb = _stamp(msg, bag_ns, spec.time)
                    first = (topic, field) not in checked
                    if plan.kind == "imu":
                        if first:
                            if conn.msgtype != "sensor_msgs/msg/Imu":
                                raise InputError(
                                    f"topic {topic!r} is {_short(conn.msgtype)}, not sensor_msgs/Imu; "
                                    "fix the map's imu.topic",
                                    src,
                                    "imu.topic",
                                )
                        a, w = msg.linear_acceleration, msg.angular_velocity
                        av, wv = (a.x, a.y, a.z), (w.x, w.y, w.z)
                        acc = [sign[i] * av[perm[i]] for i in range(3)]
                        gyr = [sign[i] * wv[perm[i]] for i in range(3)]
                        if fa != 1.0:
                            acc = [x * fa for x in acc]
                        if fg != 1.0:
                            gyr = [x * fg for x in gyr]
                        imu.append((ns, *acc, *gyr))
                    elif plan.kind == "ranges":
                        _ranges_of(bag, msg, topic, conn.msgtype, spec, caps, ns, ranges, n_empty, src)
                    elif plan.kind == "anchors":
                        _anchors_of(bag, msg, topic, conn.msgtype, spec, caps, ns, anchor_pos, src)
                    elif plan.kind in ("truth", "uwb_positions"):
                        rows = truth if plan.kind == "truth" else uwb
                        if plan.kind == "uwb_positions":
                            uwb_caps = caps
                        fb = (
                            _poses_of(
                                bag,
                                msg,
                                topic,
                                conn.msgtype,
                                spec,
                                field,
                                bag_ns,
                                rows,
                                src,
                                with_quat=plan.kind == "truth",
                            )
                            or fb
                        )
                    elif plan.kind == "height":
                        if first and spec.value is None and conn.msgtype != "sensor_msgs/msg/Range":
                            raise InputError(
                                f"topic {topic!r} is {_short(conn.msgtype)}; height expects "
                                "sensor_msgs/Range, or give the field path as height.value",
                                src,
                                "height.value",
                            )
                        if spec.value is None:
                            r = float(msg.range)
                            lo, hi = float(msg.min_range), float(msg.max_range)
                            if np.isfinite(r) and (hi <= lo or lo <= r <= hi):
                                height.append((ns, r))
                            else:
                                n_height_out += 1
                        else:
                            v = _check_path(bag, msg, topic, spec.value, field, src, "value")
                            height.append((ns, _scalar(v, topic, field, "value", src)))
                    if fb:
                        n_fb[topic] += 1
                    checked.add((topic, field))
        except InputError:
            raise
        except Exception as exc:  # rosbags raises its own reader errors for corrupt input
            raise _bag_error(bag.path, exc) from None
    for p in plans:
        for t in p.topics:
            if t in by_topic and (t, p.field) not in checked and getattr(p.spec, "required", True):
                raise InputError(
                    f"topic {t!r} yielded no messages (the bag may be truncated); record it, or remove "
                    f"{p.field} from the map",
                    src,
                    p.field,
                )
    return _Extract(
        imu,
        ranges,
        dict(anchor_pos),
        truth,
        truth_topic,
        height,
        uwb,
        uwb_topic,
        uwb_caps,
        n_height_out,
        dict(n_empty),
        dict(n_fb),
        [str(w.message) for w in caught],
        bag.topics,
    )


def _scalar(v, topic, field, key, src) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        raise InputError(
            f"{topic}: {field}.{key} gives {type(v).__name__}, not a number; point it at a numeric field",
            src,
            f"{field}.{key}",
        ) from None


def _ranges_of(bag, msg, topic, msgtype, spec: RangeMap, caps, ns, out, n_empty, src):
    field = spec.where
    path = spec.value if spec.value is not None else _SCALAR_PATHS.get(msgtype)
    if path is None:
        raise InputError(
            f"topic {topic!r} is {_short(msgtype)}: give the field path of the range as "
            f'{field}.value (e.g. "data", "dis_arr" or "nodes[].dis")',
            src,
            f"{field}.value",
        )
    scale = RANGE_UNITS[spec.unit]
    tag = spec.tag if spec.tag is not None else caps.get("tag")
    v = _check_path(bag, msg, topic, path, field, src, "value")
    if spec.id is not None:  # records
        ids = _check_path(bag, msg, topic, spec.id, field, src, "id")
        if len(ids) != len(v):
            raise InputError(
                f"{topic}: {field}.id and {field}.value give {len(ids)} and {len(v)} entries; both "
                "must walk the same record list",
                src,
                f"{field}.id",
            )
        for a, d in zip(ids, v):
            out.append((ns, _norm_id(a), tag, _scalar(d, topic, field, "value", src) * scale))
        return
    if isinstance(v, (list, tuple, np.ndarray)):  # an array indexed by anchor
        if spec.anchor is not None or "anchor" in caps:
            raise InputError(
                f"{topic}: {field}.value gives an array; name its anchors with {field}.anchors "
                "(one id per index), not a single anchor",
                src,
                f"{field}.value",
            )
        if spec.anchors is not None and len(spec.anchors) != len(v):
            raise InputError(
                f"{topic}: {field}.value has {len(v)} entries but {field}.anchors names "
                f"{len(spec.anchors)}; give one anchor id per index",
                src,
                f"{field}.anchors",
            )
        for k, d in enumerate(v):
            x = _scalar(d, topic, field, "value", src)
            if not (np.isfinite(x) and x > 0):
                n_empty[topic] = n_empty.get(topic, 0) + 1
                continue
            a = spec.anchors[k] if spec.anchors is not None else str(k)
            out.append((ns, a, tag, x * scale))
        return
    anchor = spec.anchor if spec.anchor is not None else caps.get("anchor")
    if anchor is None:
        raise InputError(
            f"{topic}: one range per message, but no anchor id: set {field}.anchor, or put {{anchor}} in the topic",
            src,
            f"{field}.anchor",
        )
    out.append((ns, _norm_id(anchor), tag, _scalar(v, topic, field, "value", src) * scale))


def _anchors_of(bag, msg, topic, msgtype, spec: AnchorMap, caps, ns, out, src):
    path = spec.position
    if path is None:
        path = _POSE_PATHS.get(msgtype, (None,))[0]
        if path is None:
            raise InputError(
                f"topic {topic!r} is {_short(msgtype)}: give the field path of the position as anchors.position",
                src,
                "anchors.position",
            )
    v = _check_path(bag, msg, topic, path, "anchors", src, "position")
    if spec.id is not None:
        ids = _check_path(bag, msg, topic, spec.id, "anchors", src, "id")
        if not isinstance(ids, list) or not isinstance(v, list) or len(ids) != len(v):
            raise InputError(
                f"{topic}: anchors.id and anchors.position must both walk one record list "
                '(e.g. "nodes[].id", "nodes[].pos_3d")',
                src,
                "anchors.id",
            )
        pairs = list(zip(ids, v))
    else:
        a = spec.anchor if spec.anchor is not None else caps.get("anchor")
        if a is None:
            raise InputError(
                f"{topic}: no anchor id; put {{anchor}} in anchors.topic, set anchors.anchor, or give "
                "anchors.id for a list of records",
                src,
                "anchors.anchor",
            )
        pairs = [(a, v)]
    for a, p in pairs:
        xyz = _xyz(p)
        if xyz is None:
            raise InputError(
                f"{topic}: anchors.position {path!r} is not a point (x, y, z) or a 3-array", src, "anchors.position"
            )
        out[_norm_id(a)].append((ns, *xyz))


def _poses_of(bag, msg, topic, msgtype, spec: PoseMap, field, bag_ns, out, src, with_quat) -> bool:
    """Append (ns, x, y, z[, qw, qx, qy, qz]) rows; returns whether the stamp fell back to bag time."""
    items = [msg]
    if msgtype in TF_TYPES:
        items = list(msg.transforms)
    if msgtype in (*TF_TYPES, "geometry_msgs/msg/TransformStamped"):
        if spec.parent is None or spec.child is None:
            raise InputError(
                f"{topic} is {_short(msgtype)}: set {field}.parent and {field}.child (the frames, "
                'e.g. "world" and "base_link"; --inspect lists the pairs)',
                src,
                f"{field}.child",
            )
        items = [
            x
            for x in items
            if x.header.frame_id.lstrip("/") == spec.parent.lstrip("/")
            and x.child_frame_id.lstrip("/") == spec.child.lstrip("/")
        ]
        mt = "geometry_msgs/msg/TransformStamped"
    else:
        mt = msgtype
    pp, qp = _POSE_PATHS.get(mt, (None, None))
    pp = spec.position if spec.position is not None else pp
    qp = spec.orientation if spec.orientation is not None else qp
    if pp is None:
        raise InputError(
            f"topic {topic!r} is {_short(msgtype)}: give the field path of the position as {field}.position",
            src,
            f"{field}.position",
        )
    fell = False
    for it in items:
        ns, fb = _stamp(it, bag_ns, spec.time)
        fell = fell or fb
        p = _xyz(_check_path(bag, it, topic, pp, field, src, "position"))
        if p is None:
            raise InputError(f"{topic}: {field}.position {pp!r} is not a point (x, y, z)", src, f"{field}.position")
        if with_quat and qp is not None:
            q = _quat(_check_path(bag, it, topic, qp, field, src, "orientation"))
            if q is None:
                raise InputError(
                    f"{topic}: {field}.orientation {qp!r} is not a quaternion (w, x, y, z)", src, f"{field}.orientation"
                )
            out.append((ns, *p, *q))
        else:
            out.append((ns, *p))
    return fell


def _read_anchor_file(path: Path, src: str) -> dict:
    from jaxnav.io.convert_miluv import _vector, parse_simple_yaml
    from jaxnav.io.dataset import ANCHOR_COLUMNS, _read_csv

    if path.suffix.lower() in (".yaml", ".yml"):
        data = parse_simple_yaml(path)
        out = {}
        for a, v in data.items():
            if isinstance(v, dict) and set("xyz") <= set(v):
                try:
                    out[_norm_id(a)] = tuple(float(v[c]) for c in "xyz")
                except ValueError:
                    raise InputError(f"anchor {a}: x, y, z must be numbers", path, str(a)) from None
            else:
                out[_norm_id(a)] = tuple(_vector(v if isinstance(v, str) else "", path, str(a)))
        if not out:
            raise InputError("no anchors in the file; write 'ID: [x, y, z]' lines", path)
        return out
    cols, _, _ = _read_csv(path, ANCHOR_COLUMNS, strings=("anchor",))
    return {
        _norm_id(a): (float(x), float(y), float(z))
        for a, x, y, z in zip(cols["anchor"], cols["x"], cols["y"], cols["z"])
    }


def _read_truth_file(spec: PoseMap, src: str) -> tuple[list, bool]:
    from jaxnav.io.dataset import QUAT_COLUMNS, TRUTH_COLUMNS, _read_csv

    cols, _, _ = _read_csv(spec.file, TRUTH_COLUMNS, optional=QUAT_COLUMNS)
    has_q = all(c in cols for c in QUAT_COLUMNS)
    if any(c in cols for c in QUAT_COLUMNS) and not has_q:
        raise InputError("only some of qw,qx,qy,qz present; give all four or none", spec.file)
    rows = []
    for k in range(cols["t"].shape[0]):
        t = cols["t"][k] + spec.time_offset_s
        ns = int(round(t * 1e9)) if np.isfinite(t) else 0
        r = [ns, cols["x"][k], cols["y"][k], cols["z"][k]]
        if has_q:
            r += [cols[c][k] for c in QUAT_COLUMNS]
        rows.append(tuple(r))
    return rows, has_q


def convert_rosbag(
    src: str | Path,
    out_dir: str | Path,
    bag_map: BagMap | str | Path,
    *,
    name: str | None = None,
    _texts: Optional[_Texts] = None,
    _write: bool = True,
) -> Dataset:
    """Convert a ROS1/ROS2 bag to the canonical dataset in ``out_dir`` following a topic map.

    Parameters
    ----------
    src : a ROS1 ``.bag`` file or a ROS2 bag folder (metadata.yaml + .db3/.mcap).
    out_dir : output folder (created; canonical files in it are replaced).
    bag_map : a :class:`BagMap`, or the path of a TOML map file.
    name : dataset name (default: the map's ``name``, else the bag's parent folder and stem).

    Returns
    -------
    Dataset
        The validated dataset that was written (its ``report`` lists every repair).

    Raises
    ------
    InputError
        Bad map (unknown key, topic not in the bag, field path that does not resolve), empty topic,
        unreadable or truncated bag, or data the canonical checks refuse.
    """
    m = bag_map if isinstance(bag_map, BagMap) else load_map(bag_map)
    path = Path(src)
    paths, _ = _bag_paths(path)
    if Path(out_dir).resolve() == (paths[0] if paths[0].is_dir() else paths[0].parent).resolve():
        raise InputError("output directory is the bag's folder; choose a new folder", out_dir)
    label = path.name
    report: list[str] = []
    try:
        bag = _Bag(path, m.msg_dir, m.source)
    except InputError:
        raise
    except Exception as exc:
        raise _bag_error(path, exc) from None
    try:
        plans = _bind(bag, m, report, label)
        ex = _read(bag, m, plans, report, label)
    finally:
        bag.close()
    return _assemble(ex, m, path, out_dir, name, report, _texts or _Texts(), _write)


def _assemble(ex: _Extract, m: BagMap, path: Path, out_dir, name, report: list, tx: _Texts, write: bool) -> Dataset:
    src = m.source
    label = path.name
    for w in ex.warnings:
        report.append(f"{label}: reader warning: {' '.join(w.split())[:200]}")
    for topic, n in ex.n_fallback.items():
        report.append(f"{label}: {topic}: {n} message(s) without a usable header stamp used the bag time")
    for topic, n in ex.n_empty_slots.items():
        report.append(f"{label}: {topic}: dropped {n} empty range slot(s) (not a positive finite value)")

    # anchors
    a = m.anchors
    if a.topic is not None:
        if not ex.anchor_pos:
            raise InputError(
                f"no topic matches {a.topic} (anchors); anchors are unknown (topics: {', '.join(sorted(ex.topics))})",
                path,
                "topics",
            )
    truth_rows, truth_has_q = ex.truth, True
    truth_src = ex.truth_topic
    if m.truth is not None and m.truth.file is not None:
        truth_rows, truth_has_q = _read_truth_file(m.truth, src)
        truth_src = str(m.truth.file)
    elif truth_rows and len(truth_rows[0]) == 4:
        truth_has_q = False
    if (
        m.truth is not None
        and m.truth.topic is not None
        and ex.truth_topic is not None
        and not truth_rows
        and m.truth.required
    ):
        raise InputError(
            f"no {m.truth.parent} -> {m.truth.child} transform on {ex.truth_topic}; fix truth.parent / "
            "truth.child (--inspect lists the frame pairs)",
            src,
            "truth.child",
        )

    known = set(ex.anchor_pos) if a.topic is not None else None
    if a.topic is None:
        pos = a.positions if a.positions is not None else _read_anchor_file(a.file, src)
        known = set(pos)
    unknown = sorted({r[1] for r in ex.ranges} - known)
    if unknown:
        n_rows = sum(1 for r in ex.ranges if r[1] in unknown)
        where = f"{_label(a.topic)}" if a.topic is not None else str(a.file or "anchors.positions")
        raise InputError(
            f"{n_rows} range message(s) name anchor(s) {', '.join(unknown)} that have no position in "
            f"{where} (anchors with a position: {', '.join(sorted(known)) or 'none'}); add them to the "
            "anchors, or fix the ranges' anchor ids (anchors = [...] for an array)",
            path,
            f"anchor {unknown[0]}",
        )

    stamps = [
        min(x[0] for x in seq)
        for seq in (
            ex.imu,
            ex.ranges,
            ex.height,
            *ex.anchor_pos.values(),
            ex.uwb,
            truth_rows if truth_src == ex.truth_topic else [],
        )
        if seq
    ]
    if not stamps:
        raise InputError("the map's topics gave no time-stamped data", src)
    t0_ns = min(stamps)

    def rel(ns_values) -> np.ndarray:
        return (np.asarray(ns_values, dtype=np.int64) - t0_ns) * 1e-9

    notes = []
    if a.topic is not None:
        anchor_ids = sorted(ex.anchor_pos)
        A = []
        for aid in anchor_ids:
            xyz = np.asarray([p[1:] for p in ex.anchor_pos[aid]], float)
            med = np.median(xyz, axis=0)
            with np.errstate(all="ignore"):
                dev = np.linalg.norm(xyz - med, axis=1)
            A.append(med)
            off = int((dev > ANCHOR_GLITCH_M).sum())
            if off:
                report.append(
                    f"{label}: anchor {aid}: {off} of {dev.size} reported positions differ from the median "
                    f"by > 5 cm (up to {dev.max():.2f} m; {tx.glitch_hint}); used the median"
                )
        A = np.asarray(A)
        notes.append(a.note or tx.anchors_topic_note.format(label=_label(a.topic)))
    else:
        anchor_ids = sorted(pos)
        A = np.asarray([pos[k] for k in anchor_ids], float)
        notes.append(a.note or tx.anchors_file_note.format(file=a.file.name if a.file else "the map"))

    if m.truth is not None and truth_rows:
        notes.append(
            m.truth.note or f"truth from {truth_src} ({'position + attitude' if truth_has_q else 'position only'})"
        )
    else:
        notes.append("no mocap truth topic")
    if m.lever_arm is None:
        notes.append("lever arm tag -> body origin unknown: zero")
    has_imu = bool(ex.imu)
    meta = {
        "name": name or m.name or f"{path.parent.name}_{path.stem}",
        "source": m.source_text or tx.source.format(bag=path.name),
        "imu": has_imu,
        "lever_arm": list(m.lever_arm) if m.lever_arm is not None else [0.0, 0.0, 0.0],
        "time_offsets": {"applied_s": 0.0, "t0_unix_ns": int(t0_ns), "note": tx.time_note},
        "notes": notes,
    }
    if (
        m.imu is not None
        and has_imu
        and (m.imu.frame != "FLU" or m.imu.accel_unit not in ("m/s^2", "m/s2", "m/s²") or m.imu.gyro_unit != "rad/s")
    ):
        notes.append(
            f"IMU converted from body axes {m.imu.frame}, {m.imu.accel_unit}, {m.imu.gyro_unit} to FLU "
            "(x forward, y left, z up), m/s^2, rad/s"
        )
    truth_kw = {}
    if truth_rows:
        tr = np.asarray([r[1:] for r in truth_rows], dtype=float)
        truth_kw = dict(
            truth_t=rel([r[0] for r in truth_rows]), truth_pos=tr[:, :3], truth_quat=tr[:, 3:7] if truth_has_q else None
        )
    imu_label = m.imu.topic if m.imu is not None else "[imu] in the map"
    range_label = "; ".join(_label(r.topic) for r in m.ranges) or "ranges"
    labels = {
        "imu": f"{label}: {imu_label}",
        "ranges": f"{label}: {range_label}",
        "anchors": f"{label}: {_label(a.topic) if a.topic else (a.file or 'anchors.positions')}",
        "truth": f"{label}: {truth_src}",
        "height": f"{label}: {m.height.topic if m.height else 'height'}",
        "uwb_positions": f"{label}: {_label(m.uwb_positions.topic) if m.uwb_positions else 'uwb_positions'}",
        "meta": label,
    }
    if ex.n_height_out:
        report.append(f"{label}: {m.height.topic}: dropped {ex.n_height_out} reading(s) outside [min_range, max_range]")

    uwb_kw = {}
    if ex.uwb:
        uwb_kw = dict(uwb_pos_t=rel([r[0] for r in ex.uwb]), uwb_pos=np.asarray([r[1:4] for r in ex.uwb], float))
        caps = {k: v for k, v in ex.uwb_caps.items()}
        notes.append(
            m.uwb_positions.note.format(**caps)
            if m.uwb_positions.note
            else tx.uwb_note.format(topic=ex.uwb_topic, **caps)
        )

    if not has_imu:
        if m.imu is not None and m.imu.required:
            raise InputError(f"topic {m.imu.topic!r} has no messages; record it, or remove [imu]", src, "imu")
        notes.append(tx.no_imu_note)
        what = "/".join(
            k
            for k, v in (
                ("anchors", True),
                ("ranges", ex.ranges),
                ("truth", truth_rows),
                ("height", ex.height),
                ("uwb_positions", ex.uwb),
            )
            if v
        )
        report.append(f"{label}: " + tx.no_imu_report.format(imu=imu_label, what=what))
        range_kw = {}
        if ex.ranges:
            rs = ex.ranges
            range_kw = dict(
                range_t=rel([r[0] for r in rs]),
                range_anchor=[r[1] for r in rs],
                range_m=[r[3] for r in rs],
                range_tag=_tags(rs, report, label),
            )
        ds = make_dataset(
            anchor_ids, A, meta=meta, report=report, labels=labels, require_imu=False, **range_kw, **truth_kw, **uwb_kw
        )
        if write:
            write_dataset(ds, out_dir)
        return ds

    if not ex.ranges:
        raise InputError(
            "the bag has an IMU but the map's [[ranges]] gave no range; no ranges to fuse "
            "(add a [[ranges]] entry; --inspect suggests one)",
            src,
            "ranges",
        )
    imu_arr = np.asarray(ex.imu, dtype=float)
    _check_imu_units(imu_arr[:, 1:4], imu_arr[:, 4:7], m, meta)
    rs = ex.ranges
    range_tag = _tags(rs, report, label)
    height_kw = {}
    if ex.height:
        height_kw = dict(height_t=rel([h[0] for h in ex.height]), height_m=[h[1] for h in ex.height])
        notes.append(m.height.note or tx.height_note.format(topic=m.height.topic))
    ds = make_dataset(
        anchor_ids,
        A,
        rel([x[0] for x in ex.imu]),
        imu_arr[:, 1:4],
        imu_arr[:, 4:7],
        rel([r[0] for r in rs]),
        [r[1] for r in rs],
        [r[3] for r in rs],
        range_tag,
        meta=meta,
        report=report,
        labels=labels,
        **truth_kw,
        **height_kw,
        **uwb_kw,
    )
    if write:
        write_dataset(ds, out_dir)
    return ds


def _check_imu_units(acc: np.ndarray, gyr: np.ndarray, m: BagMap, meta: dict) -> None:
    """Units the map states are trusted (meta.json ``units`` records the SI result); the others
    are checked like any IMU file, and a g / mg / deg/s look is an error naming the map key."""
    from jaxnav.io import imu_csv

    declared = m.imu.declared if m.imu is not None else ()
    if declared:
        meta["units"] = {k: ("m/s^2" if k == "accel" else "rad/s") for k in declared}
    if "accel" not in declared:
        prob = imu_csv.accel_unit_problem(acc)
        if prob is not None and prob[0] in ("g", "mg"):
            raise InputError(
                f'{m.imu.topic}: {prob[1]}; or set accel_unit = "{prob[0]}" in the map\'s [imu]',
                m.source,
                "imu.accel_unit",
            )
    if "gyro" not in declared:
        msg = imu_csv.gyro_unit_problem(gyr)
        if msg is not None:
            raise InputError(
                f'{m.imu.topic}: {msg}; or set gyro_unit = "deg/s" in the map\'s [imu] (if the '
                'rates are real, gyro_unit = "rad/s" says so)',
                m.source,
                "imu.gyro_unit",
            )


def _tags(rs: list, report: list, label: str):
    tags = sorted({str(r[2]) for r in rs if r[2] is not None})
    if len(tags) > 1:
        report.append(f"{label}: ranges from several tags ({', '.join(tags)}); tag column written, lever arms unknown")
        return [str(r[2]) if r[2] is not None else "" for r in rs]
    return None


# ----------------------------------------------------------------------------------------------
# Inspect: what the bag holds, and a draft map


class TopicInfo(NamedTuple):
    """One topic of a bag as :func:`inspect_bag` sees it.

    ``rate_hz``: (count - 1) / span of the receive times; ``header``: "ok" (usable header stamps),
    "zero" (a header whose stamps are unset or far from the receive time) or "none" (no header);
    ``samples``: up to :data:`N_SAMPLES` deserialized messages (None where the type is unknown);
    ``tf_pairs``: for ``tf2_msgs/TFMessage``, {(parent, child): count}.
    """

    topic: str
    msgtype: str
    count: int
    first_ns: int
    last_ns: int
    rate_hz: float
    header: str
    samples: Optional[list]
    tf_pairs: dict


#: Messages per topic that :func:`inspect_bag` deserializes (for units, frames and field shapes).
N_SAMPLES = 200


def inspect_bag(src: str | Path, msg_dir: str | Path | None = None) -> list[TopicInfo]:
    """Topics, types, counts, rates and sample messages of a ROS1/ROS2 bag.

    Raises
    ------
    InputError
        Missing, unreadable or truncated bag.
    """
    path = Path(src)
    _bag_paths(path)
    try:
        bag = _Bag(path, None if msg_dir is None else Path(msg_dir), str(path))
    except InputError:
        raise
    except Exception as exc:
        raise _bag_error(path, exc) from None
    times: dict[str, list] = defaultdict(list)
    samples: dict[str, list] = defaultdict(list)
    header: dict[str, set] = defaultdict(set)
    tf_pairs: dict[str, dict] = defaultdict(lambda: defaultdict(int))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for conn, bag_ns, raw in bag.reader.messages():
                t = conn.topic
                times[t].append(bag_ns)
                known = bag.known(conn.msgtype)
                if not known:
                    continue
                if len(samples[t]) < N_SAMPLES or conn.msgtype in TF_TYPES:
                    msg = bag.reader.deserialize(raw, conn.msgtype)
                    if len(samples[t]) < N_SAMPLES:
                        samples[t].append(msg)
                    items = msg.transforms if conn.msgtype in TF_TYPES else [msg]
                    for it in items:
                        if getattr(it, "header", None) is None:
                            header[t].add("none")
                        else:
                            header[t].add("zero" if _stamp(it, bag_ns, "header")[1] else "ok")
                        if conn.msgtype in TF_TYPES:
                            tf_pairs[t][(it.header.frame_id.lstrip("/"), it.child_frame_id.lstrip("/"))] += 1
    except Exception as exc:
        bag.close()
        raise _bag_error(path, exc) from None
    out = []
    for t in sorted(bag.topics):
        ts = times.get(t, [])
        span = (max(ts) - min(ts)) * 1e-9 if len(ts) > 1 else 0.0
        h = header.get(t, set())
        out.append(
            TopicInfo(
                t,
                bag.topics[t],
                len(ts),
                min(ts) if ts else 0,
                max(ts) if ts else 0,
                (len(ts) - 1) / span if span > 0 else 0.0,
                "none" if not h or h == {"none"} else ("ok" if h == {"ok"} else "zero"),
                samples.get(t, []) if bag.known(bag.topics[t]) else None,
                dict(tf_pairs.get(t, {})),
            )
        )
    bag.close()
    return out


_UWB_RX = re.compile(r"uwb|anchor|dwm|decawave|nlink|linktrack|ranging|/to/", re.I)
_RANGE_WORD_RX = re.compile(r"range|dist", re.I)
_HEIGHT_RX = re.compile(r"tfmini|height|lidar|altitude|sonar|rangefinder|distance_sensor|tof|ground|downward", re.I)
_MOCAP_RX = re.compile(r"vrpn|mocap|vicon|optitrack|qualisys|ground_?truth|/gt\b|natnet", re.I)
_ID_RX = re.compile(r"^(id|anchor_id|node_id|addr|address|anchor|tag_id|src|dst)$", re.I)
_DIST_RX = re.compile(r"^(dis|dist|distance|range|ranges|dis_arr|distances|range_m)$|dis|dist|range", re.I)
_POS_RX = re.compile(r"^(pos|position|pos_3d|xyz|point)$", re.I)
_POSITION_TYPES = {
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/Point",
    "geometry_msgs/msg/PointStamped",
    "geometry_msgs/msg/Vector3Stamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
}
_TRUTH_TYPES = {
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/TransformStamped",
    *TF_TYPES,
}


def _q(s: str) -> str:
    """A TOML basic string."""
    import json

    return json.dumps(s, ensure_ascii=False)


def _is_num(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _array_fields(msg, prefix="", depth=0) -> list[tuple[str, str, Any]]:
    """(kind, path, extra) of range-like fields in a custom message: ("array", "dis_arr", n) and
    ("records", "nodes[].dis", "nodes[].id")."""
    out = []
    for name in _fields(msg):
        v = getattr(msg, name)
        path = f"{prefix}{name}"
        if isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype.kind == "f" and _DIST_RX.search(name):
            out.append(("array", path, int(v.size)))
        elif isinstance(v, list) and v and dataclasses.is_dataclass(v[0]):
            fs = _fields(v[0])
            ids = [f for f in fs if _ID_RX.match(f) and _is_num(getattr(v[0], f))]
            ds = [
                f
                for f in fs
                if _DIST_RX.search(f)
                and _is_num(getattr(v[0], f))
                and isinstance(getattr(v[0], f), (float, np.floating))
            ]
            if ids and ds:
                out.append(("records", f"{path}[].{ds[0]}", f"{path}[].{ids[0]}"))
        elif dataclasses.is_dataclass(v) and depth < 2 and name != "header":
            out += _array_fields(v, path + ".", depth + 1)
    return out


def _group_pattern(topics: list[str], role: str = "anchor") -> Optional[str]:
    """One pattern covering topics that differ in one (→ {anchor}) or two (→ {tag}, {anchor}) segments."""
    segs = [t.split("/") for t in topics]
    if len(topics) < 2 or len({len(s) for s in segs}) != 1:
        return None
    vary = [i for i in range(len(segs[0])) if len({s[i] for s in segs}) > 1]
    base = list(segs[0])
    if len(vary) == 1:
        base[vary[0]] = "{" + role + "}"
    elif len(vary) == 2 and role == "anchor":
        i, j = vary
        if "tag" in base[j - 1].lower() and "anchor" in base[i - 1].lower():
            i, j = j, i
        base[i], base[j] = "{tag}", "{anchor}"
    else:
        return None
    return "/".join(base)


def _single_pattern(topic: str, word: str = "anchor") -> Optional[str]:
    """``/x/anchor/AN0/y`` → ``/x/anchor/{anchor}/y`` (the segment after a segment named like ``word``)."""
    segs = topic.split("/")
    for i in range(1, len(segs) - 1):
        if segs[i].lower() == word:
            s = list(segs)
            s[i + 1] = "{" + word + "}"
            return "/".join(s)
    return None


def _time_of(info: TopicInfo) -> str:
    return "header" if info.header == "ok" else "receive"


def _imu_guess(info: TopicInfo) -> tuple[str, str, str, list[str]]:
    """(frame, accel_unit, gyro_unit, comment lines) from the sample IMU messages."""
    notes = []
    if not info.samples:
        return "FLU", "m/s^2", "rad/s", ["# no sample messages: check frame and units"]
    a = np.asarray(
        [(m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z) for m in info.samples], float
    )
    w = np.asarray([(m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z) for m in info.samples], float)
    med = np.median(a, axis=0)
    g = float(np.linalg.norm(med))
    unit = "m/s^2"
    if 0.3 < g < 3.0:
        unit = "g"
    elif 300 < g < 3000:
        unit = "mg"
    gyro = "rad/s"
    with np.errstate(all="ignore"):
        p95 = float(np.nanpercentile(np.linalg.norm(w, axis=1), 95)) if w.shape[0] else 0.0
    if p95 > 35.0:
        gyro = "deg/s"
        notes.append(f"# gyro in deg/s: 95% of |w| are below {p95:.3g}, beyond 35 rad/s (the 2000 deg/s full scale)")
    else:
        notes.append(
            f"# 95% of |w| are below {p95:.3g}: rad/s, or deg/s of a slow motion (these cannot be told "
            "apart here); check the driver"
        )
    frame = "FLU"
    k = int(np.argmax(np.abs(med))) if g > 0 else 2
    if k == 2 and med[2] < 0:
        frame = "FRD"
    notes.append(
        f"# median specific force over the first {a.shape[0]} messages: "
        f"[{med[0]:.3g}, {med[1]:.3g}, {med[2]:.3g}] ({unit})"
    )
    if k != 2:
        notes.append(
            "# gravity is not along the IMU z axis here: the vehicle may not be level at the start, or "
            "the IMU is mounted on its side; set frame to the axes as mounted"
        )
    elif frame == "FRD":
        notes.append("# z reads -g at rest: z points down (FRD); converted to FLU")
    return frame, unit, gyro, notes


def suggest_map(infos: list[TopicInfo], bag_name: str = "BAG", msg_dir: str | Path | None = None) -> str:
    """A draft TOML topic map for the bag described by ``infos`` (see :func:`inspect_bag`).

    The draft names the IMU, range, anchor, truth, height and UWB-position topics that the topic
    names, types and sample messages suggest; where it cannot tell, it says so in a comment.
    ``msg_dir``: the ``.msg`` folder the inspection used, written to the draft (absolute path).
    """
    used: set = set()
    lines = [
        f"# jaxnav topic map drafted by 'jaxnav convert rosbag {bag_name} --inspect'.",
        "# Check every entry, then: jaxnav convert rosbag BAG OUT_DIR --map THIS_FILE",
        "# Topics (type, messages, rate from receive times, header stamps):",
    ]
    for i in infos:
        lines.append(
            f"#   {i.topic}  {_short(i.msgtype)}  {i.count} msgs  {i.rate_hz:.1f} Hz  header: {i.header}"
            + ("" if i.samples is not None else "  (type not defined: give msg_dir)")
        )
    lines.append("")
    if msg_dir is not None:
        lines += [f"msg_dir = {_q(str(Path(msg_dir).resolve()))}  # .msg definitions the bag lacks", ""]

    # IMU
    imus = [i for i in infos if i.msgtype == "sensor_msgs/msg/Imu" and i.count > 0]
    if imus:
        imu = max(imus, key=lambda i: (i.count, "raw" in i.topic))
        used.add(imu.topic)
        frame, au, gu, notes = _imu_guess(imu)
        lines += [
            "[imu]",
            *notes,
            f"topic = {_q(imu.topic)}",
            f"frame = {_q(frame)}  # body axes: FLU (x forward, y left, z up) or FRD (z down)",
            f"accel_unit = {_q(au)}  # m/s^2, g or mg",
            f"gyro_unit = {_q(gu)}  # rad/s or deg/s",
            f"time = {_q(_time_of(imu))}",
            "",
        ]
        if len(imus) > 1:
            lines.insert(-1, "# other IMU topics: " + ", ".join(i.topic for i in imus if i is not imu))
    else:
        lines += ["# no sensor_msgs/Imu topic: the dataset will have no IMU (no INS run possible)", ""]

    # anchors (before ranges and truth, so that their topics are not taken for those)
    anchor_lines: list[str] = []
    apos = [i for i in infos if i.msgtype in _POSITION_TYPES and "anchor" in i.topic.lower() and i.count > 0]
    if apos:
        pat = _group_pattern([i.topic for i in apos]) or _single_pattern(apos[0].topic)
        if pat is None:
            pat, extra = apos[0].topic, [f"anchor = {_q(apos[0].topic.strip('/').split('/')[-1])}  # check the id"]
        else:
            extra = []
        used.update(i.topic for i in apos if _topic_regex(pat).match(i.topic))
        anchor_lines = [
            "[anchors]",
            "# the median of the positions reported on these topics",
            f"topic = {_q(pat)}",
            *extra,
            f"time = {_q(_time_of(apos[0]))}",
            "",
        ]
    else:
        for i in infos:
            if i.samples and "anchor" in (i.topic + i.msgtype).lower():
                for name in _fields(i.samples[0]):
                    v = getattr(i.samples[0], name)
                    if isinstance(v, list) and v and dataclasses.is_dataclass(v[0]):
                        fs = _fields(v[0])
                        ids = [f for f in fs if _ID_RX.match(f)]
                        ps = [f for f in fs if _POS_RX.match(f)]
                        if ids and ps and not anchor_lines:
                            used.add(i.topic)
                            anchor_lines = [
                                "[anchors]",
                                "# the median of the positions reported on this topic",
                                f"topic = {_q(i.topic)}",
                                f"id = {_q(f'{name}[].{ids[0]}')}",
                                f"position = {_q(f'{name}[].{ps[0]}')}",
                                f"time = {_q(_time_of(i))}",
                                "",
                            ]
    if not anchor_lines:
        anchor_lines = [
            "[anchors]",
            "# no anchor positions found in the bag: write them to anchors.csv",
            "# (header anchor,x,y,z; m, navigation frame, z up) next to this map, or list them here as",
            "# positions = { A0 = [0.0, 0.0, 2.0], A1 = [5.0, 0.0, 2.0], ... }",
            'file = "anchors.csv"',
            "",
        ]

    # ranges
    range_lines: list[str] = []
    scal = [
        i
        for i in infos
        if i.topic not in used
        and i.msgtype in _SCALAR_PATHS
        and i.count > 0
        and (_UWB_RX.search(i.topic) or (i.msgtype != "sensor_msgs/msg/Range" and _RANGE_WORD_RX.search(i.topic)))
    ]
    groups: dict = defaultdict(list)
    for i in scal:
        groups[(i.msgtype, len(i.topic.split("/")))].append(i)
    for (typ, _), g in sorted(groups.items()):
        pat = _group_pattern([i.topic for i in g])
        entries = [(pat, None, g)] if pat else []
        if not pat:
            for i in g:
                sp = _single_pattern(i.topic)
                entries.append((sp, None, [i]) if sp else (i.topic, i.topic.strip("/").split("/")[-1], [i]))
        for topic, anchor, members in entries:
            used.update(i.topic for i in members)
            range_lines += [
                "[[ranges]]",
                f"# {_short(typ)}: one range per message"
                + (", the anchor id from the topic name" if anchor is None else ""),
                f"topic = {_q(topic)}",
            ]
            if anchor is not None:
                range_lines.append(f"anchor = {_q(anchor)}  # check the anchor id")
            range_lines += [f"time = {_q(_time_of(members[0]))}", ""]
    for i in infos:
        if (
            i.topic in used
            or not i.samples
            or i.msgtype.split("/")[0]
            in ("std_msgs", "sensor_msgs", "geometry_msgs", "nav_msgs", "tf2_msgs", "rosgraph_msgs")
        ):
            continue
        for kind, path, extra in _array_fields(i.samples[0]):
            used.add(i.topic)
            if kind == "array":
                range_lines += [
                    "[[ranges]]",
                    (
                        f"# {_short(i.msgtype)}: an array of {extra} ranges indexed by "
                        "anchor; entries <= 0 are empty slots"
                    ),
                    f"topic = {_q(i.topic)}",
                    f"value = {_q(path)}",
                    (
                        f"# anchors = [{', '.join(_q(str(k)) for k in range(extra))}]  # anchor id per "
                        "index (default: the index)"
                    ),
                    f"time = {_q(_time_of(i))}",
                    "",
                ]
            else:
                range_lines += [
                    "[[ranges]]",
                    f"# {_short(i.msgtype)}: a list of records with anchor id and range",
                    f"topic = {_q(i.topic)}",
                    f"value = {_q(path)}",
                    f"id = {_q(extra)}",
                    f"time = {_q(_time_of(i))}",
                    "",
                ]
            break
    if not range_lines:
        range_lines = [
            "# no UWB range topic recognised; add one entry per range source, e.g.",
            "# [[ranges]]",
            '# topic = "/uwb/anchor/{anchor}/range"',
            '# value = "data"',
            "",
        ]

    # height
    height_lines: list[str] = []
    hs = [i for i in infos if i.topic not in used and i.msgtype == "sensor_msgs/msg/Range" and i.count > 0]
    if hs:
        h = max(hs, key=lambda i: (bool(_HEIGHT_RX.search(i.topic)), i.count))
        used.add(h.topic)
        height_lines = [
            "[height]",
            ("# a downward range sensor (sensor_msgs/Range); readings outside [min_range, max_range] are dropped"),
            f"topic = {_q(h.topic)}",
            f"time = {_q(_time_of(h))}",
            "",
        ]

    # UWB-system positions (e.g. a Decawave tag position) and truth
    uwb_lines: list[str] = []
    ups = [
        i
        for i in infos
        if i.topic not in used
        and i.msgtype in _POSITION_TYPES
        and i.count > 0
        and (_UWB_RX.search(i.topic) or "tag" in i.topic.lower())
    ]
    ups = [i for i in ups if not _MOCAP_RX.search(i.topic)]
    if ups:
        u = max(ups, key=lambda i: i.count)
        used.add(u.topic)
        uwb_lines = [
            "[uwb_positions]",
            "# positions computed by the UWB system (for comparison only)",
            f"topic = {_q(u.topic)}",
            f"time = {_q(_time_of(u))}",
            "",
        ]
    truth_lines: list[str] = []
    cands = [
        i
        for i in infos
        if i.topic not in used
        and i.count > 0
        and (i.msgtype in _TRUTH_TYPES or (i.msgtype in _POSITION_TYPES and _MOCAP_RX.search(i.topic)))
    ]
    if cands:

        def score(i):
            return (
                2 if _MOCAP_RX.search(i.topic) else 1 if "odom" in i.topic.lower() else 0,
                i.msgtype not in TF_TYPES,
                i.count,
            )

        tr = max(cands, key=score)
        truth_lines = ["[truth]", f"# {_short(tr.msgtype)}", f"topic = {_q(tr.topic)}"]
        if tr.msgtype in (*TF_TYPES, "geometry_msgs/msg/TransformStamped"):
            pairs = dict(tr.tf_pairs)
            if not pairs and tr.samples:
                pairs = {(m.header.frame_id.lstrip("/"), m.child_frame_id.lstrip("/")): 1 for m in tr.samples}
            if pairs:
                (par, ch), _ = max(pairs.items(), key=lambda kv: kv[1])
                truth_lines += [
                    f"parent = {_q(par)}",
                    f"child = {_q(ch)}",
                    "# frame pairs on this topic (parent -> child: count): "
                    + ", ".join(f"{p} -> {c}: {n}" for (p, c), n in sorted(pairs.items())),
                ]
        truth_lines += [f"time = {_q(_time_of(tr))}", ""]
        others = [i.topic for i in cands if i is not tr]
        if others:
            truth_lines.insert(-1, "# other pose topics: " + ", ".join(others))
    else:
        truth_lines = [
            "# no pose topic for truth; motion capture in a CSV file (t,x,y,z[,qw,qx,qy,qz]) is read with",
            "# [truth]",
            '# file = "mocap.csv"',
            "# time_offset_s = 0.0  # added to the CSV's t [s] to give Unix time (the bag clock)",
            "",
        ]
    lines += range_lines + anchor_lines + truth_lines + height_lines + uwb_lines
    return "\n".join(lines).rstrip() + "\n"
