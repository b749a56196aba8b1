"""ekf_node: the loosely coupled GNSS/INS EKF (gnss_ins_ekf.ekf) as a ROS 2 node.

    scripts/ros2run gnss_ins_ekf ekf_node --ros-args --params-file src/gnss_ins_ekf/config/ekf_node.yaml \
        -p grade:=tactical [-r /imu/grafted:=/imu/reference]

Inputs (each remappable with ``-r``): ``/imu/grafted`` (sensor_msgs/Imu, FLU mean rates over the
interval ending at the stamp), ``/gnss/fix`` (sensor_msgs/NavSatFix of the antenna), the latched
``/datum`` (origin of ``map``) and, for the initial state only, ``/reference/odometry``; the
end-of-stream markers ``<topic>/eos`` of the data topics.
Outputs: ``/ekf/odometry`` (nav_msgs/Odometry at every processed IMU sample), ``/ekf/fix``
(sensor_msgs/NavSatFix, optional), after the end of the input ``/ekf/smoothed`` (RTS), each with
``<topic>/eos``.  See ``USAGE`` and docs/ekf_node.md.

Determinism.  Every stream is buffered; IMU samples are processed in their order of arrival (= stamp
order, per topic), and a sample stamped ``t`` only once the GNSS stream has delivered a fix stamped
after ``t`` or has ended (eos count reached), so that every fix reaches the filter before the IMU
sample whose interval contains it.  Fixes go to the filter as they arrive (it queues them by stamp).
The numbers therefore do not depend on arrival order or pace.  Live mode (``live:=true``): an IMU
sample also goes once the IMU stream is ``max_gnss_latency`` s (stamp time) ahead of it; a fix that
arrives after its IMU interval was processed is rejected as ``late`` (counted).

Time.  Filter time ``t = (stamp_ns - T0) / 1e9`` [s] with ``T0`` = the first IMU stamp received,
rounded down to a whole second (integer arithmetic, so 1.7e9-s epochs lose no precision and the
filter's covariance grid ``k / cov_rate`` falls on whole seconds).  The interval of an IMU sample is
its stamp minus the stamp of the last sample the filter *accepted* (integer ns), so a rejected
(non-finite) sample or a lost message makes the next interval longer (a gap, counted by the filter);
the first sample's interval is ``1 / imu_rate``.  Output stamps are the input stamps (integer ns).

Everything except ``main``/``_run_node`` is pure Python + numpy (importable without ROS): the CDR
codecs (``decode_imu``, ``CdrTemplate``), ``Initialiser``, ``EkfStream`` (buffering, release rule,
filter, counts) and ``solution_to_ros`` (the boundary conversion, via ``frames``).
"""
from __future__ import annotations

import collections
import dataclasses
import itertools
import json
import logging
import math
import os
import struct
import sys
import time
from typing import Any

import numpy as np

from . import attitude as att
from . import earth, frames
from .ekf import BadInputConfig, EkfConfig, GnssInsEkf, InitialState
from .ekf_math import O_NAV, O_STD
from .imu_model import ImuModel

NODE_NAME = 'ekf'
NS = 1_000_000_000
INIT_MODES = ('auto', 'reference', 'parameters', 'auto_level')
QOS_CHOICES = ('reliable', 'sensor_data')
_CFG_FIELDS = tuple(f.name for f in dataclasses.fields(EkfConfig))
_CFG_DEFAULTS = EkfConfig()


def _default(name):
    v = getattr(_CFG_DEFAULTS, name)
    return [float(x) for x in v] if isinstance(v, tuple) else v


USAGE = """\
usage: ekf_node --ros-args [--params-file ekf_node.yaml] [-p NAME:=VALUE ...] [-r FROM:=TO ...]

Loosely coupled 21-state GNSS/INS EKF: /imu/grafted (sensor_msgs/Imu) + /gnss/fix (NavSatFix)
-> /ekf/odometry (nav_msgs/Odometry, map = ENU at /datum, body FLU) at every IMU sample and
/ekf/fix (NavSatFix); after the input's end of stream the RTS-smoothed /ekf/smoothed; then
<topic>/eos markers, counts, optional summary file, exit 0.  Replay (default): lossless
RELIABLE + KEEP_ALL, deterministic (inputs merged by stamp).  Live robot: -p live:=true
-p imu_qos:=sensor_data -p min_subscribers:=0 (see docs/ekf_node.md).

parameters (defaults in config/ekf_node.yaml):
  grade, grade_file, correlation_time   filter IMU model: built-in grade (navigation, tactical,
                        mems) or grade-file path (grade_file wins when set); correlation time [s]
                        of the Gauss-Markov states (0 = the grade's)
  lever_arm, imu_rate, gap_factor, cov_rate, gnss_sigma_ned, gate_probability, init_pos_std,
  init_vel_std, init_att_std, init_sensor_std_scale   filter parameters (config/ekf.yaml)
  smooth                run the RTS smoother and publish /ekf/smoothed (default true)
  init                  auto | reference | parameters | auto_level (default auto: reference once
                        /reference/odometry delivers a message, else parameters when init_position
                        is set, else auto_level)
  init_position         [lat_deg, lon_deg, h_m] of the IMU (init parameters)
  init_velocity_ned     [m/s] (init parameters; default 0)
  init_rpy_ned_deg      roll, pitch, yaw [deg] of FRD w.r.t. NED, yaw from north (init parameters)
  level_duration        [s] of IMU data averaged for levelling (auto_level; default 1)
  heading_min_speed     [m/s] GNSS speed giving the heading (auto_level; default 3)
  auto_vel_std, auto_att_std_deg   initial sigmas of the auto_level state
  datum                 [lat_deg, lon_deg, h_m] used when nobody publishes /datum
  child_frame_id        body frame of the outputs ('' = the IMU's frame_id)
  map_frame             frame of the pose (default map)
  gap_accel_change, gap_vel_sigma, gap_att_sigma   IMU gap model (BadInputConfig; docs/ekf_node.md)
  gate_reset_after      consecutive gated fixes before a gate reset (default 5; 0 = never)
  publish_fix           publish /ekf/fix (default true)
  live                  live input (no end-of-stream markers needed; default false)
  max_gnss_latency      [s] live: IMU samples wait at most this long (stamp time) for GNSS
  idle_timeout          [s] live: end of input after this long without IMU data (0 = never)
  imu_qos               reliable (default) | sensor_data (live, best effort)
  min_subscribers       subscriptions of /ekf/odometry and /ekf/smoothed to wait for (default 1)
  min_subscribers_fix   same for /ekf/fix (default 0)
  discovery_wait        [s] wait for /datum and /reference/odometry publishers (auto modes)
  publish_batch         messages converted at once (default 200; live: every pump)
  wait_timeout, ack_timeout  [s] (0 = forever)
  summary_file          JSON file with counts, initial state and timings ('' = off)
  progress_period       [s] between progress log lines (0 = off)
"""

#: node parameters: name -> (default, description).  EkfConfig fields take the dataclass defaults.
PARAMS: dict[str, tuple[Any, str]] = {
    'grade': ('navigation', 'filter IMU model: navigation | tactical | mems | grade-file path'),
    'grade_file': ('', 'grade YAML file (overrides grade when set)'),
    'correlation_time': (0.0, 'Gauss-Markov correlation time [s] (0 = the grade\'s, .inf = constant)'),
    **{f: (_default(f), f'EkfConfig.{f} (config/ekf.yaml)') for f in _CFG_FIELDS},
    'gap_accel_change': (list(BadInputConfig().gap_accel_change),
                         'IMU gaps: 1-sigma of half the acceleration change across a gap [m/s^2, N E D]'),
    'gap_vel_sigma': (BadInputConfig().gap_vel_sigma, 'IMU gaps: velocity error sigma after a 1-s gap [m/s]'),
    'gap_att_sigma': (BadInputConfig().gap_att_sigma, 'IMU gaps: level-attitude error sigma after a 1-s gap [rad]'),
    'gate_reset_after': (BadInputConfig().gate_reset_after,
                         'consecutive gated fixes before the next one is used with inflated covariance (0 = never)'),
    'smooth': (True, 'run the RTS smoother and publish /ekf/smoothed'),
    'init': ('auto', 'initial state: auto | reference | parameters | auto_level'),
    'init_position': ([], '[lat_deg, lon_deg, h_m] of the IMU point (init parameters)'),
    'init_velocity_ned': ([0.0, 0.0, 0.0], 'initial NED velocity [m/s] (init parameters)'),
    'init_rpy_ned_deg': ([0.0, 0.0, 0.0], 'initial roll, pitch, yaw [deg], FRD w.r.t. NED'),
    'level_duration': (1.0, 'IMU data averaged for levelling [s] (auto_level)'),
    'heading_min_speed': (3.0, 'GNSS speed that gives the heading [m/s] (auto_level)'),
    'auto_vel_std': (0.5, 'initial velocity sigma [m/s] (auto_level)'),
    'auto_att_std_deg': ([1.0, 1.0, 2.0], 'initial roll, pitch, yaw sigma [deg] (auto_level)'),
    'datum': ([], '[lat_deg, lon_deg, h_m] when nobody publishes /datum (else the first fix)'),
    'child_frame_id': ('', "body frame of the outputs ('' = the IMU frame_id)"),
    'map_frame': ('map', 'frame of the output pose'),
    'publish_fix': (True, 'publish /ekf/fix'),
    'live': (False, 'live input: no end-of-stream markers needed'),
    'max_gnss_latency': (0.5, 'live: longest wait of an IMU sample for GNSS [s, stamp time]'),
    'idle_timeout': (0.0, 'live: end of input after this many s without IMU (0 = never)'),
    'imu_qos': ('reliable', 'reliable (RELIABLE + KEEP_ALL) | sensor_data (BEST_EFFORT, live)'),
    'min_subscribers': (1, 'subscriptions of /ekf/odometry and /ekf/smoothed to wait for'),
    'min_subscribers_fix': (0, 'subscriptions of /ekf/fix to wait for'),
    'discovery_wait': (2.0, 'seconds to wait for /datum and /reference/odometry publishers'),
    'publish_batch': (200, 'output messages converted at once'),
    'wait_timeout': (0.0, 'seconds to wait for subscribers (0 = forever)'),
    'ack_timeout': (0.0, 'seconds to wait for acknowledgements (0 = forever)'),
    'summary_file': ('', 'JSON summary file ("" = off)'),
    'progress_period': (10.0, 'seconds between progress log lines (0 = off)'),
}

