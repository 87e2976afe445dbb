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
   justifies. Either way the circle encloses every point of the segment.
3. **Track**: each fitted centre is associated with the nearest predicted track centre
   within ``gate`` (greedy, nearest first). Centre and velocity are the least-squares
   constant-velocity line through the fitted centres of the last ``memory`` seconds (once
   they span ``velocity_span`` seconds; the velocity is 0 before): partial views move the
   fitted centre by centimetres from scan to scan, which a per-scan filter would read as
   motion, while the line through 20 of them averages it out. A velocity within
   ``velocity_sigmas`` standard errors of zero (the slope's, from the line's residuals) is
   not told apart from rest: the track is at rest at the centres' mean. Else a still
   obstacle's jitter would read as a few cm/s, move the points it was seen with (below) and
   grow its radius, and change its predicted path from scan to scan. The radius is the smallest
   that encloses every point the track was seen with during the last ``memory`` seconds
   (moved with the track's velocity), plus ``inflation_sigmas`` noise standard deviations:
   an obstacle seen from one side never shrinks below what was seen. One exception, with
   ``clear_radius`` set (None by default: off): a disc (inflated) that reaches within
   ``clear_radius`` of the sensor is contradicted by free space (the sensor, and the
   robot's body about it, is not inside an obstacle): the points remembered were not all of
   one obstacle (two seen as one segment before they were told apart), so the track starts
   again from this scan's segment and fit. A track not seen for ``track_timeout`` expires; a
   track is reported once seen in ``min_hits`` scans.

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

    def __post_init__(self) -> None:
        for name in ('cluster_gap', 'max_radius', 'gate', 'memory', 'track_timeout',
                     'velocity_span'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'TrackerConfig.{name} must be positive, got {value!r}')
        if self.clear_radius is not None and not (math.isfinite(self.clear_radius)
                                                  and self.clear_radius >= 0.0):
            raise ValueError(f'TrackerConfig.clear_radius must be None or >= 0, got '
                             f'{self.clear_radius!r}')
        for name in ('noise_std', 'fit_sigmas', 'inflation_sigmas', 'velocity_sigmas'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'TrackerConfig.{name} must be >= 0, got {value!r}')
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


def fit_circle(points: FloatArray, sensor: Sequence[float], config: TrackerConfig
               ) -> tuple[float, float, float]:
    """Fit a circle ``(cx, cy, R)`` enclosing every point of a segment (step 2 above)."""
    pts = np.asarray(points, dtype=float)
    cx, cy, radius, rms = kasa_fit(pts)
    tolerance = config.fit_sigmas * config.noise_std + 1e-3
    ok = math.isfinite(radius) and radius <= config.max_radius and rms <= tolerance
    if ok:
        # The centre lies behind the visible side: farther from the sensor than the points.
        mean = pts.mean(axis=0)
        ok = (math.hypot(cx - sensor[0], cy - sensor[1])
              > math.hypot(mean[0] - sensor[0], mean[1] - sensor[1]))
    if not ok:
        cx, cy, radius = minimal_enclosing_circle(pts)
    radius = max(radius, float(np.max(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy))))
    return cx, cy, radius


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

    def predicted(self, time: float) -> FloatArray:
        """Return the centre at ``time`` under constant velocity."""
        return self.centre + self.velocity * (time - self.stamp)


class ObstacleTracker:
    """Scans in, tracked circle obstacles out (see the module docstring)."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = TrackerConfig() if config is None else config
        self.tracks: list[Track] = []
        self._next = 0

    def update(self, time: float, points: FloatArray, sensor: Sequence[float],
               wrap: bool = False, angle_increment: float = 0.0) -> list[Track]:
        """Take one scan's points (planning frame, beam order) at ``time`` [s].

        ``sensor`` is the sensor's position in the planning frame, ``angle_increment`` the
        scan's beam spacing [rad] (for the adaptive breakpoint). Returns the reported tracks
        (see :meth:`reported`).
        """
        cfg = self.config
        self.tracks = [t for t in self.tracks if time - t.stamp <= cfg.track_timeout]
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        spacing = (np.hypot(pts[:, 0] - sensor[0], pts[:, 1] - sensor[1]) * abs(angle_increment)
                   if angle_increment else None)
        segments = segment(pts, cfg, wrap, spacing, sensor)
        fits = [(fit_circle(seg, sensor, cfg), seg) for seg in segments]
        pairs = sorted(
            ((float(np.hypot(*(np.array(fit[:2]) - t.predicted(time)))), i, j)
             for i, (fit, _) in enumerate(fits) for j, t in enumerate(self.tracks)),
            key=lambda item: item[0])
        used_fit, used_track = set(), set()
        for dist, i, j in pairs:
            if dist > cfg.gate + fits[i][0][2] or i in used_fit or j in used_track:
                continue
            used_fit.add(i)
            used_track.add(j)
            self._correct(self.tracks[j], time, fits[i][0], fits[i][1], sensor)
        for i, (fit, seg) in enumerate(fits):
            if i not in used_fit:
                track = Track(self._next, np.array(fit[:2]), np.zeros(2), time, 0)
                self._next += 1
                self._correct(track, time, fit, seg, sensor)
                self.tracks.append(track)
        return self.reported()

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
        seen = np.concatenate([p + track.velocity * (time - t) for t, p in track.points])
        reach = float(np.max(np.hypot(seen[:, 0] - centre[0], seen[:, 1] - centre[1])))
        track.radius = max(reach, fit[2] + float(np.hypot(*(centre - measured))))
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

    def reported(self) -> list[Track]:
        """Return the tracks seen in at least ``min_hits`` scans."""
        return [t for t in self.tracks if t.hits >= self.config.min_hits]

    def obstacles(self, time: float) -> FloatArray:
        """Return rows ``[x, y, R, vx, vy]`` of the reported tracks at ``time``, R inflated."""
        inflate = self.config.inflation_sigmas * self.config.noise_std
        rows = [(*t.predicted(time), t.radius + inflate, *t.velocity) for t in self.reported()]
        return np.array(rows, dtype=float).reshape(-1, 5)
