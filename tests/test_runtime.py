"""The XLA CPU thread, loop-kernel and library-fusion settings (jaxnav.runtime, ``jaxnav --threads``,
``--loop-kernels``, ``--library-fusions``): applied only before JAX starts, never overriding the environment, and speed
knobs only (the same estimates).

Each case runs in a fresh interpreter: the pool size is fixed once per process.  The interpreters
load one simulated flight from a file, and the cases without a setting share one interpreter."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

#: loads the flight of :func:`flight_file` (each interpreter would otherwise compile the simulator
#: under its own settings)
_FLIGHT = """
import os
import numpy as np
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from jaxnav.flight import Flight
with np.load(os.environ["JAXNAV_TEST_FLIGHT"]) as z:
    flight = Flight(**{k: jnp.asarray(z[k]) for k in z.files})
"""

_RUN = (
    _FLIGHT
    + """
import json
from jaxnav import filter as kf, sweep as sw
from jaxnav.models import MODELS
prep = sw.prepare(flight, "two_level_raw")
m = MODELS["two_level"]
x0, P0 = sw.initial(m, m.dim, "none", prep.params, prep.start)
est = kf.run(m, prep.params, prep.flight, x0, P0)
print(json.dumps({"env": os.environ.get("PJRT_NPROC"), "pos": est.position.tolist(), "P": est.P_diag.tolist()}))
"""
)

#: a loop whose buffers (a 64 × 64 float64 carry, 32 kB) exceed XLA's default of 1 kB (no dot:
#: XLA hands dots to YNNPACK, which keeps a loop out of one kernel at any threshold)
_LOOP = """
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
f = jax.jit(lambda a: jax.lax.fori_loop(0, 50, lambda i, c: 0.5 * jnp.sin(c) * c[::-1] + a, a))
print("one kernel" if "xla_cpu_small_call" in f.lower(jnp.eye(64)).compile().as_text() else "thunks")
"""


def _python(code, env_extra=None, argv=()):
    """Run ``code`` in a fresh interpreter without any thread or device setting of ours."""
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-c", code, *argv], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_set_cpu_threads_before_and_after_the_backend_starts():
    code = """
import os, warnings
from jaxnav import runtime
assert not runtime.backend_started()
assert runtime.set_cpu_threads(1) and os.environ["PJRT_NPROC"] == "1" and runtime.cpu_threads() == 1
assert runtime.set_cpu_threads(None) and runtime.set_cpu_threads(0)  # XLA's default: nothing to do
try:
    runtime.set_cpu_threads(-2)
    raise SystemExit("negative thread count accepted")
except ValueError as e:
    assert "threads" in str(e)
import jax
jax.devices()
assert runtime.backend_started()
del os.environ["PJRT_NPROC"]
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    assert runtime.set_cpu_threads(2) is False  # too late: a warning, and nothing changes
    assert runtime.set_cpu_threads(2, warn=False) is False
assert len(w) == 1 and "new process" in str(w[0].message), [str(x.message) for x in w]
assert "PJRT_NPROC" not in os.environ
print("ok")
"""
    assert _python(code).strip().endswith("ok")


def test_explicit_environment_wins():
    code = "from jaxnav import runtime; import os; print(runtime.set_cpu_threads(1), os.environ['PJRT_NPROC'])"
    assert _python(code, {"PJRT_NPROC": "2"}).split() == ["False", "2"]


#: ``jaxnav`` with every sub-command replaced by a report of one environment variable (argv[1]);
#: each case of argv[2] (a JSON list of ``[argv, extra environment]``) starts from the environment
#: without any thread or device setting, plus its extra.  The stubs never start JAX's backend (the
#: script checks), so each case sees the process as a fresh interpreter would.
_CLI_CASES = """
import importlib, json, os, sys
import jaxnav.cli as cli
from jaxnav import runtime
var = sys.argv[1]
for name in cli.COMMANDS:
    importlib.import_module("jaxnav.commands." + name).run = lambda args: print("SEEN", os.environ.get(var)) or 0
