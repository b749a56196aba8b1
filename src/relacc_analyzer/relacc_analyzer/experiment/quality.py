"""The data-quality section of report.md and run.json (issue 16, item 3): what a user must know before
trusting the ratios -- the bag's rates, gaps and duplicates, a standstill check of the IMU (units and
axes), per chain the samples rejected and the fixes used or gated (and whether every chain used the
same fixes), the clean run against the bag's own reference, and every ratio cell above 1.05 with
its likely cause.

A *finding* is ``{'kind', 'severity' ('info' | 'warning'), 'detail', ...numbers}``; warnings are
printed by the experiment (``--strict`` makes them fatal).  Thresholds (``LIMITS``) are deliberately
loose: a warning means a likely mistake (units, lever arm, a truncated or gappy bag), not noise."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

#: warning thresholds
LIMITS = {
    'gap_factor': 1.5,           # an IMU interval above 1.5 x the median is a gap
    'gravity_rel': 0.05,         # |f| at standstill within 5 % of normal gravity
    'up_cos': 0.8,               # specific force at standstill within ~37 deg of body z (FLU: up)
    'earth_rate_factor': 20.0,   # |omega| at standstill below 20 x earth rate (a clean reference IMU)
    'max_rate': 5.0,             # |omega| anywhere below 5 rad/s (286 deg/s: deg/s read as rad/s?)
    'gated_share': 0.2,          # at most 20 % of the fixes gated by the clean chain
    'ref_sigma': 3.0,            # clean smoothed vs bag reference: horizontal RMSE <= 3 sigma_h + 1 cm
    'ratio': 1.05,               # ratio cells above this are explained
}
STANDSTILL_ACC_STD = 0.1         # [m/s^2] std of |f| over a 1-s window
STANDSTILL_GYRO_STD = 0.02       # [rad/s] std of |omega| over a 1-s window
CHANNELS = ('N', 'E', 'D', 'vN', 'vE', 'vD', 'roll', 'pitch', 'yaw')


def _f(kind, severity, detail, **numbers):
    return {'kind': kind, 'severity': severity, 'detail': detail, **numbers}


def imu_findings(data):
    """Stamps and standstill of the bag's IMU (``batch.BagData``)."""
    from gnss_ins_ekf import earth
    out = []
    ns = data.imu_ns
    if ns.size < 3:
        return [_f('imu_stamps', 'warning', f'only {ns.size} IMU samples')]
    dt = np.diff(ns)
    nominal = float(np.median(dt))
    gaps = dt > LIMITS['gap_factor'] * nominal
    dup, back = int(np.count_nonzero(dt == 0)), int(np.count_nonzero(dt < 0))
    rate = 1e9 / nominal if nominal > 0 else math.nan
    detail = (f'{ns.size} IMU samples at {rate:.3f} Hz (median interval), {int(gaps.sum())} gaps '
              f'(longest {dt.max() / 1e6:.1f} ms), {dup} duplicate and {back} backward stamps')
    out.append(_f('imu_stamps', 'warning' if dup or back or gaps.any() else 'info', detail,
                  rate_hz=rate, gaps=int(gaps.sum()), duplicates=dup, backward=back,
                  longest_gap_s=float(dt.max()) / 1e9))
    gnorm = np.linalg.norm(data.gyro, axis=1)
    if float(gnorm.max()) > LIMITS['max_rate']:
        out.append(_f('imu_units', 'warning', f'|angular_velocity| reaches {gnorm.max():.1f} rad/s '
                      f'({math.degrees(gnorm.max()):.0f} deg/s): gyro in deg/s instead of rad/s (REP-103)?',
                      max_rate=float(gnorm.max())))
    n = max(int(round(rate)), 10) if math.isfinite(rate) else 100
    m = data.acc.shape[0] // n
    if m < 1:
        return out
    fa = np.linalg.norm(data.acc[:m * n], axis=1).reshape(m, n)
    ga = gnorm[:m * n].reshape(m, n)
    score = fa.std(axis=1)
    k = int(np.argmin(score))
    if score[k] > STANDSTILL_ACC_STD or ga[k].std() > STANDSTILL_GYRO_STD:
        out.append(_f('standstill', 'info', f'no standstill found (no 1-s window with std |f| < '
                      f'{STANDSTILL_ACC_STD} m/s^2): units and axes not checked'))
        return out
    sl = slice(k * n, (k + 1) * n)
    f = data.acc[sl].mean(axis=0)
    w = data.gyro[sl].mean(axis=0)
    lat, _lon, h = data.datum_deg
    g = float(earth.gravity(math.radians(lat), h))
    fn, wn = float(np.linalg.norm(f)), float(np.linalg.norm(w))
    up = float(f[2] / fn) if fn > 0 else 0.0
    ratio_w = wn / earth.OMEGA_IE
    t0 = (ns[k * n] - ns[0]) / 1e9
    detail = (f'standstill at {t0:.0f}-{t0 + n / rate:.0f} s: |f| = {fn:.3f} m/s^2 (normal gravity {g:.3f}), '
              f'f along body z {up:+.2f}, |omega| = {wn:.2e} rad/s ({ratio_w:.1f} x earth rate)')
    bad = []
    if abs(fn - g) > LIMITS['gravity_rel'] * g:
        bad.append('|f| is not gravity: accelerometer not in m/s^2 (g units?)')
    if up < LIMITS['up_cos']:
        bad.append('f is not along +z: axes swapped or not FLU (REP-103)?')
    if ratio_w > LIMITS['earth_rate_factor']:
        bad.append(f'|omega| is {ratio_w:.0f} x earth rate: gyro in deg/s, or a large bias?')
    out.append(_f('standstill', 'warning' if bad else 'info', detail + ('; ' + '; '.join(bad) if bad else ''),
                  specific_force=fn, gravity=g, up=up, earth_rate_factor=ratio_w, t_s=t0))
    return out


