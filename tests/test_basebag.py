"""relacc-basebag end to end: bags made by the CLI, read back with rosbags (independent of the encoder),
checked against physics and exact truths:

- CDR bytes of the batch encoders equal rosbags' own serialization;
- synthetic drive: stamps exactly on the integer-ns grid, free INS of the bag's IMU reproduces the
  bag's reference odometry (micrometres), body-frame twist vs differentiated ENU pose, GNSS antenna
  = reference + C_nb lever arm + noise of the stated sigma;
- real RTK drive (window, full-file spline): residuals, no attitude jump at standstill, the file's
  own fixes in the bag, and the bag plays through the player node (every message byte-identical);
- raw IMU: KF-GINS increment file round trip with a gap (reported) and no reference topic; the real
  PSINS RLG log in FLU (gravity, earth rate, heading);
- GNSS error models: the white default's fixes bit for bit as before the models (hash), gm/ppk
  fixes with the total-variance covariance, the model in metadata.yaml custom_data, read back by
  bagio and shown by relacc-bag info; model options refused for a file's fixes;
- bad input: one line with file and line, exit 1, no traceback.
"""
import datetime
import hashlib
import json
import math
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gnss_ins_ekf import earth, frames, inverse, strapdown, trajectory
from graft_imu import bagio
from graft_imu import basebag as bb
from graft_imu import bag_cli, gnss_sim

ROOT = pathlib.Path(__file__).resolve().parents[1]
SUB = [str(ROOT / 'scripts' / 'ws-env'), 'python', str(ROOT / 'tests' / 'helpers' / 'raw_subscriber.py')]
WEEK0_NS = (315964800 + 2300 * 604800) * 10 ** 9


def run_cli(argv, capsys):
    rc = bb.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def last_line(text):
    """The error line: the last line of stderr (progress lines may precede it)."""
    return text.rstrip('\n').split('\n')[-1]


def read_bag(path, topics=None, stop=None):
    """{topic: dict(log=int ns array, msgs=[decoded], raw=[bytes], type=str)} via rosbags (log time < stop)."""
    out = {}
    with bagio.BagReader(path) as r:
        ts = r.typestore
        for topic, msgtype, t, raw in r.messages(topics, stop_ns=stop):
            d = out.setdefault(topic, dict(log=[], msgs=[], raw=[], type=msgtype))
            d['log'].append(t)
            d['raw'].append(bytes(raw))
            d['msgs'].append(ts.deserialize_cdr(raw, msgtype))
    for d in out.values():
        d['log'] = np.asarray(d['log'], dtype=np.int64)
    return out


def stamps(d):
    return np.array([m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in d['msgs']], dtype=np.int64)


def vec(msgs, attr):
    return np.array([[getattr(getattr(m, attr), k) for k in 'xyz'] for m in msgs])


def odom_arrays(msgs):
    p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in msgs])
    q = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
                   m.pose.pose.orientation.w] for m in msgs])
    v = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z] for m in msgs])
    w = np.array([[m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z] for m in msgs])
    return p, q, v, w


def datum_of(bag):
    m = bag['/datum']['msgs'][0]
    return math.radians(m.latitude), math.radians(m.longitude), m.altitude


# --- encoders and time axis ------------------------------------------------------------------------------
def test_batch_encoders_equal_rosbags_serialization():
    ts = bagio.jazzy_typestore()
    rng = np.random.default_rng(0)
    n = 7
    st = WEEK0_NS + 123_456_789 + 5_000_000 * np.arange(n, dtype=np.int64)
    v = rng.normal(size=(n, 13))
    cov = np.abs(rng.normal(size=(n, 9)))
    raw_imu = bb.encode_rows(bb.imu_encoder('imu_link'), st, angular_velocity=v[:, 0:3], linear_acceleration=v[:, 3:6])
    raw_fix = bb.encode_rows(bb.navsatfix_encoder('gnss_link'), st, latitude=v[:, 0], longitude=v[:, 1],
                             altitude=v[:, 2], position_covariance=cov)
    raw_odo = bb.encode_rows(bb.odometry_encoder('map', 'imu_link'), st, position=v[:, 0:3], orientation=v[:, 3:7],
                             twist_linear=v[:, 7:10], twist_angular=v[:, 10:13])
    for i in range(n):
        hdr = {'stamp': int(st[i])}
        imu = bagio.make_message(ts, bagio.IMU, {
            'header': dict(hdr, frame_id='imu_link'), 'orientation': {'w': 1.0},
            'orientation_covariance': [-1.0] + [0.0] * 8,
            'angular_velocity': dict(zip('xyz', v[i, :3])), 'linear_acceleration': dict(zip('xyz', v[i, 3:6]))})
        assert raw_imu[i].tobytes() == bagio.pad_cdr(ts.serialize_cdr(imu, bagio.IMU))
        fix = bagio.make_message(ts, bagio.NAVSATFIX, {
            'header': dict(hdr, frame_id='gnss_link'), 'status': {'status': 0, 'service': 1},
            'latitude': v[i, 0], 'longitude': v[i, 1], 'altitude': v[i, 2], 'position_covariance': cov[i],
            'position_covariance_type': 2})
        assert raw_fix[i].tobytes() == bagio.pad_cdr(ts.serialize_cdr(fix, bagio.NAVSATFIX))
        odo = bagio.make_message(ts, bagio.ODOMETRY, {
            'header': dict(hdr, frame_id='map'), 'child_frame_id': 'imu_link',
            'pose': {'pose': {'position': dict(zip('xyz', v[i, 0:3])), 'orientation': dict(zip('xyzw', v[i, 3:7]))}},
            'twist': {'twist': {'linear': dict(zip('xyz', v[i, 7:10])), 'angular': dict(zip('xyz', v[i, 10:13]))}}})
        assert raw_odo[i].tobytes() == bagio.pad_cdr(ts.serialize_cdr(odo, bagio.ODOMETRY))
    for bad in ([-1], [2 ** 31 * 10 ** 9]):
        with pytest.raises(bb.BaseBagError, match='builtin_interfaces/Time'):
            bb.encode_rows(bb.imu_encoder('imu_link'), bad)


