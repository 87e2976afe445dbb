"""Circle obstacles from 2-D scans: segment, fit, track (ROS-free core of obstacle_tracker).

The planner of eq. (7)-(10) and the filter's obstacle barriers take circles ``(c, R)``. A
LiDAR sees only the near side of each obstacle, with noise. Each scan, in the planning frame
(the scan's points mapped through the sensor's pose at the scan's stamp):

1. **Segment**: consecutive returns (in beam order, wrapping round for a full circle) belong
   to one segment while they are at most ``max(cluster_gap, 3 r dphi)`` apart (``r dphi``
   the spacing of neighbouring beams at the return's range ``r``: an adaptive breakpoint,
   so a far obstacle is not cut between beams); segments with fewer than
   ``min_points`` points are dropped (a speck of noise), a segment longer than
   ``2 max_radius`` (a wall) is cut into pieces of at most that length, and a segment whose
   range from the sensor rises to an interior maximum (two obstacles closer than the
   breakpoint, e.g. a crossing one passing a still one) is cut there: one disc enclosing
   both would be far larger than either, and a robot beside them would be "inside" it.
2. **Fit** a circle to each segment: the algebraic (Kasa) least-squares circle when the
   points lie on one (RMS residual within ``fit_sigmas`` noise) with a radius at most
   ``max_radius`` and its centre behind the points, as seen from the sensor; else the
   minimal enclosing circle of the points (Welzl), which is what a partial or irregular view
   justifies. A segment that is not one circle is often two or three obstacles touching or
   overlapping as seen (a crossing obstacle passing a still one: no gap, no range maximum);
   its enclosing circle would bulge into the space the scan sees free by up to its radius.
   So it is first cut where two circles fit its sides best, each side fitted the same way,
   up to ``split_depth`` cuts deep (:func:`fit_circles`). Either way each circle encloses
   every point of its piece.
3. **Track**: each fitted centre is associated with the nearest predicted track centre
   within ``gate`` (greedy, nearest first; nearness is the centres' distance plus how much
   the fitted radius exceeds the track's: while an obstacle passes behind a larger one, the
   larger one's fit may be nearer the hidden one's prediction, and taking it would give the
   smaller track the other's motion). A fit whose points span two tracks' discs (each
   predicted disc, inflated, plus ``merge_tolerance``, holds at least
   ``max(min_points, SPLIT_MIN_POINTS)`` of them, fewer than that lie outside every track's
   disc, and no one track holds all but a few of them with a fitted radius within its disc)
   is of both: a crossing obstacle passing through or in front of a still one,
   seen as one circle (0.5-0.8 m about both) or as the crossing one's arc with a few returns
   of the still one. It measures neither: fed to one track it moved the still one's centre
   by 0.2-0.3 m, read as 0.2 m/s, and the two swapped. Each track it spans *coasts* this
   scan (:meth:`ObstacleTracker._coast`): its velocity, disc and remembered points held, its
   centre moved on its line (and remembered as this scan's centre, so a merge longer than
   ``memory`` keeps the velocity), and no new track starts from the fit. With
   ``merge_tolerance`` None, off. Centre and velocity are the
   least-squares constant-velocity line through the fitted centres of the last ``memory``
   seconds (once they span ``velocity_span`` seconds; the velocity is 0 before): partial
   views move the fitted centre by centimetres from scan to scan, which a per-scan filter
   would read as motion, while the line through 20 of them averages it out. A velocity
   within ``velocity_sigmas`` standard errors of zero (the slope's, from the line's
   residuals) is not told apart from rest: the track is at rest at the centres' mean. Else a
   still obstacle's jitter would read as a few cm/s, move the points it was seen with
   (below) and grow its radius, and change its predicted path from scan to scan. The radius
   is the smallest that encloses every point the track was seen with during the last
   ``memory`` seconds (moved with the track's velocity), plus ``inflation_sigmas`` noise
   standard deviations: an obstacle seen from one side never shrinks below what was seen.
   The side nobody saw is bounded by the fitted circles of the last ``memory`` seconds
   (moved with the velocity): the disc holds their median (each circle's radius plus its
   centre's distance from the track's), not the latest alone, because a scan that sees only
   a sliver of an obstacle (a few returns beside one passing in front of it) fits a circle
   far off, 0.86 or 0.97 m for a 0.49 m one, which for one scan would cover the space beside
   it. One exception, with ``clear_radius`` set (None by default: off): a disc (inflated)
   that reaches within ``clear_radius`` of the sensor is contradicted by free space (the
   sensor, and the robot's body about it, is not inside an obstacle): the points remembered
   were not all of one obstacle (two seen as one segment before they were told apart), so
   the track starts again from this scan's segment and fit. A track not seen for
   ``track_timeout`` expires; a track is reported once seen in ``min_hits`` scans.
4. **Free space** (given the scan's rays, :class:`FreeSpace`; ``carve_tolerance``, None:
   off): what was seen must stay seen only while nothing contradicts it. A remembered point
   (moved to now) where the scan now sees free space, its beams on both sides reaching more
   than ``carve_tolerance`` beyond it, is forgotten: it was of another obstacle seen in one
   segment with this one, or moved with a wrong velocity (a point merely hidden behind
   something, or out of range, is not contradicted). A track not seen in this scan with
   half or more of its points so contradicted is dropped (gone, or a ghost of a merge).
   With ``body_radius`` (None: off), no reported disc reaches into that radius about the
   sensor: the robot's own body, which the scan cannot see, is free space, and a disc that
   would hold it is reported with the radius that leaves it out (its centre and velocity
   unchanged).

What this assumes (and the safety filter must not): that obstacles are roughly circular
and that a segment is one obstacle. The filter can take the scan's points directly
(``wmr_safety``), so its last layer does not depend on this being right.
"""