def lever_findings(bag, cfg):
    """The bag's fixes against its reference with its lever arm (``graft_imu.leverarm.check_bag``)."""
    from graft_imu.bagio import BagError, BagReader
    from graft_imu.leverarm import check_bag
    try:
        with BagReader(bag) as reader:
            d = check_bag(reader)
    except (BagError, ValueError) as exc:
        return [_f('lever_arm', 'warning', f'lever arm check failed: {exc}')]
    if d is None:
        return []
    out = [_f('lever_arm', 'warning' if m in d['warnings'] else 'info', m.removeprefix('WARNING: '))
           for m in d['messages']]
    if cfg['ekf'].get('lever_arm') not in (None, []):
        out.append(_f('lever_arm', 'info', f'the experiment sets ekf.lever_arm {list(cfg["ekf"]["lever_arm"])} m FRD '
                      '(the check above uses the bag\'s)'))
    return out


def gnss_counts(record):
    c = ((record.get('counts') or {}).get('ekf') or {}).get('counts') or {}
    return c.get('gnss') or {}


def chain_findings(records, cfg):
    """Fixes used / gated per chain; whether every chain used the same fixes."""
    out = []
    clean = next((r for r in records if r.get('error_class') == 'none'), None)
    if clean is not None:
        g = gnss_counts(clean)
        rx, gated = g.get('received', 0), (g.get('rejected_by_reason') or {}).get('gated', 0)
        if rx and gated > LIMITS['gated_share'] * rx:
            out.append(_f('gnss_gated', 'warning', f'the clean chain gated {gated} of {rx} fixes: lever arm, '
                          'IMU units or the fixes\' covariance wrong?', gated=gated, received=rx))
    used = {r['name']: gnss_counts(r).get('processed') for r in records}
    vals = {v for v in used.values() if v is not None}
    if cfg.get('gnss_decisions') == 'shared' and clean is not None:
        g = gnss_counts(clean)
        out.append(_f('gnss_decisions', 'info', f'GNSS decisions shared: every chain used the '
                      f'{g.get("processed", 0)} fixes the clean chain used and rejected the '
                      f'{(g.get("rejected_by_reason") or {}).get("gated", 0)} its gate rejected'
                      + ('' if len(vals) <= 1 else f' (but chains used {min(vals)}-{max(vals)}: see the table)'),
                      used=g.get('processed', 0)))
    elif len(vals) > 1:
        out.append(_f('gnss_decisions', 'warning', f'chains used different fixes ({min(vals)}-{max(vals)} used; '
                      'gnss_decisions: own): a ratio may compare unlike data', used_min=min(vals),
                      used_max=max(vals)))
    return out


