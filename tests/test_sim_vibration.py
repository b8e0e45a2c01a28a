"""Rotor vibration of the simulator (jaxnav.sim.rotor_vibration): level, aliasing, off by default."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.sim import SimConfig, default_sim_params, rotor_vibration, simulate


def test_vibration_rms_and_aliased_frequency():
    t = jnp.arange(100_000) * 0.01  # 1000 s at 100 Hz
    rms = jnp.array([0.5, 2.0, 5.0])
    v = np.asarray(rotor_vibration(jax.random.PRNGKey(0), t, rms, jnp.asarray(170.0)))
    # the normalisation gives the requested RMS; the slow modulations average out over 1000 s
    np.testing.assert_allclose(np.sqrt(np.mean(v**2, axis=0)), rms, rtol=0.03)
    # 170 Hz sampled at 100 Hz folds to |170 − 2·100| = 30 Hz (±3 % rotor-speed wander: ±5 Hz),
    # its 2nd harmonic 340 Hz to 40 Hz (±10 Hz): most power within those bands
    f = np.fft.rfftfreq(t.size, 0.01)
    p = np.abs(np.fft.rfft(v[:, 0])) ** 2
    band = (np.abs(f - 30.0) < 6.0) | (np.abs(f - 40.0) < 11.0)
    assert p[band].sum() > 0.6 * p.sum()
    assert f[np.argmax(p)] > 20.0


def test_vibration_off_by_default_changes_nothing():
    cfg = SimConfig(duration=2.0)
    f0, _ = simulate(jax.random.PRNGKey(4), cfg)
    f1, _ = simulate(jax.random.PRNGKey(4), cfg, default_sim_params(vib_acc=jnp.zeros(3), vib_gyr=jnp.zeros(3)))
    f2, _ = simulate(jax.random.PRNGKey(4), cfg, default_sim_params(vib_acc=jnp.full(3, 2.0)))
    np.testing.assert_array_equal(np.asarray(f0.accel), np.asarray(f1.accel))
    np.testing.assert_array_equal(np.asarray(f0.ranges), np.asarray(f2.ranges))  # other draws unchanged
    d = np.asarray(f2.accel) - np.asarray(f0.accel)
    assert 1.0 < float(np.sqrt(np.mean(d**2))) < 3.0
    np.testing.assert_array_equal(np.asarray(f0.gyro), np.asarray(f2.gyro))


def test_demo_vibration_option_parses_or_fails_clearly():
    import pytest

    from jaxnav.commands.demo import parse_vibration
    from jaxnav.errors import InputError

    assert parse_vibration("2,0.08") == (2.0, 0.08)
    for bad in ("x", "1", "1,2,3", "-1,0.1", "nan,0.1"):
        with pytest.raises(InputError, match="--vibration"):
            parse_vibration(bad)
