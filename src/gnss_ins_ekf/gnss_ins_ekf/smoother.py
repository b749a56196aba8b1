"""Fixed-interval Rauch-Tung-Striebel smoother for the closed-loop (feedback) EKF.

Why the textbook RTS fails here: after every update the filter feeds its estimate back into the
navigation state and the IMU compensation, so its error-state mean is zero before and after every
epoch; RTS on those zeros returns zeros.  The fed-back corrections are *known inputs* of the error
system instead.  Let ``e_k`` be the error of the forward solution at epoch ``k`` before that epoch's
feedback and ``u_k`` the correction fed back there (0 at epochs without update)::

    e_{k+1} = Phi_{k+1} (e_k - u_k) + w_k,    filter: E[e_k | z_1..k] = u_k,  cov P+_k
                                              prior:  E[e_{k+1} | z_1..k] = 0, cov P-_{k+1}

RTS with known inputs (the input only shifts the predicted mean) gives, backwards from
``s_K = u_K``::

    s_k = u_k + C_k s_{k+1},   C_k = P+_k Phi_{k+1}^T (P-_{k+1})^-1
    Ps_k = P+_k + C_k (Ps_{k+1} - P-_{k+1}) C_k^T

``s_k`` is the smoothed error of the forward solution before the feedback at ``k``; after it,
``e+_k = s_k - u_k = C_k s_{k+1}``.  The mean needs one Cholesky solve per epoch, the covariance
(optional) a 21 x 21 one.

Output at every IMU sample: between epochs ``k`` and ``k+1`` the smoothed error is, exactly for the
linear model, ``Phi(t, t_k) e+_k + Q(t_k, t) Phi(t_{k+1}, t)^T (P-_{k+1})^-1 s_{k+1}``.  The first
term is re-propagated sample by sample with the same ``F`` the filter used (rebuilt from the stored
forward solution and compensated increments); the second, the smoothed process noise, is
distributed linearly in time so that the series closes exactly on ``s_{k+1}`` (it is
``Q_{k+1} lambda`` at the end of the interval; over a 0.1 s covariance interval its shape
error is far below the noise).  The smoothed total state is the forward solution corrected by
this error (attitude.correct_attitude convention), the smoothed sensor errors are the forward
estimates plus the smoothed residuals.
"""
import math

import numpy as np
from numba import njit

from .attitude import q2dcm_into_nb
from .ekf_math import (E_PM, E_SAMPLE, E_SENS, E_SLOT, E_T, N_PACK, O_DT, O_DTH, O_DVL, O_NAV, O_STD,
                       O_T, U_PP, U_U, build_fdt, cholesky_inplace, chol_solve_mat, chol_solve_vec,
                       correct_nav, matmul_into, phi_from_record, step_error, symmetrize, unpack_sym)


@njit(cache=True)
def _pplus(ep, up, k, out):
    slot = int(ep[k, E_SLOT])
    if slot >= 0:
        unpack_sym(up[slot, U_PP:U_PP + N_PACK], out)
    else:
        unpack_sym(ep[k, E_PM:E_PM + N_PACK], out)


@njit(cache=True, nogil=True)
def rts_start(ep, kb, up, want_cov, e_post, s_pre, ps_diag, ps):
    """The last epoch ``k = kb + len(ep) - 1`` of the backward pass (see :func:`rts_backward`);
    ``ps`` (21, 21) receives its smoothed covariance (the carry of :func:`rts_steps`)."""
    k = kb + ep.shape[0] - 1
    r = k - kb
    slot = int(ep[r, E_SLOT])
    for i in range(21):
        e_post[k, i] = 0.0
        s_pre[k, i] = up[slot, U_U + i] if slot >= 0 else 0.0
    if want_cov:
        _pplus(ep, up, r, ps)
        for i in range(21):
            ps_diag[k, i] = ps[i, i]


