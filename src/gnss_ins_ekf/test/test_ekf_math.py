"""Unit tests of the EKF pieces against independent truths.

- transition matrix vs the numerical Jacobian of the mechanization (strapdown.ins_step_nb);
- discrete process noise vs Van Loan's exact integral (scipy.linalg.expm);
- Joseph update / gate / NIS vs the textbook formulas in numpy;
- innovation with lever arm vs exact geodetic geometry; feedback as the inverse of the error definition;
- closed-loop RTS (fed-back corrections as known inputs) vs the batch least-squares solution of the
  same linear system, and the naive RTS (corrections ignored) returning zeros.
"""
import numpy as np
import pytest
from scipy.linalg import expm

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth
from gnss_ins_ekf import strapdown as sd
from gnss_ins_ekf.ekf_math import (E_PM, E_SAMPLE, E_SLOT, E_T, N_PACK, U_PP, U_U, W_EP, W_UP,
                                   accumulate_phi, apply_correction, build_fdt, chol_solve_mat,
                                   chol_solve_vec, cholesky_inplace,
                                   correct_nav, gap_noise_end, gap_pos_var_inside, gate_reset_factor,
                                   gnss_innovation, gnss_update, inflate_nav, pack_sym,
                                   phi_to_record, position_hph, process_noise, propagate_cov,
                                   unpack_sym)
from gnss_ins_ekf.smoother import rts_backward

LAT0, LON0, H0 = np.radians(30.5), np.radians(114.3), 50.0
V0 = np.array([10.0, 8.0, -0.5])
Q0 = att.euler_to_quat(np.radians([2.0, -3.0, 40.0]))


def _perturb_state(e):
    """Nav state whose error w.r.t. (LAT0.., V0, Q0) is e[0:9] by the filter's error definitions."""
    rm, rn = earth.radii(LAT0)
    return sd.make_state(LAT0 + e[0] / (rm + H0), LON0 + e[1] / ((rn + H0) * np.cos(LAT0)), H0 - e[2],
                         V0 + e[3:6], att.correct_attitude(Q0, -e[6:9]))


def _nav_error(xp, xn):
    rm, rn = earth.radii(xn[0])
    h = xn[2]
    dr = [(xp[0] - xn[0]) * (rm + h), (xp[1] - xn[1]) * (rn + h) * np.cos(xn[0]), -(xp[2] - xn[2])]
    return np.concatenate([dr, xp[3:6] - xn[3:6], att.attitude_error(xp[6:10], xn[6:10])])


def _motion(n, dt):
    k = np.arange(n)[:, None]
    w_b = np.array([0.02, -0.03, 0.3])
    f_b = np.array([1.5, 0.7, -9.7])
    return w_b * dt * (1 + 0.3 * np.sin(k * 0.05)), f_b * dt + 0.02 * np.cos(k * 0.07)


def test_transition_matches_numerical_jacobian_of_mechanization():
    """Phi accumulated over 1 s (200 samples, turning at 0.3 rad/s) vs central differences of
    ins_step_nb for all 21 error directions (sensor errors injected into the increments)."""
    dt, n = 1 / 200, 200
    dth, dvl = _motion(n, dt)

    def run(e):
        x = _perturb_state(e)
        d1 = dth + e[9:12] * dt + e[15:18] * dth
        d2 = dvl + e[12:15] * dt + e[18:21] * dvl
        for i in range(n):
            sd.ins_step_nb(x, d1[i], d2[i], dt)
        return x

    xn = run(np.zeros(21))
    eps = np.array([1.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-5] * 3 + [1e-3] * 3 + [1e-4] * 6)
    jac = np.zeros((9, 21))
    for j in range(21):
        e = np.zeros(21)
        e[j] = eps[j]
        jac[:, j] = (_nav_error(run(e), xn) - _nav_error(run(-e), xn)) / (2 * eps[j])
    x = sd.make_state(LAT0, LON0, H0, V0, Q0)
    phi = np.eye(21)
    fn, c = np.zeros((9, 21)), np.zeros((3, 3))
    for i in range(n):
        sd.ins_step_nb(x, dth[i], dvl[i], dt)
        att.q2dcm_into_nb(x[6:10], c)
        build_fdt(x[0], x[2], x[3], x[4], x[5], c, dth[i], dvl[i], dt, np.zeros(12), fn)
        accumulate_phi(phi, fn, np.ones(12))
    rel = np.abs(phi[:9] - jac).max(axis=0) / np.abs(jac).max(axis=0)
    assert rel.max() < 2e-3, rel
    # the couplings that matter are large, so the comparison is not vacuous
    assert abs(jac[3, 7]) > 1.0 and abs(jac[0, 7]) > 1.0 and abs(jac[6, 9]) > 0.5


