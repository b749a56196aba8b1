"""Loosely coupled 21-state GNSS/INS EKF with closed-loop feedback and RTS smoothing (the core).

Pure numpy/numba, no ROS.  Model and state: :mod:`gnss_ins_ekf.ekf_math`; smoother:
:mod:`gnss_ins_ekf.smoother`; mechanization: :mod:`gnss_ins_ekf.strapdown` (imported, not copied).

Inputs (docs/conventions.md): IMU samples ``(t, dtheta, dvel)`` -- stamp [s] at the end of the
interval, FRD increments [rad, m/s] over ``(t_prev, t]`` (a ROS Imu's mean rates times the actual
interval: ``frames.ros_imu_to_increments``); GNSS fixes ``(t, lat, lon, h, cov_ned)`` -- antenna
position, geodetic [rad, m], covariance NED [m^2] (``frames.cov_enu_to_ned`` of the NavSatFix
covariance) or None.

Processing, per accepted IMU sample: compensation ``(inc - b dt) / (1 + s)`` with the current
sensor estimates, mechanization (``strapdown.ins_step_nb``), accumulation of the transition matrix
``Phi <- (I + F dt) Phi``.  The covariance is propagated only at *covariance epochs*: at the first
IMU sample at or after each time of the absolute grid ``k / cov_rate`` (so 1 Hz fixes on whole
seconds fall on grid epochs) and at every IMU sample that processes a GNSS fix, with ``P <- Phi P Phi^T +
Q`` (``ekf_math.process_noise``).  A fix stamped ``t_f`` is processed at the IMU sample whose
interval ``(t_prev, t]`` contains it, with the INS antenna position moved back to ``t_f`` along the
velocity (exact for the synthetic fixes on IMU stamps, and first order within one IMU interval
otherwise).  Update: Joseph form, chi-square gate on the NIS, closed-loop feedback of all 21 states.

IMU time gaps (an interval above ``gap_factor / imu_rate``; its increments hold the mean rates over
the gap): bridged in sub-steps of about ``1 / imu_rate`` with covariance epochs on the grid, at the
fixes inside the gap (each at its own time) and at the gap's end, where the navigation error that
the unknown motion inside the gap may leave is added (``ekf_math`` "IMU gaps"; ``_bridge_gap``).
Gate reset: after ``BadInputConfig.gate_reset_after`` consecutive gated fixes, the next fix that
fails it is used with the navigation block of the covariance scaled so that its NIS is 3 (the
filter, not a run of fixes, is then the likely outlier: e.g. a gap whose increments do not hold the
mean rates).  Both are counted and reported once.

Determinism: the whole state of the filter lives in a few arrays that one compiled kernel updates
sample by sample; feeding the same inputs one at a time or in chunks of any size gives bit-identical
numbers.  Stream contract (what a node must do): feed IMU samples and fixes in stamp order, a fix
before the IMU sample with the same stamp; a fix older than the start of the current IMU interval is
rejected as ``late``.

Bad input never raises from the per-sample calls: it is counted (``counts``) and, for the first
occurrence of each kind, reported once through ``logging`` (logger ``gnss_ins_ekf.ekf``) with the
stamp.  Malformed arguments (wrong shapes, non-positive rates) raise ``ValueError`` with one line.
"""
import dataclasses
import logging
import math
import os
from pathlib import Path

import numpy as np
from numba import njit

from . import attitude as att
from . import earth
from . import strapdown as sd
from .attitude import q2dcm_into_nb
from .ekf_math import (E_PM, E_SAMPLE, E_SENS, E_SLOT, E_T, G_NIS, G_RDIAG, G_STATUS, G_TFIX,
                       G_TSAMPLE, G_Z, GNSS_STATUS, N_PACK, O_DT, O_DTH, O_DVL, O_NAV, O_STD, O_T,
                       STATE_NAMES, U_EPOCH, U_PP, U_U, W_EP, W_GL, W_OUT, W_UP, accumulate_phi,
                       apply_correction, build_fdt, cholesky_inplace, correct_nav, gap_noise_end,
                       gap_pos_var_inside, gate_reset_factor, gnss_innovation, gnss_update, inflate_nav,
                       pack_sym, phi_to_record, process_noise, propagate_cov)
from .imu_model import ImuModel
from .smoother import rts_backward, rts_start, rts_steps, smooth_range, smooth_samples

log = logging.getLogger(__name__)
__all__ = ['EkfConfig', 'BadInputConfig', 'InitialState', 'GnssInsEkf', 'Solution', 'GnssLog', 'run',
           'error_state', 'nees', 'COUNT_NAMES', 'GNSS_STATUS', 'STATE_NAMES', 'DECISION_OWN', 'DECISION_ACCEPT',
           'DECISION_REJECT']

# --- counters (int64 array) ------------------------------------------------------------------------
COUNT_NAMES = ('imu_received', 'imu_processed', 'imu_rejected_nonfinite', 'imu_rejected_nonpositive_dt',
               'imu_rejected_before_init', 'imu_gaps', 'gnss_received', 'gnss_used', 'gnss_gated',
               'gnss_bad_innovation_cov', 'gnss_late', 'gnss_nonfinite', 'gnss_after_end',
               'gnss_cov_fallback', 'gnss_out_of_order', 'cov_not_pd', 'cov_epochs', 'update_epochs',
               'gnss_gate_resets', 'gnss_rejected_shared')
C = {n: i for i, n in enumerate(COUNT_NAMES)}
_C_RX, _C_PROC, _C_NONFIN, _C_NONPOS, _C_BEFORE, _C_GAPS = 0, 1, 2, 3, 4, 5
_C_GUSED, _C_GGATED, _C_GBADS, _C_GLATE = 7, 8, 9, 10
_C_NOTPD, _C_EPOCHS, _C_UPDEP, _C_RESETS, _C_GSHARED = 15, 16, 17, 18, 19
#: fix queue columns: t, lat, lon, h, R (9), decision (``DECISION_*``)
_GQ_W, _GQ_DEC = 14, 13
DECISION_OWN, DECISION_ACCEPT, DECISION_REJECT = -1.0, 0.0, 1.0
# --- float state -----------------------------------------------------------------------------------
_F_TPREV, _F_DTACC, _F_STARTED, _F_T0, _F_GRIDN, _F_GAPMAX, _F_GAPFIRST, _F_GAPDT = range(8)
_F_STD = 8            # 9 values: sigma of dr, dv, phi at the latest covariance epoch
_F_FORCE = 17         # force a covariance epoch at the next sample
_F_FIRST_NONFIN, _F_FIRST_NONPOS, _F_FIRST_BEFORE = 18, 19, 20   # stamps of the first rejections
_F_GAPLEN, _F_GAPTAU = 21, 22   # length of the gap being bridged, time into it [s] (0: no gap)
_F_NGATED = 23        # consecutive fixes rejected by the gate
_F_FIRST_RESET, _F_RESET_LAMBDA = 24, 25   # stamp and inflation factor of the first gate reset
_F_NEED = 26          # epoch/update rows the next sample needs (set when the kernel returns for room)
W_FS = 27
# --- configuration array ---------------------------------------------------------------------------
_K_LEVER, _K_DTNOM, _K_GAPF, _K_PERIOD, _K_GATE = 0, 3, 4, 5, 6
_K_DENS2 = 7          # VRW^2 (3), ARW^2 (3)
_K_PSD = 13           # 12
_K_INVTAU = 25        # 12
_K_GAPACC = 37        # gap_accel_change (N, E, D) [m/s^2]
_K_GAPVEL, _K_GAPATT = 40, 41   # gap_vel_sigma [m/s], gap_att_sigma [rad]
_K_RESETN = 42        # gate_reset_after (0: never)
W_CFG = 43
# kernel return codes
_RUN_DONE, _RUN_OUT_FULL, _RUN_EP_FULL, _RUN_UP_FULL, _RUN_GL_FULL = 0, 1, 2, 3, 4
_EPS_T = 1e-9


@njit(cache=True)
def _scratch():
    """Work arrays of :func:`_epoch`: C_nb (its first member, set by the caller), 21 x 21 (3),
    21 x 3 (2), 3 x 3 (2), 3-vectors (2), 21-vectors (2)."""
    return (np.empty((3, 3)), np.empty((21, 21)), np.empty((21, 21)), np.empty((21, 21)),
            np.empty((21, 3)), np.empty((21, 3)), np.empty((3, 3)), np.empty((3, 3)),
            np.empty(3), np.empty(3), np.empty(21), np.empty(21))


