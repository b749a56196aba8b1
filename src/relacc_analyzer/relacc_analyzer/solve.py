"""relacc-solve: a bag -> the navigation solution at every IMU sample on disk, without ROS.

    relacc-solve BAG [-o OUT] [--params-file ekf.yaml] [-p NAME:=VALUE ...] [--forward-only]
                 [--workers N] [-q]

What ``player_node`` -> ``ekf_node`` compute from the bag (the same ``EkfStream``, the same numbers
as batch mode's clean chain: tested bit for bit), as files instead of topics:

- ``OUT/forward.npy`` and ``OUT/smoothed.npy``: one record per processed IMU sample
  (:data:`SOLUTION_DTYPE`: ``stamp_ns``, ``lat_deg``, ``lon_deg``, ``h`` [m, ellipsoidal], ``v_ned``
  [m/s], ``q_nb`` [w, x, y, z] body FRD -> NED, ``std`` 1-sigma of the position [m, N E D],
  velocity [m/s] and attitude [rad] errors).  ``numpy.load(path, mmap_mode='r')`` reads them
  without loading them.
- ``OUT/sensors.npy``: the IMU error estimates at every covariance epoch (:data:`SENSORS_DTYPE`).
- ``OUT/solution.json``: the bag, the parameters, the counts (received = processed + rejected by
  reason), the lever arm and datum with their sources, timings, ``imu_held_max``: the most IMU
  samples waiting in memory at once for the next fix or the lever arm (a few blocks of IMU_BLOCK).

Parameters are ekf_node's (``--params-file`` a node parameter file, ``-p`` as ``--ros-args -p``)
plus the player's topic and window keys (imu_topic, gnss_topic, reference_topic, start, end).
Defaults for the project's bags: imu_rate the bag's IMU rate, init ``reference`` when the bag has
a reference (else ``parameters`` with init_position, else ``auto_level``), the lever arm from the
bag's /tf_static.

Memory does not grow with the bag's length but for the epoch estimates (under 40 MB per hour):
the bag is read chunk by chunk in a thread, the filter's per-sample rows and epoch records go to
spill files in OUT, the smoother reads them back piece by piece (``--workers`` threads).
Errors: one line on stderr, exit status 1 (2: bad command line).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np

NS = 1_000_000_000

SOLUTION_DTYPE = np.dtype([('stamp_ns', '<i8'), ('lat_deg', '<f8'), ('lon_deg', '<f8'), ('h', '<f8'),
                           ('v_ned', '<f8', (3,)), ('q_nb', '<f8', (4,)), ('std', '<f8', (9,))])
SENSORS_DTYPE = np.dtype([('stamp_ns', '<i8'), ('forward', '<f8', (12,)), ('forward_std', '<f8', (12,)),
                          ('smoothed', '<f8', (12,)), ('smoothed_std', '<f8', (12,))])
#: the player's keys a solve takes (topics and window)
PLAYER_KEYS = ('imu_topic', 'gnss_topic', 'reference_topic', 'start', 'end')
QUEUE_BLOCKS = 8                 # decoded bag blocks between the reader thread and the filter (bounded memory)
IMU_BLOCK = 8192                 # IMU samples per block given to the filter


class SolveError(Exception):
    """One line naming the bag / parameter / file."""


class _LateFix(Exception):
    """A fix came after IMU samples past its stamp had been processed: read the fixes first."""


def to_records(rows, base_ns):
    """Filter rows (t, lat, lon [rad], h, v_ned, q_nb, 9 sigmas, ...) -> SOLUTION_DTYPE records."""
    rec = np.empty(rows.shape[0], SOLUTION_DTYPE)
    rec['stamp_ns'] = base_ns + np.rint(rows[:, 0] * NS).astype(np.int64)
    rec['lat_deg'] = np.degrees(rows[:, 1])
    rec['lon_deg'] = np.degrees(rows[:, 2])
    rec['h'] = rows[:, 3]
    rec['v_ned'] = rows[:, 4:7]
    rec['q_nb'] = rows[:, 7:11]
    rec['std'] = rows[:, 11:20]
    return rec


class NpyWriter:
    """A ``.npy`` file of ``n`` records written piece by piece at any offset, from any thread
    (``os.pwrite``; nothing of it is mapped into memory)."""

    def __init__(self, path, dtype, n):
        from numpy.lib import format as npf
        self.path = Path(path)
        with open(self.path, 'wb') as f:
            npf.write_array_header_1_0(f, {'descr': npf.dtype_to_descr(dtype), 'fortran_order': False,
                                           'shape': (int(n),)})
            self.offset = f.tell()
        self.fd = os.open(self.path, os.O_WRONLY)
        self.itemsize = dtype.itemsize
        self.n = int(n)
        os.ftruncate(self.fd, self.offset + self.n * self.itemsize)

    def write(self, j0, rec):
        data = memoryview(np.ascontiguousarray(rec)).cast('B')
        at = self.offset + int(j0) * self.itemsize
        while data:
            k = os.pwrite(self.fd, data, at)
            data, at = data[k:], at + k

    def close(self):
        os.close(self.fd)


def _params_file(path):
    """The ``ros__parameters`` of a ROS 2 parameter file (the ``ekf_node`` or ``/**`` entry, else
    the first)."""
    import yaml
    try:
        with open(path, encoding='utf-8') as fh:
            doc = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError) as exc:
        raise SolveError(f'{path}: cannot read parameters: {" ".join(str(exc).split())}') from None
    nodes = {k: v['ros__parameters'] for k, v in (doc or {}).items()
             if isinstance(v, dict) and isinstance(v.get('ros__parameters'), dict)} if isinstance(doc, dict) else {}
    if not nodes:
        raise SolveError(f'{path}: no "<node>: ros__parameters:" mapping found')
    for key in ('ekf_node', '/ekf_node', '/**'):
        if key in nodes:
            return dict(nodes[key])
    return dict(next(iter(nodes.values())))


def _params(args):
    """(ekf parameters, player parameters) from --params-file and -p (values in YAML, as ROS reads them)."""
    import yaml
    from gnss_ins_ekf.ekf_params import PARAMS
    given = _params_file(args.params_file) if args.params_file else {}
    for item in args.param or ():
        name, sep, value = item.partition(':=')
        if not sep or not name:
            raise SolveError(f'-p {item}: expected NAME:=VALUE')
        try:
            given[name] = yaml.safe_load(value) if value.strip() else ''
        except yaml.YAMLError:
            given[name] = value
    ekf, player = {}, {}
    for name, v in given.items():
        if name in PLAYER_KEYS:
            player[name] = v
        elif name in PARAMS:
            ekf[name] = v
        else:
            raise SolveError(f'parameter {name!r}: unknown (ekf_node parameters and {", ".join(PLAYER_KEYS)})')
    return ekf, player


def _bag_rate(reader, topic):
    """IMU rate [Hz] from the stamps of the first chunk of the topic (snapped to an integer within 1e-3)."""
    from graft_imu.bagio import block_stamps
    for _t, msgtype, ts, raws in reader.message_blocks([topic]):
        st = reader.stamp_reader(msgtype)
        s = block_stamps(raws, st) if st is not None else ts
        if s.shape[0] < 2:
            continue
        d = np.diff(s)
        d = d[d > 0]
        if d.size:
            r = NS / float(np.median(d))
            return float(round(r)) if abs(r - round(r)) <= 1e-3 * r else r
    return None


def _reader_thread(reader, topics, plan, out_q, stop):
    """Read and decode the bag's IMU and GNSS messages in order; sends ``('block', fixes, IMU
    arrays..., frame_id)``: the fixes read so far and at least IMU_BLOCK IMU samples (few items:
    each hand-over between the threads can wait a GIL switch interval)."""
    from gnss_ins_ekf import wire
    from gnss_ins_ekf.contract import IMU
    imu_t = plan.roles['imu']
    fields = ('angular_velocity', 'linear_acceleration', 'orientation', 'orientation_covariance')
    pend, fixes = [], []

    def flush():
        if pend:
            cat = [np.concatenate([b[i] for b in pend]) if len(pend) > 1 else pend[0][i] for i in range(5)]
            out_q.put(('block', list(fixes), *cat, pend[0][5]))
        elif fixes:
            out_q.put(('block', list(fixes)))
        pend.clear()
        fixes.clear()
    try:
        n = 0
        for topic, msgtype, _ts, raws in reader.message_blocks(topics, plan.start_ns, plan.stop_ns):
            if stop.is_set():
                return
            if topic == imu_t:
                d = wire.decode_batch(raws, IMU, fields)
                pend.append((d['stamp_ns'], d['angular_velocity'], d['linear_acceleration'], d['orientation'],
                             d['orientation_covariance'][:, 0], d['frame_id'][0] if raws else ''))
                n += len(raws)
                if n >= IMU_BLOCK:
                    flush()
                    n = 0
            else:
                fixes.extend(_fix(reader, msgtype, raw) for raw in raws)
        flush()
        out_q.put(('end',))
    except BaseException as exc:  # noqa: BLE001  handed to the main thread
        out_q.put(('error', exc))


def _feed(st, held, bound):
    """Give the stream the held IMU samples with stamps < bound (None: all)."""
    while held:
        ns = held[0][0]
        k = ns.shape[0] if bound is None else int(np.searchsorted(ns, bound, side='left'))
        if k == 0:
            return
        part = tuple(a[:k] for a in held[0][:5])
        if k == ns.shape[0]:
            held.pop(0)
        else:
            held[0] = tuple(a[k:] for a in held[0][:5]) + held[0][5:]
        if st.add_imu_block(*part, rows=False) != k:     # queued (a sample the fast path refuses)
            st.process()
            st.take_rows()


def forward(reader, plan, o, init_mode, spill, prefetch_fixes=False, log=None):
    """Run the forward filter over the bag; returns the EkfStream after ``finish`` and the most IMU
    samples held at once (waiting for the lever arm or the next fix)."""
    from gnss_ins_ekf.ekf_params import make_initialiser
    from gnss_ins_ekf.stream import EkfStream
    from .batch import _odometry_values
    st = EkfStream(o['imu_model'], o['config'], make_initialiser(init_mode, o), live=False,
                   max_gnss_latency=o['max_gnss_latency'], datum_fallback=o['datum'], bad_input=o['bad_input'],
                   gnss_decisions=o['gnss_decisions'], lever_arm_source=o['lever_arm_source'], spill_dir=spill,
                   log=log)
    st.set_datum(*plan.datum, plan.datum_source)
    imu_t, gnss_t, ref_t = plan.roles['imu'], plan.roles['gnss'], plan.roles['reference']
    if init_mode == 'reference':
        if not ref_t:
            raise SolveError(f'{plan.bag}: init reference, but the bag has no reference topic')
        for _t, _m, _ts, raws in reader.message_blocks([ref_t], plan.start_ns, plan.stop_ns):
            ns, v = _odometry_values(raws[:1])
            st.add_reference(int(ns[0]), tuple(v[0, 0:3]), tuple(v[0, 3:7]), tuple(v[0, 7:10]))
            break
        st.reference_complete()
    state = {'imu_frame': None, 'gnss_frame': None, 'fixes': 0, 'held_max': 0}

    def lever(final=False):
        if st.lever_pending and state['imu_frame'] is not None and (state['gnss_frame'] is not None or final):
            st.decide_lever_arm(plan.tf_static, state['imu_frame'], state['gnss_frame'] or '', final=True,
                                why=' (the bag has none)' if state['fixes'] else ' (no GNSS fix)')

    def add_fixes(fixes):
        for f in fixes:
            if state['gnss_frame'] is None:
                state['gnss_frame'] = f[7]
                lever()
            if st.prev_ns is not None and f[0] <= st.prev_ns and not prefetch_fixes:
                raise _LateFix()
            st.add_gnss(*f[:7])
            state['fixes'] += 1

    if prefetch_fixes or not gnss_t:
        if gnss_t:
            for _t, msgtype, _ts, raws in reader.message_blocks([gnss_t], plan.start_ns, plan.stop_ns):
                add_fixes([_fix(reader, msgtype, r) for r in raws])
        st.gnss_complete()
        topics = [imu_t]
    else:
        topics = [imu_t, gnss_t]
    q, stop = queue.Queue(QUEUE_BLOCKS), threading.Event()
    th = threading.Thread(target=_reader_thread, args=(reader, topics, plan, q, stop), daemon=True,
                          name='relacc-solve-reader')
    th.start()
    held = []
    try:
        _run(st, q, held, state, add_fixes, lever)
    except BaseException:
        if st.filter is not None:
            st.filter.discard_spill()
        raise
    finally:
        stop.set()
        while th.is_alive():              # let the reader leave a full queue
            try:
                q.get(timeout=0.05)
            except queue.Empty:
                pass
        th.join()
    try:
        st.gnss_complete()
        if state['imu_frame'] is not None:
            lever(final=True)
        _feed(st, held, None)
        st.imu_complete()
        st.finish()
    except BaseException:
        if st.filter is not None:
            st.filter.discard_spill()
        raise
    return st, state['held_max']


def _run(st, q, held, state, add_fixes, lever):
    """The filter's side of the pass: blocks from the reader thread until its end."""
    while True:
        item = q.get()
        if item[0] == 'end':
            return
        if item[0] == 'error':
            raise item[1]
        add_fixes(item[1])
        if len(item) > 2:
            if state['imu_frame'] is None:
                state['imu_frame'] = item[7]
                lever(final=st.gnss_done)        # no more fixes can name the antenna's frame
            held.append(item[2:])
            state['held_max'] = max(state['held_max'], sum(h[0].shape[0] for h in held))
        if not st.lever_pending:
            _feed(st, held, None if st.gnss_done else st.gnss_wm)


def _fix(reader, msgtype, raw):
    m = reader.decode(msgtype, raw)
    return (int(m.header.stamp.sec) * NS + int(m.header.stamp.nanosec), float(m.latitude), float(m.longitude),
            float(m.altitude), tuple(float(x) for x in m.position_covariance), int(m.position_covariance_type),
            int(m.status.status), m.header.frame_id)


def solve(bag, out, ekf_params=None, player_params=None, smooth=True, workers=None, say=None):
    """Solve ``bag`` into the directory ``out`` (see the module text); returns the summary dict."""
    from gnss_ins_ekf.params import ConfigError
    from graft_imu.bagio import BagError, BagReader
    from graft_imu.playback import PlanError, plan_playback
    from gnss_ins_ekf.stream import StreamError
    from .batch import ekf_options
    say = say or (lambda msg: None)
    t0 = time.monotonic()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or min(2, os.cpu_count() or 1)
    try:
        reader = BagReader(bag)
    except BagError as exc:
        raise SolveError(str(exc)) from None
    with reader:
        try:
            plan = plan_playback(reader, {'bag': str(bag), **(player_params or {})}, scan=False)
        except (BagError, PlanError) as exc:
            raise SolveError(str(exc)) from None
        p = dict(ekf_params or {})
        p.setdefault('grade', 'navigation')
        if 'imu_rate' not in p:
            rate = _bag_rate(reader, plan.roles['imu'])
            if rate:
                p['imu_rate'] = rate
        init = p.get('init', 'auto')
        if init == 'auto':
            init = 'reference' if plan.roles['reference'] else 'parameters' if p.get('init_position') else 'auto_level'
        p['init'] = init
        p['smooth'] = bool(smooth)
        try:
            o = ekf_options(p)
        except ConfigError as exc:
            raise SolveError(f'parameters: {exc}') from None
        t_plan = time.monotonic()
        try:
            try:
                st, held_max = forward(reader, plan, o, init, out)
                how = 'one pass'
            except _LateFix:
                say('a GNSS fix came after IMU samples past its stamp: reading the fixes first (second pass)')
                st, held_max = forward(reader, plan, o, init, out, prefetch_fixes=True)
                how = 'fixes first'
        except BagError as exc:
            raise SolveError(str(exc)) from None
        except StreamError as exc:
            raise SolveError(f'{bag}: {exc}') from None
    t_fwd = time.monotonic()
    if st.filter is None or st.forward is None:
        raise SolveError(f'{bag}: no solution: {st.fatal}')
    f = st.filter
    n = len(st.forward)
    base = int(st.base_ns)
    fw = NpyWriter(out / 'forward.npy', SOLUTION_DTYPE, n)
    sw = NpyWriter(out / 'smoothed.npy', SOLUTION_DTYPE, n) if smooth else None
    try:
        if smooth:
            def sink(j0, rows, sm):
                fw.write(j0, to_records(rows, base))
                sw.write(j0, to_records(sm, base))
            est = f.smooth_to(sink, with_cov=True, workers=workers)
            sens = np.empty(est.t.shape[0], SENSORS_DTYPE)
            sens['stamp_ns'] = base + np.rint(est.t * NS).astype(np.int64)
            sens['forward'], sens['forward_std'] = est.sensors, est.sensors_std
            sens['smoothed'], sens['smoothed_std'] = est.smoothed, est.smoothed_std
            np.save(out / 'sensors.npy', sens)
        else:
            sf = st.forward
            for a in range(0, n, 16384):
                fw.write(a, to_records(sf.rows(a, min(a + 16384, n)), base))
            f.discard_spill()
    finally:
        fw.close()
        if sw is not None:
            sw.close()
    t_end = time.monotonic()
    counts = st.counts()
    doc = {'format': 'relacc-solution', 'version': 1, 'bag': str(Path(bag).resolve()),
           'topics': plan.roles, 'samples': n, 'files': {'forward': 'forward.npy', **(
               {'smoothed': 'smoothed.npy', 'sensors': 'sensors.npy'} if smooth else {})},
           'columns': {k: str(v[0]) for k, v in SOLUTION_DTYPE.fields.items()},
           'frames': 'lat/lon WGS-84 [deg], h ellipsoidal [m]; v_ned [m/s]; q_nb [w, x, y, z] body FRD -> '
                     'NED; std: position N E D [m], velocity N E D [m/s], attitude [rad]',
           'sensors': 'per covariance epoch: gyro bias [rad/s] (3), accel bias [m/s^2] (3), gyro scale '
                      'factor [-] (3), accel scale factor [-] (3)',
           'datum_deg': list(plan.datum), 'datum_source': plan.datum_source,
           'lever_arm_frd_m': [float(x) for x in st.config.lever_arm], 'lever_arm_source': st.lever_arm_source,
           'init': init, 'grade': o['imu_model'].name, 'imu_rate_hz': o['config'].imu_rate,
           'counts': counts, 'read': how, 'imu_held_max': held_max,
           'timing_s': {'plan': round(t_plan - t0, 3), 'forward': round(t_fwd - t_plan, 3),
                        'smooth_and_write': round(t_end - t_fwd, 3), 'total': round(t_end - t0, 3)},
           'parameters': {k: v for k, v in p.items()}}
    (out / 'solution.json').write_text(json.dumps(doc, indent=1, default=str) + '\n')
    return doc


def main(argv=None):
    from gnss_ins_ekf.stream import counts_line
    ap = argparse.ArgumentParser(prog='relacc-solve', description=__doc__.split('\n')[0],
                                 epilog='Outputs: forward.npy, smoothed.npy, sensors.npy, solution.json '
                                        '(see docs/solve.md).')
    ap.add_argument('bag', help='ROS 2 bag (directory or .mcap), ROS 1 .bag')
    ap.add_argument('-o', '--output', help='output directory (default: BAG-solution next to the bag)')
    ap.add_argument('--params-file', help='ekf_node parameter file (YAML, ekf_node: ros__parameters:)')
    ap.add_argument('-p', '--param', action='append', metavar='NAME:=VALUE',
                    help='an ekf_node parameter or imu_topic/gnss_topic/reference_topic/start/end (repeatable)')
    ap.add_argument('--forward-only', action='store_true', help='no smoother: forward.npy only')
    ap.add_argument('--workers', type=int, default=0, help='smoother threads (default: min(2, cores))')
    ap.add_argument('-q', '--quiet', action='store_true', help='no progress lines, only errors')
    a = ap.parse_args(argv)
    say = (lambda msg: None) if a.quiet else (lambda msg: print(f'[relacc-solve] {msg}', file=sys.stderr, flush=True))
    out = a.output or f'{str(a.bag).rstrip("/")}-solution'
    try:
        ekf, player = _params(a)
        doc = solve(a.bag, out, ekf, player, smooth=not a.forward_only, workers=a.workers or None, say=say)
    except SolveError as exc:
        print(f'relacc-solve: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('relacc-solve: interrupted', file=sys.stderr)
        return 130
    t = doc['timing_s']
    say(f'{doc["samples"]} samples -> {out}: {counts_line(doc["counts"])}')
    say(f'lever arm {doc["lever_arm_frd_m"]} m FRD from {doc["lever_arm_source"]}; datum from {doc["datum_source"]}')
    say(f'{t["total"]:.2f} s (plan {t["plan"]:.2f}, forward {t["forward"]:.2f}, smoother + files '
        f'{t["smooth_and_write"]:.2f})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