def test_transition_second_order_terms_are_needed():
    """Without the trapezoid/mid-attitude terms Phi_r,phi is short by ~1/N (shows the test above bites)."""
    dt, n = 1 / 200, 200
    dth, dvl = _motion(n, dt)
    x = sd.make_state(LAT0, LON0, H0, V0, Q0)
    phi1, phi2 = np.eye(21), np.eye(21)
    fn, c = np.zeros((9, 21)), np.zeros((3, 3))
    for i in range(n):
        sd.ins_step_nb(x, dth[i], dvl[i], dt)
        att.q2dcm_into_nb(x[6:10], c)
        build_fdt(x[0], x[2], x[3], x[4], x[5], c, dth[i], dvl[i], dt, np.zeros(12), fn)
        accumulate_phi(phi1, fn, np.ones(12))
        # first-order only: F dt rebuilt from a tiny dt and scaled (second-order terms vanish)
        build_fdt(x[0], x[2], x[3], x[4], x[5], c, dth[i] * 1e-6, dvl[i] * 1e-6, dt * 1e-6, np.zeros(12), fn)
        accumulate_phi(phi2, fn * 1e6, np.ones(12))
    r = phi2[0, 7] / phi1[0, 7]
    assert 1 - 1.5 / n < r < 1 - 0.5 / n


def test_accumulate_phi_is_the_plain_product_bit_for_bit():
    """The in-place column form gives the doubles of ``M @ phi`` summed term by term in the
    order of the plain loop (Python floats: an independent evaluation), over a product of
    300 factors with the filter's sparsity, decays and signs."""
    rng = np.random.default_rng(7)
    x = sd.make_state(LAT0, LON0, H0, V0, Q0)
    dth, dvl = _motion(300, 1 / 200)
    fn, c = np.zeros((9, 21)), np.zeros((3, 3))
    phi = np.eye(21)
    ref = [[float(v) for v in row] for row in np.eye(21)]
    for k in range(300):
        sd.ins_step_nb(x, dth[k], dvl[k], 1 / 200)
        att.q2dcm_into_nb(x[6:10], c)
        build_fdt(x[0], x[2], x[3], x[4], x[5], c, dth[k], dvl[k], 1 / 200, rng.normal(0, 1e-3, 12), fn)
        decay = np.exp(-rng.uniform(0, 1e-3, 12))
        accumulate_phi(phi, fn, decay)
        new = [row[:] for row in ref]
        for i in range(9):
            for j in range(21):
                s = ref[i][j]
                for m in range(9):
                    s += float(fn[i, m]) * ref[m][j]
                if j >= 9:
                    s += float(fn[i, j]) * ref[j][j]
                new[i][j] = s
        for d in range(12):
            new[9 + d][9 + d] = ref[9 + d][9 + d] * float(decay[d])
        ref = new
    assert np.array_equal(phi.view(np.int64), np.array(ref).view(np.int64)) and np.count_nonzero(phi[:9]) > 150
    assert np.array_equal(phi[9:, 9:], np.diag(np.diag(phi[9:, 9:])))


def _dense(a, b, bt=False, skip_zero_a=False):
    """``a @ b`` (``a @ b.T``) in Python floats, every term added in index order from 0.0."""
    n = len(a)
    out = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                if skip_zero_a and a[i][k] == 0.0:
                    continue
                s += a[i][k] * (b[j][k] if bt else b[k][j])
            out[i][j] = s
    return out


def _sym(p):
    n = len(p)
    for i in range(n):
        for j in range(i + 1, n):
            p[i][j] = p[j][i] = 0.5 * (p[i][j] + p[j][i])
    return p


