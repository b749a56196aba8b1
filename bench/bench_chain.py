#!/usr/bin/env python3
"""One ROS chain against its transport floor, in one sitting (issue 19): prints figures, asserts nothing.

    scripts/ws-env python bench/bench_chain.py [--duration 3600] [--bag BAG] [--repeat 1]

On one bag (``--bag``, else the synthetic drive ``bags/bench-<d>s`` of bench_experiment.py), back to back:
1. the transport floor (``bench_transport_floor.py``: the chain's four publishes and takes per
   sample with no node work, as many samples as the bag has IMU messages);
2. one chain through the four ROS nodes (``relacc-experiment --grades tactical --classes all
   --jobs 1``: the clean chain runs first, it is the reference of the ``all`` chain; the ``all``
   chain is the one timed, from the start of its processes to the end of the last);
3. chain / floor, the real-time factors (goal: chain >= 50x at 200 Hz, chain / floor <= 1.25),
   each node's wall and CPU time (``wait4``), and what the run depended on: load average before
   and after, cores, Python, PYTHONDONTWRITEBYTECODE, the compiled caches present (numba ``.nbi``
   index files and ``.pyc`` files under src/; ``make build`` makes both), the commit and whether
   the checkout is clean.
``--repeat N`` runs the pair N times (floor, chain, floor, chain, ...).
"""
import argparse
import importlib.util
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bench_experiment():
    spec = importlib.util.spec_from_file_location('bench_experiment', ROOT / 'bench' / 'bench_experiment.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def environment():
    src = ROOT / 'src'
    nbi = sum(1 for _ in src.rglob('*.nbi'))
    pyc = sum(1 for _ in src.rglob('*.pyc'))
    py = sum(1 for p in src.rglob('*.py') if '/test/' not in str(p))
    git = lambda *a: subprocess.run(['git', '-C', str(ROOT), *a], capture_output=True, text=True).stdout.strip()
    dirty = git('status', '--porcelain', '--untracked-files=no')
    return (f'{os.cpu_count()} cores, Python {platform.python_version()}, PYTHONDONTWRITEBYTECODE='
            f'{os.environ.get("PYTHONDONTWRITEBYTECODE", "unset")}, caches under src/: {nbi} numba index files, '
            f'{pyc} .pyc for {py} modules; commit {git("rev-parse", "--short", "HEAD")}'
            f'{" (modified files)" if dirty else " (clean)"}')


def floor(samples):
    t = time.monotonic()
    r = subprocess.run([sys.executable, str(ROOT / 'bench' / 'bench_transport_floor.py'), '--samples', str(samples)],
                       capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f'transport floor failed: {r.stderr[-2000:]}')
    m = re.search(r'wall ([0-9.]+) s from the first publish', r.stdout)
    cpu = sum(float(x) for x in re.findall(r'cpu ([0-9.]+) s', r.stdout))
    return float(m.group(1)), cpu, time.monotonic() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=3600.0, help='synthetic bag length [s] (default 3600)')
    ap.add_argument('--bag', help='use this bag instead of the synthetic one')
    ap.add_argument('--repeat', type=int, default=1, help='floor + chain pairs (default 1)')
    a = ap.parse_args()
    be = _bench_experiment()
    bag = Path(a.bag) if a.bag else ROOT / 'bags' / f'bench-{a.duration:g}s'
    if not a.bag and not (bag / 'metadata.yaml').is_file():
        print(f'making {bag} ...', flush=True)
        r, dt = be.sh(['relacc-basebag', 'synthetic', '--duration', a.duration, '--seed', 1, '--overwrite',
                       '-o', bag, '-q'])
        if r.returncode:
            raise SystemExit(r.stderr)
    print('environment:', environment())
    print(f'load average before: {" ".join(f"{x:.2f}" for x in os.getloadavg())}', flush=True)
    rows = []
    for k in range(a.repeat):
        tmp = Path(tempfile.mkdtemp(prefix='relacc-chain-'))
        try:
            # the floor first, with as many samples as the bag has IMU messages
            from relacc_analyzer.experiment.chains import bag_facts
            from relacc_analyzer.experiment.config import load_config
            facts = bag_facts(bag, load_config(None)['player'])
            n, dur = facts['imu_count'], facts['duration_s']
            f_wall, f_cpu, _ = floor(n)
            doc, _dt = be.experiment(bag, tmp / 'chain', '--grades', 'tactical', '--classes', 'all', '--jobs', '1',
                                     '--no-figures')
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        ch = [c for c in doc['chains'] if c['error_class'] == 'all'][0]
        c_wall = ch['duration_s']
        cpu = ch.get('node_cpu_s') or {}
        walls = {n_: w for n_, w in (ch.get('nodes') or {}).items() if isinstance(w, (int, float))}
        rows.append((f_wall, c_wall))
        print(f'pair {k + 1}: floor {f_wall:.1f} s ({dur / f_wall:.1f}x, CPU {f_cpu:.1f} s); chain {c_wall:.1f} s '
              f'({dur / c_wall:.1f}x real time); chain / floor {c_wall / f_wall:.2f}', flush=True)
        print('  node wall / CPU [s]: ' + ', '.join(
            f'{n_} {walls.get(n_, float("nan")):.1f} / {c:.1f}' for n_, c in cpu.items())
            + f'; CPU total {sum(cpu.values()):.1f} s', flush=True)
    print(f'load average after: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    print(f'bag {bag}: {n} IMU samples, {dur:.0f} s; goal chain >= 50x and chain / floor <= 1.25')


if __name__ == '__main__':
    sys.exit(main())
