"""Convert a TIERS UWB drone dataset ROS1 bag (github TIERS/UWB_DRONE_DATASET) to the canonical layout.

Two bag layouts are recognised from their topics:

**UAV layout** (the seed paper's ``dataset/UAV/anchors_in_room_corners``):

* ``/mavros/imu/data_raw`` ``sensor_msgs/Imu`` → ``imu.csv`` (``linear_acceleration`` [m/s²],
  ``angular_velocity`` [rad/s]; MAVROS publishes the body frame FLU, z up, specific force);
* ``/dwm1001/tag/<tag>/to/anchor/<AN*>/distance`` ``std_msgs/Float64`` → ``ranges.csv`` [m];
* ``/dwm1001/anchor/<AN*>/position`` ``geometry_msgs/Pose`` → ``anchors.csv`` (median of the
  positions the Decawave DRTLS reports, per anchor);
* ``/vrpn_client_node/<body>/pose`` ``geometry_msgs/PoseStamped`` → ``truth.csv`` (position and
  attitude, ``qw,qx,qy,qz``);
* optional ``/tfmini_ros_node/TFmini`` ``sensor_msgs/Range`` → ``height.csv`` (readings outside
  ``[min_range, max_range]`` are dropped and counted).

**Ground-station layout** (``dataset/GS/...``): no IMU and no raw ranges; only anchor positions,
mocap and the DRTLS tag position estimate ``/dwm1001/tag/<tag>/position``.  Anchors, truth and the
tag positions (``uwb_positions.csv``) are exported and ``meta.json["imu"]`` is ``false``: no INS run
is possible, and :func:`jaxnav.io.dataset.read_dataset` / ``to_flight`` say so.

Time: header stamps where the message has a header (Imu, PoseStamped, Range; a zero stamp falls
back to the bag time), bag receive time otherwise (Float64, Pose).  All times are in seconds
relative to the earliest of the stamps used; that origin (Unix ns) is ``meta.time_offsets``.
"""
from __future__ import annotations

import re
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from jaxnav.errors import InputError
from jaxnav.io.dataset import Dataset, make_dataset, write_dataset

IMU_TOPIC = "/mavros/imu/data_raw"
HEIGHT_TOPIC = "/tfmini_ros_node/TFmini"
RANGE_RE = re.compile(r"^/dwm1001/tag/([^/]+)/to/anchor/([^/]+)/distance$")
ANCHOR_RE = re.compile(r"^/dwm1001/anchor/([^/]+)/position$")
TAG_POS_RE = re.compile(r"^/dwm1001/tag/([^/]+)/position$")
MOCAP_RE = re.compile(r"^/vrpn_client_node/([^/]+)/pose$")
#: A header stamp farther than this from the bag time [s] is treated as unset.
MAX_STAMP_SKEW_S = 3600.0


def _stamp_ns(msg, bag_ns: int) -> int:
    header = getattr(msg, "header", None)
    if header is None:
        return bag_ns
    st = header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    if ns == 0 or abs(ns - bag_ns) > MAX_STAMP_SKEW_S * 1e9:
        return bag_ns
    return ns