TOPIC_IMU = '/imu/grafted'
TOPIC_GNSS = '/gnss/fix'
TOPIC_REF = '/reference/odometry'
TOPIC_DATUM = '/datum'
TOPIC_ODOM = '/ekf/odometry'
TOPIC_FIX = '/ekf/fix'
TOPIC_SMOOTHED = '/ekf/smoothed'


class ConfigError(ValueError):
    """Invalid node parameters (one line naming the parameter)."""


class StreamError(RuntimeError):
    """The input cannot be processed (one line naming the topic); raised at the end of the input."""


# =================================================================================================
# CDR codecs (plain CDR, XCDR1 as Fast DDS sends it; alignment relative to the 4-byte header)
# =================================================================================================
class MalformedMessage(ValueError):
    pass


_IMU_BODY = struct.Struct('<4d9d3d9d3d')      # orientation, its covariance, rate, cov, accel
_IMU_BODY_BE = struct.Struct('>4d9d3d9d3d')
_HDR = {1: struct.Struct('<iII'), 0: struct.Struct('>iII')}


def decode_imu(raw):
    """A serialized sensor_msgs/Imu -> ``(stamp_ns, frame_id, orientation_xyzw (4), orientation
    covariance[0], angular_velocity (3), linear_acceleration (3))`` as Python floats.

    Plain CDR little or big endian; raises ``MalformedMessage`` (one line) for anything else."""
    n = len(raw)
    if n < 20 or raw[0] != 0 or raw[1] not in (0, 1):
        raise MalformedMessage(f'{n} bytes, not a plain-CDR sensor_msgs/Imu')
    e = raw[1]
    sec, nsec, slen = _HDR[e].unpack_from(raw, 4)
    if slen < 1 or 16 + slen > n or raw[15 + slen] != 0 or nsec >= NS:
        raise MalformedMessage(f'bad header (frame_id length {slen}, nanosec {nsec}, {n} bytes)')
    base = 4 + ((12 + slen + 7) & ~7)
    if base + 296 > n:
        raise MalformedMessage(f'{n} bytes, expected {base + 296} for a sensor_msgs/Imu')
    v = (_IMU_BODY if e == 1 else _IMU_BODY_BE).unpack_from(raw, base)
    frame = bytes(raw[16:15 + slen]).decode('utf-8', 'replace')
    return sec * NS + nsec, frame, v[0:4], v[4], v[13:16], v[25:28]


def _set_path(msg, path, value):
    keys = path.split('.')
    for k in keys[:-1]:
        msg = getattr(msg, k)
    setattr(msg, keys[-1], value)


class CdrTemplate:
    """Fast encoder of many messages of one type whose strings and integers are fixed.

    ``msg``: a message instance with the fixed content (frame ids, constant fields); ``fields``:
    ``{name: (path, n)}`` float64 leaves (n = 1) or fixed float64 arrays (n > 1); ``serialize`` /
    ``deserialize``: rclpy's ``serialize_message`` / ``deserialize_message``.  The byte offsets are
    found by serializing the template with unique sentinel values, so the layout is the serializer's
    own.  Alignment padding (left uninitialised by the serializer) is found by flipping each other
    byte and deserializing: a byte whose change leaves the message equal is padding, and is zeroed,
    so the output is byte-for-byte reproducible.  ``encode(stamps_ns, **values)`` -> list of
    ``bytes`` in the 4-byte padded wire form.  The header stamp is at bytes 4..12.
    """

    def __init__(self, msg, fields, serialize, deserialize):
        rng = np.random.default_rng(20240607)
        sent = {}
        for name, (path, n) in fields.items():
            vals = rng.uniform(1.0, 2.0, n) * 1e-200
            sent[name] = vals
            _set_path(msg, path, float(vals[0]) if n == 1 else [float(x) for x in vals])
        raw = bytes(serialize(msg))
        if raw[:4] != b'\x00\x01\x00\x00':
            raise RuntimeError(f'unexpected CDR encapsulation {raw[:4]!r}')
        offs = {}
        for name, vals in sent.items():
            o = [raw.find(struct.pack('<d', v)) for v in vals]
            if min(o) < 0 or any(b - a != 8 for a, b in zip(o, o[1:])):
                raise RuntimeError(f'CdrTemplate: cannot locate field {name}')
            offs[name] = (o[0], len(vals))
        known = np.zeros(len(raw), bool)
        known[:12] = True                                    # encapsulation, stamp
        for o, n in offs.values():
            known[o:o + 8 * n] = True
        ref = deserialize(raw, type(msg))
        buf = bytearray(raw)
        for i in np.flatnonzero(~known):
            b = bytearray(raw)
            b[i] ^= 0xFF
            try:
                same = deserialize(bytes(b), type(msg)) == ref
            except Exception:  # noqa: BLE001 - a byte that breaks decoding is content
                same = False
            if same:
                buf[i] = 0
        for o, n in offs.values():
            buf[o:o + 8 * n] = bytes(8 * n)
        size = (len(buf) + 3) & ~3
        self.size = size
        self.template = np.zeros(size, np.uint8)
        self.template[:len(buf)] = np.frombuffer(bytes(buf), np.uint8)
        names = ['sec', 'nsec'] + list(offs)
        formats = ['<i4', '<u4'] + [('<f8', (n,)) if n > 1 else '<f8' for _o, n in offs.values()]
        offsets = [4, 8] + [o for o, _n in offs.values()]
        self.dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': size})
        self.fields = {k: n for k, (_o, n) in offs.items()}

    def encode(self, stamps_ns, **values):
        st = np.asarray(stamps_ns, dtype=np.int64)
        n = st.shape[0]
        out = np.empty(n, dtype=self.dtype)
        out.view(np.uint8).reshape(n, self.size)[:] = self.template
        out['sec'] = st // NS
        out['nsec'] = st % NS
        for k, v in values.items():
            out[k] = v
        b = out.tobytes()
        s = self.size
        return [b[i:i + s] for i in range(0, n * s, s)]


def odometry_template(serialize, deserialize, odometry_cls, frame_id, child_frame_id):
    m = odometry_cls()
    m.header.frame_id = frame_id
    m.child_frame_id = child_frame_id
    f = {'pos': ('pose.pose.position.x', 1), 'pos_y': ('pose.pose.position.y', 1),
         'pos_z': ('pose.pose.position.z', 1), 'qx': ('pose.pose.orientation.x', 1),
         'qy': ('pose.pose.orientation.y', 1), 'qz': ('pose.pose.orientation.z', 1),
         'qw': ('pose.pose.orientation.w', 1), 'pose_cov': ('pose.covariance', 36),
         'vx': ('twist.twist.linear.x', 1), 'vy': ('twist.twist.linear.y', 1), 'vz': ('twist.twist.linear.z', 1),
         'wx': ('twist.twist.angular.x', 1), 'wy': ('twist.twist.angular.y', 1),
         'wz': ('twist.twist.angular.z', 1), 'twist_cov': ('twist.covariance', 36)}
    return CdrTemplate(m, f, serialize, deserialize)


def navsatfix_template(serialize, deserialize, navsatfix_cls, frame_id):
    m = navsatfix_cls()
    m.header.frame_id = frame_id
    m.status.status = 0          # STATUS_FIX
    m.status.service = 1         # SERVICE_GPS
    m.position_covariance_type = 2   # COVARIANCE_TYPE_DIAGONAL_KNOWN
    return CdrTemplate(m, {'lat': ('latitude', 1), 'lon': ('longitude', 1), 'alt': ('altitude', 1),
                           'cov': ('position_covariance', 9)}, serialize, deserialize)


def encode_odometry(tmpl, stamps_ns, ros):
    p, q, v, w = ros['position'], ros['orientation'], ros['twist_linear'], ros['twist_angular']
    return tmpl.encode(stamps_ns, pos=p[:, 0], pos_y=p[:, 1], pos_z=p[:, 2], qx=q[:, 0], qy=q[:, 1],
                       qz=q[:, 2], qw=q[:, 3], pose_cov=ros['pose_covariance'].reshape(-1, 36),
                       vx=v[:, 0], vy=v[:, 1], vz=v[:, 2], wx=w[:, 0], wy=w[:, 1], wz=w[:, 2],
                       twist_cov=ros['twist_covariance'].reshape(-1, 36))


