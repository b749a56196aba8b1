"""player_node: replay a bag into the contract topics, lossless, in log-time order.

    scripts/ros2run graft_imu player_node --ros-args -p bag:=bags/demo [-p rate:=0.0] ...

Outputs (each remappable with ``--ros-args -r``): ``/imu/reference`` (sensor_msgs/Imu),
``/gnss/fix`` (sensor_msgs/NavSatFix), ``/reference/odometry`` (nav_msgs/Odometry), their
``<topic>/eos`` markers (std_msgs/UInt64, latched), the latched ``/datum``, the bag's static
transforms on the latched ``/tf_static`` (tf2_msgs/TFMessage, merged into one message as tf2's
static broadcaster sends them) and, with
``clock:=true``, ``/clock``.  See ``USAGE`` for the parameters and the rules.

What to publish is decided by ``graft_imu.playback.plan_playback`` (pure, on ``bagio``) before
anything is published; this module is the ROS part.
"""
from __future__ import annotations

import os
import sys
import time

from gnss_ins_ekf import contract
from graft_imu.bagio import BagError, BagReader
from graft_imu.playback import CONTRACT, DATUM_TOPIC, PARAMS, PlanError, plan_playback

NODE_NAME = 'player'

USAGE = """\
usage: player_node --ros-args -p bag:=PATH [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]

Replays a bag (ROS 2 directory with metadata.yaml in MCAP or sqlite3 storage, a bare .mcap/.db3
file, or a ROS 1 .bag converted on the fly) into /imu/reference, /gnss/fix, /reference/odometry
(RELIABLE + KEEP_ALL, log-time order), then <topic>/eos (std_msgs/UInt64 message count,
TRANSIENT_LOCAL), announces the datum on the latched /datum and the bag's /tf_static (merged,
latched), and exits 0 once every subscriber
acknowledged.  Raw CDR bytes are published as stored (no decoding).

parameters:
  bag                 path of the bag (required)
  rate                0 = as fast as the subscribers take it, lossless (default); 1.0 = real time,
                      r = r x real time (paced on the bag log time)
  clock               publish rosgraph_msgs/Clock on /clock for use_sim_time nodes (default false)
  clock_period        bag-time interval between /clock messages [s] (default 0.01); a last
                      /clock carries the stamp of the last message replayed
  imu_topic           bag topic of sensor_msgs/Imu          (empty = auto: the only Imu topic,
                      or /imu/reference when there are several)
  gnss_topic          bag topic of sensor_msgs/NavSatFix    (empty = auto, as above with
                      /gnss/fix; 'none' = do not replay GNSS)
  reference_topic     bag topic of nav_msgs/Odometry        (empty = auto: /reference/odometry,
                      else the only Odometry topic whose frame_id is 'map'; 'none' = off)
  datum_topic         bag topic holding the datum NavSatFix (default /datum)
  start, end          window as offsets [s] from the first message of the bag (end 0 = to the end)
  datum               [lat_deg, lon_deg, h_m]; default: the bag's datum topic, else the first valid
                      GNSS fix (a reference topic without datum is an error: its ENU needs it)
  min_subscribers     subscriptions each output topic must have before publishing (default 1);
                      per topic: min_subscribers_imu / _gnss / _reference (-1 = use the default).
                      Topics without messages in the bag are not waited for.
  wait_timeout        give up waiting for subscribers after this many seconds (0 = forever)
  ack_timeout         give up waiting for acknowledgements after this many seconds (0 = forever)
  eos_wait            at the end, wait up to this many seconds until every data subscriber's eos
                      subscription (and, when GNSS or reference have subscribers, a /datum
                      subscription) matched: latched messages reach only subscriptions matched
                      while the player lives (default 30)
  min_subscribers_datum  /datum subscriptions to wait for (bounded by eos_wait) before the end of
                      stream, counted as they match (one that took the datum and left counts); -1 = one when GNSS or reference have subscribers (default).  Set it to
                      the number of datum consumers (e.g. EKF + analyzer = 2) when one of them reads
                      no GNSS or reference itself: else it may match after the player exited
  allow_backwards     header stamps going backwards within a topic are a fatal error found before
                      publishing anything (default); true = warn with topic and index and go on
  progress_period     seconds between progress log lines (default 5)
  summary_file        JSON file written at exit, also on failure ('' = off, default):
                      {node, read, published {topic: count}, status ok | failed, message}
"""


