"""wire against rosbags' CDR serializer: decode of rosbags' bytes (both endiannesses), encode
byte-identical to rosbags (little endian, padded to 4 as ROS 2 delivers), batches equal to one by
one, frame ids of every length (alignment padding), malformed input rejected with one line; and a
deliberately wrong layout is caught by these very checks."""
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from gnss_ins_ekf import wire
from gnss_ins_ekf.contract import IMU, NAVSATFIX, ODOMETRY, VECTOR3_STAMPED

NS = 1_000_000_000
TYPES = (IMU, NAVSATFIX, ODOMETRY, VECTOR3_STAMPED)
FRAMES = ['', 'a', 'ab', 'abc', 'imu', 'imu_', 'imu_l', 'imu_li', 'imu_lin', 'imu_link', 'imu_link9', 'ü_frame']
CHILDREN = ['', 'b', 'base_link', 'abcdefg']
TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types


def pad4(raw):
    raw = bytes(raw)
    return raw + bytes(-len(raw) % 4)


def fields(msgtype, rng, frame='imu_link', child='base_link'):
    """Random content of every field of ``msgtype`` in wire's names."""
    f = {'stamp_ns': 1_700_000_000 * NS + int(rng.integers(0, NS)), 'frame_id': frame}
    if msgtype == ODOMETRY:
        f['child_frame_id'] = child
    for k, (_o, n) in wire.FIELDS[msgtype].items():
        v = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, n)
        f[k] = float(v[0]) if n == 1 else tuple(float(x) for x in v)
    if msgtype == NAVSATFIX:
        f.update(status=int(rng.integers(-1, 3)), service=int(rng.integers(0, 16)),
                 position_covariance_type=int(rng.integers(0, 4)))
    return f


def rosbags_msg(msgtype, f):
    """The rosbags message holding the fields ``f``."""
    sec, nsec = divmod(f['stamp_ns'], NS)
    hdr = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec),
                                   frame_id=f['frame_id'])
    v3 = lambda v: T['geometry_msgs/msg/Vector3'](x=v[0], y=v[1], z=v[2])  # noqa: E731
    q4 = lambda v: T['geometry_msgs/msg/Quaternion'](x=v[0], y=v[1], z=v[2], w=v[3])  # noqa: E731
    a = lambda k: np.array(f[k], dtype=np.float64)  # noqa: E731
    if msgtype == IMU:
        return T[IMU](header=hdr, orientation=q4(f['orientation']), orientation_covariance=a('orientation_covariance'),
                      angular_velocity=v3(f['angular_velocity']),
                      angular_velocity_covariance=a('angular_velocity_covariance'),
                      linear_acceleration=v3(f['linear_acceleration']),
                      linear_acceleration_covariance=a('linear_acceleration_covariance'))
    if msgtype == ODOMETRY:
        p = f['position']
        pose = T['geometry_msgs/msg/Pose'](position=T['geometry_msgs/msg/Point'](x=p[0], y=p[1], z=p[2]),
                                           orientation=q4(f['orientation']))
        tw = T['geometry_msgs/msg/Twist'](linear=v3(f['twist_linear']), angular=v3(f['twist_angular']))
        return T[ODOMETRY](header=hdr, child_frame_id=f['child_frame_id'],
                           pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=a('pose_covariance')),
                           twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=tw, covariance=a('twist_covariance')))
    if msgtype == NAVSATFIX:
        st = T['sensor_msgs/msg/NavSatStatus'](status=f['status'], service=f['service'])
        return T[NAVSATFIX](header=hdr, status=st, latitude=f['latitude'], longitude=f['longitude'],
                            altitude=f['altitude'], position_covariance=a('position_covariance'),
                            position_covariance_type=f['position_covariance_type'])
    return T[VECTOR3_STAMPED](header=hdr, vector=v3(f['vector']))


def serialize(msgtype, f, little=True):
    return bytes(TS.serialize_cdr(rosbags_msg(msgtype, f), msgtype, little_endian=little))


def encode_kwargs(msgtype, f):
    return {k: v for k, v in f.items() if k not in ('stamp_ns', 'frame_id', 'child_frame_id')}


def check_codec(msgtype, little):
    """Every check of one type and byte order against rosbags (AssertionError on a mismatch)."""
    rng = np.random.default_rng(TYPES.index(msgtype) * 2 + little)
    children = CHILDREN if msgtype == ODOMETRY else ['']
    for frame in FRAMES:
        for child in children:
            f = fields(msgtype, rng, frame, child)
            raw = serialize(msgtype, f, little)
            assert wire.decode(raw, msgtype) == f
            assert wire.decode(pad4(raw), msgtype) == f                    # the padded wire form
            if little:
                kw = encode_kwargs(msgtype, f)
                assert wire.encode(msgtype, f['stamp_ns'], frame, child, **kw) == pad4(raw)
                enc = wire.Encoder(msgtype, frame, child)
                assert enc.encode([f['stamp_ns']], **{k: [v] for k, v in kw.items() if k in wire.FIELDS[msgtype]}
                                  ).messages() == [wire.encode(msgtype, f['stamp_ns'], frame, child,
                                                               **{k: v for k, v in kw.items()
                                                                  if k in wire.FIELDS[msgtype]})]


