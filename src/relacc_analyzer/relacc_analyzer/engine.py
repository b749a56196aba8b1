"""The engine every multi-chain job runs on: Dask ``distributed`` (an in-process ``LocalCluster``
with one single-threaded worker process per core by default, or an existing cluster named by its
scheduler address), or serially in this process.

A job is a list of :class:`Task` s (a key, a picklable function and its arguments, the keys it
depends on).  :meth:`Engine.run` submits them all (a task waits for the tasks it depends on: the
scheduler orders them) and returns, per key, ``('ok', result)`` or ``('failed', exception)``; a
task whose dependency failed is not run.  Dask reruns the tasks of a worker that dies on another
worker (its ``allowed-failures``, default 3, before it gives up with ``KilledWorker``).  Ctrl-C
cancels what is queued and closes the cluster the engine started; what completed stays done.
Used by ``relacc-sweep`` (:mod:`relacc_analyzer.sweep.runner`) and by ``relacc-experiment --batch``
(:func:`relacc_analyzer.batch.run_chains`): one code path.  The LocalCluster's workers run
with :data:`WORKER_MALLOC_ENV`, not Dask's ``MALLOC_TRIM_THRESHOLD_`` (docs/sweeps.md for workers
started by hand).
"""
from __future__ import annotations

import dataclasses
import logging
import os
import sys
import time
import uuid

from .experiment.console import fmt_s

#: glibc's heap settings of the LocalCluster's worker processes, in place of Dask's
#: ``MALLOC_TRIM_THRESHOLD_=65536`` (``distributed.nanny.pre-spawn-environ``), which fixed the mmap
#: threshold at 128 kB: every freed array of a chain went back to the kernel and the next one
#: faulted its pages in again.  Here arrays under 4 MB reuse the heap; larger ones are fresh
#: mappings, for which numpy asks for transparent huge pages.
WORKER_MALLOC_ENV = {'MALLOC_TRIM_THRESHOLD_': 268435456, 'MALLOC_MMAP_THRESHOLD_': 4194304}


@dataclasses.dataclass
class Task:
    key: str                  # unique within the job
    fn: object                # picklable (a module-level function)
    args: tuple
    deps: tuple = ()          # keys of tasks that must complete first (their results are passed after args)
    label: str = ''

    @property
    def name(self):
        return self.label or self.key


class DependencyFailed(Exception):
    """A task not run because a task it depends on failed."""


def _call(fn, args, *dep_results):
    return fn(*args, *dep_results)


def _warm(fn, args):
    try:
        fn(*args)
    except Exception:       # noqa: BLE001  the tasks do the same work and report its failure
        pass


def topological(tasks):
    """The tasks in an order where every task comes after its dependencies (stable otherwise)."""
    by_key = {t.key: t for t in tasks}
    if len(by_key) != len(tasks):
        raise ValueError('two tasks share a key')
    done, order = set(), []

    def visit(t, path=()):
        if t.key in done:
            return
        if t.key in path:
            raise ValueError(f'tasks depend on each other: {" -> ".join(path + (t.key,))}')
        for d in t.deps:
            if d not in by_key:
                raise ValueError(f'task {t.name} depends on the unknown task {d}')
            visit(by_key[d], path + (t.key,))
        done.add(t.key)
        order.append(t)
    for t in tasks:
        visit(t)
    return order


