"""Bag I/O of the project: read ROS 2 / ROS 1 bags, write ROS 2 MCAP (or sqlite3) bags.

Pure Python on top of ``rosbags`` (no rclpy).  Every other part of the project (player, base-bag
maker, experiment) reads and writes bags through this module; the MCAP file format itself (the
writer, the chunk index, the recovery scan) is ``graft_imu.mcap``.

Reading
-------
``open_bag(path)`` / ``BagReader(path)`` accepts

- a ROS 2 bag directory (``metadata.yaml`` + MCAP or sqlite3 storage, optionally several files),
- a bare ``.mcap`` file (ROS 2 profile) or a bare ``.db3`` file,
- a ROS 1 ``.bag`` file: messages are converted to CDR on the fly (rosbags' ros1->cdr conversion
  against the ROS 2 Jazzy type definitions; a ROS 1 type whose field layout differs from the Jazzy
  type of the same name is refused with a clear message).

``reader.messages(topics, start_ns, stop_ns)`` yields ``(topic, msgtype, log_time_ns, raw_cdr)``
in log-time order (ties keep storage order).  ``raw_cdr`` is ``bytes`` and can be published as-is.
(Fast DDS pads every payload to a multiple of 4 bytes; ``pad_cdr`` gives that wire form.  The
writer's serialized messages and converted ROS 1 messages are stored in it.)
``reader.decode(msgtype, raw)`` deserializes on demand (rosbags typestore, ROS 2 Jazzy types plus
any custom types embedded in the bag).  Indexed MCAP files whose chunks follow each other in log
time are read chunk by chunk (``mcap.read_chunks``); every other layout through rosbags.

A truncated MCAP file (no footer/summary, e.g. a recorder that died) is read by a recovery scan
(``mcap.McapRecovery``): everything up to the last complete record is returned (also the complete
records of a partially written uncompressed chunk); ``reader.truncation`` tells how many bytes were
unreadable and, when a ``metadata.yaml`` gives the expected counts, how many messages were lost.

Writing
-------
``BagWriter(path, storage='mcap')`` writes a ROS 2 bag directory as ``ros2 bag record`` does
(``metadata.yaml`` + ``<name>.mcap``, the MCAP through ``mcap.McapWriter``, the one MCAP writer;
sqlite3 through rosbags).  ``write(topic, t_ns, msg)`` takes raw CDR bytes, a rosbags message
object or a plain ``dict`` (missing fields are zero / empty; see ``make_message``).

Every failure raises ``BagError`` (defined in ``graft_imu.mcap``) whose one-line message names the
file (and topic / index).
"""
from __future__ import annotations

import dataclasses
import heapq
import math
import os
import struct
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from gnss_ins_ekf import contract

from .mcap import (
    MCAP_MAGIC, BagError, McapRecovery, McapSummary, McapWriter, chunks_in_sequence, jazzy_typestore, one_line,
    chunk_messages, read_chunks, read_summary, register_type, rosbags_qos, selected_chunks,
)

__all__ = [
    'BagError', 'TopicInfo', 'Truncation', 'TopicStats', 'BagReader', 'BagWriter', 'open_bag',
    'jazzy_typestore', 'make_message', 'pad_cdr', 'stamp_reader', 'bag_stats', 'IMU', 'NAVSATFIX',
    'ODOMETRY',
]

IMU, NAVSATFIX, ODOMETRY = contract.IMU, contract.NAVSATFIX, contract.ODOMETRY
HEADER = 'std_msgs/msg/Header'

ROS1_MAGIC = b'#ROSBAG V2.0\n'
SQLITE_MAGIC = b'SQLite format 3\x00'


#: ``custom_data`` key of the simulated GNSS error model (JSON of ``gnss_sim.GnssErrorModel.to_dict``)
GNSS_MODEL_KEY = 'relacc.gnss_model'
#: ``custom_data`` key of the files ``relacc-basebag`` read (JSON {role: record}, docs/importers.md)
IMPORT_KEY = 'relacc.import'


# ---------------------------------------------------------------------------------------------
# small helpers on types


def _first_field_is_header(typestore, msgtype: str) -> bool:
    fdefs = typestore.fielddefs.get(msgtype)
    if not fdefs or not fdefs[1]:
        return False
    _name, (_nodetype, desc) = fdefs[1][0]
    return desc == HEADER


def stamp_reader(typestore, msgtype: str):
    """Fast ``header.stamp`` in ns from raw CDR for types whose first field is a Header, else None.

    CDR: 4-byte encapsulation header, then ``int32 sec, uint32 nanosec`` at offset 4.
    """
    if not _first_field_is_header(typestore, msgtype):
        return None
    le = struct.Struct('<iI').unpack_from
    be = struct.Struct('>iI').unpack_from

    def read(raw) -> int:
        sec, nsec = (le if raw[1] & 1 else be)(raw, 4)
        return sec * 1_000_000_000 + nsec
    return read