@njit(cache=True)
def _epoch(x, sens, p, phi, fs, cnt, cfg, ti, t_before, sample, gq, ght, ep, fills, bases, up, gl, w):
    """Covariance epoch at IMU sample ``sample`` (time ti): propagate P, process due fixes, record.

    ``w`` = :func:`_scratch` with ``w[0]`` = C_nb of the current attitude."""
    scratch_c, w21, wq, wt, pht, kk, s3, l3, z, la, dx, u = w
    process_noise(phi, scratch_c, cfg[_K_DENS2:_K_DENS2 + 6], cfg[_K_PSD:_K_PSD + 12], fs[_F_DTACC],
                  w21, wt, wq)
    propagate_cov(p, phi, wq, wt)
    glen = fs[_F_GAPLEN]
    inside = glen > 0.0 and fs[_F_GAPTAU] < glen - _EPS_T
    if glen > 0.0 and not inside:
        gap_noise_end(p, glen, cfg[_K_GAPACC:_K_GAPACC + 3], cfg[_K_GAPVEL], cfg[_K_GAPATT])
    for d in range(12):
        it = cfg[_K_INVTAU + d]
        if it > 0.0:
            sens[d] *= math.exp(-fs[_F_DTACC] * it)
    ke = fills[1]
    rec = ep[ke]
    rec[E_T] = ti
    rec[E_SAMPLE] = sample
    rec[E_SLOT] = -1.0
    pack_sym(p, rec[E_PM:E_PM + N_PACK])
    phi_to_record(phi, rec)
    for i in range(21):
        u[i] = 0.0
    nupd = 0
    head = ght[0]
    while head < ght[1] and gq[head, 0] <= ti + _EPS_T:
        tf = gq[head, 0]
        g = gl[fills[3]]
        g[G_TFIX] = tf
        g[G_TSAMPLE] = ti
        st = 3
        nis = math.nan
        for i in range(3):
            z[i] = math.nan
            g[G_RDIAG + i] = gq[head, 4 + 4 * i]
        dec = gq[head, _GQ_DEC]
        if dec == DECISION_REJECT and (tf > t_before + _EPS_T or (t_before == ti and abs(tf - ti) <= _EPS_T)):
            st = 6                       # a shared decision (another filter's gate) rejected it
            cnt[_C_GSHARED] += 1
        elif tf > t_before + _EPS_T or (t_before == ti and abs(tf - ti) <= _EPS_T):
            q2dcm_into_nb(x[6:10], scratch_c)
            gnss_innovation(x, scratch_c, cfg[_K_LEVER:_K_LEVER + 3], gq[head, 1], gq[head, 2],
                            gq[head, 3], max(ti - tf, 0.0), z, la)
            r = gq[head, 4:13].reshape((3, 3))
            if inside:
                # a fix inside a gap: the position there also carries the error of the unknown
                # motion up to that point of the gap, which the gap's end does not (yet) hold
                r = r.copy()
                for i in range(3):
                    r[i, i] += gap_pos_var_inside(fs[_F_GAPTAU], glen, cfg[_K_GAPACC + i])
                    g[G_RDIAG + i] = r[i, i]
            gate = cfg[_K_GATE] if dec != DECISION_ACCEPT else math.inf   # a shared acceptance: no gate
            st, nis = gnss_update(p, la, z, r, gate, dx, pht, kk, s3, l3, wt)
            nreset = cfg[_K_RESETN]
            if st == 1 and nreset > 0.0 and fs[_F_NGATED] >= nreset:
                # gate reset: after nreset consecutive gated fixes the filter, not the fixes, is
                # the likely culprit; scale the navigation covariance so that this fix's NIS is
                # the 3-dof mean (or half the gate) and use it
                lam = gate_reset_factor(p, la, z, r, min(3.0, 0.5 * cfg[_K_GATE]), np.empty((3, 3)), s3, l3)
                inflate_nav(p, lam)
                cnt[_C_RESETS] += 1
                if cnt[_C_RESETS] == 1:
                    fs[_F_FIRST_RESET] = tf
                    fs[_F_RESET_LAMBDA] = lam
                st, nis = gnss_update(p, la, z, r, cfg[_K_GATE], dx, pht, kk, s3, l3, wt)
            if st == 0:
                apply_correction(x, sens, dx)
                for i in range(21):
                    u[i] += dx[i]
                nupd += 1
                cnt[_C_GUSED] += 1
                fs[_F_NGATED] = 0.0
            elif st == 1:
                cnt[_C_GGATED] += 1
                fs[_F_NGATED] += 1.0
            else:
                cnt[_C_GBADS] += 1
        else:
            cnt[_C_GLATE] += 1
        g[G_STATUS] = st
        g[G_NIS] = nis
        for i in range(3):
            g[G_Z + i] = z[i]
        fills[3] += 1
        head += 1
    ght[0] = head
    if nupd > 0:
        ku = fills[2]
        rec[E_SLOT] = bases[2] + ku
        urec = up[ku]
        urec[U_EPOCH] = bases[1] + ke
        pack_sym(p, urec[U_PP:U_PP + N_PACK])
        for i in range(21):
            urec[U_U + i] = u[i]
        fills[2] += 1
        cnt[_C_UPDEP] += 1
    for d in range(12):
        rec[E_SENS + d] = sens[d]
    if not cholesky_inplace(p, wt):
        cnt[_C_NOTPD] += 1
        for i in range(21):                       # repair: keep the diagonal, drop correlations
            for j in range(21):
                if i != j:
                    p[i, j] = 0.0
            p[i, i] = max(p[i, i], 1e-30)
    for i in range(9):
        fs[_F_STD + i] = math.sqrt(max(p[i, i], 0.0))
    for i in range(21):
        for j in range(21):
            phi[i, j] = 1.0 if i == j else 0.0
    fs[_F_DTACC] = 0.0
    per = cfg[_K_PERIOD]
    if per > 0.0:
        n = fs[_F_GRIDN]
        while n * per <= ti + _EPS_T:
            n += 1.0
        fs[_F_GRIDN] = n
    fills[1] += 1
    cnt[_C_EPOCHS] += 1


@njit(cache=True)
def _write_out(row, ti, x, fs, dthc, dvc, dt):
    row[O_T] = ti
    for i in range(10):
        row[O_NAV + i] = x[i]
    for i in range(9):
        row[O_STD + i] = fs[_F_STD + i]
    for i in range(3):
        row[O_DTH + i] = dthc[i]
        row[O_DVL + i] = dvc[i]
    row[O_DT] = dt


@njit(cache=True)
def _step(x, sens, phi, fs, cfg, c, th, dv, h, fn, decay):
    """One mechanization step over ``h`` with the compensated increments ``th``, ``dv`` and its
    factor of the transition matrix; ``c`` receives C_nb of the new attitude."""
    sd.ins_step_nb(x, th, dv, h)
    q2dcm_into_nb(x[6:10], c)
    build_fdt(x[0], x[2], x[3], x[4], x[5], c, th, dv, h, sens, fn)
    for d in range(12):
        decay[d] = math.exp(-h * cfg[_K_INVTAU + d])
    accumulate_phi(phi, fn, decay)
    fs[_F_DTACC] += h


@njit(cache=True)
def _epoch_due(fs, gq, ght, tk, per):
    """A covariance epoch is due at ``tk``: a queued fix at or before it, or a grid time."""
    if ght[0] < ght[1] and gq[ght[0], 0] <= tk + _EPS_T:
        return True
    return per > 0.0 and tk >= fs[_F_GRIDN] * per - _EPS_T


@njit(cache=True)
def _bridge_gap(x, sens, p, phi, fs, cnt, cfg, ti, t_before, dt, dthc, dvc, sample, gq, ght,
                ep, fills, bases, up, gl, w, fn, decay, sth, sdv):
    """Propagate over an IMU gap ``(t_before, ti]`` whose compensated increments are ``dthc``, ``dvc``.

    The increments of a gap give only the mean angular rate and specific force over it.  The gap
    is mechanized in ``m = round(dt imu_rate)`` equal sub-steps with those mean rates: a single
    step would integrate the position with the trapezoid and rotate the velocity increment once
    over the whole gap (after 3 s in a turn: metres of position and 1.4 m/s of velocity error on
    the synthetic drive, against 3 m and 0.25 m/s in sub-steps); the sub-steps also build the
    transition matrix with the changing ``F`` and leave the two-sample memory with an increment of
    the nominal length (the next sample's coning/sculling terms compare equal intervals).
    Covariance epochs fall on the grid and on the fixes inside the gap (a fix is processed at the
    sub-step that contains it, its variance increased by ``ekf_math.gap_pos_var_inside``: the
    velocity and attitude there are off by the unknown motion, which the end of the gap no longer
    shows), and always at the gap's end, where ``ekf_math.gap_noise_end`` adds the error the
    unknown motion leaves.  The model and its calibration: ``ekf_math``, "IMU gaps"."""
    per = cfg[_K_PERIOD]
    m = max(1, int(round(dt / cfg[_K_DTNOM])))
    h = dt / m
    for a in range(3):
        sth[a] = dthc[a] / m
        sdv[a] = dvc[a] / m
    fs[_F_GAPLEN] = dt
    tb = t_before
    for k in range(1, m + 1):
        tk = ti if k == m else t_before + k * h
        _step(x, sens, phi, fs, cfg, w[0], sth, sdv, h, fn, decay)
        fs[_F_GAPTAU] = dt if k == m else k * h
        if k == m or _epoch_due(fs, gq, ght, tk, per):
            _epoch(x, sens, p, phi, fs, cnt, cfg, tk, tb, sample, gq, ght, ep, fills, bases, up, gl, w)
        tb = tk
    fs[_F_TPREV] = ti
    fs[_F_FORCE] = 0.0
    fs[_F_GAPLEN] = 0.0
    fs[_F_GAPTAU] = 0.0


