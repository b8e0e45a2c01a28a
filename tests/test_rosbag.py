"""The generic ROS bag converter (jaxnav.io.rosbag): maps, range shapes, formats, --inspect, errors.

Bags are written into tmp_path with rosbags' own writers: ROS1, ROS2 sqlite3 and ROS2 mcap.  Each
scene holds one range shape (a topic per anchor, an array indexed by anchor, a list of records,
the TIERS topic pattern), with a LinkTrack-like driver message type that is defined only in the
bag.  The canonical files are checked against the messages written, and the draft map printed by
--inspect must convert each bag to the same data as the hand-written map.
"""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxnav.errors import InputError
from jaxnav.io.dataset import read_dataset, to_flight
from jaxnav.io.rosbag import convert_rosbag, inspect_bag, load_map, resolve, suggest_map

G0 = 9.80665
T0 = 1_700_000_000_000_000_000  # bag clock origin [ns]
ANCHORS = {"A0": (-3.0, 4.0, 1.5), "A1": (-2.5, -4.5, 1.6), "A2": (7.0, 4.6, 0.4), "A3": (6.9, -4.5, 2.5)}
FORMATS = ("ros1", "sqlite3", "mcap")

LINKTRACK = {
    "nlink_parser/msg/LinktrackTagframe0": (
        "uint8 role\nuint8 id\nuint32 local_time\nuint32 system_time\nfloat32 voltage\nfloat32[3] pos_3d\n"
        "float32[3] eop_3d\nfloat32[3] vel_3d\nfloat32[8] dis_arr\nfloat32[3] imu_gyro_3d\nfloat32[3] imu_acc_3d\n"
        "float32[4] quaternion\n"
    ),
    "nlink_parser/msg/LinktrackNode2": "uint8 role\nuint8 id\nfloat32 dis\nfloat32 fp_rssi\nfloat32 rx_rssi\n",
    "nlink_parser/msg/LinktrackNodeframe2": (
        "uint8 role\nuint8 id\nuint32 local_time\nuint32 system_time\nfloat32 voltage\nfloat32[3] pos_3d\n"
        "nlink_parser/LinktrackNode2[] nodes\n"
    ),
    "nlink_parser/msg/LinktrackAnchorNode": "uint8 role\nuint8 id\nfloat32[3] pos_3d\n",
    "nlink_parser/msg/LinktrackAnchorframe0": "uint8 role\nnlink_parser/LinktrackAnchorNode[] nodes\n",
}


def _store(fmt: str):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    typs = {}
    for name, text in LINKTRACK.items():
        typs.update(get_types_from_msg(text, name))
    if "tf2_msgs/msg/TFMessage" not in ts.fielddefs:  # ROS1: defined by the bag that uses it
        typs.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", "tf2_msgs/msg/TFMessage"))
    ts.register(typs)
    return ts


def _write(path: Path, fmt: str, msgs: list, ts, empty_topics: tuple = ()) -> Path:
    """Write (bag_ns, topic, msgtype, msg) rows as a ROS1 .bag or a ROS2 bag folder."""
    msgs = sorted(msgs, key=lambda x: x[0])
    conns = {}
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        bag = path.with_suffix(".bag")
        with Writer(bag) as w:
            for topic, typ in empty_topics:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            for ns, topic, typ, m in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, typ, typestore=ts)
                w.write(conns[topic], ns, ts.serialize_ros1(m, typ))
        return bag
    from rosbags.rosbag2 import StoragePlugin, Writer

    plug = StoragePlugin.SQLITE3 if fmt == "sqlite3" else StoragePlugin.MCAP
    with Writer(path, version=8, storage_plugin=plug) as w:
        for topic, typ in empty_topics:
            conns[topic] = w.add_connection(topic, typ, typestore=ts)
        for ns, topic, typ, m in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], ns, ts.serialize_cdr(m, typ))
    return path


def _pos(t):
    return np.array([np.cos(0.5 * t), np.sin(0.5 * t), 1.0 + 0.1 * t])


def _quat(t):
    a = 0.2 * t
    return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


