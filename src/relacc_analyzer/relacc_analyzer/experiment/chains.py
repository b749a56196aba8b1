"""The run matrix: the chains, their seeds, what the bag holds and every node's parameters.

One *chain* = one error class of one grade: ``player_node`` -> ``graft_node`` (class, grade, seed)
-> ``ekf_node`` (the filter grade's full model, forward filter + RTS smoother) ->
``analyzer_node`` (forward and smoothed run directories).  The *floor* chain of a grade
(``<grade>-floor``) grafts nothing (class ``none``, seed null) and filters with that grade's model:
the error the GNSS and the filter leave with a perfect IMU."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from gnss_ins_ekf import contract

from ..runs import FLOOR
from .errors import ExperimentError

#: the summary file each node writes at exit into the chain's log directory (the counts)
SUMMARY_FILES = {'player': 'player.summary.json', 'graft': 'graft.summary.json',
                 'ekf': 'ekf.summary.json'}


@dataclasses.dataclass
class Chain:
    index: int
    error_class: str
    grade: str             # label written into the run directories (the grade's name)
    grade_spec: str        # what the graft node loads (name or file)
    filter_grade: str      # label of the filter grade
    filter_spec: str       # what the EKF loads
    seed: int | None       # seed of the injected errors (None for the clean and floor chains)
    graft_seed: int
    seed_index: int = 0    # Monte Carlo replicate k (seed = base seed + k); 0 for the clean and floor chains

    @property
    def run_suffix(self):
        """Appended to the chain's and its run directories' names: ``-s<k>`` for replicate k > 0
        (k = 0 keeps the single-seed names)."""
        return f'-s{self.seed_index}' if self.seed_index else ''

    @property
    def name(self):
        return f'{self.grade}-{self.error_class}{self.run_suffix}'

    @property
    def graft_class(self):
        """The class the graft node injects: ``none`` for the floor chain (its run label is
        ``floor``), else the chain's class."""
        return 'none' if self.error_class == FLOOR else self.error_class


def chain_seed(cfg, grade_index, seed_index=0):
    """The seed of every class of grade number ``grade_index`` in Monte Carlo replicate
    ``seed_index`` (k = 0 .. seeds-1): base seed + k (+ 1000 grade_index with ``per_grade``); see
    :mod:`relacc_analyzer.experiment`."""
    if cfg['seed_policy'] == 'common':
        return cfg['seed'] + seed_index
    return cfg['seed'] + 1000 * grade_index + seed_index


def plan_chains(cfg):
    from gnss_ins_ekf.grades import load_grade
    chains = []
    ref = cfg['reference_grade']
    ref_label = load_grade(ref).name
    if cfg['include_clean']:
        chains.append(Chain(0, 'none', ref_label, ref, ref_label, ref, None, cfg['seed']))
    for k, g in enumerate(cfg['grades']):
        label = load_grade(g).name
        seed = chain_seed(cfg, k)
        for i in range(cfg.get('seeds', 1)):
            si = chain_seed(cfg, k, i)
            for c in cfg['classes']:
                chains.append(Chain(len(chains), c, label, g, label, g, si, si, i))
        if cfg.get('include_floor', True):
            # draws nothing (class none): seed null like the clean chain; the graft seed is unused
            chains.append(Chain(len(chains), FLOOR, label, g, label, g, None, seed))
    names = [c.name for c in chains]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ExperimentError(f'two grades share the name {dup[0].split("-")[0]!r}: run directories '
                              'would collide')
    return chains


def plan(bag, player_cfg, keep_stamps=False):
    """``graft_imu.playback.plan_playback`` of the bag with the experiment's player settings."""
    from graft_imu.bagio import BagReader
    from graft_imu.playback import plan_playback
    p = {k: v for k, v in player_cfg.items() if k in ('rate', 'start', 'end', 'imu_topic', 'gnss_topic',
                                                        'reference_topic')}
    p['bag'] = str(bag)
    with BagReader(bag) as reader:
        return plan_playback(reader, p, keep_stamps=keep_stamps)


