"""Shared ROS 2 helpers of every relacc node (the only module of gnss_ins_ekf importing rclpy).

Delivery contract (docs/interfaces.md, docs/conventions.md):

- data topics RELIABLE + KEEP_ALL at both ends (``DATA_QOS``); a producer waits for its
  subscribers (``wait_for_subscribers``) and for all acknowledgements before it exits;
- end of stream: after the last message on ``T`` the producer publishes on ``T/eos`` a
  ``std_msgs/UInt64`` holding the number of messages sent on ``T`` (``LATCHED_QOS``:
  RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1).  ``StreamPublisher`` does both sides of that for a
  producer; ``EosTracker`` is the consumer side (acts only once that many messages arrived);
- ``/datum``: sensor_msgs/NavSatFix on ``LATCHED_QOS``, origin of the ENU frame ``map``;
- counts: ``Counts`` keeps received = processed + rejected (with reasons) per topic;
- ``run_node``: ``main(args)`` boiler-plate with ``--help``, one-line error exits and a clean
  Ctrl-C (exit 130, no traceback);
- ``write_summary``: a node's counts at exit as a JSON file (``summary_file`` parameter);
- transport: ``run_node`` applies the relacc Fast DDS profile (``transport.apply_node_profile``,
  unless the user named their own) before ROS starts; the node logs which profile and its RSS when
  it creates its first executor or first waits for subscribers, and its memory again at exit.

Topic names are always the *resolved* names (after ``--ros-args -r`` remapping), so the eos topic
follows a remapped data topic: ``-r /imu/reference:=/x`` gives ``/x`` and ``/x/eos``.
"""
from __future__ import annotations

import importlib
import json
import os
import signal
import sys
import threading
import time
from collections import defaultdict
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data,
)

from . import transport
from .contract import DATUM as DATUM_TOPIC, eos_topic  # noqa: F401  (re-exported: nodes use rosio's)
from .params import unknown_key_message

__all__ = [
    'DATA_QOS', 'LATCHED_QOS', 'SENSOR_QOS', 'CLOCK_QOS', 'DATUM_TOPIC',
    'NodeError', 'RawIntake', 'Housekeeper', 'eos_topic', 'data_qos', 'message_class', 'StreamPublisher', 'EosTracker',
    'wait_for_subscribers', 'wait_acked', 'Counts', 'run_node', 'ros_args_split', 'make_executor', 'spin_until',
    'ns_to_stamp', 'stamp_to_ns', 'make_datum_msg', 'datum_from_msg', 'declare_parameters',
    'write_summary', 'outcome', 'memory', 'bounded_teardown', 'destroy_node',
]

#: every data topic: lossless, ordered (a fast publisher is throttled to the slowest subscriber)
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: latched one-shot topics: ``T/eos``, ``/datum``, run summaries; late joiners get the last value
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: live robot sensors (BEST_EFFORT, lossy): only as an option for live input, never for experiments
SENSOR_QOS = qos_profile_sensor_data
#: /clock publisher (compatible with the BEST_EFFORT depth-1 subscription of use_sim_time nodes)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
_RCLError = _rclpy_impl.RCLError
#: this process's node name and transport line (set by run_node; logged once, by make_executor)
_PROCESS = {'name': None, 'transport': None, 'logged': False}


class NodeError(Exception):
    """Fatal node error; ``run_node`` prints its one-line message and exits with ``code``."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(' '.join(str(message).split()))
        self.code = code


def data_qos(sensor_data: bool = False) -> QoSProfile:
    """QoS of a data topic: ``DATA_QOS``, or ``SENSOR_QOS`` for live best-effort sensors."""
    return SENSOR_QOS if sensor_data else DATA_QOS


def message_class(msgtype: str):
    """Python message class of ``'pkg/msg/Type'`` (also accepts ``'pkg/Type'``)."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise NodeError(f'invalid message type name {msgtype!r}')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError):
        raise NodeError(f'message type {msgtype} is not available in this ROS installation') from None


def ns_to_stamp(t_ns: int):
    """builtin_interfaces/Time from integer nanoseconds."""
    from builtin_interfaces.msg import Time
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def make_datum_msg(lat_deg: float, lon_deg: float, h_m: float, stamp_ns: int = 0,
                   frame_id: str = 'map'):
    """The ``/datum`` message: NavSatFix at the origin of ``map`` (status FIX, covariance unknown)."""
    from sensor_msgs.msg import NavSatFix, NavSatStatus
    msg = NavSatFix()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = NavSatStatus.SERVICE_GPS
    msg.latitude, msg.longitude, msg.altitude = float(lat_deg), float(lon_deg), float(h_m)
    msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
    return msg


