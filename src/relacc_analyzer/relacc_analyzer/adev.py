"""Allan deviation of navigation-error series and the impact ratio of eq. (20).

How this relates to the paper's eq. (4)
---------------------------------------
Eq. (4) is the classic *non-overlapping* Allan deviation of an error series ``y`` (one channel, e.g.
the north position error in m) sampled at ``rate``: cut the series into ``K = floor(N/m)`` clusters of
``m`` samples (``tau = m/rate``), average each cluster (``ybar_k``) and take
``sigma(tau)^2 = 1/(2(K-1)) * sum_k (ybar_{k+1} - ybar_k)^2``.  :func:`adev_eq4` is a direct
implementation of exactly that (used as the independent truth in the tests; it equals
``allantools.adev(y, rate, data_type='freq')``).

What the analyzer reports is the *overlapping* Allan deviation ``allantools.oadev(y, rate=rate,
data_type='freq', taus=...)``: the error series is handed over as "frequency" data, allantools
integrates it to "phase" ``x_j = sum_{i<j} y_i / rate`` so that ``(x_{j+m} - x_j)/tau`` is the average
of the cluster that starts at sample ``j``, and the second difference
``(x_{j+2m} - 2 x_{j+m} + x_j)/tau`` is the difference of two adjacent cluster averages -- the term of
eq. (4).  The only change is that every start sample ``j`` is used (stride 1) instead of every m-th:
the same expectation (the same Allan variance), ``N - 2m + 1`` terms instead of ``K - 1``, hence a
smaller estimation variance.  For ``m = 1`` both are identical.  The computation is linear, so the
ADEV carries the unit of the error channel (m, m/s, deg), although allantools calls its input
"fractional frequency".

Gaps and NaN
------------
A NaN (a missing or invalid error sample) is excluded, never interpolated: the series is split into
its NaN-free runs, each run's overlapping sum of squares is computed (allantools per run), and the
sums are pooled, ``AVAR = sum_i n_i AVAR_i / sum_i n_i``.  That is exactly the overlapping estimator
restricted to the windows that contain no NaN.  The number of NaN samples is returned.

Tau grid
--------
``tau = m / rate`` with integer ``m`` from 1 (one sample, ``1/rate``) up to the longest cluster with at
least ``min_clusters`` (default 9) non-overlapping clusters in the series, ``m <= N / min_clusters``
(allantools itself would go up to ``m < N`` with a single, meaningless term; NIST/Stable32 stop at
N/4 or N/5; 9 keeps >= 8 independent differences at the longest tau).  ``'octave'`` (default):
``m = 1, 2, 4, ...``; ``'decade'``: ``per_decade`` (default 10) log-spaced points per decade, rounded to
integers, duplicates removed.

Engines
-------
``engine='allantools'`` (default) calls ``allantools.oadev`` per NaN-free run.  ``engine='numba'`` is a
fused single-pass kernel of the same estimator (same cumulative sum, same windows, same pooling),
tested equal to allantools to 1e-9 relative; it is several times faster for the batch report
(``bench/bench_analyzer.py`` prints both).
"""
from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

DEFAULT_BAND = (0.005, 1.0)
DEFAULT_MIN_CLUSTERS = 9
ENGINES = ('allantools', 'numba')
GRIDS = ('octave', 'decade')


class AdevError(ValueError):
    """Input that cannot be analysed (message is one line, meant for the user)."""


@dataclasses.dataclass
class AdevResult:
    """Overlapping ADEV of one or more channels on a common tau grid.

    ``adev`` and ``n_terms`` are (T, C); a point with no complete window is NaN with ``n_terms`` 0.
    ``n_nan`` (C,) counts the excluded (NaN) samples per channel, ``n_samples`` is the series length.
    """
    taus: np.ndarray
    adev: np.ndarray
    n_terms: np.ndarray
    n_nan: np.ndarray
    n_samples: int
    rate: float


# --- tau grid ------------------------------------------------------------------------------------
def averaging_factors(n_samples, kind='octave', per_decade=10, min_clusters=DEFAULT_MIN_CLUSTERS):
    """Integer cluster sizes ``m`` (ascending, unique) for a series of ``n_samples`` samples."""
    if kind not in GRIDS:
        raise AdevError(f'unknown tau grid {kind!r} (choose one of {", ".join(GRIDS)})')
    if min_clusters < 2:
        raise AdevError(f'min_clusters must be >= 2, got {min_clusters}')
    m_max = int(n_samples) // int(min_clusters)
    if m_max < 1:
        raise AdevError(f'series too short for an Allan deviation: {n_samples} samples, '
                        f'need at least {min_clusters} (min_clusters)')
    if kind == 'octave':
        return 2 ** np.arange(int(np.floor(np.log2(m_max))) + 1, dtype=np.int64)
    if per_decade < 1:
        raise AdevError(f'per_decade must be >= 1, got {per_decade}')
    k = np.arange(int(np.floor(np.log10(m_max) * per_decade + 1e-9)) + 1)
    m = np.unique(np.round(10.0 ** (k / per_decade)).astype(np.int64))
    return m[m <= m_max]


