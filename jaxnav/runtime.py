"""How many threads XLA's CPU runtime gives a jaxnav program.

A filter run is a long serial chain of tiny operations (16 × 16 products, 26-vectors, scalar
updates).  XLA's CPU runtime executes the operations of each scan step as a dataflow graph on a
thread pool with one thread per core, and for operations this small the hand-offs between threads
cost more than the operations themselves: on a 2-core CPU a single 12 000-step two-level run takes
about 3× longer with the default pool than with one thread (docs/design_notes.md, "One XLA thread").  Large batches are the other way round: their operations are big enough to
gain from a second core.

XLA reads the pool size from the environment variable ``PJRT_NPROC`` once, when JAX creates its
CPU backend (the first computation or ``jax.devices()`` call), so it has to be chosen before that;
:func:`set_cpu_threads` does it and says whether it was in time.  The ``jaxnav`` command line
chooses per sub-command (``--threads``).

**Loop kernels.**  Since jaxlib 0.4.32 XLA's CPU runtime runs every operation of a loop body as a
separate "thunk", with a fixed cost each; a filter step is dozens of them.  XLA can instead compile
a while loop into one kernel when its buffers are small (the option
``xla_cpu_small_while_loop_byte_threshold``, 1 kB by default, far below a filter's step loop).
:func:`set_cpu_loop_kernels` raises it for this process (``XLA_FLAGS``, read when the backend
starts).  With the engine's fused products (``products`` of :func:`jaxnav.filter.run`) a single
two-level run is then about 3× faster, and its gradient too; the estimates agree to rounding.
Loops that hold operations XLA cannot put in such a kernel (dots handed to its YNNPACK library, as
in the vmapped batches; scatters; sorts) run as before.  The ``jaxnav`` command line sets it
(``--loop-kernels``).

**Library fusions.**  XLA's CPU compiler hands some operations to its YNNPACK library (the
option ``xla_cpu_experimental_ynn_fusion_type``).  For dots that pays; for the small reductions
of a filter step under ``vmap`` (``P Hᵀ``, 3 × 3 and 4 × 4 rotation products, one per run) each
library call costs more than the reduction, and it keeps the reduction out of XLA's own fused
loops.  :func:`set_cpu_library_fusions` limits the library to dots for this process
(:data:`LIBRARY_FUSIONS`): the B = 1024 sweep kernel ran 1.2× (float64) and 1.3–1.9× (float32)
faster, measured in separate processes (docs/design_notes.md); single runs, whose step loop is
one kernel, do not change.  The ``jaxnav`` command line sets it (``--library-fusions``); a jaxlib
without the option is left alone.

**Fusion emitters.**  XLA's CPU compiler generates the code of its fused loops with MLIR
"fusion emitters" by default (the option ``xla_cpu_use_fusion_emitters``); its older elemental
emitters give the same results to rounding.  For jaxnav's programs the older ones compile faster
and run faster: a 60 s two-level run compiled in 1.5–2.1 s against 1.9–2.8 s, the simulator in
1.7–2.4 s against 2.2–3.4 s, a 256-point batched sweep ran 1.2–1.4× faster (float64 and
float32), and the test suite took 585–684 s against 755–931 s from cold (docs/design_notes.md).
:func:`set_cpu_fusion_emitters` chooses them for this process (:data:`FUSION_EMITTERS`); the
``jaxnav`` command line sets it (``--fusion-emitters``); a jaxlib without the option is left
alone.

**Compiled programs kept between runs.**  Compiling a filter program takes seconds, running it
on a flight of a few thousand steps a fraction of one.  :func:`use_compilation_cache` keeps XLA's
compiled programs on disk (JAX's persistent compilation cache), so that a second run of the same
configuration on a flight of similar length (the engine pads flights to a few bucket lengths,
:func:`jaxnav.health.bucket_length`) loads them instead.  The ``jaxnav`` command line turns it on.

Known limitation (jaxlib 0.10.2): a long-lived process that compiles many different filter
programs has been seen to crash inside XLA's compiler, with this setting on or off; the same
programs compile in fresh processes.  The cause is not known.
"""

from __future__ import annotations

import os
import warnings

ENV = "PJRT_NPROC"
XLA_ENV = "XLA_FLAGS"
LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
#: the loop-kernel threshold jaxnav asks for [bytes]: its single runs' step loops and their
#: reverse passes fit (1e5 is enough for the forward run, not for the gradient)
LOOP_KERNEL_BYTES = 1_000_000


LIBRARY_OPTION = "xla_cpu_experimental_ynn_fusion_type"
#: the operations jaxnav lets XLA hand to its YNNPACK library: dots only (see the module docstring)
LIBRARY_FUSIONS = "dot"

