"""Inverse mechanization: increments against an independent fine-step integration, and the
acceptance of the navigation core — free INS on the clean synthetic IMU reproduces the trajectory."""
import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.spatial.transform import Rotation

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth
from gnss_ins_ekf import inverse as inv
from gnss_ins_ekf import strapdown as sd
from gnss_ins_ekf import trajectory as tj

OMEGA = 7.292115e-5


@pytest.fixture(scope='module')
def drive():
    return tj.SyntheticDrive(seed=11, duration=600.0)


@pytest.fixture(scope='module')
def clean_imu(drive):
    return inv.synthesize_imu(drive, rate=200.0)


def _true_rates(traj, t):
    """Independent re-derivation of the sensed rate and specific force (rotation via scipy, the
    rotating-frame terms written out here)."""
    s = traj.state(t)
    rot = Rotation.from_quat(np.roll(s.q_nb, -1, axis=1))          # C_nb, scipy order [x,y,z,w]
    lat, h, v = s.lat, s.h, s.v_ned
    rm, rn = earth.radii(lat)
    w_ie = OMEGA * np.stack([np.cos(lat), 0 * lat, -np.sin(lat)], -1)
    w_en = np.stack([v[:, 1] / (rn + h), -v[:, 0] / (rm + h), -v[:, 1] * np.tan(lat) / (rn + h)], -1)
    g = np.stack([0 * lat, 0 * lat, earth.gravity(lat, h)], -1)
    w_ib = s.w_nb_b + rot.inv().apply(w_ie + w_en)
    f = rot.inv().apply(s.a_ned + np.cross(2 * w_ie + w_en, v) - g)
    return w_ib, f


def test_increments_against_fine_integration(drive, clean_imu):
    t, dth, dv = clean_imu
    rng = np.random.default_rng(4)
    bp = drive.breakpoints()
    # random intervals plus every interval that contains a non-smooth join
    k_bp = np.searchsorted(t, bp[(bp > t[0]) & (bp < t[-1])])
    ks = np.unique(np.concatenate([rng.integers(1, t.size, 150), k_bp]))
    err_th, err_v = [], []
    for k in ks:
        tt = np.linspace(t[k - 1], t[k], 2001)       # Simpson at dt/2000
        w, f = _true_rates(drive, tt)
        err_th.append(np.abs(simpson(w, x=tt, axis=0) - dth[k]).max())
        err_v.append(np.abs(simpson(f, x=tt, axis=0) - dv[k]).max())
    err_th, err_v = np.array(err_th), np.array(err_v)
    print(f'increments vs fine integration ({ks.size} intervals, {k_bp.size} with joins): '
          f'max {err_th.max():.1e} rad, {err_v.max():.1e} m/s')
    assert err_th.max() < 1e-9 and err_v.max() < 1e-7     # acceptance
    assert err_th.max() < 1e-13 and err_v.max() < 1e-11   # measured: rounding level


def test_breakpoint_splitting_matters(drive):
    # without splitting at the joins a low-order rule is visibly worse there: the test can fail
    class NoSplit:
        t_start, t_end = drive.t_start, drive.t_end
        state = drive.state

        def breakpoints(self):
            return np.empty(0)
    b = drive.breakpoints()[3]
    grid = np.array([b - 0.003, b + 0.002])
    ref = inv.increments(drive, grid, n_gauss=8)
    split = inv.increments(drive, grid, n_gauss=2)
    nosplit = inv.increments(NoSplit(), grid, n_gauss=2)
    e_split = max(np.abs(split[0] - ref[0]).max() * 1e4, np.abs(split[1] - ref[1]).max())
    e_nosplit = max(np.abs(nosplit[0] - ref[0]).max() * 1e4, np.abs(nosplit[1] - ref[1]).max())
    assert e_split < e_nosplit


def test_free_ins_reproduces_drive(drive, clean_imu):
    t, dth, dv = clean_imu
    hist = sd.run_free_ins(t, dth, dv, drive.nav_state(t[0]))
    s = drive.state(t)
    ned = earth.geodetic_to_ned(hist.lat, hist.lon, hist.h, s.lat, s.lon, s.h)
    err = np.linalg.norm(ned, axis=1)
    k60 = np.searchsorted(t, t[0] + 60.0)
    verr = np.abs(hist.v_ned - s.v_ned).max()
    aerr = np.abs(att.attitude_error(hist.q_nb, s.q_nb)).max()
    print(f'free INS on the clean synthetic drive: |dr| {err[k60] * 1e3:.4f} mm at 60 s, '
          f'{err[-1] * 1e3:.4f} mm at {t[-1] - t[0]:.0f} s (vertical {ned[-1, 2] * 1e3:.4f} mm); '
          f'max |dv| {verr:.1e} m/s, max attitude error {aerr:.1e} rad')
    assert err[k60] < 1e-3 and err[-1] < 1e-2        # acceptance
    assert np.max(err) < 2e-4 and aerr < 1e-9       # measured: ~5e-5 m, ~1e-10 rad
    # sensitivity: a 1e-9 rad/sample gyro error (far below the acceptance) is visible
    bad = sd.run_free_ins(t[:24000], dth[:24000] + 1e-9, dv[:24000], drive.nav_state(t[0]))
    ned_bad = earth.geodetic_to_ned(bad.lat[-1], bad.lon[-1], bad.h[-1], s.lat[23999], s.lon[23999], s.h[23999])
    assert np.linalg.norm(ned_bad) > 10 * err[23999]


def test_static_trajectory_increments():
    lat, lon, h, rpy = 0.6, -1.2, 350.0, np.array([0.02, -0.01, 2.5])
    grid = inv.sample_grid(10.0, 20.0, 100.0)
    assert grid.size == 1001 and grid[-1] == pytest.approx(20.0)
    dth, dv = inv.increments(tj.StaticTrajectory(lat, lon, h, rpy), grid)
    dth0, dv0 = inv.static_increments(lat, lon, h, rpy, grid)
    assert np.allclose(dth, dth0, rtol=1e-13, atol=1e-20) and np.allclose(dv, dv0, rtol=1e-13, atol=1e-18)
    # hand check: level, facing north: gyro x = W cos(lat) dt, accel z = -g dt
    dth1, dv1 = inv.static_increments(lat, lon, h, [0, 0, 0], grid[:2])
    assert dth1[0, 0] == pytest.approx(OMEGA * np.cos(lat) * 0.01) and dth1[0, 1] == 0
    assert dv1[0, 2] == pytest.approx(-earth.gravity(lat, h) * 0.01)


def test_bad_input(drive):
    with pytest.raises(ValueError, match=r'must increase; t\[2\]'):
        inv.increments(drive, np.array([0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match='outside the trajectory'):
        inv.increments(drive, np.array([599.0, 601.0]))
    with pytest.raises(ValueError, match='finite time span'):
        inv.synthesize_imu(tj.StaticTrajectory(0, 0, 0))
