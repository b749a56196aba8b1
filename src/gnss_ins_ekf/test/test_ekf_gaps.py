"""IMU time gaps and the gate reset of the EKF core, on exact synthetic truth.

A gap is made the way a stream produces it: samples removed, the increments of the lost
intervals merged into the next sample (its mean rates over the whole gap, docs/conventions.md).
The gaps are placed where the drive's acceleration varies most (turn and speed-change onsets,
the worst case for the unknown motion inside a gap).  Independent truths: the trajectory itself,
and the same run without the gap (same noise, same fixes).

Measured here (printed): normalised errors at the gap's end and over the 10 s after it, the
fixes used, the NIS 5-10 s after, and the distance to the no-gap run after 10 s.
"""
import dataclasses
import logging

import numpy as np
import pytest
from scipy.stats import chi2

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth, ekf, inverse, trajectory
from gnss_ins_ekf.imu_model import TABLE_III, ImuModel

LEVER = (0.136, -0.301, -0.184)
SIGMA = 0.02
DURATION = 100.0
N_GAPS = 4
CH = ('N', 'E', 'D', 'vN', 'vE', 'vD', 'phiN', 'phiE', 'phiD')


class Drive:
    """Seeded drive at ``rate`` with ``grade`` errors (random-constant biases at 1 sigma, white
    noise) and 1 Hz fixes of SIGMA on whole seconds, antenna at LEVER."""

    _cache = {}

    @classmethod
    def get(cls, rate, grade):
        key = (rate, grade)
        if key not in cls._cache:
            cls._cache[key] = cls(rate, grade)
        return cls._cache[key]

    def __init__(self, rate, grade, seed=5):
        self.rate, self.grade = rate, grade
        self.traj = trajectory.SyntheticDrive(seed, DURATION)
        self.t, dth, dvl = inverse.synthesize_imu(self.traj, rate)
        self.truth = self.traj.state(self.t)
        g = TABLE_III[grade]
        rng = np.random.default_rng(17)
        self.dth = dth + rng.standard_normal(3) * g['gbias'] / rate \
            + rng.standard_normal(dth.shape) * g['arw'] * np.sqrt(1 / rate)
        self.dvl = dvl + rng.standard_normal(3) * g['abias'] / rate \
            + rng.standard_normal(dvl.shape) * g['vrw'] * np.sqrt(1 / rate)
        tr = self.truth
        gi = np.flatnonzero(np.abs(np.round(self.t) - self.t) < 1e-9)[1:]
        off = att.quat_rotate(tr.q_nb[gi], LEVER) + rng.standard_normal((gi.size, 3)) * SIGMA
        lat, lon, h = earth.ned_to_geodetic(off, tr.lat[gi], tr.lon[gi], tr.h[gi])
        self.fixes = (self.t[gi], lat, lon, h, np.full((gi.size, 3), SIGMA))
        self.imu = ImuModel.table3(grade)
        ns = self.traj.nav_state(self.t[0])
        self.init = ekf.InitialState(ns.lat, ns.lon, ns.h, tuple(ns.v_ned), tuple(ns.q_nb), t=self.t[0])
        self.cfg = ekf.EkfConfig(lever_arm=LEVER, imu_rate=rate, gnss_sigma_ned=(SIGMA,) * 3)
        self._ref = None

    def gap_ends(self, length):
        """Ends of N_GAPS gaps of ``length`` s, >= 16 s apart, in [15 s, DURATION - 12 s], where the
        horizontal acceleration varies most over the gap (greedy on its range)."""
        t0 = self.t[0]
        cand = np.arange(t0 + 15.0, t0 + DURATION - 12.0, 0.25) + 0.13
        score = np.empty(cand.size)
        for k, te in enumerate(cand):
            s = self.traj.state(np.linspace(te - length - 0.5, te, 16))
            score[k] = np.ptp(s.a_ned[:, :2], axis=0).sum() + np.ptp(s.w_nb_b[:, 2]) * np.linalg.norm(s.v_ned[-1])
        ends = []
        for k in np.argsort(-score, kind='stable'):
            if all(abs(cand[k] - e) >= 16.0 for e in ends):
                ends.append(cand[k])
            if len(ends) == N_GAPS:
                break
        return np.sort(self.t[np.searchsorted(self.t, ends)])

    def with_gaps(self, ends, length, merge='sum'):
        """Inputs with the gaps: samples of ``(end - length, end)`` removed; the sample at ``end``
        carries the sum of the lost increments (``merge='sum'``), or only its own (``'own'``, a
        source that stretches one sample's rate over the gap: a contract violation)."""
        dth, dvl = self.dth.copy(), self.dvl.copy()
        keep = np.ones(self.t.size, bool)
        for te in ends:
            k = int(np.searchsorted(self.t, te))
            m = int(round(length * self.rate))
            if merge == 'sum':
                dth[k] = self.dth[k - m:k + 1].sum(0)
                dvl[k] = self.dvl[k - m:k + 1].sum(0)
            keep[k - m:k] = False
        return self.t[keep], dth[keep], dvl[keep], np.flatnonzero(keep)

    def run(self, t, dth, dvl, config=None, smooth=False, bad_input=ekf.BadInputConfig()):
        return ekf.run(t, dth, dvl, self.fixes, self.imu, self.init, config or self.cfg, smooth=smooth,
                       bad_input=bad_input)

    def errors(self, sol, rows):
        tr = self.truth
        return ekf.error_state((sol.lat, sol.lon, sol.h, sol.v_ned, sol.q_nb, None),
                               (tr.lat[rows], tr.lon[rows], tr.h[rows], tr.v_ned[rows], tr.q_nb[rows], None))

    @property
    def ref(self):
        """The run without gaps: (forward solution, errors)."""
        if self._ref is None:
            _, fwd, _ = self.run(self.t, self.dth, self.dvl)
            self._ref = (fwd, self.errors(fwd, np.arange(self.t.size)))
        return self._ref