@njit(cache=True, nogil=True)
def _forward_kernel(x, sens, p, phi, fs, cnt, cfg, gaps, t, dth, dvl, i0, gq, ght,
                    out, ep, up, gl, fills, bases):
    """Process IMU samples ``i0..`` of the chunk until done or an output block is full.

    Returns ``(next_index, code)``; all filter state is in the array arguments (see GnssInsEkf).
    """
    n = t.shape[0]
    w = _scratch()
    c = w[0]
    fn = np.zeros((9, 21))
    decay = np.empty(12)
    dthc = np.empty(3)
    dvc = np.empty(3)
    sth = np.empty(3)
    sdv = np.empty(3)
    dt_nom = cfg[_K_DTNOM]
    gap_lim = cfg[_K_GAPF] * dt_nom
    per = cfg[_K_PERIOD]
    for i in range(i0, n):
        ti = t[i]
        # room for this sample's records: a gap sample may hold an epoch at every grid time and
        # every fix inside the gap (checked before any state changes, so a retry is exact)
        need = 1
        tp = fs[_F_TPREV] if fs[_F_STARTED] != 0.0 else fs[_F_T0]
        if math.isfinite(ti) and math.isfinite(tp) and ti - tp > gap_lim:
            need = int((ti - tp) / per) + 2 if per > 0.0 else 1
            j = ght[0]
            while j < ght[1] and gq[j, 0] <= ti + _EPS_T:
                need += 1
                j += 1
        if fills[0] >= out.shape[0]:
            return i, _RUN_OUT_FULL
        if ep.shape[0] - fills[1] < need:
            fs[_F_NEED] = need
            return i, _RUN_EP_FULL
        if up.shape[0] - fills[2] < need:
            fs[_F_NEED] = need
            return i, _RUN_UP_FULL
        if gl.shape[0] - fills[3] < ght[1] - ght[0] + 1:
            return i, _RUN_GL_FULL
        cnt[_C_RX] += 1
        ok = math.isfinite(ti)
        for a in range(3):
            ok = ok and math.isfinite(dth[i, a]) and math.isfinite(dvl[i, a])
        if not ok:
            cnt[_C_NONFIN] += 1
            if cnt[_C_NONFIN] == 1:
                fs[_F_FIRST_NONFIN] = ti
            continue
        sample = float(cnt[_C_PROC])
        if fs[_F_STARTED] == 0.0:
            t0 = fs[_F_T0]
            if math.isnan(t0) or abs(ti - t0) <= _EPS_T:
                # the initial sample: the state is the initial state at its stamp; its increments
                # only serve as the "previous sample" of the two-sample corrections
                if math.isnan(t0):
                    fs[_F_T0] = ti
                for a in range(3):
                    dthc[a] = (dth[i, a] - sens[a] * dt_nom) / (1.0 + sens[6 + a])
                    dvc[a] = (dvl[i, a] - sens[3 + a] * dt_nom) / (1.0 + sens[9 + a])
                    x[10 + a] = dthc[a]
                    x[13 + a] = dvc[a]
                x[16] = dt_nom
                fs[_F_STARTED] = 1.0
                fs[_F_TPREV] = ti
                fs[_F_GRIDN] = math.floor(ti / per + 1e-6) + 1.0 if per > 0.0 else 0.0
                fs[_F_DTACC] = 0.0
                q2dcm_into_nb(x[6:10], c)
                _epoch(x, sens, p, phi, fs, cnt, cfg, ti, ti, sample, gq, ght, ep, fills, bases, up, gl, w)
                _write_out(out[fills[0]], ti, x, fs, dthc, dvc, 0.0)
                fills[0] += 1
                cnt[_C_PROC] += 1
                continue
            if ti < t0 - _EPS_T:
                cnt[_C_BEFORE] += 1
                if cnt[_C_BEFORE] == 1:
                    fs[_F_FIRST_BEFORE] = ti
                continue
            fs[_F_STARTED] = 1.0
            fs[_F_TPREV] = t0
            fs[_F_GRIDN] = math.floor(t0 / per + 1e-6) + 1.0 if per > 0.0 else 0.0
            fs[_F_FORCE] = 1.0
            x[16] = 0.0
        t_before = fs[_F_TPREV]
        dt = ti - t_before
        if not dt > 0.0:
            cnt[_C_NONPOS] += 1
            if cnt[_C_NONPOS] == 1:
                fs[_F_FIRST_NONPOS] = ti
            continue
        for a in range(3):
            dthc[a] = (dth[i, a] - sens[a] * dt) / (1.0 + sens[6 + a])
            dvc[a] = (dvl[i, a] - sens[3 + a] * dt) / (1.0 + sens[9 + a])
        if dt > gap_lim:
            cnt[_C_GAPS] += 1
            if cnt[_C_GAPS] == 1:
                fs[_F_GAPFIRST] = ti
                fs[_F_GAPDT] = dt
            fs[_F_GAPMAX] = max(fs[_F_GAPMAX], dt)
            k = cnt[_C_GAPS] - 1
            if k < gaps.shape[0]:
                gaps[k, 0] = ti
                gaps[k, 1] = dt
            _bridge_gap(x, sens, p, phi, fs, cnt, cfg, ti, t_before, dt, dthc, dvc, sample, gq, ght,
                        ep, fills, bases, up, gl, w, fn, decay, sth, sdv)
            _write_out(out[fills[0]], ti, x, fs, dthc, dvc, dt)
            fills[0] += 1
            cnt[_C_PROC] += 1
            continue
        _step(x, sens, phi, fs, cfg, c, dthc, dvc, dt, fn, decay)
        fs[_F_TPREV] = ti
        if fs[_F_FORCE] != 0.0 or _epoch_due(fs, gq, ght, ti, per):
            fs[_F_FORCE] = 0.0
            _epoch(x, sens, p, phi, fs, cnt, cfg, ti, t_before, sample, gq, ght, ep, fills, bases, up, gl, w)
        _write_out(out[fills[0]], ti, x, fs, dthc, dvc, dt)
        fills[0] += 1
        cnt[_C_PROC] += 1
    return n, _RUN_DONE


# ==================================================================================================
# Python API
# ==================================================================================================
def _vec3(name, x):
    try:
        a = np.array(np.broadcast_to(np.asarray(x, dtype=np.float64), (3,)))
    except (ValueError, TypeError):
        a = None
    if a is None or not np.all(np.isfinite(a)):
        raise ValueError(f'{name}: expected 3 finite numbers (or one for all axes), got {x!r}')
    return a


