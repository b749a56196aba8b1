"""The lever arm the ROS way over real DDS: a relacc-basebag bag carries it on /tf_static, the
player replays it latched, and ekf_node with its default parameters (no lever_arm) takes it from
there: the same numbers as with the lever arm given by hand (<= 1e-9 m), the log naming the source.
Without the transform (a bag from before): zero with a warning, and the fixes gated as in the issue."""
import json
import pathlib
import sys

import numpy as np
import pytest

from gnss_ins_ekf import frames

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests' / 'helpers'))
import ekf_bags  # noqa: E402

OUT_TOPICS = ['/ekf/odometry:nav_msgs/msg/Odometry', '/ekf/smoothed:nav_msgs/msg/Odometry']
LEVER = (0.136, -0.301, -0.184)          # relacc-basebag's default (simulated) lever arm, FRD
RATE = 100.0
TIMEOUT = 300


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    from graft_imu import basebag
    d = tmp_path_factory.mktemp('leverros')
    truth = ekf_bags.make_bag(d / 'with_tf', duration=120.0, rate=RATE, seed=2)
    old = basebag.synthetic(seed=2, duration=120.0, rate=RATE)
    old.lever_arm = None                 # what relacc-basebag wrote before: no /tf_static
    basebag.write_base_bag(str(d / 'no_tf'), old)
    return d / 'with_tf', d / 'no_tf', truth


def run_chain(launch, tmp, bag_path, ekf_params=()):
    rec = launch.helper('rec', 'ekf_recorder.py', '--out', str(tmp / 'rec.npz'), '--timeout', str(TIMEOUT - 10),
                        *OUT_TOPICS)
    node = launch.node('ekf', 'gnss_ins_ekf', 'ekf_node',
                       params=[f'imu_rate:={RATE}', 'grade:=tactical', 'publish_fix:=false',
                               f'summary_file:={tmp / "summary.json"}', *ekf_params],
                       remap=['/imu/grafted:=/imu/reference'])
    assert node.wait_log('subscribers matched after', TIMEOUT), launch.logs()
    player = launch.node('player', 'graft_imu', 'player_node', params=[f'bag:={bag_path}'])
    prc, _o, perr = player.finish(TIMEOUT)
    nrc, _o, nerr = node.finish(TIMEOUT)
    rrc, _o, rerr = rec.finish(TIMEOUT)
    assert prc == 0 and nrc == 0 and rrc == 0, (perr[-2000:], nerr[-2000:], rerr[-2000:])
    outputs, _meta = ekf_bags.read_recording(tmp / 'rec.npz')
    return perr, nerr, json.loads((tmp / 'summary.json').read_text()), outputs


def _rmse_h(outputs, truth, topic='/ekf/smoothed'):
    o = ekf_bags.decode_odometry(outputs[topic])
    k = np.searchsorted(truth.imu_ns, o['ns'])
    ref = frames.geodetic_to_map(truth.ref.lat[k], truth.ref.lon[k], truth.ref.h[k], truth.datum)
    return float(np.sqrt(np.mean(np.sum((o['pos'] - ref)[:, :2] ** 2, 1)))), o


def test_default_parameters_take_the_lever_arm_from_tf_static(bags, launch, tmp_path):
    with_tf, _no_tf, truth = bags
    (tmp_path / 'a').mkdir()
    (tmp_path / 'b').mkdir()
    _p, nerr_a, sa, out_a = run_chain(launch, tmp_path / 'a', with_tf, [f'lever_arm:={list(LEVER)}'])
    perr, nerr_b, sb, out_b = run_chain(launch, tmp_path / 'b', with_tf)
    assert '/tf_static' in perr and 'static transform' in perr
    assert "from tf 'imu_link' -> 'gnss_link' on /tf_static" in nerr_b, nerr_b[-3000:]
    assert sb['lever_arm']['frd'] == pytest.approx(LEVER, abs=1e-12) and sb['lever_arm']['source'].startswith('tf')
    assert sa['lever_arm']['source'] == 'parameter'
    assert sb['counts']['gnss'] == sa['counts']['gnss'] and sb['counts']['gnss']['rejected'] == 0
    ea, oa = _rmse_h(out_a, truth)
    eb, ob = _rmse_h(out_b, truth)
    assert np.array_equal(oa['ns'], ob['ns']) and np.max(np.abs(oa['pos'] - ob['pos'])) <= 1e-9
    assert ea == pytest.approx(eb, abs=1e-9) and eb < 0.02
    print(f'horizontal RMSE smoothed: lever_arm parameter {1000 * ea:.3f} mm, default (tf) {1000 * eb:.3f} mm')


def test_no_transform_is_zero_with_a_warning(bags, launch, tmp_path):
    _with_tf, no_tf, truth = bags
    _p, nerr, s, out = run_chain(launch, tmp_path, no_tf, ['discovery_wait:=1.0'])
    assert s['lever_arm'] == {'frd': [0.0, 0.0, 0.0], 'source': 'default zero'}
    assert "no transform from 'imu_link' (IMU frame_id) to 'gnss_link'" in nerr, nerr[-3000:]
    e, _o = _rmse_h(out, truth)
    print(f'horizontal RMSE smoothed without the lever arm: {1000 * e:.1f} mm, fixes rejected '
          f'{s["counts"]["gnss"]["rejected"]}')
    assert e > 0.05


def test_a_tf_static_publisher_without_the_transform_is_waited_for_longer(bags, launch, tmp_path):
    """/tf_static has a publisher but not the IMU -> antenna transform (a robot's other static
    transforms): the node waits 5 x discovery_wait for its latched message (it may be late on a
    loaded machine), then zero with the warning naming the wait and the publisher."""
    _with_tf, no_tf, _truth = bags
    tf = launch.helper('tf', 'tf_static_publisher.py', 'base_link', 'camera_link', '--timeout', str(TIMEOUT))
    assert tf.wait_log('published', TIMEOUT), launch.logs()
    _p, nerr, s, _out = run_chain(launch, tmp_path, no_tf, ['discovery_wait:=0.5'])
    assert s['lever_arm'] == {'frd': [0.0, 0.0, 0.0], 'source': 'default zero'}
    assert ("on /tf_static within 2.5 s of the first fix (discovery_wait x 5: 1 publisher(s) on /tf_static)"
            in nerr), nerr[-3000:]
