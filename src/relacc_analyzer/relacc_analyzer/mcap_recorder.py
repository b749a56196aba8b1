"""Incremental ROS 2 MCAP recorder: a bare ``.mcap`` file that survives an interruption.

The analyzer node records into one of these per run (``RUN_DIR/<run name>.mcap``).  The file is
a real ROS 2 MCAP file (profile ``ros2``, schemas ``ros2msg`` with the full ROS 2 Jazzy message
definitions from the rosbags typestore, message encoding ``cdr``, ``offered_qos_profiles`` channel
metadata as rosbag2 writes it), so ``rosbags``, the ``mcap`` reader, Foxglove and PlotJuggler open
it like a file of ``ros2 bag record``.

Durability.  Messages are collected into chunks (zstd by default); :meth:`McapRecorder.flush`
closes the chunk in progress and hands everything to the operating system (the node calls it
every ``flush_period`` seconds).  :meth:`McapRecorder.close` writes the summary and footer: the
file is then complete (the node does it at end of stream and on SIGINT/SIGTERM).  A process that
is killed without a chance to close (SIGKILL, power loss of the process) leaves a file without
summary: every message up to the last flush is in complete chunks there, and
``graft_imu.bagio.BagReader`` reads them (its truncated-MCAP recovery scan).

Why not ``graft_imu.bagio.BagWriter``: it writes through rosbags' writer, which keeps up to
1 MiB of messages in memory with no way to flush them and writes ``metadata.yaml`` only when
closed; this module uses the ``mcap`` package's writer, whose ``flush()`` is public.

Pure Python (no rclpy).  Errors raise :class:`RecorderError` whose message is one line naming
the file.
"""
from __future__ import annotations

import os
from pathlib import Path

from graft_imu import bagio

COMPRESSIONS = ('zstd', 'lz4', 'none')
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'


class RecorderError(Exception):
    """A recording that cannot be written (one-line message naming the file)."""


def _qos_yaml(preset):
    """``offered_qos_profiles`` channel metadata in rosbag2's YAML form ('' for none)."""
    if preset is None:
        return ''
    from rosbags.rosbag2.metadata import dump_qos_v8
    return dump_qos_v8(bagio._rosbags_qos(preset))


class McapRecorder:
    """Writes a ROS 2 MCAP file incrementally.

    >>> rec = McapRecorder('run/x.mcap')
    >>> rec.add_topic('/errors/position', 'geometry_msgs/msg/Vector3Stamped')
    >>> rec.write('/errors/position', t_ns, raw_cdr)
    >>> rec.flush(); ...; rec.close()

    ``counts`` (topic -> messages written), ``written`` (total) and ``flushed`` (total at the last
    flush or close: what a SIGKILL cannot take away).
    """

    def __init__(self, path, *, compression='zstd', chunk_size=1 << 20, overwrite=False,
                 library='relacc_analyzer.mcap_recorder'):
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        if compression not in COMPRESSIONS:
            raise RecorderError(f'{self.path}: unknown compression {compression!r} '
                                f'(choose one of {", ".join(COMPRESSIONS)})')
        if int(chunk_size) < 1024:
            raise RecorderError(f'{self.path}: chunk_size must be >= 1024 bytes, got {chunk_size}')
        if self.path.exists() and not overwrite:
            raise RecorderError(f'{self.path}: exists already, not overwriting')
        if not self.path.parent.is_dir():
            raise RecorderError(f'{self.path}: directory {self.path.parent} does not exist')
        try:
            self._file = open(self.path, 'wb')
        except OSError as err:
            raise RecorderError(f'{self.path}: cannot create: {err.strerror}') from None
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}[compression]
        self.compression = compression
        self._w = Writer(self._file, chunk_size=int(chunk_size), compression=comp)
        self._w.start(profile=PROFILE, library=library)
        self._typestore = bagio.jazzy_typestore()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.written = 0
        self.flushed = 0
        self.closed = False

    def add_topic(self, topic: str, msgtype: str, qos: str | None = 'data') -> int:
        """Declare a topic of a ROS 2 Jazzy message type; ``qos``: offered QoS stored with it
        ('data' RELIABLE + KEEP_ALL, 'latched' TRANSIENT_LOCAL depth 1, None)."""
        if topic in self._channels:
            raise RecorderError(f'{self.path}: topic {topic} added twice')
        if msgtype not in self._typestore.fielddefs:
            raise RecorderError(f'{self.path}: topic {topic}: unknown message type {msgtype}')
        sid = self._schemas.get(msgtype)
        if sid is None:
            text, _md5 = self._typestore.generate_msgdef(msgtype, ros_version=2)
            sid = self._schemas[msgtype] = self._w.register_schema(msgtype, SCHEMA_ENCODING,
                                                                   text.encode())
        self._channels[topic] = self._w.register_channel(
            topic, MESSAGE_ENCODING, sid, {'offered_qos_profiles': _qos_yaml(qos)})
        self.types[topic] = msgtype
        self.counts[topic] = 0
        return self._channels[topic]

    def write(self, topic: str, log_time_ns: int, raw, publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message at ``log_time_ns``."""
        cid = self._channels.get(topic)
        if cid is None:
            raise RecorderError(f'{self.path}: topic {topic} not added (call add_topic first)')
        if self.closed:
            raise RecorderError(f'{self.path}: recorder is closed')
        t = int(log_time_ns)
        self._w.add_message(cid, t, bytes(raw), t if publish_time_ns is None else int(publish_time_ns),
                            self.counts[topic])
        self.counts[topic] += 1
        self.written += 1

    def write_many(self, topic: str, log_times_ns, raws) -> None:
        """``write(topic, t, raw)`` for each pair, in order."""
        cid = self._channels.get(topic)
        if cid is None:
            raise RecorderError(f'{self.path}: topic {topic} not added (call add_topic first)')
        if self.closed:
            raise RecorderError(f'{self.path}: recorder is closed')
        add = self._w.add_message
        seq = self.counts[topic]
        for t, raw in zip(log_times_ns, raws):
            t = int(t)
            add(cid, t, bytes(raw), t, seq)
            seq += 1
        n = seq - self.counts[topic]
        self.counts[topic] = seq
        self.written += n

    def flush(self) -> int:
        """Close the chunk in progress and pass everything to the OS; returns ``flushed``."""
        if not self.closed and self.flushed != self.written:
            try:
                self._w.flush()
            except OSError as err:
                raise RecorderError(f'{self.path}: write failed: {err.strerror}') from None
            self.flushed = self.written
        return self.flushed

    def close(self) -> None:
        """Write summary and footer (the file is complete afterwards).  Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self._w.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as err:
            raise RecorderError(f'{self.path}: cannot finish: {err.strerror}') from None
        finally:
            self._file.close()
        self.flushed = self.written

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