from __future__ import annotations

import dataclasses
import math
import random
from typing import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Each piece of a cut segment has at least this many points (and ``min_points``).
SPLIT_MIN_POINTS = 4


#: The :class:`TrackerConfig` settings that are off (None) as a node parameter < 0 (a ROS
#: parameter has no None): ``obstacle_tracker``'s and the ROS-free loop's reading.
OFF_WHEN_NEGATIVE = ('body_radius', 'carve_tolerance', 'merge_tolerance')


def off_when_negative(value: float) -> float | None:
    """Return a :data:`OFF_WHEN_NEGATIVE` setting from its node parameter (< 0: None, off).

    ``obstacle_tracker`` reads its parameters so, and the ROS-free loop
    (:func:`wmr_bringup.loop_perception.scenario_sensing`) a scenario's tracker parameters.
    """
    value = float(value)
    return None if value < 0.0 else value


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`ObstacleTracker` (SI units; see the module docstring)."""

    cluster_gap: float = 0.15
    min_points: int = 3
    max_radius: float = 1.0
    noise_std: float = 0.01
    fit_sigmas: float = 3.0
    inflation_sigmas: float = 3.0
    gate: float = 0.5
    velocity_span: float = 0.5
    memory: float = 2.0
    track_timeout: float = 1.0
    min_hits: int = 2
    velocity_sigmas: float = 3.0
    clear_radius: float | None = None
    carve_tolerance: float | None = 0.05
    body_radius: float | None = None
    split_depth: int = 2
    merge_tolerance: float | None = 0.05

    def __post_init__(self) -> None:
        for name in ('cluster_gap', 'max_radius', 'gate', 'memory', 'track_timeout',
                     'velocity_span'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'TrackerConfig.{name} must be positive, got {value!r}')
        if self.carve_tolerance is not None and not (math.isfinite(self.carve_tolerance)
                                                     and self.carve_tolerance >= 0.0):
            raise ValueError(f'TrackerConfig.carve_tolerance must be None or >= 0, got '
                             f'{self.carve_tolerance!r}')
        if self.body_radius is not None and not (math.isfinite(self.body_radius)
                                                 and self.body_radius >= 0.0):
            raise ValueError(f'TrackerConfig.body_radius must be None or >= 0, got '
                             f'{self.body_radius!r}')
        if self.merge_tolerance is not None and not (math.isfinite(self.merge_tolerance)
                                                     and self.merge_tolerance >= 0.0):
            raise ValueError(f'TrackerConfig.merge_tolerance must be None or >= 0, got '
                             f'{self.merge_tolerance!r}')
        if self.clear_radius is not None and not (math.isfinite(self.clear_radius)
                                                  and self.clear_radius >= 0.0):
            raise ValueError(f'TrackerConfig.clear_radius must be None or >= 0, got '
                             f'{self.clear_radius!r}')
        for name in ('noise_std', 'fit_sigmas', 'inflation_sigmas', 'velocity_sigmas'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'TrackerConfig.{name} must be >= 0, got {value!r}')
        if not (isinstance(self.split_depth, int) and self.split_depth >= 0):
            raise ValueError(f'TrackerConfig.split_depth must be an integer >= 0, got '
                             f'{self.split_depth!r}')
        for name in ('min_points', 'min_hits'):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f'TrackerConfig.{name} must be an integer >= 1, got '
                                 f'{value!r}')


# -- segmentation -----------------------------------------------------------------------------

def segment(points: FloatArray, config: TrackerConfig, wrap: bool = False,
            spacing: FloatArray | None = None,
            sensor: Sequence[float] | None = None) -> list[FloatArray]:
    """Split points in beam order into segments (see step 1 of the module docstring).

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        Returns in beam order [m].
    wrap : bool
        The scan covers the whole circle: the last point may continue the first segment.
    spacing : ndarray, shape (n,), optional
        Spacing of neighbouring beams at each return, ``r dphi`` [m].
    sensor : (x, y), optional
        The sensor's position: a segment is also cut where its range has an interior
        maximum (:func:`_cut_valleys`).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if pts.shape[0] == 0:
        return []
    limit = np.full(pts.shape[0], config.cluster_gap)
    if spacing is not None:
        limit = np.maximum(limit, 3.0 * np.asarray(spacing, dtype=float))
    step = np.hypot(*np.diff(pts, axis=0).T)
    gaps = step > np.maximum(limit[:-1], limit[1:])
    cuts = np.flatnonzero(gaps) + 1
    parts = np.split(pts, cuts)
    closing = math.hypot(*(pts[0] - pts[-1]))
    if wrap and len(parts) > 1 and closing <= max(limit[0], limit[-1]):
        parts[0] = np.concatenate([parts.pop(), parts[0]])
    out = []
    for part in parts:
        if part.shape[0] < config.min_points:
            continue
        pieces = _cut_long(part, 2.0 * config.max_radius, config.min_points)
        if sensor is not None:
            pieces = [q for p in pieces for q in _cut_valleys(p, sensor, config)]
        out.extend(pieces)
    return out


