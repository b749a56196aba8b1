"""``relacc-report``: combine the runs of an experiment into tables, figures and machine-readable files.

For every run (see :mod:`relacc_analyzer.runs`): navigation errors against the chosen reference
(:mod:`nav_errors`), RMSE per channel (eq. 1, Tables IV/V), overlapping ADEV per channel on the tau
grid (:mod:`adev`, eq. 4, Figs. 7/9); per grade and mode the impact ratio eq. (20) of every class
against the ``all`` run of the same grade and mode (Figs. 8, 10-12).

Reference (``--reference``):
- ``clean`` (default, the paper's definition): the smoothed solution of the clean run --
  error_class ``none``, filter grade ``navigation``, mode ``smoothed`` -- found among the inputs or
  given with ``--clean-run``.  That run itself is not tabulated (its errors are zero by definition).
- ``bag``: each run's own ``reference.npz`` (the bag's reference topic).

The errors of a run against the clean run are computed once: a run whose analyzer compared it with
exactly this reference and these settings (``reference_run`` in its run.json = the clean run, not
rewritten since; ``adev.json`` of the same grid, engine and rate; exact stamp matching) is reported
from its ``run.json`` (coverage, RMSE) and ``adev.json``: the numbers the report would compute (the
same functions on the same arrays), read instead of recomputed.  ``--recompute`` computes every run.

Incomplete runs (``complete: false`` in their run.json: the analyzer was stopped before the end of
its input, e.g. SIGINT, so the run holds only part of the solution) are refused unless
``--allow-incomplete``; then a warning names them and report.md lists them at the top.

Outputs in ``--out`` (default: ``report`` inside the deepest directory common to the inputs):
``report.md``, ``rmse.csv``, ``adev.csv``, ``ratios.csv``, ``summary.json`` and PNG figures.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from . import adev as A
from . import analysis
from . import budget as B
from . import montecarlo as MC
from . import nav_errors as ne
from .runs import RUN_CLASSES, RUN_JSON, SOLUTION, RunFormatError, find_runs, load_run

PROG = 'relacc-report'
REFERENCES = ('clean', 'bag')
CSV_CHANNELS = ('N_m', 'E_m', 'D_m', 'vN_mps', 'vE_mps', 'vD_mps', 'roll_deg', 'pitch_deg', 'yaw_deg')


class ReportError(ValueError):
    """An experiment that cannot be reported (one-line message)."""


@dataclasses.dataclass
class Settings:
    reference: str = 'clean'
    clean_run: str | None = None
    grid: str = 'octave'
    per_decade: int = 10
    min_clusters: int = A.DEFAULT_MIN_CLUSTERS
    band: tuple = A.DEFAULT_BAND
    tolerance_ns: int = 0
    engine: str = 'allantools'
    workers: int = 0  # runs analysed in parallel (forked processes); 0 = the usable CPUs
    figures: bool = True
    allow_incomplete: bool = False  # report runs whose run.json says complete: false (with a warning)


@dataclasses.dataclass
class RunResult:
    info: object
    coverage: ne.Coverage
    rmse: np.ndarray
    n_used: np.ndarray
    n_nan: np.ndarray
    n_gap_rows: int
    taus: np.ndarray
    adev: np.ndarray
    n_terms: np.ndarray


def _say(progress, msg):
    if progress:
        print(msg, file=sys.stderr, flush=True)


def _same_datum(a, b):
    da, db = a.meta['datum'], b.meta['datum']
    return (abs(da['lat_deg'] - db['lat_deg']) < 1e-9 and abs(da['lon_deg'] - db['lon_deg']) < 1e-9
            and abs(da['h_m'] - db['h_m']) < 1e-4)


def select_clean_run(runs, clean_run=None):
    """The reference run of the paper: given path, or the unique none/navigation/smoothed run."""
    if clean_run is not None:
        return load_run(clean_run)
    cands = [r for r in runs if r.error_class == 'none' and r.filter_grade == 'navigation'
             and r.mode == 'smoothed']
    if not cands:
        raise ReportError('no clean reference run among the inputs (error_class none, filter_grade '
                          'navigation, mode smoothed): add it, name it with --clean-run, or use '
                          '--reference bag')
    if len(cands) > 1:
        raise ReportError('several clean reference runs: ' + ', '.join(str(r.path) for r in cands)
                          + '; choose one with --clean-run')
    return cands[0]


def analyzer_result(info, ref_info, settings):
    """The RunResult of ``info`` against the clean run ``ref_info`` as its analyzer computed it
    (``analysis.analyze``: ``compute_errors`` -> ``on_grid`` -> ``oadev``, the functions of
    :func:`analyze_run`, on the same solution and reference arrays), read from its run.json and
    adev.json; None unless that computation is exactly this one: reference ``ref_info`` (same path, its
    files not newer than the adev.json), same datum, orientation frame and rate, exact stamp matching,
    the report's tau grid, min_clusters and engine."""
    meta = info.meta
    ref = meta.get('reference_run')
    if (not ref or meta.get('adev') != analysis.ADEV_FILE or settings.tolerance_ns != 0
            or not isinstance(meta.get('coverage'), dict) or not isinstance(meta.get('rmse'), dict)
            or meta['datum'] != ref_info.meta['datum'] or info.orientation_frame != ref_info.orientation_frame):
        return None
    try:
        if Path(ref).resolve() != ref_info.path.resolve():
            return None
        path = info.path / analysis.ADEV_FILE
        t_adev = path.stat().st_mtime_ns
        if any((ref_info.path / f).stat().st_mtime_ns > t_adev for f in (RUN_JSON, SOLUTION)):
            return None
        doc = json.loads(path.read_text())
        if (doc.get('format') != analysis.ADEV_FORMAT or doc.get('version') != 1
                or doc.get('channels') != list(ne.CHANNELS) or doc.get('rate_hz') != info.rate_hz
                or doc.get('grid') != settings.grid or doc.get('engine') != settings.engine
                or doc.get('min_clusters') != settings.min_clusters
                or (settings.grid == 'decade' and doc.get('per_decade') != settings.per_decade)):
            return None
        cov = ne.Coverage(**meta['coverage'])
        nan = np.nan

        def col(d, dtype):
            return np.array([[nan if x is None else x for x in d[c]] for c in ne.CHANNELS], dtype=dtype).T
        taus = np.array(doc['taus_s'], dtype=np.float64)
        adev, n_terms = col(doc['adev'], np.float64), col(doc['n_terms'], np.int64)
        n_gap = int(doc['n_gap_rows'])
        n_nan = np.array([doc['n_nan'][c] for c in ne.CHANNELS], dtype=np.intp) - n_gap
        rmse = np.array([nan if meta['rmse'][c] is None else meta['rmse'][c] for c in ne.CHANNELS],
                        dtype=np.float64)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if adev.shape != (taus.size, len(ne.CHANNELS)) or n_terms.shape != adev.shape or (n_nan < 0).any():
        return None
    return RunResult(info, cov, rmse, cov.matched - n_nan, n_nan, n_gap, taus, adev, n_terms)