def _fmt(v):
    return ' '.join(f'{c}={x:.2f}' for c, x in zip(CH, v))


@pytest.mark.parametrize('grade', ['tactical', 'mems'])
@pytest.mark.parametrize('rate', [100.0, 200.0])
@pytest.mark.parametrize('length', [0.05, 0.2, 1.0, 3.0])
def test_gap_bridged_consistently_and_reconverged(rate, grade, length, caplog):
    d = Drive.get(rate, grade)
    ends = d.gap_ends(length)
    t, dth, dvl, rows = d.with_gaps(ends, length)
    caplog.set_level(logging.WARNING)
    f, fwd, _ = d.run(t, dth, dvl)
    c = f.counts
    e = d.errors(fwd, rows)
    r = np.abs(e) / fwd.std
    ref_fwd, ref_e = d.ref
    gl = fwd.gnss
    # reported: counted, listed with its end and length, one warning naming the first gap's end
    assert c['imu_gaps'] == N_GAPS and c['imu_rejected'] == 0
    assert np.allclose(f.gaps, np.c_[ends, np.full(N_GAPS, length + 1 / rate)], rtol=0, atol=1e-9)
    msgs = [m.getMessage() for m in caplog.records if m.name == 'gnss_ins_ekf.ekf']
    assert sum('gap' in m for m in msgs) == 1 and any(repr(float(ends[0])) in m for m in msgs)
    # every fix is used (fixes inside a gap too), no gate reset needed
    assert c['gnss_used'] == gl.t.size and c['gnss_gate_resets'] == 0
    at_end = np.searchsorted(fwd.t, ends)
    worst_end = r[at_end].max(0)
    win = np.zeros(fwd.t.size, bool)
    late = np.zeros(gl.t.size, bool)
    for te in ends:
        win |= (fwd.t >= te) & (fwd.t <= te + 10.0)
        late |= (gl.t > te + 5.0) & (gl.t <= te + 10.0)
    worst_after = r[win].max(0)
    ref_worst = (np.abs(ref_e) / ref_fwd.std)[rows[win]].max(0)
    # 10 s after the gap: back at the run without the gap (position within 3 of its sigmas, own
    # position sigma at most 1.75 times its sigma; velocity and attitude take longer on a tactical
    # IMU, see the print)
    after = np.searchsorted(fwd.t, ends + 10.0)
    dist = np.abs(e[after] - ref_e[rows[after]]) / ref_fwd.std[rows[after]]
    sig_ratio = fwd.std[after] / ref_fwd.std[rows[after]]
    nis = gl.nis[late]
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * nis.size) / nis.size
    print(f'\n{rate:.0f} Hz {grade} gap {length} s at {np.round(ends, 2).tolist()}: used {c["gnss_used"]}/{gl.t.size}'
          f'\n  |e|/sigma at the gap end, max  {_fmt(worst_end)}'
          f'\n  |e|/sigma over 10 s after, max {_fmt(worst_after)}'
          f'\n  same samples without the gap   {_fmt(ref_worst)}'
          f'\n  after 10 s: |e - e_nogap| / sigma_nogap max {_fmt(dist.max(0))}'
          f'\n  after 10 s: sigma / sigma_nogap max {_fmt(sig_ratio.max(0))}'
          f'\n  NIS 5-10 s after: mean {nis.mean():.2f} in [{lo:.2f}, {hi:.2f}]')
    assert np.all(worst_end < 3.5)
    assert np.all(worst_after < np.maximum(3.5, 1.1 * ref_worst))
    assert dist[:, :3].max() < 3.0 and sig_ratio[:, :3].max() < 1.75
    assert lo <= nis.mean() <= hi
    assert c['cov_not_pd'] == 0


