"""The EKF and smoother on exact synthetic truth (trajectory.SyntheticDrive + inverse mechanization).

What is covered here (CI): the clean-IMU acceptance (10 min, 200 Hz, 1 cm GNSS, lever arm),
per-sample vs 10 Hz covariance propagation, bit-identical streaming / chunked / batch processing,
observability of constant tactical biases after 10 min and the scale-factor trend.  The 20-seed
consistency (NEES/NIS) runs with graft_imu's error generator in tests/test_ekf_consistency.py.
"""
import numpy as np
import pytest

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth, ekf, inverse, trajectory
from gnss_ins_ekf.imu_model import TABLE_III, ImuModel

LEVER = (0.136, -0.301, -0.184)
RATE = 200.0
CHANNELS = ('N', 'E', 'D', 'vN', 'vE', 'vD', 'roll', 'pitch', 'yaw')


class Scenario:
    def __init__(self, seed, duration):
        self.traj = trajectory.SyntheticDrive(seed, duration)
        self.t, self.dth, self.dvl = inverse.synthesize_imu(self.traj, RATE)
        self.truth = self.traj.state(self.t)
        self.gi = np.flatnonzero(np.abs(np.round(self.t) - self.t) < 1e-9)[1:]   # 1 Hz on IMU stamps

    def fixes(self, sigma, seed=7, idx=None):
        gi = self.gi if idx is None else idx
        tr = self.truth
        rng = np.random.default_rng(seed)
        off = att.quat_rotate(tr.q_nb[gi], LEVER) + rng.standard_normal((gi.size, 3)) * sigma
        lat, lon, h = earth.ned_to_geodetic(off, tr.lat[gi], tr.lon[gi], tr.h[gi])
        return self.t[gi], lat, lon, h, np.full((gi.size, 3), sigma)

    def init(self):
        ns = self.traj.nav_state(self.t[0])
        return ekf.InitialState(ns.lat, ns.lon, ns.h, tuple(ns.v_ned), tuple(ns.q_nb), t=self.t[0])

    def errors(self, sol):
        """(N, 9): NED position [m], velocity [m/s], roll/pitch/yaw [deg] of a solution."""
        tr = self.truth
        n = len(sol)
        ned = earth.geodetic_to_ned(sol.lat, sol.lon, sol.h, tr.lat[:n], tr.lon[:n], tr.h[:n])
        dv = sol.v_ned - tr.v_ned[:n]
        da = np.degrees(att.euler_difference(sol.rpy, tr.rpy[:n]))
        return np.concatenate([ned, dv, da], 1)


@pytest.fixture(scope='module')
def drive():
    return Scenario(1, 600.0)


def _cfg(**kw):
    return ekf.EkfConfig(lever_arm=LEVER, gnss_sigma_ned=(0.01, 0.01, 0.01), **kw)


def _rmse(e):
    return np.sqrt(np.mean(e ** 2, axis=0))


def test_clean_imu_smoothed_below_gnss_sigma_and_better_than_forward(drive):
    """Acceptance: clean IMU, 1 cm GNSS, navigation-grade tuning (the paper's reference run)."""
    f, fwd, sm = ekf.run(drive.t, drive.dth, drive.dvl, drive.fixes(0.01), ImuModel.table3('navigation'),
                         drive.init(), _cfg())
    ef, es = _rmse(drive.errors(fwd)), _rmse(drive.errors(sm))
    print('\nclean IMU, 10 min 200 Hz, 1 cm GNSS:  channel  forward  smoothed')
    for k, name in enumerate(CHANNELS):
        print(f'  {name:6s} {ef[k]:.3e} {es[k]:.3e}')
    assert f.counts['gnss_used'] == drive.gi.size and f.counts['imu_processed'] == drive.t.size
    assert np.all(es[:3] < 0.01)
    assert np.all(es <= ef)
    # the smoother really changes the solution (not a copy of the forward one)
    assert np.all(es < 0.7 * ef)
    assert len(sm) == len(fwd) and np.array_equal(sm.t, fwd.t)


