"""The unicycle of eq. (1) of the paper, advanced exactly, and the timed trajectories it follows.

Everything here is plain numpy (no rclpy), shared by the simulator, the planner (the roll-out
that makes Lemma 1 literal) and the controller (interpolating the planned reference).

State layout: ``zeta = [x, y, theta]`` (metres, metres, radians); control ``u = [v, omega]``
(m/s, rad/s). Eq. (1)-(2)::

    x' = v cos(theta),  y' = v sin(theta),  theta' = omega

For a control held constant over a step of length ``dt`` the solution is an arc of a circle
(or a straight segment when omega = 0), computed here in closed form rather than by Euler.

Reference: "Event-Triggered Optimal Control with Safety Guarantees for Obstacle-Avoidant
Navigation of Nonholonomic Robots", Section III, eq. (1)-(2).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Iterable, Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Below this |omega * dt| the arc formula is replaced by its Taylor series (relative error of
# the series truncation is ~ (omega dt)^4 / 120, far below double precision at this size).
_SMALL_TURN = 1e-4


def wrap_angle(angle: npt.ArrayLike) -> FloatArray | float:
    """Wrap an angle (or an array of angles) to the interval (-pi, pi] [rad]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def _arc_coefficients(phi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Return (sin(phi)/phi, (1 - cos(phi))/phi), continuous at phi = 0."""
    phi = np.asarray(phi, dtype=float)
    small = np.abs(phi) < _SMALL_TURN
    safe = np.where(small, 1.0, phi)
    phi2 = phi * phi
    a = np.where(small, 1.0 - phi2 / 6.0 + phi2 * phi2 / 120.0, np.sin(safe) / safe)
    b = np.where(small, phi / 2.0 - phi * phi2 / 24.0, (1.0 - np.cos(safe)) / safe)
    return a, b


def step_exact(state: npt.ArrayLike, v: npt.ArrayLike, omega: npt.ArrayLike,
               dt: npt.ArrayLike) -> FloatArray:
    """Advance the unicycle of eq. (1) by ``dt`` at constant ``u = (v, omega)``.

    Closed-form arc::

        x(dt) = x + v dt [cos(theta) A - sin(theta) B]
        y(dt) = y + v dt [sin(theta) A + cos(theta) B]
        theta(dt) = theta + omega dt

    with ``phi = omega dt``, ``A = sin(phi)/phi`` and ``B = (1 - cos(phi))/phi`` (the straight
    line limit ``A = 1, B = 0`` is taken smoothly for small ``phi``). The heading is not
    wrapped, so headings stay continuous along a roll-out.

    Parameters
    ----------
    state : array_like, shape (..., 3)
        ``[x, y, theta]`` [m, m, rad].
    v, omega, dt : array_like, broadcastable to ``state[..., 0]``
        Linear velocity [m/s], angular velocity [rad/s], step [s] (``dt`` may be 0).

    Returns
    -------
    ndarray, shape (..., 3)
        The state after the step.
    """
    state = np.asarray(state, dtype=float)
    x, y, theta = state[..., 0], state[..., 1], state[..., 2]
    v = np.asarray(v, dtype=float)
    dt = np.asarray(dt, dtype=float)
    phi = np.asarray(omega, dtype=float) * dt
    a, b = _arc_coefficients(phi)
    c, s = np.cos(theta), np.sin(theta)
    dist = v * dt
    out = np.empty(np.broadcast(x, dist, phi).shape + (3,))
    out[..., 0] = x + dist * (c * a - s * b)
    out[..., 1] = y + dist * (s * a + c * b)
    out[..., 2] = theta + phi
    return out


def step_exact_scalar(x: float, y: float, theta: float, v: float, omega: float,
                      dt: float) -> tuple[float, float, float]:
    """Advance one unicycle of eq. (1) by ``dt``, as :func:`step_exact`, in plain floats.

    The fast path for per-step use (the simulator's physics step), where numpy's per-call
    overhead dominates: the same closed-form arc with the same operations in the same order,
    so it equals :func:`step_exact` to the last bit wherever ``math.sin``/``math.cos`` equal
    numpy's (within round-off elsewhere).

    Returns
    -------
    tuple of float
        ``(x, y, theta)`` after the step [m, m, rad] (heading not wrapped).
    """
    phi = omega * dt
    if abs(phi) < _SMALL_TURN:
        phi2 = phi * phi
        a = 1.0 - phi2 / 6.0 + phi2 * phi2 / 120.0
        b = phi / 2.0 - phi * phi2 / 24.0
    else:
        a = math.sin(phi) / phi
        b = (1.0 - math.cos(phi)) / phi
    c, s = math.cos(theta), math.sin(theta)
    dist = v * dt
    return x + dist * (c * a - s * b), y + dist * (s * a + c * b), theta + phi


def rollout(state0: npt.ArrayLike, controls: npt.ArrayLike, dt: npt.ArrayLike) -> FloatArray:
    """Roll piecewise-constant controls out through the exact unicycle from ``state0``.

    Parameters
    ----------
    state0 : array_like, shape (3,)
        Initial state ``[x, y, theta]``.
    controls : array_like, shape (N, 2)
        ``(v_k, omega_k)`` held on interval k.
    dt : float or array_like, shape (N,)
        Interval lengths [s].

    Returns
    -------
    ndarray, shape (N + 1, 3)
        The states at the interval ends, ``states[0] = state0``.
    """
    controls = np.asarray(controls, dtype=float).reshape(-1, 2)
    n = controls.shape[0]
    dts = np.broadcast_to(np.asarray(dt, dtype=float), (n,))
    states = np.empty((n + 1, 3))
    states[0] = np.asarray(state0, dtype=float)
    # Headings first (a cumulative sum), then the positions, vectorised over intervals.
    states[1:, 2] = states[0, 2] + np.cumsum(controls[:, 1] * dts)
    a, b = _arc_coefficients(controls[:, 1] * dts)
    theta = states[:-1, 2]
    dist = controls[:, 0] * dts
    c, s = np.cos(theta), np.sin(theta)
    states[1:, 0] = states[0, 0] + np.cumsum(dist * (c * a - s * b))
    states[1:, 1] = states[0, 1] + np.cumsum(dist * (s * a + c * b))
    return states


@dataclasses.dataclass(frozen=True)
class ActuatorLimits:
    """The admissible input set U_c of eq. (6): a box in (v, omega).

    The paper asks |v_min| < v_max and |omega_min| < omega_max; only ``min < max`` is needed
    for a box and is what is enforced, so reversing robots with symmetric limits are allowed.
    """

    v_min: float = -0.2
    v_max: float = 1.0
    omega_min: float = -1.5
    omega_max: float = 1.5

    def __post_init__(self) -> None:
        for name in ('v_min', 'v_max', 'omega_min', 'omega_max'):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f'ActuatorLimits.{name} must be finite, got {value!r}')
        if not self.v_min < self.v_max:
            raise ValueError(
                f'ActuatorLimits: v_min ({self.v_min}) must be below v_max ({self.v_max})')
        if not self.omega_min < self.omega_max:
            raise ValueError(f'ActuatorLimits: omega_min ({self.omega_min}) must be below '
                             f'omega_max ({self.omega_max})')

    @property
    def lower(self) -> FloatArray:
        """Lower corner ``[v_min, omega_min]`` of U_c."""
        return np.array([self.v_min, self.omega_min])

    @property
    def upper(self) -> FloatArray:
        """Upper corner ``[v_max, omega_max]`` of U_c."""
        return np.array([self.v_max, self.omega_max])

    def clip(self, u: npt.ArrayLike) -> FloatArray:
        """Project ``u = (v, omega)`` (shape (..., 2)) onto U_c of eq. (6)."""
        return np.clip(np.asarray(u, dtype=float), self.lower, self.upper)

    def contains(self, u: npt.ArrayLike, tol: float = 0.0) -> bool:
        """Tell whether every ``u`` (shape (..., 2)) lies in U_c, to within ``tol``."""
        u = np.asarray(u, dtype=float)
        return bool(np.all(u >= self.lower - tol) and np.all(u <= self.upper + tol))


@dataclasses.dataclass(frozen=True)
class CircleObstacle:
    """A circular obstacle of eq. (9): centre ``(x, y)`` [m] and radius ``radius`` (R) [m].

    ``(vx, vy)`` [m/s] is the centre's constant velocity (0: a still obstacle); ``(x, y)`` is
    the centre at the time the obstacle was given (a message's stamp; reference time 0 in a
    scenario file).
    """

    x: float
    y: float
    radius: float
    vx: float = 0.0
    vy: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x) and math.isfinite(self.y)):
            raise ValueError(f'obstacle centre must be finite, got ({self.x}, {self.y})')
        if not (math.isfinite(self.radius) and self.radius > 0.0):
            raise ValueError(f'obstacle radius must be positive, got {self.radius}')
        if not (math.isfinite(self.vx) and math.isfinite(self.vy)):
            raise ValueError(f'obstacle velocity must be finite, got ({self.vx}, {self.vy})')


def obstacle_array(obstacles: Iterable[CircleObstacle]) -> FloatArray:
    """Stack obstacles into an array of shape (M, 3) with rows ``[x, y, R]``."""
    rows = [(o.x, o.y, o.radius) for o in obstacles]
    return np.array(rows, dtype=float).reshape(-1, 3)


def clearance(positions: npt.ArrayLike, obstacles: Sequence[CircleObstacle] | FloatArray,
              inflation: float = 0.0) -> FloatArray:
    """Signed clearance of points from circular obstacles, inflated by ``inflation``.

    ``clearance = |p - c| - (R + inflation)`` for the nearest obstacle; with
    ``inflation = r + epsilon`` a non-negative value is eq. (9), and with ``inflation = r`` it
    is the gap between the robot disc and the obstacle (negative means collision).

    Parameters
    ----------
    positions : array_like, shape (..., 2)
    obstacles : sequence of CircleObstacle, or array of shape (M, 3)
    inflation : float

    Returns
    -------
    ndarray, shape (...)
        ``+inf`` where there are no obstacles.
    """
    p = np.asarray(positions, dtype=float)
    obs = obstacles if isinstance(obstacles, np.ndarray) else obstacle_array(obstacles)
    if obs.shape[0] == 0:
        return np.full(p.shape[:-1], np.inf)
    d = np.hypot(p[..., None, 0] - obs[:, 0], p[..., None, 1] - obs[:, 1])
    return np.min(d - (obs[:, 2] + inflation), axis=-1)


@dataclasses.dataclass(frozen=True)
class TimedTrajectory:
    """A timed unicycle trajectory: states at nodes, controls held on the intervals.

    ``states[k]`` is the state at ``t[k]``; ``controls[k] = (v_k, omega_k)`` holds on
    ``[t[k], t[k+1])``. Between nodes the trajectory is the exact arc of eq. (1) from
    ``states[k]``, so sampling is consistent with the unicycle (and exact for a roll-out).

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
        Strictly increasing node times [s].
    states : ndarray, shape (N + 1, 3)
        ``[x, y, theta]`` at the nodes.
    controls : ndarray, shape (N, 2)
        ``(v, omega)`` on each interval.
    """

    t: FloatArray
    states: FloatArray
    controls: FloatArray
    # Plain-float copies, set by __post_init__ (see there).
    _t_list: list[float] = dataclasses.field(init=False, repr=False, compare=False)
    _state_rows: list[tuple[float, float, float]] = dataclasses.field(
        init=False, repr=False, compare=False)
    _control_rows: list[tuple[float, float]] = dataclasses.field(
        init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        states = np.asarray(self.states, dtype=float)
        controls = np.asarray(self.controls, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f'TimedTrajectory needs at least 2 node times, got shape {t.shape}')
        if states.shape != (t.size, 3):
            raise ValueError(f'TimedTrajectory.states must have shape ({t.size}, 3), '
                             f'got {states.shape}')
        if controls.shape != (t.size - 1, 2):
            raise ValueError(f'TimedTrajectory.controls must have shape ({t.size - 1}, 2), '
                             f'got {controls.shape}')
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(states))
                and np.all(np.isfinite(controls))):
            raise ValueError('TimedTrajectory contains NaN or infinite values')
        if np.any(np.diff(t) <= 0.0):
            raise ValueError('TimedTrajectory.t must be strictly increasing')
        object.__setattr__(self, 't', t)
        object.__setattr__(self, 'states', states)
        object.__setattr__(self, 'controls', controls)
        # Plain-float copies for the per-tick scalar path (sample_scalar): indexing numpy
        # arrays element by element costs more than the arithmetic itself.
        object.__setattr__(self, '_t_list', t.tolist())
        object.__setattr__(self, '_state_rows', [tuple(r) for r in states.tolist()])
        object.__setattr__(self, '_control_rows', [tuple(r) for r in controls.tolist()])

    @classmethod
    def from_rollout(cls, t: npt.ArrayLike, state0: npt.ArrayLike,
                     controls: npt.ArrayLike) -> 'TimedTrajectory':
        """Build the trajectory that rolls ``controls`` out exactly from ``state0``."""
        t = np.asarray(t, dtype=float)
        return cls(t, rollout(state0, controls, np.diff(t)), np.asarray(controls, dtype=float))

    @property
    def duration(self) -> float:
        """Length of the trajectory in time, ``t[-1] - t[0]`` [s]."""
        return float(self.t[-1] - self.t[0])

    def interval(self, time: npt.ArrayLike) -> npt.NDArray[np.intp]:
        """Index k of the interval ``[t[k], t[k+1])`` holding ``time`` (clamped to 0..N-1)."""
        k = np.searchsorted(self.t, np.asarray(time, dtype=float), side='right') - 1
        return np.clip(k, 0, self.t.size - 2)

    def sample(self, time: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """State and control at ``time`` (scalar or array), consistent with eq. (1).

        Inside ``[t[0], t[-1]]`` the state is the exact arc from the node before ``time``
        under that interval's control. Before ``t[0]`` the first state is returned; after
        ``t[-1]`` the last state, with zero control (the trajectory has ended).

        Returns
        -------
        state : ndarray, shape (..., 3)
        control : ndarray, shape (..., 2)
        """
        time = np.asarray(time, dtype=float)
        k = self.interval(time)
        tau = np.clip(time, self.t[0], self.t[-1]) - self.t[k]
        control = self.controls[k]
        state = step_exact(self.states[k], control[..., 0], control[..., 1], tau)
        ended = time >= self.t[-1]
        if np.any(ended):
            state = np.where(ended[..., None], self.states[-1], state)
            control = np.where(ended[..., None], 0.0, control)
        return state, control

    def sample_scalar(self, time: float) -> tuple[tuple[float, float, float],
                                                  tuple[float, float]]:
        """Sample at one scalar ``time``, as :meth:`sample`, in plain floats (the fast path).

        Same semantics as :meth:`sample` (exact arc of eq. 1 inside an interval; first state
        before ``t[0]``; last state and zero control from ``t[-1]`` on), for per-tick use
        where numpy's per-call overhead dominates.

        Returns
        -------
        state : tuple (x, y, theta)
        control : tuple (v, omega)
        """
        t = self._t_list
        if time >= t[-1]:
            return self._state_rows[-1], (0.0, 0.0)
        k = min(max(bisect.bisect_right(t, time) - 1, 0), len(t) - 2)
        tau = max(time, t[0]) - t[k]
        x, y, theta = self._state_rows[k]
        v, omega = self._control_rows[k]
        return step_exact_scalar(x, y, theta, v, omega, tau), (v, omega)

    def dense(self, samples_per_interval: int = 20) -> tuple[FloatArray, FloatArray]:
        """Resample densely along the exact arcs: ``(times, states)`` with shapes (M,), (M, 3)."""
        if samples_per_interval < 1:
            raise ValueError('samples_per_interval must be at least 1')
        frac = np.arange(samples_per_interval) / samples_per_interval
        dt = np.diff(self.t)
        tau = dt[:, None] * frac[None, :]
        states = step_exact(self.states[:-1, None, :], self.controls[:, None, 0],
                            self.controls[:, None, 1], tau)
        times = np.concatenate([(self.t[:-1, None] + tau).ravel(), self.t[-1:]])
        return times, np.concatenate([states.reshape(-1, 3), self.states[-1:]])
