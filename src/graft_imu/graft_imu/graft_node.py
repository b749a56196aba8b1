"""graft_node: inject one IMU error class of one grade into an IMU stream (paper Section IV).

    scripts/ros2run graft_imu graft_node --ros-args -p error_class:=gwn -p grade:=mems [-p seed:=1]

``/imu/reference`` (sensor_msgs/Imu) -> ``/imu/grafted`` (sensor_msgs/Imu): every accepted message is
republished with only ``angular_velocity``, ``linear_acceleration`` and the diagonals of their
covariances changed; stamp, frame_id, orientation (and its covariance) and order are kept
byte for byte.  The numbers come from ``graft_imu.errors.Grafter.push`` (the streaming path that is
bit-identical to the vectorised ``graft_arrays``).  See ``USAGE`` and docs/graft_node.md.

Time.  A message's time for the grafter is ``t = (stamp_ns - origin_ns) / 1e9`` [s], ``origin_ns`` =
header stamp of the first well-formed message received (integer difference first, so no precision
is lost to 1.7e9-second epochs).  The dt of a sample is its stamp minus the stamp of the last
accepted sample (actual dt, any jitter); the first sample takes ``1 / nominal_rate`` or, with
``nominal_rate`` 0 (default), is dropped and only starts the clock.

Rejections (counted by reason, logged with the stamp for the first ``LOG_REJECTIONS``; the sample
is **dropped**: nothing is published for it, no random number is drawn, no process is stepped):
``malformed_message`` (raw CDR that is not a sensor_msgs/Imu), ``nonfinite_sample`` (NaN/Inf in
angular_velocity or linear_acceleration), ``nonpositive_dt`` (stamp not after the last accepted
one: duplicate or backwards), ``first_sample_no_dt``.  received = processed + rejected.

Covariance.  ``angular_velocity_covariance`` / ``linear_acceleration_covariance``: the diagonal
gets the marginal variance of the error injected into this sample, per axis,
``sigma_b^2 + sigma_s^2 x^2 + density^2 / dt`` (only the terms of the active class: stationary
Gauss-Markov variance of bias and scale factor, with x the input value, white noise at the sample's
actual dt), **added** to the input's covariance; the input's off-diagonal elements are kept.  An
input covariance marked "not provided" (element 0 = -1) is kept as is.  For class ``none`` the
message is unchanged.  The field describes one sample; the biases are correlated in time, so a
filter takes its process noise from the grade, not from this field.

The processing core (``ImuCdr``, ``GraftCore``, ``check_params``, ``write_audit``) is pure Python +
numpy and imports no rclpy; ``main`` is the thin ROS wrapper.
"""
from __future__ import annotations

import collections
import json
import math
import os
import struct
import sys
import time
from typing import Any

import numpy as np

from graft_imu.errors import COMPONENTS, COMPONENT_UNITS, ERROR_CLASSES, REJECT_REASONS, Grafter, \
    check_error_class, class_mask
from graft_imu.grades import BUILTIN_GRADES, GradeError, load_grade

NODE_NAME = 'graft'
QOS_CHOICES = ('reliable', 'sensor_data')
MALFORMED = 'malformed_message'
#: every rejection reason the node counts (the grafter's plus the message decoder's)
NODE_REJECT_REASONS = (MALFORMED,) + tuple(r for r in REJECT_REASONS if r != 'nonfinite_stamp'
                                           and r != 'nonfinite_dt')
LOG_REJECTIONS = 10
#: input messages grafted at once (only those already delivered: a batch never waits)
BATCH = 200
AUDIT_SCHEMA = 1

