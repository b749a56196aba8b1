"""Benchmark and studies of the 21-state EKF + RTS smoother (gnss_ins_ekf.ekf).

    scripts/ws-env python bench/bench_ekf.py [--minutes 60] [--rate 200] [--seed 1]
        throughput (IMU samples/s) of forward and forward+RTS on a synthetic drive with tactical
        `all` errors and 1 Hz GNSS, and the peak RSS (VmHWM) of a fresh process that loads the
        inputs and runs the filter and smoother.  Target: >= 46k samples/s forward+RTS, <= 1 GB.
    ... --consistency [--seeds 20] [--minutes 10] [--grade tactical]
        NEES (21 and 9 states) and NIS of the `all` case of a grade over many seeds, time-averaged,
        with their 95 % chi-square bounds.
    ... --observability [--minutes 60] [--plot results/ekf_observability.png]
    ... --observability --sweep [--minutes 10]   (biases only: 12 seeds x both z signs, tau inf and 1 h)
        constant tactical biases and scale factors on the turning drive: estimates over time.
    ... --rtk [--minutes 57]
        the real KF-GINS RTK drive (../shared/data/kf-gins-rtk/GNSS-RTK.txt): spline trajectory as
        truth, IMU synthesised from it, tactical and MEMS `all` grafted, processed with the real RTK
        fixes and their sigmas; forward and smoothed RMSE.

Prints figures only; asserts nothing about time.
"""
import argparse
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth, ekf, inverse, trajectory
from gnss_ins_ekf.imu_model import ImuModel

ROOT = pathlib.Path(__file__).resolve().parents[1]
RTK = ROOT.parent / 'shared' / 'data' / 'kf-gins-rtk' / 'GNSS-RTK.txt'
LEVER = (0.136, -0.301, -0.184)
CH = ('N', 'E', 'D', 'vN', 'vE', 'vD', 'roll', 'pitch', 'yaw')


