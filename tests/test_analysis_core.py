"""relacc_analyzer.analysis without ROS, on the bags of tests/helpers: malformed Odometry, the
incremental MCAP recorder against rosbags / the mcap reader / bagio's truncated-MCAP recovery, and
the AnalyzerCore fed raw messages in scrambled cross-topic orders against the batch computation.
Codec, parameters, rate and adev.json without test bags: src/relacc_analyzer/test/test_analysis.py."""
import json
import math
import pathlib
import shutil
import struct
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests' / 'helpers'))
import analyzer_bags as ab  # noqa: E402
import analyzer_dds as dds  # noqa: E402

from gnss_ins_ekf import wire  # noqa: E402
from gnss_ins_ekf.contract import VECTOR3_STAMPED  # noqa: E402
from graft_imu.bagio import ODOMETRY, BagReader, jazzy_typestore  # noqa: E402
from graft_imu.mcap import BagError, McapWriter  # noqa: E402
from relacc_analyzer import adev as A  # noqa: E402
from relacc_analyzer import analysis as an  # noqa: E402
from relacc_analyzer import nav_errors as ne  # noqa: E402
from relacc_analyzer import runs  # noqa: E402

DATUM_RAD = (math.radians(ab.DATUM_DEG[0]), math.radians(ab.DATUM_DEG[1]), ab.DATUM_DEG[2])
ERR_TOPICS = ('/errors/position', '/errors/velocity', '/errors/attitude')
SOL = list(ab.SOLUTION_TOPICS.values())
NAN_ROWS = (10, 600)
DUP_ROW = 300


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    return ab.make_solution_bag(tmp_path_factory.mktemp('cbag') / 'bag', duration_s=10.0,
                                nan_rows=NAN_ROWS, dup_row=DUP_ROW)


@pytest.fixture(scope='module')
def ts():
    return jazzy_typestore()


# ------------------------------------------------------------------------------ CDR


def test_decode_odometry_malformed(ts):
    good = ab.odometry_raw(ts, 10**18, (1, 2, 3), (0, 0, 0, 1), (4, 5, 6))
    cases = {
        good[:12]: 'too short for a nav_msgs/Odometry',
        b'\x01\x00' + good[2:]: 'unsupported CDR encapsulation 0x0100',
        good[:12] + b'\xff\x00\x00\x00' + good[16:]: 'bad header.frame_id string',
        good[:-8]: 'expected',
    }
    for raw, what in cases.items():
        with pytest.raises(wire.MalformedMessage, match=what):
            an._read_odometry(raw)
    bad_ns = bytearray(good)
    bad_ns[8:12] = (1_500_000_000).to_bytes(4, 'little')
    with pytest.raises(wire.MalformedMessage, match='nanosec 1500000000 >= 1e9'):
        an._read_odometry(bytes(bad_ns))


# ------------------------------------------------------------------------------ recorder


