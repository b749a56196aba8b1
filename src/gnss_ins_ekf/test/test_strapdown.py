"""Strapdown mechanization: static clean IMU, streaming == batch, Monte Carlo batch, input checks.

The dynamic acceptance (free INS on the clean synthetic drive) is in test_inverse.py, next to the
increments it consumes.
"""
import numpy as np
import pytest

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth
from gnss_ins_ekf import strapdown as sd

LAT, LON, H = np.radians(30.4447858), np.radians(114.4718661), 21.1
RPY = np.radians([0.854, -2.035, 185.70])  # KF-GINS initial attitude


def _static_imu(n, dt, lat=LAT, h=H, rpy=RPY):
    # closed form for a vehicle at rest: the gyro sees earth rate, the accelerometer -g
    c = att.euler_to_dcm(rpy)
    dth = np.tile(c.T @ earth.earth_rate_ned(lat) * dt, (n, 1))
    dv = np.tile(-c.T @ earth.gravity_ned(lat, h) * dt, (n, 1))
    return np.arange(n) * dt, dth, dv


def test_static_ten_minutes():
    t, dth, dv = _static_imu(120001, 0.005)
    q0 = att.euler_to_quat(RPY)
    hist = sd.run_free_ins(t, dth, dv, (LAT, LON, H, np.zeros(3), q0))
    ned = earth.geodetic_to_ned(hist.lat, hist.lon, hist.h, LAT, LON, H)
    err = np.linalg.norm(ned, axis=1)
    assert err[12000] < 1e-3 and err[-1] < 1e-3  # requirement: < 1 mm after 10 min
    assert np.max(err) < 1e-6                     # measured: ~1e-8 m
    assert np.max(np.abs(hist.v_ned)) < 1e-7
    assert np.max(np.abs(att.attitude_error(hist.q_nb, q0))) < 1e-10
    # a sign error in earth rate or gravity would show at once: check the test is sensitive
    hist_bad = sd.run_free_ins(t[:2001], dth[:2001] * 0.0, dv[:2001], (LAT, LON, H, np.zeros(3), q0))
    bad = earth.geodetic_to_ned(hist_bad.lat, hist_bad.lon, hist_bad.h, LAT, LON, H)
    assert np.linalg.norm(bad[-1]) > 1e-3


def test_static_other_latitudes_and_heights():
    for lat, h, rpy in [(0.0, 0.0, [0, 0, 0]), (np.radians(-60), 3000.0, [0.1, -0.2, 2.0]),
                        (np.radians(80), -50.0, [-0.3, 0.4, -1.0])]:
        t, dth, dv = _static_imu(12001, 0.005, lat, h, np.array(rpy))
        hist = sd.run_free_ins(t, dth, dv, (lat, 1.0, h, np.zeros(3), att.euler_to_quat(rpy)))
        ned = earth.geodetic_to_ned(hist.lat[-1], hist.lon[-1], hist.h[-1], lat, 1.0, h)
        assert np.linalg.norm(ned) < 1e-6


def test_streaming_equals_batch_and_monte_carlo():
    rng = np.random.default_rng(3)
    n = 500
    t = 100.0 + np.arange(n) * 0.005
    _, dth, dv = _static_imu(n, 0.005)
    dth = dth + rng.normal(0, 1e-6, (n, 3))
    dv = dv + rng.normal(0, 1e-4, (n, 3))
    init = sd.NavState(LAT, LON, H, np.array([3.0, -1.0, 0.1]), att.euler_to_quat(RPY))
    hist = sd.run_free_ins(t, dth, dv, init)
    ins = sd.Strapdown(*init, dtheta_prev=dth[0], dvel_prev=dv[0], dt_prev=0.005)
    for k in range(1, n):
        ins.update(dth[k], dv[k], t[k] - t[k - 1])
    assert ins.lat == hist.lat[-1] and ins.lon == hist.lon[-1] and ins.h == hist.h[-1]
    assert np.array_equal(ins.v_ned, hist.v_ned[-1]) and np.array_equal(ins.q_nb, hist.q_nb[-1])
    assert np.allclose(ins.rpy, hist.rpy[-1])
    many = sd.run_free_ins(t, np.stack([dth, dth * 0.5]), np.stack([dv, dv]), init)
    assert many.lat.shape == (2, n) and many.q_nb.shape == (2, n, 4)
    assert np.array_equal(many.lat[0], hist.lat) and np.array_equal(many.v_ned[0], hist.v_ned)
    assert not np.array_equal(many.q_nb[1], hist.q_nb)
    assert hist.lat[0] == LAT and np.array_equal(hist.v_ned[0], init.v_ned)


def test_bad_input_messages():
    t, dth, dv = _static_imu(10, 0.005)
    init = (LAT, LON, H, np.zeros(3), [1, 0, 0, 0])
    with pytest.raises(ValueError, match=r'must be \(N,3\)'):
        sd.run_free_ins(t, dth[:5], dv[:5], init)
    t2 = t.copy()
    t2[4] = t2[3]
    with pytest.raises(ValueError, match=r't\[4\]'):
        sd.run_free_ins(t2, dth, dv, init)
    dv2 = dv.copy()
    dv2[6, 1] = np.nan
    with pytest.raises(ValueError, match=r'non-finite increment at row \(6,\) \(stamp 0.03'):
        sd.run_free_ins(t, dth, dv2, init)
    with pytest.raises(ValueError, match='interval must be > 0'):
        sd.Strapdown(*init).update(dth[0], dv[0], 0.0)
