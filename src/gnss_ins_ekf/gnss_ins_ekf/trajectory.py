"""Smooth trajectory models for the inverse mechanization (IMU synthesis) and for reference solutions.

A trajectory gives, vectorised over the time ``t`` [s]: geodetic position (lat, lon [rad], h [m]),
NED velocity [m/s], NED acceleration ``dv_ned/dt`` [m/s^2], attitude (Euler ZYX roll, pitch, yaw
[rad] and ``q_nb`` [w,x,y,z], NED <- FRD) and the body angular rate ``w_nb_b`` [rad/s] (FRD) —
**all exact derivatives of each other**:

- ``d(lat)/dt = v_N/(R_M+h)``, ``d(lon)/dt = v_E/((R_N+h) cos lat)``, ``dh/dt = -v_D``;
- ``a_ned = d(v_ned)/dt`` (component-wise derivative of the NED components);
- ``d(C_nb)/dt = C_nb [w_nb_b x]``.

:class:`Trajectory` is the protocol (``t_start``, ``t_end``, ``state(t)``, ``breakpoints()``);
``breakpoints()`` lists the times where the rate or specific force is not infinitely smooth, so that
a quadrature can split its intervals there.

Implementations:

- :class:`StaticTrajectory` — fixed position and attitude.
- :class:`SyntheticDrive` — a deterministic (seeded) land-vehicle drive: stops, accelerations,
  straights, turns, U-turns, speeds to ~20 m/s, small pitch/roll from road grade/banking and
  suspension.
- :class:`SplineTrajectory` — from position fixes with their sigmas (e.g. 1 Hz RTK): weighted
  quintic smoothing spline, attitude from the velocity direction (land-vehicle assumptions).
- :class:`TabulatedPVA` — interpolates tabulated position, velocity, attitude (e.g. KF-GINS
  ``truth.nav`` after parsing elsewhere).

Positions are represented internally through a fixed *linear* map of local metric coordinates
(N, E, D) [m] about an origin (lat0, lon0, h0): ``lat = lat0 + N/(R_M0+h0)``,
``lon = lon0 + E/((R_N0+h0) cos lat0)``, ``h = h0 - D``.  The map is exact by definition (it only
parametrises the geodetic coordinates), and the true NED velocity follows from the chain rule with
the radii at the current position.
"""
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
from scipy import interpolate

from . import attitude as att
from . import earth
from .strapdown import NavState


class TrajState(NamedTuple):
    """Trajectory quantities at times ``t`` (N,); vectors (N, 3), quaternions (N, 4)."""
    t: np.ndarray
    lat: np.ndarray     #: [rad]
    lon: np.ndarray     #: [rad]
    h: np.ndarray       #: [m]
    v_ned: np.ndarray   #: [m/s]
    a_ned: np.ndarray   #: d(v_ned)/dt [m/s^2]
    rpy: np.ndarray     #: Euler ZYX roll, pitch, yaw [rad]
    q_nb: np.ndarray    #: [w, x, y, z]
    w_nb_b: np.ndarray  #: body rate w.r.t. NED, FRD [rad/s]


@runtime_checkable
class Trajectory(Protocol):
    """What the inverse mechanization consumes.  ``state`` is vectorised over ``t``."""
    t_start: float
    t_end: float

    def state(self, t) -> TrajState: ...

    def breakpoints(self) -> np.ndarray: ...


# --- shared kinematics helpers -------------------------------------------------------------------
def euler_kinematics(rpy, rpy_dot):
    """``(q_nb, w_nb_b)`` from Euler ZYX angles (N,3) and their time derivatives (N,3) [rad, rad/s].

    ``w_nb_b = [r' - y' sin p, p' cos r + y' sin r cos p, -p' sin r + y' cos r cos p]``.
    """
    r, p = rpy[..., 0], rpy[..., 1]
    dr, dp, dy = rpy_dot[..., 0], rpy_dot[..., 1], rpy_dot[..., 2]
    sr, cr, sp, cp = np.sin(r), np.cos(r), np.sin(p), np.cos(p)
    w = np.stack([dr - dy * sp, dp * cr + dy * sr * cp, -dp * sr + dy * cr * cp], -1)
    return att.euler_to_quat(rpy), w


