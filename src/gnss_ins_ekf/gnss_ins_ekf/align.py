"""Initial state for a live robot that has neither a reference solution nor initial-state parameters.

Method (coarse alignment, then the EKF takes over):

1. Levelling.  The first window of ``level_time`` seconds in which the vehicle is static (mean
   angular rate below ``static_rate``, spread of the specific force below ``static_accel``) gives
   roll and pitch from the mean specific force ``f`` (FRD): ``roll = atan2(-f_y, -f_z)``,
   ``pitch = atan2(f_x, hypot(f_y, f_z))``.  The alignment epoch ``t_a`` is the end of that window;
   the velocity there is zero.
2. Heading, the first available of:
   - the IMU's own orientation (``add_heading(t, yaw)``, e.g. the yaw of a sensor_msgs/Imu
     orientation converted by ``frames.ros_to_q_nb``) stamped within ``heading_max_age`` of ``t_a``;
   - the GNSS course once moving: the first pair of fixes after ``t_a`` that are at least
     ``course_min_distance`` apart (and at least 20 fix sigmas), with a mean speed of at least
     ``course_min_speed``, gives the course of the chord at its mid-time ``t_c``.  A land vehicle
     drives forward without sideslip, so the heading at ``t_c`` is that course; the heading at
     ``t_a`` follows by removing the yaw change from ``t_a`` to ``t_c`` integrated from the gyro
     (attitude-only integration from the levelled attitude).
3. Position: the fix closest to ``t_a`` (within ``position_max_age``) minus the lever arm rotated
   with the aligned attitude.

The filter then starts at ``t_a`` and the buffered IMU samples and fixes are replayed to it
(``replay()``), so the EKF processes the whole record from the static epoch on.

Accuracy (measured in test_ekf_align.py on the synthetic drive): roll/pitch error = horizontal accel
bias / g (0.03 deg tactical, 0.17 deg MEMS at 1 sigma) plus vibration; heading error from the course
~ sqrt(2) sigma_fix / distance (1 cm RTK over 5 m: 0.2 deg) plus the unmodelled sideslip of the
vehicle and the gyro yaw drift until the course epoch (bias x time plus the earth rate's vertical
component, ~0.004 deg/s); from the IMU orientation: that sensor's own heading accuracy.  The
initial sigmas handed to the EKF (``InitialState.att_std``) are these figures, with a floor
``heading_sigma_floor`` for sideslip.
"""
import dataclasses
import math

import numpy as np

from . import attitude as att
from . import earth
from .ekf import InitialState


@dataclasses.dataclass(frozen=True)
class AlignConfig:
    """Parameters of the coarse alignment (SI)."""
    level_time: float = 2.0
    static_rate: float = 0.01          # rad/s, mean |omega| over the window
    static_accel: float = 0.05         # m/s^2, RMS spread of f over the window
    course_min_distance: float = 5.0   # m
    course_min_speed: float = 2.0      # m/s
    heading_max_age: float = 1.0       # s
    position_max_age: float = 1.5      # s, fix used for the position at t_a
    heading_sigma_floor: float = math.radians(0.5)
    max_buffer: float = 600.0          # s of IMU samples kept while waiting