for argv, extra in json.loads(sys.argv[2]):
    for k in ("PJRT_NPROC", "XLA_FLAGS", "JAX_NUM_CPU_DEVICES"):
        os.environ.pop(k, None)
    os.environ.update(extra)
    cli.main(argv)
assert not runtime.backend_started()
"""


def _cli_seen(var, cases):
    """What each ``jaxnav`` case of ``cases`` (``(argv, extra env)`` pairs) set ``var`` to, in one
    interpreter (see :data:`_CLI_CASES`)."""
    out = _python(_CLI_CASES, argv=(var, json.dumps([[list(a), e or {}] for a, e in cases])))
    seen = [ln.split(" ", 1)[1] for ln in out.splitlines() if ln.startswith("SEEN ")]
    assert len(seen) == len(cases), out
    return seen


def test_command_line_default_and_option():
    """``jaxnav`` sets the pool before the sub-command runs: 1 by default, ``--threads N`` if given."""
    cases = [
        (("check-jacobians",), None, "1"),
        (("--threads", "3", "check-jacobians"), None, "3"),
        (("--threads", "0", "check-jacobians"), None, "None"),  # XLA's default
        # several CPU devices (sharded sweeps): their shards need the pool, so the default leaves it
        (("sweep", "demo"), {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}, "None"),
        (("check-jacobians",), {"JAX_NUM_CPU_DEVICES": "2"}, "None"),
        (("tune", "demo"), None, "None"),  # the reverse pass gains from the pool
    ]
    assert _cli_seen("PJRT_NPROC", [(a, e) for a, e, _ in cases]) == [want for *_, want in cases]


def test_set_cpu_loop_kernels_merges_and_respects_the_environment():
    code = """
import os, warnings
from jaxnav import runtime
assert runtime.cpu_loop_kernel_bytes() is None
assert runtime.set_cpu_loop_kernels(None) and runtime.set_cpu_loop_kernels(0)  # XLA's default: nothing
assert "XLA_FLAGS" not in os.environ
try:
    runtime.set_cpu_loop_kernels(-1)
    raise SystemExit("negative threshold accepted")
except ValueError as e:
    assert "max_bytes" in str(e)
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1 --xla_backend_extra_options=xla_cpu_disable_new_fusion_emitter"
assert runtime.set_cpu_loop_kernels(2000) and runtime.cpu_loop_kernel_bytes() == 2000
assert os.environ["XLA_FLAGS"] == ("--xla_force_host_platform_device_count=1 --xla_backend_extra_options="
                                   "xla_cpu_disable_new_fusion_emitter,xla_cpu_small_while_loop_byte_threshold=2000")
assert runtime.set_cpu_loop_kernels(2000) and not runtime.set_cpu_loop_kernels(5000)  # the first one stays
assert runtime.cpu_loop_kernel_bytes() == 2000
del os.environ["XLA_FLAGS"]
import jax
jax.devices()
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    assert runtime.set_cpu_loop_kernels(10**6) is False  # too late: a warning, and nothing changes
    assert runtime.set_cpu_loop_kernels(10**6, warn=False) is False