def _analyzer_rmse(info):
    """The RMSE (9,) of the run against its bag reference as its analyzer computed it (run.json
    ``rmse``: ``nav_errors.rmse`` of ``compute_errors`` of the solution against the reference samples
    it received, those of reference.npz, exact matching), when it did and the arrays are not newer
    than run.json; else None."""
    from .. import nav_errors as ne
    from ..runs import REFERENCE, RUN_JSON, SOLUTION
    m = info.meta
    cov, rm = m.get('coverage'), m.get('rmse')
    if (not m.get('reference_topic') or m.get('reference_run') or not isinstance(rm, dict)
            or not isinstance(cov, dict) or cov.get('tolerance_ns') != 0):
        return None
    try:
        t = (info.path / RUN_JSON).stat().st_mtime_ns
        if any((info.path / f).stat().st_mtime_ns > t for f in (SOLUTION, REFERENCE)):
            return None
        return np.array([np.nan if rm[c] is None else float(rm[c]) for c in ne.CHANNELS])
    except (OSError, KeyError, TypeError, ValueError):
        return None


def reference_findings(out_dir, cfg, sigma_h):
    """The clean smoothed run against the bag's own reference (when the bag has one)."""
    from .. import nav_errors as ne
    from ..runs import RunFormatError, load_run
    from .chains import clean_run_dir
    d = clean_run_dir(cfg, Path(out_dir) / 'runs')
    try:
        info = load_run(d)
        if not info.has_reference:
            return []
        r = _analyzer_rmse(info)
        if r is None:
            err = ne.compute_errors(info.load('solution'), info.load('reference'), info.datum_rad, 0,
                                    info.orientation_frame)
            r, _n = ne.rmse(err.values)
    except (RunFormatError, ne.NavErrorsError) as exc:
        return [_f('clean_vs_reference', 'warning', f'clean run against the bag reference: {exc}')]
    hor = float(math.hypot(r[0], r[1]))
    lim = LIMITS['ref_sigma'] * sigma_h + 0.01 if sigma_h else math.inf
    detail = (f"clean smoothed run against the bag's reference: RMSE horizontal {hor:.4f} m, down {r[2]:.4f} m, "
              f'yaw {r[8]:.4f} deg' + (f' (GNSS sigma_h {sigma_h:.3f} m)' if sigma_h else ''))
    bad = hor > lim
    return [_f('clean_vs_reference', 'warning' if bad else 'info',
               detail + ('; above 3 sigma_h: lever arm, units, time offset or the reference itself wrong?'
                         if bad else ''), rmse_h=hor, rmse_d=float(r[2]), rmse_yaw_deg=float(r[8]))]