def test_structured_covariance_products_are_the_dense_ones_bit_for_bit():
    """process_noise and propagate_cov leave out the terms that the structure of phi and Qc' makes
    zero: the doubles are those of the dense products (Python floats, every term in index order),
    with a random-constant sensor state (decay 1, D's diagonal 0) and a zero noise density."""
    rng = np.random.default_rng(11)
    x = sd.make_state(LAT0, LON0, H0, V0, Q0)
    dth, dvl = _motion(40, 1 / 200)
    fn, c = np.zeros((9, 21)), np.zeros((3, 3))
    phi = np.eye(21)
    decay = np.exp(-rng.uniform(0, 1e-3, 12))
    decay[4] = 1.0
    for k in range(40):
        sd.ins_step_nb(x, dth[k], dvl[k], 1 / 200)
        att.q2dcm_into_nb(x[6:10], c)
        build_fdt(x[0], x[2], x[3], x[4], x[5], c, dth[k], dvl[k], 1 / 200, rng.normal(0, 1e-3, 12), fn)
        accumulate_phi(phi, fn, decay)
    dens2 = np.array([1e-6, 2e-6, 0.0, 3e-9, 4e-9, 5e-9])
    psd = rng.uniform(1e-14, 1e-10, 12)
    psd[7] = 0.0
    dT = 40 / 200
    qc_, t1_, q = np.empty((21, 21)), np.empty((21, 21)), np.empty((21, 21))
    process_noise(phi, c, dens2, psd, dT, qc_, t1_, q)
    # the dense reference
    qc = [[0.0] * 21 for _ in range(21)]
    for blk in range(2):
        for i in range(3):
            for j in range(3):
                s = 0.0
                for k in range(3):
                    s += float(c[i, k]) * float(dens2[3 * blk + k]) * float(c[j, k])
                qc[3 + 3 * blk + i][3 + 3 * blk + j] = s
    for d in range(12):
        qc[9 + d][9 + d] = float(psd[d])
    dd = [[float(v) - (1.0 if i == j else 0.0) for j, v in enumerate(row)] for i, row in enumerate(phi)]
    t1 = _dense(dd, qc, skip_zero_a=True)
    t2 = _dense(dd, t1, skip_zero_a=True)
    ss = _dense(t1, dd, bt=True)
    qr = _sym([[qc[i][j] * dT + 0.5 * (t1[i][j] + t1[j][i]) * dT + ss[i][j] * dT / 3.0
                - (t2[i][j] + t2[j][i]) * dT / 12.0 for j in range(21)] for i in range(21)])
    assert np.array_equal(q.view(np.int64), np.array(qr).view(np.int64))
    a = rng.normal(size=(21, 21))
    p = a @ a.T * 1e-4 + np.eye(21) * 1e-6
    pr = [[float(v) for v in row] for row in p]
    propagate_cov(p, phi, q, np.empty((21, 21)))
    ph = [[float(v) for v in row] for row in phi]
    pr = _dense(_dense(ph, pr, skip_zero_a=True), ph, bt=True)
    pr = _sym([[pr[i][j] + qr[i][j] for j in range(21)] for i in range(21)])
    assert np.array_equal(p.view(np.int64), np.array(pr).view(np.int64))
    # not vacuous: the couplings through D are in the result
    assert np.count_nonzero(q[:9, 9:]) > 50 and np.count_nonzero(q[9:, 9:] - np.diag(np.diag(q[9:, 9:]))) == 0


def _van_loan(f, qc, dt):
    n = f.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -f
    m[:n, n:] = qc
    m[n:, n:] = f.T
    e = expm(m * dt)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]