def _scene(fmt: str, shape: str, duration: float = 2.0) -> tuple[list, dict, object]:
    """Messages of one recording and what the converter must give back.

    shape: "topics" (Float32 and sensor_msgs/Range per anchor, PoseStamped truth, anchors on
    PointStamped topics); "array" (LinkTrack dis_arr, a UM7-like FRD IMU in g and deg/s at 20 Hz,
    anchors and mocap in files); "records" (LinkTrack nodes[], anchors in a LinkTrack anchor frame,
    Odometry truth); "pattern" (TIERS topic names with two tags, /tf truth, IMU without header
    stamps so its receive time is used).
    """
    ts = _store(fmt)
    T = ts.types
    ros1 = fmt == "ros1"
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q, P = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]

    def hdr(ns, frame="map"):
        kw = dict(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)
        return Header(seq=0, **kw) if ros1 else Header(**kw)

    rng = np.random.default_rng(7)
    ids = {"A0": "A0", "A1": "A1", "A2": "A2", "A3": "A3"}
    if shape in ("array", "records"):
        ids = {a: str(k) for k, a in enumerate(ANCHORS)}
    msgs, ref = [], {"imu": [], "ranges": [], "truth": [], "height": [], "stamps": [], "anchors": {}}
    imu_rate = 20 if shape == "array" else 50
    frd = shape == "array"
    for k in range(int(duration * imu_rate)):
        ns = T0 + 4_000_000 + k * (10**9 // imu_rate)
        a, w = rng.normal([0, 0, 9.81], 0.2), rng.normal(0, 0.05, 3)
        if frd:  # the robot turns (up to 1.5 rad/s): in deg/s the rates read beyond any rad/s full scale
            w[2] += 1.5 * np.sin(np.pi * k / imu_rate)
        stamp_ns = 0 if shape == "pattern" else ns - 3_000_000
        if frd:  # the sensor's own axes (x forward, y right, z down) in g and deg/s
            av, wv = a * np.array([1, -1, -1]) / G0, w * np.array([1, -1, -1]) * 180 / np.pi
        else:
            av, wv = a, w
        m = T["sensor_msgs/msg/Imu"](
            header=hdr(stamp_ns, "imu"),
            orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=V3(x=wv[0], y=wv[1], z=wv[2]),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V3(x=av[0], y=av[1], z=av[2]),
            linear_acceleration_covariance=np.zeros(9),
        )
        msgs.append((ns, "/imu/data", "sensor_msgs/msg/Imu", m))
        t_used = ns if shape == "pattern" else stamp_ns
        if frd:  # what the canonical FLU, SI file must hold: the written values, axes flipped, scaled
            acc = [av[0] * G0, -av[1] * G0, -av[2] * G0]
            gyr = [wv[0] * (np.pi / 180), -wv[1] * (np.pi / 180), -wv[2] * (np.pi / 180)]
        else:
            acc, gyr = list(av), list(wv)
        ref["imu"].append((t_used, *acc, *gyr))
    ref["stamps"].append(min(r[0] for r in ref["imu"]))

    def f32(x):
        return float(np.float32(x))

    for k in range(int(duration * 10)):
        ns = T0 + 10_000_000 + k * 100_000_000
        t = (ns - T0) * 1e-9
        dist = {a: float(np.linalg.norm(_pos(t) - np.array(xyz))) for a, xyz in ANCHORS.items()}
        if shape == "topics":
            for j, a in enumerate(ANCHORS):
                if j < 2:
                    msgs.append(
                        (
                            ns + j * 1000,
                            f"/uwb/{a}/distance",
                            "std_msgs/msg/Float32",
                            T["std_msgs/msg/Float32"](data=dist[a]),
                        )
                    )
                    ref["ranges"].append((ns + j * 1000, a, "", f32(dist[a])))
                else:
                    st = ns + j * 1000 - 500_000
                    msgs.append(
                        (
                            ns + j * 1000,
                            f"/uwb/range/{a}",
                            "sensor_msgs/msg/Range",
                            T["sensor_msgs/msg/Range"](
                                header=hdr(st, "uwb"),
                                radiation_type=2,
                                field_of_view=0.0,
                                min_range=0.0,
                                max_range=100.0,
                                range=dist[a],
                            ),
                        )
                    )
                    ref["ranges"].append((st, a, "", f32(dist[a])))
        elif shape == "array":
            arr = np.zeros(8, dtype=np.float32)
            for k2, a in enumerate(ANCHORS):
                arr[k2] = dist[a]
            m = T["nlink_parser/msg/LinktrackTagframe0"](
                role=2,
                id=0,
                local_time=k,
                system_time=k,
                voltage=5.0,
                pos_3d=np.zeros(3, np.float32),
                eop_3d=np.zeros(3, np.float32),
                vel_3d=np.zeros(3, np.float32),
                dis_arr=arr,
                imu_gyro_3d=np.zeros(3, np.float32),
                imu_acc_3d=np.zeros(3, np.float32),
                quaternion=np.array([1, 0, 0, 0], np.float32),
            )
            msgs.append((ns, "/nlink_linktrack_tagframe0", "nlink_parser/msg/LinktrackTagframe0", m))
            for a in ANCHORS:
                ref["ranges"].append((ns, ids[a], "", f32(dist[a])))
        elif shape == "records":
            present = [a for j, a in enumerate(ANCHORS) if (k + j) % 5 != 0]  # a node missing now and then
            nodes = [
                T["nlink_parser/msg/LinktrackNode2"](role=1, id=int(ids[a]), dis=dist[a], fp_rssi=-80.0, rx_rssi=-78.0)
                for a in present
            ]
            m = T["nlink_parser/msg/LinktrackNodeframe2"](
                role=2, id=0, local_time=k, system_time=k, voltage=5.0, pos_3d=np.zeros(3, np.float32), nodes=nodes
            )
            msgs.append((ns, "/nlink_linktrack_nodeframe2", "nlink_parser/msg/LinktrackNodeframe2", m))
            for a in present:
                ref["ranges"].append((ns, ids[a], "", f32(dist[a])))
        else:  # pattern: TIERS names, two tags, Float64
            for j, a in enumerate(ANCHORS):
                for tg, off in (("T1", 0), ("T2", 0.05)):
                    r = dist[a] + off
                    tns = ns + j * 2_000_000 + (500_000 if tg == "T2" else 0)
                    msgs.append(
                        (
                            tns,
                            f"/dwm1001/tag/{tg}/to/anchor/{a}/distance",
                            "std_msgs/msg/Float64",
                            T["std_msgs/msg/Float64"](data=r),
                        )
                    )
                    ref["ranges"].append((tns, a, tg, r))
    ref["stamps"].append(min(r[0] for r in ref["ranges"]))

    # anchors
    if shape == "topics":
        for k in range(5):
            ns = T0 + 1_000_000 + k * 400_000_000
            for a, xyz in ANCHORS.items():
                msgs.append(
                    (
                        ns,
                        f"/uwb/anchor/{a}/position",
                        "geometry_msgs/msg/PointStamped",
                        T["geometry_msgs/msg/PointStamped"](header=hdr(ns), point=P(x=xyz[0], y=xyz[1], z=xyz[2])),
                    )
                )
        ref["anchors"] = {a: tuple(xyz) for a, xyz in ANCHORS.items()}
        ref["stamps"].append(T0 + 1_000_000)
    elif shape == "records":
        Node = T["nlink_parser/msg/LinktrackAnchorNode"]
        for k in range(3):
            ns = T0 + 2_000_000 + k * 500_000_000
            nodes = [Node(role=1, id=int(ids[a]), pos_3d=np.asarray(xyz, np.float32)) for a, xyz in ANCHORS.items()]
            msgs.append(
                (
                    ns,
                    "/nlink_linktrack_anchorframe0",
                    "nlink_parser/msg/LinktrackAnchorframe0",
                    T["nlink_parser/msg/LinktrackAnchorframe0"](role=1, nodes=nodes),
                )
            )
        ref["anchors"] = {ids[a]: tuple(float(np.float32(x)) for x in xyz) for a, xyz in ANCHORS.items()}
        ref["stamps"].append(T0 + 2_000_000)
    elif shape == "pattern":
        for k in range(5):
            ns = T0 + 3_000_000 + k * 400_000_000
            for a, xyz in ANCHORS.items():
                msgs.append(
                    (
                        ns,
                        f"/dwm1001/anchor/{a}/position",
                        "geometry_msgs/msg/Pose",
                        T["geometry_msgs/msg/Pose"](
                            position=P(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)
                        ),
                    )
                )
        ref["anchors"] = {a: tuple(xyz) for a, xyz in ANCHORS.items()}
        ref["stamps"].append(T0 + 3_000_000)
    else:
        ref["anchors"] = {ids[a]: tuple(xyz) for a, xyz in ANCHORS.items()}

    # truth at 50 Hz
    for k in range(int(duration * 50)):
        ns = T0 + 6_000_000 + k * 20_000_000
        t = (ns - T0) * 1e-9
        p, q = _pos(t), _quat(t)
        pose = T["geometry_msgs/msg/Pose"](
            position=P(x=p[0], y=p[1], z=p[2]), orientation=Q(x=q[1], y=q[2], z=q[3], w=q[0])
        )
        if shape == "topics":
            msgs.append(
                (
                    ns + 1_000_000,
                    "/vrpn_client_node/body/pose",
                    "geometry_msgs/msg/PoseStamped",
                    T["geometry_msgs/msg/PoseStamped"](header=hdr(ns), pose=pose),
                )
            )
        elif shape == "records":
            cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
            tw = T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36),
            )
            msgs.append(
                (
                    ns + 1_000_000,
                    "/odom",
                    "nav_msgs/msg/Odometry",
                    T["nav_msgs/msg/Odometry"](header=hdr(ns, "world"), child_frame_id="base_link", pose=cov, twist=tw),
                )
            )
        elif shape == "pattern":
            TS, TF = T["geometry_msgs/msg/TransformStamped"], T["geometry_msgs/msg/Transform"]
            tr = TS(
                header=hdr(ns, "world"),
                child_frame_id="base_link",
                transform=TF(translation=V3(x=p[0], y=p[1], z=p[2]), rotation=Q(x=q[1], y=q[2], z=q[3], w=q[0])),
            )
            items = [tr]
            if k % 5 == 0:  # another frame pair on /tf, which the map must not take
                items.append(
                    TS(
                        header=hdr(ns, "world"),
                        child_frame_id="camera",
                        transform=TF(translation=V3(x=9.0, y=9.0, z=9.0), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
                    )
                )
            msgs.append(
                (ns + 1_000_000, "/tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=items))
            )
        ref["truth"].append((ns, *p, *q))
    if shape != "array":
        ref["stamps"].append(T0 + 6_000_000)

    # height: a downward TFmini-like range sensor, one reading beyond its max range
    for k in range(int(duration * 10)):
        ns = T0 + 8_000_000 + k * 100_000_000
        r = 20.0 if k == 3 else 1.0 + 0.01 * k
        msgs.append(
            (
                ns,
                "/tfmini/range",
                "sensor_msgs/msg/Range",
                T["sensor_msgs/msg/Range"](
                    header=hdr(ns, "tfmini"),
                    radiation_type=1,
                    field_of_view=0.04,
                    min_range=0.3,
                    max_range=12.0,
                    range=r,
                ),
            )
        )
        if k != 3:
            ref["height"].append((ns, float(np.float32(r))))
    ref["stamps"].append(T0 + 8_000_000)
    return msgs, ref, ts


MAPS = {
    "topics": """
name = "topics"
[imu]
topic = "/imu/data"
[[ranges]]
topic = "/uwb/{anchor}/distance"
time = "receive"
[[ranges]]
topic = "/uwb/range/{anchor}"
[anchors]
topic = "/uwb/anchor/{anchor}/position"
[truth]
topic = "/vrpn_client_node/body/pose"
[height]
topic = "/tfmini/range"
""",
    "array": """
[imu]
topic = "/imu/data"
frame = "FRD"
accel_unit = "g"
gyro_unit = "deg/s"
[[ranges]]
topic = "/nlink_linktrack_tagframe0"
value = "dis_arr"
[anchors]
file = "anchors.csv"
[truth]
file = "mocap.csv"
time_offset_s = 1700000000.0
[height]
topic = "/tfmini/range"
""",
    "records": """
[imu]
topic = "/imu/data"
[[ranges]]
topic = "/nlink_linktrack_nodeframe2"
value = "nodes[].dis"
id = "nodes[].id"
[anchors]
topic = "/nlink_linktrack_anchorframe0"
id = "nodes[].id"
position = "nodes[].pos_3d"
[truth]
topic = "/odom"
[height]
topic = "/tfmini/range"
""",
    "pattern": """
[imu]
topic = "/imu/data"
[[ranges]]
topic = "/dwm1001/tag/{tag}/to/anchor/{anchor}/distance"
[anchors]
topic = "/dwm1001/anchor/{anchor}/position"
[truth]
topic = "/tf"
parent = "world"
child = "base_link"
[height]
topic = "/tfmini/range"
""",
}


def _files(d: Path, ref: dict, shape: str) -> None:
    """The side files of a scene: anchors.csv and (array scene) a mocap CSV with its own time base."""
    if shape == "array":
        (d / "anchors.csv").write_text(
            "anchor,x,y,z\n" + "".join(f"{a},{x!r},{y!r},{z!r}\n" for a, (x, y, z) in ref["anchors"].items())
        )
        rows = "".join(",".join(repr(float(v)) for v in ((r[0] - T0) * 1e-9, *r[1:])) + "\n" for r in ref["truth"])
        (d / "mocap.csv").write_text("t,x,y,z,qw,qx,qy,qz\n" + rows)


def _check(back, ref: dict, shape: str) -> None:
    """The canonical dataset equals the messages written (values, stamps, anchor ids)."""
    t0 = min(ref["stamps"])
    assert back.meta["time_offsets"]["t0_unix_ns"] == t0
    imu = sorted(ref["imu"])
    np.testing.assert_allclose(back.imu_t, [(r[0] - t0) * 1e-9 for r in imu], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(back.accel, [r[1:4] for r in imu])
    np.testing.assert_array_equal(back.gyro, [r[4:7] for r in imu])
    rr = sorted(ref["ranges"], key=lambda r: (r[0], r[1], r[2]))
    got = sorted(
        zip(
            back.range_t,
            back.anchor_ids[back.range_anchor],
            back.range_tag if back.range_tag is not None else [""] * back.range_t.size,
            back.range_m,
        ),
        key=lambda r: (round(r[0] * 1e9), r[1], r[2]),
    )
    assert len(got) == len(rr)
    np.testing.assert_allclose([g[0] for g in got], [(r[0] - t0) * 1e-9 for r in rr], rtol=0, atol=1e-12)
    assert [g[1] for g in got] == [r[1] for r in rr]
    assert [g[2] for g in got] == [r[2] for r in rr]
    np.testing.assert_array_equal([g[3] for g in got], [r[3] for r in rr])
    assert back.anchor_ids.tolist() == sorted(ref["anchors"])
    np.testing.assert_array_equal(back.anchors, [ref["anchors"][a] for a in back.anchor_ids])
    tr = np.asarray(ref["truth"], float)
    # a CSV's seconds go through Unix time (1.7e9 s): float64 resolves that to about 0.2 us
    np.testing.assert_allclose(
        back.truth_t,
        (np.asarray([r[0] for r in ref["truth"]]) - t0) * 1e-9,
        rtol=0,
        atol=1e-6 if shape == "array" else 1e-12,
    )
    np.testing.assert_array_equal(back.truth_pos, tr[:, 1:4])
    np.testing.assert_allclose(back.truth_quat, tr[:, 4:8], rtol=0, atol=1e-15)
    np.testing.assert_allclose(back.height_t, [(r[0] - t0) * 1e-9 for r in ref["height"]], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(back.height_m, [r[1] for r in ref["height"]])
    # filter-ready: every range lands on its own IMU step of the Flight grid (with two tags and no
    # lever arms the tags share an anchor's column, so their ranges 0.5 ms apart collide)
    if back.range_tag is None:
        assert int(np.asarray(to_flight(back).range_mask).sum()) == len(rr)


def _data_equal(a, b, truth=True) -> None:
    for f in (
        "anchor_ids",
        "anchors",
        "imu_t",
        "accel",
        "gyro",
        "range_t",
        "range_anchor",
        "range_m",
        "range_tag",
        "height_t",
        "height_m",
        "uwb_pos_t",
        "uwb_pos",
    ) + (("truth_t", "truth_pos", "truth_quat") if truth else ()):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=f)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("shape", ["topics", "array", "records", "pattern"])
def test_convert_and_inspect_round_trip(tmp_path, fmt, shape):
    msgs, ref, ts = _scene(fmt, shape)
    bag = _write(tmp_path / "rec", fmt, msgs, ts)
    work = tmp_path / "maps"
    work.mkdir()
    (work / "hand.toml").write_text(MAPS[shape])
    _files(work, ref, shape)
    ds = convert_rosbag(bag, tmp_path / "out", work / "hand.toml")
    back = read_dataset(tmp_path / "out")
    _check(back, ref, shape)
    assert any("outside [min_range, max_range]" in r for r in ds.report)
    if shape == "array":
        assert any("dropped 80 empty range slot(s)" in r for r in ds.report)  # 4 unused slots x 20 messages
        assert any("converted from body axes FRD, g, deg/s" in n for n in back.meta["notes"])
    if shape == "pattern":
        assert back.range_tag is not None and sorted(set(back.range_tag)) == ["T1", "T2"]
        assert any("/imu/data: 100 message(s) without a usable header stamp" in r for r in ds.report)

    # the draft map from --inspect converts the bag to the same data, unchanged
    draft = suggest_map(inspect_bag(bag), bag.name)
    (work / "draft.toml").write_text(draft)
    load_map(work / "draft.toml")
    ds2 = convert_rosbag(bag, tmp_path / "out2", work / "draft.toml")
    # the array scene's mocap is a separate file, which a draft cannot know: it says how to add it
    _data_equal(ds, ds2, truth=shape != "array")
    if shape == "array":
        assert ds2.truth_t is None and "mocap.csv" in draft
        assert 'frame = "FRD"' in draft and 'accel_unit = "g"' in draft and 'gyro_unit = "deg/s"' in draft


def test_custom_type_only_in_the_bag(tmp_path):
    """The LinkTrack types exist in no typestore of rosbags: the ROS1 and mcap bags carry them."""
    from rosbags.typesys import Stores, get_typestore

    for s in (Stores.ROS1_NOETIC, Stores.ROS2_HUMBLE, Stores.LATEST):
        assert "nlink_parser/msg/LinktrackNodeframe2" not in get_typestore(s).fielddefs
    infos = {i.topic: i for i in inspect_bag(_write(tmp_path / "r", "mcap", *_scene("mcap", "records")[::2]))}
    i = infos["/nlink_linktrack_nodeframe2"]
    assert i.msgtype == "nlink_parser/msg/LinktrackNodeframe2" and i.count == 20 and abs(i.rate_hz - 10.0) < 1e-9
    assert resolve(i.samples[0], "nodes[].id") == [1, 2, 3]  # node 0 is missing from the first frame


def test_ros2_bag_without_definitions_takes_msg_dir(tmp_path):
    """An older ROS2 bag stores no message definitions: the map's msg_dir supplies the .msg files."""
    msgs, ref, ts = _scene("sqlite3", "records")
    bag = _write(tmp_path / "rec", "sqlite3", msgs, ts)
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as con:
        con.execute("DELETE FROM message_definitions")
        con.execute("UPDATE topics SET type_description_hash = ''")
    meta = (bag / "metadata.yaml").read_text()
    (bag / "metadata.yaml").write_text(
        "\n".join(ln for ln in meta.splitlines() if "type_description_hash" not in ln and "RIHS01_" not in ln)
    )
    work = tmp_path / "m"
    (work / "nlink_parser" / "msg").mkdir(parents=True)
    for name, text in LINKTRACK.items():
        (work / "nlink_parser" / "msg" / f"{name.split('/')[-1]}.msg").write_text(text)
    (work / "no_defs.toml").write_text(MAPS["records"])
    with pytest.raises(InputError, match=r"LinktrackNodeframe2.*msg_dir"):
        convert_rosbag(bag, tmp_path / "o", work / "no_defs.toml")
    (work / "with_defs.toml").write_text('msg_dir = "."\n' + MAPS["records"])
    convert_rosbag(bag, tmp_path / "o", work / "with_defs.toml")
    _check(read_dataset(tmp_path / "o"), ref, "records")
    # --inspect lists the topic without definitions, and drafts its ranges once --msg-dir gives them
    blind = {i.topic: i for i in inspect_bag(bag)}["/nlink_linktrack_nodeframe2"]
    assert blind.count == 20 and blind.samples is None
    assert "nodes[].dis" not in suggest_map(inspect_bag(bag))
    draft = suggest_map(inspect_bag(bag, msg_dir=work), bag.name, work)
    assert 'value = "nodes[].dis"' in draft
    (tmp_path / "draft.toml").write_text(draft)
    convert_rosbag(bag, tmp_path / "o2", tmp_path / "draft.toml")
    _check(read_dataset(tmp_path / "o2"), ref, "records")


def test_array_anchor_names_yaml_anchors_and_transform_stamped(tmp_path):
    """anchors = [...] names the array's indices; YAML anchor files; a TransformStamped truth topic."""
    msgs, _, ts = _scene("ros1", "array")
    T = ts.types
    for ns, _, _, _ in [m for m in msgs if m[1] == "/imu/data"][::2]:
        t = (ns - T0) * 1e-9
        p, q = _pos(t), _quat(t)
        hdr = T["std_msgs/msg/Header"](
            seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="world"
        )
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
        )
        msgs.append(
            (
                ns,
                "/mocap/tf",
                "geometry_msgs/msg/TransformStamped",
                T["geometry_msgs/msg/TransformStamped"](header=hdr, child_frame_id="drone", transform=tr),
            )
        )
    bag = _write(tmp_path / "rec", "ros1", msgs, ts)
    names = ["AN0", "AN1", "AN2", "AN3", "x4", "x5", "x6", "x7"]
    (tmp_path / "anchors.yaml").write_text(
        "".join(f"{n}: [{x}, {y}, {z}]\n" for n, (x, y, z) in zip(names, ANCHORS.values()))
    )
    text = MAPS["array"].replace('value = "dis_arr"', f'value = "dis_arr"\nanchors = {names!r}'.replace("'", '"'))
    text = text.replace('file = "anchors.csv"', 'file = "anchors.yaml"')
    text = text.replace(
        'file = "mocap.csv"\ntime_offset_s = 1700000000.0', 'topic = "/mocap/tf"\nparent = "world"\nchild = "drone"'
    )
    (tmp_path / "m.toml").write_text(text)
    convert_rosbag(bag, tmp_path / "o", tmp_path / "m.toml")
    back = read_dataset(tmp_path / "o")
    assert back.anchor_ids.tolist() == ["AN0", "AN1", "AN2", "AN3"]
    np.testing.assert_array_equal(back.anchors, list(ANCHORS.values()))
    assert sorted(set(back.anchor_ids[back.range_anchor])) == ["AN0", "AN1", "AN2", "AN3"]
    assert back.truth_t.size == len([m for m in msgs if m[1] == "/mocap/tf"])
    np.testing.assert_allclose(
        back.truth_pos,
        [_pos((ns - T0) * 1e-9) for ns, tp, _, _ in sorted(msgs, key=lambda m: m[0]) if tp == "/mocap/tf"],
        rtol=0,
        atol=0,
    )


# ---------------------------------------------------------------------------------------------
# Bad maps and bags: one InputError naming the topic / field and the fix


def _bag_and_map(tmp_path, fmt="ros1", shape="records", empty_topics=()):
    msgs, _, ts = _scene(fmt, shape, duration=1.0)
    bag = _write(tmp_path / "rec", fmt, msgs, ts, empty_topics)
    return bag, MAPS[shape]


@pytest.mark.parametrize(
    "edit,match",
    [
        (
            ("/imu/data", "/imu/nope"),
            r"\[imu\].*topic '/imu/nope' is not in the bag \(topics of type sensor_msgs/Imu: "
            r"/imu/data\); fix the map's imu.topic",
        ),
        (
            ('value = "nodes[].dis"', 'value = "nodes[].dist"'),
            r"\[ranges\[0\]\.value\] field path 'nodes\[\]\.dist' does not resolve on /nlink_linktrack_nodeframe2 "
            r"\(nlink_parser/LinktrackNodeframe2\): 'dist' is not a field of nlink_parser/msg/LinktrackNode2 \(fields: role, id, "
            r"dis, fp_rssi, rx_rssi\)",
        ),
        (
            ('id = "nodes[].id"\n[anchors]', 'id = "nodes.id"\n[anchors]'),
            r"\[ranges\[0\]\.id\] 'id' is for a list of records",
        ),
        (('topic = "/odom"', 'topic = "/odom"\nchild = "x"\nparnt = "y"'), r"\[truth\.parnt\] unknown key 'parnt'"),
        (("[imu]", '[imu]\nframe = "FLD"'), r"\[imu\.frame\] frame 'FLD' is left-handed"),
        (("[imu]", '[imu]\ngyro_unit = "rpm"'), r"\[imu\.gyro_unit\] unknown gyro_unit 'rpm'"),
        (("[imu]", '[imu]\ntime = "stamp"'), r"\[imu\.time\] time must be 'header'"),
        (
            ('position = "nodes[].pos_3d"', 'position = "nodes[].pos"'),
            r"\[anchors\.position\] field path 'nodes\[\]\.pos'",
        ),
        (("[[ranges]]", "x = [[ranges]]"), r"not valid TOML"),
    ],
)
def test_bad_maps(tmp_path, edit, match):
    bag, text = _bag_and_map(tmp_path)
    assert edit[0] in text
    (tmp_path / "m.toml").write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(InputError, match=match):
        convert_rosbag(bag, tmp_path / "o", tmp_path / "m.toml")


def test_imu_units_not_declared(tmp_path):
    """An IMU in g and deg/s with no units in the map: an error naming the map key to set."""
    msgs, ref, ts = _scene("ros1", "array", duration=1.0)
    bag = _write(tmp_path / "rec", "ros1", msgs, ts)
    _files(tmp_path, ref, "array")
    text = MAPS["array"].replace('accel_unit = "g"\n', "").replace('gyro_unit = "deg/s"\n', "")
    (tmp_path / "m.toml").write_text(text)
    with pytest.raises(
        InputError, match=r"\[imu.accel_unit\] /imu/data: median \|accel\| is 0.99.*set accel_unit = \"g\""
    ):
        convert_rosbag(bag, tmp_path / "o", tmp_path / "m.toml")
    (tmp_path / "m.toml").write_text(text.replace('frame = "FRD"', 'frame = "FRD"\naccel_unit = "g"'))
    with pytest.raises(InputError, match=r"\[imu.gyro_unit\] .*looks like deg/s.*set gyro_unit = \"deg/s\""):
        convert_rosbag(bag, tmp_path / "o", tmp_path / "m.toml")


def test_empty_topic_and_missing_anchor(tmp_path):
    bag, text = _bag_and_map(tmp_path, empty_topics=(("/uwb/idle", "std_msgs/msg/Float64"),))
    (tmp_path / "m.toml").write_text(text + '[[ranges]]\ntopic = "/uwb/idle"\nanchor = "0"\n')
    with pytest.raises(InputError, match=r"\[ranges\[1\]\] topic '/uwb/idle' has no messages; record it, or remove"):
        convert_rosbag(bag, tmp_path / "o", tmp_path / "m.toml")
    (tmp_path / "m2.toml").write_text(
        text.replace(
            '[anchors]\ntopic = "/nlink_linktrack_anchorframe0"\nid = "nodes[].id"\nposition = "nodes[].pos_3d"',
            "[anchors]\npositions = { 0 = [0.0, 0.0, 1.0], 1 = [4.0, 0.0, 1.0], 2 = [0.0, 4.0, 2.0] }",
        )
    )
    with pytest.raises(InputError, match=r"name anchor\(s\) 3 that have no position in anchors.positions"):
        convert_rosbag(bag, tmp_path / "o", tmp_path / "m2.toml")


@pytest.mark.parametrize("fmt", FORMATS)
def test_truncated_bag(tmp_path, fmt):
    bag, text = _bag_and_map(tmp_path, fmt)
    (tmp_path / "m.toml").write_text(text)
    f = bag if fmt == "ros1" else next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"not a readable ROS bag, or truncated|yielded no messages"):
        convert_rosbag(bag, tmp_path / "o", tmp_path / "m.toml")
    with pytest.raises(InputError):
        inspect_bag(bag)


_FUZZ_BAGS: dict = {}


def _fuzz_bag(fmt: str) -> tuple[bytes, str]:
    if fmt not in _FUZZ_BAGS:
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            msgs, _, ts = _scene(fmt, "records", duration=0.5)
            bag = _write(Path(d) / "rec", fmt, msgs, ts)
            f = bag if fmt == "ros1" else next(bag.glob("*.mcap"))
            _FUZZ_BAGS[fmt] = (f.read_bytes(), (bag / "metadata.yaml").read_text() if fmt != "ros1" else "")
    return _FUZZ_BAGS[fmt]


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    fmt=st.sampled_from(["ros1", "mcap"]),
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), min_size=1, max_size=8),
)
def test_fuzz_byte_flips(tmp_path_factory, fmt, flips):
    """A bag with flipped bytes gives an InputError or a valid dataset, never another exception."""
    data, meta = _fuzz_bag(fmt)
    blob = bytearray(data)
    for pos, val in flips:
        blob[min(int(pos * len(blob)), len(blob) - 1)] = val
    d = tmp_path_factory.mktemp("fz")
    if fmt == "ros1":
        bag = d / "rec.bag"
        bag.write_bytes(bytes(blob))
    else:
        bag = d / "rec"
        bag.mkdir()
        (bag / "rec.mcap").write_bytes(bytes(blob))
        (bag / "metadata.yaml").write_text(meta)
    (d / "m.toml").write_text(MAPS["records"])
    for call in (lambda: convert_rosbag(bag, d / "o", d / "m.toml"), lambda: suggest_map(inspect_bag(bag))):
        try:
            call()
        except InputError:
            pass


