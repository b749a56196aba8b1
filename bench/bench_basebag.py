#!/usr/bin/env python3
"""Benchmark of relacc-basebag: time to generate a 60-minute, 200 Hz synthetic base bag (target < 60 s),
and the full real RTK drive (57 min) with its spline residuals.

    scripts/ws-env python bench/bench_basebag.py [--minutes 60] [--no-rtk] [--keep DIR]

Prints the wall-clock and CPU time of each phase (trajectory + inverse mechanization, bag writing)
and the bag size.  Bags are written to a temporary directory (removed afterwards unless --keep).
"""
import argparse
import pathlib
import shutil
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
RTK = ROOT.parent / 'shared' / 'data' / 'kf-gins-rtk' / 'GNSS-RTK.txt'


def _size(path):
    return sum(f.stat().st_size for f in pathlib.Path(path).rglob('*') if f.is_file())


def timed(label, fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    w, c = time.perf_counter() - w0, time.process_time() - c0
    print(f'  {label:<34s} {w:7.2f} s wall  {c:7.2f} s cpu', flush=True)
    return out, w


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--minutes', type=float, default=60.0)
    ap.add_argument('--no-rtk', action='store_true')
    ap.add_argument('--keep', default=None, help='write the bags under this directory and keep them')
    a = ap.parse_args()
    from graft_imu import basebag as bb
    from graft_imu import gnss_sim, importers

    tmp = pathlib.Path(a.keep) if a.keep else pathlib.Path(tempfile.mkdtemp(prefix='bench_basebag_'))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        dur = a.minutes * 60.0
        print(f'synthetic drive, {a.minutes:g} min at 200 Hz (seed 1):')
        data, w1 = timed('trajectory + inverse mechanization', lambda: bb.synthetic(seed=1, duration=dur))
        out = tmp / 'synthetic'
        counts, w2 = timed('write MCAP bag', lambda: bb.write_base_bag(out, data, overwrite=True))
        n = sum(counts.values())
        print(f'  total {w1 + w2:.1f} s (target < 60 s) for {n} messages '
              f'({counts[bb.TOPIC_IMU]} Imu, {counts[bb.TOPIC_ODOM]} Odometry, {counts[bb.TOPIC_FIX]} NavSatFix); '
              f'{_size(out) / 1e6:.0f} MB; write rate {n / w2 / 1e3:.0f}k msg/s')
        for note in data.notes:
            print(f'  {note}')
        del data
        if not a.no_rtk:
            if not RTK.exists():
                print(f'real RTK drive: skipped, {RTK} missing')
                return 0
            print(f'real RTK drive, full file ({RTK.name}), 200 Hz, GNSS = its own fixes:')
            fixes = importers.read_rtk(RTK)
            (_, rms_h, rms_v), _ = timed('spline of the IMU point',
                                          lambda: bb.spline_reference(fixes, gnss_sim.DEFAULT_LEVER_ARM))
            print(f'  spline residuals vs the {len(fixes)} fixes: RMS {100 * rms_h:.2f} cm horizontal, '
                  f'{100 * rms_v:.2f} cm vertical')
            data, w1 = timed('trajectory + inverse mechanization', lambda: bb.trajectory_file(RTK))
            out = tmp / 'rtk'
            counts, w2 = timed('write MCAP bag', lambda: bb.write_base_bag(out, data, overwrite=True))
            print(f'  total {w1 + w2:.1f} s for {sum(counts.values())} messages; {_size(out) / 1e6:.0f} MB')
    finally:
        if not a.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
