"""Goal poses (RViz's "2D Goal Pose", Foxglove, ``goal.py``) as references of eq. (7), no ROS.

A goal is a pose ``(x_g, y_g, theta_g)`` in the planner's frame. What the planner does with it
(issue 24 item 2):

- :func:`yaw_from_quaternion` reads the goal's heading; a non-unit quaternion is normalised
  with a warning, a zero or non-finite one is refused (:class:`GoalError`, reason
  ``goal_orientation``);
- :func:`check_goal_clear` refuses a goal whose robot disc overlaps an obstacle (``|p_g - c_j|
  < R_j + r``, the obstacle itself, not the margin epsilon of eq. (9)), naming the obstacle;
- :func:`goal_reference` builds the reference zeta_d of eq. (7) from the robot's position to
  the goal: a straight line at ``speed`` (heading along it from the start: the plan starts
  from the robot's own heading, eq. 10, and turns onto it while moving; a turn in place
  first made the robot lag its plan where the line began, which the controller reports as
  a stall), a turn in place to the goal's heading, a hold. It is feasible (Assumption 1:
  ``x_d' = v_d cos theta_d`` on every segment, ``|omega_d|`` = ``rate`` within (6)); the
  SLSQP problem (7)-(10) bends it round the obstacles. Problem (7)-(10) has no terminal
  constraint: the heading term of (7) pulls towards the goal's heading, and arrival is judged
  on position (:func:`arrived`, optionally on heading). On the running reference clock (a
  replan) the reference holds the start state until ``start_time``, the expected switch
  time;
- :func:`goal_start` is the state a replan for a goal starts from: the robot, predicted to the
  switch time under the plan in force (:func:`wmr_planner.replanning.predict`), its heading on
  the plan's branch;
- :func:`goal_config` is the planner configuration for a goal's reference: its horizon is the
  reference's duration, on a grid of ``goal_step``, from the start state;
- :meth:`GoalTracker.unfinished` tells a plan for the goal that has ended (and settled for
  :data:`RETRY_AFTER`) with the robot not at the goal: a stall's replan, a plan the solver
  left short (its iteration or time limit), a back-off. The planner then plans the goal
  again from where the robot is (reason ``goal_retry``), at most ``max_recoveries`` times
  per goal, then says FAILED (reason ``goal_not_reached``): a goal is reached or refused,
  never silently dropped.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import PlanningError
from .reference import SampledReference
from .replanning import Odometry, Plan, predict

FloatArray = npt.NDArray[np.float64]

#: A quaternion whose norm differs from 1 by more than this is normalised with a warning.
QUATERNION_TOLERANCE = 1e-3
#: Time the goal's reference holds the goal pose at its end [s] (the plan settles there).
GOAL_HOLD = 1.0
#: Fraction of the turn-rate bound of eq. (6) that the goal's reference turns in place at.
TURN_FRACTION = 0.5
#: A plan for the goal that ended this long ago [s] with the robot not at the goal is
#: followed by another from the robot (the controller has had the plan's own hold, GOAL_HOLD,
#: and this much more to settle on its end).
RETRY_AFTER = 1.0
#: Shorter moves or turns than these are left out of the reference [m], [rad].
_SMALL = 1e-6


class GoalError(PlanningError):
    """A goal the planner refuses; ``reason`` is the PlannerStatus reason key."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclasses.dataclass(frozen=True)
class Goal:
    """A goal pose in the planner's frame: ``x, y`` [m], ``yaw`` [rad]."""

    x: float
    y: float
    yaw: float

    @property
    def position(self) -> FloatArray:
        """``[x, y]``."""
        return np.array([self.x, self.y])


def yaw_from_quaternion(qx: float, qy: float, qz: float, qw: float
                        ) -> tuple[float, str | None]:
    """Return the heading of an orientation quaternion and a warning (None: none).

    The yaw of the normalised quaternion (rotation about z; roll and pitch are ignored, as
    in a plane). A quaternion whose norm differs from 1 by more than
    :data:`QUATERNION_TOLERANCE` is normalised and the warning says so.

    Raises
    ------
    GoalError
        (reason ``goal_orientation``) for a zero or non-finite quaternion.
    """
    q = np.array([qx, qy, qz, qw], dtype=float)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or norm < 1e-9:
        raise GoalError('goal_orientation', f'goal orientation (x, y, z, w) = '
                        f'({qx!r}, {qy!r}, {qz!r}, {qw!r}) is not a rotation (zero or '
                        'non-finite quaternion)')
    warning = None
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        warning = (f'goal orientation quaternion has norm {norm:.6g}, not 1: normalised')
    x, y, z, w = q / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)), warning


