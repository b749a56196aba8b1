"""bagio: writer/reader round trips (MCAP and sqlite3, sqlite3 rows read independently), time order,
windows, ROS 1 conversion of a real third-party bag, errors, statistics, the CLI.  The MCAP file
format (independent reader, truncated-file recovery, the fast chunk reader): test_mcap.py.
No ROS needed."""
import hashlib
import json
import os
import pathlib
import sqlite3
import struct

import numpy as np
import pytest

from graft_imu import bagio
from graft_imu.bagio import IMU, NAVSATFIX, ODOMETRY, BagError, BagReader, BagWriter, bag_stats

ROOT = pathlib.Path(__file__).resolve().parents[3]
SHARED = ROOT.parent / 'shared' / 'data'
ROS1_BAG = SHARED / 'robot-localization-bag' / 'test1.bag'
T0 = 1_600_000_000_000_000_000


def ros1_bag():
    if not ROS1_BAG.is_file():
        pytest.fail(f'real test data missing: {ROS1_BAG} (clone the project next to ../shared)')
    return ROS1_BAG


def imu_dict(i, t):
    return {'header': {'stamp': t, 'frame_id': 'imu_link'},
            'orientation_covariance': [-1.0] + [0.0] * 8,
            'angular_velocity': {'x': 0.001 * i, 'y': -0.002 * i, 'z': 0.5},
            'linear_acceleration': {'x': 0.1, 'y': 0.2 * i, 'z': 9.8}}


def fix_dict(k, t):
    return {'header': {'stamp': t, 'frame_id': 'gnss'}, 'status': {'status': 0, 'service': 1},
            'latitude': 30.0 + 1e-6 * k, 'longitude': 114.0 - 1e-6 * k, 'altitude': 20.0 + k,
            'position_covariance': [1.0, 0, 0, 0, 2.0, 0, 0, 0, 3.0], 'position_covariance_type': 2}


def write_small(path, storage='mcap', n=3000, gnss_every=100, compression=None):
    """IMU at 100 Hz + GNSS; returns the written list [(topic, t, raw)] in write order."""
    written = []
    with BagWriter(path, storage=storage, compression=compression) as w:
        w.add_topic('/imu/reference', IMU)
        w.add_topic('/gnss/fix', NAVSATFIX)
        for i in range(n):
            t = T0 + (i + 1) * 10_000_000
            raw = w.serialize('/imu/reference', imu_dict(i, t))
            w.write('/imu/reference', t, raw)
            written.append(('/imu/reference', t, raw))
            if (i + 1) % gnss_every == 0:
                tg = t + 5_000_000
                raw = w.serialize('/gnss/fix', fix_dict(i, tg))
                w.write('/gnss/fix', tg, raw)
                written.append(('/gnss/fix', tg, raw))
    return written


@pytest.fixture(scope='module')
def small(tmp_path_factory):
    d = tmp_path_factory.mktemp('small')
    out = {}
    for storage in ('mcap', 'sqlite3'):
        out[storage] = (d / storage, write_small(d / storage, storage))
    return out


# ------------------------------------------------------------------------------------ round trips

@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip_raw_and_decoded(small, storage):
    path, written = small[storage]
    assert (path / 'metadata.yaml').is_file()
    with BagReader(path) as r:
        assert r.storage == storage
        assert {t: i.count for t, i in r.topics.items()} == {'/imu/reference': 3000, '/gnss/fix': 30}
        assert r.topics['/imu/reference'].msgtype == IMU
        assert r.message_count == 3030
        assert r.start_ns == T0 + 10_000_000 and r.end_ns == T0 + 3000 * 10_000_000 + 5_000_000
        got = list(r.messages())
        assert [(t, ts, raw) for t, _m, ts, raw in got] == written   # written in time order already
        assert all(type(raw) is bytes for *_x, raw in got)
        m = r.decode(IMU, got[5][3])
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == T0 + 6 * 10_000_000
        assert m.header.frame_id == 'imu_link'
        assert (m.angular_velocity.x, m.angular_velocity.y, m.linear_acceleration.y) == (0.005, -0.01, 1.0)
        assert m.orientation_covariance[0] == -1.0 and m.orientation.w == 1.0  # defaults
        f = r.decode(NAVSATFIX, next(raw for t, _m, _ts, raw in got if t == '/gnss/fix'))
        assert (f.latitude, f.altitude, f.position_covariance_type) == (30.0 + 99e-6, 119.0, 2)
        assert list(f.position_covariance) == [1.0, 0, 0, 0, 2.0, 0, 0, 0, 3.0]


