"""Allan deviation and the eq. (20) ratio against independent truths: the hand-evaluated eq. (4),
allantools, brute-force window sums, and the analytic ADEV of white noise and random walk."""
import allantools
import numpy as np
import pytest

from relacc_analyzer import adev as A

RATE = 200.0


def rw_adev(sigma_w, m):
    """Exact Allan deviation of a discrete random walk y_k = sum w_i (step std sigma_w), clusters of
    m samples: AVAR = sigma_w^2 (2 m^2 + 1) / (6 m)  (derived by counting each step's weight)."""
    m = np.asarray(m, dtype=float)
    return sigma_w * np.sqrt((2 * m ** 2 + 1) / (6 * m))


def slope(taus, dev):
    return np.polyfit(np.log(taus), np.log(dev), 1)[0]


def test_eq4_by_hand():
    # clusters of 2: averages 0, 1, 3 -> differences 1, 2 -> AVAR = (1 + 4) / (2 * 2)
    y = [0.0, 0.0, 1.0, 1.0, 2.0, 4.0, 7.0]  # the 7th sample does not fill a cluster
    assert A.adev_eq4(y, 2) == pytest.approx(np.sqrt(5.0 / 4.0), rel=1e-15)
    with pytest.raises(A.AdevError, match='two clusters'):
        A.adev_eq4(y, 4)


@pytest.mark.parametrize('m', [1, 2, 3, 7, 50])
def test_eq4_equals_allantools_adev(m):
    y = np.random.default_rng(3).standard_normal(1003) * 0.01 + 0.5
    _t, dev, _e, n = allantools.adev(y, rate=RATE, data_type='freq', taus=[m / RATE])
    assert n[0] == 1003 // m - 1
    assert A.adev_eq4(y, m) == pytest.approx(dev[0], rel=1e-12)


@pytest.mark.parametrize('engine', A.ENGINES)
def test_oadev_equals_allantools_and_eq4_at_one_sample(engine):
    rng = np.random.default_rng(4)
    y = np.cumsum(rng.standard_normal(20000)) * 1e-3 + rng.standard_normal(20000) * 1e-2 + 3.0
    taus = A.tau_grid(y.size, RATE)
    r = A.oadev(y, RATE, taus, engine=engine)
    t0, d0, _e, n0 = allantools.oadev(y, rate=RATE, data_type='freq', taus=taus)
    np.testing.assert_array_equal(t0, taus)
    np.testing.assert_allclose(r.adev, d0, rtol=1e-9)
    np.testing.assert_array_equal(r.n_terms, n0)
    # overlapping and non-overlapping coincide for m = 1
    assert r.adev[0] == pytest.approx(A.adev_eq4(y, 1), rel=1e-9)
    assert r.n_nan == 0 and r.n_samples == y.size


def brute_force_oadev(y, m):
    """Every start j whose 2m samples are all finite: (mean of 2nd half - mean of 1st half)^2 / 2."""
    terms = [(np.mean(y[j + m:j + 2 * m]) - np.mean(y[j:j + m])) ** 2 / 2.0
             for j in range(y.size - 2 * m + 1) if np.all(np.isfinite(y[j:j + 2 * m]))]
    return (np.sqrt(np.mean(terms)) if terms else np.nan), len(terms)


@pytest.mark.parametrize('engine', A.ENGINES)
def test_nan_excluded_counted_and_pooled_exactly(engine):
    rng = np.random.default_rng(5)
    y = rng.standard_normal(600) + np.linspace(0, 3, 600)
    y[[0, 17, 18, 99, 300, 599]] = np.nan
    y[400:404] = np.inf  # treated like NaN (not finite)
    y[100:116] = np.nan
    # finite runs: 1..16, 19..98 (80 samples: exactly one window for m = 40), 116..299, 301..399, ...
    taus = np.array([1, 2, 4, 8, 16, 40, 41]) / RATE
    r = A.oadev(y, RATE, taus, engine=engine)
    assert r.n_nan == 6 + 4 + 16
    for i, m in enumerate([1, 2, 4, 8, 16, 40, 41]):
        dev, n = brute_force_oadev(y, m)
        assert r.n_terms[i] == n
        assert r.adev[i] == pytest.approx(dev, rel=1e-9)


