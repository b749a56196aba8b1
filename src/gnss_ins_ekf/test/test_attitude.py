"""Attitude parametrisations against scipy's Rotation (independent), round trips, error composition."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gnss_ins_ekf import attitude as att


@pytest.fixture(scope='module')
def rots():
    rng = np.random.default_rng(7)
    r = Rotation.random(500, random_state=rng)
    return r


def test_quat_dcm_against_scipy(rots):
    q = np.roll(rots.as_quat(), 1, axis=1)  # scipy [x,y,z,w] -> [w,x,y,z]
    assert np.allclose(att.quat_to_dcm(q), rots.as_matrix(), atol=1e-14)
    q2 = att.dcm_to_quat(rots.as_matrix())
    assert np.allclose(q2, att.quat_normalize(q, canonical=True), atol=1e-14)
    assert np.all(q2[:, 0] >= 0)


def test_quat_mul_against_scipy(rots):
    a, b = rots[:250], rots[250:]
    qa, qb = np.roll(a.as_quat(), 1, 1), np.roll(b.as_quat(), 1, 1)
    ref = np.roll((a * b).as_quat(), 1, 1)
    got = att.quat_mul(qa, qb)
    assert np.allclose(att.quat_normalize(got, True), att.quat_normalize(ref, True), atol=1e-14)
    v = np.random.default_rng(3).normal(size=(250, 3))
    assert np.allclose(att.quat_rotate(qa, v), a.apply(v), atol=1e-13)


def test_euler_against_scipy(rots):
    rpy = np.random.default_rng(4).uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], (500, 3))
    ref = Rotation.from_euler('ZYX', rpy[:, ::-1])  # intrinsic yaw, pitch, roll
    assert np.allclose(att.euler_to_dcm(rpy), ref.as_matrix(), atol=1e-14)
    assert np.allclose(att.quat_to_dcm(att.euler_to_quat(rpy)), ref.as_matrix(), atol=1e-14)
    assert np.allclose(att.dcm_to_euler(ref.as_matrix()), rpy, atol=1e-12)
    assert np.allclose(att.quat_to_euler(att.euler_to_quat(rpy)), rpy, atol=1e-12)
    # hand case: yaw 90 deg (east) maps body x (forward) to nav y (east)
    c = att.euler_to_dcm([0.0, 0.0, np.pi / 2])
    assert np.allclose(c @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # positive pitch raises the nose: forward axis gets a negative down component
    c = att.euler_to_dcm([0.0, 0.1, 0.0])
    assert (c @ [1, 0, 0])[2] == pytest.approx(-np.sin(0.1))


def test_rotvec_against_scipy(rots):
    rv = rots.as_rotvec()
    assert np.allclose(att.quat_to_rotvec(np.roll(rots.as_quat(), 1, 1)), rv, atol=1e-13)
    assert np.allclose(att.rotvec_to_dcm(rv), rots.as_matrix(), atol=1e-14)
    assert np.allclose(att.dcm_to_rotvec(rots.as_matrix()), rv, atol=1e-12)
    # tiny angles: series branch, exact to relative precision
    for a in [0.0, 1e-12, 3e-9, 5e-5, 2e-4]:
        v = np.array([0.3, -0.5, 0.8]) / np.sqrt(0.98) * a
        q = att.rotvec_to_quat(v)
        qs = np.roll(Rotation.from_rotvec(v).as_quat(), 1)
        assert np.allclose(q, qs, rtol=0, atol=1e-17)
        assert np.allclose(att.quat_to_rotvec(q), v, rtol=1e-12, atol=1e-25)
        assert np.allclose(att.rv2q_nb(*v), q, rtol=0, atol=1e-17)


def test_error_composition():
    rng = np.random.default_rng(5)
    q_ref = att.euler_to_quat(rng.uniform(-1, 1, (100, 3)))
    phi = rng.normal(0, 1e-3, (100, 3))
    q_est = att.quat_mul(att.rotvec_to_quat(-phi), q_ref)
    assert np.allclose(att.attitude_error(q_est, q_ref), phi, atol=1e-15)
    assert np.allclose(att.quat_normalize(att.correct_attitude(q_est, phi), True),
                       att.quat_normalize(q_ref, True), atol=1e-15)
    # first-order: C_est = (I - [phi x]) C_ref
    c_est = att.quat_to_dcm(q_est)
    c_lin = (np.eye(3) - att.skew(phi)) @ att.quat_to_dcm(q_ref)
    err2 = np.max(np.abs(c_est - c_lin), axis=(1, 2))
    assert np.all(err2 < np.sum(phi ** 2, axis=1))  # O(|phi|^2)
    assert np.all(err2 > 0.1 * np.max(phi ** 2, axis=1))  # and really second order
    # small-angle composition: rotvecs add to first order, difference is half the cross product
    a, b = rng.normal(0, 1e-3, (2, 100, 3))
    c = att.compose_rotvec(a, b)
    assert np.allclose(c, a + b + 0.5 * np.cross(a, b), atol=1e-9)
    # body-frame error
    eb = rng.normal(0, 1e-2, (100, 3))
    q_b = att.quat_mul(q_ref, att.rotvec_to_quat(eb))
    assert np.allclose(att.body_attitude_error(q_b, q_ref), eb, atol=1e-14)
    # Euler differences wrap
    d = att.euler_difference([0, 0, np.radians(179)], [0, 0, np.radians(-179)])
    assert d[2] == pytest.approx(np.radians(-2))


def test_skew():
    a, b = np.random.default_rng(6).normal(size=(2, 10, 3))
    assert np.allclose(np.einsum('nij,nj->ni', att.skew(a), b), np.cross(a, b), atol=1e-15)


def test_numba_kernels(rots):
    q = np.roll(rots.as_quat(), 1, 1)
    p = q[::-1]
    c = np.empty((3, 3))
    v = np.array([0.3, -1.2, 2.0])
    for i in range(20):
        assert np.allclose(att.qmul_nb(*p[i], *q[i]), att.quat_mul(p[i], q[i]), atol=1e-15)
        assert np.allclose(att.qrotate_nb(*q[i], *v), att.quat_rotate(q[i], v), atol=1e-14)
        att.q2dcm_into_nb(q[i], c)
        assert np.allclose(c, att.quat_to_dcm(q[i]), atol=1e-15)
        assert np.allclose(att.qnormalize_nb(*(2 * q[i])), q[i], atol=1e-15)
