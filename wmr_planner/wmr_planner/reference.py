"""Timed reference trajectories zeta_d(t), u_ss(t) = (v_d, omega_d) for the planner's cost (7).

A reference gives, at any time t in [0, duration], the desired state ``[x_d, y_d, theta_d]``
and the desired controls ``(v_d, omega_d)`` (Assumption 1: for a feasible reference
``x_d' = v_d cos(theta_d)`` etc.). Kinds:

- :class:`LineReference`: a straight line at constant speed (Fig. 1 of the paper);
- :class:`ArcReference`: an arc of a circle (or whole laps) at constant speed, ccw or cw;
- :class:`SampledReference`: any timed path given by samples (a polyline driven at a speed, a
  CSV file, arrays, a ``nav_msgs/Path``), interpolated linearly.

Headings are kept unwrapped (continuous) so that the heading error of (7) never jumps by 2 pi.
:meth:`Reference.on_grid` samples a reference on the planner's uniform grid of N intervals:
states at the N + 1 nodes and controls on the N intervals, as a ``wmr_common`` TimedTrajectory.

Reference: "Event-Triggered Optimal Control with Safety Guarantees for Obstacle-Avoidant
Navigation of Nonholonomic Robots", Section III (Assumption 1) and IV.A, eq. (7).
"""

from __future__ import annotations

import abc
import csv
import math
import pathlib

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import TimedTrajectory

from .errors import PlanningError

FloatArray = npt.NDArray[np.float64]


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise PlanningError(f'{name} must be a positive finite number, got {value!r}')
    return value


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise PlanningError(f'{name} must be finite, got {value!r}')
    return value


