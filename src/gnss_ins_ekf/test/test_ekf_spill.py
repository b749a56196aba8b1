"""GnssInsEkf with ``spill_dir`` (relacc-solve's bounded memory): the rows go to files block by
block and ``smooth_to`` smooths them piece by piece -- the numbers are those of the in-memory
filter and ``smooth()``, bit for bit, for any chunking of the input, piece size and thread count."""
import numpy as np
import pytest

from gnss_ins_ekf import ekf, inverse, trajectory
from gnss_ins_ekf.imu_model import ImuModel


@pytest.fixture(scope='module')
def case():
    from graft_imu.errors import Grafter
    from graft_imu.gnss_sim import simulate_gnss
    drive = trajectory.SyntheticDrive(3, 90.0)
    t, dth, dvl = inverse.synthesize_imu(drive, 200.0)
    truth = drive.state(t)
    r = Grafter('tactical', 'all', 5, nominal_rate_hz=200.0).graft_increments(t, dth, dvl)
    idx = np.flatnonzero(np.abs(np.round(t) - t) < 1e-9)
    fx = simulate_gnss(t[idx], truth.lat[idx], truth.lon[idx], truth.h[idx], truth.q_nb[idx], (0.1, -0.2, -0.3),
                       0.01, 0.02, 4)
    ns = drive.nav_state(t[0])
    init = ekf.InitialState(ns.lat, ns.lon, ns.h, tuple(ns.v_ned), tuple(ns.q_nb), t=float(t[0]))
    cfg = ekf.EkfConfig(lever_arm=(0.1, -0.2, -0.3), imu_rate=200.0)
    imu = ImuModel.table3('tactical')
    g = (fx.t, fx.lat, fx.lon, fx.h, fx.sigma_ned)
    f, fwd, sm = ekf.run(t, r.omega, r.f, g, imu, init, cfg)
    return t, r.omega, r.f, g, imu, init, cfg, f, fwd, sm


@pytest.mark.parametrize('workers, piece, chunk', [(1, 512, 5000), (2, 7, 999), (2, 100, 1)])
def test_spilled_filter_and_smoother_equal_in_memory(case, tmp_path, workers, piece, chunk):
    t, dth, dvl, g, imu, init, cfg, f, fwd, sm = case
    h = ekf.GnssInsEkf(imu, init, cfg, spill_dir=tmp_path)
    h.add_gnss_arrays(*g)
    for a in range(0, t.size, chunk):
        h.add_imu_arrays(t[a:a + chunk], dth[a:a + chunk], dvl[a:a + chunk])
        if a == 0 or a + chunk >= t.size:
            k = min(chunk, 3)          # the latest rows, also across a spilled block
            assert np.array_equal(h.last_rows(k), f.out[a + min(chunk, t.size - a) - k:a + min(chunk, t.size - a)])
    sf = h.finish()
    assert len(sf) == len(fwd) and sf.counts == fwd.counts
    assert np.array_equal(sf.rows(10, 20), f.out[10:20])
    fo, so = np.full((len(sf), 27), np.nan), np.full((len(sf), 20), np.nan)
    seen = []

    def sink(j0, rows, s):
        seen.append(j0)
        fo[j0:j0 + len(rows)] = rows
        so[j0:j0 + len(s)] = s
    est = h.smooth_to(sink, workers=workers, piece=piece)
    assert len(seen) == -(-f.ep.shape[0] // piece)
    assert np.array_equal(fo, f.out)
    assert np.array_equal(so, np.c_[sm.t, sm.lat, sm.lon, sm.h, sm.v_ned, sm.q_nb, sm.std])
    for got, want in ((est.t, fwd.epoch_t), (est.sensors, fwd.sensors), (est.sensors_std, fwd.sensors_std),
                      (est.smoothed, sm.sensors), (est.smoothed_std, sm.sensors_std)):
        assert np.array_equal(got, want)
    assert list(tmp_path.iterdir()) == []          # the spill files are gone


def test_spill_mode_refuses_the_in_memory_verbs(case, tmp_path):
    t, dth, dvl, g, imu, init, cfg, *_ = case
    h = ekf.GnssInsEkf(imu, init, cfg, spill_dir=tmp_path)
    h.add_imu_arrays(t[:500], dth[:500], dvl[:500])
    h.finish()
    with pytest.raises(RuntimeError, match='smooth_to'):
        h.smooth()
    h.discard_spill()
    assert list(tmp_path.iterdir()) == []
    m = ekf.GnssInsEkf(imu, init, cfg)
    with pytest.raises(RuntimeError, match='spill_dir'):
        m.smooth_to(lambda *a: None)
