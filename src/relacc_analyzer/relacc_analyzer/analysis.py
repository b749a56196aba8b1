"""The analyzer's core (no rclpy): navigation solutions and the reference in, run directories,
MCAP recordings, errors and Allan deviations out (issue 6, item 2).

Output per solution topic: a run directory ``output_dir/<grade>-<error_class>-<mode>``
(``relacc_analyzer.runs`` format: ``run.json``, ``solution.npz``, ``reference.npz``) plus

- ``<run name>.mcap``: ROS 2 MCAP (written by ``graft_imu.mcap.McapWriter``; a process killed
  without closing it leaves every message up to the last flush readable) holding the solution and
  the reference Odometry messages byte for byte as received (log time = header stamp), the
  ``/datum`` message, and the errors as ``geometry_msgs/msg/Vector3Stamped`` on ``/errors/position`` (north, east,
  down [m]), ``/errors/velocity`` (north, east, down [m/s]) and ``/errors/attitude`` (roll,
  pitch, yaw Euler-angle differences [deg], yaw wrapped to [-180, 180)); error messages carry
  the solution stamp and ``frame_id`` ``ref_ned`` (the local NED frame of the reference point,
  see ``nav_errors``).  An error is written as soon as it is computable (solution sample and
  reference sample of the same stamp both received, datum known), in batches every
  ``compute_period`` s; the file is flushed every ``flush_period`` s;
- ``adev.json``: overlapping ADEV of the nine error channels (``nav_errors.CHANNELS``) -- exactly
  ``compute_errors`` + ``ErrorSeries.on_grid`` + ``adev.oadev`` on the run's arrays, as
  ``relacc-report`` computes it (function :func:`analyze`).

Matching is by identical stamp (integer ns), as ``nav_errors.compute_errors`` with tolerance 0.
Rejections (counted by reason per topic, first ``LOG_REJECTIONS`` logged with the stamp; the
sample is recorded in the MCAP when it could be parsed, but excluded from the arrays and the
errors): ``malformed_message`` (not a CDR nav_msgs/Odometry), ``wrong_frame_id`` (header.frame_id
is not ``frame_id``), ``nonfinite_value`` (NaN/Inf in position, orientation or velocity),
``invalid_quaternion`` (norm < 1e-6), ``duplicate_stamp`` (a stamp already received on that topic:
the first sample is kept).  received = processed + rejected.

``AnalyzerCore`` is fed raw CDR messages (``on_solutions``, ``on_reference``, ``on_datum``), computes
errors (``compute_pending``), flushes and finishes the runs; ``check_params`` validates the node
parameters (``PARAMS``).  The ROS wrapper is ``relacc_analyzer.analyzer_node``.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import threading
from pathlib import Path
from typing import Any

import numpy as np

from gnss_ins_ekf import wire
from gnss_ins_ekf.contract import ERROR_TOPICS, NAVSATFIX, ODOMETRY, VECTOR3_STAMPED
from gnss_ins_ekf.params import ConfigError
from graft_imu.mcap import MCAP_COMPRESSIONS, BagError, McapWriter
from . import adev as A
from . import nav_errors as ne
from . import runs

__all__ = ['PARAMS', 'ConfigError', 'AnalyzerError', 'AnalyzerCore', 'check_params', 'analyze',
           'estimate_rate', 'adev_document', 'load_adev']

ERROR_FRAME = 'ref_ned'
ADEV_FILE = 'adev.json'
ADEV_FORMAT = 'relacc-adev'
LOG_REJECTIONS = 10
# the MCAP header's library field of the recordings (unchanged since the recorder had its own module)
MCAP_LIBRARY = 'relacc_analyzer.mcap_recorder'
REASONS = ('malformed_message', 'wrong_frame_id', 'nonfinite_value', 'invalid_quaternion',
           'duplicate_stamp')

#: the analyzer node's parameters: name -> (default, description)
PARAMS: dict[str, tuple[Any, str]] = {
    'error_class': ('', "error class injected into the input (floor: none injected, the grade's filter)"),
    'grade': ('', 'grade of the injected errors'),
    'filter_grade': ('', "grade whose model tuned the EKF ('' = grade)"),
    'seed': (-1, 'seed of the grafted errors (-1 = none)'),
    'source_bag': ('', 'bag the run was made from'),
    'run_suffix': ('', "appended to the run directories' names (e.g. -s3: Monte Carlo seed 3)"),
    'output_dir': ('runs', 'directory receiving the run directories'),
    'overwrite': (False, 'replace existing run directories'),
    'solution_topics': (['/ekf/odometry', '/ekf/smoothed'], 'nav_msgs/Odometry solution topics'),
    'solution_modes': (['forward', 'smoothed'], 'mode of each solution topic'),
    'reference': ('bag', 'bag (the reference_topic) | run (the solution of reference_run) | none'),
    'reference_topic': ('/reference/odometry', 'reference nav_msgs/Odometry topic (reference:=bag)'),
    'reference_run': ('', 'run directory whose solution is the reference (reference:=run), e.g. the '
                          "experiment's runs/navigation-none-smoothed"),
    'record': (True, 'write the MCAP recording (false: the run directory only)'),
    'datum': (None, '[lat_deg, lon_deg, h_m] (default: the latched /datum topic)'),
    'frame_id': ('map', "required header.frame_id ('' = any)"),
    'orientation_frame': ('map', 'map | local'),
    'rate_hz': (0.0, 'solution sample rate [Hz] (0 = from the stamps)'),
    'adev_grid': ('octave', 'octave | decade'),
    'per_decade': (10, 'tau grid points per decade (decade grid)'),
    'min_clusters': (A.DEFAULT_MIN_CLUSTERS, 'longest tau keeps this many clusters'),
    'adev_engine': ('allantools', 'allantools | numba'),
    'compression': ('zstd', 'MCAP chunk compression zstd | lz4 | none'),
    'chunk_size': (1 << 20, 'MCAP chunk size [bytes]'),
    'flush_period': (1.0, 'seconds between MCAP flushes'),
    'compute_period': (0.1, 'seconds between error batches'),
    'progress_period': (5.0, 'seconds between progress log lines (0 = off)'),
}


class AnalyzerError(RuntimeError):
    """A run that cannot be written (one-line message naming the file)."""


# ---------------------------------------------------------------------------------------------
# CDR (gnss_ins_ekf.wire): nav_msgs/Odometry in, geometry_msgs/Vector3Stamped out

#: the values of an Odometry the analyzer uses: position (3), orientation x, y, z, w (4), twist.linear (3)
ODOMETRY_VALUES = ('position', 'orientation', 'twist_linear')
_read_odometry = wire.Reader(ODOMETRY, *ODOMETRY_VALUES)
_error_encoder = wire.Encoder(VECTOR3_STAMPED, ERROR_FRAME)


# ---------------------------------------------------------------------------------------------
# batch analysis (the node's adev.json and relacc-report's analyze_run)


def analyze(solution: ne.Trajectory, reference, datum_rad, rate_hz: float, orientation_frame='map',
            grid='octave', per_decade=10, min_clusters=A.DEFAULT_MIN_CLUSTERS, engine='allantools',
            tolerance_ns=0, workers=None, known=None):
    """Errors and ADEV of one solution: ``compute_errors`` -> ``on_grid(rate_hz)`` -> ``oadev`` on
    ``averaging_factors`` of the grid length (``reference``: a Trajectory or a
    ``nav_errors.Reference``; ``known``: errors computed before, see ``compute_errors``).  Returns
    ``(ErrorSeries, grid values (K, 9), n_gap_rows, AdevResult)``; raises
    ``nav_errors.NavErrorsError`` / ``adev.AdevError``."""
    err = ne.compute_errors(solution, reference, datum_rad, tolerance_ns, orientation_frame, known=known)
    values, n_gap = err.on_grid(rate_hz)
    m = A.averaging_factors(values.shape[0], grid, per_decade, min_clusters)
    return err, values, n_gap, A.oadev(values, rate_hz, m / rate_hz, engine=engine, workers=workers)


def estimate_rate(stamp_ns) -> float | None:
    """Sample rate [Hz] = 1e9 / median interval of the sorted unique stamps, snapped to the nearest
    integer Hz when within 1e-4 relative (None for fewer than two stamps)."""
    s = np.asarray(stamp_ns, dtype=np.int64)
    if s.size > 1 and not np.all(s[1:] > s[:-1]):    # already sorted and unique: the usual case
        s = np.unique(s)
    if s.size < 2:
        return None
    rate = 1e9 / float(np.median(np.diff(s)))
    r = round(rate)
    return float(r) if r > 0 and abs(rate - r) <= 1e-4 * rate else rate


def _nan_to_none(a):
    return [None if not math.isfinite(x) else float(x) for x in np.asarray(a, dtype=np.float64).ravel()]


def adev_document(res: A.AdevResult, n_gap_rows: int, settings: dict) -> dict:
    """The content of ``adev.json`` (NaN as null)."""
    return {
        'format': ADEV_FORMAT, 'version': 1, 'rate_hz': res.rate, 'n_samples': res.n_samples,
        'n_gap_rows': int(n_gap_rows), 'channels': list(ne.CHANNELS), 'units': list(ne.UNITS),
        'taus_s': _nan_to_none(res.taus),
        'adev': {c: _nan_to_none(res.adev[:, k]) for k, c in enumerate(ne.CHANNELS)},
        'n_terms': {c: [int(x) for x in res.n_terms[:, k]] for k, c in enumerate(ne.CHANNELS)},
        'n_nan': {c: int(res.n_nan[k]) for k, c in enumerate(ne.CHANNELS)},
        'estimator': 'overlapping ADEV (allantools oadev convention), NaN samples and unmatched '
                     'stamps excluded', **settings,
    }


def load_adev(path) -> dict:
    """Read an ``adev.json``; returns it with ``taus_s`` (T,) and ``adev`` (T, 9) as arrays (NaN
    for null)."""
    d = json.loads(Path(path).read_text())
    if d.get('format') != ADEV_FORMAT:
        raise AnalyzerError(f'{path}: not a {ADEV_FORMAT} file')
    d['taus_s'] = np.asarray(d['taus_s'], dtype=np.float64)
    d['adev'] = np.array([[np.nan if x is None else x for x in d['adev'][c]] for c in d['channels']],
                         dtype=np.float64).T.reshape(d['taus_s'].size, len(d['channels']))
    return d


# ---------------------------------------------------------------------------------------------
# parameters


def check_params(p: dict) -> dict:
    """Validate the node parameters (a dict as declared in :data:`PARAMS`); returns a config dict.
    Raises :class:`ConfigError` (one line)."""
    from graft_imu.playback import PlanError, parse_datum
    full = {k: v[0] for k, v in PARAMS.items()}
    full.update({k: v for k, v in p.items() if v is not None or k == 'datum'})
    p = full
    c: dict[str, Any] = {}
    RUN_CLASSES = runs.RUN_CLASSES
    if p['error_class'] not in RUN_CLASSES:
        raise ConfigError(f'parameter error_class: {p["error_class"]!r} is not one of '
                          f'{", ".join(RUN_CLASSES)}' if p['error_class'] else
                          f'parameter error_class is required ({" | ".join(RUN_CLASSES)})')
    if not isinstance(p['grade'], str) or not p['grade'].strip():
        raise ConfigError('parameter grade is required (grade of the injected errors, e.g. mems)')
    c['error_class'], c['grade'] = p['error_class'], p['grade'].strip()
    c['filter_grade'] = (p['filter_grade'] or '').strip() or c['grade']
    seed = p['seed']
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < -1:
        raise ConfigError(f'parameter seed: expected an integer >= 0 (or -1 = none), got {seed!r}')
    c['seed'] = None if seed == -1 else seed
    c['source_bag'] = p['source_bag'] or None
    suf = p['run_suffix'] or ''
    if not isinstance(suf, str) or any(ch in suf for ch in '/\\') or suf.strip() != suf:
        raise ConfigError(f'parameter run_suffix: expected a name suffix without / or spaces, got {suf!r}')
    c['run_suffix'] = suf
    c['output_dir'] = Path(p['output_dir'] or '.')
    c['overwrite'] = bool(p['overwrite'])
    topics, modes = list(p['solution_topics'] or []), list(p['solution_modes'] or [])
    if not topics:
        raise ConfigError('parameter solution_topics: at least one topic is needed')
    if len(modes) != len(topics):
        raise ConfigError(f'parameters solution_topics / solution_modes: {len(topics)} topic(s) but '
                          f'{len(modes)} mode(s); give one mode per topic')
    for m in modes:
        if m not in runs.MODES:
            raise ConfigError(f'parameter solution_modes: {m!r} is not one of {", ".join(runs.MODES)}')
    if len(set(topics)) != len(topics):
        raise ConfigError(f'parameter solution_topics: a topic is listed twice ({topics})')
    if len(set(modes)) != len(modes):
        raise ConfigError(f'parameter solution_modes: two topics with the same mode ({modes}) would '
                          'write the same run directory')
    c['solutions'] = list(zip(topics, modes))
    if p['reference'] not in ('bag', 'run', 'none'):
        raise ConfigError(f'parameter reference: {p["reference"]!r} is not one of bag, run, none')
    c['reference'] = p['reference'] == 'bag'           # subscribe to reference_topic
    c['reference_topic'] = p['reference_topic']
    c['reference_run'] = None
    if p['reference'] == 'run':
        if not isinstance(p['reference_run'], str) or not p['reference_run'].strip():
            raise ConfigError('parameter reference_run is required with reference:=run (a run '
                              'directory, e.g. runs/navigation-none-smoothed)')
        c['reference_run'] = Path(p['reference_run'])
    elif p['reference_run']:
        raise ConfigError(f'parameter reference_run is set but reference is {p["reference"]!r} '
                          '(use reference:=run)')
    if not isinstance(p['record'], bool):
        raise ConfigError(f'parameter record: expected true or false, got {p["record"]!r}')
    c['record'] = p['record']
    if c['reference'] and c['reference_topic'] in topics:
        raise ConfigError(f'parameter reference_topic: {c["reference_topic"]} is also a solution topic')
    try:
        d = parse_datum(p['datum'])
    except PlanError as err:
        raise ConfigError(str(err)) from None
    c['datum_deg'] = d
    c['frame_id'] = p['frame_id'] or ''
    if p['orientation_frame'] not in runs.ORIENTATION_FRAMES:
        raise ConfigError(f'parameter orientation_frame: {p["orientation_frame"]!r} is not one of '
                          f'{", ".join(runs.ORIENTATION_FRAMES)}')
    c['orientation_frame'] = p['orientation_frame']
    for k in ('rate_hz', 'flush_period', 'compute_period', 'progress_period'):
        v = p[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f'parameter {k}: expected a number >= 0, got {v!r}')
        c[k] = float(v)
    if c['flush_period'] <= 0:
        raise ConfigError('parameter flush_period must be > 0')
    if p['adev_grid'] not in A.GRIDS:
        raise ConfigError(f'parameter adev_grid: {p["adev_grid"]!r} is not one of {", ".join(A.GRIDS)}')
    if p['adev_engine'] not in A.ENGINES:
        raise ConfigError(f'parameter adev_engine: {p["adev_engine"]!r} is not one of '
                          f'{", ".join(A.ENGINES)}')
    for k, lo in (('per_decade', 1), ('min_clusters', 2), ('chunk_size', 1024)):
        v = p[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ConfigError(f'parameter {k}: expected an integer >= {lo}, got {v!r}')
        c[k] = v
    c['adev'] = {'grid': p['adev_grid'], 'per_decade': c['per_decade'],
                 'min_clusters': c['min_clusters'], 'engine': p['adev_engine']}
    if p['compression'] not in MCAP_COMPRESSIONS:
        raise ConfigError(f'parameter compression: {p["compression"]!r} is not one of '
                          f'{", ".join(MCAP_COMPRESSIONS)}')
    c['compression'] = p['compression']
    return c


def _same_datum(a, b) -> bool:
    """Two datums (lat, lon [deg], h [m]) equal within 1e-9 deg and 0.1 mm."""
    return max(abs(a[0] - b[0]), abs(a[1] - b[1])) <= 1e-9 and abs(a[2] - b[2]) <= 1e-4


# ---------------------------------------------------------------------------------------------
# the core


class _Samples:
    """Accepted odometry samples in arrival order: stamps (n,) and values (n, 10) [pos, quat xyzw,
    body velocity], growing by doubling."""

    def __init__(self):
        self.stamp = np.empty(1024, dtype=np.int64)
        self.vals = np.empty((1024, 10))
        self.n = 0

    def append(self, stamp, vals) -> int:
        if self.n == self.stamp.size:
            self.stamp = np.concatenate([self.stamp, np.empty_like(self.stamp)])
            self.vals = np.concatenate([self.vals, np.empty_like(self.vals)])
        k = self.n
        self.stamp[k] = stamp
        self.vals[k] = vals
        self.n = k + 1
        return k

    def extend(self, stamps, vals) -> int:
        """Append rows; returns the index of the first."""
        k, m = self.n, len(stamps)
        while self.n + m > self.stamp.size:
            self.stamp = np.concatenate([self.stamp, np.empty_like(self.stamp)])
            self.vals = np.concatenate([self.vals, np.empty_like(self.vals)])
        self.stamp[k:k + m] = stamps
        self.vals[k:k + m] = vals
        self.n = k + m
        return k

    def trajectory(self, name, rows=None) -> ne.Trajectory:
        st, v = self.stamp[:self.n], self.vals[:self.n]
        if rows is not None:
            st, v = st[rows], v[rows]
        return ne.Trajectory(st, v[:, 0:3], v[:, 3:7], v[:, 7:10], name=name)


class _Prepared:
    """``nav_errors.prepare_reference`` of the reference samples, row by row in arrival order,
    extended as samples arrive (each row prepared once, for every batch of errors and the final
    analysis; the numbers do not depend on how the rows are split)."""

    def __init__(self):
        self.c = np.empty((1024, 3, 3))
        self.euler = np.empty((1024, 3))
        self.v_ned = np.empty((1024, 3))
        self.n = 0
        self.datum = None

    def update(self, samples: _Samples, topic, datum, orientation_frame) -> None:
        """Prepare the rows ``n .. samples.n`` (all of them again, in new arrays, for another datum;
        arrays given by :func:`_cached_reference_run` are never written: they are full)."""
        if datum != self.datum:
            self.__init__()
            self.datum = datum
        if self.n == samples.n:
            return
        while samples.n > self.c.shape[0]:
            self.c = np.concatenate([self.c, np.empty_like(self.c)])
            self.euler = np.concatenate([self.euler, np.empty_like(self.euler)])
            self.v_ned = np.concatenate([self.v_ned, np.empty_like(self.v_ned)])
        a, b = self.n, samples.n
        c, e, v = ne.prepare_reference(samples.trajectory(topic, np.arange(a, b)), datum, orientation_frame)
        self.c[a:b], self.euler[a:b], self.v_ned[a:b] = c, e, v
        self.n = b

    def rows(self, rows):
        return self.c[rows], self.euler[rows], self.v_ned[rows]

    def use(self, datum, c, euler, v_ned) -> None:
        """Start from rows prepared before (for ``datum``): read only, grown into new arrays."""
        self.c, self.euler, self.v_ned = c, euler, v_ned
        self.n, self.datum = c.shape[0], datum


#: reference runs this process has read and prepared (``reference:=run``): every chain of a batch
#: worker compares against the same clean run; at most REFERENCE_CACHE of them, the oldest dropped
_REFERENCE_RUNS: dict = {}
_REFERENCE_LOCK = threading.Lock()
REFERENCE_CACHE = 1


def _cached_reference_run(path):
    """``(info, stamps, values (n, 10), {stamp: row}, prepared {(datum, frame): (c, euler, v_ned)})`` of the reference
    run ``path``, read once per process and version of its files (path, size, mtime, inode of run.json
    and solution.npz); raises RunFormatError.  The arrays are shared: never written."""
    d = Path(path).resolve()
    try:
        key = (str(d), *((st.st_size, st.st_mtime_ns, st.st_ino)
                         for st in ((d / runs.RUN_JSON).stat(), (d / runs.SOLUTION).stat())))
    except OSError:
        key = None
    with _REFERENCE_LOCK:
        hit = _REFERENCE_RUNS.get(key) if key is not None else None
    if hit is not None:
        return hit
    info = runs.load_run(path)
    tr = info.load('solution')
    vals = np.concatenate([tr.position, tr.orientation, tr.velocity], axis=1)
    for a in (tr.stamp_ns, vals):
        a.flags.writeable = False
    entry = (info, tr.stamp_ns, vals, dict(zip(tr.stamp_ns.tolist(), range(len(tr)))), {})
    if key is not None:
        with _REFERENCE_LOCK:
            while len(_REFERENCE_RUNS) >= REFERENCE_CACHE:
                _REFERENCE_RUNS.pop(next(iter(_REFERENCE_RUNS)))
            _REFERENCE_RUNS[key] = entry
    return entry


class _Topic:
    """One input topic: accepted samples, stamps seen, counts."""

    def __init__(self, topic):
        self.topic = topic
        self.samples = _Samples()
        self.seen: dict[int, int] = {}
        self.received = 0
        self.rejected: dict[str, int] = {}
        self.recorded = 0
        self.prepared = _Prepared()            # the reference topic's rows as nav_errors prepares them

    @property
    def processed(self):
        return self.samples.n

    def counts(self) -> dict:
        return {'topic': self.topic, 'received': self.received, 'processed': self.processed,
                'rejected': sum(self.rejected.values()), 'rejected_by_reason': dict(self.rejected),
                'recorded_in_mcap': self.recorded}

    def line(self) -> str:
        rej = sum(self.rejected.values())
        why = f' ({", ".join(f"{r} {n}" for r, n in sorted(self.rejected.items()))})' if rej else ''
        return f'{self.topic}: received {self.received}, processed {self.processed}, rejected {rej}{why}'


class _Run:
    """One solution topic and its run directory / recording."""

    def __init__(self, topic, mode, run_dir, name):
        self.t = _Topic(topic)
        self.mode = mode
        self.run_dir = run_dir
        self.name = name
        self.mcap_path = run_dir / f'{name}.mcap'
        self.rec: McapWriter | None = None
        self.waiting: dict[int, int] = {}          # stamp -> solution row without reference yet
        self.pairs_sol: list[int] = []             # solution rows of the pairs to compute, oldest first,
        self.pairs_ref: list[int] = []             # and their reference rows
        self.errors = []                           # (stamps, values) of every batch of errors written,
        self.errors_all = True                     # and whether that is every pair (none dropped)
        self.errors_written = 0
        self.datum_written = False
        self.first_log: int | None = None          # log time of the first recorded message


class AnalyzerCore:
    """Everything of the node but ROS: feed it raw CDR messages, call :meth:`compute_pending`,
    :meth:`flush` periodically and :meth:`finish` once.

    ``cfg`` from :func:`check_params`; ``resolved`` optionally maps the configured topic names
    (including ``/datum``) to the resolved ones (after remapping) used in the recordings and counts;
    ``log(level, message)`` with level info | warning | error receives the log lines.
    """

    def __init__(self, cfg: dict, resolved: dict[str, str] | None = None, log=None):
        self.cfg = cfg
        res = resolved or {}
        self.log = log or (lambda level, msg: None)
        self.reference_run = cfg.get('reference_run')
        self.reference = (_Topic(res.get(cfg['reference_topic'], cfg['reference_topic'])) if cfg['reference']
                          else _Topic(str(self.reference_run)) if self.reference_run else None)
        self.reference_datum = None            # datum (deg) of the reference run
        self.datum_conflict: str | None = None
        self.record = cfg.get('record', True)
        self.runs = []
        for topic, mode in cfg['solutions']:
            name = runs.run_name(cfg['grade'], cfg['error_class'], mode, cfg.get('run_suffix', ''))
            self.runs.append(_Run(res.get(topic, topic), mode, cfg['output_dir'] / name, name))
        self.datum_topic = res.get('/datum', '/datum')
        self.datum_deg = cfg['datum_deg']
        self.datum_source = 'parameter datum' if self.datum_deg is not None else None
        self.datum_raw: bytes | None = None
        self.datum_stamp = 0
        self.datum_counts = {'received': 0, 'rejected': 0}
        self._typestore = None
        self._reference_prepared = None        # the shared preparations of the reference run (cache)
        self.logged_rejections = 0
        self.opened = False
        self.finished = False

    # -- set-up
    @property
    def datum_rad(self):
        if self.datum_deg is None:
            return None
        lat, lon, h = self.datum_deg
        return (math.radians(lat), math.radians(lon), float(h))

    def open(self) -> None:
        """Load the reference run (``reference:=run``), create the run directories and their MCAP
        files (refuses existing ones unless overwrite)."""
        if self.reference_run is not None:
            self._load_reference_run()
        for r in self.runs:
            if r.run_dir.exists() and any(r.run_dir.iterdir()):
                if not self.cfg['overwrite']:
                    raise AnalyzerError(f'{r.run_dir}: exists and is not empty, not overwriting '
                                        '(set overwrite:=true or another output_dir)')
                if not (r.run_dir / runs.RUN_JSON).is_file() and not any(r.run_dir.glob('*.mcap')):
                    raise AnalyzerError(f'{r.run_dir}: exists and is not a run directory, not '
                                        'overwriting it')
                shutil.rmtree(r.run_dir)
        try:
            for r in self.runs:
                self._open_run(r)
        except AnalyzerError:
            for r in self.runs:
                if r.rec is not None:
                    r.rec.close()
            raise
        self.opened = True

    def _load_reference_run(self) -> None:
        """The reference run's solution as the reference samples (all received at once); its datum
        must be the one in use (checked here against parameter datum, in :meth:`on_datum` against
        /datum) and its orientation frame this node's."""
        path = self.reference_run
        try:
            info, stamps, vals, rows, self._reference_prepared = _cached_reference_run(path)
        except runs.RunFormatError as err:
            raise AnalyzerError(f'reference run: {err}') from None
        if info.orientation_frame != self.cfg['orientation_frame']:
            raise AnalyzerError(f'reference run {path}: orientation_frame {info.orientation_frame!r}, '
                                f'this node {self.cfg["orientation_frame"]!r}')
        d = info.meta['datum']
        self.reference_datum = (d['lat_deg'], d['lon_deg'], d['h_m'])
        if self.datum_deg is not None and not _same_datum(self.datum_deg, self.reference_datum):
            raise AnalyzerError(f'parameter datum {tuple(self.datum_deg)} differs from the datum '
                                f'{self.reference_datum} of the reference run {path}')
        t = self.reference
        n = stamps.shape[0]
        k0 = t.samples.extend(stamps, vals)
        t.seen.update(rows if k0 == 0 else zip(stamps.tolist(), range(k0, k0 + n)))
        t.received = n
        self.log('info', f'reference: solution of the run {path} ({n} samples, {info.label})')

    def _open_run(self, r: _Run) -> None:
        try:
            r.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise AnalyzerError(f'{r.run_dir}: cannot create: {err.strerror}') from None
        if not self.record:
            return
        try:
            r.rec = McapWriter(r.mcap_path, compression=self.cfg['compression'],
                               chunk_size=self.cfg['chunk_size'], library=MCAP_LIBRARY)
            r.rec.add_topic(r.t.topic, ODOMETRY, 'data')
            if self.cfg['reference']:
                r.rec.add_topic(self.reference.topic, ODOMETRY, 'data')
            if self.reference is not None:
                for g in ERROR_TOPICS.values():
                    r.rec.add_topic(g, VECTOR3_STAMPED, 'data')
            r.rec.add_topic(self.datum_topic, NAVSATFIX, 'latched')
        except BagError as err:
            raise AnalyzerError(str(err)) from None

    # -- input
    def _reject(self, t: _Topic, reason: str, stamp_ns, detail: str):
        t.rejected[reason] = t.rejected.get(reason, 0) + 1
        if self.logged_rejections < LOG_REJECTIONS:
            self.logged_rejections += 1
            more = ' (further rejections are only counted)' if self.logged_rejections == LOG_REJECTIONS else ''
            at = f'stamp {stamp_ns} ns' if stamp_ns is not None else f'message {t.received}'
            self.log('warning', f'{t.topic}: {at}: rejected ({reason}): {detail}{more}')

    def _accept(self, t: _Topic, raw):
        """Parse and check one Odometry; returns (stamp, values) or (stamp or None, None)."""
        t.received += 1
        try:
            stamp, frame_id, _child, vals = _read_odometry(raw)
        except wire.MalformedMessage as err:
            self._reject(t, 'malformed_message', None, str(err))
            return None, None
        if self.cfg['frame_id'] and frame_id != self.cfg['frame_id']:
            self._reject(t, 'wrong_frame_id', stamp, f'header.frame_id {frame_id!r}, expected '
                                                     f'{self.cfg["frame_id"]!r}')
            return stamp, None
        if not all(map(math.isfinite, vals)):
            self._reject(t, 'nonfinite_value', stamp, 'NaN/Inf in position, orientation or velocity')
            return stamp, None
        if vals[3] ** 2 + vals[4] ** 2 + vals[5] ** 2 + vals[6] ** 2 < 1e-12:
            self._reject(t, 'invalid_quaternion', stamp, 'orientation quaternion of norm < 1e-6')
            return stamp, None
        if stamp in t.seen:
            self._reject(t, 'duplicate_stamp', stamp, 'stamp already received on this topic (first kept)')
            return stamp, None
        t.seen[stamp] = t.samples.append(stamp, vals)
        return stamp, vals

    def _record(self, r: _Run, topic, stamp, raw):
        if r.rec is None:
            return
        if r.first_log is None:
            r.first_log = stamp
        if not r.datum_written and self.datum_raw is not None:
            r.rec.write(self.datum_topic, stamp, self.datum_raw)
            r.datum_written = True
        r.rec.write(topic, stamp, raw)

    def on_reference(self, raw) -> None:
        t = self.reference
        stamp, vals = self._accept(t, raw)
        if stamp is None:
            return
        for r in self.runs:
            self._record(r, t.topic, stamp, raw)
        t.recorded += self.record
        if vals is None:
            return
        row = t.seen[stamp]
        for r in self.runs:
            k = r.waiting.pop(stamp, None)
            if k is not None:
                r.pairs_sol.append(k)
                r.pairs_ref.append(row)

    def on_solution(self, index: int, raw) -> None:
        r = self.runs[index]
        stamp, vals = self._accept(r.t, raw)
        if stamp is None:
            return
        self._record(r, r.t.topic, stamp, raw)
        r.t.recorded += r.rec is not None
        if vals is None or self.reference is None:
            return
        k = r.t.seen[stamp]
        j = self.reference.seen.get(stamp)
        if j is None:
            r.waiting[stamp] = k
        else:
            r.pairs_sol.append(k)
            r.pairs_ref.append(j)

    def _accept_all(self, t: _Topic, raws, values):
        """A batch of ``t`` whose messages are all accepted (:meth:`_accept`), taken as one array
        operation: ``(first row, stamps list)``; None (nothing taken) for any other batch."""
        if len(raws) < 2 and values is None:
            return None
        if values is None:
            dec = wire.batch(raws, ODOMETRY)
            if dec is None:
                return None
            values = (dec.stamp_ns, dec.frame_id, dec.get(*ODOMETRY_VALUES))
        stamps, frame_id, vals = values
        if len(stamps) != len(raws) or vals.shape != (len(raws), 10):
            raise ValueError(f'{t.topic}: {len(raws)} messages but values of {len(stamps)} stamps {vals.shape}')
        q = vals[:, 3:7]
        st = stamps.tolist()
        if ((self.cfg['frame_id'] and frame_id != self.cfg['frame_id'])
                or not np.isfinite(vals).all() or not ((q * q).sum(axis=1) >= 1e-12).all()
                or len(set(st)) != len(st) or not t.seen.keys().isdisjoint(st)):
            return None
        t.received += len(st)
        k0 = t.samples.extend(stamps, vals)
        t.seen.update(zip(st, range(k0, k0 + len(st))))
        return k0, st

    def on_references(self, raws, values=None) -> None:
        """``on_reference(raw)`` for each of ``raws`` in order, with the same counts, samples,
        recordings and pairs; a batch whose messages are all accepted goes through as one array
        operation (``values``: see :meth:`on_solutions`), any other batch message by message."""
        if not raws:
            return
        t = self.reference
        taken = self._accept_all(t, raws, values)
        if taken is None:
            for raw in raws:
                self.on_reference(raw)
            return
        k0, st = taken
        for r in self.runs:
            self._record(r, t.topic, st[0], raws[0])
            if r.rec is not None:
                r.rec.write_many(t.topic, st[1:], raws[1:])
        t.recorded += self.record * len(st)
        for r in self.runs:
            if r.waiting:
                for x, row in zip(st, range(k0, k0 + len(st))):
                    k = r.waiting.pop(x, None)
                    if k is not None:
                        r.pairs_sol.append(k)
                        r.pairs_ref.append(row)

    def on_solutions(self, index: int, raws, values=None) -> None:
        """``on_solution(index, raw)`` for each of ``raws`` in order, with the same counts, samples,
        recording and pairs; a batch of one stream whose messages are all accepted goes through as
        one array operation, any other batch message by message.  ``values``: ``(stamps (n,) int64,
        header frame_id, position | orientation xyzw | twist.linear (n, 10) float64)``, what
        ``gnss_ins_ekf.wire`` decodes from ``raws`` -- given by a caller that encoded the messages
        from these arrays (batch mode), so that they are not decoded again; that caller may give
        ``raws`` as the ``(n, size)`` uint8 rows of fixed-size messages (``wire.Batch.rows``)."""
        if len(raws) == 0:
            return
        r = self.runs[index]
        t = r.t
        rows = isinstance(raws, np.ndarray)
        taken = self._accept_all(t, raws, values) if values is not None or not rows else None
        if taken is None:
            for raw in raws:
                self.on_solution(index, raw.tobytes() if rows else raw)
            return
        k0, st = taken
        n = len(st)
        self._record(r, t.topic, st[0], raws[0].tobytes() if rows else raws[0])
        if r.rec is not None:
            r.rec.write_many(t.topic, st[1:], raws[1:])
            t.recorded += n
        if self.reference is None:
            return
        js = list(map(self.reference.seen.get, st))
        if None not in js:                  # every stamp has its reference sample: the usual case
            r.pairs_sol.extend(range(k0, k0 + n))
            r.pairs_ref.extend(js)
            return
        for k, x, j in zip(range(k0, k0 + n), st, js):
            if j is None:
                r.waiting[x] = k
            else:
                r.pairs_sol.append(k)
                r.pairs_ref.append(j)

    def on_datum(self, raw) -> None:
        """A /datum NavSatFix (raw CDR).  The first valid one is used; a different later one is
        logged and ignored."""
        self.datum_counts['received'] += 1
        if self._typestore is None:
            from graft_imu.bagio import jazzy_typestore
            self._typestore = jazzy_typestore()
        try:
            m = self._typestore.deserialize_cdr(bytes(raw), NAVSATFIX)
            d = (float(m.latitude), float(m.longitude), float(m.altitude))
            stamp = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
        except Exception as err:  # noqa: BLE001  any decoding failure of foreign bytes
            self.datum_counts['rejected'] += 1
            self.log('error', f'{self.datum_topic}: malformed sensor_msgs/NavSatFix rejected ({" ".join(str(err).split())})')
            return
        if not (all(map(math.isfinite, d)) and abs(d[0]) <= 90 and abs(d[1]) <= 180):
            self.datum_counts['rejected'] += 1
            self.log('error', f'{self.datum_topic}: stamp {stamp} ns: invalid datum {d} rejected')
            return
        if self.reference_datum is not None and not _same_datum(d, self.reference_datum) \
                and self.datum_conflict is None:
            self.datum_conflict = (f'{self.datum_topic}: datum {d} differs from the datum '
                                   f'{self.reference_datum} of the reference run {self.reference_run}: '
                                   'no errors computed')
            self.log('error', self.datum_conflict)
        if self.datum_deg is not None:
            if not _same_datum(d, self.datum_deg):
                self.log('warning', f'{self.datum_topic}: stamp {stamp} ns: datum {d} differs from the one in use '
                                    f'{self.datum_deg} ({self.datum_source}); ignored')
            elif self.datum_raw is None:        # the same datum: recorded in the MCAP files
                self.datum_raw, self.datum_stamp = bytes(raw), stamp
            return
        self.datum_deg, self.datum_raw, self.datum_stamp = d, bytes(raw), stamp
        self.datum_source = f'topic {self.datum_topic}'
        self.log('info', f'datum ({d[0]:.9f}, {d[1]:.9f}, {d[2]:.3f}) from {self.datum_topic}')

    # -- processing
    def _prepare_reference(self, datum) -> None:
        """Every reference row prepared for ``datum`` (:class:`_Prepared`); a reference run's rows as
        this process prepared them for an earlier chain, when it did."""
        t, frame = self.reference, self.cfg['orientation_frame']
        p, shared = t.prepared, self._reference_prepared
        if shared is not None and p.datum != datum:
            hit = shared.get((datum, frame))
            if hit is not None and hit[0].shape[0] == t.samples.n:
                p.use(datum, *hit)
        p.update(t.samples, t.topic, datum, frame)
        if shared is not None and (datum, frame) not in shared and p.n == t.samples.n:
            arrays = tuple(a[:p.n].copy() for a in (p.c, p.euler, p.v_ned))
            for a in arrays:
                a.flags.writeable = False
            shared[(datum, frame)] = arrays

    def pending(self) -> int:
        return sum(len(r.pairs_sol) for r in self.runs)

    def compute_pending(self, max_pairs: int | None = None) -> int:
        """Compute the errors of the queued pairs (at most ``max_pairs`` per run, oldest first) and
        write them to the recordings (in stamp order within the batch).  Returns the number of
        samples written (0 without datum).  The node bounds the batch so that it keeps taking
        messages (a RELIABLE writer fails a publish its reader does not take for 100 ms)."""
        datum = self.datum_rad
        if datum is None or self.reference is None or self.datum_conflict:
            if not self.record or self.datum_conflict:
                for r in self.runs:
                    r.errors_all = r.errors_all and not r.pairs_sol
                    r.pairs_sol.clear()
                    r.pairs_ref.clear()
            return 0
        if not self.record:                 # the errors are only for the recording
            for r in self.runs:
                r.errors_all = r.errors_all and not r.pairs_sol
                r.pairs_sol.clear()
                r.pairs_ref.clear()
            return 0
        n = 0
        frame = self.cfg['orientation_frame']
        ref_t = self.reference
        for r in self.runs:
            if not r.pairs_sol:
                continue
            take = len(r.pairs_sol) if max_pairs is None else min(int(max_pairs), len(r.pairs_sol))
            k = np.array(r.pairs_sol[:take], dtype=np.int64)
            j = np.array(r.pairs_ref[:take], dtype=np.int64)
            del r.pairs_sol[:take], r.pairs_ref[:take]
            complete, r.errors_all = r.errors_all, False      # until this batch is written
            # nav_errors.compute_errors of these pairs: in stamp order (a stamp is accepted once per
            # topic, a pair matches equal stamps), the reference rows prepared once (_Prepared)
            stamps = r.t.samples.stamp[k]
            if not np.all(np.diff(stamps) > 0):
                order = np.argsort(stamps, kind='stable')
                k, j = k[order], j[order]
            sol = r.t.samples.trajectory(r.t.topic, k)
            ref = ref_t.samples.trajectory(ref_t.topic, j)
            self._prepare_reference(datum)
            values = ne.errors_of(sol, ref.position, *ref_t.prepared.rows(j), frame)
            for g, idx in ne.GROUPS.items():
                topic = ERROR_TOPICS[g]
                r.rec.write_many(topic, sol.stamp_ns, _error_encoder.encode(sol.stamp_ns, vector=values[:, list(idx)]).rows)
            r.errors_written += len(sol.stamp_ns)
            n += len(sol.stamp_ns)
            r.errors.append((sol.stamp_ns, values))
            r.errors_all = complete
        return n

    def flush(self) -> int:
        """Flush every recording; returns the number of messages now safe on the OS side."""
        return sum(r.rec.flush() for r in self.runs if r.rec is not None)

    def progress(self) -> str:
        parts = [self.reference.line()] if self.reference is not None else []
        for r in self.runs:
            parts.append(f'{r.t.line()}, errors written {r.errors_written}'
                         + (f', MCAP flushed {r.rec.flushed}/{r.rec.written}' if r.rec else ''))
        return '; '.join(parts)

    # -- end
    def finish(self, complete: bool) -> list[dict]:
        """Write the pending errors, close the recordings, write the run directories.  Returns one
        summary dict per run.  Never raises for one run's failure: it is logged and reported."""
        if self.finished:
            return []
        self.finished = True
        out = []
        try:
            try:
                self.compute_pending()
            except Exception as err:  # noqa: BLE001
                self.log('error', f'errors of the last batch not written: {" ".join(str(err).split())}')
        finally:
            for r in self.runs:
                if r.rec is None:
                    continue
                try:
                    if not r.datum_written and self.datum_raw is not None:
                        r.rec.write(self.datum_topic, r.first_log if r.first_log is not None
                                    else self.datum_stamp, self.datum_raw)
                        r.datum_written = True
                    r.rec.close()
                except BagError as err:
                    self.log('error', str(err))
        for r in self.runs:
            try:
                out.append(self._write_run(r, complete))
            except (AnalyzerError, runs.RunFormatError, OSError) as err:
                self.log('error', f'{r.run_dir}: run directory not written: {" ".join(str(err).split())}')
                out.append({'run_dir': str(r.run_dir), 'written': False, 'error': str(err),
                            'counts': r.t.counts()})
        return out

    def _write_run(self, r: _Run, complete: bool) -> dict:
        summary = {'run_dir': str(r.run_dir), 'mcap': str(r.mcap_path) if r.rec else None, 'written': False,
                   'counts': r.t.counts(), 'errors_written': r.errors_written,
                   'recorded': dict(r.rec.counts) if r.rec else {}}
        if r.t.processed == 0:
            raise AnalyzerError(f'no valid solution samples received on {r.t.topic} '
                                f'({r.t.line()}); the MCAP file is kept')
        if self.datum_deg is None:
            raise AnalyzerError('no datum received (latched /datum topic, or parameter datum); '
                                'the MCAP file is kept')
        if self.datum_conflict:
            raise AnalyzerError(self.datum_conflict)
        sol = r.t.samples.trajectory('solution')
        rate = self.cfg['rate_hz'] or estimate_rate(sol.stamp_ns)
        if not rate:
            raise AnalyzerError(f'cannot estimate the sample rate from {r.t.processed} solution '
                                'sample(s); set rate_hz')
        extra = {'complete': bool(complete), 'recording': r.mcap_path.name if r.rec else None,
                 'solution_topic': r.t.topic, 'node': 'relacc_analyzer/analyzer_node',
                 'reference_topic': self.reference.topic if self.cfg['reference'] else None,
                 'reference_run': str(self.reference_run) if self.reference_run else None,
                 'datum_source': self.datum_source, 'error_topics': None, 'error_frame': None,
                 'coverage': None, 'rmse': None, 'adev': None, 'adev_note': None,
                 'errors_written': r.errors_written}
        counts = {'solution': r.t.counts(), 'datum': dict(self.datum_counts)}
        ref = None
        if self.reference is not None:
            counts['reference'] = self.reference.counts()
            extra['error_topics'] = dict(ERROR_TOPICS)
            extra['error_frame'] = ERROR_FRAME
            if self.reference.processed:
                ref = self.reference.samples.trajectory('reference')
                ref_t, frame = self.reference, self.cfg['orientation_frame']
                try:
                    self._prepare_reference(self.datum_rad)
                    prepared = ne.Reference(ref, self.datum_rad, frame,
                                            prepared=ref_t.prepared.rows(slice(0, ref_t.samples.n)))
                    known = None
                    if r.errors_all and r.errors and not r.pairs_sol:   # the recorded errors: every pair
                        known = (np.concatenate([e[0] for e in r.errors]), np.concatenate([e[1] for e in r.errors]))
                    r.errors = []
                    err, _grid, n_gap, res = analyze(sol, prepared, self.datum_rad, rate, frame,
                                                     **self.cfg['adev'], known=known)
                except (ne.NavErrorsError, A.AdevError) as exc:
                    extra['adev_note'] = str(exc)
                    self.log('warning', f'{r.run_dir}: no ADEV: {exc}')
                else:
                    extra['coverage'] = err.coverage.as_dict()
                    rm, _n = ne.rmse(err.values)
                    extra['rmse'] = dict(zip(ne.CHANNELS, _nan_to_none(rm)))
                    doc = adev_document(res, n_gap, self.cfg['adev'])
                    tmp = r.run_dir / (ADEV_FILE + '.tmp')
                    tmp.write_text(json.dumps(doc, indent=1) + '\n')
                    os.replace(tmp, r.run_dir / ADEV_FILE)
                    extra['adev'] = ADEV_FILE
                    summary['coverage'] = err.coverage.line()
            else:
                extra['adev_note'] = f'no valid reference samples ({self.reference.line()})'
        w = runs.RunWriter(r.run_dir, error_class=self.cfg['error_class'], grade=self.cfg['grade'],
                           mode=r.mode, rate_hz=rate, datum_deg=self.datum_deg, seed=self.cfg['seed'],
                           filter_grade=self.cfg['filter_grade'], source_bag=self.cfg['source_bag'],
                           orientation_frame=self.cfg['orientation_frame'], extra=extra)
        w.solution.add(sol.stamp_ns, sol.position, sol.orientation, sol.velocity)
        if ref is not None and self.cfg['reference']:   # reference.npz = the bag reference only
            w.reference.add(ref.stamp_ns, ref.position, ref.orientation, ref.velocity)
        w.finish(counts)
        summary.update(written=True, rate_hz=rate, adev=extra['adev'], adev_note=extra['adev_note'])
        return summary
