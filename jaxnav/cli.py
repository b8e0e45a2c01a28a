"""The ``jaxnav`` command line: argument parsing and printing only.

Each sub-command lives in ``jaxnav/commands/<name>.py`` and exposes ``add_parser(subparsers)``
(registering itself with ``set_defaults(func=run)``) and ``run(args) -> int``.  Any
:class:`jaxnav.errors.JaxnavError` becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from jaxnav.errors import JaxnavError

COMMANDS = ("demo", "run", "check_jacobians", "denoise", "allan", "convert", "sweep", "tune", "team")
#: XLA CPU threads per sub-command when ``--threads`` is not given (see :mod:`jaxnav.runtime`):
#: one for the filter runs and batches (3x faster single runs, faster batches on the benchmark
#: machine), XLA's default (0, one per core) for ``tune``, whose reverse pass gains from the pool
DEFAULT_THREADS = {"tune": 0}


def default_threads(command: str) -> int:
    """``--threads`` when not given: :data:`DEFAULT_THREADS`, but 0 (XLA's pool) whenever the
    environment asks for several CPU devices (``--xla_force_host_platform_device_count`` in
    ``XLA_FLAGS`` or ``JAX_NUM_CPU_DEVICES``), whose shards would otherwise share one thread."""
    import os
    import re

    m = re.search(r"xla_force_host_platform_device_count=(\d+)", os.environ.get("XLA_FLAGS", ""))
    n_dev = max(int(m.group(1)) if m else 1, int(os.environ.get("JAX_NUM_CPU_DEVICES", "1") or 1))
    return 0 if n_dev > 1 else DEFAULT_THREADS.get(command, 1)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxnav", description="INS + UWB fusion positioning in JAX")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="threads of XLA's CPU runtime (PJRT_NPROC; 0: one per core).  Default: 1, except "
        "0 for tune and with several CPU devices; an explicit PJRT_NPROC in the "
        "environment wins",
    )
    parser.add_argument(
        "--loop-kernels",
        type=int,
        default=None,
        metavar="BYTES",
        help="let XLA's CPU compiler turn loops whose buffers total under BYTES into one "
        "kernel each (jaxnav.runtime.set_cpu_loop_kernels; 0: XLA's default of 1 kB).  "
        "Default: 1000000, about 3x faster single runs; a threshold already in "
        "XLA_FLAGS wins",
    )
    parser.add_argument(
        "--library-fusions",
        default=None,
        metavar="TYPES",
        help="operations XLA's CPU compiler may hand to its YNNPACK library, comma-separated "
        "(jaxnav.runtime.set_cpu_library_fusions; 'xla': XLA's default).  Default: 'dot' (faster "
        "batched sweeps); a choice already in XLA_FLAGS wins",
    )
    parser.add_argument(
        "--fusion-emitters",
        choices=("elemental", "mlir", "xla"),
        default=None,
        help="code generator of XLA's CPU fusions (jaxnav.runtime.set_cpu_fusion_emitters; "
        "'xla': XLA's default, which is 'mlir').  Default: 'elemental' (faster to compile and "
        "to run here); a choice already in XLA_FLAGS wins",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"jaxnav.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from jaxnav.runtime import (
        FUSION_EMITTERS,
        LIBRARY_FUSIONS,
        LOOP_KERNEL_BYTES,
        set_cpu_fusion_emitters,
        set_cpu_library_fusions,
        set_cpu_loop_kernels,
        set_cpu_threads,
        use_compilation_cache,
    )

    threads = args.threads if args.threads is not None else default_threads(args.command)
    if threads < 0:
        parser.error(f"--threads must be >= 0 (got {threads})")
    loop_bytes = args.loop_kernels if args.loop_kernels is not None else LOOP_KERNEL_BYTES
    if loop_bytes < 0:
        parser.error(f"--loop-kernels must be >= 0 (got {loop_bytes})")
    # all before any sub-command starts JAX
    set_cpu_threads(threads, warn=args.threads is not None)
    set_cpu_loop_kernels(loop_bytes, warn=args.loop_kernels is not None)
    lib = LIBRARY_FUSIONS if args.library_fusions is None else args.library_fusions
    set_cpu_library_fusions(None if lib == "xla" else lib, warn=args.library_fusions is not None)
    emit = {"elemental": False, "mlir": True, "xla": None, None: FUSION_EMITTERS}[args.fusion_emitters]
    set_cpu_fusion_emitters(emit, warn=args.fusion_emitters is not None)
    use_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except JaxnavError as exc:
        print(f"jaxnav {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