USAGE = f"""\
usage: graft_node --ros-args -p error_class:=CLASS -p grade:=GRADE [-p NAME:=VALUE ...]
                  [--params-file graft.yaml] [-r /imu/reference:=IN -r /imu/grafted:=OUT]

Injects one IMU error class of one grade into sensor_msgs/Imu messages (signal grafting, Zhang,
Niu, Shi 2020): input_topic -> output_topic, stamps, frame and order unchanged.  Replay mode
(default): lossless RELIABLE + KEEP_ALL, waits for output subscribers, forwards end of stream
(<topic>/eos) and exits 0 once everything is acknowledged.  Live mode: -p input_qos:=sensor_data
-p exit_on_eos:=false (see docs/graft_node.md).

parameters:
  error_class       {' | '.join(ERROR_CLASSES)} (required)
  grade             built-in grade {' | '.join(BUILTIN_GRADES)} or a grade-file path
  grade_file        path of a grade YAML file (alternative to grade; not both)
                    (class none needs no grade: nothing is injected)
  seed              integer >= 0 fixing every random draw (default 0)
  correlation_time  Gauss-Markov correlation time [s] of biases and scale factors
                    (0 = the grade file's value; .inf = random constant)
  nominal_rate      [Hz] gives the first sample its dt; 0 = drop the first sample (default)
  input_topic       default /imu/reference (remapping with -r works as well)
  output_topic      default /imu/grafted
  input_qos         reliable (RELIABLE + KEEP_ALL, replay; default) | sensor_data (BEST_EFFORT, live)
  output_qos        reliable (default) | sensor_data
  sensor_depth      queue depth (KEEP_LAST) of a sensor_data topic (default 100: rides out scheduling
                    stalls of 0.5 s at 200 Hz without loss; adds no latency when keeping up)
  exit_on_eos       true (default): exit 0 after the input's end of stream has been forwarded
                    and acknowledged; false: keep running (live)
  min_subscribers   output subscriptions to wait for before the first publish; -1 = auto
                    (1 with input_qos reliable and exit_on_eos true, else 0)
  wait_timeout      give up waiting for output subscribers after this many s (0 = forever)
  ack_timeout       give up waiting for acknowledgements at the end after this many s (0 = forever)
  eos_wait          at the end wait up to this many s for the subscribers' eos subscriptions (5)
  audit_file        write the injected error components per accepted sample to this .npz file
                    at the end ('' = off)
  progress_period   seconds between progress log lines (0 = off; default 10)
"""

PARAMS: dict[str, tuple[Any, str]] = {
    'error_class': ('', f'error class: {", ".join(ERROR_CLASSES)}'),
    'grade': ('', f'built-in grade ({", ".join(BUILTIN_GRADES)}) or grade-file path'),
    'grade_file': ('', 'path of a grade YAML file (alternative to grade)'),
    'seed': (0, 'seed (integer >= 0) of every random draw'),
    'correlation_time': (0.0, 'Gauss-Markov correlation time [s] (0 = grade file value, .inf = constant)'),
    'nominal_rate': (0.0, 'rate [Hz] giving the first sample its dt (0 = drop the first sample)'),
    'input_topic': ('/imu/reference', 'input sensor_msgs/Imu topic'),
    'output_topic': ('/imu/grafted', 'output sensor_msgs/Imu topic'),
    'input_qos': ('reliable', 'reliable (RELIABLE + KEEP_ALL) or sensor_data (BEST_EFFORT)'),
    'output_qos': ('reliable', 'reliable (RELIABLE + KEEP_ALL) or sensor_data (BEST_EFFORT)'),
    'sensor_depth': (100, 'KEEP_LAST depth of a sensor_data (BEST_EFFORT) topic'),
    'exit_on_eos': (True, 'exit after forwarding the end of stream'),
    'min_subscribers': (-1, 'output subscriptions to wait for (-1 = auto)'),
    'wait_timeout': (0.0, 'seconds to wait for output subscribers (0 = forever)'),
    'ack_timeout': (0.0, 'seconds to wait for acknowledgements (0 = forever)'),
    'eos_wait': (5.0, 'seconds to wait for eos subscriptions to match at the end'),
    'audit_file': ('', 'npz file receiving the injected error components ("" = off)'),
    'progress_period': (10.0, 'seconds between progress log lines (0 = off)'),
}


class ConfigError(ValueError):
    """Invalid node parameters (one-line message naming the parameter and the valid values)."""


# ---------------------------------------------------------------------------------------------
# sensor_msgs/Imu in CDR, without a decoder round trip

_ENCAPSULATION = {0: '>', 1: '<'}          # CDR_BE, CDR_LE (byte 1 of the encapsulation header)
# offsets from the 8-aligned start of the orientation quaternion
O_QUAT, O_QCOV, O_W, O_WCOV, O_F, O_FCOV, O_END = 0, 32, 104, 128, 200, 224, 296


_PACK3 = {e: struct.Struct(e + '3d').pack_into for e in ('<', '>')}


class MalformedImu(ValueError):
    """Raw bytes that are not a CDR-serialized sensor_msgs/Imu."""


