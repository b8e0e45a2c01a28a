"""Shared test set-up: float64 everywhere unless a test asks for float32; real-data location."""

import ctypes
import gc
import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
# Compile every worker's programs with the loop kernels, library fusions and fusion emitters that the
# commands use (jaxnav.runtime.set_cpu_loop_kernels, LOOP_KERNEL_BYTES; set_cpu_library_fusions;
# set_cpu_fusion_emitters): the tests then run the compiler
# configuration a user's `jaxnav run` gets, and the in-process command-line tests, which set it
# too, change nothing in whichever worker they start JAX in.  A single run's step loop is then
# one kernel (test_eskf and test_faults, cold, one process: 333 s -> 244 s; the whole suite's
# gain is within its run-to-run spread).  The setting itself is tested in fresh interpreters
# (tests/test_runtime.py).
from jaxnav import runtime as _runtime  # noqa: E402

_runtime.set_cpu_loop_kernels(_runtime.LOOP_KERNEL_BYTES, warn=False)
_runtime.set_cpu_library_fusions(_runtime.LIBRARY_FUSIONS, warn=False)
_runtime.set_cpu_fusion_emitters(_runtime.FUSION_EMITTERS, warn=False)
# Share compiled XLA programs between the xdist workers, the notebook kernel, the subprocess tests
# and later runs: the suite compiles the same scans many times over, and compilation dominates its
# run time.  Every program is kept (no minimum compile time): after the per-module clear below,
# the small programs of eager operations, which each module compiles again, load from the cache
# in about half the time their compilation takes.
_CACHE = os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(os.environ.get("TMPDIR", "/tmp")) / "jaxnav-xla-cache")
)
_MIN_S = float(os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", _MIN_S)

import matplotlib  # noqa: E402

matplotlib.use("Agg")


#: the modules that compile the most, heaviest first: scheduled before the rest, so that the last
#: module handed to an xdist worker is a short one and the two workers finish together
HEAVY_FIRST = (
    "test_fast_paths.py",
    "test_batch.py",
    "test_pipeline.py",
    "test_cooperative.py",
    "test_noise_ml.py",
    "test_eskf.py",
    "test_reliability.py",
    "test_runtime.py",
    "test_consistency.py",
    "test_faults.py",
    "test_placement.py",
    "test_measurements.py",
    "test_rosbag.py",
    "test_jacobians.py",
    "test_notebook.py",
    "test_augment.py",
    "test_noise.py",
)


def pytest_configure(config):
    """Under ``pytest -n N`` hand each test module whole to one worker (xdist's ``loadfile``), in
    the order of :func:`pytest_collection_modifyitems`: the tests of a module share its compiled
    programs and module fixtures, which a split by test would compile once per worker.  Only
    xdist's default (``load``) is replaced; another ``--dist`` given on the command line is kept."""
    if getattr(config.option, "dist", "no") == "load" and getattr(config.option, "numprocesses", None):
        config.option.dist = "loadfile"
        config.option.loadscopereorder = False  # keep the order below, not xdist's most-tests-first


def pytest_collection_modifyitems(config, items):
    """Put the modules of :data:`HEAVY_FIRST` first (in that order), the rest as collected."""
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop JAX's in-memory caches of compiled programs after each test module (the persistent
    cache on disk keeps them).  A worker otherwise keeps every program it compiled loaded for the
    whole suite (a resident size of 3.7 GB was seen), and long-lived workers that compile many
    programs have been seen to crash inside XLA's compiler (docs/design_notes.md)."""
    yield
    _release_memory()


#: resident size [MB] above which a test's worker drops its in-memory programs after the test
RSS_LIMIT_MB = float(os.environ.get("JAXNAV_TEST_RSS_MB", "1500"))


def _rss_mb() -> float:
    """This process's resident size [MB] (0 where ``/proc`` is missing)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        return 0.0


def _release_memory() -> None:
    """Drop JAX's compiled programs and hand the freed heap back to the system (glibc keeps it
    otherwise, and the resident size would not fall)."""
    jax.clear_caches()
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


@pytest.fixture(autouse=True)
def _bound_memory():
    """Within a module too: after any test that leaves the worker above :data:`RSS_LIMIT_MB`,
    drop its compiled programs (the next tests reload theirs from the persistent cache).  One
    module's programs alone took a worker to 2.9 GB."""
    yield
    if _rss_mb() > RSS_LIMIT_MB:
        _release_memory()


@pytest.fixture
def fresh_memory():
    """Drop the worker's compiled programs *before* the test: for the few tests that alone take a
    worker up by more than a gigabyte (a three-robot team run on 16 000-step flights), so that
    what earlier tests left loaded does not add to their peak."""
    _release_memory()
    yield


def data_root() -> Path:
    """``$JAXNAV_DATA`` or ``../shared/data`` beside the repository."""
    env = os.environ.get("JAXNAV_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    root = data_root()
    if not root.is_dir():
        # Never skip silently: real-data tests must run in CI, where ../shared exists.
        pytest.fail(f"real data not found at {root}; set JAXNAV_DATA to the shared/data folder")
    return root
