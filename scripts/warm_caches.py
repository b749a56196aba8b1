#!/usr/bin/env python3
"""Fill the caches every process of a fresh checkout would otherwise fill on its own (``make build``).

1. Bytecode: ``compileall`` of src/ -- where PYTHONDONTWRITEBYTECODE=1 is set no process writes
   ``.pyc`` files, so without this every node process compiles every module it imports from
   source, every time (Python still *reads* ``.pyc`` files with that variable set).
2. The numba kernels (``cache=True``: ``__pycache__/*.nbi|nbc`` beside the sources): a 30-s
   synthetic bag through relacc-basebag, one batch experiment on it (graft, EKF, analyzer,
   report), relacc-solve and ekf_node's warm-up -- so the first ROS chain of a fresh clone does not spend tens of
   seconds of CPU per node compiling them while its inputs pile up.

Run in the workspace environment (scripts/ws-env); prints one line; exit status 1 on failure.
"""
import compileall
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main():
    t0 = time.monotonic()
    ok = compileall.compile_dir(str(ROOT / 'src'), quiet=1, workers=0)
    if not ok:
        print('[setup] compileall: a module of src/ does not compile', file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory(prefix='relacc-warm-') as tmp:
        bag, out = Path(tmp) / 'bag', Path(tmp) / 'out'
        for cmd in (['relacc-basebag', 'synthetic', '--duration', '30', '--seed', '1', '-o', str(bag), '-q'],
                    ['relacc-experiment', str(bag), '--batch', '--grades', 'tactical', '--classes', 'all',
                     '--jobs', '1', '--no-figures', '-q', '-o', str(out / 'experiment')],
                    ['relacc-solve', str(bag), '-o', str(out / 'solve'), '-q']):
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode:
                print(f'[setup] warming the compiled caches: {" ".join(cmd[:1])} failed: '
                      f'{(r.stderr or r.stdout).strip().splitlines()[-1:]}', file=sys.stderr)
                return 1
    from gnss_ins_ekf.ekf import EkfConfig
    from gnss_ins_ekf.imu_model import ImuModel
    from gnss_ins_ekf.stream import warm_up
    warm_up(ImuModel.table3('tactical'), EkfConfig())     # ekf_node's own warm-up (sample by sample)
    nbi = sum(1 for _ in (ROOT / 'src').rglob('*.nbi'))
    print(f'[setup] caches warmed in {time.monotonic() - t0:.0f} s ({nbi} numba kernels, bytecode of src/)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