def _cut_valleys(part: FloatArray, sensor: Sequence[float],
                 config: TrackerConfig) -> list[FloatArray]:
    """Cut a segment where its range from the sensor has an interior maximum (two objects).

    Seen from outside, one circle's range along the beams falls to one minimum and rises
    again (no interior maximum); two obstacles closer than the breakpoint make one segment
    whose range rises between them. The cut is at the highest interior maximum of the range
    (3-point mean) that stands more than ``max(6 noise_std, 0.02 m)`` above the least range
    on each side, on the wider of its two steps, each piece at least ``min_points`` long;
    the pieces are cut again.
    """
    n = part.shape[0]
    if n < 2 * config.min_points + 1:
        return [part]
    rng = np.hypot(part[:, 0] - sensor[0], part[:, 1] - sensor[1])
    smooth = np.convolve(rng, np.ones(3) / 3.0, mode='same')
    smooth[0], smooth[-1] = rng[0], rng[-1]
    depth = max(6.0 * config.noise_std, 0.02)
    lo, hi = config.min_points, n - config.min_points
    best, cut = depth, -1
    for k in range(lo, hi):
        left, right = float(np.min(smooth[:k])), float(np.min(smooth[k + 1:]))
        rise = smooth[k] - max(left, right)
        if rise > best and smooth[k] >= smooth[k - 1] and smooth[k] >= smooth[k + 1]:
            best, cut = rise, k
    if cut < 0:
        return [part]
    # The maximum belongs to the side it is nearer (the wider step is between the objects).
    if math.hypot(*(part[cut + 1] - part[cut])) > math.hypot(*(part[cut] - part[cut - 1])):
        cut += 1
    return (_cut_valleys(part[:cut], sensor, config)
            + _cut_valleys(part[cut:], sensor, config))


def _cut_long(part: FloatArray, length: float, min_points: int) -> list[FloatArray]:
    """Cut a segment into pieces whose end points are at most ``length`` apart."""
    pieces, start = [], 0
    for k in range(1, part.shape[0]):
        if math.hypot(*(part[k] - part[start])) > length:
            pieces.append(part[start:k])
            start = k
    pieces.append(part[start:])
    return [p for p in pieces if p.shape[0] >= min_points]


# -- circle fits --------------------------------------------------------------------------------

