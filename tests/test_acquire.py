"""The pieces of lost-lock detection and re-acquisition (:mod:`jaxnav.acquire`) against
independent references: brute-force windowed medians, the geometry of a reflection, Euler angles."""

import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxnav import rotation as rot
from jaxnav.acquire import mirror, turn_heading, window_starts, windowed_above


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 12), st.floats(0.05, 3.0), st.floats(0.1, 5.0))
def test_windowed_median_test_equals_brute_force(seed, n, span, c):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 20.0, 200))
    t[50:53] = t[50]  # several ranges of one step
    z = np.abs(rng.standard_normal(200)) * rng.choice([1.0, 5.0], 200)
    lo = window_starts(t, n, span)
    got = windowed_above(z, lo, c)
    for i in range(t.size):
        in_span = [j for j in range(i + 1) if t[j] > t[i] - span]
        win = list(range(max(i - n + 1, 0), i + 1))
        idx = win if len(win) > len(in_span) else in_span  # the last n, where they span longer
        assert lo[i] == idx[0]
        assert got[i] == (np.sort(z[idx])[(len(idx) - 1) // 2] > c)  # the lower median


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_mirror_is_the_reflection_the_ranges_cannot_see(seed):
    rng = np.random.default_rng(seed)
    # anchors in a tilted plane: the mirrored point has the same range to every anchor
    n = rng.standard_normal(3)
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    anchors = rng.uniform(-5, 5, (6, 1)) * e1 + rng.uniform(-5, 5, (6, 1)) * e2 + 2.0 * n
    p, v = rng.uniform(-4, 4, 3), rng.standard_normal(3)
    pm, vm = mirror(p, v, anchors)
    np.testing.assert_allclose(np.linalg.norm(anchors - pm, axis=1), np.linalg.norm(anchors - p, axis=1), atol=1e-9)
    pp, vv = mirror(pm, vm, anchors)
    np.testing.assert_allclose(pp, p, atol=1e-9)
    np.testing.assert_allclose(vv, v, atol=1e-12)
    # the velocity's component in the plane is kept, the normal one reversed
    np.testing.assert_allclose(np.dot(vm, n), -np.dot(v, n), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
def test_turn_heading_adds_to_the_yaw_and_keeps_the_tilt(roll, pitch, yaw, psi):
    q = rot.quat_from_euler(jnp.asarray(roll), jnp.asarray(pitch), jnp.asarray(yaw))
    turned = turn_heading(q, psi)
    # the body's vertical component of every vector is unchanged (a turn about the nav vertical)
    C, Ct = np.asarray(rot.rotation_matrix(q)), np.asarray(rot.rotation_matrix(turned))
    np.testing.assert_allclose(Ct[2], C[2], atol=1e-12)
    c, s = np.cos(psi), np.sin(psi)
    np.testing.assert_allclose(Ct, np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ C, atol=1e-12)
    r2, p2, y2 = np.asarray(rot.euler_from_quat(turned))
    np.testing.assert_allclose([r2, p2], [roll, pitch], atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (y2 - yaw - psi))), 0.0, atol=1e-9)
