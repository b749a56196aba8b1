"""The results store of a sweep: one directory per chain, ``<sweep>/chains/<key>/``, complete
only once renamed into place.

A chain runs in ``chains/.partial-<key>-<token>/`` (the experiment's layout: ``runs/`` and
``logs/``, with the clean chain it reads linked in), writes ``chain.json`` last and is renamed to
``chains/<key>/`` (atomic on one filesystem).  A killed task leaves only a ``.partial-`` directory,
which is never read and is removed by the next sweep; when two attempts of one chain finish (a
worker presumed dead that was not), the first rename wins and the second attempt's directory is
dropped.  A failed chain leaves ``failed/<key>.log`` (its traceback) and no chain directory.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import socket
import time
import traceback
import uuid
from pathlib import Path

from ..experiment.chains import clean_chain_name, clean_run_dir
from ..experiment.records import git_state, utc_now
from .plan import bag_fingerprint, project_version

CHAIN_FILE = 'chain.json'


class ChainError(Exception):
    """A chain of a sweep failed: a one-line message (the traceback is in ``failed/<key>.log``)."""


def chains_dir(root):
    return Path(root) / 'chains'


def chain_dir(root, key):
    return chains_dir(root) / key


def is_complete(root, key):
    return (chain_dir(root, key) / CHAIN_FILE).is_file()


def read_chain(root, key):
    return json.loads((chain_dir(root, key) / CHAIN_FILE).read_text())


def complete_keys(root):
    d = chains_dir(root)
    return {p.name for p in d.iterdir() if not p.name.startswith('.') and (p / CHAIN_FILE).is_file()} \
        if d.is_dir() else set()


def remove_partials(root):
    """Remove what killed tasks left (``.partial-*``); returns how many.  Only between sweeps."""
    d = chains_dir(root)
    n = 0
    for p in (d.iterdir() if d.is_dir() else ()):
        if p.name.startswith('.partial-'):
            shutil.rmtree(p, ignore_errors=True)
            n += 1
    return n


def _link_clean(tmp, root, task):
    """The clean chain's smoothed run and its logs (GNSS decisions), where the chain's analyzer and
    EKF look for them (:func:`relacc_analyzer.experiment.chains.analyzer_params`, ``ekf_params``)."""
    cfg = task.cell.cfg
    src = chain_dir(root, task.clean_key)
    links = []
    run = clean_run_dir(cfg, tmp / 'runs')
    log = tmp / 'logs' / clean_chain_name(cfg)
    for dst, target in ((run, src / 'runs' / run.name), (log, src / 'logs' / log.name)):
        if target.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.symlink_to(target.resolve(), target_is_directory=True)
            links.append(dst)
    return links


def run_chain_task(task, root, *_deps):
    """A sweep chain as an engine task (runs on a Dask worker): the bag's fingerprint checked, the
    batch core run into a partial directory, renamed into ``chains/<key>/``.  Returns
    ``chain.json``'s content; a chain already complete is not run again (``executed`` false)."""
    from .. import batch as B
    root = Path(root)
    if is_complete(root, task.key):
        return dict(read_chain(root, task.key), executed=False)
    t0 = time.monotonic()
    tmp = chains_dir(root) / f'.partial-{task.key}-{uuid.uuid4().hex[:8]}'
    try:
        fp = bag_fingerprint(task.cell.bag)
        if fp != task.cell.fingerprint:
            raise ChainError(f'bag {task.cell.bag}: its content on {socket.gethostname()} (fingerprint {fp[:12]}) '
                             f'is not the bag the sweep planned ({task.cell.fingerprint[:12]}); the workers must '
                             'read the same bag (a shared directory)')
        tmp.mkdir(parents=True)
        links = _link_clean(tmp, root, task) if task.clean_key else []
        cfg, facts = task.cell.cfg, task.cell.facts
        data = B.chain_bag(facts, cfg)          # facts['bag'] is the cell's bag
        rec = B.run_chain(data, task.chain, cfg, facts, tmp)
        for p in links:
            p.unlink()
        doc = {'key': task.key, 'label': task.label, 'bag': task.cell.bag, 'bag_label': task.cell.bag_label,
               'bag_fingerprint': task.cell.fingerprint, 'variant': task.cell.variant, 'cells': task.cells,
               'clean_key': task.clean_key, 'record': rec, 'version': project_version(), 'git': git_state(),
               'worker': {'host': socket.gethostname(), 'pid': os.getpid(), 'python': platform.python_version()},
               'finished_utc': utc_now(), 'duration_s': round(time.monotonic() - t0, 3)}
        (tmp / CHAIN_FILE).write_text(json.dumps(doc, indent=1, default=str) + '\n')
        try:
            os.rename(tmp, chain_dir(root, task.key))
        except OSError:
            if not is_complete(root, task.key):
                raise
            shutil.rmtree(tmp, ignore_errors=True)      # another attempt completed first: keep its result
            return dict(read_chain(root, task.key), executed=False)
        return dict(doc, executed=True)
    except Exception as exc:
        log = Path(root) / 'failed' / f'{task.key}.log'
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text(f'{task.label} ({task.key}) failed at {utc_now()} on {socket.gethostname()}\n\n'
                       + traceback.format_exc())
        shutil.rmtree(tmp, ignore_errors=True)
        msg = ' '.join(str(exc).split()) or type(exc).__name__
        if not isinstance(exc, ChainError) and type(exc).__name__ != 'ChainFailure':
            msg = f'{type(exc).__name__}: {msg}'
        raise ChainError(msg) from None
