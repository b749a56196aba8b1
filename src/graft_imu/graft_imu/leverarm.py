"""The lever arm IMU -> GNSS antenna from data, and the fix-vs-reference residual check (one home:
``relacc-basebag`` at bag time, ``relacc-bag info``, the report's data-quality section).

Model.  A fix of the antenna at epoch k against the reference of the IMU point at the same stamp:

    r_k = NED(fix_k) - NED(ref_k)  (exact, via ECEF, in the local NED frame of the reference point)
    r_k = C_nb,k l + e_k,          e_k ~ N(0, diag(sigma_k^2))  (the fix's own sigmas)

with ``l`` the lever arm in the body frame FRD.  :func:`estimate` solves the weighted least squares
``l = (sum C_k^T W_k C_k)^-1 sum C_k^T W_k r_k`` over the drive: the attitude changes (turns, the
vehicle's roll and pitch) are what separate the three body components from each other.  Its 1-sigma
is the formal one scaled by ``sqrt(chi2 / dof)`` when that exceeds 1 (real fixes are often worse
than their stated sigmas); fixes beyond :data:`REJECT_SIGMA` (scaled) are left out and counted.
Time-correlated fix errors (real RTK/PPK, the ``gm``/``ppk`` models) make that formal sigma
optimistic (on the 600-s ``ppk`` demo drive by 20x in down).  So the stated ``sigma_frd`` is the
larger of the formal one and overlapping batch means of the score ``C_k^T W_k e_k`` over windows of
1/:data:`N_BLOCKS` of the fixes (what the residuals show of errors correlated over up to a window),
plus, in quadrature, the Gauss-Markov terms of the bag's GNSS error model when it stores one
(``relacc.gnss_model``), propagated exactly through the drive's attitudes: a north/east offset
slow over the drive averages out of the body components as the vehicle turns, a down one goes
straight into the down component.  Correlation longer than a window cannot be seen in the data:
without a stored model the message says so.  Limits: a constant offset between the fixes and the
reference (a datum or antenna-height error, a biased GNSS solution) goes into ``l`` (mostly its down
component) and is in no sigma.

:func:`residual_check` asks whether the fixes agree with the reference moved by a lever arm (the
bag's): ``z = e_k / sigma_k`` per axis; ``rms_z`` above :data:`K_SIGMA` is a warning (a lever arm
0.3 m wrong with centimetre fixes gives tens of sigma; the same error hides in 1-m fixes, where it
does not matter either).

Every function returns a plain dict (JSON-ready numbers and lists); :func:`check_bag` does it all
from a bag (fixes, ``/reference/odometry``, ``/datum``, ``/tf_static``).
"""
from __future__ import annotations

import json
import math

import numpy as np

from gnss_ins_ekf import attitude, contract, earth, frames

#: a fix-vs-reference RMS normalised residual above this many sigma is a warning
K_SIGMA = 3.0
#: fixes with a normalised residual above this (after scaling) are left out of the estimate
REJECT_SIGMA = 5.0
#: metadata.yaml custom_data key of the bag's lever arm record (JSON, :func:`record`)
METADATA_KEY = 'relacc.lever_arm'


def fix_offsets(fix_lat, fix_lon, fix_h, ref_lat, ref_lon, ref_h):
    """NED offsets (M, 3) [m] of the fixes from the reference points (geodetic, rad), exact."""
    return earth.geodetic_to_ned(np.asarray(fix_lat, float), np.asarray(fix_lon, float), np.asarray(fix_h, float),
                                 np.asarray(ref_lat, float), np.asarray(ref_lon, float), np.asarray(ref_h, float))


def _prepare(offsets_ned, q_nb, sigma_ned):
    r = np.asarray(offsets_ned, dtype=np.float64).reshape(-1, 3)
    c = attitude.quat_to_dcm(np.asarray(q_nb, dtype=np.float64).reshape(-1, 4))
    s = np.asarray(sigma_ned, dtype=np.float64).reshape(-1, 3)
    ok = np.isfinite(r).all(1) & np.isfinite(c.reshape(-1, 9)).all(1) & np.isfinite(s).all(1) & (s > 0).all(1)
    return r, c, s, ok


def _gnss_model(model):
    """``model`` as a ``gnss_sim.GnssErrorModel`` (it, or its metadata dict), or None (none, or an
    unreadable record: then the sigma says it lacks the long correlations)."""
    if model is None:
        return None
    from .gnss_sim import GnssErrorModel
    if isinstance(model, GnssErrorModel):
        return model
    try:
        return GnssErrorModel.from_dict(model)
    except (ValueError, TypeError):
        return None