def datum_from_msg(msg) -> tuple[float, float, float]:
    """(lat deg, lon deg, h m) of a ``/datum`` NavSatFix."""
    return float(msg.latitude), float(msg.longitude), float(msg.altitude)


# ---------------------------------------------------------------------------------------------
# producer side


class StreamPublisher:
    """A data publisher that counts what it sends and ends its stream with ``T/eos``.

    ``publish`` accepts a message or its raw serialized ``bytes`` (published without decoding).
    It never drops: a write that times out on a full KEEP_ALL history is retried (``blocked``
    counts those).  Use it for every data topic; a plain ``publisher.publish`` raises RCLError
    ("cannot publish data") when a subscriber is >100 ms behind, e.g. on a loaded machine.
    ``finish`` publishes the count on ``T/eos`` and waits until every subscriber acknowledged.
    """

    def __init__(self, node, msg_type, topic: str, qos: QoSProfile = DATA_QOS, min_subscribers: int = 1):
        self.node = node
        self.pub = node.create_publisher(msg_type, topic, qos)
        self.topic = self.pub.topic_name          # resolved (remapped) name
        self.min_subscribers = int(min_subscribers)
        self.count = 0
        self.blocked = 0          # writes that timed out (history full) and were retried
        self.finished = False
        from std_msgs.msg import UInt64
        # created now, so that consumers' eos subscriptions match while the data flows
        self._eos = node.create_publisher(UInt64, eos_topic(self.topic), LATCHED_QOS)

    def publish(self, msg) -> None:
        try:
            self.pub.publish(msg)
        except _RCLError as err:
            self._retry(msg, err)
        self.count += 1

    def _retry(self, msg, err) -> None:
        """Publishing timed out because the KEEP_ALL history is full of unacknowledged samples.

        Fast DDS gives up a blocked write after its max_blocking_time (100 ms) and rmw reports
        "cannot publish data"; the sample was not written, so writing it again is lossless and
        does not duplicate.  Keeps trying while the context is valid (a slow or CPU-starved
        subscriber throttles the publisher, as KEEP_ALL intends); warns on the 1st, 10th, 100th
        and every 1000th blocked write.
        """
        while True:
            if 'cannot publish data' not in str(err) or not self.node.context.ok():
                raise err
            self.blocked += 1
            n = self.blocked
            if n in (1, 10, 100) or not n % 1000:
                self.node.get_logger().warning(
                    f'{self.topic}: subscriber stalled (write blocked > DDS max_blocking_time, {n} '
                    f'time(s) so far, {self.subscription_count()} matched); retrying, nothing is dropped')
            try:
                self.pub.publish(msg)
                return
            except _RCLError as e:
                err = e

    def subscription_count(self) -> int:
        return self.pub.get_subscription_count()

    def eos_subscription_count(self) -> int:
        return self._eos.get_subscription_count()

    def announce_end(self) -> None:
        """Publish the end-of-stream marker (count sent so far); latched for late joiners."""
        from std_msgs.msg import UInt64
        self._eos.publish(UInt64(data=self.count))
        self.finished = True

    def wait_acked(self, timeout_s: float | None = None) -> bool:
        """Wait for all acknowledgements of data and eos (``None`` = forever); see ``wait_acked``."""
        return wait_acked([self.pub, self._eos], timeout_s)

    def finish(self, timeout_s: float | None = None) -> bool:
        self.announce_end()
        return self.wait_acked(timeout_s)


def wait_acked(publishers, timeout_s: float | None = None) -> bool:
    """Wait until every rclpy publisher in ``publishers`` has all its samples acknowledged
    (``None`` = forever).  Waits in slices of at most 0.2 s: one blocking DDS call would keep
    Python's signal handlers from running, and a node waiting on a subscriber that died must still
    stop on SIGINT."""
    deadline = None if timeout_s is None else time.monotonic() + max(float(timeout_s), 0.0)
    while True:
        left = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
        d = Duration(nanoseconds=max(int(left * 1e9), 1_000_000))
        if all([p.wait_for_all_acked(d) for p in publishers]):
            return True
        if deadline is not None and time.monotonic() >= deadline:
            return False


