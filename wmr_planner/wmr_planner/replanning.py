"""Replanning from where the robot is, in reference time (issue 12), without ROS.

The reference clock starts with the first plan (reference time 0) and keeps running. A replan
takes effect at a *switch time* ``t_s`` (reference time): now plus the expected solve time.
It plans

- from the state at ``t_s`` (eq. 10 at the new initial state): the plan in force's state at
  ``t_s``, unless the robot, predicted to ``t_s`` under the plan's controls, is more than
  ``deviation`` (0.2 m) from it; then the robot's predicted state (:func:`switch_state`);
- over the rest of the reference from ``t_s``, at most ``window`` long
  (:class:`~wmr_planner.reference.ShiftedReference`), on the grid step of the first plan;
  a robot that lags the reference (a stall, a back-off) by more than it can catch up over
  the rest at ``CATCH_UP`` (0.8) of its top speed, and by more than ``RETIME_LAG`` (0.5 s),
  gets the rest re-timed from ``t_s - delay`` instead (:func:`retime_delay`: the least
  delay at which it catches up at that speed), so that the plan still ends at the
  reference's end, late by the delay, rather than short of it (a plan tracking a reference
  it cannot catch up ends where its horizon runs out);
- warm-started from the plan in force's controls shifted in time (:func:`shifted_seed`).

A plan whose horizon reaches the reference's end (a first plan over all of it, a replan whose
window reaches it) carries ``PlannerOptions.end_weight`` = :data:`END_WEIGHT`: when it ends
off a clear reference end it is solved again with that terminal weight
(:func:`wmr_planner.planning.solve`), so that it ends where the reference does.

:class:`Plan` is a plan in reference time: the planner's result (times from 0) and the
reference time of its first node.

Liveness (issue 22 item 4):

- a start inside an inflated obstacle (the safety filter lets the robot come closer than
  epsilon) is planned from, with (9) relaxed there and grown back to epsilon over
  ``start_relief_time`` (:mod:`wmr_planner.problem`); only a start that overlaps an obstacle
  is refused;
- when the plan in force's state at ``t_s`` is inside an inflated obstacle (a new obstacle on
  the plan), the robot's state is planned from instead: predicted to ``t_s``, or where it is
  when the prediction overlaps an obstacle (the filter brakes it there);
- a replan after a stall (``from_robot``) starts where the robot is (odometry), held to
  ``t_s``: a stalled robot does not follow the plan's controls; the controller stands still
  from its stall event until the replan takes effect (``stall_brake_time``), so the held
  state is where the plan starts (a robot left turning on the spot started 1.9 rad off the
  plan's heading: bench_unknown_world seed 371, 9.5 s late);
- when no plan exists, :meth:`ReplanSession.recover` backs the robot off
  (:mod:`wmr_planner.recovery`) before the next try.

Solve time on a simulated clock (lockstep, issue 23 item 2). A session made with
``solve_model`` (e.g. :func:`modelled_solve_time`: :data:`SOLVE_OVERHEAD` +
:data:`SOLVE_PER_ITERATION` x SLSQP iterations, the model of ``wmr_bringup.replan_loop``) times
each replan by the model instead of the clock: its cost enters the next switch leads (1.5 x
the recent costs, at least ``switch_lead``) and tells a missed switch time, and the solve has
no wall-clock deadline (only the iteration cap), so the same inputs at the same reference time
give the same plan, however loaded the machine is.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import step_exact, TimedTrajectory

from .errors import InfeasibleProblemError
from .problem import PlanningProblem
from .recovery import backoff_trajectory, physical_clearance, recovery_result
from .reference import Reference, ShiftedReference
from .result import PlanResult

FloatArray = npt.NDArray[np.float64]

#: A robot farther than this from the plan in force at the switch time is planned from [m].
DEVIATION = 0.2
#: SLSQP iterations per solve of a replan (at most).
REPLAN_MAXITER = 100
#: SLSQP's ftol in a replan (at least): its last iterations change the cost (7) by less
#: (measured: bench_planner.py --replan at N = 100: 1e-9 -> 1e-7 p50 CPU 44 -> 39 ms;
#: 1e-7 -> 1e-6 p50 / p95 33 / 59 -> 26-28 / 44-48 ms, costs at most 1.5e-6 relative higher).
REPLAN_FTOL = 1e-6
#: A replan may always take this long [s] (its time limit: 3 x its lead, at least this).
REPLAN_MIN_TIME = 1.0
#: Modelled cost of a solve on a simulated clock: a fixed part [s] ...
SOLVE_OVERHEAD = 0.010
#: ... plus this per SLSQP iteration of the whole plan, side search included [s] (the upper
#: bound of the measured CPU that ``wmr_bringup.replan_loop`` uses: 10 ms + 3 ms/iteration).
SOLVE_PER_ITERATION = 0.003
#: A robot that lags the reference by more than this at the switch time [s] gets a replan over
#: the rest of the reference re-timed from where it is (:func:`reference_lag`), not from the
#: switch time: the plan still ends at the reference's end (the goal), later by the lag.
RETIME_LAG = 0.5
#: The speed a lagging robot may catch up at, as a fraction of its top speed.
CATCH_UP = 0.8
#: How far back along the reference the robot's progress is looked for [s].
RETIME_SPAN = 10.0
#: Time step of that search [s].
RETIME_STEP = 0.05
#: Time over which (9) relaxed at a start inside an inflated obstacle grows back to epsilon
#: [s], for configurations without ``start_relief_time`` (0 there: refuse such starts).
START_RELIEF_TIME = 2.0
#: ``PlannerOptions.end_weight`` of a plan whose horizon reaches the reference's end (a first
#: plan over all of it, a replan whose window reaches it) [1/m^2]: such a plan that ends off
#: a clear reference end is solved again with this terminal weight (planning.END_GAP). On
#: bench_unknown_world's 500 worlds: arrivals 95.0% -> 97.2% (docs/benchmarks.md).
END_WEIGHT = 10.0
#: Why a replan is asked for, for the replans that start where the robot is (its odometry,
#: held to the switch time) rather than on the plan in force: a stall, a recovery's retry,
#: and a goal's retry after a plan that ended short of it. They win over other requests.
FROM_ROBOT = ('stall', 'recovery', 'goal_retry')


def _to_end(options: Any, reaches_end: bool) -> Any:
    """``options`` with the ``end_weight`` of a plan that reaches the reference's end or not.

    END_WEIGHT (0 turns it off) when it does, unless the options set one of their own; 0 when
    it does not (a window's end is not the goal).
    """
    weight = (options.end_weight or END_WEIGHT) if reaches_end else 0.0
    return options if weight == options.end_weight else dataclasses.replace(
        options, end_weight=weight)


def relief_time(config: Any) -> float | None:
    """``config.start_relief_time`` (START_RELIEF_TIME without one) as create() takes it."""
    value = getattr(config, 'start_relief_time', START_RELIEF_TIME)
    return float(value) if value and value > 0.0 else None


def modelled_solve_time(result: PlanResult) -> float:
    """Return the modelled cost of a solve [s] (deterministic).

    ``SOLVE_OVERHEAD + SOLVE_PER_ITERATION`` x its SLSQP iterations, side search included.
    """
    return SOLVE_OVERHEAD + SOLVE_PER_ITERATION * int(result.total_iterations)


def _relief_note(problem: PlanningProblem) -> tuple[str, ...]:
    if not problem.relieved:
        return ()
    c0 = problem.start_clearance()
    j = int(np.argmax(problem.start_relief))
    return (f'start {c0[j]:.3f} m from obstacle {j} (inside its margin {problem.margin:g} m): '
            f'eq. (9) relaxed there, back to the margin in {problem.relief_time:g} s',)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A published plan in reference time.

    Attributes
    ----------
    result : PlanResult
        The planner's output; its times start at 0.
    reference_time : float
        Reference time of its first node [s] (the switch time ``t_s``).
    """

    result: PlanResult
    reference_time: float

    @property
    def trajectory(self) -> TimedTrajectory:
        """The roll-out with its times in reference time."""
        traj = self.result.trajectory
        return TimedTrajectory(traj.t + self.reference_time, traj.states, traj.controls)

    @property
    def end_time(self) -> float:
        """Reference time of its last node [s]."""
        return self.reference_time + self.result.trajectory.duration


def predict(state: npt.ArrayLike, t_from: float, t_to: float,
            plan: TimedTrajectory | None) -> FloatArray:
    """Roll ``state`` at reference time ``t_from`` forward to ``t_to`` (eq. 1).

    Under the plan's controls on each of its intervals between the two times (what the
    controller feeds forward; zero after the plan's end or without a plan). ``t_to <=
    t_from`` returns ``state`` unchanged.
    """
    x = np.asarray(state, dtype=float).copy()
    if plan is None or t_to <= t_from:
        return x
    cuts = plan.t[(plan.t > t_from) & (plan.t < t_to)]
    times = np.concatenate([[t_from], cuts, [t_to]])
    for a, b in zip(times[:-1], times[1:]):
        _, u = plan.sample(0.5 * (a + b))
        x = step_exact(x, float(u[0]), float(u[1]), b - a)
    return x


def switch_state(plan: TimedTrajectory, t_switch: float,
                 robot: tuple[FloatArray, float] | None,
                 deviation: float = DEVIATION) -> tuple[FloatArray, str]:
    """State to plan from at reference time ``t_switch`` and where it came from.

    Parameters
    ----------
    plan : TimedTrajectory
        The plan in force, times in reference time.
    t_switch : float
        The switch time [s].
    robot : (state, time) or None
        The robot's last known state ``[x, y, theta]`` and its reference time; None when no
        odometry was received.
    deviation : float
        The robot is planned from when its predicted state is farther than this [m].

    Returns
    -------
    state : ndarray, shape (3,)
    source : str
        'plan' (the plan in force's state at ``t_switch``) or 'robot' (the robot's state
        predicted to ``t_switch``).
    """
    planned = plan.sample(t_switch)[0]
    if robot is None:
        return planned, 'plan'
    state, t_state = robot
    predicted = predict(state, t_state, t_switch, plan)
    if math.hypot(predicted[0] - planned[0], predicted[1] - planned[1]) > deviation:
        # Eq. (7) compares unwrapped headings: keep the plan's branch.
        predicted[2] = planned[2] + math.remainder(predicted[2] - planned[2], 2.0 * math.pi)
        return predicted, 'robot'
    return planned, 'plan'


def remaining_reference(reference: Reference, t_switch: float,
                        window: float | None) -> ShiftedReference:
    """Return the reference from ``t_switch`` on, at most ``window`` long (None: all of it)."""
    return ShiftedReference(reference, t_switch, window)


def reference_lag(reference: Reference, state: npt.ArrayLike, t_switch: float,
                  span: float = RETIME_SPAN, dt: float = RETIME_STEP) -> float:
    """Return how far the robot's progress lags reference time ``t_switch`` [s] (>= 0).

    The robot's progress is the reference time, within ``span`` before ``t_switch``, of the
    reference point nearest its position ``state[:2]`` (the latest of equally near ones, on
    a ``dt`` grid); the lag is ``t_switch`` minus it. A robot at or ahead of the reference
    lags by 0.
    """
    t_switch = min(float(t_switch), reference.duration)
    times = np.arange(t_switch, max(t_switch - span, 0.0) - 0.5 * dt, -dt)
    if times.size == 0:
        return 0.0
    points, _ = reference.sample(times)
    xy = np.asarray(state, dtype=float)[:2]
    k = int(np.argmin(np.hypot(points[:, 0] - xy[0], points[:, 1] - xy[1])))
    return float(t_switch - times[k])


def retime_delay(reference: Reference, state: npt.ArrayLike, t_switch: float, t_end: float,
                 v_max: float) -> float:
    """Return by how much a replan from ``state`` at ``t_switch`` re-times the reference [s].

    The least delay with which the robot, at ``CATCH_UP`` of its top speed ``v_max``, still
    ends the rest at the reference's end point at ``t_end`` plus the delay: it has
    ``t_end + delay - t_switch`` to cover the larger of the reference's length from its
    progress (:func:`reference_lag`) to ``t_end`` and its straight distance to the end point
    (after a back-off). At most the lag itself, or that straight-line need (capped at
    ``RETIME_SPAN``) when larger: a reference faster than ``CATCH_UP v_max`` is not caught up.
    0 when that is at most ``RETIME_LAG``; never before reference time 0.

    The re-timed rest starts ``lag - delay`` ahead of the robot, which catches up with it
    over the whole re-timed rest (before 2026-12-24 the catch-up was counted over
    ``t_end - t_switch`` only, so a robot lagging near the end was re-timed by all of its
    lag and never caught up: bench_unknown_world seeds 1 and 31, 5.0 and 7.5 s late).
    """
    behind = reference_lag(reference, state, t_switch)
    fast = CATCH_UP * max(float(v_max), 1e-3)
    end = reference.sample(np.array([t_end]))[0][0]
    xy = np.asarray(state, dtype=float)
    away = math.hypot(float(xy[0] - end[0]), float(xy[1] - end[1]))
    lag = max(behind, min(t_switch + away / fast - t_end, RETIME_SPAN))
    progress = max(t_switch - behind, 0.0)
    if t_end > progress:
        times = np.linspace(progress, t_end,
                            max(2, int(math.ceil((t_end - progress) / RETIME_STEP)) + 1))
        points = reference.sample(times)[0]
        path = float(np.sum(np.hypot(*np.diff(points[:, :2], axis=0).T)))
        lag = min(lag, t_switch + max(path, away) / fast - t_end)
    return min(lag, t_switch) if lag > RETIME_LAG else 0.0


def grid_nodes(duration: float, step: float) -> int:
    """Intervals of a grid of about ``step`` over ``duration`` (at least 2)."""
    return max(2, int(round(duration / step)))


def shifted_seed(plan: TimedTrajectory, t_switch: float,
                 problem: PlanningProblem) -> FloatArray:
    """Return the plan in force's controls on the new grid, shifted to start at ``t_switch``.

    On new interval k, the control of the plan at reference time ``t_switch + (t_k +
    t_{k+1}) / 2``; past the plan's end, the new reference's control (shape (N, 2)).
    """
    t = problem.grid.t
    mid = t_switch + 0.5 * (t[:-1] + t[1:])
    _, controls = plan.sample(mid)
    after = mid >= plan.t[-1]
    controls = np.where(after[:, None], problem.grid.controls, controls)
    return problem.limits.clip(controls)


@dataclasses.dataclass(frozen=True)
class Odometry:
    """The robot's last known state: pose ``[x, y, theta]`` and its time [ns, node clock]."""

    pose: FloatArray
    stamp_ns: int


@dataclasses.dataclass(frozen=True)
class OtherRobot:
    """Another robot's plan (issue 12 item 4): disc radius [m], node times, positions.

    Attributes
    ----------
    times_ns : ndarray of int64
        The reference times of its nodes [ns] (its trajectory's ``reference_time + t``).
    origin_ns : int or None
        Node time of its reference time 0 (its controller's ``t0``). None: a common start,
        the same as this robot's (robots of one run start together: the first plan of a
        robot whose controller has not started is timed on this robot's clock).
    """

    name: str
    radius: float
    times_ns: npt.NDArray[np.int64]
    positions: FloatArray
    origin_ns: int | None = None


@dataclasses.dataclass(frozen=True)
class World:
    """What a plan avoids.

    Attributes
    ----------
    obstacles : ndarray, shape (M, 3) or (M, 5)
        Rows ``[x, y, R(, vx, vy)]``; centres at ``stamp_ns``.
    stamp_ns : int or None
        Node time of the centres (an ObstacleArray's stamp); None: at reference time 0 (a
        scenario's or the parameters' obstacles).
    others : tuple of OtherRobot
        Robots planned before this one: ``|p(t) - p_i(t)| >= r + r_i + epsilon`` along their
        plans.
    """

    obstacles: FloatArray
    stamp_ns: int | None = None
    others: tuple[OtherRobot, ...] = ()

    def at(self, origin_ns: int, t_switch: float
           ) -> tuple[FloatArray, dict[int, tuple[FloatArray, FloatArray]]]:
        """Obstacle rows ``[x, y, R, vx, vy]`` at reference time ``t_switch`` and tracks.

        Other robots are appended as obstacles of radius ``r_i`` that follow their plans
        (times relative to ``t_switch``); those whose plans have ended are held at their
        last position.
        """
        rows = np.asarray(self.obstacles, dtype=float)
        rows = rows.reshape(-1, rows.shape[-1] if rows.ndim == 2 and rows.size else 3)
        if rows.shape[1] == 3:
            rows = np.column_stack([rows, np.zeros((rows.shape[0], 2))])
        rows = rows.copy()
        t_obs = 0.0 if self.stamp_ns is None else (self.stamp_ns - origin_ns) * 1e-9
        rows[:, :2] += rows[:, 3:5] * (t_switch - t_obs)
        tracks: dict[int, tuple[FloatArray, FloatArray]] = {}
        extra: list[list[float]] = []
        for other in self.others:
            shift = 0 if other.origin_ns is None else other.origin_ns - origin_ns
            times = (np.asarray(other.times_ns, dtype=np.int64) + shift) * 1e-9 - t_switch
            tracks[rows.shape[0] + len(extra)] = (times.astype(np.float64),
                                                  np.asarray(other.positions, np.float64))
            extra.append([other.positions[-1][0], other.positions[-1][1], other.radius,
                          0.0, 0.0])
        if extra:
            rows = np.vstack([rows, np.array(extra, dtype=float)])
        return rows, tracks


def _world(obstacles: Any) -> World:
    return obstacles if isinstance(obstacles, World) else World(np.asarray(obstacles, float))


@dataclasses.dataclass(frozen=True)
class Outcome:
    """A plan ready to publish: the plan, its header stamp [ns] and what to log.

    ``obstacles`` are the rows ``[x, y, R, vx, vy]`` it was planned around (other robots
    excluded), centres at its stamp.
    """

    plan: Plan
    stamp_ns: int
    notes: tuple[str, ...]
    warnings: tuple[str, ...]
    obstacles: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 5)))