def encode_navsatfix(tmpl, stamps_ns, ros):
    return tmpl.encode(stamps_ns, lat=ros['lat_deg'], lon=ros['lon_deg'], alt=ros['alt'],
                       cov=ros['position_covariance'].reshape(-1, 9))


# =================================================================================================
# the boundary conversion of a solution (NED/FRD inside -> map ENU / body FLU), via frames
# =================================================================================================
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
    pos, q, v_body = frames.odometry_pose_twist(lat, lon, h, v_ned, q_nb, datum)
    w_in = earth.earth_rate_ned(lat) + earth.transport_rate_ned(lat, h, v_ned)
    q_bn = att.quat_conj(q_nb)
    w_nb = np.asarray(gyro_flu, dtype=np.float64) - frames.frd_to_flu(att.quat_rotate(q_bn, w_in))
    idx = np.arange(3)
    p6 = np.zeros((n, 6, 6))
    p6[:, idx, idx] = std[:, 0:3] ** 2
    p6[:, idx + 3, idx + 3] = std[:, 6:9] ** 2
    pose_cov = frames.cov_ned_to_enu(p6)
    c_bn = att.quat_to_dcm(q_bn)
    pv = np.zeros((n, 3, 3))
    pv[:, idx, idx] = std[:, 3:6] ** 2
    pv_b = frames.cov_frd_to_flu(c_bn @ pv @ np.swapaxes(c_bn, -1, -2))
    tw = np.zeros((n, 6, 6))
    tw[:, :3, :3] = pv_b
    tw[:, idx + 3, idx + 3] = np.asarray(rate_var, dtype=np.float64)
    return {'position': pos, 'orientation': q, 'pose_covariance': pose_cov, 'twist_linear': v_body,
            'twist_angular': w_nb, 'twist_covariance': tw, 'lat_deg': np.degrees(lat),
            'lon_deg': np.degrees(lon), 'alt': h, 'position_covariance': pose_cov[:, :3, :3]}


# =================================================================================================
# initial state
# =================================================================================================
def level(f_frd):
    """Roll and pitch [rad] (NED/FRD) from the mean specific force of a static IMU, FRD [m/s^2]:
    at rest ``f = C_bn (0, 0, -g)``, so roll = atan2(-f_y, -f_z), pitch = atan2(f_x, |(f_y, f_z)|)."""
    fx, fy, fz = (float(x) for x in f_frd)
    return math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz))


@dataclasses.dataclass
class Fix:
    ns: int
    lat: float           # rad
    lon: float           # rad
    h: float
    cov_ned: Any         # (3, 3) or None (unknown: filter fallback)


@dataclasses.dataclass
class ImuSample:
    ns: int
    gyro: tuple          # FLU mean rates
    acc: tuple
    q_xyzw: tuple        # orientation field
    q_cov0: float        # orientation_covariance[0] (-1: not provided)


class Initialiser:
    """Decides the initial state (docs/ekf_node.md, "Initialisation").

    ``mode``: 'reference' -- the first message of the reference topic (pose in map ENU at the datum,
    orientation FLU w.r.t. ENU, twist in body FLU), at its stamp; 'parameters' -- ``position``
    (lat, lon [rad], h), ``v_ned``, ``rpy`` (NED/FRD) at the first IMU sample; 'auto_level' --
    roll/pitch from the mean specific force over the first ``level_duration`` s of IMU data (the
    vehicle at rest), heading from the IMU's orientation field when it carries one (then at the
    first IMU sample, at rest, position from the first GNSS fix), else from the GNSS course of the
    first pair of consecutive fixes whose horizontal speed is at least ``heading_min_speed`` (then
    at the later fix's stamp with the velocity of that pair).  The antenna lever arm is removed
    from GNSS positions with the chosen attitude.
    """

    def __init__(self, mode, config: EkfConfig, position=None, v_ned=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0),
                 level_duration=1.0, heading_min_speed=3.0, auto_vel_std=0.5,
                 auto_att_std=(math.radians(1.0), math.radians(1.0), math.radians(2.0))):
        if mode not in ('reference', 'parameters', 'auto_level'):
            raise ConfigError(f'parameter init: unknown mode {mode!r}: valid values are {", ".join(INIT_MODES)}')
        self.mode = mode
        self.config = config
        self.position = position
        self.v_ned = tuple(float(x) for x in v_ned)
        self.rpy = tuple(float(x) for x in rpy)
        self.level_duration = float(level_duration)
        self.heading_min_speed = float(heading_min_speed)
        self.auto_vel_std = float(auto_vel_std)
        self.auto_att_std = tuple(float(x) for x in auto_att_std)
        self.description = ''
        self.info = {}
        self.warnings = []
        self._level = None               # (roll, pitch, first stamp, yaw of the orientation field or None)
        self._scan = 0                   # fixes examined for the course

    # each returns (InitialState with t in ns (int) in field t, or None to wait)
    def from_reference(self, ref, datum):
        """``ref``: (ns, position ENU (3), q_xyzw (4), v_body_flu (3))."""
        ns, p, q, v = ref
        lat, lon, h = frames.map_to_geodetic(np.asarray(p, float), datum)
        q_nb = frames.map_ros_to_q_nb(np.asarray(q, float), lat, lon, datum)
        v_ned = frames.body_flu_velocity_to_ned(np.asarray(v, float), q_nb)
        self.description = f'reference message at stamp {ns} ns'
        return ns, InitialState(float(lat), float(lon), float(h), tuple(map(float, v_ned)),
                                tuple(map(float, q_nb)))

    def from_parameters(self, first_ns):
        lat, lon, h = self.position
        q = att.euler_to_quat(np.asarray(self.rpy, float))
        self.description = (f'parameters init_position/init_velocity_ned/init_rpy_ned_deg at the first '
                            f'IMU sample (stamp {first_ns} ns)')
        return first_ns, InitialState(lat, lon, h, self.v_ned, tuple(map(float, q)))

    def _imu_position(self, fix, q_nb):
        """IMU point from an antenna fix: antenna - C_nb lever (NED)."""
        off = att.quat_rotate(q_nb, np.asarray(self.config.lever_arm, float))
        lat, lon, h = earth.ned_to_geodetic(-off, fix.lat, fix.lon, fix.h)
        return float(lat), float(lon), float(h)

    def _pos_std(self, fix):
        if fix.cov_ned is not None:
            d = np.diag(np.asarray(fix.cov_ned, float))
            if np.all(np.isfinite(d)) and np.all(d > 0):
                return tuple(map(float, np.sqrt(d)))
        return tuple(self.config.gnss_sigma_ned)

    def _levelling(self, imu, imu_done):
        """Roll, pitch from the first ``level_duration`` s of IMU data (computed once)."""
        t0 = imu[0].ns
        t_end = t0 + round(self.level_duration * NS)
        if imu[-1].ns <= t_end and not imu_done:
            return None
        win = list(itertools.takewhile(lambda s: s.ns <= t_end, imu))
        acc = np.array([s.acc for s in win if all(map(math.isfinite, s.acc))], dtype=np.float64).reshape(-1, 3)
        gyr = np.array([s.gyro for s in win if all(map(math.isfinite, s.gyro))], dtype=np.float64).reshape(-1, 3)
        if acc.shape[0] == 0:
            raise StreamError(f'init auto_level: no finite IMU sample in the first {self.level_duration:g} s')
        roll, pitch = level(frames.flu_to_frd(acc.mean(axis=0)))
        f_std = float(np.std(np.linalg.norm(acc, axis=1)))
        w_mean = float(np.linalg.norm(gyr.mean(axis=0))) if gyr.shape[0] else 0.0
        if f_std > 0.3 or w_mean > math.radians(3.0):
            self.warnings.append(f'init auto_level: the IMU does not look static in the first '
                                 f'{self.level_duration:g} s (specific force std {f_std:.3f} m/s^2, mean '
                                 f'rate {math.degrees(w_mean):.2f} deg/s): roll/pitch may be off')
        s0 = imu[0]
        qn = math.sqrt(sum(x * x for x in s0.q_xyzw))
        has_q = s0.q_cov0 != -1.0 and all(map(math.isfinite, s0.q_xyzw)) and abs(qn - 1.0) < 1e-3
        yaw = float(att.quat_to_euler(frames.ros_to_q_nb(np.asarray(s0.q_xyzw, float)))[2]) if has_q else None
        self.info = {'roll_deg': math.degrees(roll), 'pitch_deg': math.degrees(pitch),
                     'level_samples': int(acc.shape[0]), 'specific_force_std': f_std}
        return roll, pitch, t0, yaw

    def auto_level(self, imu, fixes, imu_done, gnss_done):
        """``imu``: ImuSample sequence from the first sample on; ``fixes``: valid Fix sequence in
        arrival order.  Returns (ns, InitialState) or None (wait for more data); raises StreamError
        when the ended input cannot give an initial state."""
        if self._level is None:
            if not imu:
                return None
            self._level = self._levelling(imu, imu_done)
            if self._level is None:
                return None
        roll, pitch, t0, yaw = self._level
        vs = self.auto_vel_std
        if yaw is not None:
            if not fixes:
                if gnss_done:
                    raise StreamError('init auto_level: no GNSS fix for the initial position')
                return None
            q = att.euler_to_quat(np.array([roll, pitch, yaw]))
            lat, lon, h = self._imu_position(fixes[0], q)
            self.info.update(heading='imu_orientation', yaw_deg=math.degrees(yaw))
            self.description = (f'auto_level: levelled over {self.level_duration:g} s, heading from the '
                                f'IMU orientation, position of the fix at {fixes[0].ns} ns, at rest, at '
                                f'the first IMU sample ({t0} ns)')
            return t0, InitialState(lat, lon, h, (0.0, 0.0, 0.0), tuple(map(float, q)),
                                    pos_std=self._pos_std(fixes[0]), vel_std=(vs, vs, vs),
                                    att_std=self.auto_att_std)
        while self._scan + 1 < len(fixes):
            a, b = fixes[self._scan], fixes[self._scan + 1]
            self._scan += 1
            dt = (b.ns - a.ns) / NS
            if not (0.0 < dt <= 5.0):
                continue
            v = earth.geodetic_to_ned(b.lat, b.lon, b.h, a.lat, a.lon, a.h) / dt
            speed = math.hypot(v[0], v[1])
            if speed < self.heading_min_speed:
                continue
            yaw = math.atan2(v[1], v[0])     # course of the chord (less noisy than the 3-point form)
            if self._scan >= 2:
                # velocity at the later fix from three equally spaced fixes: second-order backward
                # difference, exact for a constant acceleration (the chord's mean lags by dt / 2)
                z = fixes[self._scan - 2]
                if abs((a.ns - z.ns) - (b.ns - a.ns)) <= 1e-3 * (b.ns - a.ns):
                    dz = earth.geodetic_to_ned(z.lat, z.lon, z.h, a.lat, a.lon, a.h)
                    v = (3.0 * v * dt + dz) / (2.0 * dt)
            q = att.euler_to_quat(np.array([roll, pitch, yaw]))
            lat, lon, h = self._imu_position(b, q)
            self.info.update(heading='gnss_course', yaw_deg=math.degrees(yaw), speed=speed, fix_ns=b.ns)
            self.description = (f'auto_level: levelled over {self.level_duration:g} s, heading from the '
                                f'GNSS course at {speed:.1f} m/s between the fixes at {a.ns} and {b.ns} ns, '
                                f'at the later fix')
            return b.ns, InitialState(lat, lon, h, tuple(map(float, v)), tuple(map(float, q)),
                                      pos_std=self._pos_std(b), vel_std=(vs, vs, vs), att_std=self.auto_att_std)
        if gnss_done and imu_done:
            raise StreamError(f'init auto_level: the IMU has no orientation and the GNSS speed never reached '
                              f'heading_min_speed = {self.heading_min_speed:g} m/s: no heading')
        return None


