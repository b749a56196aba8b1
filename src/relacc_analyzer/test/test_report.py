"""relacc-report end to end on a synthetic 16-run experiment with known errors.

The truth: the injected error series (returned by the writer).  RMSE is recomputed here with numpy,
ADEV and ratios with allantools directly on the injected series -- no stamps, no frames, no grid."""
import csv
import json
import shutil
import subprocess
import sys

import allantools
import numpy as np
import pytest

from relacc_analyzer import report, runs
from relacc_analyzer.nav_errors import CHANNELS

RATE = 200.0
BAND = (0.005, 1.0)


@pytest.fixture(scope='module')
def experiment(tmp_path_factory):
    d = tmp_path_factory.mktemp('exp')
    truth = runs.write_synthetic_experiment(d / 'runs', duration_s=60.0, rate_hz=RATE, seed=3)
    return d / 'runs', truth


@pytest.fixture(scope='module')
def reported(experiment):
    exp, truth = experiment
    out = exp.parent / 'report'
    assert report.main([str(exp), '-o', str(out), '-q']) == 0
    return out, truth


def read_csv(path):
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def truth_oadev(e, taus):
    return np.stack([allantools.oadev(e[:, c], rate=RATE, data_type='freq', taus=taus)[1]
                     for c in range(9)], 1)


