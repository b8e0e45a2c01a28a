"""``jaxnav convert {aer1513,miluv,tiers,rosbag} SRC DIR``: write a recording in the canonical dataset layout.

Prints one paragraph: durations, rates, anchors, ranges and every repair made.  User errors
(missing files, bad columns, unknown robot, a bad topic map, …) raise
:class:`jaxnav.errors.InputError`, which the CLI prints as one line with exit status 2.

``jaxnav convert rosbag BAG --inspect`` prints the bag's topics and a draft topic map (TOML).
"""

from __future__ import annotations

import argparse

from jaxnav.errors import InputError

SOURCES = ("aer1513", "miluv", "tiers", "rosbag")


def add_parser(sub) -> argparse.ArgumentParser:
    """Register ``convert`` on an ``argparse`` sub-parsers object."""
    p = sub.add_parser(
        "convert",
        help="convert a recording (AER1513 .mat, MILUV experiment, TIERS bag, any ROS bag with a topic map) to "
        "the canonical dataset layout",
        description=(
            "Convert a recording into the canonical dataset layout (imu.csv, ranges.csv, anchors.csv, "
            "truth.csv, height.csv, meta.json; see docs/datasets.md). SRC is an AER1513 .mat file, a MILUV "
            "experiment folder, a TIERS ROS1 .bag, or (rosbag) any ROS1 .bag or ROS2 bag folder with a TOML "
            "topic map given by --map; 'rosbag SRC --inspect' prints the topics and a draft map."
        ),
    )
    p.add_argument("source", choices=SOURCES, help="the recording's format")
    p.add_argument(
        "src",
        help="input: .mat file (aer1513), experiment folder (miluv), .bag (tiers), .bag or ROS2 bag folder (rosbag)",
    )
    p.add_argument(
        "out", nargs="?", default=None, help="output dataset folder (created; canonical files in it are replaced)"
    )
    p.add_argument("--robot", default=None, help="MILUV robot (ifo001, ifo002, ifo003); default ifo001")
    p.add_argument("--config", default=None, help="MILUV config/ folder (default: searched above SRC)")
    p.add_argument("--constellation", default=None, help="MILUV anchor constellation (default: experiments.csv)")
    p.add_argument("--map", dest="map", default=None, help="rosbag: the TOML topic map (docs/datasets.md)")
    p.add_argument(
        "--inspect",
        action="store_true",
        help="rosbag: print the bag's topics, types, counts, rates and a draft topic map, and stop",
    )
    p.add_argument(
        "--msg-dir",
        default=None,
        help="rosbag --inspect: folder of <package>/msg/<Type>.msg files for a ROS2 bag without message definitions",
    )
    p.add_argument("--name", default=None, help="dataset name written to meta.json")
    p.set_defaults(func=run)
    return p


def convert(
    source: str,
    src: str,
    out: str,
    *,
    robot: str | None = None,
    config: str | None = None,
    constellation: str | None = None,
    name: str | None = None,
    map: str | None = None,
):
    """Dispatch to the converter for ``source``; returns the :class:`jaxnav.io.dataset.Dataset`."""
    if source != "miluv" and (robot or config or constellation):
        raise InputError(f"--robot/--config/--constellation apply to 'miluv' only, not {source!r}", field="options")
    if source != "rosbag" and map:
        raise InputError(f"--map applies to 'rosbag' only, not {source!r}", field="options")
    if source == "aer1513":
        from jaxnav.io.convert_aer1513 import convert_aer1513

        return convert_aer1513(src, out, name=name)
    if source == "miluv":
        from jaxnav.io.convert_miluv import convert_miluv

        return convert_miluv(
            src, out, robot=robot or "ifo001", config_dir=config, constellation=constellation, name=name
        )
    if source == "tiers":
        from jaxnav.io.convert_tiers import convert_tiers

        return convert_tiers(src, out, name=name)
    if source == "rosbag":
        from jaxnav.io.rosbag import convert_rosbag

        if not map:
            raise InputError(
                "give the topic map with --map MAP.toml (draft one with 'jaxnav convert rosbag "
                f"{src} --inspect > MAP.toml')",
                field="--map",
            )
        return convert_rosbag(src, out, map, name=name)
    raise InputError(f"unknown source {source!r}; choose one of {', '.join(SOURCES)}", field="source")


def run(args: argparse.Namespace) -> int:
    """Run the conversion (or the inspection) and print the summary; returns the exit status (0)."""
    from pathlib import Path

    if args.inspect or args.msg_dir:
        if args.source != "rosbag":
            raise InputError(f"--inspect/--msg-dir apply to 'rosbag' only, not {args.source!r}", field="options")
        if not args.inspect:
            raise InputError(
                "--msg-dir is for --inspect; in a conversion the map's msg_dir key names the folder", field="--msg-dir"
            )
        if args.out is not None or args.map:
            raise InputError("--inspect prints a draft map and writes nothing; drop OUT and --map", field="--inspect")
        from jaxnav.io.rosbag import inspect_bag, suggest_map

        print(suggest_map(inspect_bag(args.src, args.msg_dir), Path(args.src).name, args.msg_dir), end="")
        return 0
    if args.out is None:
        raise InputError("give the output dataset folder after SRC", field="out")
    from jaxnav.io.dataset import summary

    ds = convert(
        args.source,
        args.src,
        args.out,
        robot=args.robot,
        config=args.config,
        constellation=args.constellation,
        name=args.name,
        map=args.map,
    )
    print(f"wrote {args.out}: " + summary(ds))
    if not ds.has_imu:
        print(
            'NOTE: this recording has no IMU; no INS run is possible on it (meta.json "imu": false). '
            "Its anchors, truth and UWB-system positions were exported for UWB-only evaluation."
        )
    return 0