# =================================================================================================
# the stream: buffering, release rule, filter, output rows
# =================================================================================================
#: output row columns (float64): lat, lon, h, v_ned (3), q_nb (4), std (9), gyro_flu (3)
R_LAT, R_V, R_Q, R_STD, R_GYRO, W_ROW = 0, 3, 6, 10, 19, 22


class EkfStream:
    """The node's processing without ROS: feed messages in any arrival order that keeps each
    topic's order, call ``pump()``; processed samples come out of ``take_rows()``.

    ``on_imu(ImuSample)``, ``on_gnss(ns, lat_deg, lon_deg, h, cov_enu (9), cov_type, status)``,
    ``on_reference(ns, pos_enu, q_xyzw, v_flu)``, ``set_datum(lat_deg, lon_deg, h, source)``,
    ``imu_complete()``, ``gnss_complete()``, ``reference_complete(count)``;
    ``finish()`` at the end of the input, then ``smoothed_rows()``.
    """

    def __init__(self, imu_model: ImuModel, config: EkfConfig, initialiser: Initialiser | None,
                 live=False, max_gnss_latency=0.5, datum_fallback=None, log=None, bad_input=None):
        self.imu_model = imu_model
        self.config = config
        self.bad_input = BadInputConfig() if bad_input is None else bad_input
        self.init = initialiser          # None: mode 'auto' not decided yet (see decide_init)
        self.live = bool(live)
        self.max_latency_ns = round(float(max_gnss_latency) * NS)
        self.datum_fallback = datum_fallback      # (lat, lon [rad], h) or None: first valid fix
        self.log = log or logging.getLogger('gnss_ins_ekf.ekf_node')
        self.datum = None
        self.datum_source = None
        self.datum_from_fix = False      # no /datum: the first valid fix gives it
        self.base_ns = None
        self.filter = None
        self.init_ns = None
        self.init_t_ns = None            # explicit initial time (reference, auto_level), else None
        self.init_state = None
        self.imu_q: collections.deque = collections.deque()
        self.fixes_pending = []          # fixes received before the filter exists
        self.fixes_seen = []             # for auto_level (valid fixes, arrival order)
        self.gnss_wm = -1                # newest fix stamp received
        self.imu_newest = -1
        self.gnss_done = False
        self.imu_done = False
        self.ref_first = None
        self.ref_done = False
        self.ref_count = 0
        self.prev_ns = None              # stamp of the last accepted IMU sample
        self.dt_first = 1.0 / config.imu_rate
        # counts
        self.n_imu = 0
        self.n_gnss = 0
        self.node_rej = {'imu': collections.Counter(), 'gnss': collections.Counter()}
        self._warned = set()
        # output rows: current block + all processed stamps and gyro (for the smoother)
        self._rows = []           # blocks (n, W_ROW) not yet taken, with their stamps
        self._row_ns = []
        self._n_pending = 0
        self._all_ns = []
        self._all_gyro = []
        self.forward = None
        self.smoothed = None
        self.fatal = None
        ref = max(1.0 / config.imu_rate, 1e-3)
        self.rate_var = imu_model.gyro_arw ** 2 / ref + imu_model.gyro_bias ** 2

    # --- warnings once ----------------------------------------------------------------------------
    def _warn_once(self, key, msg):
        if key not in self._warned:
            self._warned.add(key)
            self.log.warning(f'{msg} (reported once; see counts)')

    # --- inputs -------------------------------------------------------------------------------------
    def set_datum(self, lat_deg, lon_deg, h, source):
        if self.datum is not None:
            return
        vals = (float(lat_deg), float(lon_deg), float(h))
        if not all(map(math.isfinite, vals)) or abs(vals[0]) > 90 or abs(vals[1]) > 360:
            raise StreamError(f'{source}: invalid datum {vals}')
        self.datum = (math.radians(vals[0]), math.radians(vals[1]), vals[2])
        self.datum_source = source

    def use_datum_fallback(self):
        """Nobody publishes /datum: the parameter, else the first valid fix (now or when it comes)."""
        if self.datum is None and self.datum_fallback is not None:
            lat, lon, h = self.datum_fallback
            self.set_datum(math.degrees(lat), math.degrees(lon), h, 'parameter datum')
        self.datum_from_fix = True
        if self.datum is None and self.fixes_seen:
            f = self.fixes_seen[0]
            self.set_datum(math.degrees(f.lat), math.degrees(f.lon), f.h, f'first valid fix (stamp {f.ns} ns)')

    def on_imu(self, s: ImuSample):
        self.n_imu += 1
        if self.base_ns is None:
            self.base_ns = (s.ns // NS) * NS
        if s.ns > self.imu_newest:
            self.imu_newest = s.ns
        self.imu_q.append(s)

    def on_gnss(self, ns, lat_deg, lon_deg, h, cov_enu, cov_type, status):
        self.n_gnss += 1
        if ns > self.gnss_wm:
            self.gnss_wm = ns
        if status < 0:
            self.node_rej['gnss']['no_fix'] += 1
            self._warn_once('nofix', f'{TOPIC_GNSS}: fix at stamp {ns} ns has status {status} (no fix): rejected')
            return
        cov = None
        if cov_type > 0:
            c = np.asarray(cov_enu, dtype=np.float64).reshape(3, 3)
            cov = frames.cov_enu_to_ned(c)           # the filter checks it (fallback + warning if not PD)
        else:
            self._warn_once('cov0', f'{TOPIC_GNSS}: fix at stamp {ns} ns has position_covariance_type 0 '
                                    f'(unknown): using gnss_sigma_ned = {list(self.config.gnss_sigma_ned)} m')
        fx = Fix(ns, math.radians(lat_deg), math.radians(lon_deg), float(h), cov)
        if all(map(math.isfinite, (fx.lat, fx.lon, fx.h))):
            if self.filter is None:
                self.fixes_seen.append(fx)
            if self.datum is None and self.datum_from_fix:
                self.set_datum(lat_deg, lon_deg, h, f'first valid fix (stamp {ns} ns)')
        if self.filter is None:
            self.fixes_pending.append(fx)
        else:
            self._add_fix(fx)

    def on_reference(self, ns, pos_enu, q_xyzw, v_flu):
        self.ref_count += 1
        if self.ref_first is None:
            self.ref_first = (ns, tuple(pos_enu), tuple(q_xyzw), tuple(v_flu))

    def imu_complete(self):
        self.imu_done = True

    def gnss_complete(self):
        self.gnss_done = True

    def reference_complete(self):
        self.ref_done = True

    def reject_imu(self, reason, detail):
        """A message the node could not decode (counted as received and rejected)."""
        self.n_imu += 1
        self.node_rej['imu'][reason] += 1
        self._warn_once(f'imu_{reason}', f'{TOPIC_IMU}: {detail}: rejected')

    def reject_gnss(self, reason, detail):
        self.n_gnss += 1
        self.node_rej['gnss'][reason] += 1
        self._warn_once(f'gnss_{reason}', f'{TOPIC_GNSS}: {detail}: rejected')

    # --- decisions ----------------------------------------------------------------------------------
    def decide_init(self, initialiser):
        if self.init is None:
            self.init = initialiser

    def _t(self, ns):
        return (ns - self.base_ns) / NS

    def _try_start(self):
        """Create the filter once the datum and the initial state are known."""
        if self.filter is not None or self.init is None or self.datum is None or self.base_ns is None:
            return False
        ini = self.init
        if ini.mode == 'reference':
            if self.ref_first is None:
                if self.ref_done:
                    raise StreamError(f'init reference: {TOPIC_REF} ended without a message')
                return False
            ns, st = ini.from_reference(self.ref_first, self.datum)
        elif ini.mode == 'parameters':
            ns, st = ini.from_parameters(self.imu_q[0].ns if self.imu_q else self.base_ns)
            st = dataclasses.replace(st, t=None)
        else:
            try:
                r = ini.auto_level(self.imu_q, self.fixes_seen, self.imu_done, self.gnss_done)
            finally:
                for w in ini.warnings:
                    self.log.warning(w)
                ini.warnings.clear()
            if r is None:
                return False
            ns, st = r
        if ini.mode != 'parameters':
            st = dataclasses.replace(st, t=self._t(ns))
            self.init_t_ns = ns
        self.init_ns = ns
        self.init_state = st
        self.filter = GnssInsEkf(self.imu_model, st, self.config, bad_input=self.bad_input)
        self.fixes_seen = []
        for fx in self.fixes_pending:
            self._add_fix(fx)
        self.fixes_pending = []
        return True

    def _add_fix(self, fx):
        self.filter.add_gnss(self._t(fx.ns), fx.lat, fx.lon, fx.h, fx.cov_ned)

    # --- processing -----------------------------------------------------------------------------------
    def _releasable(self, ns):
        if self.gnss_done or self.gnss_wm > ns:
            return True
        return self.live and (self.imu_done or self.imu_newest - ns >= self.max_latency_ns)

    def pump(self, max_samples=None):
        """Process the IMU samples the release rule allows (at most ``max_samples``); returns the
        number taken from the queue."""
        if self.filter is None:
            if not self._try_start():
                return 0
        f = self.filter
        q = self.imu_q
        rows = self._rows
        row_ns = self._row_ns
        base = self.base_ns
        kmax = len(q) if max_samples is None else min(max_samples, len(q))
        batch = []
        while len(batch) < kmax and self._releasable(q[0].ns):
            batch.append(q.popleft())
        if not batch:
            return 0
        k = len(batch)
        stamps = np.fromiter((s.ns for s in batch), dtype=np.int64, count=k)
        gyro = np.array([s.gyro for s in batch], dtype=np.float64).reshape(k, 3)
        acc = np.array([s.acc for s in batch], dtype=np.float64).reshape(k, 3)
        if (self.prev_ns is not None and stamps[0] > self.prev_ns and np.all(np.diff(stamps) > 0)
                and np.isfinite(gyro).all() and np.isfinite(acc).all()):
            # the common case, in one kernel call: the filter has started, every sample is finite
            # and after its predecessor, so the filter accepts every one (one output row each)
            dts = np.diff(stamps, prepend=np.int64(self.prev_ns)) / NS
            dth, dvl = frames.ros_imu_to_increments(gyro, acc, dts)
            n0 = f.n_processed
            f.add_imu_arrays((stamps - base) / NS, dth, dvl)
            if f.n_processed - n0 != k:
                raise StreamError(f'internal: the filter accepted {f.n_processed - n0} of {k} samples '
                                  'that it should all accept')
            self.prev_ns = int(stamps[-1])
            rows.append(self._to_rows(f.last_rows(k), gyro))
            row_ns.append(stamps)
            self._n_pending += k
            return k
        # sample by sample (the first samples, rejections): the interval of a sample depends on
        # which of its predecessors the filter accepted.  Intervals are predicted on the assumption
        # that every finite sample is accepted, so that the boundary conversion runs once; a sample
        # whose actual previous accepted stamp differs from the prediction is converted on its own
        prev_pred = []
        p = self.prev_ns
        for s in batch:
            prev_pred.append(p)
            if all(map(math.isfinite, s.gyro)) and all(map(math.isfinite, s.acc)) and (p is None or s.ns > p):
                p = s.ns
        dts = np.array([self._dt(s.ns, pp) for s, pp in zip(batch, prev_pred)])
        dth_all, dvl_all = frames.ros_imu_to_increments(gyro, acc, dts)
        for j, s in enumerate(batch):
            if self.prev_ns == prev_pred[j]:
                dth, dvl = dth_all[j], dvl_all[j]
            else:
                dth, dvl = frames.ros_imu_to_increments(s.gyro, s.acc, self._dt(s.ns, self.prev_ns))
            if f.add_imu((int(stamps[j]) - base) / NS, dth, dvl):
                self.prev_ns = s.ns
                rows.append(self._to_rows(f.last_rows(1), gyro[j:j + 1]))
                row_ns.append(stamps[j:j + 1])
                self._n_pending += 1
        return k

    @staticmethod
    def _to_rows(out, gyro_flu):
        """Filter output rows (n, W_OUT) + the samples' gyro (FLU) -> the node's rows (n, W_ROW)."""
        rows = np.empty((out.shape[0], W_ROW))
        rows[:, R_LAT:R_LAT + 3] = out[:, O_NAV:O_NAV + 3]
        rows[:, R_V:R_V + 3] = out[:, O_NAV + 3:O_NAV + 6]
        rows[:, R_Q:R_Q + 4] = out[:, O_NAV + 6:O_NAV + 10]
        rows[:, R_STD:R_STD + 9] = out[:, O_STD:O_STD + 9]
        rows[:, R_GYRO:R_GYRO + 3] = gyro_flu
        return rows

    def _dt(self, ns, prev):
        """Interval [s] of a sample: from the last accepted sample; for the first accepted one the
        nominal 1 / imu_rate, or from the initial time when the initial state is older."""
        if prev is not None:
            return (ns - prev) / NS
        t0 = self.init_t_ns
        return (ns - t0) / NS if t0 is not None and ns > t0 else self.dt_first

    def has_work(self):
        """A sample could be processed now (or the filter could start)."""
        if self.filter is None:
            return bool(self.imu_q) and self.init is not None and self.datum is not None
        return bool(self.imu_q) and self._releasable(self.imu_q[0].ns)

    def pending_rows(self):
        return self._n_pending

    def take_rows(self):
        """(stamps_ns (N,), rows (N, W_ROW)) processed since the last call."""
        if not self._rows:
            return np.zeros(0, np.int64), np.zeros((0, W_ROW))
        ns = np.concatenate(self._row_ns)
        rows = np.concatenate(self._rows)
        self._rows, self._row_ns, self._n_pending = [], [], 0
        self._all_ns.append(ns)
        self._all_gyro.append(rows[:, R_GYRO:R_GYRO + 3].copy())
        return ns, rows

    def input_complete(self):
        """Non-live: every input stream has ended (eos counts reached)."""
        return self.imu_done and (self.gnss_done or self.live)

    def waiting_for(self):
        what = []
        if self.datum is None:
            what.append('datum')
        if self.init is None:
            what.append('init decision')
        elif self.filter is None:
            what.append(f'initial state ({self.init.mode})')
        if self.imu_q and self.filter is not None:
            what.append(f'{len(self.imu_q)} IMU samples held for GNSS')
        return ', '.join(what)

    def finish(self):
        """End of the input: process everything, close the filter.  Raises StreamError when no
        initial state could be made (after counting everything as rejected)."""
        self.imu_done = True
        self.gnss_done = True
        try:
            self.pump()
        except StreamError as err:
            self.fatal = str(err)
        if self.filter is None:
            if self.fatal is None:
                missing = 'datum' if self.datum is None else f'initial state ({self.init.mode if self.init else "auto"})'
                self.fatal = f'input ended before the {missing} was known'
            self.node_rej['imu']['no_initial_state'] += len(self.imu_q)
            self.node_rej['gnss']['no_initial_state'] += len(self.fixes_pending)
            self.imu_q.clear()
            self.fixes_pending = []
            return None
        self.forward = self.filter.finish()
        return self.forward

    def all_stamps(self):
        return np.concatenate(self._all_ns) if self._all_ns else np.zeros(0, np.int64)

    def smoothed_solution(self):
        self.smoothed = self.filter.smooth(with_cov=True)
        return self.smoothed

    def all_gyro(self):
        return np.concatenate(self._all_gyro) if self._all_gyro else np.zeros((0, 3))

    def to_ros(self, rows):
        return solution_to_ros(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, R_V:R_V + 3], rows[:, R_Q:R_Q + 4],
                               rows[:, R_STD:R_STD + 9], rows[:, R_GYRO:R_GYRO + 3], self.datum, self.rate_var)

    # --- counts -------------------------------------------------------------------------------------
    def counts(self):
        """IMU and GNSS: received = processed + rejected by reason (filter's and node's), plus gaps,
        covariance fallbacks and the filter's own counters."""
        c = self.filter.counts if self.filter is not None else {}
        imu_rej = collections.Counter(self.node_rej['imu'])
        for k, r in (('imu_rejected_nonfinite', 'nonfinite'), ('imu_rejected_nonpositive_dt', 'nonpositive_dt'),
                     ('imu_rejected_before_init', 'before_initial_state')):
            if c.get(k):
                imu_rej[r] += c[k]
        held = len(self.imu_q)
        if held:
            imu_rej['pending'] += held
        gnss_rej = collections.Counter(self.node_rej['gnss'])
        for k in ('gnss_gated', 'gnss_bad_innovation_cov', 'gnss_late', 'gnss_nonfinite', 'gnss_out_of_order',
                  'gnss_after_end', 'gnss_pending'):
            if c.get(k):
                gnss_rej[k[5:]] += c[k]
        if self.filter is None and self.fixes_pending:
            gnss_rej['pending'] += len(self.fixes_pending)
        return {
            'imu': {'received': self.n_imu, 'processed': int(c.get('imu_processed', 0)),
                    'rejected': int(sum(imu_rej.values())), 'rejected_by_reason': dict(imu_rej),
                    'gaps': int(c.get('imu_gaps', 0)),
                    'gaps_list': [[float(a), float(b)] for a, b in
                                  (self.filter.gaps if self.filter is not None else [])]},
            'gnss': {'received': self.n_gnss, 'processed': int(c.get('gnss_used', 0)),
                     'rejected': int(sum(gnss_rej.values())), 'rejected_by_reason': dict(gnss_rej),
                     'covariance_fallback': int(c.get('gnss_cov_fallback', 0))},
            'reference': {'received': self.ref_count, 'used_for_init': int(self.init is not None and
                                                                            self.init.mode == 'reference'
                                                                            and self.filter is not None)},
            'filter': c,
        }


