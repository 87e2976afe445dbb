"""A feasible timed reference from any 2-D path: grid staircases smoothed, corners rounded.

Global planners (Nav2's NavFn, Smac) publish ``nav_msgs/Path`` poses on grid cells with
identity orientations: a staircase of 90-degree steps one cell long, whose headings say
nothing. A unicycle cannot follow corners; the tracking law of the paper needs a reference
that is itself a solution of eq. (1) under the input box U_c of eq. (6) (Assumption 1,
eq. 11). :func:`feasible_path_reference` builds one from the path's *geometry* only:

1. **Simplify** (Douglas-Peucker, tolerance ``tolerance``): a staircase whose cells deviate
   from a straight line by less than the tolerance becomes that line; every kept vertex is
   a point of the path, and every dropped point lies within ``tolerance`` of the result.
2. **Round every corner** with a circular fillet tangent to both segments. Its radius is the
   largest of ``1 / kappa_max`` (``kappa_max = omega_max / speed``: the curvature the box
   allows at full speed) that fits: the tangent length ``rho tan(|turn| / 2)`` may use at most
   half of each adjacent segment (all of it at the path's ends). A tighter fillet is driven
   slower, at ``v = omega_max rho``, so that ``|omega| = v / rho <= omega_max`` always.
3. **Time it** at ``speed`` on the straights and the fillets' speeds on the arcs; the result
   is the exact roll-out of piecewise-constant ``(v, omega)`` (``TimedTrajectory.from_rollout``),
   in intervals of at most ``max_interval`` seconds, so every state of it satisfies eq. (1)
   and every control lies in U_c.

The start heading is the direction of the first kept segment, never a pose's quaternion. The
only paths refused are those no forward unicycle path can follow: fewer than two distinct
points, non-finite values, or a reversal in place (a turn of 180 degrees, where no fillet
exists); the error names the waypoint.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from wmr_common.unicycle import FloatArray, TimedTrajectory

#: A corner that turns by more than this is a reversal: no fillet exists [rad].
_REVERSAL = math.pi - 1e-6
#: Below this turn a corner is straight [rad].
_STRAIGHT = 1e-9


class PathReferenceError(ValueError):
    """A path no forward unicycle reference can follow (the message names the waypoint)."""


def simplify_polyline(points: FloatArray, tolerance: float) -> FloatArray:
    """Douglas-Peucker simplification: the subset of ``points`` within ``tolerance`` [m].

    The first and last points are kept; every dropped point lies within ``tolerance`` of the
    segment of kept points that spans it. Iterative (no recursion limit on long paths).
    """
    n = points.shape[0]
    if n <= 2 or tolerance <= 0.0:
        return points
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b <= a + 1:
            continue
        seg = points[b] - points[a]
        rel = points[a + 1:b] - points[a]
        length_sq = float(seg @ seg)
        # Distance to the segment (not its line), so that the bound holds for the polyline.
        s = np.clip(rel @ seg / length_sq, 0.0, 1.0) if length_sq > 1e-24 else 0.0
        off = rel - np.multiply.outer(s, seg)
        dist = np.hypot(off[:, 0], off[:, 1])
        k = int(np.argmax(dist))
        if dist[k] > tolerance + 1e-9:        # a cell's worth of deviation, rounded, is in
            mid = a + 1 + k
            keep[mid] = True
            stack.append((a, mid))
            stack.append((mid, b))
    return points[keep]


def _clean(points: Sequence[Sequence[float]]) -> FloatArray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise PathReferenceError(f'a path is a list of (x, y) points, got shape {pts.shape}')
    bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if bad.size:
        raise PathReferenceError(f'waypoint {int(bad[0])} has a NaN or infinite coordinate')
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
    pts = pts[keep]
    if pts.shape[0] < 2:
        raise PathReferenceError(f'the path has {pts.shape[0]} distinct point(s); need 2')
    return pts


def feasible_path_reference(points: Sequence[Sequence[float]], speed: float,
                            omega_max: float, tolerance: float = 0.05,
                            max_interval: float = 0.1) -> TimedTrajectory:
    """Build a feasible timed reference along a 2-D path (see the module docstring).

    Parameters
    ----------
    points : sequence of (x, y) [m]
        The path, in order; grid staircases and duplicate points are fine.
    speed : float
        Nominal speed on the straights [m/s], positive (at most v_max of U_c).
    omega_max : float
        Largest turn rate of U_c [rad/s], positive; the fillets keep ``|omega|`` below it.
    tolerance : float
        Simplification tolerance [m] (about the grid resolution); 0 keeps every point.
    max_interval : float
        Longest interval of the result [s].

    Raises
    ------
    PathReferenceError
        For fewer than 2 distinct points, non-finite values or a reversal in place.
    """
    for name, value in (('speed', speed), ('omega_max', omega_max),
                        ('max_interval', max_interval)):
        if not (math.isfinite(value) and value > 0.0):
            raise PathReferenceError(f'{name} must be positive and finite, got {value!r}')
    if not (math.isfinite(tolerance) and tolerance >= 0.0):
        raise PathReferenceError(f'tolerance must be >= 0, got {tolerance!r}')
    pts = simplify_polyline(_clean(points), tolerance)
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    headings = np.arctan2(seg[:, 1], seg[:, 0])
    m = lengths.size
    turns = np.array([math.remainder(headings[k + 1] - headings[k], 2.0 * math.pi)
                      for k in range(m - 1)])
    for k, turn in enumerate(turns):
        if abs(turn) > _REVERSAL:
            raise PathReferenceError(
                f'waypoint {k + 1} reverses the path (a turn of 180 degrees): a forward '
                'unicycle reference cannot follow it')
    rho_full = speed / omega_max
    # Tangent length of each corner's fillet: at most half of each adjacent segment (all of
    # the first and last segment on their outer side).
    tangents = np.zeros(m - 1)
    radii = np.zeros(m - 1)
    for k, turn in enumerate(turns):
        if abs(turn) < _STRAIGHT:
            continue
        room_in = lengths[k] * (1.0 if k == 0 else 0.5)
        room_out = lengths[k + 1] * (1.0 if k == m - 2 else 0.5)
        half_tan = math.tan(0.5 * abs(turn))
        rho = min(rho_full, min(room_in, room_out) / half_tan)
        radii[k], tangents[k] = rho, rho * half_tan
    # Pieces: (v, omega, duration).
    pieces: list[tuple[float, float, float]] = []
    for k in range(m):
        straight = lengths[k] - (tangents[k - 1] if k > 0 else 0.0) - (
            tangents[k] if k < m - 1 else 0.0)
        if straight > 1e-12:
            pieces.append((speed, 0.0, straight / speed))
        if k < m - 1 and radii[k] > 0.0:
            rho = radii[k]
            v = min(speed, omega_max * rho)
            omega = math.copysign(v / rho, turns[k])
            pieces.append((v, omega, abs(turns[k]) * rho / v))
    times, controls = [0.0], []
    for v, omega, duration in pieces:
        count = max(1, math.ceil(duration / max_interval - 1e-9))
        for _ in range(count):
            controls.append((v, omega))
            times.append(times[-1] + duration / count)
    state0 = [float(pts[0, 0]), float(pts[0, 1]), float(headings[0])]
    return TimedTrajectory.from_rollout(np.asarray(times), state0, np.asarray(controls))