class Progress:
    """done / total with the ETA: a bar on a terminal, a line per task otherwise (or ``say``)."""

    def __init__(self, total, unit, say=None, enabled=True):
        self.total, self.done, self.t0, self.unit = total, 0, time.monotonic(), unit
        self.say, self.enabled = say, enabled and total > 0
        self.tty = self.enabled and say is None and sys.stderr.isatty()
        self.bar = None
        if self.tty:
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit=unit, file=sys.stderr, dynamic_ncols=True)

    def eta(self):
        el = time.monotonic() - self.t0
        return el / self.done * (self.total - self.done) if self.done else float('nan')

    def step(self, text):
        self.done += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix_str(text[:60], refresh=False)
            self.bar.update(1)
            return
        eta = '' if self.done == self.total else f', ETA {fmt_s(self.eta())}'
        line = f'{self.done}/{self.total} {text}{eta}'
        if self.say is not None:
            self.say(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def dashboard_available():
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


class Engine:
    """``Engine(scheduler=None, workers=0)``: Dask; ``scheduler`` 'tcp://HOST:PORT' an existing
    cluster, else a LocalCluster of ``workers`` processes (0 = the cores).  ``serial=True``: every
    task in this process, in dependency order (no Dask)."""

    def __init__(self, scheduler=None, workers=0, serial=False, say=None):
        self.scheduler, self.serial, self.say = scheduler, serial and not scheduler, say
        self.workers = workers or os.cpu_count() or 1
        self.client = self.cluster = None

    def describe(self):
        if self.serial:
            return 'serial, in one process'
        if self.scheduler:
            return f'Dask scheduler {self.scheduler}'
        return f'Dask LocalCluster, {self.workers} worker process(es)'

    def _log(self, msg):
        (self.say or (lambda m: print(m, file=sys.stderr, flush=True)))(msg)

    def __enter__(self):
        if self.serial:
            return self
        from dask.distributed import Client, LocalCluster
        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=30, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise EngineError(f'{self.scheduler}: cannot reach the Dask scheduler ({exc})') from None
            n = len(self.client.scheduler_info().get('workers', {}))
            self._log(f'engine: Dask scheduler {self.scheduler} ({n} worker(s) now)')
        else:
            import dask
            env = {**(dask.config.get('distributed.nanny.pre-spawn-environ') or {}), **WORKER_MALLOC_ENV}
            with dask.config.set({'distributed.nanny.pre-spawn-environ': env}):
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                            dashboard_address=':0' if dashboard_available() else None,
                                            silence_logs=logging.CRITICAL)   # not the shutdown chatter of workers
            self.client = Client(self.cluster, set_as_default=False)
            try:                        # every worker is there for run(warm=...)
                self.client.wait_for_workers(self.workers, timeout=120)
            except TimeoutError:
                self.__exit__()
                raise EngineError(f'Dask LocalCluster: {self.workers} worker process(es) did not start '
                                  f'within 120 s') from None
            self._log(f'engine: Dask LocalCluster, {self.workers} worker process(es), 1 thread each')
        link = getattr(self.client, 'dashboard_link', None) if dashboard_available() else None
        if link:
            self._log(f'engine: Dask dashboard {link}')
        return self

    def __exit__(self, *exc):
        for x in (self.client, self.cluster):
            if x is not None:
                try:
                    x.close()
                except Exception:           # closing never hides what ended the job
                    pass
        self.client = self.cluster = None
        return False

    def run(self, tasks, on_done=None, progress=None, warm=None):
        """Every task; ``{key: ('ok', result) | ('failed', exception)}``.  ``on_done(task, status,
        value)`` after each (in completion order); ``progress``: a :class:`Progress`.  ``warm``:
        ``(function, args)`` run once on every worker there is at the start, beside the tasks (e.g.
        decoding the bag the tasks read into a per-process cache, while a first task holds the
        others back); its result is dropped and its failure ignored: the tasks do the same work
        and report what fails.  Not run serially (the caller does that work itself)."""
        order = topological(tasks)
        if self.serial:
            return self._run_serial(order, on_done, progress)
        return self._run_dask(order, on_done, progress, warm)

    def _finish(self, out, t, status, value, on_done, progress):
        out[t.key] = (status, value)
        if on_done is not None:
            on_done(t, status, value)
        if progress is not None:
            took = f' in {value["duration_s"]:.1f} s' if isinstance(value, dict) and 'duration_s' in value else ''
            progress.step(f'{t.name} {"done" + took if status == "ok" else "FAILED"}')

    def _run_serial(self, order, on_done, progress):
        out = {}
        for t in order:
            bad = [d for d in t.deps if out[d][0] != 'ok']
            if bad:
                self._finish(out, t, 'failed', DependencyFailed(f'not run: it needs {bad[0]}, which failed'),
                             on_done, progress)
                continue
            try:
                value = t.fn(*t.args, *(out[d][1] for d in t.deps))
            except Exception as exc:        # noqa: BLE001 (reported per task)
                self._finish(out, t, 'failed', exc, on_done, progress)
            else:
                self._finish(out, t, 'ok', value, on_done, progress)
        return out

    def _run_dask(self, order, on_done, progress, warm=None):
        """A task is submitted once its dependencies completed, with their results as values (not
        futures: a result held by a worker that dies later is then never computed again)."""
        from dask.distributed import as_completed
        token = uuid.uuid4().hex[:8]
        out, by_future, futures = {}, {}, {}
        waiting = list(order)
        warms = []
        if warm is not None:
            for i, addr in enumerate(sorted(self.client.scheduler_info().get('workers', {}))):
                warms.append(self.client.submit(_warm, warm[0], warm[1], key=f'relacc-warm-{i}-{token}',
                                                workers=[addr], allow_other_workers=False, pure=False))

        def submit_ready(ac):
            for t in list(waiting):
                if any(d not in out for d in t.deps):
                    continue
                waiting.remove(t)
                bad = [d for d in t.deps if out[d][0] != 'ok']
                if bad:
                    self._finish(out, t, 'failed', DependencyFailed(f'not run: it needs {bad[0]}, which failed'),
                                 on_done, progress)
                    continue
                f = self.client.submit(_call, t.fn, t.args, *(out[d][1] for d in t.deps),
                                       key=f'relacc-{t.key}-{token}', pure=False)
                futures[t.key] = f
                by_future[f.key] = t
                ac.add(f)
        try:
            ac = as_completed([], loop=self.client.loop)
            while True:
                before = len(out)
                submit_ready(ac)
                if len(out) != before:
                    continue            # dependents of a failed task were marked: look again
                if ac.is_empty():
                    break
                f = next(ac)
                t = by_future[f.key]
                # the result, waited for: a task that finished on a worker that died since is
                # computed again (its status is no longer 'finished' here; CI saw ('failed', None))
                try:
                    value = f.result()
                except Exception as exc:  # noqa: BLE001  the task's exception, KilledWorker, cancelled
                    self._finish(out, t, 'failed', exc, on_done, progress)
                else:
                    self._finish(out, t, 'ok', value, on_done, progress)
                f.release()
            return out
        finally:
            pending = [f for f in (*futures.values(), *warms) if not f.done()]
            if pending:
                self.client.cancel(pending, force=True)


class EngineError(Exception):
    """The engine cannot start (e.g. the scheduler cannot be reached): one line."""


def killed_worker(exc):
    """Whether ``exc`` says Dask gave up on a task whose workers kept dying."""
    return type(exc).__name__ == 'KilledWorker'