def warm_up(imu_model, config):
    """Run the filter and smoother once on a few samples so that the compiled kernels are loaded
    (numba cache) before any subscription exists: a node that stalls for a second while its
    RELIABLE KEEP_ALL inputs pile up would make their publishers block."""
    f = GnssInsEkf(imu_model, InitialState(0.5, 2.0, 10.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)), config,
                   expected_samples=16)
    dt = 1.0 / config.imu_rate
    g = earth.gravity(0.5, 10.0) * dt
    f.add_gnss(dt, 0.5, 2.0, 10.0, None)
    for i in range(4):
        f.add_imu(i * dt, (0.0, 0.0, 0.0), (0.0, 0.0, -g))
        f.last
    f.finish()
    f.smooth(with_cov=True)


def counts_line(c):
    parts = []
    for k in ('imu', 'gnss'):
        d = c[k]
        why = ', '.join(f'{r} {n}' for r, n in sorted(d['rejected_by_reason'].items()))
        s = f'{k.upper()} received {d["received"]} = processed {d["processed"]} + rejected {d["rejected"]}'
        if why:
            s += f' ({why})'
        if k == 'imu':
            s += f', gaps {d["gaps"]}'
        else:
            s += f', covariance fallback {d["covariance_fallback"]}'
        parts.append(s)
    return '; '.join(parts)