@dataclasses.dataclass(frozen=True)
class EkfConfig:
    """Filter parameters (the keys of ``config/ekf.yaml``; SI units, body FRD, NED).

    lever_arm: IMU -> GNSS antenna [m], FRD.  imu_rate [Hz]: nominal rate (gap detection: an interval
    above ``gap_factor / imu_rate`` is a gap, reported and bridged in sub-steps of about
    ``1 / imu_rate``, see :class:`BadInputConfig`; the initial sample's interval).  cov_rate [Hz]:
    covariance epochs on the grid ``k / cov_rate`` (0: only at GNSS fixes) -- the covariance is
    propagated, and the smoother stores, at those epochs.  gnss_sigma_ned [m]: fix
    sigma used when a fix has no valid covariance.  gate_probability: chi-square gate of the 3-dof
    NIS (1.0 disables it; gate reset: :class:`BadInputConfig`).  init_*_std: initial 1-sigma of
    the nav errors (position [m], velocity [m/s], attitude [rad] roll/pitch/yaw-like NED axes); the
    sensor states start at the model's steady-state sigma times ``init_sensor_std_scale``.
    """
    lever_arm: tuple = (0.0, 0.0, 0.0)
    imu_rate: float = 200.0
    gap_factor: float = 1.5
    cov_rate: float = 10.0
    gnss_sigma_ned: tuple = (0.02, 0.02, 0.04)
    gate_probability: float = 0.9999
    init_pos_std: tuple = (0.05, 0.05, 0.05)
    init_vel_std: tuple = (0.01, 0.01, 0.01)
    init_att_std: tuple = (1.0e-4, 1.0e-4, 5.0e-4)
    init_sensor_std_scale: float = 1.0

    def __post_init__(self):
        for f in ('lever_arm', 'gnss_sigma_ned', 'init_pos_std', 'init_vel_std', 'init_att_std'):
            object.__setattr__(self, f, tuple(_vec3(f'EkfConfig.{f}', getattr(self, f))))
        for f in ('gnss_sigma_ned', 'init_pos_std', 'init_vel_std', 'init_att_std'):
            if min(getattr(self, f)) <= 0.0:
                raise ValueError(f'EkfConfig.{f}: must be > 0, got {getattr(self, f)!r}')
        if not (math.isfinite(self.imu_rate) and self.imu_rate > 0):
            raise ValueError(f'EkfConfig.imu_rate: must be a finite rate > 0 Hz, got {self.imu_rate!r}')
        if not (self.gap_factor >= 1.0):
            raise ValueError(f'EkfConfig.gap_factor: must be >= 1, got {self.gap_factor!r}')
        if not (math.isfinite(self.cov_rate) and self.cov_rate >= 0):
            raise ValueError(f'EkfConfig.cov_rate: must be >= 0 Hz (0 = only at GNSS fixes), got {self.cov_rate!r}')
        if not (0.0 < self.gate_probability <= 1.0):
            raise ValueError(f'EkfConfig.gate_probability: must be in (0, 1], got {self.gate_probability!r}')
        if not (self.init_sensor_std_scale > 0):
            raise ValueError(f'EkfConfig.init_sensor_std_scale: must be > 0, got {self.init_sensor_std_scale!r}')

    @classmethod
    def from_dict(cls, d):
        """From a mapping with (a subset of) the field names; unknown keys are an error."""
        from .params import unknown_keys
        bad = unknown_keys(d, (f.name for f in dataclasses.fields(cls)), 'parameter')
        if bad:
            raise ValueError(f'EkfConfig: {bad}')
        return cls(**{k: (tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else v) for k, v in d.items()})

    @classmethod
    def from_yaml(cls, path):
        """Read a ROS 2 parameter file (``config/ekf.yaml`` layout): returns ``(config, other)`` with
        ``other`` the parameters that are not EkfConfig fields (e.g. ``grade``, ``smooth``)."""
        import yaml
        try:
            with open(path, encoding='utf-8') as fh:
                doc = yaml.safe_load(fh)
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f'{path}: cannot read EKF parameters: {exc}'.replace('\n', ' ')) from None
        params = None
        if isinstance(doc, dict):
            for node in doc.values():
                if isinstance(node, dict) and isinstance(node.get('ros__parameters'), dict):
                    params = node['ros__parameters']
                    break
        if params is None:
            raise ValueError(f'{path}: no "<node>: ros__parameters:" mapping found')
        names = {f.name for f in dataclasses.fields(cls)}
        try:
            cfg = cls.from_dict({k: v for k, v in params.items() if k in names})
        except ValueError as exc:
            raise ValueError(f'{path}: {exc}') from None
        return cfg, {k: v for k, v in params.items() if k not in names}

    @property
    def gate_threshold(self):
        """Chi-square (3 dof) NIS threshold of ``gate_probability`` (inf when 1)."""
        if self.gate_probability >= 1.0:
            return math.inf
        return chi2_3dof_isf(1.0 - self.gate_probability)


def chi2_3dof_isf(q):
    """The ``x`` with ``P(chi-square, 3 dof > x) = q`` for ``0 < q < 1`` (scipy's ``chdtri(3, q)``
    within 1e-13 relative for q <= 0.5, without importing scipy.special: 26 MB and 0.1 s).

    With ``y = sqrt(x / 2)`` the survival function is ``erfc(y) + 2 y exp(-y^2) / sqrt(pi)``, its
    derivative ``-4 y^2 exp(-y^2) / sqrt(pi)``: Newton steps kept inside a shrinking bracket."""
    if not 0.0 < q < 1.0:
        raise ValueError(f'chi2_3dof_isf: q must be in (0, 1), got {q!r}')
    c = 2.0 / math.sqrt(math.pi)
    lo, hi, y = 0.0, 30.0, 1.5
    for _ in range(200):
        e = math.exp(-y * y)
        f = math.erfc(y) + c * y * e - q
        if f > 0.0:
            lo = y
        else:
            hi = y
        d = -2.0 * c * y * y * e
        yn = y - f / d if d != 0.0 else 0.5 * (lo + hi)
        if not lo < yn < hi:
            yn = 0.5 * (lo + hi)
        if yn == y:
            break
        y = yn
    return 2.0 * y * y


@dataclasses.dataclass(frozen=True)
class BadInputConfig:
    """How the filter bridges IMU gaps and recovers from a run of gated fixes (SI units, NED).

    An IMU gap of T seconds (an interval above ``EkfConfig.gap_factor / imu_rate``; its increments
    give only the mean rates over it) is mechanized in sub-steps; the unknown motion inside it is
    modelled by (``ekf_math``, "IMU gaps"): gap_accel_change [m/s^2, N, E, D] 1-sigma of half the
    change of the acceleration across the gap (position error ``A T^2 / 6`` at its end, and the
    matching error at every fix inside it); gap_vel_sigma [m/s], gap_att_sigma [rad]: velocity and
    level-attitude error at the end of a 1-s gap (``sigma T^1.5``; yaw ``gap_att_sigma T^3 / 8``).
    The defaults cover the worst case measured on the synthetic land-vehicle drive (accelerations
    to 2.5 m/s^2, turns to 0.5 rad/s) at <= 2.7 sigma; raise them for a more agile vehicle.

    gate_reset_after: after this many consecutive fixes rejected by the chi-square gate, the next
    fix that fails it is used anyway, with the navigation block of the covariance scaled so that its
    NIS is 3 (a *gate reset*: counted as ``gnss_gate_resets``, reported once; 0 disables it).

    Kept apart from :class:`EkfConfig` because every EkfConfig field is an ekf_node parameter that
    config/ekf.yaml and config/ekf_node.yaml must list.
    """
    gap_accel_change: tuple = (0.8, 0.8, 0.1)
    gap_vel_sigma: float = 0.03
    gap_att_sigma: float = 1.0e-3
    gate_reset_after: int = 5

    def __post_init__(self):
        a = _vec3('BadInputConfig.gap_accel_change', self.gap_accel_change)
        if a.min() < 0.0:
            raise ValueError(f'BadInputConfig.gap_accel_change: must be >= 0, got {self.gap_accel_change!r}')
        object.__setattr__(self, 'gap_accel_change', tuple(float(v) for v in a))
        for f in ('gap_vel_sigma', 'gap_att_sigma'):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f'BadInputConfig.{f}: must be a finite number >= 0, got {v!r}')
        v = self.gate_reset_after
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f'BadInputConfig.gate_reset_after: must be an integer >= 0 (0 = never), got {v!r}')


@dataclasses.dataclass(frozen=True)
class InitialState:
    """Navigation state at ``t`` (None: at the first IMU sample): lat, lon [rad], h [m], v_ned [m/s],
    q_nb [w, x, y, z]; optional 1-sigma overrides of the config's init_*_std."""
    lat: float
    lon: float
    h: float
    v_ned: tuple
    q_nb: tuple
    t: float = None
    pos_std: tuple = None
    vel_std: tuple = None
    att_std: tuple = None

    @classmethod
    def from_euler(cls, lat, lon, h, v_ned, rpy, t=None, **kw):
        """From Euler ZYX roll, pitch, yaw [rad] (NED/FRD)."""
        return cls(lat, lon, h, tuple(v_ned), tuple(att.euler_to_quat(np.asarray(rpy, float))), t=t, **kw)

    def with_error(self, err):
        """This state with the navigation error ``err`` (9,) added, in the filter's error definitions
        (dr NED [m], dv [m/s], phi [rad]; the exact inverse of :func:`error_state`'s nav part) --
        e.g. an initial error drawn from P0 for a Monte Carlo run."""
        nav = np.r_[self.lat, self.lon, self.h, self.v_ned, self.q_nb]
        correct_nav(nav, -np.asarray(err, dtype=np.float64))
        return dataclasses.replace(self, lat=float(nav[0]), lon=float(nav[1]), h=float(nav[2]),
                                   v_ned=tuple(nav[3:6]), q_nb=tuple(nav[6:10]))