def imu_layout(raw) -> tuple[str, int, int]:
    """``(endian, stamp_ns, base)`` of a serialized sensor_msgs/Imu.

    ``endian`` is the struct prefix ``'<'``/``'>'``, ``base`` the absolute offset of the orientation
    quaternion; the other fields are at ``base + O_*``.  Raises ``MalformedImu``.
    """
    n = len(raw)
    if n < 20:
        raise MalformedImu(f'{n} bytes, too short for a sensor_msgs/Imu')
    if raw[0] != 0 or raw[1] not in _ENCAPSULATION:
        raise MalformedImu(f'unsupported CDR encapsulation 0x{raw[0]:02x}{raw[1]:02x} '
                           '(expected plain CDR, 0x0000 or 0x0001)')
    e = _ENCAPSULATION[raw[1]]
    sec, nsec, slen = struct.unpack_from(e + 'iII', raw, 4)
    if slen < 1 or 16 + slen > n or raw[15 + slen] != 0:
        raise MalformedImu(f'bad header.frame_id string (length field {slen}, message {n} bytes)')
    if nsec >= 1_000_000_000:
        raise MalformedImu(f'header.stamp.nanosec {nsec} >= 1e9')
    rel = 12 + slen                      # CDR alignment is relative to the end of the 4-byte header
    base = 4 + ((rel + 7) & ~7)
    if base + O_END > n:
        raise MalformedImu(f'{n} bytes, expected {base + O_END} for a sensor_msgs/Imu with a '
                           f'{slen - 1}-character frame_id')
    return e, sec * 1_000_000_000 + nsec, base


def _uniform_layout(raws):
    """``(rows (n, size) uint8, endian, base, stamps_ns)`` when every message of a batch is a
    well-formed sensor_msgs/Imu with the layout of the first (same size, encapsulation and
    frame_id length: one stream), checked as ``imu_layout`` checks each; else None."""
    size = len(raws[0])
    if any(len(r) != size for r in raws):
        return None
    try:
        e, _ns, base = imu_layout(raws[0])
    except MalformedImu:
        return None
    arr = np.frombuffer(b''.join(raws), np.uint8).reshape(len(raws), size)
    slen = struct.unpack_from(e + 'I', raws[0], 12)[0]
    if not ((arr[:, :4] == arr[0, :4]).all() and (arr[:, 12:16] == arr[0, 12:16]).all()
            and (arr[:, 15 + slen] == 0).all()):
        return None
    sec = arr[:, 4:8].copy().view(e + 'i4')[:, 0].astype(np.int64)
    nsec = arr[:, 8:12].copy().view(e + 'u4')[:, 0].astype(np.int64)
    if (nsec >= 1_000_000_000).any():
        return None
    return arr, e, base, sec * 1_000_000_000 + nsec


def _field(rows, e, off, k):
    """``k`` float64 at byte ``off`` of every row, as a native (n, k) array."""
    return rows[:, off:off + 8 * k].copy().view(e + 'f8').astype(np.float64)


def _put(rows, e, off, values):
    n, k = values.shape
    rows[:, off:off + 8 * k] = np.ascontiguousarray(values, dtype=e + 'f8').view(np.uint8).reshape(n, 8 * k)


def decode_imu(raw) -> dict:
    """The fields of a serialized sensor_msgs/Imu as numbers (for tests, tools and the audit)."""
    e, stamp_ns, base = imu_layout(raw)
    slen = struct.unpack_from(e + 'I', raw, 12)[0]
    return {
        'stamp_ns': stamp_ns,
        'frame_id': bytes(raw[16:15 + slen]).decode('utf-8', 'replace'),
        'orientation_xyzw': struct.unpack_from(e + '4d', raw, base + O_QUAT),
        'orientation_covariance': struct.unpack_from(e + '9d', raw, base + O_QCOV),
        'angular_velocity': struct.unpack_from(e + '3d', raw, base + O_W),
        'angular_velocity_covariance': struct.unpack_from(e + '9d', raw, base + O_WCOV),
        'linear_acceleration': struct.unpack_from(e + '3d', raw, base + O_F),
        'linear_acceleration_covariance': struct.unpack_from(e + '9d', raw, base + O_FCOV),
    }


def decode_imu_arrays(raws) -> dict:
    """``decode_imu`` over a sequence of messages, stacked into arrays (frame_id as a list)."""
    rows = [decode_imu(r) for r in raws]
    out = {k: np.array([r[k] for r in rows], dtype=np.int64 if k == 'stamp_ns' else np.float64)
           for k in rows[0] if k != 'frame_id'} if rows else {}
    out['frame_id'] = [r['frame_id'] for r in rows]
    return out


# ---------------------------------------------------------------------------------------------
# parameters


def _qos_choice(name, value):
    if value not in QOS_CHOICES:
        raise ConfigError(f'parameter {name}: unknown value {value!r}: valid values are '
                          f'{", ".join(QOS_CHOICES)}')
    return value


