"""EKF consistency on the paper's tactical `all` case (acceptance of issue 5): 20 seeds x 10 min.

Errors grafted by graft_imu.errors (exact Gauss-Markov biases and scale factors, white noise, all
with the tactical grade of Table III); GNSS by graft_imu.gnss_sim (1 cm / 2 cm, lever arm); the filter
tuned with the same grade (interfaces.md, "Filter tuning"); initial nav errors drawn from P0.

Bounds (two-sided 95 %):
- NEES: the Monte Carlo mean over M runs at an epoch is chi2(M n) / M for a consistent filter; its
  time average over the run (time-correlated epochs, so only that bound is valid) must lie inside it.
- NIS: innovations of a consistent filter are white, so the mean over all M K fixes is
  chi2(3 M K) / (M K).
"""
import numpy as np
import pytest
from scipy.stats import chi2

from gnss_ins_ekf import ekf, inverse, trajectory
from gnss_ins_ekf.imu_model import ImuModel
from graft_imu.errors import Grafter
from graft_imu.gnss_sim import simulate_gnss

RATE = 200.0
LEVER = (0.136, -0.301, -0.184)
SEEDS = 20
MINUTES = 10.0


def _init_with_error(truth, cfg, rng):
    e = rng.standard_normal(9) * np.r_[cfg.init_pos_std, cfg.init_vel_std, cfg.init_att_std]
    return ekf.InitialState(truth.lat[0], truth.lon[0], truth.h[0], tuple(truth.v_ned[0]), tuple(truth.q_nb[0]),
                            t=float(truth.t[0])).with_error(e)


@pytest.fixture(scope='module')
def monte_carlo():
    drive = trajectory.SyntheticDrive(1, MINUTES * 60.0)
    t, dth0, dvl0 = inverse.synthesize_imu(drive, RATE)
    truth = drive.state(t)
    gi = np.flatnonzero(np.abs(np.round(t) - t) < 1e-9)
    cfg = ekf.EkfConfig(lever_arm=LEVER, imu_rate=RATE)
    rng = np.random.default_rng(1001)
    runs = []
    for s in range(SEEDS):
        g = Grafter('tactical', 'all', 100 + s, nominal_rate_hz=RATE)
        r = g.graft_increments(t, dth0, dvl0, return_components=True)
        c = r.components
        sens = np.concatenate([c[:, 0], c[:, 3], c[:, 1], c[:, 4]], 1)     # b_g, b_a, s_g, s_a
        fx = simulate_gnss(t[gi], truth.lat[gi], truth.lon[gi], truth.h[gi], truth.q_nb[gi], LEVER, seed=200 + s)
        f, fwd, _ = ekf.run(t, r.omega, r.f, (fx.t, fx.lat, fx.lon, fx.h, fx.sigma_ned),
                            ImuModel.from_grade(g.grade), _init_with_error(truth, cfg, rng), cfg, smooth=False)
        k = f.epoch_sample_index()
        e = ekf.error_state((fwd.lat[k], fwd.lon[k], fwd.h[k], fwd.v_ned[k], fwd.q_nb[k], fwd.sensors),
                            (truth.lat[k], truth.lon[k], truth.h[k], truth.v_ned[k], truth.q_nb[k], sens[k]))
        p = f.epoch_covariance('plus')
        runs.append(dict(nees21=ekf.nees(e, p), nees9=ekf.nees(e[:, :9], p[:, :9, :9]),
                         nis=fwd.gnss.nis[fwd.gnss.status <= 1], counts=f.counts))
    return runs


@pytest.mark.parametrize('key, dof', [('nees21', 21), ('nees9', 9)])
def test_time_averaged_nees_inside_95_percent_bounds(monte_carlo, key, dof):
    m = len(monte_carlo)
    avg = np.mean([r[key] for r in monte_carlo], axis=0)        # Monte Carlo mean per epoch
    lo, hi = chi2.ppf([0.025, 0.975], m * dof) / m
    print(f'\n{key}: time-averaged MC-mean {avg.mean():.3f}, bound [{lo:.3f}, {hi:.3f}], '
          f'epochs inside {100 * np.mean((avg >= lo) & (avg <= hi)):.1f} %')
    assert lo <= avg.mean() <= hi
    assert np.mean((avg >= lo) & (avg <= hi)) > 0.8


def test_time_averaged_nis_inside_95_percent_bounds(monte_carlo):
    allnis = np.concatenate([r['nis'] for r in monte_carlo])
    n = allnis.size
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    print(f'\nNIS over {n} fixes: {allnis.mean():.4f}, bound [{lo:.4f}, {hi:.4f}]')
    assert lo <= allnis.mean() <= hi
    k = monte_carlo[0]['nis'].size
    lo1, hi1 = chi2.ppf([0.025, 0.975], 3 * k) / k
    inside = sum(lo1 <= r['nis'].mean() <= hi1 for r in monte_carlo)
    assert inside >= 17                                        # ~19 of 20 expected
    for r in monte_carlo:
        c = r['counts']
        assert c['cov_not_pd'] == 0 and c['gnss_gated'] <= 2 and c['imu_rejected'] == 0
