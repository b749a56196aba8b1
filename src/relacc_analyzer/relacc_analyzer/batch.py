"""Batch mode of the experiment: the chains of :mod:`relacc_analyzer.experiment` in-process, no ROS.

    relacc-experiment BAG --batch [...]

For each chain the same cores, fed the same numbers in the same way as the nodes, so that the run
directories -- and hence every table of the report -- are identical to the ROS run's:

- **bag** (player_node): ``graft_imu.bagio`` reads the window that ``playback.plan_playback``
  plans (same topics, same window, same datum); messages are the raw CDR the player publishes.
- **graft** (graft_node): stamps and mean rates decoded from the CDR with ``gnss_ins_ekf.wire``,
  the codec ``GraftCore`` reads the same doubles with; time ``(stamp - first stamp) /
  1e9``; ``graft_imu.errors.Grafter.graft_arrays`` (bit-identical to the node's per-message
  ``Grafter.push``, per graft_imu.errors); the rejected samples (the first one with
  ``nominal_rate`` 0) dropped as the node drops them.
- **EKF** (ekf_node): the node's own parameter check (``gnss_ins_ekf.ekf_params.check_params``)
  and its ``gnss_ins_ekf.stream.EkfStream`` through the same public verbs (same decoded doubles:
  the node deserializes the NavSatFix and the reference Odometry, bagio/rosbags decode the same
  bytes); the IMU stream either sample by sample as the node (``exact_stream``) or, by default, as
  one ``add_imu_block`` (one kernel call when the filter accepts every sample, bit-identical to
  per-sample processing, per gnss_ins_ekf.ekf; else queued and processed sample by sample).
  Outputs through ``frames.solution_to_ros`` (the node's boundary conversion).
- **analyzer** (analyzer_node): run directories written with ``runs.write_run`` and the metadata
  the node writes; the rate from ``analysis.estimate_rate``; the bag reference decoded with
  ``gnss_ins_ekf.wire`` (the analyzer's decoder) when the analyzer records it.

Chains run on the engine of :mod:`relacc_analyzer.engine`: one job in this process, more in a
Dask LocalCluster of ``jobs`` worker processes, each decoding the bag once (:func:`cached_bag`).
"""
from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np
from gnss_ins_ekf import contract
from gnss_ins_ekf.params import ConfigError
from gnss_ins_ekf.stream import write_gnss_decisions

from .experiment.chains import analyzer_params, ekf_params, needs_clean_first, plan, use_bag_reference
from .experiment.console import say
from .experiment.errors import ChainFailure
from .experiment.records import chain_record, utc_now

NS = 1_000_000_000
RECORD_BATCH = 4096          # Odometry messages per analyzer batch (record_runs)


@dataclasses.dataclass
class BagData:
    """The window of the bag the player replays, decoded once."""
    bag: str
    imu_ns: np.ndarray          # (N,) int64 header stamps
    gyro: np.ndarray            # (N, 3) FLU mean rates as in the CDR
    acc: np.ndarray             # (N, 3)
    q_xyzw: np.ndarray          # (N, 4) orientation field
    q_cov0: np.ndarray          # (N,) orientation_covariance[0]
    frame_id: str
    fixes: list                 # (ns, lat_deg, lon_deg, alt, cov9 tuple, cov_type, status)
    ref_ns: np.ndarray | None
    ref_vals: np.ndarray | None  # (M, 10) position, orientation xyzw, twist linear (as the analyzer)
    datum_deg: tuple
    datum_source: str
    ref_raws: list | None = None  # the reference messages (``with_reference``: the clean chain records them)
    datum_raw: bytes | None = None  # the /datum message the player announces
    tf_static: list = dataclasses.field(default_factory=list)   # the player's /tf_static (plan)
    gnss_frame_id: str = ''


def _odometry_values(raws):
    """Stamps and the analyzer's values (position, orientation, twist.linear) of Odometry messages."""
    from gnss_ins_ekf import wire
    from gnss_ins_ekf.contract import ODOMETRY
    d = wire.decode_batch(raws, ODOMETRY, ('position', 'orientation', 'twist_linear'))
    return d['stamp_ns'], np.concatenate([d['position'], d['orientation'], d['twist_linear']], axis=1)


