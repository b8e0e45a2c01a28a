"""How many threads XLA's CPU runtime gives a jaxnav program.

A filter run is a long serial chain of tiny operations (16 × 16 products, 26-vectors, scalar
updates).  XLA's CPU runtime executes the operations of each scan step as a dataflow graph on a
thread pool with one thread per core, and for operations this small the hand-offs between threads
cost more than the operations themselves: on the 2-core benchmark machine a single 12 000-step
two-level run takes about 3× longer with the default pool than with one thread (BENCHMARKS.md,
"Runtime threads").  Large batches are the other way round: their operations are big enough to
gain from a second core.

XLA reads the pool size from the environment variable ``PJRT_NPROC`` once, when JAX creates its
CPU backend (the first computation or ``jax.devices()`` call), so it has to be chosen before that;
:func:`set_cpu_threads` does it and says whether it was in time.  The ``jaxnav`` command line
chooses per sub-command (``--threads``).
"""
from __future__ import annotations

import os
import warnings

ENV = "PJRT_NPROC"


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
        warnings.warn(f"jaxnav: JAX's backend has already started; {ENV}={n} would take effect only "
                      f"in a new process (set it in the environment before running Python)", stacklevel=2)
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
