"""Recovery when no plan exists from where the robot is (issue 22 item 4), without ROS.

Like the BackUp behaviour of Nav2's behaviour server: when a replan fails (the solver finds no
path that keeps (9), or the robot overlaps an obstacle), the robot backs off a short distance
along the *escape direction* and the planner tries again from there; after a bounded number
of tries it reports failure instead (:class:`RecoveryTracker`).

- The escape direction (:func:`escape_direction`) points away from the obstacles near the
  robot: the sum of the unit vectors from their centres to the robot, each weighted by the
  inverse of its clearance ``|p - o_j| - R_j - r`` (the nearest dominates); when they cancel
  (midway between two), along the gap: perpendicular to the nearest, on the robot's heading's
  side.
- The back-off (:func:`backoff_trajectory`) is a short trajectory of the unicycle (8) with
  controls in the box U_c of (6): forward when the robot faces the escape direction, in
  reverse (within ``v_min``) when it faces the obstacle, steering its driving axis onto the
  direction (``omega = k wrap(phi - theta)``, clipped), the speed scaled by ``cos`` of the
  heading error (so it turns before it drives off). The direction and the driving sense are
  chosen once for the whole back-off (no sign flip on the way). It is the exact roll-out of
  its controls (Lemma 1, as every plan) and is accepted only when the robot's clearance to
  every obstacle, checked densely along it, never drops below the clearance at its start;
  else the other driving sense is tried, else there is no back-off
  (:class:`~wmr_planner.errors.PlanningError`).
- :func:`recovery_result` wraps it as a :class:`~wmr_planner.result.PlanResult` so that it
  is published like any plan (it tracks itself: its reference is the back-off).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import ActuatorLimits, step_exact, TimedTrajectory, wrap_angle

from .errors import PlanningError
from .result import PlanResult

FloatArray = npt.NDArray[np.float64]

#: How far a recovery backs off [m] (Nav2's BackUp default is 0.15 m too).
BACKOFF_DISTANCE = 0.15
#: Its speed [m/s] (at most ``v_max`` forward, ``|v_min|`` in reverse).
BACKOFF_SPEED = 0.1
#: Grid step of the back-off trajectory [s].
BACKOFF_STEP = 0.1
#: Steering gain of the back-off [1/s].
BACKOFF_GAIN = 2.0
#: Longest back-off [s] (turning included).
BACKOFF_MAX_TIME = 6.0
#: Recoveries tried before the planner reports failure.
MAX_RECOVERIES = 3
#: Obstacles within this of the nearest one's clearance [m] pull the escape direction too.
ESCAPE_REACH = 0.3


def clearances(position: npt.ArrayLike, rows: npt.ArrayLike, robot_radius: float) -> FloatArray:
    """``|p - o_j| - R_j - r`` of a position (2,) or positions (K, 2), shape (M,) or (K, M)."""
    p = np.asarray(position, dtype=float)
    obs = np.asarray(rows, dtype=float).reshape(-1, np.asarray(rows).shape[-1]
                                                if np.size(rows) else 3)
    d = np.hypot(p[..., None, 0] - obs[:, 0], p[..., None, 1] - obs[:, 1])
    return np.asarray(d - obs[:, 2] - robot_radius)


def escape_direction(position: npt.ArrayLike, rows: npt.ArrayLike, robot_radius: float,
                     reach: float = ESCAPE_REACH) -> FloatArray | None:
    """Return a unit vector (2,) away from the obstacles near ``position`` (module docs).

    ``position``: ``[x, y]`` or ``[x, y, theta]`` (the heading picks the way along a gap);
    ``rows``: obstacles ``[x, y, R, ...]``; None when there are none.
    """
    obs = np.asarray(rows, dtype=float)
    if obs.size == 0:
        return None
    obs = obs.reshape(-1, obs.shape[-1])
    p = np.asarray(position, dtype=float)[:2]
    c = clearances(p, obs, robot_radius)
    offsets = p - obs[:, :2]
    norms = np.hypot(offsets[:, 0], offsets[:, 1])
    units = offsets / np.where(norms > 1e-12, norms, 1.0)[:, None]
    near = c <= np.min(c) + reach
    weights = np.where(near, 1.0 / np.maximum(c, 1e-3), 0.0)
    total = weights @ units
    size = math.hypot(total[0], total[1])
    if size < 1e-6:  # they cancel: along the gap, on the heading's side
        heading = float(np.asarray(position, dtype=float).ravel()[2]) \
            if np.size(position) >= 3 else 0.0
        forward = np.array([math.cos(heading), math.sin(heading)])
        nearest = units[int(np.argmin(c))]
        if norms[int(np.argmin(c))] <= 1e-12:
            return forward
        total = np.array([-nearest[1], nearest[0]])
        total, size = (total if total @ forward >= 0.0 else -total), 1.0
    return np.asarray(total / size)


def _drive(state: FloatArray, phi: float, sense: int, limits: ActuatorLimits, distance: float,
           speed: float, step: float, gain: float, max_time: float) -> TimedTrajectory:
    """Steer the driving axis (``sense`` +1 forward, -1 reverse) onto ``phi``, drive off."""
    target = phi if sense > 0 else phi + math.pi
    top = min(speed, limits.v_max) if sense > 0 else min(speed, -limits.v_min)
    x = np.asarray(state, dtype=float).copy()
    controls = []
    travelled = 0.0
    for _ in range(max(1, int(math.ceil(max_time / step)))):
        error = float(wrap_angle(target - x[2]))
        omega = min(max(gain * error, limits.omega_min), limits.omega_max)
        v = sense * top * max(math.cos(error), 0.0)
        v = min(max(v, limits.v_min), limits.v_max)
        controls.append((v, omega))
        x = step_exact(x, v, omega, step)
        travelled += abs(v) * step
        if travelled >= distance:
            break
    t = step * np.arange(len(controls) + 1)
    return TimedTrajectory.from_rollout(t, state, np.array(controls, dtype=float))


def backoff_trajectory(state: npt.ArrayLike, rows: npt.ArrayLike, robot_radius: float,
                       limits: ActuatorLimits, distance: float = BACKOFF_DISTANCE,
                       speed: float = BACKOFF_SPEED, step: float = BACKOFF_STEP,
                       gain: float = BACKOFF_GAIN,
                       max_time: float = BACKOFF_MAX_TIME) -> TimedTrajectory:
    """Back off from the obstacles along the escape direction (module docstring).

    Parameters
    ----------
    state : array_like, shape (3,)
        Where the robot is ``[x, y, theta]``.
    rows : array_like, shape (M, >= 3)
        Obstacles ``[x, y, R, ...]`` (centres now; a back-off is short: their motion is not
        followed).
    robot_radius : float
        r [m].
    limits : ActuatorLimits
        The box U_c of (6): reversing only when ``v_min < 0``.

    Returns
    -------
    TimedTrajectory
        Times from 0; its controls in U_c; its roll-out exact.

    Raises
    ------
    PlanningError
        When there is no obstacle to back off from, or neither driving sense keeps the
        clearance from falling below the start's.
    """
    x0 = np.asarray(state, dtype=float).ravel()
    if x0.shape != (3,) or not np.all(np.isfinite(x0)):
        raise PlanningError(f'back-off: the state must be 3 finite values, got {state!r}')
    direction = escape_direction(x0, rows, robot_radius)
    if direction is None:
        raise PlanningError('back-off: no obstacle to back off from')
    phi = math.atan2(direction[1], direction[0])
    facing = math.cos(phi - x0[2]) >= 0.0
    senses = [1, -1] if facing else [-1, 1]
    senses = [s for s in senses if (limits.v_max > 0.0 if s > 0 else limits.v_min < 0.0)]
    start = float(np.min(clearances(x0[:2], rows, robot_radius)))
    best: tuple[float, TimedTrajectory] | None = None
    for sense in senses:
        traj = _drive(x0, phi, sense, limits, distance, speed, step, gain, max_time)
        _, dense = traj.dense(20)
        along = np.min(clearances(dense[:, :2], rows, robot_radius), axis=1)
        if np.min(along) >= start - 1e-9 and along[-1] > start:
            return traj
        if best is None or along[-1] > best[0]:
            best = (float(along[-1]), traj)
    raise PlanningError(f'back-off: no driving sense moves away from the obstacles (clearance '
                        f'{start:.3f} m at ({x0[0]:.3f}, {x0[1]:.3f}); the best would end at '
                        f'{best[0] if best else math.nan:.3f} m)')


def recovery_result(traj: TimedTrajectory, rows: npt.ArrayLike, robot_radius: float,
                    margin: float, status: str) -> PlanResult:
    """Wrap a back-off as a :class:`PlanResult` (its own reference; cost 0; no solve).

    ``min_clearance`` is measured as for a plan, ``|p - o_j| - (R_j + r + epsilon)`` over its
    dense roll-out: negative while the robot is still inside the inflated discs.
    """
    obs = np.asarray(rows, dtype=float)
    if obs.size:
        _, dense = traj.dense(20)
        min_clearance = float(np.min(clearances(dense[:, :2], obs, robot_radius))) - margin
    else:
        min_clearance = math.inf
    return PlanResult(trajectory=traj, reference=traj, cost=0.0, success=True, converged=True,
                      status=status, iterations=0, total_iterations=0, solve_time=0.0,
                      final_solve_time=0.0, min_clearance=min_clearance, max_rollout_gap=0.0,
                      sides=(), candidates=(), active_constraints=0)


def physical_clearance(traj: TimedTrajectory, rows: npt.ArrayLike, t_rows: float,
                       t_from: float, robot_radius: float) -> float:
    """Smallest ``|p(t) - o_j(t)| - R_j - r`` of ``traj`` from ``t_from`` on [m] (inf: none).

    ``rows`` ``[x, y, R(, vx, vy)]`` with centres at time ``t_rows`` (times of ``traj``);
    used to tell whether the plan in force still keeps the robot off the obstacles.
    """
    obs = np.asarray(rows, dtype=float)
    if obs.size == 0 or t_from >= traj.t[-1]:
        return math.inf
    obs = obs.reshape(-1, obs.shape[-1])
    times, dense = traj.dense(10)
    keep = times >= t_from
    times, dense = times[keep], dense[keep]
    centres = np.repeat(obs[None, :, :2], times.size, axis=0)
    if obs.shape[1] >= 5:
        centres = centres + (times - t_rows)[:, None, None] * obs[None, :, 3:5]
    d = np.hypot(dense[:, None, 0] - centres[..., 0], dense[:, None, 1] - centres[..., 1])
    return float(np.min(d - obs[None, :, 2] - robot_radius))


@dataclasses.dataclass
class RecoveryTracker:
    """Counts recoveries since the last good plan (at most ``max_tries``, then failure).

    Attributes
    ----------
    tries : int
        Back-offs published since the last plan that was not a recovery.
    retry_at : float or None
        Reference time [s] at which the planner replans after the back-off in force (its
        end); None when no back-off is in force.
    """

    max_tries: int = MAX_RECOVERIES
    tries: int = 0
    retry_at: float | None = None

    def planned(self) -> None:
        """Take a plan that succeeded: the count starts again."""
        self.tries = 0
        self.retry_at = None

    def exhausted(self) -> bool:
        """Whether every recovery has been tried."""
        return self.tries >= self.max_tries

    def started(self, end_time: float) -> int:
        """Count a back-off ending at reference time ``end_time``; return its number."""
        self.tries += 1
        self.retry_at = end_time
        return self.tries

    def due(self, reference_time: float | None) -> bool:
        """Whether the back-off in force has ended (then the retry is taken: True once)."""
        if self.retry_at is None or reference_time is None or reference_time < self.retry_at:
            return False
        self.retry_at = None
        return True