def read_bag(bag, player_cfg, playback=None, with_reference=False):
    """Decode what ``player_node`` replays of the bag: every IMU and GNSS message of the window and
    the reference topic's first message (the EKF's initial state) or, ``with_reference``, all of
    them (what the analyzer records).  ``playback``: a plan from
    :func:`relacc_analyzer.experiment.chains.plan` (else made here)."""
    from gnss_ins_ekf import wire
    from gnss_ins_ekf.contract import IMU
    from graft_imu.bagio import BagReader
    pl = playback or plan(bag, player_cfg)
    imu_t, gnss_t, ref_t = pl.roles['imu'], pl.roles['gnss'], pl.roles['reference']
    imus, fixes, refs = [], [], []       # imus: decoded blocks; refs: (stamps, values) per block of the reference
    ref_raws = [] if with_reference else None
    gnss_frame = ''
    imu_fields = ('angular_velocity', 'linear_acceleration', 'orientation', 'orientation_covariance')
    with BagReader(bag) as reader:
        for topic, msgtype, _t, raws in reader.message_blocks([t for t in (imu_t, gnss_t) if t], pl.start_ns,
                                                              pl.stop_ns):
            if topic == imu_t:
                imus.append(wire.decode_batch(raws, IMU, imu_fields))   # the doubles GraftCore reads
                continue
            for raw in raws:
                m = reader.decode(msgtype, raw)
                gnss_frame = gnss_frame if fixes else m.header.frame_id
                fixes.append((int(m.header.stamp.sec) * NS + int(m.header.stamp.nanosec),
                              float(m.latitude), float(m.longitude), float(m.altitude),
                              tuple(float(x) for x in m.position_covariance),
                              int(m.position_covariance_type), int(m.status.status)))
        if ref_t:
            for _topic, _mt, _t, raws in reader.message_blocks([ref_t], pl.start_ns, pl.stop_ns):
                if ref_raws is None:
                    refs.append(_odometry_values(raws[:1]))
                    break
                ref_raws.extend(bytes(r) for r in raws)
                refs.append(_odometry_values(raws))
    ref_ns, ref_vals = (np.concatenate([x[0] for x in refs]), np.concatenate([x[1] for x in refs])) \
        if refs else (None, None)
    imu = wire.stack(imus) or wire.decode_batch([], IMU, imu_fields)
    frame_id = imu['frame_id'][0] if imus else 'imu_link'
    block = (imu['stamp_ns'], imu['angular_velocity'], imu['linear_acceleration'], imu['orientation'],
             imu['orientation_covariance'][:, 0])
    return BagData(str(bag), *block, frame_id, fixes, ref_ns, ref_vals,
                   tuple(float(x) for x in pl.datum), pl.datum_source, ref_raws,
                   pl.datum_raw if pl.datum_raw is not None else datum_message(pl.datum, pl.first_ns or 0),
                   pl.tf_static, gnss_frame)


def datum_message(datum_deg, stamp_ns):
    """The /datum NavSatFix the player announces when the bag has none (``rosio.make_datum_msg``:
    frame map, status FIX, service GPS, covariance unknown)."""
    from gnss_ins_ekf import wire
    from gnss_ins_ekf.contract import NAVSATFIX
    lat, lon, h = (float(x) for x in datum_deg)
    return wire.encode(NAVSATFIX, stamp_ns, 'map', status=0, service=1, latitude=lat, longitude=lon,
                       altitude=h, position_covariance_type=0)


# --- graft -----------------------------------------------------------------------------------------
def graft(data, error_class, grade_spec, seed, correlation_time=0.0, nominal_rate=0.0):
    """What graft_node publishes: ``(keep (N,) bool, gyro (M, 3), acc (M, 3), counts)``."""
    from graft_imu.errors import Grafter
    from graft_imu.graft import check_params
    p = check_params({'error_class': error_class, 'grade': '' if error_class == 'none' else grade_spec,
                      'seed': int(seed), 'correlation_time': float(correlation_time),
                      'nominal_rate': float(nominal_rate)})
    g = Grafter(p['grade_obj'], p['error_class'], p['seed'], nominal_rate_hz=p['nominal_rate'] or None)
    t = (data.imu_ns - data.imu_ns[0]) / 1e9
    r = g.graft_arrays(t, data.gyro, data.acc)
    c = dict(g.counts)
    counts = {'received': c['received'], 'processed': c['processed'], 'rejected': c['rejected'],
              'published': int(r.keep.sum()), 'announced': int(data.imu_ns.size)}
    return r.keep, r.omega, r.f, counts


