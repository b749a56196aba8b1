"""Filter-specific math of the 21-state GNSS/INS EKF (numba kernels on plain float64 arrays).

Error state (paper Section V), indices in ``SLICES``::

    dx = [dr (0:3), dv (3:6), phi (6:9), b_g (9:12), b_a (12:15), s_g (15:18), s_a (18:21)]

- ``dr``  position error in the local NED frame [m]: ``(lat_ins - lat)(R_M + h)``,
  ``(lon_ins - lon)(R_N + h) cos(lat)``, ``-(h_ins - h)``;
- ``dv``  NED velocity error ``v_ins - v`` [m/s];
- ``phi`` navigation-frame misalignment [rad]: ``C_nb_ins = (I - [phi x]) C_nb`` (attitude.py);
- ``b_g, b_a, s_g, s_a`` the residual sensor errors left in the *compensated* IMU output
  (true parameter minus the filter's estimate), so ``d_omega = (b_g + s_g * omega) / (1 + s_g_hat)``
  and likewise for the accelerometer (paper eq. 6).

Error dynamics: the phi-angle model of the paper's eq. (5) in full -- position error with the
transport-rate coupling, velocity error with ``f^n x phi``, Coriolis, the ``v x (2 d_omega_ie +
d_omega_en)`` terms and the height gradient of normal gravity, attitude error with ``-omega_in x phi
+ d_omega_in - C_nb d_omega_ib`` -- plus first-order Gauss-Markov sensor states.  Neglected (all
below 1e-9 relative): derivatives of the radii of curvature, the latitude gradient of gravity.

Everything here is written once and used by both the forward filter and the smoother.
"""
import math

import numpy as np
from numba import njit

from .attitude import qmul_nb, qnormalize_nb, rv2q_nb
from .earth import OMEGA_IE, earth_rate_nb, gravity_nb, radii_nb, transport_rate_nb

N_STATES = 21
N_NAV = 9
N_PACK = N_STATES * (N_STATES + 1) // 2   # packed upper triangle of a 21 x 21 symmetric matrix
SLICES = {'dr': slice(0, 3), 'dv': slice(3, 6), 'phi': slice(6, 9), 'b_g': slice(9, 12),
          'b_a': slice(12, 15), 's_g': slice(15, 18), 's_a': slice(18, 21)}
STATE_NAMES = tuple(f'{k}_{a}' for k in SLICES for a in 'xyz')


# --- small dense helpers -------------------------------------------------------------------------
@njit(cache=True)
def pack_sym(p, out):
    """Upper triangle of the symmetric (n, n) ``p`` into ``out`` (n(n+1)/2,), row-major."""
    n = p.shape[0]
    k = 0
    for i in range(n):
        for j in range(i, n):
            out[k] = p[i, j]
            k += 1


@njit(cache=True)
def unpack_sym(v, out):
    """Inverse of :func:`pack_sym` into the (n, n) ``out``."""
    n = out.shape[0]
    k = 0
    for i in range(n):
        for j in range(i, n):
            out[i, j] = v[k]
            out[j, i] = v[k]
            k += 1