def kasa_fit(points: FloatArray) -> tuple[float, float, float, float]:
    """Fit the algebraic least-squares circle ``(cx, cy, R, rms residual)`` (Kasa).

    Minimises ``sum (x^2 + y^2 + D x + E y + F)^2``; exact for points on a circle.
    """
    pts = np.asarray(points, dtype=float)
    mean = pts.mean(axis=0)
    p = pts - mean                      # centred for conditioning
    a = np.column_stack([p, np.ones(len(p))])
    b = -(p * p).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = -0.5 * sol[0], -0.5 * sol[1]
    r_sq = cx * cx + cy * cy - sol[2]
    if not r_sq > 0.0:
        return math.nan, math.nan, math.inf, math.inf
    radius = math.sqrt(r_sq)
    residual = np.hypot(p[:, 0] - cx, p[:, 1] - cy) - radius
    return float(cx + mean[0]), float(cy + mean[1]), radius, float(np.sqrt(np.mean(residual ** 2)))


def _circle_two(a: FloatArray, b: FloatArray) -> tuple[float, float, float]:
    c = 0.5 * (a + b)
    return float(c[0]), float(c[1]), 0.5 * math.hypot(*(a - b))


def _circle_three(a: FloatArray, b: FloatArray, c: FloatArray) -> tuple[float, float, float]:
    bx, by = b - a
    cx, cy = c - a
    d = 2.0 * (bx * cy - by * cx)
    if abs(d) < 1e-15:                  # collinear: the widest pair
        pairs = [(a, b), (a, c), (b, c)]
        return max((_circle_two(p, q) for p, q in pairs), key=lambda t: t[2])
    ux = (cy * (bx * bx + by * by) - by * (cx * cx + cy * cy)) / d
    uy = (bx * (cx * cx + cy * cy) - cx * (bx * bx + by * by)) / d
    return float(a[0] + ux), float(a[1] + uy), math.hypot(ux, uy)


def _inside(circle: tuple[float, float, float], p: FloatArray) -> bool:
    return math.hypot(p[0] - circle[0], p[1] - circle[1]) <= circle[2] * (1 + 1e-12) + 1e-12


def minimal_enclosing_circle(points: FloatArray, seed: int = 0) -> tuple[float, float, float]:
    """Return the smallest circle ``(cx, cy, R)`` enclosing ``points`` (Welzl, iterative, O(n))."""
    pts = [np.asarray(p, dtype=float) for p in np.asarray(points, dtype=float).reshape(-1, 2)]
    if not pts:
        raise ValueError('minimal_enclosing_circle needs at least one point')
    random.Random(seed).shuffle(pts)
    circle = (float(pts[0][0]), float(pts[0][1]), 0.0)
    for i, p in enumerate(pts):
        if _inside(circle, p):
            continue
        circle = (float(p[0]), float(p[1]), 0.0)
        for j in range(i):
            q = pts[j]
            if _inside(circle, q):
                continue
            circle = _circle_two(p, q)
            for k in range(j):
                if not _inside(circle, pts[k]):
                    circle = _circle_three(p, q, pts[k])
    return circle


def _one_circle(pts: FloatArray, sensor: Sequence[float], config: TrackerConfig
                ) -> tuple[float, float, float] | None:
    """Return the Kasa circle of ``pts`` when they lie on one (step 2), else None."""
    cx, cy, radius, rms = kasa_fit(pts)
    tolerance = config.fit_sigmas * config.noise_std + 1e-3
    if not (math.isfinite(radius) and radius <= config.max_radius and rms <= tolerance):
        return None
    # The centre lies behind the visible side: farther from the sensor than the points.
    mean = pts.mean(axis=0)
    if not (math.hypot(cx - sensor[0], cy - sensor[1])
            > math.hypot(mean[0] - sensor[0], mean[1] - sensor[1])):
        return None
    return cx, cy, radius


def _enclosing(pts: FloatArray, circle: tuple[float, float, float]
               ) -> tuple[float, float, float]:
    cx, cy, radius = circle
    return cx, cy, max(radius, float(np.max(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy))))


def fit_circle(points: FloatArray, sensor: Sequence[float], config: TrackerConfig
               ) -> tuple[float, float, float]:
    """Fit a circle ``(cx, cy, R)`` enclosing every point of a segment (step 2 above)."""
    pts = np.asarray(points, dtype=float)
    circle = _one_circle(pts, sensor, config)
    return _enclosing(pts, minimal_enclosing_circle(pts) if circle is None else circle)


def _sse(pts: FloatArray) -> float:
    """Sum of squared radial residuals of the Kasa circle of ``pts`` (inf: no circle)."""
    n = pts.shape[0]
    _, _, radius, rms = kasa_fit(pts)
    return n * rms * rms if math.isfinite(radius) else math.inf


