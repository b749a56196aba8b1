"""The one place that converts between the inside (NED / FRD) and the ROS boundary (ENU `map` / FLU).

Inside: navigation frame NED, body FRD, quaternion ``q_nb`` ``[w, x, y, z]``, geodetic lat/lon in rad.
ROS (REP-103/105/145): local world frame ENU ``map`` with origin = datum, body FLU, quaternion
message order ``[x, y, z, w]`` giving the orientation of the FLU body w.r.t. ENU.

Fixed rotations (both proper, det = +1, and their own inverses):
- ``R_ENU_NED`` maps NED vectors to ENU: ``(e, n, u) = (v_E, v_N, -v_D)``; a rotation by pi about
  the axis (1, 1, 0)/sqrt(2) of NED.
- ``R_FLU_FRD`` maps FRD vectors to FLU: ``(x, -y, -z)``; a rotation by pi about x.
Hence ``C_enu_flu = R_ENU_NED C_ned_frd R_FLU_FRD^T`` and, as quaternions,
``q_ros = Q_ENU_NED (x) q_nb (x) Q_FRD_FLU``.

All functions broadcast over leading axes.  Datum = ``(lat0, lon0, h0)`` [rad, rad, m].
"""
import math

import numpy as np
from numba import njit

from . import attitude as att
from . import earth

R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  #: NED -> ENU (= ENU -> NED)
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])                                      #: FRD -> FLU (= FLU -> FRD)
_S = np.sqrt(0.5)
Q_ENU_NED = np.array([0.0, _S, _S, 0.0])   #: quaternion [w,x,y,z] of R_ENU_NED
Q_FRD_FLU = np.array([0.0, 1.0, 0.0, 0.0])  #: quaternion [w,x,y,z] of R_FLU_FRD^T (= R_FLU_FRD)


def _f(x):
    return np.asarray(x, dtype=np.float64)


def _apply(r, v):
    return np.einsum('ij,...j->...i', r, _f(v))


# --- vectors -------------------------------------------------------------------------------------
def ned_to_enu(v):
    """NED vectors (..., 3) (positions, velocities, ...) to ENU."""
    return _apply(R_ENU_NED, v)


def enu_to_ned(v):
    """ENU vectors (..., 3) to NED."""
    return _apply(R_ENU_NED, v)


def frd_to_flu(v):
    """Body FRD vectors (..., 3) (angular rate, specific force, lever arm, ...) to FLU."""
    return _apply(R_FLU_FRD, v)


def flu_to_frd(v):
    """Body FLU vectors (..., 3) to FRD."""
    return _apply(R_FLU_FRD, v)


# --- positions -----------------------------------------------------------------------------------
def geodetic_to_map(lat, lon, h, datum):
    """Geodetic (lat, lon [rad], h [m]) to ``map`` ENU coordinates [m] (..., 3), exact via ECEF."""
    return ned_to_enu(earth.geodetic_to_ned(lat, lon, h, *datum))


def map_to_geodetic(enu, datum):
    """``map`` ENU coordinates [m] (..., 3) to geodetic ``(lat, lon, h)`` [rad, rad, m], exact via ECEF."""
    return earth.ned_to_geodetic(enu_to_ned(enu), *datum)


# --- attitude ------------------------------------------------------------------------------------
def q_nb_to_ros(q_nb):
    """``q_nb`` ``[w,x,y,z]`` (NED <- FRD) to the ROS orientation ``[x,y,z,w]`` of FLU w.r.t. ENU (w >= 0)."""
    q = att.quat_mul(att.quat_mul(Q_ENU_NED, _f(q_nb)), Q_FRD_FLU)
    q = att.quat_normalize(q, canonical=True)
    return np.concatenate([q[..., 1:], q[..., :1]], -1)


def ros_to_q_nb(q_xyzw):
    """ROS orientation ``[x,y,z,w]`` (ENU <- FLU) to ``q_nb`` ``[w,x,y,z]`` (NED <- FRD), w >= 0."""
    q = _f(q_xyzw)
    q = np.concatenate([q[..., 3:], q[..., :3]], -1)
    q = att.quat_mul(att.quat_mul(att.quat_conj(Q_ENU_NED), q), att.quat_conj(Q_FRD_FLU))
    return att.quat_normalize(q, canonical=True)


