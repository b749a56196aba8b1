"""graft_node: inject one IMU error class of one grade into an IMU stream (paper Section IV).

    scripts/ros2run graft_imu graft_node --ros-args -p error_class:=gwn -p grade:=mems [-p seed:=1]

``/imu/reference`` (sensor_msgs/Imu) -> ``/imu/grafted`` (sensor_msgs/Imu).  The processing (time,
rejections, covariance, audit, parameter checks) is ``graft_imu.graft``; this module is the thin
ROS wrapper: parameters, topics and the loop.  Rejections are logged with the stamp for the first
``LOG_REJECTIONS``.  See ``USAGE`` and docs/graft_node.md.
"""
from __future__ import annotations

import collections
import math
import os
import sys
import time

from graft_imu.errors import ERROR_CLASSES
from graft_imu.graft import NODE_REJECT_REASONS, PARAMS, ConfigError, check_params, make_core, warm_up, \
    write_audit
from gnss_ins_ekf.grades import BUILTIN_GRADES, GradeError

NODE_NAME = 'graft'
LOG_REJECTIONS = 10
#: input messages grafted at once (only those already delivered: a batch never waits)
BATCH = 200

USAGE = f"""\
usage: graft_node --ros-args -p error_class:=CLASS -p grade:=GRADE [-p NAME:=VALUE ...]
                  [--params-file graft.yaml] [-r /imu/reference:=IN -r /imu/grafted:=OUT]

Injects one IMU error class of one grade into sensor_msgs/Imu messages (signal grafting, Zhang,
Niu, Shi 2020): input_topic -> output_topic, stamps, frame and order unchanged.  Replay mode
(default): lossless RELIABLE + KEEP_ALL, waits for output subscribers, forwards end of stream
(<topic>/eos) and exits 0 once everything is acknowledged.  Live mode: -p input_qos:=sensor_data
-p exit_on_eos:=false (see docs/graft_node.md).

parameters:
  error_class       {' | '.join(ERROR_CLASSES)} (required)
  grade             built-in grade {' | '.join(BUILTIN_GRADES)} or a grade-file path
  grade_file        path of a grade YAML file (alternative to grade; not both)
                    (class none needs no grade: nothing is injected)
  seed              integer >= 0 fixing every random draw (default 0)
  correlation_time  Gauss-Markov correlation time [s] of biases and scale factors
                    (0 = the grade file's value; .inf = random constant)
  nominal_rate      [Hz] gives the first sample its dt; 0 = drop the first sample (default)
  input_topic       default /imu/reference (remapping with -r works as well)
  output_topic      default /imu/grafted
  input_qos         reliable (RELIABLE + KEEP_ALL, replay; default) | sensor_data (BEST_EFFORT, live)
  output_qos        reliable (default) | sensor_data
  sensor_depth      queue depth (KEEP_LAST) of a sensor_data topic (default 100: rides out scheduling
                    stalls of 0.5 s at 200 Hz without loss; adds no latency when keeping up)
  exit_on_eos       true (default): exit 0 after the input's end of stream has been forwarded
                    and acknowledged; false: keep running (live)
  min_subscribers   output subscriptions to wait for before the first publish; -1 = auto
                    (1 with input_qos reliable and exit_on_eos true, else 0)
  wait_timeout      give up waiting for output subscribers after this many s (0 = forever)
  ack_timeout       give up waiting for acknowledgements at the end after this many s (0 = forever)
  eos_wait          at the end wait up to this many s for the subscribers' eos subscriptions (5)
  audit_file        write the injected error components per accepted sample to this .npz file
                    at the end ('' = off)
  progress_period   seconds between progress log lines (0 = off; default 10)
  summary_file      JSON file written at exit, also on failure ('' = off, default): topics,
                    announced, received, processed, rejected (by reason), published, status
"""


# ---------------------------------------------------------------------------------------------
# node


