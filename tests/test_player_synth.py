"""The synthetic bags of the player tests are what they claim (patched-template CDR decodes to the
intended values; backwards stamp and datum options), so the DDS tests compare against a truth."""
import hashlib
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests' / 'helpers'))
import synth_bag  # noqa: E402

from graft_imu.bagio import IMU, NAVSATFIX, BagReader, jazzy_typestore  # noqa: E402


def test_patched_imu_template_decodes_to_the_values():
    ts = jazzy_typestore()
    for t, raw, g, a in synth_bag.imu_messages(ts, 50, imu_hz=200.0, seed=3):
        m = ts.deserialize_cdr(raw, IMU)
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t
        assert m.header.frame_id == 'imu_link' and len(raw) % 4 == 0
        assert (m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z) == tuple(g)
        assert (m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z) == tuple(a)
        assert m.orientation.w == 1.0 and m.orientation_covariance[0] == -1.0
        assert not m.angular_velocity_covariance.any()
    ts2 = [t for t, *_ in synth_bag.imu_messages(ts, 3, imu_hz=200.0)]
    assert np.diff(ts2).tolist() == [5_000_000, 5_000_000]


def test_bag_truth_backwards_and_datum(tmp_path):
    truth = synth_bag.make_imu_gnss_bag(tmp_path / 'b', n_imu=1000, gnss_every=100, backwards_at=10,
                                        datum=(1.0, 2.0, 3.0))
    assert len(truth['/imu/reference']) == 1000 and len(truth['/gnss/fix']) == 10
    with BagReader(tmp_path / 'b') as r:
        assert r.topics['/datum'].count == 1
        got = {'/imu/reference': [], '/gnss/fix': []}
        stamps = []
        for topic, mt, t, raw in r.messages(['/imu/reference', '/gnss/fix']):
            got[topic].append((t, hashlib.sha256(raw).digest()))
            if topic == '/imu/reference':
                stamps.append(r.stamp_reader(mt)(raw))
            else:
                f = r.decode(NAVSATFIX, raw)
                k = len(got['/gnss/fix'])
                assert f.header.stamp.sec * 10**9 + f.header.stamp.nanosec == t
                assert abs(f.latitude - (30.5 + 1e-6 * k)) < 1e-12 and f.position_covariance_type == 2
        (_tp, mt, _t, raw), = list(r.messages(['/datum']))
        d = r.decode(mt, raw)
        assert (d.latitude, d.longitude, d.altitude, d.header.frame_id) == (1.0, 2.0, 3.0, 'map')
    assert got == truth
    d = np.diff(stamps)
    assert np.flatnonzero(d < 0).tolist() == [9] and d[9] == -1_000_000   # stamp 10 < stamp 9
