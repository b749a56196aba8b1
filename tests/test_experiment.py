"""relacc-experiment through the ROS nodes (real processes, real DDS, each chain in its own
ROS_DOMAIN_ID from the experiment's locked range, never one of the 1-100 the other tests draw):

- determinism: the ROS run and the batch run of the same bag and seeds give equal ratio, RMSE and
  budget tables (the CSV text) and bit-identical solutions, on a 60 s, 100 Hz synthetic drive with
  the clean chain, awn, gwn, all and the GNSS floor of the tactical grade (the classes the ratio
  table needs);
- faults: the EKF node SIGKILLed mid-run stops the experiment within 10 s with a message naming
  it, its log tail, every MCAP file readable, run.json "failed"; a node that never starts (bad
  parameter only the node sees) is reported the same way; bad input (config keys and values, --out, a
  grade name, IMU stamps off the report grid, a truncated bag with --strict) is exit 2 before anything runs;
- configuration, run matrix, seeds, domain locks and count checks without ROS.
"""
import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from relacc_analyzer.experiment import counts
from relacc_analyzer.experiment.chains import Chain, plan_chains
from relacc_analyzer.experiment.config import SINGLE_CLASSES, load_config
from relacc_analyzer.experiment.counts import check_counts
from relacc_analyzer.experiment.dds import DomainPool
from relacc_analyzer.experiment.errors import ChainFailure, ExperimentError

TIMEOUT = 400


def basebag(path, duration, rate, seed):
    subprocess.run(['relacc-basebag', 'synthetic', '--duration', str(duration), '--rate', str(rate),
                    '--seed', str(seed), '-o', str(path), '-q'], check=True, timeout=120)
    return path


def write_cfg(path, **kw):
    cfg = {'grades': ['tactical'], 'classes': ['awn', 'gwn', 'all'], 'seed': 3, 'jobs': 2,
           'report': {'figures': False}}
    cfg.update(kw)
    path.write_text(yaml.safe_dump(cfg))
    return path


def run(args, env, timeout=TIMEOUT):
    return subprocess.run(['relacc-experiment', *map(str, args)], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope='module')
def short_bag(tmp_path_factory):
    return basebag(tmp_path_factory.mktemp('exp') / 'syn60', 60, 100, 3)