@njit(cache=True)
def cholesky_inplace(a, low):
    """Cholesky factor ``low`` (lower) of the symmetric ``a``; returns False if ``a`` is not positive definite."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        low[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            low[i, j] = s / d
        for i in range(j):
            low[i, j] = 0.0
    return True


@njit(cache=True)
def chol_solve_vec(low, b, x):
    """Solve ``L L^T x = b`` for a vector ``b`` (x may alias b)."""
    n = low.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= low[i, k] * x[k]
        x[i] = s / low[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]


@njit(cache=True)
def chol_solve_mat(low, b, x):
    """Solve ``L L^T x = b`` for the columns of ``b`` (n, m) into ``x`` (may alias ``b``): each
    column gets the operations of :func:`chol_solve_vec` in its order (the same doubles), the
    loops run along the rows (3 times faster than column by column for 21 x 21)."""
    n, m = b.shape
    for i in range(n):
        for j in range(m):
            x[i, j] = b[i, j]
        for k in range(i):
            lik = low[i, k]
            for j in range(m):
                x[i, j] -= lik * x[k, j]
        d = low[i, i]
        for j in range(m):
            x[i, j] = x[i, j] / d
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            lki = low[k, i]
            for j in range(m):
                x[i, j] -= lki * x[k, j]
        d = low[i, i]
        for j in range(m):
            x[i, j] = x[i, j] / d


@njit(cache=True)
def matmul_into(a, b, out):
    n, m = a.shape
    p = b.shape[1]
    for i in range(n):
        for j in range(p):
            out[i, j] = 0.0
        for k in range(m):
            aik = a[i, k]
            if aik != 0.0:
                for j in range(p):
                    out[i, j] += aik * b[k, j]


@njit(cache=True)
def symmetrize(p):
    n = p.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (p[i, j] + p[j, i])
            p[i, j] = s
            p[j, i] = s


# --- error dynamics ------------------------------------------------------------------------------
@njit(cache=True)
def build_fdt(lat, h, vn, ve, vd, c, dth, dvl, dt, sens, fn):
    """Rows 0..8 of ``F dt`` (the nav-error rows) into ``fn`` (9, 21) for one IMU interval.

    ``c``: C_nb (3, 3) at the end of the interval; ``dth``, ``dvl``: compensated increments (3,);
    ``sens``: (12,) current estimates (b_g, b_a, s_g, s_a) (only s_g, s_a enter, as 1/(1+s)).
    Rows 9..20 are ``diag(exp(-dt/tau)) - I`` and are applied by the caller.  Beyond ``F dt``
    the rows carry the two second-order terms that match ``strapdown.ins_step_nb``: velocity error
    driven by the mid-interval attitude error, trapezoidal position integration of the velocity
    error (without them Phi_r,phi over N samples is short by 1/N).
    """
    for i in range(9):
        for j in range(21):
            fn[i, j] = 0.0
    rm, rn = radii_nb(lat)
    rmh = rm + h
    rnh = rn + h
    sl = math.sin(lat)
    cl = math.cos(lat)
    tl = sl / cl
    wie_n, _, wie_d = earth_rate_nb(lat)
    wen_n, wen_e, wen_d = transport_rate_nb(lat, h, vn, ve, rm, rn)
    dgdh = 0.5 * (gravity_nb(lat, h + 1.0) - gravity_nb(lat, h - 1.0))   # exact: gamma is quadratic in h
    # d omega_ie / d dr (only via latitude): omega_ie = W (cos L, 0, -sin L)
    mie_00 = -OMEGA_IE * sl / rmh
    mie_20 = -OMEGA_IE * cl / rmh
    # d omega_en / d dr and / d dv
    men_02 = ve / (rnh * rnh)
    men_12 = -vn / (rmh * rmh)
    men_20 = -ve / (cl * cl * rnh * rmh)
    men_22 = -ve * tl / (rnh * rnh)
    mev_01 = 1.0 / rnh
    mev_10 = -1.0 / rmh
    mev_21 = -tl / rnh
    # position error rows
    fn[0, 0] = -vd / rmh * dt
    fn[0, 2] = vn / rmh * dt
    fn[1, 0] = ve * tl / rmh * dt
    fn[1, 1] = -(vd / rnh + vn * tl / rmh) * dt
    fn[1, 2] = ve / rnh * dt
    fn[0, 3] = dt
    fn[1, 4] = dt
    fn[2, 5] = dt
    # velocity error rows: [v x] (2 M_ie + M_en) dr, with M = d omega / d dr (columns N, D only)
    # M_r columns: col0 = (2*mie_00, 0, 2*mie_20 + men_20), col2 = (men_02, men_12, men_22)
    a0 = 2.0 * mie_00
    a2 = 2.0 * mie_20 + men_20
    b0 = men_02
    b1 = men_12
    b2 = men_22
    # [v x] m = (ve*m2 - vd*m1, vd*m0 - vn*m2, vn*m1 - ve*m0)
    fn[3, 0] = ve * a2 * dt
    fn[4, 0] = (vd * a0 - vn * a2) * dt
    fn[5, 0] = -ve * a0 * dt
    fn[3, 2] = (ve * b2 - vd * b1) * dt
    fn[4, 2] = (vd * b0 - vn * b2) * dt
    fn[5, 2] = (vn * b1 - ve * b0) * dt - dgdh * dt
    # dv rows: -[(2 w_ie + w_en) x] + [v x] M_v, M_v columns: col0 = (0, mev_10, 0), col1 = (mev_01, 0, mev_21)
    wx = 2.0 * wie_n + wen_n
    wy = wen_e
    wz = 2.0 * wie_d + wen_d
    fn[3, 3] = -vd * mev_10 * dt
    fn[3, 4] = (wz + ve * mev_21) * dt
    fn[3, 5] = -wy * dt
    fn[4, 3] = -wz * dt
    fn[4, 4] = (vd * mev_01 - vn * mev_21) * dt
    fn[4, 5] = wx * dt
    fn[5, 3] = (wy + vn * mev_10) * dt
    fn[5, 4] = (-wx - ve * mev_01) * dt
    # [f^n x] dt = [(C dv) x]
    fnx = c[0, 0] * dvl[0] + c[0, 1] * dvl[1] + c[0, 2] * dvl[2]
    fny = c[1, 0] * dvl[0] + c[1, 1] * dvl[1] + c[1, 2] * dvl[2]
    fnz = c[2, 0] * dvl[0] + c[2, 1] * dvl[1] + c[2, 2] * dvl[2]
    fn[3, 7] = -fnz
    fn[3, 8] = fny
    fn[4, 6] = fnz
    fn[4, 8] = -fnx
    fn[5, 6] = -fny
    fn[5, 7] = fnx
    # attitude error rows: (M_ie + M_en) dr + M_v dv - [w_in x] phi
    fn[6, 0] = mie_00 * dt
    fn[8, 0] = (mie_20 + men_20) * dt
    fn[6, 2] = men_02 * dt
    fn[7, 2] = men_12 * dt
    fn[8, 2] = men_22 * dt
    fn[6, 4] = mev_01 * dt
    fn[7, 3] = mev_10 * dt
    fn[8, 4] = mev_21 * dt
    ix = wie_n + wen_n
    iy = wen_e
    iz = wie_d + wen_d
    fn[6, 7] = iz * dt
    fn[6, 8] = -iy * dt
    fn[7, 6] = -iz * dt
    fn[7, 8] = ix * dt
    fn[8, 6] = iy * dt
    fn[8, 7] = -ix * dt
    # sensor couplings: dv <- C (b_a + s_a f)/(1+s_a_hat); phi <- -C (b_g + s_g w)/(1+s_g_hat)
    for j in range(3):
        kg = 1.0 / (1.0 + sens[6 + j])
        ka = 1.0 / (1.0 + sens[9 + j])
        for i in range(3):
            fn[3 + i, 12 + j] = c[i, j] * ka * dt
            fn[3 + i, 18 + j] = c[i, j] * ka * dvl[j]
            fn[6 + i, 9 + j] = -c[i, j] * kg * dt
            fn[6 + i, 15 + j] = -c[i, j] * kg * dth[j]
    # second-order terms matching the mechanization over the interval: the velocity update sees the
    # attitude error at mid-interval, the position update integrates the velocity trapezoidally
    for j in range(21):
        a0 = fn[6, j]
        a1 = fn[7, j]
        a2 = fn[8, j]
        fn[3, j] += 0.5 * (-fnz * a1 + fny * a2)
        fn[4, j] += 0.5 * (fnz * a0 - fnx * a2)
        fn[5, j] += 0.5 * (-fny * a0 + fnx * a1)
        fn[0, j] += 0.5 * dt * fn[3, j]
        fn[1, j] += 0.5 * dt * fn[4, j]
        fn[2, j] += 0.5 * dt * fn[5, j]


@njit(cache=True)
def accumulate_phi(phi, fn, decay):
    """``phi <- M phi`` with ``M = [[I + fn[:, :9], fn[:, 9:]], [0, diag(decay)]]`` (one IMU interval).

    ``phi`` (21, 21) keeps the structure of a product of such factors: rows 9..20 diagonal.
    In place, column by column: the nine old values of column ``j`` are read first, then each new
    element is summed in the order ``phi[i, j] + fn[i, 0] phi[0, j] + ... + fn[i, 8] phi[8, j]
    (+ fn[i, j] phi[j, j])``, the order of the plain triple loop (the same doubles; 20 % less time
    than that loop with its scratch copy).
    """
    for j in range(21):
        p0 = phi[0, j]
        p1 = phi[1, j]
        p2 = phi[2, j]
        p3 = phi[3, j]
        p4 = phi[4, j]
        p5 = phi[5, j]
        p6 = phi[6, j]
        p7 = phi[7, j]
        p8 = phi[8, j]
        if j >= 9:
            pjj = phi[j, j]
            for i in range(9):
                phi[i, j] = (phi[i, j] + fn[i, 0] * p0 + fn[i, 1] * p1 + fn[i, 2] * p2 + fn[i, 3] * p3
                             + fn[i, 4] * p4 + fn[i, 5] * p5 + fn[i, 6] * p6 + fn[i, 7] * p7
                             + fn[i, 8] * p8) + fn[i, j] * pjj
        else:
            for i in range(9):
                phi[i, j] = (phi[i, j] + fn[i, 0] * p0 + fn[i, 1] * p1 + fn[i, 2] * p2 + fn[i, 3] * p3
                             + fn[i, 4] * p4 + fn[i, 5] * p5 + fn[i, 6] * p6 + fn[i, 7] * p7
                             + fn[i, 8] * p8)
    for d in range(12):
        phi[9 + d, 9 + d] *= decay[d]


@njit(cache=True)
def step_error(e, fn, decay, tmp):
    """``e <- M e`` for an error vector (21,), the same factor ``M`` as :func:`accumulate_phi`."""
    for i in range(9):
        s = e[i]
        for m in range(21):
            s += fn[i, m] * e[m]
        tmp[i] = s
    for i in range(9):
        e[i] = tmp[i]
    for d in range(12):
        e[9 + d] *= decay[d]


# Transition matrices here are products of accumulate_phi's factors: rows 9..20 of ``phi`` (and of
# ``D = phi - I``) are zero off the diagonal, and ``Qc'`` is zero outside its two 3 x 3 blocks and
# the sensor diagonal.  The products below leave out the terms that are zero by that structure and
# add the others in the order of the dense loop, from 0.0: the same doubles as the dense product
# (a zero term adds +-0.0 to a sum that starts at +0.0 and so never is -0.0), for finite inputs.
# 31 000 multiply-adds per covariance epoch fall to about 12 000.
@njit(cache=True)
def process_noise(phi, c, dens2, psd, dT, qc, t1, q):
    """Discrete process noise ``q`` (21, 21) of an interval ``dT`` with transition ``phi``.

    Continuous noise ``Qc'``: velocity ``C diag(VRW^2) C^T``, attitude ``C diag(ARW^2) C^T``
    (``dens2`` = (VRW^2 x3, ARW^2 x3)), sensor states ``psd`` (12,).  With ``D = phi - I``::

        Q = Qc' dT + (D Qc' + Qc' D^T) dT / 2 + D Qc' D^T dT / 3 - (D^2 Qc' + Qc' D^2T) dT / 12

    -- the series of the exact integral for a constant F to third order in dT (e.g. V^2 dT^3 / 3 for
    the position variance from VRW, g^2 N^2 dT^3 / 3 for the velocity variance from ARW); with D
    accumulated over the actual samples it follows a varying F to the same order.
    """
    for i in range(21):
        for j in range(21):
            qc[i, j] = 0.0
    for blk in range(2):
        o = 3 + 3 * blk
        for i in range(3):
            for j in range(3):
                s = 0.0
                for k in range(3):
                    s += c[i, k] * dens2[3 * blk + k] * c[j, k]
                qc[o + i, o + j] = s
    for d in range(12):
        qc[9 + d, 9 + d] = psd[d]
    # D = phi - I;  t1 = D Qc';  t2 = D^2 Qc';  s = D Qc' D^T
    d = phi.copy()
    for i in range(21):
        d[i, i] -= 1.0
    t2 = np.empty((21, 21))
    s = np.empty((21, 21))
    # t1: column j of Qc' is non-zero in rows 3..5 (j in 3..5), 6..8 (j in 6..8), j (j >= 9)
    for i in range(21):
        for j in range(3):
            t1[i, j] = 0.0
        for j in range(3, 9):
            k0 = 3 if j < 6 else 6
            t1[i, j] = 0.0 + d[i, k0] * qc[k0, j] + d[i, k0 + 1] * qc[k0 + 1, j] + d[i, k0 + 2] * qc[k0 + 2, j]
        for j in range(9, 21):
            t1[i, j] = 0.0 + d[i, j] * qc[j, j]
    # t1 is zero in columns 0..2, in rows 9..20 of columns 3..8, and off the diagonal of rows 9..20
    for i in range(21):
        for j in range(3):
            t2[i, j] = 0.0
        if i < 9:
            for j in range(3, 21):
                acc = 0.0
                for k in range(9):
                    acc += d[i, k] * t1[k, j]
                if j >= 9:
                    acc += d[i, j] * t1[j, j]
                t2[i, j] = acc
        else:
            for j in range(3, 21):
                t2[i, j] = 0.0 + d[i, i] * t1[i, j] if j == i else 0.0
    # s = t1 D^T: row i of t1 is non-zero in columns 3..20 (i < 9) or i (i >= 9); row j of D in
    # all columns (j < 9) or j (j >= 9)
    for i in range(21):
        for j in range(21):
            if i < 9 and j < 9:
                acc = 0.0
                for k in range(3, 21):
                    acc += t1[i, k] * d[j, k]
                s[i, j] = acc
            elif i < 9:
                s[i, j] = 0.0 + t1[i, j] * d[j, j]
            elif j < 9:
                s[i, j] = 0.0 + t1[i, i] * d[j, i]
            else:
                s[i, j] = 0.0 + t1[i, i] * d[i, i] if i == j else 0.0
    for i in range(21):
        for j in range(21):
            q[i, j] = (qc[i, j] * dT + 0.5 * (t1[i, j] + t1[j, i]) * dT + s[i, j] * dT / 3.0
                       - (t2[i, j] + t2[j, i]) * dT / 12.0)
    symmetrize(q)


@njit(cache=True)
def propagate_cov(p, phi, q, t1):
    """``p <- phi p phi^T + q`` (in place), symmetrized."""
    matmul_into(phi, p, t1)                  # skips the zeros of phi's rows 9..20
    for i in range(21):                      # p = t1 phi^T: row j >= 9 of phi is phi[j, j] alone
        for j in range(9):
            acc = 0.0
            for k in range(21):
                acc += t1[i, k] * phi[j, k]
            p[i, j] = acc
        for j in range(9, 21):
            p[i, j] = 0.0 + t1[i, j] * phi[j, j]
    for i in range(21):
        for j in range(21):
            p[i, j] += q[i, j]
    symmetrize(p)


# --- IMU gaps --------------------------------------------------------------------------------------
# A gap of length T is mechanized with the mean rates its increments give (ekf._bridge_gap).  Model
# of what the unknown motion inside it does to the navigation error, calibrated on the synthetic
# land-vehicle drive (4 drives x 10 min, 23400 gap placements per length from 0.05 s to 5 s,
# clean increments, mean rates in ~1/imu_rate sub-steps, errors against the truth):
# - position, per NED axis: the acceleration deviates from its mean by a linear trend
#   ``a (2 t / T - 1)``, ``a ~ N(0, A^2)``, A = gap_accel_change (half the change across the gap),
#   so ``dr(tau) = -a T^2 (u^2/2 - u^3/3)``, u = tau / T (end: ``-a T^2 / 6``).  The envelope of the
#   measured errors inside the gap has exactly this shape in u; its maximum at the end is 0.13-0.36
#   T^2 m, i.e. a = 0.8-2.2 m/s^2 -- 2.7 sigma with A = 0.8 m/s^2;
# - velocity at the end (the deviation is zero-mean, so only its rotation during the gap is left):
#   measured maximum 0.07 T^1.5 m/s -> sigma ``gap_vel_sigma T^1.5``, 0.03 m/s: 2.4 sigma;
# - attitude at the end (the mean rotation is exact, what is left are non-commuting rotations):
#   level axes measured 0.0014 T^1.5 rad (T >= 1 s, steeper below) -> ``gap_att_sigma T^1.5``,
#   0.001 rad: 1.4 sigma; yaw needs rates about both level axes and is third order: measured
#   3.6 mrad at T = 3 s, 17 mrad at 5 s -> ``gap_att_sigma T^3 / 8``: 1.1 sigma.
# Velocity and attitude errors *inside* the gap are large (the mean rates are wrong there: 0.34 T
# m/s, 0.07 T^2 rad in a turn) but vanish at its end; only the position enters a fix there.
@njit(cache=True)
def gap_pos_var_inside(tau, length, acc_change):
    """Variance [m^2] of one NED position error component ``tau`` s into a gap of ``length`` s."""
    u = tau / length
    s = acc_change * length * length * (0.5 * u * u - u * u * u / 3.0)
    return s * s


@njit(cache=True)
def gap_noise_end(p, length, acc_change, vel_sigma, att_sigma):
    """Add to ``p`` (21, 21) the navigation error left at the end of a gap of ``length`` s
    (independent components, per NED axis; model above)."""
    t15 = length * math.sqrt(length)
    for i in range(3):
        sr = acc_change[i] * length * length / 6.0
        sv = vel_sigma * t15
        p[i, i] += sr * sr
        p[3 + i, 3 + i] += sv * sv
    sa = att_sigma * t15
    sy = att_sigma * length * length * length / 8.0
    p[6, 6] += sa * sa
    p[7, 7] += sa * sa
    p[8, 8] += sy * sy


# --- GNSS position update ------------------------------------------------------------------------
@njit(cache=True)
def gnss_innovation(nav, c, lever, flat, flon, fh, dtb, z, la):
    """Innovation ``z`` (3,) [m, NED] = INS antenna position - fix, at the fix time.

    ``nav`` (10,) = lat, lon, h, v_ned, q_nb at the IMU sample; ``dtb`` = t_sample - t_fix >= 0
    (the antenna position is moved back along the velocity; the lever-arm rotation during ``dtb``,
    |omega| |l| dtb, is neglected).  ``la`` receives ``C_nb l`` (the lever arm in NED).
    """
    lat = nav[0]
    h = nav[2]
    rm, rn = radii_nb(lat)
    for i in range(3):
        la[i] = c[i, 0] * lever[0] + c[i, 1] * lever[1] + c[i, 2] * lever[2]
    dlon = nav[1] - flon
    dlon = (dlon + math.pi) % (2.0 * math.pi) - math.pi
    z[0] = (lat - flat) * (rm + h) + la[0] - nav[3] * dtb
    z[1] = dlon * (rn + h) * math.cos(lat) + la[1] - nav[4] * dtb
    z[2] = -(h - fh) + la[2] - nav[5] * dtb


@njit(cache=True)
def gnss_update(p, la, z, r, gate, dx, pht, kk, s3, l3, t1):
    """Joseph-form position update with lever arm; ``H = [I3, 0, [la x], 0]``.

    Returns ``(status, nis)``: status 0 = applied (``dx`` (21,) = K z, ``p`` updated), 1 = rejected
    by the chi-square gate (``nis > gate``), 2 = innovation covariance not positive definite.
    Scratch: pht, kk (21, 3); s3, l3 (3, 3); t1 (21, 21).
    """
    # H_phi = [la x]
    h00 = 0.0
    h01 = -la[2]
    h02 = la[1]
    h10 = la[2]
    h11 = 0.0
    h12 = -la[0]
    h20 = -la[1]
    h21 = la[0]
    h22 = 0.0
    for rr in range(21):
        a = p[rr, 6]
        b = p[rr, 7]
        cc = p[rr, 8]
        pht[rr, 0] = p[rr, 0] + h00 * a + h01 * b + h02 * cc
        pht[rr, 1] = p[rr, 1] + h10 * a + h11 * b + h12 * cc
        pht[rr, 2] = p[rr, 2] + h20 * a + h21 * b + h22 * cc
    for j in range(3):
        s3[0, j] = pht[0, j] + h00 * pht[6, j] + h01 * pht[7, j] + h02 * pht[8, j] + r[0, j]
        s3[1, j] = pht[1, j] + h10 * pht[6, j] + h11 * pht[7, j] + h12 * pht[8, j] + r[1, j]
        s3[2, j] = pht[2, j] + h20 * pht[6, j] + h21 * pht[7, j] + h22 * pht[8, j] + r[2, j]
    symmetrize(s3)
    if not cholesky_inplace(s3, l3):
        return 2, math.inf
    w = np.empty(3)
    chol_solve_vec(l3, z, w)
    nis = z[0] * w[0] + z[1] * w[1] + z[2] * w[2]
    if not nis <= gate:
        return 1, nis
    # K = PH^T S^-1 (row by row: S k_r = pht_r)
    row = np.empty(3)
    for rr in range(21):
        row[0] = pht[rr, 0]
        row[1] = pht[rr, 1]
        row[2] = pht[rr, 2]
        chol_solve_vec(l3, row, row)
        kk[rr, 0] = row[0]
        kk[rr, 1] = row[1]
        kk[rr, 2] = row[2]
    for rr in range(21):
        dx[rr] = kk[rr, 0] * z[0] + kk[rr, 1] * z[1] + kk[rr, 2] * z[2]
    # Joseph: T = (I - K H) P = P - K (P H^T)^T ;  P+ = T (I - K H)^T + K R K^T
    for i in range(21):
        for j in range(21):
            t1[i, j] = p[i, j] - (kk[i, 0] * pht[j, 0] + kk[i, 1] * pht[j, 1] + kk[i, 2] * pht[j, 2])
    for i in range(21):
        a = t1[i, 6]
        b = t1[i, 7]
        cc = t1[i, 8]
        th0 = t1[i, 0] + h00 * a + h01 * b + h02 * cc
        th1 = t1[i, 1] + h10 * a + h11 * b + h12 * cc
        th2 = t1[i, 2] + h20 * a + h21 * b + h22 * cc
        for j in range(21):
            kr0 = kk[j, 0] * r[0, 0] + kk[j, 1] * r[1, 0] + kk[j, 2] * r[2, 0]
            kr1 = kk[j, 0] * r[0, 1] + kk[j, 1] * r[1, 1] + kk[j, 2] * r[2, 1]
            kr2 = kk[j, 0] * r[0, 2] + kk[j, 1] * r[1, 2] + kk[j, 2] * r[2, 2]
            p[i, j] = t1[i, j] - (th0 * kk[j, 0] + th1 * kk[j, 1] + th2 * kk[j, 2]) \
                + (kk[i, 0] * kr0 + kk[i, 1] * kr1 + kk[i, 2] * kr2)
    symmetrize(p)
    return 0, nis


@njit(cache=True)
def position_hph(p, la, a3):
    """``a3`` (3, 3) = H P H^T of the position measurement (``H = [I3, 0, [la x], 0]``)."""
    hn = np.zeros((3, 9))
    for i in range(3):
        hn[i, i] = 1.0
    hn[0, 7] = -la[2]
    hn[0, 8] = la[1]
    hn[1, 6] = la[2]
    hn[1, 8] = -la[0]
    hn[2, 6] = -la[1]
    hn[2, 7] = la[0]
    for i in range(3):
        for j in range(3):
            s = 0.0
            for m in range(9):
                if hn[i, m] != 0.0:
                    for q in range(9):
                        s += hn[i, m] * p[m, q] * hn[j, q]
            a3[i, j] = s
    symmetrize(a3)


@njit(cache=True)
def nis_inflated(a3, r, z, lam, s3, l3):
    """NIS ``z^T (lam A + R)^-1 z`` (inf if that matrix is not positive definite)."""
    for i in range(3):
        for j in range(3):
            s3[i, j] = lam * a3[i, j] + r[i, j]
    symmetrize(s3)
    if not cholesky_inplace(s3, l3):
        return math.inf
    w = np.empty(3)
    chol_solve_vec(l3, z, w)
    return z[0] * w[0] + z[1] * w[1] + z[2] * w[2]


@njit(cache=True)
def gate_reset_factor(p, la, z, r, target, a3, s3, l3):
    """Factor ``lam >= 1`` by which the navigation block of ``p`` must be scaled for the fix's NIS
    to equal ``target``: the root of the decreasing ``z^T (lam H P H^T + R)^-1 z`` (bisection in
    log lam over [1, 1e24], relative precision ~1e-12)."""
    position_hph(p, la, a3)
    if nis_inflated(a3, r, z, 1.0, s3, l3) <= target:
        return 1.0
    lo = 0.0
    hi = 24.0 * math.log(10.0)
    if nis_inflated(a3, r, z, math.exp(hi), s3, l3) > target:
        return math.exp(hi)
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        if nis_inflated(a3, r, z, math.exp(mid), s3, l3) > target:
            lo = mid
        else:
            hi = mid
    return math.exp(hi)


@njit(cache=True)
def inflate_nav(p, lam):
    """``p <- D p D`` with ``D = diag(sqrt(lam) I9, I12)``: the navigation block scaled by ``lam``,
    its correlations with the sensor states kept (SPD is preserved)."""
    sq = math.sqrt(lam)
    n = p.shape[0]
    for i in range(9):
        for j in range(9):
            p[i, j] *= lam
        for j in range(9, n):
            p[i, j] *= sq
            p[j, i] *= sq


@njit(cache=True)
def correct_nav(nav, dx):
    """Remove a navigation error ``dx[0:9]`` from ``nav`` (10,) = lat, lon, h, v_ned, q_nb, in place.

    Position and velocity minus their errors; attitude ``q <- exp(phi) (x) q`` (the exact inverse
    of attitude.attitude_error, as attitude.correct_attitude).
    """
    lat = nav[0]
    h = nav[2]
    rm, rn = radii_nb(lat)
    nav[0] = lat - dx[0] / (rm + h)
    nav[1] = nav[1] - dx[1] / ((rn + h) * math.cos(lat))
    nav[2] = h + dx[2]
    nav[3] -= dx[3]
    nav[4] -= dx[4]
    nav[5] -= dx[5]
    pw, px, py, pz = rv2q_nb(dx[6], dx[7], dx[8])
    w, x, y, z = qmul_nb(pw, px, py, pz, nav[6], nav[7], nav[8], nav[9])
    w, x, y, z = qnormalize_nb(w, x, y, z)
    nav[6] = w
    nav[7] = x
    nav[8] = y
    nav[9] = z


@njit(cache=True)
def apply_correction(nav, sens, dx):
    """Closed-loop feedback of an error estimate ``dx`` (21,): :func:`correct_nav` for the nav
    state, and the residual sensor errors added to the sensor estimates ``sens`` (12,)."""
    correct_nav(nav, dx)
    for i in range(12):
        sens[i] += dx[9 + i]


# --- record layouts shared by the forward filter and the smoother -------------------------------
# per IMU sample (forward output): t, nav (lat, lon, h, v_ned, q_nb), 1-sigma of dr/dv/phi at the
# latest covariance epoch, compensated increments and dt (what the smoother needs to rebuild F)
O_T, O_NAV, O_STD, O_DTH, O_DVL, O_DT = 0, 1, 11, 20, 23, 26
W_OUT = 27
# per covariance epoch: t, sample index, update slot (-1: none), P- packed, phi rows 0..8,
# diag(phi) rows 9..20, sensor estimates after the epoch's feedback
E_T, E_SAMPLE, E_SLOT, E_PM = 0, 1, 2, 3
E_PHI = E_PM + N_PACK
E_PHID = E_PHI + 9 * 21
E_SENS = E_PHID + 12
W_EP = E_SENS + 12
# per epoch with at least one applied GNSS update: epoch index, P+ packed, fed-back correction u
U_EPOCH, U_PP = 0, 1
U_U = U_PP + N_PACK
W_UP = U_U + 21
# per GNSS fix: fix time, time of the IMU sample it was processed at, status, NIS, innovation, R diag
G_TFIX, G_TSAMPLE, G_STATUS, G_NIS, G_Z, G_RDIAG = 0, 1, 2, 3, 4, 7
W_GL = 10
GNSS_STATUS = ('used', 'gated', 'bad_innovation_cov', 'late', 'nonfinite', 'after_end', 'rejected_shared')


@njit(cache=True)
def phi_from_record(rec, phi):
    """Expand the transition stored in an epoch record into the dense (21, 21) ``phi``."""
    for i in range(21):
        for j in range(21):
            phi[i, j] = 0.0
    k = E_PHI
    for i in range(9):
        for j in range(21):
            phi[i, j] = rec[k]
            k += 1
    for d in range(12):
        phi[9 + d, 9 + d] = rec[E_PHID + d]


@njit(cache=True)
def phi_to_record(phi, rec):
    k = E_PHI
    for i in range(9):
        for j in range(21):
            rec[k] = phi[i, j]
            k += 1
    for d in range(12):
        rec[E_PHID + d] = phi[9 + d, 9 + d]