# =================================================================================================
# parameters
# =================================================================================================
def _num(name, v, lo=None, allow_inf=False, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f'parameter {name}: expected a number, got {v!r}')
    if integer and not isinstance(v, int):
        raise ConfigError(f'parameter {name}: expected an integer, got {v!r}')
    if math.isnan(v) or (math.isinf(v) and not allow_inf) or (lo is not None and v < lo):
        raise ConfigError(f'parameter {name}: expected a finite number >= {lo}, got {v!r}')
    return v


def _vec(name, v, n=3, allow_empty=False):
    if v is None or (isinstance(v, (list, tuple)) and len(v) == 0):
        if allow_empty:
            return None
        raise ConfigError(f'parameter {name}: expected {n} numbers, got {v!r}')
    if isinstance(v, (str, bytes)) or not hasattr(v, '__len__') or len(v) != n or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v):
        raise ConfigError(f'parameter {name}: expected {n} finite numbers, got {v!r}')
    return tuple(float(x) for x in v)


def load_imu_model(grade, grade_file, correlation_time):
    """The filter's ImuModel from a grade name or file (graft_imu.grades when installed)."""
    spec = (grade_file or '').strip() or (grade or '').strip()
    which = 'grade_file' if (grade_file or '').strip() else 'grade'
    if not spec:
        raise ConfigError('parameter grade: required (navigation, tactical, mems or a grade-file path)')
    tau = float(correlation_time) if correlation_time else None
    try:
        from graft_imu.grades import GradeError, load_grade
    except ImportError:
        if spec in ('navigation', 'tactical', 'mems'):
            return ImuModel.table3(spec, 3600.0 if tau is None else tau)
        raise ConfigError(f'parameter {which}: {spec}: grade files need the graft_imu package') from None
    try:
        g = load_grade(spec, tau)
    except GradeError as err:
        raise ConfigError(f'parameter {which}: {err}') from None
    return ImuModel.from_grade(g)


def check_params(p: dict) -> dict:
    """Validate the node parameters (``None`` = default); returns a dict with ``config``
    (EkfConfig), ``imu_model``, the init options and the node options.  Raises ConfigError."""
    full = {k: v[0] for k, v in PARAMS.items()}
    full.update({k: v for k, v in p.items() if v is not None})
    p = full
    unknown = sorted(set(p) - set(PARAMS))
    if unknown:
        raise ConfigError(f'unknown parameter(s) {", ".join(unknown)}')
    try:
        cfg = EkfConfig.from_dict({k: (list(p[k]) if isinstance(p[k], (list, tuple)) else p[k])
                                   for k in _CFG_FIELDS})
    except (ValueError, TypeError) as err:
        raise ConfigError(f'filter parameters: {" ".join(str(err).split())}') from None
    _num('correlation_time', p['correlation_time'], 0.0, allow_inf=True)
    try:
        bad = BadInputConfig(gap_accel_change=tuple(_vec('gap_accel_change', p['gap_accel_change'])),
                             gap_vel_sigma=_num('gap_vel_sigma', p['gap_vel_sigma'], 0.0),
                             gap_att_sigma=_num('gap_att_sigma', p['gap_att_sigma'], 0.0),
                             gate_reset_after=_num('gate_reset_after', p['gate_reset_after'], 0, integer=True))
    except (ValueError, TypeError) as err:
        raise ConfigError(f'bad-input parameters: {" ".join(str(err).split())}') from None
    out = {'config': cfg, 'bad_input': bad,
           'imu_model': load_imu_model(p['grade'], p['grade_file'], p['correlation_time'])}
    if p['init'] not in INIT_MODES:
        raise ConfigError(f'parameter init: unknown mode {p["init"]!r}: valid values are {", ".join(INIT_MODES)}')
    pos = _vec('init_position', p['init_position'], allow_empty=True)
    if pos is not None and (abs(pos[0]) > 90 or abs(pos[1]) > 360):
        raise ConfigError(f'parameter init_position: {list(pos)} is not a WGS-84 position [lat_deg, lon_deg, h_m]')
    if p['init'] == 'parameters' and pos is None:
        raise ConfigError('parameter init_position: required with init:=parameters ([lat_deg, lon_deg, h_m])')
    datum = _vec('datum', p['datum'], allow_empty=True)
    if datum is not None and (abs(datum[0]) > 90 or abs(datum[1]) > 360):
        raise ConfigError(f'parameter datum: {list(datum)} is not a WGS-84 position [lat_deg, lon_deg, h_m]')
    out.update(
        init=p['init'],
        init_position=None if pos is None else (math.radians(pos[0]), math.radians(pos[1]), pos[2]),
        init_velocity_ned=_vec('init_velocity_ned', p['init_velocity_ned']),
        init_rpy=tuple(math.radians(x) for x in _vec('init_rpy_ned_deg', p['init_rpy_ned_deg'])),
        level_duration=_num('level_duration', p['level_duration'], 0.0),
        heading_min_speed=_num('heading_min_speed', p['heading_min_speed'], 0.0),
        auto_vel_std=_num('auto_vel_std', p['auto_vel_std'], 0.0),
        auto_att_std=tuple(math.radians(x) for x in _vec('auto_att_std_deg', p['auto_att_std_deg'])),
        datum=None if datum is None else (math.radians(datum[0]), math.radians(datum[1]), datum[2]),
        max_gnss_latency=_num('max_gnss_latency', p['max_gnss_latency'], 0.0),
        idle_timeout=_num('idle_timeout', p['idle_timeout'], 0.0),
        min_subscribers=_num('min_subscribers', p['min_subscribers'], 0, integer=True),
        min_subscribers_fix=_num('min_subscribers_fix', p['min_subscribers_fix'], 0, integer=True),
        discovery_wait=_num('discovery_wait', p['discovery_wait'], 0.0),
        publish_batch=max(1, _num('publish_batch', p['publish_batch'], 1, integer=True)),
        wait_timeout=_num('wait_timeout', p['wait_timeout'], 0.0),
        ack_timeout=_num('ack_timeout', p['ack_timeout'], 0.0),
        progress_period=_num('progress_period', p['progress_period'], 0.0),
    )
    if out['auto_vel_std'] <= 0 or min(out['auto_att_std']) <= 0:
        raise ConfigError('parameters auto_vel_std / auto_att_std_deg: sigmas must be > 0')
    if p['imu_qos'] not in QOS_CHOICES:
        raise ConfigError(f'parameter imu_qos: unknown value {p["imu_qos"]!r}: valid values are {", ".join(QOS_CHOICES)}')
    for b in ('smooth', 'publish_fix', 'live'):
        if not isinstance(p[b], bool):
            raise ConfigError(f'parameter {b}: expected true or false, got {p[b]!r}')
    for s in ('child_frame_id', 'map_frame', 'summary_file'):
        if not isinstance(p[s], str):
            raise ConfigError(f'parameter {s}: expected a string, got {p[s]!r}')
    if not p['map_frame']:
        raise ConfigError('parameter map_frame: must not be empty')
    sf = p['summary_file']
    if sf and not os.path.isdir(os.path.dirname(os.path.abspath(sf))):
        raise ConfigError(f'parameter summary_file: {sf}: directory does not exist')
    out.update({k: p[k] for k in ('smooth', 'publish_fix', 'live', 'imu_qos', 'child_frame_id', 'map_frame',
                                  'summary_file', 'grade', 'grade_file')})
    return out