def block_stamps(raws, reader) -> np.ndarray:
    """``header.stamp`` [ns] (int64) of many raw CDR messages of one Header type, ``reader`` its
    :func:`stamp_reader`: one array operation when they share one size and are little endian,
    else message by message."""
    n = len(raws)
    size = len(raws[0]) if n else 0
    if n and size >= 12 and all(len(r) == size for r in raws):
        rows = np.frombuffer(b''.join(raws), np.uint8).reshape(n, size)
        if (rows[:, 1] & 1).all():
            sec = rows[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
            nsec = rows[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
            return sec * 1_000_000_000 + nsec
    return np.fromiter((reader(r) for r in raws), np.int64, n)


def pad_cdr(raw) -> bytes:
    """CDR bytes padded with zeros to a multiple of 4 bytes.

    Fast DDS delivers every serialized payload padded that way (RTPS alignment), so this is the
    form a ROS 2 subscriber receives and a ROS 2 recorder stores; bagio writes serialized
    messages and converted ROS 1 messages in this form so a replay is byte-identical.
    """
    raw = bytes(raw)
    extra = -len(raw) % 4
    return raw + b'\0' * extra if extra else raw


def _base_default(typ: str):
    if typ == 'string':
        return ''
    if typ == 'bool':
        return False
    if typ.startswith('float'):
        return 0.0
    return 0


_NP_DTYPES = {
    'bool': np.bool_, 'byte': np.uint8, 'char': np.uint8, 'int8': np.int8, 'uint8': np.uint8,
    'int16': np.int16, 'uint16': np.uint16, 'int32': np.int32, 'uint32': np.uint32,
    'int64': np.int64, 'uint64': np.uint64, 'float32': np.float32, 'float64': np.float64,
}


def make_message(typestore, msgtype: str, fields: dict | None = None):
    """Build a rosbags message object of ``msgtype`` from a (nested) dict; missing fields default.

    Numeric arrays accept lists or numpy arrays; nested messages accept dicts or message objects.
    ``header.stamp`` (any builtin_interfaces/Time) may also be given as an int (ns).  Defaults are
    zero / empty, except ``geometry_msgs/Quaternion.w`` = 1 as in ROS 2.
    """
    fdefs = typestore.fielddefs.get(msgtype)
    if fdefs is None:
        raise BagError(f'unknown message type {msgtype!r} (not in the typestore)')
    fields = dict(fields or {})
    cls = typestore.types[msgtype]
    kwargs = {}
    for name, (nodetype, desc) in fdefs[1]:
        given = fields.pop(name, None)
        if given is None and msgtype == 'geometry_msgs/msg/Quaternion' and name == 'w':
            given = 1.0      # the ROS 2 default (identity), as rclpy's Quaternion() has
        kwargs[name] = _make_field(typestore, nodetype, desc, given, f'{msgtype}.{name}')
    if fields:
        raise BagError(f'{msgtype}: unknown field(s) {sorted(fields)}')
    return cls(**kwargs)


def _make_field(typestore, nodetype, desc, given, where):
    nt = int(nodetype)
    if nt == 1:  # BASE
        typ = desc[0]
        return _base_default(typ) if given is None else given
    if nt == 2:  # NAME (nested message)
        if desc == 'builtin_interfaces/msg/Time' and isinstance(given, (int, np.integer)):
            given = {'sec': int(given) // 1_000_000_000, 'nanosec': int(given) % 1_000_000_000}
        if given is None or isinstance(given, dict):
            return make_message(typestore, desc, given)
        return given
    # ARRAY (3) or SEQUENCE (4)
    (subnt, subdesc), length = desc
    subnt = int(subnt)
    if subnt == 1 and subdesc[0] in _NP_DTYPES:
        dtype = _NP_DTYPES[subdesc[0]]
        if given is None:
            arr = np.zeros(length if nt == 3 else 0, dtype=dtype)
        else:
            arr = np.asarray(given, dtype=dtype)
        if nt == 3 and arr.shape != (length,):
            raise BagError(f'{where}: expected {length} elements, got {arr.size}')
        return arr
    if given is None:
        if nt == 3:
            return [_make_field(typestore, subnt, subdesc, None, where) for _ in range(length)]
        return []
    return [_make_field(typestore, subnt, subdesc, g, where) for g in given]


def _layout(stores, name, seen=frozenset()) -> Any:
    """Comparable field layout of a type, recursively (Header compared without ROS 1 ``seq``).

    ``stores``: fielddefs dicts searched in order (the first that defines a type wins).
    """
    if name in seen:
        return name
    fdefs = next((s[name] for s in stores if name in s), None)
    if fdefs is None:
        return ('?', name)
    out = []
    for fname, (nt, desc) in fdefs[1]:
        if name == HEADER and fname == 'seq':
            continue
        out.append((fname.lower(), _desc_layout(stores, int(nt), desc, seen | {name})))
    return tuple(out)


def _desc_layout(stores, nt, desc, seen):
    if nt == 1:
        return ('base', desc[0], desc[1])
    if nt == 2:
        return _layout(stores, desc, seen)
    (subnt, subdesc), length = desc
    return ('arr' if nt == 3 else 'seq', length, _desc_layout(stores, int(subnt), subdesc, seen))


# ---------------------------------------------------------------------------------------------
# data classes


@dataclasses.dataclass
class TopicInfo:
    """A topic of a bag: name, type, message count (as stored in the bag's index/metadata)."""
    topic: str
    msgtype: str
    count: int
    known: bool = True          # type is known to the typestore (decodable / publishable)
    note: str = ''              # why not, when not


@dataclasses.dataclass
class Truncation:
    """What a recovery scan of a damaged MCAP file could not read."""
    file: str
    file_bytes: int
    readable_bytes: int
    messages_read: int
    messages_expected: int | None = None   # from metadata.yaml when there is one

    @property
    def bytes_lost(self) -> int:
        return self.file_bytes - self.readable_bytes

    @property
    def messages_lost(self) -> int | None:
        if self.messages_expected is None:
            return None
        return max(self.messages_expected - self.messages_read, 0)

    def describe(self) -> str:
        lost = (f'{self.messages_lost} of {self.messages_expected} messages lost'
                if self.messages_expected is not None else
                'number of lost messages unknown (summary missing, no metadata.yaml)')
        return (f'{self.file}: truncated MCAP (no valid footer/summary): read {self.messages_read} '
                f'messages from the first {self.readable_bytes} of {self.file_bytes} bytes; '
                f'{self.bytes_lost} trailing bytes unreadable; {lost}')


# ---------------------------------------------------------------------------------------------
# reader


def _mcap_sources(bag, conns):
    """``[(file, chunks, {channel id: (topic, msgtype)})]`` for the wanted rosbags connections
    ``conns`` when every storage file of ``bag`` (a ``BagReader``) is an indexed MCAP file
    without per-message or per-file compression, else None (then rosbags reads)."""
    if bag.storage != 'mcap' or bag.kind not in ('dir', 'mcap'):
        return None
    if bag.kind == 'dir':
        mode = str(bag._meta.get('compression_mode', '') or '').lower()
        if mode not in ('', 'none'):
            return None
        files = [bag.path / Path(x).name for x in bag._meta.get('relative_file_paths', [])]
    else:
        files = [bag.path]
    out = []
    for f in files:
        summ = bag._summaries.get(f)
        if summ is None:
            summ = bag._summaries[f] = read_summary(f) or McapSummary({}, {}, [])
        if not summ.chunks or not summ.channels:
            return None
        if bag.kind == 'mcap' and any(y.id not in summ.channels for y in conns):
            return None
        chmap = {}
        for cid, (topic, sid, enc, meta) in summ.channels.items():
            if sid not in summ.schemas:
                return None
            msgtype = summ.schemas[sid]
            if bag.kind == 'mcap':      # rosbags' connections are the channels themselves
                y = next((y for y in conns if y.id == cid), None)
                if y is not None and (y.topic, y.msgtype) != (topic, msgtype):
                    return None
            else:                       # the directory-level connection the channel stands for
                ext = _channel_ext(enc, meta)
                y = next((y for y in conns if y.topic == topic and y.msgtype == msgtype and y.ext == ext), None)
            if y is not None:
                chmap[cid] = (y.topic, y.msgtype)
        out.append((f, summ.chunks, chmap))
    return out


def _channel_ext(encoding, meta):
    """rosbags' connection extension of an MCAP channel (serialization format, offered QoS)."""
    from rosbags.interfaces import ConnectionExtRosbag2
    from rosbags.rosbag2.metadata import parse_qos
    qos = meta.get('offered_qos_profiles')
    return ConnectionExtRosbag2(encoding, parse_qos(qos) if qos is not None else [])


def _detect(path: Path) -> str:
    """'dir', 'mcap', 'db3' or 'ros1' (raises BagError)."""
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_dir():
        if not (path / 'metadata.yaml').is_file():
            mcaps = sorted(path.glob('*.mcap'))
            hint = f' (it holds {mcaps[0].name}: pass that file)' if len(mcaps) == 1 else ''
            raise BagError(f'{path}: not a ROS 2 bag directory: no metadata.yaml{hint}')
        return 'dir'
    try:
        with path.open('rb') as f:
            head = f.read(16)
    except OSError as err:
        raise BagError(f'{path}: cannot read: {err.strerror}') from None
    if head.startswith(MCAP_MAGIC):
        return 'mcap'
    if head.startswith(ROS1_MAGIC):
        return 'ros1'
    if head.startswith(SQLITE_MAGIC):
        return 'db3'
    if not head:
        raise BagError(f'{path}: empty file')
    raise BagError(f'{path}: not a bag (neither MCAP, sqlite3 nor ROS 1 bag v2.0)')


class BagReader:
    """Reader of ROS 2 / ROS 1 bags yielding raw CDR in log-time order (see module doc)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.kind = _detect(self.path)
        self.storage = ''
        self.truncation: Truncation | None = None
        self.typestore = jazzy_typestore()
        self._reader = None
        self._recovery: list[McapRecovery] = []
        self._conns: dict[str, list] = {}       # topic -> connections (rosbags)
        self._topics: dict[str, TopicInfo] = {}
        self._ros1_types: dict = {}
        self._start = None
        self._end = None
        self._count = 0
        self._stampers: dict[str, Any] = {}
        self._meta: dict = {}
        self._summaries: dict[Path, McapSummary] = {}
        try:
            self._open()
        except BagError:
            self.close()
            raise
        except Exception as err:  # rosbags raises several classes; keep one line naming the file
            self.close()
            raise BagError(f'{self.path}: cannot read bag: {one_line(err)}') from None

    # -- opening
    def _open(self):
        if self.kind == 'ros1':
            self._open_ros1()
            return
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError
        self.storage = {'mcap': 'mcap', 'db3': 'sqlite3'}.get(self.kind, '')
        if self.kind == 'dir':
            self.storage = self._dir_storage()
        reader = Reader(self.path)
        try:
            reader.open()
        except ReaderError as err:
            if self.storage != 'mcap':
                raise BagError(f'{self.path}: cannot read bag: {one_line(err)}') from None
            self._open_recovery(str(err))
            return
        self._reader = reader
        for conn in reader.connections:
            self._conns.setdefault(conn.topic, []).append(conn)
        self._register_embedded(
            (c.msgtype, c.msgdef.format.name, c.msgdef.data) for c in reader.connections)
        for topic, conns in self._conns.items():
            self._add_topic(topic, conns[0].msgtype, sum(c.msgcount for c in conns))
        if reader.message_count:
            self._start, self._end = reader.start_time, reader.end_time - 1
        self._count = reader.message_count

    def _dir_storage(self) -> str:
        from ruamel.yaml import YAML
        try:
            meta = YAML(typ='safe').load((self.path / 'metadata.yaml').read_text())
            self._meta = meta['rosbag2_bagfile_information']
            return str(self._meta.get('storage_identifier', ''))
        except Exception as err:
            raise BagError(f'{self.path / "metadata.yaml"}: invalid bag metadata: {one_line(err)}') from None

    def _open_recovery(self, why: str):
        if self.kind == 'dir':
            files = [self.path / Path(p).name for p in self._meta.get('relative_file_paths', [])]
            expected = int(self._meta.get('message_count', 0))
            expected_topics = {x['topic_metadata']['name']: x['topic_metadata']['type']
                               for x in self._meta.get('topics_with_message_count', [])}
        else:
            files, expected, expected_topics = [self.path], None, {}
        for f in files:
            if not f.exists():
                raise BagError(f'{f}: storage file listed in metadata.yaml is missing')
            self._recovery.append(McapRecovery(f))
        counts: dict[tuple[str, str], int] = {}
        for rec in self._recovery:
            for cid, (topic, msgtype) in rec.channels.items():
                counts[(topic, msgtype)] = counts.get((topic, msgtype), 0) + rec.counts.get(cid, 0)
            self._register_embedded((t, enc, d) for t, (enc, d) in rec.msgdefs.items())
        for topic, msgtype in expected_topics.items():
            counts.setdefault((topic, msgtype), 0)
        for (topic, msgtype), n in counts.items():
            self._add_topic(topic, msgtype, n)
        starts = [r.start for r in self._recovery if r.start is not None]
        ends = [r.end for r in self._recovery if r.end is not None]
        self._start = min(starts) if starts else None
        self._end = max(ends) if ends else None
        self._count = sum(counts.values())
        bad = [r for r in self._recovery if not r.complete]
        if not bad:  # all files are complete but rosbags refused them: a real error
            raise BagError(f'{self.path}: cannot read bag: {one_line(why)}')
        r = bad[0]
        self.truncation = Truncation(
            str(r.path), sum(x.size for x in self._recovery), sum(x.readable for x in self._recovery),
            self._count, expected)

    def _open_ros1(self):
        from rosbags.rosbag1 import Reader
        from rosbags.typesys import get_types_from_msg
        self.storage = 'ros1'
        reader = Reader(self.path)
        reader.open()
        self._reader = reader
        bagtypes: dict = {}
        for conn in reader.connections:
            self._conns.setdefault(conn.topic, []).append(conn)
            try:
                bagtypes.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            except Exception:  # noqa: BLE001  unparsable definition: the topic is marked unknown
                pass
        self._ros1_types = bagtypes
        # custom (non-Jazzy) types: register the bag's own definitions (without the ROS 1 Header)
        custom = {k: v for k, v in bagtypes.items()
                  if k not in self.typestore.fielddefs and k != HEADER}
        if custom:
            try:
                self.typestore.register(custom)
            except Exception:  # noqa: BLE001
                pass
        for topic, conns in self._conns.items():
            msgtype = conns[0].msgtype
            self._add_topic(topic, msgtype, sum(c.msgcount for c in conns))
            info = self._topics[topic]
            jazzy = (self.typestore.fielddefs,)
            if info.known and _layout((bagtypes,) + jazzy, msgtype) != _layout(jazzy, msgtype):
                info.known = False
                info.note = f'ROS 1 definition of {msgtype} differs from the ROS 2 Jazzy one'
        if reader.message_count:
            self._start, self._end = reader.start_time, reader.end_time - 1
        self._count = reader.message_count

    def _register_embedded(self, defs: Iterable[tuple[str, str, str]]):
        """Register custom types whose definitions the bag embeds (never override Jazzy types)."""
        from rosbags.typesys import get_types_from_idl, get_types_from_msg
        for msgtype, fmt, data in defs:
            if msgtype in self.typestore.fielddefs or not data:
                continue
            try:
                fmt = str(fmt).upper()
                types = (get_types_from_msg(data, msgtype) if fmt in ('MSG', 'ROS2MSG')
                         else get_types_from_idl(data))
                types = {k: v for k, v in types.items() if k not in self.typestore.fielddefs}
                self.typestore.register(types)
            except Exception:  # noqa: BLE001  stays unknown; reported per topic
                pass

    def _add_topic(self, topic: str, msgtype: str, count: int):
        known = msgtype in self.typestore.fielddefs
        note = '' if known else f'unknown message type {msgtype} (not ROS 2 Jazzy, no definition in the bag)'
        self._topics[topic] = TopicInfo(topic, msgtype, count, known, note)

    # -- properties
    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> TopicInfo (count from the bag's index or the recovery scan)."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        return self._count

    @property
    def start_ns(self) -> int | None:
        """Log time of the first message (None for an empty bag)."""
        return self._start

    @property
    def end_ns(self) -> int | None:
        """Log time of the last message (None for an empty bag)."""
        return self._end

    @property
    def description(self) -> str:
        kinds = {'mcap': 'ROS 2 (MCAP)', 'sqlite3': 'ROS 2 (sqlite3)', 'ros1': 'ROS 1 (converted to CDR)'}
        return kinds.get(self.storage, self.storage or self.kind)

    @property
    def custom_data(self) -> dict[str, str]:
        """The ``custom_data`` string map of a bag directory's ``metadata.yaml`` ({} when there is
        none: single files, ROS 1, older metadata)."""
        cd = self._meta.get('custom_data') if isinstance(self._meta, dict) else None
        return {str(k): str(v) for k, v in cd.items()} if isinstance(cd, dict) else {}

    def topics_of_type(self, msgtype: str) -> list[str]:
        return sorted(t for t, i in self._topics.items() if i.msgtype == msgtype)

    def stamp_reader(self, msgtype: str):
        """Cached ``stamp_reader`` for the bag's typestore."""
        if msgtype not in self._stampers:
            self._stampers[msgtype] = stamp_reader(self.typestore, msgtype)
        return self._stampers[msgtype]

    # -- messages
    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        """Yield ``(topic, msgtype, log_time_ns, raw_cdr_bytes)`` in log-time order.

        ``topics``: subset to read (None = all); ``start_ns <= t < stop_ns`` (absolute log time).
        """
        if topics is None:
            wanted = list(self._topics)
        else:
            wanted = list(topics)
            missing = [t for t in wanted if t not in self._topics]
            if missing:
                raise BagError(f'{self.path}: no topic {missing[0]} in the bag '
                               f'(topics: {", ".join(sorted(self._topics)) or "none"})')
        if self._recovery:
            yield from self._messages_recovery(set(wanted), start_ns, stop_ns)
            return
        if self._reader is None:
            raise BagError(f'{self.path}: reader is closed')
        conns = [c for t in wanted for c in self._conns.get(t, [])]
        if not conns:
            return
        if self.storage == 'ros1':
            yield from self._messages_ros1(conns, start_ns, stop_ns)
            return
        try:
            fast = _mcap_sources(self, conns)
            plan = [(f, selected_chunks(chunks, chmap, start_ns, stop_ns), chmap) for f, chunks, chmap in fast or ()]
            if fast is not None and all(chunks_in_sequence(chunks) for _f, chunks, _m in plan):
                for f, chunks, chmap in plan:      # storages one after the other, as rosbags reads them
                    yield from read_chunks(self.path, f, chunks, chmap, start_ns, stop_ns)
                return
            for conn, t, raw in self._reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                yield conn.topic, conn.msgtype, t, raw
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'{self.path}: read error: {one_line(err)}') from None

    def message_blocks(self, topics: Iterable[str], start_ns: int | None = None, stop_ns: int | None = None,
                       block: int = 4096) -> Iterator[tuple[str, str, np.ndarray, list]]:
        """The messages of :meth:`messages` in blocks: ``(topic, msgtype, log_time_ns (n,) int64, [raw
        CDR])``, each topic's messages in the order :meth:`messages` gives them (blocks of different
        topics interleave by chunk, not by message).  Indexed MCAP storages: one block per chunk and
        topic, the records scanned by a compiled kernel (no Python work per message but the slice);
        any other layout: :meth:`messages` grouped ``block`` at a time per topic."""
        wanted = list(topics)
        missing = [t for t in wanted if t not in self._topics]
        if missing:
            raise BagError(f'{self.path}: no topic {missing[0]} in the bag '
                           f'(topics: {", ".join(sorted(self._topics)) or "none"})')
        conns = [c for t in wanted for c in self._conns.get(t, [])]
        plan = None
        if conns and not self._recovery and self._reader is not None and self.storage != 'ros1':
            try:
                fast = _mcap_sources(self, conns)
            except BagError:
                raise
            except Exception as err:
                raise BagError(f'{self.path}: read error: {one_line(err)}') from None
            if fast is not None:
                plan = [(f, selected_chunks(chunks, chmap, start_ns, stop_ns), chmap) for f, chunks, chmap in fast]
                if not all(chunks_in_sequence(chunks) for _f, chunks, _m in plan):
                    plan = None
        if plan is None:
            groups: dict[str, tuple[str, list, list]] = {}
            for topic, msgtype, t, raw in self.messages(wanted, start_ns, stop_ns):
                g = groups.setdefault(topic, (msgtype, [], []))
                g[1].append(t)
                g[2].append(raw)
                if len(g[2]) >= block:
                    del groups[topic]
                    yield topic, msgtype, np.asarray(g[1], np.int64), g[2]
            for topic, (msgtype, ts, raws) in groups.items():
                yield topic, msgtype, np.asarray(ts, np.int64), raws
            return
        try:
            for f, chunks, chmap in plan:
                for raw, rows in chunk_messages(self.path, f, chunks, chmap, start_ns, stop_ns):
                    chans = rows[:, 3]
                    present = np.unique(chans).tolist() if rows.shape[0] else []
                    for ch in present:
                        sel = rows if len(present) == 1 else rows[chans == ch]
                        topic, msgtype = chmap[ch]
                        yield topic, msgtype, sel[:, 0].copy(), [raw[a:b] for a, b in sel[:, 1:3].tolist()]
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'{self.path}: read error: {one_line(err)}') from None

    def _messages_ros1(self, conns, start_ns, stop_ns):
        for c in conns:
            info = self._topics[c.topic]
            if not info.known:
                raise BagError(f'{self.path}: topic {c.topic}: cannot convert ROS 1 message: {info.note}')
        ros1_to_cdr = self.typestore.ros1_to_cdr
        idx = 0
        try:
            for conn, t, raw in self._reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                yield conn.topic, conn.msgtype, t, pad_cdr(ros1_to_cdr(raw, conn.msgtype))
                idx += 1
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'{self.path}: ROS 1 read/convert error after {idx} messages: '
                           f'{one_line(err)}') from None

    def _messages_recovery(self, wanted: set[str], start_ns, stop_ns):
        gens = []
        for k, rec in enumerate(self._recovery):
            ids = {cid for cid, (topic, _) in rec.channels.items() if topic in wanted}
            chmap = rec.channels

            def gen(rec=rec, ids=ids, chmap=chmap):
                for ch, t, data in rec.messages(ids, start_ns, stop_ns):
                    topic, msgtype = chmap[ch]
                    yield t, topic, msgtype, data
            gens.append(gen())
        merged = gens[0] if len(gens) == 1 else heapq.merge(*gens, key=lambda x: x[0])
        for t, topic, msgtype, data in merged:
            yield topic, msgtype, t, data

    def decode(self, msgtype: str, raw):
        """Deserialize raw CDR of ``msgtype`` into a rosbags message object."""
        try:
            return self.typestore.deserialize_cdr(raw, msgtype)
        except Exception as err:
            raise BagError(f'{self.path}: cannot decode {msgtype}: {one_line(err)}') from None

    # -- lifetime
    def close(self):
        reader, self._reader = self._reader, None
        if reader is not None:
            try:
                reader.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _custom_json(bag, key) -> dict | None:
    """The JSON object stored under ``custom_data`` ``key`` (None when absent)."""
    import json
    if not isinstance(bag, BagReader):
        with open_bag(bag) as r:
            return _custom_json(r, key)
    text = bag.custom_data.get(key)
    if text is None:
        return None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as err:
        raise BagError(f'{bag.path}: custom_data {key} is not JSON: {err}') from None
    if not isinstance(d, dict):
        raise BagError(f'{bag.path}: custom_data {key} is not a JSON object')
    return d