def wait_for_subscribers(node, publishers: Iterable[StreamPublisher], timeout_s: float = 0.0,
                         log_period_s: float = 5.0, poll_s: float = 0.05) -> float:
    """Block until each publisher has ``min_subscribers`` matched subscriptions.

    Publishers with ``min_subscribers <= 0`` are not waited for.  Logs what it waits for (at
    once, then every ``log_period_s``).  ``timeout_s`` 0 = forever; on timeout raises NodeError
    naming the topics still missing subscribers.  Returns the time waited [s].
    """
    _log_start()
    pubs = [p for p in publishers if p.min_subscribers > 0]
    t0 = time.monotonic()
    next_log = t0
    while True:
        missing = [p for p in pubs if p.subscription_count() < p.min_subscribers]
        if not missing:
            return time.monotonic() - t0
        now = time.monotonic()
        what = ', '.join(f'{p.topic} ({p.subscription_count()}/{p.min_subscribers})' for p in missing)
        if timeout_s and now - t0 >= timeout_s:
            raise NodeError(f'timed out after {timeout_s:g} s waiting for subscribers on {what}')
        if now >= next_log:
            node.get_logger().info(f'waiting for subscribers: {what}')
            next_log = now + log_period_s
        time.sleep(poll_s)


# ---------------------------------------------------------------------------------------------
# consumer side


class RawIntake:
    """Lossless intake of high-rate data topics, taken straight from the rmw layer in batches.

    An executor hands over one message per ``spin_once`` (the EventsExecutor: about 5 us of CPU
    per message more than a direct take, measured with 200 000 sensor_msgs/Imu between two
    processes: 13.4 vs 8.1 us); a replay chain takes 2.9 million messages per hour of 200 Hz data.
    The subscriptions live on a helper node ``<node>_intake`` that no executor spins (so nothing
    else takes their messages), in the same context (same DDS participant, same domain).  Topic
    names are resolved by the *owning* node (its remappings and namespace apply once); the helper
    node ignores the command-line arguments.  QoS, delivery and order are those of a normal
    subscription: only the way messages leave the reader changes.

    ``add(msg_type, topic, qos, callback)`` returns the resolved topic name; ``take(limit)`` calls
    ``callback(raw_bytes)`` for up to ``limit`` messages per topic and returns how many it took;
    ``wait(timeout_s)`` blocks until a message is available (or the timeout).  Other topics (end of
    stream, latched, low-rate) stay on the owning node and its executor.
    """

    def __init__(self, node):
        from rclpy.node import Node
        self.owner = node
        self.node = Node(f'{node.get_name()}_intake', namespace=node.get_namespace(), context=node.context,
                         cli_args=None, use_global_arguments=False, enable_rosout=False,
                         start_parameter_services=False)
        self._subs: list = []
        self._waitset = None

    def add(self, msg_type, topic: str, qos: QoSProfile, callback: Callable[[bytes], None]) -> str:
        name = self.owner.resolve_topic_name(topic)
        sub = self.node.create_subscription(msg_type, name, callback, qos, raw=True)
        self._subs.append((sub, sub.handle, msg_type, callback))
        self._waitset = None
        return sub.topic_name

    def subscription(self, topic: str):
        """The rclpy Subscription of a resolved topic name (for EosTracker.track, counts)."""
        for sub, *_ in self._subs:
            if sub.topic_name == topic:
                return sub
        raise KeyError(topic)

    def take(self, limit: int = 256) -> int:
        n = 0
        for _sub, h, msg_type, callback in self._subs:
            with h:
                for _ in range(limit):
                    got = h.take_message(msg_type, True)
                    if got is None:
                        break
                    callback(got[0])
                    n += 1
        return n

    def wait(self, timeout_s: float) -> None:
        if not self._subs:
            time.sleep(timeout_s)
            return
        if self._waitset is None:
            self._waitset = _rclpy_impl.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self.node.context.handle)
        ws = self._waitset
        ws.clear_entities()
        for _sub, h, _t, _cb in self._subs:
            ws.add_subscription(h)
        ws.wait(max(int(timeout_s * 1e9), 0))

    def destroy(self) -> None:
        self._subs.clear()
        self._waitset = None
        destroy_node(self.node)