_values = st.one_of(
    st.text(max_size=12),
    st.integers(-3, 3),
    st.floats(allow_nan=True),
    st.booleans(),
    st.lists(st.one_of(st.integers(-2, 2), st.floats(-5, 5), st.text(max_size=3)), max_size=4),
)
_keys = st.sampled_from(
    sorted({k for ks in __import__("jaxnav.io.rosbag", fromlist=["_KEYS"])._KEYS.values() for k in ks} | {"bogus"})
)


@settings(max_examples=150, deadline=None)
@given(
    data=st.dictionaries(
        _keys,
        st.one_of(
            _values,
            st.dictionaries(_keys, _values, max_size=6),
            st.lists(st.dictionaries(_keys, _values, max_size=5), max_size=3),
        ),
        max_size=8,
    )
)
def test_fuzz_maps(data):
    """Any TOML-shaped table is a valid map or an InputError."""
    from jaxnav.io.rosbag import BagMap, parse_map

    try:
        assert isinstance(parse_map(data), BagMap)
    except InputError:
        pass


# ---------------------------------------------------------------------------------------------
# TIERS: the built-in map gives the files of the pre-map converter; --inspect on the real bag


#: sha256 of the files the TIERS converter wrote before it became a map of this converter.
TIERS_GS_SHA256 = {
    "flight01": {
        "anchors.csv": "9192ec9d680f9da87606a08d799c1fedaa07c4445f0c0df8c9a52a2f5cd0b8fc",
        "meta.json": "a37f97e87751e92b7fe81b438b0ba7d93ac3cc8ef12d1cb498ad5788844f0b06",
        "truth.csv": "641acfb39160bae2b8633ec2b0f6150548dcc3a5c4b3abdbae518fc4369a56ad",
        "uwb_positions.csv": "40b647b7cb937b43d9e8c19945d974e212c7e3d60da9ddd46f8ab8a42529a193",
    },
    "flight02": {
        "anchors.csv": "9192ec9d680f9da87606a08d799c1fedaa07c4445f0c0df8c9a52a2f5cd0b8fc",
        "meta.json": "1f43e5b9122ad14fba3742a0c3e1150d11c33287ff9b3eb6ecf3cde4bd3b4c45",
        "truth.csv": "af99fb6025ed7b83d0f104987fa0b84549c6bf132f8ef6f23b086ae2b1de82d6",
        "uwb_positions.csv": "5f6f6bf0398a4c12e37945db6a142974d8d30bf0a0902d48c1799da8f81df284",
    },
}


