"""The XLA CPU thread setting (jaxnav.runtime, ``jaxnav --threads``): applied only before JAX
starts, never overriding the environment, and a speed knob only (the same estimates).

Each case runs in a fresh interpreter: the pool size is fixed once per process."""
import json
import os
import subprocess
import sys

import numpy as np

_RUN = """
import json, os, sys
import jax
jax.config.update("jax_enable_x64", True)
from jaxnav import filter as kf, sweep as sw
from jaxnav.models import MODELS
from jaxnav.sim import SimConfig, simulate
flight, _ = simulate(jax.random.PRNGKey(3), SimConfig(duration=4.0))
prep = sw.prepare(flight, "two_level_raw")
m = MODELS["two_level"]
x0, P0 = sw.initial(m, m.dim, "none", prep.params, prep.start)
est = kf.run(m, prep.params, prep.flight, x0, P0)
print(json.dumps({"env": os.environ.get("PJRT_NPROC"), "pos": est.position.tolist(), "P": est.P_diag.tolist()}))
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


def test_command_line_default_and_option():
    """``jaxnav`` sets the pool before the sub-command runs: 1 by default, ``--threads N`` if given."""
    code = """
import os, sys
import jaxnav.cli as cli
import importlib
for name in cli.COMMANDS:  # every sub-command only reports the pool it was given (add_parser registers run)
    importlib.import_module("jaxnav.commands." + name).run = (
        lambda args: print("PJRT_NPROC", os.environ.get("PJRT_NPROC")) or 0)
cli.main(sys.argv[1:])
"""
    def env_seen(*argv, extra=None):
        return _python(code, extra, argv).split()[-1]

    assert env_seen("check-jacobians") == "1"
    assert env_seen("--threads", "3", "check-jacobians") == "3"
    assert env_seen("--threads", "0", "check-jacobians") == "None"  # XLA's default
    # several CPU devices (sharded sweeps): their shards need the pool, so the default leaves it
    assert env_seen("sweep", "demo", extra={"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}) == "None"
    assert env_seen("check-jacobians", extra={"JAX_NUM_CPU_DEVICES": "2"}) == "None"
    assert env_seen("tune", "demo") == "None"  # the reverse pass gains from the pool


def test_one_thread_gives_the_same_estimates():
    one = json.loads(_python(_RUN, {"PJRT_NPROC": "1"}).strip().splitlines()[-1])
    pool = json.loads(_python(_RUN).strip().splitlines()[-1])
    assert one["env"] == "1" and pool["env"] is None
    np.testing.assert_allclose(one["pos"], pool["pos"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(one["P"], pool["P"], rtol=1e-12, atol=0)