def test_ros_and_batch_tables_are_equal(short_bag, tmp_path, ros_env):
    # two Monte Carlo seeds (3 and 4): the means and intervals of both modes are equal too
    cfg = write_cfg(tmp_path / 'exp.yaml', seeds=2)
    r = run([short_bag, '-c', cfg, '-o', tmp_path / 'ros'], ros_env)
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
    b = run([short_bag, '-c', cfg, '-o', tmp_path / 'batch', '--batch'], ros_env)
    assert b.returncode == 0, b.stderr[-3000:] + b.stdout[-3000:]
    ros, bat = tmp_path / 'ros', tmp_path / 'batch'
    for name in ('ratios.csv', 'rmse.csv', 'budget.csv'):
        assert (ros / name).read_text() == (bat / name).read_text(), name
    ratios = (ros / 'ratios.csv').read_text().splitlines()
    assert len(ratios) == 1 + 6            # floor, awn, gwn x forward, smoothed (against all)
    assert sum(',floor,' in r for r in ratios) == 2
    assert ratios[0].endswith(',yaw,N_lo,N_hi,E_lo,E_hi,D_lo,D_hi,vN_lo,vN_hi,vE_lo,vE_hi,vD_lo,vD_hi,'
                              'roll_lo,roll_hi,pitch_lo,pitch_hi,yaw_lo,yaw_hi')
    assert ',,' not in ratios[1]           # two seeds: every cell has its interval
    budget = (ros / 'budget.csv').read_text().splitlines()
    assert len(budget) == 1 + 2 * 9 * 4    # forward, smoothed x 9 channels x floor, awn, gwn, residual
    runs = sorted(p.name for p in (ros / 'runs').iterdir())
    assert runs == sorted(p.name for p in (bat / 'runs').iterdir()) and len(runs) == 16
    assert {'tactical-floor-forward', 'tactical-floor-smoothed', 'tactical-awn-smoothed-s1'} <= set(runs)
    assert 'tactical-floor-forward-s1' not in runs
    for name in runs:
        with np.load(ros / 'runs' / name / 'solution.npz') as a, np.load(bat / 'runs' / name / 'solution.npz') as c:
            for k in ('stamp_ns', 'position', 'orientation', 'velocity'):
                assert np.array_equal(a[k], c[k]), (name, k)
        # analyzer.record first_seed: the MCAP files of replicate 0, the floor and the clean runs
        for d in (ros, bat):
            assert len(list((d / 'runs' / name).glob('*.mcap'))) == (not name.endswith('-s1')), (d, name)
    # every class and floor run's MCAP holds the errors against the clean smoothed run, equal to the
    # report's error arrays; the clean runs' against the bag reference (reference.npz)
    from relacc_analyzer import nav_errors as ne
    from relacc_analyzer.runs import load_run
    clean = load_run(ros / 'runs' / 'navigation-none-smoothed')
    paper_ref = ne.Reference(clean.load('solution'), clean.datum_rad, clean.orientation_frame)
    for name in (n for n in runs if not n.endswith('-s1')):
        info = load_run(ros / 'runs' / name)
        ref = info.load('reference') if name.startswith('navigation-none') else paper_ref
        err = ne.compute_errors(info.load('solution'), ref, info.datum_rad, 0, info.orientation_frame)
        got = {d: mcap_errors(d / 'runs' / name) for d in (ros, bat)}
        for g, idx in ne.GROUPS.items():
            st, v = got[ros][g]
            assert np.array_equal(st, err.stamp_ns) and len(st) == 5999, (name, g)
            assert np.max(np.abs(v - err.values[:, list(idx)])) <= 1e-9, (name, g)
            assert np.array_equal(got[bat][g][0], st) and np.array_equal(got[bat][g][1], v), (name, g)
        assert info.meta['reference_run' if ref is paper_ref else 'reference_topic'], name
    # the ratio table printed, the report with its paper-check section, run.json
    assert 'impact ratio eq. (20), tactical grade, smoothed' in r.stdout
    assert 'report: ' in r.stdout and str(ros / 'report.md') in r.stdout
    md = (ros / 'report.md').read_text()
    assert '## Paper check' in md and '`F10-vel-awn-1`' in md
    doc = json.loads((ros / 'run.json').read_text())
    assert doc['status'] == 'ok' and doc['mode'] == 'ros' and doc['format'] == 'relacc-experiment'
    assert [c['name'] for c in doc['chains']] and len(doc['chains']) == 8
    assert {c['name'] for c in doc['chains']} == {'navigation-none', 'tactical-awn', 'tactical-gwn',
                                                  'tactical-all', 'tactical-awn-s1', 'tactical-gwn-s1',
                                                  'tactical-all-s1', 'tactical-floor'}
    assert '**Monte Carlo: 2 graft seeds**' in md
    assert 'One random draw per class' not in md
    assert '## What limits the short-term accuracy' in md and 'GNSS floor' in md
    for c in doc['chains']:
        assert c['status'] == 'ok' and 120 <= c['ros_domain_id'] <= 230
        assert c['seed'] == (None if c['error_class'] in ('none', 'floor') else 3 + c['seed_index'])
        k = c['counts']
        assert k['player']['/imu/reference'] == 6000 and k['graft']['received'] == 6000
        assert k['graft']['published'] == k['ekf']['counts']['imu']['received'] == 5999
        assert k['analyzer']['forward']['received'] == k['analyzer']['smoothed']['received'] == 5999
        assert (tmp_path / 'ros' / 'logs' / c['name'] / 'ekf.log').is_file()
    assert doc['versions']['numpy'] == np.__version__ and 'rclpy' in ''.join(doc['versions'])
    assert doc['timing']['runs_s'] > 0 and doc['paper_check']
    bdoc = json.loads((bat / 'run.json').read_text())
    assert bdoc['mode'] == 'batch' and bdoc['seeds'] == doc['seeds']


def mcap_errors(run_dir):
    """{group: (stamps, (n, 3) values)} of the /errors/* topics of a run's MCAP file."""
    from gnss_ins_ekf import wire
    from gnss_ins_ekf.contract import ERROR_TOPICS, VECTOR3_STAMPED
    from graft_imu.bagio import BagReader
    (path,) = run_dir.glob('*.mcap')
    out = {}
    with BagReader(path) as r:
        for g, topic in ERROR_TOPICS.items():
            d = wire.decode_batch([raw for _t, _m, _ts, raw in r.messages([topic])], VECTOR3_STAMPED, ('vector',))
            out[g] = (d['stamp_ns'], d['vector'])
    return out


def _pid_of(fragment, timeout=60):
    """PID of the process whose command line contains ``fragment`` (a unique params-file path)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        for d in Path('/proc').iterdir():
            if d.name.isdigit():
                try:
                    if fragment in (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace'):
                        return int(d.name)
                except OSError:
                    pass
        time.sleep(0.2)
    raise AssertionError(f'no process with {fragment!r} in its command line')


def _wait_for(path, text, timeout=90):
    """Wait until ``path`` contains ``text`` (a regular expression)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.is_file() and re.search(text, path.read_text(errors='replace')):
            return
        time.sleep(0.1)
    raise AssertionError(f'{path}: no {text!r} within {timeout} s')