def check_params(p: dict) -> dict:
    """Validate the node parameters; returns them completed with ``grade_obj`` (a Grade or None),
    ``tau_s`` (None = grade's) and ``min_subs``.  Raises ``ConfigError`` (one line)."""
    full = {k: v[0] for k, v in PARAMS.items()}
    full.update(p)
    p = full
    cls = p['error_class']
    if cls in ('', None):
        raise ConfigError(f'parameter error_class is required: valid values are {", ".join(ERROR_CLASSES)}')
    try:
        check_error_class(cls)
    except ValueError as err:
        raise ConfigError(f'parameter error_class: {err}') from None
    seed = p['seed']
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f'parameter seed: expected an integer >= 0, got {seed!r}')
    tau = p['correlation_time']
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or math.isnan(tau) or tau < 0:
        raise ConfigError(f'parameter correlation_time: expected seconds > 0 (0 = the grade file '
                          f'value, .inf = random constant), got {tau!r}')
    tau_s = float(tau) if tau > 0 else None
    rate = p['nominal_rate']
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate < 0:
        raise ConfigError(f'parameter nominal_rate: expected a rate [Hz] > 0, or 0 to drop the '
                          f'first sample, got {rate!r}')
    grade, grade_file = (p['grade'] or '').strip(), (p['grade_file'] or '').strip()
    if grade and grade_file:
        raise ConfigError(f'parameters grade ({grade!r}) and grade_file ({grade_file!r}) are both '
                          'set: give one')
    if grade_file and not os.path.isfile(grade_file):
        raise ConfigError(f'parameter grade_file: {grade_file}: grade file not found')
    spec = grade_file or grade
    if not spec:
        if cls != 'none':
            raise ConfigError(f'parameter grade is required for error class {cls}: valid values are '
                              f'{", ".join(BUILTIN_GRADES)}, or a grade file with grade_file')
        spec = 'navigation'         # injects nothing; only to make the grafter
    try:
        grade_obj = load_grade(spec, tau_s)
    except GradeError as err:
        raise ConfigError(f'parameter {"grade_file" if grade_file else "grade"}: {err}') from None
    for name in ('input_qos', 'output_qos'):
        _qos_choice(name, p[name])
    for name in ('input_topic', 'output_topic'):
        if not isinstance(p[name], str) or not p[name].strip():
            raise ConfigError(f'parameter {name}: expected a topic name, got {p[name]!r}')
    depth = p['sensor_depth']
    if isinstance(depth, bool) or not isinstance(depth, int) or not 1 <= depth <= 100_000:
        raise ConfigError(f'parameter sensor_depth: expected an integer 1..100000, got {depth!r}')
    ms = p['min_subscribers']
    if isinstance(ms, bool) or not isinstance(ms, int) or ms < -1:
        raise ConfigError(f'parameter min_subscribers: expected an integer >= 0 or -1 (auto), got {ms!r}')
    if ms == -1:
        ms = 1 if (p['input_qos'] == 'reliable' and p['exit_on_eos']) else 0
    for name in ('wait_timeout', 'ack_timeout', 'eos_wait', 'progress_period'):
        v = p[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f'parameter {name}: expected a number of seconds >= 0, got {v!r}')
    audit = p['audit_file'] or ''
    if audit:
        d = os.path.dirname(os.path.abspath(audit))
        if not os.path.isdir(d):
            raise ConfigError(f'parameter audit_file: {audit}: directory {d} does not exist')
        if not audit.endswith('.npz'):
            raise ConfigError(f'parameter audit_file: {audit}: expected a .npz file name')
    p.update(grade_obj=grade_obj, tau_s=tau_s, min_subs=ms, audit_file=audit,
             grade_spec=spec, explicit_grade=bool(grade or grade_file))
    return p


# ---------------------------------------------------------------------------------------------
# processing core


class _AuditBuffer:
    """Audit rows in preallocated numpy chunks (no per-sample Python objects kept: long live runs
    stay free of garbage-collector pauses).  About 160 bytes per sample."""
    CHUNK = 8192

    def __init__(self):
        self._full: list[tuple] = []
        self._new()

    def _new(self):
        n = self.CHUNK
        self._st = np.empty(n, dtype=np.int64)
        self._dt = np.empty(n)
        self._comp = np.empty((n, 6, 3))
        self._k = 0

    def add(self, stamp_ns, dt, comp):
        k = self._k
        self._st[k] = stamp_ns
        self._dt[k] = dt
        self._comp[k] = comp
        self._k = k + 1
        if self._k == self.CHUNK:
            self._full.append((self._st, self._dt, self._comp))
            self._new()

    def arrays(self):
        parts = self._full + [(self._st[:self._k], self._dt[:self._k], self._comp[:self._k])]
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


