"""Benchmark of the analyzer core: ADEV + eq. (20) ratios for 9 channels x 16 runs of a 60-min,
200 Hz experiment (target < 5 s), for both ADEV engines; optionally the whole relacc-report on
synthetic run directories of that size (--full).

    scripts/ws-env python bench/bench_analyzer.py [--minutes 60] [--rate 200] [--full]

Prints figures only; asserts nothing about time.
"""
import argparse
import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from relacc_analyzer import adev as A
from relacc_analyzer import report, runs


def adev_and_ratios(series, rate, engine, workers):
    """series: {(mode, class): (N, 9)} -> ratios per (mode, class) against (mode, 'all').

    Runs in ``workers`` threads, one run per thread, as relacc-report does."""
    def one(e):
        m = A.averaging_factors(e.shape[0])
        return A.oadev(e, rate, m / rate, engine=engine, workers=1)

    with ThreadPoolExecutor(workers) as ex:
        res = dict(zip(series, ex.map(one, series.values())))
    ratios = {}
    for (mode, cls), r in res.items():
        if cls != 'all':
            ratios[(mode, cls)] = A.impact_ratio(r.taus, r.adev, res[(mode, 'all')].adev)[0]
    return res, ratios


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--minutes', type=float, default=60.0)
    p.add_argument('--rate', type=float, default=200.0)
    p.add_argument('--full', action='store_true', help='also time relacc-report on run directories')
    args = p.parse_args()
    n = int(args.minutes * 60 * args.rate)
    rng = np.random.default_rng(0)
    classes = ('none', 'abias', 'asf', 'awn', 'gbias', 'gsf', 'gwn', 'all')
    series = {(mode, c): runs.synthetic_errors(n, args.rate, rng) for mode in ('forward', 'smoothed')
              for c in classes}
    print(f'experiment: {len(series)} runs x 9 channels x {n} samples ({args.minutes:g} min at '
          f'{args.rate:g} Hz), octave grid of {A.averaging_factors(n).size} taus (1 .. N/9 samples), '
          f'{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}')
    A.oadev(series[('forward', 'all')][:2000], args.rate, [1 / args.rate], engine='numba')  # JIT/cache
    out = {}
    for workers in sorted({1, A.default_workers()}):
        for engine in A.ENGINES:
            t0 = time.perf_counter()
            res, ratios = adev_and_ratios(series, args.rate, engine, workers)
            dt = time.perf_counter() - t0
            out[engine] = (res, ratios)
            print(f'ADEV + ratios, engine {engine:10s}, {workers} thread(s): {dt:6.2f} s  '
                  f'({dt / (len(series) * 9) * 1e3:.1f} ms per channel; target < 5 s: '
                  f'{"met" if dt < 5 else "MISSED"})')
    worst = max(np.nanmax(np.abs(out['numba'][0][k].adev / out['allantools'][0][k].adev - 1))
                for k in series)
    print(f'engines agree: max relative ADEV difference {worst:.1e}')

    if args.full:
        with tempfile.TemporaryDirectory(prefix='bench_analyzer_') as d:
            t0 = time.perf_counter()
            runs.write_synthetic_experiment(d + '/runs', duration_s=args.minutes * 60, rate_hz=args.rate)
            print(f'write 16 synthetic run directories: {time.perf_counter() - t0:.1f} s')
            for engine in A.ENGINES:
                t0 = time.perf_counter()
                rc = report.main([d + '/runs', '-o', d + f'/report-{engine}', '-q', '--adev-engine', engine])
                print(f'relacc-report (errors, ADEV, ratios, 11 figures), engine {engine:10s}: '
                      f'{time.perf_counter() - t0:6.1f} s (exit {rc})')


if __name__ == '__main__':
    main()