def tau_grid(n_samples, rate, kind='octave', per_decade=10, min_clusters=DEFAULT_MIN_CLUSTERS):
    """Averaging times [s] ``m / rate`` of :func:`averaging_factors`."""
    _check_rate(rate)
    return averaging_factors(n_samples, kind, per_decade, min_clusters) / float(rate)


def _check_rate(rate):
    if not (np.isfinite(rate) and rate > 0):
        raise AdevError(f'sample rate must be a positive number, got {rate!r}')


def _factors_of(taus, rate):
    taus = np.atleast_1d(np.asarray(taus, dtype=np.float64))
    m = np.round(taus * rate).astype(np.int64)
    if taus.size == 0 or np.any(m < 1) or np.any(np.abs(m - taus * rate) > 1e-6 * np.maximum(m, 1)):
        raise AdevError('every tau must be a positive integer multiple of 1/rate '
                        f'(rate {rate} Hz), got {taus.tolist()}')
    if np.any(np.diff(m) <= 0):
        raise AdevError('taus must be strictly increasing')
    return m


# --- eq. (4), the independent truth ---------------------------------------------------------------
def adev_eq4(y, m):
    """Non-overlapping Allan deviation, eq. (4), of the series ``y`` for clusters of ``m`` samples."""
    y = np.asarray(y, dtype=np.float64)
    k = y.size // int(m)
    if k < 2:
        raise AdevError(f'eq. (4) needs at least two clusters: {y.size} samples, m = {m}')
    ybar = y[:k * m].reshape(k, m).mean(axis=1)
    return float(np.sqrt(np.sum(np.diff(ybar) ** 2) / (2.0 * (k - 1))))


# --- overlapping ADEV ----------------------------------------------------------------------------
def _finite_runs(y):
    """(start, stop) of the maximal NaN-free runs of ``y``."""
    ok = np.isfinite(y)
    edges = np.diff(np.concatenate(([0], ok.view(np.int8), [0])))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def _sums_allantools(y, rate, m):
    """Pooled (sum of AVAR * n, n) per factor over the NaN-free runs of ``y``, via allantools."""
    import allantools

    wsum = np.zeros(m.size)
    nsum = np.zeros(m.size, dtype=np.int64)
    for a, b in zip(*_finite_runs(y)):
        seg = y[a:b]
        # allantools: phase has len(seg)+1 points, n = len(seg) + 1 - 2m terms; it drops n <= 1
        n = seg.size + 1 - 2 * m
        if np.any(n >= 2):
            t2, dev, _err, ns = allantools.oadev(seg, rate=rate, data_type='freq', taus=m[n >= 2] / rate)
            idx = np.searchsorted(m, np.round(np.asarray(t2) * rate).astype(np.int64))
            wsum[idx] += np.asarray(dev) ** 2 * ns
            nsum[idx] += np.asarray(ns, dtype=np.int64)
        for i in np.flatnonzero(n == 1):  # a run of exactly 2m samples: its single window, directly
            mm = int(m[i])
            wsum[i] += (seg[mm:].mean() - seg[:mm].mean()) ** 2 / 2.0
            nsum[i] += 1
    return wsum, nsum


# sums of squared second differences of the phase ``x`` per factor; only re-association is allowed
# (a vectorised sum), NaN never reaches the dense kernel.  The three taps are read through slices
# indexed from 0: ``x[j + 2 * mm]`` with a signed index kept LLVM from vectorising the loop (9 times
# slower: 90 against 10 ms for 19 factors of 720 000 samples)
@njit(cache=True, nogil=True, fastmath={'reassoc', 'contract'})
def _nb_dense(x, m):
    out = np.zeros(m.shape[0])
    for k in range(m.shape[0]):
        mm = m[k]
        n = x.shape[0] - 2 * mm
        if n <= 0:
            continue
        a, b, c = x[2 * mm:], x[mm:], x[:n]
        s = 0.0
        for j in range(n):
            d = a[j] - 2.0 * b[j] + c[j]
            s += d * d
        out[k] = s
    return out


@njit(cache=True, nogil=True)
def _nb_masked(x, bad, m):
    """As :func:`_nb_dense`, skipping windows with a NaN (``bad`` = cumulative NaN count)."""
    out = np.zeros(m.shape[0])
    cnt = np.zeros(m.shape[0], dtype=np.int64)
    for k in range(m.shape[0]):
        mm = m[k]
        n = x.shape[0] - 2 * mm
        if n <= 0:
            continue
        a, b, c = x[2 * mm:], x[mm:], x[:n]
        ba, bc = bad[2 * mm:], bad[:n]
        s = 0.0
        cn = 0
        for j in range(n):
            if ba[j] == bc[j]:
                d = a[j] - 2.0 * b[j] + c[j]
                s += d * d
                cn += 1
        out[k] = s
        cnt[k] = cn
    return out, cnt