def test_sqlite3_rows_are_the_written_bytes(small):
    path, written = small['sqlite3']
    db = sqlite3.connect(str(next(path.glob('*.db3'))))
    rows = db.execute('SELECT t.name, m.timestamp, m.data FROM messages m JOIN topics t '
                      'ON m.topic_id = t.id ORDER BY m.id').fetchall()
    db.close()
    assert [(a, b, bytes(c)) for a, b, c in rows] == written


def test_bare_mcap_file_is_readable(small):
    path, written = small['mcap']
    with BagReader(next(path.glob('*.mcap'))) as r:
        assert r.storage == 'mcap'
        assert [(t, ts, raw) for t, _m, ts, raw in r.messages()] == written


def test_zstd_compressed_round_trip(tmp_path):
    written = write_small(tmp_path / 'z', 'mcap', n=500, compression='zstd')
    with BagReader(tmp_path / 'z') as r:
        assert [(t, ts, raw) for t, _m, ts, raw in r.messages()] == written


def test_time_order_and_window(tmp_path):
    """Written out of order: read back sorted by log time; ties keep write order; window [a, b)."""
    rng = np.random.default_rng(3)
    times = [int(x) for x in T0 + rng.integers(0, 50, size=400) * 1_000_000]
    with BagWriter(tmp_path / 'o') as w:
        w.add_topic('/a', IMU)
        w.add_topic('/b', NAVSATFIX)
        written = []
        for k, t in enumerate(times):
            topic = '/a' if k % 3 else '/b'
            d = imu_dict(k, t) if topic == '/a' else fix_dict(k, t)
            raw = w.serialize(topic, d)
            w.write(topic, t, raw)
            written.append((topic, t, raw))
    expect = sorted(written, key=lambda x: x[1])    # stable: ties in write order
    with BagReader(tmp_path / 'o') as r:
        got = [(t, ts, raw) for t, _m, ts, raw in r.messages()]
        assert got == expect
        a, b = T0 + 10_000_000, T0 + 20_000_000
        got = [(t, ts, raw) for t, _m, ts, raw in r.messages(['/a'], a, b)]
        assert got == [x for x in expect if x[0] == '/a' and a <= x[1] < b]
        with pytest.raises(BagError, match=r'no topic /c in the bag'):
            list(r.messages(['/c']))


def test_make_message_defaults_and_errors():
    ts = bagio.jazzy_typestore()
    m = bagio.make_message(ts, ODOMETRY, {'header': {'stamp': 1_500_000_000, 'frame_id': 'map'},
                                         'pose': {'pose': {'position': {'x': 1.5}}}})
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_000)
    assert m.pose.pose.position.x == 1.5 and m.pose.pose.orientation.w == 1.0
    assert m.pose.covariance.shape == (36,) and not m.pose.covariance.any()
    assert m.child_frame_id == ''
    with pytest.raises(BagError, match='unknown field'):
        bagio.make_message(ts, IMU, {'bogus': 1})
    with pytest.raises(BagError, match='expected 9 elements'):
        bagio.make_message(ts, IMU, {'orientation_covariance': [0.0] * 8})
    with pytest.raises(BagError, match='unknown message type'):
        bagio.make_message(ts, 'foo_msgs/msg/Bar', {})


def test_stamp_reader_matches_decode(small):
    path, _ = small['mcap']
    with BagReader(path) as r:
        st = r.stamp_reader(IMU)
        for _t, mt, _ts, raw in r.messages(['/imu/reference'], None, T0 + 100 * 10_000_000):
            m = r.decode(mt, raw)
            assert st(raw) == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert bagio.stamp_reader(r.typestore, 'geometry_msgs/msg/Vector3') is None
    # big-endian CDR (encapsulation 0x0000)
    be = b'\x00\x00\x00\x00' + struct.pack('>iI', 12, 34)
    assert bagio.stamp_reader(r.typestore, IMU)(be) == 12 * 10**9 + 34


