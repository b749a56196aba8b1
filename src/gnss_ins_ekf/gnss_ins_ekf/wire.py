"""wire: the CDR codec of the four message types relacc moves in bulk, without a serializer.

``sensor_msgs/Imu``, ``sensor_msgs/NavSatFix``, ``nav_msgs/Odometry`` and
``geometry_msgs/Vector3Stamped`` in plain CDR (XCDR1, as Fast DDS sends them): a 4-byte
encapsulation header (``00 00`` big, ``00 01`` little endian), then the fields, each aligned to its
size relative to the end of that header.  Once the frame-id lengths are known every field is at a
fixed offset, so a message is read with one ``struct`` call and a batch of one stream (same
layout) as numpy columns of an ``(n, size)`` byte array.

- ``decode(raw, msgtype)``: one message -> ``{field: value}`` (floats, tuples, ints, str);
- ``decode_batch(raws, msgtype, fields=None)``: many messages -> ``{field: array}`` (vectorised for one layout);
- ``batch(raws, msgtype)``: a :class:`Batch` view of messages of one layout (read, patch, re-emit),
  or None;
- ``Reader(msgtype, *fields)``: the fast form of ``decode`` for a few fields (per-message paths);
- ``imu_layout(raw)``: ``(endian, stamp_ns, base)`` of an Imu, for patching it in place;
- ``Encoder(msgtype, frame_id, ...)``: many messages with fixed frame ids from arrays (little
  endian, padded with zeros to a multiple of 4 bytes as a ROS 2 subscriber receives them);
- ``encode(msgtype, stamp_ns, frame_id, ...)``: one message.

Anything that is not such a message raises :class:`MalformedMessage` (one line).  Pure Python +
numpy.  Field names are the ROS paths below the header, flattened (``twist.twist.linear`` ->
``twist_linear``); ``stamp_ns`` is ``sec * 1e9 + nanosec``.
"""
from __future__ import annotations

import struct

import numpy as np

from .contract import IMU, NAVSATFIX, ODOMETRY, VECTOR3_STAMPED

NS = 1_000_000_000
_SHORT = {IMU: 'sensor_msgs/Imu', NAVSATFIX: 'sensor_msgs/NavSatFix', ODOMETRY: 'nav_msgs/Odometry',
          VECTOR3_STAMPED: 'geometry_msgs/Vector3Stamped'}

#: float64 fields of each type: name -> (offset from ``base``, count); ``base`` is the 8-aligned
#: offset of the first double.  NavSatFix also has ``status`` (int8), ``service`` (uint16) before
#: ``base`` and ``position_covariance_type`` (uint8) at ``base + 96``.
FIELDS = {
    IMU: {'orientation': (0, 4), 'orientation_covariance': (32, 9), 'angular_velocity': (104, 3),
          'angular_velocity_covariance': (128, 9), 'linear_acceleration': (200, 3),
          'linear_acceleration_covariance': (224, 9)},
    ODOMETRY: {'position': (0, 3), 'orientation': (24, 4), 'pose_covariance': (56, 36),
               'twist_linear': (344, 3), 'twist_angular': (368, 3), 'twist_covariance': (392, 36)},
    NAVSATFIX: {'latitude': (0, 1), 'longitude': (8, 1), 'altitude': (16, 1),
                'position_covariance': (24, 9)},
    VECTOR3_STAMPED: {'vector': (0, 3)},
}
_BODY = {IMU: 296, ODOMETRY: 680, NAVSATFIX: 97, VECTOR3_STAMPED: 24}   # bytes from base to the end
_INTS = ('status', 'service', 'position_covariance_type')               # NavSatFix
_DEFAULTS = {IMU: {'orientation': (0.0, 0.0, 0.0, 1.0)}, ODOMETRY: {'orientation': (0.0, 0.0, 0.0, 1.0)}}


class MalformedMessage(ValueError):
    """Raw bytes that are not a plain-CDR message of the expected type."""


def _align(p, k):
    """``p`` rounded up to alignment ``k`` relative to the end of the 4-byte header."""
    return 4 + ((p - 4 + k - 1) & ~(k - 1))