def test_process_noise_vs_van_loan():
    """Q of a 0.1 s covariance interval vs the exact integral for a constant F (tactical noise)."""
    c = att.quat_to_dcm(Q0)
    fn = np.zeros((9, 21))
    tiny = 1e-7
    f_b = np.array([1.5, 0.7, -9.7])
    w_b = np.array([0.02, -0.03, 0.3])
    sens = np.zeros(12)
    build_fdt(LAT0, H0, *V0, c, w_b * tiny, f_b * tiny, tiny, sens, fn)
    tau = 3600.0
    f = np.zeros((21, 21))
    f[:9] = fn / tiny
    f[9:, 9:] = -np.eye(12) / tau
    arw, vrw = np.radians(0.04) / 60, 0.05 / 60
    sig = np.r_[[np.radians(1) / 3600] * 3, [5e-3] * 3, [3e-4] * 6]
    psd = 2 * sig ** 2 / tau
    qc = np.zeros((21, 21))
    qc[3:6, 3:6] = c @ np.diag([vrw ** 2] * 3) @ c.T
    qc[6:9, 6:9] = c @ np.diag([arw ** 2] * 3) @ c.T
    qc[9:, 9:] = np.diag(psd)
    dt = 0.1
    phi, q_exact = _van_loan(f, qc, dt)
    q = np.zeros((21, 21))
    process_noise(phi, c, np.r_[[vrw ** 2] * 3, [arw ** 2] * 3], psd, dt, np.zeros((21, 21)),
                  np.zeros((21, 21)), q)
    d = np.sqrt(np.diag(q_exact))
    err = np.abs(q - q_exact) / np.outer(d, d)
    assert err.max() < 1e-4, err.max()
    assert np.allclose(np.diag(q)[3:6], vrw ** 2 * dt, rtol=1e-3)
    # position variance from VRW: V^2 dt^3 / 3 (the Q = Qc dt approximation would give 0)
    assert np.allclose(np.diag(q)[0:3], vrw ** 2 * dt ** 3 / 3, rtol=1e-2)


def _spd(rng, n, scale):
    a = rng.standard_normal((n, n))
    return (a @ a.T + n * np.eye(n)) * np.outer(scale, scale) / n


def _h_matrix(la):
    h = np.zeros((3, 21))
    h[:, 0:3] = np.eye(3)
    h[:, 6:9] = att.skew(la)
    return h