def dcm_nb_to_ros(c_nb):
    """``C_ned_frd`` (..., 3, 3) to ``C_enu_flu``."""
    return R_ENU_NED @ _f(c_nb) @ R_FLU_FRD.T


def ros_rpy(q_nb):
    """ROS roll, pitch, yaw [rad] (ZYX of FLU w.r.t. ENU; yaw from east, counter-clockwise) of ``q_nb``.

    Equals ``(roll, -pitch, pi/2 - yaw)`` of the NED/FRD Euler angles, yaw wrapped to [-pi, pi).
    """
    e = att.dcm_to_euler(dcm_nb_to_ros(att.quat_to_dcm(q_nb)))
    e[..., 2] = att.wrap_angle(e[..., 2])
    return e


def dcm_local_to_map(lat, lon, datum):
    """Rotation ``C_n(datum) <- n(point)`` (..., 3, 3) between the NED axes at the point (lat, lon
    [rad]) and the NED axes at the datum, i.e. the axes of ``map`` (in NED order).  Identity at the
    datum; about 0.25 deg at 28 km from it."""
    return earth.dcm_ecef_to_ned(datum[0], datum[1]) @ np.swapaxes(earth.dcm_ecef_to_ned(lat, lon), -1, -2)


def q_nb_to_map_ros(q_nb, lat, lon, datum):
    """Local-level attitude ``q_nb`` at (lat, lon) to the ROS orientation ``[x,y,z,w]`` of the FLU body
    w.r.t. the ENU axes of ``map`` (REP-105: a pose in ``map`` has its orientation in ``map``'s axes).
    This is the orientation of every nav_msgs/Odometry the project publishes or records."""
    q_map = att.quat_mul(att.dcm_to_quat(dcm_local_to_map(lat, lon, datum)), _f(q_nb))
    return q_nb_to_ros(q_map)


def map_ros_to_q_nb(q_xyzw, lat, lon, datum):
    """Inverse of :func:`q_nb_to_map_ros`: ROS orientation w.r.t. ``map`` axes to the local-level
    ``q_nb`` ``[w,x,y,z]`` (NED at (lat, lon) <- FRD), w >= 0."""
    c = np.swapaxes(dcm_local_to_map(lat, lon, datum), -1, -2)
    return att.quat_normalize(att.quat_mul(att.dcm_to_quat(c), ros_to_q_nb(q_xyzw)), canonical=True)


# --- rates, velocities, IMU samples --------------------------------------------------------------
def ned_velocity_to_body_flu(v_ned, q_nb):
    """NED velocity (..., 3) [m/s] to the body-frame FLU velocity (the twist of nav_msgs/Odometry)."""
    return frd_to_flu(att.quat_rotate(att.quat_conj(q_nb), v_ned))


def body_flu_velocity_to_ned(v_flu, q_nb):
    """Inverse of :func:`ned_velocity_to_body_flu`."""
    return att.quat_rotate(q_nb, flu_to_frd(v_flu))


def increments_to_ros_imu(dtheta, dvel, dt):
    """FRD increments (..., 3) [rad, m/s] over intervals ``dt`` [s] to the ROS Imu mean rates, FLU:
    returns ``(angular_velocity [rad/s], linear_acceleration [m/s^2, specific force])``."""
    dt = _f(dt)[..., None]
    return frd_to_flu(dtheta) / dt, frd_to_flu(dvel) / dt


def ros_imu_to_increments(angular_velocity, linear_acceleration, dt):
    """ROS Imu mean rates (FLU) over intervals ``dt`` [s] to FRD increments ``(dtheta, dvel)``."""
    dt = _f(dt)[..., None]
    return flu_to_frd(angular_velocity) * dt, flu_to_frd(linear_acceleration) * dt


