"""Trajectory models: derivative consistency checked by finite differences through ECEF (independent
of the radii formulas), the synthetic drive's properties, the tabulated and spline models, and the
real 1 Hz RTK drive (residuals, no attitude jumps at standstill)."""
import pathlib

import numpy as np
import pytest

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth
from gnss_ins_ekf import trajectory as tj

SHARED = pathlib.Path(__file__).resolve().parents[3].parent / 'shared' / 'data'
RTK = SHARED / 'kf-gins-rtk' / 'GNSS-RTK.txt'


def rtk_fixes():
    if not RTK.is_file():
        pytest.fail(f'real test data missing: {RTK} (clone the project next to ../shared)')
    d = np.loadtxt(RTK)
    return d[:, 0], np.radians(d[:, 1]), np.radians(d[:, 2]), d[:, 3], d[:, 4:7]


def _fd(f, t, h):
    """6th-order central difference of f (callable returning arrays with leading axis len(t))."""
    return (45 * (f(t + h) - f(t - h)) - 9 * (f(t + 2 * h) - f(t - 2 * h)) + (f(t + 3 * h) - f(t - 3 * h))) / (60 * h)


def check_derivatives(traj, t, tol_v=1e-6, tol_a=1e-7, tol_w=1e-8, h=0.005):
    """Position rate = velocity, velocity rate = acceleration, attitude rate = body rate."""
    s = traj.state(t)
    c_ne = earth.dcm_ecef_to_ned(s.lat, s.lon)

    def ecef(tt):
        p = traj.state(tt)
        return earth.geodetic_to_ecef(p.lat, p.lon, p.h)
    v_fd = np.einsum('nij,nj->ni', c_ne, _fd(ecef, t, h))
    a_fd = _fd(lambda tt: traj.state(tt).v_ned, t, h)
    cdot = _fd(lambda tt: att.quat_to_dcm(traj.state(tt).q_nb), t, h)
    wx = np.swapaxes(att.quat_to_dcm(s.q_nb), 1, 2) @ cdot
    w_fd = np.stack([wx[:, 2, 1], wx[:, 0, 2], wx[:, 1, 0]], -1)
    ev, ea, ew = (np.max(np.abs(x - y)) for x, y in ((v_fd, s.v_ned), (a_fd, s.a_ned), (w_fd, s.w_nb_b)))
    assert ev < tol_v, f'velocity vs d(position)/dt: {ev}'
    assert ea < tol_a, f'acceleration vs d(velocity)/dt: {ea}'
    assert ew < tol_w, f'body rate vs attitude: {ew}'
    # quaternion and Euler agree
    assert np.allclose(att.quat_to_dcm(s.q_nb), att.euler_to_dcm(s.rpy), atol=1e-14)
    return ev, ea, ew


def _away_from(bp, t, margin):
    if bp.size == 0:
        return t
    j = np.searchsorted(bp, t)
    d = np.minimum(np.abs(t - bp[np.clip(j - 1, 0, bp.size - 1)]), np.abs(bp[np.clip(j, 0, bp.size - 1)] - t))
    return t[d > margin]


@pytest.fixture(scope='module')
def drive():
    return tj.SyntheticDrive(seed=7, duration=600.0)


def test_drive_derivatives(drive):
    rng = np.random.default_rng(0)
    t = _away_from(drive.breakpoints(), rng.uniform(1.0, 599.0, 400), 0.05)
    ev, ea, ew = check_derivatives(drive, t)
    print(f'synthetic drive: max |FD - model| velocity {ev:.1e} m/s, acceleration {ea:.1e} m/s^2, '
          f'body rate {ew:.1e} rad/s')
    # the check is sensitive: a 1e-6 relative error in the velocity would be seen
    s = drive.state(t)
    assert np.max(np.abs(s.v_ned)) * 1e-6 > 1e-6 and np.max(np.abs(s.w_nb_b)) * 1e-6 > 1e-8


