"""Strapdown mechanization in the local NED frame from IMU increments (Δθ, Δv), FRD body.

Per sample interval [t_{k-1}, t_k] of length dt, with the increments of that interval and of the
previous one (two-sample algorithms):

- velocity: body-frame increment with rotation, sculling and the second-order rotation term,
  ``Δv_b = Δv + ½ Δθ×Δv + (Δθ_p×Δv + Δv_p×Δθ)/12 + (Δθ×(Δθ×Δv))/6``, taken to the navigation frame by
  ``(I - ½[ζ×]) C_nb(k-1)`` with ``ζ = (ω_ie + ω_en) dt`` (rotation of the NED frame), plus
  gravity and Coriolis ``[g - (2ω_ie + ω_en)×v] dt``;
- position: trapezoidal integration of the velocity (height, then latitude with R_M at the mid
  latitude, then longitude with R_N at the mid latitude);
- attitude: ``q_nb(k) = q(-ζ) ⊗ q_nb(k-1) ⊗ q(φ)``, ``φ = Δθ + (Δθ_p×Δθ)/12`` (two-sample coning).

ω_ie, ω_en, g and the velocity in the Coriolis term are evaluated at the middle of the interval by a
predictor–corrector: a first pass with the values at t_{k-1}, a second pass with the averages of the
values at t_{k-1} and the first-pass values at t_k (this replaces the usual linear extrapolation from
the previous epoch and needs no extra state).  Earth model: :mod:`gnss_ins_ekf.earth`.

State vector (plain float64 array of length ``STATE_SIZE`` = 17), used by the numba kernels:

====== ===========================================================
index  content
====== ===========================================================
0..2   lat [rad], lon [rad], h [m]
3..5   v_ned [m/s]
6..9   q_nb [w, x, y, z]
10..12 Δθ of the previous sample [rad] (FRD)
13..15 Δv of the previous sample [m/s] (FRD)
16     dt of the previous sample [s]; 0 = no previous sample (the first update then assumes the
       increments were constant over two intervals: no coning/sculling correction)
====== ===========================================================

A filter applying feedback corrections edits indices 0..9 in place (renormalise q).

Entry points: :func:`ins_step_nb` (one update, in place), :class:`Strapdown` (thin streaming
wrapper), :func:`run_free_ins` (whole arrays, optionally many runs at once, returns the PVA history).
"""
from typing import NamedTuple

import numpy as np
from numba import njit

from . import attitude as att
from .attitude import qmul_nb, qnormalize_nb, qrotate_nb, rv2q_nb
from .earth import earth_rate_nb, gravity_nb, radii_nb, transport_rate_nb

STATE_SIZE = 17
I_LAT, I_LON, I_H = 0, 1, 2
I_VEL = slice(3, 6)
I_Q = slice(6, 10)
I_DTH_PREV = slice(10, 13)
I_DV_PREV = slice(13, 16)
I_DT_PREV = 16