class LocalMap:
    """The fixed linear map between local metric coordinates (N, E, D) [m] and geodetic coordinates.

    ``lat = lat0 + N/(R_M0+h0)``, ``lon = lon0 + E/((R_N0+h0) cos lat0)``, ``h = h0 - D``.
    """

    def __init__(self, lat0, lon0, h0):
        self.lat0, self.lon0, self.h0 = float(lat0), float(lon0), float(h0)
        rm, rn = earth.radii(self.lat0)
        self.kn = float(rm) + self.h0
        self.ke = (float(rn) + self.h0) * np.cos(self.lat0)

    def to_geodetic(self, n, e, d):
        """(N, E, D) [m] -> (lat, lon, h)."""
        return self.lat0 + n / self.kn, self.lon0 + e / self.ke, self.h0 - d

    def from_geodetic(self, lat, lon, h):
        """(lat, lon, h) -> (N, E, D) [m] (exact inverse of :meth:`to_geodetic`)."""
        return (np.asarray(lat) - self.lat0) * self.kn, (np.asarray(lon) - self.lon0) * self.ke, \
            self.h0 - np.asarray(h)

    def kinematics(self, ned, ned_d, ned_dd):
        """Geodetic position, NED velocity and acceleration from local coordinates and their first
        and second time derivatives (each (N, 3)).  Returns ``lat, lon, h, v_ned, a_ned, scale`` where
        ``scale = (s_N, s_E, ds_N/dt, ds_E/dt)`` are the map's metric scale factors (v_N = s_N dN/dt,
        v_E = s_E dE/dt) and their rates."""
        lat, lon, h = self.to_geodetic(ned[:, 0], ned[:, 1], ned[:, 2])
        latd, hd = ned_d[:, 0] / self.kn, -ned_d[:, 2]
        rm, rn = earth.radii(lat)
        drm, drn = earth.radii_dlat(lat)
        cl, sl = np.cos(lat), np.sin(lat)
        sn = (rm + h) / self.kn
        se = (rn + h) * cl / self.ke
        sn_d = (drm * latd + hd) / self.kn
        se_d = ((drn * latd + hd) * cl - (rn + h) * sl * latd) / self.ke
        v = np.stack([sn * ned_d[:, 0], se * ned_d[:, 1], ned_d[:, 2]], -1)
        a = np.stack([sn_d * ned_d[:, 0] + sn * ned_dd[:, 0], se_d * ned_d[:, 1] + se * ned_dd[:, 1],
                      ned_dd[:, 2]], -1)
        return lat, lon, h, v, a, (sn, se, sn_d, se_d)


def _check_finite(name, **arrays):
    for key, a in arrays.items():
        bad = ~np.isfinite(np.asarray(a, dtype=np.float64))
        if bad.any():
            k = int(np.argwhere(bad)[0][0])
            raise ValueError(f'{name}: non-finite {key} at row {k}')