def test_custom_type_with_msgdef_round_trip(tmp_path):
    msgdef = 'std_msgs/Header header\nfloat64 value\nstring note\n'
    with BagWriter(tmp_path / 'c') as w:
        w.add_topic('/weird', 'relacc_test/msg/Weird', msgdef=msgdef)
        w.write('/weird', T0, {'header': {'stamp': T0}, 'value': 2.5, 'note': 'hi'})
        with pytest.raises(BagError, match='unknown message type foo/msg/Bar'):
            w.add_topic('/x', 'foo/msg/Bar')
    with BagReader(tmp_path / 'c') as r:
        info = r.topics['/weird']
        assert info.msgtype == 'relacc_test/msg/Weird' and info.known   # definition embedded
        (_t, mt, _ts, raw), = list(r.messages())
        m = r.decode(mt, raw)
        assert (m.value, m.note) == (2.5, 'hi')


# ------------------------------------------------------------------------------------ ROS 1

def test_ros1_bag_converted_to_cdr_matches_ros1_decoding():
    """Every /imu/data and /fix message of the real ROS 1 bag: the CDR we yield decodes (Jazzy) to
    the same values as rosbags' ROS 1 deserializer reading the original bytes with the bag's own
    message definitions (an independent code path)."""
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    path = ros1_bag()
    ros1 = get_typestore(Stores.EMPTY)
    with Reader(path) as r1:
        types = {}
        for c in r1.connections:
            types.update(get_types_from_msg(c.msgdef.data, c.msgtype))
        ros1.register(types)
        originals = {'/imu/data': [], '/fix': []}
        for c, t, raw in r1.messages():
            if c.topic in originals:
                originals[c.topic].append((t, ros1.deserialize_ros1(raw, c.msgtype)))
    with BagReader(path) as r:
        assert r.storage == 'ros1'
        assert {t: i.count for t, i in r.topics.items()} == {
            '/imu/data': 11865, '/fix': 989, '/husky_velocity_controller/odom': 3952}
        got = {'/imu/data': [], '/fix': []}
        for topic, mt, t, raw in r.messages(['/imu/data', '/fix']):
            assert type(raw) is bytes and raw[:2] == b'\x00\x01'
            got[topic].append((t, r.decode(mt, raw)))
    assert len(got['/imu/data']) == 11865 and len(got['/fix']) == 989
    for (t1, a), (t2, b) in zip(originals['/imu/data'], got['/imu/data']):
        assert t1 == t2
        assert (a.header.stamp.sec, a.header.stamp.nanosec, a.header.frame_id) == \
               (b.header.stamp.sec, b.header.stamp.nanosec, b.header.frame_id)
        for f in ('orientation', 'angular_velocity', 'linear_acceleration'):
            va, vb = getattr(a, f), getattr(b, f)
            assert (va.x, va.y, va.z) == (vb.x, vb.y, vb.z)
        assert np.array_equal(a.angular_velocity_covariance, b.angular_velocity_covariance)
    for (t1, a), (t2, b) in zip(originals['/fix'], got['/fix']):
        assert t1 == t2 and a.header.frame_id == b.header.frame_id
        assert (a.latitude, a.longitude, a.altitude, a.status.status) == \
               (b.latitude, b.longitude, b.altitude, b.status.status)
        assert np.array_equal(a.position_covariance, b.position_covariance)


def test_ros1_bag_stats_match_provenance():
    """PROVENANCE.md: /imu/data 30 Hz, /fix 2.5 Hz, 395 s."""
    with BagReader(ros1_bag()) as r:
        s = bag_stats(r)
        assert abs((r.end_ns - r.start_ns) * 1e-9 - 395) < 1
    assert abs(s['/imu/data'].rate_hz - 30) < 0.1 and abs(s['/fix'].rate_hz - 2.5) < 0.01
    assert s['/imu/data'].stamps_monotonic and s['/fix'].stamps_monotonic


# ------------------------------------------------------------------------------------ errors