@pytest.mark.parametrize("flight", ["flight01", "flight02"])
def test_tiers_builtin_map_same_files_and_inspect(shared_data, tmp_path, flight):
    from jaxnav.io.convert_tiers import convert_tiers

    bag = shared_data / "tiers_uwb_drone_gs" / "anchors_in_room_corners" / "ANCHORS_4_TAG_1" / f"{flight}.bag"
    ds = convert_tiers(bag, tmp_path / "t")
    got = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((tmp_path / "t").iterdir())}
    assert got == TIERS_GS_SHA256[flight]
    # a map drafted by --inspect alone converts this third-party bag to the same data files
    draft = suggest_map(inspect_bag(bag), bag.name)
    (tmp_path / "d.toml").write_text(draft)
    ds2 = convert_rosbag(bag, tmp_path / "d", tmp_path / "d.toml")
    _data_equal(ds, ds2)
    for name in ("anchors.csv", "truth.csv", "uwb_positions.csv"):
        assert (tmp_path / "d" / name).read_bytes() == (tmp_path / "t" / name).read_bytes()


def test_documented_maps_parse():
    """Every TOML example in docs/datasets.md is a valid map."""
    import re

    from jaxnav.io.rosbag import parse_map, tomllib

    doc = (Path(__file__).resolve().parents[1] / "docs" / "datasets.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", doc, re.DOTALL)
    assert len(blocks) == 4
    for b in blocks:
        m = parse_map(tomllib.loads(b), source="docs/datasets.md")
        assert m.imu is not None and m.ranges and m.anchors is not None and m.truth is not None


