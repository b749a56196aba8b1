"""Inverse mechanization: IMU increments from a smooth trajectory.

For each sample interval [t_{k-1}, t_k] the increments are the integrals of the true body angular rate
``w_ib_b`` and specific force ``f_b`` (FRD), computed from the trajectory's exact kinematics:

- ``w_ib_b = w_nb_b + C_bn (w_ie_n + w_en_n)``
- ``f_b = C_bn (a_ned - g_n + (2 w_ie_n + w_en_n) x v_ned)``   (so that the NED velocity equation
  ``dv/dt = C_nb f - (2 w_ie + w_en) x v + g`` holds exactly)

by Gauss–Legendre quadrature (``n_gauss`` nodes) per interval, each interval split at the
trajectory's ``breakpoints()`` (non-smooth joins).  Earth model: :mod:`gnss_ins_ekf.earth`.

Sample conventions (docs/conventions.md): arrays ``t`` (N,) = end of each interval, ``dtheta`` (N,3)
[rad], ``dvel`` (N,3) [m/s], FRD.
"""
import numpy as np

from . import attitude as att
from . import earth

_CHUNK = 40000   # sub-intervals per vectorised batch


def body_rates(state):
    """True ``(w_ib_b, f_b)`` (N,3) [rad/s, m/s^2], FRD, from a :class:`~gnss_ins_ekf.trajectory.TrajState`."""
    wie = earth.earth_rate_ned(state.lat)
    wen = earth.transport_rate_ned(state.lat, state.h, state.v_ned)
    c_bn = np.swapaxes(att.quat_to_dcm(state.q_nb), -1, -2)
    g = earth.gravity_ned(state.lat, state.h)
    w = state.w_nb_b + np.einsum('nij,nj->ni', c_bn, wie + wen)
    f = np.einsum('nij,nj->ni', c_bn, state.a_ned - g + np.cross(2.0 * wie + wen, state.v_ned))
    return w, f


def sample_grid(t_start, t_end, rate=200.0):
    """Uniform grid ``t_start + k/rate`` for k = 0.. while <= t_end (+1e-9 s) [s]."""
    n = int(np.floor((t_end - t_start) * rate + 1e-6))
    return t_start + np.arange(n + 1) / rate


def increments(traj, t, n_gauss=4):
    """Increments over the intervals of the grid ``t`` (N+1,) [s]: returns ``(dtheta, dvel)``, each
    (N,3) FRD [rad, m/s], row k for [t[k], t[k+1]] (so its stamp is ``t[k+1]``).

    ``traj`` is any :class:`~gnss_ins_ekf.trajectory.Trajectory`; ``n_gauss`` Gauss–Legendre nodes
    per (sub-)interval (4: exact for polynomials of degree 7; the error on the synthetic drive at
    200 Hz is at the rounding level, see tests).
    """
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2:
        raise ValueError(f'increments: need a 1-D grid of at least 2 times, got shape {t.shape}')
    if not np.all(np.diff(t) > 0):
        k = int(np.argmax(~(np.diff(t) > 0))) + 1
        raise ValueError(f'increments: grid times must increase; t[{k}] = {float(t[k])!r} <= t[{k - 1}] = {float(t[k - 1])!r}')
    bp = np.asarray(traj.breakpoints(), dtype=np.float64)
    bp = bp[(bp > t[0]) & (bp < t[-1])]
    if bp.size:
        j = np.searchsorted(t, bp)
        gap = np.minimum(np.abs(bp - t[np.clip(j - 1, 0, t.size - 1)]), np.abs(t[np.clip(j, 0, t.size - 1)] - bp))
        bp = bp[gap > 1e-9]
        edges = np.union1d(t, bp)
    else:
        edges = t
    owner = np.searchsorted(t, edges[:-1], side='right') - 1
    x, wgl = np.polynomial.legendre.leggauss(n_gauss)
    n = t.shape[0] - 1
    out = np.zeros((6, n))
    for i in range(0, edges.shape[0] - 1, _CHUNK):
        a = edges[i:i + _CHUNK + 1][:-1]
        b = edges[i + 1:i + _CHUNK + 1]
        half = 0.5 * (b - a)
        tn = (half[:, None] * (x + 1.0) + a[:, None]).ravel()
        w, f = body_rates(traj.state(tn))
        wt = (half[:, None] * wgl).ravel()
        own = np.repeat(owner[i:i + a.shape[0]], n_gauss)
        for c in range(3):
            out[c] += np.bincount(own, weights=w[:, c] * wt, minlength=n)
            out[3 + c] += np.bincount(own, weights=f[:, c] * wt, minlength=n)
    return out[:3].T.copy(), out[3:].T.copy()


def synthesize_imu(traj, rate=200.0, t_start=None, t_end=None, n_gauss=4):
    """Clean IMU of a trajectory at ``rate`` [Hz]: returns ``(t, dtheta, dvel)`` with ``t`` (N,) the
    interval ends ``t_start + k/rate`` (k = 1..N) and the FRD increments (N,3).

    Defaults: the whole trajectory.  The state at ``t_start`` (``traj.nav_state(t_start)``) is the
    initial state of the first interval; for :func:`~gnss_ins_ekf.strapdown.run_free_ins`, use
    ``traj.nav_state(t[0])`` as ``init`` (the first row only serves as the previous sample).
    """
    t0 = traj.t_start if t_start is None else float(t_start)
    t1 = traj.t_end if t_end is None else float(t_end)
    if not (np.isfinite(t0) and np.isfinite(t1)) or t1 <= t0:
        raise ValueError(f'synthesize_imu: need a finite time span, got [{t0!r}, {t1!r}]')
    grid = sample_grid(t0, t1, rate)
    dth, dv = increments(traj, grid, n_gauss)
    return grid[1:], dth, dv


def static_increments(lat, lon, h, rpy, t):
    """Closed-form increments of a vehicle at rest at (lat, lon [rad], h [m]) with attitude ``rpy``
    (Euler ZYX [rad]) over the intervals of the grid ``t`` (N+1,): ``dtheta = C_bn w_ie_n dt``,
    ``dvel = -C_bn g_n dt``; returns (N,3), (N,3) FRD.  ``lon`` does not enter (kept for symmetry)."""
    dt = np.diff(np.asarray(t, dtype=np.float64))[:, None]
    c_bn = att.euler_to_dcm(rpy).T
    return (c_bn @ earth.earth_rate_ned(lat)) * dt, (-c_bn @ earth.gravity_ned(lat, h)) * dt