class _Blocks:
    """Rows written by the kernel into fixed blocks (no reallocation, no copy while running)."""

    def __init__(self, width, rows):
        self.width = width
        self.done = []
        self.cur = np.empty((max(int(rows), 1), width))

    def roll(self, filled, rows):
        self.done.append(self.cur[:filled])
        self.cur = np.empty((max(int(rows), 1), self.width))

    def total(self, filled):
        return sum(b.shape[0] for b in self.done) + filled

    def consolidate(self, filled):
        """One (n, width) array of all rows; frees the blocks while copying."""
        if not self.done:
            return self.cur[:filled]
        out = np.empty((self.total(filled), self.width))
        k = 0
        blocks = self.done + [self.cur[:filled]]
        self.done, self.cur = [], np.empty((1, self.width))
        while blocks:
            b = blocks.pop(0)
            out[k:k + b.shape[0]] = b
            k += b.shape[0]
            del b
        return out


#: block sizes of a filter with ``spill_dir``: forward rows and epoch records per write
SPILL_ROWS, SPILL_EPOCHS = 16384, 512


class SpilledSolution:
    """The forward solution of a filter made with ``spill_dir``: ``len`` samples whose rows (the
    :class:`Solution` rows plus the compensated increments, ``W_OUT`` columns) are in its spill
    file until :meth:`GnssInsEkf.smooth_to`; ``counts``, ``gnss`` as a :class:`Solution`'s."""

    def __init__(self, f):
        self._f = f
        self.counts = f.counts
        self.n = f._out.n

    def __len__(self):
        return self.n

    def rows(self, a, b):
        """Forward rows of samples ``a .. b - 1``."""
        return self._f._out.read(a, b)


@dataclasses.dataclass
class EpochEstimates:
    """Sensor estimates at every covariance epoch (K): ``t``, forward ``sensors`` (K, 12) b_g
    [rad/s], b_a [m/s^2], s_g, s_a [-] and their 1-sigma ``sensors_std``, the smoothed ones
    ``smoothed``, ``smoothed_std``; ``not_pd``: epochs the smoother could not use."""
    t: np.ndarray
    sensors: np.ndarray
    sensors_std: np.ndarray
    smoothed: np.ndarray
    smoothed_std: np.ndarray
    not_pd: int


class _SpillBlocks(_Blocks):
    """Rows written by the kernel into one reused block; every full block is appended to a file
    (``spill_dir`` of :class:`GnssInsEkf`: memory independent of the input's length)."""

    def __init__(self, width, rows, path):
        super().__init__(width, rows)
        self.path = Path(path)
        self.file = open(self.path, 'w+b')
        self.n = 0
        self.last = None                 # the latest row written to the file

    def roll(self, filled, rows):
        if filled:
            self.cur[:filled].tofile(self.file)
            self.n += filled
            self.last = self.cur[filled - 1].copy()
        if max(int(rows), 1) > self.cur.shape[0]:
            self.cur = np.empty((max(int(rows), 1), self.width))

    def total(self, filled):
        return self.n + filled

    def close(self, filled):
        """Write the rows still in the block; the file then holds all ``n`` rows."""
        self.roll(filled, 1)
        self.cur = np.empty((1, self.width))
        self.file.flush()

    def read(self, a, b):
        """Rows ``a .. b - 1`` (a new array)."""
        a, b = int(a), int(b)
        out = np.empty((max(b - a, 0), self.width))
        if b > a:
            got = os.preadv(self.file.fileno(), [memoryview(out).cast('B')], a * self.width * 8)
            if got != out.nbytes:
                raise OSError(f'{self.path}: short read ({got} of {out.nbytes} bytes at row {a})')
        return out

    def consolidate(self, filled):
        raise RuntimeError('GnssInsEkf: the rows are in a spill file (spill_dir); read them with rows()')

    def discard(self):
        self.file.close()
        self.path.unlink(missing_ok=True)


class Solution:
    """A navigation solution at every processed IMU sample (forward filter or smoother).

    Arrays (N = processed samples): ``t`` (N,), ``lat, lon, h`` (N,), ``v_ned`` (N, 3), ``q_nb``
    (N, 4), ``rpy`` (N, 3) Euler ZYX [rad]; ``std`` (N, 9): 1-sigma of the position [m, NED],
    velocity [m/s] and attitude [rad] errors (forward: at the latest covariance epoch; smoothed:
    interpolated between epochs).  Per covariance epoch (K): ``epoch_t``, ``sensors`` (K, 12) the
    estimates of b_g [rad/s], b_a [m/s^2], s_g, s_a [-], ``sensors_std`` (K, 12).
    """

    def __init__(self, rows, epoch_t, sensors, sensors_std, counts=None):
        self.t = rows[:, O_T]
        self.lat = rows[:, O_NAV]
        self.lon = rows[:, O_NAV + 1]
        self.h = rows[:, O_NAV + 2]
        self.v_ned = rows[:, O_NAV + 3:O_NAV + 6]
        self.q_nb = rows[:, O_NAV + 6:O_NAV + 10]
        self.std = rows[:, O_STD:O_STD + 9]
        self.epoch_t = epoch_t
        self.sensors = sensors
        self.sensors_std = sensors_std
        self.counts = counts

    @property
    def rpy(self):
        return att.quat_to_euler(self.q_nb)

    @property
    def pos_std(self):
        return self.std[:, 0:3]

    @property
    def vel_std(self):
        return self.std[:, 3:6]

    @property
    def att_std(self):
        return self.std[:, 6:9]

    def __len__(self):
        return self.t.shape[0]