def convert_tiers(src: str | Path, out_dir: str | Path, *, name: str | None = None) -> Dataset:
    """Convert one TIERS bag and write the canonical dataset to ``out_dir``.

    Parameters
    ----------
    src : the ``.bag`` file (ROS1).
    out_dir : output directory.
    name : dataset name (default: the bag's parent folder and stem).

    Returns
    -------
    Dataset
        For a ground-station bag: ``has_imu`` is False, ``meta["imu"]`` is ``false``, and
        ``uwb_pos_t``/``uwb_pos`` hold the DRTLS tag positions.

    Raises
    ------
    InputError
        Missing/unreadable bag, no anchor-position topic, no range topic in a bag with an IMU, or a
        range topic naming an anchor that never reports its position.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(src)
    if not path.is_file():
        raise InputError("bag file not found; give a ROS1 .bag of the TIERS UWB drone dataset", path)
    if Path(out_dir).resolve() == path.parent.resolve():
        raise InputError("output directory is the bag's folder; choose a new folder", out_dir)
    typestore = get_typestore(Stores.ROS1_NOETIC)
    report: list[str] = []
    imu: list = []
    ranges: list = []  # (ns, anchor, tag, value)
    anchor_pos: dict[str, list] = defaultdict(list)
    tag_pos: dict[str, list] = defaultdict(list)
    mocap: dict[str, list] = defaultdict(list)
    height: list = []
    n_height_out = 0
    n_skew = defaultdict(int)
    try:
        with warnings.catch_warnings(record=True) as caught, AnyReader([path], default_typestore=typestore) as reader:
            warnings.simplefilter("always")
            topics = {c.topic: c.msgtype for c in reader.connections}
            wanted = [c for c in reader.connections
                      if c.topic in (IMU_TOPIC, HEIGHT_TOPIC) or RANGE_RE.match(c.topic)
                      or ANCHOR_RE.match(c.topic) or TAG_POS_RE.match(c.topic) or MOCAP_RE.match(c.topic)]
            for conn, bag_ns, raw in reader.messages(connections=wanted):
                msg = reader.deserialize(raw, conn.msgtype)
                topic = conn.topic
                ns = _stamp_ns(msg, bag_ns)
                if getattr(msg, "header", None) is not None and ns == bag_ns:
                    n_skew[topic] += 1
                if topic == IMU_TOPIC:
                    a, w = msg.linear_acceleration, msg.angular_velocity
                    imu.append((ns, a.x, a.y, a.z, w.x, w.y, w.z))
                elif topic == HEIGHT_TOPIC:
                    r = float(msg.range)
                    lo, hi = float(msg.min_range), float(msg.max_range)
                    if np.isfinite(r) and (hi <= lo or lo <= r <= hi):
                        height.append((ns, r))
                    else:
                        n_height_out += 1
                elif (mt := RANGE_RE.match(topic)):
                    ranges.append((ns, mt.group(2), mt.group(1), float(msg.data)))
                elif (mt := ANCHOR_RE.match(topic)):
                    p = msg.position
                    anchor_pos[mt.group(1)].append((ns, p.x, p.y, p.z))
                elif (mt := TAG_POS_RE.match(topic)):
                    p = msg.position
                    tag_pos[mt.group(1)].append((ns, p.x, p.y, p.z))
                elif (mt := MOCAP_RE.match(topic)):
                    p, q = msg.pose.position, msg.pose.orientation
                    mocap[mt.group(1)].append((ns, p.x, p.y, p.z, q.w, q.x, q.y, q.z))
    except InputError:
        raise
    except Exception as exc:  # rosbags raises its own ReaderError/… for corrupt input
        detail = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
        raise InputError(f"not a readable ROS1 bag, or truncated ({detail}); re-record or re-download it "
                         "(a bag cut short may be repaired with 'rosbag reindex')", path) from None

    for w in caught:
        report.append(f"{path.name}: reader warning: {' '.join(str(w.message).split())[:200]}")
    for topic, n in n_skew.items():
        report.append(f"{path.name}: {topic}: {n} message(s) without a usable header stamp used the bag time")
    if not anchor_pos:
        raise InputError("no /dwm1001/anchor/<id>/position topic; anchors are unknown "
                         f"(topics: {', '.join(sorted(topics))})", path, "topics")
    unknown = sorted({r[1] for r in ranges} - set(anchor_pos))
    if unknown:
        n_rows = sum(1 for r in ranges if r[1] in unknown)
        raise InputError(f"{n_rows} range message(s) name anchor(s) {', '.join(unknown)} that never publish "
                         f"/dwm1001/anchor/<id>/position (anchors with a position: "
                         f"{', '.join(sorted(anchor_pos)) or 'none'}); record their position topics or filter those "
                         "range topics out of the bag", path, f"/dwm1001/tag/*/to/anchor/{unknown[0]}/distance")
    if len(mocap) > 1:
        report.append(f"{path.name}: several mocap bodies ({', '.join(sorted(mocap))}); used "
                      f"{sorted(mocap)[0]!r}")
    body = sorted(mocap)[0] if mocap else None

    stamps = [min(x[0] for x in seq) for seq in (imu, ranges, height, *anchor_pos.values(),
                                                   *tag_pos.values(), *mocap.values()) if seq]
    t0_ns = min(stamps)

    def rel(ns_values) -> np.ndarray:
        return (np.asarray(ns_values, dtype=np.int64) - t0_ns) * 1e-9

    # anchors: median of reported positions
    anchor_ids = sorted(anchor_pos)
    A = []
    for a in anchor_ids:
        xyz = np.asarray([p[1:] for p in anchor_pos[a]], float)
        med = np.median(xyz, axis=0)
        with np.errstate(all="ignore"):
            dev = np.linalg.norm(xyz - med, axis=1)
        A.append(med)
        off = int((dev > 0.05).sum())
        if off:
            report.append(f"{path.name}: anchor {a}: {off} of {dev.size} reported positions differ from the median "
                          f"by > 5 cm (up to {dev.max():.2f} m; the DRTLS driver sometimes publishes another "
                          "anchor's position on this topic); used the median")
    A = np.asarray(A)

    has_imu = bool(imu)
    meta = {
        "name": name or f"{path.parent.name}_{path.stem}",
        "source": f"TIERS UWB drone dataset bag {path.name}",
        "imu": has_imu,
        "lever_arm": [0.0, 0.0, 0.0],
        "time_offsets": {"applied_s": 0.0, "t0_unix_ns": int(t0_ns),
                         "note": "t = stamp - t0 (header stamps where present, bag time otherwise)"},
        "notes": [
            "anchors = median of /dwm1001/anchor/*/position (DRTLS-reported positions, mocap frame)",
            f"truth from /vrpn_client_node/{body}/pose (position + attitude)" if body else "no mocap truth topic",
            "lever arm tag -> body origin unknown: zero",
        ],
    }
    label = path.name
    truth_kw = {}
    if body is not None:
        m = np.asarray(mocap[body], dtype=float)
        tt = rel([x[0] for x in mocap[body]])
        truth_kw = dict(truth_t=tt, truth_pos=m[:, 1:4], truth_quat=m[:, 4:8])
    labels = {"imu": f"{label}: {IMU_TOPIC}", "ranges": f"{label}: /dwm1001/tag/*/to/anchor/*/distance",
              "anchors": f"{label}: /dwm1001/anchor/*/position", "truth": f"{label}: /vrpn_client_node/{body}/pose",
              "height": f"{label}: {HEIGHT_TOPIC}", "uwb_positions": f"{label}: /dwm1001/tag/*/position",
              "meta": label}
    if n_height_out:
        report.append(f"{label}: {HEIGHT_TOPIC}: dropped {n_height_out} reading(s) outside [min_range, max_range]")

    uwb_kw = {}
    if tag_pos:
        tag = sorted(tag_pos)[0]
        if len(tag_pos) > 1:
            report.append(f"{label}: several DRTLS tags ({', '.join(sorted(tag_pos))}); exported {tag!r}")
        rows = tag_pos[tag]
        uwb_kw = dict(uwb_pos_t=rel([r[0] for r in rows]), uwb_pos=np.asarray([r[1:] for r in rows], float))
        meta["notes"].append(f"uwb_positions.csv = DRTLS tag {tag} position estimates "
                             "(the GS README says they lag the mocap by about 400 ms)")

    if not has_imu:
        meta["notes"].append("ground-station recording: NO IMU and no raw ranges; no INS run is possible")
        report.append(f"{label}: no {IMU_TOPIC}: ground-station layout, exported anchors/truth/uwb_positions "
                      "only; no INS run is possible (meta.json imu=false)")
        range_kw = {}
        if ranges:
            rs = ranges
            range_kw = dict(range_t=rel([r[0] for r in rs]), range_anchor=[r[1] for r in rs],
                            range_m=[r[3] for r in rs])
        ds = make_dataset(anchor_ids, A, meta=meta, report=report, labels=labels, require_imu=False,
                          **range_kw, **truth_kw, **uwb_kw)
        write_dataset(ds, out_dir)
        return ds

    if not ranges:
        raise InputError("the bag has an IMU but no /dwm1001/tag/<tag>/to/anchor/<id>/distance topic; "
                         f"no ranges to fuse (topics: {', '.join(sorted(topics))})", path, "topics")
    imu_arr = np.asarray(imu, dtype=float)
    imu_t = rel([x[0] for x in imu])
    rs = ranges
    tags = sorted({r[2] for r in rs})
    range_tag = [r[2] for r in rs] if len(tags) > 1 else None
    if range_tag is not None:
        report.append(f"{label}: ranges from several tags ({', '.join(tags)}); tag column written, lever arms unknown")
    height_kw = {}
    if height:
        hs = height
        height_kw = dict(height_t=rel([h[0] for h in hs]), height_m=[h[1] for h in hs])
        meta["notes"].append(f"height.csv from {HEIGHT_TOPIC} (TFmini lidar range, m)")
    ds = make_dataset(
        anchor_ids, A, imu_t, imu_arr[:, 1:4], imu_arr[:, 4:7],
        rel([r[0] for r in rs]), [r[1] for r in rs], [r[3] for r in rs], range_tag,
        meta=meta, report=report, labels=labels, **truth_kw, **height_kw,
    )
    write_dataset(ds, out_dir)
    return ds