# --- covariances ---------------------------------------------------------------------------------
def rotate_covariance(p, r):
    """Rotate covariance matrices ``p`` (..., 3k, 3k) by the block-diagonal ``diag(r, ..., r)``:
    returns ``R P R^T`` (every 3x3 block, including cross blocks, is rotated)."""
    p = _f(p)
    n = p.shape[-1]
    if n % 3 or p.shape[-2] != n:
        raise ValueError(f'rotate_covariance: need a square (3k x 3k) matrix, got shape {p.shape}')
    # one block: diag(r) is r itself (np.kron(np.eye(1), r) has the same doubles, at 8x the time of
    # the products; it was most of the cost of every GNSS fix the filter takes)
    big = np.asarray(r, dtype=np.float64) if n == 3 else np.kron(np.eye(n // 3), r)
    return big @ p @ big.T


def cov_ned_to_enu(p):
    """NED covariance (..., 3k, 3k) (position, velocity, or nav-frame attitude error phi) to ENU.

    For attitude: a nav-frame error ``q = exp(phi_n) q_nb`` maps to ``q_ros = exp(R_ENU_NED phi_n) q_ros``,
    so the orientation covariance rotates like any other nav-frame vector.
    """
    return rotate_covariance(p, R_ENU_NED)


def cov_enu_to_ned(p):
    """ENU covariance (..., 3k, 3k) to NED."""
    return rotate_covariance(p, R_ENU_NED)


def cov_frd_to_flu(p):
    """Body FRD covariance (..., 3k, 3k) to FLU."""
    return rotate_covariance(p, R_FLU_FRD)


def cov_flu_to_frd(p):
    """Body FLU covariance (..., 3k, 3k) to FRD."""
    return rotate_covariance(p, R_FLU_FRD)


# --- the Odometry fields of a whole solution in one compiled pass ---------------------------------
@njit(cache=True)
def _odometry_kernel(lat, lon, h, v_ned, q_nb, lat0, lon0, h0, pos, q_out, v_out):
    s0, c0, sl0, cl0 = np.sin(lat0), np.cos(lat0), np.sin(lon0), np.cos(lon0)
    _, rn0 = earth.radii_nb(lat0)
    r0x = (rn0 + h0) * c0 * cl0
    r0y = (rn0 + h0) * c0 * sl0
    r0z = (rn0 * (1.0 - earth.E2) + h0) * s0
    # C_ne of the datum (rows: N, E, D)
    a00, a01, a02 = -s0 * cl0, -s0 * sl0, c0
    a10, a11, a12 = -sl0, cl0, 0.0
    a20, a21, a22 = -c0 * cl0, -c0 * sl0, -s0
    for i in range(lat.shape[0]):
        sp, cp, sl, cl = np.sin(lat[i]), np.cos(lat[i]), np.sin(lon[i]), np.cos(lon[i])
        _, rn = earth.radii_nb(lat[i])
        dx = (rn + h[i]) * cp * cl - r0x
        dy = (rn + h[i]) * cp * sl - r0y
        dz = (rn * (1.0 - earth.E2) + h[i]) * sp - r0z
        n = a00 * dx + a01 * dy + a02 * dz
        e = a10 * dx + a11 * dy + a12 * dz
        d = a20 * dx + a21 * dy + a22 * dz
        pos[i, 0], pos[i, 1], pos[i, 2] = e, n, -d
        # C_n(datum) <- n(point) = C_ne(datum) C_ne(point)^T; C_ne(point) rows b0, b1, b2
        b00, b01, b02 = -sp * cl, -sp * sl, cp
        b10, b11, b12 = -sl, cl, 0.0
        b20, b21, b22 = -cp * cl, -cp * sl, -sp
        m00 = a00 * b00 + a01 * b01 + a02 * b02
        m01 = a00 * b10 + a01 * b11 + a02 * b12
        m02 = a00 * b20 + a01 * b21 + a02 * b22
        m10 = a10 * b00 + a11 * b01 + a12 * b02
        m11 = a10 * b10 + a11 * b11 + a12 * b12
        m12 = a10 * b20 + a11 * b21 + a12 * b22
        m20 = a20 * b00 + a21 * b01 + a22 * b02
        m21 = a20 * b10 + a21 * b11 + a22 * b12
        m22 = a20 * b20 + a21 * b21 + a22 * b22
        lw, lx, ly, lz = att.dcm2q_nb(m00, m01, m02, m10, m11, m12, m20, m21, m22)
        qw, qx, qy, qz = q_nb[i, 0], q_nb[i, 1], q_nb[i, 2], q_nb[i, 3]
        mw, mx, my, mz = att.qmul_nb(lw, lx, ly, lz, qw, qx, qy, qz)
        # q_ros = Q_ENU_NED (x) q_map (x) Q_FRD_FLU, unit, w >= 0, message order x, y, z, w
        tw, tx, ty, tz = att.qmul_nb(0.0, _S, _S, 0.0, mw, mx, my, mz)
        rw, rx, ry, rz = att.qmul_nb(tw, tx, ty, tz, 0.0, 1.0, 0.0, 0.0)
        rw, rx, ry, rz = att.qcanonical_nb(rw, rx, ry, rz)
        q_out[i, 0], q_out[i, 1], q_out[i, 2], q_out[i, 3] = rx, ry, rz, rw
        # body velocity: C(q_nb)^T v_ned, FRD -> FLU
        vx, vy, vz = att.qrotate_nb(qw, -qx, -qy, -qz, v_ned[i, 0], v_ned[i, 1], v_ned[i, 2])
        v_out[i, 0], v_out[i, 1], v_out[i, 2] = vx, -vy, -vz


def odometry_pose_twist(lat, lon, h, v_ned, q_nb, datum):
    """The pose and linear twist of every nav_msgs/Odometry the project publishes, in one compiled
    pass: ``(position (N, 3) map ENU [m], orientation (N, 4) [x,y,z,w] w.r.t. the map axes, body FLU
    velocity (N, 3))`` -- the same quantities as :func:`geodetic_to_map`, :func:`q_nb_to_map_ros` and
    :func:`ned_velocity_to_body_flu` (which stay the specification; equal to ~1e-15 relative), about
    ten times faster.  Element-wise: the result of a sample does not depend on the other samples,
    so a node converting batches and the batch mode converting a whole run agree bit for bit."""
    lat, lon, h = (np.ascontiguousarray(x, dtype=np.float64).reshape(-1) for x in (lat, lon, h))
    v_ned = np.ascontiguousarray(v_ned, dtype=np.float64).reshape(-1, 3)
    q_nb = np.ascontiguousarray(q_nb, dtype=np.float64).reshape(-1, 4)
    n = lat.shape[0]
    pos, q, v = np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3))
    _odometry_kernel(lat, lon, h, v_ned, q_nb, float(datum[0]), float(datum[1]), float(datum[2]), pos, q, v)
    return pos, q, v