def gnss_model(bag) -> dict | None:
    """The simulated GNSS error model stored by ``relacc-basebag`` (``custom_data``
    ``relacc.gnss_model``) as a dict, or None for a bag without one (e.g. a file's real fixes).
    ``bag``: a :class:`BagReader` or a path."""
    return _custom_json(bag, GNSS_MODEL_KEY)


def import_report(bag) -> dict | None:
    """The files ``relacc-basebag`` read for the bag (``custom_data`` ``relacc.import``): {role
    (``reference``/``gnss``): {path, format, rows or fixes, near_duplicates ...}}, or None."""
    return _custom_json(bag, IMPORT_KEY)


def open_bag(path: str | os.PathLike) -> BagReader:
    """Open a bag for reading (ROS 2 directory, .mcap, .db3 or ROS 1 .bag)."""
    return BagReader(path)


# ---------------------------------------------------------------------------------------------
# statistics (relacc-bag info)


@dataclasses.dataclass
class TopicStats:
    topic: str
    msgtype: str
    count: int
    first_ns: int | None = None
    last_ns: int | None = None
    rate_hz: float | None = None
    median_dt: float | None = None
    max_gap_s: float | None = None
    max_gap_at_ns: int | None = None
    gaps: int = 0                        # intervals > 2 x median interval
    has_header: bool = False
    stamps_monotonic: bool | None = None  # header stamps non-decreasing (None: no header)
    backwards: int = 0                   # number of header stamps earlier than their predecessor
    first_backwards_index: int | None = None
    first_backwards_s: float | None = None   # by how much it went back [s]