def _tactical_noise(s, seed):
    rng = np.random.default_rng(seed)
    tac = TABLE_III['tactical']
    dth = s.dth + rng.standard_normal(s.dth.shape) * tac['arw'] * np.sqrt(1 / RATE)
    dvl = s.dvl + rng.standard_normal(s.dvl.shape) * tac['vrw'] * np.sqrt(1 / RATE)
    return dth, dvl


def test_covariance_rate_does_not_change_the_solution(drive):
    """10 Hz covariance epochs vs propagation at every IMU sample (tactical noise, 2 min)."""
    n = int(120 * RATE)
    dth, dvl = _tactical_noise(drive, 3)
    gt, glat, glon, gh, gs = drive.fixes(0.01)
    m = gt <= drive.t[n - 1]
    fix = (gt[m], glat[m], glon[m], gh[m], gs[m])
    out = {}
    for cr in (RATE, 10.0):
        _, fwd, sm = ekf.run(drive.t[:n], dth[:n], dvl[:n], fix, ImuModel.table3('tactical'), drive.init(),
                             _cfg(cov_rate=cr))
        out[cr] = (fwd, sm)
    for i in (0, 1):
        a, b = out[RATE][i], out[10.0][i]
        dpos = earth.geodetic_to_ned(a.lat, a.lon, a.h, b.lat, b.lon, b.h)
        assert np.abs(dpos).max() < 2e-6
        assert np.abs(att.attitude_error(a.q_nb, b.q_nb)).max() < 3e-8
    # and the covariance agrees too
    assert np.allclose(out[RATE][0].std[-1], out[10.0][0].std[-1], rtol=1e-3)


def test_streaming_chunked_and_batch_are_bit_identical(drive):
    """One sample at a time (fixes before the IMU sample of the same stamp), random chunks, batch."""
    n = int(60 * RATE)
    dth, dvl = _tactical_noise(drive, 4)
    gt, glat, glon, gh, gs = drive.fixes(0.01)
    m = gt <= drive.t[n - 1]
    gt, glat, glon, gh, gs = gt[m], glat[m], glon[m], gh[m], gs[m]
    imu = ImuModel.table3('tactical')
    _, fb, sb = ekf.run(drive.t[:n], dth[:n], dvl[:n], (gt, glat, glon, gh, gs), imu, drive.init(), _cfg())
    # stream
    fs = ekf.GnssInsEkf(imu, drive.init(), _cfg())
    j = 0
    for i in range(n):
        while j < gt.size and gt[j] <= drive.t[i]:
            fs.add_gnss(gt[j], glat[j], glon[j], gh[j], np.diag(gs[j] ** 2))
            j += 1
        assert fs.add_imu(drive.t[i], dth[i], dvl[i])
        if i == n // 2:
            assert fs.last['t'] == drive.t[i]
    f1, s1 = fs.finish(), fs.smooth()
    # random chunks, fixes queued up front
    fc = ekf.GnssInsEkf(imu, drive.init(), _cfg(), expected_samples=100)
    fc.add_gnss_arrays(gt, glat, glon, gh, gs)
    rng = np.random.default_rng(0)
    i = 0
    while i < n:
        k = int(rng.integers(1, 3000))
        j1 = min(i + k, n)
        fc.add_imu_arrays(drive.t[i:j1], dth[i:j1], dvl[i:j1])
        i += k
    f2, s2 = fc.finish(), fc.smooth()
    for a in (f1, f2):
        for fld in ('t', 'lat', 'lon', 'h', 'v_ned', 'q_nb', 'std'):
            assert np.array_equal(getattr(a, fld), getattr(fb, fld)), fld
    for a in (s1, s2):
        for fld in ('t', 'lat', 'lon', 'h', 'v_ned', 'q_nb', 'std', 'sensors'):
            assert np.array_equal(getattr(a, fld), getattr(sb, fld)), fld
    assert f1.counts == fb.counts