assert len(w) == 1 and "new process" in str(w[0].message), [str(x.message) for x in w]
assert "XLA_FLAGS" not in os.environ
print("ok")
"""
    assert _python(code).strip().endswith("ok")


@pytest.fixture(scope="module")
def flight_file(tmp_path_factory):
    """A 4 s simulated flight saved for the fresh interpreters: the environment that points them
    at it (``JAXNAV_TEST_FLIGHT``, read by :data:`_FLIGHT`)."""
    import jax

    from jaxnav.sim import SimConfig, simulate

    flight, _ = simulate(jax.random.PRNGKey(3), SimConfig(duration=4.0))
    path = tmp_path_factory.mktemp("runtime") / "flight.npz"
    np.savez(path, **{k: np.asarray(v) for k, v in flight._asdict().items() if v is not None})
    return {"JAXNAV_TEST_FLIGHT": str(path)}


def _outputs(out):
    """The lines of a script of :data:`_LOOP`, :data:`_REDUCE`, :data:`_RUN` and :data:`_SWEEP`
    pieces: the loop's and the reduction's word, the run's and the sweep's JSON, in order."""
    return [json.loads(ln) if ln.startswith("{") else ln for ln in out.strip().splitlines()]


@pytest.fixture(scope="module")
def plain(flight_file):
    """The loop, the reduction, the filter run and the sweep in one fresh interpreter without any
    setting: ``{"loop": …, "reduce": …, "run": …, "sweep": …}``."""
    return dict(
        zip(
            ("loop", "reduce", "run", "sweep"),
            _outputs(_python(_LOOP + _REDUCE + _RUN + _SWEEP, flight_file)),
            strict=True,
        )
    )


@pytest.mark.slow
def test_loop_kernels_take_effect_and_give_the_same_estimates(plain, flight_file):
    """With the setting a 32 kB loop compiles into one kernel (without it, into thunks), and a
    filter run gives the same estimates to rounding."""
    setting = "from jaxnav import runtime; assert runtime.set_cpu_loop_kernels(10**6)\n"
    assert plain["loop"] == "thunks"
    loop, fused = _outputs(_python(setting + _LOOP + _RUN, flight_file))
    assert loop == "one kernel"
    assert (
        _python(
            _LOOP, {"XLA_FLAGS": "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=2000000"}
        ).strip()
        == "one kernel"
    )
    np.testing.assert_allclose(fused["pos"], plain["run"]["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fused["P"], plain["run"]["P"], rtol=1e-10, atol=0)


def test_command_line_sets_loop_kernels():
    """``jaxnav`` asks for loop kernels of up to 1 MB by default; ``--loop-kernels N`` changes it,
    0 leaves XLA's default, and a threshold already in ``XLA_FLAGS`` wins."""
    opt = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold="
    lib = "--xla_cpu_experimental_ynn_fusion_type=dot"
    emit = "--xla_cpu_use_fusion_emitters=false"
    cases = [
        (("check-jacobians",), None),
        (("--loop-kernels", "5000", "check-jacobians"), None),
        (("--loop-kernels", "0", "--library-fusions", "xla", "--fusion-emitters", "xla", "check-jacobians"), None),
        (("--library-fusions", "dot,reduce", "check-jacobians"), None),
        (("check-jacobians",), {"XLA_FLAGS": opt + "77"}),
        (("check-jacobians",), {"XLA_FLAGS": lib + "x"}),
        (("--fusion-emitters", "mlir", "check-jacobians"), None),
        (("--fusion-emitters", "elemental", "check-jacobians"), {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}),
    ]
    seen = _cli_seen("XLA_FLAGS", cases)
    assert seen[0] == f"{opt}1000000 {lib} {emit}"
    assert seen[1] == f"{opt}5000 {lib} {emit}"
    assert seen[2] == "None"
    assert seen[3] == f"{opt}1000000 {lib},reduce {emit}"
    assert seen[4] == f"{opt}77 {lib} {emit}"
    assert seen[5] == f"{lib}x {opt}1000000 {emit}"
    assert seen[6] == f"{opt}1000000 {lib} --xla_cpu_use_fusion_emitters=true"
    assert seen[7] == f"--xla_cpu_use_fusion_emitters=true {opt}1000000 {lib}"  # the environment's choice stays


#: a vmapped small reduction, as in a batched filter step: does XLA hand it to YNNPACK?
_REDUCE = """
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
f = jax.jit(jax.vmap(lambda P, h: jnp.sum(P * h[None, :], axis=1)))
print("library" if "__ynn_fusion" in f.lower(jnp.ones((64, 16, 16)), jnp.ones((64, 16))).compile().as_text() else "xla")
"""

#: a vmapped sweep of four points, its metrics as JSON
_SWEEP = (
    _FLIGHT
    + """
import json
from jaxnav import sweep as sw
b = sw.make_batch([sw.prepare(flight, "two_level_raw")])
v = jnp.asarray([[0.05], [0.1], [0.2], [0.4]])
m = sw._batch_metrics(b.model, b.base_dim, b.bias, ("sigma_r",), v, b.params, b.flights, b.starts)
print(json.dumps({k: jnp.asarray(a, float).ravel().tolist() for k, a in m.items()}))
"""
)