@pytest.mark.parametrize('little', [True, False])
@pytest.mark.parametrize('msgtype', TYPES)
def test_decode_and_encode_equal_rosbags(msgtype, little):
    check_codec(msgtype, little)


@pytest.mark.parametrize('wrong', ['field_offset', 'no_alignment', 'string_alignment'])
def test_a_wrong_layout_fails_the_checks(monkeypatch, wrong):
    """The checks above catch a layout that is off: a shifted field, doubles not 8-aligned, the
    child_frame_id length not 4-aligned."""
    monkeypatch.setattr(wire, '_LAYOUTS', {})
    if wrong == 'field_offset':
        monkeypatch.setitem(wire.FIELDS, IMU, {**wire.FIELDS[IMU], 'linear_acceleration': (208, 3)})
        types = [IMU]
    elif wrong == 'no_alignment':
        monkeypatch.setattr(wire, '_align', lambda p, k: p)
        types = TYPES
    else:
        real = wire._align
        monkeypatch.setattr(wire, '_align', lambda p, k: p if k == 4 else real(p, k))
        types = [ODOMETRY]
    for msgtype in types:
        for little in (True, False):
            with pytest.raises((AssertionError, wire.MalformedMessage)):
                check_codec(msgtype, little)


@pytest.mark.parametrize('little', [True, False])
@pytest.mark.parametrize('msgtype', TYPES)
def test_batch_equals_one_by_one(msgtype, little):
    rng = np.random.default_rng(7)
    fs = [fields(msgtype, rng, 'gnss_link', 'imu_link') for _ in range(9)]
    raws = [pad4(serialize(msgtype, f, little)) for f in fs]
    one = [wire.decode(r, msgtype) for r in raws]
    b = wire.batch(raws, msgtype)
    assert b is not None and len(b) == 9 and b.endian == ('<' if little else '>')
    assert b.frame_id == 'gnss_link' and b.child_frame_id == ('imu_link' if msgtype == ODOMETRY else None)
    assert b.stamp_ns.dtype == np.int64 and b.stamp_ns.tolist() == [d['stamp_ns'] for d in one]
    d = wire.decode_batch(raws, msgtype)
    for k in one[0]:
        want = [x[k] for x in one]
        got = d[k]
        assert (got if isinstance(got, list) else got.tolist()) == [list(w) if isinstance(w, tuple) else w
                                                                   for w in want], k
    for k, (_o, n) in wire.FIELDS[msgtype].items():
        assert np.array_equal(b.get(k), d[k]) and b.get(k).dtype == np.float64
        assert b.get(k).shape == ((9, n) if n > 1 else (9,))
    names = list(wire.FIELDS[msgtype])
    assert np.array_equal(b.get(*names), np.concatenate([d[k].reshape(9, -1) for k in names], axis=1))
    if msgtype == ODOMETRY:              # non-adjacent fields side by side
        assert np.array_equal(b.get('orientation', 'twist_linear'),
                              np.concatenate([d['orientation'], d['twist_linear']], axis=1))
    assert b.messages() == raws
    # mixed layouts (another frame id length): no batch, decode_batch goes message by message
    other = pad4(serialize(msgtype, fields(msgtype, rng, 'x', 'y'), little))
    mixed = raws[:4] + [other] + raws[4:]
    assert wire.batch(mixed, msgtype) is None
    dm = wire.decode_batch(mixed, msgtype)
    assert dm['frame_id'] == ['gnss_link'] * 4 + ['x'] + ['gnss_link'] * 5
    assert np.array_equal(np.delete(dm['stamp_ns'], 4), d['stamp_ns'])
    for k in wire.FIELDS[msgtype]:
        assert np.array_equal(np.delete(dm[k], 4, axis=0), d[k])
    assert wire.batch([], msgtype) is None
    # a subset of the float fields: the same arrays, the others absent, on both paths
    sub = list(wire.FIELDS[msgtype])[-1:]
    for src, full in ((raws, d), (mixed, dm)):
        part = wire.decode_batch(src, msgtype, sub)
        assert set(part) == set(full) - (set(wire.FIELDS[msgtype]) - set(sub))
        assert all(np.array_equal(part[k], full[k]) for k in part if k not in ('frame_id', 'child_frame_id'))