def _run(args) -> int:
    from rclpy.node import Node
    from sensor_msgs.msg import Imu
    from gnss_ins_ekf import rosio

    node = Node(NODE_NAME)
    log = node.get_logger()
    core = None
    p: dict = {}
    done = {'input': False}
    state = {'logged': 0, 'in_name': None}
    intake = tracker = out = None
    raw_p: dict = {}
    failure = None
    try:
        raw_p = _declare(node, rosio)
        try:
            p = check_params(raw_p)
        except ConfigError as err:
            raise rosio.NodeError(str(err), code=2) from None
        core = make_core(p)
        g = core.grafter
        in_qos, out_qos = (_qos(p[k], p['sensor_depth']) for k in ('input_qos', 'output_qos'))
        tracker = rosio.EosTracker(node, on_complete=lambda _n: done.__setitem__('input', True))
        out = rosio.StreamPublisher(node, Imu, p['output_topic'], out_qos, p['min_subs'])
        state['out_name'] = out.topic

        publish = out.publish                   # StreamPublisher: retries a stalled write, never drops

        def handle(raw):
            handled(core.process(raw))

        def handled(res):
            if res is not None:
                publish(res)
            elif state['logged'] < LOG_REJECTIONS:
                state['logged'] += 1
                more = ' (further rejections are only counted)' if state['logged'] == LOG_REJECTIONS else ''
                text = f'{state["in_name"]}: {core.last_rejection}{more}'
                if core.last_rejection_reason == 'first_sample_no_dt':
                    log.info(text)          # expected with nominal_rate 0
                else:
                    log.warning(text)
            tracker.received(state['in_name'])      # after processing: eos acts on processed data

        pending: collections.deque = collections.deque()
        state['ready'] = not p['min_subs']

        inbox: list = []

        def on_imu(raw):
            (inbox if state['ready'] else pending).append(raw)

        def drain() -> int:
            """Take what DDS has already delivered (up to BATCH messages, never waiting) and graft
            it as one batch (one vectorised grafter call instead of one per message)."""
            n = intake.take(BATCH)
            if inbox:
                batch = inbox[:]
                inbox.clear()
                core.process_many(batch, each=handled)
            return n

        warm_up(p['grade_obj'])      # compile/load the kernel now, not on the first message

        # Subscribe at once (a replaying player waits for this subscription) and keep taking input
        # while the output waits for its subscribers: buffered in order, processed once matched.
        intake = rosio.RawIntake(node)
        in_name = intake.add(Imu, p['input_topic'], in_qos, on_imu)
        state['in_name'] = tracker.track(intake.subscription(in_name))
        log.info(f'{in_name} -> {out.topic}: class {g.error_class}, '
                 + (g.grade.summary() if p['explicit_grade'] else 'no grade (nothing injected)')
                 + f', seed {g.seed}, input QoS {p["input_qos"]}, output QoS {p["output_qos"]}, '
                 + ('first sample dt 1/' + f'{p["nominal_rate"]:g} Hz' if p['nominal_rate']
                    else 'first sample dropped (nominal_rate 0)')
                 + (f', audit -> {p["audit_file"]}' if p['audit_file'] else ''))
        if p['error_class'] == 'none':
            log.info('error class none: output values and covariances equal the input')
        ex = rosio.make_executor()
        ex.add_node(node)
        if not state['ready']:
            _wait_output(ex, intake, out, p, log, pending)
            state['ready'] = True
            while pending:
                handle(pending.popleft())
        period = float(p['progress_period'])
        next_log = time.monotonic() + period if period else math.inf
        last_n, last_t = 0, time.monotonic()
        forwarded = False
        housekeeping = rosio.Housekeeper(ex)       # end of stream (the data come through intake)
        try:
            while True:
                took = drain()
                housekeeping(force=not took)
                if not took:
                    intake.wait(0.05)
                now = time.monotonic()
                if now >= next_log:
                    n = core.counts['received']
                    if n != last_n:
                        log.info(f'{core.counts_line(in_name)}; {(n - last_n) / (now - last_t):.0f} msg/s')
                    last_n, last_t, next_log = n, now, now + period
                if done['input'] and not forwarded:
                    forwarded = True
                    ok = _forward_eos(out, p)
                    log.info(f'end of stream: {in_name} announced {tracker.announced(in_name)}; '
                             f'{core.counts_line(in_name)}; published {out.count} on {out.topic} '
                             f'and announced it on {rosio.eos_topic(out.topic)}'
                             + ('' if ok else f'; NOT acknowledged within {p["ack_timeout"]:g} s'))
                    if p['exit_on_eos']:
                        if not ok:
                            raise rosio.NodeError(f'{out.topic}: timed out after {p["ack_timeout"]:g} s '
                                                  'waiting for acknowledgements')
                        c = core.counts
                        if c['received'] != c['processed'] + c['rejected']:
                            raise rosio.NodeError(f'counts do not balance: {core.counts_line(in_name)}')
                        return 0
        finally:
            ex.shutdown()
    except BaseException as err:
        failure = err
        raise
    finally:
        import rclpy

        def say(text):      # after Ctrl-C the context is gone: the logger's rosout would complain
            if rclpy.ok():
                log.info(text)
            else:
                print(f'graft_node: {text}', file=sys.stderr, flush=True)
        late = None                 # a file that could not be written after a successful run

        def cannot_write(what, path, err):
            nonlocal late
            text = f'{path}: cannot write the {what} file: {err.strerror or err}'
            if failure is None and late is None:
                late = rosio.NodeError(text)
            else:
                print(f'graft_node: error: {text}', file=sys.stderr, flush=True)
        if core is not None and p.get('audit_file'):
            try:
                n = write_audit(p['audit_file'], core, {
                    'input_topic': state['in_name'] or p['input_topic'],
                    'output_topic': state.get('out_name') or p['output_topic']})
                say(f'audit: {n} samples -> {p["audit_file"]}')
            except OSError as err:
                cannot_write('audit', p['audit_file'], err)
        summary_file = p['summary_file'] if p else raw_p.get('summary_file')
        if summary_file and (p or os.path.isdir(os.path.dirname(os.path.abspath(summary_file)))):
            try:
                rosio.write_summary(summary_file, _summary(p or raw_p, core, state, tracker, out,
                                                           failure or late))
            except OSError as err:
                cannot_write('summary', summary_file, err)
        if core is not None and core.counts['received'] and not (p.get('exit_on_eos') and done.get('input')):
            say(f'summary: {core.counts_line(state.get("in_name") or p.get("input_topic"))}')
        if intake is not None:
            intake.destroy()
        rosio.destroy_node(node)
        if late is not None:
            raise late