def test_killing_the_ekf_mid_run_stops_everything_within_10_s(tmp_path, ros_env):
    bag = basebag(tmp_path / 'syn600', 600, 200, 5)   # long enough to be mid-run 3 s after the start
    cfg = write_cfg(tmp_path / 'exp.yaml', classes=['all'], include_clean=False,
                    include_floor=False, jobs=1,
                    analyzer={'progress_period': 0.5})     # its progress lines tell when data arrive
    out = tmp_path / 'out'
    p = subprocess.Popen(['relacc-experiment', str(bag), '-c', str(cfg), '-o', str(out)], env=ros_env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        logs = out / 'logs' / 'tactical-all'
        pid = _pid_of(str(logs / 'ekf.yaml'))
        # mid-run: forward solutions have reached the analyzer (its progress line counts them)
        _wait_for(logs / 'analyzer.log', r'/ekf/odometry: received [1-9]')
        assert p.poll() is None, 'the chain ended before the kill'
        os.kill(pid, signal.SIGKILL)
        t_kill = time.monotonic()
        so, se = p.communicate(timeout=60)
        dt = time.monotonic() - t_kill
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1, se
    assert dt < 10.0, f'experiment took {dt:.1f} s to stop'
    assert 'node ekf (gnss_ins_ekf ekf_node) killed by signal SIGKILL' in se
    assert '--- last log lines of ekf' in se and '[ekf]' in se
    doc = json.loads((out / 'run.json').read_text())
    assert doc['status'] == 'failed' and doc['failure']['node'] == 'ekf'
    assert doc['failure']['chain'] == 'tactical-all'
    from graft_imu.bagio import BagReader
    mcaps = sorted((out / 'runs').rglob('*.mcap'))
    assert len(mcaps) == 2
    for m in mcaps:
        with BagReader(m) as r:
            assert r.truncation is None, m         # closed properly: the analyzer was stopped first
            assert r.message_count > 0
    for node in ('player', 'graft', 'analyzer'):   # nothing left running
        log = (out / 'logs' / 'tactical-all' / f'{node}.log').read_text()
        assert 'interrupted' in log or 'done' in log, node


def test_a_node_that_fails_at_start_is_reported(short_bag, tmp_path, ros_env):
    # a bad value (ekf cov_rate -1) is now refused before any chain starts (exit 2, below); a node
    # can still fail at start on what only it sees: here nobody reads its third subscriber
    cfg = write_cfg(tmp_path / 'exp.yaml', classes=['all'], include_clean=False,
                    include_floor=False, jobs=1,
                    ekf={'min_subscribers': 3, 'wait_timeout': 1.0})
    t0 = time.monotonic()
    r = run([short_bag, '-c', cfg, '-o', tmp_path / 'out'], ros_env, timeout=120)
    assert r.returncode == 1 and time.monotonic() - t0 < 60
    assert 'node ekf (gnss_ins_ekf ekf_node) exit status 1' in r.stderr
    assert 'timed out after 1 s waiting for subscribers' in r.stderr
    doc = json.loads((tmp_path / 'out' / 'run.json').read_text())
    assert doc['status'] == 'failed' and doc['failure']['node'] == 'ekf' and doc['failure']['kind'] == 'chain'
    bad = write_cfg(tmp_path / 'bad.yaml', classes=['all'], ekf={'cov_rate': -1.0})
    r = run([short_bag, '-c', bad, '-o', tmp_path / 'out2'], ros_env, timeout=120)
    assert r.returncode == 2 and r.stderr.count('\n') == 1 and 'cov_rate' in r.stderr, r.stderr
    assert not (tmp_path / 'out2').exists()


# --- without ROS --------------------------------------------------------------------------------
def test_config_errors_are_one_line(tmp_path):
    bad = [({'grades': ['tactical', 'nonsense']}, 'nonsense'), ({'classes': ['none']}, 'class'),
           ({'colour': 'red'}, 'unknown key'), ({'seed': -1}, 'seed'),
           ({'domains': [5, 300]}, 'domains'), ({'report': {'band': [1.0, 0.1]}}, 'band'),
           ({'seed_policy': 'random'}, 'seed_policy'), ({'player': {'rate': -1}}, 'player.rate'),
           ({'include_floor': 'yes'}, 'include_floor'), ({'analyzer': {'record': 'some'}}, 'analyzer.record')]
    for doc, what in bad:
        p = tmp_path / 'c.yaml'
        p.write_text(yaml.safe_dump(doc))
        with pytest.raises(ExperimentError, match=what) as e:
            load_config(p)
        assert '\n' not in str(e.value) and str(p) in str(e.value)
    p.write_text('grades: [tactical\n')
    with pytest.raises(ExperimentError, match='invalid YAML'):
        load_config(p)


def test_unknown_keys_in_every_section_suggest_the_nearest_valid_one(tmp_path):
    bad = [({'seeed': 2}, "unknown key 'seeed' (did you mean 'seed'?)"),
           ({'ekf': {'leverarm': [1, 2, 3]}}, "unknown key 'ekf.leverarm' (did you mean 'lever_arm'?)"),
           ({'player': {'rat': 1.0}}, "unknown key 'player.rat' (did you mean 'rate'?)"),
           ({'graft': {'nominal_rat': 1.0}}, "unknown key 'graft.nominal_rat' (did you mean 'nominal_rate'?)"),
           ({'analyzer': {'compresion': 'none'}}, "unknown key 'analyzer.compresion' (did you mean 'compression'?)"),
           ({'report': {'figure': False}}, "unknown key 'report.figure' (did you mean 'figures'?)"),
           # set by the experiment per chain: silently overridden before
           ({'ekf': {'grade': 'mems'}}, 'ekf.grade is set by the experiment'),
           ({'analyzer': {'output_dir': '/tmp'}}, 'analyzer.output_dir is set by the experiment'),
           # values: the node's own check, before anything runs
           ({'ekf': {'lever_arm': 'abc'}}, "ekf: parameter lever_arm: expected 3 finite numbers")]
    for doc, what in bad:
        p = tmp_path / 'c.yaml'
        p.write_text(yaml.safe_dump(doc))
        with pytest.raises(ExperimentError) as e:
            load_config(p)
        assert str(e.value).startswith(f'{p}: ') and what in str(e.value) and '\n' not in str(e.value), str(e.value)


def _one_line_exit_2(r):
    assert r.returncode == 2 and r.stderr.count('\n') == 1 and 'internal error' not in r.stderr, r.stderr
    return r.stderr


def test_bad_input_is_a_one_line_error_before_anything_is_written(tmp_path):
    """exit 2, one line, no results directory (before: 'internal error', run.json left 'running',
    or run directories outside --out)."""
    bag = basebag(tmp_path / 'syn', 10, 50, 1)
    cfg = write_cfg(tmp_path / 'exp.yaml', classes=['awn'], include_floor=False)
    env = dict(os.environ)
    a_file = tmp_path / 'a_file'
    a_file.write_text('x')
    err = _one_line_exit_2(run([bag, '-c', cfg, '-o', a_file, '--batch'], env))
    assert 'a_file: exists and is not a directory' in err
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(bytes(range(128, 256)) * 8)
    err = _one_line_exit_2(run([bag, '-c', binary, '-o', tmp_path / 'o1', '--batch'], env))
    assert 'binary.yaml: not a text (UTF-8) file' in err
    lv = write_cfg(tmp_path / 'lv.yaml', classes=['awn'], ekf={'lever_arm': 'abc'})
    err = _one_line_exit_2(run([bag, '-c', lv, '-o', tmp_path / 'o2', '--batch'], env))
    assert 'lever_arm' in err and "'abc'" in err
    grade = tmp_path / 'g' / 'escape.yaml'
    grade.parent.mkdir()
    grade.write_text((Path(__file__).resolve().parents[1] / 'src' / 'gnss_ins_ekf' / 'gnss_ins_ekf' / 'grades'
                      / 'mems.yaml').read_text().replace('name: mems', 'name: ../../../../escaped'))
    assert 'escaped' in grade.read_text()
    err = _one_line_exit_2(run([bag, '-c', cfg, '--grades', grade, '-o', tmp_path / 'deep' / 'a' / 'b' / 'o3',
                                '--batch'], env))
    assert "key 'name': '../../../../escaped'" in err
    err = _one_line_exit_2(run([bag, '-c', cfg, '--start', '-5', '-o', tmp_path / 'o4', '--batch'], env))
    assert 'player.start' in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['a_file', 'binary.yaml', 'exp.yaml', 'g', 'lv.yaml',
                                                          'syn']


def _jittered_copy(src, dst, topic, index, fraction):
    """``src`` with the header stamp of IMU message ``index`` moved by ``fraction`` of an interval."""
    import struct

    from graft_imu.bagio import BagReader, BagWriter
    with BagReader(src) as r, BagWriter(dst) as w:
        for t, info in r.topics.items():
            w.add_topic(t, info.msgtype, qos='latched' if t == '/datum' else 'data')
        k = 0
        for tp, _mt, ts, raw in r.messages():
            if tp == topic:
                if k == index:
                    sec, nsec = struct.unpack_from('<iI', raw, 4)
                    t = sec * 1_000_000_000 + nsec + int(fraction * 1e9 / 50)
                    buf = bytearray(raw)
                    struct.pack_into('<iI', buf, 4, *divmod(t, 1_000_000_000))
                    raw = bytes(buf)
                k += 1
            w.write(tp, ts, raw)
    return dst


def test_imu_stamps_off_the_report_grid_are_refused_before_any_chain(tmp_path):
    """Before: every chain ran, then relacc-report failed ('stamp ... off the ... Hz grid'), exit 1."""
    bag = _jittered_copy(basebag(tmp_path / 'syn', 10, 50, 1), tmp_path / 'jitter', '/imu/reference', 200, 0.4)
    cfg = write_cfg(tmp_path / 'exp.yaml', classes=['awn'], include_floor=False)
    t0 = time.monotonic()
    err = _one_line_exit_2(run([bag, '-c', cfg, '-o', tmp_path / 'out', '--batch'], dict(os.environ)))
    assert 'IMU topic /imu/reference: stamp' in err and 'ms off the 50 Hz grid' in err, err
    assert not (tmp_path / 'out').exists() and time.monotonic() - t0 < 60


def test_a_truncated_bag_is_a_warning_and_a_data_quality_finding_and_refused_with_strict(tmp_path):
    """Before: the experiment ran on half the data, exit 0, nothing on the console or in run.json."""
    src = basebag(tmp_path / 'syn', 10, 50, 1) / 'syn.mcap'
    cut = tmp_path / 'cut.mcap'
    data = src.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    cfg = write_cfg(tmp_path / 'exp.yaml', classes=['awn'], include_floor=False)
    r = run([cut, '-c', cfg, '-o', tmp_path / 'out', '--batch', '-q'], dict(os.environ))
    assert r.returncode == 0, r.stderr
    assert re.search(r'warning: data quality: truncated: .*cut\.mcap: truncated MCAP', r.stderr), r.stderr
    doc = json.loads((tmp_path / 'out' / 'run.json').read_text())
    assert doc['status'] == 'ok'
    warned = [f for f in doc['data_quality'] if f['severity'] == 'warning']
    assert [f['kind'] for f in warned] == ['truncated'] and 'cut.mcap' in warned[0]['detail']
    err = _one_line_exit_2(run([cut, '-c', cfg, '-o', tmp_path / 'strict', '--batch', '--strict'],
                               dict(os.environ)))
    assert err.startswith('relacc-experiment: error: --strict: truncated: ') and not (tmp_path / 'strict').exists()
    r = run([src, '-c', cfg, '-o', tmp_path / 'whole', '--batch', '--strict', '-q'], dict(os.environ))
    assert r.returncode == 0 and 'warning' not in r.stderr, r.stderr
    assert [f for f in json.loads((tmp_path / 'whole' / 'run.json').read_text())['data_quality']
            if f['severity'] == 'warning'] == []
    r = subprocess.run(['relacc-experiment', str(tmp_path / 'missing-bag')], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stderr.count('\n') == 1 and 'no such file' in r.stderr


def test_default_config_file_equals_the_defaults():
    root = Path(__file__).resolve().parents[1]
    assert load_config(root / 'config' / 'experiment.yaml') == load_config(None)


def test_run_matrix_and_seeds():
    cfg = load_config(None)
    chains = plan_chains(cfg)
    assert len(chains) == 17 and chains[0].name == 'navigation-none' and chains[0].seed is None
    assert chains[0].filter_grade == 'navigation' and chains[0].graft_class == 'none'
    assert [c.name for c in chains[1:9]] == [f'tactical-{c}' for c in SINGLE_CLASSES] + ['tactical-floor']
    assert [c.name for c in chains[9:17]] == [f'mems-{c}' for c in SINGLE_CLASSES] + ['mems-floor']
    floors = [c for c in chains if c.error_class == 'floor']
    # the floor draws nothing (class none grafted, seed null) and is filtered with its grade's model
    assert [(c.grade, c.filter_grade, c.graft_class, c.seed) for c in floors] == [
        ('tactical', 'tactical', 'none', None), ('mems', 'mems', 'none', None)]
    assert {c.seed for c in chains[1:] if c not in floors} == {1}
    assert all(c.filter_grade == c.grade for c in chains[1:])
    cfg_nf = load_config(None, {'include_floor': False})
    assert [c.name for c in plan_chains(cfg_nf)] == [c.name for c in chains if c not in floors]
    cfg['seed_policy'] = 'per_grade'
    cfg['seed'] = 7
    s = {c.name: c.seed for c in plan_chains(cfg)}
    assert s['tactical-gwn'] == 7 and s['mems-gwn'] == 1007 and s['mems-all'] == 1007


def test_monte_carlo_seeds_in_the_run_matrix():
    one = plan_chains(load_config(None))
    cfg = load_config(None, {'seeds': 3, 'seed': 10})
    chains = plan_chains(cfg)
    # every class chain 3 times (seed + k), the clean and floor chains once: 1 + 2 x (3 x 7 + 1)
    assert len(chains) == 45 and [c.index for c in chains] == list(range(45))
    by = {c.name: c for c in chains}
    assert by['tactical-gwn'].seed == 10 and by['tactical-gwn-s1'].seed == 11 and by['mems-all-s2'].seed == 12
    assert by['tactical-gwn-s2'].run_suffix == '-s2' and by['tactical-gwn'].run_suffix == ''
    assert by['tactical-floor'].seed is None and 'tactical-floor-s1' not in by and by['navigation-none'].seed is None
    # seed k = 0 is the single-seed chain, same name, seed and parameters
    k0 = [c for c in chains if c.seed_index == 0]
    assert [(c.name, c.seed) for c in k0] == [(c.name, c.seed + 9 if c.seed is not None else None) for c in one]
    cfg['seed_policy'] = 'per_grade'
    s = {c.name: c.seed for c in plan_chains(cfg)}
    assert s['tactical-awn-s2'] == 12 and s['mems-awn-s1'] == 1011
    for bad in (0, -1, True, 1.5, 1001):
        with pytest.raises(ExperimentError, match='seeds must be'):
            load_config(None, {'seeds': bad})


def test_domain_pool_never_hands_out_a_held_id(tmp_path):
    a = DomainPool(150, 152, tmp_path)
    b = DomainPool(150, 152, tmp_path)     # another experiment on the same machine
    got = [a.acquire(), a.acquire(), b.acquire()]
    assert sorted(got) == [150, 151, 152]
    with pytest.raises(ChainFailure, match='no free ROS_DOMAIN_ID'):
        b.acquire()
    a.release(151)
    assert b.acquire() == 151
    a.release_all()
    b.release_all()


PLAYER_SUMMARY = {'node': 'player', 'read': 24060,
                  'published': {'/imu/reference': 12000, '/gnss/fix': 60, '/reference/odometry': 12000},
                  'status': 'ok', 'message': None}
GRAFT_SUMMARY = {'node': 'graft', 'input_topic': '/imu/reference', 'output_topic': '/imu/grafted',
                 'announced': 12000, 'received': 12000, 'processed': 11999, 'rejected': 1,
                 'rejected_by_reason': {'first_sample_no_dt': 1}, 'published': 11999, 'status': 'ok',
                 'message': None}


def test_count_readers_read_the_nodes_summary_files(tmp_path):
    p, g, torn = tmp_path / 'player.summary.json', tmp_path / 'graft.summary.json', tmp_path / 'torn.json'
    p.write_text(json.dumps(PLAYER_SUMMARY))
    g.write_text(json.dumps(GRAFT_SUMMARY))
    torn.write_text('{"node": "gra')
    assert counts.player_counts(counts.read_summary(p)) == {'read': 24060, '/imu/reference': 12000,
                                                            '/gnss/fix': 60, '/reference/odometry': 12000}
    assert counts.graft_counts(counts.read_summary(g)) == {'announced': 12000, 'received': 12000,
                                                           'processed': 11999, 'rejected': 1,
                                                           'published': 11999, 'output_topic': '/imu/grafted'}
    assert counts.read_summary(tmp_path / 'missing.json') is None and counts.read_summary(torn) is None
    failed = {'node': 'graft', 'status': 'failed', 'message': 'no input'}
    assert counts.graft_counts(failed) is None and counts.player_counts(failed) is None
    assert counts.summary_failure(failed) == 'no input' and counts.summary_failure(GRAFT_SUMMARY) is None


def _fake_chain(tmp_path, graft_summary, ekf_imu_received, analyzer_forward, late=0):
    """A finished chain as check_counts sees it: the three summary files (none for the graft node
    when ``graft_summary`` is None) and the analyzer's two run directories."""
    from relacc_analyzer import runs
    chain = Chain(1, 'all', 'tactical', 'tactical', 'tactical', 'tactical', 1, 1)
    rd = tmp_path / 'runs'
    st = np.arange(5, dtype=np.int64) * 10_000_000

    class CR:
        pass
    cr = CR()
    cr.chain, cr.runs_dir = chain, rd
    cr.facts = {'_fix_ns': [1000, 2000, 3000]}
    tmp_path.mkdir(parents=True, exist_ok=True)
    cr.params = {n: ({'summary_file': str(tmp_path / f'{n}.summary.json')}, [])
                 for n in ('player', 'graft', 'ekf')}
    (tmp_path / 'player.summary.json').write_text(json.dumps(PLAYER_SUMMARY))
    if graft_summary is not None:
        (tmp_path / 'graft.summary.json').write_text(json.dumps(graft_summary))
    (tmp_path / 'ekf.summary.json').write_text(json.dumps(
        {'counts': {'imu': {'received': ekf_imu_received, 'processed': 11999,
                            'rejected': ekf_imu_received - 11999},
                    'gnss': {'received': 60, 'rejected_by_reason': {'late': late}}},
         'init': {'stamp_ns': 1000},
         'published': {'/ekf/odometry': 11999, '/ekf/smoothed': 11999}}))
    tr = runs.Trajectory(st, np.zeros((5, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)), np.zeros((5, 3)))
    for mode, n in (('forward', analyzer_forward), ('smoothed', 11999)):
        runs.write_run(rd / runs.run_name('tactical', 'all', mode), tr, None,
                       {'solution': {'received': n, 'processed': n, 'rejected': 0}},
                       error_class='all', grade='tactical', mode=mode, rate_hz=100.0,
                       datum_deg=(30.0, 114.0, 20.0), seed=1)
    return cr


def test_count_check_accepts_balanced_books_and_names_a_mismatch(tmp_path):
    c = check_counts(_fake_chain(tmp_path / 'a', GRAFT_SUMMARY, 11999, 11999))
    assert c['graft']['published'] == 11999
    assert c['player'] == {'read': 24060, '/imu/reference': 12000, '/gnss/fix': 60,
                           '/reference/odometry': 12000}
    with pytest.raises(ChainFailure, match='graft published 11999 but ekf received 11998'):
        check_counts(_fake_chain(tmp_path / 'b', GRAFT_SUMMARY, 11998, 11999))
    with pytest.raises(ChainFailure, match='ekf published 11999 forward solutions but the analyzer '
                                           'received 11990'):
        check_counts(_fake_chain(tmp_path / 'c', GRAFT_SUMMARY, 11999, 11990))
    with pytest.raises(ChainFailure, match='graft: no summary file .*graft.summary.json'):
        check_counts(_fake_chain(tmp_path / 'd', None, 11999, 11999))
    with pytest.raises(ChainFailure, match='graft: its summary reports a failure: no input'):
        check_counts(_fake_chain(tmp_path / 'g', dict(GRAFT_SUMMARY, status='failed', message='no input'),
                                 11999, 11999))
    # one fix stamped at the initial state is late by the filter's rule; a second one is not
    check_counts(_fake_chain(tmp_path / 'e', GRAFT_SUMMARY, 11999, 11999, late=1))
    with pytest.raises(ChainFailure, match='2 GNSS fixes rejected as late, 1 of them stamped at or before'):
        check_counts(_fake_chain(tmp_path / 'f', GRAFT_SUMMARY, 11999, 11999, late=2))


def test_the_node_parameters_name_the_summary_files_the_counts_come_from(tmp_path):
    from relacc_analyzer.experiment.chains import node_params
    facts = {'bag': str(tmp_path / 'bag'), 'roles': {'imu': '/imu/reference', 'gnss': '/gnss/fix',
                                                     'reference': '/reference/odometry'},
             'imu_rate_hz': 100.0, 'reference_count': 1}
    chain = Chain(1, 'all', 'tactical', 'tactical', 'tactical', 'tactical', 1, 1)
    params = node_params(chain, load_config(None), facts, tmp_path / "runs", tmp_path / "logs")
    for node in ('player', 'graft', 'ekf'):
        assert params[node][0]['summary_file'] == str(tmp_path / 'logs' / f'{node}.summary.json')


def test_the_player_waits_for_every_reader_of_the_reference(tmp_path):
    """The clean chain's EKF (init reference) and analyzer (reference:=bag) both read
    /reference/odometry: the player waits for 2 (seen under load with 1: the analyzer matched after
    the stream, got 0 of 6000 and the chain timed out); a class chain's analyzer reads the clean run
    instead (1); no reference in the bag: nothing to wait for (the parameter is not set)."""
    from relacc_analyzer.experiment.chains import node_params
    facts = {'bag': str(tmp_path / 'bag'), 'roles': {'imu': '/imu/reference', 'gnss': '/gnss/fix',
                                                     'reference': '/reference/odometry'},
             'imu_rate_hz': 100.0, 'reference_count': 6000}
    cfg = load_config(None)
    clean, cls = plan_chains(cfg)[:2]
    assert clean.error_class == 'none' and cls.error_class != 'none'
    want = {clean.name: 2, cls.name: 1}
    for ch in (clean, cls):
        p = node_params(ch, cfg, facts, tmp_path / 'runs', tmp_path / 'logs' / ch.name)
        assert p['player'][0]['min_subscribers_reference'] == want[ch.name], ch.name
    p = node_params(cls, load_config(None, {'ekf': {'init': 'auto_level'}}), facts, tmp_path / 'runs', tmp_path / 'l')
    assert p['player'][0]['min_subscribers_reference'] == 0
    p = node_params(clean, load_config(None, {'analyzer': {'reference': 'none'}}), facts, tmp_path / 'runs',
                    tmp_path / 'l')
    assert p['player'][0]['min_subscribers_reference'] == 1
    p = node_params(clean, cfg, dict(facts, reference_count=0, roles=dict(facts['roles'], reference=None)),
                    tmp_path / 'runs', tmp_path / 'l')
    assert 'min_subscribers_reference' not in p['player'][0]


def test_batch_and_the_experiment_modules_import_without_a_cycle():
    """batch imports the experiment's chains, records, ... and the engine; only experiment.runner and
    the sweep's store import batch, and nothing (batch, engine, experiment, sweep) imports in a cycle
    (not even inside a function)."""
    import ast

    import relacc_analyzer
    pkg = Path(relacc_analyzer.__file__).resolve().parent
    files = {'relacc_analyzer.batch': pkg / 'batch.py', 'relacc_analyzer.engine': pkg / 'engine.py'}
    for sub in ('experiment', 'sweep'):
        for f in (pkg / sub).glob('*.py'):
            files[f'relacc_analyzer.{sub}' + ('' if f.stem == '__init__' else f'.{f.stem}')] = f
    graph = {}
    for mod, f in files.items():
        here = mod.split('.') if f.stem == '__init__' else mod.split('.')[:-1]
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = '.'.join(here[:len(here) - node.level + 1] + [node.module or ''] if node.level
                                else [node.module]).strip('.')
                names = [base] + [f'{base}.{a.name}' for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for n in names:
                while n:                    # importing a.b.c imports a.b and a too
                    if n in files and n != mod:
                        deps.add(n)
                    n = n.rpartition('.')[0]
        graph[mod] = deps
    assert sorted(m for m, d in graph.items() if 'relacc_analyzer.batch' in d) == [
        'relacc_analyzer.experiment.runner', 'relacc_analyzer.sweep.store']
    assert 'relacc_analyzer.experiment.chains' in graph['relacc_analyzer.batch']

    def reach(m, seen):
        for d in graph[m]:
            if d not in seen:
                seen.add(d)
                reach(d, seen)
        return seen
    assert [m for m in graph if m in reach(m, set())] == []


def test_paired_gnss_decisions_in_batch(tmp_path):
    """gnss_decisions shared (default): with 1-m GNSS and 6-m outliers, every chain's EKF uses the
    fixes the clean chain's EKF used, exactly (counts: processed equal, the clean chain's gated
    fixes rejected_shared everywhere); own: each chain gates itself (no shared rejections)."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent / 'helpers'))
    from outlier_bag import copy_with_outliers
    base = tmp_path / 'b1m'
    subprocess.run(['relacc-basebag', 'synthetic', '--duration', '60', '--rate', '100', '--seed', '4',
                    '--sigma-h', '1', '--sigma-v', '1', '-o', str(base), '-q'], check=True, timeout=120)
    moved = copy_with_outliers(base, tmp_path / 'bag', every=7, offset_m=6.0, first=7)
    assert len(moved) >= 7
    docs = {}
    for mode in ('shared', 'own'):
        cfg = write_cfg(tmp_path / f'{mode}.yaml', grades=['tactical', 'mems'], classes=['gwn', 'all'],
                        gnss_decisions=mode)
        r = run([tmp_path / 'bag', '-c', cfg, '-o', tmp_path / mode, '--batch', '-q'], os.environ)
        assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
        docs[mode] = {c['name']: c['counts']['ekf']['counts']['gnss'] for c in
                      json.loads((tmp_path / mode / 'run.json').read_text())['chains']}
    sh = docs['shared']
    clean = sh['navigation-none']
    gated = clean['rejected_by_reason'].get('gated', 0)
    assert gated >= 5 and 'rejected_shared' not in clean['rejected_by_reason']
    dec = json.loads((tmp_path / 'shared' / 'logs' / 'navigation-none' / 'gnss_decisions.json').read_text())
    assert sum(not u for u in dec['used']) == gated and set(moved) >= {s for s, u in zip(dec['stamp_ns'], dec['used']) if not u}
    for name, c in sh.items():
        if name != 'navigation-none':
            assert c['processed'] == clean['processed'], name
            assert c['rejected_by_reason'] == {'rejected_shared': gated}, name
    own = docs['own']
    assert all('rejected_shared' not in c['rejected_by_reason'] for c in own.values())
    # on this drive the MEMS filters' own gates let outliers through that the clean chain rejected
    assert own['mems-all']['processed'] > own['navigation-none']['processed'] == clean['processed']


def test_analyzer_record_none_in_batch_writes_no_mcap_and_the_same_tables(short_bag, tmp_path):
    """analyzer.record none: no run gets an MCAP file (the report computes every run's errors from
    its solution.npz); every table and every solution equal the default's (first_seed)."""
    out = {}
    for record in ('first_seed', 'none'):
        cfg = write_cfg(tmp_path / f'{record}.yaml', classes=['gwn', 'all'], analyzer={'record': record})
        r = run([short_bag, '-c', cfg, '-o', tmp_path / record, '--batch', '-q'], os.environ)
        assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
        out[record] = tmp_path / record
    assert len(list((out['first_seed'] / 'runs').glob('*/*.mcap'))) == 8
    assert not list((out['none'] / 'runs').glob('*/*.mcap'))
    for name in ('ratios.csv', 'rmse.csv', 'budget.csv'):
        assert (out['none'] / name).read_text() == (out['first_seed'] / name).read_text(), name
    for d in (out['first_seed'] / 'runs').iterdir():
        with np.load(d / 'solution.npz') as a, np.load(out['none'] / 'runs' / d.name / 'solution.npz') as b:
            assert all(np.array_equal(a[k], b[k]) for k in a.files), d.name