def test_recorder_never_leaves_an_empty_file(tmp_path):
    """Killed right after opening (topics declared, nothing written, never flushed): the header,
    schemas and channels are on disk (the recovery scan sees the topics); after a flush with no
    message the file is a complete empty MCAP file for rosbags and the mcap library."""
    path = tmp_path / 'smoothed.mcap'
    rec = McapWriter(path)
    rec.add_topic('/ekf/smoothed', ODOMETRY)
    rec.add_topic('/datum', 'sensor_msgs/msg/NavSatFix', 'latched')
    killed = tmp_path / 'killed.mcap'
    shutil.copyfile(path, killed)
    assert killed.stat().st_size > 1000
    with BagReader(killed) as r:
        assert set(r.topics) == {'/ekf/smoothed', '/datum'} and not list(r.messages())
    assert rec.flush() == 0
    shutil.copyfile(path, killed)
    with BagReader(killed) as r:
        assert r.truncation is None and set(r.topics) == {'/ekf/smoothed', '/datum'}
    k = dds.read_mcap_both(killed)
    assert k['mcap'] == {} and k['stats'] == {}
    assert {t: v[0] for t, v in k['rosbags'].items()} == {'/ekf/smoothed': ODOMETRY,
                                                          '/datum': 'sensor_msgs/msg/NavSatFix'}
    rec.close()
    with BagReader(path) as r:
        assert r.truncation is None and r.topics['/ekf/smoothed'].count == 0


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_recorder_readers_flush_and_kill(ts, tmp_path, compression):
    path = tmp_path / 'x.mcap'
    raws = [ab.odometry_raw(ts, 10**18 + k * 5_000_000, (k, 0, 0), (0, 0, 0, 1), (0, 0, 0)) for k in range(3000)]
    vec = [wire.encode(VECTOR3_STAMPED, 10**18 + k * 5_000_000, an.ERROR_FRAME, vector=(k, -k, 0.5))
           for k in range(3000)]
    rec = McapWriter(path, compression=compression, chunk_size=64 * 1024)
    rec.add_topic('/odom', ODOMETRY)
    rec.add_topic('/errors/position', 'geometry_msgs/msg/Vector3Stamped')
    rec.add_topic('/empty', 'sensor_msgs/msg/NavSatFix', 'latched')
    for k in range(1500):
        rec.write('/odom', 10**18 + k * 5_000_000, raws[k])
        rec.write('/errors/position', 10**18 + k * 5_000_000, vec[k])
    assert rec.flush() == 3000 == rec.flushed
    for k in range(1500, 1600):                     # written, not flushed
        rec.write('/odom', 10**18 + k * 5_000_000, raws[k])
    # what a SIGKILL leaves now: the file as it is on disk, a complete MCAP file (summary and
    # footer of what reached the disk) that rosbags and the mcap library open as it is
    killed = tmp_path / 'killed.mcap'
    shutil.copyfile(path, killed)
    with BagReader(killed) as r:
        assert r.truncation is None
        got = [(t, bytes(raw)) for t, _mt, _ts, raw in r.messages()]
    # every flushed message and nothing else (chunk boundaries are message boundaries)
    n_odom = sum(t == '/odom' for t, _ in got)
    assert len(got) >= 3000 and n_odom >= 1500
    assert [raw for t, raw in got if t == '/odom'] == raws[:n_odom]
    assert [raw for t, raw in got if t == '/errors/position'] == vec[:1500]
    k = dds.read_mcap_both(killed)
    assert k['rosbags']['/odom'][1] == k['mcap']['/odom'][3] == raws[:n_odom]
    assert k['mcap']['/errors/position'][3] == vec[:1500]
    assert k['stats'] == {'/odom': n_odom, '/errors/position': 1500}
    for k in range(1600, 3000):
        rec.write('/odom', 10**18 + k * 5_000_000, raws[k])
        rec.write('/errors/position', 10**18 + k * 5_000_000, vec[k])
    rec.close()
    rec.close()                                   # idempotent
    assert rec.counts == {'/odom': 3000, '/errors/position': 2900, '/empty': 0}
    out = dds.read_mcap_both(path)
    assert out['profile'] == 'ros2'
    assert {t: mt for t, (mt, _v) in out['rosbags'].items()} == {
        '/odom': ODOMETRY, '/errors/position': 'geometry_msgs/msg/Vector3Stamped',
        '/empty': 'sensor_msgs/msg/NavSatFix'}
    assert out['rosbags']['/odom'][1] == raws
    assert out['mcap']['/odom'][:2] == (ODOMETRY, 'ros2msg') and out['mcap']['/odom'][3] == raws
    assert out['mcap']['/errors/position'][3] == vec[:1500] + vec[1600:]
    assert out['stats'] == {'/odom': 3000, '/errors/position': 2900}     # zero counts are omitted
    d = out['mcap']['/errors/position'][2][7]
    assert (d.header.frame_id, d.vector.x, d.vector.y, d.vector.z) == ('ref_ned', 7.0, -7.0, 0.5)
    # the embedded schema is the full ROS 2 definition (nested types included)
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        schemas = {s.name: s.data.decode() for s in make_reader(f).get_summary().schemas.values()}
    assert 'MSG: geometry_msgs/PoseWithCovariance' in schemas[ODOMETRY]
    with BagReader(path) as r:                    # complete: no recovery needed
        assert r.truncation is None and r.topics['/odom'].count == 3000