def make_initialiser(mode, o):
    return Initialiser(mode, o['config'], position=o['init_position'], v_ned=o['init_velocity_ned'],
                       rpy=o['init_rpy'], level_duration=o['level_duration'],
                       heading_min_speed=o['heading_min_speed'], auto_vel_std=o['auto_vel_std'],
                       auto_att_std=o['auto_att_std'])


# =================================================================================================
# the node (thin ROS wrapper)
# =================================================================================================
class _RosLogHandler(logging.Handler):
    """Forward the core's Python logging (logger gnss_ins_ekf) to the node's ROS logger."""

    def __init__(self, ros_logger):
        super().__init__()
        self.ros_logger = ros_logger

    def emit(self, record):
        msg = record.getMessage()
        if record.levelno >= logging.ERROR:
            self.ros_logger.error(msg)
        elif record.levelno >= logging.WARNING:
            self.ros_logger.warning(msg)
        else:
            self.ros_logger.info(msg)


def _declare(node, rosio):
    spec = {}
    for k, (default, desc) in PARAMS.items():
        # numbers and number lists are declared dynamically typed so that 1 and 1.0, [0, 0, 0] and
        # [0.0, 0.0, 0.0] are all accepted; check_params validates them
        dyn = isinstance(default, (int, float, list)) and not isinstance(default, bool)
        spec[k] = (None if dyn else default, desc)
    vals = rosio.declare_parameters(node, spec)
    return {k: (list(v) if isinstance(v, (list, tuple)) or type(v).__name__ == 'array' else v)
            for k, v in vals.items()}


def _run_node(args):
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message, serialize_message

    from . import rosio
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu, NavSatFix

    node = Node(NODE_NAME)
    log = node.get_logger()
    handler = _RosLogHandler(log)
    core_log = logging.getLogger('gnss_ins_ekf')
    core_log.addHandler(handler)
    core_log.setLevel(logging.INFO)
    core_log.propagate = False
    try:
        try:
            o = check_params(_declare(node, rosio))
        except ConfigError as err:
            raise rosio.NodeError(str(err), code=2) from None
        return _NodeRun(node, log, rosio, o, Imu, NavSatFix, Odometry, serialize_message,
                        deserialize_message).run()
    finally:
        core_log.removeHandler(handler)
        node.destroy_node()


def publish_all(stream_pub, messages):
    """Publish raw messages in order (rosio.StreamPublisher retries a write that timed out because
    a subscriber is slow, so a slow subscriber throttles this node instead of failing it)."""
    pub = stream_pub.publish
    for m in messages:
        pub(m)