def check_goal_clear(goal: Goal, rows: npt.ArrayLike, robot_radius: float) -> None:
    """Refuse a goal where the robot's disc overlaps an obstacle (``|p_g - c_j| < R_j + r``).

    ``rows``: obstacles ``[x, y, R, ...]`` where they are now.

    Raises
    ------
    GoalError
        (reason ``goal_in_obstacle``) naming the first obstacle overlapped, or
        ``goal_invalid`` for a non-finite goal.
    """
    if not all(math.isfinite(v) for v in (goal.x, goal.y, goal.yaw)):
        raise GoalError('goal_invalid', f'goal ({goal.x!r}, {goal.y!r}, {goal.yaw!r}) is not '
                        'finite')
    arr = np.asarray(rows, dtype=float)
    if arr.size == 0:
        return
    arr = arr.reshape(-1, arr.shape[-1])
    gaps = np.hypot(arr[:, 0] - goal.x, arr[:, 1] - goal.y) - (arr[:, 2] + robot_radius)
    inside = np.flatnonzero(gaps < 0.0)
    if inside.size:
        j = int(inside[0])
        raise GoalError('goal_in_obstacle', f'goal ({goal.x:.3f}, {goal.y:.3f}) is inside '
                        f'obstacle {j} at ({arr[j, 0]:.3f}, {arr[j, 1]:.3f}) with radius '
                        f'{arr[j, 2]:g} m (R + r = {arr[j, 2] + robot_radius:g} m, '
                        f'{-gaps[j]:.3f} m too close)')


def turn_rate(limits: Any, fraction: float = TURN_FRACTION) -> float:
    """Turn rate of the goal's reference [rad/s]: ``fraction`` of the smaller bound of (6)."""
    bounds = [b for b in (abs(limits.omega_min), abs(limits.omega_max)) if b > 0.0]
    return fraction * min(bounds)


def goal_reference(start: npt.ArrayLike, goal: Goal, speed: float, rate: float,
                   start_time: float = 0.0, hold: float = GOAL_HOLD) -> SampledReference:
    """Return the reference from ``start`` ``[x, y, theta]`` to ``goal`` (module docstring).

    Parameters
    ----------
    start : array_like, shape (3,)
        The state the plan starts from; its heading's branch is kept (eq. 7 compares
        unwrapped headings); the reference's heading is the line's.
    goal : Goal
    speed : float
        Speed along the line [m/s], positive.
    rate : float
        Turn rate in place [rad/s], positive (within the bounds of eq. 6).
    start_time : float
        Reference time at which the reference leaves ``start`` [s]; before it, ``start``
        is held (zero controls).
    hold : float
        Time the goal pose is held at the end [s], positive.

    Raises
    ------
    PlanningError
        For a non-finite start or goal, or a non-positive speed, rate or hold.
    """
    s = np.asarray(start, dtype=float).reshape(-1)
    if s.shape != (3,) or not np.all(np.isfinite(s)):
        raise PlanningError(f'goal reference: start must be 3 finite values, got {start!r}')
    for name, value in (('speed', speed), ('turn rate', rate), ('hold', hold)):
        if not (math.isfinite(value) and value > 0.0):
            raise PlanningError(f'goal reference: {name} must be positive, got {value!r}')
    if not (math.isfinite(start_time) and start_time >= 0.0):
        raise PlanningError(f'goal reference: start_time must be >= 0, got {start_time!r}')
    delta = goal.position - s[:2]
    distance = float(np.hypot(*delta))
    heading = float(s[2])
    if distance > _SMALL:  # along the line from the start, on the start heading's branch
        heading += math.remainder(math.atan2(delta[1], delta[0]) - heading, 2.0 * math.pi)
    times, points, headings = [0.0], [s[:2]], [heading]

    def add(duration: float, point: FloatArray, heading: float) -> None:
        times.append(times[-1] + duration)
        points.append(point)
        headings.append(heading)

    if start_time > 0.0:
        add(start_time, s[:2], heading)
    if distance > _SMALL:
        add(distance / speed, goal.position, heading)
    turn = math.remainder(goal.yaw - heading, 2.0 * math.pi)
    if abs(turn) > _SMALL:
        heading += turn
        add(abs(turn) / rate, goal.position, heading)
    add(hold, goal.position, heading)
    return SampledReference(times, np.array(points), np.array(headings))


