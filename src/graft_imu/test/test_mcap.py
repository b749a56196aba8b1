"""The MCAP file format (graft_imu.mcap): our files read by the independent mcap package, the
recovery scan of truncated files, the fast chunk reader against rosbags (same messages, same order)
and its errors.  Written through bagio.BagWriter and read through bagio.BagReader, as the project
does.  No ROS needed."""
import os
import pathlib
import struct

import numpy as np
import pytest

from graft_imu import bagio, mcap
from graft_imu.bagio import IMU, NAVSATFIX, BagError, BagReader, BagWriter

T0 = 1_600_000_000_000_000_000


def imu_dict(i, t):
    return {'header': {'stamp': t, 'frame_id': 'imu_link'},
            'orientation_covariance': [-1.0] + [0.0] * 8,
            'angular_velocity': {'x': 0.001 * i, 'y': -0.002 * i, 'z': 0.5},
            'linear_acceleration': {'x': 0.1, 'y': 0.2 * i, 'z': 9.8}}


def fix_dict(k, t):
    return {'header': {'stamp': t, 'frame_id': 'gnss'}, 'status': {'status': 0, 'service': 1},
            'latitude': 30.0 + 1e-6 * k, 'longitude': 114.0 - 1e-6 * k, 'altitude': 20.0 + k,
            'position_covariance': [1.0, 0, 0, 0, 2.0, 0, 0, 0, 3.0], 'position_covariance_type': 2}


def write_small(path, storage='mcap', n=3000, gnss_every=100, compression=None):
    """IMU at 100 Hz + GNSS; returns the written list [(topic, t, raw)] in write order."""
    written = []
    with BagWriter(path, storage=storage, compression=compression) as w:
        w.add_topic('/imu/reference', IMU)
        w.add_topic('/gnss/fix', NAVSATFIX)
        for i in range(n):
            t = T0 + (i + 1) * 10_000_000
            raw = w.serialize('/imu/reference', imu_dict(i, t))
            w.write('/imu/reference', t, raw)
            written.append(('/imu/reference', t, raw))
            if (i + 1) % gnss_every == 0:
                tg = t + 5_000_000
                raw = w.serialize('/gnss/fix', fix_dict(i, tg))
                w.write('/gnss/fix', tg, raw)
                written.append(('/gnss/fix', tg, raw))
    return written


@pytest.fixture(scope='module')
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp('small') / 'mcap'
    return path, write_small(path)


