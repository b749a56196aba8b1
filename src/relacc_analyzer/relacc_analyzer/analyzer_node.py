"""analyzer_node: record navigation solutions and their errors against the reference into MCAP,
and compute at the end the Allan deviation of every error channel (issue 6, item 2).

    scripts/ros2run relacc_analyzer analyzer_node --ros-args -p error_class:=gbias -p grade:=mems \\
        [-p output_dir:=runs] [--params-file src/relacc_analyzer/config/analyzer.yaml]

Inputs (RELIABLE + KEEP_ALL; each remappable): the reference ``/reference/odometry``
(nav_msgs/Odometry, ``reference:=bag``; ``reference:=run`` reads it instead from the solution of a
run directory ``reference_run``, e.g. the experiment's clean smoothed run, the paper's reference;
``reference:=none`` records the solutions only), the
latched ``/datum`` (sensor_msgs/NavSatFix) and one or more solution topics with their mode
(default ``/ekf/odometry`` forward, ``/ekf/smoothed`` smoothed).  Every topic's end of stream is
tracked (``<topic>/eos``, ``gnss_ins_ekf.rosio.EosTracker``); the node finishes once every one of
them is complete and the datum is known -- never on a timeout.

Output per solution topic: a run directory with ``run.json``, ``solution.npz``,
``reference.npz``, ``<run name>.mcap`` and ``adev.json``, written by
``relacc_analyzer.analysis.AnalyzerCore`` (format, matching and rejections are described there);
this module is the thin ROS wrapper: parameters, topics, signals and the loop.

SIGINT / SIGTERM: the node stops taking messages, writes the errors still pending, closes every
MCAP file (summary + footer: complete and readable) and writes the run directories with
``"complete": false`` and the counts up to then, logs them and exits 130.  SIGKILL cannot be
handled: no run.json is written, but every MCAP file is a complete, footed file holding every
message up to the last flush (at most ``flush_period`` s old; ``graft_imu.mcap.McapWriter`` writes
a summary and footer with every flush), never a 0-byte file (docs/analyzer_node.md).
"""
from __future__ import annotations

import math
import signal
import sys
import time

from graft_imu.mcap import BagError
from .runs import RUN_CLASSES

from .analysis import PARAMS, AnalyzerCore, AnalyzerError, ConfigError, check_params

NODE_NAME = 'analyzer'
INTAKE_BATCH = 256           # messages taken per topic and loop iteration
COMPUTE_BATCH = 512          # error samples computed per run and loop iteration (bounded pause)

USAGE = f"""\
usage: analyzer_node --ros-args -p error_class:=CLASS -p grade:=GRADE [-p NAME:=VALUE ...]
                     [--params-file analyzer.yaml] [-r FROM:=TO ...]

Records each solution topic with the reference and the navigation errors into a run directory
(run.json, solution.npz, reference.npz, <run>.mcap, adev.json) and finishes once every input
topic's end of stream (<topic>/eos) has been received.  Ctrl-C / SIGTERM finish the files with
what was received (run.json "complete": false).  See docs/analyzer_node.md.

parameters:
  error_class       {' | '.join(RUN_CLASSES)} (required): the class injected into the input
                    (floor: nothing injected, the EKF tuned with the grade: the GNSS floor)
  grade             grade of the injected errors (required; for class none: the run's label)
  filter_grade      grade whose model tuned the EKF ('' = grade)
  seed              seed of the grafted errors (-1 = none)
  source_bag        path of the bag the run was made from (for run.json)
  run_suffix        appended to the run directories' names (default ''; e.g. -s3: seed 3)
  output_dir        directory receiving the run directories (default runs)
  overwrite         replace existing run directories of the same name (default false)
  solution_topics   nav_msgs/Odometry solution topics (default ['/ekf/odometry', '/ekf/smoothed'])
  solution_modes    their modes, forward | smoothed (default ['forward', 'smoothed'])
  reference         bag (subscribe to reference_topic, compute errors; default) | run (the errors
                    against the solution of the run directory reference_run, e.g. the smoothed
                    clean run: the paper's reference) | none (record the solutions only)
  reference_topic   default /reference/odometry
  reference_run     run directory of reference:=run (its datum must be the one in use)
  record            write the MCAP recording (default true; false: the run directory only)
  datum             [lat_deg, lon_deg, h_m] instead of the latched /datum topic
  frame_id          required header.frame_id of solution and reference ('' = any; default map)
  orientation_frame map (contract, default) | local (see nav_errors.compute_errors)
  rate_hz           solution sample rate [Hz] for the ADEV (0 = from the median stamp interval)
  adev_grid         octave (default) | decade;  per_decade (10);  min_clusters (9)
  adev_engine       allantools (default) | numba
  compression       MCAP chunk compression zstd (default) | lz4 | none
  chunk_size        MCAP chunk size [bytes] (default 1048576)
  flush_period      seconds between MCAP flushes (default 1.0): what a SIGKILL can lose at most
  compute_period    seconds between error batches written to the MCAP (default 0.1)
  progress_period   seconds between progress log lines (default 5; 0 = off)
"""