def analyze_run(info, reference, settings, ref_info=None, workers=None, reuse=False):
    """Errors, RMSE and ADEV of one run against ``reference`` (a Trajectory, or a nav_errors.Reference
    prepared from the run ``ref_info``).  ``reuse``: as its analyzer computed them when it did exactly
    this (:func:`analyzer_result`)."""
    if ref_info is not None:
        if not _same_datum(info, ref_info):
            raise ReportError(f'{info.path}: datum {info.meta["datum"]} differs from the reference '
                              f'run {ref_info.path} ({ref_info.meta["datum"]})')
        if info.orientation_frame != ref_info.orientation_frame:
            raise ReportError(f'{info.path}: orientation_frame {info.orientation_frame!r} differs from '
                              f'the reference run ({ref_info.orientation_frame!r})')
        if reuse:
            res = analyzer_result(info, ref_info, settings)
            if res is not None:
                return res
    sol = info.load('solution')
    try:
        err, _grid, n_gap, res = analysis.analyze(
            sol, reference, info.datum_rad, info.rate_hz, info.orientation_frame, settings.grid,
            settings.per_decade, settings.min_clusters, settings.engine,
            tolerance_ns=settings.tolerance_ns, workers=workers)
    except (ne.NavErrorsError, A.AdevError) as exc:
        raise ReportError(f'{info.path}: {exc}') from None
    r, n_used = ne.rmse(err.values)
    n_nan_values = np.count_nonzero(~np.isfinite(err.values), axis=0)
    return RunResult(info, err.coverage, r, n_used, n_nan_values, n_gap, res.taus, res.adev,
                     res.n_terms)


class _LazyReference:
    """The clean run's solution prepared as a nav_errors.Reference on first use (once): not at all
    when every run is read from its analyzer's files."""

    def __init__(self, info):
        self.info = info
        self._ref = None

    def get(self):
        if self._ref is None:
            i = self.info
            try:
                self._ref = ne.Reference(i.load('solution'), i.datum_rad, i.orientation_frame)
            except ne.NavErrorsError as exc:
                raise ReportError(f'{i.path}: {exc}') from None
        return self._ref


def _view_ratios(by_class, band):
    """{class: (ratio (9,), n_points (9,))} of one seed's view of a group against its ``all`` run."""
    ra = by_class['all']
    ratios = {}
    for cls, r in by_class.items():
        if cls == 'all':
            continue
        if r.info.rate_hz != ra.info.rate_hz:
            raise ReportError(f'{r.info.path}: rate {r.info.rate_hz} Hz differs from the all run '
                              f'({ra.info.rate_hz} Hz)')
        common, i1, i2 = np.intersect1d(np.round(r.taus * r.info.rate_hz).astype(np.int64),
                                        np.round(ra.taus * ra.info.rate_hz).astype(np.int64),
                                        return_indices=True)
        try:
            ratios[cls] = A.impact_ratio(common / ra.info.rate_hz, r.adev[i1], ra.adev[i2], band)
        except A.AdevError as exc:
            raise ReportError(f'{r.info.path}: {exc}') from None
    return ratios