# --- EKF -------------------------------------------------------------------------------------------
def ekf_options(params):
    """The ekf_node's own validation of its parameters (ROS-only keys dropped)."""
    from gnss_ins_ekf.ekf_params import PARAMS, check_params
    p = {k: v for k, v in params.items() if k in PARAMS}
    p['summary_file'] = ''              # the node's file; batch records the counts in run.json
    return check_params(p)


def _stream(o, data, init_mode):
    from gnss_ins_ekf.ekf_params import make_initialiser
    from gnss_ins_ekf.stream import EkfStream
    st = EkfStream(o['imu_model'], o['config'], make_initialiser(init_mode, o), live=False,
                   max_gnss_latency=o['max_gnss_latency'], datum_fallback=o['datum'], bad_input=o['bad_input'],
                   gnss_decisions=o['gnss_decisions'], lever_arm_source=o['lever_arm_source'])
    st.set_datum(*data.datum_deg, 'topic /datum')
    # no lever_arm parameter: the bag's /tf_static as ekf_node takes it from the player, else zero
    st.decide_lever_arm(data.tf_static, data.frame_id, data.gnss_frame_id, final=True,
                        why=' (the bag has none)' if data.fixes else ' (no GNSS fix)')
    if init_mode == 'reference':
        if data.ref_ns is None:
            raise ValueError(f'{data.bag}: EKF init reference, but the bag has no reference topic')
        v = data.ref_vals[0]
        st.add_reference(int(data.ref_ns[0]), tuple(v[0:3]), tuple(v[3:7]), tuple(v[7:10]))
        st.reference_complete()
    for f in data.fixes:
        st.add_gnss(*f)
    st.gnss_complete()
    return st


def run_ekf(o, data, init_mode, ns, gyro, acc, q, qc0, exact_stream=False):
    """The EKF node's processing of the grafted stream, through the node's ``EkfStream``.  Returns
    ``(stamps (K,), forward Solution, smoothed Solution or None, gyro of the processed samples (K, 3),
    stream, path)``; path ``arrays``: the whole IMU stream went to the filter in one call
    (``add_imu_block``), ``stream``: sample by sample (``exact_stream``: ``add_imu`` + ``process``
    per sample, as the node)."""
    from gnss_ins_ekf.stream import R_GYRO, ImuSample
    st = _stream(o, data, init_mode)
    n = ns.shape[0]
    if exact_stream:
        for i in range(n):
            st.add_imu(ImuSample(int(ns[i]), tuple(gyro[i].tolist()), tuple(acc[i].tolist()), tuple(q[i].tolist()),
                                 float(qc0[i])))
            st.process()
        path = 'stream'
    elif n and st.add_imu_block(ns, gyro, acc, q, qc0, rows=False) == n:
        st.imu_complete()                # every sample processed in one call: stamps and gyro are the input's
        fwd = st.finish()
        return ns, fwd, st.smoothed_solution() if (o['smooth'] and fwd is not None) else None, gyro, st, 'arrays'
    else:
        path = 'stream'
    st.imu_complete()
    fwd = st.finish()
    k_ns, rows = st.take_rows()
    sm = st.smoothed_solution() if (o['smooth'] and fwd is not None) else None
    return k_ns, fwd, sm, rows[:, R_GYRO:R_GYRO + 3] if rows.size else np.zeros((0, 3)), st, path


def _pose_twist(lat, lon, h, v_ned, q_nb, datum):
    """The recorded fields of ``frames.solution_to_ros`` (position, orientation, twist linear) by
    the same ``frames.odometry_pose_twist`` call, without the covariances the analyzer does not
    store."""
    from gnss_ins_ekf import frames
    return frames.odometry_pose_twist(lat, lon, h, v_ned, q_nb, datum)