@pytest.mark.slow
def test_library_fusions_take_effect_and_give_the_same_metrics(plain, flight_file):
    """Limited to dots, XLA keeps a vmapped reduction out of YNNPACK, and a batched sweep gives the
    same metrics to rounding; the setting respects ``XLA_FLAGS`` and comes too late once JAX runs."""
    from jaxnav import runtime

    if not runtime.jaxlib_knows(runtime.LIBRARY_OPTION):
        pytest.fail(f"the installed jaxlib has no {runtime.LIBRARY_OPTION}; jaxnav's setting is then inert")
    setting = "from jaxnav import runtime; assert runtime.set_cpu_library_fusions()\n"
    reduce, b = _outputs(_python(setting + _REDUCE + _SWEEP, flight_file))
    assert reduce == "xla"
    assert plain["reduce"] in ("library", "xla")  # XLA's own default (library on this jaxlib, seen)
    a = plain["sweep"]
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-11, atol=1e-13, err_msg=k)
    code = """
import os, warnings
from jaxnav import runtime
os.environ["XLA_FLAGS"] = "--xla_cpu_experimental_ynn_fusion_type=dot,reduce"
assert runtime.cpu_library_fusions() == "dot,reduce"
assert runtime.set_cpu_library_fusions("dot,reduce") and not runtime.set_cpu_library_fusions("dot")
assert runtime.set_cpu_library_fusions(None)  # XLA's default: nothing to do
del os.environ["XLA_FLAGS"]
import jax
jax.devices()
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    assert runtime.set_cpu_library_fusions() is False
assert len(w) == 1 and "new process" in str(w[0].message)
assert "XLA_FLAGS" not in os.environ
print("ok")
"""
    assert _python(code).strip().endswith("ok")


@pytest.mark.slow
def test_one_thread_gives_the_same_estimates(plain, flight_file):
    (one,) = _outputs(_python(_RUN, {**flight_file, "PJRT_NPROC": "1"}))
    pool = plain["run"]
    assert one["env"] == "1" and pool["env"] is None
    np.testing.assert_allclose(one["pos"], pool["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(one["P"], pool["P"], rtol=1e-12, atol=0)


@pytest.mark.slow
def test_fusion_emitters_give_the_same_estimates_and_respect_the_environment(plain, flight_file):
    """XLA's elemental fusion emitters give a filter run's estimates and a batched sweep's
    metrics to rounding; the setting respects ``XLA_FLAGS`` and comes too late once JAX runs."""
    from jaxnav import runtime

    if not runtime.jaxlib_knows(runtime.EMITTER_OPTION):
        pytest.fail(f"the installed jaxlib has no {runtime.EMITTER_OPTION}; jaxnav's setting is then inert")
    setting = "from jaxnav import runtime; assert runtime.set_cpu_fusion_emitters(False)\n"
    run, b = _outputs(_python(setting + _RUN + _SWEEP, flight_file))
    np.testing.assert_allclose(run["pos"], plain["run"]["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(run["P"], plain["run"]["P"], rtol=1e-10, atol=0)
    a = plain["sweep"]
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-11, atol=1e-13, err_msg=k)
    code = """
import os, warnings
from jaxnav import runtime
assert runtime.cpu_fusion_emitters() is None
assert runtime.set_cpu_fusion_emitters(None) and "XLA_FLAGS" not in os.environ  # XLA's default
os.environ["XLA_FLAGS"] = "--xla_cpu_use_fusion_emitters=true"
assert runtime.cpu_fusion_emitters() is True
assert runtime.set_cpu_fusion_emitters(True) and not runtime.set_cpu_fusion_emitters(False)
del os.environ["XLA_FLAGS"]
assert runtime.set_cpu_fusion_emitters(False) and runtime.cpu_fusion_emitters() is False
del os.environ["XLA_FLAGS"]
import jax
jax.devices()
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    assert runtime.set_cpu_fusion_emitters(False) is False
assert len(w) == 1 and "new process" in str(w[0].message)
assert "XLA_FLAGS" not in os.environ
print("ok")
"""
    assert _python(code).strip().endswith("ok")
