"""relacc-solve (relacc_analyzer.solve): a bag -> forward and smoothed solutions on disk.

The files equal, bit for bit, what batch mode's in-memory EkfStream computes on the decoded bag
(relacc_analyzer.batch.read_bag + run_ekf: the path tested equal to ekf_node), also when a fix is
logged after IMU samples past its stamp (then the fixes are read first); the defaults are right
for the project's own bags (lever arm from /tf_static, datum from /datum, init from the
reference, imu_rate the bag's); bad input gives one line and exit status 1."""
import json
import subprocess

import numpy as np
import pytest

from relacc_analyzer import batch as B
from relacc_analyzer import solve as S
from relacc_analyzer.experiment.config import DEFAULTS


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    p = tmp_path_factory.mktemp('solve') / 'syn40'
    subprocess.run(['relacc-basebag', 'synthetic', '--duration', '40', '--rate', '100', '--seed', '6',
                    '-o', str(p), '-q'], check=True)
    return p


def reference(bag, params):
    """The batch path on the whole decoded bag: (forward records, smoothed records, fwd, sm, stream)."""
    o = B.ekf_options(params)
    data = B.read_bag(bag, DEFAULTS['player'])
    ns, fwd, sm, _g, st, _path = B.run_ekf(o, data, params['init'], data.imu_ns, data.gyro, data.acc,
                                           data.q_xyzw, data.q_cov0)

    def rows(s):
        return np.c_[s.t, s.lat, s.lon, s.h, s.v_ned, s.q_nb, s.std]
    return (S.to_records(rows(fwd), st.base_ns), None if sm is None else S.to_records(rows(sm), st.base_ns),
            fwd, sm, st, ns)


def same(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and all(np.array_equal(a[k], b[k]) for k in a.dtype.names)


def test_solve_equals_batch_bit_for_bit_and_defaults_fit_the_bag(bag, tmp_path):
    out = tmp_path / 'sol'
    r = subprocess.run(['relacc-solve', str(bag), '-o', str(out), '-p', 'grade:=tactical'],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / 'solution.json').read_text())
    assert doc['read'] == 'one pass' and doc['samples'] == 4000
    assert doc['init'] == 'reference' and doc['imu_rate_hz'] == 100.0 and doc['grade'] == 'tactical'
    assert doc['lever_arm_source'].startswith('tf ') and doc['datum_source'] == 'bag topic /datum'
    f_ref, s_ref, fwd, sm, st, ns = reference(bag, doc['parameters'])
    assert np.allclose(doc['lever_arm_frd_m'], st.config.lever_arm, rtol=0, atol=0)
    fo, so = np.load(out / 'forward.npy'), np.load(out / 'smoothed.npy', mmap_mode='r')
    assert same(fo, f_ref) and same(np.asarray(so), s_ref)
    assert np.array_equal(fo['stamp_ns'], ns)
    se = np.load(out / 'sensors.npy')
    assert np.array_equal(se['smoothed'], sm.sensors) and np.array_equal(se['smoothed_std'], sm.sensors_std)
    assert np.array_equal(se['forward'], fwd.sensors) and np.array_equal(se['forward_std'], fwd.sensors_std)
    assert doc['counts'] == json.loads(json.dumps(st.counts()))
    assert sorted(p.name for p in out.iterdir()) == ['forward.npy', 'sensors.npy', 'smoothed.npy', 'solution.json']
    assert 'samples ->' in r.stderr and 'lever arm' in r.stderr


def test_forward_only_and_params_file(bag, tmp_path):
    pf = tmp_path / 'ekf.yaml'
    pf.write_text('ekf_node:\n  ros__parameters:\n    grade: mems\n    gate_probability: 0.999\n')
    out = tmp_path / 'fw'
    doc = S.solve(bag, out, *S._params(S_args(params_file=str(pf))), smooth=False)
    assert doc['grade'] == 'mems' and doc['parameters']['gate_probability'] == 0.999
    assert sorted(p.name for p in out.iterdir()) == ['forward.npy', 'solution.json']
    f_ref = reference(bag, doc['parameters'])[0]
    assert same(np.load(out / 'forward.npy'), f_ref)


def S_args(params_file=None, param=()):
    import argparse
    return argparse.Namespace(params_file=params_file, param=list(param))


def test_fixes_logged_late_still_give_batch_numbers(bag, tmp_path):
    """Fixes logged 2.5 s after their stamps (a recorder that got them late): the one pass holds
    the IMU samples until a fix newer than them has been read, so the filter sees every fix before
    the samples past it, as batch mode (all fixes first) does."""
    from graft_imu.bagio import BagReader, BagWriter
    late = tmp_path / 'late'
    with BagReader(bag) as r, BagWriter(late) as w:
        msgs = []
        for topic, msgtype, t, raw in r.messages():
            if topic not in w._types:
                w.add_topic(topic, msgtype)
            msgs.append((t + (2_500_000_000 if topic == '/gnss/fix' else 0), topic, bytes(raw)))
        for t, topic, raw in sorted(msgs, key=lambda m: m[0]):
            w.write(topic, t, raw)
    out = tmp_path / 'sol'
    doc = S.solve(late, out, {'grade': 'tactical'}, {})
    assert doc['read'] == 'one pass'
    f_ref, s_ref, *_ = reference(late, doc['parameters'])
    assert same(np.load(out / 'forward.npy'), f_ref) and same(np.load(out / 'smoothed.npy'), s_ref)


@pytest.mark.parametrize('args, message', [
    (['{bag}-missing'], r'^relacc-solve: .*missing.*\n$'),
    (['{bag}', '-p', 'no_such:=1'], r"^relacc-solve: parameter 'no_such': unknown .*\n$"),
    (['{bag}', '-p', 'grade:=platinum'], r'^relacc-solve: parameters: .*platinum.*\n$'),
    (['{bag}', '-p', 'imu_topic:=/nope'], r'^relacc-solve: .*/nope.*\n$'),
])
def test_bad_input_is_one_line(bag, tmp_path, args, message):
    import re
    r = subprocess.run(['relacc-solve', *[a.format(bag=bag) for a in args], '-o', str(tmp_path / 'x'), '-q'],
                       capture_output=True, text=True)
    assert r.returncode == 1 and re.match(message, r.stderr), r.stderr
    assert not list((tmp_path / 'x').glob('*.f64')) if (tmp_path / 'x').exists() else True


def test_imu_streams_through_while_the_bag_is_read(bag, tmp_path, monkeypatch):
    """The first fixes are read before the first IMU block is sent (blocks of more than a chunk, as
    on a real bag): the lever arm is decided as soon as both frames are known, so the IMU samples
    go to the filter as they come (at most a block and two chunks held) instead of all waiting in
    memory for the end of the bag; same numbers."""
    monkeypatch.setattr(S, 'IMU_BLOCK', 1500)     # the bag's chunks hold ~950 IMU samples each
    out = tmp_path / 'sol'
    doc = S.solve(bag, out, {'grade': 'tactical'}, {})
    assert doc['samples'] == 4000 and doc['lever_arm_source'].startswith('tf ')
    assert 1500 <= doc['imu_held_max'] <= 1500 + 2 * 951 < doc['samples'], doc['imu_held_max']
    f_ref, s_ref, *_ = reference(bag, doc['parameters'])
    assert same(np.load(out / 'forward.npy'), f_ref) and same(np.load(out / 'smoothed.npy'), s_ref)