def to_trajectory(stamps, sol, gyro, st, name, probe=256):
    """The Odometry content the EKF node publishes (and the analyzer stores) for a Solution.

    ``frames.solution_to_ros`` (the node's boundary conversion) is the reference: on the first
    ``probe`` samples its output is compared with :func:`_pose_twist`; when they are bit-identical
    the fast fields are used for the whole solution, else (the conversion changed)
    ``solution_to_ros`` itself."""
    from gnss_ins_ekf.frames import solution_to_ros
    from .nav_errors import Trajectory
    args = (sol.lat, sol.lon, sol.h, sol.v_ned, sol.q_nb)
    k = slice(0, min(probe, len(sol)))
    ros = solution_to_ros(*(a[k] for a in args), sol.std[k], gyro[k], st.datum, st.rate_var)
    fast = _pose_twist(*(a[k] for a in args), st.datum)
    if all(np.array_equal(x, ros[f]) for x, f in zip(fast, ('position', 'orientation', 'twist_linear'))):
        pos, q, v = _pose_twist(*args, st.datum)
    else:
        ros = solution_to_ros(*args, sol.std, gyro, st.datum, st.rate_var)
        pos, q, v = ros['position'], ros['orientation'], ros['twist_linear']
    return Trajectory(np.asarray(stamps, np.int64), pos, q, v, name=name)


# --- one chain -------------------------------------------------------------------------------------
def run_chain(data, chain, cfg, facts, out, exact_stream=False):
    """One chain in-process: the run directories and a record like the ROS path's."""
    t0 = time.monotonic()
    started = utc_now()
    keep, gyro, acc, gcounts = graft(data, chain.graft_class, chain.grade_spec, chain.graft_seed,
                                     cfg['correlation_time'], cfg['graft'].get('nominal_rate', 0.0))
    params, _remaps = ekf_params(chain, cfg, facts, Path(out) / 'logs' / chain.name)
    if params.get('gnss_decisions_out'):
        Path(params['gnss_decisions_out']).parent.mkdir(parents=True, exist_ok=True)
    try:
        o = ekf_options(params)
    except ConfigError as exc:
        raise ChainFailure(chain, 'ekf', f'chain {chain.name}: ekf (batch): {exc}') from None
    ns = data.imu_ns[keep]
    k_ns, fwd, sm, k_gyro, st, path = run_ekf(o, data, params['init'], ns, gyro, acc,
                                              data.q_xyzw[keep], data.q_cov0[keep], exact_stream)
    if fwd is None:
        raise ChainFailure(chain, 'ekf', f'chain {chain.name}: ekf (batch): {st.fatal}')
    if params.get('gnss_decisions_out'):        # as ekf_node at its end
        write_gnss_decisions(params['gnss_decisions_out'], st.gnss_decisions(), f'ekf_node grade {o["imu_model"].name}')
    ekf_counts = st.counts()
    runs_dir = Path(out) / 'runs'
    ap = analyzer_params(chain, cfg, facts, runs_dir)
    if ap['record']:
        an, published = record_runs(data, chain, ap, o, st, k_ns, k_gyro, {'forward': fwd, 'smoothed': sm})
    else:
        an, published = write_runs(data, chain, ap, st, k_ns, k_gyro, fwd, sm, path)
    counts = {'player': {'read': int(data.imu_ns.size + len(data.fixes)),
                         contract.IMU_REFERENCE: int(data.imu_ns.size), contract.GNSS_FIX: len(data.fixes)},
              'graft': gcounts, 'ekf': {'counts': ekf_counts, 'published': published, 'path': path},
              'analyzer': an}
    dur = time.monotonic() - t0
    return chain_record(chain, None, started, dur, counts, 'ok', {'ekf_path': path})


