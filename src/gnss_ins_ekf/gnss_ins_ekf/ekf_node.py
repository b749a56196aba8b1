"""ekf_node: the loosely coupled GNSS/INS EKF (gnss_ins_ekf.ekf) as a ROS 2 node.

    scripts/ros2run gnss_ins_ekf ekf_node --ros-args --params-file src/gnss_ins_ekf/config/ekf_node.yaml \
        -p grade:=tactical [-r /imu/grafted:=/imu/reference]

Inputs (each remappable with ``-r``): ``/imu/grafted`` (sensor_msgs/Imu, FLU mean rates over the
interval ending at the stamp), ``/gnss/fix`` (sensor_msgs/NavSatFix of the antenna), the latched
``/datum`` (origin of ``map``), without a ``lever_arm`` parameter the latched ``/tf_static`` (the
IMU -> antenna transform) and, for the initial state only, ``/reference/odometry``; the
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

The node is a thin wrapper: the processing is ``gnss_ins_ekf.stream.EkfStream`` (buffering,
release rule, initial state, filter, counts), the parameters ``gnss_ins_ekf.ekf_params``, the
boundary conversion ``frames.solution_to_ros`` and the CDR ``gnss_ins_ekf.wire``.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import sys
import time

from . import contract, wire
from .ekf_params import PARAMS, check_params, make_initialiser
from .params import ConfigError
from .stream import EkfStream, ImuSample, StreamError, counts_line, warm_up, write_gnss_decisions

NODE_NAME = 'ekf'
#: a /tf_static publisher is known but no transform arrived yet: wait this many discovery_wait
TF_PUBLISHER_WAIT = 5.0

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
  lever_arm             IMU -> antenna [m], FRD; unset ([], default): the transform from the IMU
                        frame_id to the NavSatFix frame_id on /tf_static (as navsat_transform
                        takes its GPS offset), else 0 with a warning once discovery_wait s passed
                        after the first fix (5 x discovery_wait when /tf_static has a publisher
                        whose message has not arrived); the log says which source was used
  imu_rate, gap_factor, cov_rate, gnss_sigma_ned, gate_probability, init_pos_std,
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
  gnss_decisions_out    write this filter's decision on every fix at the end (JSON; '' = off)
  gnss_decisions_in     use another filter's decisions (a gnss_decisions_out file): its used fixes
                        without gate, its rejected ones not at all ('' = own chi-square gate)
  progress_period       [s] between progress log lines (0 = off)
"""

TOPIC_IMU, TOPIC_GNSS, TOPIC_REF, TOPIC_DATUM = (contract.IMU_GRAFTED, contract.GNSS_FIX,
                                                  contract.REFERENCE_ODOMETRY, contract.DATUM)
TOPIC_ODOM, TOPIC_FIX, TOPIC_SMOOTHED = contract.EKF_ODOMETRY, contract.EKF_FIX, contract.EKF_SMOOTHED


# =================================================================================================
# CDR (gnss_ins_ekf.wire): the IMU input read in place, the outputs encoded from arrays
# =================================================================================================
#: a serialized sensor_msgs/Imu -> (stamp_ns, frame_id, None, values): values[0:4] orientation
#: x, y, z, w, [4] orientation_covariance[0], [13:16] angular_velocity, [16:19] linear_acceleration
read_imu = wire.Reader(contract.IMU, 'orientation', 'orientation_covariance', 'angular_velocity',
                       'linear_acceleration')


def odometry_encoder(frame_id, child_frame_id) -> wire.Encoder:
    return wire.Encoder(contract.ODOMETRY, frame_id, child_frame_id)


def navsatfix_encoder(frame_id) -> wire.Encoder:
    """Status FIX (0), service GPS (1), covariance type DIAGONAL_KNOWN (2)."""
    return wire.Encoder(contract.NAVSATFIX, frame_id, status=0, service=1, position_covariance_type=2)


