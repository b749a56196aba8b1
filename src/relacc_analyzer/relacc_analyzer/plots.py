"""Figures of the report: ADEV per channel group (like Figs. 7 and 9), ratio bar charts (Figs. 8-12)
and the error budget (stacked shares).

Non-interactive (Agg backend), PNG, one colour per error class, the same in every figure; the GNSS
floor (nothing grafted, the grade's filter) is a dashed line / its own colour everywhere.
"""
from __future__ import annotations

import numpy as np

from .runs import FLOOR, RUN_CLASSES

CLASS_COLORS = {'none': '#7f7f7f', FLOOR: '#8c564b', 'abias': '#1f77b4', 'asf': '#17becf',
                'awn': '#2ca02c', 'gbias': '#d62728', 'gsf': '#ff7f0e', 'gwn': '#9467bd',
                'all': '#000000'}
CLASS_NAMES = {'none': 'none (clean)', FLOOR: 'GNSS floor (no IMU error)', 'abias': 'accel bias',
               'asf': 'accel scale factor', 'awn': 'accel white noise', 'gbias': 'gyro bias',
               'gsf': 'gyro scale factor', 'gwn': 'gyro white noise', 'all': 'all errors'}
CLASS_STYLES = {FLOOR: '--'}
RESIDUAL_COLOR = '#c7c7c7'
assert set(CLASS_COLORS) == set(RUN_CLASSES)


