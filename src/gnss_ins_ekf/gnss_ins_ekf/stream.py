"""The EKF as a stream of messages, without ROS: what ekf_node and the batch experiment drive.

:class:`EkfStream` buffers the inputs, applies the release rule, creates the filter once the datum
and the initial state (:class:`Initialiser`) are known, and hands out output rows and counts.

Verbs (in the spirit of KF-GINS's GIEngine: add data, process, read the state):
``set_datum``, ``add_imu`` (one :class:`ImuSample`) or ``add_imu_block`` (arrays), ``add_gnss``,
``add_reference``; ``imu_complete`` / ``gnss_complete`` / ``reference_complete`` at the ends of
the streams; ``process`` (the release rule: a sample stamped ``t`` goes once a fix stamped after
``t`` arrived or the GNSS stream ended; live: also once the IMU stream is ``max_gnss_latency``
ahead); ``take_rows`` (the processed samples); ``finish`` at the end of the input, then
``smoothed_solution``; ``counts``.  docs/ekf_node.md specifies time origin, intervals and counts.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
from typing import Any

import numpy as np

from . import align, attitude as att
from . import earth, frames
from .contract import GNSS_FIX, IMU_GRAFTED, REFERENCE_ODOMETRY
from .ekf import (DECISION_ACCEPT, DECISION_OWN, DECISION_REJECT, GNSS_STATUS, BadInputConfig, EkfConfig,
                  GnssInsEkf, GnssLog, InitialState)
from .ekf_math import O_NAV, O_STD
from .imu_model import ImuModel
from .params import ConfigError

NS = 1_000_000_000
INIT_MODES = ('auto', 'reference', 'parameters', 'auto_level')


class StreamError(RuntimeError):
    """The input cannot be processed (one line naming the topic); raised at the end of the input."""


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
    :class:`gnss_ins_ekf.align.Aligner` (levelling over ``level_duration`` s at rest, heading from
    the IMU orientation field or the GNSS course).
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
        self.aligner = align.Aligner(config.lever_arm, config.gnss_sigma_ned, level_duration, heading_min_speed,
                                     auto_vel_std, auto_att_std)
        self.description = ''
        self.info = {}
        self.warnings = []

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

    def auto_level(self, imu, fixes, imu_done, gnss_done):
        """``imu``: ImuSample sequence from the first sample on; ``fixes``: valid Fix sequence in
        arrival order.  Returns (ns, InitialState) or None (wait for more data); raises StreamError
        when the ended input cannot give an initial state."""
        al = self.aligner
        try:
            return al.align(imu, fixes, imu_done, gnss_done)
        except align.AlignmentError as err:
            raise StreamError(str(err)) from None
        finally:
            self.warnings.extend(al.warnings)
            al.warnings.clear()
            self.info, self.description = al.info, al.description


#: output row columns (float64): lat, lon, h, v_ned (3), q_nb (4), std (9), gyro_flu (3)
R_LAT, R_V, R_Q, R_STD, R_GYRO, W_ROW = 0, 3, 6, 10, 19, 22


class EkfStream:
    """The node's processing without ROS: feed messages in any arrival order that keeps each
    topic's order, call ``process()``; processed samples come out of ``take_rows()`` (see the
    module text for the verbs).  Public attributes are read-only."""

    def __init__(self, imu_model: ImuModel, config: EkfConfig, initialiser: Initialiser | None,
                 live=False, max_gnss_latency=0.5, datum_fallback=None, log=None, bad_input=None,
                 gnss_decisions=None, lever_arm_source='parameter', spill_dir=None):
        self.imu_model = imu_model
        self.spill_dir = spill_dir       # GnssInsEkf spill_dir: rows on disk (relacc-solve)
        # {fix stamp ns: True (use, no gate) | False (reject)}: another filter's decisions on the same
        # fixes (``gnss_decisions()`` of the experiment's clean chain); a fix not in it is gated here
        self.shared_decisions = dict(gnss_decisions or {})
        self._fix_ns = []                # stamps of the fixes the filter queued, in order
        self.config = config
        # lever arm: given ('parameter'), or None = to be decided (decide_lever_arm: /tf_static, else
        # zero).  Until it is decided fixes are held, and so are the IMU samples after a held fix
        self.lever_arm_source = lever_arm_source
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

    # --- state --------------------------------------------------------------------------------------
    @property
    def started(self):
        """The filter exists (datum and initial state known)."""
        return self.filter is not None

    @property
    def lever_pending(self):
        """The lever arm is not decided yet (no parameter; see ``decide_lever_arm``)."""
        return self.lever_arm_source is None

    def decide_lever_arm(self, transforms, imu_frame, gnss_frame, final=False, why=''):
        """Take the lever arm from the static transforms (``frames.StaticTransform``) between the
        IMU's and the fixes' frame_id, as ekf_node and batch mode do when ``lever_arm`` is not set.
        Returns True once decided; without a transform it stays pending unless ``final``, which
        decides zero with a warning naming the frames and ``why``."""
        if not self.lever_pending:
            return True
        lever = frames.lever_arm_from_tf(transforms, imu_frame, gnss_frame)
        if lever is not None:
            self._set_lever_arm(lever, f'tf {imu_frame!r} -> {gnss_frame!r} on /tf_static')
            return True
        if not final:
            return False
        self._set_lever_arm((0.0, 0.0, 0.0), 'default zero')
        self.log.warning(f'lever arm: no transform from {imu_frame!r} (IMU frame_id) to {gnss_frame!r} '
                         f'(NavSatFix frame_id) on /tf_static{why}: using [0, 0, 0] m; set the parameter '
                         'lever_arm or publish the transform')
        return True

    def _set_lever_arm(self, lever_frd, source):
        lever = tuple(float(x) for x in lever_frd)
        self.config = dataclasses.replace(self.config, lever_arm=lever)
        self.lever_arm_source = source
        if self.init is not None:
            self.init.aligner.lever_arm = lever
        if self.filter is not None:
            self.filter.set_lever_arm(lever)
            for fx in self.fixes_pending:
                self._add_fix(fx)
            self.fixes_pending = []
        self.log.info(f'lever arm {[round(x, 6) for x in lever]} m FRD (IMU -> antenna) from {source}')

    def _lever_blocks(self):
        """Processing waits for the lever arm: a fix is held, or auto_level needs it."""
        return self.lever_pending and (bool(self.fixes_pending) or self.filter is None and (
            self.init is None or self.init.mode == 'auto_level'))

    @property
    def needs_reference(self):
        """No reference message yet (only the first one initialises)."""
        return self.ref_first is None

    def fail(self, message):
        """Record a fatal input error (one line); the caller stops and calls ``finish``."""
        self.fatal = str(message)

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

    def add_imu(self, s: ImuSample):
        """One IMU sample (queued; ``process`` runs it)."""
        self.n_imu += 1
        if self.base_ns is None:
            self.base_ns = (s.ns // NS) * NS
        if s.ns > self.imu_newest:
            self.imu_newest = s.ns
        self.imu_q.append(s)

    def add_imu_block(self, ns, gyro, acc, q_xyzw, q_cov0, rows=True):
        """Many IMU samples: ``ns`` (N,) int64 stamps, ``gyro``/``acc`` (N, 3) FLU mean rates,
        ``q_xyzw`` (N, 4), ``q_cov0`` (N,).  The same numbers as ``add_imu`` of each sample then
        ``process``; when nothing is queued before them and the filter takes every one (finite,
        increasing, after the initial time, released), in one kernel call.  Returns the number of
        samples processed so (0: they were queued for ``process``).  ``rows=False``: the output rows
        of that one call are not kept for ``take_rows`` (a caller that reads the solution from
        ``finish`` and has the samples' stamps and gyro itself)."""
        ns = np.asarray(ns, dtype=np.int64)
        n = ns.shape[0]
        if n == 0:
            return 0
        gyro = np.asarray(gyro, dtype=np.float64).reshape(n, 3)
        acc = np.asarray(acc, dtype=np.float64).reshape(n, 3)
        samples = (ImuSample(int(ns[i]), tuple(gyro[i].tolist()), tuple(acc[i].tolist()),
                             tuple(q_xyzw[i].tolist()), float(q_cov0[i])) for i in range(n))
        if self.imu_q:
            for s in samples:
                self.add_imu(s)
            return 0
        first = next(samples)
        self.add_imu(first)
        if self.filter is None:
            try:
                self._try_start()
            except StreamError:
                pass                     # raised again by process / finish
        prev = self.prev_ns
        if (self.filter is None or len(self.imu_q) != 1 or self.imu_q[0] is not first
                or (prev is not None and ns[0] <= prev)
                or (prev is None and self.init_t_ns is not None and ns[0] <= self.init_t_ns)
                or not np.all(np.diff(ns) > 0) or not np.isfinite(gyro).all() or not np.isfinite(acc).all()):
            for s in samples:
                self.add_imu(s)
            return 0
        self.imu_newest = max(self.imu_newest, int(ns[-1]))
        if not self._releasable(int(ns[-1])):
            for s in samples:
                self.add_imu(s)
            return 0
        self.imu_q.popleft()
        self.n_imu += n - 1
        if prev is None:
            dts = np.empty(n)
            dts[0] = self._dt(int(ns[0]), None)
            dts[1:] = np.diff(ns) / NS
        else:
            dts = np.diff(ns, prepend=np.int64(prev)) / NS
        self._run_block(ns, gyro, acc, dts, rows)
        return n

    def add_gnss(self, ns, lat_deg, lon_deg, h, cov_enu, cov_type, status):
        """One NavSatFix of the antenna: stamp, lat/lon [deg], h, covariance ENU (9), its type, status."""
        self.n_gnss += 1
        if ns > self.gnss_wm:
            self.gnss_wm = ns
        if status < 0:
            self.node_rej['gnss']['no_fix'] += 1
            self._warn_once('nofix', f'{GNSS_FIX}: fix at stamp {ns} ns has status {status} (no fix): rejected')
            return
        cov = None
        if cov_type > 0:
            c = np.asarray(cov_enu, dtype=np.float64).reshape(3, 3)
            cov = frames.cov_enu_to_ned(c)           # the filter checks it (fallback + warning if not PD)
        else:
            self._warn_once('cov0', f'{GNSS_FIX}: fix at stamp {ns} ns has position_covariance_type 0 '
                                    f'(unknown): using gnss_sigma_ned = {list(self.config.gnss_sigma_ned)} m')
        fx = Fix(ns, math.radians(lat_deg), math.radians(lon_deg), float(h), cov)
        if all(map(math.isfinite, (fx.lat, fx.lon, fx.h))):
            if self.filter is None:
                self.fixes_seen.append(fx)
            if self.datum is None and self.datum_from_fix:
                self.set_datum(lat_deg, lon_deg, h, f'first valid fix (stamp {ns} ns)')
        if self.filter is None or self.lever_pending:
            self.fixes_pending.append(fx)
        else:
            self._add_fix(fx)

    def add_reference(self, ns, pos_enu, q_xyzw, v_flu):
        """A reference Odometry (pose map ENU, orientation FLU w.r.t. ENU, twist body FLU); only the
        first initialises."""
        self.ref_count += 1
        if self.ref_first is None:
            self.ref_first = (ns, tuple(pos_enu), tuple(q_xyzw), tuple(v_flu))

    def skip_reference(self):
        """A reference message after the first, counted without decoding."""
        self.ref_count += 1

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
        self._warn_once(f'imu_{reason}', f'{IMU_GRAFTED}: {detail}: rejected')

    def reject_gnss(self, reason, detail):
        self.n_gnss += 1
        self.node_rej['gnss'][reason] += 1
        self._warn_once(f'gnss_{reason}', f'{GNSS_FIX}: {detail}: rejected')

    # --- decisions ----------------------------------------------------------------------------------
    def decide_init(self, initialiser):
        if self.init is None:
            self.init = initialiser
            if not self.lever_pending:
                initialiser.aligner.lever_arm = self.config.lever_arm

    def _t(self, ns):
        return (ns - self.base_ns) / NS

    def _try_start(self):
        """Create the filter once the datum and the initial state are known."""
        if self.filter is not None or self.init is None or self.datum is None or self.base_ns is None:
            return False
        ini = self.init
        if self.lever_pending and ini.mode == 'auto_level':
            return False
        if ini.mode == 'reference':
            if self.ref_first is None:
                if self.ref_done:
                    raise StreamError(f'init reference: {REFERENCE_ODOMETRY} ended without a message')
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
        self.filter = GnssInsEkf(self.imu_model, st, self.config, bad_input=self.bad_input, spill_dir=self.spill_dir)
        self.fixes_seen = []
        if not self.lever_pending:
            for fx in self.fixes_pending:
                self._add_fix(fx)
            self.fixes_pending = []
        return True

    def _add_fix(self, fx):
        d = self.shared_decisions.get(fx.ns)
        dec = DECISION_OWN if d is None else DECISION_ACCEPT if d else DECISION_REJECT
        if self.filter.add_gnss(self._t(fx.ns), fx.lat, fx.lon, fx.h, fx.cov_ned, dec):
            self._fix_ns.append(fx.ns)

    def gnss_decisions(self):
        """``{fix stamp ns: used}`` of every fix this filter decided on (used, or rejected by its
        gate or a shared decision); fixes it could not judge (late, bad innovation covariance,
        never processed) are left out.  After ``finish``."""
        if self.filter is None or getattr(self.filter, 'gl', None) is None:
            return {}
        status = GnssLog(self.filter.gl).status.tolist()
        used, gated, shared = (GNSS_STATUS.index(k) for k in ('used', 'gated', 'rejected_shared'))
        return {ns: st == used for ns, st in zip(self._fix_ns, status) if st in (used, gated, shared)}

    # --- processing -----------------------------------------------------------------------------------
    def _releasable(self, ns):
        if self.lever_pending and self.fixes_pending:
            return False
        if self.gnss_done or self.gnss_wm > ns:
            return True
        return self.live and (self.imu_done or self.imu_newest - ns >= self.max_latency_ns)

    def _run_block(self, stamps, gyro, acc, dts, rows=True):
        """Samples the filter accepts every one of, in one kernel call (one output row each, kept
        for ``take_rows`` unless ``rows`` is false)."""
        f = self.filter
        k = stamps.shape[0]
        dth, dvl = frames.ros_imu_to_increments(gyro, acc, dts)
        n0 = f.n_processed
        f.add_imu_arrays((stamps - self.base_ns) / NS, dth, dvl)
        if f.n_processed - n0 != k:
            raise StreamError(f'internal: the filter accepted {f.n_processed - n0} of {k} samples '
                              'that it should all accept')
        self.prev_ns = int(stamps[-1])
        if rows:
            self._rows.append(self._to_rows(f.last_rows(k), gyro))
            self._row_ns.append(stamps)
            self._n_pending += k

    def process(self, max_samples=None):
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
            self._run_block(stamps, gyro, acc, np.diff(stamps, prepend=np.int64(self.prev_ns)) / NS)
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
        if self._lever_blocks():
            return False
        if self.filter is None:
            return bool(self.imu_q) and self.init is not None and self.datum is not None
        return bool(self.imu_q) and self._releasable(self.imu_q[0].ns)

    def pending_rows(self):
        return self._n_pending

    def held(self):
        """IMU samples received and not processed yet."""
        return len(self.imu_q)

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

    def drained(self):
        """The input is complete and nothing more can be processed before ``finish``."""
        return self.input_complete() and (not self.imu_q or (self.filter is None and (self.init is not None
                                                                                       or self.ref_done)))

    def waiting_for(self):
        what = []
        if self.lever_pending:
            what.append('lever arm (/tf_static)')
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
        """End of the input: process everything, close the filter.  Returns the forward Solution,
        or None (``fatal`` says why) when no initial state could be made (after counting everything
        as rejected)."""
        self.imu_done = True
        self.gnss_done = True
        if self.lever_pending:
            self.decide_lever_arm((), '', '', final=True, why=' before the end of the input')
        try:
            self.process()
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
        """Output rows -> the fields of the output messages (``frames.solution_to_ros``)."""
        return frames.solution_to_ros(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, R_V:R_V + 3],
                                      rows[:, R_Q:R_Q + 4], rows[:, R_STD:R_STD + 9], rows[:, R_GYRO:R_GYRO + 3],
                                      self.datum, self.rate_var)

    def solution_to_ros(self, sol, gyro_flu, k=slice(None)):
        """Samples ``k`` of a Solution (e.g. ``smoothed_solution()``) with the samples' gyro (FLU) ->
        the fields of the output messages."""
        return frames.solution_to_ros(sol.lat[k], sol.lon[k], sol.h[k], sol.v_ned[k], sol.q_nb[k], sol.std[k],
                                      gyro_flu[k], self.datum, self.rate_var)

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
                  'gnss_after_end', 'gnss_pending', 'gnss_rejected_shared'):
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