class EosTracker:
    """Consumer side of the end-of-stream protocol.

    ``track(sub_or_topic)`` subscribes to ``<resolved topic>/eos``; call ``received(topic)`` for
    each data message (or let ``wrap`` do it).  A topic is complete once its eos arrived and at
    least that many messages were received; ``on_complete(topic)`` is called once, then.
    Needs the node to be spun (eos arrives through a subscription).
    """

    def __init__(self, node, on_complete: Callable[[str], None] | None = None):
        self.node = node
        self.on_complete = on_complete
        self._received: dict[str, int] = {}
        self._announced: dict[str, int] = {}
        self._done: set[str] = set()
        self._subs = {}

    def _name(self, sub_or_topic) -> str:
        if isinstance(sub_or_topic, str):
            return self.node.resolve_topic_name(sub_or_topic)
        return sub_or_topic.topic_name

    def track(self, sub_or_topic) -> str:
        """Start tracking a data topic (a Subscription, or a topic name); returns the resolved name."""
        from std_msgs.msg import UInt64
        name = self._name(sub_or_topic)
        if name in self._subs:
            return name
        self._received.setdefault(name, 0)
        self._subs[name] = self.node.create_subscription(
            UInt64, eos_topic(name), lambda m, n=name: self._on_eos(n, m.data), LATCHED_QOS)
        return name

    def wrap(self, topic: str, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """A subscription callback that counts the message, calls ``callback``, checks completion."""
        name = self._name(topic)

        def cb(msg):
            self._received[name] += 1
            callback(msg)
            self._check(name)
        return cb

    def received(self, topic: str, n: int = 1) -> None:
        name = topic if topic in self._received else self._name(topic)
        self._received[name] = self._received.get(name, 0) + n
        self._check(name)

    def _on_eos(self, name: str, count: int) -> None:
        if name in self._announced and self._announced[name] != count:
            self.node.get_logger().warning(
                f'{eos_topic(name)}: end-of-stream count changed {self._announced[name]} -> {count}')
        self._announced[name] = int(count)
        self._check(name)

    def _check(self, name: str) -> None:
        if name in self._done:
            return
        if self.is_complete(name):
            self._done.add(name)
            if self.on_complete is not None:
                self.on_complete(name)

    def count(self, topic: str) -> int:
        return self._received.get(topic if topic in self._received else self._name(topic), 0)

    def announced(self, topic: str) -> int | None:
        return self._announced.get(topic if topic in self._received else self._name(topic))

    def is_complete(self, topic: str) -> bool:
        name = topic if topic in self._received else self._name(topic)
        a = self._announced.get(name)
        return a is not None and self._received.get(name, 0) >= a

    def all_complete(self) -> bool:
        return bool(self._received) and all(self.is_complete(t) for t in self._received)

    def pending(self) -> str:
        """Human description of the incomplete topics (for progress logs)."""
        out = []
        for t in sorted(self._received):
            if not self.is_complete(t):
                a = self._announced.get(t)
                out.append(f'{t} {self._received[t]}/{"?" if a is None else a}')
        return ', '.join(out)

    def topics(self) -> list[str]:
        return sorted(self._received)


# ---------------------------------------------------------------------------------------------
# counts


class Counts:
    """Per-topic counts: received = processed + rejected (rejections carry a reason).

    Producers reading a source use ``received`` for what they read and ``processed`` for what they
    sent.  ``summary()`` is the one-line end-of-run report; ``as_dict()`` goes into summary files.
    """

    def __init__(self):
        self._recv: dict[str, int] = defaultdict(int)
        self._proc: dict[str, int] = defaultdict(int)
        self._rej: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self.skipped: dict[str, int] = defaultdict(int)   # not part of the run (e.g. unmapped topics)

    def received(self, topic: str, n: int = 1) -> None:
        self._recv[topic] += n

    def processed(self, topic: str, n: int = 1) -> None:
        self._proc[topic] += n

    def rejected(self, topic: str, reason: str, n: int = 1) -> None:
        self._rej[topic][reason] += n

    def skip(self, topic: str, n: int = 1) -> None:
        self.skipped[topic] += n

    def topics(self) -> list[str]:
        return sorted(set(self._recv) | set(self._proc) | set(self._rej))

    def n_received(self, topic: str) -> int:
        return self._recv.get(topic, 0)

    def n_processed(self, topic: str) -> int:
        return self._proc.get(topic, 0)

    def n_rejected(self, topic: str) -> int:
        return sum(self._rej.get(topic, {}).values())

    def inconsistent(self) -> list[str]:
        """Topics where received != processed + rejected (empty when the books balance)."""
        return [t for t in self.topics()
                if self.n_received(t) != self.n_processed(t) + self.n_rejected(t)]

    def as_dict(self) -> dict:
        return {
            'topics': {t: {'received': self.n_received(t), 'processed': self.n_processed(t),
                           'rejected': self.n_rejected(t),
                           'rejected_by_reason': dict(self._rej.get(t, {}))} for t in self.topics()},
            'skipped': dict(self.skipped),
        }

    def summary(self, received: str = 'received', processed: str = 'processed') -> str:
        parts = []
        for t in self.topics():
            s = f'{t}: {received} {self.n_received(t)}, {processed} {self.n_processed(t)}'
            if self.n_rejected(t):
                why = ', '.join(f'{r} {n}' for r, n in sorted(self._rej[t].items()))
                s += f', rejected {self.n_rejected(t)} ({why})'
            else:
                s += ', rejected 0'
            parts.append(s)
        if self.skipped:
            parts.append('skipped ' + ', '.join(f'{t} {n}' for t, n in sorted(self.skipped.items())))
        return '; '.join(parts)


# ---------------------------------------------------------------------------------------------
# node running


def ros_args_split(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split argv (without argv[0]) into (non-ROS args, ROS args incl. ``--ros-args`` blocks)."""
    user, ros = [], []
    in_ros = False
    for a in argv:
        if a == '--ros-args':
            in_ros = True
            ros.append(a)
        elif a == '--' and in_ros:
            in_ros = False
            ros.append(a)
        elif in_ros:
            ros.append(a)
        else:
            user.append(a)
    return user, ros


def _sigterm_to_interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def run_node(name: str, body: Callable[[], int | None], args: Sequence[str] | None = None,
             usage: str | None = None, errors: tuple[type[BaseException], ...] = ()) -> int:
    """Run ``body()`` inside rclpy with the project's exit conventions; returns the exit code.

    - ``--help``/``-h`` (outside ``--ros-args``) prints ``usage`` and returns 0 without starting ROS;
    - ``NodeError``, and the exception classes in ``errors`` (e.g. ``BagError``), print
      ``<name>: error: <one-line message>`` on stderr and return 1 (NodeError: its ``code``);
    - Ctrl-C / SIGTERM prints ``<name>: interrupted`` and returns 130, no traceback;
    - anything else is a bug: the traceback is kept.
    """
    argv = list(sys.argv[1:] if args is None else args)
    user, _ros = ros_args_split(argv)
    if '-h' in user or '--help' in user:
        print(usage or f'usage: {name} [--ros-args -p NAME:=VALUE ... | --params-file FILE]')
        return 0
    if user:
        print(f'{name}: error: unexpected arguments {user} (parameters go after --ros-args -p)',
              file=sys.stderr)
        return 2
    _PARAMS_FILES[:] = [_ros[i + 1] for i, a in enumerate(_ros[:-1]) if a == '--params-file']
    old_term = signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
    _PROCESS.update(name=name, transport=transport.apply_node_profile(), logged=False)
    try:
        rclpy.init(args=[name] + argv)
    except Exception as err:  # bad --ros-args
        print(f'{name}: error: {" ".join(str(err).split())}', file=sys.stderr)
        signal.signal(signal.SIGTERM, old_term)
        return 2
    code = 0
    try:
        try:
            rc = body()
        finally:                        # before any error line: that stays the last line
            _log_exit(name)
        code = 0 if rc is None else int(rc)
    except NodeError as err:
        print(f'{name}: error: {err}', file=sys.stderr)
        code = err.code
    except (KeyboardInterrupt, ExternalShutdownException):
        print(f'{name}: interrupted', file=sys.stderr)
        code = 130
    except Exception as err:
        if isinstance(err, errors):
            print(f'{name}: error: {" ".join(str(err).split())}', file=sys.stderr)
            code = 1
        elif not rclpy.ok():   # context shut down by a signal during a ROS call
            print(f'{name}: interrupted', file=sys.stderr)
            code = 130
        else:
            raise
    finally:
        with bounded_teardown(name, 'rclpy shutdown', code):
            try:
                rclpy.try_shutdown()
            except Exception:  # noqa: BLE001
                pass
        signal.signal(signal.SIGTERM, old_term)
    return code


#: how long a node's teardown (destroying the node, shutting rclpy down) may take: by then every
#: message is delivered and acknowledged and every file written, so a teardown still running
#: after this is a deadlock in the middleware (seen once: a player that had logged "done" never
#: exited) and the process leaves with the status it had
TEARDOWN_TIMEOUT_S = 30.0


class bounded_teardown:
    """``with bounded_teardown(name, what):`` -- if the block has not returned after
    ``timeout_s``, print ``<name>: warning: <what> did not return within T s ...`` on stderr and end
    the process (``os._exit``) with ``code`` (default 0), or 1 when an exception is on its way out
    (the block runs in a ``finally``)."""

    def __init__(self, name: str, what: str, code: int = 0, timeout_s: float | None = None):
        self.name, self.what = name, what
        self.code = 1 if sys.exc_info()[0] is not None else int(code)
        self.timeout_s = TEARDOWN_TIMEOUT_S if timeout_s is None else float(timeout_s)
        self._timer = None

    def _fire(self):
        try:
            sys.stdout.flush()
        except Exception:  # noqa: BLE001
            pass
        try:
            print(f'{self.name}: warning: {self.what} did not return within {self.timeout_s:g} s (a '
                  f'middleware teardown deadlock; the work was done): exiting with status {self.code}',
                  file=sys.stderr, flush=True)
        finally:
            os._exit(self.code)

    def __enter__(self):
        self._timer = threading.Timer(self.timeout_s, self._fire)
        self._timer.daemon = True
        self._timer.start()
        return self

    def __exit__(self, *exc):
        self._timer.cancel()
        return False


def destroy_node(node, name: str | None = None) -> None:
    """``node.destroy_node()`` within :class:`bounded_teardown` (the nodes' last step)."""
    with bounded_teardown(name or node.get_name(), 'destroying the node'):
        node.destroy_node()


#: the ``--params-file`` arguments of the node run by :func:`run_node` (named in error messages)
_PARAMS_FILES: list[str] = []


def _log_exit(name: str) -> None:
    """The memory at exit of a node that started (logged its start line), next to its summary."""
    if _PROCESS['logged']:
        m = memory()
        rclpy.logging.get_logger(name).info(
            f'memory at exit: RSS {m["rss_mb"]:.1f} MB, peak {m["peak_rss_mb"]:.1f} MB')


def make_executor(context=None):
    """The fast executor for lossless high-rate topics (``rclpy.experimental.EventsExecutor``).
    The first call in a node process logs the transport line and the RSS (the node has started:
    its parameters were accepted)."""
    from rclpy.experimental import EventsExecutor
    _log_start()
    return EventsExecutor(context=context)


def _log_start() -> None:
    """Once per node process (started by run_node), when it is past its parameter checks (its
    first executor or its first wait for subscribers): the transport line and the RSS."""
    if _PROCESS['name'] and not _PROCESS['logged']:
        _PROCESS['logged'] = True
        m = memory()
        rclpy.logging.get_logger(_PROCESS['name']).info(
            f'{_PROCESS["transport"]}; memory at start: RSS {m["rss_mb"]:.1f} MB')


def memory() -> dict:
    """This process's resident memory: ``rss_mb`` now and ``peak_rss_mb`` (Linux /proc/self/status
    VmRSS / VmHWM; elsewhere the peak from getrusage for both)."""
    out = {}
    try:
        with open('/proc/self/status', encoding='ascii') as fh:
            for line in fh:
                if line.startswith(('VmRSS:', 'VmHWM:')):
                    out['rss_mb' if line.startswith('VmRSS') else 'peak_rss_mb'] = int(line.split()[1]) / 1024.0
    except OSError:
        pass
    if len(out) < 2:
        import resource
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        out.setdefault('peak_rss_mb', peak)
        out.setdefault('rss_mb', peak)
    return {k: round(v, 1) for k, v in out.items()}


class Housekeeper:
    """``spin_once(0)`` of an executor at most every ``period_s`` (or when forced): the low-rate
    topics (end of stream, GNSS, datum) of a node whose data streams come through
    :class:`RawIntake`.  An EventsExecutor's ``spin_once(timeout_sec=0)`` with nothing to do costs
    about 110 us of wall time and 24 us of CPU here: once per taken batch it was a tenth of a
    replay's EKF node."""

    def __init__(self, executor, period_s: float = 0.005):
        self.ex = executor
        self.period = float(period_s)
        self._next = 0.0

    def __call__(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now >= self._next:
            self.ex.spin_once(timeout_sec=0.0)
            self._next = now + self.period


def spin_until(node, done: Callable[[], bool], executor=None, timeout_s: float | None = None,
               period_s: float = 0.2, on_tick: Callable[[], None] | None = None) -> bool:
    """Spin ``node`` until ``done()``; ``on_tick`` runs between spins.  Returns done().

    Without ``executor`` an EventsExecutor is made for the node's context (and removed after);
    a given ``executor`` must already have the node added.
    """
    ex = executor or make_executor(node.context)
    if executor is None:
        ex.add_node(node)
    t0 = time.monotonic()
    try:
        while not done():
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                break
            ex.spin_once(timeout_sec=period_s)
            if on_tick is not None:
                on_tick()
        return done()
    finally:
        if executor is None:
            ex.remove_node(node)
            ex.shutdown()


def declare_parameters(node, spec: dict[str, tuple[Any, str]], error_code: int = 1,
                       all_declared: bool = True) -> dict[str, Any]:
    """Declare parameters ``{name: (default, description)}`` and return their values.

    A default of ``None`` declares a dynamically typed parameter (read as whatever was given,
    ``None`` when unset).  A float parameter also accepts an integer (``-p rate:=1``).  Values of
    the wrong type raise NodeError naming the parameter (exit code ``error_code``).

    With ``all_declared`` (default: ``spec`` holds all the node's parameters), a value given for a
    parameter the node does not declare (a key of its ``--params-file``, for this node or ``/**``,
    or a ``-p``) raises NodeError with exit code 2 naming it and the nearest declared one: rclpy
    itself ignores such overrides without a word, so a typo (``leverarm``) would silently run with
    the default.  rclpy's own parameters (``use_sim_time``, ...) and ``qos_overrides.*`` count as
    declared.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, ParameterUninitializedException
    out = {}
    for pname, (default, desc) in spec.items():
        is_float = isinstance(default, float)
        dynamic = default is None or is_float
        try:
            node.declare_parameter(pname, default,
                                   ParameterDescriptor(description=desc, dynamic_typing=dynamic))
            value = node.get_parameter(pname).value
        except InvalidParameterTypeException as err:
            raise NodeError(f'parameter {pname}: {" ".join(str(err).split())}', error_code) from None
        except ParameterUninitializedException:
            value = None
        if is_float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise NodeError(f'parameter {pname}: expected a number, got {value!r}', error_code)
            value = float(value)
        out[pname] = value
    if all_declared:
        _check_overrides(node, spec)
    return out


def _check_overrides(node, spec) -> None:
    # rclpy keeps the parameter values of --params-file (node and /** sections) and -p here; it has
    # no public accessor, and declares none of them unless asked (automatically_declare_...)
    given = getattr(node, '_parameter_overrides', None) or {}
    extra = [n for n in given if not node.has_parameter(n) and not n.startswith('qos_overrides.')]
    if extra:
        where = ', '.join(f'--params-file {f}' for f in _PARAMS_FILES) + ' or -p' if _PARAMS_FILES else '-p'
        valid = [n for n in spec] + [n for n in ('use_sim_time',) if node.has_parameter(n)]
        raise NodeError(f'{unknown_key_message(extra[0], valid, "parameter")} for node {node.get_name()} '
                        f'(given with {where})', 2)


def outcome(err: BaseException | None) -> tuple[str, str | None]:
    """``(status, message)`` of a node summary: ``('ok', None)``, or ``('failed', one line)`` for the
    exception that ended the node (``'interrupted'`` for Ctrl-C / SIGTERM)."""
    if err is None:
        return 'ok', None
    if isinstance(err, (KeyboardInterrupt, ExternalShutdownException)):
        return 'failed', 'interrupted'
    return 'failed', ' '.join(str(err).split()) or type(err).__name__


def write_summary(path, doc: dict) -> None:
    """Write a node summary ``doc`` as JSON to ``path`` atomically (``path + '.tmp'``, then
    ``os.replace``).  Raises OSError."""
    tmp = f'{path}.tmp'
    with open(tmp, 'w', encoding='utf-8') as fh:
        json.dump(doc, fh, indent=1)
        fh.write('\n')
    os.replace(tmp, path)