@pytest.mark.parametrize('msgtype', TYPES)
def test_stack_of_blocks_is_the_decode_of_all(msgtype):
    """``stack`` of the blocks' ``decode_batch`` = ``decode_batch`` of all their messages (a block
    of another layout, decoded message by message, included); no blocks: None."""
    rng = np.random.default_rng(11)
    raws = [pad4(serialize(msgtype, fields(msgtype, rng, 'gnss_link', 'imu_link'))) for _ in range(7)]
    raws[5] = pad4(serialize(msgtype, fields(msgtype, rng, 'x', 'y')))
    whole = wire.decode_batch(raws, msgtype)
    got = wire.stack([wire.decode_batch(raws[a:b], msgtype) for a, b in ((0, 3), (3, 5), (5, 7))])
    assert set(got) == set(whole)
    for k, v in whole.items():
        assert (got[k] == v) if isinstance(v, list) else (np.array_equal(got[k], v) and got[k].dtype == v.dtype), k
    assert wire.stack([]) is None


def test_batch_rejects_what_decode_rejects_or_another_stream():
    rng = np.random.default_rng(3)
    raws = [pad4(serialize(IMU, fields(IMU, rng, 'imu_link'))) for _ in range(5)]
    assert wire.batch(raws, IMU) is not None
    bad_ns = bytearray(raws[3])
    bad_ns[8:12] = NS.to_bytes(4, 'little')
    same_len_other_frame = raws[:2] + [raws[2][:16] + b'imu_lank' + raws[2][24:]]
    be = pad4(serialize(IMU, fields(IMU, rng, 'imu_link'), little=False))
    for bad in (raws[:3] + [bytes(bad_ns)], raws[:1] + [raws[1][:16] + b'imu_linkX' + raws[1][25:]],
                same_len_other_frame, raws[:2] + [be], [raws[0][:100]] + raws[1:]):
        assert wire.batch(bad, IMU) is None
    with pytest.raises(wire.MalformedMessage, match='nanosec'):
        wire.decode_batch(raws[:3] + [bytes(bad_ns)], IMU)
    assert wire.decode_batch(same_len_other_frame, IMU)['frame_id'] == ['imu_link'] * 2 + ['imu_lank']


@pytest.mark.parametrize('little', [True, False])
def test_patching_a_batch_and_imu_layout(little):
    """``copy`` + ``put`` change exactly the field's bytes; rosbags reads the new values;
    ``imu_layout`` names the same base as the batch."""
    rng = np.random.default_rng(11)
    fs = [fields(IMU, rng, 'imu') for _ in range(4)]
    raws = [pad4(serialize(IMU, f, little)) for f in fs]
    b = wire.batch(raws, IMU)
    e, stamp, base = wire.imu_layout(raws[1])
    assert (e, stamp, base) == (b.endian, fs[1]['stamp_ns'], b.base)
    new = rng.normal(size=(4, 3))
    out = b.copy()
    out.put('angular_velocity', new)
    assert b.messages() == raws                                  # the original is unchanged
    o, _n = wire.FIELDS[IMU]['angular_velocity']
    for k, m in enumerate(out.messages()):
        assert m[:base + o] == raws[k][:base + o] and m[base + o + 24:] == raws[k][base + o + 24:]
        r = TS.deserialize_cdr(m, IMU).angular_velocity
        assert (r.x, r.y, r.z) == tuple(new[k])


@pytest.mark.parametrize('msgtype', [IMU, ODOMETRY])
def test_reader_equals_decode(msgtype):
    rng = np.random.default_rng(5)
    names = list(wire.FIELDS[msgtype])
    for little in (True, False):
        for frame in FRAMES[:9]:
            f = fields(msgtype, rng, frame, frame[::-1])
            raw = serialize(msgtype, f, little)
            for sel in (names, names[::2], names[1:3], [names[-1]]):
                st, fr, ch, vals = wire.Reader(msgtype, *sel)(raw)
                want = sum(((f[k],) if isinstance(f[k], float) else f[k] for k in sel), ())
                assert (st, fr, ch, vals) == (f['stamp_ns'], frame, f.get('child_frame_id'), want)
    with pytest.raises(ValueError, match='order'):
        wire.Reader(msgtype, names[1], names[0])