def test_time_axis():
    gps0 = datetime.datetime(1980, 1, 6, tzinfo=datetime.timezone.utc)
    want = (gps0 + datetime.timedelta(weeks=2300)).timestamp()
    assert bb.week_start_ns(2300) == int(want) * 10 ** 9 == WEEK0_NS
    assert bb.period_ns(200.0) == 5_000_000 and bb.period_ns(1.0) == 10 ** 9 and bb.period_ns(400) == 2_500_000
    for bad in (3.0, 0.0, -1.0, float('nan')):
        with pytest.raises(bb.BaseBagError):
            bb.period_ns(bad)


# --- synthetic drive ---------------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def synth_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp('synth') / 'bag'
    rc = bb.main(['synthetic', '--duration', '120', '--seed', '3', '-o', str(out), '-q'])
    assert rc == 0
    return out, read_bag(out)


def test_synthetic_bag_layout_and_stamps(synth_bag):
    _, bag = synth_bag
    assert sorted(bag) == ['/datum', '/gnss/fix', '/imu/reference', '/reference/odometry', '/tf_static']
    # the lever arm as tf: IMU frame -> antenna frame, translation in the FLU IMU frame (REP-103)
    (tfm,) = bag['/tf_static']['msgs']
    (tr,) = tfm.transforms
    assert (tr.header.frame_id, tr.child_frame_id) == ('imu_link', 'gnss_link')
    v, q = tr.transform.translation, tr.transform.rotation
    assert (v.x, v.y, v.z) == (0.136, 0.301, 0.184) and (q.x, q.y, q.z, q.w) == (0, 0, 0, 1)
    assert bag['/tf_static']['log'][0] == bag['/datum']['log'][0]
    imu, odo, fix = bag['/imu/reference'], bag['/reference/odometry'], bag['/gnss/fix']
    k = np.arange(1, 24001, dtype=np.int64)
    assert np.array_equal(stamps(imu), WEEK0_NS + 5_000_000 * k)           # exact integer grid
    assert np.array_equal(stamps(odo), stamps(imu))
    assert np.array_equal(stamps(fix), WEEK0_NS + 10 ** 9 * np.arange(1, 121, dtype=np.int64))
    for d in (imu, odo, fix, bag['/datum']):
        assert np.array_equal(d['log'], stamps(d))                          # log time = header stamp
    m = imu['msgs'][0]
    assert m.header.frame_id == 'imu_link' and m.orientation_covariance[0] == -1.0
    assert not np.any(m.angular_velocity_covariance) and not np.any(m.linear_acceleration_covariance)
    o = odo['msgs'][0]
    assert o.header.frame_id == 'map' and o.child_frame_id == 'imu_link'
    f = fix['msgs'][0]
    assert f.header.frame_id == 'gnss_link' and f.position_covariance_type == 2 and f.status.status >= 0
    np.testing.assert_allclose(np.asarray(f.position_covariance)[[0, 4, 8]], [1e-4, 1e-4, 4e-4], rtol=1e-12)
    assert bag['/datum']['msgs'][0].header.frame_id == 'map'


def test_synthetic_bag_physics(synth_bag):
    _, bag = synth_bag
    imu, odo = bag['/imu/reference'], bag['/reference/odometry']
    st = stamps(imu)
    t = (st - st[0]) / 1e9
    dt = np.diff(np.r_[st[0] - 5_000_000, st]) / 1e9
    gyro, acc = vec(imu['msgs'], 'angular_velocity'), vec(imu['msgs'], 'linear_acceleration')
    datum = datum_of(bag)
    p, q, vb, wb = odom_arrays(odo['msgs'])
    lat, lon, h = frames.map_to_geodetic(p, datum)
    # the drive starts at rest (on a slightly tilted road): |f| = normal gravity, mostly on FLU +z;
    # the datum is the first epoch
    assert np.linalg.norm(acc[0]) == pytest.approx(float(earth.gravity(lat[0], h[0])), rel=1e-9)
    assert acc[0, 2] > 0.999 * np.linalg.norm(acc[0])
    assert np.abs(p[0]).max() < 1e-6 and np.abs(vb[0]).max() < 1e-12
    # free INS of the bag's IMU (FLU rates x dt -> FRD increments) reproduces the bag's reference
    dth, dv = frames.ros_imu_to_increments(gyro, acc, dt)
    q_nb = frames.map_ros_to_q_nb(q, lat, lon, datum)   # orientation is w.r.t. the map axes
    v_ned = frames.body_flu_velocity_to_ned(vb, q_nb)
    hist = strapdown.run_free_ins(t, dth, dv, (lat[0], lon[0], h[0], v_ned[0], q_nb[0]))
    err = earth.geodetic_to_ned(hist.lat, hist.lon, hist.h, lat, lon, h)
    assert np.abs(err).max() < 1e-4, np.abs(err).max(0)                   # measured 7e-6 m over 120 s
    assert np.abs(hist.v_ned - v_ned).max() < 1e-6
    # twist = body FLU velocity: rotating it by the pose orientation (scipy, x-y-z-w) gives the ENU
    # velocity of the differentiated pose; a land vehicle has no sideslip (|v_y| tiny vs speed)
    # (orientation w.r.t. the map axes, so the rotated twist is the rate of the map position itself)
    v_enu = Rotation.from_quat(q).apply(vb)
    fd = np.diff(p, axis=0) / np.diff(t)[:, None]
    assert np.abs(fd - 0.5 * (v_enu[1:] + v_enu[:-1])).max() < 1e-4
    speed = np.linalg.norm(vb, axis=1)
    assert speed.max() > 5.0 and np.abs(vb[:, 1]).max() < 0.005 * speed.max()
    # angular twist = body rate w.r.t. the local level frame: integrates to the orientation change
    r = Rotation.from_quat(q)
    rel = (r[:-1].inv() * r[1:]).as_rotvec() / np.diff(t)[:, None]
    mid = 0.5 * (wb[1:] + wb[:-1])
    assert np.abs(rel - mid).max() < 1e-4


