"""Lane keeping by a control barrier: the safe set (15), the barrier (16) and B_bound of (26).

The lane is the strip of half-width ``r_hw`` around the path the controller tracks, zeta'_d
(the planner's obstacle-avoidant path, not the original reference, which may cross the
obstacle; docs/paper_readings.md). ``eta = [-sin theta'_d, cos theta'_d]`` is the unit normal
of zeta'_d at the current reference point, so ``d_proj = |eta^T (p - p'_d)| = |eps_lat|``, the
cross-track part of the tracking error in the reference frame (see ``tracking.py``)::

    h_cbf = r_hw - d_proj                              (15)  safe set: h_cbf >= 0
    s     = 1/2 + 1/2 cos(pi h_cbf / r_hw)             (16)  0 on the centre line, 1 on the edge
    B     = k_p s / h_cbf                              (16)  -> inf at the lane edge
    B_bound = s / (h_cbf + c)                          (26)  regularised, finite at the edge

``s`` has zero slope on the centre line (h_cbf = r_hw), so B and B_bound are smooth there
although ``d_proj = |.|`` is not.

Outside the lane (which Theorem 2 excludes, but a robot can be put there) B is infinite; the
running cost uses :meth:`LaneBarrier.barrier_cost`, which floors h_cbf, and B_bound continues
linearly below ``h_cbf = -c/2`` with its slope there, so the value function stays finite and
its gradient keeps pointing back into the lane instead of blowing up at ``h_cbf = -c``.
"""

from __future__ import annotations