def _sums_numba(y, rate, m):
    """Same estimator as :func:`_sums_allantools`: phase ``x`` = cumulative sum of the mean-free
    series (NaN samples contribute nothing), windows containing a NaN skipped."""
    ok = np.isfinite(y)
    x = np.zeros(y.size + 1)
    if ok.all():
        np.cumsum(y - y.mean(), out=x[1:])
        s = _nb_dense(x, m)
        n = np.maximum(y.size + 1 - 2 * m, 0)
    else:
        yv = np.where(ok, y - (y[ok].mean() if ok.any() else 0.0), 0.0)
        np.cumsum(yv, out=x[1:])
        bad = np.concatenate(([0], np.cumsum(~ok)))
        s, n = _nb_masked(x, bad, m)
    return s / (2.0 * m.astype(np.float64) ** 2), n


def default_workers():
    """Threads for the channels of one :func:`oadev` call: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def oadev(y, rate, taus, engine='allantools', workers=None):
    """Overlapping ADEV of the error series ``y`` (N,) or channels ``y`` (N, C) at ``taus`` [s].

    NaN samples are excluded (see the module docstring) and counted in ``n_nan``.  The channels are
    computed in ``workers`` threads (default: the usable CPUs; allantools' vector operations and the
    numba kernels release the GIL, so this scales; results do not depend on it).
    """
    _check_rate(rate)
    if engine not in ENGINES:
        raise AdevError(f'unknown ADEV engine {engine!r} (choose one of {", ".join(ENGINES)})')
    y = np.asarray(y, dtype=np.float64)
    one = y.ndim == 1
    y2 = y[:, None] if one else y
    if y2.ndim != 2 or y2.shape[0] == 0:
        raise AdevError(f'error series must be (N,) or (N, C) with N > 0, got shape {y.shape}')
    m = _factors_of(taus, rate)
    sums = _sums_allantools if engine == 'allantools' else _sums_numba
    n_ch = y2.shape[1]
    adev = np.full((m.size, n_ch), np.nan)
    n_terms = np.zeros((m.size, n_ch), dtype=np.int64)
    n_nan = np.zeros(n_ch, dtype=np.int64)
    cols = np.ascontiguousarray(y2.T)  # one contiguous row per channel
    workers = default_workers() if workers is None else int(workers)
    if workers > 1 and n_ch > 1:
        with ThreadPoolExecutor(min(workers, n_ch)) as ex:
            done = list(ex.map(lambda col: sums(col, float(rate), m), cols))
    else:
        done = [sums(col, float(rate), m) for col in cols]
    for c, (wsum, nsum) in enumerate(done):
        n_nan[c] = int(np.count_nonzero(~np.isfinite(cols[c])))
        good = nsum > 0
        adev[good, c] = np.sqrt(wsum[good] / nsum[good])
        n_terms[:, c] = nsum
    if one:
        adev, n_terms = adev[:, 0], n_terms[:, 0]
    return AdevResult(m / float(rate), adev, n_terms, n_nan, int(y2.shape[0]), float(rate))


# --- eq. (20) ------------------------------------------------------------------------------------
def band_mask(taus, band=DEFAULT_BAND):
    """Grid points inside the closed band [lo, hi] (1e-9 relative slack for float taus)."""
    lo, hi = float(band[0]), float(band[1])
    if not (0 < lo <= hi):
        raise AdevError(f'band must satisfy 0 < lo <= hi, got {band}')
    taus = np.asarray(taus, dtype=np.float64)
    return (taus >= lo * (1 - 1e-9)) & (taus <= hi * (1 + 1e-9))


def impact_ratio(taus, adev_one, adev_all, band=DEFAULT_BAND):
    """Eq. (20): mean over the grid taus inside ``band`` of ``adev_one / adev_all``.

    ``adev_one`` and ``adev_all`` are (T,) or (T, C) on the same grid ``taus``.  Grid points where
    either value is NaN or ``adev_all`` is 0 are skipped.  Returns ``(ratio, n_points)``, per channel;
    a channel with no usable point gets NaN and 0.
    """
    inside = band_mask(taus, band)
    if not np.any(inside):
        raise AdevError(f'no tau of the grid lies inside the band {band[0]:g}-{band[1]:g} s '
                        f'(grid {np.min(taus):g}-{np.max(taus):g} s)')
    one = np.asarray(adev_one, dtype=np.float64)[inside]
    al = np.asarray(adev_all, dtype=np.float64)[inside]
    if one.shape != al.shape:
        raise AdevError(f'ADEV arrays differ in shape: {one.shape} vs {al.shape}')
    ok = np.isfinite(one) & np.isfinite(al) & (al > 0)
    q = np.where(ok, one / np.where(ok, al, 1.0), 0.0)
    n = ok.sum(axis=0)
    with np.errstate(invalid='ignore', divide='ignore'):
        ratio = np.where(n > 0, q.sum(axis=0) / np.maximum(n, 1), np.nan)
    return ratio, n