@njit(cache=True)
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True)
def ins_step_nb(x, dth, dv, dt):
    """Advance the state ``x`` (float64[17], layout in the module docstring) in place by one sample.

    dth, dv: increments (float64[3], FRD) of the interval [t_{k-1}, t_k] [rad, m/s]; dt = t_k - t_{k-1} [s].
    """
    lat, lon, h = x[0], x[1], x[2]
    vn, ve, vd = x[3], x[4], x[5]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    ax, ay, az = dth[0], dth[1], dth[2]
    ux, uy, uz = dv[0], dv[1], dv[2]
    if x[16] > 0.0:
        px, py, pz = x[10], x[11], x[12]
        sx, sy, sz = x[13], x[14], x[15]
    else:
        px, py, pz = ax, ay, az
        sx, sy, sz = ux, uy, uz
    # body-frame velocity increment (frame b(k-1))
    c1x, c1y, c1z = _cross(ax, ay, az, ux, uy, uz)
    s1x, s1y, s1z = _cross(px, py, pz, ux, uy, uz)
    s2x, s2y, s2z = _cross(sx, sy, sz, ax, ay, az)
    c2x, c2y, c2z = _cross(ax, ay, az, c1x, c1y, c1z)
    bx = ux + 0.5 * c1x + (s1x + s2x) / 12.0 + c2x / 6.0
    by = uy + 0.5 * c1y + (s1y + s2y) / 12.0 + c2y / 6.0
    bz = uz + 0.5 * c1z + (s1z + s2z) / 12.0 + c2z / 6.0
    d0n, d0e, d0d = qrotate_nb(qw, qx, qy, qz, bx, by, bz)
    # predictor-corrector for the mid-interval earth quantities
    latm, hm, vnm, vem, vdm = lat, h, vn, ve, vd
    vn1, ve1, vd1, lat1, lon1, h1 = vn, ve, vd, lat, lon, h
    zx, zy, zz = 0.0, 0.0, 0.0
    for _ in range(2):
        rm, rn = radii_nb(latm)
        wiex, wiey, wiez = earth_rate_nb(latm)
        wenx, weny, wenz = transport_rate_nb(latm, hm, vnm, vem, rm, rn)
        g = gravity_nb(latm, hm)
        zx, zy, zz = (wiex + wenx) * dt, (wiey + weny) * dt, (wiez + wenz) * dt
        rx, ry, rz = _cross(zx, zy, zz, d0n, d0e, d0d)
        cx, cy, cz = _cross(2.0 * wiex + wenx, 2.0 * wiey + weny, 2.0 * wiez + wenz, vnm, vem, vdm)
        vn1 = vn + d0n - 0.5 * rx - cx * dt
        ve1 = ve + d0e - 0.5 * ry - cy * dt
        vd1 = vd + d0d - 0.5 * rz + (g - cz) * dt
        h1 = h - 0.5 * (vd + vd1) * dt
        hm = 0.5 * (h + h1)
        lat1 = lat + 0.5 * (vn + vn1) / (rm + hm) * dt
        latm = 0.5 * (lat + lat1)
        rm2, rn2 = radii_nb(latm)
        lon1 = lon + 0.5 * (ve + ve1) / ((rn2 + hm) * np.cos(latm)) * dt
        vnm, vem, vdm = 0.5 * (vn + vn1), 0.5 * (ve + ve1), 0.5 * (vd + vd1)
    # attitude
    cpx, cpy, cpz = _cross(px, py, pz, ax, ay, az)
    bw, bx_, by_, bz_ = rv2q_nb(ax + cpx / 12.0, ay + cpy / 12.0, az + cpz / 12.0)
    nw, nx, ny, nz = rv2q_nb(-zx, -zy, -zz)
    tw, tx, ty, tz = qmul_nb(qw, qx, qy, qz, bw, bx_, by_, bz_)
    tw, tx, ty, tz = qmul_nb(nw, nx, ny, nz, tw, tx, ty, tz)
    tw, tx, ty, tz = qnormalize_nb(tw, tx, ty, tz)
    x[0], x[1], x[2] = lat1, lon1, h1
    x[3], x[4], x[5] = vn1, ve1, vd1
    x[6], x[7], x[8], x[9] = tw, tx, ty, tz
    x[10], x[11], x[12] = ax, ay, az
    x[13], x[14], x[15] = ux, uy, uz
    x[16] = dt


@njit(cache=True)
def run_free_ins_nb(x0, t, dth, dv, out):
    """Free INS over whole arrays: ``out[k] = state[0:10]`` at ``t[k]`` (``out[0] = x0[0:10]``).

    x0: float64[17] state at t[0] (its previous-sample slots are overwritten with ``dth[0], dv[0]``,
    the interval that ends at t[0]); t (N,), dth/dv (N,3); out (N,10).
    """
    x = x0.copy()
    n = t.shape[0]
    if n > 1:
        x[10:13] = dth[0]
        x[13:16] = dv[0]
        x[16] = t[1] - t[0]
    out[0, :] = x[0:10]
    for k in range(1, n):
        ins_step_nb(x, dth[k], dv[k], t[k] - t[k - 1])
        out[k, :] = x[0:10]


@njit(cache=True)
def _run_many_nb(x0, t, dth, dv, out):
    for m in range(dth.shape[0]):
        run_free_ins_nb(x0, t, dth[m], dv[m], out[m])


class NavState(NamedTuple):
    """Position, velocity, attitude (PVA) — scalars/arrays; frames as in docs/conventions.md."""
    lat: float     #: [rad]
    lon: float     #: [rad]
    h: float       #: [m]
    v_ned: np.ndarray  #: (3,) [m/s]
    q_nb: np.ndarray   #: (4,) [w, x, y, z]


class NavHistory(NamedTuple):
    """PVA history of :func:`run_free_ins`; leading axes (N,) or (M, N)."""
    t: np.ndarray      #: (N,) [s]
    lat: np.ndarray    #: [rad]
    lon: np.ndarray    #: [rad]
    h: np.ndarray      #: [m]
    v_ned: np.ndarray  #: (..., 3) [m/s]
    q_nb: np.ndarray   #: (..., 4)

    @property
    def rpy(self):
        """Euler ZYX roll, pitch, yaw [rad], (..., 3)."""
        return att.quat_to_euler(self.q_nb)


def make_state(lat, lon, h, v_ned, q_nb, dtheta_prev=None, dvel_prev=None, dt_prev=0.0):
    """Build the float64[17] state vector from PVA (and optionally the previous sample's increments)."""
    x = np.zeros(STATE_SIZE)
    x[0], x[1], x[2] = lat, lon, h
    x[I_VEL] = np.asarray(v_ned, dtype=np.float64).reshape(3)
    x[I_Q] = att.quat_normalize(np.asarray(q_nb, dtype=np.float64).reshape(4))
    if dtheta_prev is not None:
        x[I_DTH_PREV] = dtheta_prev
        x[I_DV_PREV] = dvel_prev
        x[I_DT_PREV] = dt_prev
    return x


