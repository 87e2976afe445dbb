"""The tracked path as a lane: the projection point of eq. (15), shared by filter and summary.

The controller's safety filter (``wmr_safety``) keeps the robot within ``r_hw`` of this
geometry, and the run summary (``wmr_bag.summary``) measures lane exits against the same one,
so what is reported is what was enforced.
"""

from __future__ import annotations

import bisect
import copy
import math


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