class _Base:
    """Common conveniences on top of ``state(t)``."""
    t_start = -np.inf
    t_end = np.inf

    def breakpoints(self):
        """Times [s] of non-smooth joins (where a quadrature should split); empty if none."""
        return np.empty(0)

    def _check_t(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if t.size and (np.min(t) < self.t_start - 1e-9 or np.max(t) > self.t_end + 1e-9):
            bad = t[(t < self.t_start - 1e-9) | (t > self.t_end + 1e-9)][0]
            raise ValueError(f'{type(self).__name__}: time {float(bad)!r} s outside the trajectory '
                             f'[{self.t_start!r}, {self.t_end!r}] s')
        if not np.all(np.isfinite(t)):
            raise ValueError(f'{type(self).__name__}: non-finite time in query')
        return t

    def position(self, t):
        """``(lat, lon, h)`` at ``t``."""
        s = self.state(t)
        return s.lat, s.lon, s.h

    def nav_state(self, t):
        """:class:`~gnss_ins_ekf.strapdown.NavState` (PVA) at the scalar time ``t`` (e.g. to initialise an INS)."""
        s = self.state(np.array([float(t)]))
        return NavState(float(s.lat[0]), float(s.lon[0]), float(s.h[0]), s.v_ned[0], s.q_nb[0])


# --- static --------------------------------------------------------------------------------------
class StaticTrajectory(_Base):
    """Fixed position (lat, lon [rad], h [m]) and attitude (Euler ZYX ``rpy`` [rad]) for all times."""

    def __init__(self, lat, lon, h, rpy=(0.0, 0.0, 0.0), t_start=-np.inf, t_end=np.inf):
        self.lat, self.lon, self.h = float(lat), float(lon), float(h)
        self.rpy = np.asarray(rpy, dtype=np.float64).reshape(3)
        self.t_start, self.t_end = float(t_start), float(t_end)

    def state(self, t):
        t = self._check_t(t)
        n = t.shape[0]
        z = np.zeros((n, 3))
        rpy = np.tile(self.rpy, (n, 1))
        return TrajState(t, np.full(n, self.lat), np.full(n, self.lon), np.full(n, self.h), z, z.copy(),
                         rpy, att.euler_to_quat(rpy), z.copy())


# --- smooth steps (degree-9 "smootherstep", C^4 at both ends) ------------------------------------
def _S(x):
    """S(x) = 126x^5 - 420x^6 + 540x^7 - 315x^8 + 70x^9 (0 -> 1 on [0, 1])."""
    return x ** 5 * (126.0 + x * (-420.0 + x * (540.0 + x * (-315.0 + 70.0 * x))))


def _S1(x):
    return 630.0 * (x * (1.0 - x)) ** 4


def _S2(x):
    return 2520.0 * (x * (1.0 - x)) ** 3 * (1.0 - 2.0 * x)


def _SI(x):
    """Integral of S from 0 to x; _SI(1) = 1/2."""
    return x ** 6 * (21.0 + x * (-60.0 + x * (67.5 + x * (-35.0 + 7.0 * x))))


S_PEAK = float(_S1(0.5))  # peak slope of the step (2.4609)


class _StepProfile:
    """Piecewise function: ``base`` then non-overlapping smooth steps to the levels ``after_j``:
    ``before_j + (after_j - before_j) S((t - t_j)/T_j)`` during step j, exactly ``after_j`` after it.

    Gives value, first and second derivative, and (for speeds) the integral from ``t0``.
    """

    def __init__(self, t0, base, starts, durations, levels):
        self.t0, self.base = float(t0), float(base)
        self.ts = np.asarray(starts, dtype=np.float64)
        self.T = np.asarray(durations, dtype=np.float64)
        self.after = np.asarray(levels, dtype=np.float64)
        self.before = np.concatenate([[self.base], self.after[:-1]])
        self.d = self.after - self.before
        self.te = self.ts + self.T
        # integral at the start and at the end of each step
        n = self.ts.size
        self.i_start, self.i_end = np.empty(n), np.empty(n)
        acc, tprev, val = 0.0, self.t0, self.base
        for j in range(n):
            acc += val * (self.ts[j] - tprev)
            self.i_start[j] = acc
            acc += self.before[j] * self.T[j] + self.d[j] * self.T[j] * 0.5
            self.i_end[j] = acc
            tprev, val = self.te[j], self.after[j]

    def breakpoints(self):
        return np.concatenate([self.ts, self.te])

    def value(self, t):
        """Value only (fast path for the position quadrature)."""
        j = np.searchsorted(self.ts, t, side='right') - 1
        out = np.full(t.shape, self.base)
        m = j >= 0
        jj = j[m]
        tau = t[m] - self.ts[jj]
        x = np.minimum(tau / self.T[jj], 1.0)
        out[m] = np.where(x < 1.0, self.before[jj] + self.d[jj] * _S(x), self.after[jj])
        return out

    def eval(self, t, integral=False):
        j = np.searchsorted(self.ts, t, side='right') - 1
        out_v = np.full(t.shape, self.base)
        out_d1 = np.zeros(t.shape)
        out_d2 = np.zeros(t.shape)
        out_i = (t - self.t0) * self.base
        m = j >= 0
        if np.any(m):
            jj = j[m]
            T = self.T[jj]
            tau = t[m] - self.ts[jj]
            inside = tau < T
            x = np.where(inside, tau / T, 1.0)
            d = self.d[jj]
            out_v[m] = np.where(inside, self.before[jj] + d * _S(x), self.after[jj])
            out_d1[m] = np.where(inside, d * _S1(x) / T, 0.0)
            out_d2[m] = np.where(inside, d * _S2(x) / (T * T), 0.0)
            if integral:
                out_i[m] = np.where(inside, self.i_start[jj] + self.before[jj] * tau + d * T * _SI(x),
                                    self.i_end[jj] + self.after[jj] * (tau - T))
        return out_v, out_d1, out_d2, out_i


# Gauss-Legendre nodes for the position quadrature
_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)