def test_synthetic_gnss_is_antenna_plus_noise(synth_bag):
    _, bag = synth_bag
    fix, odo = bag['/gnss/fix'], bag['/reference/odometry']
    st_o = stamps(odo)
    idx = np.searchsorted(st_o, stamps(fix))
    p, q, _, _ = odom_arrays([odo['msgs'][i] for i in idx])
    datum = datum_of(bag)
    lat, lon, h = frames.map_to_geodetic(p, datum)
    lever_enu = Rotation.from_quat(q).apply(frames.frd_to_flu(np.array([0.136, -0.301, -0.184])))
    ant_enu = p + lever_enu
    fl = np.radians([[m.latitude, m.longitude] for m in fix['msgs']])
    fh = np.array([m.altitude for m in fix['msgs']])
    meas_enu = frames.geodetic_to_map(fl[:, 0], fl[:, 1], fh, datum)
    e = meas_enu - ant_enu
    # 120 fixes: sample sigma within +-30 % (> 4 sigma of the estimate), mean within 4 sigma/sqrt(n)
    sd = e.std(0)
    assert 0.007 < sd[0] < 0.013 and 0.007 < sd[1] < 0.013 and 0.014 < sd[2] < 0.026, sd
    assert np.all(np.abs(e.mean(0)) < 4 * np.array([0.01, 0.01, 0.02]) / math.sqrt(len(e)))
    # lever arm matters: without it the residual would be about |lever| = 0.38 m
    assert np.abs(meas_enu - p).max() > 0.15


def test_synthetic_is_deterministic(tmp_path, synth_bag):
    path, bag = synth_bag
    out = tmp_path / 'again'
    assert bb.main(['synthetic', '--duration', '120', '--seed', '3', '-o', str(out), '-q']) == 0
    again = read_bag(out)
    for topic in bag:
        assert again[topic]['raw'] == bag[topic]['raw'], topic
    d4 = bb.synthetic(seed=4, duration=20)
    d3 = bb.synthetic(seed=3, duration=20)
    assert not np.array_equal(d3.dtheta, d4.dtheta)


#: sha256 of the raw /gnss/fix messages of `synthetic --duration 120 --seed 3`, measured with the code
#: before the GNSS error models existed (commit 209a427) on a CPU without AVX-512.  numpy's float64
#: sin/cos/exp take other code paths on an AVX-512 CPU (the last bit differs), so there the test
#: makes the bag again with those paths off (NPY_DISABLE_CPU_FEATURES=X86_V4) to compare it
WHITE_FIX_SHA256 = 'b67977d2c673583e613d38862da0726847c8a0a8bd149b4d12017f765000262f'


