"""``jaxnav convert {aer1513,miluv,tiers} SRC DIR``: write a recording in the canonical dataset layout.

Prints one paragraph: durations, rates, anchors, ranges and every repair made.  User errors
(missing files, bad columns, unknown robot, …) raise :class:`jaxnav.errors.InputError`, which the
CLI prints as one line with exit status 2.
"""
from __future__ import annotations

import argparse

from jaxnav.errors import InputError

SOURCES = ("aer1513", "miluv", "tiers")


def add_parser(sub) -> argparse.ArgumentParser:
    """Register ``convert`` on an ``argparse`` sub-parsers object."""
    p = sub.add_parser(
        "convert",
        help="convert a recording (AER1513 .mat, MILUV experiment, TIERS bag) to the canonical dataset layout",
        description=(
            "Convert a recording into the canonical dataset layout (imu.csv, ranges.csv, anchors.csv, "
            "truth.csv, height.csv, meta.json; see docs/datasets.md). SRC is an AER1513 .mat file, a MILUV "
            "experiment folder, or a TIERS ROS1 .bag."
        ),
    )
    p.add_argument("source", choices=SOURCES, help="the recording's format")
    p.add_argument("src", help="input: .mat file (aer1513), experiment folder (miluv) or .bag (tiers)")
    p.add_argument("out", help="output dataset folder (created; canonical files in it are replaced)")
    p.add_argument("--robot", default=None, help="MILUV robot (ifo001, ifo002, ifo003); default ifo001")
    p.add_argument("--config", default=None, help="MILUV config/ folder (default: searched above SRC)")
    p.add_argument("--constellation", default=None, help="MILUV anchor constellation (default: experiments.csv)")
    p.add_argument("--name", default=None, help="dataset name written to meta.json")
    p.set_defaults(func=run)
    return p


def convert(source: str, src: str, out: str, *, robot: str | None = None, config: str | None = None,
            constellation: str | None = None, name: str | None = None):
    """Dispatch to the converter for ``source``; returns the :class:`jaxnav.io.dataset.Dataset`."""
    if source != "miluv" and (robot or config or constellation):
        raise InputError(f"--robot/--config/--constellation apply to 'miluv' only, not {source!r}",
                         field="options")
    if source == "aer1513":
        from jaxnav.io.convert_aer1513 import convert_aer1513

        return convert_aer1513(src, out, name=name)
    if source == "miluv":
        from jaxnav.io.convert_miluv import convert_miluv

        return convert_miluv(src, out, robot=robot or "ifo001", config_dir=config,
                             constellation=constellation, name=name)
    if source == "tiers":
        from jaxnav.io.convert_tiers import convert_tiers

        return convert_tiers(src, out, name=name)
    raise InputError(f"unknown source {source!r}; choose one of {', '.join(SOURCES)}", field="source")


def run(args: argparse.Namespace) -> int:
    """Run the conversion and print the summary paragraph; returns the exit status (0)."""
    from jaxnav.io.dataset import summary

    ds = convert(args.source, args.src, args.out, robot=args.robot, config=args.config,
                 constellation=args.constellation, name=args.name)
    print(f"wrote {args.out}: " + summary(ds))
    if not ds.has_imu:
        print("NOTE: this recording has no IMU; no INS run is possible on it (meta.json \"imu\": false). "
              "Its anchors, truth and UWB-system positions were exported for UWB-only evaluation.")
    return 0