def bag_facts(bag, player_cfg):
    """What the experiment needs to know of the bag, checked before any process starts: topics, IMU
    count and rate, whether it has a reference; the player's own planning (same errors as the node);
    the header stamps of the IMU (``_imu_ns``) and GNSS (``_fix_ns``) messages in the window; what
    is wrong with the bag but does not stop a run (``_data_quality``: ``[{kind, detail}]``, e.g.
    ``truncated``)."""
    import numpy as np
    from graft_imu.bagio import BagError
    from graft_imu.playback import PlanError
    try:
        pl = plan(bag, player_cfg, keep_stamps=True)
    except (BagError, PlanError) as exc:
        raise ExperimentError(str(exc)) from None
    imu = pl.roles['imu']
    n_imu = pl.counts[imu]
    imu_ns = pl.stamps.get(imu, np.zeros(0, np.int64))      # the pre-pass's header stamps
    fix_ns = pl.stamps.get(pl.roles['gnss'], np.zeros(0, np.int64)).tolist() if pl.roles['gnss'] else []
    pl.stamps = None
    quality = [{'kind': 'truncated', 'detail': pl.truncation}] if pl.truncation else []
    span = (pl.last_ns - pl.first_ns) / 1e9 if pl.first_ns is not None else 0.0
    return {'bag': str(bag), '_plan': pl, '_fix_ns': fix_ns, '_imu_ns': imu_ns, '_data_quality': quality,
            'roles': pl.roles, 'counts': pl.counts,
            'imu_count': n_imu,
            'gnss_count': pl.counts.get(pl.roles['gnss'], 0) if pl.roles['gnss'] else 0,
            'reference_count': pl.counts.get(pl.roles['reference'], 0) if pl.roles['reference'] else 0,
            'duration_s': span, 'imu_rate_hz': (n_imu - 1) / span if span > 0 else 0.0,
            'datum_deg': list(pl.datum), 'datum_source': pl.datum_source}


def use_bag_reference(cfg, facts):
    """Whether a chain's analyzer reads the bag's reference topic: ``analyzer.reference`` bag,
    auto (when the bag has one) or clean (then only the clean chain, when the bag has one: its errors
    against the bag's own reference)."""
    ref = cfg['analyzer'].get('reference', 'auto')
    if ref in ('auto', 'clean'):
        return facts['reference_count'] > 0
    if ref == 'bag' and not facts['reference_count']:
        raise ExperimentError(f'{facts["bag"]}: analyzer.reference bag, but the bag has no reference '
                              'topic (nav_msgs/Odometry in map)')
    return ref == 'bag'



def clean_run_dir(cfg, runs_dir):
    """The clean chain's smoothed run directory: the paper's reference of every other run."""
    from gnss_ins_ekf.grades import load_grade
    from ..runs import run_name
    return Path(runs_dir) / run_name(load_grade(cfg['reference_grade']).name, 'none', 'smoothed')


def needs_clean_first(cfg):
    """The class and floor chains read what the clean chain wrote (its smoothed run: the analyzers'
    reference; its GNSS decisions: the EKFs'): it runs first."""
    return cfg['include_clean'] and (cfg['analyzer'].get('reference') == 'clean'
                                     or cfg.get('gnss_decisions') == 'shared')


def shares_gnss_decisions(cfg):
    return cfg['include_clean'] and cfg.get('gnss_decisions') == 'shared'


#: the file the clean chain's EKF writes its decision on every fix into (its log directory)
DECISIONS_FILE = 'gnss_decisions.json'


def clean_chain_name(cfg):
    from gnss_ins_ekf.grades import load_grade
    return f'{load_grade(cfg["reference_grade"]).name}-none'


def records(record, seed_index):
    """Whether a run of Monte Carlo replicate ``seed_index`` gets an MCAP file (``analyzer.record``)."""
    return record == 'all' or record == 'first_seed' and seed_index == 0


def analyzer_params(chain, cfg, facts, runs_dir):
    """analyzer_node parameters of a chain.  ``analyzer.reference`` clean (default): the clean chain
    records against the bag's reference (if any), every other chain against the clean chain's
    smoothed run (``reference:=run``, the paper's reference), so that each MCAP file holds the error
    the chain's class causes; bag / auto / none as the node's ``reference``.  ``analyzer.record``
    (:func:`records`) first_seed (default): no MCAP file for Monte Carlo replicates k > 0 (their run
    directories only); all: every run; none: no run."""
    an = cfg['analyzer']
    bag_ref = use_bag_reference(cfg, facts)
    p = {'error_class': chain.error_class, 'grade': chain.grade, 'filter_grade': chain.filter_grade,
         'seed': -1 if chain.seed is None else int(chain.seed), 'source_bag': str(Path(facts['bag']).resolve()),
         'run_suffix': chain.run_suffix,
         'output_dir': str(runs_dir), 'overwrite': False,
         'solution_topics': [contract.EKF_ODOMETRY, contract.EKF_SMOOTHED],
         'solution_modes': ['forward', 'smoothed'],
         'reference': 'bag' if bag_ref else 'none', 'reference_topic': contract.REFERENCE_ODOMETRY,
         'record': records(an.get('record', 'first_seed'), chain.seed_index),
         'compression': an.get('compression', 'zstd'), 'adev_engine': an.get('adev_engine', 'numba')}
    if cfg['include_clean'] and an.get('reference') == 'clean' and chain.error_class != 'none':
        p.update(reference='run', reference_run=str(clean_run_dir(cfg, runs_dir).resolve()))
    for k, v in an.items():
        if k not in ('reference', 'record') and k not in p:
            p[k] = v
    return p