def _block_cov(h, e, t, ninv, n_blocks):
    """Overlapping batch means of the score ``s_k = C_k^T W_k e_k`` (residuals ``e``): every window
    of ``b = n / n_blocks`` consecutive fixes, ``S_j`` its sum; ``Cov(sum s) = n^2 / (b (n - b)
    (n - b + 1)) sum_j S_j S_j^T`` (the sum of all ``s`` is zero at the fit, hence ``n - b``), and the
    estimate's ``N^-1 Cov N^-1``.  Sees errors correlated over up to about a window.  Returns (cov or
    None with fewer than 2 windows' worth, b, the window length [units of ``t``]: b fix intervals)."""
    n = len(t)
    bl = int(math.ceil(n / n_blocks))
    if bl < 1 or n - bl < 1 or n < 2 * bl:
        return None, bl, 0.0
    score = np.einsum('kaj,ka->kj', h, e)                           # (n, 3)
    cs = np.concatenate([np.zeros((1, 3)), np.cumsum(score, axis=0)])
    win = cs[bl:] - cs[:-bl]                                        # (n - b + 1, 3)
    omega = n * n / (bl * (n - bl) * (n - bl + 1.0)) * (win.T @ win)
    return ninv @ omega @ ninv, bl, float(bl * np.median(np.diff(t)))


def _model_cov(h, t, ninv, model):
    """Covariance of the estimate from the Gauss-Markov terms of the GNSS error ``model`` (exact
    linear propagation through the drive's attitudes: ``N^-1 sum_kl rho_kl h_k h_l^T N^-1`` per NED
    axis and term, ``rho_kl = sigma^2 exp(-|t_k - t_l| / tau)``; a forward recursion, O(fixes))."""
    if not model.terms:
        return np.zeros((3, 3))
    sig = np.stack([tm.axes()[0] for tm in model.terms])           # (T, 3) on N, E, D
    tau = np.stack([tm.axes()[1] for tm in model.terms])
    dt = np.diff(t)
    phi = np.exp(-np.maximum(dt, 0.0)[:, None, None] / tau[None])  # (m-1, T, 3)
    # h[k, a] = (C_k^T W_k)[:, a]: the body-frame effect of a unit error on NED axis a at fix k
    acc = np.zeros((3, 3))
    cur = np.zeros(tau.shape + (3,))                                # (T, 3 axes, 3 body)
    w = sig ** 2                                                    # (T, 3)
    for k in range(len(t)):
        if k:
            cur = cur * phi[k - 1][..., None]
        hk = h[k]                                                   # (3 axes, 3 body)
        cur = cur + hk[None]
        # sum_kl rho g_k g_l^T = sum_k (g_k S_k^T + S_k g_k^T - g_k g_k^T), S_k = sum_{l<=k} rho_kl g_l
        m = np.einsum('ta,ai,taj->ij', w, hk, cur)
        acc += m + m.T - np.einsum('ta,ai,aj->ij', w, hk, hk)
    return ninv @ acc @ ninv


#: the correlation-aware sigma's batch-means window: this fraction 1/N_BLOCKS of the (used) fixes
N_BLOCKS = 10