def _init_state(init):
    if isinstance(init, np.ndarray) and init.shape == (STATE_SIZE,):
        return init.astype(np.float64)
    if isinstance(init, dict):
        return make_state(init['lat'], init['lon'], init['h'], init['v_ned'], init['q_nb'])
    lat, lon, h, v, q = init
    return make_state(lat, lon, h, v, q)


class Strapdown:
    """Streaming mechanization: ``Strapdown(lat, lon, h, v_ned, q_nb).update(dtheta, dvel, dt)``.

    Thin wrapper around :func:`ins_step_nb`; ``x`` is the float64[17] state (may be edited in place,
    e.g. for feedback corrections).
    """

    def __init__(self, lat, lon, h, v_ned, q_nb, dtheta_prev=None, dvel_prev=None, dt_prev=0.0):
        self.x = make_state(lat, lon, h, v_ned, q_nb, dtheta_prev, dvel_prev, dt_prev)

    def update(self, dtheta, dvel, dt):
        """Propagate over one sample interval: increments (3,) FRD [rad, m/s], dt [s] (> 0)."""
        if not dt > 0.0:
            raise ValueError(f'Strapdown.update: sample interval must be > 0 s, got {dt!r}')
        ins_step_nb(self.x, np.asarray(dtheta, dtype=np.float64), np.asarray(dvel, dtype=np.float64),
                    float(dt))

    lat = property(lambda self: self.x[0], doc='latitude [rad]')
    lon = property(lambda self: self.x[1], doc='longitude [rad]')
    h = property(lambda self: self.x[2], doc='ellipsoidal height [m]')
    v_ned = property(lambda self: self.x[I_VEL].copy(), doc='NED velocity [m/s]')
    q_nb = property(lambda self: self.x[I_Q].copy(), doc='attitude quaternion [w,x,y,z]')
    rpy = property(lambda self: att.quat_to_euler(self.x[I_Q]), doc='Euler ZYX [rad]')

    def state(self):
        """Current PVA as a :class:`NavState` (copies)."""
        return NavState(self.x[0], self.x[1], self.x[2], self.v_ned, self.q_nb)


def run_free_ins(t, dtheta, dvel, init):
    """Free inertial navigation over whole arrays (numba loop); returns the full PVA history.

    t: (N,) sample stamps [s] (end of each interval, increasing).
    dtheta, dvel: (N, 3) FRD increments [rad, m/s]; row k is the interval [t[k-1], t[k]].  Row 0 (the
    interval ending at t[0]) is not integrated: it only serves as the "previous sample" of the
    two-sample corrections.  For a Monte Carlo batch pass (M, N, 3): M runs share t and init.
    init: the state at t[0] — a :class:`NavState`, a tuple ``(lat, lon, h, v_ned, q_nb)``, a dict
    with those keys, or a float64[17] state vector.
    Returns :class:`NavHistory` with arrays of shape (N,...) or (M, N, ...); row 0 = init.
    """
    t = np.ascontiguousarray(t, dtype=np.float64)
    dth = np.ascontiguousarray(dtheta, dtype=np.float64)
    dv = np.ascontiguousarray(dvel, dtype=np.float64)
    if dth.shape != dv.shape or dth.shape[-1] != 3 or dth.shape[-2] != t.shape[0] or dth.ndim not in (2, 3):
        raise ValueError(f'run_free_ins: dtheta {dth.shape} / dvel {dv.shape} must be (N,3) or (M,N,3) '
                         f'with N = len(t) = {t.shape[0]}')
    if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
        k = int(np.argmax(~(np.diff(t) > 0))) + 1
        raise ValueError(f'run_free_ins: stamps must increase; t[{k}] = {float(t[k])!r} <= t[{k - 1}] = {float(t[k - 1])!r}')
    bad = ~(np.isfinite(dth).all(-1) & np.isfinite(dv).all(-1))
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(f'run_free_ins: non-finite increment at row {tuple(int(i) for i in idx)} '
                         f'(stamp {float(t[idx[-1]])!r} s)')
    x0 = _init_state(init)
    if not np.all(np.isfinite(x0)):
        raise ValueError(f'run_free_ins: non-finite initial state {x0[:10]!r}')
    if dth.ndim == 2:
        out = np.empty((t.shape[0], 10))
        run_free_ins_nb(x0, t, dth, dv, out)
    else:
        out = np.empty((dth.shape[0], t.shape[0], 10))
        _run_many_nb(x0, t, dth, dv, out)
    return NavHistory(t, out[..., 0], out[..., 1], out[..., 2], out[..., 3:6], out[..., 6:10])