@njit(cache=True, nogil=True)
def rts_steps(ep, kb, up, want_cov, e_post, s_pre, ps_diag, ps, k_from, k_to):
    """Backward steps ``k = k_from .. k_to`` (descending) given the epoch records ``ep`` of epochs
    ``kb .. kb + len(ep) - 1`` (they must hold ``k_to .. k_from + 1``), ``s_pre[k_from + 1]`` and,
    with ``want_cov``, ``ps`` = the smoothed covariance of epoch ``k_from + 1`` (updated to that of
    ``k_to``).  Returns the number of epochs whose P- was not positive definite."""
    pm1 = np.empty((21, 21))
    low = np.empty((21, 21))
    pp = np.empty((21, 21))
    phi1 = np.empty((21, 21))
    g = np.empty((21, 21))
    x = np.empty((21, 21))
    t1 = np.empty((21, 21))
    lam = np.empty(21)
    col = np.empty(21)
    bad = 0
    for k in range(k_from, k_to - 1, -1):
        unpack_sym(ep[k + 1 - kb, E_PM:E_PM + N_PACK], pm1)
        phi_from_record(ep[k + 1 - kb], phi1)
        _pplus(ep, up, k - kb, pp)
        ok = cholesky_inplace(pm1, low)
        slot = int(ep[k - kb, E_SLOT])
        if ok:
            chol_solve_vec(low, s_pre[k + 1], lam)
            for j in range(21):          # col = Phi^T lam
                s = 0.0
                for i in range(21):
                    s += phi1[i, j] * lam[i]
                col[j] = s
            for i in range(21):
                s = 0.0
                for j in range(21):
                    s += pp[i, j] * col[j]
                e_post[k, i] = s
        else:
            bad += 1
            for i in range(21):
                e_post[k, i] = 0.0
        for i in range(21):
            s_pre[k, i] = e_post[k, i] + (up[slot, U_U + i] if slot >= 0 else 0.0)
        if want_cov:
            if ok:
                # X = (P-)^-1 Phi P+ = C^T ;  Ps_k = P+ + X^T (Ps_{k+1} - P-) X
                matmul_into(phi1, pp, g)
                chol_solve_mat(low, g, x)
                unpack_sym(ep[k + 1 - kb, E_PM:E_PM + N_PACK], pm1)
                for i in range(21):
                    for j in range(21):
                        pm1[i, j] = ps[i, j] - pm1[i, j]
                matmul_into(pm1, x, t1)               # (Ps - P-) X
                for i in range(21):
                    for j in range(21):
                        s = 0.0
                        for m in range(21):
                            s += x[m, i] * t1[m, j]
                        ps[i, j] = pp[i, j] + s
                symmetrize(ps)
            else:
                for i in range(21):
                    for j in range(21):
                        ps[i, j] = pp[i, j]
            for i in range(21):
                ps_diag[k, i] = ps[i, i]
    return bad


def rts_backward(ep, up, want_cov, e_post, s_pre, ps_diag):
    """Backward pass over the epoch records ``ep`` (K, W_EP) and update records ``up``.

    Writes ``e_post`` (K, 21) = smoothed error after each epoch's feedback, ``s_pre`` (K, 21) =
    before it, and with ``want_cov`` ``ps_diag`` (K, 21) = diag of the smoothed covariance.
    Returns the number of epochs whose P- was not positive definite (then C_k = 0 there).
    (:func:`rts_start` + :func:`rts_steps` over all epochs; a caller holding the records in
    pieces calls them piece by piece, backwards.)
    """
    nk = ep.shape[0]
    ps = np.empty((21, 21))
    rts_start(ep, 0, up, want_cov, e_post, s_pre, ps_diag, ps)
    return rts_steps(ep, 0, up, want_cov, e_post, s_pre, ps_diag, ps, nk - 2, 0)