@njit(cache=True)
def _odometry_local_kernel(q_xyzw, v_flu, c_rd, use_map, euler, v_out):
    for i in range(q_xyzw.shape[0]):
        # ros_to_q_nb: conj(Q_ENU_NED) (x) q (x) conj(Q_FRD_FLU), unit, w >= 0
        tw, tx, ty, tz = att.qmul_nb(0.0, -_S, -_S, 0.0, q_xyzw[i, 3], q_xyzw[i, 0], q_xyzw[i, 1], q_xyzw[i, 2])
        w, x, y, z = att.qmul_nb(tw, tx, ty, tz, 0.0, -1.0, 0.0, 0.0)
        w, x, y, z = att.qcanonical_nb(w, x, y, z)
        vn, ve, vd = att.qrotate_nb(w, x, y, z, v_flu[i, 0], -v_flu[i, 1], -v_flu[i, 2])
        c00 = w * w + x * x - y * y - z * z
        c10 = 2 * (x * y + w * z)
        c20 = 2 * (x * z - w * y)
        c21 = 2 * (y * z + w * x)
        c22 = w * w - x * x - y * y + z * z
        if use_map:
            c01 = 2 * (x * y - w * z)
            c02 = 2 * (x * z + w * y)
            c11 = w * w - x * x + y * y - z * z
            c12 = 2 * (y * z - w * x)
            r = c_rd[i]
            n00 = r[0, 0] * c00 + r[0, 1] * c10 + r[0, 2] * c20
            n10 = r[1, 0] * c00 + r[1, 1] * c10 + r[1, 2] * c20
            n20 = r[2, 0] * c00 + r[2, 1] * c10 + r[2, 2] * c20
            n21 = r[2, 0] * c01 + r[2, 1] * c11 + r[2, 2] * c21
            n22 = r[2, 0] * c02 + r[2, 1] * c12 + r[2, 2] * c22
            c00, c10, c20, c21, c22 = n00, n10, n20, n21, n22
            vn, ve, vd = (r[0, 0] * vn + r[0, 1] * ve + r[0, 2] * vd,
                          r[1, 0] * vn + r[1, 1] * ve + r[1, 2] * vd,
                          r[2, 0] * vn + r[2, 1] * ve + r[2, 2] * vd)
        euler[i, 0] = np.arctan2(c21, c22)
        euler[i, 1] = np.arctan2(-c20, np.hypot(c21, c22))
        euler[i, 2] = np.arctan2(c10, c00)
        v_out[i, 0], v_out[i, 1], v_out[i, 2] = vn, ve, vd