def bag_stats(reader: BagReader, topics: Iterable[str] | None = None) -> dict[str, TopicStats]:
    """One pass over the bag: per topic rate, gaps and header-stamp monotonicity.

    Rates and gaps use the header stamp when the type has a header, else the log time.
    """
    names = list(reader.topics) if topics is None else list(topics)
    times: dict[str, list[int]] = {t: [] for t in names}
    stampers = {t: reader.stamp_reader(reader.topics[t].msgtype) for t in names}
    for topic, _mt, t, raw in reader.messages(names):
        st = stampers[topic]
        times[topic].append(st(raw) if st is not None else t)
    out = {}
    for name in names:
        info = reader.topics[name]
        arr = np.asarray(times[name], dtype=np.int64)
        s = TopicStats(name, info.msgtype, int(arr.size), has_header=stampers[name] is not None)
        if arr.size:
            s.first_ns, s.last_ns = int(arr[0]), int(arr[-1])
        if arr.size >= 2:
            d = np.diff(arr)
            span = (int(arr.max()) - int(arr.min())) * 1e-9
            s.rate_hz = (arr.size - 1) / span if span > 0 else math.inf
            pos = d[d > 0]
            s.median_dt = float(np.median(pos)) * 1e-9 if pos.size else 0.0
            k = int(np.argmax(d))
            s.max_gap_s, s.max_gap_at_ns = float(d[k]) * 1e-9, int(arr[k])
            if s.median_dt:
                s.gaps = int(np.count_nonzero(d > 2.0 * s.median_dt * 1e9))
            back = np.flatnonzero(d < 0)
            if s.has_header:
                s.backwards = int(back.size)
                s.stamps_monotonic = back.size == 0
                if back.size:
                    s.first_backwards_index = int(back[0]) + 1
                    s.first_backwards_s = float(-d[back[0]]) * 1e-9
        elif s.has_header:
            s.stamps_monotonic = True
        out[name] = s
    return out


