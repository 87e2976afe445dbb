"""The lane projection of the safety filter's every build, in plain Python (issue 25 item 4).

:meth:`wmr_common.lane.LanePath.project` gives the signed distance ``d`` of the look-ahead
point from the tracked path and the direction whose left normal is ``grad d`` (the lane
barrier of eq. 15 in :mod:`wmr_safety.safety`). It measures, with about fifteen numpy calls
on small arrays, every segment listed for the point's 0.1 m grid cell (about 90 on this
project's paths): 11-20 us per build on this machine, a third of a scan event's budget.

:class:`LaneProjection` returns the same floats (the same formulas on the same float64
values, in the same order of operations) with a few scalar operations. For each grid cell
it keeps the cell's segment list of :class:`~wmr_common.lane.LanePath` sorted by a lower
bound of the distance from any point of the cell to the segment: ``|c - s| - c_half``
(``c`` the cell's centre, ``c_half`` half its diagonal; triangle inequality), less 1e-9 m
against rounding. It measures the segments in that order and stops at the first whose bound
exceeds the nearest distance found: every segment left is then strictly farther, so the
minimum, and every exact tie the reference time breaks, is the one the full list gives.
Where that list does not decide (the nearest segment farther than the cell's reach) it calls
:meth:`LanePath.project` itself.
"""

from __future__ import annotations

import math
from typing import Any

from wmr_common import lane as lane_module
from wmr_common.lane import LanePath

# LanePath's grid, read from wmr_common.lane so that the two cannot differ: the cell size [m],
# the reach [m] within which a cell's segment list decides the nearest segment, and the cells
# kept before the cache starts afresh.
_CELL = lane_module._CELL
_CELL_REACH_SQ = lane_module._CELL_REACH * lane_module._CELL_REACH
_HALF_DIAGONAL = 0.5 * _CELL * math.sqrt(2.0)
# Cells kept here before the cache starts afresh (fewer than LanePath's: Python tuples).
_CELLS_KEPT = 1024
# Rounding allowance [m] of the lower bounds.
_SLACK = 1e-9

#: One segment of a cell: (squared lower bound, list position, segment, ax, ay, ux, uy,
#: length, tmid).
_Entry = tuple[float, int, int, float, float, float, float, float, float]


class LaneProjection:
    """:meth:`LanePath.project` of one lane, the same values by scalar code (module docstring).

    Parameters
    ----------
    lane : LanePath
        A valid lane (``lane.valid``). Its segment arrays and grid cells are read, never
        changed; like :meth:`LanePath.project`, a projection sets the lane's search hint.
    """

    def __init__(self, lane: LanePath) -> None:
        self.lane = lane
        self._cells: dict[tuple[int, int], list[_Entry]] = {}
        self._heading: list[float] = lane._heading.tolist()
        self._xy: list[list[float]] = lane._xy.tolist()

    def with_lane(self, lane: LanePath) -> LaneProjection:
        """Return a projection of ``lane`` (a copy of this one's lane) sharing the cell cache."""
        other = LaneProjection.__new__(LaneProjection)
        other.lane = lane
        other._cells, other._heading, other._xy = self._cells, self._heading, self._xy
        return other

    def _cell(self, key: tuple[int, int]) -> list[_Entry]:
        """Return the lane's segment list of grid cell ``key``, sorted by the lower bound.

        Only the segments whose bound is at most ``D = |c - s_m| + c_half`` (+ 1e-9 m), ``s_m``
        the segment nearest the centre: from any point of the cell ``s_m`` is within ``D``,
        so the nearest segment and every exact tie are among them.
        """
        found = self._cells.get(key)
        if found is None:
            lane = self.lane
            idx, ax, ay, ux, uy, length, tmid = lane._cell(key)
            cx, cy = (key[0] + 0.5) * _CELL, (key[1] + 0.5) * _CELL
            d2 = lane._all_d2(cx, cy)[0][idx]
            entries: list[_Entry] = []
            dc2s = d2.tolist()
            far = math.sqrt(min(dc2s, default=0.0)) + _HALF_DIAGONAL + _SLACK
            for pos, (seg, dc2) in enumerate(zip(idx.tolist(), dc2s)):
                low = math.sqrt(dc2) - _HALF_DIAGONAL - _SLACK
                if low > far:
                    continue
                entries.append((low * low if low > 0.0 else 0.0, pos, seg, float(ax[pos]),
                                float(ay[pos]), float(ux[pos]), float(uy[pos]),
                                float(length[pos]), float(tmid[pos])))
            entries.sort()
            if len(self._cells) >= _CELLS_KEPT:
                self._cells.clear()
            self._cells[key] = found = entries
        return found

    def project(self, x: float, y: float, time: float) -> tuple[float, float]:
        """Return :meth:`LanePath.project` ``(x, y, time)``: ``(d, direction)`` [m, rad]."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return self.lane.project(x, y, time)       # its error for a non-finite point
        best = math.inf
        ties: list[Any] = []
        for entry in self._cell((math.floor(x / _CELL), math.floor(y / _CELL))):
            if entry[0] > best:
                break                   # this segment and every later one are farther
            px, py = x - entry[3], y - entry[4]
            ux, uy, length = entry[5], entry[6], entry[7]
            s = px * ux + py * uy
            if s < 0.0:                 # np.maximum(s, 0.0), then np.minimum(., length)
                s = 0.0
            if s > length:
                s = length
            ex, ey = px - s * ux, py - s * uy
            d2 = ex * ex + ey * ey
            if d2 < best:
                best = d2
                ties = [(entry, s, px, py)]
            elif d2 == best:
                ties.append((entry, s, px, py))
        if not best <= _CELL_REACH_SQ:
            return self.lane.project(x, y, time)       # the whole path decides
        # LanePath.nearest: the first in list order of the exactly equal minima, unless the
        # reference time picks the one nearest in time (the first of those in list order).
        ties.sort(key=_position)
        pick = ties[0]
        if len(ties) > 1:
            gap = math.inf
            for tie in ties:
                g = abs(tie[0][8] - time)
                if g < gap:
                    gap, pick = g, tie
        entry, s, px, py = pick
        j = entry[2]
        lane = self.lane
        lane._hint, lane._hinted = j, True
        lat = entry[5] * py - entry[6] * px
        if 0.0 < s < entry[7] or best == 0.0:
            return lat, self._heading[j]
        # A vertex is nearest (LanePath.project): d = +-|z - vertex|, grad d about it.
        r = math.sqrt(best)
        vx, vy = self._xy[j if s <= 0.0 else j + 1]
        gx, gy = (x - vx) / r, (y - vy) / r
        sigma = 1.0 if lat >= 0.0 else -1.0
        return sigma * r, math.atan2(-sigma * gx, sigma * gy)


def _position(tie: Any) -> int:
    return int(tie[0][1])
