#!/usr/bin/env python3
"""Benchmark of KF-GINS against relacc end to end on the same bag: prints the figures, asserts nothing.

    scripts/ws-env python bench/bench_kfgins.py --kf-gins PATH [--bag BAG] [--repeat 2] [--keep]

KF-GINS (i2Nav-WHU, https://github.com/i2Nav-WHU/KF-GINS, C++, GPLv3) is not part of the project:
build it yourself (its own CMake, Release) and pass the binary with ``--kf-gins``.  Nothing of it is
copied or linked here; this script only writes its input files and runs it.

- **conversion** (not counted in KF-GINS's figure, printed): the bag is decoded with
  ``relacc_analyzer.batch.read_bag`` (the experiment's player settings, reference included) and
  written as KF-GINS text files in a temporary directory: IMU = FRD increments over the interval
  ending at each stamp (``frames.ros_imu_to_increments``, rate x dt as the EKF integrates),
  time = GPS seconds of week (bag stamps taken as GPS time, no leap seconds; relative time if the
  bag crosses a week boundary); GNSS = lat, lon, h and the N/E/D sigmas of the fix covariance (ENU
  in the bag; fixes with status < 0 dropped, unknown covariance -> ``EkfConfig.gnss_sigma_ned``);
  the yaml: initial state = the first reference message (as ``init reference``), NED velocity and
  ZYX roll/pitch/yaw of FRD w.r.t. NED, initial sigmas = ``EkfConfig`` defaults, IMU noise = the
  ``tactical`` grade (``ImuModel.table3``) in KF-GINS units, lever arm FRD from the bag's
  /tf_static (as ekf_node takes it).
- **runs**, back to back, ``--repeat`` times alternating: (a) the KF-GINS process, (b)
  ``relacc-solve BAG -o OUTDIR -p grade:=tactical`` (the same IMU model; forward + RTS smoother, both
  solutions and the sensor estimates written; skipped with a message when it is not on the PATH).  Each: wall
  time of the process and its peak RSS (``os.wait4`` ``ru_maxrss``: the largest process of the
  tree; for a child smaller than this process, which Linux credits with the parent's size at the
  fork, the child's own ``VmHWM`` polled from /proc instead, see :func:`timed`; the conversion runs
  in a process of its own so this one stays small).  Both are end to end: KF-GINS reads its text files and writes its own (navigation result,
  IMU errors and state sigmas at every IMU sample, ~0.6 kB a sample), relacc-solve reads the bag.
  The table gives the shortest wall time of the runs (all runs listed) and the largest peak RSS,
  samples/s = bag IMU samples / wall time, and the ratio KF-GINS wall / relacc wall; the load
  average before and after the runs and the cores.
- **sanity**: KF-GINS's position RMSE (IMU point, map ENU) against the bag's reference odometry at
  the same stamps, so that the figures are seen to come from the same problem solved.
The temporary directory is removed afterwards (``--keep`` keeps it).
"""
import argparse
import json
import math
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NS = 1_000_000_000
GPS_EPOCH_UNIX_NS = 315_964_800 * NS      # 1980-01-06 00:00:00 in unix time
WEEK_NS = 604_800 * NS
NAV_COLUMNS = 11                          # KF_GINS_Navresult.nav: week, sow, lat, lon, h, v NED, rpy
R2D = 180.0 / math.pi
ROOT = Path(__file__).resolve().parents[1]
POLL_S = 0.005                            # /proc/<pid>/status VmHWM poll period of a timed run


def _list(v, fmt='.10g'):
    return '[' + ', '.join(format(float(x), fmt) for x in v) + ']'


def week_origin(first_ns, last_ns):
    """Stamp [ns] of second 0 of KF-GINS's time axis: the GPS week of the first stamp, or (the bag
    crosses a week boundary or predates 1980) 1 s before the first stamp."""
    if first_ns >= GPS_EPOCH_UNIX_NS:
        w0 = GPS_EPOCH_UNIX_NS + (first_ns - GPS_EPOCH_UNIX_NS) // WEEK_NS * WEEK_NS
        if last_ns - w0 < WEEK_NS - NS:
            return w0, 'GPS seconds of week (bag stamps taken as GPS time)'
    return first_ns - NS, 'seconds since 1 s before the first IMU stamp (the bag crosses a GPS week)'