def group_ratio_stats(results, band):
    """{group key: {class: (mean (9,), n_points (9,), lo (9,), hi (9,))}}: the eq. (20) ratio of
    every seed k against the ``all`` run of the same seed, then the mean over the seeds and its 95 %
    interval (:mod:`relacc_analyzer.montecarlo`; lo/hi NaN with one seed).  ``n_points`` of the
    first seed."""
    out = {}
    for key, views in seed_groups(results).items():
        per_seed = [_view_ratios(v, band) for v in views if 'all' in v]
        if not per_seed:
            continue
        stats = MC.aggregate([{c: r for c, (r, _n) in d.items()} for d in per_seed])
        out[key] = {c: (m, per_seed[0][c][1] if c in per_seed[0] else
                        next(d[c][1] for d in per_seed if c in d), lo, hi)
                    for c, (m, lo, hi) in stats.items()}
    return out


def group_ratios(results, band):
    """{group key: {class: (ratio (9,), n_points (9,))}} against the ``all`` run of the group (the
    mean over the seeds when there are several, see :func:`group_ratio_stats`)."""
    return {key: {c: (m, n) for c, (m, n, _lo, _hi) in rat.items()}
            for key, rat in group_ratio_stats(results, band).items()}


#: the channel groups of the report's headline sentences (band-mean ADEV^2 summed within a group)
HEADLINE_GROUPS = {'position': (0, 1, 2), 'velocity': (3, 4, 5), 'attitude (roll, pitch)': (6, 7),
                   'heading': (8,)}


def _view_budget(key, by_class, band):
    use = {c: r for c, r in by_class.items() if c == 'floor' or c == 'all' or c in B.SINGLE}
    rate = use['all'].info.rate_hz
    if any(r.info.rate_hz != rate for r in use.values()):
        raise ReportError(f'{key}: the runs of the budget differ in rate')
    common = None
    for r in use.values():
        k = np.round(r.taus * rate).astype(np.int64)
        common = k if common is None else np.intersect1d(common, k)
    adevs = {}
    for c, r in use.items():
        k = np.round(r.taus * rate).astype(np.int64)
        adevs[c] = r.adev[np.searchsorted(k, common)]
    try:
        return B.error_budget(common / rate, adevs, band)
    except A.AdevError as exc:
        raise ReportError(f'{key}: {exc}') from None


def group_budget_stats(results, band):
    """{group key: (shares {source: (mean, lo, hi)}, variances {class: (C,)} of the first seed)}:
    the budget of every seed (the shared floor and the classes of that seed), then the mean share
    and its 95 % interval over the seeds (:mod:`relacc_analyzer.montecarlo`)."""
    out = {}
    for key, views in seed_groups(results).items():
        if key[2] != key[0]:
            continue
        per_seed = [_view_budget(key, v, band) for v in views if 'floor' in v and 'all' in v]
        if per_seed:
            out[key] = (MC.aggregate([sh for sh, _var in per_seed]), per_seed[0][1],
                        MC.aggregate([var for _sh, var in per_seed]))
    return out


def group_budgets(results, band):
    """{group key: (shares {source: (9,)}, variances {class: (9,)})} of every group with a floor
    and an ``all`` run (injected grade = filter grade, as the floor's) (:mod:`relacc_analyzer.budget`),
    on the taus common to the group's runs; with several seeds the mean shares over the seeds and
    the mean band variances."""
    return {key: ({s: m for s, (m, _lo, _hi) in sh.items()}, {c: m for c, (m, _l, _h) in mv.items()})
            for key, (sh, _var, mv) in group_budget_stats(results, band).items()}


def headline_lines(budgets):
    """The report's opening sentences, one per grade and mode, generated from the budget."""
    lines = []
    for key, (_shares, var) in budgets.items():
        g, mode, fg = key
        title = f'{g}, {mode}' + ('' if fg == g else f' ({fg} filter)')
        lines.append('- ' + B.headline(title, B.grouped_budget(var, HEADLINE_GROUPS)))
    return lines


def _seed(r):
    return r.info.meta.get('seed')


def seed_groups(results):
    """{(grade, mode, filter_grade): [view, ...]}: one view ``{error_class: RunResult}`` per seed of
    the group's class runs (sorted by seed; the runs without a seed -- clean, floor -- are in every
    view).  One view when the group has at most one seed."""
    out = {}
    for r in sorted(results, key=lambda r: (r.info.grade, r.info.mode, r.info.filter_grade,
                                            RUN_CLASSES.index(r.info.error_class))):
        out.setdefault((r.info.grade, r.info.mode, r.info.filter_grade), []).append(r)
    views = {}
    for key, rs in out.items():
        seeds = sorted({_seed(r) for r in rs if _seed(r) is not None})
        vs = []
        for s in seeds or [None]:
            v = {}
            for r in rs:
                if s is None or _seed(r) is None or _seed(r) == s:
                    v[r.info.error_class] = r
            vs.append(v)
        views[key] = vs
    return views


def groups(results):
    """{(grade, mode, filter_grade): {error_class: RunResult}} in a stable order (with several
    seeds: the runs of the first seed)."""
    return {key: vs[0] for key, vs in seed_groups(results).items()}