# ---------------------------------------------------------------------------------------------
# node


def _declare(node, rosio) -> dict:
    return rosio.declare_parameters(node, PARAMS, error_code=2)


class _StopSignals:
    """SIGINT/SIGTERM set a flag (the main loop finishes the files); a second one interrupts."""

    def __init__(self):
        self.signum = None
        self._old = {}

    def __enter__(self):
        import rclpy.signals
        rclpy.signals.uninstall_signal_handlers()   # rclpy would shut the context down at once
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, _frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        return False


def _run(args) -> int:
    from rclpy.node import Node
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import NavSatFix
    from gnss_ins_ekf import rosio

    node = Node(NODE_NAME)
    log = node.get_logger()

    def say(level, msg):   # one call site per severity (rclpy refuses to change it per site)
        if level == 'info':
            log.info(msg)
        elif level == 'warning':
            log.warning(msg)
        else:
            log.error(msg)

    core = None
    try:
        p = _declare(node, rosio)
        try:
            cfg = check_params(p)
        except ConfigError as err:
            raise rosio.NodeError(str(err), code=2) from None
        with _StopSignals() as stop:
            # resolve (remapped) names, open the run directories, only then subscribe: a producer
            # waiting for this subscriber must not start while the output cannot be written
            wanted = [t for t, _m in cfg['solutions']] + ([cfg['reference_topic']] if cfg['reference'] else [])
            if cfg['datum_deg'] is None:
                wanted.append(rosio.DATUM_TOPIC)
            resolved = {t: node.resolve_topic_name(t) for t in wanted}
            core = AnalyzerCore(cfg, resolved, say)
            try:
                core.open()
            except AnalyzerError as err:
                raise rosio.NodeError(str(err)) from None
            tracker = rosio.EosTracker(node)
            names = [resolved[t] for t, _m in cfg['solutions']]
            ref_name = resolved.get(cfg['reference_topic']) if cfg['reference'] else None

            inboxes = [[] for _ in cfg['solutions']]

            def on_sols():          # after each take: every solution topic's messages as one batch
                for k, box in enumerate(inboxes):
                    if box and not core.finished:
                        core.on_solutions(k, box)
                        tracker.received(names[k], len(box))
                    box.clear()

            def on_ref(raw):
                if not core.finished:
                    core.on_reference(raw)
                    tracker.received(ref_name)

            subs = []
            intake = rosio.RawIntake(node)            # the solution streams, taken in batches
            if cfg['datum_deg'] is None:
                subs.append(node.create_subscription(NavSatFix, rosio.DATUM_TOPIC,
                                                     lambda raw: core.on_datum(raw),
                                                     rosio.LATCHED_QOS, raw=True))
            for k, (topic, _mode) in enumerate(cfg['solutions']):
                tracker.track(intake.subscription(intake.add(Odometry, topic, rosio.DATA_QOS,
                                                             inboxes[k].append)))
            if cfg['reference']:
                tracker.track(intake.subscription(intake.add(Odometry, cfg['reference_topic'],
                                                             rosio.DATA_QOS, on_ref)))
            for r in core.runs:
                log.info(f'{r.t.topic} ({r.mode}) -> {r.run_dir} (recording {r.mcap_path.name})')
            if ref_name or not cfg['reference_run']:
                log.info(f'reference: {ref_name}' if ref_name else
                         'reference none: recording the solutions only (no errors, no ADEV)')
            try:
                complete = _spin(node, rosio, core, tracker, stop, cfg, log, intake, on_sols)
            finally:
                intake.destroy()
            summaries = core.finish(complete)
            for s in summaries:
                c = s['counts']
                state = 'complete' if complete else 'INCOMPLETE (interrupted)'
                log.info(f'{s["run_dir"]}: {state}; {c["topic"]}: received {c["received"]}, processed '
                         f'{c["processed"]}, rejected {c["rejected"]}'
                         + (f' {c["rejected_by_reason"]}' if c['rejected'] else '')
                         + f', recorded {c["recorded_in_mcap"]}; errors written '
                         f'{s.get("errors_written", 0)}'
                         + (f'; {s["coverage"]}' if s.get('coverage') else '')
                         + (f'; ADEV -> {s["adev"]}' if s.get('adev') else '')
                         + ('' if s['written'] else '; run directory NOT written'))
            if core.reference is not None:
                log.info(f'reference {core.reference.line()}')
            if stop.signum is not None:
                log.warning(f'interrupted by signal {stop.signum}: files finished with what was '
                            f'received: {core.progress()}')
                raise KeyboardInterrupt
            if not all(s['written'] for s in summaries):
                raise rosio.NodeError('not every run directory could be written (see above)')
            return 0
    finally:
        if core is not None and core.opened and not core.finished:
            core.finish(False)                      # an unexpected error: keep what was received
        rosio.destroy_node(node)


