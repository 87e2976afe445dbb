"""The tracked path as a lane: the projection point of eq. (15), shared by filter and summary.

The controller's safety filter (``wmr_safety``) keeps the robot within ``r_hw`` of this
geometry, and the run summary (``wmr_bag.summary``) measures lane exits against the same one,
so what is reported is what was enforced (issue 22 item 3).

The lane is the path itself
---------------------------
The path ``P`` is the dense polyline of zeta'_d's exact arcs (chord error below 0.3 mm for the
paths of this project). The lane is ``{z : dist(z, P) <= r_hw}``: the tube of radius ``r_hw``
about ``P``, closed at both ends by half-discs about the end points. There is no extension
past either end (until issue 22 the end segments were extended along their chords without
end: a plan that starts by reversing has its first chord pointing back along the robot's
heading, and a robot that drove off along that ray stayed "in the lane" for ever, for the
filter and for the summary alike).

None is needed. The filter's look-ahead point ``q = p + l e(theta)`` of a robot standing on
the path's start is at ``p0 + l e(theta_0)``. Driving forwards that is on the path; on a plan
that starts by *reversing* the path's tangent at the start is ``theta_0 + pi`` (heading and
tangent differ by pi), so ``q`` lies a distance ``l`` behind the start, in the start's
half-disc, and the lane barrier there is ``r_hw - l - l`` (0.30 m with the defaults ``r_hw``
0.4 m, ``l`` 0.05 m); at the end pose likewise. An extension "before the start along the
start heading" is, for a reversing start, that very ray of the old chord extension, so it
would have to be finite (at most ``l``) to be right; the round cap costs only ``l`` of margin
and keeps the promise ``dist(p, P) <= r_hw`` about the path itself, so none is made.

The projection point
--------------------
``d(z)`` is the signed distance to the *nearest* point of ``P`` (exact global minimum over
every segment; never a local minimum of a search, which locked onto segment 0 in issue 22's
case, and never the other leg of a hairpin when this one is nearer, nor the reverse). So
``|d|`` is the distance to a fixed set: time-invariant and 1-Lipschitz, the two properties
the filter's argument uses (no ``dh/dt`` term in (S); ``|d(p)| <= |d(q)| + l``). The sign is
that of the lateral offset from the nearest segment (positive on the left). The direction
returned with ``d`` is the one whose left normal is ``grad d``: the path's direction where the
nearest point is inside a segment; the tangent of the circle about the vertex where it is a
vertex (the end caps, the outside of a corner, a cusp where the plan reverses). So the
filter's lane rows, which take ``grad_q d`` as the left normal of that direction, have the true
gradient everywhere and push the robot back towards the path from any side, including from
behind its start and beyond its end. The reference time only breaks exact ties between
equally near points (the one nearest in time is taken).

How fast ``grad d`` turns: the level sets ``|d| = rho`` have curvature ``kappa / (1 - kappa
rho)`` on the inside of a bend of curvature ``kappa``, ``kappa / (1 + kappa rho)`` on its
outside, and ``1 / rho`` about the end caps (and a cusp): a bound on the lane row's change
along the motion near the lane's edge (``rho = r_hw - l``) needs the largest of them, which on
a straight path is the caps' ``1 / (r_hw - l)``.

Cost: the exact minimum is taken over the segments listed for the point's 0.1 m grid cell
(every segment within 0.5 m of the cell, found once per cell and cached); it is the global
minimum whenever it is at most 0.5 m (a nearer segment would be within reach, so listed),
else every segment is measured. About the cost of the old local walk (20 us per call on a
path of 800 segments, one core), and the same answer as measuring every segment.
"""

from __future__ import annotations

import bisect
import copy
import math
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Segments per bounding disc in :meth:`LanePath.distances`' pruning.
_CHUNK = 8
#: Grid cell size [m] of :meth:`LanePath.nearest`'s segment lists.
_CELL = 0.1
#: Reach [m] of a cell's segment list: beyond it :meth:`LanePath.nearest` measures every segment.
_CELL_REACH = 0.5
#: Most grid cells whose segment lists are kept (then the cache starts afresh).
_CELLS_KEPT = 20000
#: Points per block of :meth:`LanePath.distances` (bounds the memory: block x segments / chunk).
_BLOCK = 1024