def _title(key):
    g, mode, fg = key
    return f'{g} grade, {mode}' + ('' if fg == g else f' ({fg} filter)')


def _stem(kind, key, *more):
    g, mode, fg = key
    return _fname(kind, g, mode, *(() if fg == g else (f'{fg}-filter',)), *more)


#: appended to the reference's description when the clean reference run is incomplete
INCOMPLETE_MARK = ' -- **incomplete** (`complete: false`)'


def is_incomplete(info):
    """The run's run.json says ``complete: false``: its recording was interrupted (the analyzer
    stopped by a signal before the end of its input), so it holds only part of the solution."""
    return info.meta.get('complete', True) is False


def check_complete(infos, allow):
    """The incomplete runs among ``infos``; ReportError unless ``allow`` (then a warning on stderr)."""
    bad = [i for i in infos if is_incomplete(i)]
    if not bad:
        return bad
    names = ', '.join(str(i.path) for i in bad[:3]) + (f' and {len(bad) - 3} more' if len(bad) > 3 else '')
    if not allow:
        raise ReportError(f'{len(bad)} incomplete run(s) (run.json complete: false, the recording was '
                          f'interrupted): {names}; rerun them, or report them anyway with --allow-incomplete')
    print(f'[{PROG}] warning: reporting {len(bad)} incomplete run(s) (complete: false, '
          f'--allow-incomplete): {names}', file=sys.stderr, flush=True)
    return bad


def analyze(paths, settings, progress=True, reuse=True):
    """Load and analyse every run; returns ``(results, ref_description, ratios)``.  Runs marked
    ``complete: false`` are refused unless ``settings.allow_incomplete`` (:func:`check_complete`).
    ``reuse``: a run its analyzer compared with exactly this reference is read (:func:`analyzer_result`)."""
    runs = find_runs(paths)
    ref_info = None
    if settings.reference == 'clean':
        ref_info = select_clean_run(runs, settings.clean_run)
        check_complete(runs + ([ref_info] if settings.clean_run else []), settings.allow_incomplete)
        _say(progress, f'[{PROG}] reference: clean run {ref_info.path} ({ref_info.label})')
        todo = [r for r in runs if r.path.resolve() != ref_info.path.resolve()]
        reference = _LazyReference(ref_info)
        ref_desc = f'smoothed solution of the clean run `{ref_info.path}` ({ref_info.label})'
        if is_incomplete(ref_info):
            ref_desc += INCOMPLETE_MARK
    elif settings.reference == 'bag':
        check_complete(runs, settings.allow_incomplete)
        missing = [str(r.path) for r in runs if not r.has_reference]
        if missing:
            raise ReportError(f'--reference bag: no reference.npz in {", ".join(missing)}')
        todo = runs
        ref_desc = "each run's own bag reference (`reference.npz`)"
    else:
        raise ReportError(f'unknown reference {settings.reference!r} (choose clean or bag)')
    if not todo:
        raise ReportError('nothing to report: the only run given is the clean reference run')
    done = {}

    def said(i, res, dt):
        done[i] = res
        c = res.coverage
        _say(progress, f'[{PROG}] {len(done)}/{len(todo)} {res.info.label}: matched {c.matched}/'
                       f'{c.solution_samples} (reference {c.reference_samples}), '
                       f'{int(res.n_nan.sum())} NaN values excluded, {dt:.1f} s')
    if ref_info is not None and reuse:          # what the analyzers computed already: read here
        for i, info in enumerate(todo):
            t0 = time.perf_counter()
            res = analyzer_result(info, ref_info, settings)
            if res is not None:
                said(i, res, time.perf_counter() - t0)
    rest = [i for i in range(len(todo)) if i not in done]
    if rest:
        prepared = reference.get() if ref_info is not None else None    # once, before any fork
        n = min(settings.workers or A.default_workers(), len(rest))
        if n > 1:
            # processes forked from this one: they inherit the prepared reference (the errors are
            # Python-bound: threads would share one core)
            global _FORKED
            _FORKED = (settings, ref_info, prepared)
            try:
                with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context('fork')) as ex:
                    for i, (res, dt) in zip(rest, ex.map(_analyze_forked, [todo[i] for i in rest])):
                        said(i, res, dt)
            finally:
                _FORKED = None
        else:
            for i in rest:
                said(i, *_analyze_one(todo[i], settings, ref_info, prepared))
    results = [done[i] for i in range(len(todo))]     # in the run order
    return results, ref_desc, group_ratios(results, settings.band)


#: (settings, clean run, prepared reference) of the running :func:`analyze`, for its forked workers
_FORKED = None


def _analyze_one(info, settings, ref_info, prepared):
    t0 = time.perf_counter()
    if ref_info is None:
        res = analyze_run(info, info.load('reference'), settings, workers=1)
    else:
        res = analyze_run(info, prepared, settings, ref_info, workers=1)
    return res, time.perf_counter() - t0


def _analyze_forked(info):
    return _analyze_one(info, *_FORKED)