DECISIONS_FORMAT = 'relacc-gnss-decisions'


def write_gnss_decisions(path, decisions, source=''):
    """Write ``{fix stamp ns: used}`` (``EkfStream.gnss_decisions``) as JSON: format, version,
    source, ``stamp_ns`` and ``used`` lists in stamp order."""
    import json
    import os
    items = sorted(decisions.items())
    doc = {'format': DECISIONS_FORMAT, 'version': 1, 'source': source,
           'stamp_ns': [int(k) for k, _v in items], 'used': [bool(v) for _k, v in items]}
    tmp = f'{path}.tmp'
    with open(tmp, 'w') as f:
        json.dump(doc, f)
    os.replace(tmp, path)


def read_gnss_decisions(path):
    """``{fix stamp ns: used}`` of a :func:`write_gnss_decisions` file; ConfigError (one line) else."""
    import json
    try:
        with open(path) as f:
            doc = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ConfigError(f'gnss decisions file {path}: unreadable ({" ".join(str(err).split())})') from None
    if not isinstance(doc, dict) or doc.get('format') != DECISIONS_FORMAT or doc.get('version') != 1:
        raise ConfigError(f'gnss decisions file {path}: not a {DECISIONS_FORMAT} version 1 file')
    st, used = doc.get('stamp_ns'), doc.get('used')
    if not (isinstance(st, list) and isinstance(used, list) and len(st) == len(used)
            and all(isinstance(x, int) and not isinstance(x, bool) for x in st)
            and all(isinstance(x, bool) for x in used)):
        raise ConfigError(f'gnss decisions file {path}: stamp_ns (integers) and used (booleans) must be '
                          'lists of one length')
    return dict(zip(st, used))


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
    """One log line of ``EkfStream.counts()``."""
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
