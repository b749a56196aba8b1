"""Raw sink for the graft_node tests: records every message of some Imu topics, tracks their eos.

    python tests/helpers/graft_sink.py --out DIR [--timeout S] [--qos reliable|sensor_data] TOPIC...

Subscribes (raw=True, EventsExecutor) to each TOPIC and to ``TOPIC/eos`` (gnss_ins_ekf.rosio.EosTracker);
exits once every topic is complete (received == announced).  Writes ``DIR/<k>.npz`` per topic k
(arguments order) with ``blob`` (uint8, the raw messages concatenated), ``lengths`` (int64) and
``t_ns`` (arrival time.monotonic_ns), and ``DIR/summary.json`` (count, announced, complete).
``--announce-matched`` prints ``MATCHED`` once every subscription has a publisher (for live
tests, whose publishers do not wait).  Exit 0 when complete, 3 on timeout.
"""
import argparse
import json
import pathlib
import sys
import time

import numpy as np
import rclpy

from gnss_ins_ekf import rosio


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument('--out', required=True)
    ap.add_argument('--timeout', type=float, default=300.0)
    ap.add_argument('--qos', default='reliable', choices=('reliable', 'sensor_data'))
    ap.add_argument('--announce-matched', action='store_true',
                    help='print MATCHED on stdout once every subscription has a publisher')
    ap.add_argument('topics', nargs='+')
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rclpy.init()
    from sensor_msgs.msg import Imu
    node = rclpy.create_node('graft_sink')
    tracker = rosio.EosTracker(node)
    bufs, times, names, subs = [], [], [], []
    clock = time.monotonic_ns
    for topic in a.topics:
        buf, tbuf = [], []

        def cb(msg, buf=buf, tbuf=tbuf, k=len(names)):
            buf.append(msg)
            tbuf.append(clock())
            tracker.received(names[k])
        sub = node.create_subscription(Imu, topic, cb, rosio.data_qos(a.qos == 'sensor_data'), raw=True)
        names.append(tracker.track(sub))
        bufs.append(buf)
        times.append(tbuf)
        subs.append(sub)
    ex = rosio.make_executor()
    ex.add_node(node)
    t0 = time.monotonic()
    ok = False
    matched = not a.announce_matched
    while time.monotonic() - t0 < a.timeout:
        ex.spin_once(timeout_sec=0.05 if not matched else 0.2)
        if not matched and all(s.get_publisher_count() > 0 for s in subs):
            matched = True
            print('MATCHED', flush=True)
        if tracker.all_complete():
            ok = True
            break
    summary = {'complete': ok, 'pending': tracker.pending(), 'topics': {}}
    for k, name in enumerate(names):
        buf = bufs[k]
        np.savez(out / f'{k}.npz', blob=np.frombuffer(b''.join(buf), dtype=np.uint8),
                 lengths=np.array([len(m) for m in buf], dtype=np.int64),
                 t_ns=np.array(times[k], dtype=np.int64))
        summary['topics'][name] = {'index': k, 'count': len(buf), 'announced': tracker.announced(name)}
    (out / 'summary.json').write_text(json.dumps(summary, indent=1))
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if ok else 3


def load(path):
    """The raw messages of one ``<k>.npz`` written by this sink, and their arrival times."""
    z = np.load(path)
    blob = z['blob'].tobytes()
    ends = np.cumsum(z['lengths'])
    starts = ends - z['lengths']
    return [blob[s:e] for s, e in zip(starts, ends)], z['t_ns']


if __name__ == '__main__':
    sys.exit(main())