# --- formatting ----------------------------------------------------------------------------------
def sig4(x):
    """Four significant digits, positional for 1e-5 <= |x| < 1e6 (like Tables IV/V), else exponent."""
    if x is None or not np.isfinite(x):
        return 'n/a'
    if x == 0:
        return '0'
    xr = float(f'{x:.3e}')  # rounded to 4 significant digits first (0.00099996 -> 0.001000)
    if not 1e-5 <= abs(xr) < 1e6:
        return f'{x:.3e}'
    decimals = 3 - math.floor(math.log10(abs(xr)))
    return f'{xr:.{max(decimals, 0)}f}'


def _md_table(header, rows):
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '|'.join('---' for _ in header) + '|']
    lines += ['| ' + ' | '.join(r) + ' |' for r in rows]
    return '\n'.join(lines)


def _fname(*parts):
    return '_'.join(''.join(ch if ch.isalnum() or ch in '-.' else '-' for ch in p) for p in parts)


def _lohi_names(channels):
    return [f'{c}_{e}' for c in channels for e in ('lo', 'hi')]


def _lohi_cells(lo, hi):
    """``<channel>_lo, <channel>_hi`` cells: empty where there is no interval (one seed)."""
    return ['' if not np.isfinite(x) else repr(float(x)) for pair in zip(lo, hi) for x in pair]


def _f3(x):
    return f'{x:.3f}'


def _ivl(lo, hi, fmt):
    """`` [lo, hi]`` after a table value when there is an interval, else nothing."""
    return f' [{fmt(lo)}, {fmt(hi)}]' if np.isfinite(lo) and np.isfinite(hi) else ''


def _adev_interval(runs_of_class):
    """(taus, mean, lo, hi) of the ADEV (T, 9) over the distinct runs of one class (the seeds); the
    first run's alone when there is one run or the tau grids differ."""
    r0 = runs_of_class[0]
    if len(runs_of_class) == 1 or any(r.adev.shape != r0.adev.shape or not np.array_equal(r.taus, r0.taus)
                                      for r in runs_of_class):
        nan = np.full_like(r0.adev, np.nan)
        return r0.taus, r0.adev, nan, nan
    stack = np.stack([r.adev for r in runs_of_class])            # (n, T, 9)
    m, lo, hi = MC.mean_interval(stack.reshape(stack.shape[0], -1))
    return r0.taus, *(x.reshape(r0.adev.shape) for x in (m, lo, hi))