class LanePath:
    """The tracked path zeta'_d as a dense polyline, for the projection point of eq. (15).

    The paper defines ``d_proj = |eta^T (zeta - zeta_d)|`` with eta the unit normal "at the
    projection point". :class:`LanePath` takes that point as the nearest point of the path
    (module docstring) and returns the signed distance ``d`` (positive on the left) and the
    direction whose left normal is ``grad d`` (the path's direction off the vertices).

    Parameters
    ----------
    trajectory : TimedTrajectory
        zeta'_d.
    samples_per_interval : int
        Dense samples per trajectory interval (>= 1).
    """

    def __init__(self, trajectory, samples_per_interval: int = 4) -> None:
        times, states = trajectory.dense(samples_per_interval)
        xy = np.asarray(states[:, :2], dtype=float)
        keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-9])
        xy, times = xy[keep], np.asarray(times, dtype=float)[keep]
        self.valid = xy.shape[0] >= 2
        #: The trajectory's heading at its start and end [rad] (the poses, not the tangents).
        self.start_heading = float(states[0, 2])
        self.end_heading = float(states[-1, 2])
        self._xy = xy
        self._t = times.tolist()
        n = xy.shape[0] - 1
        self._n = n
        d = np.diff(xy, axis=0)
        length = np.hypot(d[:, 0], d[:, 1])
        safe = np.where(length > 0.0, length, 1.0)
        self._ax, self._ay = xy[:-1, 0].copy(), xy[:-1, 1].copy()
        self._ux, self._uy = d[:, 0] / safe, d[:, 1] / safe
        self._len = length
        self._heading = np.arctan2(d[:, 1], d[:, 0])
        self._tmid = 0.5 * (times[:-1] + times[1:]) if n > 0 else np.zeros(0)
        if n > 0:
            # Bounding discs of runs of _CHUNK consecutive segments (for distances()).
            idx = np.minimum(np.arange(0, n, _CHUNK)[:, None] + np.arange(_CHUNK + 1), n)
            corners = xy[idx]
            low, high = corners.min(axis=1), corners.max(axis=1)
            self._centre = 0.5 * (low + high)
            self._rho = 0.5 * np.hypot(*(high - low).T)
        # Segment lists of the grid cells visited so far (shared by fresh() copies).
        self._cells: dict[tuple[int, int], tuple[Any, ...]] = {}
        # Kept for fresh() and older callers: the segment of the last projection.
        self._hint = 0
        self._hinted = False

    def fresh(self) -> LanePath:
        """Return a copy without projection history: what ``LanePath(trajectory)`` gives.

        The polyline is shared (it is never changed after construction); only the search
        hint is the copy's own.
        """
        lane = copy.copy(self)
        lane._hint, lane._hinted = 0, False
        return lane

    @property
    def points(self) -> FloatArray:
        """The polyline's vertices (n + 1, 2) [m] (a copy)."""
        return self._xy.copy()

    def index_at(self, time: float) -> int:
        """Segment index at trajectory time ``time`` [s] (clamped)."""
        j = bisect.bisect_right(self._t, time) - 1
        return min(max(j, 0), self._n - 1)

    def _cell(self, key: tuple[int, int]) -> tuple[Any, ...]:
        """Return the segments within ``_CELL_REACH`` of grid cell ``key``, with their data.

        A segment within ``D`` of a point of the cell is within ``D + c / sqrt(2)`` of its
        centre (``c`` the cell size), so the list is a superset of those.
        """
        found = self._cells.get(key)
        if found is None:
            cx, cy = (key[0] + 0.5) * _CELL, (key[1] + 0.5) * _CELL
            d2 = self._all_d2(cx, cy)[0]
            reach = _CELL_REACH + _CELL / math.sqrt(2.0)
            idx = np.flatnonzero(d2 <= reach * reach)
            found = (idx, self._ax[idx], self._ay[idx], self._ux[idx], self._uy[idx],
                     self._len[idx], self._tmid[idx])
            if len(self._cells) >= _CELLS_KEPT:
                self._cells.clear()         # a robot far and wide: start the cache afresh
            self._cells[key] = found
        return found

    def _all_d2(self, x: float, y: float) -> tuple[FloatArray, ...]:
        """Return (squared distance, clamped s, px, py) of (x, y) from every segment."""
        px, py = x - self._ax, y - self._ay
        s = np.minimum(np.maximum(px * self._ux + py * self._uy, 0.0), self._len)
        ex, ey = px - s * self._ux, py - s * self._uy
        return ex * ex + ey * ey, s, px, py

    def nearest(self, x: float, y: float, time: float | None = None
                ) -> tuple[int, float, float, float]:
        """Nearest point of the path to ``(x, y)``: ``(segment, s, squared distance, lateral)``.

        ``s`` [m] is the clamped position along the segment (0 .. its length), ``lateral``
        the signed offset from the segment's line (positive on the left). The exact global
        minimum over all segments; among exactly equal distances the segment nearest in time
        to ``time``. Fast path: only the segments listed for the point's grid cell (every
        segment within ``_CELL_REACH`` of the cell); their minimum is the global one when it
        is at most ``_CELL_REACH`` (a nearer segment would be within reach, so listed), else
        every segment is measured.
        """
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f'lane projection of a non-finite point ({x!r}, {y!r})')
        idx, ax, ay, ux, uy, length, tmid = self._cell(
            (math.floor(x / _CELL), math.floor(y / _CELL)))
        found = False
        if idx.size:
            px, py = x - ax, y - ay
            s = np.minimum(np.maximum(px * ux + py * uy, 0.0), length)
            ex, ey = px - s * ux, py - s * uy
            d2 = ex * ex + ey * ey
            i = int(np.argmin(d2))
            found = d2[i] <= _CELL_REACH * _CELL_REACH
        if not found:
            d2, s, px, py = self._all_d2(x, y)
            ux, uy, tmid = self._ux, self._uy, self._tmid
            idx = np.arange(self._n)
            i = int(np.argmin(d2))
        if time is not None:
            ties = np.flatnonzero(d2 <= d2[i])
            if ties.size > 1:
                i = int(ties[np.argmin(np.abs(tmid[ties] - time))])
        return (int(idx[i]), float(s[i]), float(d2[i]), float(ux[i] * py[i] - uy[i] * px[i]))

    def project(self, x: float, y: float, time: float) -> tuple[float, float]:
        """Signed distance ``d`` [m] from the path and the direction [rad] at the projection.

        The direction's left normal ``(-sin, cos)`` is ``grad d`` (module docstring): the
        path's direction where the nearest point is inside a segment.

        Parameters
        ----------
        x, y : float
            Point [m] (the filter's look-ahead point, the controller's robot position).
        time : float
            Current reference time [s] (breaks exact ties between equally near points).
        """
        j, s, d2, lat = self.nearest(x, y, time)
        self._hint, self._hinted = j, True
        heading = float(self._heading[j])
        if 0.0 < s < self._len[j] or d2 == 0.0:
            return lat, heading
        # A vertex is nearest: d = +-|z - vertex|, grad d = sigma (z - vertex) / |z - vertex|.
        r = math.sqrt(d2)
        k = j if s <= 0.0 else j + 1
        gx, gy = (x - float(self._xy[k, 0])) / r, (y - float(self._xy[k, 1])) / r
        sigma = 1.0 if lat >= 0.0 else -1.0
        return sigma * r, math.atan2(-sigma * gx, sigma * gy)

    def distances(self, xs: npt.ArrayLike, ys: npt.ArrayLike) -> FloatArray:
        """Distance [m] of each point from the path (vectorised; ``|d|`` of :meth:`project`).

        The exact minimum over all segments, pruned: runs of :data:`_CHUNK` consecutive
        segments lie in discs (centre c, radius rho); a point measures, segment by segment,
        only the runs with ``|q - c| - rho`` at most the least ``|q - c| + rho`` (an upper
        bound of its distance). Same values as measuring every segment. NaN where the lane
        is not valid.
        """
        px = np.asarray(xs, dtype=float).ravel()
        py = np.asarray(ys, dtype=float).ravel()
        if px.shape != py.shape:
            raise ValueError(f'xs and ys differ in size: {px.size} and {py.size}')
        out = np.full(px.shape[0], np.nan)
        if not self.valid:
            return out
        n, chunk = self._n, _CHUNK
        ax, ay, ux, uy, length = self._ax, self._ay, self._ux, self._uy, self._len
        cx, cy, rho = self._centre[:, 0], self._centre[:, 1], self._rho
        for k in range(0, px.shape[0], _BLOCK):
            qx, qy = px[k:k + _BLOCK], py[k:k + _BLOCK]
            to_centre = np.hypot(qx[:, None] - cx[None, :], qy[:, None] - cy[None, :])
            bound = np.min(to_centre + rho, axis=1)
            rows, runs = np.nonzero(to_centre - rho <= bound[:, None] + 1e-9)
            seg = np.minimum(runs[:, None] * chunk + np.arange(chunk), n - 1)
            rx = qx[rows][:, None] - ax[seg]
            ry = qy[rows][:, None] - ay[seg]
            s = np.clip(rx * ux[seg] + ry * uy[seg], 0.0, length[seg])
            dist = np.hypot(rx - s * ux[seg], ry - s * uy[seg]).min(axis=1)
            best = np.full(qx.shape[0], np.inf)
            np.minimum.at(best, rows, dist)
            out[k:k + _BLOCK] = best
        return out