class ReplanSession:
    """The plan in force and the reference clock of one run (no ROS; the node drives it).

    The first plan (or the first after :meth:`reset`, e.g. a new reference) starts at
    reference time 0 from the configured initial state and fixes the clock: reference time
    0 is its header stamp. Each later plan is a replan (module docstring).

    Parameters
    ----------
    history : int
        Replan solve times kept for the expected solve time.
    wall_time_limit : bool
        Give each replan a wall-clock deadline (3 leads, at least ``REPLAN_MIN_TIME``), as a
        node on real time needs; False: only the iteration cap (reproducible on sim time).
    solve_model : callable or None
        ``solve_model(result) -> seconds``: time each replan's solve by this model, not by
        the clock (module docstring; lockstep); None: by ``clock_ns``. With a model there is
        no wall-clock deadline either.
    """

    def __init__(self, history: int = 5, wall_time_limit: bool = True,
                 solve_model: Any = None) -> None:
        # False: a replan stops at its iteration cap only, never at a wall-clock deadline, so
        # a loop on simulated time (wmr_bringup.replan_loop) gives the same plans however
        # loaded the machine is.
        self.solve_model = solve_model
        self.wall_time_limit = wall_time_limit and solve_model is None
        self.plan: Plan | None = None
        self.origin_ns: int | None = None
        self._aligned = False
        self._solve_times: list[float] = []
        self._history = history

    def reset(self) -> None:
        """Forget the plan in force: the next plan starts the reference clock anew."""
        self.plan = None
        self.origin_ns = None
        self._aligned = False

    def align(self, origin_ns: int, tolerance_ns: int = 20_000_000) -> bool:
        """Take the robot's clock origin (its controller's t0) as the reference clock's.

        The controller starts the first plan when it arrives, which may be later than the
        plan's stamp; its events tell when: ``stamp - time``, which is ``t0`` plus the
        event's publishing delay. The first estimate after a plan starts the clock replaces
        the stamp's origin; later ones only lower it (the least delay is the best estimate),
        by more than ``tolerance_ns``. Returns True when the origin moved.
        """
        if self.plan is None or self.origin_ns is None:
            return False
        if not self._aligned:
            self._aligned = True
            moved = abs(origin_ns - self.origin_ns) > tolerance_ns
        else:
            moved = origin_ns < self.origin_ns - tolerance_ns
        if moved:
            self.origin_ns = int(origin_ns)
        return moved

    @property
    def aligned(self) -> bool:
        """Whether the clock has been aligned to the robot's (see :meth:`align`)."""
        return self._aligned

    def reference_time(self, now_ns: int) -> float | None:
        """Return the reference time at node time ``now_ns`` [s] (None before the first plan)."""
        return None if self.origin_ns is None else (now_ns - self.origin_ns) * 1e-9

    def expected_solve_time(self, minimum: float) -> float:
        """Return the lead of a switch time: 1.5 x the longest recent replan, >= ``minimum``."""
        return max([minimum] + [1.5 * t for t in self._solve_times])

    def accept(self, outcome: Outcome) -> None:
        """Make a published plan the plan in force (and fix the clock on the first)."""
        if self.origin_ns is None:
            self.origin_ns = outcome.stamp_ns
        self.plan = outcome.plan

    def first(self, now_ns: int, config: Any, reference: Reference, obstacles: Any,
              solve_fn: Any, clock_ns: Any = None) -> Outcome:
        """Plan from the configured start at reference time 0.

        Stamped ``clock_ns()`` after the solve (``now_ns`` without a clock): the controller
        starts the plan when it arrives.

        ``obstacles``: a :class:`World`, or obstacle rows with centres at reference time 0.
        """
        world = _world(obstacles)
        rows, tracks = world.at(now_ns, 0.0)
        window = config.window
        horizon = config.horizon
        if window is not None:
            step = (horizon or reference.duration) / config.nodes
            source: Reference = ShiftedReference(reference, 0.0, window)
            nodes, horizon = grid_nodes(source.duration, step), source.duration
        else:
            source, nodes = reference, config.nodes
        problem = PlanningProblem.create(
            source, rows, nodes=nodes, horizon=horizon, robot_radius=config.robot_radius,
            margin=config.margin, weights=config.weights, limits=config.limits,
            initial_state=config.initial_pose, tracks=tracks,
            start_relief_time=relief_time(config))
        reaches_end = horizon is None or horizon >= reference.duration - 1e-6
        result = solve_fn(problem, _to_end(config.options, reaches_end), None)
        stamp_ns = now_ns if clock_ns is None else clock_ns()
        return Outcome(Plan(result, 0.0), stamp_ns, _relief_note(problem), (),
                       rows[:len(rows) - len(tracks)])

    def replan(self, now_ns: int, config: Any, reference: Reference, obstacles: Any,
               odometry: Odometry | None, solve_fn: Any,
               clock_ns: Any = None, from_robot: bool = False) -> Outcome | None:
        """Replan from the state at the switch time; None when the reference has ended.

        ``solve_fn(problem, options, seed)`` solves; ``clock_ns()`` reads the node clock after
        the solve (to tell a missed switch time), ``now_ns`` by default. ``from_robot``
        (a stall, or after a recovery): from the robot's odometry pose held to the switch
        time (module docstring), when there is odometry.

        Raises
        ------
        PlanningError
            From the problem (e.g. the start overlaps an obstacle) or the solver.
        """
        assert self.plan is not None and self.origin_ns is not None
        warnings: list[str] = []
        lead = self.expected_solve_time(config.switch_lead)
        now = (now_ns - self.origin_ns) * 1e-9
        t_switch = now + lead
        total = config.horizon or reference.duration
        step = total / config.nodes
        current = self.plan.trajectory
        robot = None
        if odometry is None:
            warnings.append('no odometry received on odom: replanning from the plan in '
                            "force's state")
        else:
            t_odom = (odometry.stamp_ns - self.origin_ns) * 1e-9
            if now - t_odom > config.odom_timeout:
                warnings.append(f'odometry is {now - t_odom:.2f} s old (odom_timeout '
                                f'{config.odom_timeout:g} s): replanning from the last known '
                                'state')
            robot = (odometry.pose, t_odom)
        # Re-timing: a robot behind the reference (a stall, a back-off, a detour) is planned
        # over the reference from its own progress, so that the plan still ends at the goal.
        if from_robot and robot is not None:
            candidate = robot[0]
        else:
            candidate = switch_state(current, t_switch, robot, config.replan_deviation)[0]
        delay = retime_delay(reference, candidate, t_switch, min(total, reference.duration),
                             config.limits.v_max)
        t_from = t_switch - delay
        if t_from >= min(total, reference.duration) - step:
            return None
        rest = ShiftedReference(reference, t_from, config.window)
        horizon = min(total - t_from, config.window or math.inf)
        rows, tracks = _world(obstacles).at(self.origin_ns, t_switch)

        def create(state: FloatArray) -> PlanningProblem:
            return PlanningProblem.create(
                rest, rows, nodes=grid_nodes(horizon, step), horizon=horizon,
                robot_radius=config.robot_radius, margin=config.margin, weights=config.weights,
                limits=config.limits, initial_state=state, tracks=tracks,
                start_relief_time=relief_time(config))

        if from_robot and robot is not None:
            state0, source = held_state(current, t_switch, robot[0]), 'robot (held)'
            problem = create(state0)
        else:
            state0, source = switch_state(current, t_switch, robot, config.replan_deviation)
            problem, source = _start_problem(create, state0, source, current, t_switch, robot)
            state0 = problem.initial_state
        started = now_ns if clock_ns is None else clock_ns()
        # A replan has a deadline: it refines only the best side combination of the coarse
        # search, caps SLSQP's iterations and drops the implied rows of the exact solve (a
        # third of the rows: cheaper QPs; measured: bench_planner.py --replan).
        reaches_end = t_from + horizon >= reference.duration - 1e-6
        options = dataclasses.replace(_to_end(config.options, reaches_end), max_refined=1,
                                      side_ranking='seed', implied_rows=False,
                                      maxiter=min(config.options.maxiter, REPLAN_MAXITER),
                                      ftol=max(config.options.ftol, REPLAN_FTOL),
                                      time_limit=(max(3.0 * lead, REPLAN_MIN_TIME)
                                                  if self.wall_time_limit else None))
        result = solve_fn(problem, options, shifted_seed(current, t_switch, problem))
        if self.solve_model is not None:   # simulated time: the model's cost, not the clock
            finished = started + int(round(float(self.solve_model(result)) * 1e9))
        else:
            finished = now_ns if clock_ns is None else clock_ns()
        self._solve_times = (self._solve_times + [(finished - started) * 1e-9])[-self._history:]
        late = (finished - self.origin_ns) * 1e-9 - t_switch
        if late > 0.0:
            warnings.append(f'replan missed its switch time by {late:.3f} s: the controller '
                            'takes it up at the current reference time (time-shifted)')
        notes = (f'switch at reference time {t_switch:.3f} s (lead {lead:.3f} s) from the '
                 f'{source} state',) + _relief_note(problem)
        if delay:
            notes += (f'the robot lags the reference by {delay:.2f} s: the rest of the '
                      f'reference re-timed from reference time {t_from:.3f} s (the plan ends '
                      f'at the goal {delay:.2f} s after the reference)',)
        stamp_ns = self.origin_ns + int(round(t_switch * 1e9))
        return Outcome(Plan(result, t_switch), stamp_ns, notes, tuple(warnings),
                       rows[:len(rows) - len(tracks)])

    def plan_blocked(self, now_ns: int, config: Any, obstacles: Any) -> bool:
        """Whether the plan in force, from now on, runs the robot's disc into an obstacle.

        Against the obstacles of ``obstacles`` and the plans of the other robots (those
        planned before this one, which do not give way to it), with the obstacle itself
        (``R + r``, ``r + r_i``), not the margin: such a plan cannot be kept, so a replan
        that fails calls for a recovery (the robot of lower priority backs off).
        """
        if self.plan is None or self.origin_ns is None:
            return False
        now = (now_ns - self.origin_ns) * 1e-9
        world = _world(obstacles)
        rows, _ = dataclasses.replace(world, others=()).at(self.origin_ns, now)
        plan = self.plan.trajectory
        if physical_clearance(plan, rows, now, now, config.robot_radius) < 0.0:
            return True
        if now >= plan.t[-1]:
            return False
        times, dense = plan.dense(10)
        keep = times >= now
        times, dense = times[keep], dense[keep]
        for other in world.others:
            shift = 0 if other.origin_ns is None else other.origin_ns - self.origin_ns
            t_other = (np.asarray(other.times_ns, dtype=np.int64) + shift) * 1e-9
            positions = np.asarray(other.positions, dtype=float)
            x = np.interp(times, t_other, positions[:, 0])
            y = np.interp(times, t_other, positions[:, 1])
            reach = config.robot_radius + other.radius
            if np.min(np.hypot(dense[:, 0] - x, dense[:, 1] - y)) < reach:
                return True
        return False

    def recover(self, now_ns: int, config: Any, obstacles: Any, odometry: Odometry | None,
                status: str = 'recovery: backing off') -> Outcome:
        """Back off from the obstacles (no plan exists from here): a short plan to publish.

        From the robot's odometry pose (the plan in force's state now without odometry),
        held to the switch time ``now + switch_lead`` (no solve: the lead does not depend on
        solve times); the back-off of :func:`wmr_planner.recovery.backoff_trajectory`
        against the obstacles at that time. Its end is the plan's ``end_time``: replan then.

        Raises
        ------
        PlanningError
            When there is nothing to back off from, or no back-off moves away.
        """
        assert self.plan is not None and self.origin_ns is not None
        now = (now_ns - self.origin_ns) * 1e-9
        t_switch = now + float(getattr(config, 'switch_lead', 0.3))
        current = self.plan.trajectory
        warnings: tuple[str, ...] = ()
        if odometry is None:
            pose = current.sample(min(now, float(current.t[-1])))[0]
            warnings = ("no odometry received on odom: backing off from the plan in force's "
                        'state',)
        else:
            pose = np.asarray(odometry.pose, dtype=float)
        state0 = held_state(current, t_switch, pose)
        rows, tracks = _world(obstacles).at(self.origin_ns, t_switch)
        avoid = rows.copy()
        for j, (times, positions) in tracks.items():  # other robots where they are then
            avoid[j, :2] = [np.interp(0.0, times, positions[:, 0]),
                            np.interp(0.0, times, positions[:, 1])]
        traj = backoff_trajectory(state0, avoid, config.robot_radius, config.limits)
        result = recovery_result(traj, avoid, config.robot_radius, config.margin, status)
        notes = (f'back off {traj.duration:.1f} s from ({state0[0]:.3f}, {state0[1]:.3f}) to '
                 f'({traj.states[-1, 0]:.3f}, {traj.states[-1, 1]:.3f}) at reference time '
                 f'{t_switch:.3f} s',)
        stamp_ns = self.origin_ns + int(round(t_switch * 1e9))
        return Outcome(Plan(result, t_switch), stamp_ns, notes, warnings,
                       rows[:len(rows) - len(tracks)])