def test_recorder_refusals(tmp_path):
    (tmp_path / 'a.mcap').write_bytes(b'x')
    with pytest.raises(BagError, match='a.mcap: exists already'):
        McapWriter(tmp_path / 'a.mcap')
    with pytest.raises(BagError, match='does not exist'):
        McapWriter(tmp_path / 'no' / 'b.mcap')
    with pytest.raises(BagError, match="unknown compression 'bz2'"):
        McapWriter(tmp_path / 'c.mcap', compression='bz2')
    rec = McapWriter(tmp_path / 'd.mcap')
    with pytest.raises(BagError, match='unknown message type acme/msg/X'):
        rec.add_topic('/x', 'acme/msg/X')
    with pytest.raises(BagError, match='topic /y not added'):
        rec.write('/y', 0, b'')
    rec.close()
    out = dds.read_mcap_both(tmp_path / 'd.mcap')   # an empty recording is a valid file
    assert out['rosbags'] == {} and out['stats'] == {}


# ------------------------------------------------------------------------------ core


def cfg_for(out, **over):
    p = {'error_class': 'gbias', 'grade': 'tactical', 'output_dir': str(out), 'seed': 3,
         'solution_topics': SOL, 'solution_modes': list(ab.SOLUTION_TOPICS)}
    p.update(over)
    return an.check_params(p)


def scrambled(bag, seed, reference_last=False):
    """(topic, raw) of every bag message: a random merge of the topics keeping each topic's order."""
    rng = np.random.default_rng(seed)
    queues = {t: list(v) for t, v in bag.raw.items()}
    if reference_last:
        ref = queues.pop('/reference/odometry')
    idx = {t: 0 for t in queues}
    out = []
    while True:
        cand = [t for t in queues if idx[t] < len(queues[t])]
        if not cand:
            break
        t = cand[rng.integers(len(cand))]
        out.append((t, queues[t][idx[t]]))
        idx[t] += 1
    if reference_last:
        out += [('/reference/odometry', r) for r in ref]
    return out


def feed(core, msgs, datum_raw, datum_at=0, every=997):
    for k, (t, raw) in enumerate(msgs):
        if k == datum_at:
            core.on_datum(datum_raw)
        if t == '/reference/odometry':
            core.on_reference(raw)
        else:
            core.on_solution(SOL.index(t), raw)
        if k % every == 0:
            core.compute_pending(100)


def accepted(tr):
    ok = np.isfinite(tr.position).all(1) & np.isfinite(tr.orientation).all(1) & np.isfinite(tr.velocity).all(1)
    first = np.zeros(len(tr), bool)
    first[np.unique(tr.stamp_ns, return_index=True)[1]] = True
    return tr.take(np.flatnonzero(ok & first))


def assert_same_run(a, b):
    """Two run directories hold the same ADEV (text), solution arrays, counts and coverage;
    returns a's run.json."""
    assert (a / 'adev.json').read_text() == (b / 'adev.json').read_text()
    za, zb = np.load(a / 'solution.npz'), np.load(b / 'solution.npz')
    for f in runs.FIELDS:
        np.testing.assert_array_equal(za[f], zb[f])
    ja, jb = (json.loads((d / 'run.json').read_text()) for d in (a, b))
    assert ja['counts'] == jb['counts'] and ja['coverage'] == jb['coverage']
    return ja


