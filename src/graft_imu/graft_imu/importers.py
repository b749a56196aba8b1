"""Parsers for the trajectory, GNSS and raw IMU files the base-bag maker accepts.

Pure numpy, no ROS.  Every parser validates its input and raises :class:`InputError` with a one-line
message ``FILE:LINE: what is wrong`` (malformed number, wrong column count, non-finite value, value
out of range, time not strictly increasing, IMU gap above the allowed maximum).  Nothing is silently
dropped or reordered.

Formats
-------
``rtk`` (KF-GINS ``GNSS-RTK.txt``), 7 columns:
    GPS seconds of week, latitude [deg], longitude [deg], ellipsoidal height [m],
    position std north, east, down [m].  The positions are those of the GNSS *antenna*.
``truthnav`` (KF-GINS ``truth.nav``), 11 columns:
    GPS week, GPS seconds of week, latitude [deg], longitude [deg], height [m],
    velocity north, east, down [m/s], roll, pitch, yaw [deg] (ZYX, NED/FRD, yaw from north clockwise).
``kfgins`` IMU (KF-GINS ``Leador-A15.txt`` layout), 7 columns:
    GPS seconds of week at the *end* of the sample interval, angle increments x, y, z [rad],
    velocity increments x, y, z [m/s]; axes forward-right-down (FRD).  As in KF-GINS itself, the
    increments of row k cover the interval (t[k-1], t[k]]; the first row's interval is taken as the
    nominal one (median spacing).
``psins`` IMU (PSINS ``.imu`` text log, e.g. ``lasergyro.imu``):
    ``%`` comment lines, then three header lines of 6 numbers
    ``[pitch0, roll0, yaw0 (deg), VE0, VN0, VU0 (m/s)]``,
    ``[lat0 (deg), lon0 (deg), h0 (m), t0 (s), sampling interval (ms), g (m/s^2)]``,
    ``[gf_x, gf_y, gf_z (arcsec per count), af_x, af_y, af_z (ug*s per count)]``,
    then 6 integer columns per sample: gyro counts x, y, z and accel counts x, y, z, axes
    X-right, Y-forward, Z-up.  The velocity unit ``ug*s`` is taken with the header's own g
    (PSINS' ``glv.g0``): with it the static RLG log's mean specific force equals WGS-84 normal
    gravity to 4e-6, with 9.80665 it would be 0.27 % high.  PSINS attitudes are ENU/RFU with
    ``C_nb = Rz(yaw) Rx(pitch) Ry(roll)`` and yaw positive *counter-clockwise* from north; in the
    project's NED/FRD ZYX convention that is exactly ``roll = roll0, pitch = pitch0,
    yaw = -yaw0`` (because the RFU->FRD and ENU->NED axis swaps are the same matrix).
    Sample k (k = 0..N-1) ends at ``t0 + (k+1)*interval``; the file has no per-sample stamps, so
    it cannot have gaps.

IMU gaps (``kfgins``): a spacing above ``gap_factor`` (default 1.5) times the nominal spacing is a
gap.  Gaps are *kept* (the increments cover the whole interval, so the ROS rate is increment /
actual dt and every downstream node integrates with the actual stamp difference) and reported in
:class:`GapReport` (count, largest, where); a gap longer than ``max_gap`` seconds (default 1 s) is
refused with an :class:`InputError` naming the line.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

ARCSEC = math.pi / 180.0 / 3600.0
GPS_WEEK_S = 604800


class InputError(ValueError):
    """Bad input file: the message is one line, ``FILE:LINE: reason`` (LINE is 1-based)."""


def _where(path, line=None):
    return f'{path}:{line}' if line is not None else f'{path}'


# --- generic table reader --------------------------------------------------------------------------
def _data_lines(path, comment='%#'):
    """(line_numbers, lines) of the non-empty, non-comment lines of ``path``."""
    try:
        with open(path, 'r', encoding='utf-8', errors='replace') as fh:
            text = fh.read()
    except FileNotFoundError:
        raise InputError(f'{path}: file not found') from None
    except IsADirectoryError:
        raise InputError(f'{path}: is a directory, expected a text file') from None
    except OSError as e:
        raise InputError(f'{path}: cannot read ({e.strerror})') from None
    nums, lines = [], []
    for i, ln in enumerate(text.splitlines(), 1):
        s = ln.strip()
        if not s or s[0] in comment:
            continue
        nums.append(i)
        lines.append(s.replace(',', ' '))
    return nums, lines


def _parse_table(path, nums, lines, ncols, what):
    """Parse ``lines`` into an (N, ncols) float array; errors name file and line."""
    if not lines:
        raise InputError(f'{path}: no data rows (expected {what}, {ncols} columns)')
    toks = [s.split() for s in lines]
    for n, t in zip(nums, toks):
        if len(t) != ncols:
            raise InputError(f'{_where(path, n)}: expected {ncols} columns ({what}), found {len(t)}')
    flat = [x for t in toks for x in t]
    try:
        arr = np.array(flat, dtype=np.float64).reshape(len(lines), ncols)
    except ValueError:
        for n, t in zip(nums, toks):
            for j, x in enumerate(t):
                try:
                    float(x)
                except ValueError:
                    raise InputError(f'{_where(path, n)}: malformed number {x!r} in column {j + 1}') from None
        raise  # pragma: no cover  (numpy and float() agree on what a number is)
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InputError(f'{_where(path, nums[r])}: non-finite value {toks[r][c]!r} in column {c + 1}')
    return arr


def _check_increasing(path, nums, t, what='time'):
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        k = bad[0] + 1
        raise InputError(f'{_where(path, nums[k])}: {what} not increasing '
                         f'({t[k]:.9g} after {t[k - 1]:.9g} on line {nums[k - 1]})')


def _check_range(path, nums, x, lo, hi, what):
    bad = np.flatnonzero((x < lo) | (x > hi))
    if bad.size:
        k = bad[0]
        raise InputError(f'{_where(path, nums[k])}: {what} {x[k]:.12g} outside [{lo}, {hi}]')


def sow_to_ns(sow):
    """GPS seconds of week (float array) to integer nanoseconds of week, exact for up to 9 decimals."""
    return np.rint(np.asarray(sow, dtype=np.float64) * 1e9).astype(np.int64)


# --- GNSS position files -----------------------------------------------------------------------------
@dataclass
class GnssFixes:
    """Antenna position fixes.  ``t`` GPS seconds of week [s], ``lat``/``lon`` [rad], ``h`` [m],
    ``sigma_ned`` (N, 3) [m], ``week`` GPS week or None, ``lines`` 1-based source lines (or None)."""
    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    sigma_ned: np.ndarray
    week: int | None = None
    path: str | None = None
    lines: np.ndarray | None = None

    def __len__(self):
        return len(self.t)


def read_rtk(path) -> GnssFixes:
    """Read a KF-GINS ``GNSS-RTK.txt`` style file (7 columns, see module doc)."""
    path = os.fspath(path)
    nums, lines = _data_lines(path)
    a = _parse_table(path, nums, lines, 7, 'sow lat lon h sdN sdE sdD')
    _check_increasing(path, nums, a[:, 0])
    _check_range(path, nums, a[:, 0], 0.0, GPS_WEEK_S, 'seconds of week')
    _check_range(path, nums, a[:, 1], -90.0, 90.0, 'latitude [deg]')
    _check_range(path, nums, a[:, 2], -180.0, 360.0, 'longitude [deg]')
    _check_range(path, nums, a[:, 3], -1e4, 1e5, 'height [m]')
    for j, nm in zip((4, 5, 6), ('std north', 'std east', 'std down')):
        _check_range(path, nums, a[:, j], 1e-6, 1e4, nm + ' [m]')
    return GnssFixes(t=a[:, 0].copy(), lat=np.radians(a[:, 1]), lon=np.radians(a[:, 2]), h=a[:, 3].copy(),
                     sigma_ned=a[:, 4:7].copy(), path=path, lines=np.asarray(nums))


# --- full PVA reference file --------------------------------------------------------------------------
@dataclass
class PVATable:
    """Position-velocity-attitude samples of the IMU point.  ``t`` GPS seconds of week, ``week``,
    ``lat``/``lon`` [rad], ``h`` [m], ``v_ned`` (N, 3) [m/s], ``rpy`` (N, 3) [rad] NED/FRD ZYX."""
    t: np.ndarray
    week: int
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    v_ned: np.ndarray
    rpy: np.ndarray
    path: str | None = None
    lines: np.ndarray | None = None

    def __len__(self):
        return len(self.t)


def read_truthnav(path) -> PVATable:
    """Read a KF-GINS ``truth.nav`` file (11 columns, see module doc)."""
    path = os.fspath(path)
    nums, lines = _data_lines(path)
    a = _parse_table(path, nums, lines, 11, 'week sow lat lon h vN vE vD roll pitch yaw')
    week = a[:, 0]
    if np.any(week != np.round(week)) or np.any(week < 0):
        k = int(np.flatnonzero((week != np.round(week)) | (week < 0))[0])
        raise InputError(f'{_where(path, nums[k])}: GPS week {week[k]!r} is not a non-negative integer')
    if np.any(week != week[0]):
        k = int(np.flatnonzero(week != week[0])[0])
        raise InputError(f'{_where(path, nums[k])}: GPS week changes ({int(week[k])} after {int(week[0])});'
                         ' files spanning a week rollover are not supported')
    _check_increasing(path, nums, a[:, 1])
    _check_range(path, nums, a[:, 1], 0.0, GPS_WEEK_S, 'seconds of week')
    _check_range(path, nums, a[:, 2], -90.0, 90.0, 'latitude [deg]')
    _check_range(path, nums, a[:, 3], -180.0, 360.0, 'longitude [deg]')
    _check_range(path, nums, a[:, 4], -1e4, 1e5, 'height [m]')
    for j, nm in zip((5, 6, 7), ('v north', 'v east', 'v down')):
        _check_range(path, nums, a[:, j], -1e3, 1e3, nm + ' [m/s]')
    _check_range(path, nums, a[:, 8], -180.0, 180.0, 'roll [deg]')
    _check_range(path, nums, a[:, 9], -90.0, 90.0, 'pitch [deg]')
    _check_range(path, nums, a[:, 10], -360.0, 360.0, 'yaw [deg]')
    return PVATable(t=a[:, 1].copy(), week=int(week[0]), lat=np.radians(a[:, 2]), lon=np.radians(a[:, 3]),
                    h=a[:, 4].copy(), v_ned=a[:, 5:8].copy(), rpy=np.radians(a[:, 8:11]), path=path,
                    lines=np.asarray(nums))


# --- raw IMU files ------------------------------------------------------------------------------------
@dataclass
class GapReport:
    """IMU time-stamp gaps: spacing above ``gap_factor`` x nominal.  ``lines`` are the 1-based lines of
    the samples that end a gap; ``sizes`` the gap lengths [s] (actual spacing)."""
    nominal_dt: float
    count: int = 0
    largest: float = 0.0
    largest_line: int | None = None
    largest_t: float | None = None
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    sizes: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self, path=''):
        if not self.count:
            return f'{path}: no IMU gaps (nominal interval {self.nominal_dt * 1e3:.6g} ms)'
        return (f'{path}: {self.count} IMU gap(s) above {self.nominal_dt * 1e3:.6g} ms x factor kept, '
                f'largest {self.largest:.6g} s ending at line {self.largest_line} (t={self.largest_t:.9g})')


@dataclass
class ImuIncrements:
    """Raw IMU samples in the project's core layout: ``t`` (N,) end of each interval [s] (GPS seconds
    of week for KF-GINS, file time for PSINS), ``dt`` (N,) interval lengths [s], ``dtheta``/``dvel``
    (N, 3) FRD [rad, m/s], ``nominal_dt`` [s], ``gaps`` (GapReport), and format-specific metadata."""
    t: np.ndarray
    dt: np.ndarray
    dtheta: np.ndarray
    dvel: np.ndarray
    nominal_dt: float
    gaps: GapReport
    path: str | None = None
    # PSINS header (None for KF-GINS): attitude [roll, pitch, yaw] NED/FRD [rad], v_ned, (lat, lon, h), g
    rpy0: np.ndarray | None = None
    v0_ned: np.ndarray | None = None
    pos0: tuple | None = None
    g_header: float | None = None

    def __len__(self):
        return len(self.t)


def _gap_report(path, nums, t, gap_factor, max_gap):
    d = np.diff(t)
    nominal = float(np.median(d)) if d.size else 0.0
    rep = GapReport(nominal_dt=nominal)
    if not d.size:
        return rep
    idx = np.flatnonzero(d > gap_factor * nominal)
    if idx.size:
        sizes = d[idx]
        k = int(np.argmax(sizes))
        rep.count = int(idx.size)
        rep.largest = float(sizes[k])
        rep.largest_line = int(nums[idx[k] + 1])
        rep.largest_t = float(t[idx[k] + 1])
        rep.lines = np.asarray(nums)[idx + 1]
        rep.sizes = sizes
        if max_gap is not None and rep.largest > max_gap:
            raise InputError(f'{_where(path, rep.largest_line)}: IMU gap of {rep.largest:.6g} s '
                             f'(t={t[idx[k]]:.9g} -> {rep.largest_t:.9g}) exceeds the allowed maximum of '
                             f'{max_gap:g} s ({rep.count} gap(s) in the file)')
    return rep


def read_kfgins_imu(path, gap_factor=1.5, max_gap=1.0) -> ImuIncrements:
    """Read a KF-GINS 7-column IMU increment file (see module doc); gaps reported, above ``max_gap`` refused."""
    path = os.fspath(path)
    nums, lines = _data_lines(path)
    a = _parse_table(path, nums, lines, 7, 'sow dthx dthy dthz dvx dvy dvz')
    if len(a) < 2:
        raise InputError(f'{path}: need at least 2 IMU samples, found {len(a)}')
    t = a[:, 0].copy()
    _check_increasing(path, nums, t)
    _check_range(path, nums, t, 0.0, GPS_WEEK_S, 'seconds of week')
    # physically impossible increments (> 10 rad or > 1000 m/s per sample) are a unit/column error
    big = np.flatnonzero((np.abs(a[:, 1:4]).max(1) > 10.0) | (np.abs(a[:, 4:7]).max(1) > 1e3))
    if big.size:
        k = big[0]
        raise InputError(f'{_where(path, nums[k])}: implausible increment (|dtheta| > 10 rad or |dv| > 1000 m/s);'
                         ' expected rad and m/s per sample')
    rep = _gap_report(path, nums, t, gap_factor, max_gap)
    dt = np.empty_like(t)
    dt[1:] = np.diff(t)
    dt[0] = rep.nominal_dt
    return ImuIncrements(t=t, dt=dt, dtheta=a[:, 1:4].copy(), dvel=a[:, 4:7].copy(), nominal_dt=rep.nominal_dt,
                         gaps=rep, path=path)


#: RFU (X-right, Y-forward, Z-up) -> FRD axis map: ``v_frd = RFU_TO_FRD @ v_rfu``
RFU_TO_FRD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def read_psins_imu(path) -> ImuIncrements:
    """Read a PSINS ``.imu`` text log (see module doc).  Returns increments in FRD [rad, m/s] and the
    header: ``rpy0`` (NED/FRD, rad), ``v0_ned``, ``pos0`` (lat, lon [rad], h), ``g_header``."""
    path = os.fspath(path)
    nums, lines = _data_lines(path, comment='%#')
    if len(lines) < 4:
        raise InputError(f'{path}: PSINS .imu needs 3 header lines and data, found {len(lines)} non-comment lines')
    hdr = []
    for n, s in zip(nums[:3], lines[:3]):
        tok = s.split()
        if len(tok) != 6:
            raise InputError(f'{_where(path, n)}: PSINS header line needs 6 numbers, found {len(tok)}')
        try:
            hdr.append([float(x) for x in tok])
        except ValueError:
            raise InputError(f'{_where(path, n)}: malformed number in the PSINS header: {s!r}') from None
        if not all(math.isfinite(x) for x in hdr[-1]):
            raise InputError(f'{_where(path, n)}: non-finite value in the PSINS header')
    (p0, r0, y0, ve, vn, vu), (lat, lon, h, t0, ts_ms, g), (gfx, gfy, gfz, afx, afy, afz) = hdr
    n2, n3 = nums[1], nums[2]
    if not (-90 <= lat <= 90 and -180 <= lon <= 360):
        raise InputError(f'{_where(path, n2)}: header position lat={lat} lon={lon} out of range')
    if not ts_ms > 0:
        raise InputError(f'{_where(path, n2)}: sampling interval {ts_ms} ms must be positive')
    if not 9.7 < g < 9.9:
        raise InputError(f'{_where(path, n2)}: header gravity {g} m/s^2 implausible (expected about 9.8)')
    if not all(x > 0 for x in (gfx, gfy, gfz, afx, afy, afz)):
        raise InputError(f'{_where(path, n3)}: scale factors must be positive')
    dnums, dlines = nums[3:], lines[3:]
    a = _parse_table(path, dnums, dlines, 6, 'gyro x y z, accel x y z counts')
    ts = ts_ms * 1e-3
    n = len(a)
    t = t0 + ts * np.arange(1, n + 1)
    gyro_rfu = a[:, 0:3] * (np.array([gfx, gfy, gfz]) * ARCSEC)
    acc_rfu = a[:, 3:6] * (np.array([afx, afy, afz]) * 1e-6 * g)
    dtheta = gyro_rfu @ RFU_TO_FRD.T
    dvel = acc_rfu @ RFU_TO_FRD.T
    rpy0 = np.radians([r0, p0, -y0])
    v0_ned = np.array([vn, ve, -vu])
    return ImuIncrements(t=t, dt=np.full(n, ts), dtheta=dtheta, dvel=dvel, nominal_dt=ts,
                         gaps=GapReport(nominal_dt=ts), path=path, rpy0=rpy0, v0_ned=v0_ned,
                         pos0=(math.radians(lat), math.radians(lon), h), g_header=g)