def write_outputs(out, results, ref_desc, ratios, settings, progress=True):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sgrp = seed_groups(results)
    grp = {key: vs[0] for key, vs in sgrp.items()}
    n_seeds = max((len(vs) for vs in sgrp.values()), default=1)
    rstats = group_ratio_stats(results, settings.band)
    # RMSE over the distinct runs of a class (a shared clean or floor run counts once: no interval)
    # and the ADEV (mean and interval per tau over the seeds; one tau grid: the runs have one length)
    rmse_stats, adev_stats = {}, {}
    for key, vs in sgrp.items():
        distinct = {}
        for v in vs:
            for c, r in v.items():
                lst = distinct.setdefault(c, [])
                if all(q is not r for q in lst):
                    lst.append(r)
        rmse_stats[key] = {c: MC.mean_interval(np.vstack([r.rmse for r in lst])) for c, lst in distinct.items()}
        adev_stats[key] = {c: _adev_interval(lst) for c, lst in distinct.items()}
    headers = [f'{c} [{u}]' for c, u in zip(ne.CHANNELS, ne.UNITS)]
    files = {'report': 'report.md', 'rmse': 'rmse.csv', 'adev': 'adev.csv', 'ratios': 'ratios.csv',
             'summary': 'summary.json', 'figures': []}

    with open(out / 'rmse.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['grade', 'mode', 'filter_grade', 'error_class', 'matched', *CSV_CHANNELS,
                    *_lohi_names(CSV_CHANNELS)])
        for key, by_class in grp.items():
            for cls, r in by_class.items():
                m, lo, hi = rmse_stats[key][cls]
                w.writerow([*key, cls, r.coverage.matched,
                            *[repr(float(x)) for x in m], *_lohi_cells(lo, hi)])
    with open(out / 'adev.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['grade', 'mode', 'filter_grade', 'error_class', 'channel', 'unit', 'tau_s', 'adev',
                    'n_terms', 'adev_lo', 'adev_hi'])
        for key, by_class in grp.items():
            for cls, r in by_class.items():
                taus, m, lo, hi = adev_stats[key][cls]
                for c, (ch, unit) in enumerate(zip(ne.CHANNELS, ne.UNITS)):
                    for t, d, n, a, b in zip(taus, m[:, c], r.n_terms[:, c], lo[:, c], hi[:, c]):
                        w.writerow([*key, cls, ch, unit, repr(float(t)), repr(float(d)), int(n),
                                    *_lohi_cells([a], [b])])
    with open(out / 'ratios.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['grade', 'mode', 'filter_grade', 'error_class', 'band_lo_s', 'band_hi_s', *ne.CHANNELS,
                    *_lohi_names(ne.CHANNELS)])
        for key, rat in ratios.items():
            for cls, (r, _n) in rat.items():
                _m, _k, lo, hi = rstats[key][cls]
                w.writerow([*key, cls, settings.band[0], settings.band[1],
                            *[repr(float(x)) for x in r], *_lohi_cells(lo, hi)])

    bstats = group_budget_stats(results, settings.band)
    budgets = {key: ({s: m for s, (m, _lo, _hi) in sh.items()}, {c: m for c, (m, _l, _h) in mv.items()})
               for key, (sh, _var, mv) in bstats.items()}
    files['budget'] = 'budget.csv'
    with open(out / 'budget.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['grade', 'mode', 'channel', 'source', 'share_pct', 'lo_pct', 'hi_pct'])
        for key, (shares, _var, _mv) in bstats.items():
            for c, ch in enumerate(ne.CHANNELS):
                for src, (v, lo, hi) in shares.items():
                    w.writerow([key[0], key[1], ch, src, *[('' if not np.isfinite(x[c]) else f'{float(x[c]):.3f}')
                                                           for x in (v, lo, hi)]])

    figs = {}
    if settings.figures:
        from . import plots
        jobs = []
        for key, by_class in grp.items():
            for gname, idx in ne.GROUPS.items():
                name = _stem('adev', key, gname) + '.png'
                st = adev_stats[key]
                curves = {cls: (st[cls][0], st[cls][1][:, list(idx)]) for cls in by_class}
                bands = ({cls: (st[cls][2][:, list(idx)], st[cls][3][:, list(idx)]) for cls in by_class}
                         if n_seeds > 1 else None)
                jobs.append((plots.adev_figure, (out / name, f'ADEV of the {gname} errors, {_title(key)}'
                                                 + (f' (mean of {n_seeds} seeds, 95 % interval shaded)'
                                                    if n_seeds > 1 else ''),
                                                 curves, [ne.LABELS[i] for i in idx], ne.UNITS[idx[0]],
                                                 settings.band, bands)))
                figs.setdefault(key, []).append(name)
            if ratios.get(key):
                name = _stem('ratio', key) + '.png'
                jobs.append((plots.ratio_figure, (out / name,
                                                  f'Impact ratio eq. (20), {settings.band[0]:g}-{settings.band[1]:g} '
                                                  f's, {_title(key)}',
                                                  {c: v[0] for c, v in ratios[key].items()}, ne.CHANNELS,
                                                  ({c: (v[2], v[3]) for c, v in rstats[key].items()}
                                                   if n_seeds > 1 else None))))
                figs[key].append(name)
            if key in budgets:
                name = _stem('budget', key) + '.png'
                jobs.append((plots.budget_figure, (out / name,
                                                   f'Short-term error budget (band-mean ADEV², '
                                                   f'{settings.band[0]:g}-{settings.band[1]:g} s), {_title(key)}',
                                                   budgets[key][0], ne.CHANNELS,
                                                   ({s_: (lo, hi) for s_, (_m, lo, hi) in bstats[key][0].items()}
                                                    if n_seeds > 1 else None))))
                figs[key].append(name)
        t = time.perf_counter()
        workers = settings.workers or A.default_workers()
        plots.render(jobs, workers)
        _say(progress, f'[{PROG}] {len(jobs)} figures written ({time.perf_counter() - t:.1f} s, '
                       f'{min(workers, len(jobs))} processes)')
        files['figures'] = [n for v in figs.values() for n in v]

    md = ['# Relative-accuracy report', '']
    if n_seeds > 1:
        md += [f'**Monte Carlo: {n_seeds} graft seeds** per class chain (the clean and floor runs once: they '
               'draw nothing).  Every ratio, RMSE and budget share is the mean over the seeds of the '
               'per-seed value (the ratio of seed k against the `all` run of seed k; the budget of seed k '
               'from the shared floor and the classes of seed k), with a 95 % interval of the mean, '
               'mean ± t(0.975, n-1)·s/√n (Student t, n-1 degrees of freedom; `_lo`/`_hi` columns of '
               'ratios.csv and rmse.csv, `lo_pct`/`hi_pct` of budget.csv, [lo, hi] in the tables, error '
               'bars in the ratio and budget figures).  ADEV figures and adev.csv: the mean ADEV over the seeds '
               'at each τ, its interval shaded (`adev_lo`/`adev_hi`).', '']
    if budgets:
        md += ['## What limits the short-term accuracy', '',
               *headline_lines(budgets), '',
               f'Shares of the band-mean ADEV² ({settings.band[0]:g}-{settings.band[1]:g} s, the eq. (20) '
               'grid) of all errors: the GNSS floor (nothing grafted, the grade\'s filter), each class\'s '
               'excess over the floor, the interaction residual (`budget.csv`, budget figures; '
               'docs/experiment.md).', '']
        if n_seeds == 1:
            md += ['**One random draw per class** (one graft seed): these shares and every ratio below carry '
                   'no interval.  Between draws the shares of the smaller sources and the residual move by '
                   'several percentage points (tactical forward heading: residual from -37 % to +53 % over '
                   'seeds 1-6 on the demo drive); run with `--seeds 10` for 95 % intervals before acting '
                   'on a difference.', '']
    incomplete = [r.info for r in results if is_incomplete(r.info)]
    ref_incomplete = ref_desc.endswith(INCOMPLETE_MARK)
    if incomplete or ref_incomplete:
        md += ['**Incomplete runs** (run.json `complete: false`: the recording was interrupted, the run '
               'holds only part of the solution; reported with `--allow-incomplete`): '
               + ', '.join(f'`{i.path.name}`' for i in incomplete)
               + (('; ' if incomplete else '') + 'the clean reference run' if ref_incomplete else ''), '']
    md += [f'- runs: {len(results)}; reference: {ref_desc}',
          f'- errors: solution - reference at matching stamps (tolerance {settings.tolerance_ns} ns), '
          "in the reference point's local NED frame; attitude as Euler differences, wrapped to ±180°",
          f'- ADEV: overlapping (allantools oadev, engine `{settings.engine}`), tau grid '
          f'`{settings.grid}`{f" ({settings.per_decade}/decade)" if settings.grid == "decade" else ""}'
          f' from one sample to N/{settings.min_clusters}; NaN samples and unmatched stamps excluded',
          f'- impact ratio eq. (20): mean of ADEV_one/ADEV_all over the grid taus in '
          f'{settings.band[0]:g}-{settings.band[1]:g} s; the closer to 1, the larger the impact', '']
    for key, by_class in grp.items():
        rates = sorted({r.info.rate_hz for r in by_class.values()})
        span = max((r.coverage.last_ns - r.coverage.first_ns) / 1e9 for r in by_class.values())
        md += [f'## {_title(key)}', '',
               f'Filter tuning: {key[2]} grade; rate {", ".join(f"{x:g}" for x in rates)} Hz; '
               f'compared span up to {span:.1f} s.', '',
               '### RMSE of the navigation errors (eq. 1)', '']
        md.append(_md_table(['class', *headers],
                            [[cls, *[sig4(x) + _ivl(lo[j], hi[j], sig4) for j, x in enumerate(m)]]
                             for cls, (m, lo, hi) in ((c, rmse_stats[key][c]) for c in by_class)]))
        md.append('')
        if key in ratios:
            md += [f'### Impact ratio, eq. (20), {settings.band[0]:g}-{settings.band[1]:g} s '
                   '(ADEV_class / ADEV_all)', '']
            md.append(_md_table(['class', *ne.CHANNELS],
                                [[cls, *[('n/a' if not np.isfinite(x) else f'{x:.3f}')
                                         + _ivl(rstats[key][cls][2][j], rstats[key][cls][3][j], _f3)
                                         for j, x in enumerate(r)]]
                                 for cls, (r, _n) in ratios[key].items()]))
            md.append('')
        else:
            md += ['No `all` run for this grade and mode: no impact ratios.', '']
        if key in budgets:
            shares = budgets[key][0]
            md += ['### Error budget: share of the band-mean ADEV² of all errors [%]', '']
            md.append(_md_table(['source', *ne.CHANNELS],
                                [[B.SOURCE_WORDS[src] if src in ('floor', 'residual') else src,
                                  *[('n/a' if not np.isfinite(x) else f'{x:.1f}') for x in v]]
                                 for src, v in shares.items()]))
            md.append('')
        md += ['### Coverage', '']
        md.append(_md_table(['class', 'run', 'matched', 'unmatched sol/ref', 'duplicates sol/ref',
                             'NaN values excluded', 'grid gaps'],
                            [[cls, f'`{r.info.path.name}`', str(r.coverage.matched),
                              f'{r.coverage.solution_unmatched}/{r.coverage.reference_unmatched}',
                              f'{r.coverage.solution_duplicates}/{r.coverage.reference_duplicates}',
                              str(int(r.n_nan.sum())), str(r.n_gap_rows)]
                             for cls, r in by_class.items()]))
        md.append('')
        for name in figs.get(key, []):
            md += [f'![{name}]({name})', '']
    (out / 'report.md').write_text('\n'.join(md))

    summary = {
        'settings': {**dataclasses.asdict(settings), 'band': list(settings.band)},
        'reference': ref_desc,
        'channels': list(ne.CHANNELS), 'units': list(ne.UNITS),
        'runs': [{'path': str(r.info.path), 'grade': r.info.grade, 'filter_grade': r.info.filter_grade,
                  'error_class': r.info.error_class, 'mode': r.info.mode, 'rate_hz': r.info.rate_hz,
                  'coverage': r.coverage.as_dict(), 'nan_values_excluded': r.n_nan.tolist(),
                  'grid_gap_rows': r.n_gap_rows, 'rmse': r.rmse.tolist(), 'rmse_samples': r.n_used.tolist(),
                  'taus_s': r.taus.tolist(), 'adev': r.adev.T.tolist()}
                 for by_class in grp.values() for r in by_class.values()],
        'seeds': n_seeds,
        'ratios': [{'grade': key[0], 'mode': key[1], 'filter_grade': key[2], 'error_class': cls,
                    'ratio': r.tolist(), 'band_points': n.tolist(),
                    'ratio_lo': rstats[key][cls][2].tolist(), 'ratio_hi': rstats[key][cls][3].tolist()}
                   for key, rat in ratios.items() for cls, (r, n) in rat.items()],
        'rmse': [{'grade': key[0], 'mode': key[1], 'filter_grade': key[2], 'error_class': cls,
                  'rmse': m.tolist(), 'rmse_lo': lo.tolist(), 'rmse_hi': hi.tolist()}
                 for key, st in rmse_stats.items() for cls, (m, lo, hi) in st.items()],
        'budget': [{'grade': key[0], 'mode': key[1], 'filter_grade': key[2], 'source': src,
                    'share_pct': v.tolist(), 'lo_pct': lo.tolist(), 'hi_pct': hi.tolist()}
                   for key, (shares, _v, _mv) in bstats.items() for src, (v, lo, hi) in shares.items()],
        'files': files,
    }
    (out / 'summary.json').write_text(json.dumps(_jsonable(summary), indent=1) + '\n')
    return out


def _jsonable(o):
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def default_out(paths):
    """``report`` inside the deepest directory common to the inputs' parents (or the input itself
    if it is a single experiment directory)."""
    ps = [Path(p).resolve() for p in paths]
    if len(ps) == 1 and not (ps[0] / 'run.json').is_file():
        return ps[0] / 'report'
    parents = [p.parent if (p / 'run.json').is_file() else p for p in ps]
    return Path(os.path.commonpath([str(p) for p in parents])) / 'report'


def build_parser():
    p = argparse.ArgumentParser(
        prog=PROG,
        description='Combine the runs of a relacc experiment (classes x grades x forward/smoothed) '
                    'into report.md (RMSE tables like Tables IV/V, eq. 20 impact ratios like Figs. 8-12, '
                    'ADEV figures like Figs. 7/9), rmse.csv, adev.csv, ratios.csv and summary.json.',
        epilog='RUN_DIR is a run directory (with run.json) or a directory holding run directories. '
               'Exit status: 0 ok, 2 bad input (one-line message), 1 internal error, 130 interrupted.')
    p.add_argument('runs', nargs='+', metavar='RUN_DIR', help='run or experiment directories')
    p.add_argument('-o', '--out', help='output directory (default: report/ inside the directory common '
                                       'to the inputs)')
    p.add_argument('--reference', choices=REFERENCES, default='clean',
                   help="errors against the smoothed clean run (none, navigation filter; the paper's "
                        "definition; default) or against each run's bag reference")
    p.add_argument('--clean-run', metavar='DIR', help='the clean reference run (default: the unique '
                   'none/navigation/smoothed run among the inputs)')
    p.add_argument('--grid', choices=A.GRIDS, default='octave',
                   help='tau grid: octave (1, 2, 4, ... samples; default) or decade (denser)')
    p.add_argument('--per-decade', type=int, default=10, help='points per decade for --grid decade '
                   '(default 10)')
    p.add_argument('--min-clusters', type=int, default=A.DEFAULT_MIN_CLUSTERS,
                   help='longest tau = N / this (default %(default)s)')
    p.add_argument('--band', nargs=2, type=float, default=list(A.DEFAULT_BAND), metavar=('LO', 'HI'),
                   help='short-term band of eq. (20) [s] (default 0.005 1)')
    p.add_argument('--tolerance-ns', type=int, default=0,
                   help='stamp matching tolerance [ns] (default 0: exact match)')
    p.add_argument('--adev-engine', choices=A.ENGINES, default='allantools',
                   help='allantools (default) or numba (same estimator, faster)')
    p.add_argument('--jobs', type=int, default=0, metavar='N',
                   help='runs analysed in parallel processes (default 0 = the usable CPUs; the numbers '
                        'do not depend on it)')
    p.add_argument('--recompute', action='store_true',
                   help="compute every run's errors and ADEV, also those its analyzer computed already "
                        'against this clean run (the same numbers; default: read from run.json and adev.json)')
    p.add_argument('--allow-incomplete', action='store_true',
                   help='report runs whose run.json says complete: false (interrupted recordings; default: '
                        'refused), with a warning and a list in report.md')
    p.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    p.add_argument('-q', '--quiet', action='store_true', help='no progress output')
    p.add_argument('--debug', action='store_true', help='show tracebacks of unexpected errors')
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    settings = Settings(reference=args.reference, clean_run=args.clean_run, grid=args.grid,
                        per_decade=args.per_decade, min_clusters=args.min_clusters,
                        band=tuple(args.band), tolerance_ns=args.tolerance_ns,
                        engine=args.adev_engine, figures=not args.no_figures,
                        workers=max(0, args.jobs), allow_incomplete=args.allow_incomplete)
    progress = not args.quiet
    try:
        A.band_mask([1.0], settings.band)  # validates the band before any work
        t0 = time.perf_counter()
        results, ref_desc, ratios = analyze(args.runs, settings, progress, reuse=not args.recompute)
        out = write_outputs(args.out or default_out(args.runs), results, ref_desc, ratios, settings,
                            progress)
        _say(progress, f'[{PROG}] wrote {out / "report.md"} ({time.perf_counter() - t0:.1f} s)')
        return 0
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    except (ReportError, RunFormatError, ne.NavErrorsError, A.AdevError, OSError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except Exception as exc:  # unexpected: still one line unless --debug
        if args.debug:
            raise
        print(f'{PROG}: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the '
              'traceback)', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
