"""Attitude parametrisations: quaternion, DCM, Euler ZYX, rotation vector, error composition.

Conventions (docs/conventions.md):
- quaternion scalar-first ``[w, x, y, z]``, Hamilton product, ``q_nb`` rotates body vectors into the
  navigation frame: ``v_n = C_nb v_b``; composition ``q_ac = q_ab (x) q_bc``.
- Euler angles ZYX ``[roll, pitch, yaw]`` [rad]: ``C_nb = Rz(yaw) Ry(pitch) Rx(roll)``; in NED yaw is
  measured from north, clockwise (towards east) positive.
- rotation vector ``phi`` [rad]: axis * angle, ``q = [cos(|phi|/2), sin(|phi|/2) phi/|phi|]``.
- attitude error (misalignment) ``phi`` in the navigation frame: ``C_nb_est = exp(-[phi x]) C_nb_ref``,
  i.e. ``C_est ~ (I - [phi x]) C_ref`` (the psi-angle convention of the EKF).

Every function broadcasts over leading axes.  The ``*_nb`` functions at the bottom are scalar numba
kernels on components (tuples in/out, no allocation) for the strapdown and EKF inner loops; they are
tested against the numpy versions.
"""
import numpy as np
from numba import njit


def _f(x):
    return np.asarray(x, dtype=np.float64)


def skew(v):
    """Skew-symmetric cross-product matrix ``[v x]`` (..., 3, 3) of ``v`` (..., 3)."""
    v = _f(v)
    z = np.zeros_like(v[..., 0])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def wrap_angle(a):
    """Wrap angles [rad] to [-pi, pi)."""
    return (_f(a) + np.pi) % (2.0 * np.pi) - np.pi


# --- quaternions ---------------------------------------------------------------------------------
def quat_mul(p, q):
    """Hamilton product ``p (x) q`` of quaternions ``[w, x, y, z]`` (..., 4)."""
    p, q = _f(p), _f(q)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], -1)


def quat_conj(q):
    """Conjugate (= inverse for unit quaternions) ``[w, -x, -y, -z]``."""
    q = _f(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q, canonical=False):
    """Unit quaternion ``q/|q|``; with ``canonical=True`` also made scalar-non-negative (w >= 0)."""
    q = _f(q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    if canonical:
        q = np.where(q[..., :1] < 0.0, -q, q)
    return q


def quat_rotate(q, v):
    """Rotate vectors ``v`` (..., 3) by ``q``: returns ``C(q) v`` (e.g. ``v_n = q_nb v_b``)."""
    return np.einsum('...ij,...j->...i', quat_to_dcm(q), _f(v))


def quat_to_dcm(q):
    """Direction cosine matrix (..., 3, 3) of a unit quaternion ``[w, x, y, z]`` (``C_nb`` from ``q_nb``)."""
    q = _f(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1)], -2)


def dcm_to_quat(c):
    """Unit quaternion ``[w, x, y, z]`` with ``w >= 0`` of a rotation matrix (..., 3, 3) (Shepperd's method)."""
    c = _f(c)
    shape = c.shape[:-2]
    c = c.reshape(-1, 3, 3)
    tr = c[:, 0, 0] + c[:, 1, 1] + c[:, 2, 2]
    cand = np.stack([tr, c[:, 0, 0], c[:, 1, 1], c[:, 2, 2]], -1)
    k = np.argmax(cand, axis=-1)
    q = np.empty((c.shape[0], 4))
    # case w largest
    i = k == 0
    s = 2.0 * np.sqrt(1.0 + tr[i])
    q[i] = np.stack([0.25 * s, (c[i, 2, 1] - c[i, 1, 2]) / s, (c[i, 0, 2] - c[i, 2, 0]) / s,
                     (c[i, 1, 0] - c[i, 0, 1]) / s], -1)
    i = k == 1
    s = 2.0 * np.sqrt(1.0 + c[i, 0, 0] - c[i, 1, 1] - c[i, 2, 2])
    q[i] = np.stack([(c[i, 2, 1] - c[i, 1, 2]) / s, 0.25 * s, (c[i, 0, 1] + c[i, 1, 0]) / s,
                     (c[i, 0, 2] + c[i, 2, 0]) / s], -1)
    i = k == 2
    s = 2.0 * np.sqrt(1.0 - c[i, 0, 0] + c[i, 1, 1] - c[i, 2, 2])
    q[i] = np.stack([(c[i, 0, 2] - c[i, 2, 0]) / s, (c[i, 0, 1] + c[i, 1, 0]) / s, 0.25 * s,
                     (c[i, 1, 2] + c[i, 2, 1]) / s], -1)
    i = k == 3
    s = 2.0 * np.sqrt(1.0 - c[i, 0, 0] - c[i, 1, 1] + c[i, 2, 2])
    q[i] = np.stack([(c[i, 1, 0] - c[i, 0, 1]) / s, (c[i, 0, 2] + c[i, 2, 0]) / s,
                     (c[i, 1, 2] + c[i, 2, 1]) / s, 0.25 * s], -1)
    q = quat_normalize(q, canonical=True)
    return q.reshape(shape + (4,))


