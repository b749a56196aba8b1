"""Bags and raw Imu messages for the graft_node tests and benchmark (written with graft_imu.bagio).

- ``imu_raws(n, rate_hz, seed, ...)``: n serialized sensor_msgs/Imu (patched from the typestore
  template of ``synth_bag``) with seeded values; optional bad samples at given indices:
  ``nan_at``/``inf_at`` (value NaN/Inf), ``dup_at`` (stamp = previous stamp), ``back_at`` (stamp
  1 ms before the previous one).  Returns ``(raws, stamps_ns, gyro, accel)``, the exact truth.
- ``write_imu_bag(path, raws, stamps_ns, log_ns=None, topic=...)``: an IMU-only MCAP bag.
"""
import struct

import numpy as np

from graft_imu.bagio import IMU, BagWriter, jazzy_typestore

from synth_bag import BASE_NS, imu_template


def imu_raws(n, rate_hz=200.0, seed=11, t0_ns=BASE_NS, frame_id='imu_link', nan_at=(), inf_at=(),
             dup_at=(), back_at=(), jitter_ns=0, covariance=None):
    ts = jazzy_typestore()
    raw0, (o_st, o_av, o_la) = imu_template(ts, frame_id)
    if covariance is not None:     # (gyro var, accel var) on the diagonals of the template
        buf = bytearray(raw0)
        for off, v in ((o_av + 24, covariance[0]), (o_la + 24, covariance[1])):
            struct.pack_into('<9d', buf, off, v, 0, 0, 0, v, 0, 0, 0, v)
        raw0 = bytes(buf)
    rng = np.random.default_rng(seed)
    gyro = rng.normal(0.0, 0.02, size=(n, 3))
    acc = rng.normal(0.0, 0.2, size=(n, 3)) + [0.0, 0.0, 9.8]
    dt_ns = round(1e9 / rate_hz)
    stamps = t0_ns + dt_ns * np.arange(1, n + 1, dtype=np.int64)
    if jitter_ns:
        stamps = stamps + rng.integers(-jitter_ns, jitter_ns + 1, size=n)
    for i in nan_at:
        gyro[i, 1] = np.nan
    for i in inf_at:
        acc[i, 2] = np.inf
    for i in dup_at:
        stamps[i] = stamps[i - 1]
    for i in back_at:
        stamps[i] = stamps[i - 1] - 1_000_000
    pack_st = struct.Struct('<iI').pack_into
    pack3 = struct.Struct('<ddd').pack_into
    raws = []
    for i in range(n):
        buf = bytearray(raw0)
        pack_st(buf, o_st, *divmod(int(stamps[i]), 1_000_000_000))
        pack3(buf, o_av, *gyro[i])
        pack3(buf, o_la, *acc[i])
        raws.append(bytes(buf))
    return raws, stamps, gyro, acc


def write_imu_bag(path, raws, stamps_ns, log_ns=None, topic='/imu/reference'):
    """IMU-only bag; log time = ``log_ns`` (default: strictly increasing copy of the stamps)."""
    if log_ns is None:
        log_ns = np.maximum.accumulate(np.asarray(stamps_ns))
        log_ns = log_ns + np.arange(len(log_ns))          # ties broken, order kept
    with BagWriter(path) as w:
        w.add_topic(topic, IMU)
        for t, raw in zip(log_ns, raws):
            w.write(topic, int(t), raw)
    return path
