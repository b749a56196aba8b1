"""player_node: replay a bag into the contract topics, lossless, in log-time order.

    scripts/ros2run graft_imu player_node --ros-args -p bag:=bags/demo [-p rate:=0.0] ...

Outputs (each remappable with ``--ros-args -r``): ``/imu/reference`` (sensor_msgs/Imu),
``/gnss/fix`` (sensor_msgs/NavSatFix), ``/reference/odometry`` (nav_msgs/Odometry), their
``<topic>/eos`` markers (std_msgs/UInt64, latched), the latched ``/datum`` and, with
``clock:=true``, ``/clock``.  See ``USAGE`` for the parameters and the rules.

The planning part (``plan_playback``) is pure Python on ``bagio`` (no rclpy import) and is what
decides every error before anything is published.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Any

from graft_imu.bagio import IMU, NAVSATFIX, ODOMETRY, BagError, BagReader

NODE_NAME = 'player'
CONTRACT = {  # role -> (message type, output topic)
    'imu': (IMU, '/imu/reference'),
    'gnss': (NAVSATFIX, '/gnss/fix'),
    'reference': (ODOMETRY, '/reference/odometry'),
}
REFERENCE_FRAME = 'map'
DATUM_TOPIC = '/datum'

USAGE = """\
usage: player_node --ros-args -p bag:=PATH [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]

Replays a bag (ROS 2 directory with metadata.yaml in MCAP or sqlite3 storage, a bare .mcap/.db3
file, or a ROS 1 .bag converted on the fly) into /imu/reference, /gnss/fix, /reference/odometry
(RELIABLE + KEEP_ALL, log-time order), then <topic>/eos (std_msgs/UInt64 message count,
TRANSIENT_LOCAL), announces the datum on the latched /datum and exits 0 once every subscriber
acknowledged.  Raw CDR bytes are published as stored (no decoding).

parameters:
  bag                 path of the bag (required)
  rate                0 = as fast as the subscribers take it, lossless (default); 1.0 = real time,
                      r = r x real time (paced on the bag log time)
  clock               publish rosgraph_msgs/Clock on /clock for use_sim_time nodes (default false)
  clock_period        bag-time interval between /clock messages [s] (default 0.01)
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
                      stream; -1 = one when GNSS or reference have subscribers (default).  Set it to
                      the number of datum consumers (e.g. EKF + analyzer = 2) when one of them reads
                      no GNSS or reference itself: else it may match after the player exited
  allow_backwards     header stamps going backwards within a topic are a fatal error found before
                      publishing anything (default); true = warn with topic and index and go on
  progress_period     seconds between progress log lines (default 5)