def node_params(chain, cfg, facts, runs_dir, log_dir):
    """``{node: ({parameter: value}, [remap 'from:=to', ...])}`` of one chain; the player, graft
    and EKF write their counts into ``log_dir`` (:data:`SUMMARY_FILES`)."""
    pc = cfg['player']
    roles = facts['roles']
    player = {'bag': str(Path(facts['bag']).resolve()), 'rate': float(pc['rate']),
              'start': float(pc['start']), 'end': float(pc['end']),
              'imu_topic': roles['imu'], 'gnss_topic': roles['gnss'] or 'none',
              'reference_topic': roles['reference'] or 'none', 'progress_period': 5.0,
              'summary_file': str(Path(log_dir) / SUMMARY_FILES['player'])}
    graft = {'error_class': chain.graft_class, 'grade': '' if chain.graft_class == 'none' else chain.grade_spec,
             'seed': int(chain.graft_seed), 'correlation_time': float(cfg['correlation_time']),
             'nominal_rate': float(cfg['graft'].get('nominal_rate', 0.0)),
             'input_topic': contract.IMU_REFERENCE, 'output_topic': contract.IMU_GRAFTED,
             'summary_file': str(Path(log_dir) / SUMMARY_FILES['graft'])}
    ekf = ekf_params(chain, cfg, facts, log_dir)
    analyzer = analyzer_params(chain, cfg, facts, runs_dir)
    # the EKF (always) and the analyzer (unless given a datum) read the latched /datum; the analyzer
    # reads no GNSS or reference, so the player must wait for its /datum reader too: seen on a 60-s
    # bag, the player done 1.5 s after start and the analyzer waiting for the datum until killed
    player['min_subscribers_datum'] = 1 if analyzer.get('datum') else 2
    # the reference topic has up to two readers: the EKF (init reference) and the analyzer
    # (reference:=bag); the player must wait for both, else the later one misses the stream (seen
    # under load: the EKF matched, the player started, the clean chain's analyzer got 0 of 6000)
    if facts['reference_count']:
        player['min_subscribers_reference'] = int(ekf[0].get('init') == 'reference') + int(analyzer['reference'] == 'bag')
    return {'player': (player, []), 'graft': (graft, []), 'ekf': ekf, 'analyzer': (analyzer, [])}


def nominal_rate(facts):
    """The bag's IMU rate [Hz], snapped to an integer when within 1e-3 relative."""
    r = facts['imu_rate_hz']
    return float(round(r)) if r > 0 and abs(r - round(r)) <= 1e-3 * r else float(r)


def ekf_params(chain, cfg, facts, log_dir):
    """ekf_node parameters of a chain (the node's parameter file, and what batch mode checks with
    the node's own ``check_params``): the filter grade, smoothing on, ``imu_rate`` = the bag's IMU
    rate, ``correlation_time`` = the grafted errors' (the filter models what was injected) and
    ``init`` = ``reference`` when the bag has a reference (else ``parameters`` when
    ``init_position`` is given, else ``auto_level``) unless set in ``ekf:``, the user's ``ekf:``
    overrides, and the summary file the counts are read from.  The input topic
    ``contract.IMU_GRAFTED`` is the node's default."""
    p = {'grade': chain.filter_spec, 'smooth': True, 'imu_rate': nominal_rate(facts), 'publish_fix': False,
         'correlation_time': float(cfg['correlation_time'])}
    p.update(cfg['ekf'])
    if p.get('lever_arm') in (None, []):
        p.pop('lever_arm', None)        # unset: the node's default, the bag's /tf_static (batch: the same)
    p['grade'] = chain.filter_spec
    p['smooth'] = True
    if p.get('init', 'auto') == 'auto':
        p['init'] = ('reference' if facts['reference_count'] else
                     'parameters' if p.get('init_position') else 'auto_level')
    p['summary_file'] = str(Path(log_dir) / SUMMARY_FILES['ekf'])
    if shares_gnss_decisions(cfg):
        if chain.error_class == 'none':
            p['gnss_decisions_out'] = str(Path(log_dir) / DECISIONS_FILE)
        else:
            p['gnss_decisions_in'] = str(Path(log_dir).parent / clean_chain_name(cfg) / DECISIONS_FILE)
    return p, []
