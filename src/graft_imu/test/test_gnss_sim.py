"""GNSS simulation: lever arm geometry (exact, against hand-computed offsets), noise statistics of the
seeded draws, determinism, epoch selection on the integer-ns IMU grid."""
import math

import numpy as np
import pytest

from gnss_ins_ekf import attitude, earth
from graft_imu import gnss_sim as gs

LAT, LON, H = math.radians(30.44), math.radians(114.47), 21.0


def _q(yaw_deg, pitch_deg=0.0, roll_deg=0.0, n=1):
    return np.tile(attitude.euler_to_quat(np.radians([roll_deg, pitch_deg, yaw_deg])), (n, 1))


def _ned(la, lo, hh):
    return earth.geodetic_to_ned(la, lo, hh, LAT, LON, H)


@pytest.mark.parametrize('yaw, lever, expect_ned', [
    (0.0, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)),       # forward = north
    (90.0, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),      # forward = east
    (90.0, (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)),     # right of an east-facing vehicle = south
    (180.0, (0.136, -0.301, -0.184), (-0.136, 0.301, -0.184)),
])
def test_lever_arm_geometry(yaw, lever, expect_ned):
    la, lo, hh = gs.antenna_positions([LAT], [LON], [H], _q(yaw), lever)
    np.testing.assert_allclose(_ned(la, lo, hh)[0], expect_ned, atol=1e-8)   # ECEF rounding ~1e-9 m
    # inverse returns the IMU point (up to |l|^2/R = 1.6e-7 m for 1 m: the attitude is applied in the antenna's
    # local frame, which is rotated by |l|/R against the IMU point's)
    la2, lo2, hh2 = gs.imu_positions(la, lo, hh, _q(yaw), lever)
    np.testing.assert_allclose(_ned(la2, lo2, hh2)[0], 0.0, atol=2.0 * np.dot(lever, lever) / 6.3e6 + 1e-8)


def test_lever_arm_with_pitch():
    # pitch up 30 deg: the forward lever arm rises by sin(30) (down component -0.5)
    la, lo, hh = gs.antenna_positions([LAT], [LON], [H], _q(0.0, 30.0), (1.0, 0.0, 0.0))
    np.testing.assert_allclose(_ned(la, lo, hh)[0], [math.sqrt(3) / 2, 0.0, -0.5], atol=1e-8)


def test_noise_free_simulation_is_the_antenna():
    n = 50
    q = _q(37.0, 2.0, -1.0, n)
    lat = LAT + np.linspace(0, 1e-4, n)
    fx = gs.simulate_gnss(np.arange(n), lat, np.full(n, LON), np.full(n, H), q, sigma_h=0.0, sigma_v=0.0)
    la, lo, hh = gs.antenna_positions(lat, np.full(n, LON), np.full(n, H), q, gs.DEFAULT_LEVER_ARM)
    np.testing.assert_array_equal(fx.lat, la)
    np.testing.assert_array_equal(fx.h, hh)
    assert np.all(fx.sigma_ned == 0.0)


def test_noise_statistics_and_seed():
    n = 20000
    q = _q(123.0, n=n)
    args = (np.arange(n, dtype=float), np.full(n, LAT), np.full(n, LON), np.full(n, H), q)
    fx = gs.simulate_gnss(*args, seed=7)
    la0, lo0, h0 = gs.antenna_positions(LAT, LON, H, q[:1], gs.DEFAULT_LEVER_ARM)
    err = earth.geodetic_to_ned(fx.lat, fx.lon, fx.h, la0[0], lo0[0], h0[0])
    sd = err.std(0)
    # sample std of 20000 normal draws: relative sd 1/sqrt(2n) = 0.5 %; 3 % is > 5 sigma
    np.testing.assert_allclose(sd, [0.01, 0.01, 0.02], rtol=0.03)
    np.testing.assert_allclose(err.mean(0), 0.0, atol=5 * 0.02 / math.sqrt(n))
    assert abs(np.corrcoef(err.T)[0, 1]) < 0.03 and abs(np.corrcoef(err[1:, 0], err[:-1, 0])[0, 1]) < 0.03
    np.testing.assert_array_equal(fx.sigma_ned, np.tile([0.01, 0.01, 0.02], (n, 1)))
    fx2 = gs.simulate_gnss(*args, seed=7)
    np.testing.assert_array_equal(fx.lat, fx2.lat)
    fx3 = gs.simulate_gnss(*args, seed=8)
    assert not np.array_equal(fx.lat, fx3.lat)


def test_select_epochs_integer_grid():
    t0 = 1_700_000_000 * 10 ** 9 + 995_000_000         # starts 5 ms before a whole second
    stamps = t0 + 5_000_000 * np.arange(2001, dtype=np.int64)   # 200 Hz, 10 s
    idx = gs.select_epochs(stamps, 10 ** 9)
    assert list(idx) == [1 + 200 * k for k in range(10)]
    assert np.all(stamps[idx] % 10 ** 9 == 0)
    assert list(gs.select_epochs(stamps, 5 * 10 ** 8)) == [1 + 100 * k for k in range(20)]
    with pytest.raises(ValueError):
        gs.select_epochs(stamps, 0)
    with pytest.raises(ValueError):
        gs.simulate_gnss([0.0], [LAT], [LON], [H], _q(0.0), sigma_h=-1.0)