@njit(cache=True, nogil=True)
def smooth_range(ep, kb, nk, e_post, s_pre, ps_diag, have_cov, out, jb, n, inv_tau, sm, k_lo, k_hi):
    """The smoothed samples of epochs ``k_lo .. k_hi - 1`` (see :func:`smooth_samples`) from pieces:
    ``ep`` holds the records of epochs ``kb ..`` (through ``k_hi``, or the last of the ``nk``),
    ``out``/``sm`` the forward/smoothed rows of samples ``jb ..`` (through the last sample of epoch
    ``k_hi - 1``; ``n`` samples in all); ``e_post``, ``s_pre``, ``ps_diag`` all epochs'."""
    fn = np.zeros((9, 21))
    tmp = np.empty(9)
    e = np.empty(21)
    m = np.empty(21)
    phi1 = np.empty((21, 21))
    c = np.empty((3, 3))
    nav = np.empty(10)
    decay = np.empty(12)
    sens = np.empty(12)
    corr = np.empty(21)
    for k in range(k_lo, k_hi):
        r = k - kb
        j0 = int(ep[r, E_SAMPLE])
        j1 = int(ep[r + 1, E_SAMPLE]) if k + 1 < nk else n
        for i in range(21):
            e[i] = e_post[k, i]
        if k + 1 < nk:
            phi_from_record(ep[r + 1], phi1)
            for i in range(21):
                s = 0.0
                for jj in range(21):
                    s += phi1[i, jj] * e_post[k, jj]
                m[i] = s_pre[k + 1, i] - s
            t0 = ep[r, E_T]
            span = ep[r + 1, E_T] - t0
        else:
            for i in range(21):
                m[i] = 0.0
            t0 = ep[r, E_T]
            span = 1.0
        for d in range(12):
            sens[d] = ep[r, E_SENS + d]
        for j in range(j0, j1):
            o = j - jb
            if j > j0:
                for i in range(10):
                    nav[i] = out[o, O_NAV + i]
                q2dcm_into_nb(nav[6:10], c)
                dt = out[o, O_DT]
                build_fdt(nav[0], nav[2], nav[3], nav[4], nav[5], c, out[o, O_DTH:O_DTH + 3],
                          out[o, O_DVL:O_DVL + 3], dt, sens, fn)
                for d in range(12):
                    decay[d] = math.exp(-dt * inv_tau[d])
                step_error(e, fn, decay, tmp)
                a = (out[o, O_T] - t0) / span if k + 1 < nk else 0.0
            else:
                for i in range(10):
                    nav[i] = out[o, O_NAV + i]
                a = 0.0
            for i in range(21):
                corr[i] = e[i] + a * m[i]
            correct_nav(nav, corr)
            sm[o, 0] = out[o, O_T]
            for i in range(10):
                sm[o, 1 + i] = nav[i]
            for i in range(9):
                if have_cov:
                    s0 = math.sqrt(max(ps_diag[k, i], 0.0))
                    s1 = math.sqrt(max(ps_diag[k + 1, i], 0.0)) if k + 1 < nk else s0
                    sm[o, 11 + i] = s0 + a * (s1 - s0)
                else:
                    sm[o, 11 + i] = out[o, O_STD + i]


def smooth_samples(ep, e_post, s_pre, ps_diag, have_cov, out, inv_tau, sm):
    """Smoothed solution at every IMU sample into ``sm`` (N, 20): t, nav (10), 1-sigma (9).

    ``out`` (N, W_OUT) is the forward per-sample output; the epochs' sample indices index it.
    ``inv_tau`` (12,) 1/tau of the sensor states (0: random constant), as in the filter.
    Without ``have_cov`` the sigma columns hold the forward sigmas.  (:func:`smooth_range` over
    all epochs; epochs are independent here, so pieces can run in any order or in parallel.)
    """
    nk = ep.shape[0]
    smooth_range(ep, 0, nk, e_post, s_pre, ps_diag, have_cov, out, 0, out.shape[0], inv_tau, sm, 0, nk)