# --- Euler ZYX -----------------------------------------------------------------------------------
def euler_to_dcm(rpy):
    """``C_nb = Rz(yaw) Ry(pitch) Rx(roll)`` (..., 3, 3) from Euler ``[roll, pitch, yaw]`` (..., 3) [rad]."""
    rpy = _f(rpy)
    sr, cr = np.sin(rpy[..., 0]), np.cos(rpy[..., 0])
    sp, cp = np.sin(rpy[..., 1]), np.cos(rpy[..., 1])
    sy, cy = np.sin(rpy[..., 2]), np.cos(rpy[..., 2])
    return np.stack([
        np.stack([cp * cy, -cr * sy + sr * sp * cy, sr * sy + cr * sp * cy], -1),
        np.stack([cp * sy, cr * cy + sr * sp * sy, -sr * cy + cr * sp * sy], -1),
        np.stack([-sp, sr * cp, cr * cp], -1)], -2)


def dcm_to_euler(c):
    """Euler ``[roll, pitch, yaw]`` [rad] (yaw in [-pi, pi], pitch in [-pi/2, pi/2]) of ``C_nb`` (..., 3, 3)."""
    c = _f(c)
    roll = np.arctan2(c[..., 2, 1], c[..., 2, 2])
    pitch = np.arctan2(-c[..., 2, 0], np.hypot(c[..., 2, 1], c[..., 2, 2]))
    yaw = np.arctan2(c[..., 1, 0], c[..., 0, 0])
    return np.stack([roll, pitch, yaw], -1)


def euler_to_quat(rpy):
    """Quaternion ``q_nb`` ``[w, x, y, z]`` of Euler ZYX ``[roll, pitch, yaw]`` (..., 3) [rad]."""
    rpy = _f(rpy) * 0.5
    sr, cr = np.sin(rpy[..., 0]), np.cos(rpy[..., 0])
    sp, cp = np.sin(rpy[..., 1]), np.cos(rpy[..., 1])
    sy, cy = np.sin(rpy[..., 2]), np.cos(rpy[..., 2])
    return np.stack([cr * cp * cy + sr * sp * sy,
                     sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy], -1)


def quat_to_euler(q):
    """Euler ZYX ``[roll, pitch, yaw]`` [rad] of ``q_nb`` (..., 4)."""
    return dcm_to_euler(quat_to_dcm(q))


def euler_difference(rpy_est, rpy_ref):
    """Component-wise Euler difference ``est - ref`` [rad], each angle wrapped to [-pi, pi)."""
    return wrap_angle(_f(rpy_est) - _f(rpy_ref))


# --- rotation vectors ----------------------------------------------------------------------------
def rotvec_to_quat(rv):
    """Quaternion ``[w, x, y, z]`` of rotation vector ``rv`` (..., 3) [rad] (Taylor series near 0)."""
    rv = _f(rv)
    a2 = np.sum(rv * rv, axis=-1)
    a = np.sqrt(a2)
    small = a < 1e-4
    a_safe = np.where(small, 1.0, a)
    # sin(a/2)/a, cos(a/2); series to O(a^6) keeps double precision for a < 1e-4
    k = np.where(small, 0.5 - a2 / 48.0 + a2 * a2 / 3840.0, np.sin(0.5 * a_safe) / a_safe)
    w = np.where(small, 1.0 - a2 / 8.0 + a2 * a2 / 384.0, np.cos(0.5 * a_safe))
    return np.concatenate([w[..., None], k[..., None] * rv], -1)


def quat_to_rotvec(q):
    """Rotation vector [rad] (..., 3), angle in [0, pi], of a unit quaternion ``[w, x, y, z]``."""
    q = quat_normalize(q, canonical=True)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    ang = 2.0 * np.arctan2(s, q[..., 0])
    # atan2 keeps full relative precision for tiny s; only s == 0 needs the limit 2/w (w = 1 there)
    zero = s == 0.0
    k = np.where(zero, 2.0, ang / np.where(zero, 1.0, s))
    return k[..., None] * v


def rotvec_to_dcm(rv):
    """Rotation matrix (..., 3, 3) of rotation vector ``rv`` (..., 3) [rad]."""
    return quat_to_dcm(rotvec_to_quat(rv))


def dcm_to_rotvec(c):
    """Rotation vector [rad] of a rotation matrix (..., 3, 3)."""
    return quat_to_rotvec(dcm_to_quat(c))