def test_fixes_inside_a_gap_are_used_at_their_own_time():
    """A 3 s gap holds 3 fixes: each is processed at the sub-step that contains it (not at the
    gap's end, 1-2 s later), with the fix variance increased by the position error the gap's
    model allows there; the innovations are consistent with that variance."""
    d = Drive.get(100.0, 'tactical')
    ends = d.gap_ends(3.0)
    t, dth, dvl, rows = d.with_gaps(ends, 3.0)
    f, fwd, _ = d.run(t, dth, dvl)
    gl = fwd.gnss
    inside = np.zeros(gl.t.size, bool)
    for te in ends:
        inside |= (gl.t > te - 3.0) & (gl.t < te)
    assert inside.sum() == 3 * N_GAPS
    assert np.all(gl.used[inside])
    assert np.all(np.abs(gl.t_sample[inside] - gl.t[inside]) < 1 / d.rate)    # at its own time
    assert np.all(gl.r_diag[inside] > SIGMA ** 2)                             # with the model's variance
    assert np.array_equal(gl.r_diag[~inside], np.full((np.sum(~inside), 3), SIGMA ** 2))
    print(f'\nfixes inside 3 s gaps: NIS {np.round(gl.nis[inside], 2).tolist()}, '
          f'extra sigma [m] {np.round(np.sqrt(gl.r_diag[inside, 0] - SIGMA ** 2), 3).tolist()}')
    assert gl.nis[inside].mean() < chi2.ppf(0.999, 3 * inside.sum()) / inside.sum()


def test_streaming_chunked_and_batch_bit_identical_across_gaps():
    """One sample at a time, random chunks with tiny first blocks (the kernel returns for room in
    the middle of the input, also for a gap needing more than 1024 epoch rows), and batch."""
    d = Drive.get(200.0, 'mems')
    ends = d.gap_ends(3.0)[:2]
    t, dth, dvl, _ = d.with_gaps(ends, 3.0)
    # and a 30 s gap: with 40 Hz covariance epochs it needs more than 1024 epoch rows at once
    cfg = dataclasses.replace(d.cfg, cov_rate=40.0)
    assert ends[1] < 58.0
    keep = ~((t > 60.0) & (t < 90.0))
    k = np.flatnonzero(keep & (t >= 90.0))[0]
    lost = ~keep
    dth, dvl = dth.copy(), dvl.copy()
    dth[k] += dth[lost].sum(0)
    dvl[k] += dvl[lost].sum(0)
    t, dth, dvl = t[keep], dth[keep], dvl[keep]
    gt, glat, glon, gh, gs = d.fixes
    f0, fb, sb = d.run(t, dth, dvl, cfg, smooth=True)
    assert f0.counts['imu_gaps'] == 3 and f0.max_gap >= 30.0 - 1e-9 and f0.counts['gnss_used'] == gt.size
    assert f0.counts['cov_epochs'] > 40 * 100
    fs = ekf.GnssInsEkf(d.imu, d.init, cfg, expected_samples=10, expected_duration=1.0)
    j = 0
    for i in range(t.size):
        while j < gt.size and gt[j] <= t[i]:
            fs.add_gnss(gt[j], glat[j], glon[j], gh[j], np.diag(gs[j] ** 2))
            j += 1
        fs.add_imu(t[i], dth[i], dvl[i])
    f1, s1 = fs.finish(), fs.smooth()
    fc = ekf.GnssInsEkf(d.imu, d.init, cfg, expected_samples=100, expected_duration=1.0)
    fc.add_gnss_arrays(gt, glat, glon, gh, gs)
    rng = np.random.default_rng(1)
    i = 0
    while i < t.size:
        n = int(rng.integers(1, 4000))
        fc.add_imu_arrays(t[i:i + n], dth[i:i + n], dvl[i:i + n])
        i += n
    f2, s2 = fc.finish(), fc.smooth()
    for a, b in ((f1, fb), (f2, fb), (s1, sb), (s2, sb)):
        for fld in ('t', 'lat', 'lon', 'h', 'v_ned', 'q_nb', 'std', 'sensors', 'epoch_t'):
            assert np.array_equal(getattr(a, fld), getattr(b, fld)), fld
    assert f1.counts == fb.counts == f2.counts
    for g in (f1.gnss, f2.gnss):
        assert np.array_equal(g.t_sample, fb.gnss.t_sample) and np.array_equal(g.nis, fb.gnss.nis)


