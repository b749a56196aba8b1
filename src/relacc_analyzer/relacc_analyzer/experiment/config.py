"""The experiment's configuration: defaults, the YAML file, its checks."""
from __future__ import annotations

import copy
from pathlib import Path

import yaml

from gnss_ins_ekf.params import ConfigError, unknown_keys

from .errors import ExperimentError

SINGLE_CLASSES = ('abias', 'asf', 'awn', 'gbias', 'gsf', 'gwn', 'all')
SEED_POLICIES = ('common', 'per_grade')
RECORD_CHOICES = ('first_seed', 'all', 'none')   # analyzer.record: which runs get an MCAP file

#: the configuration keys and their defaults (config/experiment.yaml documents each)
DEFAULTS = {
    'grades': ['tactical', 'mems'],
    'classes': list(SINGLE_CLASSES),
    'reference_grade': 'navigation',
    'include_clean': True,
    'include_floor': True,
    'gnss_decisions': 'shared',
    'seed': 1,
    'seed_policy': 'common',
    'seeds': 1,
    'correlation_time': 0.0,
    'jobs': 0,
    'results_dir': 'results',
    'domains': [120, 230],
    'run_timeout': 0.0,
    'finish_timeout': 0.0,
    'stop_grace': 3.0,
    'player': {'rate': 0.0, 'start': 0.0, 'end': 0.0, 'imu_topic': '', 'gnss_topic': '',
               'reference_topic': ''},
    'graft': {'nominal_rate': 0.0},
    'ekf': {},
    'analyzer': {'reference': 'clean', 'record': 'first_seed', 'compression': 'zstd', 'adev_engine': 'numba'},
    'report': {'band': [0.005, 1.0], 'grid': 'octave', 'engine': 'numba', 'figures': True},
}


#: node parameters the experiment sets per chain (its grades, seeds, topics, files): not configurable
EXPERIMENT_SET = {
    'ekf': ('grade', 'grade_file', 'smooth', 'summary_file'),
    'analyzer': ('error_class', 'grade', 'filter_grade', 'seed', 'source_bag', 'run_suffix', 'output_dir',
                 'overwrite', 'solution_topics', 'solution_modes', 'reference_topic', 'reference_run'),
}


def section_keys(section):
    """The valid keys of a configuration section: ``ekf`` the ekf_node parameters, ``analyzer`` the
    analyzer_node parameters and ``reference``, the others those of :data:`DEFAULTS`; minus
    :data:`EXPERIMENT_SET`."""
    if section == 'ekf':
        from gnss_ins_ekf.ekf_params import PARAMS
        keys = set(PARAMS)
    elif section == 'analyzer':
        from ..analysis import PARAMS
        keys = set(PARAMS) | {'reference'}
    else:
        keys = set(DEFAULTS[section])
    return keys - set(EXPERIMENT_SET.get(section, ()))


def _merge(base, over, where):
    out = copy.deepcopy(base)
    bad = unknown_keys(over or {}, base)
    if bad:
        raise ExperimentError(f'{where}: {bad}')
    for k, v in (over or {}).items():
        if isinstance(base[k], dict):
            if not isinstance(v, dict):
                raise ExperimentError(f'{where}: {k} must be a mapping, got {v!r}')
            taken = [x for x in v if x in EXPERIMENT_SET.get(k, ())]
            if taken:
                raise ExperimentError(f'{where}: {k}.{taken[0]} is set by the experiment for every chain '
                                      '(grades, reference_grade, seeds, results directory); remove it')
            bad = unknown_keys(v, section_keys(k), prefix=f'{k}.')
            if bad:
                raise ExperimentError(f'{where}: {bad}')
            sub = dict(base[k])
            sub.update(v)
            out[k] = sub
        else:
            out[k] = v
    return out


