"""Benchmark of the navigation core: IMU synthesis (inverse mechanization) of a 60-min, 200 Hz
synthetic drive (target <~ 20 s), free-INS throughput (single run, streaming class, Monte Carlo
batch), and the free-INS errors on clean data (dynamic drive and static); optionally the spline
trajectory of the real 1 Hz RTK drive (--rtk).

    scripts/ws-env python bench/bench_nav.py [--minutes 60] [--rate 200] [--seed 1] [--rtk]

Prints figures only; asserts nothing about time.
"""
import argparse
import pathlib
import time

import numpy as np

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth
from gnss_ins_ekf import inverse as inv
from gnss_ins_ekf import strapdown as sd
from gnss_ins_ekf import trajectory as tj

ROOT = pathlib.Path(__file__).resolve().parents[1]
RTK = ROOT.parent / 'shared' / 'data' / 'kf-gins-rtk' / 'GNSS-RTK.txt'


def errors(hist, truth, t, marks):
    ned = earth.geodetic_to_ned(hist.lat, hist.lon, hist.h, truth.lat, truth.lon, truth.h)
    out = []
    for m in marks:
        k = min(np.searchsorted(t, t[0] + m), t.size - 1)
        out.append((t[k] - t[0], np.linalg.norm(ned[k]), ned[k, 2],
                    np.abs(hist.v_ned[k] - truth.v_ned[k]).max(),
                    np.abs(att.attitude_error(hist.q_nb[k], truth.q_nb[k])).max()))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--minutes', type=float, default=60.0)
    ap.add_argument('--rate', type=float, default=200.0)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--rtk', action='store_true')
    a = ap.parse_args()
    dur = a.minutes * 60.0

    # warm-up (numba compile / cache load) on a tiny case
    tiny = tj.SyntheticDrive(0, 5.0)
    tt, th, tv = inv.synthesize_imu(tiny, a.rate)
    sd.run_free_ins(tt, th, tv, tiny.nav_state(tt[0]))
    sd.run_free_ins(tt, np.stack([th, th]), np.stack([tv, tv]), tiny.nav_state(tt[0]))

    t0 = time.perf_counter()
    drive = tj.SyntheticDrive(a.seed, dur)
    t1 = time.perf_counter()
    t, dth, dv = inv.synthesize_imu(drive, a.rate)
    t2 = time.perf_counter()
    print(f'synthetic drive {a.minutes:g} min: schedule {t1 - t0:.2f} s, {drive.summary()}')
    print(f'IMU synthesis {t.size} samples at {a.rate:g} Hz: {t2 - t1:.2f} s ({t.size / (t2 - t1):.0f} samples/s)')

    t3 = time.perf_counter()
    hist = sd.run_free_ins(t, dth, dv, drive.nav_state(t[0]))
    t4 = time.perf_counter()
    print(f'free INS batch: {t.size / (t4 - t3):.3e} samples/s')
    truth = drive.state(t)
    for el, dr, dd, dvel, dat in errors(hist, truth, t, [60, 600, 1800, 3600]):
        print(f'  clean dynamic free INS at {el:7.1f} s: |dr| {dr * 1e3:9.4f} mm (down {dd * 1e3:+9.4f} mm), '
              f'max|dv| {dvel:.1e} m/s, max|dphi| {dat:.1e} rad')

    n = min(t.size, 20000)
    ins = sd.Strapdown(*drive.nav_state(t[0]), dtheta_prev=dth[0], dvel_prev=dv[0], dt_prev=1 / a.rate)
    t5 = time.perf_counter()
    for k in range(1, n):
        ins.update(dth[k], dv[k], t[k] - t[k - 1])
    t6 = time.perf_counter()
    print(f'streaming Strapdown.update (Python call per sample): {(n - 1) / (t6 - t5):.3e} samples/s')

    # Monte Carlo at rest: 200 runs x 30 s
    lat, lon, h, rpy = drive.map.lat0, drive.map.lon0, drive.map.h0, np.radians([0.854, -2.035, 185.7])
    grid = inv.sample_grid(0.0, 30.0, a.rate)
    sth, sdv = inv.static_increments(lat, lon, h, rpy, grid)
    rng = np.random.default_rng(0)
    m = 200
    bth = sth[None] + rng.normal(0, 5e-8, (m,) + sth.shape)
    bdv = sdv[None] + rng.normal(0, 2e-6, (m,) + sdv.shape)
    init = (lat, lon, h, np.zeros(3), att.euler_to_quat(rpy))
    t7 = time.perf_counter()
    sd.run_free_ins(grid[1:], bth, bdv, init)
    t8 = time.perf_counter()
    print(f'Monte Carlo free INS {m} runs x {grid.size - 1} samples: {t8 - t7:.2f} s '
          f'({m * (grid.size - 1) / (t8 - t7):.3e} samples/s)')

    # static clean, 10 min
    grid = inv.sample_grid(0.0, 600.0, a.rate)
    sth, sdv = inv.static_increments(lat, lon, h, rpy, grid)
    hs = sd.run_free_ins(grid[1:], sth, sdv, init)
    ned = earth.geodetic_to_ned(hs.lat[-1], hs.lon[-1], hs.h[-1], lat, lon, h)
    print(f'clean static free INS at 600 s: |dr| {np.linalg.norm(ned) * 1e3:.2e} mm')

    if a.rtk:
        d = np.loadtxt(RTK)
        t9 = time.perf_counter()
        sp = tj.SplineTrajectory(d[:, 0], np.radians(d[:, 1]), np.radians(d[:, 2]), d[:, 3], d[:, 4:7])
        t10 = time.perf_counter()
        r = sp.residuals()
        ts, sth, sdv = inv.synthesize_imu(sp, a.rate)
        t11 = time.perf_counter()
        hs = sd.run_free_ins(ts, sth, sdv, sp.nav_state(ts[0]))
        tr = sp.state(ts)
        print(f'RTK spline: build {t10 - t9:.2f} s, residual RMS horizontal '
              f'{np.sqrt(np.mean(np.sum(r[:, :2] ** 2, 1))) * 100:.2f} cm, vertical '
              f'{np.sqrt(np.mean(r[:, 2] ** 2)) * 100:.2f} cm; IMU synthesis {ts.size} samples {t11 - t10:.2f} s')
        for el, dr, dd, dvel, dat in errors(hs, tr, ts, [60, 600]):
            print(f'  clean RTK-spline free INS at {el:7.1f} s: |dr| {dr * 1e3:9.4f} mm, max|dphi| {dat:.1e} rad')


if __name__ == '__main__':
    main()