def test_errors_are_one_line_and_name_the_file(tmp_path):
    cases = []
    with pytest.raises(BagError) as e:
        BagReader(tmp_path / 'missing')
    cases.append((e, 'missing'))
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='no metadata.yaml') as e:
        BagReader(tmp_path / 'empty_dir')
    cases.append((e, 'empty_dir'))
    (tmp_path / 'junk.mcap').write_bytes(b'hello world, not a bag')
    with pytest.raises(BagError, match='not a bag') as e:
        BagReader(tmp_path / 'junk.mcap')
    cases.append((e, 'junk.mcap'))
    d = tmp_path / 'badmeta'
    d.mkdir()
    (d / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: 9}\n')
    with pytest.raises(BagError) as e:
        BagReader(d)
    cases.append((e, 'badmeta'))
    write_small(tmp_path / 'exists', n=10)
    with pytest.raises(BagError, match='exists already') as e:
        BagWriter(tmp_path / 'exists')
    cases.append((e, 'exists'))
    with pytest.raises(BagError, match='parent directory does not exist') as e:
        BagWriter(tmp_path / 'no' / 'such')
    cases.append((e, 'such'))
    for e, name in cases:
        msg = str(e.value)
        assert '\n' not in msg and name in msg, msg
    w = BagWriter(tmp_path / 'exists', overwrite=True)   # overwrite replaces a bag directory
    w.close()
    assert BagReader(tmp_path / 'exists').message_count == 0


def test_writer_abort_on_exception_leaves_no_valid_bag(tmp_path):
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / 'a') as w:
            w.add_topic('/imu/reference', IMU)
            w.write('/imu/reference', T0, imu_dict(0, T0))
            raise RuntimeError('boom')
    assert not (tmp_path / 'a' / 'metadata.yaml').exists()
    with pytest.raises(BagError):
        BagReader(tmp_path / 'a')


# ------------------------------------------------------------------------------------ statistics

def test_bag_stats_exact_on_synthetic_gaps_and_backwards(tmp_path):
    """100 Hz IMU with a 0.5 s gap after sample 100 and header stamp 250 going back 25 ms;
    log times keep increasing.  Exact expected values."""
    with BagWriter(tmp_path / 's') as w:
        w.add_topic('/imu/reference', IMU)
        w.add_topic('/other', 'geometry_msgs/msg/Vector3')
        t = T0
        for i in range(400):
            t += 10_000_000 if i != 101 else 500_000_000
            stamp = t - 25_000_000 if i == 250 else t
            w.write('/imu/reference', t, imu_dict(i, stamp))
        for k in range(3):
            w.write('/other', T0 + k * 1_000_000_000, {'x': float(k)})
    with BagReader(tmp_path / 's') as r:
        s = bag_stats(r)
    imu = s['/imu/reference']
    assert imu.count == 400 and imu.has_header
    assert imu.median_dt == pytest.approx(0.01, abs=1e-12)
    assert imu.max_gap_s == pytest.approx(0.5, abs=1e-12)
    assert imu.max_gap_at_ns == T0 + 101 * 10_000_000
    # intervals > 20 ms: the gap, and the one after the backwards stamp (10 + 25 = 35 ms)
    assert imu.gaps == 2
    assert not imu.stamps_monotonic and imu.backwards == 1
    assert imu.first_backwards_index == 250 and imu.first_backwards_s == pytest.approx(0.015, abs=1e-12)
    span = (399 * 10_000_000 + 490_000_000) * 1e-9
    assert imu.rate_hz == pytest.approx(399 / span, rel=1e-12)
    o = s['/other']
    assert not o.has_header and o.stamps_monotonic is None and o.rate_hz == pytest.approx(1.0)


# ------------------------------------------------------------------------------------ CLI

def _cut(src_dir, dst_dir, fraction):
    import shutil
    shutil.copytree(src_dir, dst_dir)
    f = next(pathlib.Path(dst_dir).glob('*.mcap'))
    size = f.stat().st_size
    os.truncate(f, int(size * fraction))
    return f, int(size * fraction)


