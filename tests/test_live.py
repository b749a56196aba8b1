"""Live mode end to end: scripts/live.sh (graft_node, two ekf_nodes in live mode, live_monitor_node)
behind the real robot bag ../shared/data/robot-localization-bag/test1.bag (ROS 1, /imu/data 30 Hz,
/fix 2.5 Hz, no reference) replayed by player_node at real-time pace (a 35 s window), as the robot
would publish; /diagnostics must carry the rolling ADEV of grafted - clean with finite values for
all nine channels.  A node that dies is reported by name."""
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LISTENER = r'''
import json, sys, rclpy
from diagnostic_msgs.msg import DiagnosticArray
rclpy.init()
node = rclpy.create_node('diag_listener')
out = open(sys.argv[1], 'a')
def cb(m):
    out.write(json.dumps([{'name': s.name, 'level': s.level[0] if isinstance(s.level, bytes) else int(s.level),
                           'message': s.message, 'values': {kv.key: kv.value for kv in s.values}}
                          for s in m.status]) + '\n')
    out.flush()
node.create_subscription(DiagnosticArray, '/diagnostics', cb, 10)
try:
    rclpy.spin(node)
except BaseException:
    pass
'''


def _stop(p, sig=signal.SIGINT, timeout=20):
    if p.poll() is None:
        p.send_signal(sig)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_live_mode_on_the_robot_bag(shared_data, tmp_path, ros_env, ros2run):
    bag = shared_data / 'robot-localization-bag' / 'test1.bag'
    env = dict(ros_env, IMU_TOPIC='/imu/reference', GNSS_TOPIC='/gnss/fix', IMU_RATE='30', CLASS='gwn',
               GRADE='mems', PERIOD='3.0', WINDOW='20.0', LOG_DIR=str(tmp_path / 'logs'))
    diag = tmp_path / 'diag.jsonl'
    (tmp_path / 'listener.py').write_text(LISTENER)
    listener = subprocess.Popen([sys.executable, str(tmp_path / 'listener.py'), str(diag)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    live = subprocess.Popen([str(ROOT / 'scripts' / 'live.sh')], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    player = None
    try:
        logs = tmp_path / 'logs'
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:        # both filters up (kernels loaded, subscribed)
            texts = [(logs / f'{n}.log').read_text() if (logs / f'{n}.log').is_file() else ''
                     for n in ('ekf_clean', 'ekf_grafted')]
            if all('subscribers matched' in t for t in texts) and (logs / 'monitor.log').is_file():
                break
            assert live.poll() is None, live.stdout.read()
            time.sleep(0.2)
        else:
            raise AssertionError('live.sh nodes did not start within 60 s')
        player = subprocess.run(list(ros2run) + ['graft_imu', 'player_node', '--ros-args', '-p', f'bag:={bag}',
                                                 '-p', 'rate:=1.0', '-p', 'start:=60.0', '-p', 'end:=95.0',
                                                 '-p', 'min_subscribers:=0'],
                                env=env, capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stderr[-2000:]
        time.sleep(7.0)                            # the last /diagnostics after the data
        assert live.poll() is None, live.stdout.read()
    finally:
        _stop(live)
        _stop(listener)
    out = live.stdout.read()
    assert live.returncode == 130, out            # stopped by us, no node died
    arrays = [json.loads(x) for x in diag.read_text().splitlines()] if diag.is_file() else []
    assert arrays, f'no /diagnostics received; live.sh said:\n{out}'
    full = [a for a in arrays if len(a) == 9]
    assert len(full) >= 2, [a[0]['message'] for a in arrays]
    for a in full:
        assert [s['name'].rsplit(' ', 1)[1] for s in a] == ['N', 'E', 'D', 'vN', 'vE', 'vD', 'roll', 'pitch', 'yaw']
        assert all(s['name'].startswith('relacc live ADEV gwn/mems') for s in a)
        for s in a:
            v = s['values']
            taus = [k for k in v if k.startswith('adev_tau_')]
            assert taus and all(math.isfinite(float(v[k])) for k in taus), s
            assert math.isfinite(float(v['rms'])) and float(v['rate_hz']) > 25
            assert s['level'] == 0
    last = full[-1]
    assert int(last[0]['values']['samples']) > 300          # ~ 20 s window at 30 Hz
    # gyro white noise shows in the attitude difference: a MEMS ARW of 3 deg/sqrt(h) over ~30 s
    roll_rms = float(last[6]['values']['rms'])
    assert 1e-4 < roll_rms < 5.0, roll_rms
    mon = (tmp_path / 'logs' / 'monitor.log').read_text()
    # the monitor takes the datum from whichever arrives first, latched /datum or the first fix (a known
    # race under load, noted for the next issue); either way it must say where it came from
    assert 'from topic /datum' in mon or 'from the first fix on /gnss/fix' in mon, mon


def test_live_sh_reports_a_node_that_dies(tmp_path, ros_env):
    env = dict(ros_env, GRADE='no-such-grade', LOG_DIR=str(tmp_path / 'logs'))
    t0 = time.monotonic()
    p = subprocess.run([str(ROOT / 'scripts' / 'live.sh')], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and time.monotonic() - t0 < 60
    assert 'exited with status' in p.stdout and 'no-such-grade' in p.stdout
    for n in ('graft', 'ekf_clean', 'ekf_grafted', 'monitor'):
        assert (tmp_path / 'logs' / f'{n}.log').is_file()