def record_runs(data, chain, ap, o, st, k_ns, gyro, sols):
    """The analyzer node's core fed with what the EKF node publishes: the /datum message, the bag
    reference messages (``reference:=bag``), the Odometry messages of both solutions
    (``frames.solution_to_ros`` + the node's encoding), in batches as the node takes them; so the run
    directories and MCAP files are the node's (errors against the clean smoothed run with
    ``reference:=run``).  Returns the analyzer counts and the published counts."""
    from gnss_ins_ekf import wire
    from .analysis import ODOMETRY_VALUES, AnalyzerCore, AnalyzerError, check_params
    from .nav_errors import NavErrorsError
    logs = []
    core = AnalyzerCore(check_params(ap), log=lambda level, msg: logs.append((level, msg)))
    try:
        core.open()
        core.on_datum(data.datum_raw)
        if ap['reference'] == 'bag':
            refs = data.ref_raws or []
            for i in range(0, len(refs), RECORD_BATCH):
                core.on_references(refs[i:i + RECORD_BATCH])
        enc = wire.Encoder(contract.ODOMETRY, o['map_frame'], o['child_frame_id'] or data.frame_id or 'base_link')
        fields = wire.FIELDS[contract.ODOMETRY]
        published = {}
        for k, (mode, topic) in enumerate(zip(ap['solution_modes'], ap['solution_topics'])):
            sol = sols[mode]
            for i in range(0, len(k_ns), RECORD_BATCH):
                sl = slice(i, i + RECORD_BATCH)
                ros = st.solution_to_ros(sol, gyro, sl)
                b = enc.encode(k_ns[sl], **{f: ros[f] for f in fields})
                # the messages' rows with the values the core would decode from them
                core.on_solutions(k, b.rows, (b.stamp_ns, b.frame_id, b.get(*ODOMETRY_VALUES)))
                core.compute_pending()
            published[topic] = len(k_ns)
    except (AnalyzerError, NavErrorsError) as exc:
        core.finish(False)
        raise ChainFailure(chain, 'analyzer', f'chain {chain.name}: analyzer (batch): {exc}') from None
    summaries = core.finish(True)
    bad = [m for lvl, m in logs if lvl == 'error'] + [s.get('error', '') for s in summaries if not s['written']]
    if bad:
        raise ChainFailure(chain, 'analyzer', f'chain {chain.name}: analyzer (batch): {bad[0]}')
    an = {r.mode: dict(r.t.counts(), complete=True) for r in core.runs}
    return an, published


def write_runs(data, chain, ap, st, k_ns, k_gyro, fwd, sm, path):
    """The run directories without a recording (``analyzer.record`` first_seed: Monte Carlo
    replicates k > 0): the solution arrays the analyzer would store (``to_trajectory``), the bag
    reference with ``reference:=bag``; no MCAP file and no adev.json (the report computes the errors)."""
    from . import runs
    from .analysis import estimate_rate
    from .nav_errors import Trajectory
    ref = None
    if ap['reference'] == 'bag' and data.ref_ns is not None:
        order = np.argsort(data.ref_ns, kind='stable')
        v = data.ref_vals[order]
        ref = Trajectory(data.ref_ns[order], v[:, 0:3], v[:, 3:7], v[:, 7:10], name='reference')
    sols = {'forward': to_trajectory(k_ns, fwd, k_gyro, st, 'solution')}
    if sm is not None:
        sols['smoothed'] = to_trajectory(k_ns, sm, k_gyro, st, 'solution')
    an = {}
    runs_dir = Path(ap['output_dir'])
    for mode, tr in sols.items():
        n = len(tr)
        c = {'solution': {'topic': contract.EKF_ODOMETRY if mode == 'forward' else contract.EKF_SMOOTHED,
                          'received': n, 'processed': n, 'rejected': 0, 'rejected_by_reason': {}}}
        if ref is not None:
            c['reference'] = {'topic': contract.REFERENCE_ODOMETRY, 'received': len(ref),
                              'processed': len(ref), 'rejected': 0, 'rejected_by_reason': {}}
        runs.write_run(runs_dir / runs.run_name(chain.grade, chain.error_class, mode, chain.run_suffix), tr, ref, c,
                       error_class=chain.error_class, grade=chain.grade, mode=mode,
                       rate_hz=estimate_rate(tr.stamp_ns), datum_deg=data.datum_deg, seed=chain.seed,
                       filter_grade=chain.filter_grade, source_bag=str(Path(data.bag).resolve()),
                       extra={'complete': True, 'node': 'relacc_analyzer/batch', 'ekf_path': path,
                              'recording': None})
        an[mode] = dict(c['solution'], complete=True)
    published = {contract.EKF_ODOMETRY: len(sols['forward'])}
    if 'smoothed' in sols:
        published[contract.EKF_SMOOTHED] = len(sols['smoothed'])
    return an, published


#: the bags this process has decoded (a Dask worker keeps them for its next chains): at most
#: BAG_CACHE of them, the least recently used dropped first
_BAGS = {}
BAG_CACHE = 2


def cached_bag(bag, player_cfg, with_reference, playback=None):
    """:func:`read_bag` once per process and (bag, player settings, reference): the chains a
    worker runs on the same bag share one decoded copy."""
    import json
    key = (str(Path(bag).resolve()), json.dumps(player_cfg, sort_keys=True, default=str), bool(with_reference))
    data = _BAGS.pop(key, None)
    if data is None:
        data = read_bag(bag, player_cfg, playback, with_reference=with_reference)
        while len(_BAGS) >= BAG_CACHE:
            _BAGS.pop(next(iter(_BAGS)))
    _BAGS[key] = data
    return data


