"""Task functions for the engine tests, importable by Dask worker processes (tests/helpers is on
their sys.path: spawned LocalCluster workers inherit it, external workers get it in PYTHONPATH)."""
import os
import signal
from pathlib import Path


def square(x, *deps):
    return x * x + sum(deps)


def fails(x, *deps):
    raise RuntimeError(f'task {x} fails on purpose')


def dies_once(marker, x, *deps):
    """SIGKILL its own worker process the first time it runs (``marker`` records that), then x."""
    m = Path(marker)
    if not m.exists():
        m.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return x


def always_dies(x, *deps):
    os.kill(os.getpid(), signal.SIGKILL)


def chain_dies_on_awn(chain, *args):
    """relacc_analyzer.batch.experiment_chain, except that the awn chain kills its worker."""
    if chain.error_class == 'awn':
        os.kill(os.getpid(), signal.SIGKILL)
    from relacc_analyzer import batch
    return batch.experiment_chain(chain, *args)


_WARMED = {}


def warm_up(directory, fail=False):
    """An engine warm-up: a file named by this process's pid in ``directory``, a flag in the process."""
    Path(directory, str(os.getpid())).write_text('')
    _WARMED['done'] = True
    if fail:
        raise RuntimeError('warm-up fails on purpose')


def warmed(x, *deps):
    """``(x, pid, whether this process ran warm_up before)``."""
    return x, os.getpid(), bool(_WARMED.get('done'))


def heap_faults(n=200, size=1 << 20, *deps):
    """``(MALLOC_TRIM_THRESHOLD_ in this process's environment, minor page faults of n rounds of
    allocating, writing and freeing a ``size``-byte array)``: a heap that keeps what was freed
    faults each page in once, one that gives it back to the kernel every round."""
    import resource
    import numpy as np
    a = np.ones(size // 8)              # the heap's first growth and numpy's import out of the count
    del a
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(n):
        a = np.ones(size // 8)
        del a
    return os.environ.get('MALLOC_TRIM_THRESHOLD_'), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