class GnssInsEkf:
    """Forward filter and smoother for one stream (see the module docstring).

    ``imu``: :class:`ImuModel` (the filter's Q and the sensor states' initial sigma); ``init``:
    :class:`InitialState`; ``config``: :class:`EkfConfig`; ``expected_samples``/``expected_duration``:
    sizes of the first storage blocks (batch use; any value works, blocks are added as needed).

    Stream use: ``add_gnss(...)`` / ``add_imu(...)`` in stamp order, ``finish()`` at the end of the
    input, then ``smooth()``.  ``last`` is the latest forward solution row (for a node's output).
    """

    def __init__(self, imu, init, config=EkfConfig(), expected_samples=65536, expected_duration=None,
                 bad_input=BadInputConfig(), spill_dir=None):
        if not isinstance(imu, ImuModel):
            raise ValueError(f'GnssInsEkf: imu must be an ImuModel, got {type(imu).__name__}')
        if not isinstance(bad_input, BadInputConfig):
            raise ValueError(f'GnssInsEkf: bad_input must be a BadInputConfig, got {type(bad_input).__name__}')
        self.imu = imu
        self.config = config
        self.bad_input = bad_input
        self.init = init
        cfg = np.zeros(W_CFG)
        cfg[_K_LEVER:_K_LEVER + 3] = config.lever_arm
        cfg[_K_DTNOM] = 1.0 / config.imu_rate
        cfg[_K_GAPF] = config.gap_factor
        cfg[_K_PERIOD] = 1.0 / config.cov_rate if config.cov_rate > 0 else 0.0
        cfg[_K_GATE] = config.gate_threshold
        cfg[_K_DENS2:_K_DENS2 + 3] = imu.accel_vrw ** 2
        cfg[_K_DENS2 + 3:_K_DENS2 + 6] = imu.gyro_arw ** 2
        cfg[_K_PSD:_K_PSD + 12] = imu.sensor_psd()
        tau = imu.sensor_tau()
        cfg[_K_INVTAU:_K_INVTAU + 12] = np.where(np.isfinite(tau), 1.0 / np.where(np.isfinite(tau), tau, 1.0), 0.0)
        cfg[_K_GAPACC:_K_GAPACC + 3] = bad_input.gap_accel_change
        cfg[_K_GAPVEL] = bad_input.gap_vel_sigma
        cfg[_K_GAPATT] = bad_input.gap_att_sigma
        cfg[_K_RESETN] = bad_input.gate_reset_after
        self._cfg = cfg
        self._inv_tau = np.ascontiguousarray(cfg[_K_INVTAU:_K_INVTAU + 12])
        q = np.asarray(init.q_nb, dtype=np.float64)
        vals = [init.lat, init.lon, init.h, *np.asarray(init.v_ned, float), *q]
        if len(vals) != 10 or not np.all(np.isfinite(vals)) or not abs(np.linalg.norm(q) - 1.0) < 1e-6:
            raise ValueError(f'InitialState: need finite lat, lon, h, v_ned (3), unit q_nb (4); got {init!r}')
        self._x = sd.make_state(init.lat, init.lon, init.h, init.v_ned, q)
        self._sens = np.zeros(12)
        nav_std = [_vec3(f'InitialState.{k}_std', config_v if v is None else v) for k, v, config_v in
                   (('pos', init.pos_std, config.init_pos_std), ('vel', init.vel_std, config.init_vel_std),
                    ('att', init.att_std, config.init_att_std))]
        std = np.concatenate(nav_std + [imu.sensor_sigma() * config.init_sensor_std_scale])
        if np.any(std[:9] <= 0):
            raise ValueError(f'InitialState: initial sigmas must be > 0, got {std[:9].tolist()}')
        if np.any(std[9:] <= 0):
            std[9:] = np.maximum(std[9:], 1e-12)      # a state the model says is exactly zero
        self._p = np.diag(std ** 2)
        self.p0 = self._p.copy()
        self._phi = np.eye(21)
        self._fs = np.zeros(W_FS)
        self._fs[_F_T0] = math.nan if init.t is None else float(init.t)
        self._fs[_F_FIRST_NONFIN:_F_FIRST_BEFORE + 1] = math.nan
        self._fs[_F_FIRST_RESET] = math.nan
        self._cnt = np.zeros(len(COUNT_NAMES), dtype=np.int64)
        self._gaps = np.zeros((100, 2))
        self._fills = np.zeros(4, dtype=np.int64)
        self._bases = np.zeros(4, dtype=np.int64)
        # first blocks sized for the expected input (epochs: the grid plus up to one fix per second)
        dur = 327.0 if expected_duration is None else float(expected_duration)
        self._rows = (int(expected_samples) + 1, int(dur * config.cov_rate + dur) + 8, int(dur) + 8, int(dur) + 8)
        self._out, self._ep, self._up, self._gl = (_Blocks(w, r) for w, r in zip((W_OUT, W_EP, W_UP, W_GL), self._rows))
        self._spill = spill_dir is not None
        if self._spill:         # the per-sample rows and the epoch records go to files, block by block
            d = Path(spill_dir)
            self._rows = (SPILL_ROWS, SPILL_EPOCHS) + self._rows[2:]
            self._out = _SpillBlocks(W_OUT, SPILL_ROWS, d / f'forward-rows-{os.getpid()}-{id(self)}.f64')
            self._ep = _SpillBlocks(W_EP, SPILL_EPOCHS, d / f'epochs-{os.getpid()}-{id(self)}.f64')
        self._gq = np.zeros((64, _GQ_W))
        self._ght = np.zeros(2, dtype=np.int64)
        self._gcnt = {'gnss_received': 0, 'gnss_nonfinite': 0, 'gnss_cov_fallback': 0,
                      'gnss_out_of_order': 0, 'gnss_after_end': 0}
        self._gnss_last_t = -math.inf
        self._r_fallback = np.diag(np.asarray(config.gnss_sigma_ned) ** 2)
        self._warned = set()
        self._finished = None
        self._smoothed = None
        self._smoothed_cov = False

    # --- input ------------------------------------------------------------------------------------
    def _warn_once(self, key, msg):
        if key not in self._warned:
            self._warned.add(key)
            log.warning('%s (reported once; see counts)', msg)

    def set_lever_arm(self, lever_arm):
        """Set the lever arm IMU -> antenna [m, FRD] used by the fixes added from now on (a stream
        that learns it after the filter started, before its first fix: gnss_ins_ekf.stream)."""
        lv = tuple(_vec3('lever_arm', lever_arm))
        self.config = dataclasses.replace(self.config, lever_arm=lv)
        self._cfg[_K_LEVER:_K_LEVER + 3] = lv

    def add_gnss(self, t, lat, lon, h, cov_ned=None, decision=DECISION_OWN):
        """Queue one antenna fix (t [s], lat/lon [rad], h [m], cov_ned (3, 3) [m^2] or None).
        ``decision``: ``DECISION_OWN`` (this filter's chi-square gate), ``DECISION_ACCEPT`` (used
        without gate) or ``DECISION_REJECT`` (not used: status ``rejected_shared``) -- another
        filter's decision on the same fix (paired GNSS decisions across chains).

        Returns False if the fix is rejected at once (non-finite, out of order, after finish)."""
        self._gcnt['gnss_received'] += 1
        if self._finished is not None:
            self._gcnt['gnss_after_end'] += 1
            return False
        t, lat, lon, h = float(t), float(lat), float(lon), float(h)
        if not all(map(math.isfinite, (t, lat, lon, h))):
            self._gcnt['gnss_nonfinite'] += 1
            self._warn_once('gnss_nonfinite', f'GNSS fix at t={t!r}: non-finite position, rejected')
            return False
        if t < self._gnss_last_t:
            self._gcnt['gnss_out_of_order'] += 1
            self._warn_once('gnss_order', f'GNSS fix at t={t!r} older than the previous fix '
                                          f't={self._gnss_last_t!r}: rejected (feed fixes in stamp order)')
            return False
        self._gnss_last_t = t
        r = self._check_cov(t, cov_ned)
        if self._ght[1] >= self._gq.shape[0]:
            live = self._gq[self._ght[0]:self._ght[1]]
            grown = np.zeros((max(64, 2 * live.shape[0] + 1), _GQ_W))
            grown[:live.shape[0]] = live
            self._gq = grown
            self._ght[:] = (0, live.shape[0])
        row = self._gq[self._ght[1]]
        row[0:4] = (t, lat, lon, h)
        row[4:13] = r.ravel()
        row[_GQ_DEC] = decision
        self._ght[1] += 1
        return True

    def _check_cov(self, t, cov):
        if cov is not None:
            r = np.asarray(cov, dtype=np.float64)
            if r.shape == (3, 3) and np.all(np.isfinite(r)) and np.all(np.diag(r) > 0):
                r = 0.5 * (r + r.T)
                try:
                    np.linalg.cholesky(r)
                    return r
                except np.linalg.LinAlgError:
                    pass
        self._gcnt['gnss_cov_fallback'] += 1
        if cov is not None:
            self._warn_once('gnss_cov', f'GNSS fix at t={t!r}: covariance not positive definite '
                                        f'({np.asarray(cov).ravel().tolist()}); using gnss_sigma_ned = '
                                        f'{list(self.config.gnss_sigma_ned)} m')
        return self._r_fallback

    def add_gnss_arrays(self, t, lat, lon, h, cov_ned=None):
        """Queue many fixes; ``cov_ned`` (N, 3, 3), (N, 3) sigmas [m], or None."""
        t = np.asarray(t, dtype=np.float64).ravel()
        n = t.shape[0]
        lat, lon, h = (np.broadcast_to(np.asarray(a, dtype=np.float64), (n,)) for a in (lat, lon, h))
        if cov_ned is not None:
            cov_ned = np.asarray(cov_ned, dtype=np.float64)
            if cov_ned.shape == (n, 3):
                cov_ned = np.einsum('ni,ij->nij', cov_ned ** 2, np.eye(3))
            elif cov_ned.shape != (n, 3, 3):
                raise ValueError(f'add_gnss_arrays: cov_ned must be (N, 3, 3) or sigmas (N, 3), got {cov_ned.shape}')
        for k in range(n):
            self.add_gnss(t[k], lat[k], lon[k], h[k], None if cov_ned is None else cov_ned[k])

    def add_imu(self, t, dtheta, dvel):
        """Process one IMU sample; returns True if it was accepted (then ``last`` is its solution)."""
        before = self._cnt[_C_PROC]
        self._run(np.array([float(t)]), np.asarray(dtheta, dtype=np.float64).reshape(1, 3),
                  np.asarray(dvel, dtype=np.float64).reshape(1, 3))
        return bool(self._cnt[_C_PROC] > before)

    def add_imu_arrays(self, t, dtheta, dvel):
        """Process a chunk of IMU samples: t (N,), dtheta/dvel (N, 3) FRD increments."""
        t = np.ascontiguousarray(t, dtype=np.float64)
        dth = np.ascontiguousarray(dtheta, dtype=np.float64)
        dvl = np.ascontiguousarray(dvel, dtype=np.float64)
        if t.ndim != 1 or dth.shape != (t.shape[0], 3) or dvl.shape != (t.shape[0], 3):
            raise ValueError(f'add_imu_arrays: need t (N,), dtheta (N, 3), dvel (N, 3); got '
                             f'{t.shape}, {dth.shape}, {dvl.shape}')
        self._run(t, dth, dvl)

    def _run(self, t, dth, dvl):
        if self._finished is not None:
            raise RuntimeError('GnssInsEkf: input after finish()')
        i = 0
        while True:
            i, code = _forward_kernel(self._x, self._sens, self._p, self._phi, self._fs, self._cnt,
                                      self._cfg, self._gaps, t, dth, dvl, i, self._gq, self._ght,
                                      self._out.cur, self._ep.cur, self._up.cur, self._gl.cur,
                                      self._fills, self._bases)
            if code == _RUN_DONE:
                break
            j = code - 1
            store = (self._out, self._ep, self._up, self._gl)[j]
            rows = max(self._rows[j], 2 * int(self._ght[1] - self._ght[0]) + 2) if j == 3 else self._rows[j]
            rows = max(rows, int(self._fs[_F_NEED]))
            self._fs[_F_NEED] = 0.0
            store.roll(int(self._fills[j]), max(rows, 1024))
            self._bases[j] += self._fills[j]
            self._fills[j] = 0
        self._report()

    def _report(self):
        c, fs = self._cnt, self._fs
        if c[_C_NONFIN]:
            self._warn_once('imu_nonfinite', f'IMU sample at t={float(fs[_F_FIRST_NONFIN])!r}: non-finite stamp '
                                             f'or increment, rejected')
        if c[_C_NONPOS]:
            self._warn_once('imu_nonpos', f'IMU sample at t={float(fs[_F_FIRST_NONPOS])!r}: stamp not after the '
                                          f'previous sample, rejected')
        if c[_C_BEFORE]:
            self._warn_once('imu_before', f'IMU sample at t={float(fs[_F_FIRST_BEFORE])!r}: before the initial '
                                          f'state time t={float(fs[_F_T0])!r}, rejected')
        if c[_C_GAPS]:
            self._warn_once('imu_gap', f'IMU time gap of {fs[_F_GAPDT]:.6g} s ending at t={float(fs[_F_GAPFIRST])!r} '
                                       f'(nominal {1.0 / self.config.imu_rate:.6g} s): bridged in sub-steps, '
                                       f'covariance inflated for the unknown motion inside it')
        if c[_C_RESETS]:
            self._warn_once('gate_reset', f'GNSS fix at t={float(fs[_F_FIRST_RESET])!r}: '
                                          f'{self.bad_input.gate_reset_after} consecutive fixes failed the '
                                          f'chi-square gate; navigation covariance scaled by '
                                          f'{fs[_F_RESET_LAMBDA]:.3g} and the fix used (gate reset)')
        if c[_C_NOTPD]:
            self._warn_once('cov', 'EKF covariance lost positive definiteness; repaired')

    @property
    def n_processed(self):
        """IMU samples accepted so far (= forward output rows)."""
        return int(self._cnt[_C_PROC])

    def last_rows(self, n):
        """The latest ``n`` forward output rows (n, W_OUT) as a new array, oldest first
        (columns ``O_T``, ``O_NAV`` + lat, lon, h, v_ned, q_nb, ``O_STD`` + 9 sigmas, ...)."""
        n = int(n)
        if n < 0 or n > self.n_processed:
            raise ValueError(f'last_rows: {n} rows asked, {self.n_processed} processed')
        filled = int(self._fills[0])
        if self._spill:
            if n <= filled:
                return self._out.cur[filled - n:filled].copy()
            m = self._out.n
            return np.concatenate([self._out.read(m - (n - filled), m), self._out.cur[:filled]])
        parts, need = [self._out.cur[max(filled - n, 0):filled]], n - min(n, filled)
        for b in reversed(self._out.done):
            if need <= 0:
                break
            parts.append(b[max(b.shape[0] - need, 0):])
            need -= parts[-1].shape[0]
        return np.concatenate(parts[::-1]) if len(parts) > 1 else parts[0].copy()

    @property
    def last(self):
        """The latest forward solution row as a dict (t, lat, lon, h, v_ned, q_nb, std), or None."""
        if self._cnt[_C_PROC] == 0:
            return None
        if self._fills[0] > 0:
            r = self._out.cur[self._fills[0] - 1]
        else:
            r = self._out.last if self._spill else self._out.done[-1][-1]
        return dict(t=r[O_T], lat=r[O_NAV], lon=r[O_NAV + 1], h=r[O_NAV + 2], v_ned=r[O_NAV + 3:O_NAV + 6].copy(),
                    q_nb=r[O_NAV + 6:O_NAV + 10].copy(), std=r[O_STD:O_STD + 9].copy())

    @property
    def counts(self):
        """Counters (dict): IMU received/processed/rejected by reason, gaps, GNSS used/rejected by reason."""
        d = {n: int(v) for n, v in zip(COUNT_NAMES, self._cnt)}
        d.update(self._gcnt)
        d['imu_rejected'] = (d['imu_rejected_nonfinite'] + d['imu_rejected_nonpositive_dt']
                             + d['imu_rejected_before_init'])
        d['gnss_rejected'] = (d['gnss_gated'] + d['gnss_bad_innovation_cov'] + d['gnss_late']
                              + d['gnss_nonfinite'] + d['gnss_out_of_order'] + d['gnss_after_end']
                              + d['gnss_rejected_shared'])
        d['gnss_pending'] = int(self._ght[1] - self._ght[0])
        return d

    @property
    def gaps(self):
        """(G, 2) the first 100 IMU gaps: stamp at the end of the gap [s], length [s]."""
        return self._gaps[:min(int(self._cnt[_C_GAPS]), self._gaps.shape[0])].copy()

    @property
    def max_gap(self):
        """Longest IMU interval flagged as a gap [s] (0 if none)."""
        return float(self._fs[_F_GAPMAX])

    # --- end of input -------------------------------------------------------------------------------
    def finish(self):
        """End of input: closes the last covariance interval (an epoch at the last sample) and
        returns the forward :class:`Solution` (with ``gnss`` log and ``counts``)."""
        if self._finished is not None:
            return self._finished
        if self._fs[_F_DTACC] > 0.0 and self._cnt[_C_PROC] > 0:
            if self._fills[1] >= self._ep.cur.shape[0]:
                self._ep.roll(int(self._fills[1]), 1)
                self._bases[1] += self._fills[1]
                self._fills[1] = 0
            _finish_epoch(self._x, self._sens, self._p, self._phi, self._fs, self._cnt, self._cfg,
                          self._gq, self._ght, self._ep.cur, self._up.cur, self._gl.cur,
                          self._fills, self._bases)
        pending = int(self._ght[1] - self._ght[0])
        self._gcnt['gnss_after_end'] += pending
        self._ght[0] = self._ght[1]
        self.up = self._up.consolidate(int(self._fills[2]))
        self.gl = self._gl.consolidate(int(self._fills[3]))
        if self._spill:
            self._out.close(int(self._fills[0]))
            self._ep.close(int(self._fills[1]))
            self.out = self.ep = None
            self._finished = SpilledSolution(self)
            self._finished.gnss = GnssLog(self.gl)
            if pending:
                self._warn_once('gnss_end', f'{pending} GNSS fix(es) after the last IMU sample: not used')
            return self._finished
        self.out = self._out.consolidate(int(self._fills[0]))
        self.ep = self._ep.consolidate(int(self._fills[1]))
        sens_std = np.sqrt(np.maximum(self._epoch_pplus_diag()[:, 9:], 0.0))
        self._finished = Solution(self.out, self.ep[:, E_T], self.ep[:, E_SENS:E_SENS + 12], sens_std,
                                  self.counts)
        self._finished.gnss = GnssLog(self.gl)
        if pending:
            self._warn_once('gnss_end', f'{pending} GNSS fix(es) after the last IMU sample: not used')
        return self._finished

    def _epoch_pplus_diag(self):
        idx = _diag_index()
        d = self.ep[:, E_PM + idx].copy()
        slot = self.ep[:, E_SLOT].astype(np.int64)
        has = slot >= 0
        d[has] = self.up[slot[has]][:, U_PP + idx]
        return d

    def epoch_covariance(self, which='plus'):
        """(K, 21, 21) covariance at every epoch: 'plus' after the epoch's updates, 'minus' before."""
        self._need_finished()
        iu = np.triu_indices(21)
        pk = self.ep[:, E_PM:E_PM + N_PACK].copy()
        if which == 'plus':
            slot = self.ep[:, E_SLOT].astype(np.int64)
            has = slot >= 0
            pk[has] = self.up[slot[has]][:, U_PP:U_PP + N_PACK]
        elif which != 'minus':
            raise ValueError(f"epoch_covariance: which must be 'plus' or 'minus', got {which!r}")
        full = np.zeros((pk.shape[0], 21, 21))
        full[:, iu[0], iu[1]] = pk
        full[:, iu[1], iu[0]] = pk
        return full

    def epoch_sample_index(self):
        """(K,) index of the IMU sample (row of the solution) of every covariance epoch."""
        self._need_finished()
        return self.ep[:, E_SAMPLE].astype(np.int64)

    def _need_finished(self):
        if self._finished is None:
            raise RuntimeError('GnssInsEkf: call finish() first')

    # --- smoother --------------------------------------------------------------------------------
    def smooth(self, with_cov=True):
        """RTS-smoothed :class:`Solution` on the same samples (calls ``finish()`` if needed).

        ``with_cov``: also the smoothed covariance (its diagonal: ``std``, ``sensors_std``);
        without it the ``std`` columns repeat the forward ones.  ``e_post`` (K, 21): the smoothed
        error of the forward solution after each epoch's feedback."""
        self.finish()
        if self._spill:
            raise RuntimeError('GnssInsEkf: the rows are in a spill file (spill_dir): use smooth_to()')
        if self._smoothed is not None and (self._smoothed_cov or not with_cov):
            return self._smoothed
        k = self.ep.shape[0]
        e_post = np.zeros((k, 21))
        s_pre = np.zeros((k, 21))
        ps_diag = np.zeros((k, 21)) if with_cov else np.zeros((1, 21))
        if k:
            bad = rts_backward(self.ep, self.up, with_cov, e_post, s_pre, ps_diag)
            if bad:
                log.warning('smoother: %d epoch(s) with a non positive definite P-; not smoothed there', bad)
        sm = np.empty((self.out.shape[0], 20))
        smooth_samples(self.ep, e_post, s_pre, ps_diag, with_cov, self.out, self._inv_tau, sm)
        sens = self.ep[:, E_SENS:E_SENS + 12] + e_post[:, 9:21]
        sens_std = np.sqrt(np.maximum(ps_diag[:, 9:21], 0.0)) if with_cov else self._finished.sensors_std
        res = Solution(sm, self.ep[:, E_T], sens, sens_std, self.counts)
        res.e_post = e_post
        self._smoothed = res
        self._smoothed_cov = with_cov
        return res


    def discard_spill(self):
        """Remove the spill files (a filter made with ``spill_dir`` that is given up)."""
        if self._spill:
            self._out.discard()
            self._ep.discard()

    def smooth_to(self, sink, with_cov=True, workers=1, piece=SPILL_EPOCHS):
        """The RTS smoother of a filter made with ``spill_dir``, piece by piece: the backward pass
        reads the epoch records from the spill file backwards, then each piece of ``piece`` epochs
        (``workers`` threads; the compiled kernels release the GIL) is smoothed from its forward
        rows and handed to ``sink(j0, forward_rows (n, W_OUT), smoothed_rows (n, 20))`` (rows of
        samples ``j0 ..``; ``sink`` must accept pieces in any order from any thread).  The numbers
        are :meth:`smooth`'s.  Returns :class:`EpochEstimates` (the sensor estimates at every epoch,
        forward and smoothed); the spill files are removed."""
        if not self._spill:
            raise RuntimeError('GnssInsEkf: smooth_to needs spill_dir; use smooth()')
        self.finish()
        ep, up = self._ep, self.up
        k, n = ep.n, self._out.n
        e_post, s_pre = np.zeros((k, 21)), np.zeros((k, 21))
        ps_diag = np.zeros((k, 21)) if with_cov else np.zeros((1, 21))
        cols = np.empty((k, 2 + 12 + 12))         # t, sample, sensors, their forward sigma
        idx = _diag_index()
        bad, hi, ps = 0, k, np.empty((21, 21))
        while hi > 0:
            lo = max(hi - piece, 0)
            rec = ep.read(lo, min(hi + 1, k))
            if hi == k:
                rts_start(rec, lo, up, with_cov, e_post, s_pre, ps_diag, ps)
                bad += rts_steps(rec, lo, up, with_cov, e_post, s_pre, ps_diag, ps, k - 2, lo)
            else:
                bad += rts_steps(rec, lo, up, with_cov, e_post, s_pre, ps_diag, ps, hi - 1, lo)
            r = rec[:hi - lo]
            d = r[:, E_PM + idx[9:]].copy()
            slot = r[:, E_SLOT].astype(np.int64)
            has = slot >= 0
            d[has] = up[slot[has]][:, U_PP + idx[9:]]
            cols[lo:hi] = np.concatenate([r[:, [E_T, E_SAMPLE]], r[:, E_SENS:E_SENS + 12],
                                          np.sqrt(np.maximum(d, 0.0))], axis=1)
            hi = lo
        if bad:
            log.warning('smoother: %d epoch(s) with a non positive definite P-; not smoothed there', bad)
        starts = cols[:, 1].astype(np.int64)

        def one(k0):
            k1 = min(k0 + piece, k)
            rec = ep.read(k0, min(k1 + 1, k))
            j0, j1 = int(starts[k0]), (int(starts[k1]) if k1 < k else n)
            rows = self._out.read(j0, j1)
            sm = np.empty((j1 - j0, 20))
            smooth_range(rec, k0, k, e_post, s_pre, ps_diag, with_cov, rows, j0, n, self._inv_tau, sm, k0, k1)
            sink(j0, rows, sm)

        pieces = range(0, k, piece)
        if workers > 1 and len(pieces) > 1:
            from concurrent.futures import ThreadPoolExecutor
            with ThreadPoolExecutor(workers) as pool:
                for _ in pool.map(one, pieces):
                    pass
        else:
            for k0 in pieces:
                one(k0)
        sens_sm = cols[:, 2:14] + e_post[:, 9:21]
        std_sm = np.sqrt(np.maximum(ps_diag[:, 9:21], 0.0)) if with_cov else cols[:, 14:26]
        self._out.discard()
        ep.discard()
        return EpochEstimates(cols[:, 0], cols[:, 2:14], cols[:, 14:26], sens_sm, std_sm, bad)


