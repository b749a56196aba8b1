"""Figures of the report: ADEV per channel group (like Figs. 7 and 9) and ratio bar charts (Figs. 8-12).

Non-interactive (Agg backend), PNG, one colour per error class, the same in every figure.
"""
from __future__ import annotations

import numpy as np

from graft_imu.errors import ERROR_CLASSES

CLASS_COLORS = {'none': '#7f7f7f', 'abias': '#1f77b4', 'asf': '#17becf', 'awn': '#2ca02c',
                'gbias': '#d62728', 'gsf': '#ff7f0e', 'gwn': '#9467bd', 'all': '#000000'}
CLASS_NAMES = {'none': 'none (clean)', 'abias': 'accel bias', 'asf': 'accel scale factor',
               'awn': 'accel white noise', 'gbias': 'gyro bias', 'gsf': 'gyro scale factor',
               'gwn': 'gyro white noise', 'all': 'all errors'}
assert set(CLASS_COLORS) == set(ERROR_CLASSES)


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


def adev_figure(path, title, curves, labels, unit, band):
    """Three stacked log-log panels (one per axis of a group) with one line per class.

    ``curves``: {error_class: (taus (T,), adev (T, 3))}; ``labels``: 3 axis names; ``unit`` of the
    error; ``band`` (lo, hi) [s] shaded as the short term.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 10), sharex=True, layout='constrained')
    for k, ax in enumerate(axes):
        ax.axvspan(band[0], band[1], color='#ffd54f', alpha=0.3, lw=0,
                   label=f'short term {band[0]:g}-{band[1]:g} s')
        for cls in ERROR_CLASSES:
            if cls not in curves:
                continue
            taus, dev = curves[cls]
            y = np.asarray(dev)[:, k]
            ok = np.isfinite(y) & (y > 0)
            if not ok.any():
                continue
            ax.loglog(taus[ok], y[ok], marker='o', ms=2.5, color=CLASS_COLORS[cls],
                      lw=2.0 if cls == 'all' else 1.2, label=CLASS_NAMES[cls])
        ax.set_ylabel(f'ADEV of {labels[k]} error [{unit}]')
        ax.grid(True, which='major', alpha=0.5)
        ax.grid(True, which='minor', alpha=0.15)
    axes[-1].set_xlabel('averaging time τ [s]')
    fig.suptitle(title)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8.5, ncol=4, loc='outside lower center', frameon=False)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ratio_figure(path, title, ratios, channels):
    """Grouped bars: one group per channel, one bar per class (``ratios``: {class: (C,)})."""
    plt = _pyplot()
    classes = [c for c in ERROR_CLASSES if c in ratios]
    n_ch = len(channels)
    width = 0.8 / max(len(classes), 1)
    x = np.arange(n_ch)
    fig, ax = plt.subplots(figsize=(10, 5), layout='constrained')
    for i, cls in enumerate(classes):
        r = np.asarray(ratios[cls], dtype=float)
        ax.bar(x - 0.4 + (i + 0.5) * width, np.nan_to_num(r, nan=0.0), width,
               color=CLASS_COLORS[cls], label=CLASS_NAMES[cls])
    ax.axhline(1.0, color='k', lw=0.8, ls='--')
    ax.set_xticks(x, channels)
    ax.set_xlabel('navigation error channel')
    ax.set_ylabel('impact ratio, eq. (20) [-]')
    top = max([1.05] + [float(np.nanmax(ratios[c])) * 1.05 for c in classes
                        if np.isfinite(ratios[c]).any()])
    ax.set_ylim(0, top)
    fig.suptitle(title)
    ax.grid(True, axis='y', alpha=0.4)
    fig.legend(fontsize=8.5, ncol=min(len(classes), 4), loc='outside lower center', frameon=False)
    fig.savefig(path, dpi=110)
    plt.close(fig)