def load_config(path=None, overrides=None):
    """DEFAULTS <- the YAML file ``path`` (top-level mapping, or under ``experiment:``) <- overrides."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        try:
            doc = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
        except OSError as exc:
            raise ExperimentError(f'{path}: cannot read the configuration ({exc.strerror})') from None
        except UnicodeDecodeError as exc:
            raise ExperimentError(f'{path}: not a text (UTF-8) file: byte {exc.start} is '
                                  f'{exc.object[exc.start:exc.start + 1]!r}; expected a YAML '
                                  'configuration') from None
        except yaml.YAMLError as exc:
            raise ExperimentError(f'{path}: invalid YAML ({" ".join(str(exc).split())})') from None
        if doc is None:
            doc = {}
        if isinstance(doc, dict) and set(doc) == {'experiment'}:
            doc = doc['experiment']
        if not isinstance(doc, dict):
            raise ExperimentError(f'{path}: expected a mapping of configuration keys')
        cfg = _merge(cfg, doc, str(path))
    cfg = _merge(cfg, overrides or {}, 'command line')
    return validate_config(cfg, str(path or 'configuration'))


def validate_config(cfg, where):
    from graft_imu.errors import ERROR_CLASSES
    from gnss_ins_ekf.grades import GradeError, load_grade

    def bad(msg):
        raise ExperimentError(f'{where}: {msg}')
    if not isinstance(cfg['grades'], list) or not all(isinstance(g, str) and g for g in cfg['grades']):
        bad(f'grades must be a list of grade names or grade-file paths, got {cfg["grades"]!r}')
    for g in cfg['grades'] + [cfg['reference_grade']]:
        try:
            load_grade(g)
        except GradeError as exc:
            bad(f'grade {g!r}: {exc}')
    if not isinstance(cfg['classes'], list) or not cfg['classes']:
        bad(f'classes must be a non-empty list, got {cfg["classes"]!r}')
    for c in cfg['classes']:
        if c not in ERROR_CLASSES or c == 'none':
            bad(f'class {c!r} is not one of {", ".join(SINGLE_CLASSES)} (the clean run is include_clean)')
    if len(set(cfg['classes'])) != len(cfg['classes']):
        bad(f'classes lists a class twice: {cfg["classes"]}')
    if len(set(cfg['grades'])) != len(cfg['grades']):
        bad(f'grades lists a grade twice: {cfg["grades"]}')
    s = cfg['seed']
    if isinstance(s, bool) or not isinstance(s, int) or s < 0:
        bad(f'seed must be an integer >= 0, got {s!r}')
    n = cfg['seeds']
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1000:
        bad(f'seeds must be an integer 1-1000 (Monte Carlo seeds per class chain; per_grade offsets '
            f'are 1000 apart), got {n!r}')
    if cfg['seed_policy'] not in SEED_POLICIES:
        bad(f'seed_policy {cfg["seed_policy"]!r} is not one of {", ".join(SEED_POLICIES)}')
    j = cfg['jobs']
    if isinstance(j, bool) or not isinstance(j, int) or j < 0:
        bad(f'jobs must be an integer >= 0 (0 = number of CPU cores), got {j!r}')
    d = cfg['domains']
    if not (isinstance(d, list) and len(d) == 2 and all(isinstance(x, int) for x in d)
            and 0 <= d[0] <= d[1] <= 232):
        bad(f'domains must be [first, last] ROS_DOMAIN_IDs within 0-232, got {d!r}')
    for k in ('run_timeout', 'finish_timeout', 'stop_grace', 'correlation_time'):
        v = cfg[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v >= 0):
            bad(f'{k} must be a number >= 0, got {v!r}')
        cfg[k] = float(v)
    for k in ('include_clean', 'include_floor'):
        if not isinstance(cfg[k], bool):
            bad(f'{k} must be true or false, got {cfg[k]!r}')
    if not isinstance(cfg['ekf'], dict):
        bad(f'ekf must be a mapping of ekf_node parameters, got {cfg["ekf"]!r}')
    from gnss_ins_ekf.ekf_params import check_params
    try:    # the node's own check (the chains repeat it with their grades and the bag's rate)
        check_params({**cfg['ekf'], 'grade': cfg['reference_grade']})
    except ConfigError as exc:
        bad(f'ekf: {exc}')
    for k in ('rate', 'start', 'end'):
        v = cfg['player'][k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v >= 0):
            bad(f'player.{k} must be a number >= 0, got {v!r}')
        cfg['player'][k] = float(v)
    if cfg['gnss_decisions'] not in ('shared', 'own'):
        bad(f'gnss_decisions {cfg["gnss_decisions"]!r} is not one of shared, own')
    ref = cfg['analyzer'].get('reference', 'auto')
    if ref not in ('clean', 'auto', 'bag', 'none'):
        bad(f'analyzer.reference {ref!r} is not one of clean, auto, bag, none')
    if cfg['analyzer'].get('record', 'first_seed') not in RECORD_CHOICES:
        bad(f'analyzer.record {cfg["analyzer"].get("record")!r} is not one of {", ".join(RECORD_CHOICES)}')
    rep = cfg['report']
    band = rep.get('band')
    if not (isinstance(band, list) and len(band) == 2 and all(isinstance(x, (int, float)) for x in band)
            and 0 < band[0] <= band[1]):
        bad(f'report.band must be [lo, hi] seconds with 0 < lo <= hi, got {band!r}')
    if rep.get('engine') not in ('allantools', 'numba'):
        bad(f'report.engine {rep.get("engine")!r} is not one of allantools, numba')
    if rep.get('grid') not in ('octave', 'decade'):
        bad(f'report.grid {rep.get("grid")!r} is not one of octave, decade')
    return cfg
