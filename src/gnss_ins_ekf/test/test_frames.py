"""Boundary conversions NED/FRD <-> ENU/FLU: hand-checked cases and round trips."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth, frames


def _ros_dcm(q_xyzw):
    return Rotation.from_quat(q_xyzw).as_matrix()  # scipy uses the ROS order [x,y,z,w]


def test_yaw_zero_faces_north():
    # yaw 0 in NED = facing north = ROS yaw +90 deg in ENU
    q = frames.q_nb_to_ros(att.euler_to_quat([0.0, 0.0, 0.0]))
    assert np.allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)
    assert np.allclose(frames.ros_rpy(att.euler_to_quat([0, 0, 0])), [0, 0, np.pi / 2], atol=1e-15)
    # facing east (NED yaw 90) = ROS yaw 0 = identity orientation
    q = frames.q_nb_to_ros(att.euler_to_quat([0.0, 0.0, np.pi / 2]))
    assert np.allclose(q, [0, 0, 0, 1], atol=1e-15)
    # REP-103: positive rotation about +y (left) turns x down, so a raised nose is negative ROS pitch
    rpy = frames.ros_rpy(att.euler_to_quat([0.2, 0.1, 0.3]))
    assert np.allclose(rpy, [0.2, -0.1, np.pi / 2 - 0.3], atol=1e-14)


def test_attitude_consistent_with_vectors():
    rng = np.random.default_rng(11)
    q_nb = att.euler_to_quat(rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi], (200, 3)))
    v_frd = rng.normal(size=(200, 3))
    q_ros = frames.q_nb_to_ros(q_nb)
    # rotating an FLU vector with the ROS orientation gives the ENU image of the NED vector
    lhs = np.einsum('nij,nj->ni', _ros_dcm(q_ros), frames.frd_to_flu(v_frd))
    rhs = frames.ned_to_enu(att.quat_rotate(q_nb, v_frd))
    assert np.allclose(lhs, rhs, atol=1e-14)
    assert np.allclose(_ros_dcm(q_ros), frames.dcm_nb_to_ros(att.quat_to_dcm(q_nb)), atol=1e-14)
    back = frames.ros_to_q_nb(q_ros)
    assert np.allclose(back, att.quat_normalize(q_nb, True), atol=1e-15)
    assert np.all(q_ros[:, 3] >= 0)


def test_vectors_and_rates():
    v = np.array([1.0, 2.0, 3.0])  # N, E, D
    assert np.allclose(frames.ned_to_enu(v), [2, 1, -3])
    assert np.allclose(frames.enu_to_ned(frames.ned_to_enu(v)), v)
    assert np.allclose(frames.frd_to_flu(v), [1, -2, -3])
    assert np.allclose(frames.flu_to_frd(frames.frd_to_flu(v)), v)
    # IMU: a level vehicle at rest measures specific force -g down (FRD) = +g up (FLU, REP-145)
    w, a = frames.increments_to_ros_imu([[0, 0, 1e-4]], [[0, 0, -0.049]], [0.005])
    assert np.allclose(a, [[0, 0, 9.8]]) and np.allclose(w, [[0, 0, -0.02]])
    dth, dv = frames.ros_imu_to_increments(w, a, [0.005])
    assert np.allclose(dth, [[0, 0, 1e-4]], atol=1e-18) and np.allclose(dv, [[0, 0, -0.049]], atol=1e-16)


def test_body_velocity():
    q = att.euler_to_quat([0.0, 0.0, np.pi / 2])  # facing east
    assert np.allclose(frames.ned_velocity_to_body_flu([0, 5, 0], q), [5, 0, 0], atol=1e-14)
    assert np.allclose(frames.ned_velocity_to_body_flu([5, 0, 0], q), [0, 5, 0], atol=1e-14)  # north = left
    rng = np.random.default_rng(12)
    qs = att.euler_to_quat(rng.uniform(-1, 1, (50, 3)))
    vs = rng.normal(size=(50, 3))
    assert np.allclose(frames.body_flu_velocity_to_ned(frames.ned_velocity_to_body_flu(vs, qs), qs), vs)


def test_map_positions():
    datum = (np.radians(30.4447858), np.radians(114.4718661), 21.1)
    rm, rn = earth.radii(datum[0])
    enu = frames.geodetic_to_map(datum[0], datum[1] + 100.0 / ((rn + datum[2]) * np.cos(datum[0])),
                                 datum[2], datum)
    # along the parallel: ~100 m east; the chord also points north (meridian convergence) and down
    assert enu[0] == pytest.approx(100.0, abs=1e-5)
    assert enu[1] == pytest.approx(100.0 ** 2 * np.tan(datum[0]) / (2 * (rn + datum[2])), rel=1e-3)
    assert enu[2] == pytest.approx(-100.0 ** 2 / (2 * (rn + datum[2])), rel=1e-3)
    pts = np.random.default_rng(13).normal(0, 3000, (300, 3))
    la, lo, h = frames.map_to_geodetic(pts, datum)
    assert np.max(np.abs(frames.geodetic_to_map(la, lo, h, datum) - pts)) < 1e-8


def test_covariances():
    rng = np.random.default_rng(14)
    m = rng.normal(size=(6, 6))
    p = m @ m.T
    pe = frames.cov_ned_to_enu(p)
    # independent: covariance of transformed samples
    x = rng.multivariate_normal(np.zeros(6), p, 200000)
    y = np.concatenate([frames.ned_to_enu(x[:, :3]), frames.ned_to_enu(x[:, 3:])], 1)
    assert np.allclose(np.cov(y.T), pe, atol=0.05 * np.max(np.abs(p)))
    assert pe[0, 0] == p[1, 1] and pe[2, 5] == p[2, 5] and pe[0, 4] == p[1, 3]
    assert np.allclose(frames.cov_enu_to_ned(pe), p, atol=1e-14)
    pb = frames.cov_frd_to_flu(p[:3, :3])
    assert pb[0, 1] == -p[0, 1] and pb[1, 2] == p[1, 2]
    assert np.allclose(frames.cov_flu_to_frd(pb), p[:3, :3])
    with pytest.raises(ValueError, match='3k x 3k'):
        frames.rotate_covariance(np.eye(4), np.eye(3))


def test_one_block_rotation_is_the_block_diagonal_one_bit_for_bit():
    """A 3x3 covariance (one per GNSS fix) skips building diag(r): the same doubles as the
    block-diagonal product, one matrix and a stack, for a rotation with negative and irrational
    entries (R_ENU_NED alone could hide a wrong transpose: it is symmetric)."""
    rng = np.random.default_rng(15)
    m = rng.normal(size=(5, 3, 3))
    p = m @ np.swapaxes(m, -1, -2)
    c, s = np.cos(0.7), np.sin(0.7)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, -1.0]])
    big = np.kron(np.eye(1), r)
    for pk in (p[0], p):
        got = frames.rotate_covariance(pk, r)
        assert np.array_equal(got, big @ pk @ big.T)
        assert not np.allclose(got, big.T @ pk @ big)
    assert np.array_equal(frames.cov_enu_to_ned(p[1]), frames.R_ENU_NED @ p[1] @ frames.R_ENU_NED.T)


def test_map_orientation_far_from_datum():
    """Orientation w.r.t. the map axes: identity rotation at the datum, the ECEF-derived tilt far away,
    and an exact round trip; independent check through ECEF vectors."""
    datum = (np.radians(30.5), np.radians(114.3), 20.0)
    q_nb = att.euler_to_quat([0.01, -0.02, 1.0])
    assert np.allclose(frames.q_nb_to_map_ros(q_nb, datum[0], datum[1], datum), frames.q_nb_to_ros(q_nb),
                       atol=1e-15)
    lat, lon = datum[0] + 28e3 / 6.371e6, datum[1]   # ~ 28 km north
    q_map = frames.q_nb_to_map_ros(q_nb, lat, lon, datum)
    # independent: an FRD body vector -> local NED -> ECEF -> datum NED -> ENU must equal the map rotation
    v_frd = np.array([0.3, -0.5, 0.8])
    v_ecef = earth.dcm_ecef_to_ned(lat, lon).T @ att.quat_rotate(q_nb, v_frd)
    v_map_enu = frames.ned_to_enu(earth.dcm_ecef_to_ned(datum[0], datum[1]) @ v_ecef)
    assert np.allclose(_ros_dcm(q_map) @ frames.frd_to_flu(v_frd), v_map_enu, atol=1e-14)
    # tilt between local and map axes ~ distance / R (0.25 deg at 28 km)
    ang = np.degrees(np.linalg.norm(att.quat_to_rotvec(att.dcm_to_quat(frames.dcm_local_to_map(lat, lon, datum)))))
    assert 0.2 < ang < 0.3
    back = frames.map_ros_to_q_nb(q_map, lat, lon, datum)
    assert np.allclose(back, att.quat_normalize(q_nb, True), atol=1e-15)


def test_odometry_kernel_equals_the_frame_functions():
    """frames.odometry_pose_twist (one compiled pass) = geodetic_to_map, q_nb_to_map_ros and
    ned_velocity_to_body_flu (the specification) to rounding, every Shepperd case included (points
    up to ~1100 km from the datum, any attitude), and element-wise: a sample's result does not
    depend on which batch it is converted in."""
    rng = np.random.default_rng(5)
    n = 20000
    datum = (np.radians(30.4), np.radians(114.4), 21.0)
    lat = datum[0] + rng.uniform(-0.17, 0.17, n)
    lon = datum[1] + rng.uniform(-0.17, 0.17, n)
    h = 21.0 + rng.uniform(-100.0, 3000.0, n)
    v = rng.normal(0.0, 15.0, (n, 3))
    q = att.quat_normalize(rng.normal(size=(n, 4)))          # both signs of w
    pos, o, b = frames.odometry_pose_twist(lat, lon, h, v, q, datum)
    p2 = frames.geodetic_to_map(lat, lon, h, datum)
    o2 = frames.q_nb_to_map_ros(q, lat, lon, datum)
    b2 = frames.ned_velocity_to_body_flu(v, q)
    assert np.abs(pos - p2).max() < 1e-8 * max(1.0, np.abs(p2).max() / 1e3)   # < 1e-8 m per km
    assert np.abs(o - o2).max() < 1e-15 and np.all(o[:, 3] >= 0)
    assert np.abs(b - b2).max() < 1e-13
    # the local-to-map rotation takes each of Shepperd's four branches somewhere in this set
    c = frames.dcm_local_to_map(lat, lon, datum)
    assert np.all(np.abs(np.einsum('...ii', c) - 3.0) < 0.1)      # near identity: branch 0 (w largest)
    for rv in ([np.pi * 0.99, 0, 0], [0, np.pi * 0.99, 0], [0, 0, np.pi * 0.99], [0.3, -0.2, 0.1]):
        r = Rotation.from_rotvec(rv).as_matrix()
        assert np.allclose(att.dcm2q_nb(*r.ravel()), att.dcm_to_quat(r), rtol=0, atol=1e-15)
    # element-wise: converting in batches of any size gives the same bits
    parts = [frames.odometry_pose_twist(lat[i:i + 37], lon[i:i + 37], h[i:i + 37], v[i:i + 37], q[i:i + 37],
                                        datum) for i in range(0, n, 37)]
    for k, whole in enumerate((pos, o, b)):
        assert np.array_equal(np.concatenate([p[k] for p in parts]), whole)


def test_odometry_to_local_equals_the_frame_functions():
    """frames.odometry_to_local (the analyzer's inverse conversion, compiled) = ros_to_q_nb ->
    quat_to_dcm -> (C_ref_map @) -> dcm_to_euler and body_flu_velocity_to_ned, to rounding; and it
    inverts odometry_pose_twist (round trip to the local-level attitude and NED velocity)."""
    rng = np.random.default_rng(6)
    n = 20000
    datum = (np.radians(30.4), np.radians(114.4), 21.0)
    lat = datum[0] + rng.uniform(-0.05, 0.05, n)
    lon = datum[1] + rng.uniform(-0.05, 0.05, n)
    q_ros = rng.normal(size=(n, 4))
    q_ros /= np.linalg.norm(q_ros, axis=1, keepdims=True)
    v = rng.normal(0.0, 15.0, (n, 3))
    c_rm = np.swapaxes(frames.dcm_local_to_map(lat, lon, datum), -1, -2)      # C_n(point) <- n(datum)
    q_nb = frames.ros_to_q_nb(q_ros)
    for c in (None, c_rm):
        e, vn = frames.odometry_to_local(q_ros, v, c)
        c_nb = att.quat_to_dcm(q_nb)
        v2 = frames.body_flu_velocity_to_ned(v, q_nb)
        if c is not None:
            c_nb = c @ c_nb
            v2 = np.einsum('...ij,...j->...i', c, v2)
        e2 = att.dcm_to_euler(c_nb)
        assert np.abs(att.wrap_angle(e - e2)).max() < 1e-13 and np.abs(vn - v2).max() < 1e-13
    # round trip: local-level attitude and NED velocity -> Odometry (map axes) -> back
    rpy = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-np.pi, np.pi, n)])
    q_loc = att.euler_to_quat(rpy)
    _pos, o, b = frames.odometry_pose_twist(lat, lon, np.full(n, 21.0), v, q_loc, datum)
    e, vn = frames.odometry_to_local(o, b, c_rm)
    assert np.abs(att.wrap_angle(e - rpy)).max() < 1e-12 and np.abs(vn - v).max() < 1e-12
    with pytest.raises(ValueError, match='rotations'):
        frames.odometry_to_local(q_ros, v, c_rm[:10])


def test_solution_to_ros_hand_derived_case():
    """Level body heading 45 deg (NE) at the datum, v_ned = (1, 1, 0): worked out by hand."""
    datum = (math.radians(30.0), math.radians(114.0), 10.0)
    yaw = math.radians(45.0)
    q_nb = att.euler_to_quat(np.array([0.0, 0.0, yaw]))[None]
    std = np.array([[1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3]])
    gyro = np.array([[0.01, 0.02, 0.03]])
    rv = np.array([1e-6, 2e-6, 3e-6])
    r = frames.solution_to_ros([datum[0]], [datum[1]], [datum[2]], [[1.0, 1.0, 0.0]], q_nb, std, gyro,
                               datum, rv)
    assert np.allclose(r['position'], 0.0, atol=1e-9)
    # FLU w.r.t. ENU: a rotation about up by 90 - 45 = 45 deg
    assert np.allclose(r['orientation'][0], [0, 0, math.sin(math.radians(22.5)), math.cos(math.radians(22.5))])
    assert np.allclose(r['twist_linear'][0], [math.sqrt(2.0), 0.0, 0.0])
    # position ENU variances (E, N, U) = (2^2, 1^2, 3^2); attitude (0.2^2, 0.1^2, 0.3^2)
    assert np.allclose(np.diag(r['pose_covariance'][0]), [4, 1, 9, 0.04, 0.01, 0.09])
    assert np.allclose(r['pose_covariance'][0] - np.diag(np.diag(r['pose_covariance'][0])), 0)
    # velocity: forward (N+E)/sqrt2 -> (1 + 4)/2, left = -(E-N)/sqrt2 -> 2.5, cov -(4 - 1)/2, up 9
    tc = r['twist_covariance'][0]
    assert np.allclose(tc[:3, :3], [[2.5, -1.5, 0], [-1.5, 2.5, 0], [0, 0, 9]])
    assert np.allclose(np.diag(tc)[3:], rv)
    # omega_nb = omega_ib - C_bn omega_in, with omega_in = earth rate + transport rate at 1 m/s
    rm, rn = earth.radii(datum[0])
    w_in = np.array([earth.OMEGA_IE * math.cos(datum[0]) + 1.0 / (rn + 10.0), -1.0 / (rm + 10.0),
                     -earth.OMEGA_IE * math.sin(datum[0]) - 1.0 * math.tan(datum[0]) / (rn + 10.0)])
    c, s = math.cos(yaw), math.sin(yaw)
    w_frd = np.array([c * w_in[0] + s * w_in[1], -s * w_in[0] + c * w_in[1], w_in[2]])
    assert np.allclose(r['twist_angular'][0], gyro[0] - w_frd * [1, -1, -1], atol=1e-15)
    assert np.allclose(r['lat_deg'], 30.0) and np.allclose(r['lon_deg'], 114.0)
    assert np.allclose(r['position_covariance'][0], np.diag([4.0, 1.0, 9.0]))
