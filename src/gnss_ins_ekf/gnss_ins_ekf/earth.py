"""WGS-84 earth model: radii, normal gravity, earth and transport rates, geodetic <-> ECEF <-> NED.

Conventions (docs/conventions.md): geodetic latitude/longitude in rad, ellipsoidal height in m,
navigation frame NED, SI units.  Every public function broadcasts over numpy arrays; vectors are
returned with a trailing axis of length 3 (north, east, down) or (x, y, z) for ECEF.

The formulas that the strapdown kernel needs per sample (radii, gravity, earth rate, transport rate)
are written once as plain arithmetic "generic" functions (valid for floats and arrays) and compiled
with numba for the kernels: ``radii_nb``, ``gravity_nb``, ``earth_rate_nb``, ``transport_rate_nb``
(scalar arguments, tuples out).  There is no second copy of a formula.

Gravity model: WGS-84 normal gravity (Somigliana closed form) on the ellipsoid, with the standard
second-order height correction (NIMA TR8350.2, eq. 4-3).  The gravity vector is taken along the local
normal, ``g_n = [0, 0, gamma(lat, h)]``; the deflection of normal gravity above the ellipsoid
(|g_north| < 1e-8 m/s^2 per metre of height) is neglected.  Forward mechanization and inverse
mechanization use this same model, so clean synthetic data are consistent with it exactly.
"""
import numpy as np
from numba import njit

# --- WGS-84 defining and derived constants -------------------------------------------------------
A = 6378137.0                      #: semi-major axis [m]
F = 1.0 / 298.257223563            #: flattening
B = A * (1.0 - F)                  #: semi-minor axis [m]
E2 = F * (2.0 - F)                 #: first eccentricity squared
OMEGA_IE = 7.292115e-5             #: earth rotation rate [rad/s]
GM = 3.986004418e14                #: earth gravitational constant [m^3/s^2]
GAMMA_E = 9.7803253359             #: normal gravity at the equator [m/s^2]
GAMMA_P = 9.8321849378             #: normal gravity at the poles [m/s^2]
K_SOMIGLIANA = 0.00193185265241   #: Somigliana constant k = b gamma_p / (a gamma_e) - 1 (TR8350.2)
M_GRAV = 0.00344978650684         #: m = w^2 a^2 b / GM (TR8350.2)


# --- generic formulas (floats or arrays); compiled below for the numba kernels -------------------
def _radii(lat):
    s = np.sin(lat)
    w2 = 1.0 - E2 * s * s
    w = np.sqrt(w2)
    rn = A / w
    rm = A * (1.0 - E2) / (w2 * w)
    return rm, rn


def _radii_dlat(lat):
    s = np.sin(lat)
    c = np.cos(lat)
    w2 = 1.0 - E2 * s * s
    w = np.sqrt(w2)
    return 3.0 * A * (1.0 - E2) * E2 * s * c / (w2 * w2 * w), A * E2 * s * c / (w2 * w)


def _gravity(lat, h):
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_GRAV - 2.0 * F * s2) * h + 3.0 / (A * A) * h * h)


def _earth_rate(lat):
    return OMEGA_IE * np.cos(lat), 0.0 * lat, -OMEGA_IE * np.sin(lat)


def _transport_rate(lat, h, vn, ve, rm, rn):
    return ve / (rn + h), -vn / (rm + h), -ve * np.tan(lat) / (rn + h)


radii_nb = njit(cache=True)(_radii)
gravity_nb = njit(cache=True)(_gravity)
earth_rate_nb = njit(cache=True)(_earth_rate)
transport_rate_nb = njit(cache=True)(_transport_rate)


def _f(x):
    return np.asarray(x, dtype=np.float64)


# --- public numpy API ----------------------------------------------------------------------------
def radii(lat):
    """Meridian and prime-vertical radii of curvature.

    lat: geodetic latitude [rad] (array-like).  Returns ``(R_M, R_N)`` [m], same shape as ``lat``.
    """
    return _radii(_f(lat))


def radii_dlat(lat):
    """Derivatives of the radii with respect to latitude: ``(dR_M/dlat, dR_N/dlat)`` [m/rad]."""
    return _radii_dlat(_f(lat))


def gravity(lat, h):
    """Magnitude of WGS-84 normal gravity [m/s^2] at geodetic latitude ``lat`` [rad], height ``h`` [m]."""
    return _gravity(_f(lat), _f(h))


def gravity_ned(lat, h):
    """Normal gravity vector in NED [m/s^2], shape ``broadcast(lat, h).shape + (3,)``: ``[0, 0, gamma]``."""
    g = np.asarray(gravity(lat, h))
    out = np.zeros(g.shape + (3,))
    out[..., 2] = g
    return out


def earth_rate_ned(lat):
    """Earth rotation rate omega_ie^n in NED [rad/s]: ``[W cos(lat), 0, -W sin(lat)]``, shape ``lat.shape + (3,)``."""
    return np.stack(np.broadcast_arrays(*_earth_rate(_f(lat))), axis=-1)