class SyntheticDrive(_Base):
    """Deterministic synthetic land-vehicle drive from a seed and a duration [s].

    Design variables (all smooth functions of time, C^4 at the joins listed by ``breakpoints()``):
    horizontal speed ``s(t)`` and course ``chi(t)`` built from degree-9 smooth steps; road grade and
    banking as sums of sinusoids of the travelled distance (so nothing moves while stopped).
    The manoeuvre schedule (random from ``seed``, dealt from a shuffled deck so that every 1–2 min
    contain each kind) strings together rests (3–15 s, exact zero velocity
    and constant attitude), accelerations/decelerations (peak 1–2.5 m/s^2), cruising, turns
    (±30–110°, peak lateral acceleration 1.5–3.5 m/s^2) and U-turns (180° at 4–6 m/s), with speeds up
    to ``max_speed``.  The drive starts at rest.

    Kinematics: local coordinates ``dN/dt = s cos chi``, ``dE/dt = s sin chi``, ``dD/dt = -s grade``
    (N, E by Gauss–Legendre quadrature to machine precision, D in closed form), mapped to geodetic by
    :class:`LocalMap`; the NED velocity/acceleration follow exactly.  Attitude: yaw = direction of the
    NED velocity, written so that it is defined at rest, ``atan2(s_E sin chi, s_N cos chi)``;
    pitch = ``atan(grade) + k_pitch ds/dt`` (suspension squat/dive); roll = ``bank - k_roll s dchi/dt``
    (body rolls out of the turn).
    """

    def __init__(self, seed, duration, lat0=np.radians(30.4447858), lon0=np.radians(114.4718661),
                 h0=21.0, t0=0.0, max_speed=20.0, yaw0=None, k_pitch=0.003, k_roll=0.005):
        if not duration > 0:
            raise ValueError(f'SyntheticDrive: duration must be > 0 s, got {duration!r}')
        self.seed, self.duration = int(seed), float(duration)
        self.t_start, self.t_end = float(t0), float(t0) + float(duration)
        self.map = LocalMap(lat0, lon0, h0)
        self.k_pitch, self.k_roll = float(k_pitch), float(k_roll)
        rng = np.random.default_rng(self.seed)
        chi0 = rng.uniform(-np.pi, np.pi)
        chi0 = chi0 if yaw0 is None else float(yaw0)
        # road grade (dimensionless) and banking [rad] as functions of the distance travelled [m];
        # drawn before the schedule so that a longer drive of the same seed extends a shorter one
        self.grade_a = rng.uniform(0.004, 0.015, 3)
        self.grade_k = 2 * np.pi / rng.uniform(250.0, 2000.0, 3)
        self.grade_p = rng.uniform(0, 2 * np.pi, 3)
        self.bank_a = rng.uniform(0.002, 0.008, 2)
        self.bank_k = 2 * np.pi / rng.uniform(80.0, 500.0, 2)
        self.bank_p = rng.uniform(0, 2 * np.pi, 2)
        self._schedule(rng, max_speed, chi0)
        self.speed = _StepProfile(t0, 0.0, *self._sp)
        self.course = _StepProfile(t0, chi0, *self._cs)
        self._bp = np.unique(np.concatenate([self.speed.breakpoints(), self.course.breakpoints()]))
        self._bp = self._bp[(self._bp > self.t_start) & (self._bp < self.t_end)]
        self._build_knots()

    # schedule ---------------------------------------------------------------------------------
    def _schedule(self, rng, vmax, chi0):
        t = self.t_start + rng.uniform(3.0, 8.0)   # initial rest
        s, chi = 0.0, chi0
        sp, cs = [[], [], []], [[], [], []]
        end = self.t_end

        def speed_to(target):
            nonlocal t, s
            dv = target - s
            if dv == 0:
                return
            T = S_PEAK * abs(dv) / rng.uniform(1.0, 2.5)
            sp[0].append(t), sp[1].append(T), sp[2].append(target)
            t += T
            s = target

        def turn(dchi):
            nonlocal t, chi
            T = max(S_PEAK * abs(dchi) * s / rng.uniform(1.5, 3.5), S_PEAK * abs(dchi) / 0.6)
            chi += dchi
            cs[0].append(t), cs[1].append(T), cs[2].append(chi)
            t += T

        # manoeuvres are dealt from a shuffled deck, so every ~9 manoeuvres (1-2 min) contain
        # each kind: a 10-min drive has many turns, U-turns, stops and speed changes
        deck = []
        while t < end:
            if s == 0.0:
                speed_to(rng.uniform(5.0, vmax))
            else:
                if not deck:
                    deck = ['cruise', 'cruise', 'speed', 'speed', 'turn', 'turn', 'turn', 'uturn', 'stop']
                    rng.shuffle(deck)
                kind = deck.pop()
                if kind == 'cruise':
                    t += rng.uniform(2.0, 15.0)
                elif kind == 'speed':
                    speed_to(rng.uniform(3.0, vmax))
                elif kind == 'turn':
                    if s > 12.0:
                        speed_to(rng.uniform(6.0, 12.0))
                    turn(rng.choice([-1.0, 1.0]) * np.radians(rng.uniform(30.0, 110.0)))
                elif kind == 'uturn':
                    speed_to(rng.uniform(4.0, 6.0))
                    turn(rng.choice([-1.0, 1.0]) * np.pi)
                else:
                    speed_to(0.0)
                    t += rng.uniform(3.0, 15.0)
            t += rng.uniform(0.5, 4.0)
        self._sp, self._cs = sp, cs

    # position quadrature -----------------------------------------------------------------------
    def _horizontal_rate(self, t):
        s = self.speed.value(t)
        c = self.course.value(t)
        return s * np.cos(c), s * np.sin(c)

    def _build_knots(self):
        grid = np.arange(self.t_start, self.t_end, 0.05)
        k = np.unique(np.concatenate([grid, self._bp, [self.t_end]]))
        a, b = k[:-1], k[1:]
        tn = 0.5 * (b - a)[:, None] * (_GL_X + 1.0) + a[:, None]
        vn, ve = self._horizontal_rate(tn.ravel())
        w = 0.5 * (b - a)[:, None] * _GL_W
        self._kt = k
        self._kn = np.concatenate([[0.0], np.cumsum(np.sum(vn.reshape(tn.shape) * w, 1))])
        self._ke = np.concatenate([[0.0], np.cumsum(np.sum(ve.reshape(tn.shape) * w, 1))])

    def _ne(self, t):
        j = np.clip(np.searchsorted(self._kt, t, side='right') - 1, 0, self._kt.size - 2)
        a = self._kt[j]
        half = 0.5 * (t - a)
        tn = half[:, None] * (_GL_X + 1.0) + a[:, None]
        vn, ve = self._horizontal_rate(tn.ravel())
        wn = half[:, None] * _GL_W
        return (self._kn[j] + np.sum(vn.reshape(tn.shape) * wn, 1),
                self._ke[j] + np.sum(ve.reshape(tn.shape) * wn, 1))

    def _road(self, dist):
        ph = self.grade_k[:, None] * dist + self.grade_p[:, None]
        grade = np.sum(self.grade_a[:, None] * np.sin(ph), 0)
        grade_d = np.sum((self.grade_a * self.grade_k)[:, None] * np.cos(ph), 0)
        height = np.sum((self.grade_a / self.grade_k)[:, None] * (np.cos(self.grade_p)[:, None] - np.cos(ph)), 0)
        pb = self.bank_k[:, None] * dist + self.bank_p[:, None]
        bank = np.sum(self.bank_a[:, None] * np.sin(pb), 0)
        bank_d = np.sum((self.bank_a * self.bank_k)[:, None] * np.cos(pb), 0)
        return grade, grade_d, height, bank, bank_d

    def breakpoints(self):
        return self._bp.copy()

    def design(self, t):
        """Design variables at ``t``: dict of speed, course and their derivatives, distance, grade, bank."""
        t = self._check_t(t)
        s, sd, sdd, dist = self.speed.eval(t, integral=True)
        c, cd, cdd, _ = self.course.eval(t)
        grade, grade_d, height, bank, bank_d = self._road(dist)
        return dict(t=t, speed=s, speed_d=sd, speed_dd=sdd, course=c, course_d=cd, course_dd=cdd,
                    distance=dist, grade=grade, grade_d=grade_d, height=height, bank=bank, bank_d=bank_d)

    def state(self, t, _chunk=200000):
        t = self._check_t(t)
        if t.shape[0] > _chunk:
            parts = [self.state(t[i:i + _chunk]) for i in range(0, t.shape[0], _chunk)]
            return TrajState(*[np.concatenate(f) for f in zip(*parts)])
        g = self.design(t)
        s, sd, sdd = g['speed'], g['speed_d'], g['speed_dd']
        c, cd, cdd = g['course'], g['course_d'], g['course_dd']
        cc, sc = np.cos(c), np.sin(c)
        n, e = self._ne(t)
        ned = np.stack([n, e, -g['height']], -1)
        ned_d = np.stack([s * cc, s * sc, -s * g['grade']], -1)
        ned_dd = np.stack([sd * cc - s * cd * sc, sd * sc + s * cd * cc,
                           -(sd * g['grade'] + s * s * g['grade_d'])], -1)
        lat, lon, h, v, a, (sn, se, sn_d, se_d) = self.map.kinematics(ned, ned_d, ned_dd)
        # yaw = velocity direction, defined at rest
        x, y = sn * cc, se * sc
        xd, yd = sn_d * cc - sn * sc * cd, se_d * sc + se * cc * cd
        yaw = np.arctan2(y, x)
        yaw_d = (x * yd - y * xd) / (x * x + y * y)
        gr = g['grade']
        pitch = np.arctan(gr) + self.k_pitch * sd
        pitch_d = g['grade_d'] * s / (1.0 + gr * gr) + self.k_pitch * sdd
        roll = g['bank'] - self.k_roll * s * cd
        roll_d = g['bank_d'] * s - self.k_roll * (sd * cd + s * cdd)
        rpy = np.stack([roll, pitch, yaw], -1)
        q, w = euler_kinematics(rpy, np.stack([roll_d, pitch_d, yaw_d], -1))
        return TrajState(t, lat, lon, h, v, a, rpy, q, w)

    def summary(self):
        """Counts and extremes of the manoeuvres (for reports and tests)."""
        dchi = self.course.d
        sp = self.speed
        u = np.abs(np.abs(dchi) - np.pi) <= 1e-9
        return dict(turns=int(np.sum(~u)), u_turns=int(np.sum(u)),
                    stops=int(np.sum((sp.after == 0.0) & (sp.d < 0))), speed_changes=int(sp.d.size),
                    max_speed=float(np.max(sp.after)) if sp.d.size else 0.0)