def encode_odometry(enc, stamps_ns, ros):
    """The Odometry messages (bytes) of ``solution_to_ros`` output ``ros``."""
    return enc.encode(stamps_ns, **{k: ros[k] for k in wire.FIELDS[contract.ODOMETRY]}).messages()


def encode_navsatfix(enc, stamps_ns, ros):
    return enc.encode(stamps_ns, latitude=ros['lat_deg'], longitude=ros['lon_deg'], altitude=ros['alt'],
                      position_covariance=ros['position_covariance']).messages()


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
    from rclpy.serialization import deserialize_message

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
        return _NodeRun(node, log, rosio, o, Imu, NavSatFix, Odometry, deserialize_message).run()
    finally:
        core_log.removeHandler(handler)
        rosio.destroy_node(node)


def publish_all(stream_pub, messages):
    """Publish raw messages in order (rosio.StreamPublisher retries a write that timed out because
    a subscriber is slow, so a slow subscriber throttles this node instead of failing it)."""
    pub = stream_pub.publish
    for m in messages:
        pub(m)


class _NodeRun:
    def __init__(self, node, log, rosio, o, Imu, NavSatFix, Odometry, deserialize):
        self.node, self.log, self.rosio, self.o = node, log, rosio, o
        self.Imu, self.NavSatFix, self.Odometry = Imu, NavSatFix, Odometry
        self.deserialize = deserialize
        mode = o['init']
        ini = make_initialiser(mode, o) if mode != 'auto' else None
        self.stream = EkfStream(o['imu_model'], o['config'], ini, live=o['live'],
                                max_gnss_latency=o['max_gnss_latency'], datum_fallback=o['datum'],
                                log=log, bad_input=o['bad_input'], lever_arm_source=o['lever_arm_source'],
                                gnss_decisions=o['gnss_decisions'])
        self.tf = []                     # StaticTransforms received on /tf_static
        self.imu_frame = self.gnss_frame = None
        self.t_first_fix = None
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
            ns, frame, _child, v = read_imu(raw)
            q, qc0, gyro, acc = v[0:4], v[4], v[13:16], v[16:19]
        except wire.MalformedMessage as err:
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
        if self.imu_frame is None:
            self.imu_frame = frame
        if not self.child:
            self.child = frame or 'base_link'
        st.add_imu(ImuSample(ns, gyro, acc, q, qc0))
        self.tracker.received(self.imu_topic)

    def on_gnss(self, m):
        if self.gnss_frame is None:
            self.gnss_frame = m.header.frame_id
            self.t_first_fix = time.monotonic()
        cov_type = int(m.position_covariance_type)
        self.stream.add_gnss(self.rosio.stamp_to_ns(m.header.stamp), m.latitude, m.longitude, m.altitude,
                             list(m.position_covariance), cov_type, int(m.status.status))
        self.tracker.received(self.gnss_topic)

    def on_reference(self, raw):
        st = self.stream
        if st.needs_reference:         # only the first message is decoded: it initialises
            try:
                m = self.deserialize(bytes(raw), self.Odometry)
            except Exception as err:  # noqa: BLE001
                st.fail(f'{self.ref_topic}: message #{st.ref_count + 1} is not a nav_msgs/Odometry ({err})')
                return
            p = m.pose.pose
            st.add_reference(self.rosio.stamp_to_ns(m.header.stamp), (p.position.x, p.position.y, p.position.z),
                             (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w),
                             (m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z))
        else:
            st.skip_reference()
        self.tracker.received(self.ref_topic)

    def on_tf_static(self, raw):
        from . import frames
        try:
            m = self.deserialize(raw, self.TFMessage)
        except Exception as err:  # noqa: BLE001
            self.log.warning(f'{self.tf_topic}: a message is not a tf2_msgs/TFMessage ({err}): ignored')
            return
        for t in m.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            self.tf.append(frames.StaticTransform(t.header.frame_id, t.child_frame_id, (tr.x, tr.y, tr.z),
                                                  (q.x, q.y, q.z, q.w)))

    def _decide_lever(self, ending=False):
        """No lever_arm parameter: the transform IMU frame_id -> NavSatFix frame_id on /tf_static, looked
        up once the first IMU sample and the first fix named the frames; without it after
        discovery_wait s (from the first fix; at the end of the input too) the lever arm is zero
        (warning).  Fixes, and the IMU samples after them, wait meanwhile."""
        st, o = self.stream, self.o
        if not st.lever_pending or self.imu_frame is None:
            return
        if self.gnss_frame is None:
            if st.gnss_done or ending:
                st.decide_lever_arm(self.tf, self.imu_frame, '', final=True, why=' (no GNSS fix received)')
            return
        waited = time.monotonic() - self.t_first_fix
        # a /tf_static publisher is known but its latched message has not arrived (a loaded
        # machine): wait up to TF_PUBLISHER_WAIT x discovery_wait; without a publisher, discovery_wait
        pubs = self.node.count_publishers(self.tf_topic)
        bound = o['discovery_wait'] * (TF_PUBLISHER_WAIT if pubs else 1.0)
        st.decide_lever_arm(self.tf, self.imu_frame, self.gnss_frame, final=waited >= bound,
                            why=f' within {bound:g} s of the first fix (discovery_wait'
                                f'{f" x {TF_PUBLISHER_WAIT:g}: {pubs} publisher(s) on /tf_static" if pubs else ""})')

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
            st.process(max_samples=self.o['publish_batch'])
        except StreamError as err:
            st.fail(err)
            return
        n = st.pending_rows()
        if n and (n >= self.o['publish_batch'] or self.o['live']):
            self._publish_forward()

    def _templates(self):
        if self.odom_tmpl is None:
            child = self.child or 'base_link'
            self.odom_tmpl = odometry_encoder(self.o['map_frame'], child)
            self.fix_tmpl = navsatfix_encoder(child)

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
            if not st.needs_reference:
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
        if o['lever_arm_source'] is None:
            # the lever arm from /tf_static (latched, as tf2's static listener: depth 100, taken in
            # the same pass as the IMU samples like /datum)
            import copy

            from tf2_msgs.msg import TFMessage
            self.TFMessage = TFMessage
            tf_qos = copy.copy(rosio.LATCHED_QOS)
            tf_qos.depth = 100
            self.tf_topic = node.resolve_topic_name(contract.TF_STATIC)
            self.intake.add(TFMessage, contract.TF_STATIC, tf_qos, self.on_tf_static)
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
        lever = (f'lever arm {[float(x) for x in o["config"].lever_arm]} m FRD (parameter)'
                 if o['lever_arm_source'] else
                 f'lever arm from {self.tf_topic} (IMU frame_id -> NavSatFix frame_id; 0 if absent '
                 f'{o["discovery_wait"]:g} s after the first fix)')
        log.info(f'filter: grade {m.name}, {lever}, imu_rate '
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
            if st.lever_pending:
                self._decide_lever()
            if self.ref_sub is not None and st.started:
                # the reference only initialises: stop receiving it (half of a replay's messages)
                self.node.destroy_subscription(self.ref_sub)
                self.ref_sub = None
            done = st.drained()
            if done and intake.take(batch):
                continue            # delivered meanwhile (the latched /datum): processed first
            if done and st.lever_pending and st.input_complete():
                self._decide_lever(ending=True)     # bounded by discovery_wait from the first fix
                if st.lever_pending:
                    intake.wait(0.02)
                    continue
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
                ros = st.solution_to_ros(sm, gyro, sl)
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
                'grade': o['imu_model'].name, 'config': dataclasses.asdict(st.config),
                'lever_arm': {'frd': list(st.config.lever_arm), 'source': st.lever_arm_source},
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
            rosio.write_summary(o['summary_file'], summary)
        if o['gnss_decisions_out'] and st.fatal is None:
            write_gnss_decisions(o['gnss_decisions_out'], st.gnss_decisions(), f'ekf_node grade {o["imu_model"].name}')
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