def ratio_findings(out_dir, records):
    """Every ratio cell above 1.05, with its likely cause from budget.csv and the chains' GNSS use."""
    out_dir = Path(out_dir)
    try:
        ratios = list(csv.DictReader(open(out_dir / 'ratios.csv')))
        budget = {(b['grade'], b['mode'], b['channel'], b['source']): b
                  for b in csv.DictReader(open(out_dir / 'budget.csv'))}
    except OSError:
        return []
    used = {r['name']: gnss_counts(r).get('processed') for r in records}
    cells = []
    for r in ratios:
        for ch in CHANNELS:
            try:
                v = float(r[ch])
            except (KeyError, ValueError):
                continue
            if not v > LIMITS['ratio']:
                continue
            g, mode, cls = r['grade'], r['mode'], r['error_class']
            hi = r.get(f'{ch}_lo')
            ua, uc = used.get(f'{g}-all'), used.get(f'{g}-{cls}')
            fl = budget.get((g, mode, ch, 'floor'), {}).get('share_pct')
            res = budget.get((g, mode, ch, 'residual'), {}).get('share_pct')
            if ua is not None and uc is not None and ua != uc:
                why = f'different GNSS fixes ({uc} used vs {ua} in the all chain)'
            elif hi not in (None, '') and float(hi) <= 1.0:
                why = f'within the Monte Carlo interval (lower end {float(hi):.2f})'
            elif fl not in (None, '') and float(fl) >= 50.0:
                why = (f'GNSS floor {float(fl):.0f} % of ADEV^2_all: the class adds little to the floor, '
                       'the ratio is ~1 within one draw')
            elif res not in (None, ''):
                why = f'interaction of the error classes (residual {float(res):.0f} % of ADEV^2_all)'
            else:
                why = 'one random draw'
            cells.append(f'{g}/{mode}/{cls}/{ch} {v:.2f}: {why}')
    if not cells:
        return [_f('ratio_cells', 'info', f'no ratio cell above {LIMITS["ratio"]}')]
    return [_f('ratio_cells', 'info', f'{len(cells)} ratio cell(s) above {LIMITS["ratio"]}: ' + '; '.join(cells),
               cells=cells)]


def assess(out_dir, cfg, facts, records, data):
    """Every finding of the experiment in ``out_dir``; ``data``: the decoded bag (``batch.read_bag``)."""
    covs = [f[4] for f in data.fixes if f[5] > 0]
    sigma_h = float(np.median([math.sqrt(0.5 * (c[0] + c[4])) for c in covs])) if covs else 0.0
    gnss = (f'{len(data.fixes)} GNSS fixes ({len(data.fixes) / max(facts["duration_s"], 1e-9):.2f} Hz), '
            f'median sigma_h {sigma_h:.3f} m, {sum(1 for f in data.fixes if f[6] < 0)} without fix')
    out = [_f('bag', 'info', f'{facts["bag"]}: {facts["duration_s"]:.1f} s; {gnss}; datum from {facts["datum_source"]}')]
    out += [dict(f, severity=f.get('severity', 'warning')) for f in facts.get('data_quality') or []]
    out += lever_findings(facts['bag'], cfg)
    out += imu_findings(data)
    out += chain_findings(records, cfg)
    out += reference_findings(out_dir, cfg, sigma_h)
    out += ratio_findings(out_dir, records)
    return out


def markdown(findings, records):
    """The report.md section: the findings, then per chain the samples rejected and fixes used."""
    md = ['## Data quality', '']
    warn = [f for f in findings if f['severity'] == 'warning']
    md.append(f'**{len(warn)} warning(s).**' if warn else 'No warnings.')
    md.append('')
    for f in findings:
        md.append(f'- {"**warning** " if f["severity"] == "warning" else ""}{f["kind"]}: {f["detail"]}')
    md += ['', '| chains | IMU samples processed | IMU rejected | fixes used | fixes rejected (by reason) |',
           '|---|---|---|---|---|']
    rows = {}                        # chains with the same counts share a row
    for r in records:
        c = ((r.get('counts') or {}).get('ekf') or {}).get('counts') or {}
        imu, g = c.get('imu') or {}, c.get('gnss') or {}
        why = ', '.join(f'{k} {v}' for k, v in sorted((g.get('rejected_by_reason') or {}).items())) or '0'
        rows.setdefault((imu.get('processed', ''), imu.get('rejected', ''), g.get('processed', ''), why),
                        []).append(r['name'])
    for (p, rej, used, why), names in rows.items():
        who = ', '.join(names) if len(names) <= 4 else f'{names[0]} and {len(names) - 1} more'
        md.append(f'| {who} | {p} | {rej} | {used} | {why} |')
    return md + ['']


def insert_into_report(out_dir, lines):
    """Put ``lines`` at the top of report.md: after its title and opening paragraphs, before the
    first section (the budget headline)."""
    path = Path(out_dir) / 'report.md'
    text = path.read_text().splitlines()
    k = next((i for i, x in enumerate(text) if x.startswith('## ')), len(text))
    path.write_text('\n'.join(text[:k] + lines + text[k:]) + '\n')