def convert(bag, out, grade='tactical'):
    """The bag as KF-GINS input files in ``out``, the facts of the conversion in ``out/facts.json``
    and the reference positions (map ENU) for the RMSE in ``out/reference.npz``.  Run in a process
    of its own (``--convert-to``), so that the timing process stays small (see :func:`timed`)."""
    import numpy as np
    from gnss_ins_ekf import attitude as att
    from gnss_ins_ekf import frames
    from gnss_ins_ekf.ekf import EkfConfig
    from gnss_ins_ekf.imu_model import ImuModel
    from relacc_analyzer import batch
    from relacc_analyzer.experiment.config import load_config

    data = batch.read_bag(bag, load_config()['player'], with_reference=True)
    ns = data.imu_ns
    n = int(ns.size)
    if n < 2 or data.ref_ns is None or not data.fixes:
        raise SystemExit(f'{bag}: need IMU, GNSS and a reference topic (IMU {n}, fixes {len(data.fixes)}, '
                         f'reference {0 if data.ref_ns is None else data.ref_ns.size})')
    if not np.all(np.diff(ns) > 0):
        raise SystemExit(f'{bag}: IMU stamps not strictly increasing')
    dt_nom = float(np.median(np.diff(ns))) / NS
    rate = int(round(1.0 / dt_nom))
    dts = np.diff(ns, prepend=ns[0] - int(round(dt_nom * NS))) / NS
    gaps = int(np.count_nonzero(dts >= 0.1))        # KF-GINS replaces such intervals with 1 / rate
    dth, dvl = frames.ros_imu_to_increments(data.gyro, data.acc, dts)
    w0, time_axis = week_origin(int(ns[0]), int(ns[-1]))
    t = (ns - w0) / NS
    imu_txt = out / 'imu.txt'
    np.savetxt(imu_txt, np.column_stack([t, dth, dvl]), fmt=['%.9f'] + ['%.17g'] * 6)

    cfg = EkfConfig()
    fix_rows, dropped = [], 0
    for f_ns, lat, lon, h, cov, cov_type, status in data.fixes:
        if status < 0 or not all(map(math.isfinite, (lat, lon, h))):
            dropped += 1
            continue
        if cov_type > 0 and min(cov[0], cov[4], cov[8]) > 0:
            std_ned = (math.sqrt(cov[4]), math.sqrt(cov[0]), math.sqrt(cov[8]))   # ENU covariance
        else:
            std_ned = tuple(cfg.gnss_sigma_ned)
        fix_rows.append(((f_ns - w0) / NS, lat, lon, h, *std_ned))
    gnss_txt = out / 'gnss.txt'
    np.savetxt(gnss_txt, np.array(fix_rows), fmt=['%.9f', '%.12f', '%.12f', '%.6f', '%.6f', '%.6f', '%.6f'])

    # initial state = the first reference message, as the EKF's init reference (EkfStream.from_reference)
    datum = (math.radians(data.datum_deg[0]), math.radians(data.datum_deg[1]), float(data.datum_deg[2]))
    v = data.ref_vals[0]
    lat0, lon0, h0 = (float(x) for x in frames.map_to_geodetic(np.asarray(v[0:3], float), datum))
    q_nb = frames.map_ros_to_q_nb(np.asarray(v[3:7], float), lat0, lon0, datum)
    v_ned = frames.body_flu_velocity_to_ned(np.asarray(v[7:10], float), q_nb)
    rpy = np.degrees(att.quat_to_euler(q_nb))
    rpy[2] %= 360.0
    if int(data.ref_ns[0]) != int(ns[0]):
        print(f'  note: first reference at {(int(data.ref_ns[0]) - int(ns[0])) / 1e6:+.3f} ms from the first IMU '
              'sample; KF-GINS starts its state at the first IMU sample', flush=True)
    lever = frames.lever_arm_from_tf(data.tf_static, data.frame_id, data.gnss_frame_id)
    lever_src = f'/tf_static {data.frame_id!r} -> {data.gnss_frame_id!r}'
    if lever is None:
        lever, lever_src = np.zeros(3), 'zero (no /tf_static between the IMU and GNSS frames)'

    m = ImuModel.table3(grade)
    taus = {m.gyro_bias_tau, m.accel_bias_tau, m.gyro_sf_tau, m.accel_sf_tau}
    if len(taus) != 1:
        print(f'  note: KF-GINS has one correlation time; using the gyro bias one ({m.gyro_bias_tau} s)')
    yaml_text = f"""# KF-GINS configuration written by relacc bench/bench_kfgins.py from {bag}
imupath: "{imu_txt}"
gnsspath: "{gnss_txt}"
outputpath: "{out}"
imudatalen: 7
imudatarate: {rate}
starttime: {t[0]:.9f}
endtime: -1
initpos: {_list((math.degrees(lat0), math.degrees(lon0), h0), '.12f')}
initvel: {_list(v_ned, '.9f')}
initatt: {_list(rpy, '.9f')}
initgyrbias: [0, 0, 0]
initaccbias: [0, 0, 0]
initgyrscale: [0, 0, 0]
initaccscale: [0, 0, 0]
initposstd: {_list(cfg.init_pos_std)}
initvelstd: {_list(cfg.init_vel_std)}
initattstd: {_list(np.degrees(cfg.init_att_std))}
imunoise:
  arw: {_list(m.gyro_arw * R2D * 60.0)}          # [deg/sqrt(h)]
  vrw: {_list(m.accel_vrw * 60.0)}          # [m/s/sqrt(h)]
  gbstd: {_list(m.gyro_bias * R2D * 3600.0)}        # [deg/h]
  abstd: {_list(m.accel_bias * 1e5)}        # [mGal]
  gsstd: {_list(m.gyro_sf * 1e6)}        # [ppm]
  asstd: {_list(m.accel_sf * 1e6)}        # [ppm]
  corrtime: {m.gyro_bias_tau / 3600.0:.10g}      # [h]
antlever: {_list(lever, '.9f')}
"""
    (out / 'kf-gins.yaml').write_text(yaml_text)
    np.savez(out / 'reference.npz', ns=np.asarray(data.ref_ns, np.int64),
             pos=np.asarray(data.ref_vals[:, 0:3], dtype=np.float64))
    facts = {'n_imu': n, 'rate': rate, 'gaps': gaps, 'n_fix': len(fix_rows), 'fix_dropped': dropped,
             'span_s': (int(ns[-1]) - int(ns[0])) / NS, 'w0': int(w0), 'time_axis': time_axis,
             'datum': datum, 'lever': [float(x) for x in lever], 'lever_src': lever_src, 'grade': grade,
             'yaml': str(out / 'kf-gins.yaml')}
    (out / 'facts.json').write_text(json.dumps(facts))


