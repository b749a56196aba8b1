"""Navigation errors of a solution against a reference at matching stamps (issue 6, item 1).

Input (what the ROS side delivers, nav_msgs/Odometry per docs/interfaces.md), for the
solution and the reference alike, as a :class:`Trajectory`:

- ``stamp_ns`` (N,) int64 header stamps [ns];
- ``position`` (N, 3) [m] in the local ENU frame ``map`` whose origin is the datum;
- ``orientation`` (N, 4) quaternion ``[x, y, z, w]`` of the body FLU frame w.r.t. the ENU axes of
  ``map`` (REP-105: the pose is expressed in ``header.frame_id``);
- ``velocity`` (N, 3) [m/s] linear velocity in the body (child) frame FLU.

Output, an :class:`ErrorSeries` with nine channels :data:`CHANNELS` (solution - reference), all in the
local NED frame of the *reference point* (not of the datum: 28 km from the datum the two differ by
~0.25 deg):

- position error north, east, down [m]: ``C_n(ref) <- e  C_e <- n(datum)  (p_sol - p_ref)_ned``
  -- the ``map`` difference is exact (one Cartesian frame), then rotated;
- velocity error north, east, down [m/s]: both velocities are taken to the datum NED frame with
  their own attitude, rotated to the reference point's NED, then differenced;
- attitude error roll, pitch, yaw [deg]: **Euler differences** (the paper's roll/pitch/heading
  errors), ZYX Euler angles of each body w.r.t. the reference point's NED, ``sol - ref``, each wrapped
  to [-180, 180) (the yaw wrap is what matters: 179 deg vs -179 deg is an error of -2 deg, not
  358).  Not the small-angle rotation vector: for the errors of interest (< 1 deg, level vehicle)
  the two agree to first order, but the Euler difference is what Tables IV/V tabulate.

Everything frame-related is done by ``gnss_ins_ekf.frames`` / ``earth`` / ``attitude``.

Matching: a solution sample is paired with the reference sample of the same stamp (integer ns,
``tolerance_ns = 0``) or, with a tolerance, the nearest reference stamp within ``tolerance_ns``;
a reference sample is used at most once (the closest wins).  Unsorted input is sorted; repeated
stamps keep their first sample and are counted as duplicates.  :class:`Coverage` reports matched /
unmatched counts for both sides.  No common stamp at all raises :class:`NavErrorsError`.  A
non-finite input value gives NaN errors for that sample (excluded and counted downstream).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from gnss_ins_ekf import attitude as att
from gnss_ins_ekf import earth, frames

CHANNELS = ('N', 'E', 'D', 'vN', 'vE', 'vD', 'roll', 'pitch', 'yaw')
UNITS = ('m', 'm', 'm', 'm/s', 'm/s', 'm/s', 'deg', 'deg', 'deg')
LABELS = ('north position', 'east position', 'down position', 'north velocity', 'east velocity',
          'down velocity', 'roll', 'pitch', 'yaw')
GROUPS = {'position': (0, 1, 2), 'velocity': (3, 4, 5), 'attitude': (6, 7, 8)}
ORIENTATION_FRAMES = ('map', 'local')


class NavErrorsError(ValueError):
    """Input that cannot be compared (one-line message for the user)."""


@dataclasses.dataclass
class Trajectory:
    """Odometry samples (see the module docstring for frames and units)."""
    stamp_ns: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    velocity: np.ndarray
    name: str = 'trajectory'

    def __post_init__(self):
        self.stamp_ns = np.asarray(self.stamp_ns)
        n = self.stamp_ns.shape[0] if self.stamp_ns.ndim == 1 else -1
        if self.stamp_ns.ndim != 1 or not np.issubdtype(self.stamp_ns.dtype, np.integer):
            raise NavErrorsError(f'{self.name}: stamp_ns must be a 1-D integer array [ns], '
                                 f'got {self.stamp_ns.dtype} {self.stamp_ns.shape}')
        self.stamp_ns = self.stamp_ns.astype(np.int64)
        for field, width in (('position', 3), ('orientation', 4), ('velocity', 3)):
            a = np.asarray(getattr(self, field), dtype=np.float64)
            if a.shape != (n, width):
                raise NavErrorsError(f'{self.name}: {field} must have shape ({n}, {width}), got {a.shape}')
            setattr(self, field, a)

    def __len__(self):
        return int(self.stamp_ns.shape[0])

    def take(self, idx):
        return Trajectory(self.stamp_ns[idx], self.position[idx], self.orientation[idx],
                          self.velocity[idx], self.name)


@dataclasses.dataclass
class Coverage:
    """What was compared: counts per side, the overlap, the tolerance."""
    solution_samples: int
    reference_samples: int
    matched: int
    solution_unmatched: int
    reference_unmatched: int
    solution_duplicates: int
    reference_duplicates: int
    tolerance_ns: int
    first_ns: int | None
    last_ns: int | None

    def as_dict(self):
        return dataclasses.asdict(self)

    def line(self):
        return (f'matched {self.matched} of {self.solution_samples} solution / '
                f'{self.reference_samples} reference samples (unmatched: solution '
                f'{self.solution_unmatched}, reference {self.reference_unmatched}; duplicates: '
                f'{self.solution_duplicates} / {self.reference_duplicates})')


@dataclasses.dataclass
class ErrorSeries:
    """Errors at the matched stamps: ``values`` (M, 9) in :data:`CHANNELS` order and :data:`UNITS`."""
    stamp_ns: np.ndarray
    values: np.ndarray
    coverage: Coverage

    def on_grid(self, rate):
        """The series on the uniform grid ``t0 + k/rate``, gaps (unmatched stamps) as NaN rows.

        Returns ``(values (K, 9), n_gap_rows)``.  A stamp off the grid by more than a quarter of a
        sample interval raises :class:`NavErrorsError` (the ADEV needs a uniform rate).
        """
        k = grid_slots(self.stamp_ns, rate)
        out = np.full((int(k[-1]) + 1, self.values.shape[1]), np.nan)
        out[k] = self.values
        return out, out.shape[0] - k.size


def grid_slots(stamp_ns, rate):
    """Slot ``k`` of every stamp on the uniform grid ``stamp_ns[0] + k/rate`` (int64 array).

    The ADEV needs a uniform rate: a stamp more than a quarter of a sample interval off the grid,
    or two stamps in one slot, raise :class:`NavErrorsError` naming the stamp.  The one check of
    :meth:`ErrorSeries.on_grid`, and of relacc-experiment on the bag's IMU stamps before any chain
    starts (the solution stamps are the IMU stamps).
    """
    if not (np.isfinite(rate) and rate > 0):
        raise NavErrorsError(f'sample rate must be positive, got {rate!r}')
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    dt_ns = 1e9 / rate
    rel = (stamp_ns - stamp_ns[0]).astype(np.float64)
    k = np.round(rel / dt_ns).astype(np.int64)
    off = np.abs(rel - k * dt_ns)
    if off.max() > 0.25 * dt_ns:
        i = int(np.argmax(off))
        raise NavErrorsError(f'stamp {int(stamp_ns[i])} ns is {off[i] / 1e6:.3f} ms off the '
                             f'{rate:g} Hz grid started at {int(stamp_ns[0])} ns')
    if np.any(np.diff(k) <= 0):
        i = int(np.flatnonzero(np.diff(k) <= 0)[0]) + 1
        raise NavErrorsError(f'stamps {int(stamp_ns[i - 1])} and {int(stamp_ns[i])} ns '
                             f'fall into the same {rate:g} Hz grid slot')
    return k


def _sorted_unique_rows(stamp_ns):
    """Rows that sort ``stamp_ns`` (stable) without repeated stamps (the first kept): ``(rows or None
    when the stamps are already strictly increasing, n_duplicates)``."""
    if np.all(np.diff(stamp_ns) > 0):
        return None, 0
    order = np.argsort(stamp_ns, kind='stable')
    s = stamp_ns[order]
    keep = np.ones(s.size, dtype=bool)
    keep[1:] = s[1:] != s[:-1]
    return order[keep], int(s.size - keep.sum())


def _sorted_unique(tr):
    """Sort by stamp (stable), drop repeated stamps (keep the first); returns (traj, n_duplicates)."""
    rows, dup = _sorted_unique_rows(tr.stamp_ns)
    return (tr, 0) if rows is None else (tr.take(rows), dup)


def _subset(x, idx, n):
    """``x[idx]`` for sorted unique indices into n items, without a copy when idx is all of them."""
    return x if idx.size == n else (x.take(idx) if isinstance(x, Trajectory) else x[idx])


def match_stamps(sol_ns, ref_ns, tolerance_ns=0):
    """Indices ``(i_sol, j_ref)`` of matched samples of two sorted, unique stamp arrays."""
    if tolerance_ns < 0:
        raise NavErrorsError(f'tolerance must be >= 0 ns, got {tolerance_ns}')
    if ref_ns.size == 0 or sol_ns.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    j = np.searchsorted(ref_ns, sol_ns)
    if tolerance_ns == 0:
        jc = np.minimum(j, ref_ns.size - 1)
        i = np.flatnonzero(ref_ns[jc] == sol_ns)
        return i, jc[i]
    lo = np.clip(j - 1, 0, ref_ns.size - 1)
    hi = np.clip(j, 0, ref_ns.size - 1)
    dlo = np.abs(sol_ns - ref_ns[lo])
    dhi = np.abs(ref_ns[hi] - sol_ns)
    jj = np.where(dhi < dlo, hi, lo)
    d = np.minimum(dlo, dhi)
    i = np.flatnonzero(d <= tolerance_ns)
    jj, d = jj[i], d[i]
    # one reference sample per solution sample: the closest wins (ties: the earlier solution sample)
    order = np.lexsort((i, d, jj))
    first = np.ones(order.size, dtype=bool)
    first[1:] = jj[order][1:] != jj[order][:-1]
    sel = np.sort(order[first])
    return i[sel], jj[sel]


def _attitude_velocity(tr, c_ref_datum, orientation_frame):
    """Euler angles [rad] (M, 3) of the body w.r.t. the reference point's NED, and the NED velocity
    (M, 3) in that frame, of the samples of ``tr``; ``c_ref_datum`` (M, 3, 3) = C_n(ref) <- n(datum)."""
    # body FRD w.r.t. the NED axes of the orientation frame, then (map) rotated to the point's NED
    return frames.odometry_to_local(tr.orientation, tr.velocity,
                                    c_ref_datum if orientation_frame == 'map' else None)


def prepare_reference(tr, datum, orientation_frame='map'):
    """What a reference contributes to the errors of every sample of ``tr`` (:class:`Trajectory`):
    ``(c_ref_datum (M, 3, 3) = C_n(ref) <- n(datum), Euler angles [rad] (M, 3) and NED velocity (M, 3)
    in the sample's own NED frame)``.  Sample by sample: the rows of any subset of ``tr`` prepared
    alone are the same numbers (the analyzer prepares its reference as it arrives)."""
    datum = tuple(float(x) for x in datum)
    lat, lon, _h = frames.map_to_geodetic(tr.position, datum)
    c_ref_datum = earth.dcm_ecef_to_ned(lat, lon) @ earth.dcm_ecef_to_ned(*datum[:2]).T
    euler, v_ned = _attitude_velocity(tr, c_ref_datum, orientation_frame)
    return c_ref_datum, euler, v_ned


class Reference:
    """A reference trajectory prepared once for any number of comparisons: sorted and de-duplicated,
    with the rotation ``C_n(ref) <- n(datum)`` of every sample and its attitude and velocity in its
    own NED frame.  :func:`compute_errors` accepts it in place of a :class:`Trajectory`.
    ``prepared``: :func:`prepare_reference` of ``trajectory`` (all its rows, as given) when the caller
    has it already."""

    def __init__(self, trajectory, datum, orientation_frame='map', prepared=None):
        if orientation_frame not in ORIENTATION_FRAMES:
            raise NavErrorsError(f"orientation_frame must be 'map' or 'local', got {orientation_frame!r}")
        self.name = trajectory.name
        self.received = len(trajectory)
        self.datum = tuple(float(x) for x in datum)
        self.orientation_frame = orientation_frame
        rows, self.duplicates = _sorted_unique_rows(trajectory.stamp_ns)
        self.trajectory = trajectory if rows is None else trajectory.take(rows)
        if prepared is None:
            self.c_ref_datum, self.euler, self.v_ned = prepare_reference(self.trajectory, self.datum,
                                                                         orientation_frame)
        else:
            if any(len(a) != len(trajectory) for a in prepared):
                raise ValueError('Reference: prepared arrays of another length than the trajectory')
            self.c_ref_datum, self.euler, self.v_ned = (a if rows is None else a[rows] for a in prepared)


def compute_errors(solution, reference, datum, tolerance_ns=0, orientation_frame='map', known=None):
    """Errors of ``solution`` (:class:`Trajectory`) against ``reference`` (:class:`Trajectory`, or a
    :class:`Reference` prepared for the same datum and orientation frame, to compare many solutions
    against one reference); ``datum`` = origin of ``map`` ``(lat, lon [rad], h [m])``.

    ``orientation_frame='map'`` (the contract, REP-105) takes the orientation w.r.t. the ENU axes of
    ``map``; ``'local'`` takes it w.r.t. the local ENU axes at each sample's own position (what a
    producer that converts a local-level ``q_nb`` with ``frames.q_nb_to_ros`` alone delivers).

    ``known``: ``(stamps (K,), values (K, 9))``, errors computed before by :func:`errors_of` against
    the same reference rows (in any order, e.g. the analyzer's batches): used, not computed again,
    when their stamps are exactly those of the matched samples (the numbers are the same, sample by
    sample); else ignored.
    """
    if not isinstance(reference, Reference):
        reference = Reference(reference, datum, orientation_frame)
    elif (reference.orientation_frame != orientation_frame
          or not np.allclose(reference.datum, datum, rtol=0, atol=1e-12)):
        raise NavErrorsError(f'{reference.name}: prepared for datum {reference.datum} and orientation '
                             f'frame {reference.orientation_frame!r}, not {tuple(datum)} / {orientation_frame!r}')
    sol, dup_s = _sorted_unique(solution)
    ref = reference.trajectory
    i, j = match_stamps(sol.stamp_ns, ref.stamp_ns, int(tolerance_ns))
    cov = Coverage(len(solution), reference.received, int(i.size), len(sol) - int(i.size),
                   len(ref) - int(i.size), dup_s, reference.duplicates, int(tolerance_ns),
                   int(sol.stamp_ns[i[0]]) if i.size else None,
                   int(sol.stamp_ns[i[-1]]) if i.size else None)
    if i.size == 0:
        span = (lambda t: f'{t.stamp_ns[0]}..{t.stamp_ns[-1]} ns' if len(t) else 'empty')
        raise NavErrorsError(f'no common stamps between {solution.name} ({len(sol)} samples, {span(sol)}) '
                             f'and {reference.name} ({len(ref)} samples, {span(ref)}) within '
                             f'{int(tolerance_ns)} ns')
    s = _subset(sol, i, len(sol))
    if known is not None and len(known[0]) == i.size:
        order = np.argsort(known[0], kind='stable')
        if np.array_equal(known[0][order], s.stamp_ns):
            return ErrorSeries(s.stamp_ns, known[1][order], cov)
    n = len(ref)
    values = errors_of(s, _subset(ref.position, j, n), _subset(reference.c_ref_datum, j, n),
                       _subset(reference.euler, j, n), _subset(reference.v_ned, j, n), orientation_frame)
    return ErrorSeries(s.stamp_ns, values, cov)


def errors_of(s, ref_position, c_ref_datum, ref_euler, ref_v_ned, orientation_frame='map'):
    """The nine error channels (M, 9) of the samples ``s`` (:class:`Trajectory`) against the matched
    reference samples, row by row: their ``map`` positions (M, 3) and :func:`prepare_reference`
    values.  The arithmetic of :func:`compute_errors`, sample by sample."""
    dpos = np.einsum('...ij,...j->...i', c_ref_datum, frames.enu_to_ned(s.position - ref_position))
    e_s, v_s = _attitude_velocity(s, c_ref_datum, orientation_frame)
    datt = att.euler_difference(e_s, ref_euler)
    return np.concatenate([dpos, v_s - ref_v_ned, np.degrees(datt)], axis=1)


def rmse(values):
    """Eq. (1) per channel over the finite samples; returns ``(rmse (C,), n_used (C,))``."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    n = ok.sum(axis=0)
    sq = np.where(ok, v, 0.0) ** 2
    with np.errstate(invalid='ignore', divide='ignore'):
        r = np.sqrt(sq.sum(axis=0) / n)
    return np.where(n > 0, r, np.nan), n