# ---------------------------------------------------------------------------------------------
# writers


class BagWriter:
    """Writer of a ROS 2 bag directory (``metadata.yaml`` + one MCAP or sqlite3 file).

    MCAP goes through ``McapWriter`` (``<path>/<name>.mcap``; ``metadata.yaml`` written on close,
    version 9 as rosbag2 and rosbags write it); sqlite3 through rosbags' writer.

    >>> with BagWriter('bags/x') as w:
    ...     w.add_topic('/gnss/fix', NAVSATFIX)
    ...     w.write('/gnss/fix', t_ns, {'header': {'stamp': t_ns, 'frame_id': 'gnss'}, 'latitude': 30.5})
    """

    def __init__(self, path: str | os.PathLike, *, storage: str = 'mcap', compression: str | None = None,
                 overwrite: bool = False, custom_data: dict[str, str] | None = None):
        self.path = Path(path)
        custom_data = dict(custom_data or {})
        for k, v in custom_data.items():
            if not (isinstance(k, str) and isinstance(v, str)):
                raise BagError(f'{self.path}: custom_data must map strings to strings, got {k!r}: {v!r}')
        self.custom_data = custom_data
        if storage not in ('mcap', 'sqlite3'):
            raise BagError(f'{self.path}: unknown storage {storage!r} (mcap or sqlite3)')
        if compression and compression != 'zstd':
            raise BagError(f'{self.path}: unsupported compression {compression!r} (zstd)')
        if self.path.exists():
            if not overwrite:
                raise BagError(f'{self.path}: exists already, not overwriting')
            if self.path.is_dir() and (self.path / 'metadata.yaml').exists():
                import shutil
                shutil.rmtree(self.path)
            else:
                raise BagError(f'{self.path}: exists and is not a bag directory, not overwriting')
        if not self.path.parent.is_dir():
            raise BagError(f'{self.path}: parent directory does not exist')
        self.typestore = jazzy_typestore()
        self.storage = storage
        self._conns: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._qos: dict[str, str | None] = {}
        self.counts: dict[str, int] = {}
        self._mcap: McapWriter | None = None
        self._w = None
        try:
            if storage == 'mcap':
                self.path.mkdir(mode=0o755)
                self._mcap = McapWriter(self.path / f'{self.path.name}.mcap', compression=compression or 'none',
                                        library='relacc graft_imu.bagio', typestore=self.typestore)
                self.counts = self._mcap.counts
            else:
                from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
                self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.SQLITE3)
                for k, v in custom_data.items():
                    self._w.set_custom_data(k, v)
                if compression:
                    self._w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
                self._w.open()
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'{self.path}: cannot create bag: {one_line(err)}') from None
        self._open = True

    def add_topic(self, topic: str, msgtype: str, *, msgdef: str | None = None,
                  qos: str | None = 'data') -> str:
        """Declare a topic.  ``msgdef``: ROS 2 ``.msg`` text for a type that is not in Jazzy.

        ``qos``: offered QoS stored in the bag ('data' RELIABLE+KEEP_ALL, 'latched'
        TRANSIENT_LOCAL depth 1, None).
        """
        if topic in self._types:
            raise BagError(f'{self.path}: topic {topic} added twice')
        if self._mcap is not None:
            self._mcap.add_topic(topic, msgtype, qos, msgdef=msgdef)
        else:
            register_type(self.typestore, f'{self.path}: topic {topic}', msgtype, msgdef)
            try:
                self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.typestore,
                                                            offered_qos_profiles=rosbags_qos(qos))
            except Exception as err:
                raise BagError(f'{self.path}: topic {topic}: {one_line(err)}') from None
            self.counts[topic] = 0
        self._types[topic] = msgtype
        self._qos[topic] = qos
        return topic

    def serialize(self, topic_or_type: str, msg) -> bytes:
        """Raw CDR of a message object or dict for a topic (or a message type name)."""
        msgtype = self._types.get(topic_or_type, topic_or_type)
        if isinstance(msg, dict):
            msg = make_message(self.typestore, msgtype, msg)
        try:
            return pad_cdr(self.typestore.serialize_cdr(msg, msgtype))
        except Exception as err:
            raise BagError(f'{self.path}: cannot serialize {msgtype}: {one_line(err)}') from None

    def write(self, topic: str, t_ns: int, msg) -> None:
        """Write one message at log time ``t_ns``: raw CDR bytes, a message object or a dict."""
        if topic not in self._types:
            raise BagError(f'{self.path}: topic {topic} not added (call add_topic first)')
        if not isinstance(msg, (bytes, bytearray, memoryview)):
            msg = self.serialize(topic, msg)
        if self._mcap is not None:
            self._mcap.write(topic, t_ns, msg)
            return
        try:
            self._w.write(self._conns[topic], int(t_ns), msg)
        except Exception as err:
            raise BagError(f'{self.path}: topic {topic}: write failed: {one_line(err)}') from None
        self.counts[topic] += 1

    def close(self) -> None:
        if not getattr(self, '_open', False):
            return
        self._open = False
        if self._mcap is None:
            try:
                self._w.close()
            except Exception as err:
                raise BagError(f'{self.path}: cannot finish bag: {one_line(err)}') from None
            return
        m = self._mcap
        m.close()
        self._write_metadata(m)

    def _write_metadata(self, m: McapWriter) -> None:
        """``metadata.yaml`` of the MCAP bag (rosbag2 version 9)."""
        from io import StringIO

        from rosbags.rosbag2.metadata import dump_qos_v9
        from ruamel.yaml import YAML
        start = m._start if m._start is not None else 0
        duration = (m._end - m._start) if m._start is not None else 0
        name = m.path.name
        info = {
            'version': 9,
            'storage_identifier': 'mcap',
            'relative_file_paths': [name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': m.written,
            'topics_with_message_count': [
                {'topic_metadata': {'name': topic, 'type': msgtype, 'serialization_format': 'cdr',
                                    'offered_qos_profiles': dump_qos_v9(rosbags_qos(self._qos[topic])),
                                    'type_description_hash': self.typestore.hash_rihs01(msgtype)},
                 'message_count': m.counts[topic]}
                for topic, msgtype in self._types.items()],
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': m.written}],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': 'jazzy',
        }
        yaml = YAML(typ='safe')
        yaml.default_flow_style = False
        text = StringIO()
        yaml.dump({'rosbag2_bagfile_information': info}, text)
        tmp = self.path / 'metadata.yaml.tmp'
        try:
            tmp.write_text(text.getvalue(), 'utf8')
            tmp.replace(self.path / 'metadata.yaml')
        except OSError as err:
            raise BagError(f'{self.path}: cannot write metadata.yaml: {err.strerror}') from None

    def abort(self) -> None:
        """Close without finishing (leaves an incomplete bag, no metadata.yaml)."""
        if getattr(self, '_open', False):
            self._open = False
            try:
                if self._mcap is not None:
                    self._mcap.abort()
                else:
                    self._w.abort()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False