def _fixes_without_avx512(tmp_path):
    """The raw /gnss/fix messages of the fixture's bag made in a process whose numpy does not use
    its AVX-512 paths."""
    out = tmp_path / 'no-avx512'
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES='X86_V4')
    code = ('import sys; import numpy; from graft_imu import basebag; '
            'assert not numpy._core._multiarray_umath.__cpu_features__["AVX512_SKX"]; '
            'sys.exit(basebag.main(sys.argv[1:]))')
    r = subprocess.run([sys.executable, '-c', code, 'synthetic', '--duration', '120', '--seed', '3', '-o', str(out),
                        '-q'], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return read_bag(out, ['/gnss/fix'])['/gnss/fix']['raw']


def test_white_default_fixes_unchanged_bit_for_bit(synth_bag, tmp_path):
    path, bag = synth_bag
    features = np._core._multiarray_umath.__cpu_features__
    if not (features.get('AVX2') and features.get('FMA3')):
        pytest.skip('the reference hash was measured with numpy on an AVX2 + FMA CPU; this one lacks AVX2 or FMA')
    raw = _fixes_without_avx512(tmp_path) if features.get('AVX512_SKX') else bag['/gnss/fix']['raw']
    assert hashlib.sha256(b''.join(raw)).hexdigest() == WHITE_FIX_SHA256
    assert bagio.gnss_model(path) == gnss_sim.make_model().to_dict()
    out = tmp_path / 'white'
    assert bb.main(['synthetic', '--duration', '120', '--seed', '3', '--gnss-model', 'white', '--sigma-h', '0.01',
                    '-o', str(out), '-q']) == 0
    assert read_bag(out, ['/gnss/fix'])['/gnss/fix']['raw'] == bag['/gnss/fix']['raw']


def test_gm_models_stored_and_shown(tmp_path, capsys, synth_bag):
    _, white = synth_bag
    out = tmp_path / 'ppk'
    rc, stdout, err = run_cli(['synthetic', '--duration', '120', '--seed', '3', '--gnss-model', 'ppk', '-o', out,
                               '-q'], capsys)
    assert rc == 0, err
    assert 'GNSS model gm (ppk): white 0.002/0.004 m + GM 0.005/0.01 m tau 120 s' in stdout.strip().split('\n')[-1]
    # metadata: custom_data relacc.gnss_model (JSON) beside the rosbag2 v9 fields; read back by bagio
    meta = (out / 'metadata.yaml').read_text()
    assert 'custom_data:' in meta and 'relacc.gnss_model' in meta
    assert bagio.gnss_model(out) == gnss_sim.PPK.to_dict()
    assert gnss_sim.GnssErrorModel.from_dict(bagio.gnss_model(out)) == gnss_sim.PPK
    with bagio.BagReader(out) as r:                 # rosbags opens it (the normal reader path)
        assert r.storage == 'mcap' and r.truncation is None
        assert json.loads(r.custom_data[bagio.GNSS_MODEL_KEY])['name'] == 'ppk'
    bag = read_bag(out)
    fix = bag['/gnss/fix']
    c = np.array([m.position_covariance for m in fix['msgs']])
    h, v = gnss_sim.PPK.total_sigma()
    np.testing.assert_allclose(c[:, [0, 4, 8]], np.tile([h * h, h * h, v * v], (len(c), 1)), rtol=1e-12)
    assert np.all(c[:, [1, 2, 3, 5, 6, 7]] == 0) and fix['msgs'][0].position_covariance_type == 2
    # same drive and reference, other fixes; the error has a time-correlated part (lag-1 correlation
    # of the north error differences between the two bags: white would give ~0)
    assert bag['/reference/odometry']['raw'] == white['/reference/odometry']['raw']
    assert bag['/gnss/fix']['raw'] != white['/gnss/fix']['raw']
    fl = np.radians([[m.latitude, m.longitude] for m in fix['msgs']])
    d = frames.geodetic_to_map(fl[:, 0], fl[:, 1], np.array([m.altitude for m in fix['msgs']]), datum_of(bag))
    e = d[:, 1] - d[:, 1].mean()
    assert np.corrcoef(e[1:], e[:-1])[0, 1] > 0.8
    # relacc-bag info shows the model (text and --json); a bag without a model shows none
    assert bag_cli.info(str(out)) == 0
    text = capsys.readouterr().out
    assert 'gnss model: gm (ppk): white 0.002/0.004 m' in text and 'total 0.01136/0.02272 m' in text
    assert bag_cli.info(str(out), as_json=True) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['gnss_model'] == gnss_sim.PPK.to_dict() and bagio.GNSS_MODEL_KEY in doc['custom_data']
    plain = tmp_path / 'plain'
    with bagio.BagWriter(plain) as w:
        w.add_topic('/gnss/fix', 'sensor_msgs/msg/NavSatFix')
    assert bagio.gnss_model(plain) is None and 'custom_data: null' in (plain / 'metadata.yaml').read_text()
    assert bag_cli.info(str(plain)) == 0 and 'gnss model' not in capsys.readouterr().out
    # sqlite3 storage keeps custom_data too (rosbags' writer)
    db = tmp_path / 'db'
    with bagio.BagWriter(db, storage='sqlite3', custom_data={bagio.GNSS_MODEL_KEY: gnss_sim.PPK.to_json()}) as w:
        w.add_topic('/gnss/fix', 'sensor_msgs/msg/NavSatFix')
    assert bagio.gnss_model(db) == gnss_sim.PPK.to_dict()


@pytest.mark.parametrize('argv, want', [
    (['--gnss-model', 'ppk', '--gnss-gm', '0.01,0.02,300'], 'cannot be combined with the preset'),
    (['--gnss-model', 'white', '--gnss-gm', '0.01,0.02,300'], '--gnss-gm needs --gnss-model gm'),
    (['--gnss-model', 'gm'], 'needs at least one Gauss-Markov term'),
    (['--gnss-gm', '0.01,0.02'], 'expected 3 or 4 comma-separated numbers'),
    (['--gnss-gm', '0.01,0.02,0'], 'correlation times must be > 0'),
])
def test_gnss_model_bad_options(tmp_path, capsys, argv, want):
    out = tmp_path / 'o'
    rc, _, err = run_cli(['synthetic', '--duration', '5', *argv, '-o', out], capsys)
    assert rc == 1 and last_line(err).startswith('relacc-basebag: error: --gnss-model/--gnss-gm: ')
    assert want in last_line(err) and 'Traceback' not in err and not out.exists()


# --- real RTK drive ------------------------------------------------------------------------------------------
RTK_WINDOW = ('--start', '100', '--end', '400')     # 300 s with three stops and ~3 full turns of heading


@pytest.fixture(scope='module')
def rtk_bag(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp('rtk') / 'bag'
    rtk = shared_data / 'kf-gins-rtk' / 'GNSS-RTK.txt'
    rc = bb.main(['trajectory', str(rtk), '--format', 'rtk', '--gnss', 'file', *RTK_WINDOW, '-o', str(out), '-q'])
    assert rc == 0
    return out, read_bag(out), rtk


def test_rtk_spline_residuals(shared_data):
    from graft_imu import gnss_sim, importers
    fixes = importers.read_rtk(shared_data / 'kf-gins-rtk' / 'GNSS-RTK.txt')
    _traj, rms_h, rms_v = bb.spline_reference(fixes, gnss_sim.DEFAULT_LEVER_ARM)
    assert rms_h < 0.02, rms_h                 # full file, measured 1.43 cm
    assert rms_v < 0.04, rms_v                 # measured 2.22 cm (sigma_D median 2 cm)


def test_rtk_bag_reference_and_fixes(rtk_bag):
    _, bag, rtk = rtk_bag
    from graft_imu import importers
    odo, fix = bag['/reference/odometry'], bag['/gnss/fix']
    st = stamps(odo)
    assert st[0] == WEEK0_NS + (456250 + 100) * 10 ** 9 + 5_000_000 and len(st) == 60000
    assert np.all(np.diff(st) == 5_000_000)
    # the GNSS topic is the file's own fixes in the window, sigmas as covariance (ENU order)
    f = importers.read_rtk(rtk)
    k = (f.t >= 456350) & (f.t <= 456650)
    assert np.array_equal(stamps(fix), WEEK0_NS + (f.t[k] * 1e9).round().astype(np.int64))
    lat = np.array([m.latitude for m in fix['msgs']])
    np.testing.assert_allclose(lat, np.degrees(f.lat[k]), rtol=0, atol=1e-12)
    cov = np.array([np.asarray(m.position_covariance)[[0, 4, 8]] for m in fix['msgs']])
    np.testing.assert_allclose(cov, f.sigma_ned[k][:, [1, 0, 2]] ** 2, rtol=1e-12)
    # no attitude jumps at standstill: heading from the pose orientation (scipy, ENU/FLU)
    p, q, vb, wb = odom_arrays(odo['msgs'])
    speed = np.linalg.norm(vb, axis=1)
    yaw = np.unwrap(Rotation.from_quat(q).as_euler('ZYX')[:, 0])
    stopped = speed < 0.05
    d = np.diff(np.r_[0, stopped.astype(int), 0])
    runs = [(a, b) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)) if b - a > 400]
    assert len(runs) >= 3, runs                                    # three stops of > 2 s in the window
    for a, b in runs:
        assert abs(math.degrees(yaw[b - 1] - yaw[a])) < 0.1        # measured <= 0.01 deg over any stop
    assert np.degrees(np.abs(wb[stopped])).max() < 0.5             # measured 0.09 deg/s
    assert np.degrees(np.abs(np.diff(yaw))).max() < 0.5            # no step between 200 Hz samples
    assert np.ptp(yaw) > math.radians(150)                          # it does turn while moving (188 deg)


def _sha(raw):
    return hashlib.sha256(raw).digest()


