"""Playback plan of the player: check a bag and decide what to replay, before publishing (no rclpy).

``plan_playback(reader, p)`` resolves the contract roles (IMU, GNSS, reference) to bag topics,
checks the window, counts and header stamps, finds the datum and the bag's static transforms
(``/tf_static``, whole bag, merged as tf2 keeps them; the player republishes them latched); every error is found here, before
anything is published (``PlanError``/``BagError``, one line).  ``PARAMS`` are the player node's
parameters; the ROS wrapper is ``graft_imu.player_node``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

from gnss_ins_ekf import contract
import numpy as np

from graft_imu.bagio import IMU, NAVSATFIX, ODOMETRY, BagReader, block_stamps

__all__ = ['CONTRACT', 'DATUM_TOPIC', 'PARAMS', 'Plan', 'PlanError', 'parse_datum', 'plan_playback']

CONTRACT = {  # role -> (message type, output topic)
    'imu': (IMU, contract.IMU_REFERENCE),
    'gnss': (NAVSATFIX, contract.GNSS_FIX),
    'reference': (ODOMETRY, contract.REFERENCE_ODOMETRY),
}
REFERENCE_FRAME = 'map'
DATUM_TOPIC = contract.DATUM

#: the player node's parameters: name -> (default, description)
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
    'summary_file': ('', 'JSON file receiving the counts at exit ("" = off)'),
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
    tf_static: list = dataclasses.field(default_factory=list)   # frames.StaticTransform, merged
    stamps: dict | None = None              # keep_stamps: topic -> header stamps [ns] of the window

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


def static_transforms(reader: BagReader, topic: str = contract.TF_STATIC) -> list:
    """The static transforms of the bag's ``/tf_static`` (tf2_msgs/TFMessage, every message of the
    bag: static transforms hold for all of it), merged as tf2 keeps them (``frames``); [] without
    the topic.  A message that does not decode is a PlanError naming the topic and index."""
    from gnss_ins_ekf import frames
    info = reader.topics.get(topic)
    if info is None:
        return []
    if info.msgtype != contract.TF_MESSAGE:
        raise PlanError(f'{reader.path}: topic {topic} has type {info.msgtype}, expected {contract.TF_MESSAGE}')
    out = []
    for k, (_t, msgtype, _ts, raw) in enumerate(reader.messages([topic])):
        try:
            m = reader.decode(msgtype, raw)
            for t in m.transforms:
                tr, q = t.transform.translation, t.transform.rotation
                out.append(frames.StaticTransform(t.header.frame_id, t.child_frame_id, (tr.x, tr.y, tr.z),
                                                  (q.x, q.y, q.z, q.w)))
        except Exception as err:  # noqa: BLE001
            raise PlanError(f'{reader.path}: topic {topic}: message #{k} does not decode ({err})') from None
    return frames.merge_static_transforms(out)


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


def _valid_fix(reader, msgtype, ts, raws):
    """(lat, lon, h, log time) of the first valid fix of a block of NavSatFix messages, else None."""
    for t, raw in zip(ts.tolist(), raws):
        m = reader.decode(msgtype, raw)
        if (m.status.status >= 0 and all(math.isfinite(x) for x in (m.latitude, m.longitude, m.altitude))
                and abs(m.latitude) <= 90 and abs(m.longitude) <= 180):
            return (m.latitude, m.longitude, m.altitude, t)
    return None


def plan_playback(reader: BagReader, p: dict, scan: bool = True, keep_stamps: bool = False) -> Plan:
    """Check the input and decide what to publish.  Raises PlanError/BagError (one line).

    ``scan=False`` (a reader that checks the messages as it takes them, relacc-solve): no pre-pass
    over the window; ``counts`` are the bag's whole-topic counts, ``first_ns``/``last_ns`` the bag's,
    no stamp check; the datum as with the pre-pass (the first valid fix: read up to it only).
    ``keep_stamps``: ``stamps`` = the header stamps of the pre-pass per topic (types with a Header)."""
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
    tf_static = static_transforms(reader)
    if tf_static:
        notes.append(f'{contract.TF_STATIC}: {len(tf_static)} static transform(s) republished latched: '
                     + ', '.join(f'{t.parent} -> {t.child}' for t in tf_static))
    skipped = {t: i.count for t, i in reader.topics.items()
               if t not in mapped and t != datum_topic and not (t == contract.TF_STATIC and tf_static)}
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
    kept: dict = {}
    blocks = reader.message_blocks(mapped, start_ns, stop_ns) if scan else ()
    for topic, msgtype, ts, raws in blocks:
        n = len(raws)
        first_ns = int(ts[0]) if first_ns is None else min(first_ns, int(ts[0]))
        last_ns = int(ts[-1]) if last_ns is None else max(last_ns, int(ts[-1]))
        k0 = counts[topic]
        counts[topic] = k0 + n
        st = stampers[topic]
        if st is not None:
            s = block_stamps(raws, st)
            if keep_stamps:
                kept.setdefault(topic, []).append(s)
            prev = last[topic]
            drop = np.flatnonzero(np.diff(s) < 0) + 1
            if prev is not None and s[0] < prev:
                drop = np.r_[0, drop]
            for k in drop.tolist():
                before = int(s[k - 1]) if k else prev
                now = int(s[k])
                if not p['allow_backwards']:
                    raise PlanError(
                        f'{reader.path}: topic {topic}: header stamp goes backwards at index {k0 + k} '
                        f'(log time {int(ts[k])} ns): {now} ns < previous {before} ns (by {(before - now) * 1e-9:.9f} s); '
                        'set allow_backwards:=true to replay anyway')
                backwards.append((topic, k0 + k, (before - now) * 1e-9))
            last[topic] = int(s[-1])
        if topic == gnss and first_fix is None and datum is None:
            first_fix = _valid_fix(reader, msgtype, ts, raws)
    if not scan:
        counts = {t: reader.topics[t].count for t in mapped}
        first_ns, last_ns = reader.start_ns, reader.end_ns
        if gnss and datum is None and not (p['datum_topic'] in reader.topics) and not roles['reference']:
            for _topic, msgtype, ts, raws in reader.message_blocks([gnss], start_ns, stop_ns):
                first_fix = _valid_fix(reader, msgtype, ts, raws)
                if first_fix is not None:
                    break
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
                reader.truncation.describe() if reader.truncation is not None else None, tf_static,
                {t: np.concatenate(v) for t, v in kept.items()} if keep_stamps else None)
