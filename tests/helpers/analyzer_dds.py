"""Process helpers of the analyzer node DDS tests: players feeding the analyzer, stderr watching,
MCAP reading with both readers."""
from __future__ import annotations

import queue
import subprocess
import threading
import time
import uuid
from pathlib import Path

class Wiring:
    """Topic wiring of one test under a private prefix ``/t<random>``: even when another test run on
    this machine happens to draw the same ROS_DOMAIN_ID, no message crosses over.  The analyzer
    keeps its default topic names and is remapped onto the prefixed ones (which also tests that
    the end-of-stream topics follow a remapped name)."""

    def __init__(self):
        self.p = f'/t{uuid.uuid4().hex[:10]}'
        p = self.p
        self.reference = f'{p}/reference/odometry'
        self.forward = f'{p}/ekf/odometry'
        self.smoothed = f'{p}/ekf/smoothed'
        self.datum = f'{p}/datum'
        # player role -> (parameters, remappings): which bag topic goes out where, the rest aside
        self.players = {
            'reference': ([], [f'/reference/odometry:={self.reference}', f'/imu/reference:={p}/aside_r/imu',
                               f'/datum:={self.datum}']),
            'forward': (['reference_topic:=/solution/forward'],
                        [f'/reference/odometry:={self.forward}', f'/imu/reference:={p}/aside_f/imu',
                         f'/datum:={p}/aside_f/datum']),
            'smoothed': (['reference_topic:=/solution/smoothed'],
                         [f'/reference/odometry:={self.smoothed}', f'/imu/reference:={p}/aside_s/imu',
                          f'/datum:={p}/aside_s/datum']),
        }
        self.analyzer = [f'/reference/odometry:={self.reference}', f'/ekf/odometry:={self.forward}',
                         f'/ekf/smoothed:={self.smoothed}', f'/datum:={self.datum}']


def start(cmd, env):
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def start_player(ros2run, env, wiring, bag, role, *params):
    extra, remap = wiring.players[role]
    cmd = list(ros2run) + ['graft_imu', 'player_node', '--ros-args', '-p', f'bag:={bag}',
                           '-p', 'min_subscribers_imu:=0', '-p', 'progress_period:=1.0']
    for p in extra + list(params):
        cmd += ['-p', p]
    for r in remap:
        cmd += ['-r', r]
    return start(cmd, env)


def start_analyzer(ros2run, env, out_dir, *params, wiring=None):
    cmd = list(ros2run) + ['relacc_analyzer', 'analyzer_node', '--ros-args',
                           '-p', 'error_class:=gbias', '-p', 'grade:=tactical',
                           '-p', f'output_dir:={out_dir}', '-p', 'seed:=3']
    for p in params:
        cmd += ['-p', p]
    for r in (wiring.analyzer if wiring is not None else []):
        cmd += ['-r', r]
    return start(cmd, env)


class StderrWatcher:
    """Collects a process's stderr lines in a thread; ``wait_for(pred, timeout)`` returns the first
    line satisfying ``pred`` (or None)."""

    def __init__(self, proc):
        self.proc = proc
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line)
            self._q.put(line)
        self._q.put(None)

    def wait_for(self, pred, timeout):
        t_end = time.monotonic() + timeout
        while True:
            left = t_end - time.monotonic()
            if left <= 0:
                return None
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                return None
            if line is None:
                return None
            if pred(line):
                return line

    def text(self, timeout=60):
        self._t.join(timeout)
        return ''.join(self.lines)


def finish(proc, timeout):
    """(returncode, stdout, stderr) -- kills the process on timeout and says so."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f'process timed out after {timeout} s: {proc.args}\n{(err or "")[-3000:]}')
    return proc.returncode, out, err


def read_mcap_both(path: Path):
    """Read a recording with rosbags and with the mcap reader (+ mcap_ros2 decoder).

    Returns ``{'rosbags': {topic: (msgtype, [raw, ...])}, 'mcap': {topic: (schema name, encoding,
    [decoded, ...], [raw, ...])}, 'profile': str, 'stats': {topic: count}}``.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader

    out = {'rosbags': {}, 'mcap': {}}
    with Reader(path) as r:
        for c in r.connections:
            out['rosbags'].setdefault(c.topic, (c.msgtype, []))
        for c, _t, raw in r.messages():
            out['rosbags'][c.topic][1].append(bytes(raw))
    with open(path, 'rb') as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        out['profile'] = rd.get_header().profile
        summ = rd.get_summary()
        chans = summ.channels
        out['stats'] = {chans[cid].topic: n for cid, n in summ.statistics.channel_message_counts.items()}
        for sch, ch, msg, dec in rd.iter_decoded_messages(log_time_order=False):
            e = out['mcap'].setdefault(ch.topic, (sch.name, sch.encoding, [], []))
            e[2].append(dec)
            e[3].append(bytes(msg.data))
    return out