def test_core_order_independent_and_equal_to_batch(bag, tmp_path):
    datum_raw = ab.bag_topic_raw(bag.path, '/datum')[0]
    docs = []
    for k, (seed, ref_last, datum_at) in enumerate([(1, False, 0), (2, True, 5000)]):
        out = tmp_path / f'r{k}'
        logs = []
        core = an.AnalyzerCore(cfg_for(out), log=lambda lvl, m: logs.append((lvl, m)))
        core.open()
        msgs = scrambled(bag, seed, ref_last)
        feed(core, msgs, datum_raw, datum_at)
        summaries = core.finish(True)
        assert [s['written'] for s in summaries] == [True, True]
        # rejections: logged with the stamp, counted by reason
        st_nan = int(bag.stamps[NAN_ROWS[0]])
        assert ('warning', f'{SOL[0]}: stamp {st_nan} ns: rejected (nonfinite_value): NaN/Inf in '
                           'position, orientation or velocity') in logs
        docs.append({m: (out / runs.run_name('tactical', 'gbias', m)) for m in ab.SOLUTION_TOPICS})
    ref = bag.decoded['/reference/odometry']
    for mode, topic in ab.SOLUTION_TOPICS.items():
        a, b = docs[0][mode], docs[1][mode]
        ja = assert_same_run(a, b)      # arrival order changes nothing: identical arrays, identical ADEV
        # equal to the batch on the accepted samples (independent decoding and rule)
        sol = accepted(bag.decoded[topic])
        err = ne.compute_errors(sol, ref, DATUM_RAD)
        grid, n_gap = err.on_grid(200.0)
        res = A.oadev(grid, 200.0, A.averaging_factors(grid.shape[0]) / 200.0)
        doc = an.load_adev(a / 'adev.json')
        np.testing.assert_allclose(doc['adev'], res.adev, rtol=1e-12, atol=0)
        assert doc['n_gap_rows'] == n_gap
        np.testing.assert_allclose([ja['rmse'][ch] for ch in ne.CHANNELS], ne.rmse(err.values)[0], rtol=1e-12)
        c = ja['counts']['solution']
        want_rej = {'nonfinite_value': 2, 'duplicate_stamp': 1} if mode == 'forward' else {}
        assert c['rejected_by_reason'] == want_rej and c['received'] == c['processed'] + c['rejected']
        # the streamed errors (datum late or reference last: all pairs queued, none lost)
        for d in (a, b):
            rec = dds.read_mcap_both(d / f'{d.name}.mcap')
            rows = {}
            for g, t in enumerate(ERR_TOPICS):
                for m in rec['mcap'][t][2]:
                    rows.setdefault(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, {})[g] = \
                        (m.vector.x, m.vector.y, m.vector.z)
            assert sorted(rows) == err.stamp_ns.tolist()
            got = np.array([rows[s][0] + rows[s][1] + rows[s][2] for s in err.stamp_ns.tolist()])
            np.testing.assert_allclose(got, err.values, rtol=0, atol=1e-12)
            assert len(rec['mcap']['/datum'][3]) == 1