def odometry_to_local(q_xyzw, v_flu, c_ref_map=None):
    """Inverse direction of :func:`odometry_pose_twist` for error analysis, in one compiled pass:
    Euler angles ``[roll, pitch, yaw]`` [rad] (M, 3) of the FRD body and the NED velocity (M, 3) of
    Odometry orientations ``[x,y,z,w]`` / body FLU velocities, w.r.t. the NED axes of the orientation
    frame, rotated by ``c_ref_map`` (M, 3, 3) = ``C_n(point) <- n(datum)`` when given (orientation
    w.r.t. the map axes).  Equals ``dcm_to_euler(c_ref_map @ quat_to_dcm(ros_to_q_nb(q)))`` and
    ``c_ref_map @ body_flu_velocity_to_ned(v, ros_to_q_nb(q))`` to rounding."""
    q = np.ascontiguousarray(q_xyzw, dtype=np.float64).reshape(-1, 4)
    v = np.ascontiguousarray(v_flu, dtype=np.float64).reshape(-1, 3)
    n = q.shape[0]
    use_map = c_ref_map is not None
    c = (np.ascontiguousarray(c_ref_map, dtype=np.float64).reshape(-1, 3, 3) if use_map
         else np.zeros((1, 3, 3)))
    if use_map and c.shape[0] != n:
        raise ValueError(f'odometry_to_local: {c.shape[0]} rotations for {n} samples')
    euler, v_ned = np.empty((n, 3)), np.empty((n, 3))
    _odometry_local_kernel(q, v, c, use_map, euler, v_ned)
    return euler, v_ned


# --- the boundary conversion of a navigation solution ----------------------------------------------
def solution_to_ros(lat, lon, h, v_ned, q_nb, std, gyro_flu, datum, rate_var):
    """Arrays of a navigation solution (N samples) -> the fields of the output messages.

    ``std`` (N, 9): 1-sigma of position [m], velocity [m/s] (NED) and attitude errors [rad] (nav
    frame); ``gyro_flu`` (N, 3) the input mean rate of each sample [rad/s, FLU]; ``datum`` (lat, lon
    [rad], h); ``rate_var`` (3,) variance [rad^2/s^2] written for the angular rate.
    Returns a dict: ``position`` (N, 3) map ENU [m]; ``orientation`` (N, 4) x, y, z, w of FLU (w.r.t. the map axes)
    w.r.t. ENU; ``pose_covariance`` (N, 6, 6) ENU position and attitude (rotation about the map
    axes); ``twist_linear`` body FLU velocity; ``twist_angular`` omega_nb in FLU (measured rate minus
    the navigation-frame rate, not bias-compensated); ``twist_covariance`` (N, 6, 6) velocity in
    body FLU, angular ``rate_var``; ``lat_deg``, ``lon_deg``, ``alt``, ``position_covariance``
    (N, 3, 3) ENU for NavSatFix.
    """
    lat, lon, h = (np.asarray(x, dtype=np.float64) for x in (lat, lon, h))
    q_nb = np.asarray(q_nb, dtype=np.float64)
    v_ned = np.asarray(v_ned, dtype=np.float64)
    std = np.asarray(std, dtype=np.float64)
    n = lat.shape[0]
    # position in map, orientation w.r.t. the map axes (docs/conventions.md), body FLU velocity
    pos, q, v_body = odometry_pose_twist(lat, lon, h, v_ned, q_nb, datum)
    w_in = earth.earth_rate_ned(lat) + earth.transport_rate_ned(lat, h, v_ned)
    q_bn = att.quat_conj(q_nb)
    w_nb = np.asarray(gyro_flu, dtype=np.float64) - frd_to_flu(att.quat_rotate(q_bn, w_in))
    idx = np.arange(3)
    p6 = np.zeros((n, 6, 6))
    p6[:, idx, idx] = std[:, 0:3] ** 2
    p6[:, idx + 3, idx + 3] = std[:, 6:9] ** 2
    pose_cov = cov_ned_to_enu(p6)
    c_bn = att.quat_to_dcm(q_bn)
    pv = np.zeros((n, 3, 3))
    pv[:, idx, idx] = std[:, 3:6] ** 2
    pv_b = cov_frd_to_flu(c_bn @ pv @ np.swapaxes(c_bn, -1, -2))
    tw = np.zeros((n, 6, 6))
    tw[:, :3, :3] = pv_b
    tw[:, idx + 3, idx + 3] = np.asarray(rate_var, dtype=np.float64)
    return {'position': pos, 'orientation': q, 'pose_covariance': pose_cov, 'twist_linear': v_body,
            'twist_angular': w_nb, 'twist_covariance': tw, 'lat_deg': np.degrees(lat),
            'lon_deg': np.degrees(lon), 'alt': h, 'position_covariance': pose_cov[:, :3, :3]}


