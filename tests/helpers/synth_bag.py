"""Exact synthetic bags for the player tests and benchmark (written with graft_imu.bagio).

``make_imu_gnss_bag(path, storage, n_imu, ...)`` writes ``n_imu`` sensor_msgs/Imu at ``imu_hz``
(log time = header stamp) on ``/imu/reference`` and one sensor_msgs/NavSatFix every
``gnss_every`` IMU samples (2.5 ms after that IMU sample) on ``/gnss/fix``.  Values come from a
seeded generator.  Returns ``{topic: [(log_time_ns, sha256_digest), ...]}`` of the raw CDR bytes
as written, which is the truth the subscriber's digests are compared with.

IMU messages are made by patching a typestore-serialized template (fast: ~1 us per message);
tests/test_player_synth.py checks that the patched bytes decode to the intended values.  All
payloads are in the 4-byte padded wire form (bagio.pad_cdr) that Fast DDS delivers.
"""
import hashlib
import struct

import numpy as np

from graft_imu.bagio import IMU, NAVSATFIX, BagWriter, make_message, pad_cdr

BASE_NS = 1_700_000_000_000_000_000


def imu_template(typestore, frame_id='imu_link'):
    """(template bytes, offsets) where offsets locate stamp, angular_velocity, linear_acceleration."""
    marks = [1.000000000123e-300 * (k + 1) for k in range(6)]
    msg = make_message(typestore, IMU, {
        'header': {'stamp': {'sec': 0x11223344, 'nanosec': 0x55667788}, 'frame_id': frame_id},
        'orientation': {'w': 1.0},
        'angular_velocity': dict(zip('xyz', marks[:3])),
        'linear_acceleration': dict(zip('xyz', marks[3:])),
    })
    msg.orientation_covariance[0] = -1.0
    raw = pad_cdr(typestore.serialize_cdr(msg, IMU))
    stamp = raw.find(struct.pack('<iI', 0x11223344, 0x55667788))
    av = raw.find(struct.pack('<ddd', *marks[:3]))
    la = raw.find(struct.pack('<ddd', *marks[3:]))
    assert min(stamp, av, la) >= 0
    return raw, (stamp, av, la)


def imu_messages(typestore, n, imu_hz=200.0, seed=7, t0_ns=BASE_NS, frame_id='imu_link'):
    """Yield (t_ns, raw, gyro(3), accel(3)) of n IMU samples (log time = header stamp)."""
    raw0, (o_st, o_av, o_la) = imu_template(typestore, frame_id)
    rng = np.random.default_rng(seed)
    gyro = rng.normal(0.0, 0.01, size=(n, 3))
    acc = rng.normal(0.0, 0.1, size=(n, 3)) + [0.0, 0.0, 9.8]
    dt_ns = round(1e9 / imu_hz)
    pack_st = struct.Struct('<iI').pack_into
    pack3 = struct.Struct('<ddd').pack_into
    for i in range(n):
        t = t0_ns + (i + 1) * dt_ns
        buf = bytearray(raw0)
        pack_st(buf, o_st, *divmod(t, 1_000_000_000))
        pack3(buf, o_av, *gyro[i])
        pack3(buf, o_la, *acc[i])
        yield t, bytes(buf), gyro[i], acc[i]


def fix_message(typestore, t_ns, k, lat0=30.5, lon0=114.3, h0=20.0):
    return pad_cdr(typestore.serialize_cdr(make_message(typestore, NAVSATFIX, {
        'header': {'stamp': t_ns, 'frame_id': 'gnss'},
        'status': {'status': 0, 'service': 1},
        'latitude': lat0 + 1e-6 * k, 'longitude': lon0 + 2e-6 * k, 'altitude': h0 + 0.01 * k,
        'position_covariance': [0.0001, 0, 0, 0, 0.0001, 0, 0, 0, 0.0004],
        'position_covariance_type': 2,
    }), NAVSATFIX))


def make_imu_gnss_bag(path, storage='mcap', n_imu=200_000, gnss_every=200, imu_hz=200.0, seed=7,
                      imu_topic='/imu/reference', gnss_topic='/gnss/fix', compression=None,
                      backwards_at=None, datum=None):
    """Write the bag; ``backwards_at=i`` makes IMU header stamp i go back by 1 ms (log time kept);
    ``datum=(lat, lon, h)`` adds one latched ``/datum`` NavSatFix at the bag start."""
    truth = {imu_topic: [], gnss_topic: []}
    with BagWriter(path, storage=storage, compression=compression) as w:
        w.add_topic(imu_topic, IMU)
        w.add_topic(gnss_topic, NAVSATFIX)
        ts = w.typestore
        if datum is not None:
            w.add_topic('/datum', NAVSATFIX, qos='latched')
            w.write('/datum', BASE_NS, {'header': {'stamp': BASE_NS, 'frame_id': 'map'},
                                        'latitude': datum[0], 'longitude': datum[1],
                                        'altitude': datum[2]})
        dt_ns = round(1e9 / imu_hz)
        for i, (t, raw, _g, _a) in enumerate(imu_messages(ts, n_imu, imu_hz, seed)):
            if backwards_at is not None and i == backwards_at:
                buf = bytearray(raw)
                struct.pack_into('<iI', buf, 4, *divmod(t - dt_ns - 1_000_000, 1_000_000_000))
                raw = bytes(buf)
            w.write(imu_topic, t, raw)
            truth[imu_topic].append((t, hashlib.sha256(raw).digest()))
            if (i + 1) % gnss_every == 0:
                tg = t + dt_ns // 2
                fraw = fix_message(ts, tg, (i + 1) // gnss_every)
                w.write(gnss_topic, tg, fraw)
                truth[gnss_topic].append((tg, hashlib.sha256(fraw).digest()))
    return truth