def _vmhwm_kib(pid):
    try:
        with open(f'/proc/{pid}/status', 'rb') as fh:
            for line in fh:
                if line.startswith(b'VmHWM:'):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def timed(cmd, cwd, log):
    """Run ``cmd``; returns (exit status, wall [s], peak RSS [MB]).

    Peak RSS: ``ru_maxrss`` of ``os.wait4`` (the largest process of the child's tree).  Linux
    counts in it the memory the child shared with this process before its exec (the parent's
    resident size at the fork), so a child that stays below this process's own peak gets, instead,
    the last ``VmHWM`` of ``/proc/<pid>/status`` polled every ``POLL_S`` while it runs (the high-water
    mark of the executed program's own memory; its children not included)."""
    own_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    hwm = 0
    with open(log, 'wb') as fh:
        t0 = time.monotonic()
        p = subprocess.Popen([str(c) for c in cmd], cwd=cwd, stdout=fh, stderr=subprocess.STDOUT)
        while True:
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            hwm = max(hwm, _vmhwm_kib(p.pid))
            time.sleep(POLL_S)
        wall = time.monotonic() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    kib = ru.ru_maxrss if ru.ru_maxrss > own_kib else hwm      # Linux: KiB
    return p.returncode, wall, kib / 1024.0


def tail(path, n=1500):
    b = Path(path).read_bytes()[-n:]
    return b.decode(errors='replace').replace('\r', '\n')


