"""Coarse alignment for a live robot (align.py): levelling vs the analytic accel-bias tilt, heading from
the GNSS course and from an orientation source, hand-over to the EKF by replay."""
import math

import numpy as np
import pytest

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth, ekf, inverse, trajectory
from gnss_ins_ekf.align import Aligner
from gnss_ins_ekf.imu_model import TABLE_III, ImuModel

RATE = 200.0
LEVER = (0.136, -0.301, -0.184)


@pytest.fixture(scope='module')
def drive():
    tr = trajectory.SyntheticDrive(3, 120.0)
    t, dth, dvl = inverse.synthesize_imu(tr, RATE)
    truth = tr.state(t)
    gi = np.flatnonzero(np.abs(np.round(t) - t) < 1e-9)
    rng = np.random.default_rng(2)
    off = att.quat_rotate(truth.q_nb[gi], LEVER) + rng.standard_normal((gi.size, 3)) * 0.01
    lat, lon, h = earth.ned_to_geodetic(off, truth.lat[gi], truth.lon[gi], truth.h[gi])
    return tr, t, dth, dvl, truth, (t[gi], lat, lon, h)


def _feed(al, t, dth, dvl, fixes, stop_when_ready=True):
    j = 0
    for i in range(t.size):
        while j < fixes[0].size and fixes[0][j] <= t[i]:
            al.add_gnss(fixes[0][j], fixes[1][j], fixes[2][j], fixes[3][j], np.eye(3) * 1e-4)
            j += 1
        al.add_imu(t[i], dth[i], dvl[i])
        if stop_when_ready and al.ready:
            return i, j
    return t.size, j


@pytest.mark.parametrize('grade', ['tactical', 'mems'])
def test_levelling_error_is_the_accel_bias_tilt(drive, grade):
    tr, t, dth, dvl, truth, fixes = drive
    ba = np.array([1.0, -1.0, 0.5]) * TABLE_III[grade]['abias']
    al = Aligner(LEVER, TABLE_III[grade]['abias'])
    _feed(al, t, dth, dvl + ba / RATE, fixes)
    assert al.ready and al.method == 'gnss_course'
    s = al.initial_state
    k = np.searchsorted(t, s.t)
    assert s.t < 8.0                                       # the drive starts at rest
    rpy = att.quat_to_euler(np.array(s.q_nb))
    g = earth.gravity(truth.lat[k], truth.h[k])
    # level attitude, f = -g z_b + b: roll error = -b_y / g, pitch error = b_x / g (small angles, rotated by the attitude)
    c = att.quat_to_dcm(truth.q_nb[k])
    fb = c.T @ np.array([0, 0, -g]) + ba
    roll_pred = math.atan2(-fb[1], -fb[2])
    pitch_pred = math.atan2(fb[0], math.hypot(fb[1], fb[2]))
    assert abs(rpy[0] - roll_pred) < 1e-9 and abs(rpy[1] - pitch_pred) < 1e-9
    err = np.degrees(att.euler_difference(rpy, truth.rpy[k]))
    tilt = np.degrees(np.array([-ba[1], ba[0]]) / g)
    assert np.allclose(err[:2], tilt, atol=2e-3 * max(1.0, abs(tilt).max())), (err, tilt)
    # heading from the 1 cm GNSS course: better than 0.3 deg
    assert abs(err[2]) < 0.3
    assert s.att_std[2] >= math.radians(0.5) and s.att_std[0] == pytest.approx(
        math.hypot(TABLE_III[grade]['abias'] / g, 0.0) + 1e-4, rel=0.05)
    ned = earth.geodetic_to_ned(s.lat, s.lon, s.h, truth.lat[k], truth.lon[k], truth.h[k])
    assert np.linalg.norm(ned) < 0.05


def test_heading_from_an_orientation_source(drive):
    tr, t, dth, dvl, truth, fixes = drive
    al = Aligner(LEVER)
    for i in range(t.size):
        if i % 20 == 0:
            al.add_heading(t[i], truth.rpy[i, 2] + math.radians(0.2))
        if fixes[0][0] <= t[i] and not al.fixes:
            al.add_gnss(fixes[0][0], fixes[1][0], fixes[2][0], fixes[3][0])
        al.add_imu(t[i], dth[i], dvl[i])
        if al.ready:
            break
    assert al.ready and al.method == 'imu_orientation'
    k = np.searchsorted(t, al.initial_state.t)
    yaw = att.quat_to_euler(np.array(al.initial_state.q_nb))[2]
    assert abs(math.degrees(att.wrap_angle(yaw - truth.rpy[k, 2])) - 0.2) < 0.05


def test_aligned_start_hands_over_to_the_ekf(drive):
    """The EKF started from the alignment (tactical bias tilt) converges on the rest of the drive."""
    tr, t, dth, dvl, truth, fixes = drive
    tac = TABLE_III['tactical']
    ba = np.array([1.0, -1.0, 0.5]) * tac['abias']
    dvl2 = dvl + ba / RATE
    al = Aligner(LEVER, tac['abias'])
    i, j = _feed(al, t, dth, dvl2, fixes)
    init = al.initial_state
    f = ekf.GnssInsEkf(ImuModel.table3("tactical"), init, ekf.EkfConfig(lever_arm=LEVER))
    al.replay(f)
    for k in range(i + 1, t.size):
        while j < fixes[0].size and fixes[0][j] <= t[k]:
            f.add_gnss(fixes[0][j], fixes[1][j], fixes[2][j], fixes[3][j], np.eye(3) * 1e-4)
            j += 1
        f.add_imu(t[k], dth[k], dvl2[k])
    fwd = f.finish()
    c = f.counts
    assert c['imu_received'] == t.size
    assert c['imu_processed'] + c['imu_rejected_before_init'] == t.size
    assert fwd.t[0] == al.initial_state.t
    n = np.searchsorted(t, fwd.t)
    last = fwd.t > t[-1] - 60.0
    ned = earth.geodetic_to_ned(fwd.lat, fwd.lon, fwd.h, truth.lat[n], truth.lon[n], truth.h[n])
    assert np.all(np.sqrt(np.mean(ned[last] ** 2, 0)) < 0.012)          # 1 cm GNSS
    assert np.all(np.abs(ned) < 4 * fwd.pos_std + 0.005)               # consistent from the start
    da = np.degrees(np.abs(att.euler_difference(fwd.rpy, truth.rpy[n])))
    # tilt = the accel-bias levelling error (within 2 of the handed-over sigmas) until turns separate
    # it from the bias; at the end of the 2 min drive below 0.01 deg
    assert np.all(da[:, :2] < 2 * np.degrees(init.att_std[0]))
    end = fwd.t > t[-1] - 20.0
    assert da[end, :2].max() < 0.01 and da[last, 2].max() < 0.05