def test_joseph_update_vs_textbook():
    rng = np.random.default_rng(3)
    scale = np.r_[[0.1] * 3, [0.02] * 3, [1e-3] * 3, [1e-6] * 3, [1e-3] * 3, [1e-4] * 6]
    p = _spd(rng, 21, scale)
    la = np.array([0.3, -0.2, 0.5])
    r = np.diag([1e-4, 2e-4, 4e-4])
    z = np.array([0.05, -0.02, 0.03])
    h = _h_matrix(la)
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    ikh = np.eye(21) - k @ h
    p_ref = ikh @ p @ ikh.T + k @ r @ k.T
    nis_ref = z @ np.linalg.solve(s, z)
    p1 = p.copy()
    dx = np.zeros(21)
    w = [np.zeros((21, 3)), np.zeros((21, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((21, 21))]
    st, nis = gnss_update(p1, la, z, r, 1e9, dx, *w)
    assert st == 0
    assert nis == pytest.approx(nis_ref, rel=1e-12)
    assert np.allclose(dx, k @ z, rtol=1e-10, atol=1e-15)
    assert np.allclose(p1, p_ref, rtol=1e-9, atol=1e-12 * np.abs(p_ref).max())
    # gate: a threshold just below the NIS rejects and leaves P untouched
    p2 = p.copy()
    st, nis2 = gnss_update(p2, la, z, r, nis_ref * 0.999, dx, *w)
    assert st == 1 and nis2 == pytest.approx(nis_ref) and np.array_equal(p2, p)


def test_gate_reset_factor_inflation_and_hph():
    """H P H^T vs numpy; the factor that brings the NIS to the target vs a root finder on the numpy
    NIS; the inflation equals D P D (navigation block x lam, its sensor correlations x sqrt(lam))
    and keeps P positive definite; a fix already inside the target needs no inflation."""
    from scipy.optimize import brentq
    rng = np.random.default_rng(5)
    scale = np.r_[[0.02] * 3, [0.01] * 3, [1e-3] * 3, [1e-6] * 3, [1e-3] * 3, [1e-4] * 6]
    p = _spd(rng, 21, scale)
    la = np.array([0.136, -0.301, -0.184])
    r = np.diag([4e-4, 4e-4, 1.6e-3])
    h = _h_matrix(la)
    a3, s3, l3 = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    position_hph(p, la, a3)
    assert np.allclose(a3, h @ p @ h.T, rtol=1e-12, atol=0)
    z = np.array([1.5, -2.0, 0.7])                        # metres off: NIS ~ 1e4
    nis = lambda lam: z @ np.linalg.solve(lam * h @ p @ h.T + r, z)   # noqa: E731
    lam = gate_reset_factor(p, la, z, r, 3.0, a3, s3, l3)
    assert nis(1.0) > 1e3 and lam > 1.0
    assert lam == pytest.approx(brentq(lambda x: nis(x) - 3.0, 1.0, 1e12, xtol=1e-12, rtol=1e-14), rel=1e-9)
    assert gate_reset_factor(p, la, np.array([0.01, 0.0, 0.0]), r, 3.0, a3, s3, l3) == 1.0
    d = np.diag(np.r_[np.full(9, np.sqrt(lam)), np.ones(12)])
    q = p.copy()
    inflate_nav(q, lam)
    assert np.allclose(q, d @ p @ d, rtol=1e-13, atol=0)
    assert np.linalg.eigvalsh(q).min() > 0
    # after the inflation the update sees exactly the target NIS
    w = [np.zeros((21, 3)), np.zeros((21, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((21, 21))]
    st, nis1 = gnss_update(q, la, z, r, 21.1, np.zeros(21), *w)
    assert st == 0 and nis1 == pytest.approx(3.0, rel=1e-9)


def test_gap_model_vs_integrated_linear_trend():
    """Position variance inside a gap: the acceleration deviation a (2 t / T - 1) integrated twice
    numerically (fine trapezoid), for a = A; at the end a T^2 / 6.  The end-of-gap covariance adds
    the documented diagonal and nothing else."""
    length, acc = 3.0, 0.8
    t = np.linspace(0.0, length, 300001)
    dev = acc * (2 * t / length - 1)
    dv = np.r_[0, np.cumsum(0.5 * (dev[1:] + dev[:-1]) * np.diff(t))]
    dr = np.r_[0, np.cumsum(0.5 * (dv[1:] + dv[:-1]) * np.diff(t))]
    assert abs(dv[-1]) < 1e-9                             # zero-mean deviation: no velocity error at the end
    for tau in (0.1, 0.7, 1.5, 2.9, 3.0):
        k = int(round(tau / length * (t.size - 1)))
        assert np.sqrt(gap_pos_var_inside(tau, length, acc)) == pytest.approx(abs(dr[k]), rel=1e-6)
    assert np.sqrt(gap_pos_var_inside(length, length, acc)) == pytest.approx(acc * length ** 2 / 6, rel=1e-12)
    p = np.eye(21) * 1e-4
    p[0, 5] = p[5, 0] = 1e-6
    q = p.copy()
    gap_noise_end(q, length, np.array([0.8, 0.8, 0.1]), 0.03, 1e-3)
    add = np.zeros(21)
    add[0:3] = (np.array([0.8, 0.8, 0.1]) * length ** 2 / 6) ** 2
    add[3:6] = (0.03 * length ** 1.5) ** 2
    add[6:8] = (1e-3 * length ** 1.5) ** 2
    add[8] = (1e-3 * length ** 3 / 8) ** 2
    assert np.allclose(q - p, np.diag(add), rtol=1e-12, atol=0)


def test_innovation_with_lever_arm_exact_geometry():
    """INS state = truth + (dr, phi); fix = exact antenna of the truth: z = dr + [(C l) x] phi."""
    lever = np.array([0.136, -0.301, -0.184])
    x_true = sd.make_state(LAT0, LON0, H0, V0, Q0)
    c_true = att.quat_to_dcm(Q0)
    ant = earth.ned_to_geodetic(c_true @ lever, LAT0, LON0, H0)
    e = np.zeros(21)
    e[0:3] = [0.8, -0.5, 0.3]
    e[6:9] = [2e-3, -1e-3, 3e-3]
    x = _perturb_state(e)
    c = att.quat_to_dcm(x[6:10])
    z, la = np.zeros(3), np.zeros(3)
    gnss_innovation(x, c, lever, ant[0], ant[1], ant[2], 0.0, z, la)
    pred = e[0:3] + att.skew(la) @ e[6:9]
    assert np.allclose(z, pred, atol=2e-6)            # second order: |phi|^2 |l|, |dr|^2 / R
    assert np.allclose(la, c @ lever)
    # a fix stamped dtb before the sample: the INS antenna is moved back along the velocity
    gnss_innovation(x_true, c_true, lever, ant[0], ant[1], ant[2], 0.004, z, la)
    assert np.allclose(z, -V0 * 0.004, atol=1e-9)


def test_feedback_inverts_the_error_definition():
    e = np.r_[[0.7, -1.2, 0.4], [0.05, -0.02, 0.01], [1e-3, -2e-3, 4e-3], np.arange(12) * 1e-4]
    x = _perturb_state(e)
    sens = np.zeros(12)
    apply_correction(x, sens, e)
    # exact up to second order (radii and cos(lat) taken at the corrected point: |dr|^2 tan(lat) / R)
    assert np.allclose(_nav_error(x, sd.make_state(LAT0, LON0, H0, V0, Q0)), 0.0, atol=5e-7)
    assert np.allclose(sens, e[9:])
    nav = _perturb_state(e)
    correct_nav(nav, e)
    assert np.allclose(nav[:10], x[:10], rtol=0, atol=1e-15)


def test_pack_unpack_and_cholesky():
    rng = np.random.default_rng(0)
    p = _spd(rng, 21, np.ones(21))
    v = np.zeros(N_PACK)
    pack_sym(p, v)
    q = np.zeros((21, 21))
    unpack_sym(v, q)
    assert np.array_equal(p, q)
    low = np.zeros((21, 21))
    assert cholesky_inplace(p, low)
    assert np.allclose(low, np.linalg.cholesky(p))
    # the solve for a matrix: the doubles of the vector solve column by column, and it solves
    b = rng.normal(size=(21, 21))
    x = np.empty((21, 21))
    chol_solve_mat(low, b, x)
    cols = np.empty((21, 21))
    for j in range(21):
        col = b[:, j].copy()
        chol_solve_vec(low, col, col)
        cols[:, j] = col
    assert np.array_equal(x.view(np.int64), cols.view(np.int64))
    assert np.allclose(p @ x, b, rtol=0, atol=1e-12 * np.abs(b).max())
    chol_solve_mat(low, b, b)                  # in place
    assert np.array_equal(b.view(np.int64), cols.view(np.int64))
    p[5, 5] = -1.0
    assert not cholesky_inplace(p, low)


# --- closed-loop RTS vs batch least squares ---------------------------------------------------------
def _toy_closed_loop(seed, n_ep=40, meas_every=3):
    """Linear 21-state system with the filter's structure, closed-loop KF in plain numpy.

    Returns the epoch/update records the smoother reads, the truth and what the batch solution needs.
    """
    rng = np.random.default_rng(seed)
    scale = np.r_[[0.1] * 3, [0.02] * 3, [1e-3] * 3, [1e-4] * 12]
    p0 = _spd(rng, 21, scale)
    qn = _spd(rng, 21, scale * 0.3)
    r = np.diag([1e-4, 1e-4, 4e-4])
    la = np.array([0.2, -0.3, -0.1])
    h = _h_matrix(la)
    ep = np.zeros((n_ep, W_EP))
    ups = []
    phis, us, zs = [], [], {}
    e_true = rng.multivariate_normal(np.zeros(21), p0)
    truth = []
    p = p0.copy()
    for k in range(n_ep):
        if k == 0:
            phi = np.eye(21)
            pm = p0.copy()
        else:
            phi = np.eye(21)
            phi[:9, :] += rng.standard_normal((9, 21)) * 0.05 * np.outer(scale[:9], 1 / scale)
            phi[9:, 9:] = np.diag(np.exp(-rng.uniform(0, 0.1, 12)))
            e_true = phi @ (e_true - us[-1]) + rng.multivariate_normal(np.zeros(21), qn)
            pm = phi @ p @ phi.T + qn
        truth.append(e_true.copy())
        rec = ep[k]
        rec[E_T] = k
        rec[E_SAMPLE] = k
        rec[E_SLOT] = -1
        pack_sym(pm, rec[E_PM:E_PM + N_PACK])
        phi_to_record(phi, rec)
        u = np.zeros(21)
        p = pm
        if k % meas_every == 1:
            z = h @ e_true + rng.multivariate_normal(np.zeros(3), r)
            s = h @ pm @ h.T + r
            kg = pm @ h.T @ np.linalg.inv(s)
            u = kg @ z
            ikh = np.eye(21) - kg @ h
            p = ikh @ pm @ ikh.T + kg @ r @ kg.T
            urec = np.zeros(W_UP)
            pack_sym(p, urec[U_PP:U_PP + N_PACK])
            urec[U_U:U_U + 21] = u
            rec[E_SLOT] = len(ups)
            ups.append(urec)
            zs[k] = z
        phis.append(phi)
        us.append(u)
    return dict(ep=ep, up=np.array(ups), phis=phis, us=us, zs=zs, p0=p0, q=qn, r=r, h=h,
                truth=np.array(truth))


def _batch_ls(d):
    """Minimise the full quadratic over e_0..e_{K-1} (pre-feedback errors); returns mean, cov diag."""
    n = len(d['phis'])
    m = 21 * n
    a = np.zeros((m, m))
    b = np.zeros(m)
    ip0 = np.linalg.inv(d['p0'])
    iq = np.linalg.inv(d['q'])
    ir = np.linalg.inv(d['r'])
    a[:21, :21] += ip0
    for k in range(1, n):
        phi, u = d['phis'][k], d['us'][k - 1]
        # residual e_k - phi e_{k-1} + phi u_{k-1}
        i0, i1 = slice(21 * (k - 1), 21 * k), slice(21 * k, 21 * (k + 1))
        a[i1, i1] += iq
        a[i1, i0] -= iq @ phi
        a[i0, i1] -= phi.T @ iq
        a[i0, i0] += phi.T @ iq @ phi
        c = -phi @ u
        b[i1] += iq @ c
        b[i0] -= phi.T @ iq @ c
    for k, z in d['zs'].items():
        i = slice(21 * k, 21 * (k + 1))
        a[i, i] += d['h'].T @ ir @ d['h']
        b[i] += d['h'].T @ ir @ z
    x = np.linalg.solve(a, b)
    cov = np.linalg.inv(a)
    return x.reshape(n, 21), np.diag(cov).reshape(n, 21)


@pytest.mark.parametrize('seed', [1, 2])
def test_closed_loop_rts_equals_batch_least_squares(seed):
    d = _toy_closed_loop(seed)
    n = d['ep'].shape[0]
    e_post, s_pre, ps = np.zeros((n, 21)), np.zeros((n, 21)), np.zeros((n, 21))
    assert rts_backward(d['ep'], d['up'], True, e_post, s_pre, ps) == 0
    x_ls, var_ls = _batch_ls(d)
    sig = np.sqrt(var_ls)
    assert np.abs(s_pre - x_ls).max(axis=0).max() / sig.min() < 1e-6
    assert np.allclose(s_pre / sig, x_ls / sig, atol=1e-6)
    assert np.allclose(ps, var_ls, rtol=1e-6)
    # post-feedback smoothed error = pre-feedback minus the fed-back correction
    assert np.allclose(e_post, s_pre - np.array(d['us']), atol=1e-12)
    # the smoother is better than the filter: smoothed variance below the filtered one everywhere
    pp = np.array([np.diag(_unpack_pp(d, k)) for k in range(n)])
    assert np.all(ps <= pp * (1 + 1e-9))
    # and it is not zero: the corrections are information
    assert np.abs(e_post[:-1]).max() > 0


def _unpack_pp(d, k):
    out = np.zeros((21, 21))
    slot = int(d['ep'][k, E_SLOT])
    src = d['up'][slot, U_PP:U_PP + N_PACK] if slot >= 0 else d['ep'][k, E_PM:E_PM + N_PACK]
    unpack_sym(np.ascontiguousarray(src), out)
    return out


def test_naive_rts_on_fed_back_states_returns_zero():
    """The issue's point: ignoring the fed-back corrections (u = 0) gives zero corrections."""
    d = _toy_closed_loop(1)
    up = d['up'].copy()
    up[:, U_U:U_U + 21] = 0.0
    n = d['ep'].shape[0]
    e_post, s_pre, ps = np.zeros((n, 21)), np.zeros((n, 21)), np.zeros((n, 21))
    rts_backward(d['ep'], up, False, e_post, s_pre, ps)
    assert np.all(e_post == 0.0) and np.all(s_pre == 0.0)