class GraftCore:
    """Graft serialized sensor_msgs/Imu messages one at a time (the node's callback, without ROS).

    ``process(raw) -> bytes | None``: the grafted message, or None when the message is rejected
    (reason counted in ``counts``, description in ``last_rejection``).  With ``audit=True`` the
    injected components of every accepted sample are kept for ``audit_arrays``.
    """

    def __init__(self, grafter: Grafter, audit: bool = False):
        self.grafter = grafter
        g = grafter.grade
        mask = class_mask(grafter.error_class)
        self.active = mask
        self.origin_ns = None
        self._t_ref = None                                     # mirrors the grafter's clock
        self._first_dt = 1.0 / grafter.nominal_rate_hz if grafter.nominal_rate_hz else 0.0
        # per-axis variance terms of the active components (python floats: per-message speed)
        self._gyro_terms = self._terms(g.gyro_bias, g.gyro_sf, g.gyro_arw, mask[0:3])
        self._accel_terms = self._terms(g.accel_bias, g.accel_sf, g.accel_vrw, mask[3:6])
        self.counts = {'received': 0, 'processed': 0, 'rejected': 0}
        self.counts.update({r: 0 for r in NODE_REJECT_REASONS})
        self._rej_seen = {r: 0 for r in REJECT_REASONS}
        self.last_rejection = None
        self.last_rejection_reason = None
        self.last_stamp_ns = None
        self.audit = audit
        self._acc = _AuditBuffer() if audit else None
        self._r_stamp: list[int] = []
        self._r_reason: list[str] = []

    @staticmethod
    def _terms(bias, sf, density, m):
        """None if nothing of this sensor is injected, else (b^2 (3), s^2 (3), density^2 (3))."""
        if not m.any():
            return None
        return (tuple(float(x) ** 2 if m[0] else 0.0 for x in bias),
                tuple(float(x) ** 2 if m[1] else 0.0 for x in sf),
                tuple(float(x) ** 2 if m[2] else 0.0 for x in density))

    @staticmethod
    def injected_variance(terms, x, dt):
        """Per-axis variance of the injected error: b^2 + s^2 x^2 + density^2 / dt."""
        b2, s2, n2 = terms
        return tuple(b2[j] + s2[j] * x[j] * x[j] + n2[j] / dt for j in range(3))

    def _reject(self, reason, stamp_ns, detail):
        c = self.counts
        c['received'] += 1
        c['rejected'] += 1
        c[reason] += 1
        self.last_rejection = f'stamp {stamp_ns} ns: {detail}' if stamp_ns is not None else detail
        self.last_rejection_reason = reason
        if self.audit:
            self._r_stamp.append(-1 if stamp_ns is None else stamp_ns)
            self._r_reason.append(reason)
        return None

    def process(self, raw):
        try:
            e, stamp_ns, base = imu_layout(raw)
        except MalformedImu as err:
            return self._reject(MALFORMED, None, f'{MALFORMED} ({err}): dropped')
        if self.origin_ns is None:
            self.origin_ns = stamp_ns
        t = (stamp_ns - self.origin_ns) / 1e9
        w = struct.unpack_from(e + '3d', raw, base + O_W)
        f = struct.unpack_from(e + '3d', raw, base + O_F)
        gr = self.grafter
        res = gr.push(t, w, f)
        if res is None:
            reason = next(r for r in REJECT_REASONS if gr.counts[r] != self._rej_seen[r])
            self._rej_seen[reason] = gr.counts[reason]
            if reason == 'first_sample_no_dt':
                self._t_ref = t
                detail = 'first sample has no dt (set nominal_rate to keep it): dropped'
            elif reason == 'nonpositive_dt':
                detail = (f'nonpositive_dt (stamp not after the last accepted one by '
                          f'{t - self._t_ref:.9g} s): dropped')
            else:
                detail = f'{reason} (NaN/Inf in angular_velocity or linear_acceleration): dropped'
            return self._reject(reason, stamp_ns, detail)
        dt = t - self._t_ref if self._t_ref is not None else self._first_dt
        self._t_ref = t
        w2, f2 = res
        out = self._grafted_bytes(raw, e, base, w, f, w2.tolist(), f2.tolist(), dt)
        c = self.counts
        c['received'] += 1
        c['processed'] += 1
        self.last_stamp_ns = stamp_ns
        if self.audit:
            self._acc.add(stamp_ns, dt, gr.last_components)
        return out

    def _grafted_bytes(self, raw, e, base, w, f, w2, f2, dt):
        """The message ``raw`` with the grafted rates ``w2``, ``f2`` and each active sensor's
        covariance diagonal increased by the injected variance (input rates ``w``, ``f``, interval
        ``dt``); a covariance marked "not provided" (-1) is kept."""
        out = bytearray(raw)
        pack3 = _PACK3[e]
        pack3(out, base + O_W, *w2)
        pack3(out, base + O_F, *f2)
        for terms, x, off in ((self._gyro_terms, w, O_WCOV), (self._accel_terms, f, O_FCOV)):
            if terms is None:
                continue
            cov = list(struct.unpack_from(e + '9d', raw, base + off))
            if cov[0] == -1.0:          # "not provided": keep
                continue
            var = self.injected_variance(terms, x, dt)
            cov[0] += var[0]
            cov[4] += var[1]
            cov[8] += var[2]
            struct.pack_into(e + '9d', out, base + off, *cov)
        return bytes(out)

    def process_many(self, raws, each=None):
        """``[process(r) for r in raws]`` with the same bytes, counts and audit; when every message
        of the batch is a well-formed sample that the grafter will accept (finite, stamped after its
        predecessor, not the first of the stream) the batch goes through the vectorised grafter
        in one call (bit-identical to the streaming path, tested).  ``each(result)``, if given, is
        called for every message in order, right after its own ``process`` on the one-at-a-time
        path (so ``last_rejection`` describes that message)."""
        gr = self.grafter
        n = len(raws)

        def one_by_one():
            out = []
            for r in raws:
                out.append(self.process(r))
                if each is not None:
                    each(out[-1])
            return out

        if n < 2 or self._t_ref is None or not gr._has_prev:
            return one_by_one()
        lay = _uniform_layout(raws)
        if lay is None:         # mixed layouts or a malformed message: the exact per-message path
            return one_by_one()
        arr, e, base, stamps = lay
        t = (stamps - self.origin_ns) / 1e9
        w = _field(arr, e, base + O_W, 3)
        f = _field(arr, e, base + O_F, 3)
        if not (t[0] > gr._t_prev and np.all(np.diff(t) > 0)
                and np.isfinite(w).all() and np.isfinite(f).all()):
            return one_by_one()
        res = gr.graft_arrays(t, w, f, return_components=self.audit)
        if not res.keep.all():
            raise RuntimeError('internal: the grafter dropped a sample of a batch it had to accept')
        dts = res.dt
        out_arr = arr.copy()
        _put(out_arr, e, base + O_W, res.omega)
        _put(out_arr, e, base + O_F, res.f)
        for terms, x, off in ((self._gyro_terms, w, O_WCOV), (self._accel_terms, f, O_FCOV)):
            if terms is None:
                continue
            cov = _field(arr, e, base + off, 9)
            keep = cov[:, 0] != -1.0          # "not provided": kept
            if not keep.any():
                continue
            b2, s2, n2 = terms
            for j, k in enumerate((0, 4, 8)):    # the scalar path's b^2 + s^2 x x + density^2 / dt
                xj = x[:, j]
                cov[:, k] += b2[j] + s2[j] * xj * xj + n2[j] / dts
            cov[~keep] = _field(arr, e, base + off, 9)[~keep]
            _put(out_arr, e, base + off, cov)
        size = arr.shape[1]
        data = out_arr.tobytes()
        out = [data[i:i + size] for i in range(0, n * size, size)]
        if self.audit:
            for j in range(n):
                self._acc.add(int(stamps[j]), float(dts[j]), res.components[j])
        self._t_ref = float(t[-1])
        c = self.counts
        c['received'] += n
        c['processed'] += n
        self.last_stamp_ns = int(stamps[-1])
        if each is not None:
            for m in out:
                each(m)
        return out

    def counts_line(self, topic='input'):
        c = self.counts
        rej = ', '.join(f'{r} {c[r]}' for r in NODE_REJECT_REASONS if c[r])
        return (f"{topic}: received {c['received']}, processed {c['processed']}, rejected "
                f"{c['rejected']}" + (f' ({rej}; rejected samples are dropped)' if rej else ''))

    def audit_arrays(self) -> dict:
        """Arrays of the audit file (see ``write_audit``)."""
        stamp, dt, comp = (self._acc or _AuditBuffer()).arrays()
        return {
            'stamp_ns': stamp,
            'dt': dt,
            'components': comp,
            'rejected_stamp_ns': np.array(self._r_stamp, dtype=np.int64),
            'rejected_reason': np.array(self._r_reason, dtype='U32'),
        }


