"""The MCAP file format, ROS 2 profile: writing, reading by the summary's chunk index, recovery.

Python and numpy (a numba kernel scans the records of a chunk; rosbags only for the typestore and
the QoS metadata; no rclpy).  ``graft_imu.bagio``
builds ROS 2 bags on it; the analyzer records into bare ``.mcap`` files with ``McapWriter``.

- ``McapWriter(path)`` writes a bare ROS 2 ``.mcap`` file incrementally (``flush()`` makes
  everything written so far survive a kill); it is the project's one MCAP writer.
- ``read_summary(path)`` reads the schemas, channels and chunk indexes of an indexed file;
  ``selected_chunks``, ``chunks_in_sequence`` and ``read_chunks`` read the messages chunk by
  chunk in the order rosbags gives (``chunk_messages``: a chunk's messages as one array).
- ``McapRecovery(path)`` scans a truncated file (no footer/summary, e.g. a recorder that died)
  record by record: everything up to the last complete record (also the complete records of a
  partially written uncompressed chunk).

Every failure raises ``BagError`` whose one-line message names the file (and chunk / topic).
"""
from __future__ import annotations

import heapq
import mmap
import os
import struct
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numba import njit

__all__ = [
    'BagError', 'MCAP_MAGIC', 'MCAP_COMPRESSIONS', 'McapWriter', 'McapRecovery', 'McapSummary', 'ChunkIndex',
    'read_summary', 'selected_chunks', 'chunks_in_sequence', 'read_chunks', 'chunk_messages', 'jazzy_typestore',
    'rosbags_qos', 'one_line',
]

MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagError(Exception):
    """Any failure of bag I/O.  ``str(err)`` is one line naming the file (and topic/index)."""


def one_line(text: Any) -> str:
    """``text`` on one line (whitespace runs, newlines included, become one space)."""
    return ' '.join(str(text).split())