class Aligner:
    """Streaming coarse alignment; feed in stamp order like the filter.

    ``lever_arm`` FRD [m]; ``accel_bias_sigma`` [m/s^2] (the grade's, for the levelling sigma).
    ``ready`` turns True once position, roll, pitch and heading are known; then ``initial_state``
    is the :class:`~gnss_ins_ekf.ekf.InitialState` at ``t_a`` and ``replay(filter)`` feeds the
    buffered inputs to a filter made from it.
    """

    def __init__(self, lever_arm=(0.0, 0.0, 0.0), accel_bias_sigma=0.0, config=AlignConfig()):
        self.lever = np.asarray(lever_arm, dtype=np.float64).reshape(3)
        self.sig_ba = float(np.max(accel_bias_sigma))
        self.cfg = config
        self.imu = []          # (t, dtheta, dvel)
        self.fixes = []        # (t, lat, lon, h, cov, sigma_h)
        self.headings = []     # (t, yaw)
        self.level = None      # (index of t_a in imu, roll, pitch, f std)
        self.initial_state = None
        self.method = None

    @property
    def ready(self):
        return self.initial_state is not None

    # --- input -------------------------------------------------------------------------------------
    def add_imu(self, t, dtheta, dvel):
        self.imu.append((float(t), np.asarray(dtheta, float).copy(), np.asarray(dvel, float).copy()))
        if self.level is None:
            self._try_level()
            if self.level is None and self.imu[-1][0] - self.imu[0][0] > self.cfg.max_buffer:
                self.imu.pop(0)
            if self.level is not None:
                self._try_heading()

    def add_gnss(self, t, lat, lon, h, cov_ned=None):
        sh = math.sqrt(max(cov_ned[0][0], cov_ned[1][1])) if cov_ned is not None and \
            np.all(np.isfinite(cov_ned)) and min(cov_ned[0][0], cov_ned[1][1]) > 0 else float('nan')
        self.fixes.append((float(t), float(lat), float(lon), float(h), cov_ned, sh))
        if self.level is not None and not self.ready:
            self._try_heading()

    def add_heading(self, t, yaw):
        """Heading [rad, from north, clockwise] from another source (e.g. the IMU's orientation)."""
        self.headings.append((float(t), float(yaw)))
        if self.level is not None and not self.ready:
            self._try_heading()

    # --- steps -------------------------------------------------------------------------------------
    def _try_level(self):
        t_end = self.imu[-1][0]
        if t_end - self.imu[0][0] < self.cfg.level_time:
            return
        k0 = next(i for i, s in enumerate(self.imu) if s[0] >= t_end - self.cfg.level_time)
        win = self.imu[k0:]
        if len(win) < 3:
            return
        dt = np.diff([self.imu[k0 - 1][0] if k0 > 0 else win[0][0] - (win[1][0] - win[0][0])]
                     + [s[0] for s in win])
        w = np.array([s[1] for s in win]) / dt[:, None]
        f = np.array([s[2] for s in win]) / dt[:, None]
        fm = f.mean(0)
        spread = math.sqrt(np.mean(np.sum((f - fm) ** 2, 1)))
        if np.linalg.norm(w.mean(0)) < self.cfg.static_rate and spread < self.cfg.static_accel:
            roll = math.atan2(-fm[1], -fm[2])
            pitch = math.atan2(fm[0], math.hypot(fm[1], fm[2]))
            self.level = (len(self.imu) - 1, roll, pitch, spread / math.sqrt(len(win)))

    def _relative_yaw(self, t_c):
        """Yaw at t_c of the gyro-integrated attitude that starts levelled with yaw 0 at t_a."""
        ka, roll, pitch, _ = self.level
        q = att.euler_to_quat(np.array([roll, pitch, 0.0]))
        for t, dth, _ in self.imu[ka + 1:]:
            if t > t_c:
                break
            q = att.quat_normalize(att.quat_mul(q, att.rotvec_to_quat(dth)))
        return float(att.quat_to_euler(q)[2])

    def _try_heading(self):
        ka, roll, pitch, _ = self.level
        t_a = self.imu[ka][0]
        yaw = sig_yaw = None
        for t, y in self.headings:
            if abs(t - t_a) <= self.cfg.heading_max_age:
                yaw, sig_yaw, self.method = y, self.cfg.heading_sigma_floor, 'imu_orientation'
                break
        if yaw is None:
            after = [fx for fx in self.fixes if fx[0] >= t_a]
            for j in range(1, len(after)):
                a = after[j - 1]
                for b in after[j:]:
                    if b[0] > self.imu[-1][0]:
                        break
                    ned = earth.geodetic_to_ned(b[1], b[2], b[3], a[1], a[2], a[3])
                    d = math.hypot(ned[0], ned[1])
                    sh = np.nanmax([a[5], b[5], 0.0])
                    if d >= max(self.cfg.course_min_distance, 20 * sh) and \
                            d / (b[0] - a[0]) >= self.cfg.course_min_speed:
                        t_c = 0.5 * (a[0] + b[0])
                        course = math.atan2(ned[1], ned[0])
                        yaw = course - self._relative_yaw(t_c)
                        sig_yaw = math.hypot(math.sqrt(2) * sh / d, self.cfg.heading_sigma_floor)
                        self.method = 'gnss_course'
                        break
                if yaw is not None:
                    break
        if yaw is None:
            return
        near = [fx for fx in self.fixes if abs(fx[0] - t_a) <= self.cfg.position_max_age]
        if not near:
            return
        fx = min(near, key=lambda x: abs(x[0] - t_a))
        q = att.euler_to_quat(np.array([roll, pitch, att.wrap_angle(yaw)]))
        lat, lon, h = earth.ned_to_geodetic(-att.quat_rotate(q, self.lever), fx[1], fx[2], fx[3])
        g = float(earth.gravity(lat, h))
        s_lvl = math.hypot(self.sig_ba / g, self.level[3] / g) + 1e-4
        s_pos = fx[5] if math.isfinite(fx[5]) else 1.0
        self.initial_state = InitialState(float(lat), float(lon), float(h), (0.0, 0.0, 0.0), tuple(q), t=t_a,
                                          pos_std=(s_pos, s_pos, 2 * s_pos), vel_std=(0.01, 0.01, 0.01),
                                          att_std=(s_lvl, s_lvl, sig_yaw))

    # --- hand-over ---------------------------------------------------------------------------------
    def replay(self, flt):
        """Feed the buffered IMU samples and fixes to ``flt`` in stamp order (fix first on a tie)."""
        if not self.ready:
            raise RuntimeError('Aligner.replay: alignment not finished')
        fixes = sorted(self.fixes, key=lambda x: x[0])
        j = 0
        for t, dth, dvl in self.imu:
            while j < len(fixes) and fixes[j][0] <= t:
                flt.add_gnss(*fixes[j][:4], fixes[j][4])
                j += 1
            flt.add_imu(t, dth, dvl)
        for fx in fixes[j:]:
            flt.add_gnss(*fx[:4], fx[4])
        self.imu, self.fixes = [], []