_DIAG_IDX = None


def _diag_index():
    global _DIAG_IDX
    if _DIAG_IDX is None:
        iu = np.triu_indices(21)
        _DIAG_IDX = np.flatnonzero(iu[0] == iu[1])
    return _DIAG_IDX


class GnssLog:
    """Per GNSS fix reaching the filter: ``t`` fix time, ``t_sample`` IMU sample it was processed
    at, ``status`` (index into ``GNSS_STATUS``), ``nis``, ``z`` (N, 3) innovation INS - GNSS [m,
    NED], ``r_diag`` (N, 3) measurement variances [m^2]."""

    def __init__(self, gl):
        self.t = gl[:, G_TFIX]
        self.t_sample = gl[:, G_TSAMPLE]
        self.status = gl[:, G_STATUS].astype(np.int64)
        self.nis = gl[:, G_NIS]
        self.z = gl[:, G_Z:G_Z + 3]
        self.r_diag = gl[:, G_RDIAG:G_RDIAG + 3]

    @property
    def used(self):
        return self.status == 0


@njit(cache=True)
def _finish_epoch(x, sens, p, phi, fs, cnt, cfg, gq, ght, ep, up, gl, fills, bases):
    w = _scratch()
    q2dcm_into_nb(x[6:10], w[0])
    ti = fs[_F_TPREV]
    sample = float(cnt[_C_PROC] - 1)
    h0 = ght[0]
    ght[0] = ght[1]           # no fix is processed here (those after the last sample stay unused)
    _epoch(x, sens, p, phi, fs, cnt, cfg, ti, ti, sample, gq, ght, ep, fills, bases, up, gl, w)
    ght[0] = h0


