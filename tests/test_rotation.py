"""Property tests of the quaternion algebra (eqs 26–30, 72) against independent references."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxnav import rotation as rot

finite = st.floats(-1.0, 1.0, allow_nan=False, width=64)
vec3 = st.lists(finite, min_size=3, max_size=3).map(np.array)
rotvec = st.tuples(vec3, st.floats(0.0, 3.1, width=64)).map(
    lambda a: a[0] / (np.linalg.norm(a[0]) + 1e-300) * a[1] if np.linalg.norm(a[0]) > 1e-9 else np.zeros(3)
)
quat = (
    st.lists(st.floats(-1.0, 1.0, width=64), min_size=4, max_size=4)
    .map(np.array)
    .filter(lambda q: np.linalg.norm(q) > 0.1)
    .map(lambda q: q / np.linalg.norm(q))
)
SET = settings(max_examples=60, deadline=None)


@SET
@given(quat)
def test_rotation_matrix_matches_scipy_and_is_orthonormal(q):
    C = np.asarray(rot.rotation_matrix(jnp.asarray(q)))
    ref = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy is scalar-last
    np.testing.assert_allclose(C, ref, atol=1e-12)
    np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(C) > 0


@SET
@given(quat, quat)
def test_composition(p, q):
    pq = rot.quat_mul(jnp.asarray(p), jnp.asarray(q))
    np.testing.assert_allclose(rot.rotation_matrix(pq), rot.rotation_matrix(p) @ rot.rotation_matrix(q), atol=1e-12)
    np.testing.assert_allclose(rot.quat_left(jnp.asarray(p)) @ q, pq, atol=1e-12)
    np.testing.assert_allclose(rot.quat_right(jnp.asarray(q)) @ p, pq, atol=1e-12)


@SET
@given(quat)
def test_inverse(q):
    e = rot.quat_mul(jnp.asarray(q), rot.quat_conj(jnp.asarray(q)))
    np.testing.assert_allclose(e, [1.0, 0, 0, 0], atol=1e-12)


@SET
@given(rotvec)
def test_exp_log_roundtrip_and_scipy(th):
    q = rot.quat_exp(jnp.asarray(th))
    np.testing.assert_allclose(jnp.linalg.norm(q), 1.0, atol=1e-14)
    np.testing.assert_allclose(rot.quat_log(q), th, atol=1e-10)
    ref = Rotation.from_rotvec(th).as_matrix()
    np.testing.assert_allclose(rot.rotation_matrix(q), ref, atol=1e-12)


@SET
@given(vec3, st.floats(-2.0, 2.0, width=64), st.floats(-2.0, 2.0, width=64))
def test_exp_is_a_homomorphism_on_a_line(v, a, b):
    q = rot.quat_mul(rot.quat_exp(jnp.asarray(a * v)), rot.quat_exp(jnp.asarray(b * v)))
    np.testing.assert_allclose(q, rot.quat_exp(jnp.asarray((a + b) * v)), atol=1e-12)


@SET
@given(quat, vec3)
def test_kinematics_forms_agree(q, w):
    """Eq 27: ½ q ⊗ [0, w] = Q(q) w = Ω(w) q."""
    q, w = jnp.asarray(q), jnp.asarray(w)
    a = 0.5 * rot.quat_mul(q, jnp.concatenate([jnp.zeros(1), w]))
    np.testing.assert_allclose(rot.xi_matrix(q) @ w, a, atol=1e-14)
    np.testing.assert_allclose(rot.omega_matrix(w) @ q, a, atol=1e-14)


@SET
@given(vec3, vec3)
def test_skew_is_cross(a, b):
    np.testing.assert_allclose(rot.skew(jnp.asarray(a)) @ b, np.cross(a, b), atol=1e-14)


@SET
@given(quat, vec3)
def test_analytic_derivatives(q, a):
    q, a = jnp.asarray(q), jnp.asarray(a)
    np.testing.assert_allclose(rot.d_rotate_dq(q, a), jax.jacfwd(lambda qq: rot.rotate(qq, a))(q), atol=1e-13)


def test_printed_matrices_eqs_28_29():
    w = jnp.array([1.0, 2.0, 3.0])
    q = jnp.array([1.0, 2.0, 3.0, 4.0])
    om = 0.5 * np.array([[0, -1, -2, -3], [1, 0, 3, -2], [2, -3, 0, 1], [3, 2, -1, 0]])
    xi = 0.5 * np.array([[-2, -3, -4], [1, -4, 3], [4, 1, -2], [-3, 2, 1]])
    np.testing.assert_array_equal(rot.omega_matrix(w), om)
    np.testing.assert_array_equal(rot.xi_matrix(q), xi)


def test_small_angle_values_and_gradients_are_finite():
    for scale in (0.0, 1e-300, 1e-12, 1e-7, 1e-4, 1e-3):
        th = jnp.array([1.0, -2.0, 0.5]) * scale
        for f in (
            lambda t: rot.quat_exp(t).sum(),
            lambda t: rot.quat_log(rot.quat_exp(t)).sum(),
            lambda t: rot.quat_normalize(jnp.concatenate([jnp.ones(1), t])).sum(),
        ):
            g = jax.grad(f)(th)
            assert np.all(np.isfinite(g)), (scale, g)
        jac = jax.jacfwd(rot.quat_exp)(th)
        np.testing.assert_allclose(rot.d_quat_exp(th), jac, atol=1e-15)
        # d q{θ}/dθ at 0 is [0; ½ I]
        if scale == 0.0:
            np.testing.assert_array_equal(jac, np.vstack([np.zeros((1, 3)), 0.5 * np.eye(3)]))
    # the exp/log pair across the Taylor switch is continuous to rounding
    for n in (0.999e-3, 1.001e-3):
        th = jnp.array([n, 0.0, 0.0])
        np.testing.assert_allclose(rot.quat_exp(th), [np.cos(n / 2), np.sin(n / 2), 0, 0], atol=1e-16)
        np.testing.assert_allclose(rot.quat_log(rot.quat_exp(th)), th, rtol=1e-12)
    assert np.all(np.isfinite(jax.grad(lambda q: rot.quat_normalize(q).sum())(jnp.zeros(4))))


@SET
@given(quat)
def test_euler_roundtrip(q):
    q = jnp.asarray(q)
    e = rot.euler_from_quat(q)
    # Z-Y-X Euler angles are singular at pitch = ±90° (roll and yaw merge); stay 1° away, where
    # the arcsin conditioning still costs digits (error ~ ε / cos(pitch)).
    if abs(float(e[1])) > np.deg2rad(89.0):
        return
    q2 = rot.quat_from_euler(e[0], e[1], e[2])
    np.testing.assert_allclose(rot.rotation_matrix(q2), rot.rotation_matrix(q), atol=1e-10)