def compose_rotvec(a, b):
    """Rotation vector of the composition ``exp([a x]) exp([b x])`` (``a`` applied after ``b``)."""
    return quat_to_rotvec(quat_mul(rotvec_to_quat(a), rotvec_to_quat(b)))


# --- attitude error composition (EKF convention) -------------------------------------------------
def attitude_error(q_est, q_ref):
    """Navigation-frame misalignment ``phi`` [rad] (..., 3) with ``C_est = exp(-[phi x]) C_ref``.

    ``phi = rotvec(q_ref (x) conj(q_est))``; to first order ``C_est = (I - [phi x]) C_ref``.
    """
    return quat_to_rotvec(quat_mul(_f(q_ref), quat_conj(q_est)))


def correct_attitude(q_est, phi):
    """Remove a navigation-frame misalignment ``phi`` (..., 3) [rad] from ``q_est``: returns
    ``q = exp(phi) (x) q_est`` (normalised), the exact inverse of :func:`attitude_error`."""
    return quat_normalize(quat_mul(rotvec_to_quat(phi), _f(q_est)))


def body_attitude_error(q_est, q_ref):
    """Body-frame error rotation vector [rad]: ``q_est = q_ref (x) exp(e_b)``, ``e_b = rotvec(conj(q_ref) (x) q_est)``."""
    return quat_to_rotvec(quat_mul(quat_conj(q_ref), _f(q_est)))


# --- scalar numba kernels (components; used by strapdown and the EKF) ----------------------------
@njit(cache=True)
def qmul_nb(pw, px, py, pz, qw, qx, qy, qz):
    """Scalar Hamilton product; returns a 4-tuple ``(w, x, y, z)``."""
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


@njit(cache=True)
def rv2q_nb(x, y, z):
    """Scalar rotation vector -> quaternion 4-tuple (series for angles below 1e-4 rad)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-8:
        k = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
        w = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
    else:
        a = np.sqrt(a2)
        k = np.sin(0.5 * a) / a
        w = np.cos(0.5 * a)
    return w, k * x, k * y, k * z


@njit(cache=True)
def qnormalize_nb(w, x, y, z):
    """Scalar quaternion normalisation; returns a 4-tuple."""
    n = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
    return w * n, x * n, y * n, z * n


@njit(cache=True)
def qcanonical_nb(w, x, y, z):
    """Scalar ``quat_normalize(q, canonical=True)``: unit and w >= 0; returns a 4-tuple."""
    w, x, y, z = qnormalize_nb(w, x, y, z)
    if w < 0.0:
        return -w, -x, -y, -z
    return w, x, y, z


@njit(cache=True)
def dcm2q_nb(c00, c01, c02, c10, c11, c12, c20, c21, c22):
    """Scalar :func:`dcm_to_quat` (Shepperd's method, same case choice) of the 9 elements of C
    (row-major); unit, w >= 0; returns a 4-tuple."""
    tr = c00 + c11 + c22
    k, best = 0, tr
    if c00 > best:
        k, best = 1, c00
    if c11 > best:
        k, best = 2, c11
    if c22 > best:
        k = 3
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = (0.25 * s, (c21 - c12) / s, (c02 - c20) / s, (c10 - c01) / s)
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + c00 - c11 - c22)
        q = ((c21 - c12) / s, 0.25 * s, (c01 + c10) / s, (c02 + c20) / s)
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - c00 + c11 - c22)
        q = ((c02 - c20) / s, (c01 + c10) / s, 0.25 * s, (c12 + c21) / s)
    else:
        s = 2.0 * np.sqrt(1.0 - c00 - c11 + c22)
        q = ((c10 - c01) / s, (c02 + c20) / s, (c12 + c21) / s, 0.25 * s)
    return qcanonical_nb(q[0], q[1], q[2], q[3])


@njit(cache=True)
def qrotate_nb(w, x, y, z, vx, vy, vz):
    """Scalar ``C(q) v``; returns a 3-tuple."""
    return ((w * w + x * x - y * y - z * z) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (w * w - x * x + y * y - z * z) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (w * w - x * x - y * y + z * z) * vz)


@njit(cache=True)
def q2dcm_into_nb(q, c):
    """Write ``C(q)`` of the 4-array ``q`` into the 3x3 array ``c`` (in place)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    c[0, 0] = w * w + x * x - y * y - z * z
    c[0, 1] = 2 * (x * y - w * z)
    c[0, 2] = 2 * (x * z + w * y)
    c[1, 0] = 2 * (x * y + w * z)
    c[1, 1] = w * w - x * x + y * y - z * z
    c[1, 2] = 2 * (y * z - w * x)
    c[2, 0] = 2 * (x * z - w * y)
    c[2, 1] = 2 * (y * z + w * x)
    c[2, 2] = w * w - x * x - y * y + z * z