class _NodeRun:
    def __init__(self, node, log, rosio, o, Imu, NavSatFix, Odometry, serialize, deserialize):
        self.node, self.log, self.rosio, self.o = node, log, rosio, o
        self.Imu, self.NavSatFix, self.Odometry = Imu, NavSatFix, Odometry
        self.serialize, self.deserialize = serialize, deserialize
        mode = o['init']
        ini = make_initialiser(mode, o) if mode != 'auto' else None
        self.stream = EkfStream(o['imu_model'], o['config'], ini, live=o['live'],
                                max_gnss_latency=o['max_gnss_latency'], datum_fallback=o['datum'],
                                log=log, bad_input=o['bad_input'])
        self.t_first_imu = None
        self.t_last_imu = None
        self.odom_tmpl = self.fix_tmpl = None
        self.child = o['child_frame_id']
        self.ref_sub = None
        self.intake = None
        self.published = 0
        self.t_start = None

    # --- callbacks ------------------------------------------------------------------------------------
    def on_imu(self, raw):
        st = self.stream
        now = time.monotonic()
        if self.t_first_imu is None:
            self.t_first_imu = now
        self.t_last_imu = now
        try:
            ns, frame, q, qc0, gyro, acc = decode_imu(raw)
        except MalformedMessage as err:
            try:    # not plain CDR: let rclpy decode it
                m = self.deserialize(bytes(raw), self.Imu)
            except Exception:  # noqa: BLE001
                st.reject_imu('malformed', f'message #{st.n_imu + 1}: {err}')
                self.tracker.received(self.imu_topic)
                return
            ns = self.rosio.stamp_to_ns(m.header.stamp)
            frame = m.header.frame_id
            q = (m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w)
            qc0 = m.orientation_covariance[0]
            gyro = (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z)
            acc = (m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z)
        if not self.child:
            self.child = frame or 'base_link'
        st.on_imu(ImuSample(ns, gyro, acc, q, qc0))
        self.tracker.received(self.imu_topic)

    def on_gnss(self, m):
        cov_type = int(m.position_covariance_type)
        self.stream.on_gnss(self.rosio.stamp_to_ns(m.header.stamp), m.latitude, m.longitude, m.altitude,
                            list(m.position_covariance), cov_type, int(m.status.status))
        self.tracker.received(self.gnss_topic)

    def on_reference(self, raw):
        st = self.stream
        if st.ref_first is None:       # only the first message is decoded: it initialises
            try:
                m = self.deserialize(bytes(raw), self.Odometry)
            except Exception as err:  # noqa: BLE001
                st.fatal = f'{self.ref_topic}: message #{st.ref_count + 1} is not a nav_msgs/Odometry ({err})'
                return
            p = m.pose.pose
            st.on_reference(self.rosio.stamp_to_ns(m.header.stamp), (p.position.x, p.position.y, p.position.z),
                            (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w),
                            (m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z))
        else:
            st.ref_count += 1
        self.tracker.received(self.ref_topic)

    def on_datum(self, m):
        try:
            self.stream.set_datum(m.latitude, m.longitude, m.altitude, f'topic {self.datum_topic}')
        except StreamError as err:
            self.log.error(str(err))

    def on_complete(self, topic):
        st = self.stream
        if topic == self.imu_topic:
            st.imu_complete()
        elif topic == self.gnss_topic:
            st.gnss_complete()
        elif topic == self.ref_topic:
            st.reference_complete()

    # --- processing and publishing ------------------------------------------------------------------------
    def _pump(self):
        """One bounded slice of work (the executor must keep taking messages: a reader that is
        not drained makes its RELIABLE KEEP_ALL publisher block)."""
        st = self.stream
        try:
            st.pump(max_samples=self.o['publish_batch'])
        except StreamError as err:
            st.fatal = str(err)
            return
        n = st.pending_rows()
        if n and (n >= self.o['publish_batch'] or self.o['live']):
            self._publish_forward()

    def _templates(self):
        if self.odom_tmpl is None:
            child = self.child or 'base_link'
            self.odom_tmpl = odometry_template(self.serialize, self.deserialize, self.Odometry,
                                               self.o['map_frame'], child)
            self.fix_tmpl = navsatfix_template(self.serialize, self.deserialize, self.NavSatFix, child)

    def _publish_forward(self):
        ns, rows = self.stream.take_rows()
        if not len(ns):
            return
        self._templates()
        ros = self.stream.to_ros(rows)
        publish_all(self.odom, encode_odometry(self.odom_tmpl, ns, ros))
        if self.fix is not None:
            publish_all(self.fix, encode_navsatfix(self.fix_tmpl, ns, ros))
        self.published += len(ns)

    def _decide(self):
        """Wall-clock decisions of the auto modes (only which source to use, never the numbers)."""
        st, o = self.stream, self.o
        if self.t_first_imu is None:
            return
        waited = time.monotonic() - self.t_first_imu
        if st.datum is None and not st.datum_from_fix:
            if self.node.count_publishers(self.datum_topic) == 0 and waited >= o['discovery_wait']:
                st.use_datum_fallback()
                self.log.warning(f'no publisher on {self.datum_topic} after {o["discovery_wait"]:g} s: datum from '
                                 f'{st.datum_source or "the first valid GNSS fix"}')
        if st.init is None:
            # reference once it delivers a message; a publisher without a message yet: wait for the
            # message or its end of stream; no publisher within discovery_wait or an empty stream:
            # parameters (init_position set) or auto_level
            fallback = 'parameters' if o['init_position'] is not None else 'auto_level'
            if st.ref_first is not None:
                mode, why = 'reference', f'{self.ref_topic} delivered a message'
            elif st.ref_done:
                mode, why = fallback, f'{self.ref_topic} ended without a message'
            elif self.node.count_publishers(self.ref_topic) > 0:
                return
            elif waited >= o['discovery_wait']:
                mode, why = fallback, f'no publisher on {self.ref_topic} after {o["discovery_wait"]:g} s'
            else:
                return
            st.decide_init(make_initialiser(mode, o))
            self.log.info(f'init auto -> {mode} ({why})')

    def run(self):
        rosio, node, log, o, st = self.rosio, self.node, self.log, self.o, self.stream
        tw = time.monotonic()
        logging.getLogger('gnss_ins_ekf').disabled = True
        try:
            warm_up(o['imu_model'], o['config'])
        finally:
            logging.getLogger('gnss_ins_ekf').disabled = False
        log.info(f'filter kernels loaded in {time.monotonic() - tw:.2f} s')
        imu_qos = rosio.data_qos(o['imu_qos'] == 'sensor_data')
        self.tracker = rosio.EosTracker(node, on_complete=self.on_complete)
        self.intake = rosio.RawIntake(node)        # the IMU stream, taken in batches
        imu_name = self.intake.add(self.Imu, TOPIC_IMU, imu_qos, self.on_imu)
        gnss_sub = node.create_subscription(self.NavSatFix, TOPIC_GNSS, self.on_gnss, rosio.DATA_QOS)
        self.imu_topic = self.tracker.track(self.intake.subscription(imu_name))
        self.gnss_topic = self.tracker.track(gnss_sub)
        self.ref_topic = node.resolve_topic_name(TOPIC_REF)
        if o['init'] in ('auto', 'reference'):
            self.ref_sub = node.create_subscription(self.Odometry, TOPIC_REF, self.on_reference, rosio.DATA_QOS,
                                                    raw=True)
            self.tracker.track(self.ref_sub)
        self.datum_topic = node.resolve_topic_name(TOPIC_DATUM)
        # /datum through the intake too: taken in the same pass as the IMU samples, so it cannot wait
        # in the executor's queue behind the end-of-stream markers
        self.intake.add(self.NavSatFix, TOPIC_DATUM, rosio.LATCHED_QOS,
                        lambda raw: self.on_datum(self.deserialize(raw, self.NavSatFix)))
        ms = o['min_subscribers']
        self.odom = rosio.StreamPublisher(node, self.Odometry, TOPIC_ODOM, rosio.DATA_QOS, ms)
        self.fix = (rosio.StreamPublisher(node, self.NavSatFix, TOPIC_FIX, rosio.DATA_QOS, o['min_subscribers_fix'])
                    if o['publish_fix'] else None)
        self.smoothed = (rosio.StreamPublisher(node, self.Odometry, TOPIC_SMOOTHED, rosio.DATA_QOS, ms)
                         if o['smooth'] else None)
        outs = [p for p in (self.odom, self.fix, self.smoothed) if p is not None]
        m = o['imu_model']
        log.info(f'filter: grade {m.name}, lever arm {[float(x) for x in o["config"].lever_arm]} m FRD, imu_rate '
                 f'{o["config"].imu_rate:g} Hz, cov_rate {o["config"].cov_rate:g} Hz, init {o["init"]}; '
                 f'inputs {self.imu_topic} ({o["imu_qos"]}), {self.gnss_topic}; outputs '
                 + ', '.join(p.topic for p in outs))
        waited = rosio.wait_for_subscribers(node, outs, o['wait_timeout'])
        log.info(f'subscribers matched after {waited:.2f} s')
        ex = rosio.make_executor()
        ex.add_node(node)
        t0 = self.t_start = time.monotonic()
        self.cpu_start = time.process_time()
        period = o['progress_period']
        next_log = t0 + period if period else math.inf
        last_n, last_t = 0, t0
        batch = o['publish_batch']
        intake = self.intake
        housekeeping = rosio.Housekeeper(ex)   # GNSS, reference, end of stream
        t_datum_wait = None
        while True:
            # take what is already delivered (up to a batch) before running the filter on it: one
            # kernel call and one conversion per batch instead of per message (never waits)
            took = intake.take(batch)
            housekeeping(force=not took)
            if not took and not st.has_work():
                intake.wait(0.02)
            self._pump()
            if st.fatal:
                break
            if st.init is None or st.datum is None:
                self._decide()
            if self.ref_sub is not None and st.filter is not None:
                # the reference only initialises: stop receiving it (half of a replay's messages)
                self.node.destroy_subscription(self.ref_sub)
                self.ref_sub = None
            done = st.input_complete() and (not st.imu_q or (st.filter is None and (st.init is not None
                                                                                   or st.ref_done)))
            if done and intake.take(batch):
                continue            # delivered meanwhile (the latched /datum): processed first
            if done and st.datum is None and not st.datum_from_fix \
                    and self.node.count_publishers(self.datum_topic) > 0:
                # every stream ended before /datum arrived: an end-of-stream marker can overtake the
                # latched datum (delivered to a late-matched reader after a heartbeat round); its
                # publisher waits for our acknowledgement, so wait while it lives (bounded)
                t_datum_wait = t_datum_wait or time.monotonic()
                if time.monotonic() - t_datum_wait < o['discovery_wait']:
                    intake.wait(0.02)
                    continue
            if done:
                break
            now = time.monotonic()
            if o['live'] and o['idle_timeout'] and self.t_last_imu is not None \
                    and now - self.t_last_imu > o['idle_timeout']:
                log.info(f'live: no IMU message for {o["idle_timeout"]:g} s: end of input')
                break
            if now >= next_log:
                n = self.published + st.pending_rows()
                ann = self.tracker.announced(self.imu_topic)
                pct = f' ({100.0 * st.n_imu / ann:.1f} % of {ann})' if ann else ''
                wait = st.waiting_for()
                log.info(f'{st.n_imu} IMU samples received{pct}, {n} processed, '
                         f'{(n - last_n) / (now - last_t):.0f} samples/s'
                         + (f'; waiting for {wait}' if wait else ''))
                last_n, last_t, next_log = n, now, now + period
        try:
            return self._end(ex, outs)
        finally:
            intake.destroy()

    def _end(self, ex, outs):
        rosio, log, o, st = self.rosio, self.log, self.o, self.stream
        t_in = time.monotonic()
        cpu_in = time.process_time() - self.cpu_start
        fwd = st.finish()
        if fwd is not None:
            self._publish_forward()
        self.odom.announce_end()
        if self.fix is not None:
            self.fix.announce_end()
        t_fwd = time.monotonic()
        n_sm = 0
        t_smooth = 0.0
        if fwd is not None and self.smoothed is not None:
            ts = time.monotonic()
            sm = st.smoothed_solution()
            t_smooth = time.monotonic() - ts
            ns = st.all_stamps()
            gyro = st.all_gyro()
            self._templates()
            b = o['publish_batch'] * 20
            for i in range(0, len(ns), b):
                sl = slice(i, i + b)
                ros = solution_to_ros(sm.lat[sl], sm.lon[sl], sm.h[sl], sm.v_ned[sl], sm.q_nb[sl], sm.std[sl],
                                      gyro[sl], st.datum, st.rate_var)
                publish_all(self.smoothed, encode_odometry(self.odom_tmpl, ns[sl], ros))
                n_sm += len(ns[sl])
        if self.smoothed is not None:
            self.smoothed.announce_end()
        t_sm_pub = time.monotonic()
        timeout = o['ack_timeout'] or None
        ok = all([p.wait_acked(timeout) for p in outs])
        t_done = time.monotonic()
        c = st.counts()
        log.info(f'done: {counts_line(c)}; published {self.odom.topic} {self.odom.count}'
                 + (f', {self.fix.topic} {self.fix.count}' if self.fix is not None else '')
                 + (f', {self.smoothed.topic} {self.smoothed.count}' if self.smoothed is not None else ''))
        run_s = max(t_in - self.t_start, 1e-9)
        log.info(f'timing: input+forward {run_s:.2f} s ({self.odom.count / run_s:.0f} samples/s; CPU {cpu_in:.2f} s), '
                 f'smoother {t_smooth:.2f} s, smoothed publishing {max(t_sm_pub - t_fwd - t_smooth, 0):.2f} s '
                 f'({n_sm / max(t_sm_pub - t_fwd - t_smooth, 1e-9):.0f} msg/s), acknowledgements '
                 f'{t_done - t_sm_pub:.2f} s')
        if o['summary_file']:
            summary = {
                'node': NODE_NAME, 'complete': st.fatal is None and ok,
                'error': st.fatal,
                'grade': o['imu_model'].name, 'config': dataclasses.asdict(o['config']),
                'init': {'mode': st.init.mode if st.init else None,
                         'description': st.init.description if st.init else None,
                         'stamp_ns': st.init_ns,
                         'info': st.init.info if st.init else None},
                'datum': None if st.datum is None else {
                    'lat_deg': math.degrees(st.datum[0]), 'lon_deg': math.degrees(st.datum[1]),
                    'h': st.datum[2], 'source': st.datum_source},
                'time_origin_ns': st.base_ns,
                'counts': c,
                'published': {p.topic: p.count for p in outs},
                'timing_s': {'input_forward': run_s, 'input_forward_cpu': cpu_in, 'smoother': t_smooth,
                             'smoothed_publish': max(t_sm_pub - t_fwd - t_smooth, 0.0),
                             'acknowledgements': t_done - t_sm_pub},
            }
            with open(o['summary_file'], 'w', encoding='utf-8') as fh:
                json.dump(summary, fh, indent=1, default=float)
        if st.fatal:
            raise rosio.NodeError(st.fatal)
        if not ok:
            raise rosio.NodeError(f'timed out after {o["ack_timeout"]:g} s waiting for acknowledgements')
        return 0


def main(args=None) -> int:
    from . import rosio
    return rosio.run_node('ekf_node', lambda: _run_node(args), args, USAGE, errors=(ConfigError, StreamError))


if __name__ == '__main__':
    sys.exit(main())