import bisect
import copy
import dataclasses
import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class LaneBarrier:
    """The lane barrier of eq. (15), (16) and (26).

    Attributes
    ----------
    r_hw : float
        Lane half-width r_hw [m], positive. Keep it no larger than the planner margin epsilon
        so that staying in the lane keeps the robot clear of the obstacle (docs/paper_readings.md).
    k_p : float
        Gain k_p of the barrier penalty B in the running cost (16), positive.
    c : float
        Regulariser c of B_bound (26) [m], positive.
    h_floor_ratio : float
        The running cost evaluates B at ``max(h_cbf, h_floor_ratio r_hw)`` (finite outside
        the lane); in (0, 1).
    """

    r_hw: float = 0.4
    k_p: float = 0.1
    c: float = 0.1
    h_floor_ratio: float = 1e-3

    def __post_init__(self) -> None:
        for name in ('r_hw', 'k_p', 'c'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'LaneBarrier.{name} must be positive and finite, got {value!r}')
        if not 0.0 < self.h_floor_ratio < 1.0:
            raise ValueError(
                f'LaneBarrier.h_floor_ratio must lie in (0, 1), got {self.h_floor_ratio!r}')

    # -- scalar functions of the lateral error (the per-tick path) --------------------------

    def h_cbf(self, eps_lat: float) -> float:
        """Barrier value of eq. (15), ``h_cbf = r_hw - |eps_lat|`` [m]; >= 0 inside the lane."""
        return self.r_hw - abs(eps_lat)

    def schedule(self, h: float) -> float:
        """Scheduling function of eq. (16), ``s = 1/2 + 1/2 cos(pi h / r_hw)``."""
        return 0.5 + 0.5 * math.cos(math.pi * h / self.r_hw)

    def schedule_slope(self, h: float) -> float:
        """``ds/dh_cbf`` of the scheduling function of eq. (16) [1/m]."""
        return -0.5 * math.pi / self.r_hw * math.sin(math.pi * h / self.r_hw)

    def barrier(self, h: float) -> float:
        """Reciprocal barrier of eq. (16), ``B = k_p s / h_cbf``; ``inf`` for ``h_cbf <= 0``."""
        if h <= 0.0:
            return math.inf
        return self.k_p * self.schedule(h) / h

    def barrier_cost(self, h: float) -> float:
        """B of eq. (16) for the running cost (17), with h_cbf floored at h_floor_ratio r_hw."""
        return self.barrier(max(h, self.h_floor_ratio * self.r_hw))

    def bound(self, h: float) -> float:
        """Regularised barrier ``B_bound = s / (h_cbf + c)`` of eq. (26).

        Continued linearly below ``h_cbf = -c/2`` (outside the lane) with its slope there.
        """
        h_lo = -0.5 * self.c
        if h < h_lo:
            return self.bound(h_lo) + self.bound_slope(h_lo) * (h - h_lo)
        return self.schedule(h) / (h + self.c)

    def bound_slope(self, h: float) -> float:
        """``dB_bound/dh_cbf`` of eq. (26) [1/m^2] (constant below ``h_cbf = -c/2``)."""
        h = max(h, -0.5 * self.c)
        hc = h + self.c
        return (self.schedule_slope(h) * hc - self.schedule(h)) / (hc * hc)

    def lateral_slope(self, eps_lat: float) -> float:
        """``dB_bound/d eps_lat`` of eq. (26) (the per-tick policy needs only this) [1/m^2].

        ``d h_cbf / d eps_lat = -sign(eps_lat)``; 0 on the centre line, where s is flat.
        """
        if eps_lat == 0.0:
            return 0.0
        h = self.r_hw - abs(eps_lat)
        if h < -0.5 * self.c:
            h = -0.5 * self.c
        hc = h + self.c
        arg = math.pi * h / self.r_hw
        slope = (-0.5 * math.pi / self.r_hw * math.sin(arg) * hc
                 - 0.5 - 0.5 * math.cos(arg)) / (hc * hc)
        return -slope if eps_lat > 0.0 else slope

    def bound_and_lateral_slope(self, eps_lat: float) -> tuple[float, float]:
        """``(B_bound, dB_bound/d eps_lat)`` of eq. (26) at lateral error ``eps_lat`` [m].

        ``d h_cbf / d eps_lat = -sign(eps_lat)``; the slope is 0 on the centre line, where s
        is flat.
        """
        h = self.r_hw - abs(eps_lat)
        slope = self.bound_slope(h)
        return self.bound(h), (-slope if eps_lat > 0.0 else slope if eps_lat < 0.0 else 0.0)

    # -- functions of the augmented state z = [e; zeta_d] of eq. (5) ------------------------

    @staticmethod
    def lateral_error(z: npt.ArrayLike) -> float:
        """Signed cross-track error ``eta^T (p - p'_d)`` from ``z = [e; zeta'_d]``, eq. (15).

        ``eta = [-sin theta'_d, cos theta'_d]`` is the unit normal of zeta'_d at the current
        reference point; ``d_proj`` is the absolute value.
        """
        z = np.asarray(z, dtype=float)
        th_d = float(z[5])
        return -math.sin(th_d) * float(z[0]) + math.cos(th_d) * float(z[1])

    def h_cbf_z(self, z: npt.ArrayLike) -> float:
        """``h_cbf(z)`` of eq. (15) for the augmented state ``z`` (shape (6,)) [m]."""
        return self.h_cbf(self.lateral_error(z))

    def bound_z(self, z: npt.ArrayLike) -> float:
        """``B_bound(z)`` of eq. (26) for the augmented state ``z`` (shape (6,))."""
        return self.bound(self.h_cbf_z(z))

    def bound_gradient_z(self, z: npt.ArrayLike) -> FloatArray:
        """Gradient of ``B_bound(z)`` (eq. 26) with respect to ``z = [e; zeta'_d]``, shape (6,).

        ``eps_lat = -sin(theta_d) e_x + cos(theta_d) e_y`` depends on e_x, e_y and theta_d.
        """
        z = np.asarray(z, dtype=float)
        th_d = float(z[5])
        c, s = math.cos(th_d), math.sin(th_d)
        eps_lat = -s * float(z[0]) + c * float(z[1])
        eps_along = c * float(z[0]) + s * float(z[1])
        _, d_lat = self.bound_and_lateral_slope(eps_lat)
        grad = np.zeros(6)
        grad[0] = -s * d_lat
        grad[1] = c * d_lat
        grad[5] = -eps_along * d_lat
        return grad


