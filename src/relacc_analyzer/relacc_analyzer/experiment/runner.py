"""The whole experiment on one bag: the chains through the ROS nodes (:mod:`.ros_runner`) or in
batch (:mod:`relacc_analyzer.batch`), then the report with the paper check, all in ``run.json``."""
from __future__ import annotations

import datetime
import os
import platform
import sys
import time
from pathlib import Path

from . import checks
from .chains import bag_facts, plan_chains
from .console import say, warn
from .errors import ChainFailure, ExperimentError
from .records import FORMAT, VERSION, git_state, utc_now, versions, write_experiment_json
from .ros_runner import run_ros


def default_out(cfg, bag):
    """``results_dir/<bag name>-<UTC time>``."""
    name = Path(bag).resolve().name
    for suf in ('.mcap', '.db3', '.bag'):
        if name.endswith(suf):
            name = name[:-len(suf)]
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    return Path(cfg['results_dir']) / f'{name}-{stamp}'


def run_report(out, cfg, progress=True):
    """relacc-report over ``out/runs`` into ``out``, then the paper check appended to report.md."""
    from .. import paper_check, report
    rep = cfg['report']
    argv = [str(out / 'runs'), '--out', str(out), '--grid', rep['grid'], '--adev-engine', rep['engine'],
            '--band', str(rep['band'][0]), str(rep['band'][1])]
    if not rep.get('figures', True):
        argv.append('--no-figures')
    if not progress:
        argv.append('-q')
    rc = report.main(argv)
    if rc != 0:
        raise ChainFailure(None, None, f'relacc-report failed with exit status {rc} (see above)')
    outcomes = paper_check.append_to_report(out)
    return paper_check.summary_line(outcomes)


def data_quality(out, cfg, facts, records):
    """The data-quality findings (:mod:`.quality`): at the top of report.md, warnings on the console."""
    from .. import batch as B
    from . import quality
    findings = quality.assess(out, cfg, facts, records, B.decoded_bag(facts['bag'], cfg['player'], facts.get('_plan')))
    quality.insert_into_report(out, quality.markdown(findings, records))
    for f in findings:
        if f['severity'] == 'warning':
            say(f'WARNING (data quality) {f["kind"]}: {f["detail"]}')
    return findings


def run_experiment(bag, cfg, out=None, jobs=None, batch=False, progress=True, strict=False):
    """The whole experiment; returns ``(out, document)``.  Raises ExperimentError / ChainFailure.

    Bad input is found before anything is written (:mod:`.checks`); once ``run.json`` exists it
    ends with ``status`` ok, failed (with ``failure``: kind, message, chain, node) or interrupted.
    ``strict``: a data-quality finding of the bag (e.g. a truncated MCAP) is refused."""
    t0 = time.monotonic()
    bag = Path(bag)
    if not bag.exists():
        raise ExperimentError(f'{bag}: no such file or directory')
    chains = plan_chains(cfg)
    facts = bag_facts(bag, cfg['player'])
    quality = checks.data_quality(facts, strict)
    checks.imu_grid(facts, cfg, batch)
    jobs = jobs or cfg['jobs'] or os.cpu_count() or 1
    out = Path(out) if out is not None else default_out(cfg, bag)
    if batch and out.name == default_out(cfg, bag).name:
        out = out.with_name(out.name + '-batch')
    if out.exists() and not out.is_dir():
        raise ExperimentError(f'{out}: exists and is not a directory (--out names the results directory)')
    if out.exists() and any(out.iterdir()):
        raise ExperimentError(f'{out}: exists and is not empty (choose another --out)')
    checks.run_directories(chains, out)
    checks.node_parameters(chains, cfg, facts, out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExperimentError(f'{out}: cannot create the results directory ({exc.strerror})') from None
    doc = {'format': FORMAT, 'version': VERSION, 'mode': 'batch' if batch else 'ros',
           'created_utc': utc_now(), 'command': sys.argv, 'bag': str(bag.resolve()),
           'bag_facts': {k: v for k, v in facts.items() if not k.startswith('_')},
           'data_quality': quality,
           'config': cfg, 'jobs': jobs, 'seed_policy': cfg['seed_policy'],
           'monte_carlo_seeds': cfg.get('seeds', 1),
           'seeds': {c.name: c.seed for c in chains}, 'versions': versions(), 'git': git_state(),
           'host': {'cpu_count': os.cpu_count(), 'node': platform.node()},
           'status': 'running', 'chains': [], 'timing': {}}
    write_experiment_json(out, doc)
    for f in quality:
        warn(f'data quality: {f["kind"]}: {f["detail"]} (run.json data_quality; --strict refuses it)')
    say(f'bag {bag}: {facts["imu_count"]} IMU samples at {facts["imu_rate_hz"]:.1f} Hz, '
        f'{facts["gnss_count"]} fixes, {facts["duration_s"]:.1f} s, reference '
        f'{"yes" if facts["reference_count"] else "no"}; datum from {facts["datum_source"]}')
    mode = ((f'batch, {jobs} worker processes' if jobs > 1 else 'batch, in this process') if batch
            else f'ROS nodes, {jobs} in parallel')
    say(f'{len(chains)} runs ({mode}), forward + smoothed each -> {out}')
    try:
        t_runs = time.monotonic()
        if batch:
            from .. import batch as B
            records = B.run_chains(chains, cfg, facts, out, progress=progress, jobs=jobs)
        else:
            records = run_ros(chains, cfg, facts, out, jobs, progress)
        doc['chains'] = records
        doc['timing']['runs_s'] = round(time.monotonic() - t_runs, 3)
        t_rep = time.monotonic()
        say('report: relacc-report over runs/ ...')
        doc['paper_check'] = run_report(out, cfg, progress)
        doc['data_quality'] = data_quality(out, cfg, dict(facts, data_quality=quality), records)
        warned = [f for f in doc['data_quality'] if f['severity'] == 'warning']
        if strict and warned:
            raise ExperimentError(f'--strict: {len(warned)} data-quality warning(s), first: {warned[0]["kind"]}: '
                                  f'{warned[0]["detail"]} (report.md "Data quality")')
        doc['timing']['report_s'] = round(time.monotonic() - t_rep, 3)
        doc['status'] = 'ok'
    except ChainFailure as exc:
        doc['chains'] = getattr(exc, 'records', doc['chains'])
        doc['status'] = 'failed'
        doc['failure'] = {'kind': 'chain', 'chain': exc.chain.name if exc.chain else None, 'node': exc.node,
                          'message': str(exc), 'log_tail': exc.tail}
        raise
    except KeyboardInterrupt as exc:
        doc['chains'] = getattr(exc, 'records', doc['chains'])
        doc['status'] = 'interrupted'
        raise
    except ExperimentError as exc:       # bad input found while running (e.g. by the report)
        doc['status'] = 'failed'
        doc['failure'] = {'kind': 'bad input', 'chain': None, 'node': None, 'message': str(exc), 'log_tail': ''}
        raise
    except Exception as exc:             # a bug: run.json still says what ended the run
        doc['status'] = 'failed'
        doc['failure'] = {'kind': 'internal error', 'chain': None, 'node': None,
                          'message': f'{type(exc).__name__}: {" ".join(str(exc).split())}', 'log_tail': ''}
        raise
    finally:
        doc['timing']['total_s'] = round(time.monotonic() - t0, 3)
        doc['finished_utc'] = utc_now()
        write_experiment_json(out, doc)
    return out, doc