def kf_rmse(out, facts):
    """KF-GINS's IMU position against the reference odometry at the same stamps (map ENU)."""
    import numpy as np
    from gnss_ins_ekf import frames
    ref = np.load(out / 'reference.npz')
    nav = np.fromfile(out / 'KF_GINS_Navresult.nav', sep=' ')
    nav = nav[:nav.size // NAV_COLUMNS * NAV_COLUMNS].reshape(-1, NAV_COLUMNS)
    k_ns = np.rint(nav[:, 1] * NS).astype(np.int64) + facts['w0']
    ref_ns = ref['ns']
    j = np.clip(np.searchsorted(ref_ns, k_ns), 1, ref_ns.size - 1)
    j = np.where(np.abs(ref_ns[j - 1] - k_ns) < np.abs(ref_ns[j] - k_ns), j - 1, j)
    ok = np.abs(ref_ns[j] - k_ns) <= 100_000                      # 0.1 ms
    enu = frames.geodetic_to_map(np.radians(nav[ok, 2]), np.radians(nav[ok, 3]), nav[ok, 4], facts['datum'])
    e = enu - ref['pos'][j[ok]]
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    return {'rows': int(nav.shape[0]), 'matched': int(ok.sum()), 'rms_enu': rms,
            'rms_3d': float(np.sqrt(np.sum(rms ** 2))), 'max_3d': float(np.max(np.linalg.norm(e, axis=1)))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--kf-gins', required=True, help='the KF-GINS binary (built with its own CMake, Release)')
    ap.add_argument('--bag', help='the bag (default: bags/bench-3600s, the synthetic 60-min drive of '
                                  'bench_chain.py and bench_experiment.py, made here when missing)')
    ap.add_argument('--repeat', type=int, default=2, help='runs of each, alternating (default 2)')
    ap.add_argument('--keep', action='store_true', help='keep the temporary directory')
    ap.add_argument('--convert-to', help=argparse.SUPPRESS)     # internal: the conversion process
    a = ap.parse_args()
    if a.convert_to:
        convert(Path(a.bag).resolve(), Path(a.convert_to))
        return
    if a.bag is None:
        a.bag = ROOT / 'bags' / 'bench-3600s'
        if not (a.bag / 'metadata.yaml').is_file():
            print(f'making {a.bag} ...', flush=True)
            r = subprocess.run(['relacc-basebag', 'synthetic', '--duration', '3600', '--seed', '1', '--overwrite',
                                '-o', str(a.bag), '-q'], capture_output=True, text=True)
            if r.returncode:
                raise SystemExit(f'relacc-basebag failed: {r.stderr.strip()}')
    kf = Path(a.kf_gins).resolve()
    if not (kf.is_file() and os.access(kf, os.X_OK)):
        raise SystemExit(f'--kf-gins {a.kf_gins}: not an executable file')
    bag = Path(a.bag).resolve()
    solve = shutil.which('relacc-solve')
    tmp = Path(tempfile.mkdtemp(prefix='relacc-bench-kfgins-'))
    kf_dir = tmp / 'kf-gins'
    kf_dir.mkdir()
    runs = {'KF-GINS': [], 'relacc-solve': []}
    try:
        print(f'converting {bag} for KF-GINS ...', flush=True)
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, __file__, '--kf-gins', kf, '--bag', bag, '--convert-to', kf_dir])
        if r.returncode:
            raise SystemExit(f'conversion failed (exit status {r.returncode})')
        facts = json.loads((kf_dir / 'facts.json').read_text())
        print(f'  {time.monotonic() - t0:.1f} s (not counted): {facts["n_imu"]} IMU samples at {facts["rate"]} Hz, '
              f'{facts["n_fix"]} fixes ({facts["fix_dropped"]} dropped), {facts["span_s"]:.0f} s; time axis: '
              f'{facts["time_axis"]}; lever arm FRD {[round(x, 6) for x in facts["lever"]]} m from '
              f'{facts["lever_src"]}; IMU noise {facts["grade"]}', flush=True)
        if facts['gaps']:
            print(f'  note: {facts["gaps"]} IMU intervals >= 0.1 s: KF-GINS takes 1/{facts["rate"]} s for them')
        if solve is None:
            print('relacc-solve: not on the PATH (run under scripts/ws-env; not written yet?): its side is skipped',
                  flush=True)
        load_before = os.getloadavg()
        for k in range(a.repeat):
            rc, wall, rss = timed([kf, facts['yaml']], kf_dir, tmp / f'kf-gins-{k}.log')
            if rc != 0:
                print(tail(tmp / f'kf-gins-{k}.log'), file=sys.stderr)
                raise SystemExit(f'KF-GINS failed (exit status {rc})')
            cost = re.search(r'Cost ([0-9.eE+-]+) s', tail(tmp / f'kf-gins-{k}.log', 400))
            runs['KF-GINS'].append((wall, rss))
            print(f"  run {k + 1}: KF-GINS {wall:.2f} s, {rss:.1f} MB"
                  + (f' (its own clock: {float(cost.group(1)):.2f} s)' if cost else ''), flush=True)
            if solve is not None:
                out = tmp / f'relacc-solve-{k}'
                rc, wall, rss = timed([solve, bag, '-o', out, '-p', 'grade:=tactical'], tmp,
                                      tmp / f'relacc-solve-{k}.log')
                if rc != 0:
                    print(tail(tmp / f'relacc-solve-{k}.log'), file=sys.stderr)
                    raise SystemExit(f'relacc-solve failed (exit status {rc})')
                runs['relacc-solve'].append((wall, rss))
                print(f"  run {k + 1}: relacc-solve {wall:.2f} s, {rss:.1f} MB", flush=True)
                if not a.keep:
                    shutil.rmtree(out, ignore_errors=True)
        load_after = os.getloadavg()
        acc = kf_rmse(kf_dir, facts) if runs['KF-GINS'] else None
    finally:
        if a.keep:
            print(f'inputs and outputs kept in {tmp}')
        else:
            shutil.rmtree(tmp, ignore_errors=True)

    n = facts['n_imu']
    print()
    print(f'bag {bag}: {n} IMU samples at {facts["rate"]} Hz, {facts["n_fix"]} fixes, {facts["span_s"]:.0f} s')
    print(f'machine: {os.cpu_count()} cores ({len(os.sched_getaffinity(0))} usable); load average (1/5/15 min) '
          f'before {" ".join(f"{x:.2f}" for x in load_before)}, after {" ".join(f"{x:.2f}" for x in load_after)}')
    print(f'{"solver":<14} {"samples":>9} {"wall s":>8} {"samples/s":>10} {"peak RSS MB":>12}  all runs (wall s)')
    best = {}
    for name, rs in runs.items():
        if not rs:
            print(f'{name:<14} {"-":>9} {"-":>8} {"-":>10} {"-":>12}  skipped')
            continue
        wall = min(w for w, _ in rs)
        rss = max(r for _, r in rs)
        best[name] = wall
        print(f'{name:<14} {n:>9} {wall:>8.2f} {n / wall:>10.0f} {rss:>12.1f}  '
              + ', '.join(f'{w:.2f}' for w, _ in rs))
    if len(best) == 2:
        print(f'ratio KF-GINS wall / relacc-solve wall: {best["KF-GINS"] / best["relacc-solve"]:.2f} (best of '
              f'{a.repeat} each)')
    else:
        print('ratio KF-GINS wall / relacc-solve wall: - (relacc-solve skipped)')
    if acc:
        r = acc['rms_enu']
        print(f'sanity: KF-GINS position RMSE vs the bag reference ({acc["matched"]} of {acc["rows"]} epochs): '
              f'3D {acc["rms_3d"] * 100:.2f} cm (E {r[0] * 100:.2f}, N {r[1] * 100:.2f}, U {r[2] * 100:.2f} cm), '
              f'max {acc["max_3d"] * 100:.2f} cm')


if __name__ == '__main__':
    main()