def test_constant_biases_observable_after_10_min(drive):
    """Acceptance: constant tactical gyro and accel biases (1 sigma, mixed signs) after 10 min.

    Horizontal axes within 10 %.  Vertical: the z gyro bias within 20 % (the filter's own 1-sigma
    after 10 min is ~40 % of the value, so 10 % cannot be promised); the z accel bias cannot be
    separated from the z accel scale factor on a level vehicle (f_z = -g), so the filter splits the
    vertical error by the prior ratio sigma_b^2 / (sigma_b^2 + (g sigma_s)^2) and their sum
    b_z - g s_z is what is estimated (within 10 %).
    """
    tac = TABLE_III['tactical']
    bg = np.array([1.0, -1.0, 1.0]) * tac['gbias']
    ba = np.array([-1.0, 1.0, 1.0]) * tac['abias']
    dt = 1 / RATE
    f, fwd, sm = ekf.run(drive.t, drive.dth + bg * dt, drive.dvl + ba * dt, drive.fixes(0.01),
                         ImuModel.table3('tactical'), drive.init(), _cfg())
    est = fwd.sensors[-1]
    rg = est[0:3] / bg
    ra = est[3:6] / ba
    print('\nbias estimate / true after 10 min: gyro', rg, 'accel', ra)
    assert np.all(np.abs(rg[:2] - 1) < 0.10) and abs(rg[2] - 1) < 0.20
    assert np.all(np.abs(ra[:2] - 1) < 0.10)
    g = earth.gravity(drive.truth.lat[0], drive.truth.h[0])
    split = tac['abias'] ** 2 / (tac['abias'] ** 2 + (g * tac['asf']) ** 2)
    assert abs(ra[2] - split) < 0.05
    assert abs((est[5] - g * est[11]) / ba[2] - 1) < 0.10
    # errors inside 3 filter sigmas
    err = est[0:6] - np.r_[bg, ba]
    assert np.all(np.abs(err[:5]) < 3 * fwd.sensors_std[-1, 0:5])


def test_scale_factors_converge_on_the_turning_drive(drive):
    """Constant tactical scale factors (1 sigma): the heading-gyro and horizontal accel scale factors
    converge -- their errors shrink from the first minute to the tenth, end below 0.5 sigma (gyro z)
    and 0.3 sigma (accel x, y), inside 3 filter sigmas, and the filter's sigmas shrink.  Roll/pitch
    gyro and vertical accel scale factors are not observable on this drive (small roll/pitch rates,
    f_z = -g shared with the bias)."""
    tac = TABLE_III['tactical']
    sg = np.array([1.0, -1.0, 1.0]) * tac['gsf']
    sa = np.array([1.0, 1.0, -1.0]) * tac['asf']
    f, fwd, _ = ekf.run(drive.t, drive.dth * (1 + sg), drive.dvl * (1 + sa), drive.fixes(0.01),
                        ImuModel.table3('tactical'), drive.init(), _cfg(), smooth=False)
    k1 = np.searchsorted(fwd.epoch_t, drive.t[0] + 60.0)
    e1 = np.abs(fwd.sensors[k1, 6:12] - np.r_[sg, sa]) / tac['gsf']
    e10 = np.abs(fwd.sensors[-1, 6:12] - np.r_[sg, sa]) / tac['gsf']
    print('\nscale-factor error / sigma after 1 min', e1, 'after 10 min', e10)
    assert e10[2] < 0.5 and e10[2] < 0.5 * e1[2]
    assert np.all(e10[3:5] < 0.3) and np.all(e10[3:5] < 0.5 * e1[3:5])
    err = np.abs(fwd.sensors[-1, [8, 9, 10]] - np.r_[sg, sa][[2, 3, 4]])
    assert np.all(err < 3 * fwd.sensors_std[-1, [8, 9, 10]])
    assert np.all(fwd.sensors_std[-1, [8, 9, 10]] < 0.8 * fwd.sensors_std[0, [8, 9, 10]])