def jazzy_typestore():
    """A fresh rosbags typestore with the ROS 2 Jazzy message types."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


# ---------------------------------------------------------------------------------------------
# recovery scan of a truncated MCAP file


_U16 = struct.Struct('<H').unpack_from
_U32 = struct.Struct('<I').unpack_from
_U64 = struct.Struct('<Q').unpack_from
_REC = struct.Struct('<BQ').unpack_from            # opcode, length
_MSG = struct.Struct('<HIQQ').unpack_from          # channel, sequence, log_time, publish_time
_CHUNK = struct.Struct('<QQQI').unpack_from        # start, end, uncompressed size, crc


def _schema_record(buf, body):
    """Schema record body -> (id, name, encoding, data text)."""
    sid, = _U16(buf, body)
    p = body + 2
    n, = _U32(buf, p); name = bytes(buf[p + 4:p + 4 + n]).decode(); p += 4 + n
    n, = _U32(buf, p); enc = bytes(buf[p + 4:p + 4 + n]).decode(); p += 4 + n
    n, = _U32(buf, p); data = bytes(buf[p + 4:p + 4 + n]).decode(errors='replace')
    return sid, name, enc, data


def _channel_record(buf, body):
    """Channel record body -> (id, schema id, topic, message encoding, {metadata key: value})."""
    cid, sid = struct.unpack_from('<HH', buf, body)
    p = body + 4
    n, = _U32(buf, p); topic = bytes(buf[p + 4:p + 4 + n]).decode(); p += 4 + n
    n, = _U32(buf, p); enc = bytes(buf[p + 4:p + 4 + n]).decode(); p += 4 + n
    n, = _U32(buf, p); p += 4
    end, meta = p + n, {}
    while p < end:
        k, = _U32(buf, p); key = bytes(buf[p + 4:p + 4 + k]).decode(); p += 4 + k
        k, = _U32(buf, p); meta[key] = bytes(buf[p + 4:p + 4 + k]).decode(); p += 4 + k
    return cid, sid, topic, enc, meta


def _decompress(where: str, data, compression: str, size: int) -> bytes:
    if compression == '':
        return bytes(data)
    if compression == 'zstd':
        try:
            from compression import zstd  # type: ignore[import-not-found]  (Python >= 3.14)
        except ImportError:
            from backports import zstd  # type: ignore[import-not-found,no-redef]
        return zstd.decompress(bytes(data))
    if compression == 'lz4':
        from lz4.frame import decompress  # type: ignore[import-untyped]
        return decompress(bytes(data))
    raise BagError(f'{where}: unsupported MCAP chunk compression {compression!r}')


class McapRecovery:
    """Scans an MCAP file record by record without needing its summary or footer.

    Opening scans the whole file once (channels, counts, readable extent); ``messages`` scans it
    again and yields in log-time order (per-segment sort, lazy merge across segments).
    """

    def __init__(self, path: Path):
        self.path = path
        self.channels: dict[int, tuple[str, str]] = {}     # id -> (topic, msgtype)
        self.msgdefs: dict[str, tuple[str, str]] = {}       # msgtype -> (encoding, text)
        self.counts: dict[int, int] = {}
        self.start = None
        self.end = None
        self.segments: list[tuple] = []   # ('chunk', rec_start, avail_end) or ('top', [(t, off, len, ch)])
        self.size = path.stat().st_size
        self.readable = 0
        self.complete = False
        with path.open('rb') as f:
            if self.size < len(MCAP_MAGIC) or f.read(8) != MCAP_MAGIC:
                raise BagError(f'{path}: not an MCAP file (bad magic)')
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            self._scan(mm)
        finally:
            mm.close()

    def _note_msg(self, ch: int, t: int):
        self.counts[ch] = self.counts.get(ch, 0) + 1
        if self.start is None or t < self.start:
            self.start = t
        if self.end is None or t > self.end:
            self.end = t

    def _inner(self, buf, pos: int, end: int, emit) -> int:
        """Parse records of buf[pos:end]; return the end of the last complete record."""
        while pos + 9 <= end:
            op, length = _REC(buf, pos)
            body = pos + 9
            if body + length > end:
                break
            self._record(buf, op, body, length, emit)
            pos = body + length
        return pos

    def _record(self, buf, op, body, length, emit):
        if op == 0x03:          # schema
            sid, name, enc, data = _schema_record(buf, body)
            self._schemas[sid] = name
            self.msgdefs.setdefault(name, (enc, data))
        elif op == 0x04:        # channel
            cid, sid, topic, _enc, _meta = _channel_record(buf, body)
            self.channels[cid] = (topic, self._schemas.get(sid, ''))
        elif op == 0x05:        # message
            ch, _seq, t, _pt = _MSG(buf, body)
            emit(t, body + 22, length - 22, ch)

    def _scan(self, mm):
        self._schemas: dict[int, str] = {}
        pos = 8
        size = len(mm)
        top: list = []
        while pos + 9 <= size:
            op, length = _REC(mm, pos)
            body = pos + 9
            if op == 0x02:      # footer: file is complete up to here
                self.complete = body + length + 8 <= size
                pos = min(body + length + 8, size) if self.complete else pos
                break
            if op == 0x06:      # chunk
                if top:
                    self.segments.append(('top', top))
                    top = []
                if body + 40 > size:
                    break
                _s, _e, usize, _crc = _CHUNK(mm, body)
                n, = _U32(mm, body + 28)
                comp = bytes(mm[body + 32:body + 32 + n]).decode()
                rlen, = _U64(mm, body + 32 + n)
                rstart = body + 32 + n + 8
                full = body + length <= size and rstart + rlen <= size
                if full:
                    data = _decompress(str(self.path), mm[rstart:rstart + rlen], comp, usize)
                    self._inner(data, 0, len(data), lambda t, o, ln, ch: self._note_msg(ch, t))
                    self.segments.append(('chunk', pos, None))
                    pos = body + length
                    continue
                if comp == '':  # partially written uncompressed chunk: take its complete records
                    data = mm[rstart:size]
                    done = self._inner(data, 0, len(data), lambda t, o, ln, ch: self._note_msg(ch, t))
                    if done:
                        self.segments.append(('chunk', pos, rstart + done))
                        pos = rstart + done
                break
            if body + length > size:
                break
            if op == 0x05:
                self._record(mm, op, body, length,
                             lambda t, o, ln, ch: (self._note_msg(ch, t), top.append((t, o, ln, ch))))
            elif op in (0x03, 0x04):
                self._record(mm, op, body, length, None)
            pos = body + length
        if top:
            self.segments.append(('top', top))
        self.readable = pos

    def messages(self, channel_ids: set[int], start: int | None, stop: int | None):
        lo = -1 if start is None else start
        hi = 2 ** 63 if stop is None else stop
        with self.path.open('rb') as f:
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            def seg_iter(k, seg):
                kind = seg[0]
                if kind == 'top':
                    items = [(t, k, i, bytes(mm[o:o + ln]), ch) for i, (t, o, ln, ch) in enumerate(seg[1])
                             if ch in channel_ids and lo <= t < hi]
                    items.sort(key=lambda x: (x[0], x[2]))
                    yield from items
                    return
                _, rec, avail_end = seg
                op, length = _REC(mm, rec)
                body = rec + 9
                s, _e, usize, _crc = _CHUNK(mm, body)
                yield (s, k, -1, None, None)         # sentinel: lets the merge stay lazy
                n, = _U32(mm, body + 28)
                comp = bytes(mm[body + 32:body + 32 + n]).decode()
                rlen, = _U64(mm, body + 32 + n)
                rstart = body + 32 + n + 8
                if avail_end is None:
                    data = _decompress(str(self.path), mm[rstart:rstart + rlen], comp, usize)
                else:
                    data = bytes(mm[rstart:avail_end])
                items = []

                def emit(t, o, ln, ch):
                    if ch in channel_ids and lo <= t < hi:
                        items.append((t, k, len(items), data[o:o + ln], ch))
                self._inner(data, 0, len(data), emit)
                items.sort(key=lambda x: (x[0], x[2]))
                yield from items

            gens = [seg_iter(k, seg) for k, seg in enumerate(self.segments)]
            for t, _k, idx, data, ch in heapq.merge(*gens):
                if idx >= 0:
                    yield ch, t, data
        finally:
            mm.close()


# ---------------------------------------------------------------------------------------------
# fast reading of indexed MCAP files
# rosbags reads every message through several BytesIO objects and a heapq merge of the chunks
# (2.6 us per message here; a player reads a bag twice: the check pass and the replay).  For the
# usual file, whose chunks follow each other in log time, the order rosbags gives -- log time, then
# the chunk's file offset, then the record order within the chunk -- is simply chunk after chunk,
# each chunk's messages stably sorted by log time.  ``read_chunks`` yields exactly that,
# reading the file's summary (``read_summary``) and chunk records itself with one struct call per
# record (the record layouts and ``_decompress`` of the recovery scan above); ``bagio.BagReader``
# sends every other layout (overlapping chunks, unindexed files, per-message or per-file
# compression, another storage) through rosbags' public reader.  Tests compare both paths.


class ChunkIndex(NamedTuple):
    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    channel_count: dict       # channel id -> messages in the chunk (from its message index)


class McapSummary(NamedTuple):
    schemas: dict             # id -> name
    channels: dict            # id -> (topic, schema id, message encoding, metadata)
    chunks: list              # [ChunkIndex] in summary order


def read_summary(path: Path) -> McapSummary | None:
    """Schemas, channels and chunk indexes from the summary of an MCAP file (None without one)."""
    with path.open('rb') as f:
        size = f.seek(0, 2)
        if size < 8 + 37:
            return None
        f.seek(size - 37)
        foot = f.read(37)
        if foot[:9] != b'\x02\x14' + bytes(7) or foot[29:] != MCAP_MAGIC:
            return None
        summary_start, = _U64(foot, 9)
        if not 8 < summary_start <= size - 37:
            return None
        f.seek(summary_start)
        buf = f.read(size - 37 - summary_start)
    schemas, channels, chunks = {}, {}, []
    pos, end = 0, len(buf)
    while pos + 9 <= end:
        op, length = _REC(buf, pos)
        body = pos + 9
        if op == 0x0E or body + length > end:
            break
        if op == 0x03:
            sid, name, _enc, _data = _schema_record(buf, body)
            schemas[sid] = name
        elif op == 0x04:
            cid, sid, topic, enc, meta = _channel_record(buf, body)
            channels[cid] = (topic, sid, enc, meta)
        elif op == 0x08:
            st, et, off, clen = struct.unpack_from('<QQQQ', buf, body)
            n, = _U32(buf, body + 32)
            idx = dict(struct.iter_unpack('<HQ', buf[body + 36:body + 36 + n]))
            p = body + 36 + n
            ilen, = _U64(buf, p)
            k, = _U32(buf, p + 8); comp = bytes(buf[p + 12:p + 12 + k]).decode()
            csize, usize = struct.unpack_from('<QQ', buf, p + 12 + k)
            # messages per channel: the message index records follow each other after the chunk
            bounds = sorted((v, c) for c, v in idx.items())
            ends = [v for v, _c in bounds[1:]] + [off + clen + ilen]
            counts = {c: (e - v - 15) // 16 for (v, c), e in zip(bounds, ends) if e - v - 15}
            chunks.append(ChunkIndex(st, et, off, clen, comp, csize, usize, counts))
        pos = body + length
    return McapSummary(schemas, channels, chunks)


def selected_chunks(all_chunks, ids, start, stop):
    """The chunks rosbags would read (window overlap, a wanted channel indexed in them), in file order."""
    return sorted((c for c in all_chunks
                   if (start is None or start < c.message_end_time + 1) and (stop is None or c.message_start_time < stop)
                   and any(c.channel_count.get(cid, 0) for cid in ids)),
                  key=lambda c: c.chunk_start_offset)


def chunks_in_sequence(chunks) -> bool:
    """True when chunks in file order follow each other in log time (a tie at a boundary is fine:
    rosbags breaks it by file offset, which is the file order)."""
    return all(b.message_start_time >= a.message_end_time for a, b in zip(chunks, chunks[1:]))


@njit(cache=True, nogil=True)
def _scan_chunk(buf, wanted, has_lo, lo, has_hi, hi, out):
    """Message records of one decompressed chunk ``buf`` (uint8) on channels with ``wanted[ch]``
    and ``lo <= log_time < hi``: rows ``(log_time, start, end, channel)`` into ``out`` (int64, one
    row per record at most).  Returns ``(found, status, pos, length)``: status 0 ok, 1 record cut
    at ``pos``, 2 message record of ``length`` bytes at ``pos``, 3 last record runs ``pos`` bytes past."""
    pos, end, n = 0, buf.shape[0], 0
    while pos < end:
        if pos + 9 > end:
            return n, 1, pos, 0
        op = buf[pos]
        length = 0
        for i in range(8):
            length |= np.int64(buf[pos + 1 + i]) << (8 * i)
        if op == 0x05:
            if pos + 31 > end or length < 22:
                return n, 2, pos, length
            ch = np.int64(buf[pos + 9]) | (np.int64(buf[pos + 10]) << 8)
            t = np.uint64(0)
            for i in range(8):
                t |= np.uint64(buf[pos + 15 + i]) << np.uint64(8 * i)
            if wanted[ch] and (not has_lo or t >= lo) and (not has_hi or t < hi):
                out[n, 0] = np.int64(t)
                out[n, 1] = pos + 31
                out[n, 2] = pos + 9 + length
                out[n, 3] = ch
                n += 1
        pos += 9 + length
    if pos != end:
        return n, 3, pos - end, 0
    return n, 0, pos, 0


def chunk_messages(path, file, chunks, chmap, start, stop):
    """Per chunk of ``chunks`` (in sequence) of ``file``: ``(raw, rows)`` -- the decompressed chunk
    and an (n, 4) int64 array ``(log_time_ns, start, end, channel)`` of its messages on the channels
    of ``chmap`` with ``start <= t < stop`` in rosbags' order (stable by log time: ties keep the
    record order); ``raw[start:end]`` is a message's CDR."""
    from zlib import crc32
    wanted = np.zeros(65536, np.bool_)
    wanted[list(chmap)] = True
    has_lo, has_hi = start is not None, stop is not None
    lo = np.uint64(max(int(start), 0)) if has_lo else np.uint64(0)
    hi = np.uint64(max(int(stop), 0)) if has_hi else np.uint64(0)
    with Path(file).open('rb') as bio:
        for c in chunks:
            where = f'{path}: MCAP chunk at byte {c.chunk_start_offset}'
            bio.seek(c.chunk_start_offset + 9)
            head = bio.read(28)
            bio.seek(c.chunk_start_offset + 9 + 40 + len(c.compression))
            data = bio.read(c.compressed_size)
            if len(head) != 28 or len(data) != c.compressed_size:
                raise BagError(f'{where}: file ends inside the chunk')
            crc = _CHUNK(head, 0)[3]
            raw = _decompress(where, data, c.compression, c.uncompressed_size)
            if len(raw) != c.uncompressed_size:
                raise BagError(f'{where}: chunk size mismatch: expected {c.uncompressed_size} bytes, got {len(raw)}')
            if crc and crc32(raw) != crc:
                raise BagError(f'{where}: chunk checksum mismatch')
            buf = np.frombuffer(raw, np.uint8)
            out = np.empty((len(raw) // 31 + 1, 4), np.int64)
            n, status, pos, length = _scan_chunk(buf, wanted, has_lo, lo, has_hi, hi, out)
            if status == 1:
                raise BagError(f'{where}: record cut at chunk byte {pos}')
            if status == 2:
                raise BagError(f'{where}: message record of {length} bytes at chunk byte {pos}')
            if status == 3:
                raise BagError(f'{where}: last record runs {pos} bytes past the chunk')
            rows = out[:n]
            if n > 1 and (np.diff(rows[:, 0]) < 0).any():
                rows = rows[np.argsort(rows[:, 0], kind='stable')]
            yield raw, rows


def read_chunks(path, file, chunks, chmap, start, stop):
    """``(topic, msgtype, log_time_ns, raw)`` of the messages of ``chunks`` (in sequence) of ``file`` on
    the channels of ``chmap`` with ``start <= t < stop``, in rosbags' order (:func:`chunk_messages`)."""
    for raw, rows in chunk_messages(path, file, chunks, chmap, start, stop):
        for t, a, b, ch in rows.tolist():
            topic, msgtype = chmap[ch]
            yield topic, msgtype, t, raw[a:b]


def _first(item):
    return item[0]


# ---------------------------------------------------------------------------------------------
# writing


_QOS_PRESETS = ('data', 'latched')
MCAP_COMPRESSIONS = ('zstd', 'lz4', 'none')
ZSTD_LEVEL = 1                  # zstd level of every chunk McapWriter compresses
_MSG_HEAD = struct.Struct('<BQHIQQ').pack      # opcode, record length, channel, sequence, log, publish


def rosbags_qos(preset: str | None):
    if preset is None:
        return []
    from rosbags.interfaces import (
        Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime,
    )
    if preset not in _QOS_PRESETS:
        raise BagError(f'unknown QoS preset {preset!r} (use one of {_QOS_PRESETS})')
    inf = QosTime(2147483647, 4294967295)
    if preset == 'data':
        return [Qos(QosHistory.KEEP_ALL, 0, QosReliability.RELIABLE, QosDurability.VOLATILE,
                    inf, inf, QosLiveliness.AUTOMATIC, inf, False)]
    return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                inf, inf, QosLiveliness.AUTOMATIC, inf, False)]