# --- spline through position fixes ---------------------------------------------------------------
class SplineTrajectory(_Base):
    """Trajectory from position fixes (e.g. 1 Hz RTK) with their standard deviations.

    Position: a weighted quintic smoothing spline (FITPACK, weights 1/sigma, smoothing factor =
    number of fixes, i.e. residuals consistent with the sigmas) per local coordinate N, E, D of
    :class:`LocalMap` about the first fix; velocity and acceleration are its exact derivatives.

    Attitude (land vehicle: no sideslip, no bank unless asked):

    - yaw = direction of the horizontal velocity, pitch = climb angle ``atan(-v_D / |v_h|)``,
      sampled at the fixes and midway between them.  Samples where the speed is below ``v_min``
      (default 0.5 m/s: stopped or creeping, direction dominated by noise) are replaced by the
      mean of the moving samples just before and just after the stop (at the record ends: the
      nearest), so the attitude is held through every stop.  Both angle series are then fitted by a
      cubic smoothing spline (``scipy.interpolate.make_smoothing_spline``, penalty ``att_smooth``,
      weights ``min(speed, v_ref)^2 / v_ref^2`` when moving, ``stop_weight`` when stopped), which
      blends into and out of the held value during the slow phases: no attitude jump at
      standstill.  The angular rates are the splines' exact derivatives.
    - roll = 0 (``roll='zero'``, default: the road banking is not observable from positions), or the
      coordinated-turn angle ``atan(dyaw/dt * v_fwd / g0)`` (``roll='coordinated'``; ``v_fwd`` the
      velocity along the heading, ``g0`` the normal gravity at the first fix).

    t (N,) [s], lat/lon (N,) [rad], h (N,) [m], sigma: scalar, (N,) or (N,3) north/east/down [m].
    """

    def __init__(self, t, lat, lon, h, sigma, v_min=0.5, v_ref=3.0, roll='zero', att_smooth=1e-3,
                 stop_weight=1.0):
        t = np.asarray(t, dtype=np.float64)
        lat, lon, h = (np.asarray(x, dtype=np.float64) for x in (lat, lon, h))
        n = t.shape[0]
        _check_finite('SplineTrajectory', t=t, lat=lat, lon=lon, h=h, sigma=sigma)
        if n < 8:
            raise ValueError(f'SplineTrajectory: need at least 8 fixes, got {n}')
        if not np.all(np.diff(t) > 0):
            k = int(np.argmax(~(np.diff(t) > 0))) + 1
            raise ValueError(f'SplineTrajectory: fix times must increase; t[{k}] = {float(t[k])!r} <= {float(t[k - 1])!r}')
        sig = np.asarray(sigma, dtype=np.float64)
        if sig.ndim == 0:
            sig = np.full((n, 3), float(sig))
        elif sig.shape == (n,):
            sig = np.repeat(sig[:, None], 3, 1)
        elif sig.shape != (n, 3):
            raise ValueError(f'SplineTrajectory: sigma must be a scalar, ({n},) or ({n}, 3); got {sig.shape}')
        if not np.all(sig > 0):
            raise ValueError('SplineTrajectory: every sigma must be > 0')
        if roll not in ('zero', 'coordinated'):
            raise ValueError(f"SplineTrajectory: roll must be 'zero' or 'coordinated', got {roll!r}")
        self.t_start, self.t_end = float(t[0]), float(t[-1])
        self.roll_mode = roll
        self.map = LocalMap(lat[0], lon[0], h[0])
        ned = np.stack(self.map.from_geodetic(lat, lon, h), -1)
        self._pos = [interpolate.UnivariateSpline(t, ned[:, i], w=1.0 / sig[:, i], k=5, s=float(n))
                     for i in range(3)]
        self._d1 = [sp.derivative(1) for sp in self._pos]
        self._d2 = [sp.derivative(2) for sp in self._pos]
        self.fix_t, self.fix_ned = t, ned
        # attitude samples (at the fixes and midway), speed-weighted cubic smoothing splines
        ts = np.sort(np.concatenate([t, 0.5 * (t[1:] + t[:-1])]))
        v = self._velocity_local(ts)
        sn, se = self._scales(ts)
        vn, ve, vd = v[:, 0] * sn, v[:, 1] * se, v[:, 2]
        sh = np.hypot(vn, ve)
        moving = sh > v_min
        if np.count_nonzero(moving) < 6:
            raise ValueError(f'SplineTrajectory: fewer than 6 samples faster than v_min = {v_min} m/s; '
                             'cannot derive the heading (use StaticTrajectory for a static record)')
        tm = ts[moving]
        yaw_m = np.unwrap(np.arctan2(ve[moving], vn[moving]))
        pitch_m = np.arctan2(-vd[moving], sh[moving])
        # stopped samples: held at the mean of the moving samples just before and just after the
        # stop (at the ends of the record: the nearest one); moving samples weighted by speed^2
        yaw, pitch = np.empty(ts.size), np.empty(ts.size)
        yaw[moving], pitch[moving] = yaw_m, pitch_m
        im = np.flatnonzero(moving)
        j = np.searchsorted(im, np.flatnonzero(~moving))
        before, after = im[np.clip(j - 1, 0, im.size - 1)], im[np.clip(j, 0, im.size - 1)]
        yaw[~moving] = 0.5 * (yaw[before] + yaw[after])
        pitch[~moving] = 0.5 * (pitch[before] + pitch[after])
        wgt = np.where(moving, np.minimum(sh, v_ref) ** 2 / v_ref ** 2, stop_weight)
        self._yaw = interpolate.make_smoothing_spline(ts, yaw, w=wgt, lam=att_smooth)
        self._pitch = interpolate.make_smoothing_spline(ts, pitch, w=wgt, lam=att_smooth)
        self._yaw_d = self._yaw.derivative(1)
        self._yaw_dd = self._yaw.derivative(2)
        self._pitch_d = self._pitch.derivative(1)
        self.v_min = v_min
        self._g0 = float(earth.gravity(self.map.lat0, self.map.h0))

    def _velocity_local(self, t):
        return np.stack([d(t) for d in self._d1], -1)

    def _scales(self, t):
        lat, _, h = self.map.to_geodetic(self._pos[0](t), 0.0, self._pos[2](t))
        rm, rn = earth.radii(lat)
        return (rm + h) / self.map.kn, (rn + h) * np.cos(lat) / self.map.ke

    def breakpoints(self):
        # knots of the quintic position splines (acceleration C^3 there) and of the cubic attitude
        # splines (rates C^1 there)
        bp = np.unique(np.concatenate([self._yaw.t, self._pitch.t] + [p.get_knots() for p in self._pos]))
        return bp[(bp > self.t_start) & (bp < self.t_end)]

    def residuals(self):
        """Position residuals fix - spline at the fixes, NED [m] (N, 3), exact via ECEF."""
        s = self.state(self.fix_t)
        lat, lon, h = self.map.to_geodetic(*self.fix_ned.T)
        return earth.geodetic_to_ned(lat, lon, h, s.lat, s.lon, s.h)

    def state(self, t):
        t = self._check_t(t)
        ned = np.stack([p(t) for p in self._pos], -1)
        ned_d = np.stack([p(t) for p in self._d1], -1)
        ned_dd = np.stack([p(t) for p in self._d2], -1)
        lat, lon, h, v, a, _ = self.map.kinematics(ned, ned_d, ned_dd)
        yaw, yaw_d = self._yaw(t), self._yaw_d(t)
        pitch, pitch_d = self._pitch(t), self._pitch_d(t)
        if self.roll_mode == 'zero':
            roll = roll_d = np.zeros_like(t)
        else:
            g = self._g0
            cy, sy = np.cos(yaw), np.sin(yaw)
            vf = v[:, 0] * cy + v[:, 1] * sy
            vf_d = a[:, 0] * cy + a[:, 1] * sy + yaw_d * (-v[:, 0] * sy + v[:, 1] * cy)
            u = yaw_d * vf / g
            ud = (self._yaw_dd(t) * vf + yaw_d * vf_d) / g
            roll, roll_d = np.arctan(u), ud / (1.0 + u * u)
        rpy = np.stack([roll, pitch, att.wrap_angle(yaw)], -1)
        q, w = euler_kinematics(rpy, np.stack([roll_d, pitch_d, yaw_d], -1))
        return TrajState(t, lat, lon, h, v, a, rpy, q, w)