def test_engines_agree_on_multichannel_input_with_gaps():
    rng = np.random.default_rng(6)
    y = rng.standard_normal((5000, 3)).cumsum(axis=0)
    y[1000:1010, 1] = np.nan
    y[::997, 2] = np.nan
    taus = A.tau_grid(5000, RATE, 'decade')
    a, b = (A.oadev(y, RATE, taus, engine=e) for e in A.ENGINES)
    np.testing.assert_allclose(a.adev, b.adev, rtol=1e-9)
    np.testing.assert_array_equal(a.n_terms, b.n_terms)
    np.testing.assert_array_equal(a.n_nan, [0, 10, 6])


@pytest.mark.parametrize('engine', A.ENGINES)
def test_threads_do_not_change_the_numbers(engine):
    rng = np.random.default_rng(8)
    y = rng.standard_normal((20000, 5)).cumsum(axis=0)
    y[300:340, 3] = np.nan
    taus = A.tau_grid(20000, RATE)
    one, many = (A.oadev(y, RATE, taus, engine=engine, workers=w) for w in (1, 4))
    np.testing.assert_array_equal(one.adev, many.adev)
    np.testing.assert_array_equal(one.n_terms, many.n_terms)
    np.testing.assert_array_equal(one.n_nan, many.n_nan)
    # and each channel alone gives its column: the channels do not mix between threads
    for c in range(5):
        np.testing.assert_array_equal(A.oadev(y[:, c], RATE, taus, engine=engine).adev, many.adev[:, c])


def test_all_nan_channel_gives_nan_not_error():
    y = np.full((100, 2), np.nan)
    y[:, 0] = np.arange(100.0)
    r = A.oadev(y, RATE, A.tau_grid(100, RATE))
    assert np.all(np.isnan(r.adev[:, 1])) and np.all(r.n_terms[:, 1] == 0) and r.n_nan[1] == 100
    assert np.all(np.isfinite(r.adev[:, 0]))


@pytest.mark.parametrize('engine', A.ENGINES)
def test_white_noise_slope_and_level(engine):
    sigma = 0.02
    y = np.random.default_rng(7).standard_normal(400_000) * sigma
    taus = A.tau_grid(y.size, RATE)
    taus = taus[taus <= 128 / RATE]  # m = 1 ... 128: 2.1 decades
    r = A.oadev(y, RATE, taus, engine=engine)
    assert slope(taus, r.adev) == pytest.approx(-0.5, rel=0.05)
    np.testing.assert_allclose(r.adev, sigma / np.sqrt(taus * RATE), rtol=0.05)


@pytest.mark.parametrize('engine', A.ENGINES)
def test_random_walk_slope_and_level(engine):
    sw = 1e-3
    y = np.cumsum(np.random.default_rng(8).standard_normal(2_000_000)) * sw
    m = 2 ** np.arange(3, 11)  # 8 ... 1024: 2.1 decades
    r = A.oadev(y, RATE, m / RATE, engine=engine)
    assert slope(m / RATE, r.adev) == pytest.approx(0.5, rel=0.05)
    np.testing.assert_allclose(r.adev, rw_adev(sw, m), rtol=0.06)


def test_tau_grid():
    m = A.averaging_factors(720_000)
    assert m[0] == 1 and np.all(m[1:] == 2 * m[:-1])
    assert m[-1] <= 720_000 / 9 < 2 * m[-1]
    assert A.tau_grid(720_000, RATE)[0] == 1 / RATE
    d = A.averaging_factors(720_000, 'decade')
    assert d[0] == 1 and np.all(np.diff(d) > 0) and d[-1] <= 80_000
    # 10 per decade (rounded, duplicates removed at the small end): 100, 126, ..., 794, 1000
    np.testing.assert_array_equal(d[(d >= 100) & (d <= 1000)],
                                  [100, 126, 158, 200, 251, 316, 398, 501, 631, 794, 1000])
    assert A.averaging_factors(90, min_clusters=9)[-1] == 8
    with pytest.raises(A.AdevError, match='too short.*5 samples'):
        A.tau_grid(5, RATE)
    with pytest.raises(A.AdevError, match='unknown tau grid'):
        A.tau_grid(100, RATE, kind='weekly')


def test_bad_arguments_are_clear():
    with pytest.raises(A.AdevError, match='integer multiple of 1/rate'):
        A.oadev(np.zeros(100), RATE, [0.0075])
    with pytest.raises(A.AdevError, match='unknown ADEV engine'):
        A.oadev(np.zeros(100), RATE, [0.005], engine='fortran')
    with pytest.raises(A.AdevError, match='positive'):
        A.oadev(np.zeros(100), 0.0, [0.005])
    with pytest.raises(A.AdevError, match='shape'):
        A.oadev(np.zeros((0, 3)), RATE, [0.005])