def vm(key):
    for line in open('/proc/self/status'):
        if line.startswith(key + ':'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def grafted(t, dth, dvl, grade, cls, seed, rate):
    from graft_imu.errors import Grafter
    g = Grafter(grade, cls, seed, nominal_rate_hz=rate)
    r = g.graft_increments(t, dth, dvl, return_components=True)
    assert r.keep.all()
    comp = r.components
    sens = np.concatenate([comp[:, 0], comp[:, 3], comp[:, 1], comp[:, 4]], 1)   # b_g, b_a, s_g, s_a
    return r.omega, r.f, sens, g.grade


def gnss(t, truth, idx, seed, sigma_h=0.01, sigma_v=0.02):
    from graft_imu.gnss_sim import simulate_gnss
    fx = simulate_gnss(t[idx], truth.lat[idx], truth.lon[idx], truth.h[idx], truth.q_nb[idx], LEVER,
                       sigma_h, sigma_v, seed)
    return fx.t, fx.lat, fx.lon, fx.h, fx.sigma_ned


def whole_seconds(t):
    return np.flatnonzero(np.abs(np.round(t) - t) < 1e-9)


def init_from(truth, k, p0_std=None, rng=None):
    init = ekf.InitialState(truth.lat[k], truth.lon[k], truth.h[k], tuple(truth.v_ned[k]), tuple(truth.q_nb[k]),
                            t=float(truth.t[k]))
    return init if rng is None else init.with_error(rng.standard_normal(9) * p0_std)


def drive_inputs(a):
    """Synthetic drive of ``a.minutes`` (seed ``a.seed``): t, clean increments, truth at t, 1 Hz indices."""
    drive = trajectory.SyntheticDrive(a.seed, a.minutes * 60.0)
    t, dth, dvl = inverse.synthesize_imu(drive, a.rate)
    truth = drive.state(t)
    return drive, t, dth, dvl, truth, whole_seconds(t)


def errors9(sol, truth):
    ned = earth.geodetic_to_ned(sol.lat, sol.lon, sol.h, truth.lat, truth.lon, truth.h)
    return np.concatenate([ned, sol.v_ned - truth.v_ned,
                           np.degrees(att.euler_difference(sol.rpy, truth.rpy))], 1)


def rmse(e):
    return np.sqrt(np.mean(e ** 2, 0))


def table(rows):
    print('  ' + ' '.join(f'{c:>9s}' for c in ('',) + CH))
    for name, v in rows:
        print('  ' + f'{name:>9s} ' + ' '.join(f'{x:9.2e}' for x in v))


# --- throughput and memory -------------------------------------------------------------------------
def child(path):
    d = np.load(path)
    rss_in = vm('VmRSS')
    cfg = ekf.EkfConfig(lever_arm=LEVER, imu_rate=float(d['rate']))
    imu = ImuModel.table3('tactical')
    init = ekf.InitialState(*d['init'][:3], tuple(d['init'][3:6]), tuple(d['init'][6:10]), t=float(d['t'][0]))
    fix = (d['gt'], d['glat'], d['glon'], d['gh'], d['gs'])
    n = d['t'].size
    # warm-up: load the compiled kernels on 10 s of data
    m = int(10 * float(d['rate']))
    ekf.run(d['t'][:m], d['dth'][:m], d['dvl'][:m], (fix[0][:10],) + tuple(x[:10] for x in fix[1:]), imu, init, cfg)
    t0 = time.perf_counter()
    f = ekf.GnssInsEkf(imu, init, cfg, expected_samples=n, expected_duration=float(d['t'][-1] - d['t'][0]))
    f.add_gnss_arrays(*fix)
    f.add_imu_arrays(d['t'], d['dth'], d['dvl'])
    f.finish()
    t1 = time.perf_counter()
    sm = f.smooth(with_cov=True)
    t2 = time.perf_counter()
    hwm = vm('VmHWM')
    print(f'  inputs loaded: RSS {rss_in:.0f} MiB')
    print(f'  forward:            {t1 - t0:6.2f} s  {n / (t1 - t0):9.0f} samples/s')
    print(f'  RTS backward+output:{t2 - t1:6.2f} s  ({f.ep.shape[0]} covariance epochs, '
          f'{f.up.shape[0]} update epochs)')
    print(f'  forward + RTS:      {t2 - t0:6.2f} s  {n / (t2 - t0):9.0f} samples/s   (target >= 46000)')
    print(f'  peak RSS (VmHWM) of this process: {hwm:.0f} MiB   (target <= 1024)')
    print(f'  counts: {sm.counts}')
    del f, sm
    # without the smoothed covariance
    f = ekf.GnssInsEkf(imu, init, cfg, expected_samples=n, expected_duration=float(d['t'][-1] - d['t'][0]))
    f.add_gnss_arrays(*fix)
    t0 = time.perf_counter()
    f.add_imu_arrays(d['t'], d['dth'], d['dvl'])
    f.finish()
    f.smooth(with_cov=False)
    t2 = time.perf_counter()
    print(f'  forward + RTS (mean only, no smoothed covariance): {n / (t2 - t0):9.0f} samples/s')


def bench(a):
    t0 = time.perf_counter()
    drive, t, dth, dvl, truth, gi = drive_inputs(a)
    dth, dvl, _, _ = grafted(t, dth, dvl, 'tactical', 'all', a.seed, a.rate)
    fix = gnss(t, truth, gi, a.seed)
    ns = drive.nav_state(t[0])
    print(f'{a.minutes:g} min drive at {a.rate:g} Hz: {t.size} IMU samples, {gi.size} fixes '
          f'(inputs made in {time.perf_counter() - t0:.1f} s)')
    with tempfile.TemporaryDirectory() as tmp:
        p = os.path.join(tmp, 'in.npz')
        np.savez(p, t=t, dth=dth, dvl=dvl, gt=fix[0], glat=fix[1], glon=fix[2], gh=fix[3], gs=fix[4],
                 rate=a.rate, init=np.r_[ns.lat, ns.lon, ns.h, ns.v_ned, ns.q_nb])
        del t, dth, dvl, truth, drive
        subprocess.run([sys.executable, __file__, '--child', p], check=True)


# --- consistency -----------------------------------------------------------------------------------
def consistency(a):
    from scipy.stats import chi2
    drive, t, dth0, dvl0, truth, gi = drive_inputs(a)
    cfg = ekf.EkfConfig(lever_arm=LEVER, imu_rate=a.rate)
    m = a.seeds
    nees21, nees9, nis_runs, nis_all = [], [], [], []
    rng = np.random.default_rng(1000 + a.seed)
    p0_std = np.r_[cfg.init_pos_std, cfg.init_vel_std, cfg.init_att_std]
    for s in range(m):
        dth, dvl, sens, grade = grafted(t, dth0, dvl0, a.grade, 'all', 100 + s, a.rate)
        imu = ImuModel.from_grade(grade)
        fix = gnss(t, truth, gi, 200 + s)
        f, fwd, _ = ekf.run(t, dth, dvl, fix, imu, init_from(truth, 0, p0_std, rng), cfg, smooth=False)
        k = f.epoch_sample_index()
        est = (fwd.lat[k], fwd.lon[k], fwd.h[k], fwd.v_ned[k], fwd.q_nb[k], fwd.sensors)
        ref = (truth.lat[k], truth.lon[k], truth.h[k], truth.v_ned[k], truth.q_nb[k], sens[k])
        e = ekf.error_state(est, ref)
        p = f.epoch_covariance('plus')
        nees21.append(ekf.nees(e, p))
        nees9.append(ekf.nees(e[:, :9], p[:, :9, :9]))
        nis = fwd.gnss.nis[fwd.gnss.status <= 1]
        nis_runs.append(nis.mean())
        nis_all.append(nis)
        print(f'  seed {s:2d}: time-averaged NEES21 {nees21[-1].mean():6.2f}  NEES9 {nees9[-1].mean():6.2f}  '
              f'NIS {nis.mean():5.3f} ({nis.size} fixes)  gated {f.counts["gnss_gated"]}')
    n21, n9 = np.array(nees21), np.array(nees9)
    kk = n21.shape[1]
    print(f'\n{a.grade} `all`, {m} seeds x {a.minutes:g} min at {a.rate:g} Hz, {kk} covariance epochs per run:')
    for name, arr, n in (('NEES (21 states)', n21, 21), ('NEES (9 nav states)', n9, 9)):
        avg = arr.mean(0)                            # Monte Carlo average per epoch
        lo, hi = chi2.ppf([0.025, 0.975], m * n) / m
        inside = np.mean((avg >= lo) & (avg <= hi))
        print(f'  {name}: time-averaged MC-mean {avg.mean():.3f} (dof {n}); 95 % bound of the '
              f'{m}-run mean [{lo:.3f}, {hi:.3f}] -> {"inside" if lo <= avg.mean() <= hi else "OUTSIDE"}; '
              f'epochs inside {100 * inside:.1f} %')
        per_run = arr.mean(1)
        print(f'     per-run time averages: min {per_run.min():.2f} median {np.median(per_run):.2f} '
              f'max {per_run.max():.2f}')
    allnis = np.concatenate(nis_all)
    kn = allnis.size
    lo, hi = chi2.ppf([0.025, 0.975], 3 * kn) / kn
    print(f'  NIS (3 dof): time-averaged over all {kn} fixes {allnis.mean():.4f}; 95 % bound '
          f'[{lo:.4f}, {hi:.4f}] -> {"inside" if lo <= allnis.mean() <= hi else "OUTSIDE"}')
    k1 = len(nis_all[0])
    lo1, hi1 = chi2.ppf([0.025, 0.975], 3 * k1) / k1
    inr = np.sum([(lo1 <= x <= hi1) for x in nis_runs])
    print(f'     per run ({k1} fixes): bound [{lo1:.3f}, {hi1:.3f}], {inr}/{m} runs inside '
          f'(expected ~{0.95 * m:.0f})')


# --- observability ---------------------------------------------------------------------------------
def observability(a):
    from gnss_ins_ekf.imu_model import TABLE_III
    dur = a.minutes * 60.0
    drive, t, dth, dvl, truth, gi = drive_inputs(a)
    tac = TABLE_III['tactical']
    true = np.r_[np.array([1, -1, 1]) * tac['gbias'], np.array([-1, 1, 1]) * tac['abias'],
                 np.array([1, -1, 1]) * tac['gsf'], np.array([1, 1, -1]) * tac['asf']]
    dt = 1 / a.rate
    d1 = (dth * (1 + true[6:9]) + true[0:3] * dt)
    d2 = (dvl * (1 + true[9:12]) + true[3:6] * dt)
    cfg = ekf.EkfConfig(lever_arm=LEVER, imu_rate=a.rate)
    f, fwd, sm = ekf.run(t, d1, d2, gnss(t, truth, gi, 3), ImuModel.table3('tactical'), init_from(truth, 0), cfg)
    te = fwd.epoch_t - t[0]
    sig = np.r_[[tac['gbias']] * 3, [tac['abias']] * 3, [tac['gsf']] * 3, [tac['asf']] * 3]
    names = [f'{n}_{x}' for n in ('b_g', 'b_a', 's_g', 's_a') for x in 'xyz']
    g = earth.gravity(truth.lat[0], truth.h[0])
    print(f'constant tactical errors (1 sigma) on a {a.minutes:g} min drive: estimate/true (fwd, smoothed)')
    for mark in (60, 300, 600, 1200, 1800, 3600):
        if mark > dur:
            continue
        k = min(np.searchsorted(te, mark), te.size - 1)
        r = fwd.sensors[k] / true
        print(f'  t={mark:5d} s  ' + ' '.join(f'{n}={x:5.2f}' for n, x in zip(names, r)))
    print('  smoothed (whole drive) ' + ' '.join(f'{n}={x:5.2f}' for n, x in zip(names, sm.sensors[0] / true)))
    print(f'  vertical accel: b_z - g s_z estimated/true = '
          f'{(fwd.sensors[-1, 5] - g * fwd.sensors[-1, 11]) / (true[5] - g * true[11]):.3f}')
    if a.plot:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        fig, axs = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
        for i, ax in enumerate(axs):
            for j, c in enumerate('xyz'):
                q = 3 * i + j
                ax.plot(te / 60, fwd.sensors[:, q] / sig[q], f'C{j}-', lw=1, label=f'{c} forward')
                ax.plot(te / 60, sm.sensors[:, q] / sig[q], f'C{j}--', lw=1, label=f'{c} smoothed')
                ax.fill_between(te / 60, (fwd.sensors[:, q] - fwd.sensors_std[:, q]) / sig[q],
                                (fwd.sensors[:, q] + fwd.sensors_std[:, q]) / sig[q], color=f'C{j}', alpha=0.12)
                ax.axhline(true[q] / sig[q], color=f'C{j}', lw=0.6, ls=':')
            ax.set_ylabel(['gyro bias', 'accel bias', 'gyro SF', 'accel SF'][i] + ' / 1 sigma')
            ax.set_ylim(-2, 2)
        axs[0].legend(ncol=3, fontsize=7)
        axs[-1].set_xlabel('time [min]')
        fig.suptitle('EKF estimates of constant tactical IMU errors (dotted: truth, band: forward 1 sigma)')
        fig.tight_layout()
        p = pathlib.Path(a.plot)
        p.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(p, dpi=110)
        print(f'  plot: {p}')


def observability_sweep(a):
    """Constant tactical biases only (1 sigma), 12 seeds x both signs of the z gyro bias, filter
    model random constant (consistent with the injection) and Gauss-Markov 1 h (the grade files')."""
    from gnss_ins_ekf.imu_model import TABLE_III
    tac = TABLE_III['tactical']
    minutes = a.minutes
    print(f'constant tactical biases, {minutes:g} min drives: estimate/true at the end (forward)')
    print('  seed sign_gz  tau   b_gx  b_gy  b_gz  b_ax  b_ay  b_az  sd(b_gz)/sigma')
    worst = {}
    for seed in range(1, 13):
        a.seed = seed
        drive, t, dth, dvl, truth, gi = drive_inputs(a)
        fix = gnss(t, truth, gi, 3)
        for sgz in (1.0, -1.0):
            bg = np.array([1.0, -1.0, sgz]) * tac['gbias']
            ba = np.array([-1.0, 1.0, 1.0]) * tac['abias']
            for tau in (np.inf, 3600.0):
                cfg = ekf.EkfConfig(lever_arm=LEVER, imu_rate=a.rate)
                _, fwd, _ = ekf.run(t, dth + bg / a.rate, dvl + ba / a.rate, fix,
                                    ImuModel.table3('tactical', tau), init_from(truth, 0), cfg, smooth=False)
                r = fwd.sensors[-1, 0:6] / np.r_[bg, ba]
                e = np.abs(r - 1)
                w = worst.setdefault(tau, [0.0, 0.0, 0])
                w[0] = max(w[0], e[[0, 1, 3, 4]].max())
                w[1] = max(w[1], e[2])
                w[2] += int(e[2] < 0.10)
                print(f'  {seed:4d} {sgz:+5.0f} {tau:6g} ' + ' '.join(f'{x:5.2f}' for x in r) +
                      f'  {fwd.sensors_std[-1, 2] / tac["gbias"]:.3f}', flush=True)
    bound = tac['arw'] / np.sqrt(minutes * 60.0) / tac['gbias']
    for tau, (wh, wz, nz) in worst.items():
        print(f'  tau={tau:g}: worst horizontal error {wh:.1%}; z gyro bias worst {wz:.1%}, within 10 % in '
              f'{nz}/24')
    print(f'  information bound for b_gz with perfectly known heading (ARW/sqrt(T)): {bound:.1%} of 1 sigma')


# --- real RTK drive --------------------------------------------------------------------------------
def rtk(a):
    from graft_imu.importers import read_rtk
    fx = read_rtk(RTK)
    m = fx.t <= fx.t[0] + a.minutes * 60.0
    traj = trajectory.SplineTrajectory(fx.t[m], fx.lat[m], fx.lon[m], fx.h[m], fx.sigma_ned[m])
    t, dth0, dvl0 = inverse.synthesize_imu(traj, a.rate)
    truth = traj.state(t)
    # the real fixes (IMU point = antenna: no lever arm in this study; RTK sigmas from the file)
    use = (fx.t > t[0]) & (fx.t <= t[-1])
    fix = (fx.t[use], fx.lat[use], fx.lon[use], fx.h[use], fx.sigma_ned[use])
    resid = earth.geodetic_to_ned(*traj.position(fix[0]), fix[1], fix[2], fix[3])
    print(f'real RTK drive {a.minutes:g} min: {t.size} IMU samples, {use.sum()} fixes; fixes vs spline '
          f'truth RMS {rmse(resid)} m')
    cfg = ekf.EkfConfig(imu_rate=a.rate)
    for grade in ('tactical', 'mems'):
        dth, dvl, _, g = grafted(t, dth0, dvl0, grade, 'all', 1, a.rate)
        f, fwd, sm = ekf.run(t, dth, dvl, fix, ImuModel.from_grade(g), init_from(truth, 0), cfg)
        print(f' {grade} `all`: gnss used {f.counts["gnss_used"]}, gated {f.counts["gnss_gated"]}')
        table([('forward', rmse(errors9(fwd, truth))), ('smoothed', rmse(errors9(sm, truth)))])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--minutes', type=float, default=None)
    ap.add_argument('--rate', type=float, default=200.0)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--seeds', type=int, default=20)
    ap.add_argument('--grade', default='tactical', help='grade of the consistency study')
    ap.add_argument('--consistency', action='store_true')
    ap.add_argument('--observability', action='store_true')
    ap.add_argument('--sweep', action='store_true', help='with --observability: biases only, 12 seeds')
    ap.add_argument('--plot', default=str(ROOT / 'results' / 'ekf_observability.png'))
    ap.add_argument('--rtk', action='store_true')
    ap.add_argument('--child')
    a = ap.parse_args()
    if a.child:
        return child(a.child)
    if a.consistency:
        a.minutes = a.minutes or 10.0
        return consistency(a)
    if a.observability and a.sweep:
        a.minutes = a.minutes or 10.0
        return observability_sweep(a)
    if a.observability:
        a.minutes = a.minutes or 60.0
        return observability(a)
    if a.rtk:
        a.minutes = a.minutes or 57.0
        return rtk(a)
    a.minutes = a.minutes or 60.0
    print(f'bench_ekf: parent RSS {vm("VmRSS"):.0f} MiB, max RSS so far '
          f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB')
    return bench(a)


if __name__ == '__main__':
    main()
