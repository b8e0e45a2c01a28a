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

The reader is the generic ROS bag converter (:mod:`jaxnav.io.rosbag`) with the built-in topic map
:data:`TIERS_MAP_TOML`.
"""

from __future__ import annotations

from pathlib import Path

from jaxnav.io.dataset import Dataset
from jaxnav.io.rosbag import BagMap, _Texts, convert_rosbag, parse_map, tomllib

IMU_TOPIC = "/mavros/imu/data_raw"
HEIGHT_TOPIC = "/tfmini_ros_node/TFmini"

#: The TIERS topics as a topic map of the generic ROS bag converter (docs/datasets.md, "ROS bags").
TIERS_MAP_TOML = f"""
[imu]
topic = "{IMU_TOPIC}"
frame = "FLU"
required = false

[[ranges]]
topic = "/dwm1001/tag/{{tag}}/to/anchor/{{anchor}}/distance"
required = false

[anchors]
topic = "/dwm1001/anchor/{{anchor}}/position"
note = "anchors = median of /dwm1001/anchor/*/position (DRTLS-reported positions, mocap frame)"

[truth]
topic = "/vrpn_client_node/{{body}}/pose"
required = false

[height]
topic = "{HEIGHT_TOPIC}"
note = "height.csv from {HEIGHT_TOPIC} (TFmini lidar range, m)"
required = false

[uwb_positions]
topic = "/dwm1001/tag/{{tag}}/position"
note = "uwb_positions.csv = DRTLS tag {{tag}} position estimates (the GS README says they lag the mocap by about 400 ms)"
required = false
"""

_TEXTS = _Texts(
    source="TIERS UWB drone dataset bag {bag}",
    glitch_hint="the DRTLS driver sometimes publishes another anchor's position on this topic",
    no_imu_report="no {imu}: ground-station layout, exported {what} only; no INS run is possible (meta.json imu=false)",
    no_imu_note="ground-station recording: NO IMU and no raw ranges; no INS run is possible",
)


def tiers_map() -> BagMap:
    """The built-in topic map of the TIERS UWB drone dataset bags (:data:`TIERS_MAP_TOML`)."""
    return parse_map(tomllib.loads(TIERS_MAP_TOML), source="built-in TIERS map")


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
    return convert_rosbag(src, out_dir, tiers_map(), name=name, _texts=_TEXTS)