def held_state(plan: TimedTrajectory, t_switch: float, pose: npt.ArrayLike) -> FloatArray:
    """Return the robot's pose as the state at ``t_switch``, heading on the plan's branch."""
    state = np.asarray(pose, dtype=float).copy()
    planned = plan.sample(min(t_switch, float(plan.t[-1])))[0]
    state[2] = planned[2] + math.remainder(state[2] - planned[2], 2.0 * math.pi)
    return state


def _start_problem(create: Any, state0: FloatArray, source: str, plan: TimedTrajectory,
                   t_switch: float, robot: tuple[FloatArray, float] | None
                   ) -> tuple[PlanningProblem, str]:
    """Build the replan's problem from ``state0``, or the robot when that is in an obstacle.

    The plan in force's state at the switch time can be inside a new obstacle's inflated disc
    (or the obstacle itself): then the robot is planned from, predicted to ``t_switch``, or
    where it is when the prediction overlaps an obstacle (module docstring). Returns the
    problem and where its start came from.
    """
    held = 'robot (held: its prediction overlaps an obstacle)'
    try:
        problem = create(state0)
    except InfeasibleProblemError:
        if robot is None:
            raise
        if source != 'plan':  # the robot's prediction overlaps: where it is
            return create(held_state(plan, t_switch, robot[0])), held
        problem = None
    if problem is not None and (source != 'plan' or robot is None or not problem.relieved):
        return problem, source
    assert robot is not None
    predicted = predict(robot[0], robot[1], t_switch, plan)
    predicted[2] = state0[2] + math.remainder(predicted[2] - state0[2], 2.0 * math.pi)
    try:
        return create(predicted), 'robot (the plan state is inside an obstacle)'
    except InfeasibleProblemError:
        return create(held_state(plan, t_switch, robot[0])), held
