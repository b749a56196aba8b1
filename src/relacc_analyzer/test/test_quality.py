"""relacc_analyzer.experiment.quality: the standstill check catches deg/s, g units and swapped axes on
an exact synthetic IMU, and passes the right one; gaps and duplicates are counted; ratio cells above
1.05 get their cause."""
import csv
import math

import numpy as np

from gnss_ins_ekf import earth
from relacc_analyzer.batch import BagData
from relacc_analyzer.experiment import quality as Q

LAT, H = 30.5, 20.0


def imu(gyro_scale=1.0, acc_scale=1.0, swap=False, n=2000, rate=100.0, turn=0.5):
    """Standstill for 10 s (earth rate, gravity up in FLU), then a turn at ``turn`` rad/s."""
    g = earth.gravity(math.radians(LAT), H)
    ns = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * round(1e9 / rate)
    w = np.tile([earth.OMEGA_IE * math.cos(math.radians(LAT)), 0.0, earth.OMEGA_IE * math.sin(math.radians(LAT))], (n, 1))
    w[n // 2:, 2] += turn
    f = np.tile([0.0, 0.0, g], (n, 1))
    if swap:
        f = f[:, [2, 1, 0]]
    return BagData('b', ns, w * gyro_scale, f * acc_scale, np.tile([0, 0, 0, 1.0], (n, 1)), np.zeros(n), 'imu',
                   [], None, None, (LAT, 7.0, H), 'test')


def kinds(findings):
    return {f['kind']: f for f in findings}


def test_standstill_passes_the_right_units_and_catches_the_wrong_ones():
    ok = kinds(Q.imu_findings(imu()))
    assert ok['standstill']['severity'] == 'info' and ok['imu_stamps']['severity'] == 'info'
    assert abs(ok['standstill']['earth_rate_factor'] - 1.0) < 1e-6 and 'imu_units' not in ok
    deg = kinds(Q.imu_findings(imu(gyro_scale=180 / math.pi)))
    assert deg['standstill']['severity'] == 'warning' and 'deg/s' in deg['standstill']['detail']
    assert deg['imu_units']['severity'] == 'warning'            # the turn at 28.6 "rad/s"
    gee = kinds(Q.imu_findings(imu(acc_scale=1 / 9.81)))
    assert gee['standstill']['severity'] == 'warning' and 'g units' in gee['standstill']['detail']
    sw = kinds(Q.imu_findings(imu(swap=True)))
    assert sw['standstill']['severity'] == 'warning' and 'axes swapped' in sw['standstill']['detail']


def test_gaps_and_duplicates_are_counted():
    d = imu()
    ns = d.imu_ns.copy()
    ns[500:] += 30_000_000          # one 40-ms gap
    ns[900] = ns[899]               # one duplicate
    d.imu_ns = ns
    f = kinds(Q.imu_findings(d))['imu_stamps']
    # the duplicate leaves a double interval after it: a second gap
    assert f['severity'] == 'warning' and f['gaps'] == 2 and f['duplicates'] == 1 and f['backward'] == 0


def test_ratio_cells_above_1_05_name_their_cause(tmp_path):
    rows = [dict(grade='mems', mode='forward', filter_grade='mems', error_class=c, band_lo_s=0.005, band_hi_s=1.0,
                 **{ch: v for ch in Q.CHANNELS}) for c, v in (('gwn', 1.2), ('awn', 0.5), ('abias', 1.1))]
    with open(tmp_path / 'ratios.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    with open(tmp_path / 'budget.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['grade', 'mode', 'channel', 'source', 'share_pct', 'lo_pct', 'hi_pct'])
        for ch in Q.CHANNELS:
            w.writerow(['mems', 'forward', ch, 'floor', '80.0', '', ''])
    recs = [{'name': n, 'counts': {'ekf': {'counts': {'gnss': {'processed': u}}}}}
            for n, u in (('mems-all', 50), ('mems-gwn', 52), ('mems-abias', 50))]
    [f] = Q.ratio_findings(tmp_path, recs)
    cells = f['cells']
    assert len(cells) == 18
    assert all('different GNSS fixes (52 used vs 50' in c for c in cells if '/gwn/' in c)
    assert all('GNSS floor 80 %' in c for c in cells if '/abias/' in c)


def test_clean_run_against_its_bag_reference_read_from_the_analyzer_when_it_computed_it(tmp_path, monkeypatch):
    """The clean smoothed run's RMSE against the bag reference: its analyzer's run.json numbers when
    it compared the two (reference_topic, exact matching), else computed; the same finding."""
    import json
    from relacc_analyzer import analysis, runs
    from relacc_analyzer import nav_errors as ne
    runs.write_synthetic_experiment(tmp_path / 'runs', duration_s=20.0, classes=('abias', 'all'), modes=('smoothed',))
    cfg = {'reference_grade': 'navigation'}
    d = tmp_path / 'runs' / 'navigation-none-smoothed'
    meta = json.loads((d / 'run.json').read_text())
    sol, ref = (np.load(d / f) for f in ('solution.npz', 'reference.npz'))
    tr = {k: ne.Trajectory(z['stamp_ns'], z['position'], z['orientation'] * 1.0, z['velocity']) for k, z in
          (('s', sol), ('r', ref))}
    tr['s'].position[5:50] += 0.01 * np.arange(45)[:, None]      # not zero against its bag reference
    np.savez(d / 'solution.npz', stamp_ns=tr['s'].stamp_ns, position=tr['s'].position,
             orientation=tr['s'].orientation, velocity=tr['s'].velocity)
    computed = Q.reference_findings(tmp_path, cfg, 0.02)
    err = ne.compute_errors(tr['s'], tr['r'], runs.load_run(d).datum_rad)
    meta.update(reference_topic='/reference/odometry', reference_run=None, coverage=err.coverage.as_dict(),
                rmse=dict(zip(ne.CHANNELS, analysis._nan_to_none(ne.rmse(err.values)[0]))))
    (d / 'run.json').write_text(json.dumps(meta))
    monkeypatch.setattr(ne, 'compute_errors', lambda *a, **k: (_ for _ in ()).throw(AssertionError('computed')))
    assert Q.reference_findings(tmp_path, cfg, 0.02) == computed
    assert computed[0]['rmse_h'] > 0.01