def _point(name: str, value: npt.ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise PlanningError(f'{name} must be a finite [x, y] pair, got {value!r}')
    return arr


class Reference(abc.ABC):
    """A timed reference ``zeta_d(t)`` with its controls ``u_ss(t)`` on ``[0, duration]``."""

    #: Length of the reference in time [s].
    duration: float
    #: Whether ``omega_d`` is a genuine turn rate that the bounds of eq. (6) must admit
    #: (False for polylines, whose corners are heading jumps that the planner rounds off).
    omega_is_rate: bool = True

    @abc.abstractmethod
    def sample(self, time: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Return the reference state and controls at ``time`` (clamped to ``[0, duration]``).

        Parameters
        ----------
        time : array_like, shape (K,) or scalar
            Times [s].

        Returns
        -------
        states : ndarray, shape (K, 3)
            ``[x_d, y_d, theta_d]`` [m, m, rad], heading unwrapped.
        controls : ndarray, shape (K, 2)
            ``(v_d, omega_d)`` [m/s, rad/s]; zero after the end of the reference.
        """

    @property
    def start_state(self) -> FloatArray:
        """``zeta_d(0)``, shape (3,): the default initial state of eq. (10)."""
        return self.sample(np.zeros(1))[0][0]

    def on_grid(self, nodes: int, horizon: float | None = None) -> TimedTrajectory:
        """Sample the reference on a uniform grid of ``nodes`` intervals over ``[0, horizon]``.

        States are sampled at the nodes ``t_k = k T / N``. On interval k the controls are
        ``v_d`` at the interval's midpoint and ``omega_d = (theta_d(t_{k+1}) - theta_d(t_k))
        / dt`` (the grid-consistent turn rate, which also spreads a polyline's corner over
        the interval holding it; exact for lines and arcs).

        Parameters
        ----------
        nodes : int
            Number N of intervals (>= 1).
        horizon : float, optional
            Planning horizon T [s]; the reference's duration by default. Past the end of
            the reference, its last state is held with zero controls.

        Returns
        -------
        TimedTrajectory
            ``t`` (N + 1,), ``states`` (N + 1, 3), ``controls`` (N, 2).
        """
        if isinstance(nodes, bool) or int(nodes) != nodes or nodes < 1:
            raise PlanningError(f'nodes must be a positive integer, got {nodes!r}')
        nodes = int(nodes)
        horizon = self.duration if horizon is None else _positive('horizon', horizon)
        t = np.linspace(0.0, horizon, nodes + 1)
        states, _ = self.sample(t)
        mid = 0.5 * (t[:-1] + t[1:])
        _, mid_controls = self.sample(mid)
        controls = np.empty((nodes, 2))
        controls[:, 0] = mid_controls[:, 0]
        controls[:, 1] = np.diff(states[:, 2]) / np.diff(t)
        return TimedTrajectory(t, states, controls)


class LineReference(Reference):
    """A straight line from ``start`` with heading ``heading`` at constant ``speed``.

    ``p_d(t) = start + speed t [cos(heading), sin(heading)]``, ``theta_d = heading``,
    ``u_ss = (speed, 0)`` (Fig. 1 of the paper: along +x at 0.5 m/s for 20 s).

    Parameters
    ----------
    start : sequence of 2 floats
        Start point [m].
    heading : float
        Direction of travel [rad].
    speed : float
        Speed along the line [m/s], > 0.
    duration : float
        Length in time [s], > 0.
    """

    def __init__(self, start: npt.ArrayLike = (0.0, 0.0), heading: float = 0.0,
                 speed: float = 0.5, duration: float = 20.0) -> None:
        self.start = _point('line start', start)
        self.heading = _finite('line heading', heading)
        self.speed = _positive('line speed', speed)
        self.duration = _positive('line duration', duration)

    def sample(self, time: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Line state and controls at ``time``; see :meth:`Reference.sample`."""
        time = np.atleast_1d(np.asarray(time, dtype=float))
        tc = np.clip(time, 0.0, self.duration)
        states = np.empty(time.shape + (3,))
        states[:, 0] = self.start[0] + self.speed * tc * math.cos(self.heading)
        states[:, 1] = self.start[1] + self.speed * tc * math.sin(self.heading)
        states[:, 2] = self.heading
        controls = np.zeros(time.shape + (2,))
        controls[:, 0] = np.where(time < self.duration, self.speed, 0.0)
        return states, controls


class ArcReference(Reference):
    """An arc of the circle of ``radius`` around ``center`` at constant ``speed``.

    With ``s = +1`` (ccw) or ``-1`` (cw) and the position angle ``phi(t) = start_angle +
    s (speed / radius) t``: ``p_d = center + radius [cos(phi), sin(phi)]``, ``theta_d = phi
    + s pi/2`` and ``u_ss = (speed, s speed / radius)``. Without ``duration``, one full lap.

    Parameters
    ----------
    center : sequence of 2 floats
        Centre of the circle [m].
    radius : float
        Radius [m], > 0.
    start_angle : float
        Position angle of the start point on the circle [rad] (0: east of the centre).
    speed : float
        Speed along the arc [m/s], > 0.
    duration : float, optional
        Length in time [s], > 0; default ``2 pi radius / speed`` (one lap).
    direction : {'ccw', 'cw'}
        Sense of travel.
    """

    def __init__(self, center: npt.ArrayLike = (0.0, 0.0), radius: float = 1.0,
                 start_angle: float = 0.0, speed: float = 0.5,
                 duration: float | None = None, direction: str = 'ccw') -> None:
        self.center = _point('arc center', center)
        self.radius = _positive('arc radius', radius)
        self.start_angle = _finite('arc start_angle', start_angle)
        self.speed = _positive('arc speed', speed)
        if direction not in ('ccw', 'cw'):
            raise PlanningError(f"arc direction must be 'ccw' or 'cw', got {direction!r}")
        self.direction = direction
        self.sense = 1.0 if direction == 'ccw' else -1.0
        if duration is None:
            duration = 2.0 * math.pi * self.radius / self.speed
        self.duration = _positive('arc duration', duration)

    @property
    def omega(self) -> float:
        """Turn rate of the arc ``s speed / radius`` [rad/s]."""
        return self.sense * self.speed / self.radius

    def sample(self, time: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Arc state and controls at ``time``; see :meth:`Reference.sample`."""
        time = np.atleast_1d(np.asarray(time, dtype=float))
        tc = np.clip(time, 0.0, self.duration)
        phi = self.start_angle + self.omega * tc
        states = np.empty(time.shape + (3,))
        states[:, 0] = self.center[0] + self.radius * np.cos(phi)
        states[:, 1] = self.center[1] + self.radius * np.sin(phi)
        states[:, 2] = phi + self.sense * 0.5 * math.pi
        running = time < self.duration
        controls = np.zeros(time.shape + (2,))
        controls[:, 0] = np.where(running, self.speed, 0.0)
        controls[:, 1] = np.where(running, self.omega, 0.0)
        return states, controls


class SampledReference(Reference):
    """A reference given by samples ``(t_i, x_i, y_i[, theta_i][, v_i])``, linearly interpolated.

    Positions are interpolated linearly in time. Without headings, the heading on each
    segment is the direction of the segment (a polyline; a segment of zero length keeps the
    previous heading) and ``omega_d`` is a jump at the corners, which the bounds of eq. (6) do
    not have to admit. Without speeds, ``v_d`` on a segment is its length over its duration.

    Parameters
    ----------
    t : array_like, shape (K,)
        Strictly increasing sample times [s], K >= 2 (shifted so that t[0] = 0).
    positions : array_like, shape (K, 2)
        ``[x, y]`` [m].
    headings : array_like, shape (K,), optional
        ``theta`` [rad] (unwrapped here), interpolated linearly.
    speeds : array_like, shape (K,), optional
        Signed ``v`` [m/s], interpolated linearly.
    """

    def __init__(self, t: npt.ArrayLike, positions: npt.ArrayLike,
                 headings: npt.ArrayLike | None = None,
                 speeds: npt.ArrayLike | None = None) -> None:
        t = np.asarray(t, dtype=float).ravel()
        positions = np.asarray(positions, dtype=float)
        if t.size < 2:
            raise PlanningError(f'a sampled reference needs at least 2 samples, got {t.size}')
        if positions.shape != (t.size, 2):
            raise PlanningError(f'reference positions must have shape ({t.size}, 2), '
                                f'got {positions.shape}')
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(positions))):
            raise PlanningError('reference samples contain NaN or infinite values')
        if np.any(np.diff(t) <= 0.0):
            raise PlanningError('reference sample times must be strictly increasing')
        self.t = t - t[0]
        self.positions = positions
        self.duration = float(self.t[-1])
        seg = np.diff(positions, axis=0)
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        # Exactly one of each pair is set: given samples, or per-segment values.
        self.headings: FloatArray | None
        self.segment_headings: FloatArray | None
        self.speeds: FloatArray | None
        self.segment_speeds: FloatArray | None
        if headings is None:
            self.omega_is_rate = False
            raw = np.arctan2(seg[:, 1], seg[:, 0])
            moving = seg_len > 1e-12
            if not np.any(moving):
                raise PlanningError('a reference without headings must move: all samples '
                                    'are at the same position')
            # Stationary segments keep the previous heading (the first moving one at start).
            idx = np.where(moving, np.arange(raw.size), 0)
            np.maximum.accumulate(idx, out=idx)
            first = int(np.argmax(moving))
            idx[:first] = first
            self.segment_headings = np.unwrap(raw[idx])
            self.headings = None
        else:
            headings = np.asarray(headings, dtype=float).ravel()
            if headings.shape != t.shape or not np.all(np.isfinite(headings)):
                raise PlanningError(f'reference headings must be {t.size} finite values')
            self.headings = np.unwrap(headings)
            self.segment_headings = None
        if speeds is None:
            self.speeds = None
            self.segment_speeds = seg_len / np.diff(self.t)
        else:
            speeds = np.asarray(speeds, dtype=float).ravel()
            if speeds.shape != t.shape or not np.all(np.isfinite(speeds)):
                raise PlanningError(f'reference speeds must be {t.size} finite values')
            self.speeds = speeds
            self.segment_speeds = None

    def sample(self, time: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Interpolated state and controls at ``time``; see :meth:`Reference.sample`."""
        time = np.atleast_1d(np.asarray(time, dtype=float))
        tc = np.clip(time, 0.0, self.duration)
        seg = np.clip(np.searchsorted(self.t, tc, side='right') - 1, 0, self.t.size - 2)
        states = np.empty(time.shape + (3,))
        states[:, 0] = np.interp(tc, self.t, self.positions[:, 0])
        states[:, 1] = np.interp(tc, self.t, self.positions[:, 1])
        controls = np.zeros(time.shape + (2,))
        if self.headings is None:
            assert self.segment_headings is not None
            states[:, 2] = self.segment_headings[seg]
        else:
            states[:, 2] = np.interp(tc, self.t, self.headings)
            controls[:, 1] = np.diff(self.headings)[seg] / np.diff(self.t)[seg]
        if self.speeds is None:
            assert self.segment_speeds is not None
            controls[:, 0] = self.segment_speeds[seg]
        else:
            controls[:, 0] = np.interp(tc, self.t, self.speeds)
        ended = time >= self.duration
        controls[ended] = 0.0
        return states, controls

    @classmethod
    def from_arrays(cls, t: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike,
                    theta: npt.ArrayLike | None = None,
                    v: npt.ArrayLike | None = None) -> 'SampledReference':
        """Build from separate arrays ``t, x, y`` and optional ``theta, v`` (shape (K,))."""
        positions = np.column_stack([np.asarray(x, dtype=float).ravel(),
                                     np.asarray(y, dtype=float).ravel()])
        return cls(t, positions, theta, v)

    @classmethod
    def from_csv(cls, path: str | pathlib.Path) -> 'SampledReference':
        """Read a CSV file with a header naming columns ``t, x, y`` and optionally ``theta, v``.

        Other columns (e.g. ``omega``) are ignored, so a planner output file (``plan`` CLI)
        can serve as a reference.
        """
        path = pathlib.Path(path)
        try:
            with path.open(newline='') as stream:
                reader = csv.DictReader(stream)
                fields = [f.strip() for f in (reader.fieldnames or [])]
                rows = [{k.strip(): val for k, val in row.items() if k is not None}
                        for row in reader]
        except OSError as exc:
            raise PlanningError(f'cannot read reference file {str(path)!r}: {exc}') from None
        missing = [c for c in ('t', 'x', 'y') if c not in fields]
        if missing:
            raise PlanningError(f'reference file {str(path)!r} lacks column(s) {missing}; '
                                f'header is {fields}')
        try:
            cols = {c: np.array([float(r[c]) for r in rows]) for c in fields
                    if c in ('t', 'x', 'y', 'theta', 'v')}
        except (TypeError, ValueError) as exc:
            raise PlanningError(f'reference file {str(path)!r}: bad number ({exc})') from None
        try:
            return cls.from_arrays(cols['t'], cols['x'], cols['y'], cols.get('theta'),
                                   cols.get('v'))
        except PlanningError as exc:
            raise PlanningError(f'reference file {str(path)!r}: {exc}') from None


def polyline_reference(points: npt.ArrayLike, speed: float) -> SampledReference:
    """Build a polyline through ``points`` (shape (K, 2), K >= 2) driven at ``speed`` [m/s].

    Vertex i is reached at ``t_i = (arc length to vertex i) / speed``; repeated points are
    dropped.
    """
    speed = _positive('polyline speed', speed)
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
        raise PlanningError(f'polyline points must have shape (K >= 2, 2), got {pts.shape}')
    if not np.all(np.isfinite(pts)):
        raise PlanningError('polyline points contain NaN or infinite values')
    seg_len = np.hypot(*np.diff(pts, axis=0).T)
    keep = np.concatenate([[True], seg_len > 1e-12])
    pts = pts[keep]
    if pts.shape[0] < 2:
        raise PlanningError('polyline points must contain at least 2 distinct points')
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    return SampledReference(s / speed, pts)


class ShiftedReference(Reference):
    """The rest of a reference from reference time ``offset``: ``zeta_d(offset + t)``.

    What a replan plans over (issue 12: the reference clock keeps running, nothing restarts
    at 0): time 0 of this reference is reference time ``offset`` of ``source``, and it lasts
    ``min(window, source.duration - offset)``.

    Parameters
    ----------
    source : Reference
    offset : float
        Reference time of its start [s], in ``[0, source.duration)``.
    window : float, optional
        Longest duration [s] (> 0); the whole remaining reference by default.
    """

    def __init__(self, source: Reference, offset: float, window: float | None = None) -> None:
        offset = _finite('reference offset', offset)
        if not 0.0 <= offset < source.duration:
            raise PlanningError(f'reference offset must be in [0, {source.duration:g}) s, '
                                f'got {offset!r}')
        remaining = source.duration - offset
        self.source = source
        self.offset = offset
        self.duration = remaining if window is None else min(_positive('window', window),
                                                             remaining)
        self.omega_is_rate = source.omega_is_rate

    def sample(self, time: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Sample the source at ``offset + time``, time clamped to ``[0, duration]``."""
        t = np.clip(np.asarray(time, dtype=float), 0.0, self.duration)
        states, controls = self.source.sample(self.offset + t)
        ended = np.asarray(time, dtype=float) >= self.duration
        if self.duration < self.source.duration - self.offset and np.any(ended):
            controls = np.where(np.asarray(ended)[..., None], 0.0, controls)
        return states, controls
