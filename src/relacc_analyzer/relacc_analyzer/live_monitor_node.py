"""live_monitor_node: rolling Allan deviation of (grafted - clean) navigation solutions on /diagnostics.

    scripts/ros2run relacc_analyzer live_monitor_node --ros-args \\
        -p clean_topic:=/ekf/clean/odometry -p grafted_topic:=/ekf/grafted/odometry [-p period:=5.0]

The ROS side of live mode (``scripts/live.sh``): subscribes to the two nav_msgs/Odometry solutions
of the clean and the grafted EKF, pairs them by stamp and every ``period`` seconds publishes on
``/diagnostics`` (diagnostic_msgs/DiagnosticArray) one DiagnosticStatus per error channel (north,
east, down [m], velocity north, east, down [m/s], roll, pitch, yaw [deg]) with the overlapping ADEV
of the difference over the last ``window`` seconds at every octave tau, the mean over the
short-term band and the RMS (:mod:`relacc_analyzer.live_monitor`, pure numpy, does the work and
checks the parameters).

Datum (the origin of ``map``, needed to express the difference in the local NED frame): the
parameter ``datum`` when set, else the latched ``/datum`` topic, else the first valid fix on
``gnss_topic`` once no ``/datum`` arrived within ``DATUM_WAIT_S`` (2 s) of it (a latched message
can arrive after the first fix; the differences are buffered meanwhile; a datum a few metres off
changes the rotation by ~1e-6 rad).  Messages are decoded with
``gnss_ins_ekf.wire`` (raw CDR, the analyzer's own decoder).  Runs until Ctrl-C.
"""
from __future__ import annotations

import math
import sys
import time

from gnss_ins_ekf.params import ConfigError

from .live_monitor import PARAMS, check_params

NODE_NAME = 'live_monitor'
#: wall time the first fix waits for a latched /datum before it becomes the datum
DATUM_WAIT_S = 2.0

USAGE = """\
usage: live_monitor_node --ros-args [-p NAME:=VALUE ...]

Rolling ADEV of the difference grafted - clean of two nav_msgs/Odometry solutions, per channel, on
/diagnostics (diagnostic_msgs/DiagnosticArray) every `period` seconds.  Runs until Ctrl-C.

parameters:
  clean_topic     solution of the EKF fed with the clean IMU (default /ekf/clean/odometry)
  grafted_topic   solution of the EKF fed with the grafted IMU (default /ekf/grafted/odometry)
  gnss_topic      first fix = datum fallback (default /gnss/fix)
  datum           [lat_deg, lon_deg, h_m] when nobody publishes /datum
  label           text added to the diagnostic names (default: '')
  period          seconds between /diagnostics messages (default 5)
  window          rolling window [s] (default 60)
  rate_hz         solution rate [Hz] (0 = from the stamps)
  min_clusters    the longest tau keeps this many clusters (default 9)
  band            short-term band [lo, hi] s (default [0.005, 1.0])
  qos             reliable (default) | sensor_data
"""

