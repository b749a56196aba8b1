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
import numpy as np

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
    big = np.kron(np.eye(n // 3), r)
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