def estimate(offsets_ned, q_nb, sigma_ned, t=None, model=None, reject=REJECT_SIGMA, iterations=4,
             n_blocks=N_BLOCKS):
    """Weighted least squares of the lever arm (FRD) from fix offsets (M, 3) NED, the reference
    attitude ``q_nb`` (M, 4) and the fix sigmas (M, 3) NED (see the module text), at the fix times
    ``t`` (M,) [s] (None: evenly spaced), with the GNSS error ``model`` (``gnss_sim.GnssErrorModel``
    or its metadata dict) when known.  Returns a dict: ``lever_frd``, ``sigma_frd`` (1-sigma: the
    larger of ``sigma_formal_frd`` and ``sigma_blocks_frd``, with ``sigma_model_frd`` added in
    quadrature), ``n_fixes``, ``n_used``, ``n_rejected``, ``chi2_dof`` (before scaling), ``scale``,
    ``condition`` (of the normal matrix; large = a component the drive does not resolve),
    ``block_fixes``/``block_s`` (the batch-means window, fixes / s; ``block_s`` None without ``t``),
    ``model`` (the GNSS error model's description or None), or
    ``{'error': ...}`` with fewer than 3 usable fixes."""
    r, c, s, ok = _prepare(offsets_ned, q_nb, sigma_ned)
    n = len(r)
    tt = np.arange(n, dtype=np.float64) if t is None else np.asarray(t, dtype=np.float64).reshape(-1)
    if tt.shape[0] != n:
        raise ValueError(f'{tt.shape[0]} fix times for {n} fixes')
    ok &= np.isfinite(tt)
    gm = _gnss_model(model)
    use = ok.copy()
    out = None
    for _ in range(iterations):
        if np.count_nonzero(use) < 3:
            return {'error': f'{np.count_nonzero(use)} usable fixes (need 3)', 'n_fixes': int(n)}
        fit = use                                                 # the fixes of this cov, lev, w
        w = 1.0 / s[use] ** 2                                     # (m, 3)
        cu = c[use]
        nm = np.einsum('kij,ki,kil->jl', cu, w, cu)               # sum C^T W C
        b = np.einsum('kij,ki,ki->j', cu, w, r[use])              # sum C^T W r
        cov = np.linalg.inv(nm)
        lev = cov @ b
        e = r - np.einsum('kij,j->ki', c, lev)
        z2 = np.sum(e ** 2 / s ** 2, axis=1)
        dof = 3 * np.count_nonzero(use) - 3
        chi2_dof = float(np.sum(z2[use]) / dof) if dof > 0 else float('nan')
        scale = math.sqrt(max(1.0, chi2_dof)) if math.isfinite(chi2_dof) else 1.0
        out = {'lever_frd': [float(x) for x in lev],
               'sigma_formal_frd': [float(x) for x in np.sqrt(np.diag(cov)) * scale],
               'n_fixes': int(n), 'n_used': int(np.count_nonzero(use)),
               'n_rejected': int(np.count_nonzero(ok & ~use)), 'chi2_dof': chi2_dof, 'scale': scale,
               'condition': float(np.linalg.cond(nm))}
        new = ok & (z2 / 3.0 <= (reject * scale) ** 2)
        if np.array_equal(new, use):
            break
        use = new
    # correlation-aware sigma of the final fit
    order = np.argsort(tt[fit], kind='stable')
    tu = tt[fit][order]
    h = np.einsum('kai,ka->kai', c[fit], w)[order]        # h[k, a] = (C_k^T W_k)[:, a] (NED axis a -> body)
    eu = e[fit][order]
    bcov, bl, length = _block_cov(h, eu, tu, cov, n_blocks)
    formal = np.array(out['sigma_formal_frd'])
    blocks = formal * 0.0 if bcov is None else np.sqrt(np.maximum(np.diag(bcov), 0.0))
    mcov = None if gm is None else _model_cov(h, tu, cov, gm)
    msig = np.zeros(3) if mcov is None else np.sqrt(np.maximum(np.diag(mcov), 0.0))
    out.update({'sigma_frd': [float(x) for x in np.sqrt(np.maximum(formal, blocks) ** 2 + msig ** 2)],
                'sigma_blocks_frd': [float(x) for x in blocks], 'block_fixes': int(bl),
                'block_s': float(length) if t is not None else None,
                'sigma_model_frd': None if gm is None else [float(x) for x in msig],
                'model': None if gm is None else gm.describe()})
    return out


def residual_check(offsets_ned, q_nb, sigma_ned, lever_frd, k_sigma=K_SIGMA):
    """Fixes against the reference moved by ``lever_frd``: per axis ``z = e / sigma``.  Returns a
    dict: ``n``, ``rms_z`` (over fixes and axes), ``max_z``, ``frac_above_k`` (fixes with a
    normalised 3-D residual above ``k_sigma``), ``rms_h_m``/``rms_v_m`` (horizontal / vertical RMS
    residual [m]), ``mean_body_frd`` (mean residual in the body frame: the lever arm error it
    suggests), ``k_sigma``, ``warn`` (``rms_z > k_sigma``)."""
    r, c, s, ok = _prepare(offsets_ned, q_nb, sigma_ned)
    r, c, s = r[ok], c[ok], s[ok]
    if not len(r):
        return {'n': 0, 'warn': False, 'k_sigma': k_sigma}
    e = r - np.einsum('kij,j->ki', c, np.asarray(lever_frd, dtype=np.float64))
    z = e / s
    nz = np.sqrt(np.sum(z ** 2, axis=1) / 3.0)
    rms_z = float(np.sqrt(np.mean(z ** 2)))
    body = np.einsum('kji,kj->ki', c, e).mean(0)                   # C^T e, averaged
    return {'n': int(len(r)), 'rms_z': rms_z, 'max_z': float(np.max(np.abs(z))),
            'frac_above_k': float(np.mean(nz > k_sigma)),
            'rms_h_m': float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1)))),
            'rms_v_m': float(np.sqrt(np.mean(e[:, 2] ** 2))),
            'mean_body_frd': [float(x) for x in body], 'k_sigma': float(k_sigma), 'warn': bool(rms_z > k_sigma)}