class LanePath:
    """The tracked path zeta'_d as a dense polyline, for the projection point of eq. (15).

    The paper defines ``d_proj = |eta^T (zeta - zeta_d)|`` with eta the unit normal "at the
    projection point". :class:`LanePath` finds that point as the orthogonal projection of the
    robot position onto the path (sampled densely along the exact arcs of the trajectory, so
    the chord error is below 0.3 mm for the paths of this project), and returns the signed
    cross-track distance ``d`` (positive on the left) and the path direction there. The end
    segments are extended along their tangents, so the lane continues straight past both
    ends. A local search from the last projection (and from the point at the current
    reference time, on the first call and when the robot is more than 0.5 m from the path)
    keeps the per-tick cost to a few segment tests.

    Parameters
    ----------
    trajectory : TimedTrajectory
        zeta'_d.
    samples_per_interval : int
        Dense samples per trajectory interval (>= 1).
    """

    def __init__(self, trajectory, samples_per_interval: int = 4) -> None:
        times, states = trajectory.dense(samples_per_interval)
        xs, ys, ts = [float(states[0, 0])], [float(states[0, 1])], [float(times[0])]
        for t, s in zip(times[1:], states[1:]):
            if math.hypot(float(s[0]) - xs[-1], float(s[1]) - ys[-1]) > 1e-9:
                xs.append(float(s[0]))
                ys.append(float(s[1]))
                ts.append(float(t))
        self.valid = len(xs) >= 2
        self._x, self._y, self._t = xs, ys, ts
        n = len(xs) - 1
        self._ux = [0.0] * n
        self._uy = [0.0] * n
        self._len = [0.0] * n
        self._heading = [0.0] * n
        for j in range(n):
            dx, dy = xs[j + 1] - xs[j], ys[j + 1] - ys[j]
            length = math.hypot(dx, dy)
            self._ux[j], self._uy[j], self._len[j] = dx / length, dy / length, length
            self._heading[j] = math.atan2(dy, dx)
        self._hint = 0
        self._hinted = False
        # Beyond this squared distance from the path the search also starts at the time index.
        self._rewalk_sq = 0.5 ** 2
        self._n = n

    def fresh(self) -> LanePath:
        """Return a copy without projection history: what ``LanePath(trajectory)`` gives.

        The polyline is shared (it is never changed after construction); only the search
        hint is the copy's own.
        """
        lane = copy.copy(self)
        lane._hint, lane._hinted = 0, False
        return lane

    def _segment(self, j: int, x: float, y: float) -> tuple[float, float]:
        """(squared distance, signed lateral offset) of (x, y) from segment j."""
        px, py = x - self._x[j], y - self._y[j]
        ux, uy = self._ux[j], self._uy[j]
        s = px * ux + py * uy
        lat = ux * py - uy * px
        if s < 0.0 and j > 0:
            return px * px + py * py, math.copysign(math.sqrt(px * px + py * py), lat)
        if s > self._len[j] and j < self._n - 1:
            qx, qy = x - self._x[j + 1], y - self._y[j + 1]
            return qx * qx + qy * qy, math.copysign(math.sqrt(qx * qx + qy * qy), lat)
        return lat * lat, lat

    def _walk(self, j: int, x: float, y: float) -> tuple[int, float, float]:
        best, lat = self._segment(j, x, y)
        for step in (1, -1):
            while 0 <= j + step < self._n:
                cand, cand_lat = self._segment(j + step, x, y)
                if cand >= best:
                    break
                j, best, lat = j + step, cand, cand_lat
        return j, best, lat

    def index_at(self, time: float) -> int:
        """Segment index at trajectory time ``time`` [s] (clamped)."""
        j = bisect.bisect_right(self._t, time) - 1
        return min(max(j, 0), self._n - 1)

    def project(self, x: float, y: float, time: float) -> tuple[float, float]:
        """Signed cross-track distance ``d`` [m] and path direction [rad] at the projection.

        Parameters
        ----------
        x, y : float
            Robot position [m].
        time : float
            Current reference time [s] (a second starting point of the local search).
        """
        j1, d1, lat1 = self._walk(self._hint, x, y)
        if d1 > self._rewalk_sq or not self._hinted:
            # Far from the path, or the first call: also search from the time index.
            j2, d2, lat2 = self._walk(self.index_at(time), x, y)
            if d2 < d1:
                j1, lat1 = j2, lat2
        self._hint = j1
        self._hinted = True
        return lat1, self._heading[j1]