# ---------------------------------------------------------------------------------------------
# node


def _play(args) -> int | None:
    from rclpy.node import Node
    from gnss_ins_ekf import rosio

    node = Node(NODE_NAME)
    log = node.get_logger()
    books = {'read': 0, 'streams': {}}           # what the summary file reports
    p: dict = {}
    failure = None
    try:
        p = rosio.declare_parameters(node, PARAMS)
        if not p['bag']:
            raise rosio.NodeError('parameter bag is required (-p bag:=PATH)', code=2)
        sf = p['summary_file']
        if sf and not os.path.isdir(os.path.dirname(os.path.abspath(sf))):
            p['summary_file'] = ''
            raise rosio.NodeError(f'parameter summary_file: {sf}: directory does not exist', code=2)
        try:
            reader = BagReader(p['bag'])
            try:
                return _run(node, log, rosio, reader, p, books)
            finally:
                with rosio.bounded_teardown('player_node', 'closing the bag'):
                    reader.close()
        except PlanError as err:
            raise rosio.NodeError(str(err)) from None
    except BaseException as err:
        failure = err
        raise
    finally:
        try:
            if p.get('summary_file'):       # before the node goes (its teardown is DDS's)
                status, message = rosio.outcome(failure)
                doc = {'node': 'player', 'read': books['read'],
                       'published': {sp.topic: sp.count for sp in books['streams'].values()},
                       'status': status, 'message': message}
                try:
                    rosio.write_summary(p['summary_file'], doc)
                except OSError as err:
                    text = f'{p["summary_file"]}: cannot write the summary file: {err.strerror or err}'
                    if failure is None:
                        raise rosio.NodeError(text) from None
                    print(f'player_node: error: {text}', file=sys.stderr, flush=True)
        finally:
            rosio.destroy_node(node)