# --- tabulated position, velocity, attitude ------------------------------------------------------
class TabulatedPVA(_Base):
    """Smooth interpolation of tabulated PVA: t (N,) [s], lat, lon [rad], h [m], v_ned (N,3) [m/s],
    roll, pitch, yaw [rad] (e.g. the 11-column KF-GINS ``truth.nav`` after parsing and unit conversion).

    Position: per local coordinate of :class:`LocalMap`, a piecewise quintic matching at every
    table time the position, its rate from the tabulated velocity (through the radii), and a rate
    of the rate from central differences of the tabulated velocity — so the trajectory passes through
    every tabulated position *and* velocity exactly, with continuous acceleration (breakpoints at
    the table times).  Velocity and acceleration are its exact derivatives.
    Attitude: cubic splines (C^2) of roll, pitch and unwrapped yaw; rates are exact derivatives.
    """

    def __init__(self, t, lat, lon, h, v_ned, roll, pitch, yaw):
        t = np.asarray(t, dtype=np.float64)
        n = t.shape[0]
        _check_finite('TabulatedPVA', t=t, lat=lat, lon=lon, h=h, v_ned=v_ned, roll=roll, pitch=pitch, yaw=yaw)
        if n < 4:
            raise ValueError(f'TabulatedPVA: need at least 4 rows, got {n}')
        if not np.all(np.diff(t) > 0):
            k = int(np.argmax(~(np.diff(t) > 0))) + 1
            raise ValueError(f'TabulatedPVA: times must increase; t[{k}] = {float(t[k])!r} <= {float(t[k - 1])!r}')
        lat, lon, h = (np.asarray(x, dtype=np.float64) for x in (lat, lon, h))
        v = np.asarray(v_ned, dtype=np.float64).reshape(n, 3)
        self.t_start, self.t_end = float(t[0]), float(t[-1])
        self.map = LocalMap(lat[0], lon[0], h[0])
        ned = np.stack(self.map.from_geodetic(lat, lon, h), -1)
        rm, rn = earth.radii(lat)
        rate = np.stack([v[:, 0] * self.map.kn / (rm + h), v[:, 1] * self.map.ke / ((rn + h) * np.cos(lat)),
                         v[:, 2]], -1)
        rate2 = np.gradient(rate, t, axis=0)
        self._pos = [interpolate.BPoly.from_derivatives(t, np.stack([ned[:, i], rate[:, i], rate2[:, i]], -1))
                     for i in range(3)]
        self._d1 = [p.derivative(1) for p in self._pos]
        self._d2 = [p.derivative(2) for p in self._pos]
        ang = np.stack([np.unwrap(np.asarray(roll, dtype=np.float64)), np.asarray(pitch, dtype=np.float64),
                        np.unwrap(np.asarray(yaw, dtype=np.float64))], -1)
        self._att = interpolate.CubicSpline(t, ang, axis=0)
        self._att_d = self._att.derivative(1)
        self._t = t

    def breakpoints(self):
        return self._t[1:-1].copy()

    def state(self, t):
        t = self._check_t(t)
        ned = np.stack([p(t) for p in self._pos], -1)
        ned_d = np.stack([p(t) for p in self._d1], -1)
        ned_dd = np.stack([p(t) for p in self._d2], -1)
        lat, lon, h, v, a, _ = self.map.kinematics(ned, ned_d, ned_dd)
        ang = self._att(t)
        ang_d = self._att_d(t)
        rpy = ang.copy()
        rpy[:, 0] = att.wrap_angle(rpy[:, 0])
        rpy[:, 2] = att.wrap_angle(rpy[:, 2])
        q, w = euler_kinematics(ang, ang_d)
        return TrajState(t, lat, lon, h, v, a, rpy, q, w)