EMITTER_OPTION = "xla_cpu_use_fusion_emitters"
#: whether jaxnav asks for XLA's MLIR fusion emitters: no (see the module docstring)
FUSION_EMITTERS = False


def backend_started() -> bool:
    """Whether JAX has already created its backends (after which the pool size is fixed)."""
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - a JAX without the private module: assume started
        return True
    return bool(xla_bridge.backends_are_initialized())


def set_cpu_threads(n: int | None, warn: bool = True) -> bool:
    """Size XLA's CPU thread pool for this process (``PJRT_NPROC``).

    Parameters
    ----------
    n : threads (≥ 1), or None / 0 to leave XLA's default (one per core) or what the environment
        already says.
    warn : warn when it comes too late (the command line's defaults pass False: a sub-command
        called in a process that already runs JAX, as the tests do, keeps that process's pool).

    Returns True if the setting will take effect, False if JAX's backend had already started (a
    warning then says so, and nothing changes).  An explicit ``PJRT_NPROC`` in the environment is
    never overridden.
    """
    if not n:
        return True
    if int(n) < 1:
        raise ValueError(f"threads must be >= 1 (got {n}); use 0 or None for XLA's default")
    if ENV in os.environ:
        return os.environ[ENV] == str(int(n))
    if backend_started():
        if not warn:
            return False
        warnings.warn(
            f"jaxnav: JAX's backend has already started; {ENV}={n} would take effect only "
            f"in a new process (set it in the environment before running Python)",
            stacklevel=2,
        )
        return False
    os.environ[ENV] = str(int(n))
    return True


def cpu_threads() -> int | None:
    """The pool size requested through ``PJRT_NPROC`` (None: XLA's default, one per core)."""
    v = os.environ.get(ENV)
    try:
        return int(v) if v is not None else None
    except ValueError:
        return None


def cpu_loop_kernel_bytes() -> int | None:
    """The loop-kernel threshold that ``XLA_FLAGS`` asks for [bytes] (None: XLA's default)."""
    import re

    m = re.search(LOOP_OPTION + r"=(\d+)", os.environ.get(XLA_ENV, ""))
    return int(m.group(1)) if m else None


def set_cpu_loop_kernels(max_bytes: int | None = LOOP_KERNEL_BYTES, warn: bool = True) -> bool:
    """Let XLA's CPU compiler turn while loops whose buffers total under ``max_bytes`` into single
    kernels, for this process (adds ``--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=N``
    to ``XLA_FLAGS``, merged into any ``--xla_backend_extra_options`` already there).

    Parameters
    ----------
    max_bytes : the threshold [bytes]; None or 0 leaves XLA's default (1 kB).
    warn : warn when it comes too late (as :func:`set_cpu_threads`).

    Returns True if the setting will take effect, False if JAX's backend had already started (a
    warning then says so, and nothing changes).  A threshold already in ``XLA_FLAGS`` is never
    overridden (True only if it is the same).  A jaxlib without the option ignores it.
    """
    if not max_bytes:
        return True
    if int(max_bytes) < 0:
        raise ValueError(f"max_bytes must be >= 0 (got {max_bytes}); 0 or None leaves XLA's default")
    n = int(max_bytes)
    have = cpu_loop_kernel_bytes()
    if have is not None:
        return have == n
    if backend_started():
        if warn:
            warnings.warn(
                f"jaxnav: JAX's backend has already started; the loop-kernel setting would take "
                f"effect only in a new process (set XLA_FLAGS=--xla_backend_extra_options="
                f"{LOOP_OPTION}={n} before running Python)",
                stacklevel=2,
            )
        return False
    flags = os.environ.get(XLA_ENV, "").split()
    opt = f"{LOOP_OPTION}={n}"
    for i, f in enumerate(flags):
        if f.startswith("--xla_backend_extra_options="):
            flags[i] = f + ("," if f.split("=", 1)[1] else "") + opt
            break
    else:
        flags.append(f"--xla_backend_extra_options={opt}")
    os.environ[XLA_ENV] = " ".join(flags)
    return True