# ---------------------------------------------------------------------------------------------
# the CLI


def test_cli_rosbag(tmp_path, capsys):
    from jaxnav import cli

    bag, text = _bag_and_map(tmp_path, "mcap", "pattern")
    (tmp_path / "m.toml").write_text(text)
    assert cli.main(["convert", "rosbag", str(bag), str(tmp_path / "o"), "--map", str(tmp_path / "m.toml")]) == 0
    assert "4 anchors" in capsys.readouterr().out
    mcap = next(bag.glob("*.mcap"))  # the storage file of a ROS2 bag stands for its folder
    assert cli.main(["convert", "rosbag", str(mcap), "--inspect"]) == 0
    out = capsys.readouterr().out
    assert "/dwm1001/tag/{tag}/to/anchor/{anchor}/distance" in out and 'parent = "world"' in out
    (tmp_path / "d.toml").write_text(out)
    assert cli.main(["convert", "rosbag", str(bag), str(tmp_path / "o2"), "--map", str(tmp_path / "d.toml")]) == 0
    capsys.readouterr()
    for argv, what in [
        (["convert", "rosbag", str(bag), str(tmp_path / "o3")], "--map"),
        (["convert", "rosbag", str(bag), str(tmp_path / "o3"), "--map", str(tmp_path / "none.toml")], "none.toml"),
        (["convert", "rosbag", str(tmp_path / "nobag"), "--inspect"], "nobag"),
        (["convert", "tiers", str(bag), str(tmp_path / "o3"), "--map", str(tmp_path / "m.toml")], "rosbag"),
    ]:
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and what in err, err
    (tmp_path / "bad.toml").write_text(text.replace("/imu/data", "/imu/other"))
    assert cli.main(["convert", "rosbag", str(bag), str(tmp_path / "o4"), "--map", str(tmp_path / "bad.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/imu/other" in err and "--inspect" in err
    shutil.rmtree(tmp_path / "o", ignore_errors=True)
