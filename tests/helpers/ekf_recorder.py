"""Recorder process for the ekf_node tests and benchmark.

    python tests/helpers/ekf_recorder.py --out FILE.npz [--timeout S] TOPIC:TYPE [TOPIC:TYPE ...]

Subscribes (raw=True, RELIABLE + KEEP_ALL, EventsExecutor) to every TOPIC and tracks ``TOPIC/eos``
with gnss_ins_ekf.rosio.EosTracker; exits once every topic is complete (received == announced).
Writes FILE.npz: for topic k ``k_raw`` (uint8, all messages concatenated), ``k_len`` (int64 sizes,
arrival order), ``k_t`` (time.monotonic_ns of each arrival) and ``topics`` (JSON: name -> index,
count, announced eos count).  Exit status 0 when complete, 3 on timeout (file still written).
"""
import argparse
import json
import sys
import time

import numpy as np
import rclpy

from gnss_ins_ekf import rosio


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument('--out', required=True)
    ap.add_argument('--timeout', type=float, default=300.0)
    ap.add_argument('topics', nargs='+', help='TOPIC:pkg/msg/Type')
    a = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('ekf_recorder')
    tracker = rosio.EosTracker(node)
    data, times, subs = {}, {}, []
    clock = time.monotonic_ns
    for spec in a.topics:
        topic, msgtype = spec.rsplit(':', 1)
        buf, tbuf = [], []

        def cb(msg, buf=buf, tbuf=tbuf, name=topic):
            buf.append(msg)
            tbuf.append(clock())
            tracker.received(name)
        sub = node.create_subscription(rosio.message_class(msgtype), topic, cb, rosio.DATA_QOS, raw=True)
        name = tracker.track(sub)
        data[name], times[name] = buf, tbuf
        subs.append(sub)
    ex = rosio.make_executor()
    ex.add_node(node)
    t0 = time.monotonic()
    ok = False
    while time.monotonic() - t0 < a.timeout:
        ex.spin_once(timeout_sec=0.2)
        if tracker.all_complete():
            ok = True
            break
    arrays, meta = {}, {}
    for k, (name, buf) in enumerate(sorted(data.items())):
        arrays[f'{k}_raw'] = np.frombuffer(b''.join(buf), dtype=np.uint8)
        arrays[f'{k}_len'] = np.array([len(m) for m in buf], dtype=np.int64)
        arrays[f'{k}_t'] = np.array(times[name], dtype=np.int64)
        meta[name] = {'index': k, 'count': len(buf), 'announced': tracker.announced(name)}
    np.savez(a.out, topics=json.dumps({'complete': ok, 'pending': tracker.pending(), 'topics': meta}), **arrays)
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if ok else 3


if __name__ == '__main__':
    sys.exit(main())