def _str(text: str) -> bytes:
    b = text.encode()
    return struct.pack('<I', len(b)) + b


def _rec(op: int, body: bytes) -> bytes:
    return struct.pack('<BQ', op, len(body)) + body


def _compressor(compression: str):
    if compression == 'zstd':
        try:
            from compression import zstd  # type: ignore[import-not-found]  (Python >= 3.14)
        except ImportError:
            from backports import zstd  # type: ignore[import-not-found,no-redef]
        # level 1: 1.6x the speed of the default level 3 for 3 % more bytes on the analyzer's
        # recordings (Odometry + /errors/*: 480 against 300 MB/s, ratio 3.71 against 3.83)
        return 'zstd', lambda data: zstd.compress(data, level=ZSTD_LEVEL)
    if compression == 'lz4':
        from lz4.frame import compress  # type: ignore[import-untyped]
        return 'lz4', compress
    return '', bytes



def register_type(typestore, where: str, msgtype: str, msgdef: str | None) -> None:
    """Make ``msgtype`` known to ``typestore``: a Jazzy type already is; another needs its ``.msg``
    text ``msgdef`` (one-line ``BagError`` prefixed with ``where`` otherwise)."""
    if msgtype in typestore.fielddefs:
        return
    if not msgdef:
        raise BagError(f'{where}: unknown message type {msgtype} (give its msgdef)')
    from rosbags.typesys import get_types_from_msg
    try:
        typestore.register(get_types_from_msg(msgdef, msgtype))
    except Exception as err:
        raise BagError(f'{where}: bad msgdef for {msgtype}: {one_line(err)}') from None