def test_batches_equal_one_at_a_time(bag, ts, tmp_path):
    """on_solutions (the node's path: each take as one batch per topic) writes the same arrays,
    counts, ADEV and MCAP messages as on_solution message by message, with rejected samples
    (NaN, duplicate stamp), a wrong frame id and big-endian messages inside batches (those batches
    fall back to the per-message path, the others go through as one array operation); so do
    on_references and on_solutions given the decoded values, also with the solutions as the
    (n, size) rows of fixed-size messages (batch mode's path)."""
    datum_raw = ab.bag_topic_raw(bag.path, '/datum')[0]
    msgs = scrambled(bag, 4)
    rng = np.random.default_rng(2)
    sol0 = [k for k, (t, _r) in enumerate(msgs) if t == SOL[0]]
    for k in sol0[100:110]:                    # big-endian copies of valid messages
        m = ts.deserialize_cdr(msgs[k][1], ODOMETRY)
        msgs[k] = (SOL[0], bytes(ts.serialize_cdr(m, ODOMETRY, little_endian=False)))
    for k in sol0[1200:1250]:                  # a stretch with a wrong frame id of the right length
        m = ts.deserialize_cdr(msgs[k][1], ODOMETRY)
        m.header.frame_id = 'mop'
        msgs[k] = (SOL[0], bytes(ts.serialize_cdr(m, ODOMETRY)))
    bad = bytearray(msgs[sol0[1500]][1])       # malformed: nanosec 1e9 (the same instant)
    sec, nsec = struct.unpack_from('<iI', bad, 4)
    struct.pack_into('<iI', bad, 4, sec - 1, nsec + 1_000_000_000)
    msgs[sol0[1500]] = (SOL[0], bytes(bad))
    outs = []
    for batched in (0, 1, 2, 3):
        out = tmp_path / f'b{batched}'
        core = an.AnalyzerCore(cfg_for(out))
        core.open()
        core.on_datum(datum_raw)
        box = {0: [], 1: []}
        refs = []

        def values(raws):
            d = wire.batch(raws, ODOMETRY) if batched >= 2 and raws else None
            return None if d is None else (d.stamp_ns, d.frame_id, d.get(*an.ODOMETRY_VALUES))

        def given(raws):                       # batched 3: messages of one size as their rows
            if batched < 3 or not raws or len(set(map(len, raws))) != 1:
                return raws
            return np.frombuffer(b''.join(raws), np.uint8).reshape(len(raws), -1)

        def flush():
            core.on_references(refs, values(refs))
            refs.clear()
            for i, b in box.items():
                core.on_solutions(i, given(b), values(b))
                b.clear()
        for k, (t, raw) in enumerate(msgs):
            if t == '/reference/odometry' and batched >= 2:
                refs.append(raw)
            elif t == '/reference/odometry':
                core.on_reference(raw)
            elif batched:
                if k in (sol0[1200], sol0[1250]):     # one batch of only the wrong frame id
                    flush()
                box[SOL.index(t)].append(raw)
                if rng.random() < 0.01 and not sol0[1200] <= k < sol0[1250]:
                    flush()
            else:
                core.on_solution(SOL.index(t), raw)
            if k % 997 == 0:
                if batched and not sol0[1200] <= k < sol0[1250]:
                    flush()
                core.compute_pending(100)
        flush()
        assert [s['written'] for s in core.finish(True)] == [True, True]
        outs.append({m: out / runs.run_name('tactical', 'gbias', m) for m in ab.SOLUTION_TOPICS})
    for mode in ab.SOLUTION_TOPICS:
        for other in outs[1:]:
            a, b = outs[0][mode], other[mode]
            assert_same_run(a, b)
            ra, rb = (dds.read_mcap_both(d / f'{d.name}.mcap') for d in (a, b))
            assert ra['stats'] == rb['stats']
            for t in ra['mcap']:
                assert ra['mcap'][t][3] == rb['mcap'][t][3], t
    c = json.loads((outs[1]['forward'] / 'run.json').read_text())['counts']['solution']
    assert c['rejected_by_reason'] == {'nonfinite_value': 2, 'duplicate_stamp': 1, 'wrong_frame_id': 50,
                                       'malformed_message': 1}


def test_core_reference_none_and_interrupted(bag, tmp_path):
    datum_raw = ab.bag_topic_raw(bag.path, '/datum')[0]
    core = an.AnalyzerCore(cfg_for(tmp_path, reference='none', solution_topics=[SOL[1]],
                                   solution_modes=['smoothed']))
    core.open()
    msgs = [(t, r) for t, r in scrambled(bag, 3) if t == SOL[1]][:1234]
    core.on_datum(datum_raw)
    for _t, raw in msgs:
        core.on_solution(0, raw)
    assert core.compute_pending() == 0
    [s] = core.finish(False)
    assert s['written']
    d = tmp_path / 'tactical-gbias-smoothed'
    info = runs.load_run(d)
    assert not info.has_reference and not (d / 'adev.json').exists()
    meta = info.meta
    assert meta['complete'] is False and meta['reference_topic'] is None and meta['adev'] is None
    assert meta['counts']['solution']['received'] == 1234 == len(info.load('solution'))
    rec = dds.read_mcap_both(d / 'tactical-gbias-smoothed.mcap')
    assert set(rec['rosbags']) == {SOL[1], '/datum'} and rec['stats'][SOL[1]] == 1234
    assert rec['mcap'][SOL[1]][3] == [r for _t, r in msgs]