def goal_start(plan: Plan | None, origin_ns: int | None, now_ns: int, odometry: Odometry,
               lead: float) -> tuple[FloatArray, float]:
    """State a goal's plan starts from and its reference time ``(state, t_start)``.

    Without a plan in force (a first plan): the robot's odometry pose at reference time 0.
    With one (a replan): the robot predicted to the expected switch time ``now + lead``
    under the plan in force (zero controls after its end), heading on the plan's branch.
    """
    pose = np.asarray(odometry.pose, dtype=float).copy()
    if plan is None or origin_ns is None:
        return pose, 0.0
    now = (now_ns - origin_ns) * 1e-9
    t_start = max(0.0, now + lead)
    current = plan.trajectory
    state = predict(pose, (odometry.stamp_ns - origin_ns) * 1e-9, t_start, current)
    planned = current.sample(min(t_start, float(current.t[-1])))[0]
    state[2] = planned[2] + math.remainder(state[2] - planned[2], 2.0 * math.pi)
    return state, t_start


def goal_config(config: Any, reference: SampledReference, start: npt.ArrayLike,
                step: float) -> Any:
    """``config`` for planning a goal's reference: horizon its duration, grid ``step`` [s]."""
    nodes = max(2, int(round(reference.duration / step)))
    return dataclasses.replace(config, horizon=None, nodes=nodes, window=None,
                               initial_pose=np.asarray(start, dtype=float))


def arrived(pose: npt.ArrayLike, goal: Goal, tolerance_xy: float,
            tolerance_yaw: float = 0.0) -> bool:
    """Whether ``pose`` ``[x, y, theta]`` is within ``tolerance_xy`` [m] of the goal.

    And within ``tolerance_yaw`` [rad] of its heading when that is positive (0: position
    only).
    """
    p = np.asarray(pose, dtype=float)
    if not np.all(np.isfinite(p)):
        return False
    if math.hypot(p[0] - goal.x, p[1] - goal.y) > tolerance_xy:
        return False
    return tolerance_yaw <= 0.0 or abs(math.remainder(p[2] - goal.yaw,
                                                      2.0 * math.pi)) <= tolerance_yaw


class GoalTracker:
    """The goal in force: new (to plan), reached (ARRIVED sent once), replaced by the next.

    ``retries`` counts the plans made for it again after one ended short of it
    (:meth:`unfinished`, :meth:`retry`).
    """

    def __init__(self) -> None:
        self.goal: Goal | None = None
        self.new = False
        self.reached = False
        self.count = 0
        self.retries = 0

    def set(self, goal: Goal) -> None:
        """Take a new goal (it replaces the one in force)."""
        self.goal, self.new, self.reached = goal, True, False
        self.count += 1
        self.retries = 0

    def retry(self) -> None:
        """Plan the goal in force again (from the robot), counting it."""
        if self.goal is not None:
            self.new = True
            self.retries += 1

    def unfinished(self, pose: npt.ArrayLike, plan_end: float, now: float | None,
                   tolerance_xy: float, tolerance_yaw: float = 0.0,
                   settle: float = RETRY_AFTER) -> bool:
        """Whether the plan for the goal ended with the robot short of the goal.

        ``plan_end``: the reference time at which the plan in force ends; ``now``: the
        reference time (None: no clock yet). True when a planned, unreached goal's plan ended
        more than ``settle`` s ago and ``pose`` is not within the tolerances (:func:`arrived`).
        """
        if self.goal is None or self.new or self.reached or now is None:
            return False
        return now > plan_end + settle and not arrived(pose, self.goal, tolerance_xy,
                                                       tolerance_yaw)

    def take_new(self) -> Goal | None:
        """Return the goal when it still has to be planned (once), else None."""
        if not self.new:
            return None
        self.new = False
        return self.goal

    def clear(self) -> None:
        """Forget the goal (another reference replaced it)."""
        self.goal, self.new, self.reached = None, False, False

    def check(self, pose: npt.ArrayLike, tolerance_xy: float,
              tolerance_yaw: float = 0.0) -> bool:
        """Return True once, at the first pose within tolerance of a planned goal."""
        if self.goal is None or self.new or self.reached:
            return False
        self.reached = arrived(pose, self.goal, tolerance_xy, tolerance_yaw)
        return self.reached