"""

PARAMS: dict[str, tuple[Any, str]] = {
    'bag': ('', 'path of the bag'),
    'rate': (0.0, '0 = as fast as possible while lossless; 1.0 = real time'),
    'clock': (False, 'publish /clock'),
    'clock_period': (0.01, 'bag-time interval between /clock messages [s]'),
    'imu_topic': ('', 'bag topic of the IMU (empty = auto-detect)'),
    'gnss_topic': ('', "bag topic of the GNSS fixes (empty = auto-detect, 'none' = off)"),
    'reference_topic': ('', "bag topic of the reference odometry (empty = auto-detect, 'none' = off)"),
    'datum_topic': (DATUM_TOPIC, 'bag topic of the datum NavSatFix'),
    'start': (0.0, 'window start, offset from the first message [s]'),
    'end': (0.0, 'window end, offset from the first message [s] (0 = to the end)'),
    'datum': (None, '[lat_deg, lon_deg, h_m] (default: from the bag)'),
    'min_subscribers': (1, 'subscriptions required per output topic before publishing'),
    'min_subscribers_imu': (-1, 'override for /imu/reference (-1 = min_subscribers)'),
    'min_subscribers_gnss': (-1, 'override for /gnss/fix (-1 = min_subscribers)'),
    'min_subscribers_reference': (-1, 'override for /reference/odometry (-1 = min_subscribers)'),
    'wait_timeout': (0.0, 'seconds to wait for subscribers (0 = forever)'),
    'ack_timeout': (0.0, 'seconds to wait for acknowledgements (0 = forever)'),
    'eos_wait': (30.0, 'seconds to wait for eos and /datum subscriptions to match at the end'),
    'min_subscribers_datum': (-1, '/datum subscriptions to wait for at the end (-1 = one when GNSS or reference are read)'),
    'allow_backwards': (False, 'header stamps going backwards: warn instead of failing'),
    'progress_period': (5.0, 'seconds between progress log lines'),
}


class PlanError(Exception):
    """Bad input found while planning (one-line message naming the file/topic)."""


@dataclasses.dataclass
class Plan:
    bag: str
    roles: dict[str, str | None]            # role -> bag topic (None = not replayed)
    msgtypes: dict[str, str]                # bag topic -> type
    start_ns: int | None                    # absolute log-time window [start, stop)
    stop_ns: int | None
    counts: dict[str, int]                  # bag topic -> messages in the window
    first_ns: int | None                    # first/last log time in the window
    last_ns: int | None
    datum: tuple[float, float, float]
    datum_source: str
    datum_raw: bytes | None                 # the bag's own datum message, republished as is
    skipped: dict[str, int]                 # unmapped bag topics -> count (whole bag)
    notes: list[str]                        # things to log once (unmapped topics, ...)
    backwards: list[tuple[str, int, float]]  # (topic, index, seconds back) when allowed
    truncation: str | None

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def parse_datum(value) -> tuple[float, float, float] | None:
    """``datum`` parameter -> (lat, lon, h) or None when unset; raises PlanError when invalid."""
    if value is None or value == '' or (isinstance(value, (list, tuple)) and len(value) == 0):
        return None
    if isinstance(value, str):
        items = value.replace('[', ' ').replace(']', ' ').replace(',', ' ').split()
    else:
        items = list(value)
    try:
        lat, lon, h = (float(x) for x in items)
    except (TypeError, ValueError):
        raise PlanError(f'parameter datum: expected [lat_deg, lon_deg, h_m], got {value!r}') from None
    if not all(math.isfinite(x) for x in (lat, lon, h)) or abs(lat) > 90 or abs(lon) > 180:
        raise PlanError(f'parameter datum: [{lat}, {lon}, {h}] is not a valid WGS-84 position')
    return lat, lon, h


def _listing(reader: BagReader) -> str:
    return ', '.join(f'{t} [{i.msgtype}]' for t, i in sorted(reader.topics.items())) or 'none'


def _explicit(reader: BagReader, role: str, topic: str) -> str:
    msgtype = CONTRACT[role][0]
    info = reader.topics.get(topic)
    if info is None:
        raise PlanError(f'{reader.path}: {role}_topic {topic} is not in the bag (topics: {_listing(reader)})')
    if info.msgtype != msgtype:
        what = 'unknown message type' if not info.known else 'message type'
        raise PlanError(f'{reader.path}: topic {topic} has {what} {info.msgtype}, '
                        f'expected {msgtype} for {role}_topic')
    if not info.known:
        raise PlanError(f'{reader.path}: topic {topic}: {info.note}')
    return topic


def _first_frame_id(reader: BagReader, topic: str) -> str | None:
    for _t, msgtype, _ts, raw in reader.messages([topic]):
        return reader.decode(msgtype, raw).header.frame_id
    return None


def _resolve_roles(reader: BagReader, p: dict, notes: list[str]) -> dict[str, str | None]:
    roles: dict[str, str | None] = {}
    datum_topic = p['datum_topic']
    for role in ('imu', 'gnss', 'reference'):
        msgtype, contract_topic = CONTRACT[role]
        given = (p.get(f'{role}_topic') or '').strip()
        if given.lower() == 'none':
            if role == 'imu':
                raise PlanError(f'{reader.path}: imu_topic cannot be none: the IMU is what is replayed')
            roles[role] = None
            continue
        if given:
            roles[role] = _explicit(reader, role, given)
            continue
        cands = [t for t in reader.topics_of_type(msgtype) if t != datum_topic and reader.topics[t].known]
        if role == 'reference' and contract_topic not in cands:
            in_map, others = [], []
            for t in cands:
                fid = _first_frame_id(reader, t)
                (in_map if fid == REFERENCE_FRAME else others).append((t, fid))
            for t, fid in others:
                notes.append(f'{t} ({msgtype}, frame {fid!r}) is not taken as the reference '
                             f"(frame is not {REFERENCE_FRAME!r}); set reference_topic:={t} to use it")
            cands = [t for t, _ in in_map]
        if contract_topic in cands:
            roles[role] = contract_topic
        elif len(cands) == 1:
            roles[role] = cands[0]
        elif not cands:
            if role == 'imu':
                unknown = [t for t in reader.topics_of_type(msgtype) if not reader.topics[t].known]
                why = f' ({reader.topics[unknown[0]].note})' if unknown else ''
                raise PlanError(f'{reader.path}: no IMU topic ({IMU}) in the bag{why}; '
                                f'topics: {_listing(reader)}; set imu_topic')
            roles[role] = None
        else:
            raise PlanError(f'{reader.path}: several {msgtype} topics ({", ".join(cands)}); '
                            f'choose one with {role}_topic')
    return roles


def plan_playback(reader: BagReader, p: dict) -> Plan:
    """Check the input and decide what to publish.  Raises PlanError/BagError (one line)."""
    full = {k: v[0] for k, v in PARAMS.items()}
    full.update(p)
    p = full
    if p['rate'] < 0 or not math.isfinite(p['rate']):
        raise PlanError(f'parameter rate must be >= 0, got {p["rate"]}')
    if p['start'] < 0 or p['end'] < 0 or (p['end'] and p['end'] <= p['start']):
        raise PlanError(f'parameters start/end: need 0 <= start < end (or end 0), got {p["start"]}/{p["end"]}')
    if p['clock_period'] <= 0:
        raise PlanError('parameter clock_period must be > 0')
    datum = parse_datum(p['datum'])
    notes: list[str] = []
    if reader.truncation is not None:
        notes.append(reader.truncation.describe())
    roles = _resolve_roles(reader, p, notes)
    mapped = [t for t in roles.values() if t]
    datum_topic = p['datum_topic'] if p['datum_topic'] in reader.topics else None
    skipped = {t: i.count for t, i in reader.topics.items() if t not in mapped and t != datum_topic}
    for t in sorted(skipped):
        i = reader.topics[t]
        why = f'; {i.note}' if i.note else ''
        notes.append(f'not replayed: {t} [{i.msgtype}] {i.count} messages{why}')
    if reader.start_ns is None:
        raise PlanError(f'{reader.path}: the bag has no messages')
    t0 = reader.start_ns
    start_ns = t0 + round(p['start'] * 1e9) if p['start'] else None
    stop_ns = t0 + round(p['end'] * 1e9) + 1 if p['end'] else None

    # pre-pass: counts, header stamps monotonic per topic, first valid GNSS fix
    counts = {t: 0 for t in mapped}
    last = {t: None for t in mapped}
    stampers = {t: reader.stamp_reader(reader.topics[t].msgtype) for t in mapped}
    backwards: list[tuple[str, int, float]] = []
    first_fix = None
    first_ns = last_ns = None
    gnss = roles['gnss']
    for topic, msgtype, t, raw in reader.messages(mapped, start_ns, stop_ns):
        if first_ns is None:
            first_ns = t
        last_ns = t
        k = counts[topic]
        counts[topic] = k + 1
        st = stampers[topic]
        if st is not None:
            s = st(raw)
            prev = last[topic]
            if prev is not None and s < prev:
                if not p['allow_backwards']:
                    raise PlanError(
                        f'{reader.path}: topic {topic}: header stamp goes backwards at index {k} '
                        f'(log time {t} ns): {s} ns < previous {prev} ns (by {(prev - s) * 1e-9:.9f} s); '
                        'set allow_backwards:=true to replay anyway')
                backwards.append((topic, k, (prev - s) * 1e-9))
            last[topic] = s
        if topic == gnss and first_fix is None and datum is None:
            m = reader.decode(msgtype, raw)
            if (m.status.status >= 0 and all(math.isfinite(x) for x in (m.latitude, m.longitude, m.altitude))
                    and abs(m.latitude) <= 90 and abs(m.longitude) <= 180):
                first_fix = (m.latitude, m.longitude, m.altitude, t)
    imu = roles['imu']
    if not counts[imu]:
        raise PlanError(f'{reader.path}: topic {imu}: no IMU messages in the window '
                        f'start={p["start"]} s end={p["end"]} s')

    # datum
    datum_raw = None
    if datum is not None:
        source = 'parameter datum'
    elif datum_topic is not None:
        info = reader.topics[datum_topic]
        if info.msgtype != NAVSATFIX:
            raise PlanError(f'{reader.path}: datum topic {datum_topic} has type {info.msgtype}, '
                            f'expected {NAVSATFIX}')
        for _t, msgtype, _ts, raw in reader.messages([datum_topic]):
            m = reader.decode(msgtype, raw)
            datum = (m.latitude, m.longitude, m.altitude)
            datum_raw = bytes(raw)
            break
        if datum is None:
            raise PlanError(f'{reader.path}: datum topic {datum_topic} has no message; set datum')
        try:
            parse_datum(list(datum))
        except PlanError:
            raise PlanError(f'{reader.path}: topic {datum_topic}: invalid datum {datum}') from None
        source = f'bag topic {datum_topic}'
    elif roles['reference']:
        raise PlanError(f'{reader.path}: reference topic {roles["reference"]} is in local ENU but the bag '
                        f'has no {p["datum_topic"]} topic; set datum:=[lat_deg, lon_deg, h_m]')
    elif first_fix is not None:
        datum = first_fix[:3]
        source = f'first valid fix on {gnss} (log time {first_fix[3]} ns)'
    else:
        raise PlanError(f'{reader.path}: no datum: no {p["datum_topic"]} topic and no valid GNSS fix '
                        'in the window; set datum:=[lat_deg, lon_deg, h_m]')
    return Plan(str(reader.path), roles, {t: reader.topics[t].msgtype for t in mapped}, start_ns,
                stop_ns, counts, first_ns, last_ns, tuple(float(x) for x in datum), source, datum_raw,
                skipped, notes, backwards,
                reader.truncation.describe() if reader.truncation is not None else None)


# ---------------------------------------------------------------------------------------------
# node


def _play(args) -> int | None:
    from rclpy.node import Node
    from gnss_ins_ekf import rosio

    node = Node(NODE_NAME)
    log = node.get_logger()
    try:
        p = rosio.declare_parameters(node, PARAMS)
        if not p['bag']:
            raise rosio.NodeError('parameter bag is required (-p bag:=PATH)', code=2)
        try:
            with BagReader(p['bag']) as reader:
                return _run(node, log, rosio, reader, p)
        except PlanError as err:
            raise rosio.NodeError(str(err)) from None
    finally:
        node.destroy_node()


def _run(node, log, rosio, reader: BagReader, p: dict) -> int:
    t_plan = time.monotonic()
    plan = plan_playback(reader, p)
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
    streams: dict[str, rosio.StreamPublisher] = {}     # role -> stream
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
    datum_pub = node.create_publisher(NavSatFix, DATUM_TOPIC, rosio.LATCHED_QOS)
    datum_msg = plan.datum_raw if plan.datum_raw is not None else rosio.make_datum_msg(
        *plan.datum, stamp_ns=plan.first_ns or 0)
    datum_pub.publish(datum_msg)
    log.info(f'datum ({plan.datum[0]:.9f}, {plan.datum[1]:.9f}, {plan.datum[2]:.3f}) from '
             f'{plan.datum_source}, announced on {datum_pub.topic_name}')
    clock_pub = None
    if p['clock']:
        from rosgraph_msgs.msg import Clock
        clock_pub = node.create_publisher(Clock, '/clock', rosio.CLOCK_QOS)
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
                next_clock = t + clock_ns
            by_bag_topic[topic].publish(raw)
            sent += 1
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
        if datum_pub.get_subscription_count() < need:
            out.append(datum_pub.topic_name)
        return out
    deadline = time.monotonic() + max(float(p['eos_wait']), 0.0)
    while unmatched() and time.monotonic() < deadline:
        time.sleep(0.02)
    if unmatched():
        log.warning(f'after {p["eos_wait"]:g} s still no subscription on {", ".join(unmatched())} '
                    'for every data subscriber: those consumers will not see it')
    for sp in streams.values():
        if not sp.finished:
            sp.announce_end()
    ack_timeout = float(p['ack_timeout']) or None
    ok = all([sp.wait_acked(ack_timeout) for sp in streams.values()])
    ok = rosio.wait_acked([datum_pub] + ([clock_pub] if clock_pub is not None else []), ack_timeout) and ok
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