def write_audit(path, core: GraftCore, info: dict | None = None) -> int:
    """Write the audit file (npz, atomically); returns the number of accepted samples in it.

    Arrays: ``stamp_ns`` (M,) header stamps of the accepted samples, ``dt`` (M,) [s] the dt used,
    ``components`` (M, 6, 3) injected components in ``graft_imu.errors.COMPONENTS`` order (units
    ``COMPONENT_UNITS``: biases and noise in rad/s or m/s^2, scale factors dimensionless, the
    injected scale-factor error being s * input; inactive components are 0), ``rejected_stamp_ns``
    and ``rejected_reason`` of the dropped messages (-1 when the stamp was unreadable), ``meta``
    (JSON: schema, class, grade, seed, correlation time, nominal rate, origin, counts, components,
    units).  grafted - input = s * input + b + eps, bit for bit, per axis.
    """
    arr = core.audit_arrays()
    g = core.grafter
    meta = {'schema': AUDIT_SCHEMA, 'error_class': g.error_class, 'grade': g.grade.name,
            'grade_source': g.grade.source, 'seed': g.seed,
            'correlation_time_s': g.grade.correlation_time, 'nominal_rate_hz': g.nominal_rate_hz,
            'origin_ns': core.origin_ns, 'counts': dict(core.counts),
            'components': list(COMPONENTS), 'units': list(COMPONENT_UNITS)}
    meta.update(info or {})
    tmp = f'{path}.tmp-{os.getpid()}.npz'
    np.savez(tmp, meta=np.array(json.dumps(meta)), **arr)
    os.replace(tmp, path)
    return int(arr['stamp_ns'].shape[0])