def _spin(node, rosio, core: AnalyzerCore, tracker, stop, cfg, log, intake, after_take) -> bool:
    """Spin until every input is complete (True) or a stop signal arrived (False)."""
    ex = rosio.make_executor()
    ex.add_node(node)
    t0 = time.monotonic()
    next_compute = t0 + cfg['compute_period']
    next_flush = t0 + cfg['flush_period']
    period = cfg['progress_period']
    next_log = t0 + period if period else math.inf
    try:
        housekeeping = rosio.Housekeeper(ex)          # datum, end of stream
        while stop.signum is None:
            took = intake.take(INTAKE_BATCH)
            housekeeping(force=not took)
            if took:
                after_take()
            else:
                intake.wait(0.05)
            now = time.monotonic()
            if now >= next_compute or core.pending() >= COMPUTE_BATCH:
                core.compute_pending(COMPUTE_BATCH)
                next_compute = now + cfg['compute_period']
            if now >= next_flush:
                core.flush()
                next_flush = now + cfg['flush_period']
            if tracker.all_complete() and core.datum_deg is not None:
                log.info(f'end of stream on every input after {now - t0:.2f} s: {core.progress()}')
                return True
            if now >= next_log:
                wait = ''
                if tracker.all_complete():
                    wait = '; every input ended, waiting for the datum (latched /datum or parameter datum)'
                elif tracker.pending():
                    wait = f'; pending: {tracker.pending()}'
                log.info(f'progress: {core.progress()}{wait}')
                next_log = now + period
        return False
    finally:
        ex.shutdown()


def main(args=None) -> int:
    from gnss_ins_ekf import rosio
    return rosio.run_node('analyzer_node', lambda: _run(args), args, USAGE,
                          errors=(ConfigError, AnalyzerError, BagError))


if __name__ == '__main__':
    sys.exit(main())