def test_smoother_through_gaps_spd_and_consistent():
    """Forward + RTS over 3 s gaps: every epoch covariance symmetric positive definite, the smoothed
    sigma never above the forward one, smoothed errors at the gap ends within 3.5 of its sigmas and
    smaller than the forward ones overall."""
    d = Drive.get(100.0, 'mems')
    ends = d.gap_ends(3.0)
    t, dth, dvl, rows = d.with_gaps(ends, 3.0)
    f, fwd, sm = d.run(t, dth, dvl, smooth=True)
    assert f.counts['cov_not_pd'] == 0
    for which in ('plus', 'minus'):
        p = f.epoch_covariance(which)
        assert np.array_equal(p, np.swapaxes(p, 1, 2))
        assert np.linalg.eigvalsh(p).min() > 0
    ks = f.epoch_sample_index()
    last = np.r_[ks[1:] != ks[:-1], True]            # the last epoch at each sample: its row's sigma
    assert np.all(sm.std[ks[last]] <= fwd.std[ks[last]] * (1 + 1e-9))
    es, ef = d.errors(sm, rows), d.errors(fwd, rows)
    at_end = np.searchsorted(sm.t, ends)
    rs = np.abs(es[at_end]) / sm.std[at_end]
    print(f'\nsmoothed |e|/sigma at the 3 s gap ends, max {_fmt(rs.max(0))}')
    assert np.all(rs < 3.5)
    rms_s, rms_f = np.sqrt(np.mean(es ** 2, 0)), np.sqrt(np.mean(ef ** 2, 0))
    assert np.all(rms_s[:6] < rms_f[:6])


@pytest.mark.parametrize('rate, grade, length', [(100.0, 'tactical', 0.2), (200.0, 'mems', 1.0)])
def test_gate_reset_recovers_from_a_bad_gap(rate, grade, length, caplog):
    """The input that locked the filter out: the sample after a gap carries only its own interval's
    increments stretched over the gap (a producer that keeps the lost messages' stamps out but
    divides one sample's increment by the gap; tests/helpers/ekf_bags.make_bag).  Its velocity
    error (g x gap) fails every later fix.  Without the gate reset the filter never recovers;
    with it (default: after 5 gated fixes) it uses the next fix with the navigation covariance
    scaled, counts and reports that once, and is back within its sigmas 10 s later."""
    d = Drive.get(rate, grade)
    te = d.gap_ends(length)[:1]
    t, dth, dvl, rows = d.with_gaps(te, length, merge='own')
    n_after = int(np.sum(d.fixes[0] > te[0]))
    f0, _, _ = d.run(t, dth, dvl, bad_input=ekf.BadInputConfig(gate_reset_after=0))
    assert f0.counts['gnss_gated'] >= n_after - 1 and f0.counts['gnss_gate_resets'] == 0   # locked out
    caplog.set_level(logging.WARNING)
    f, fwd, _ = d.run(t, dth, dvl)
    c, gl = f.counts, fwd.gnss
    assert c['gnss_gate_resets'] == 1 and c['gnss_gated'] == 5
    k = int(np.flatnonzero(gl.status != 0)[-1]) + 1          # the fix after the 5 gated ones
    assert gl.used[k] and np.all(gl.used[k:]) and gl.nis[k] == pytest.approx(3.0, rel=1e-6)
    msgs = [m.getMessage() for m in caplog.records if 'gate reset' in m.getMessage()]
    assert len(msgs) == 1 and f't={float(gl.t[k])!r}' in msgs[0]
    e = d.errors(fwd, rows)
    j = np.searchsorted(fwd.t, gl.t[k] + 10.0)
    late = (gl.t > gl.t[k] + 5.0) & (gl.t <= gl.t[k] + 10.0)
    print(f'\ngate reset at t={gl.t[k]}: 10 s later |e|/sigma {_fmt(np.abs(e[j]) / fwd.std[j])}, '
          f'NIS 5-10 s later {np.round(gl.nis[late], 2).tolist()}')
    assert np.all(np.abs(e[j]) < 3.0 * fwd.std[j])
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * late.sum()) / late.sum()
    assert lo <= gl.nis[late].mean() <= hi


def test_gap_and_reset_parameters_validated(caplog):
    for kw in (dict(gap_accel_change=(1.0, -1.0, 0.0)), dict(gap_vel_sigma=-0.1), dict(gap_att_sigma=np.inf),
               dict(gate_reset_after=-1), dict(gate_reset_after=2.5), dict(gap_accel_change=(1.0, 2.0))):
        with pytest.raises(ValueError) as ei:
            ekf.BadInputConfig(**kw)
        assert '\n' not in str(ei.value) and 'BadInputConfig.' in str(ei.value)
    b = ekf.BadInputConfig(gap_accel_change=[0.5, 0.5, 0.1], gate_reset_after=0)
    assert b.gap_accel_change == (0.5, 0.5, 0.1) and b == ekf.BadInputConfig((0.5, 0.5, 0.1), gate_reset_after=0)
    d = Drive.get(100.0, 'tactical')
    with pytest.raises(ValueError, match='bad_input'):
        ekf.GnssInsEkf(d.imu, d.init, d.cfg, bad_input={'gate_reset_after': 3})
