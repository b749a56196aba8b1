"""relacc_analyzer.engine: dependencies, failures and dying workers, serially and on a real
Dask LocalCluster (worker processes)."""
import os

import pytest

import engine_tasks as T
from relacc_analyzer.engine import WORKER_MALLOC_ENV, DependencyFailed, Engine, Task, killed_worker, topological


def _tasks():
    return [Task('b', T.square, (3,), ('a',)), Task('a', T.square, (2,)), Task('c', T.square, (1,), ('a', 'b'))]


def test_topological_order_and_cycles():
    assert [t.key for t in topological(_tasks())] == ['a', 'b', 'c']
    with pytest.raises(ValueError, match='depend on each other'):
        topological([Task('a', T.square, (1,), ('b',)), Task('b', T.square, (1,), ('a',))])
    with pytest.raises(ValueError, match='unknown task'):
        topological([Task('a', T.square, (1,), ('z',))])


@pytest.mark.parametrize('serial', [True, False], ids=['serial', 'dask'])
def test_results_dependencies_and_a_failing_task(serial):
    """a = 4, b = 9 + a, c = 1 + a + b; a failing task is reported with its exception and its
    dependents are not run, the others complete."""
    tasks = _tasks() + [Task('x', T.fails, (7,)), Task('y', T.square, (5,), ('x',))]
    seen = []
    with Engine(workers=2, serial=serial, say=lambda m: None) as eng:
        res = eng.run(tasks, on_done=lambda t, s, v: seen.append(t.key))
    assert res['a'] == ('ok', 4) and res['b'] == ('ok', 13) and res['c'] == ('ok', 18)
    assert res['x'][0] == 'failed' and isinstance(res['x'][1], RuntimeError) and 'task 7 fails' in str(res['x'][1])
    assert res['y'][0] == 'failed' and isinstance(res['y'][1], DependencyFailed) and 'x' in str(res['y'][1])
    assert sorted(seen) == ['a', 'b', 'c', 'x', 'y']


def test_a_killed_worker_reruns_its_task_elsewhere(tmp_path):
    """SIGKILL of the worker process running a task: Dask runs it again (the nanny restarts the
    worker); every result arrives once."""
    marker = tmp_path / 'died'
    tasks = [Task(f't{i}', T.square, (i,)) for i in range(6)] + [Task('k', T.dies_once, (str(marker), 42))]
    with Engine(workers=2, say=lambda m: None) as eng:
        res = eng.run(tasks)
    assert marker.exists()
    assert res['k'] == ('ok', 42)
    assert {k: v for k, v in res.items() if k != 'k'} == {f't{i}': ('ok', i * i) for i in range(6)}


def test_a_task_that_keeps_killing_workers_fails_with_killed_worker():
    """Dask gives up after its allowed failures: the task fails (KilledWorker), the engine returns
    (tasks queued on the same dying worker may fail with it: they are not asserted)."""
    with Engine(workers=1, say=lambda m: None) as eng:
        res = eng.run([Task('d', T.always_dies, (1,))])
    assert res['d'][0] == 'failed' and killed_worker(res['d'][1]), res['d']


@pytest.mark.parametrize('fail', [False, True], ids=['warm', 'warm-fails'])
def test_warm_up_runs_once_on_every_worker_before_its_tasks(tmp_path, fail):
    """``run(..., warm=...)``: each worker process runs it once, before the tasks it gets (the
    chains that wait for a first one find the bag decoded); a failing warm-up fails no task."""
    tasks = [Task('first', T.warmed, (0,))] + [Task(f't{i}', T.warmed, (i,), ('first',)) for i in range(1, 7)]
    with Engine(workers=2, say=lambda m: None) as eng:
        res = eng.run(tasks, warm=(T.warm_up, (str(tmp_path), fail)))
    pids = sorted(p.name for p in tmp_path.iterdir())
    assert len(pids) == 2, pids
    assert all(s == 'ok' for s, _v in res.values()), res
    assert {str(v[1]) for _s, v in res.values()} <= set(pids)
    assert all(v[2] for _s, v in res.values()), res           # every task ran after its worker's warm-up
    assert sorted(v[0] for _s, v in res.values()) == list(range(7))


def test_workers_keep_freed_heap_memory():
    """The LocalCluster's workers run with :data:`WORKER_MALLOC_ENV` in place of Dask's
    ``MALLOC_TRIM_THRESHOLD_=65536``: with Dask's, glibc kept a fixed 128 kB mmap threshold and gave
    every freed array back, so each of a chain's arrays faulted its pages in again (10 million page
    faults, 67 s of system time in the Monte Carlo N = 10 on the 10-min drive).  Arrays under the
    4 MB threshold now reuse the heap.  Dask's other worker settings stay (one BLAS thread)."""
    with Engine(workers=2, say=lambda m: None) as eng:
        env = eng.client.run(os.environ.get, 'OMP_NUM_THREADS')
        mmap = eng.client.run(os.environ.get, 'MALLOC_MMAP_THRESHOLD_')
        faults = eng.client.run(T.heap_faults)
    assert set(env.values()) == {'1'}, env
    assert set(mmap.values()) == {str(WORKER_MALLOC_ENV['MALLOC_MMAP_THRESHOLD_'])}, mmap
    pages = 200 * (1 << 20) // 4096
    for trim, n in faults.values():
        assert trim == str(WORKER_MALLOC_ENV['MALLOC_TRIM_THRESHOLD_']), faults
        assert n < pages // 10, (n, pages)         # given back every round: >= 51 200 faults