def run(t, dtheta, dvel, gnss, imu, init, config=EkfConfig(), smooth=True, with_cov=True,
        bad_input=BadInputConfig()):
    """Batch run over arrays: returns ``(filter, forward Solution, smoothed Solution or None)``.

    ``gnss``: ``(t, lat, lon, h, cov_ned)`` with cov_ned (N, 3, 3), sigmas (N, 3) or None.  The
    numbers are identical to feeding the same samples one at a time in stamp order.
    """
    t = np.asarray(t, dtype=np.float64)
    dur = float(t[-1] - t[0]) if t.shape[0] > 1 else 1.0
    f = GnssInsEkf(imu, init, config, expected_samples=t.shape[0], expected_duration=dur, bad_input=bad_input)
    if gnss is not None:
        gt, glat, glon, gh, gcov = gnss
        f.add_gnss_arrays(gt, glat, glon, gh, gcov)
    f.add_imu_arrays(t, dtheta, dvel)
    fwd = f.finish()
    sm = f.smooth(with_cov=with_cov) if smooth else None
    return f, fwd, sm


def error_state(est, ref):
    """Error state (K, 21) of estimates w.r.t. a truth, in the filter's own definitions
    (:mod:`ekf_math`): position/velocity/attitude of the estimate minus the truth, sensor residuals
    = truth minus estimate.  ``est``/``ref``: tuples ``(lat, lon, h, v_ned, q_nb, sensors)``
    (arrays (K,), (K, 3), (K, 4), (K, 12) in state order b_g, b_a, s_g, s_a; ``sensors`` may be None
    for the 9 nav states only)."""
    lat, lon, h, v, q, s = est
    rlat, rlon, rh, rv, rq, rs = ref
    rm, rn = earth.radii(rlat)
    dlon = (np.asarray(lon) - rlon + np.pi) % (2 * np.pi) - np.pi
    dr = np.stack([(lat - rlat) * (rm + rh), dlon * (rn + rh) * np.cos(rlat), -(h - rh)], -1)
    out = [dr, np.asarray(v) - rv, att.attitude_error(q, rq)]
    if s is not None:
        out.append(np.asarray(rs) - s)
    return np.concatenate(out, -1)


def nees(err, cov):
    """Normalised estimation error squared ``e^T P^-1 e`` per row: err (K, n), cov (K, n, n)."""
    return np.einsum('ki,ki->k', err, np.linalg.solve(cov, err[..., None])[..., 0])
