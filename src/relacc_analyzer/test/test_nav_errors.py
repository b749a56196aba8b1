"""Navigation errors against exact synthetic cases.  The truth is built here from first principles
(closed-form WGS-84 geodetic -> ECEF, ENU axes as ECEF columns, scipy's Rotation for Euler angles and
quaternions), independently of gnss_ins_ekf, which the code under test uses."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from relacc_analyzer import nav_errors as ne

A_WGS, F_WGS = 6378137.0, 1 / 298.257223563
E2 = F_WGS * (2 - F_WGS)
FLU_FRD = np.diag([1.0, -1.0, -1.0])
DATUM_DEG = (30.5, 114.3, 20.0)
DATUM = (np.radians(30.5), np.radians(114.3), 20.0)


def ecef(lat_deg, lon_deg, h):
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    rn = A_WGS / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    return np.array([(rn + h) * np.cos(lat) * np.cos(lon), (rn + h) * np.cos(lat) * np.sin(lon),
                     (rn * (1 - E2) + h) * np.sin(lat)])


def c_ecef_ned(lat_deg, lon_deg):
    """Columns: north, east, down unit vectors in ECEF."""
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    n = [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)]
    e = [-np.sin(lo), np.cos(lo), 0.0]
    d = [-np.cos(la) * np.cos(lo), -np.cos(la) * np.sin(lo), -np.sin(la)]
    return np.array([n, e, d]).T


def c_ecef_enu(lat_deg, lon_deg):
    c = c_ecef_ned(lat_deg, lon_deg)
    return np.stack([c[:, 1], c[:, 0], -c[:, 2]], 1)


def odometry_at(point_deg, d_ned, v_ned, rpy_deg, local_orientation=False):
    """nav_msgs/Odometry content (map ENU position, FLU-wrt-ENU quaternion xyzw, FLU body velocity)
    of a body at ``point_deg`` + NED offset ``d_ned`` (in the point's NED), with NED velocity
    ``v_ned`` and Euler ZYX ``rpy_deg`` w.r.t. the point's NED."""
    c_e_n = c_ecef_ned(*point_deg[:2])
    x = ecef(*point_deg) + c_e_n @ np.asarray(d_ned)
    c_enu0_e = c_ecef_enu(*DATUM_DEG[:2]).T
    pos = c_enu0_e @ (x - ecef(*DATUM_DEG))
    c_n_frd = Rotation.from_euler('ZYX', np.radians(rpy_deg)[::-1]).as_matrix()  # Rz(y) Ry(p) Rx(r)
    world = c_ecef_enu(*point_deg[:2]).T if local_orientation else c_enu0_e
    c_enu_flu = world @ c_e_n @ c_n_frd @ FLU_FRD
    v_enu = world @ c_e_n @ np.asarray(v_ned)
    return pos, Rotation.from_matrix(c_enu_flu).as_quat(), c_enu_flu.T @ v_enu


def trajectories(cases, stamps=None, **kw):
    """Reference and solution Trajectory from [(point, d_ref, d_sol, v_ref, v_sol, rpy_ref, rpy_sol)]."""
    n = len(cases)
    stamps = np.arange(n, dtype=np.int64) * 5_000_000 if stamps is None else stamps
    out = []
    for side in (0, 1):
        rows = [odometry_at(c[0], c[1 + side], c[3 + side], c[5 + side], **kw) for c in cases]
        out.append(ne.Trajectory(stamps, [r[0] for r in rows], [r[1] for r in rows],
                                 [r[2] for r in rows], name=('reference', 'solution')[side]))
    return out


def test_offsets_at_the_datum():
    d = np.array([0.012, -0.034, 0.005])
    dv = np.array([0.002, 0.001, -0.003])
    drpy = np.array([0.001, -0.002, 0.01])
    case = (DATUM_DEG, [0, 0, 0], d, [3.0, 4.0, 0.1], np.array([3.0, 4.0, 0.1]) + dv,
            [1.0, -2.0, 185.7 - 360], np.array([1.0, -2.0, 185.7 - 360]) + drpy)
    ref, sol = trajectories([case] * 3)
    e = ne.compute_errors(sol, ref, DATUM)
    np.testing.assert_allclose(e.values[:, :3], np.tile(d, (3, 1)), atol=1e-9)
    np.testing.assert_allclose(e.values[:, 3:6], np.tile(dv, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(e.values[:, 6:], np.tile(drpy, (3, 1)), atol=1e-9)
    # the ENU position offset maps to N, E, D as (n, e, -u): check once by hand too
    assert e.values[0, 0] == pytest.approx(sol.position[0, 1] - ref.position[0, 1], abs=1e-9)
    assert e.values[0, 2] == pytest.approx(-(sol.position[0, 2] - ref.position[0, 2]), abs=1e-9)


def test_far_from_datum_uses_the_reference_points_ned():
    far = (30.5 + 0.12, 114.3 + 0.25, 60.0)  # ~28 km from the datum
    d = np.array([0.30, -0.20, 0.10])
    v_ref = np.array([10.0, -5.0, 0.2])
    dv = np.array([0.01, 0.02, -0.03])
    rpy = np.array([0.854, -2.035, 95.7])
    drpy = np.array([0.01, -0.02, 0.05])
    ref, sol = trajectories([(far, [0, 0, 0], d, v_ref, v_ref + dv, rpy, rpy + drpy)])
    e = ne.compute_errors(sol, ref, DATUM)
    np.testing.assert_allclose(e.values[0, :3], d, atol=1e-8)
    np.testing.assert_allclose(e.values[0, 3:6], dv, atol=1e-10)
    np.testing.assert_allclose(e.values[0, 6:], drpy, atol=1e-8)
    # the datum's NED would be wrong by the ~0.25 deg between the two frames: > 1 mm here
    naive = (sol.position - ref.position)[0][[1, 0, 2]] * [1, 1, -1]
    assert np.max(np.abs(naive - d)) > 1e-3
    assert np.degrees(np.arccos(np.clip(
        np.trace(c_ecef_ned(*far[:2]).T @ c_ecef_ned(*DATUM_DEG[:2])) / 2 - 0.5, -1, 1))) > 0.2


def test_local_orientation_convention():
    far = (30.5 - 0.1, 114.3 - 0.2, 10.0)
    rpy = np.array([3.0, 1.0, -40.0])
    drpy = np.array([-0.03, 0.02, 0.04])
    v = np.array([1.0, 12.0, 0.0])
    ref, sol = trajectories([(far, [0, 0, 0], [0, 0, 0], v, v, rpy, rpy + drpy)],
                            local_orientation=True)
    e = ne.compute_errors(sol, ref, DATUM, orientation_frame='local')
    np.testing.assert_allclose(e.values[0, 6:], drpy, atol=1e-8)
    np.testing.assert_allclose(e.values[0, 3:6], 0.0, atol=1e-10)
    with pytest.raises(ne.NavErrorsError, match="orientation_frame"):
        ne.compute_errors(sol, ref, DATUM, orientation_frame='body')


@pytest.mark.parametrize('yaw_ref,dyaw', [(179.5, 1.0), (-179.5, -1.0), (179.9, 0.3), (-0.1, 0.2)])
def test_yaw_wraps_across_180(yaw_ref, dyaw):
    rpy = np.array([0.5, 0.3, yaw_ref])
    ref, sol = trajectories([(DATUM_DEG, [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], rpy,
                              rpy + [0, 0, dyaw])])
    e = ne.compute_errors(sol, ref, DATUM)
    assert e.values[0, 8] == pytest.approx(dyaw, abs=1e-9)


def test_roll_wraps_too():
    ref, sol = trajectories([(DATUM_DEG, [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [179.8, 0, 10],
                              [-179.9, 0, 10])])
    assert ne.compute_errors(sol, ref, DATUM).values[0, 6] == pytest.approx(0.3, abs=1e-9)


def _static(n, t0=0, step=5_000_000, offset=(0.01, 0.0, 0.0)):
    st = t0 + np.arange(n, dtype=np.int64) * step
    q = np.tile([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], (n, 1))  # FLU x -> north: roll=pitch=yaw=0
    return ne.Trajectory(st, np.tile(offset, (n, 1)), q, np.zeros((n, 3)))


def test_partial_overlap_is_used_and_reported():
    sol = _static(1000, t0=0)
    ref = _static(1000, t0=500 * 5_000_000, offset=(0, 0, 0))
    e = ne.compute_errors(sol, ref, DATUM)
    c = e.coverage
    assert (c.matched, c.solution_unmatched, c.reference_unmatched) == (500, 500, 500)
    assert (c.first_ns, c.last_ns) == (500 * 5_000_000, 999 * 5_000_000)
    np.testing.assert_allclose(e.values[:, 1], 0.01, atol=1e-12)  # ENU x = east
    np.testing.assert_allclose(e.values[:, [0, 2, 6, 7, 8]], 0.0, atol=1e-9)
    assert 'matched 500 of 1000 solution / 1000 reference' in c.line()


def test_no_common_stamps_is_a_clear_error():
    sol = _static(10)
    ref = _static(10, t0=1)  # 1 ns late
    with pytest.raises(ne.NavErrorsError, match=r'no common stamps between trajectory \(10 samples, '
                                                r'0\.\.45000000 ns\) and .* within 0 ns'):
        ne.compute_errors(sol, ref, DATUM)
    e = ne.compute_errors(sol, ref, DATUM, tolerance_ns=10)
    assert e.coverage.matched == 10 and e.coverage.tolerance_ns == 10
    with pytest.raises(ne.NavErrorsError, match='no common stamps.*empty'):
        ne.compute_errors(sol, _static(0), DATUM)


def test_tolerance_matching_is_one_to_one_and_closest():
    i, j = ne.match_stamps(np.array([0, 4, 6, 10, 30]), np.array([5, 10, 20]), tolerance_ns=2)
    # 4 and 6 are both 1 ns from 5: the earlier wins; 10 matches 10; 30 has nothing within 2 ns
    np.testing.assert_array_equal(i, [1, 3])
    np.testing.assert_array_equal(j, [0, 1])
    i, j = ne.match_stamps(np.array([3, 6]), np.array([5, 10]), tolerance_ns=2)
    np.testing.assert_array_equal(i, [1])  # 6 is closer to 5 than 3 is
    with pytest.raises(ne.NavErrorsError, match='tolerance'):
        ne.match_stamps(np.array([1]), np.array([1]), tolerance_ns=-1)


def test_unsorted_and_duplicate_stamps_are_sorted_and_counted():
    sol = _static(6)
    perm = [3, 0, 5, 1, 4, 2, 2]  # sample 2 twice
    sol = sol.take(perm)
    e = ne.compute_errors(sol, _static(6, offset=(0, 0, 0)), DATUM)
    assert e.coverage.solution_duplicates == 1 and e.coverage.matched == 6
    np.testing.assert_array_equal(e.stamp_ns, np.arange(6) * 5_000_000)


def test_nan_sample_gives_nan_errors_excluded_by_rmse():
    sol = _static(5)
    sol.position[2, 0] = np.nan
    e = ne.compute_errors(sol, _static(5, offset=(0, 0, 0)), DATUM)
    assert np.isnan(e.values[2, 1]) and np.isfinite(e.values[[0, 1, 3, 4], 1]).all()
    r, n = ne.rmse(e.values)
    assert n[1] == 4 and r[1] == pytest.approx(0.01, rel=1e-9)


def test_rmse_is_eq1():
    v = np.array([[1.0, 3.0], [-2.0, np.nan], [2.0, 4.0]])
    r, n = ne.rmse(v)
    np.testing.assert_allclose(r, [np.sqrt(3.0), np.sqrt(12.5)])
    np.testing.assert_array_equal(n, [3, 2])
    r, n = ne.rmse(np.full((2, 1), np.nan))
    assert np.isnan(r[0]) and n[0] == 0


def test_on_grid_marks_gaps_and_rejects_off_grid_stamps():
    st = np.array([0, 5, 10, 25, 30]) * 1_000_000  # 200 Hz, 15 and 20 ms missing
    es = ne.ErrorSeries(st, np.arange(5.0)[:, None] * np.ones((1, 9)), None)
    g, gaps = es.on_grid(200.0)
    assert g.shape == (7, 9) and gaps == 2
    assert np.isnan(g[3:5]).all() and g[5, 0] == 3.0
    es.stamp_ns = np.array([0, 5, 10, 27, 30]) * 1_000_000 + np.array([0, 0, 0, 500_000, 0])
    with pytest.raises(ne.NavErrorsError, match='off the 200 Hz grid'):
        es.on_grid(200.0)
    es.stamp_ns = np.array([0, 5, 10, 14, 15]) * 1_000_000
    with pytest.raises(ne.NavErrorsError, match='same 200 Hz grid slot'):
        es.on_grid(200.0)


def test_trajectory_shape_errors_name_the_side():
    with pytest.raises(ne.NavErrorsError, match=r'solution: orientation must have shape \(2, 4\)'):
        ne.Trajectory(np.zeros(2, dtype=np.int64), np.zeros((2, 3)), np.zeros((2, 3)),
                      np.zeros((2, 3)), name='solution')
    with pytest.raises(ne.NavErrorsError, match='integer'):
        ne.Trajectory(np.zeros(2), np.zeros((2, 3)), np.zeros((2, 4)), np.zeros((2, 3)))


def test_prepared_reference_gives_the_same_errors_and_checks_its_datum():
    far = (30.5 + 0.05, 114.3 - 0.1, 30.0)
    cases = [(far, [0, 0, 0], [0.01 * k, -0.02, 0.003], [5.0, 1.0, 0.0], [5.0, 1.0 + 0.001 * k, 0.0],
              [1.0, 2.0, 170.0 + 3 * k], [1.0, 2.0 + 0.01, 170.0 + 3 * k + 0.02]) for k in range(6)]
    ref, sol = trajectories(cases)
    prepared = ne.Reference(ref, DATUM)
    part = sol.take(np.arange(2, 5))
    for s in (sol, part):
        a = ne.compute_errors(s, ref, DATUM)
        b = ne.compute_errors(s, prepared, DATUM)
        np.testing.assert_array_equal(a.values, b.values)
        assert a.coverage == b.coverage
    assert ne.compute_errors(part, prepared, DATUM).coverage.reference_unmatched == 3
    with pytest.raises(ne.NavErrorsError, match='prepared for datum'):
        ne.compute_errors(sol, prepared, (DATUM[0] + 1e-6, DATUM[1], DATUM[2]))
    with pytest.raises(ne.NavErrorsError, match='prepared for datum'):
        ne.compute_errors(sol, prepared, DATUM, orientation_frame='local')


def test_reference_prepared_row_by_row_is_the_same_numbers_in_any_split_and_layout():
    """The analyzer prepares its reference as samples arrive (chunks of any size, rows of a wider
    array) and reuses the rows for every batch of errors: bit for bit the numbers of one call."""
    rng = np.random.default_rng(3)
    n = 5003
    vals = np.empty((n, 10))
    vals[:, 0:3] = rng.normal(0, 3000.0, (n, 3))
    q = rng.normal(size=(n, 4))
    vals[:, 3:7] = q / np.linalg.norm(q, axis=1, keepdims=True)
    vals[:, 7:10] = rng.normal(0, 20.0, (n, 3))
    stamps = np.arange(n, dtype=np.int64) * 5_000_000
    wide = ne.Trajectory(stamps, vals[:, 0:3], vals[:, 3:7], vals[:, 7:10], name='reference')
    dense = ne.Trajectory(stamps, *(np.ascontiguousarray(vals[:, a:b]) for a, b in ((0, 3), (3, 7), (7, 10))))
    for frame in ne.ORIENTATION_FRAMES:
        full = ne.prepare_reference(dense, DATUM, frame)
        for tr in (wide, dense):
            cuts = np.unique(np.concatenate([[0, n], rng.integers(0, n, 40), [1, 2, 3, 7, 4096]]))
            parts = [ne.prepare_reference(tr.take(np.arange(a, b)), DATUM, frame) for a, b in zip(cuts[:-1], cuts[1:])]
            for k in range(3):
                np.testing.assert_array_equal(np.concatenate([p[k] for p in parts]), full[k])
        ref = ne.Reference(dense, DATUM, frame)
        pre = ne.Reference(wide, DATUM, frame, prepared=full)
        back = np.concatenate([np.arange(n)[::-1], [5, 9]])     # unsorted, with repeated stamps
        shuffled = ne.Reference(dense.take(back), DATUM, frame, prepared=tuple(a[back] for a in full))
        assert shuffled.duplicates == 2
        for other in (pre, shuffled):
            for a, b in ((ref.c_ref_datum, other.c_ref_datum), (ref.euler, other.euler), (ref.v_ned, other.v_ned)):
                np.testing.assert_array_equal(a, b)
        sol = ne.Trajectory(stamps[::2], vals[::2, 0:3] + 0.5, vals[::2, 3:7], vals[::2, 7:10] - 0.1)
        e = ne.compute_errors(sol, ref, DATUM, orientation_frame=frame)
        rows = np.arange(0, n, 2)
        np.testing.assert_array_equal(
            ne.errors_of(sol, dense.position[rows], *(a[rows] for a in full), frame), e.values)


def test_known_errors_are_used_only_when_they_are_those_of_the_match():
    far = (30.5 + 0.05, 114.3 - 0.1, 30.0)
    cases = [(far, [0, 0, 0], [0.01 * k, -0.02, 0.003], [5.0, 1.0, 0.0], [5.0, 1.0 + 0.001 * k, 0.0],
              [1.0, 2.0, 170.0 + 3 * k], [1.0, 2.0 + 0.01, 170.0 + 3 * k + 0.02]) for k in range(6)]
    ref, sol = trajectories(cases)
    e = ne.compute_errors(sol, ref, DATUM)
    back = np.arange(6)[::-1]
    k = ne.compute_errors(sol, ref, DATUM, known=(e.stamp_ns[back], e.values[back]))
    np.testing.assert_array_equal(k.values, e.values)
    assert k.coverage == e.coverage
    marked = e.values + 1.0
    assert np.array_equal(ne.compute_errors(sol, ref, DATUM, known=(e.stamp_ns, marked)).values, marked)
    for wrong in ((e.stamp_ns[:5], marked[:5]), (e.stamp_ns + 1, marked)):     # not the matched stamps
        np.testing.assert_array_equal(ne.compute_errors(sol, ref, DATUM, known=wrong).values, e.values)