def _run(node, log, rosio, reader: BagReader, p: dict, books: dict) -> int:
    t_plan = time.monotonic()
    plan = plan_playback(reader, p)
    books['read'] = plan.total
    log.info(f'bag {plan.bag}: {reader.description}, {plan.total} messages to replay in '
             f'{((plan.last_ns - plan.first_ns) * 1e-9):.3f} s of bag time '
             f'(checked in {time.monotonic() - t_plan:.2f} s)')
    for note in plan.notes:
        if 'truncated' in note:
            log.warning(note)
        else:
            log.info(note)
    for topic, k, back in plan.backwards[:10]:
        log.warning(f'topic {topic}: header stamp goes backwards at index {k} by {back:.9f} s')
    if len(plan.backwards) > 10:
        log.warning(f'... {len(plan.backwards)} backwards stamps in total')

    # publishers
    from sensor_msgs.msg import NavSatFix
    streams: dict[str, rosio.StreamPublisher] = books['streams']     # role -> stream
    by_bag_topic: dict[str, rosio.StreamPublisher] = {}
    for role, (msgtype, out_topic) in CONTRACT.items():
        bag_topic = plan.roles[role]
        n = plan.counts.get(bag_topic, 0) if bag_topic else 0
        own = p[f'min_subscribers_{role}']
        need = (own if own >= 0 else p['min_subscribers']) if n else 0
        sp = rosio.StreamPublisher(node, rosio.message_class(msgtype), out_topic, rosio.DATA_QOS, need)
        streams[role] = sp
        if bag_topic:
            by_bag_topic[bag_topic] = sp
            log.info(f'{bag_topic} [{msgtype}] -> {sp.topic}: {n} messages')
        else:
            log.info(f'{sp.topic}: no messages in the bag')
    # /datum readers counted as they match, also one that took the datum and left already (a
    # poll of the current count misses a reader that lives a few ms: seen on a loaded machine)
    from rclpy.event_handler import PublisherEventCallbacks
    datum_matched = [0]

    def on_datum_matched(info):
        datum_matched[0] = max(datum_matched[0], info.total_count)
    datum_pub = node.create_publisher(NavSatFix, DATUM_TOPIC, rosio.LATCHED_QOS,
                                      event_callbacks=PublisherEventCallbacks(matched=on_datum_matched))
    datum_msg = plan.datum_raw if plan.datum_raw is not None else rosio.make_datum_msg(
        *plan.datum, stamp_ns=plan.first_ns or 0)
    datum_pub.publish(datum_msg)
    log.info(f'datum ({plan.datum[0]:.9f}, {plan.datum[1]:.9f}, {plan.datum[2]:.3f}) from '
             f'{plan.datum_source}, announced on {datum_pub.topic_name}')
    latched = [datum_pub]
    if plan.tf_static:
        # the bag's static transforms as one TFMessage, latched (tf2's StaticTransformBroadcaster)
        from geometry_msgs.msg import TransformStamped
        from tf2_msgs.msg import TFMessage
        tf_pub = node.create_publisher(TFMessage, contract.TF_STATIC, rosio.LATCHED_QOS)
        msg = TFMessage()
        for s in plan.tf_static:
            t = TransformStamped()
            t.header.stamp = rosio.ns_to_stamp(plan.first_ns or 0)
            t.header.frame_id, t.child_frame_id = s.parent, s.child
            t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = s.translation
            (t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
             t.transform.rotation.w) = s.rotation
            msg.transforms.append(t)
        tf_pub.publish(msg)
        latched.append(tf_pub)
        log.info(f'{len(msg.transforms)} static transform(s) announced on {tf_pub.topic_name}')
    clock_pub = None
    if p['clock']:
        from rosgraph_msgs.msg import Clock
        clock_pub = node.create_publisher(Clock, contract.CLOCK, rosio.CLOCK_QOS)
        clock_pub.publish(Clock(clock=rosio.ns_to_stamp(plan.first_ns)))
    for role, sp in streams.items():  # empty streams end at once (consumers learn it early)
        if not plan.counts.get(plan.roles[role] or '', 0):
            sp.announce_end()

    waited = rosio.wait_for_subscribers(node, streams.values(), p['wait_timeout'],
                                        log_period_s=max(p['progress_period'], 1.0))
    log.info(f'subscribers matched after {waited:.2f} s; publishing at '
             f'{"full speed (lossless)" if p["rate"] == 0 else str(p["rate"]) + " x real time"}')

    # replay
    rate = float(p['rate'])
    clock_ns = round(p['clock_period'] * 1e9)
    total = plan.total
    sent = 0
    period = max(float(p['progress_period']), 0.1)
    t_start = time.monotonic()
    next_log = t_start + period
    last_sent, last_t = 0, t_start
    first_ns = plan.first_ns
    next_clock = first_ns + clock_ns
    clock_last = t_last = first_ns
    if clock_pub is not None:
        from rosgraph_msgs.msg import Clock
    try:
        for topic, _msgtype, t, raw in reader.messages(list(by_bag_topic), plan.start_ns, plan.stop_ns):
            if rate > 0:
                delay = t_start + (t - first_ns) * 1e-9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if clock_pub is not None and t >= next_clock:
                clock_pub.publish(Clock(clock=rosio.ns_to_stamp(t)))
                next_clock, clock_last = t + clock_ns, t
            by_bag_topic[topic].publish(raw)
            sent += 1
            t_last = t
            if rate > 0 or not sent & 255:
                now = time.monotonic()
                if now >= next_log:
                    log.info(f'{sent}/{total} ({100.0 * sent / total:.1f} %), '
                             f'{(sent - last_sent) / (now - last_t):.0f} msg/s, '
                             f'bag time {(t - first_ns) * 1e-9:.1f} s')
                    last_sent, last_t, next_log = sent, now, now + period
    except BaseException as err:
        if isinstance(err, KeyboardInterrupt) or not node.context.ok():   # Ctrl-C / SIGTERM
            log.warning(f'interrupted after {sent}/{total} messages: no end-of-stream marker sent')
        raise
    if clock_pub is not None and t_last > clock_last:     # sim time reaches the last message
        clock_pub.publish(Clock(clock=rosio.ns_to_stamp(t_last)))
    t_pub = time.monotonic() - t_start

    # end of stream.  Latched data (eos, /datum) reaches only subscriptions matched while the
    # player lives: first let every data subscriber's eos subscription match, and a /datum
    # subscription when GNSS or reference have subscribers (normally long done; bounded by
    # eos_wait for consumers that track neither), then announce and wait for all acknowledgements.
    def unmatched():
        out = [rosio.eos_topic(sp.topic) for sp in streams.values()
               if sp.eos_subscription_count() < sp.subscription_count()]
        geo = (streams['gnss'], streams['reference'])      # their consumers need the datum
        need = int(p['min_subscribers_datum'])
        if need < 0:
            need = 1 if any(sp.subscription_count() for sp in geo) else 0
        if max(datum_matched[0], datum_pub.get_subscription_count()) < need:
            out.append(datum_pub.topic_name)
        return out
    # spinning delivers the /datum match events
    if not rosio.spin_until(node, lambda: not unmatched(), timeout_s=max(float(p['eos_wait']), 0.0),
                            period_s=0.02):
        log.warning(f'after {p["eos_wait"]:g} s still no subscription on {", ".join(unmatched())} '
                    'for every data subscriber: those consumers will not see it')
    for sp in streams.values():
        if not sp.finished:
            sp.announce_end()
    ack_timeout = float(p['ack_timeout']) or None
    ok = all([sp.wait_acked(ack_timeout) for sp in streams.values()])
    ok = rosio.wait_acked(latched + ([clock_pub] if clock_pub is not None else []), ack_timeout) and ok
    t_all = time.monotonic() - t_start
    counts = rosio.Counts()
    for bag_topic, sp in by_bag_topic.items():
        counts.received(bag_topic, plan.counts[bag_topic])
        counts.processed(bag_topic, sp.count)
        if plan.counts[bag_topic] != sp.count:
            counts.rejected(bag_topic, 'not read on replay', plan.counts[bag_topic] - sp.count)
    for t, n in plan.skipped.items():
        counts.skip(t, n)
    out = ', '.join(f'{sp.topic} {sp.count}' for sp in streams.values())
    log.info(f'done: read {plan.total}, published {out}; {counts.summary("read", "published")}; '
             f'{sent / t_pub if t_pub > 0 else 0:.0f} msg/s over {t_pub:.2f} s '
             f'({t_all:.2f} s incl. acknowledgements); '
             f'writes retried on a full history: {sum(sp.blocked for sp in streams.values())}')
    if plan.truncation:
        log.warning(plan.truncation)
    if sent != plan.total:
        raise rosio.NodeError(f'{plan.bag}: read {sent} messages on replay but {plan.total} in the check pass')
    if not ok:
        raise rosio.NodeError(f'timed out after {ack_timeout:g} s waiting for acknowledgements')
    return 0


def main(args=None) -> int:
    from gnss_ins_ekf import rosio
    return rosio.run_node('player_node', lambda: _play(args), args, USAGE, errors=(BagError, PlanError))


if __name__ == '__main__':
    sys.exit(main())