def make_core(p: dict) -> GraftCore:
    """The core for checked parameters (``check_params``)."""
    g = Grafter(p['grade_obj'], p['error_class'], p['seed'],
                nominal_rate_hz=p['nominal_rate'] or None)
    return GraftCore(g, audit=bool(p['audit_file']))


# ---------------------------------------------------------------------------------------------
# node


def _run(args) -> int:
    from rclpy.node import Node
    from sensor_msgs.msg import Imu
    from gnss_ins_ekf import rosio

    node = Node(NODE_NAME)
    log = node.get_logger()
    core = None
    p: dict = {}
    done = {'input': False}
    state = {'logged': 0, 'in_name': None}
    intake = None
    try:
        raw_p = _declare(node, rosio)
        try:
            p = check_params(raw_p)
        except ConfigError as err:
            raise rosio.NodeError(str(err), code=2) from None
        core = make_core(p)
        g = core.grafter
        in_qos, out_qos = (_qos(p[k], p['sensor_depth']) for k in ('input_qos', 'output_qos'))
        tracker = rosio.EosTracker(node, on_complete=lambda _n: done.__setitem__('input', True))
        out = rosio.StreamPublisher(node, Imu, p['output_topic'], out_qos, p['min_subs'])
        state['out_name'] = out.topic

        publish = out.publish                   # StreamPublisher: retries a stalled write, never drops

        def handle(raw):
            handled(core.process(raw))

        def handled(res):
            if res is not None:
                publish(res)
            elif state['logged'] < LOG_REJECTIONS:
                state['logged'] += 1
                more = ' (further rejections are only counted)' if state['logged'] == LOG_REJECTIONS else ''
                text = f'{state["in_name"]}: {core.last_rejection}{more}'
                if core.last_rejection_reason == 'first_sample_no_dt':
                    log.info(text)          # expected with nominal_rate 0
                else:
                    log.warning(text)
            tracker.received(state['in_name'])      # after processing: eos acts on processed data

        pending: collections.deque = collections.deque()
        state['ready'] = not p['min_subs']

        inbox: list = []

        def on_imu(raw):
            (inbox if state['ready'] else pending).append(raw)

        def drain() -> int:
            """Take what DDS has already delivered (up to BATCH messages, never waiting) and graft
            it as one batch (one vectorised grafter call instead of one per message)."""
            n = intake.take(BATCH)
            if inbox:
                batch = inbox[:]
                inbox.clear()
                core.process_many(batch, each=handled)
            return n

        warm_up(p['grade_obj'])      # compile/load the kernel now, not on the first message

        # Subscribe at once (a replaying player waits for this subscription) and keep taking input
        # while the output waits for its subscribers: buffered in order, processed once matched.
        intake = rosio.RawIntake(node)
        in_name = intake.add(Imu, p['input_topic'], in_qos, on_imu)
        state['in_name'] = tracker.track(intake.subscription(in_name))
        log.info(f'{in_name} -> {out.topic}: class {g.error_class}, '
                 + (g.grade.summary() if p['explicit_grade'] else 'no grade (nothing injected)')
                 + f', seed {g.seed}, input QoS {p["input_qos"]}, output QoS {p["output_qos"]}, '
                 + ('first sample dt 1/' + f'{p["nominal_rate"]:g} Hz' if p['nominal_rate']
                    else 'first sample dropped (nominal_rate 0)')
                 + (f', audit -> {p["audit_file"]}' if p['audit_file'] else ''))
        if p['error_class'] == 'none':
            log.info('error class none: output values and covariances equal the input')
        ex = rosio.make_executor()
        ex.add_node(node)
        if not state['ready']:
            _wait_output(ex, intake, out, p, log, pending)
            state['ready'] = True
            while pending:
                handle(pending.popleft())
        period = float(p['progress_period'])
        next_log = time.monotonic() + period if period else math.inf
        last_n, last_t = 0, time.monotonic()
        forwarded = False
        housekeeping = rosio.Housekeeper(ex)       # end of stream (the data come through intake)
        try:
            while True:
                took = drain()
                housekeeping(force=not took)
                if not took:
                    intake.wait(0.05)
                now = time.monotonic()
                if now >= next_log:
                    n = core.counts['received']
                    if n != last_n:
                        log.info(f'{core.counts_line(in_name)}; {(n - last_n) / (now - last_t):.0f} msg/s')
                    last_n, last_t, next_log = n, now, now + period
                if done['input'] and not forwarded:
                    forwarded = True
                    ok = _forward_eos(out, p)
                    log.info(f'end of stream: {in_name} announced {tracker.announced(in_name)}; '
                             f'{core.counts_line(in_name)}; published {out.count} on {out.topic} '
                             f'and announced it on {rosio.eos_topic(out.topic)}'
                             + ('' if ok else f'; NOT acknowledged within {p["ack_timeout"]:g} s'))
                    if p['exit_on_eos']:
                        if not ok:
                            raise rosio.NodeError(f'{out.topic}: timed out after {p["ack_timeout"]:g} s '
                                                  'waiting for acknowledgements')
                        c = core.counts
                        if c['received'] != c['processed'] + c['rejected']:
                            raise rosio.NodeError(f'counts do not balance: {core.counts_line(in_name)}')
                        return 0
        finally:
            ex.shutdown()
    finally:
        import rclpy

        def say(text):      # after Ctrl-C the context is gone: the logger's rosout would complain
            if rclpy.ok():
                log.info(text)
            else:
                print(f'graft_node: {text}', file=sys.stderr, flush=True)
        if core is not None and p.get('audit_file'):
            try:
                n = write_audit(p['audit_file'], core, {
                    'input_topic': state['in_name'] or p['input_topic'],
                    'output_topic': state.get('out_name') or p['output_topic']})
                say(f'audit: {n} samples -> {p["audit_file"]}')
            except OSError as err:
                text = f'{p["audit_file"]}: cannot write the audit file: {err.strerror or err}'
                if sys.exc_info()[0] is None:
                    raise rosio.NodeError(text) from None
                print(f'graft_node: error: {text}', file=sys.stderr, flush=True)
        if core is not None and core.counts['received'] and not (p.get('exit_on_eos') and done.get('input')):
            say(f'summary: {core.counts_line(state.get("in_name") or p.get("input_topic"))}')
        if intake is not None:
            intake.destroy()
        node.destroy_node()


