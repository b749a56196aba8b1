"""Exact synthetic bags for the analyzer node tests: a reference and two "solutions" with known errors.

``make_solution_bag(path, duration_s, rate_hz, ...)`` takes the reference drive and the known error
series of ``relacc_analyzer.runs.write_synthetic_experiment`` (a circle round the datum, heading
through +-180 deg; class ``gbias`` forward and smoothed) and writes one ROS 2 MCAP bag with

- ``/imu/reference`` sensor_msgs/Imu (the player needs an IMU topic; values are irrelevant),
- ``/datum`` sensor_msgs/NavSatFix (the experiment's datum),
- ``/reference/odometry`` nav_msgs/Odometry (frame ``map``, child ``base_link``),
- ``/solution/forward`` and ``/solution/smoothed`` nav_msgs/Odometry: the reference displaced by
  the known errors; the forward one also carries ``nan_rows`` (position x NaN) and, after sample
  ``dup_row``, a second message with that sample's stamp and different values,

all with log time = header stamp.  Returns a :class:`SolutionBag` with the raw CDR bytes per topic
(bag order), the trajectories decoded with the rosbags typestore (independent of the node's own
CDR parser) and the known error series.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from graft_imu.bagio import IMU, NAVSATFIX, ODOMETRY, BagReader, BagWriter, make_message, pad_cdr
from relacc_analyzer import runs
from relacc_analyzer.nav_errors import Trajectory

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synth_bag  # noqa: E402

DATUM_DEG = (30.5, 114.3, 20.0)
T0_NS = 1_700_000_000_000_000_000
GRADE = 'tactical'
SOLUTION_TOPICS = {'forward': '/solution/forward', 'smoothed': '/solution/smoothed'}


@dataclasses.dataclass
class SolutionBag:
    path: Path
    raw: dict            # topic -> [raw CDR bytes, ...] in bag order
    decoded: dict        # topic -> Trajectory (rosbags decoding of every message, bag order)
    truth: dict          # mode -> known errors (n, 9) at the reference stamps (before NaN/dup)
    stamps: np.ndarray   # reference stamps
    rate_hz: float
    nan_rows: tuple
    dup_row: int | None


def odometry_raw(typestore, stamp_ns, pos, quat_xyzw, vel, frame_id='map', child='base_link'):
    msg = make_message(typestore, ODOMETRY, {
        'header': {'stamp': int(stamp_ns), 'frame_id': frame_id},
        'child_frame_id': child,
        'pose': {'pose': {'position': dict(zip('xyz', map(float, pos))),
                          'orientation': dict(zip('xyzw', map(float, quat_xyzw)))},
                 'covariance': np.arange(36, dtype=np.float64) * 1e-6},
        'twist': {'twist': {'linear': dict(zip('xyz', map(float, vel))),
                            'angular': {'x': 0.01, 'y': -0.02, 'z': 0.03}}},
    })
    return pad_cdr(typestore.serialize_cdr(msg, ODOMETRY))


def decode_trajectory(raws, name):
    """Trajectory of serialized Odometry messages via the rosbags typestore (independent truth)."""
    from graft_imu.bagio import jazzy_typestore
    ts = jazzy_typestore()
    st, p, q, v = [], [], [], []
    for raw in raws:
        m = ts.deserialize_cdr(raw, ODOMETRY)
        st.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
        pp, oo, ll = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
        p.append((pp.x, pp.y, pp.z))
        q.append((oo.x, oo.y, oo.z, oo.w))
        v.append((ll.x, ll.y, ll.z))
    return Trajectory(np.array(st, np.int64), np.array(p), np.array(q), np.array(v), name=name)


def make_solution_bag(path, duration_s=20.0, rate_hz=200.0, seed=3, nan_rows=(), dup_row=None,
                      n_imu=400):
    path = Path(path)
    with tempfile.TemporaryDirectory() as tmp:
        truth_all = runs.write_synthetic_experiment(
            Path(tmp), duration_s=duration_s, rate_hz=rate_hz, grade=GRADE, seed=seed,
            classes=('gbias',), datum_deg=DATUM_DEG, t0_ns=T0_NS)
        infos = {m: runs.load_run(Path(tmp) / runs.run_name(GRADE, 'gbias', m)) for m in runs.MODES}
        ref = infos['forward'].load('reference')
        sols = {m: infos[m].load('solution') for m in runs.MODES}
    truth = {m: truth_all[(GRADE, 'gbias', m)] for m in runs.MODES}
    raw = {'/reference/odometry': [], **{t: [] for t in SOLUTION_TOPICS.values()}}
    with BagWriter(path) as w:
        ts = w.typestore
        w.add_topic('/imu/reference', IMU)
        w.add_topic('/datum', NAVSATFIX, qos='latched')
        for t in raw:
            w.add_topic(t, ODOMETRY)
        lat, lon, h = DATUM_DEG
        w.write('/datum', T0_NS, {'header': {'stamp': T0_NS, 'frame_id': 'map'}, 'latitude': lat,
                                  'longitude': lon, 'altitude': h, 'status': {'status': 0, 'service': 1}})
        for t, r, _g, _a in synth_bag.imu_messages(ts, n_imu, rate_hz, 1, t0_ns=T0_NS):
            w.write('/imu/reference', t, r)
        events = []
        for i in range(len(ref)):
            st = int(ref.stamp_ns[i])
            events.append((st, 0, '/reference/odometry',
                           odometry_raw(ts, st, ref.position[i], ref.orientation[i], ref.velocity[i])))
            for k, (mode, topic) in enumerate(SOLUTION_TOPICS.items(), 1):
                s = sols[mode]
                pos = s.position[i].copy()
                if mode == 'forward' and i in nan_rows:
                    pos[0] = math.nan
                events.append((st, k, topic, odometry_raw(ts, st, pos, s.orientation[i], s.velocity[i])))
                if mode == 'forward' and dup_row is not None and i == dup_row:
                    events.append((st, k, topic, odometry_raw(ts, st, pos + 5.0, s.orientation[i],
                                                              s.velocity[i])))
        for st, _k, topic, r in events:
            w.write(topic, st, r)
            raw[topic].append(r)
    decoded = {t: decode_trajectory(v, t) for t, v in raw.items()}
    return SolutionBag(path, raw, decoded, truth, ref.stamp_ns.copy(), float(rate_hz),
                       tuple(nan_rows), dup_row)


def bag_topic_raw(path, topic):
    """Raw messages of one topic of a bag, in order (via bagio)."""
    with BagReader(path) as r:
        return [bytes(raw) for _t, _mt, _ts, raw in r.messages([topic])]