def test_drive_properties(drive):
    summ = drive.summary()
    assert summ['turns'] >= 5 and summ['u_turns'] >= 2 and summ['stops'] >= 2 and summ['speed_changes'] >= 10
    t = np.arange(0.0, 600.0, 0.05)
    s = drive.state(t)
    speed = np.linalg.norm(s.v_ned, axis=1)
    assert 15.0 < speed.max() < 20.5
    assert np.degrees(np.max(np.abs(s.rpy[:, :2]))) < 3.0
    assert np.max(np.abs(s.a_ned[:, :2])) < 4.0
    # yaw is the direction of the horizontal velocity whenever moving
    mv = speed > 0.01
    course = np.arctan2(s.v_ned[mv, 1], s.v_ned[mv, 0])
    assert np.max(np.abs(att.wrap_angle(course - s.rpy[mv, 2]))) < 1e-9
    # many turns: total heading change over 10 min
    assert np.sum(np.abs(np.diff(np.unwrap(s.rpy[:, 2])))) > 6 * np.pi  # three full turns
    # truly at rest: exact zeros, constant attitude, over several stops (and at the start)
    rest = speed == 0.0
    assert rest[0] and np.count_nonzero(rest) > 200
    assert np.all(s.a_ned[rest] == 0.0) and np.all(s.w_nb_b[rest] == 0.0)
    edges = np.flatnonzero(np.diff(rest.astype(int)))
    assert edges.size >= 4
    seg = np.split(np.arange(t.size), edges + 1)
    for idx in seg:
        if rest[idx[0]]:
            assert np.ptp(s.q_nb[idx], axis=0).max() == 0.0
            assert np.ptp(s.lat[idx]) == 0.0 and np.ptp(s.h[idx]) == 0.0


def test_drive_deterministic_and_prefix_stable(drive):
    t = np.linspace(0, 250, 777)
    a = tj.SyntheticDrive(seed=7, duration=600.0).state(t)
    b = drive.state(t)
    c = tj.SyntheticDrive(seed=7, duration=300.0).state(t)
    d = tj.SyntheticDrive(seed=8, duration=600.0).state(t)
    for x, y, z in zip(a, b, c):
        assert np.array_equal(x, y)
        assert np.allclose(x, z, rtol=0, atol=1e-9)
    assert not np.allclose(a.lat, d.lat)
    with pytest.raises(ValueError, match='outside the trajectory'):
        drive.state([601.0])
    with pytest.raises(ValueError, match='duration'):
        tj.SyntheticDrive(1, 0.0)


def test_static_trajectory():
    st = tj.StaticTrajectory(0.5, 1.0, 100.0, [0.1, -0.2, 3.0])
    s = st.state(np.linspace(0, 10, 5))
    assert np.all(s.v_ned == 0) and np.all(s.w_nb_b == 0) and np.allclose(s.rpy, [0.1, -0.2, 3.0])
    assert isinstance(st, tj.Trajectory) and isinstance(tj.SyntheticDrive(1, 30.0), tj.Trajectory)
    ns = st.nav_state(3.0)
    assert ns.lat == 0.5 and np.allclose(ns.q_nb, att.euler_to_quat([0.1, -0.2, 3.0]))


def test_tabulated_pva(drive):
    tt = np.arange(100.0, 220.0 + 1e-9, 0.05)   # 20 Hz table through turns and accelerations
    s = drive.state(tt)
    tab = tj.TabulatedPVA(tt, s.lat, s.lon, s.h, s.v_ned, s.rpy[:, 0], s.rpy[:, 1], s.rpy[:, 2])
    # passes through every tabulated position and velocity
    st = tab.state(tt)
    assert np.max(np.abs(earth.geodetic_to_ned(st.lat, st.lon, st.h, s.lat, s.lon, s.h))) < 1e-9
    assert np.max(np.abs(st.v_ned - s.v_ned)) < 1e-10
    assert np.max(np.abs(att.attitude_error(st.q_nb, s.q_nb))) < 1e-12
    # between the rows it reproduces the smooth truth closely
    tm = tt[:-1] + 0.025
    sm, dm = tab.state(tm), drive.state(tm)
    assert np.max(np.abs(earth.geodetic_to_ned(sm.lat, sm.lon, sm.h, dm.lat, dm.lon, dm.h))) < 1e-5
    assert np.max(np.abs(sm.v_ned - dm.v_ned)) < 1e-4
    assert np.max(np.abs(att.attitude_error(sm.q_nb, dm.q_nb))) < 1e-6
    rng = np.random.default_rng(1)
    t = _away_from(tab.breakpoints(), rng.uniform(101.0, 219.0, 100), 0.0095)
    check_derivatives(tab, t, h=0.003)
    with pytest.raises(ValueError, match='non-finite yaw at row 0'):
        tj.TabulatedPVA(tt, s.lat, s.lon, s.h, s.v_ned, s.rpy[:, 0], s.rpy[:, 1], s.rpy[:, 2] * np.inf)