# --- static transforms (/tf_static) ----------------------------------------------------------------
class StaticTransform(tuple):
    """One ``geometry_msgs/TransformStamped`` of ``/tf_static`` as plain numbers: ``parent``
    (header.frame_id), ``child`` (child_frame_id), ``translation`` (x, y, z) [m] = the child's origin
    in the parent frame, ``rotation`` (x, y, z, w) = the child's axes w.r.t. the parent's (REP-103:
    ROS body frames are FLU)."""
    __slots__ = ()

    def __new__(cls, parent, child, translation, rotation=(0.0, 0.0, 0.0, 1.0)):
        return tuple.__new__(cls, (str(parent), str(child), tuple(float(x) for x in translation),
                                   tuple(float(x) for x in rotation)))

    def __getnewargs__(self):          # pickling (batch mode's worker processes)
        return tuple(self)

    parent = property(lambda s: s[0])
    child = property(lambda s: s[1])
    translation = property(lambda s: s[2])
    rotation = property(lambda s: s[3])


def merge_static_transforms(transforms):
    """The static tf tree of a sequence of StaticTransform, as tf2 keeps it: one transform per child
    frame, the last one given wins.  Returns a list in first-seen order of the child frames."""
    out = {}
    for t in transforms:
        out[t.child] = t
    return list(out.values())


def _pose_in_root(tree, frame):
    """(root, R, t) with p_root = R p_frame + t, walking parents (tf frames form a tree)."""
    r, t, seen = np.eye(3), np.zeros(3), {frame}
    while frame in tree:
        tr = tree[frame]
        x, y, z, w = tr.rotation
        n = math.sqrt(x * x + y * y + z * z + w * w)
        if not (n > 0 and math.isfinite(n)):
            return None
        c = att.quat_to_dcm(np.array([w, x, y, z]) / n)
        r, t = c @ r, c @ t + np.asarray(tr.translation)
        frame = tr.parent
        if frame in seen:          # a loop is not a tree
            return None
        seen.add(frame)
    return frame, r, t


def lookup_static_transform(transforms, target, source):
    """tf2's ``lookup_transform(target, source)`` over static transforms: ``(R, t)`` with
    ``p_target = R p_source + t`` (so ``t`` is the origin of ``source`` in ``target``), composed
    along the tree whichever way the transforms point; None when the two frames are not connected."""
    tree = {t.child: t for t in merge_static_transforms(transforms)}
    a, b = _pose_in_root(tree, target), _pose_in_root(tree, source)
    if a is None or b is None or a[0] != b[0]:
        return None
    _, ra, ta = a
    _, rb, tb = b
    return ra.T @ rb, ra.T @ (tb - ta)


def lever_arm_from_tf(transforms, imu_frame, antenna_frame):
    """The lever arm IMU -> antenna in the filter's body frame (FRD) [m] from static transforms:
    the origin of ``antenna_frame`` (the NavSatFix frame_id) in ``imu_frame`` (the Imu frame_id,
    FLU), as robot_localization's navsat_transform takes its GPS offset; None when tf does not
    connect the two frames (or a frame id is empty)."""
    if not imu_frame or not antenna_frame:
        return None
    if imu_frame == antenna_frame:
        return np.zeros(3)
    r = lookup_static_transform(transforms, imu_frame, antenna_frame)
    return None if r is None else flu_to_frd(r[1])


def lever_arm_to_tf(lever_frd, imu_frame, antenna_frame):
    """The StaticTransform ``imu_frame -> antenna_frame`` of a lever arm given in FRD (identity
    rotation: the antenna frame has the IMU's axes)."""
    return StaticTransform(imu_frame, antenna_frame, frd_to_flu(np.asarray(lever_frd, dtype=np.float64)))