def check(offsets_ned, q_nb, sigma_ned, lever_frd, lever_source='', k_sigma=K_SIGMA, t=None, model=None):
    """:func:`estimate` (fix times ``t`` [s], GNSS error ``model``) and :func:`residual_check` of the
    same fixes, with one-line ``messages`` (``warnings``: the lines that are warnings)."""
    est = estimate(offsets_ned, q_nb, sigma_ned, t=t, model=model)
    res = residual_check(offsets_ned, q_nb, sigma_ned, lever_frd, k_sigma)
    lv = [float(x) for x in lever_frd]
    d = {'lever_frd': lv, 'lever_source': lever_source, 'estimate': est, 'residual': res,
         'messages': [], 'warnings': []}
    if 'error' not in est:
        d['messages'].append('lever arm estimated from the fixes: ' + _fmt_lever(est))
    if res['n']:
        line = (f'fixes vs reference with the lever arm {_fmt_vec(lv)} m FRD ({lever_source or "given"}): '
                f'RMS {res["rms_z"]:.2f} sigma ({100 * res["rms_h_m"]:.2f} cm horizontal, '
                f'{100 * res["rms_v_m"]:.2f} cm vertical) over {res["n"]} fixes')
        if res['warn']:
            line = (f'WARNING: {line}, above {k_sigma:g} sigma: the lever arm (or the fixes, or the reference) '
                    f'is wrong; mean residual in the body frame {_fmt_vec(res["mean_body_frd"])} m FRD')
            d['warnings'].append(line)
        d['messages'].append(line)
    return d


def _fmt_vec(v):
    return '[' + ', '.join(f'{x:.4f}' for x in v) + ']'


def _fmt_lever(est):
    block = (f'{est["block_s"]:.0f} s' if est.get('block_s') is not None else f'{est["block_fixes"]} fixes')
    how = f'the larger of the formal and the spread over {block} blocks'
    if est.get('model'):
        how += f', plus the correlated errors of the bag\'s GNSS error model {est["model"].split(":")[0]}'
    else:
        how += (f'; fix errors correlated over longer than {block} are not in it (no GNSS error model '
                f'stored: a slow offset goes into the lever arm, mostly down)')
    return (f'{_fmt_vec(est["lever_frd"])} +- {_fmt_vec(est["sigma_frd"])} m FRD (1 sigma: {how}; '
            f'formal {_fmt_vec(est["sigma_formal_frd"])}; '
            f'{est["n_used"]} of {est["n_fixes"]} fixes, {est["n_rejected"]} left out, '
            f'chi2/dof {est["chi2_dof"]:.2f})')


def record(lever_frd, source, imu_frame, gnss_frame, checked=None):
    """The bag metadata record (``custom_data`` :data:`METADATA_KEY`, JSON string) of a lever arm:
    FRD and the tf translation (FLU), its source, the frames and the bag-time check (``check``)."""
    lv = [float(x) for x in lever_frd]
    d = {'lever_frd': lv, 'translation_flu': [float(x) for x in frames.frd_to_flu(np.array(lv))],
         'source': source, 'parent_frame': imu_frame, 'child_frame': gnss_frame}
    if checked is not None:
        d['estimate'] = checked['estimate']
        d['residual'] = checked['residual']
    return json.dumps(d, sort_keys=True)


# --- from a bag --------------------------------------------------------------------------------------
def _topic_of(reader, name, msgtype):
    info = reader.topics.get(name)
    if info is not None and info.msgtype == msgtype:
        return name
    cands = [t for t in reader.topics_of_type(msgtype) if t != contract.DATUM]
    return cands[0] if len(cands) == 1 else None