def test_core_reference_run(bag, tmp_path):
    """reference:=run: the reference is the solution of a run directory (the experiment's clean
    smoothed run): the errors in the MCAP and adev.json are those against it (no reference topic
    recorded, no reference.npz); a parameter datum other than the run's is refused at open, a
    /datum other than the run's fails the run directories with one error line; record:=false
    writes no MCAP file."""
    datum_raw = ab.bag_topic_raw(bag.path, '/datum')[0]
    ref_dir = tmp_path / 'ref'
    ref_tr = accepted(bag.decoded[SOL[1]])          # the smoothed solution as the reference run
    runs.write_run(ref_dir, ref_tr, error_class='none', grade='navigation', mode='smoothed', rate_hz=200.0,
                   datum_deg=ab.DATUM_DEG)
    msgs = [(t, r) for t, r in scrambled(bag, 4) if t == SOL[0]]
    out = tmp_path / 'a'
    core = an.AnalyzerCore(cfg_for(out, reference='run', reference_run=str(ref_dir), solution_topics=[SOL[0]],
                                   solution_modes=['forward']))
    core.open()
    core.on_datum(datum_raw)
    for _t, raw in msgs:
        core.on_solution(0, raw)
    [s] = core.finish(True)
    assert s['written']
    d = out / 'tactical-gbias-forward'
    info = runs.load_run(d)
    assert not info.has_reference and info.meta['reference_run'] == str(ref_dir)
    assert info.meta['reference_topic'] is None
    err = ne.compute_errors(accepted(bag.decoded[SOL[0]]), ref_tr, DATUM_RAD)
    rec = dds.read_mcap_both(d / 'tactical-gbias-forward.mcap')
    assert set(rec['rosbags']) == {SOL[0], '/datum', *ERR_TOPICS}
    got = np.array([[m.vector.x, m.vector.y, m.vector.z] for t in ERR_TOPICS for m in rec['mcap'][t][2]])
    np.testing.assert_array_equal(got.reshape(3, -1, 3).transpose(1, 0, 2).reshape(-1, 9), err.values)
    doc = an.load_adev(d / 'adev.json')
    grid, _n_gap = err.on_grid(200.0)
    np.testing.assert_allclose(doc['adev'], A.oadev(grid, 200.0, A.averaging_factors(grid.shape[0]) / 200.0).adev,
                               rtol=1e-12, atol=0)
    # a datum other than the reference run's
    lat, lon, h = ab.DATUM_DEG
    with pytest.raises(an.AnalyzerError, match='differs from the datum'):
        an.AnalyzerCore(cfg_for(tmp_path / 'b', reference='run', reference_run=str(ref_dir),
                                datum=[lat + 1e-6, lon, h])).open()
    logs = []
    core = an.AnalyzerCore(cfg_for(tmp_path / 'c', reference='run', reference_run=str(ref_dir),
                                   solution_topics=[SOL[0]], solution_modes=['forward']),
                           log=lambda lvl, m: logs.append((lvl, m)))
    core.open()
    core.on_datum(wire.encode('sensor_msgs/msg/NavSatFix', 0, 'map', latitude=lat, longitude=lon, altitude=h + 1))
    for _t, raw in msgs:
        core.on_solution(0, raw)
    assert core.compute_pending() == 0
    summaries = core.finish(True)
    assert not any(x['written'] for x in summaries)
    assert all('differs from the datum' in x['error'] for x in summaries)
    assert 'differs from the datum' in [m for lvl, m in logs if lvl == 'error'][0]
    # no recording
    core = an.AnalyzerCore(cfg_for(tmp_path / 'e', reference='run', reference_run=str(ref_dir), record=False,
                                   solution_topics=[SOL[0]], solution_modes=['forward']))
    core.open()
    core.on_datum(datum_raw)
    for _t, raw in msgs:
        core.on_solution(0, raw)
    assert all(x['written'] and x['mcap'] is None for x in core.finish(True))
    assert not list((tmp_path / 'e').rglob('*.mcap')) and list((tmp_path / 'e').rglob('adev.json'))
    with pytest.raises(an.ConfigError, match='reference_run is required'):
        cfg_for(tmp_path, reference='run')