def _run(args) -> int:
    from rclpy.node import Node
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import NavSatFix
    from gnss_ins_ekf import rosio

    from . import live_monitor as L
    from gnss_ins_ekf import wire
    from gnss_ins_ekf.contract import DIAGNOSTICS, ODOMETRY
    read_odometry = wire.Reader(ODOMETRY, 'position', 'orientation', 'twist_linear')

    node = Node(NODE_NAME)
    log = node.get_logger()
    try:
        spec = {k: ((None, d) if isinstance(v, float) or k in ('datum', 'band') else (v, d))
                for k, (v, d) in PARAMS.items()}
        raw = rosio.declare_parameters(node, spec)
        try:
            c = check_params(raw)
        except ConfigError as err:
            raise rosio.NodeError(str(err), code=2) from None
        state = {'mon': None, 'datum': c['datum_deg'], 'source': 'parameter datum' if c['datum_deg'] else None,
                 'buf': {'clean': [], 'grafted': []}, 'bad': 0, 'published': 0}

        def make_monitor():
            lat, lon, h = state['datum']
            state['mon'] = L.RollingAdev((math.radians(lat), math.radians(lon), h), c['window'],
                                         c['rate_hz'], c['min_clusters'], c['band'])
            log.info(f'datum ({lat:.9f}, {lon:.9f}, {h:.3f}) from {state["source"]}; window '
                     f'{c["window"]:g} s, period {c["period"]:g} s')

        def on_odom(which, raw_msg):
            try:
                st, _f, _c, v = read_odometry(raw_msg)
            except wire.MalformedMessage:
                state['bad'] += 1
                return
            state['buf'][which].append((st, v))

        def on_datum(m):
            if state['datum'] is None:
                state['datum'], state['source'] = (m.latitude, m.longitude, m.altitude), 'topic /datum'

        def on_fix(m):
            # only a candidate: a latched /datum can arrive after the first fix; it wins if it comes
            # within DATUM_WAIT_S of that fix (the data is buffered meanwhile)
            if state['datum'] is None and state.get('fix') is None and m.status.status >= 0 and all(
                    map(math.isfinite, (m.latitude, m.longitude, m.altitude))):
                state['fix'] = (m.latitude, m.longitude, m.altitude)
                state['fix_t'] = time.monotonic()

        qos = rosio.data_qos(c['qos'] == 'sensor_data')
        node.create_subscription(Odometry, c['clean_topic'], lambda r: on_odom('clean', r), qos, raw=True)
        node.create_subscription(Odometry, c['grafted_topic'], lambda r: on_odom('grafted', r), qos, raw=True)
        node.create_subscription(NavSatFix, rosio.DATUM_TOPIC, on_datum, rosio.LATCHED_QOS)
        node.create_subscription(NavSatFix, c['gnss_topic'], on_fix, rosio.SENSOR_QOS)
        pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        log.info(f'{node.resolve_topic_name(c["grafted_topic"])} - {node.resolve_topic_name(c["clean_topic"])} '
                 f'-> /diagnostics every {c["period"]:g} s')

        def publish():
            mon = state['mon']
            for which in ('clean', 'grafted'):
                rows = state['buf'][which]
                if rows and mon is not None:
                    import numpy as np
                    st = np.array([r[0] for r in rows], np.int64)
                    v = np.array([r[1] for r in rows], np.float64)
                    mon.add(which, st, v[:, 0:3], v[:, 3:7], v[:, 7:10])
                    state['buf'][which] = []
            res = None
            if mon is not None:
                mon.update()
                res = mon.result()
            arr = DiagnosticArray()
            arr.header.stamp = node.get_clock().now().to_msg()
            for name, level, msg, kv in L.diagnostic_fields(res, c['label']):
                s = DiagnosticStatus(level=bytes([level]), name=name, message=msg, hardware_id='relacc')
                s.values = [KeyValue(key=k, value=v) for k, v in kv]
                arr.status.append(s)
            pub.publish(arr)
            state['published'] += 1
            if mon is not None:
                cn = mon.counts
                log.info(f'/diagnostics #{state["published"]}: ' + (arr.status[0].message if res is None else
                         f'{res.samples} differences in {res.window_s:.1f} s at {res.rate_hz:.2f} Hz; '
                         f'N {arr.status[0].message}') + f'; clean {cn["clean"]}, grafted {cn["grafted"]}, '
                         f'matched {cn["matched"]}')

        ex = rosio.make_executor()
        ex.add_node(node)
        next_pub = time.monotonic() + c['period']
        try:
            while True:
                ex.spin_once(timeout_sec=0.05)
                if state['datum'] is None and state.get('fix') is not None \
                        and time.monotonic() - state['fix_t'] >= DATUM_WAIT_S:
                    state['datum'] = state['fix']
                    state['source'] = (f'the first fix on {c["gnss_topic"]} (no /datum within '
                                       f'{DATUM_WAIT_S:g} s of it)')
                if state['mon'] is None and state['datum'] is not None:
                    make_monitor()
                if time.monotonic() >= next_pub:
                    publish()
                    next_pub += c['period']
        finally:
            ex.shutdown()
    finally:
        rosio.destroy_node(node)


def main(args=None) -> int:
    from gnss_ins_ekf import rosio
    return rosio.run_node('live_monitor_node', lambda: _run(args), args, USAGE, errors=(ConfigError,))


if __name__ == '__main__':
    sys.exit(main())