def fit_circles(points: FloatArray, sensor: Sequence[float], config: TrackerConfig,
                depth: int | None = None
                ) -> list[tuple[tuple[float, float, float], FloatArray]]:
    """Fit circles to a segment: one when its points lie on one, else split at the kink.

    A segment that is not one circle (its Kasa fit rejected, step 2) is often two or three
    obstacles that touch or overlap as seen from the sensor (a crossing obstacle passing a
    still one: no gap and no range maximum between them). The minimal enclosing circle of
    the whole would bulge towards the sensor into space the scan sees free, by up to its
    radius (a 1.2 m wide view: a 0.6 m disc whose near half is empty). So the segment is cut
    where two Kasa circles fit its two sides best (the least total squared residual, each side
    at least ``max(min_points, SPLIT_MIN_POINTS)`` points) and each side is fitted the same
    way, up to ``depth`` cuts deep (``config.split_depth`` by default; 0: never cut); a side
    that is still not a circle gets its own minimal enclosing circle, which hugs its points.
    Returns ``[(circle, points)]``; every point of the segment is inside the circle of its
    piece.
    """
    depth = config.split_depth if depth is None else depth
    pts = np.asarray(points, dtype=float)
    circle = _one_circle(pts, sensor, config)
    if circle is not None:
        return [(_enclosing(pts, circle), pts)]
    least = max(config.min_points, SPLIT_MIN_POINTS)
    n = pts.shape[0]
    if depth <= 0 or n < 2 * least:
        return [(_enclosing(pts, minimal_enclosing_circle(pts)), pts)]
    costs = [_sse(pts[:k]) + _sse(pts[k:]) for k in range(least, n - least + 1)]
    cut = least + int(np.argmin(costs))
    return (fit_circles(pts[:cut], sensor, config, depth - 1)
            + fit_circles(pts[cut:], sensor, config, depth - 1))


def _significant(velocity: FloatArray, times: FloatArray, residuals: FloatArray,
                 sigmas: float) -> bool:
    """Whether a fitted velocity is more than ``sigmas`` of its standard error from zero.

    The error of the line's slope: the residuals' variance per axis (``n - 2`` degrees of
    freedom) over ``sum (t - mean t)^2``; the speed must exceed ``sigmas`` times the error of
    the velocity's norm, ``sqrt(var_x + var_y)`` (its 2-D spread).
    """
    n = times.shape[0]
    spread = float(np.sum((times - times.mean()) ** 2))
    if n < 3 or spread <= 0.0:
        return False
    var = np.sum(residuals ** 2, axis=0) / (n - 2) / spread
    return float(np.hypot(*velocity)) > sigmas * math.sqrt(float(np.sum(var)))


# -- tracking -------------------------------------------------------------------------------

@dataclasses.dataclass
class Track:
    """One tracked obstacle: centre and velocity at ``stamp``, the points that bound it."""

    ident: int
    centre: FloatArray
    velocity: FloatArray
    stamp: float
    hits: int
    # The points seen, with their time (planning frame).
    points: list[tuple[float, FloatArray]] = dataclasses.field(default_factory=list)
    # The fitted centres, with their time.
    centres: list[tuple[float, FloatArray]] = dataclasses.field(default_factory=list)
    radius: float = 0.0
    # The fitted circles (cx, cy, R), with their time.
    fits: list[tuple[float, FloatArray]] = dataclasses.field(default_factory=list)

    def predicted(self, time: float) -> FloatArray:
        """Return the centre at ``time`` under constant velocity."""
        return self.centre + self.velocity * (time - self.stamp)