def test_spline_trajectory_synthetic(drive):
    # 1 Hz fixes of the synthetic drive with 1 cm noise: the spline stays within a few cm of the
    # truth and its derivatives are consistent
    tf = np.arange(0.0, 300.0 + 1e-9, 1.0)
    s = drive.state(tf)
    rng = np.random.default_rng(5)
    noise = rng.normal(0, 0.01, (tf.size, 3))
    la, lo, hh = earth.ned_to_geodetic(noise, s.lat, s.lon, s.h)
    for roll in ('zero', 'coordinated'):
        sp = tj.SplineTrajectory(tf, la, lo, hh, 0.01, roll=roll)
        r = sp.residuals()
        assert np.sqrt(np.mean(np.sum(r[:, :2] ** 2, 1))) < 0.02
        ts = np.arange(1.0, 299.0, 0.1)
        a, b = sp.state(ts), drive.state(ts)
        e = earth.geodetic_to_ned(a.lat, a.lon, a.h, b.lat, b.lon, b.h)
        assert np.sqrt(np.mean(e ** 2)) < 0.02 and np.max(np.abs(e)) < 0.1
        t = _away_from(sp.breakpoints(), rng.uniform(2.0, 298.0, 100), 0.016)
        check_derivatives(sp, t)
        moving = np.linalg.norm(b.v_ned, axis=1) > 3
        assert np.degrees(np.max(np.abs(att.wrap_angle(a.rpy[moving, 2] - b.rpy[moving, 2])))) < 1.0
    assert np.degrees(np.max(np.abs(a.rpy[:, 0]))) > 1.0   # coordinated turn does bank
    with pytest.raises(ValueError, match='fix times must increase'):
        tj.SplineTrajectory(tf[::-1], la, lo, hh, 0.01)
    with pytest.raises(ValueError, match='non-finite h at row 3'):
        tj.SplineTrajectory(tf, la, lo, np.where(np.arange(tf.size) == 3, np.nan, hh), 0.01)
    with pytest.raises(ValueError, match='faster than v_min'):
        tj.SplineTrajectory(tf[:20], la[:1].repeat(20), lo[:1].repeat(20), hh[:1].repeat(20), 0.01)


def test_spline_trajectory_real_rtk():
    t, lat, lon, h, sig = rtk_fixes()
    sp = tj.SplineTrajectory(t, lat, lon, h, sig)
    r = sp.residuals()
    rms_h = np.sqrt(np.mean(np.sum(r[:, :2] ** 2, 1)))
    print(f'real RTK drive: spline residual RMS horizontal {rms_h * 100:.2f} cm, '
          f'vertical {np.sqrt(np.mean(r[:, 2] ** 2)) * 100:.2f} cm')
    assert rms_h < 0.02
    ts = np.arange(t[0], t[-1], 0.005)
    s = sp.state(ts)
    speed = np.linalg.norm(s.v_ned[:, :2], axis=1)
    # no attitude jumps anywhere: consecutive 200 Hz samples within 0.2 deg
    step = np.abs(att.attitude_error(s.q_nb[1:], s.q_nb[:-1]))
    assert np.degrees(step.max()) < 0.2
    # at standstill (speed < 5 cm/s for more than 3 s) the attitude is held
    st = speed < 0.05
    edges = np.flatnonzero(np.diff(np.concatenate([[0], st.astype(int), [0]]))).reshape(-1, 2)
    edges = edges[edges[:, 1] - edges[:, 0] > 600]
    assert len(edges) >= 10
    for a, b in edges:
        drift = np.degrees(np.max(np.abs(att.attitude_error(s.q_nb[a:b], s.q_nb[a]))))
        assert drift < 0.1, f'attitude drifts {drift:.3f} deg during the stop at t = {ts[a]:.1f} s'
        assert np.degrees(np.max(np.abs(s.w_nb_b[a:b]))) < 0.5
    rng = np.random.default_rng(2)
    tt = _away_from(sp.breakpoints(), rng.uniform(t[0] + 5, t[-1] - 5, 200), 0.016)
    check_derivatives(sp, tt)