def _decode_topics(reader, wanted):
    """``{topic: wire.decode_batch of all its messages}`` for ``wanted`` = ``{topic: (msgtype,
    fields)}``, in one pass over the bag, block by block (its chunks: no Python work per message;
    an hour of reference odometry at 200 Hz took 7 s one message at a time), stacked; a topic
    without messages is None."""
    from gnss_ins_ekf import wire
    parts = {t: [] for t in wanted}
    for topic, _m, _ts, raws in reader.message_blocks(list(wanted)):
        if len(raws):
            parts[topic].append(wire.decode_batch(raws, *wanted[topic]))
    return {t: wire.stack(ps) for t, ps in parts.items()}


def check_bag(reader, k_sigma=K_SIGMA):
    """The lever arm check of a bag (``bagio.BagReader``): its fixes (NavSatFix, covariance as
    sigmas; type 0 skipped) against ``/reference/odometry`` (map ENU at ``/datum``, interpolated
    linearly to the fix stamps, attitude of the nearest sample), with the lever arm of its
    ``/tf_static`` (IMU frame = the reference's child_frame_id, antenna = the fixes' frame_id),
    else zero (what ekf_node would use).  Returns the dict of :func:`check` plus ``bag`` facts, or
    None when the bag has no fixes or no reference to check them against."""
    from .playback import static_transforms
    fix_t = _topic_of(reader, contract.GNSS_FIX, contract.NAVSATFIX)
    ref_t = _topic_of(reader, contract.REFERENCE_ODOMETRY, contract.ODOMETRY)
    if fix_t is None or ref_t is None or contract.DATUM not in reader.topics:
        return None
    datum = None
    for _t, mt, _ts, raw in reader.messages([contract.DATUM]):
        m = reader.decode(mt, raw)
        datum = (math.radians(m.latitude), math.radians(m.longitude), float(m.altitude))
        break
    got = _decode_topics(reader, {fix_t: (contract.NAVSATFIX, None),
                                  ref_t: (contract.ODOMETRY, ('position', 'orientation'))})
    fx, od = got[fix_t], got[ref_t]
    if datum is None or fx is None or od is None:
        return None
    ok = (fx['status'] >= 0) & (fx['position_covariance_type'] > 0)
    cov = fx['position_covariance']
    sig_ned = np.sqrt(np.abs(np.stack([cov[:, 4], cov[:, 0], cov[:, 8]], axis=1)))   # ENU diag -> NED
    ns = od['stamp_ns']
    fns = fx['stamp_ns']
    k = np.searchsorted(ns, fns, side='left')
    kc = np.minimum(k, len(ns) - 1)
    exact = ns[kc] == fns
    j1 = np.where(exact, kc, np.clip(k, 1, len(ns) - 1))
    j0 = np.where(exact, kc, j1 - 1)
    span = ns[j1] - ns[j0]
    use = ok & (exact | ((k > 0) & (k < len(ns)) & (span <= 1_000_000_000)))
    if not np.any(use):
        return None
    a = np.where(span > 0, (fns - ns[j0]) / np.maximum(span, 1), 0.0)[:, None]
    pos = od['position'][j0] * (1.0 - a) + od['position'][j1] * a
    near = np.where(a[:, 0] >= 0.5, j1, j0)
    lat, lon, h = frames.map_to_geodetic(pos[use], datum)
    q_nb = frames.map_ros_to_q_nb(od['orientation'][near][use], lat, lon, datum)
    off = fix_offsets(np.radians(fx['latitude'][use]), np.radians(fx['longitude'][use]), fx['altitude'][use],
                      lat, lon, h)
    imu_frame = od['child_frame_id'][0] if od.get('child_frame_id') else ''
    gnss_frame = fx['frame_id'][0]
    tf = static_transforms(reader)
    lever = frames.lever_arm_from_tf(tf, imu_frame, gnss_frame)
    source = f'/tf_static {imu_frame} -> {gnss_frame}'
    if lever is None:
        lever, source = np.zeros(3), f'none: no /tf_static {imu_frame} -> {gnss_frame}, zero as ekf_node'
    from .bagio import BagError, gnss_model
    try:
        model = gnss_model(reader)
    except BagError:
        model = None            # unreadable record: relacc-bag info says so; the sigma says it lacks it
    d = check(off, q_nb, sig_ned[use], lever, source, k_sigma, t=fns[use] * 1e-9, model=model)
    d['bag'] = {'fix_topic': fix_t, 'reference_topic': ref_t, 'fixes': int(len(fns)),
                'fixes_checked': int(np.count_nonzero(use)), 'imu_frame': imu_frame, 'gnss_frame': gnss_frame}
    return d