def test_ratio_is_the_mean_over_the_band_points_only():
    taus = np.array([1, 2, 4, 8, 16, 32, 64, 128, 256, 512]) / RATE  # 0.005 ... 2.56 s
    one = np.array([9.0, 1, 2, 3, 4, 5, 6, 7, 99, 99])
    al = np.array([1.0, 2, 4, 4, 8, 10, 12, 14, 1, 1])
    r, n = A.impact_ratio(taus, one, al)
    assert n == 8  # 0.005 .. 0.64 s; 1.28 and 2.56 s are outside
    assert r == pytest.approx((9 + 0.5 + 0.5 + 0.75 + 0.5 + 0.5 + 0.5 + 0.5) / 8, rel=1e-15)
    r2, n2 = A.impact_ratio(taus, one, al, band=(0.01, 0.04))
    assert n2 == 3 and r2 == pytest.approx((0.5 + 0.5 + 0.75) / 3)
    # NaN or zero denominators are skipped, per channel
    one2 = np.stack([one, one], 1)
    al2 = np.stack([al, al], 1)
    al2[0, 1] = np.nan
    al2[1, 1] = 0.0
    r3, n3 = A.impact_ratio(taus, one2, al2)
    np.testing.assert_array_equal(n3, [8, 6])
    assert r3[1] == pytest.approx((0.5 + 0.75 + 0.5 + 0.5 + 0.5 + 0.5) / 6)
    with pytest.raises(A.AdevError, match='no tau of the grid lies inside the band'):
        A.impact_ratio(taus, one, al, band=(3.0, 4.0))


def test_band_contains_its_ends_on_decade_grid():
    taus = A.tau_grid(720_000, RATE, 'decade')
    inside = taus[A.band_mask(taus)]
    assert inside[0] == 0.005 and inside[-1] == pytest.approx(1.0)


@pytest.mark.parametrize('engine', A.ENGINES)
def test_ratio_equals_analytic_value(engine):
    """one = white noise (s1); all = one + an independent white noise (s2) + a random walk (sw):
    ADEV_all^2 = s1^2/m + s2^2/m + sw^2 (2m^2+1)/(6m)  ->  ratio known analytically."""
    rng = np.random.default_rng(9)
    n = 2_000_000
    s1, s2, sw = 0.01, 0.003, 3e-4
    one = rng.standard_normal(n) * s1
    al = one + rng.standard_normal(n) * s2 + np.cumsum(rng.standard_normal(n)) * sw
    taus = A.tau_grid(n, RATE)
    ra = A.oadev(np.stack([one, al], 1), RATE, taus, engine=engine)
    ratio, npts = A.impact_ratio(taus, ra.adev[:, 0], ra.adev[:, 1])
    m = taus[A.band_mask(taus)] * RATE
    pointwise = (s1 / np.sqrt(m)) / np.sqrt((s1 ** 2 + s2 ** 2) / m + rw_adev(sw, m) ** 2)
    assert pointwise[0] > 0.95 and pointwise[-1] < 0.45  # the ratio varies across the band
    truth = np.mean(pointwise)
    assert npts == 8
    assert ratio == pytest.approx(truth, rel=0.01)


def test_numba_window_sums_are_the_brute_force_ones():
    """The compiled sums of squared second differences, dense and with NaN windows skipped, against
    a plain loop over every window, for factors up to and past half the series (no window: 0)."""
    rng = np.random.default_rng(21)
    x = np.cumsum(rng.standard_normal(301))
    bad = np.concatenate(([0], np.cumsum(rng.random(300) < 0.02)))
    m = np.array([1, 2, 3, 17, 100, 150, 151, 400], dtype=np.int64)
    want_s, want_masked, want_n = [], [], []
    for mm in m:
        w = [(j, x[j + 2 * mm] - 2.0 * x[j + mm] + x[j]) for j in range(max(0, x.size - 2 * mm))]
        want_s.append(sum(d * d for _j, d in w))
        keep = [d for j, d in w if bad[j + 2 * mm] == bad[j]]
        want_masked.append(sum(d * d for d in keep))
        want_n.append(len(keep))
    np.testing.assert_allclose(A._nb_dense(x, m), want_s, rtol=1e-12, atol=0)
    s, n = A._nb_masked(x, bad, m)
    np.testing.assert_allclose(s, want_masked, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(n, want_n)
    assert want_n[-2:] == [0, 0] and 0 < want_n[0] < 300