def test_rtk_bag_plays_through_player(shared_data, ros2run, ros_env, tmp_path):
    # a 60 s window (24k messages) keeps the DDS part short on a loaded 2-core machine
    path = tmp_path / 'bag'
    rc = bb.main(['trajectory', str(shared_data / 'kf-gins-rtk' / 'GNSS-RTK.txt'), '--start', '150', '--end', '210',
                  '-o', str(path), '-q'])
    assert rc == 0
    bag = read_bag(path)
    topics = ['/imu/reference:sensor_msgs/msg/Imu', '/gnss/fix:sensor_msgs/msg/NavSatFix',
              '/reference/odometry:nav_msgs/msg/Odometry']
    out = tmp_path / 'sub'
    sub = subprocess.Popen(SUB + ['--out', str(out), '--timeout', '100'] + topics, env=ros_env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # no head start needed: the player waits until each of its topics has a subscriber
    player = subprocess.Popen(list(ros2run) + ['graft_imu', 'player_node', '--ros-args', '-p', f'bag:={path}',
                                               '-p', 'wait_timeout:=60.0'],
                              env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _, perr = player.communicate(timeout=120)
        _, serr = sub.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        player.kill()
        sub.kill()
        pytest.fail('player or subscriber timed out')
    assert player.returncode == 0, perr[-3000:] + '\nsubscriber:\n' + sub.communicate()[1][-3000:]
    assert sub.returncode == 0, serr[-3000:]
    assert 'Traceback' not in perr
    summary = json.loads((out / 'summary.json').read_text())
    for name, s in summary['topics'].items():
        want = [_sha(r) for r in bag[name]['raw']]
        raw = (out / f'{s["index"]}.sha').read_bytes()
        got = [raw[i:i + 32] for i in range(0, len(raw), 32)]
        assert s['count'] == s['announced'] == len(want), name
        assert got == want, name
    dm = bag['/datum']['msgs'][0]
    assert summary['datum']['lat'] == pytest.approx(dm.latitude, abs=1e-12)


def test_rtk_simulated_gnss_option(shared_data, tmp_path, capsys):
    out = tmp_path / 'sim'
    rtk = shared_data / 'kf-gins-rtk' / 'GNSS-RTK.txt'
    rc, _, err = run_cli(['trajectory', rtk, '--gnss', 'simulated', '--sigma-h', '0.05', '--start', '10',
                          '--end', '40', '--gnss-rate', '2', '-o', out], capsys)
    assert rc == 0, err
    bag = read_bag(out)
    fs = stamps(bag['/gnss/fix'])
    assert np.array_equal(fs, WEEK0_NS + (456260 * 10 ** 9) + 500_000_000 * np.arange(1, 61))
    c = np.asarray(bag['/gnss/fix']['msgs'][0].position_covariance)
    np.testing.assert_allclose(c[[0, 4, 8]], [0.0025, 0.0025, 0.0004], rtol=1e-12)
    assert 'GNSS simulated' in err


# --- truth.nav --------------------------------------------------------------------------------------------------
def test_truthnav_bag_follows_the_table(tmp_path, capsys):
    drive = trajectory.SyntheticDrive(5, 40.0)
    tt = np.arange(0.0, 40.0 + 1e-9, 0.1)
    s = drive.state(tt)
    sow0 = 345600.0
    rows = [f'2301 {sow0 + a:.3f} {math.degrees(la):.12f} {math.degrees(lo):.12f} {hh:.6f} '
            f'{v[0]:.9f} {v[1]:.9f} {v[2]:.9f} {r[0]:.9f} {r[1]:.9f} {r[2]:.9f}'
            for a, la, lo, hh, v, r in zip(tt, s.lat, s.lon, s.h, s.v_ned, np.degrees(s.rpy))]
    f = tmp_path / 'truth.nav'
    f.write_text('\n'.join(rows) + '\n')
    out = tmp_path / 'tn'
    rc, _, err = run_cli(['trajectory', f, '--format', 'truthnav', '-o', out, '-q'], capsys)
    assert rc == 0, err
    bag = read_bag(out)
    st = stamps(bag['/reference/odometry'])
    assert st[0] == bb.week_start_ns(2301) + int(sow0 * 1e9) + 5_000_000   # the file's own week
    # at the table times the reference passes through the tabulated positions (exact interpolation)
    p, q, vb, _ = odom_arrays(bag['/reference/odometry']['msgs'])
    lat, lon, h = frames.map_to_geodetic(p, datum_of(bag))
    k = np.arange(19, len(st), 20)                                  # every 0.1 s
    e = earth.geodetic_to_ned(lat[k], lon[k], h[k], s.lat[1:], s.lon[1:], s.h[1:])
    assert np.abs(e).max() < 1e-4
    assert len(bag['/gnss/fix']['msgs']) == 40                      # simulated by default for truthnav
    # --gnss file without a GNSS file: clear error
    rc, _, err = run_cli(['trajectory', f, '--format', 'truthnav', '--gnss', 'file', '-o', tmp_path / 'x'], capsys)
    assert rc == 1 and 'has no GNSS fixes' in err and str(f) in err
    assert bagio.gnss_model(out) == gnss_sim.make_model().to_dict()          # white, stored
    # a gm model on simulated fixes of a trajectory file: stored, covariance = total variance
    out = tmp_path / 'tn-gm'
    rc, _, err = run_cli(['trajectory', f, '--format', 'truthnav', '--gnss-gm', '0.01,0.02,300', '--sigma-h',
                          '0.002', '--sigma-v', '0.002', '-o', out, '-q'], capsys)
    assert rc == 0, err
    model = gnss_sim.GnssErrorModel('gm', 0.002, 0.002, terms=((0.01, 0.02, 300.0, 300.0),))
    assert bagio.gnss_model(out) == model.to_dict()
    c = np.asarray(read_bag(out, ['/gnss/fix'])['/gnss/fix']['msgs'][0].position_covariance)
    np.testing.assert_allclose(c[[0, 4, 8]], [1.04e-4, 1.04e-4, 4.04e-4], rtol=1e-12)
    # a model on a file's fixes: refused
    rc, _, err = run_cli(['trajectory', f, '--format', 'truthnav', '--gnss-file', f, '--gnss-model', 'ppk',
                          '-o', tmp_path / 'y'], capsys)
    assert rc == 1 and "not to a file's fixes" in last_line(err)


# --- KF-GINS GNSS-POSVEL (13 columns), layout hints, near-duplicate truth rows ------------------------------
def _as_posvel(src, dst):
    """``src`` (7-column rtk) written as the 13-column GNSS-POSVEL layout (velocity and its std added)."""
    rows = [ln.split() for ln in pathlib.Path(src).read_text().splitlines() if ln.strip()]
    dst.write_text(''.join(' '.join(r + ['0.0100', '-0.0200', '0.0030', '0.020', '0.030', '0.050']) + '\n'
                           for r in rows))
    return dst


def test_posvel_file_gives_the_rtk_bag(shared_data, tmp_path, capsys):
    """The real Wuhan fixes in the 13-column layout: as trajectory (--format posvel) and as GNSS
    (--gnss-file, by its column count) the bag is byte-identical to the 7-column file's."""
    rtk = shared_data / 'kf-gins-rtk' / 'GNSS-RTK.txt'
    pv = _as_posvel(rtk, tmp_path / 'GNSS-POSVEL.txt')
    win = ['--start', '100', '--end', '130', '-q']
    rc, _, err = run_cli(['trajectory', rtk, '--format', 'rtk', *win, '-o', tmp_path / 'a'], capsys)
    assert rc == 0, err
    rc, _, err = run_cli(['trajectory', pv, '--format', 'posvel', *win, '-o', tmp_path / 'b'], capsys)
    assert rc == 0, err
    rc, _, err = run_cli(['trajectory', rtk, '--format', 'rtk', '--gnss-file', pv, *win, '-o', tmp_path / 'c'], capsys)
    assert rc == 0, err
    a, b, c = (read_bag(tmp_path / x) for x in 'abc')
    for topic in ('/imu/reference', '/gnss/fix', '/reference/odometry', '/datum'):
        assert a[topic]['raw'] == b[topic]['raw'] == c[topic]['raw'], topic
    assert len(a['/gnss/fix']['raw']) == 31
    rep = bagio.import_report(tmp_path / 'b')
    assert rep == {'reference': {'path': str(pv), 'format': 'posvel', 'rows_in_file': 3413},
                   'gnss': {'path': str(pv), 'format': 'posvel', 'rows_in_file': 3413}}
    assert bagio.import_report(tmp_path / 'c')['gnss']['format'] == 'posvel'
    # the same file given as rtk: the error names --format posvel
    rc, _, err = run_cli(['trajectory', pv, *win, '-o', tmp_path / 'd'], capsys)
    assert rc == 1 and last_line(err) == (
        f'relacc-basebag: error: {pv}:1: expected 7 columns (sow lat lon h sdN sdE sdD), found 13 in every row; '
        '13 columns is the posvel layout (KF-GINS GNSS-POSVEL positions and velocities): use relacc-basebag '
        'trajectory FILE --format posvel, or --gnss FILE')
    assert not (tmp_path / 'd').exists()


def test_kfgins_imu_with_posvel_gnss(tmp_path, capsys):
    imu, g, _, _, _ = _kfgins_files(tmp_path)
    pv = _as_posvel(g, tmp_path / 'posvel.txt')
    rc, _, err = run_cli(['imu', imu, '--format', 'kfgins', '--gnss', g, '-o', tmp_path / 'a', '-q'], capsys)
    assert rc == 0, err
    rc, _, err = run_cli(['imu', imu, '--format', 'kfgins', '--gnss', pv, '-o', tmp_path / 'b', '-q'], capsys)
    assert rc == 0, err
    a, b = read_bag(tmp_path / 'a'), read_bag(tmp_path / 'b')
    assert len(b['/gnss/fix']['raw']) == 30 and a['/gnss/fix']['raw'] == b['/gnss/fix']['raw']
    assert bagio.import_report(tmp_path / 'b') == {'gnss': {'path': str(pv), 'format': 'posvel', 'rows_in_file': 30}}
    # an 11-column file as GNSS: the error names the truthnav layout
    tn = tmp_path / 'truth.nav'
    tn.write_text('2300 456300.0 30.44 114.47 20.9 0 0 0 0.85 -2.03 185.70\n' * 1)
    rc, _, err = run_cli(['imu', imu, '--format', 'kfgins', '--gnss', tn, '-o', tmp_path / 'c'], capsys)
    assert rc == 1 and last_line(err).startswith(f'relacc-basebag: error: {tn}:1: expected GNSS fixes, 7 columns')
    assert last_line(err).endswith('11 columns is the truthnav layout (KF-GINS truth.nav PVA): use relacc-basebag '
                                   'trajectory FILE --format truthnav')


def _static_truthnav(path, seconds=20, extra=True):
    """A 10 Hz truth.nav of a vehicle at rest with, when ``extra``, one more row 0.5-12 ms after each
    whole second whose values differ at the last digit (as in a public truth.nav)."""
    rows = []
    for k in range(10 * seconds + 1):
        t = 116454.0 + 0.1 * k
        rows.append(f'2300 {t:.6f} 30.5284623915 114.3557363038 21.0190 0.0000 0.0000 0.0000 -0.22993 0.23987 '
                    '179.50004')
        if extra and k % 10 == 9:
            rows.append(f'2300 {t + 0.0005 + 0.0006 * (k // 10):.6f} 30.5284623924 114.3557363038 21.0191 0.0001 '
                        '0.0000 -0.0001 -0.22993 0.23987 179.50004')
    path.write_text('\n'.join(rows) + '\n')
    return path


def test_truthnav_near_duplicates_merged_reported_and_stored(tmp_path, capsys):
    f = _static_truthnav(tmp_path / 'truth.nav')
    out = tmp_path / 'tn'
    rc, _, err = run_cli(['trajectory', f, '--format', 'truthnav', '-o', out], capsys)
    assert rc == 0, err
    assert (f'{f}: 20 near-duplicate row(s) merged (closer than 0.5 x the median spacing of 100 ms to the row '
            'before: 0.5-11.9 ms; first at line 11); the earlier row of each kept, the later dropped') in err, err
    rep = bagio.import_report(out)['reference']
    assert rep['format'] == 'truthnav' and rep['rows_in_file'] == 221 and rep['rows_used'] == 201
    nd = rep['near_duplicates']
    assert nd['count'] == 20 and nd['policy'] == 'merge' and nd['lines_dropped'][:3] == [11, 22, 33]
    assert nd['min_spacing_s'] == pytest.approx(0.0005, abs=1e-9)
    assert nd['max_spacing_s'] == pytest.approx(0.0119, abs=1e-9)
    assert bag_cli.info(str(out)) == 0
    text = capsys.readouterr().out
    assert (f'made from: reference: truthnav {f} (201 of its 221 rows used); 20 near-duplicate rows merged '
            '(0.5-11.9 ms after the row before, median spacing 100 ms)') in text, text
    assert bag_cli.info(str(out), as_json=True) == 0
    assert json.loads(capsys.readouterr().out)['imports']['reference']['near_duplicates']['count'] == 20
    # the IMU of the bag: a vehicle at rest (gravity, no rotation but the earth's), as for the table without them
    bag = read_bag(out, ['/imu/reference'])
    acc = vec(bag['/imu/reference']['msgs'], 'linear_acceleration')
    g = float(earth.gravity(math.radians(30.5284623915), 21.019))
    assert np.abs(np.linalg.norm(acc, axis=1) - g).max() < 1e-6
    clean = tmp_path / 'clean'
    rc, _, err = run_cli(['trajectory', _static_truthnav(tmp_path / 'c.nav', extra=False), '--format', 'truthnav',
                          '-o', clean, '-q'], capsys)
    assert rc == 0, err
    assert read_bag(clean, ['/imu/reference'])['/imu/reference']['raw'] == bag['/imu/reference']['raw']
    assert 'near_duplicates' in bagio.import_report(clean)['reference']
    assert bagio.import_report(clean)['reference']['near_duplicates']['count'] == 0


def test_truth_file_without_format_names_truthnav(tmp_path, capsys):
    f = _static_truthnav(tmp_path / 'truth.nav', seconds=2)
    rc, _, err = run_cli(['trajectory', f, '-o', tmp_path / 'o'], capsys)
    assert rc == 1 and err.count('relacc-basebag: error:') == 1 and 'Traceback' not in err
    assert last_line(err) == (f'relacc-basebag: error: {f}:1: expected 7 columns (sow lat lon h sdN sdE sdD), found '
                              '11 in every row; 11 columns is the truthnav layout (KF-GINS truth.nav PVA): use '
                              'relacc-basebag trajectory FILE --format truthnav')
    assert not (tmp_path / 'o').exists()


# --- raw IMU: KF-GINS increments ---------------------------------------------------------------------------------
def _kfgins_files(tmp_path, drop=()):
    drive = trajectory.SyntheticDrive(2, 30.0)
    grid = np.arange(0, 6001) * 0.005
    dth, dv = inverse.increments(drive, grid)
    sow = 456300.0 + grid[1:]
    keep = np.ones(len(sow), bool)
    keep[list(drop)] = False
    rows = [f'{t:.3f} ' + ' '.join(repr(float(x)) for x in np.r_[a, b])
            for t, a, b, kk in zip(sow, dth, dv, keep) if kk]
    imu = tmp_path / 'imu.txt'
    imu.write_text('\n'.join(rows) + '\n')
    s = drive.state(np.arange(1.0, 30.5, 1.0))
    g = tmp_path / 'gnss.txt'
    g.write_text('\n'.join(f'{456300 + k + 1:.3f} {math.degrees(a):.10f} {math.degrees(b):.10f} {c:.4f} 0.010 0.010 0.020'
                           for k, (a, b, c) in enumerate(zip(s.lat, s.lon, s.h))) + '\n')
    return imu, g, sow[keep], dth[keep], dv[keep]


def test_kfgins_imu_round_trip_with_gap(tmp_path, capsys):
    imu, g, sow, dth, dv = _kfgins_files(tmp_path, drop=range(1000, 1010))
    out = tmp_path / 'k'
    rc, _, err = run_cli(['imu', imu, '--format', 'kfgins', '--gnss', g, '-o', out], capsys)
    assert rc == 0, err
    assert '1 IMU gap(s)' in err and 'largest 0.055 s ending at line 1001' in err
    bag = read_bag(out)
    assert '/reference/odometry' not in bag                          # no reference for a raw IMU file
    st = stamps(bag['/imu/reference'])
    assert np.array_equal(st, WEEK0_NS + (sow * 1e9).round().astype(np.int64))
    dt = np.diff(np.r_[st[0] - 5_000_000, st]) / 1e9
    assert dt[1000] == pytest.approx(0.055, abs=1e-12)                # the gap sample's actual interval
    d2, v2 = frames.ros_imu_to_increments(vec(bag['/imu/reference']['msgs'], 'angular_velocity'),
                                          vec(bag['/imu/reference']['msgs'], 'linear_acceleration'), dt)
    np.testing.assert_allclose(d2, dth, rtol=1e-14, atol=1e-20)      # rate x dt = the file's increments
    np.testing.assert_allclose(v2, dv, rtol=1e-14, atol=1e-20)
    assert len(bag['/gnss/fix']['msgs']) == 30
    dm = bag['/datum']['msgs'][0]                                     # datum = first GNSS fix
    assert dm.latitude == pytest.approx(bag['/gnss/fix']['msgs'][0].latitude, abs=1e-13)
    # a gap above --max-gap is refused, naming file and line
    rc, _, err = run_cli(['imu', imu, '--format', 'kfgins', '--gnss', g, '--max-gap', '0.05', '-o', tmp_path / 'k2'],
                         capsys)
    assert rc == 1 and last_line(err).startswith(f'relacc-basebag: error: {imu}:1001: IMU gap of 0.055 s')


# --- raw IMU: the real PSINS RLG log -------------------------------------------------------------------------------
def test_psins_bag_in_flu(shared_data, tmp_path, capsys):
    f = shared_data / 'psins-lasergyro' / 'lasergyro.imu'
    out = tmp_path / 'p'
    rc, _, err = run_cli(['imu', f, '--format', 'psins', '-o', out], capsys)
    assert rc == 0, err
    n = 184718
    st, w, a = np.empty(n, np.int64), np.empty((n, 3)), np.empty((n, 3))
    with bagio.BagReader(out) as r:
        ts = r.typestore
        for k, (_t, mt, _lt, raw) in enumerate(r.messages(['/imu/reference'])):
            m = ts.deserialize_cdr(raw, mt)
            st[k] = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
            w[k] = m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z
            a[k] = m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z
        first = r.start_ns
    assert k == n - 1 and np.array_equal(st, WEEK0_NS + 10_000_000 * np.arange(1, n + 1))
    w, a = w.mean(0), a.mean(0)
    bag = read_bag(out, ['/reference/odometry', '/datum'], stop=first + 1)
    lat, h = math.radians(34.246048), 380.0
    assert abs(np.linalg.norm(a) / float(earth.gravity(lat, h)) - 1) < 1e-4    # gravity, 0.01 %
    assert a[2] > 0.999 * np.linalg.norm(a)                                   # +z up in FLU (tilt 0.9 deg)
    assert abs(np.linalg.norm(w) / earth.OMEGA_IE - 1) < 0.02                  # earth rate, 2 %
    assert w[2] > 0 and w[2] == pytest.approx(earth.OMEGA_IE * math.sin(lat), rel=0.02)   # up component
    # reference: fixed header position, attitude = levelled roll/pitch + header yaw (ENU yaw = 90 - 90.6 deg)
    p, q, vb, _ = odom_arrays(bag['/reference/odometry']['msgs'])
    assert np.abs(p).max() < 1e-9 and np.abs(vb).max() == 0.0
    yaw_enu = Rotation.from_quat(q[0]).as_euler('ZYX', degrees=True)[0]
    assert yaw_enu == pytest.approx(-0.6, abs=1e-9)
    # with that attitude the specific force is vertical and the horizontal earth rate points north
    r = Rotation.from_quat(q[0])
    a_enu, w_enu = r.apply(a), r.apply(w)
    assert math.hypot(a_enu[0], a_enu[1]) < 1e-9 * np.linalg.norm(a)
    ang = math.degrees(math.atan2(w_enu[0], w_enu[1]))                     # east of north
    assert abs(ang) < 2.5, ang          # measured 2.01 deg (0.34 deg with the base's tilting removed,
    #                                     see test_importers.test_psins_real_rlg_against_earth_model)
    dm = bag['/datum']['msgs'][0]
    assert (dm.latitude, dm.longitude, dm.altitude) == pytest.approx((34.246048, 108.909664, 380.0), abs=1e-9)


def test_psins_simulated_gnss_model(shared_data, tmp_path, capsys):
    f = shared_data / 'psins-lasergyro' / 'lasergyro.imu'
    out = tmp_path / 'p'
    rc, _, err = run_cli(['imu', f, '--format', 'psins', '--end', '30', '--gnss-model', 'ppk', '-o', out, '-q'], capsys)
    assert rc == 0, err
    assert bagio.gnss_model(out) == gnss_sim.PPK.to_dict()
    c = np.asarray(read_bag(out, ['/gnss/fix'])['/gnss/fix']['msgs'][0].position_covariance)
    h, v = gnss_sim.PPK.total_sigma()
    np.testing.assert_allclose(c[[0, 4, 8]], [h * h, h * h, v * v], rtol=1e-12)
    rtk = tmp_path / 'g.txt'
    rtk.write_text('456300.000 30.44 114.47 21.0 0.01 0.01 0.02\n')
    rc, _, err = run_cli(['imu', f, '--format', 'psins', '--gnss', rtk, '--gnss-model', 'ppk', '-o', tmp_path / 'x'],
                         capsys)
    assert rc == 1 and "not to a file's fixes" in last_line(err)


# --- bad input -------------------------------------------------------------------------------------------------------
def test_bad_input_one_line_no_traceback(tmp_path):
    rtk = tmp_path / 'bad.txt'
    rtk.write_text('456250.000 30.44 114.47 21.0 0.01 0.01 0.02\n456251.000 30.44 114.47 2x.0 0.01 0.01 0.02\n')
    p = subprocess.run([str(ROOT / 'scripts' / 'ws-env'), 'relacc-basebag', 'trajectory', str(rtk), '-o',
                        str(tmp_path / 'o')], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1
    assert last_line(p.stderr) == f"relacc-basebag: error: {rtk}:2: malformed number '2x.0' in column 4", p.stderr
    assert 'Traceback' not in p.stderr and not (tmp_path / 'o').exists()


@pytest.mark.parametrize('case', ['columns', 'time', 'exists', 'psins_columns', 'kfgins_no_gnss', 'rate'])
def test_bad_input_cases(tmp_path, capsys, case):
    good = '456250.000 30.44 114.47 21.0 0.01 0.01 0.02\n'
    out = tmp_path / 'o'
    if case == 'columns':
        f = tmp_path / 'r.txt'
        f.write_text(good + '456251.000 30.44 114.47 21.0 0.01 0.01\n')
        argv, want = ['trajectory', f, '-o', out], f'{f}:2: expected 7 columns'
    elif case == 'time':
        f = tmp_path / 'r.txt'
        f.write_text(good + good.replace('456250', '456249'))
        argv, want = ['trajectory', f, '-o', out], f'{f}:2: time not increasing'
    elif case == 'exists':
        out.mkdir()
        argv, want = ['synthetic', '--duration', '5', '-o', out], f'{out}: exists already'
    elif case == 'psins_columns':
        f = tmp_path / 'x.imu'
        f.write_text('% c\n0 0 0 0 0 0\n34 108 380 0 10 9.78\n0.1 0.1 0.1 125 125 125\n0 0 2 0 0 80\n0 0 2 0 80\n')
        argv, want = ['imu', f, '--format', 'psins', '-o', out], f'{f}:6: expected 6 columns'
    elif case == 'kfgins_no_gnss':
        f = tmp_path / 'i.txt'
        f.write_text('456300.005 0 0 0 0 0 -0.049\n456300.010 0 0 0 0 0 -0.049\n')
        argv, want = ['imu', f, '--format', 'kfgins', '-o', out], f'{f}: a kfgins IMU file needs --gnss FILE'
    else:
        argv, want = ['synthetic', '--duration', '5', '--rate', '3', '-o', out], '--rate 3 Hz does not give'
    rc, stdout, err = run_cli(argv, capsys)
    assert rc == 1
    assert last_line(err).startswith(f'relacc-basebag: error: {want}'), err
    assert err.count('relacc-basebag: error:') == 1 and 'Traceback' not in err
    if case != 'exists':
        assert not out.exists()


def test_help_is_clear(capsys):
    with pytest.raises(SystemExit) as e:
        bb.main(['--help'])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for word in ('synthetic', 'trajectory', 'imu', '/imu/reference', '/gnss/fix', '/reference/odometry'):
        assert word in text
    with pytest.raises(SystemExit) as e:
        bb.main(['imu', '--help'])
    text = capsys.readouterr().out
    for word in ('--format', 'kfgins', 'psins', '--position', '--gnss', '--max-gap', '--lever-arm', '--rate'):
        assert word in text
    with pytest.raises(SystemExit) as e:
        bb.main(['synthetic', '--help'])
    text = capsys.readouterr().out
    for word in ('--gnss-model', 'white', 'gm', 'ppk', '--gnss-gm', 'SH,SV,TAU[,TAU_V]', 'total variance',
                 'docs/gnss_models.md'):
        assert word in text, word


def test_chunked_increments_equal_one_call():
    drive = trajectory.SyntheticDrive(7, 30.0)
    t = np.arange(0, 6001) * 0.005
    a = bb._increments(drive, t, chunk=777)
    b = inverse.increments(drive, t)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-18)