class McapWriter:
    """Writes a bare ROS 2 MCAP file incrementally: the project's one MCAP writer.

    Profile ``ros2``, schemas ``ros2msg`` with the full ROS 2 Jazzy definitions of the typestore,
    message encoding ``cdr``, ``offered_qos_profiles`` channel metadata as rosbag2 writes it, so
    rosbags, the ``mcap`` reader, Foxglove and PlotJuggler open it like a file of ``ros2 bag
    record``.  Messages are collected into chunks of about ``chunk_size`` bytes (each with its
    message indexes).  ``close()`` writes the summary and footer.

    ``flush()`` closes the chunk in progress and hands everything to the OS **as a complete MCAP
    file**: from the first flush on, every write to the file is the new data followed by a
    summary and footer for everything written so far (one write call, at the end of the data;
    the next write replaces that tail).  A process killed without closing (SIGKILL) therefore
    leaves a valid, footed file holding every message up to the last flush or chunk boundary,
    which the ``mcap`` library and rosbags open as they are; only a kill inside that one write
    leaves a footer-less file, which ``BagReader`` reads by its recovery scan.  The header,
    schemas and channels reach the OS at once (never a 0-byte file).  Writers that never flush
    (bulk bags) pay nothing for this.

    ``counts`` (topic -> messages written), ``written`` (total) and ``flushed`` (total at the last
    flush or close).
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = 'zstd', chunk_size: int = 1 << 20,
                 overwrite: bool = False, library: str = 'relacc graft_imu.bagio', typestore=None):
        self.path = Path(path)
        if compression not in MCAP_COMPRESSIONS:
            raise BagError(f'{self.path}: unknown compression {compression!r} '
                           f'(choose one of {", ".join(MCAP_COMPRESSIONS)})')
        if int(chunk_size) < 1024:
            raise BagError(f'{self.path}: chunk_size must be >= 1024 bytes, got {chunk_size}')
        if self.path.exists() and not overwrite:
            raise BagError(f'{self.path}: exists already, not overwriting')
        if not self.path.parent.is_dir():
            raise BagError(f'{self.path}: directory {self.path.parent} does not exist')
        self.compression = compression
        self._cname, self._compress = _compressor(compression)
        self.chunk_size = int(chunk_size)
        self.typestore = typestore if typestore is not None else jazzy_typestore()
        try:
            self._file = open(self.path, 'wb')
        except OSError as err:
            raise BagError(f'{self.path}: cannot create: {err.strerror}') from None
        self.closed = False
        self._schemas: dict[str, int] = {}          # msgtype -> schema id
        self._summary_schemas: list[bytes] = []
        self._channels: dict[str, int] = {}         # topic -> channel id
        self._summary_channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}      # channel id -> [log time, offset, ...] of the chunk
        self._cstart = self._cend = None
        self._start = self._end = None
        self._channel_counts: dict[int, int] = {}
        self.types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.written = 0
        self.flushed = 0
        self._live = False          # True after the first flush(): every write ends with a summary + footer
        self._data_end = 0          # file offset where the data section ends (the tail starts)
        self._emit(MCAP_MAGIC + _rec(0x01, _str('ros2') + _str(library)))

    def _emit(self, data: bytes) -> None:
        """Append ``data`` to the data section; once live, followed by a fresh tail (data end,
        summary, footer) in the same write, the file position left at the end of the data."""
        f = self._file
        end = self._data_end + len(data)
        if self._live:
            self._io(lambda: (f.write(data + self._tail(end)), f.flush(), f.seek(end)))
        else:
            self._io(lambda: f.write(data))
        self._data_end = end

    def _io(self, fn, what='write failed'):
        try:
            return fn()
        except OSError as err:
            raise BagError(f'{self.path}: {what}: {err.strerror}') from None

    def add_topic(self, topic: str, msgtype: str, qos: str | None = 'data', *, msgdef: str | None = None) -> int:
        """Declare a topic of a ROS 2 message type (``msgdef``: ``.msg`` text of a type not in Jazzy);
        ``qos``: offered QoS stored with it ('data' RELIABLE + KEEP_ALL, 'latched' TRANSIENT_LOCAL
        depth 1, None).  Returns the channel id."""
        if topic in self._channels:
            raise BagError(f'{self.path}: topic {topic} added twice')
        register_type(self.typestore, f'{self.path}: topic {topic}', msgtype, msgdef)
        from rosbags.rosbag2.metadata import dump_qos_v8
        qos_yaml = dump_qos_v8(rosbags_qos(qos)) if qos is not None else ''
        out = b''
        sid = self._schemas.get(msgtype)
        if sid is None:
            text, _md5 = self.typestore.generate_msgdef(msgtype, ros_version=2)
            sid = self._schemas[msgtype] = len(self._schemas) + 1
            enc = 'ros2idl' if text.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
            data = text.encode()
            rec = _rec(0x03, struct.pack('<H', sid) + _str(msgtype) + _str(enc) + struct.pack('<I', len(data)) + data)
            self._summary_schemas.append(rec)
            out += rec
        cid = self._channels[topic] = len(self._channels) + 1
        meta = _str('offered_qos_profiles') + _str(qos_yaml)
        rec = _rec(0x04, struct.pack('<HH', cid, sid) + _str(topic) + _str('cdr')
                   + struct.pack('<I', len(meta)) + meta)
        self._summary_channels.append(rec)
        self._emit(out + rec)
        self._io(self._file.flush)       # header, schemas and channels on disk from the start
        self.types[topic] = msgtype
        self.counts[topic] = 0
        return cid

    def _channel(self, topic):
        cid = self._channels.get(topic)
        if cid is None:
            raise BagError(f'{self.path}: topic {topic} not added (call add_topic first)')
        if self.closed:
            raise BagError(f'{self.path}: writer is closed')
        return cid

    def write(self, topic: str, log_time_ns: int, raw, publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message at ``log_time_ns``."""
        cid = self._channel(topic)
        t = int(log_time_ns)
        buf = self._buf
        seq = self.counts[topic]
        ix = self._index.get(cid)
        if ix is None:
            ix = self._index[cid] = []
        ix += (t, len(buf))
        buf += _MSG_HEAD(0x05, 22 + len(raw), cid, seq & 0xFFFFFFFF, t,
                         t if publish_time_ns is None else int(publish_time_ns))
        buf += raw
        if self._cstart is None:
            self._cstart = self._cend = t
        elif t < self._cstart:
            self._cstart = t
        elif t > self._cend:
            self._cend = t
        self.counts[topic] = seq + 1
        self.written += 1
        if len(buf) >= self.chunk_size:
            self._close_chunk()

    def write_many(self, topic: str, log_times_ns, raws) -> None:
        """``write(topic, t, raw)`` for each pair, in order (the same bytes; messages of one size, as
        the fixed-size Odometry and Vector3Stamped, are laid out with numpy a chunk at a time).
        ``raws``: a sequence of messages, or an ``(n, size)`` uint8 array of ``n`` messages of
        ``size`` bytes each (``gnss_ins_ekf.wire.Batch.rows``)."""
        if isinstance(raws, np.ndarray):
            if raws.ndim != 2 or raws.dtype != np.uint8:
                raise ValueError(f'{topic}: messages as an array must be (n, size) uint8, got {raws.dtype} {raws.shape}')
            if len(log_times_ns) != raws.shape[0]:
                raise ValueError(f'{topic}: {raws.shape[0]} messages but {len(log_times_ns)} log times')
            if raws.shape[0] == 0:
                return None
            return self._write_fixed(topic, np.asarray(log_times_ns, dtype=np.int64), raws, raws.shape[1])
        n = len(raws)
        if n >= 16:
            size0 = len(raws[0])
            if len(set(map(len, raws))) == 1:
                return self._write_fixed(topic, np.asarray(log_times_ns, dtype=np.int64), raws, size0)
        cid = self._channel(topic)
        seq0 = seq = self.counts[topic]
        buf = self._buf
        ix = self._index.get(cid)
        if ix is None:
            ix = self._index[cid] = []
        size = self.chunk_size
        for t, raw in zip(log_times_ns, raws):
            t = int(t)
            ix += (t, len(buf))
            buf += _MSG_HEAD(0x05, 22 + len(raw), cid, seq & 0xFFFFFFFF, t, t)
            buf += raw
            seq += 1
            if self._cstart is None:
                self._cstart = self._cend = t
            elif t < self._cstart:
                self._cstart = t
            elif t > self._cend:
                self._cend = t
            if len(buf) >= size:
                self._close_chunk()
                buf = self._buf
                ix = self._index[cid] = []
        self.counts[topic] = seq
        self.written += seq - seq0

    def _write_fixed(self, topic, t, raws, size0) -> None:
        cid = self._channel(topic)
        n = len(raws)
        seq0 = self.counts[topic]
        rec = np.empty(n, np.dtype([('op', 'u1'), ('len', '<u8'), ('ch', '<u2'), ('seq', '<u4'),
                                    ('log', '<u8'), ('pub', '<u8'), ('data', 'u1', (size0,))]))
        rec['op'], rec['len'], rec['ch'] = 0x05, 22 + size0, cid
        rec['seq'] = (seq0 + np.arange(n, dtype=np.int64)) & 0xFFFFFFFF
        rec['log'] = rec['pub'] = t
        rec['data'] = raws if isinstance(raws, np.ndarray) else np.frombuffer(b''.join(raws), np.uint8).reshape(n, size0)
        blob = memoryview(rec).cast('B')
        step = rec.itemsize
        i = 0
        while i < n:
            start = len(self._buf)
            m = min(n - i, max(1, -(-(self.chunk_size - start) // step)))   # the chunk closes after message m
            self._buf += blob[i * step:(i + m) * step]
            pairs = np.empty((m, 2), np.int64)
            pairs[:, 0] = t[i:i + m]
            pairs[:, 1] = start + step * np.arange(m, dtype=np.int64)
            self._index.setdefault(cid, []).extend(pairs.reshape(-1).tolist())
            lo, hi = int(t[i:i + m].min()), int(t[i:i + m].max())
            self._cstart = lo if self._cstart is None else min(self._cstart, lo)
            self._cend = hi if self._cend is None else max(self._cend, hi)
            i += m
            if len(self._buf) >= self.chunk_size:
                self._close_chunk()
        self.counts[topic] = seq0 + n
        self.written += n

    def _close_chunk(self):
        data, index = self._buf, self._index
        if not data:
            return
        cstart, cend = self._cstart, self._cend
        self._buf, self._index, self._cstart, self._cend = bytearray(), {}, None, None
        from zlib import crc32
        comp = self._compress(data)
        cname = _str(self._cname)
        pos = self._data_end
        head = struct.pack('<BQQQQI', 0x06, 28 + len(cname) + 8 + len(comp), cstart, cend, len(data), crc32(data))
        parts = [head, cname, struct.pack('<Q', len(comp)), comp]
        chunk_len = len(head) + len(cname) + 8 + len(comp)
        offsets, ipos = [], pos + chunk_len
        for cid in sorted(index):
            ix = index[cid]
            n = len(ix) // 2
            arr = np.asarray(ix, dtype='<u8').tobytes()
            rec = struct.pack('<BQHI', 0x07, 6 + 16 * n, cid, 16 * n) + arr
            offsets.append(struct.pack('<HQ', cid, ipos))
            parts.append(rec)
            ipos += len(rec)
            self._channel_counts[cid] = self._channel_counts.get(cid, 0) + n
        self._start = cstart if self._start is None else min(self._start, cstart)
        self._end = cend if self._end is None else max(self._end, cend)
        offs = b''.join(offsets)
        self._chunk_indexes.append(_rec(0x08, struct.pack('<QQQQI', cstart, cend, pos, chunk_len, len(offs)) + offs
                                        + struct.pack('<Q', ipos - pos - chunk_len) + cname
                                        + struct.pack('<QQ', len(comp), len(data))))
        self._emit(b''.join(parts))

    def flush(self) -> int:
        """Close the chunk in progress and pass everything to the OS as a complete MCAP file (see
        the class); returns ``flushed``."""
        if self.closed:
            return self.flushed
        if not self._live:
            self._live = True
            if not self._buf:               # nothing to close: the tail for what is there
                self._emit(b'')
        if self.flushed != self.written or self._buf:
            self._close_chunk()
        self._io(self._file.flush)
        self.flushed = self.written
        return self.flushed

    def _tail(self, data_end: int) -> bytes:
        """Data end, summary (schemas, channels, statistics, chunk indexes, offsets) and footer of
        the chunks written so far, for a data section ending at ``data_end``."""
        from zlib import crc32
        data_end_rec = _rec(0x0F, struct.pack('<I', 0))
        summary_start = data_end + len(data_end_rec)
        groups, pos, parts = [], summary_start, []
        counts = b''.join(struct.pack('<HQ', c, n) for c, n in sorted(self._channel_counts.items()) if n)
        stats = _rec(0x0B, struct.pack('<QHIIIIQQI', sum(self._channel_counts.values()), len(self._schemas),
                                       len(self._channels), 0, 0, len(self._chunk_indexes), self._start or 0,
                                       self._end or 0, len(counts)) + counts)
        for op, recs in ((0x03, self._summary_schemas), (0x04, self._summary_channels),
                         (0x0B, [stats]), (0x08, self._chunk_indexes)):
            if recs:
                n = sum(len(r) for r in recs)
                groups.append(_rec(0x0E, struct.pack('<BQQ', op, pos, n)))
                parts += recs
                pos += n
        offsets_start = pos
        parts += groups
        summary = b''.join(parts)
        foot = struct.pack('<BQQQ', 0x02, 20, summary_start, offsets_start)
        return data_end_rec + summary + foot + struct.pack('<I', crc32(summary + foot)) + MCAP_MAGIC

    def close(self) -> None:
        """Write summary and footer (the file is complete afterwards).  Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            live, self._live = self._live, False
            self._close_chunk()
            f = self._file
            f.write(self._tail(self._data_end))
            if live:
                f.truncate()
            f.flush()
            os.fsync(f.fileno())
        except BagError as err:
            raise BagError(str(err).replace(': write failed:', ': cannot finish:')) from None
        except OSError as err:
            raise BagError(f'{self.path}: cannot finish: {err.strerror}') from None
        finally:
            self._file.close()
        self.flushed = self.written

    def abort(self) -> None:
        """Close without summary and footer (the chunk in progress is lost)."""
        if not self.closed:
            self.closed = True
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