def _summary(p, core, state, tracker, out, failure) -> dict:
    """The summary file: the numbers of the final log lines (``end of stream: ...``)."""
    from gnss_ins_ekf import rosio
    in_name = state['in_name']
    c = core.counts if core is not None else {}
    status, message = rosio.outcome(failure)
    return {'node': 'graft', 'input_topic': in_name or p.get('input_topic'),
            'output_topic': out.topic if out is not None else p.get('output_topic'),
            'announced': tracker.announced(in_name) if tracker is not None and in_name else None,
            'received': c.get('received', 0), 'processed': c.get('processed', 0),
            'rejected': c.get('rejected', 0),
            'rejected_by_reason': {r: c[r] for r in NODE_REJECT_REASONS if c.get(r)},
            'published': out.count if out is not None else 0, 'status': status, 'message': message}


def _qos(choice, depth):
    """``reliable`` -> rosio.DATA_QOS; ``sensor_data`` -> rosio.SENSOR_QOS with KEEP_LAST ``depth``."""
    from gnss_ins_ekf import rosio
    if choice == 'reliable':
        return rosio.DATA_QOS
    import copy
    q = copy.copy(rosio.SENSOR_QOS)
    q.depth = depth
    return q


def _wait_output(ex, intake, out, p, log, pending) -> None:
    """Spin (input is buffered) until the output has ``min_subs`` subscriptions."""
    from gnss_ins_ekf import rosio
    need = p['min_subs']
    t0 = time.monotonic()
    next_log = t0
    while out.subscription_count() < need:
        now = time.monotonic()
        what = f'{out.topic} ({out.subscription_count()}/{need}), {len(pending)} input messages buffered'
        if p['wait_timeout'] and now - t0 >= p['wait_timeout']:
            raise rosio.NodeError(f'timed out after {p["wait_timeout"]:g} s waiting for subscribers on {what}')
        if now >= next_log:
            log.info(f'waiting for subscribers: {what}')
            next_log = now + 5.0
        ex.spin_once(timeout_sec=0.0)
        if not intake.take(BATCH):
            intake.wait(0.05)
    log.info(f'{out.topic}: {out.subscription_count()} subscriber(s) after {time.monotonic() - t0:.2f} s; '
             f'{len(pending)} buffered input messages to process first')


def _declare(node, rosio) -> dict:
    return rosio.declare_parameters(node, PARAMS, error_code=2)


def _forward_eos(out, p) -> bool:
    """Announce the output's end of stream once the subscribers' eos subscriptions matched; wait acks."""
    deadline = time.monotonic() + float(p['eos_wait'])
    while time.monotonic() < deadline and out.eos_subscription_count() < out.subscription_count():
        time.sleep(0.02)
    out.announce_end()
    return out.wait_acked(float(p['ack_timeout']) or None)


def main(args=None) -> int:
    from gnss_ins_ekf import rosio
    return rosio.run_node('graft_node', lambda: _run(args), args, USAGE,
                          errors=(ConfigError, GradeError))


if __name__ == '__main__':
    sys.exit(main())