def test_mcap_readable_by_independent_mcap_package(small):
    """The mcap package (another implementation) reads our MCAP: same topics, times, bytes, values."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    path, written = small
    files = list(path.glob('*.mcap'))
    assert len(files) == 1
    with open(files[0], 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        seen = [(ch.topic, msg.log_time, msg.data) for _s, ch, msg in reader.iter_messages(log_time_order=True)]
        assert seen == written
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, ch, msg, dec in reader.iter_decoded_messages(topics=['/gnss/fix']):
            assert dec.header.frame_id == 'gnss' and abs(dec.longitude - (114.0 - 99e-6)) < 1e-12
            assert ch.message_encoding == 'cdr'
            break


# ------------------------------------------------------------------------------------ truncation

def _cut(src_dir, dst_dir, fraction):
    import shutil
    shutil.copytree(src_dir, dst_dir)
    f = next(pathlib.Path(dst_dir).glob('*.mcap'))
    size = f.stat().st_size
    os.truncate(f, int(size * fraction))
    return f, int(size * fraction)


@pytest.mark.parametrize('compression', [None, 'zstd'])
def test_truncated_mcap_reads_a_prefix_and_counts_the_loss(tmp_path, compression):
    written = write_small(tmp_path / 'full', 'mcap', n=20000, gnss_every=100, compression=compression)
    f, cut = _cut(tmp_path / 'full', tmp_path / 'cut', 0.6)
    with BagReader(tmp_path / 'cut') as r:
        tr = r.truncation
        assert tr is not None and tr.file_bytes == cut and 0 <= tr.bytes_lost < cut
        got = [(t, ts, raw) for t, _m, ts, raw in r.messages()]
        assert got == written[:len(got)]          # exactly the readable prefix, in order
        assert tr.messages_read == len(got) == r.message_count
        assert tr.messages_expected == len(written)
        assert tr.messages_lost == len(written) - len(got)
        frac = len(got) / len(written)
        # uncompressed: complete records of the cut chunk are recovered; zstd: whole chunks only
        if compression is None:   # messages ~ evenly spread over the bytes; < 1 record unreadable
            assert 0.55 < frac < 0.65 and tr.bytes_lost < 1000
        else:
            assert 0.3 < frac < 0.65
        text = tr.describe()
        assert str(f) in text and f'{tr.messages_lost} of {len(written)} messages lost' in text
    with BagReader(f) as r:                        # bare file: loss unknown, said so
        assert r.truncation.messages_lost is None
        assert 'number of lost messages unknown' in r.truncation.describe()
        assert sum(1 for _ in r.messages()) == len(got)


def test_truncated_mcap_tiny_and_empty(tmp_path):
    write_small(tmp_path / 'full', 'mcap', n=50)
    f, _ = _cut(tmp_path / 'full', tmp_path / 'cut', 0.0)
    with pytest.raises(BagError, match='empty file'):
        BagReader(f)
    with f.open('wb') as fh:
        fh.write(mcap.MCAP_MAGIC + b'\x01\x05')
    with BagReader(f) as r:
        assert r.message_count == 0 and r.truncation.messages_read == 0 and list(r.messages()) == []


# ------------------------------------------------------------------- fast MCAP path vs rosbags

def _both_paths(monkeypatch, path, *args):
    """(messages via the fast MCAP path, messages via rosbags, number of fast chunk reads)."""
    calls = []
    real = mcap.read_chunks

    def counting(*a):
        calls.append(a[1])
        return real(*a)
    with monkeypatch.context() as m:
        m.setattr(bagio, 'read_chunks', counting)      # as BagReader looks it up
        with BagReader(path) as r:
            fast = list(r.messages(*args))
    with monkeypatch.context() as m:
        m.setattr(bagio, '_mcap_sources', lambda *a: None)
        with BagReader(path) as r:
            slow = list(r.messages(*args))
    return fast, slow, len(calls)


def _write_ordered(path, n, compression=None, jitter=False):
    """IMU + GNSS with equal log times at every GNSS epoch (ties across topics, also at chunk
    boundaries); ``jitter``: within every 50 messages the log times are shuffled (chunks do not
    overlap but are not sorted inside)."""
    rng = np.random.default_rng(5)
    with BagWriter(path, compression=compression) as w:
        w.add_topic('/imu/reference', IMU)
        w.add_topic('/gnss/fix', NAVSATFIX)
        w.add_topic('/other', IMU)
        order = np.arange(n)
        if jitter:
            order = np.concatenate([rng.permutation(order[i:i + 50]) for i in range(0, n, 50)])
        for i in order:
            t = T0 + int(i) * 5_000_000
            w.write('/imu/reference', t, imu_dict(int(i), t))
            if i % 40 == 0:
                w.write('/gnss/fix', t, fix_dict(int(i), t))
                w.write('/other', t, imu_dict(-int(i), t))


@pytest.mark.parametrize('compression,jitter,n', [(None, False, 12000), ('zstd', False, 12000), (None, True, 2400)])
def test_fast_mcap_reading_equals_rosbags(tmp_path, monkeypatch, compression, jitter, n):
    """12000 samples: ~4 MB, several 1-MiB chunks; jitter: one chunk whose records are not in
    log-time order (a boundary inside a shuffled block would make chunks overlap: rosbags path)."""
    path = tmp_path / 'b'
    _write_ordered(path, n, compression, jitter)
    with BagReader(path) as r:
        t0 = r.start_ns
    dur = n * 5_000_000
    cases = [(), (['/imu/reference', '/gnss/fix'],), (['/gnss/fix'],),
             (None, t0 + dur // 10, t0 + dur * 7 // 10), (['/imu/reference'], t0 + dur // 2, None)]
    for args in cases:
        fast, slow, chunks = _both_paths(monkeypatch, path, *args)
        assert chunks >= 1, args            # the fast path was taken
        assert fast == slow and len(fast) > 0, args
    # a bare .mcap file goes the same way
    fast, slow, chunks = _both_paths(monkeypatch, path / 'b.mcap')
    assert chunks >= 1 and fast == slow


def test_overlapping_mcap_chunks_go_through_rosbags(tmp_path, monkeypatch):
    """Chunks overlapping in log time (written out of order): the exact rosbags merge is used."""
    path = tmp_path / 'o'
    rng = np.random.default_rng(9)
    with BagWriter(path) as w:
        w.add_topic('/imu/reference', IMU)
        for i in rng.permutation(9000):
            t = T0 + int(i) * 5_000_000
            w.write('/imu/reference', t, imu_dict(int(i), t))
    fast, slow, chunks = _both_paths(monkeypatch, path)
    assert chunks == 0 and fast == slow
    assert [t for _a, _b, t, _c in fast] == sorted(t for _a, _b, t, _c in fast)


def test_corrupt_mcap_chunk_is_one_line_naming_file_and_offset(tmp_path):
    path = tmp_path / 'c'
    _write_ordered(path, 6000)
    f = path / 'c.mcap'
    chunk = sorted(mcap.read_summary(f).chunks, key=lambda c: c.chunk_start_offset)[1]
    data = bytearray(f.read_bytes())
    first_record = chunk.chunk_start_offset + 9 + 40 + len(chunk.compression)
    assert data[first_record] == 0x05
    data[first_record + 1:first_record + 9] = struct.pack('<Q', 10 ** 9)   # record length past the chunk
    f.write_bytes(bytes(data))
    with BagReader(path) as r:
        with pytest.raises(BagError) as err:
            list(r.messages())
    msg = str(err.value)
    assert '\n' not in msg and str(path) in msg and f'chunk at byte {chunk.chunk_start_offset}' in msg


@pytest.mark.parametrize('chunk_size', [1024, 5000, 1 << 20])
def test_write_many_writes_the_bytes_of_write_one_by_one(tmp_path, chunk_size):
    """McapWriter.write_many (its numpy path for messages of one size, and the loop for mixed sizes
    and short batches) leaves exactly the file that write() message by message leaves: chunks closed
    after the same message, the same message indexes, sequences and times; the result is read back
    by the independent mcap package."""
    from mcap.reader import make_reader
    rng = np.random.default_rng(7)
    fixed = [rng.bytes(300) for _ in range(700)]
    mixed = [rng.bytes(int(k)) for k in rng.integers(20, 400, 90)]
    t_fixed = (1_700_000_000_000_000_000 + np.cumsum(rng.integers(1, 10_000_000, 700))).tolist()
    t_mixed = sorted(rng.integers(1_700_000_000_000_000_000, 1_700_000_010_000_000_000, 90).tolist())
    batches = [('/a', t_fixed[:5], fixed[:5]), ('/a', t_fixed[5:400], fixed[5:400]),
               ('/b', t_mixed, mixed), ('/a', t_fixed[400:], fixed[400:])]
    files = []
    for many in (False, True, 'rows'):
        path = tmp_path / f'{many}.mcap'
        w = mcap.McapWriter(path, compression='none', chunk_size=chunk_size)
        w.add_topic('/a', IMU, 'data')
        w.add_topic('/b', NAVSATFIX, 'data')
        for topic, ts, raws in batches:
            if many == 'rows' and len(set(map(len, raws))) == 1:     # (n, size) uint8 rows
                w.write_many(topic, np.array(ts), np.frombuffer(b''.join(raws), np.uint8).reshape(len(raws), -1))
            elif many:
                w.write_many(topic, ts, raws)
            else:
                for t, raw in zip(ts, raws):
                    w.write(topic, t, raw)
        w.close()
        files.append(path.read_bytes())
    assert files[0] == files[1] == files[2]
    with open(tmp_path / 'True.mcap', 'rb') as f:
        got = [(c.topic, m.log_time, m.sequence, m.data) for _s, c, m in make_reader(f).iter_messages(log_time_order=False)]
    want = [(topic, t, raw) for topic, ts, raws in batches for t, raw in zip(ts, raws)]
    assert sorted((g[0], g[1], g[3]) for g in got) == sorted(want)
    assert sorted(m[2] for m in got if m[0] == '/a') == list(range(700))