def jaxlib_knows(option: str) -> bool:
    """Whether the installed jaxlib's XLA has the debug option ``option`` (its name is in one of
    jaxlib's shared libraries; XLA aborts on an unknown option in ``XLA_FLAGS``)."""
    import glob
    import mmap

    try:
        import jaxlib
    except ImportError:  # pragma: no cover - jax always brings jaxlib
        return False
    needle = option.encode()
    for lib in sorted(glob.glob(os.path.join(os.path.dirname(jaxlib.__file__), "*.so"))):
        try:
            with open(lib, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
                if m.find(needle) >= 0:
                    return True
        except (OSError, ValueError):
            continue
    return False


def _xla_flag(option: str) -> str | None:
    """The value that ``XLA_FLAGS`` gives ``--option`` (None: not there)."""
    import re

    m = re.search("--" + option + r"=(\S*)", os.environ.get(XLA_ENV, ""))
    return m.group(1) if m else None


def _set_xla_flag(option: str, value: str, what: str, warn: bool) -> bool:
    """Append ``--option=value`` to ``XLA_FLAGS`` unless it holds the option already (True only if
    with the same value), jaxlib lacks it, or the backend has started (False; a warning naming
    ``what`` if ``warn``)."""
    have = _xla_flag(option)
    if have is not None:
        return have == value
    if not jaxlib_knows(option):
        return False
    if backend_started():
        if warn:
            warnings.warn(
                f"jaxnav: JAX's backend has already started; the {what} setting would take "
                f"effect only in a new process (set XLA_FLAGS=--{option}={value} before running Python)",
                stacklevel=3,
            )
        return False
    os.environ[XLA_ENV] = (os.environ.get(XLA_ENV, "") + f" --{option}={value}").strip()
    return True


def cpu_library_fusions() -> str | None:
    """The YNNPACK fusion types that ``XLA_FLAGS`` asks for (None: XLA's default)."""
    return _xla_flag(LIBRARY_OPTION)


def set_cpu_library_fusions(types: str | None = LIBRARY_FUSIONS, warn: bool = True) -> bool:
    """Limit the operations XLA's CPU compiler hands to its YNNPACK library, for this process
    (adds ``--xla_cpu_experimental_ynn_fusion_type=TYPES`` to ``XLA_FLAGS``).

    Parameters
    ----------
    types : comma-separated fusion types (``"dot"``, ``"dot,reduce"``, ``""`` for none); None
        leaves XLA's default.
    warn : warn when it comes too late (as :func:`set_cpu_threads`).

    Returns True if the setting will take effect, False if JAX's backend had already started (a
    warning then says so), if ``XLA_FLAGS`` already holds another choice (never overridden), or
    if the installed jaxlib does not have the option (nothing is set).
    """
    if types is None:
        return True
    return _set_xla_flag(LIBRARY_OPTION, types, "library-fusion", warn)


def cpu_fusion_emitters() -> bool | None:
    """Whether ``XLA_FLAGS`` asks for XLA's MLIR fusion emitters (None: XLA's default, on)."""
    v = _xla_flag(EMITTER_OPTION)
    return None if v is None else v.lower() in ("true", "1")


def set_cpu_fusion_emitters(use: bool | None = FUSION_EMITTERS, warn: bool = True) -> bool:
    """Choose the code generator of XLA's CPU fusions for this process (adds
    ``--xla_cpu_use_fusion_emitters=true|false`` to ``XLA_FLAGS``).

    Parameters
    ----------
    use : bool or None
        False (jaxnav's default, :data:`FUSION_EMITTERS`) for XLA's elemental emitters, True for
        its MLIR fusion emitters; None leaves XLA's default (the MLIR ones).
    warn : bool
        Warn when it comes too late (as :func:`set_cpu_threads`).

    Returns
    -------
    bool
        True if the setting will take effect; False as for :func:`set_cpu_library_fusions`.
    """
    if use is None:
        return True
    return _set_xla_flag(EMITTER_OPTION, "true" if use else "false", "fusion-emitter", warn)


#: the environment variable naming the folder of jaxnav's compilation cache ("off": none)
CACHE_ENV = "JAXNAV_CACHE_DIR"
#: the most the cache keeps on disk [bytes]; the least recently used programs go first
CACHE_MAX_BYTES = 2 * 2**30


def default_cache_dir() -> str:
    """``$JAXNAV_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxnav/xla`` (``~/.cache/jaxnav/xla``)."""
    if os.environ.get(CACHE_ENV):
        return os.environ[CACHE_ENV]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxnav", "xla")


def use_compilation_cache(path: str | None = None) -> str | None:
    """Keep compiled XLA programs on disk in ``path`` (default :func:`default_cache_dir`) for later
    runs, at most :data:`CACHE_MAX_BYTES`.  A cache chosen already (``JAX_COMPILATION_CACHE_DIR``,
    or ``jax_compilation_cache_dir`` set in this process) is kept; ``JAXNAV_CACHE_DIR=off`` turns
    it off.  Returns the folder in use, or None."""
    import jax

    chosen = getattr(jax.config, "jax_compilation_cache_dir", None) or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if chosen:
        return chosen
    path = path or default_cache_dir()
    if path.lower() == "off":
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", path)
    if getattr(jax.config, "jax_compilation_cache_max_size", 0) < 0:
        jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    return path