def decoded_bag(bag, player_cfg, playback=None):
    """The IMU and GNSS data of the bag: a copy this process decoded already (either reference
    setting), else :func:`read_bag` (without the reference, not cached)."""
    import json
    pre = (str(Path(bag).resolve()), json.dumps(player_cfg, sort_keys=True, default=str))
    for key, data in _BAGS.items():
        if key[:2] == pre:
            return data
    return read_bag(bag, player_cfg, playback)


def public_facts(facts):
    """The facts a chain needs (what is sent to a worker): the player's plan of the bag (under 1 kB:
    a worker does not scan the bag again, 3 s for 60 min) but no stamp arrays."""
    return {k: v for k, v in facts.items() if not k.startswith('_') or k == '_plan'}


def chain_bag(facts, cfg):
    """The decoded bag the chains of an experiment read: this process's copy (:func:`cached_bag`,
    with the reference when the chains record it), decoded at the first call."""
    return cached_bag(facts['bag'], cfg['player'], use_bag_reference(cfg, facts), facts.get('_plan'))


def experiment_chain(chain, cfg, facts, out, exact_stream, *_deps):
    """One chain of an experiment as an engine task (the bag decoded once per worker).  What an
    attempt of this chain killed on another worker left (its run directories) is removed first:
    nothing else writes them."""
    import shutil
    from .runs import run_name
    for mode in ('forward', 'smoothed'):
        d = Path(out) / 'runs' / run_name(chain.grade, chain.error_class, mode, chain.run_suffix)
        if d.exists():
            shutil.rmtree(d)
    data = chain_bag(facts, cfg)
    return run_chain(data, chain, cfg, facts, out, exact_stream)


def run_chains(chains, cfg, facts, out, progress=True, jobs=None, exact_stream=False):
    """Every chain on the engine (:mod:`relacc_analyzer.engine`): one job = in this process,
    in order; more = a Dask LocalCluster of ``jobs`` worker processes, the clean chain before the
    chains that read its runs.  Returns the records (chain order); the first failure raises
    ChainFailure (with the records of the chains that completed)."""
    from .engine import DependencyFailed, Engine, Progress, Task, killed_worker
    t0 = time.monotonic()
    jobs = jobs or cfg['jobs'] or os.cpu_count() or 1
    total = len(chains)
    serial = jobs <= 1 or total <= 1
    if serial:      # the bag decoded here, once, for every chain
        chain_bag(facts, cfg)
        if progress:
            say(f'batch: bag read in {time.monotonic() - t0:.1f} s')
    sent = facts if serial else public_facts(facts)
    clean = [c.name for c in chains if c.error_class == 'none'] if needs_clean_first(cfg) else []
    tasks = [Task(c.name, experiment_chain, (c, cfg, sent, str(out), exact_stream),
                  tuple(n for n in clean if n != c.name), c.name) for c in chains]
    bar = Progress(total, 'chain', say=lambda m: say(f'batch run {m}'), enabled=progress)
    durations = {}

    def done(task, status, value):
        if status == 'ok':
            durations[task.key] = value['duration_s']
    try:
        with Engine(workers=min(jobs, total), serial=serial, say=say if progress else (lambda m: None)) as eng:
            # every worker decodes the bag at the start (the chains that need the clean one wait)
            res = eng.run(tasks, done, bar, warm=(chain_bag, (sent, cfg)))
    finally:
        bar.close()
    records = [res[c.name][1] if res[c.name][0] == 'ok' else None for c in chains]
    for c in chains:
        status, value = res[c.name]
        if status == 'ok':
            continue
        if isinstance(value, ChainFailure):
            exc = value
        elif killed_worker(value):
            exc = ChainFailure(c, 'batch worker', f'batch: the worker processes running {c.name} kept dying '
                               f'(killed or out of memory): {value}')
        else:
            exc = ChainFailure(c, 'batch', f'chain {c.name}: batch: {type(value).__name__}: '
                               f'{" ".join(str(value).split())}')
        if isinstance(value, DependencyFailed):
            continue                 # the failure of the chain it needs is the one to report
        exc.records = [r for r in records if r is not None]
        raise exc
    return records