def _qos(choice, depth):
    """``reliable`` -> rosio.DATA_QOS; ``sensor_data`` -> rosio.SENSOR_QOS with KEEP_LAST ``depth``."""
    from gnss_ins_ekf import rosio
    if choice == 'reliable':
        return rosio.DATA_QOS
    import copy
    q = copy.copy(rosio.SENSOR_QOS)
    q.depth = depth
    return q


def _wait_output(ex, intake, out, p, log, pending) -> None:
    """Spin (input is buffered) until the output has ``min_subs`` subscriptions."""
    from gnss_ins_ekf import rosio
    need = p['min_subs']
    t0 = time.monotonic()
    next_log = t0
    while out.subscription_count() < need:
        now = time.monotonic()
        what = f'{out.topic} ({out.subscription_count()}/{need}), {len(pending)} input messages buffered'
        if p['wait_timeout'] and now - t0 >= p['wait_timeout']:
            raise rosio.NodeError(f'timed out after {p["wait_timeout"]:g} s waiting for subscribers on {what}')
        if now >= next_log:
            log.info(f'waiting for subscribers: {what}')
            next_log = now + 5.0
        ex.spin_once(timeout_sec=0.0)
        if not intake.take(BATCH):
            intake.wait(0.05)
    log.info(f'{out.topic}: {out.subscription_count()} subscriber(s) after {time.monotonic() - t0:.2f} s; '
             f'{len(pending)} buffered input messages to process first')


def warm_up(grade) -> None:
    """Run the grafting kernel once on a throw-away grafter (numba load/compile before any data)."""
    g = Grafter(grade, 'all', 0, nominal_rate_hz=100.0)
    g.push(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    g.push(0.01, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))


def _declare(node, rosio) -> dict:
    return rosio.declare_parameters(node, PARAMS, error_code=2)


def _forward_eos(out, p) -> bool:
    """Announce the output's end of stream once the subscribers' eos subscriptions matched; wait acks."""
    deadline = time.monotonic() + float(p['eos_wait'])
    while time.monotonic() < deadline and out.eos_subscription_count() < out.subscription_count():
        time.sleep(0.02)
    out.announce_end()
    return out.wait_acked(float(p['ack_timeout']) or None)


def main(args=None) -> int:
    from gnss_ins_ekf import rosio
    return rosio.run_node('graft_node', lambda: _run(args), args, USAGE,
                          errors=(ConfigError, GradeError))


if __name__ == '__main__':
    sys.exit(main())