@dataclasses.dataclass(frozen=True)
class FreeSpace:
    """What one scan saw free: each beam's ray from the sensor up to its return.

    ``angle_min`` is the first beam's direction in the planning frame (the scan's
    ``angle_min`` plus the sensor's heading there) [rad], ``angle_increment`` the beam
    spacing [rad]; ``ranges`` each beam's range [m]: ``inf`` for no return within
    ``range_max`` (free up to ``range_max``), ``nan`` for a beam that tells nothing (a
    dropout, or a return below ``range_min``: nothing on it is free).
    """

    angle_min: float
    angle_increment: float
    ranges: FloatArray
    range_max: float

    @classmethod
    def from_scan(cls, ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                  range_min: float, range_max: float, heading: float) -> 'FreeSpace':
        """Return the free space of a ``sensor_msgs/LaserScan``'s ranges (REP 117).

        ``heading`` is the sensor's heading in the planning frame [rad]. A range above
        ``range_max`` or ``+inf`` is no return (free to ``range_max``); below ``range_min``,
        ``-inf`` or NaN tells nothing.
        """
        r = np.asarray(ranges, dtype=float).reshape(-1).copy()
        with np.errstate(invalid='ignore'):
            none = (r > range_max) | np.isposinf(r)
            unknown = ~np.isfinite(r) & ~none | (r < range_min)
        r[none] = math.inf
        r[unknown] = math.nan
        return cls(float(angle_min + heading), float(angle_increment), r, float(range_max))

    def contradicts(self, points: FloatArray, sensor: Sequence[float],
                    tolerance: float) -> npt.NDArray[np.bool_]:
        """Which points lie where this scan saw free space by more than ``tolerance``.

        A point at range ``rho`` and bearing ``phi`` from the sensor is contradicted when
        both beams either side of ``phi`` reached beyond ``rho + tolerance`` (a return
        farther, or none within ``range_max`` with ``rho + tolerance < range_max``); a point
        outside the scan's field of view or on a beam that told nothing is not.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        n = self.ranges.shape[0]
        if pts.shape[0] == 0 or n == 0 or self.angle_increment == 0.0:
            return np.zeros(pts.shape[0], dtype=bool)
        dx, dy = pts[:, 0] - sensor[0], pts[:, 1] - sensor[1]
        rho = np.hypot(dx, dy)
        turns = np.arctan2(dy, dx) - self.angle_min
        full = abs(self.angle_increment) * n >= 2.0 * math.pi - 1e-6
        if full:
            turns = np.mod(turns, 2.0 * math.pi)
        else:
            turns = np.remainder(turns + math.pi, 2.0 * math.pi) - math.pi
        index = turns / self.angle_increment
        lo = np.floor(index).astype(int)
        out = np.ones(pts.shape[0], dtype=bool)
        for k in (lo, lo + 1):
            if full:
                k = np.mod(k, n)
            inside = (k >= 0) & (k < n)
            reach = np.full(pts.shape[0], math.nan)
            reach[inside] = self.ranges[k[inside]]
            reach = np.where(np.isposinf(reach), self.range_max, reach)
            with np.errstate(invalid='ignore'):
                out &= inside & (reach > rho + tolerance)
        return out


class ObstacleTracker:
    """Scans in, tracked circle obstacles out (see the module docstring)."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = TrackerConfig() if config is None else config
        self.tracks: list[Track] = []
        self._free: FreeSpace | None = None
        self._sensor: tuple[float, float] | None = None
        self._next = 0

    def update(self, time: float, points: FloatArray, sensor: Sequence[float],
               wrap: bool = False, angle_increment: float = 0.0,
               free: FreeSpace | None = None) -> list[Track]:
        """Take one scan's points (planning frame, beam order) at ``time`` [s].

        ``sensor`` is the sensor's position in the planning frame, ``angle_increment`` the
        scan's beam spacing [rad] (for the adaptive breakpoint); ``free``: what the scan saw
        free (:class:`FreeSpace`; remembered points it contradicts are forgotten, step 3;
        None: none are). Returns the reported tracks (see :meth:`reported`).
        """
        cfg = self.config
        self._free = free
        self._sensor = (float(sensor[0]), float(sensor[1]))
        self.tracks = [t for t in self.tracks if time - t.stamp <= cfg.track_timeout]
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        spacing = (np.hypot(pts[:, 0] - sensor[0], pts[:, 1] - sensor[1]) * abs(angle_increment)
                   if angle_increment else None)
        segments = segment(pts, cfg, wrap, spacing, sensor)
        fits = [fit for seg in segments for fit in fit_circles(seg, sensor, cfg)]
        # Nearest first, by the centres' distance plus how much the fit is larger than the
        # track's disc: a fit larger than a track is not of that track alone (one obstacle
        # passing behind a larger one is hidden, and the larger one's fit is near both).
        pairs = sorted(
            ((float(np.hypot(*(np.array(fit[:2]) - t.predicted(time)))),
              max(0.0, fit[2] - t.radius), i, j)
             for i, (fit, _) in enumerate(fits) for j, t in enumerate(self.tracks)),
            key=lambda item: item[0] + item[1])
        used_fit: set[int] = set()
        used_track: set[int] = set()
        # A fit whose points span two tracks' discs is of both (one obstacle passing through
        # or beside another): no measurement of either. Its tracks coast this scan.
        coasting = self._merged(time, fits, used_fit)
        for dist, _, i, j in pairs:
            if dist > cfg.gate + fits[i][0][2] or i in used_fit or j in used_track:
                continue
            used_fit.add(i)
            used_track.add(j)
            if j not in coasting:
                self._correct(self.tracks[j], time, fits[i][0], fits[i][1], sensor)
        for j in coasting:
            used_track.add(j)
            self._coast(self.tracks[j], time)
        for i, (fit, seg) in enumerate(fits):
            if i not in used_fit:
                track = Track(self._next, np.array(fit[:2]), np.zeros(2), time, 0)
                self._next += 1
                self._correct(track, time, fit, seg, sensor)
                self.tracks.append(track)
        if free is not None and cfg.carve_tolerance is not None:
            # A track not seen in this scan at least half of whose remembered points (moved
            # to now) lie where this scan sees free space is not there: gone, or a ghost of
            # two obstacles seen as one. (One merely hidden, or out of range, keeps them.) A
            # track that coasts was not seen either: a ghost coasting beside a real obstacle
            # would otherwise never go.
            self.tracks = [t for k, t in enumerate(self.tracks)
                           if (k in used_track or t.stamp == time) and k not in coasting
                           or not self._contradicted(t, time, sensor)]
        return self.reported()

    def _merged(self, time: float,
                fits: list[tuple[tuple[float, float, float], FloatArray]],
                used_fit: set[int]) -> set[int]:
        """Return the tracks that coast this scan: those a merged fit spans (step 3).

        A fit is merged when at least two tracks each hold (within their predicted disc,
        inflated, plus ``merge_tolerance``) at least ``max(min_points, SPLIT_MIN_POINTS)``
        of its points, fewer than that many of its points lie outside every track's disc (the
        tracks explain the segment), and it is no one track's own (no track holds all but
        fewer than that many of its points with a fitted radius within its disc: a segment
        properly cut at the junction of two overlapping obstacles has a few points in the
        other's disc too). Such fits are marked used (no new track is started from them).
        """
        cfg = self.config
        if cfg.merge_tolerance is None or len(self.tracks) < 2:
            return set()
        least = max(cfg.min_points, SPLIT_MIN_POINTS)
        slack = cfg.inflation_sigmas * cfg.noise_std + cfg.merge_tolerance
        centres = np.array([t.predicted(time) for t in self.tracks])
        reach = np.array([t.radius for t in self.tracks]) + slack
        coasting: set[int] = set()
        for i, (fit, seg) in enumerate(fits):
            pts = np.asarray(seg, dtype=float)
            inside = np.hypot(pts[:, None, 0] - centres[None, :, 0],
                              pts[:, None, 1] - centres[None, :, 1]) <= reach[None, :]
            held_points = inside.sum(axis=0)
            spanned = np.flatnonzero(held_points >= least)
            # One track's own: it holds all but a few of the points, with no larger a circle.
            own = np.any((held_points > pts.shape[0] - least) & (fit[2] <= reach))
            if spanned.size >= 2 and not own and int(np.sum(~inside.any(axis=1))) < least:
                used_fit.add(i)
                coasting.update(int(j) for j in spanned)
        return coasting

    def _coast(self, track: Track, time: float) -> None:
        """Hold a track's velocity and disc over a scan that sees it merged with another.

        Its centre moves on its constant-velocity line; the predicted centre is remembered
        as this scan's centre, so the velocity line (step 3) keeps the held velocity and a
        merge longer than ``memory`` does not reset it; its points, fits and radius stay.
        """
        centre = track.predicted(time)
        track.centres.append((time, centre))
        track.centres = [(t, c) for t, c in track.centres if time - t <= self.config.memory]
        track.centre, track.stamp = centre, time
        track.hits += 1

    def _forget_contradicted(self, track: Track, time: float,
                             sensor: Sequence[float] | None) -> None:
        """Forget remembered points (moved to now) where this scan sees free space."""
        cfg = self.config
        free = self._free
        if free is not None and sensor is not None and cfg.carve_tolerance is not None:
            # Remembered points (moved to now) where this scan sees free space are not of
            # this obstacle (another one seen with it as one segment, or moved with a wrong
            # velocity): forget them. This scan's own points are returns, never free.
            kept = []
            for t, p in track.points[:-1]:
                gone = free.contradicts(p + track.velocity * (time - t), sensor,
                                        cfg.carve_tolerance)
                if not np.all(gone):
                    kept.append((t, p[~gone]))
            track.points = kept + track.points[-1:]

    def _contradicted(self, track: Track, time: float, sensor: Sequence[float]) -> bool:
        """Whether this scan sees free space at half or more of the points a track holds."""
        assert self._free is not None and self.config.carve_tolerance is not None
        if not track.points:
            return False
        seen = np.concatenate([p + track.velocity * (time - t) for t, p in track.points])
        return bool(np.mean(self._free.contradicts(seen, sensor, self.config.carve_tolerance))
                    >= 0.5)

    def _correct(self, track: Track, time: float, fit: tuple[float, float, float],
                 seg: FloatArray, sensor: Sequence[float] | None = None) -> None:
        cfg = self.config
        measured = np.array(fit[:2])
        track.centres.append((time, measured))
        track.centres = [(t, c) for t, c in track.centres if time - t <= cfg.memory]
        times = np.array([t for t, _ in track.centres]) - time
        centres = np.array([c for _, c in track.centres])
        centre, track.velocity = centres.mean(axis=0), np.zeros(2)
        if len(times) >= 3 and -times[0] >= cfg.velocity_span:
            a = np.column_stack([np.ones_like(times), times])
            (fitted, velocity), *_ = np.linalg.lstsq(a, centres, rcond=None)
            if _significant(velocity, times, centres - a @ np.vstack([fitted, velocity]),
                            cfg.velocity_sigmas):
                centre, track.velocity = fitted, velocity
        track.centre, track.stamp = centre, time
        track.hits += 1
        track.points.append((time, np.asarray(seg, dtype=float)))
        track.points = [(t, p) for t, p in track.points if time - t <= cfg.memory]
        # Every point seen recently, moved with the track's velocity to now, stays inside; so
        # does this scan's fitted circle (whose far side nobody saw).
        self._forget_contradicted(track, time, sensor)
        seen = np.concatenate([p + track.velocity * (time - t) for t, p in track.points])
        reach = float(np.max(np.hypot(seen[:, 0] - centre[0], seen[:, 1] - centre[1])))
        # The far side: each fitted circle of the last ``memory`` seconds (moved with the
        # velocity) inside the disc, by the median over them: one scan's fit of a sliver
        # (a few points of an obstacle mostly hidden behind another) can be far off.
        track.fits.append((time, np.array(fit, dtype=float)))
        track.fits = [(t, f) for t, f in track.fits if time - t <= cfg.memory]
        far = [f[2] + float(np.hypot(*(centre - f[:2] - track.velocity * (time - t))))
               for t, f in track.fits]
        track.radius = max(reach, float(np.median(far)))
        if cfg.clear_radius is None or sensor is None or not track.centres[:-1]:
            return
        inflated = track.radius + cfg.inflation_sigmas * cfg.noise_std + cfg.clear_radius
        if math.hypot(centre[0] - sensor[0], centre[1] - sensor[1]) < inflated:
            # Free space contradicts the disc: the sensor (and the body of clear_radius about
            # it) is not inside an obstacle. The points remembered were not all of this one
            # (two obstacles seen as one segment earlier): start again from this scan's.
            track.points, track.centres = [(time, np.asarray(seg, dtype=float))], \
                [(time, measured)]
            track.centre, track.velocity = measured, np.zeros(2)
            track.radius = fit[2]
            track.fits = [(time, np.array(fit, dtype=float))]

    def reported(self) -> list[Track]:
        """Return the tracks seen in at least ``min_hits`` scans."""
        return [t for t in self.tracks if t.hits >= self.config.min_hits]

    def obstacles(self, time: float) -> FloatArray:
        """Return rows ``[x, y, R, vx, vy]`` of the reported tracks at ``time``, R inflated.

        With ``body_radius`` set, no disc reaches into the body of that radius about the
        sensor's last position: a disc that would is reported with the radius that just
        leaves it out (the body is free space; see the module docstring).
        """
        cfg = self.config
        inflate = cfg.inflation_sigmas * cfg.noise_std
        rows = np.array([(*t.predicted(time), t.radius + inflate, *t.velocity)
                         for t in self.reported()], dtype=float).reshape(-1, 5)
        if cfg.body_radius is not None and self._sensor is not None and rows.shape[0]:
            room = np.hypot(rows[:, 0] - self._sensor[0], rows[:, 1] - self._sensor[1]) \
                - cfg.body_radius
            rows[:, 2] = np.maximum(np.minimum(rows[:, 2], room), 0.0)
        return rows
