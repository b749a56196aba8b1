"""GNSS position simulation for base bags: antenna = IMU point + C_nb * lever arm, plus RTK-like noise.

Pure numpy; the navigation math (geodetic <-> local NED, exact via ECEF; quaternion rotation) is
imported from ``gnss_ins_ekf``.

Noise model: independent zero-mean Gaussian errors per epoch, north and east each with standard
deviation ``sigma_h`` (default 1 cm), down with ``sigma_v`` (default 2 cm), drawn from
``numpy.random.default_rng(seed)`` as one ``(N, 3)`` standard-normal array (columns N, E, D) -- a
seed fixes every draw.  The error is applied as a local NED offset at the true antenna position.

Epochs: the GNSS fixes lie exactly on IMU stamps -- the IMU stamps (integer ns) that are whole
multiples of the GNSS period on the absolute time axis (for 1 Hz: every whole second).
"""
from __future__ import annotations

import numpy as np

from gnss_ins_ekf import attitude, earth

from .importers import GnssFixes

#: default antenna lever arm [m], FRD, from the IMU point to the antenna (KF-GINS data set)
DEFAULT_LEVER_ARM = (0.136, -0.301, -0.184)
DEFAULT_SIGMA_H = 0.01
DEFAULT_SIGMA_V = 0.02


def antenna_offset_ned(q_nb, lever_arm_frd):
    """NED offset (N, 3) [m] of the antenna from the IMU point: ``C_nb @ lever_arm``."""
    q = np.atleast_2d(np.asarray(q_nb, dtype=np.float64))
    lv = np.broadcast_to(np.asarray(lever_arm_frd, dtype=np.float64), q.shape[:-1] + (3,))
    return attitude.quat_rotate(q, lv)


def antenna_positions(lat, lon, h, q_nb, lever_arm_frd):
    """Geodetic antenna positions ``(lat, lon, h)`` [rad, rad, m] of IMU points ``(lat, lon, h)`` with
    attitude ``q_nb`` (N, 4) and lever arm (3,) FRD [m] -- exact (ECEF), no small-offset approximation."""
    off = antenna_offset_ned(q_nb, lever_arm_frd)
    return earth.ned_to_geodetic(off, np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float))


def imu_positions(lat, lon, h, q_nb, lever_arm_frd):
    """Inverse of :func:`antenna_positions`: IMU points of antenna positions (lat, lon, h).

    ``q_nb`` is applied in the antenna's local NED frame, which differs from the IMU point's by the
    angle |l|/R: the round trip is exact to |l|^2/R (2e-8 m for a 0.4 m lever arm)."""
    off = -antenna_offset_ned(q_nb, lever_arm_frd)
    return earth.ned_to_geodetic(off, np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float))


def select_epochs(stamps_ns, period_ns):
    """Indices of the IMU stamps (int ns) that are whole multiples of ``period_ns`` (absolute axis)."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    period_ns = int(period_ns)
    if period_ns <= 0:
        raise ValueError(f'GNSS period must be positive, got {period_ns} ns')
    return np.flatnonzero(stamps_ns % period_ns == 0)


def simulate_gnss(t, lat, lon, h, q_nb, lever_arm=DEFAULT_LEVER_ARM, sigma_h=DEFAULT_SIGMA_H,
                  sigma_v=DEFAULT_SIGMA_V, seed=0) -> GnssFixes:
    """Simulated antenna fixes at the epochs ``t`` (N,) of the IMU-point positions ``lat, lon, h``
    [rad, rad, m] with attitudes ``q_nb`` (N, 4).  Returns :class:`GnssFixes` with ``sigma_ned`` =
    (sigma_h, sigma_h, sigma_v) at every epoch.  Deterministic for a given ``seed``."""
    if sigma_h < 0 or sigma_v < 0:
        raise ValueError(f'GNSS sigmas must be non-negative, got {sigma_h}, {sigma_v}')
    t = np.asarray(t, dtype=np.float64)
    n = t.shape[0]
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((n, 3)) * np.array([sigma_h, sigma_h, sigma_v])
    off = antenna_offset_ned(q_nb, lever_arm) + noise
    la, lo, hh = earth.ned_to_geodetic(off, np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float))
    sig = np.tile(np.array([sigma_h, sigma_h, sigma_v], dtype=np.float64), (n, 1))
    return GnssFixes(t=t.copy(), lat=np.asarray(la), lon=np.asarray(lo), h=np.asarray(hh), sigma_ned=sig)