def transport_rate_ned(lat, h, v_ned):
    """Transport rate omega_en^n in NED [rad/s] for velocity ``v_ned`` (..., 3) [m/s] at (lat [rad], h [m]).

    ``[v_E/(R_N+h), -v_N/(R_M+h), -v_E tan(lat)/(R_N+h)]``.
    """
    lat = _f(lat)
    h = _f(h)
    v = _f(v_ned)
    rm, rn = _radii(lat)
    return np.stack(np.broadcast_arrays(*_transport_rate(lat, h, v[..., 0], v[..., 1], rm, rn)), axis=-1)


def geodetic_rate(lat, h, v_ned):
    """Rates of the geodetic coordinates from NED velocity: returns ``(dlat/dt, dlon/dt, dh/dt)`` [rad/s, rad/s, m/s]."""
    lat = _f(lat)
    h = _f(h)
    v = _f(v_ned)
    rm, rn = _radii(lat)
    return v[..., 0] / (rm + h), v[..., 1] / ((rn + h) * np.cos(lat)), -v[..., 2]


def geodetic_to_ecef(lat, lon, h):
    """Geodetic (lat, lon [rad], h [m]) to ECEF [m]; returns array ``(..., 3)``."""
    lat, lon, h = np.broadcast_arrays(_f(lat), _f(lon), _f(h))
    _, rn = _radii(lat)
    cl = np.cos(lat)
    return np.stack([(rn + h) * cl * np.cos(lon),
                     (rn + h) * cl * np.sin(lon),
                     (rn * (1.0 - E2) + h) * np.sin(lat)], axis=-1)


def ecef_to_geodetic(xyz):
    """ECEF [m] ``(..., 3)`` to geodetic; returns ``(lat, lon, h)`` [rad, rad, m].

    Fixed-point iteration on latitude (contraction factor ~e^2 per step, 12 steps reach double
    precision for any point outside ~100 km of the earth centre); height by the formula that is
    well conditioned at every latitude, ``h = p cos(lat) + z sin(lat) - a sqrt(1 - e^2 sin^2 lat)``.
    """
    xyz = _f(xyz)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    lat = np.arctan2(z, p * (1.0 - E2))
    for _ in range(12):
        s = np.sin(lat)
        rn = A / np.sqrt(1.0 - E2 * s * s)
        lat = np.arctan2(z + E2 * rn * s, p)
    s = np.sin(lat)
    h = p * np.cos(lat) + z * s - A * np.sqrt(1.0 - E2 * s * s)
    return lat, lon, h


def dcm_ecef_to_ned(lat, lon):
    """Rotation matrix C_ne (..., 3, 3) mapping ECEF vectors to the local NED frame at (lat, lon) [rad]."""
    lat, lon = np.broadcast_arrays(_f(lat), _f(lon))
    sp, cp, sl, cl = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    z = np.zeros_like(sp)
    return np.stack([np.stack([-sp * cl, -sp * sl, cp], axis=-1),
                     np.stack([-sl, cl, z], axis=-1),
                     np.stack([-cp * cl, -cp * sl, -sp], axis=-1)], axis=-2)


def ecef_to_ned(xyz, lat0, lon0, h0):
    """ECEF points (..., 3) [m] to NED coordinates [m] relative to the origin (lat0, lon0 [rad], h0 [m]).

    The origin broadcasts against the points (one datum, or one origin per point).
    """
    r0 = geodetic_to_ecef(lat0, lon0, h0)
    c = dcm_ecef_to_ned(lat0, lon0)
    return np.einsum('...ij,...j->...i', c, _f(xyz) - r0)


def ned_to_ecef(ned, lat0, lon0, h0):
    """Inverse of :func:`ecef_to_ned`: NED offsets (..., 3) [m] from the origin to ECEF [m]."""
    r0 = geodetic_to_ecef(lat0, lon0, h0)
    c = dcm_ecef_to_ned(lat0, lon0)
    return r0 + np.einsum('...ji,...j->...i', c, _f(ned))


def geodetic_to_ned(lat, lon, h, lat0, lon0, h0):
    """Geodetic points to NED [m] (..., 3) relative to the origin (lat0, lon0, h0), exact via ECEF.

    With a per-point origin this gives the navigation error "in the local NED frame of the
    reference point": ``geodetic_to_ned(est..., ref...)``.
    """
    return ecef_to_ned(geodetic_to_ecef(lat, lon, h), lat0, lon0, h0)


def ned_to_geodetic(ned, lat0, lon0, h0):
    """NED offsets (..., 3) [m] from the origin (lat0, lon0, h0) to geodetic ``(lat, lon, h)``, exact via ECEF."""
    return ecef_to_geodetic(ned_to_ecef(ned, lat0, lon0, h0))