def render(jobs, workers=1):
    """Draw ``jobs`` = [(function, args), ...] (functions of this module), in ``workers`` processes
    when more than one (matplotlib is not thread-safe; the figures are independent).  Same files."""
    jobs = list(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for fn, args in jobs:
            fn(*args)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    _pyplot()                   # imported once here, inherited by the forked workers
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=multiprocessing.get_context('fork')) as ex:
        for f in [ex.submit(fn, *args) for fn, args in jobs]:
            f.result()          # re-raises a worker's exception here


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def adev_figure(path, title, curves, labels, unit, band, intervals=None):
    """Three stacked log-log panels (one per axis of a group) with one line per class.

    ``curves``: {error_class: (taus (T,), adev (T, 3))}; ``labels``: 3 axis names; ``unit`` of the
    error; ``band`` (lo, hi) [s] shaded as the short term; ``intervals`` {error_class: (lo (T, 3),
    hi (T, 3))} (Monte Carlo seeds) shaded around each line in its colour.
    """
    plt = _pyplot()
    from matplotlib.ticker import LogLocator
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 10), sharex=True, layout='constrained')
    for k, ax in enumerate(axes):
        ax.axvspan(band[0], band[1], color='#ffd54f', alpha=0.3, lw=0,
                   label=f'short term {band[0]:g}-{band[1]:g} s')
        for cls in RUN_CLASSES:
            if cls not in curves:
                continue
            taus, dev = curves[cls]
            y = np.asarray(dev)[:, k]
            ok = np.isfinite(y) & (y > 0)
            if not ok.any():
                continue
            ax.loglog(taus[ok], y[ok], marker='o', ms=2.5, color=CLASS_COLORS[cls],
                      ls=CLASS_STYLES.get(cls, '-'), lw=2.0 if cls in ('all', FLOOR) else 1.2,
                      label=CLASS_NAMES[cls])
            if intervals and cls in intervals:
                lo, hi = (np.asarray(v)[:, k] for v in intervals[cls])
                okb = ok & np.isfinite(lo) & np.isfinite(hi)
                if okb.any():
                    ax.fill_between(taus[okb], np.maximum(lo[okb], y[okb] * 1e-3), hi[okb],
                                    color=CLASS_COLORS[cls], alpha=0.18, lw=0)
        ax.set_ylabel(f'ADEV of {labels[k]} error [{unit}]')
        for axis in (ax.xaxis, ax.yaxis):        # minor grid at 2 and 5 per decade (the 1-2-5 grid):
            axis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))   # 8 per decade took 40 % of the figure's time
        ax.grid(True, which='major', alpha=0.5)
        ax.grid(True, which='minor', alpha=0.15)
    axes[-1].set_xlabel('averaging time τ [s]')
    fig.suptitle(title)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8.5, ncol=4, loc='outside lower center', frameon=False)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ratio_figure(path, title, ratios, channels, intervals=None):
    """Grouped bars: one group per channel, one bar per class (``ratios``: {class: (C,)}); with
    ``intervals`` {class: (lo (C,), hi (C,))} (Monte Carlo seeds) an error bar lo-hi on each bar."""
    plt = _pyplot()
    classes = [c for c in RUN_CLASSES if c in ratios]
    n_ch = len(channels)
    width = 0.8 / max(len(classes), 1)
    x = np.arange(n_ch)
    fig, ax = plt.subplots(figsize=(10, 5), layout='constrained')
    for i, cls in enumerate(classes):
        r = np.asarray(ratios[cls], dtype=float)
        xs = x - 0.4 + (i + 0.5) * width
        ax.bar(xs, np.nan_to_num(r, nan=0.0), width, color=CLASS_COLORS[cls], label=CLASS_NAMES[cls])
        if intervals and cls in intervals:
            lo, hi = (np.asarray(v, dtype=float) for v in intervals[cls])
            ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(r)
            if ok.any():
                ax.errorbar(xs[ok], r[ok], yerr=[r[ok] - lo[ok], hi[ok] - r[ok]], fmt='none',
                            ecolor='#333333', elinewidth=0.9, capsize=2)
    ax.axhline(1.0, color='k', lw=0.8, ls='--')
    ax.set_xticks(x, channels)
    ax.set_xlabel('navigation error channel')
    ax.set_ylabel('impact ratio, eq. (20) [-]')
    top = max([1.05] + [float(np.nanmax(ratios[c])) * 1.05 for c in classes
                        if np.isfinite(ratios[c]).any()]
              + [float(np.nanmax(intervals[c][1])) * 1.05 for c in classes
                 if intervals and c in intervals and np.isfinite(intervals[c][1]).any()])
    ax.set_ylim(0, top)
    fig.suptitle(title)
    ax.grid(True, axis='y', alpha=0.4)
    fig.legend(fontsize=8.5, ncol=min(len(classes), 4), loc='outside lower center', frameon=False)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def budget_figure(path, title, shares, channels, intervals=None):
    """Stacked bars, one per channel: the shares [%] of ADEV^2_all (``shares``: {source: (C,)},
    sources ``floor``, classes, ``residual``).  Positive shares stack upwards from 0, negative ones
    (an excess or residual below zero) downwards, so the bars show every term as it is.  With
    ``intervals`` {source: (lo (C,), hi (C,))} (Monte Carlo seeds) each segment carries the error bar
    of its share at its outer edge (side by side within the bar, one position per source)."""
    plt = _pyplot()
    x = np.arange(len(channels))
    fig, ax = plt.subplots(figsize=(10, 5.5), layout='constrained')
    up = np.zeros(len(channels))
    down = np.zeros(len(channels))
    nsrc = max(len(shares), 1)
    for i, (src, v) in enumerate(shares.items()):
        v = np.nan_to_num(np.asarray(v, dtype=float), nan=0.0)
        pos, neg = np.where(v > 0, v, 0.0), np.where(v < 0, v, 0.0)
        if src == 'residual':
            kw = dict(color=RESIDUAL_COLOR, hatch='//', edgecolor='#555555', label='interaction residual')
        else:
            kw = dict(color=CLASS_COLORS[src], label=CLASS_NAMES[src],
                      **({'hatch': '..', 'edgecolor': 'white'} if src == FLOOR else {}))
        ax.bar(x, pos, 0.7, bottom=up, **kw)
        kw.pop('label')
        ax.bar(x, neg, 0.7, bottom=down, **kw)
        if intervals and src in intervals:
            lo, hi = (np.asarray(a, dtype=float) for a in intervals[src])
            vv = np.asarray(shares[src], dtype=float)
            edge = np.where(vv >= 0, up + pos, down + neg)
            ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(vv)
            if ok.any():
                xs = x - 0.3 + (i + 0.5) * 0.6 / nsrc
                ax.errorbar(xs[ok], edge[ok], yerr=[(vv - lo)[ok], (hi - vv)[ok]], fmt='none',
                            ecolor='#222222', elinewidth=0.8, capsize=1.5)
        up += pos
        down += neg
    ax.axhline(0.0, color='k', lw=0.8)
    ax.axhline(100.0, color='k', lw=0.6, ls=':')
    ax.set_xticks(x, channels)
    ax.set_xlabel('navigation error channel')
    ax.set_ylabel('share of band-mean ADEV$^2$ of all errors [%]')
    ax.set_ylim(min(0.0, float(down.min()) * 1.1 - 2), max(105.0, float(up.max()) * 1.05))
    ax.grid(True, axis='y', alpha=0.4)
    fig.suptitle(title)
    fig.legend(fontsize=8.5, ncol=4, loc='outside lower center', frameon=False)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_budget_figure(path, title, rows, channels, units):
    """The error budget of every (bag, variant, grade) of a sweep side by side: one panel per
    channel, one stacked horizontal bar per row (shares of ADEV^2_all in the band, per source; the
    residual grey, hatched where negative).  ``rows``: [(label, {source: (9,) percent})]."""
    from .budget import RESIDUAL, SOURCES
    plt = _pyplot()
    n = len(rows)
    fig, axes = plt.subplots(3, 3, figsize=(13, 2.2 + 0.9 * 3 * max(1, n) ** 0.9), sharey=True,
                             layout='constrained')
    y = np.arange(n)
    for c, ax in enumerate(axes.flat):
        left_pos, left_neg = np.zeros(n), np.zeros(n)
        for src in SOURCES:
            v = np.array([sh.get(src, np.full(9, np.nan))[c] for _l, sh in rows], dtype=float)
            v = np.where(np.isfinite(v), v, 0.0)
            pos = np.maximum(v, 0.0)
            neg = np.minimum(v, 0.0)
            color = RESIDUAL_COLOR if src == RESIDUAL else CLASS_COLORS[src]
            ax.barh(y, pos, left=left_pos, color=color, edgecolor='white', lw=0.4,
                    label=CLASS_NAMES.get(src, 'interaction residual') if c == 0 else None)
            if np.any(neg < 0):
                ax.barh(y, neg, left=left_neg, color=color, hatch='//', edgecolor='white', lw=0.4)
            left_pos += pos
            left_neg += neg
        ax.axvline(100.0, color='k', lw=0.6)
        ax.set_title(f'{channels[c]} [{units[c]}]', fontsize=9)
        ax.set_yticks(y, [lab for lab, _ in rows], fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel('share of ADEV$^2_{all}$ in the band [%]', fontsize=8)
        ax.grid(axis='x', alpha=0.3)
    fig.suptitle(title)
    fig.legend(loc='outside lower center', ncols=5, fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