def test_encoder_batches_and_constants():
    rng = np.random.default_rng(9)
    n = 6
    st = 1_707_004_800 * NS + 5_000_000 * np.arange(n, dtype=np.int64) + 123
    cov = rng.normal(size=(n, 3, 3))
    enc = wire.Encoder(NAVSATFIX, 'gnss_link', status=0, service=1, position_covariance_type=2)
    ll = rng.normal(size=(n, 3))
    b = enc.encode(st, latitude=ll[:, 0], longitude=ll[:, 1], altitude=ll[:, 2], position_covariance=cov)
    assert b.rows.shape == (n, enc.size) and enc.size % 4 == 0
    for k, m in enumerate(b.messages()):
        f = {'stamp_ns': int(st[k]), 'frame_id': 'gnss_link', 'status': 0, 'service': 1, 'latitude': ll[k, 0],
             'longitude': ll[k, 1], 'altitude': ll[k, 2], 'position_covariance': tuple(cov[k].ravel()),
             'position_covariance_type': 2}
        assert m == pad4(serialize(NAVSATFIX, f)) and wire.decode(m, NAVSATFIX) == f
    # absent fields: the constant, else the ROS default (a quaternion is (0, 0, 0, 1))
    imu = wire.Encoder(IMU, 'imu_link', orientation_covariance=[-1.0] + [0.0] * 8)
    d = wire.decode(imu.encode(st[:1], angular_velocity=[[1.0, 2.0, 3.0]]).messages()[0], IMU)
    assert d['orientation'] == (0.0, 0.0, 0.0, 1.0) and d['orientation_covariance'][0] == -1.0
    assert d['angular_velocity'] == (1.0, 2.0, 3.0) and d['linear_acceleration'] == (0.0, 0.0, 0.0)
    assert wire.decode(wire.encode(ODOMETRY, 0), ODOMETRY)['orientation'] == (0.0, 0.0, 0.0, 1.0)
    for bad in ([2 ** 31 * NS], [-(2 ** 31 + 1) * NS]):
        with pytest.raises(ValueError, match='builtin_interfaces/Time'):
            imu.encode(bad)
    with pytest.raises(ValueError, match='no field'):
        imu.encode(st, angular_rate=np.zeros((n, 3)))
    with pytest.raises(ValueError, match='no codec'):
        wire.decode(pad4(serialize(IMU, fields(IMU, rng))), 'std_msgs/msg/String')


def _odometry_raw():
    return pad4(serialize(ODOMETRY, fields(ODOMETRY, np.random.default_rng(1), 'map', 'base_link')))


@pytest.mark.parametrize('msgtype', TYPES)
def test_malformed_rejected_with_one_line(msgtype):
    f = fields(msgtype, np.random.default_rng(2), 'imu_link', 'base_link')
    raw = serialize(msgtype, f)
    end = len(raw)
    bad = [raw[:k] for k in range(end)]                                      # every truncation
    bad += [b'\x00\x02' + raw[2:], b'\x01\x00' + raw[2:], b'\x00\x07' + raw[2:]]  # encapsulation
    bad.append(raw[:8] + NS.to_bytes(4, 'little') + raw[12:])               # nanosec 1e9
    bad.append(raw[:12] + (0).to_bytes(4, 'little') + raw[16:])             # length 0
    bad.append(raw[:12] + (10_000).to_bytes(4, 'little') + raw[16:])        # beyond the message
    bad.append(raw[:16] + b'imu_linkX' + raw[25:])                           # missing NUL
    for b in bad:
        with pytest.raises(wire.MalformedMessage) as e:
            wire.decode(b, msgtype)
        assert '\n' not in str(e.value)
        with pytest.raises(wire.MalformedMessage):
            wire.decode_batch([b], msgtype)
        assert wire.batch([b], msgtype) is None
    if msgtype == IMU:
        for b in bad:
            with pytest.raises(wire.MalformedMessage):
                wire.imu_layout(b)


def test_malformed_texts():
    good = _odometry_raw()
    cases = {
        good[:12]: 'too short for a nav_msgs/Odometry',
        b'\x01\x00' + good[2:]: r'unsupported CDR encapsulation 0x0100 \(expected plain CDR',
        good[:12] + b'\xff\x00\x00\x00' + good[16:]: 'bad header.frame_id string',
        good[:-8]: 'expected',
        good[:8] + (1_500_000_000).to_bytes(4, 'little') + good[12:]: 'nanosec 1500000000 >= 1e9',
        good[:20] + b'\xff\x00\x00\x00' + good[24:]: 'bad child_frame_id string',      # frame 'map'
        good[:22]: 'too short for child_frame_id',
    }
    for raw, what in cases.items():
        with pytest.raises(wire.MalformedMessage, match=what):
            wire.decode(raw, ODOMETRY)
    imu = serialize(IMU, fields(IMU, np.random.default_rng(4), 'imu_link'))
    with pytest.raises(wire.MalformedMessage, match='expected 324 for a sensor_msgs/Imu with a 8-character'):
        wire.decode(imu[:-1], IMU)