class _Layout:
    """Absolute offsets of one type with given frame-id lengths (NUL included) and endianness."""

    def __init__(self, msgtype, e, slen, clen):
        self.msgtype, self.e = msgtype, e
        p = 16 + slen                                   # end of header.frame_id
        self.child = None
        if msgtype == ODOMETRY:
            self.child = _align(p, 4)                   # child_frame_id length field
            p = self.child + 4 + clen
        self.strings_end = p
        if msgtype == NAVSATFIX:
            self.status = p
            self.service = _align(p + 1, 2)
            p = self.service + 2
        self.base = _align(p, 8)
        self.end = self.base + _BODY[msgtype]
        self.size = (self.end + 3) & ~3
        self.fields = {k: (self.base + o, n) for k, (o, n) in FIELDS[msgtype].items()}
        self.body = struct.Struct(e + f'{sum(n for _o, n in FIELDS[msgtype].values())}d'
                                  + ('B' if msgtype == NAVSATFIX else ''))
        self.slices = [(k, o // 8, o // 8 + n, n) for k, (o, n) in FIELDS[msgtype].items()]


_LAYOUTS: dict = {}
_HEAD = {e: struct.Struct(e + 'iII').unpack_from for e in ('<', '>')}
_U32 = {e: struct.Struct(e + 'I').unpack_from for e in ('<', '>')}
_SERVICE = {e: struct.Struct(e + 'H').unpack_from for e in ('<', '>')}


def _layout(msgtype, e, slen, clen=0) -> _Layout:
    key = (msgtype, e, slen, clen)
    lay = _LAYOUTS.get(key)
    if lay is None:
        if msgtype not in _BODY:
            raise ValueError(f'wire: no codec for {msgtype}')
        lay = _LAYOUTS[key] = _Layout(msgtype, e, slen, clen)
    return lay


def _string_at(raw, pos, n, e, what):
    """Length field (NUL included) of the CDR string at ``pos``, checked."""
    if pos + 4 > n:
        raise MalformedMessage(f'{n} bytes, too short for {what}')
    slen, = _U32[e](raw, pos)
    if slen < 1 or pos + 4 + slen > n or raw[pos + 3 + slen] != 0:
        raise MalformedMessage(f'bad {what} string (length field {slen}, message {n} bytes)')
    return slen


def _parse(raw, msgtype):
    """``(layout, stamp_ns, frame_id length)`` of one message; raises :class:`MalformedMessage`."""
    n = len(raw)
    if n < 20 or raw[0] != 0 or raw[1] > 1:
        if n < 20:
            raise MalformedMessage(f'{n} bytes, too short for a {_SHORT.get(msgtype, msgtype)}')
        raise MalformedMessage(f'unsupported CDR encapsulation 0x{raw[0]:02x}{raw[1]:02x} '
                               '(expected plain CDR, 0x0000 or 0x0001)')
    e = '<' if raw[1] else '>'
    sec, nsec, slen = _HEAD[e](raw, 4)
    if slen < 1 or 16 + slen > n or raw[15 + slen] != 0 or nsec >= NS:
        if nsec < NS:
            raise MalformedMessage(f'bad header.frame_id string (length field {slen}, message {n} bytes)')
        raise MalformedMessage(f'header.stamp.nanosec {nsec} >= 1e9')
    clen = _string_at(raw, _align(16 + slen, 4), n, e, 'child_frame_id') if msgtype == ODOMETRY else 0
    lay = _LAYOUTS.get((msgtype, e, slen, clen)) or _layout(msgtype, e, slen, clen)
    if lay.end > n:
        raise MalformedMessage(f'{n} bytes, expected {lay.end} for a {_SHORT[msgtype]} with '
                               + (f'a {slen - 1}-character frame_id' if lay.child is None
                                  else 'these frame ids'))
    return lay, sec * NS + nsec, slen


def _text(raw, a, b):
    return bytes(raw[a:b]).decode('utf-8', 'replace')


def imu_layout(raw) -> tuple[str, int, int]:
    """``(endian, stamp_ns, base)`` of a serialized sensor_msgs/Imu: ``endian`` the struct prefix
    ``'<'``/``'>'``, ``base`` the offset of the orientation; field ``k`` is at
    ``base + FIELDS[IMU][k][0]``.  Raises :class:`MalformedMessage`."""
    lay, stamp, _slen = _parse(raw, IMU)
    return lay.e, stamp, lay.base


class Reader:
    """The fast form of ``decode`` for chosen float64 fields (in ``FIELDS`` order):
    ``Reader(IMU, 'angular_velocity', 'linear_acceleration')(raw)`` ->
    ``(stamp_ns, frame_id, child_frame_id, values)``, ``values`` the fields' doubles one after the
    other in one tuple (one ``struct`` call that skips the others); ``child_frame_id`` None but for
    Odometry.  Raises :class:`MalformedMessage`."""

    def __init__(self, msgtype, *fields):
        f = FIELDS[msgtype]
        offs = [f[k] for k in fields]
        if any(o1 < o0 + 8 * n0 for (o0, n0), (o1, _n1) in zip(offs, offs[1:])):
            raise ValueError(f'wire.Reader: fields of {msgtype} not in FIELDS order: {fields}')
        fmt, p = '', offs[0][0]
        for o, n in offs:
            fmt += (f'{o - p}x' if o > p else '') + f'{n}d'
            p = o + 8 * n
        self.msgtype, self.start = msgtype, offs[0][0]
        self._unpack = {e: struct.Struct(e + fmt).unpack_from for e in ('<', '>')}

    def __call__(self, raw) -> tuple:
        lay, stamp, slen = _parse(raw, self.msgtype)
        child = None if lay.child is None else _text(raw, lay.child + 4, lay.strings_end - 1)
        return (stamp, bytes(raw[16:15 + slen]).decode('utf-8', 'replace'), child,
                self._unpack[lay.e](raw, lay.base + self.start))


def decode(raw, msgtype) -> dict:
    """One serialized message -> ``{'stamp_ns', 'frame_id'[, 'child_frame_id'], field: value}``:
    a float for a single double, a tuple for several; NavSatFix's integers as int."""
    lay, stamp, slen = _parse(raw, msgtype)
    out = {'stamp_ns': stamp, 'frame_id': _text(raw, 16, 15 + slen)}
    if lay.child is not None:
        out['child_frame_id'] = _text(raw, lay.child + 4, lay.strings_end - 1)
    v = lay.body.unpack_from(raw, lay.base)
    for k, a, b, n in lay.slices:
        out[k] = v[a] if n == 1 else v[a:b]
    if msgtype == NAVSATFIX:
        out['status'] = struct.unpack_from('b', raw, lay.status)[0]
        out['service'] = _SERVICE[lay.e](raw, lay.service)[0]
        out['position_covariance_type'] = v[-1]
    return out


class Batch:
    """``n`` messages of one type and layout (same size, encapsulation and frame ids) as an
    ``(n, size)`` uint8 array ``rows``: ``get`` / ``put`` a field as an ``(n, k)`` float64 array,
    ``messages()`` the bytes."""

    def __init__(self, rows, lay: _Layout, stamp_ns, frame_id, child_frame_id=None):
        self.rows, self._lay = rows, lay
        self.msgtype, self.endian, self.base = lay.msgtype, lay.e, lay.base
        self.stamp_ns, self.frame_id, self.child_frame_id = stamp_ns, frame_id, child_frame_id

    def __len__(self):
        return self.rows.shape[0]

    def get(self, *names) -> np.ndarray:
        """Field ``name`` of every message, native float64 ``(n, k)`` (``(n,)`` for one double);
        several names: their columns side by side ``(n, k1 + k2 ...)`` (one copy per run of
        adjacent fields)."""
        f = self._lay.fields
        runs = []                                       # [offset, count] of adjacent fields
        for x in names:
            o, k = f[x]
            if runs and runs[-1][0] + 8 * runs[-1][1] == o:
                runs[-1][1] += k
            else:
                runs.append([o, k])
        cols = []
        for o, k in runs:
            a = self.rows[:, o:o + 8 * k].copy().view(self.endian + 'f8')
            cols.append(a.astype(np.float64) if a.dtype.byteorder not in ('=', '|') else a)
        a = cols[0] if len(cols) == 1 else np.concatenate(cols, axis=1)
        return a[:, 0] if len(names) == 1 and f[names[0]][1] == 1 else a

    def put(self, name, values) -> None:
        """Write field ``name`` of every message (``rows`` must be writable: see ``copy``)."""
        o, k = self._lay.fields[name]
        n = self.rows.shape[0]
        v = np.ascontiguousarray(np.asarray(values).reshape(n, k), dtype=self.endian + 'f8')
        self.rows[:, o:o + 8 * k] = v.view(np.uint8).reshape(n, 8 * k)

    def copy(self) -> Batch:
        return Batch(self.rows.copy(), self._lay, self.stamp_ns, self.frame_id, self.child_frame_id)

    def messages(self) -> list[bytes]:
        s = self.rows.shape[1]
        b = self.rows.tobytes()
        return [b[i:i + s] for i in range(0, len(b), s)]


def batch(raws, msgtype) -> Batch | None:
    """A :class:`Batch` of ``raws`` when every message is well formed (checked as ``decode``
    checks one) with the size, encapsulation and frame ids of the first: one stream; else None
    (then decode each, which names the problem)."""
    if not raws:
        return None
    size = len(raws[0])
    if any(len(r) != size for r in raws):
        return None
    try:
        lay, _st, _slen = _parse(raws[0], msgtype)
    except MalformedMessage:
        return None
    rows = np.frombuffer(b''.join(raws), np.uint8).reshape(len(raws), size)
    se = lay.strings_end
    if not ((rows[:, :4] == rows[0, :4]).all() and (rows[:, 12:se] == rows[0, 12:se]).all()):
        return None
    e = lay.e
    sec = rows[:, 4:8].copy().view(e + 'i4')[:, 0].astype(np.int64)
    nsec = rows[:, 8:12].copy().view(e + 'u4')[:, 0].astype(np.int64)
    if (nsec >= NS).any():
        return None
    r0 = raws[0]
    frame = _text(r0, 16, 15 + _U32[e](r0, 12)[0])
    child = _text(r0, lay.child + 4, se - 1) if lay.child is not None else None
    return Batch(rows, lay, sec * NS + nsec, frame, child)


def decode_batch(raws, msgtype, fields=None) -> dict:
    """``decode`` over a sequence of messages, stacked: ``stamp_ns`` (n,) int64, each field (n,)
    or (n, k) float64 (NavSatFix's integers int64), ``frame_id`` (and ``child_frame_id``) a list of
    str; ``fields``: only these float fields (default all).  One array operation when the messages
    share one layout (``batch``), else message by message; raises :class:`MalformedMessage` for
    the first malformed one."""
    b = batch(raws, msgtype)
    if b is not None:
        out = {'stamp_ns': b.stamp_ns, 'frame_id': [b.frame_id] * len(b)}
        if b.child_frame_id is not None:
            out['child_frame_id'] = [b.child_frame_id] * len(b)
        for k in FIELDS[msgtype] if fields is None else fields:
            out[k] = b.get(k)
        if msgtype == NAVSATFIX:
            lay, rows = b._lay, b.rows
            out['status'] = rows[:, lay.status].view(np.int8).astype(np.int64)
            out['service'] = rows[:, lay.service:lay.service + 2].copy().view(lay.e + 'u2')[:, 0].astype(np.int64)
            out['position_covariance_type'] = rows[:, lay.base + 96].astype(np.int64)
        return out
    rows = [decode(r, msgtype) for r in raws]
    keys = list(rows[0]) if rows else ['stamp_ns', 'frame_id', *FIELDS[msgtype]]
    if fields is not None:
        keys = [k for k in keys if k not in FIELDS[msgtype] or k in fields]
    out = {}
    for k in keys:
        if k in ('frame_id', 'child_frame_id'):
            out[k] = [r[k] for r in rows]
        elif k == 'stamp_ns' or k in _INTS:
            out[k] = np.array([r[k] for r in rows], dtype=np.int64)
        else:
            n = FIELDS[msgtype][k][1]
            out[k] = np.array([r[k] for r in rows], dtype=np.float64).reshape((len(rows), n) if n > 1 else -1)
    return out


def stack(parts) -> dict | None:
    """The :func:`decode_batch` dicts of consecutive blocks of one topic as one: arrays
    concatenated, lists (frame ids) joined; None for no blocks."""
    if not parts:
        return None
    return {k: ([x for p in parts for x in p[k]] if isinstance(parts[0][k], list)
                else np.concatenate([p[k] for p in parts])) for k in parts[0]}


# ---------------------------------------------------------------------------------------------
# encoding (little endian, as ROS 2 sends)

def encode(msgtype, stamp_ns, frame_id='', child_frame_id='', **fields) -> bytes:
    """One message, little endian, zero padded to a multiple of 4 bytes; absent fields take the
    ROS default (0; a quaternion (0, 0, 0, 1))."""
    fid, cid = frame_id.encode() + b'\0', child_frame_id.encode() + b'\0'
    lay = _layout(msgtype, '<', len(fid), len(cid) if msgtype == ODOMETRY else 0)
    buf = bytearray(lay.size)
    buf[1] = 1
    sec, nsec = divmod(int(stamp_ns), NS)
    struct.pack_into('<iII', buf, 4, sec, nsec, len(fid))
    buf[16:16 + len(fid)] = fid
    if lay.child is not None:
        struct.pack_into('<I', buf, lay.child, len(cid))
        buf[lay.child + 4:lay.strings_end] = cid
    for k, v in {**_DEFAULTS.get(msgtype, {}), **fields}.items():
        if k in _INTS and msgtype == NAVSATFIX:
            fmt, off = {'status': ('<b', lay.status), 'service': ('<H', lay.service),
                        'position_covariance_type': ('<B', lay.base + 96)}[k]
            struct.pack_into(fmt, buf, off, int(v))
            continue
        if k not in lay.fields:
            raise ValueError(f'wire: {msgtype} has no field {k!r}')
        o, n = lay.fields[k]
        v = np.asarray(v, dtype='<f8').reshape(-1)
        if v.shape[0] != n:
            raise ValueError(f'wire: {msgtype}.{k} takes {n} values, got {v.shape[0]}')
        buf[o:o + 8 * n] = v.tobytes()
    return bytes(buf)


class Encoder:
    """Many messages of one type whose frame ids and ``constants`` (fields, NavSatFix's integers)
    are fixed: ``encode(stamps_ns, **fields)`` -> a :class:`Batch` (``.rows``, ``.messages()``).

    Fields not given are the constant's value (else the ROS default, see ``encode``).  A field is an ``(n,)`` or
    ``(n, k)`` array (``(n, a, b)`` with ``a * b = k`` is flattened row-major)."""

    def __init__(self, msgtype, frame_id='', child_frame_id='', **constants):
        self.msgtype = msgtype
        self.template = np.frombuffer(encode(msgtype, 0, frame_id, child_frame_id, **constants), np.uint8)
        fid, cid = frame_id.encode() + b'\0', child_frame_id.encode() + b'\0'
        self._lay = _layout(msgtype, '<', len(fid), len(cid) if msgtype == ODOMETRY else 0)
        self.size = self._lay.size
        self.fields = {k: n for k, (_o, n) in self._lay.fields.items()}
        self.frame_id, self.child_frame_id = frame_id, (child_frame_id if msgtype == ODOMETRY else None)
        f = self._lay.fields
        self._dtype = np.dtype({'names': ['sec', 'nsec', *f],
                                'formats': ['<i4', '<u4'] + [('<f8', (n,)) if n > 1 else '<f8' for _o, n in f.values()],
                                'offsets': [4, 8] + [o for o, _n in f.values()], 'itemsize': self.size})

    def encode(self, stamps_ns, **fields) -> Batch:
        st = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        n = st.shape[0]
        sec = st // NS
        if n and (sec.min() < -2 ** 31 or sec.max() > 2 ** 31 - 1):
            raise ValueError('wire: stamp outside the range of builtin_interfaces/Time')
        out = np.empty(n, self._dtype)
        rows = out.view(np.uint8).reshape(n, self.size)
        rows[:] = self.template
        out['sec'] = sec
        out['nsec'] = st % NS
        for k, v in fields.items():
            k_n = self.fields.get(k)
            if k_n is None:
                raise ValueError(f'wire: {self.msgtype} has no field {k!r}')
            out[k] = np.asarray(v, dtype=np.float64).reshape((n, k_n) if k_n > 1 else n)
        return Batch(rows, self._lay, st, self.frame_id, self.child_frame_id)