def test_files_and_figures_exist(reported):
    out, truth = reported
    assert len(truth) == 16
    for f in ('report.md', 'rmse.csv', 'adev.csv', 'ratios.csv', 'summary.json'):
        assert (out / f).stat().st_size > 0, f
    pngs = sorted(p.name for p in out.glob('*.png'))
    # 3 ADEV figures for each of navigation/forward, tactical/forward, tactical/smoothed + 2 ratio charts
    assert len(pngs) == 11 and 'ratio_tactical_smoothed.png' in pngs
    assert all((out / p).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' for p in pngs)
    md = (out / 'report.md').read_text()
    assert all(f'![{p}]({p})' in md for p in pngs)


def test_rmse_table_holds_the_injected_rmse(reported):
    out, truth = reported
    rows = read_csv(out / 'rmse.csv')
    assert len(rows) == 15  # the clean reference run itself is not tabulated
    for row in rows:
        e = truth[(row['grade'], row['error_class'], row['mode'])]
        want = np.sqrt(np.mean(e ** 2, axis=0))
        got = np.array([float(row[c]) for c in report.CSV_CHANNELS])
        np.testing.assert_allclose(got, want, rtol=1e-6, err_msg=str(row))
        assert int(row['matched']) == e.shape[0]
    # the markdown shows the same numbers with four significant digits, in Table IV/V layout
    md = (out / 'report.md').read_text()
    e = truth[('tactical', 'gwn', 'forward')]
    line = '| gwn | ' + ' | '.join(report.sig4(x) for x in np.sqrt(np.mean(e ** 2, axis=0))) + ' |'
    assert line in md
    assert ('| class | N [m] | E [m] | D [m] | vN [m/s] | vE [m/s] | vD [m/s] | roll [deg] | '
            'pitch [deg] | yaw [deg] |') in md


def test_ratios_equal_allantools_on_the_injected_series(reported):
    out, truth = reported
    rows = read_csv(out / 'ratios.csv')
    assert {(r['mode'], r['error_class']) for r in rows} == {
        (m, c) for m in ('forward', 'smoothed') for c in ('abias', 'asf', 'awn', 'gbias', 'gsf', 'gwn')}
    taus = np.array([1, 2, 4, 8, 16, 32, 64, 128]) / RATE  # the octave grid points inside 0.005-1 s
    for row in rows:
        one = truth_oadev(truth[('tactical', row['error_class'], row['mode'])], taus)
        al = truth_oadev(truth[('tactical', 'all', row['mode'])], taus)
        want = np.mean(one / al, axis=0)
        got = np.array([float(row[c]) for c in CHANNELS])
        np.testing.assert_allclose(got, want, rtol=1e-6, err_msg=str(row))
    md = (out / 'report.md').read_text()
    r = next(r for r in rows if r['error_class'] == 'gsf' and r['mode'] == 'smoothed')
    assert '| gsf | ' + ' | '.join(f'{float(r[c]):.3f}' for c in CHANNELS) + ' |' in md


def test_adev_csv_and_summary(reported):
    out, truth = reported
    rows = [r for r in read_csv(out / 'adev.csv')
            if (r['grade'], r['mode'], r['error_class'], r['channel']) == ('tactical', 'forward', 'awn', 'yaw')]
    taus = np.array([float(r['tau_s']) for r in rows])
    np.testing.assert_allclose(taus, 2.0 ** np.arange(11) / RATE)  # up to N/9 = 1333 samples
    assert rows[0]['unit'] == 'deg'
    want = allantools.oadev(truth[('tactical', 'awn', 'forward')][:, 8], rate=RATE, data_type='freq',
                            taus=taus)[1]
    np.testing.assert_allclose([float(r['adev']) for r in rows], want, rtol=1e-6)
    s = json.loads((out / 'summary.json').read_text())
    assert s['settings']['reference'] == 'clean' and s['settings']['band'] == list(BAND)
    assert len(s['runs']) == 15 and len(s['ratios']) == 12
    assert all(r['coverage']['matched'] == 12000 and sum(r['nan_values_excluded']) == 0 for r in s['runs'])
    assert all(r['band_points'] == [8] * 9 for r in s['ratios'])


def test_bag_reference_gives_the_same_tables(experiment, reported, tmp_path):
    exp, _truth = experiment
    assert report.main([str(exp), '-o', str(tmp_path), '--reference', 'bag', '--no-figures', '-q']) == 0
    clean = {(r['mode'], r['error_class']): r for r in read_csv(reported[0] / 'rmse.csv')}
    bag = read_csv(tmp_path / 'rmse.csv')
    assert len(bag) == 16  # with the bag reference the clean run is a run like the others
    for r in bag:
        if (r['grade'], r['error_class']) == ('navigation', 'none') and r['mode'] == 'smoothed':
            assert all(float(r[c]) < 1e-9 for c in report.CSV_CHANNELS)
            continue
        for c in report.CSV_CHANNELS:
            assert float(r[c]) == pytest.approx(float(clean[(r['mode'], r['error_class'])][c]), rel=1e-9)


def test_parallel_runs_give_the_same_files(experiment, reported, tmp_path):
    exp, _truth = experiment
    assert report.main([str(exp), '-o', str(tmp_path), '--jobs', '1', '-q']) == 0
    for name in ('rmse.csv', 'adev.csv', 'ratios.csv'):
        assert (tmp_path / name).read_bytes() == (reported[0] / name).read_bytes(), name
    # figures: drawn in one process here, in worker processes in `reported` (2 on a 2-core machine)
    pngs = sorted(p.name for p in reported[0].glob('*.png'))
    assert len(pngs) >= 4 and pngs == sorted(p.name for p in tmp_path.glob('*.png'))
    for name in pngs:
        assert (tmp_path / name).read_bytes() == (reported[0] / name).read_bytes(), name


def _copy(experiment, tmp_path, names=None):
    exp, _ = experiment
    dst = tmp_path / 'runs'
    shutil.copytree(exp, dst)
    return dst


def _edit_solution(run_dir, fn):
    with np.load(run_dir / 'solution.npz') as z:
        a = {k: z[k].copy() for k in z.files}
    np.savez(run_dir / 'solution.npz', **fn(a))


def test_partial_overlap_and_nan_are_reported(experiment, tmp_path):
    exp = _copy(experiment, tmp_path)
    _edit_solution(exp / 'tactical-abias-forward', lambda a: {k: v[3000:] for k, v in a.items()})

    def nan_rows(a):
        a['position'][[10, 11, 500]] = np.nan
        return a
    _edit_solution(exp / 'tactical-gwn-forward', nan_rows)
    assert report.main([str(exp), '-o', str(tmp_path / 'out'), '--no-figures', '-q']) == 0
    s = {(r['mode'], r['error_class']): r for r in json.loads((tmp_path / 'out/summary.json').read_text())['runs']}
    c = s[('forward', 'abias')]['coverage']
    assert (c['matched'], c['solution_unmatched'], c['reference_unmatched']) == (9000, 0, 3000)
    g = s[('forward', 'gwn')]
    assert g['nan_values_excluded'][:3] == [3, 3, 3] and g['rmse_samples'][:3] == [11997] * 3
    assert g['rmse_samples'][3:] == [12000] * 6  # velocity and attitude do not use the position
    md = (tmp_path / 'out/report.md').read_text()
    assert '| abias | `tactical-abias-forward` | 9000 | 0/3000 | 0/0 | 0 | 0 |' in md


def run_cli(*args):
    p = subprocess.run([sys.executable, '-m', 'relacc_analyzer.report', *map(str, args)],
                       capture_output=True, text=True, timeout=120)
    return p.returncode, p.stdout, p.stderr


def test_bad_input_is_one_line_and_exit_2(experiment, tmp_path):
    (tmp_path / 'empty').mkdir()
    rc, _o, err = run_cli(tmp_path / 'empty', '-q')
    assert rc == 2 and err.count('\n') == 1 and 'Traceback' not in err
    assert 'empty: no run directories in it' in err
    exp = _copy(experiment, tmp_path)
    shutil.rmtree(exp / 'navigation-none-smoothed')
    rc, _o, err = run_cli(exp, '-q', '--no-figures')
    assert rc == 2 and 'no clean reference run' in err and '--reference bag' in err
    # a run whose stamps are all 1 ns off: no common stamps, the run is named
    _edit_solution(exp / 'tactical-asf-smoothed', lambda a: {**a, 'stamp_ns': a['stamp_ns'] + 1})
    rc, _o, err = run_cli(exp, '--reference', 'bag', '-q', '--no-figures')
    assert rc == 2 and err.count('\n') == 1
    assert 'tactical-asf-smoothed: no common stamps' in err
    rc, _o, err = run_cli(exp, '--band', '1', '0.1', '-q')
    assert rc == 2 and 'band must satisfy' in err


def _mark_incomplete(run_dir):
    meta = json.loads((run_dir / 'run.json').read_text())
    meta['complete'] = False
    (run_dir / 'run.json').write_text(json.dumps(meta))


def test_incomplete_runs_are_refused_unless_allowed(experiment, reported, tmp_path):
    """A run the analyzer wrote with complete: false (interrupted) was reported like any other."""
    exp = _copy(experiment, tmp_path)
    _mark_incomplete(exp / 'tactical-gwn-forward')
    rc, _o, err = run_cli(exp, '-q', '--no-figures', '-o', tmp_path / 'refused')
    assert rc == 2 and err.count('\n') == 1, err
    assert 'relacc-report: error: 1 incomplete run(s)' in err and 'tactical-gwn-forward' in err
    assert '--allow-incomplete' in err and not (tmp_path / 'refused').exists()
    _mark_incomplete(exp / 'navigation-none-smoothed')          # the clean reference too
    rc, _o, err = run_cli(exp, '-q', '--no-figures', '--allow-incomplete', '-o', tmp_path / 'allowed')
    assert rc == 0 and 'warning: reporting 2 incomplete run(s)' in err, err
    md = (tmp_path / 'allowed' / 'report.md').read_text()
    line = next(ln for ln in md.splitlines() if ln.startswith('**Incomplete runs**'))
    assert '`tactical-gwn-forward`' in line and 'the clean reference run' in line
    assert '**Incomplete runs**' not in (reported[0] / 'report.md').read_text()


def test_console_script_help():
    exe = shutil.which('relacc-report')
    assert exe, 'relacc-report is not on PATH: run `make build` (the entry point is in setup.py)'
    p = subprocess.run([exe, '--help'], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0
    for word in ('RUN_DIR', '--reference', '--grid', '--band', '--out', 'default'):
        assert word in p.stdout


def test_runs_differing_in_filter_grade_are_separate_groups(experiment, tmp_path):
    exp = _copy(experiment, tmp_path)
    other = exp / 'tactical-gbias-forward-navfilter'
    shutil.copytree(exp / 'tactical-gbias-forward', other)
    meta = json.loads((other / 'run.json').read_text())
    meta['filter_grade'] = 'navigation'
    (other / 'run.json').write_text(json.dumps(meta))
    assert report.main([str(exp), '-o', str(tmp_path / 'out'), '--no-figures', '-q']) == 0
    rows = read_csv(tmp_path / 'out/rmse.csv')
    gb = [r for r in rows if (r['grade'], r['mode'], r['error_class']) == ('tactical', 'forward', 'gbias')]
    assert sorted(r['filter_grade'] for r in gb) == ['navigation', 'tactical']
    assert gb[0]['N_m'] == gb[1]['N_m']  # same solution, reported twice, neither overwritten
    md = (tmp_path / 'out/report.md').read_text()
    assert '## tactical grade, forward (navigation filter)' in md and '## tactical grade, forward\n' in md


def _as_the_analyzer_wrote_it(exp, engine='numba'):
    """run.json + adev.json of every run but the clean smoothed one as analyzer_node writes them with
    reference:=run (the clean smoothed run): analysis.analyze of its solution against that run."""
    from relacc_analyzer import analysis
    from relacc_analyzer import nav_errors as ne
    clean = exp / 'navigation-none-smoothed'
    ref_info = runs.load_run(clean)
    ref = ref_info.load('solution')
    adev_cfg = {'grid': 'octave', 'per_decade': 10, 'min_clusters': 9, 'engine': engine}
    for d in sorted(exp.iterdir()):
        if d == clean:
            continue
        info = runs.load_run(d)
        err, _g, n_gap, res = analysis.analyze(info.load('solution'), ref, info.datum_rad, info.rate_hz,
                                               info.orientation_frame, **adev_cfg)
        (d / 'adev.json').write_text(json.dumps(analysis.adev_document(res, n_gap, adev_cfg), indent=1) + '\n')
        meta = dict(info.meta, reference_run=str(clean.resolve()), adev='adev.json',
                    coverage=err.coverage.as_dict(), rmse=dict(zip(CHANNELS, analysis._nan_to_none(ne.rmse(err.values)[0]))))
        (d / 'run.json').write_text(json.dumps(meta, indent=2, sort_keys=True) + '\n')


def test_errors_the_analyzer_computed_are_read_not_recomputed(experiment, tmp_path, monkeypatch):
    """A run whose run.json/adev.json hold the analyzer's errors against this clean run is reported
    from them: the same files byte for byte as recomputing (--recompute), including a run with NaN
    samples and one with a gap; other settings, or a clean run written since, recompute."""
    exp = _copy(experiment, tmp_path)

    def nan_rows(a):
        a['velocity'][[10, 11, 500]] = np.nan
        return a
    _edit_solution(exp / 'tactical-gwn-forward', nan_rows)
    _edit_solution(exp / 'tactical-gsf-smoothed', lambda a: {k: np.delete(v, np.s_[4000:4100], axis=0)
                                                             for k, v in a.items()})
    _as_the_analyzer_wrote_it(exp)
    computed = []
    real = report.analyze_run
    monkeypatch.setattr(report, 'analyze_run', lambda info, *a, **k: computed.append(info.path.name) or real(info, *a, **k))
    args = [str(exp), '--adev-engine', 'numba', '--no-figures', '-q', '--jobs', '1']   # counted in this process
    assert report.main(args + ['-o', str(tmp_path / 'read')]) == 0
    assert computed == []
    assert report.main(args + ['-o', str(tmp_path / 'computed'), '--recompute']) == 0
    assert len(computed) == 15
    for name in ('rmse.csv', 'adev.csv', 'ratios.csv', 'budget.csv', 'summary.json', 'report.md'):
        assert (tmp_path / 'read' / name).read_bytes() == (tmp_path / 'computed' / name).read_bytes(), name
    s = {(r['mode'], r['error_class']): r for r in json.loads((tmp_path / 'read/summary.json').read_text())['runs']}
    assert s[('forward', 'gwn')]['nan_values_excluded'][3:6] == [3, 3, 3]
    assert s[('smoothed', 'gsf')]['grid_gap_rows'] == 100
    computed.clear()                    # the analyzer's engine and grid are not the report's: computed
    assert report.main([str(exp), '--no-figures', '-q', '--jobs', '1', '-o', str(tmp_path / 'a')]) == 0
    assert report.main(args + ['--grid', 'decade', '-o', str(tmp_path / 'b')]) == 0
    assert len(computed) == 30
    computed.clear()                    # a clean run written after the analyzer's files: computed
    import os
    t = max(f.stat().st_mtime_ns for f in exp.glob('*/adev.json'))
    os.utime(exp / 'navigation-none-smoothed' / 'solution.npz', ns=(t + 10**9, t + 10**9))
    assert report.main(args + ['-o', str(tmp_path / 'c')]) == 0
    assert len(computed) == 15
    assert (tmp_path / 'c' / 'summary.json').read_bytes() == (tmp_path / 'computed' / 'summary.json').read_bytes()