def test_core_reference_run_read_once_per_process(bag, tmp_path):
    """The reference run is read and prepared once per process for every later core (a batch
    worker's chains): their run directories and MCAP files are those of a first core, byte for byte;
    a reference run written anew is read anew."""
    datum_raw = ab.bag_topic_raw(bag.path, '/datum')[0]
    ref_dir = tmp_path / 'ref'
    ref_tr = accepted(bag.decoded[SOL[1]])
    runs.write_run(ref_dir, ref_tr, error_class='none', grade='navigation', mode='smoothed', rate_hz=200.0,
                   datum_deg=ab.DATUM_DEG)
    msgs = [(t, r) for t, r in scrambled(bag, 5) if t == SOL[0]]

    def one(out):
        an._REFERENCE_RUNS.clear() if out.name == 'cold' else None
        core = an.AnalyzerCore(cfg_for(out, reference='run', reference_run=str(ref_dir), solution_topics=[SOL[0]],
                                       solution_modes=['forward']))
        core.open()
        core.on_datum(datum_raw)
        for k, (_t, raw) in enumerate(msgs):
            core.on_solution(0, raw)
            if k % 501 == 0:
                core.compute_pending(300)
        assert all(x['written'] for x in core.finish(True))
        return out / 'tactical-gbias-forward'
    a, b = one(tmp_path / 'cold'), one(tmp_path / 'warm')
    assert len(an._REFERENCE_RUNS) == 1
    assert_same_run(a, b)
    assert (a / 'tactical-gbias-forward.mcap').read_bytes() == (b / 'tactical-gbias-forward.mcap').read_bytes()
    wobble = 0.01 * np.sin(np.arange(len(ref_tr)))[:, None]
    shifted = ne.Trajectory(ref_tr.stamp_ns, ref_tr.position + wobble, ref_tr.orientation, ref_tr.velocity)
    shutil.rmtree(ref_dir)
    runs.write_run(ref_dir, shifted, error_class='none', grade='navigation', mode='smoothed', rate_hz=200.0,
                   datum_deg=ab.DATUM_DEG)
    c = one(tmp_path / 'new')
    err = ne.compute_errors(accepted(bag.decoded[SOL[0]]), shifted, DATUM_RAD)
    doc = an.load_adev(c / 'adev.json')
    grid, _n_gap = err.on_grid(200.0)
    np.testing.assert_array_equal(doc['adev'], A.oadev(grid, 200.0, A.averaging_factors(grid.shape[0]) / 200.0,
                                                       engine=doc['engine']).adev)
    assert not np.array_equal(doc['adev'], an.load_adev(a / 'adev.json')['adev'])


def test_core_rejections_and_reference_checks(ts, tmp_path):
    core = an.AnalyzerCore(cfg_for(tmp_path, solution_topics=['/s'], solution_modes=['forward'],
                                   datum=list(ab.DATUM_DEG)))
    core.open()
    t0 = 10**18
    ok = lambda k, **kw: ab.odometry_raw(ts, t0 + k * 10_000_000, (k, 0, 0), (0, 0, 0, 1), (1, 0, 0), **kw)  # noqa: E731
    for k in range(20):
        core.on_reference(ok(k))
    core.on_reference(ok(3))                                      # duplicate
    core.on_reference(ab.odometry_raw(ts, t0 + 99, (math.inf, 0, 0), (0, 0, 0, 1), (0, 0, 0)))
    core.on_solution(0, b'\x00\x01junk')
    core.on_solution(0, ok(1, frame_id='odom'))
    core.on_solution(0, ab.odometry_raw(ts, t0 + 2 * 10_000_000, (0, 0, 0), (0, 0, 0, 0), (0, 0, 0)))
    for k in range(3, 20):
        core.on_solution(0, ok(k))
    [s] = core.finish(True)
    meta = json.loads((tmp_path / 'tactical-gbias-forward' / 'run.json').read_text())
    c, cr = meta['counts']['solution'], meta['counts']['reference']
    assert c['rejected_by_reason'] == {'malformed_message': 1, 'wrong_frame_id': 1, 'invalid_quaternion': 1}
    assert (c['received'], c['processed'], c['recorded_in_mcap']) == (20, 17, 19)
    assert cr['rejected_by_reason'] == {'duplicate_stamp': 1, 'nonfinite_value': 1}
    assert (cr['received'], cr['processed']) == (22, 20)
    assert meta['rate_hz'] == 100.0 and meta['datum_source'] == 'parameter datum'
    assert meta['coverage']['matched'] == 17 and meta['coverage']['reference_unmatched'] == 3
    # a position error of 0 everywhere (the solution is the reference)
    assert max(abs(v) for v in meta['rmse'].values()) < 1e-9
    assert s['errors_written'] == 17