def test_cli_info_text_json_and_errors(small, tmp_path, capsys):
    from graft_imu import bag_cli
    path, _ = small['sqlite3']
    assert bag_cli.main(['info', str(path)]) == 0
    out = capsys.readouterr().out
    assert 'ROS 2 (sqlite3)' in out and 'messages:  3030' in out
    line = next(x for x in out.splitlines() if x.startswith('/imu/reference'))
    assert '3000' in line and '100.000' in line and 'monotonic' in line
    assert bag_cli.main(['info', '--json', str(path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['topics']['/gnss/fix']['count'] == 30 and doc['topics']['/gnss/fix']['rate_hz'] == pytest.approx(1.0)
    assert doc['duration_s'] == pytest.approx(29.995)
    assert bag_cli.main(['info', str(tmp_path / 'nope')]) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'nope' in err and err.startswith('relacc-bag: error:')
    write_small(tmp_path / 'full', 'mcap', n=5000)
    _cut(tmp_path / 'full', tmp_path / 'cut', 0.6)
    assert bag_cli.main(['info', str(tmp_path / 'cut')]) == 0
    out = capsys.readouterr().out
    assert 'WARNING' in out and 'truncated MCAP' in out and 'messages lost' in out


def test_cli_reports_backwards_with_index(tmp_path, capsys):
    from graft_imu import bag_cli
    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/imu/reference', IMU)
        for i in range(20):
            t = T0 + i * 10_000_000
            w.write('/imu/reference', t, imu_dict(i, t - (30_000_000 if i == 7 else 0)))
    assert bag_cli.main(['info', str(tmp_path / 'b')]) == 0
    out = capsys.readouterr().out
    assert 'BACKWARDS x1, first at index 7 (by 0.020000 s)' in out


def test_digests_are_content_not_identity(small):
    """Guard for the player tests: different messages have different digests in this data."""
    _path, written = small['mcap']
    digests = {hashlib.sha256(raw).digest() for _t, _ts, raw in written}
    assert len(digests) == len(written)


# ------------------------------------------------------------------------------------ blocks

@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_message_blocks_are_the_messages_per_topic(small, storage, tmp_path):
    """``message_blocks`` gives each topic's messages of ``messages`` in order (the compiled chunk
    scan for MCAP, grouped messages for sqlite3), with a window; ``block_stamps`` their header stamps."""
    path, _written = small[storage]
    with BagReader(path) as r:
        for window in ((None, None), (T0 + 123_000_000, T0 + 2_345_000_000)):
            want = {}
            for topic, _m, t, raw in r.messages(None, *window):
                want.setdefault(topic, []).append((t, bytes(raw)))
            got = {}
            for topic, msgtype, ts, raws in r.message_blocks(list(r.topics), *window, block=700):
                assert ts.dtype == np.int64 and len(ts) == len(raws) > 0
                got.setdefault(topic, []).extend(zip(ts.tolist(), map(bytes, raws)))
                st = bagio.block_stamps(raws, r.stamp_reader(msgtype))
                assert st.tolist() == [r.stamp_reader(msgtype)(x) for x in raws]
            assert got == want
        with pytest.raises(BagError, match=r'no topic /c in the bag'):
            list(r.message_blocks(['/c']))


def test_block_stamps_mixed_sizes_and_big_endian():
    """Messages of different sizes (frame ids) or big endian: message by message, same values."""
    le = [bytes([0, 1, 0, 0]) + struct.pack('<iI', 5, 7) + b'\0' * 8, bytes([0, 1, 0, 0]) + struct.pack('<iI', 6, 9) + b'\0' * 12]
    be = [bytes([0, 0, 0, 0]) + struct.pack('>iI', 5, 7) + b'\0' * 8] * 2
    rd = bagio.stamp_reader(bagio.jazzy_typestore(), IMU)
    assert bagio.block_stamps(le, rd).tolist() == [5_000_000_007, 6_000_000_009]
    assert bagio.block_stamps(be, rd).tolist() == [5_000_000_007] * 2


def test_chunk_scan_errors_name_the_chunk(tmp_path):
    """A chunk whose records run past its end: the compiled scan raises the reader's one-line error."""
    from graft_imu import mcap
    buf = np.frombuffer(bytes([0x05]) + struct.pack('<Q', 40) + b'\0' * 10, np.uint8)
    out = np.empty((4, 4), np.int64)
    wanted = np.ones(65536, np.bool_)
    n, status, pos, length = mcap._scan_chunk(buf, wanted, False, np.uint64(0), False, np.uint64(0), out)
    assert (n, status) == (0, 2) and length == 40
    buf = np.frombuffer(bytes([0x07]) + struct.pack('<Q', 40) + b'\0' * 10, np.uint8)
    n, status, pos, _ = mcap._scan_chunk(buf, wanted, False, np.uint64(0), False, np.uint64(0), out)
    assert status == 3 and pos == 30
