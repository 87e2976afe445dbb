"""The whole stack without ROS: planner core, controller core and simulator core, replanning.

:func:`run_replanning` closes the loop of one or more robots as their nodes would, in
simulated time, deterministically:

- **simulator** (:class:`wmr_sim.simulator.Simulator`, the core of ``sim_node``): held
  commands, the limits of eq. (6), disturbance and odometry noise, collisions with the
  obstacles (all of them, from the start, announced or not) and with the other robots; one
  odometry sample every ``odom_every`` physics steps;
- **controller** (:class:`wmr_etc_controller.controller.EtcController` with its safety
  shield): one tick per odometry sample, commands held by the simulator;
- **planner** (:class:`wmr_planner.replanning.ReplanSession` and
  :func:`wmr_planner.planning.solve`, as ``planner_node`` drives them): the first plan before
  the start (reference time 0 = simulation time 0, the controller's t0); a replan on an
  obstacle *announcement* (:class:`Announcement`: at time ``t_a`` the obstacle reaches the
  controller's filter at once and the planner as a request), on a *stall* (an event with
  reason ``'stall'`` from the controller; with a controller that has no such reason, the
  loop's own test on the odometry twist: below ``stall_speed`` for ``stall_time`` while the
  plan in force moves; a stall replans from the robot's state, at most every
  ``stall_replan_interval`` s, as ``planner_node`` does; a failed replan backs off, as the
  node's recoveries do: :meth:`_Robot.start_replan`),
  and on a new plan of a robot listed in ``other_robots``;
- **sensing** (optional, per robot: :class:`Sensing`, issue 25;
  :mod:`wmr_bringup.loop_perception`): every ``scan_every`` physics steps the simulator's
  LiDAR casts from the *true* pose against the world's obstacles at their true positions
  (moving ones included) and the other robots' discs; a :class:`Perception` (the tracker
  core, as ``obstacle_tracker``) turns the ranges and the robot's *odometry* pose into
  obstacle rows, which reach the controller's filter at once (source
  ``'wmr/perceived_obstacles'``), with the scan's returns within ``scan_reach`` point by
  point (``controller_node``'s ``use_scan``), and the planner beside its announced obstacles
  (:func:`wmr_planner.perceived.merge`), a *material* change
  (:func:`wmr_planner.perceived.material_change` with the plan in force's gaps) asking for
  a replan, as ``planner_node`` does. The world the simulator and the LiDAR see is
  ``obstacles``; what the planner is told is only its configured obstacles, the
  announcements and the scans.

**Solve time in simulated time.** A replan requested at ``t`` runs as the node's worker does
(one at a time; a request during a solve waits for it): the session picks its switch time
``t_s = t + lead`` (lead: ``switch_lead`` or 1.5 x the recent solve times), the solve takes
``cost`` seconds of *simulated* time, and the plan reaches the controller at ``t + cost``
(at its switch time if that is later; at once, time-shifted, if the solve was late). The
cost is a deterministic model by default (:data:`SOLVE_OVERHEAD` + :data:`SOLVE_PER_ITERATION`
x the SLSQP iterations of the whole plan, side search included: 10 ms + 3 ms per iteration,
an upper bound of the CPU measured on the project's machines), so a run is reproducible bit
for bit; ``solve_cost='cpu'`` uses the measured CPU time of the solve instead (not
reproducible).

**A run lasts** until the robot *arrives* (its true position within ``arrival_tolerance`` of
the end of the plan in force, at or after that plan's end time: its schedule) or until
``arrival_timeout`` seconds after the schedule; not a fixed time.

Every figure is from the simulator's ground truth (:class:`RobotOutcome`): collisions (the
simulator's onsets, exact geometry at every physics step, and the least gap), lane exits
(the true position against :class:`wmr_common.lane.LanePath` of the plan in force, the lane
the filter enforces), arrival and lateness, events and update reduction, chatter (runs of
events on consecutive ticks), stalls and replans.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import pathlib
import time as _time
from typing import Any, Callable, Sequence

import numpy as np
import numpy.typing as npt

from wmr_bringup.loop_perception import (PERCEIVED_SOURCE, Perception, RobotSensing,
                                         scenario_sensing, Sensing)
from wmr_common.lane import LanePath
from wmr_common.parameters import DOUBLE_ARRAY
from wmr_common.unicycle import TimedTrajectory
from wmr_etc_controller.controller import ControllerConfig, EtcController, EventRecord
from wmr_etc_controller.records import REASONS
from wmr_planner import perceived
from wmr_planner.errors import PlanningError
from wmr_planner.node_config import (build_config, PARAMETERS, PlannerConfig,
                                     scenario_defaults, specs_with_defaults)
from wmr_planner.planning import PlannerOptions, PlanResult, solve
from wmr_planner.reference import Reference
from wmr_planner.replanning import (Odometry, OtherRobot, Outcome, ReplanSession,
                                    SOLVE_OVERHEAD, SOLVE_PER_ITERATION, World)
from wmr_planner.scenario import load_scenario
try:
    from wmr_planner.recovery import RecoveryTracker
except ImportError:  # a planner without recoveries: failures are only recorded
    RecoveryTracker = None  # type: ignore[assignment,misc]
from wmr_sim.simulator import Simulator, SimulatorConfig

FloatArray = npt.NDArray[np.float64]

# The modelled cost of a plan, SOLVE_OVERHEAD + SOLVE_PER_ITERATION x its SLSQP iterations
# (10 ms + 3 ms per iteration), is wmr_planner.replanning's (one definition, the lockstep
# planner_node's too).
__all__ = ['Announcement', 'event_runs', 'LoopSettings', 'Perception', 'PERCEIVED_SOURCE',
           'planner_config', 'ReplanRecord', 'RobotOutcome', 'RobotSetup', 'run_one_robot',
           'run_replanning', 'scenario_robots', 'Sensing', 'SOLVE_OVERHEAD',
           'SOLVE_PER_ITERATION']
#: Nanoseconds per second (the planner session's clock is in ns).
_NS = 1_000_000_000
#: Requests that replan from the robot (as planner_node's).
FROM_ROBOT = ('stall', 'recovery')
#: Whether the planner session takes ``from_robot`` (issue 22's liveness; older: no).
_SESSION_FROM_ROBOT = 'from_robot' in inspect.signature(ReplanSession.replan).parameters


@dataclasses.dataclass(frozen=True)
class Announcement:
    """Obstacles announced at simulation time ``time`` [s] (present in the world all along).

    ``obstacles``: rows ``[x, y, R]`` [m]. The controller's filter gets them at once (source
    ``'topic'``, as ``wmr/obstacles``), the planners as a replan request.
    """

    time: float
    obstacles: tuple[tuple[float, float, float], ...]


@dataclasses.dataclass(frozen=True)
class LoopSettings:
    """How :func:`run_replanning` runs (see the module docstring)."""

    odom_every: int = 2
    arrival_tolerance: float = 0.1
    arrival_timeout: float = 5.0
    solve_cost: str = 'model'
    solve_overhead: float = SOLVE_OVERHEAD
    solve_per_iteration: float = SOLVE_PER_ITERATION
    stall_speed: float = 0.05
    stall_time: float = 1.0
    chatter_time: float = 0.5
    max_duration: float | None = None

    def __post_init__(self) -> None:
        """Refuse a bad setting, naming it."""
        if self.solve_cost not in ('model', 'cpu'):
            raise ValueError(f"solve_cost must be 'model' or 'cpu', got {self.solve_cost!r}")
        if int(self.odom_every) != self.odom_every or self.odom_every < 1:
            raise ValueError(f'odom_every must be an integer >= 1, got {self.odom_every!r}')
        for name in ('arrival_tolerance', 'arrival_timeout', 'solve_overhead',
                     'solve_per_iteration', 'stall_speed', 'stall_time', 'chatter_time'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be finite and >= 0, got {value!r}')


@dataclasses.dataclass
class RobotSetup:
    """One robot: its planner's configuration, its controller and its simulated base.

    ``planner.reference`` is its reference and ``planner.obstacles`` the obstacles its
    planner knows at the start; ``other_robots``: names of robots planned before it, whose
    plans it avoids (``planner_node``'s ``other_robots``); ``sensing``: its LiDAR and
    perception (None: it perceives nothing).
    """

    name: str
    planner: PlannerConfig
    controller: ControllerConfig
    sim: SimulatorConfig
    other_robots: tuple[str, ...] = ()
    sensing: Sensing | None = None


@dataclasses.dataclass(frozen=True)
class ReplanRecord:
    """One plan request and what came of it (times in simulation time [s]).

    ``outcome``: ``'first'``, ``'accepted'``, ``'recovery'`` (a back-off published after a
    failure), ``'skipped'`` (the reference ends before a switch could take effect) or
    ``'failed'`` (``message`` says why; the last good plan stays). A plan that was published
    also has its ``trajectory`` (reference time) and the ``obstacles`` it avoids (rows
    ``[x, y, R, vx, vy]``, centres at node time ``obstacles_ns``; None: reference time 0).
    """

    requested: float
    reason: str
    started: float
    cost: float
    ready: float
    switch: float
    outcome: str
    message: str = ''
    trajectory: TimedTrajectory | None = dataclasses.field(default=None, compare=False)
    obstacles: tuple[tuple[float, ...], ...] = ()
    obstacles_ns: int | None = None


@dataclasses.dataclass
class RobotOutcome:
    """What one robot did, from the ground truth (see the module docstring).

    Attributes
    ----------
    t, truth, odom : ndarray
        Tick times [s] (K,), true poses (K, 3), odometry poses (K, 3).
    events : list of EventRecord
    commands : int
        Commands sent (what ``cmd_vel`` carries).
    collisions, robot_collisions : int
        Collision onsets with obstacles and with other robots (the simulator's).
    min_clearance : float
        Least gap ``|p - c_j| - R_j - r`` over every physics step and obstacle [m].
    lane_exits : int
        Onsets of the true position more than the lane half-width from the plan in force.
    min_h_lane : float
        Least ``r_hw - |d|`` against the plan in force [m].
    arrived : bool
        Within ``arrival_tolerance`` of the plan's end, at or after its schedule.
    arrival_time, schedule, lateness : float
        When it arrived (nan if not), the plan in force's end time, their difference [s].
    final_distance : float
        Distance from the end of the plan in force at the last tick [m].
    update_reduction : float
        ``1 - events / ticks``.
    chatter : int
        Runs of events on consecutive ticks lasting more than ``chatter_time``.
    longest_event_run : float
        Longest such run [s].
    stalls : list of (float, str)
        Stall times and who saw it (``'controller'``: its 'stall' event, ``'loop'``: the
        odometry test).
    replans : list of ReplanRecord
        Every plan request, the first plan included.
    planner_failures : int
    reasons : dict
        Event reasons and their counts.
    unsafe_start : bool or None
        The filter's verdict at the first tick: the start is outside the set it can keep
        (None when the filter gives none).
    announced_too_late, filter_infeasible_time : int, float
        The filter's counts: obstacles outside their kept set when they arrived, and the
        time it found no input satisfying every constraint [s] (0 when it does not count).
    plan, first_plan : TimedTrajectory or None
        The plan in force at the end and the first plan (reference time; None: none).
    scan_times : ndarray
        Times of the robot's scans [s] (empty without :class:`Sensing`).
    """

    name: str
    t: FloatArray
    truth: FloatArray
    odom: FloatArray
    events: list[EventRecord]
    commands: int
    collisions: int
    robot_collisions: int
    min_clearance: float
    lane_exits: int
    min_h_lane: float
    arrived: bool
    arrival_time: float
    schedule: float
    lateness: float
    final_distance: float
    update_reduction: float
    chatter: int
    longest_event_run: float
    stalls: list[tuple[float, str]]
    replans: list[ReplanRecord]
    planner_failures: int
    reasons: dict[str, int]
    unsafe_start: bool | None
    plan: TimedTrajectory | None
    first_plan: TimedTrajectory | None = None
    announced_too_late: int = 0
    filter_infeasible_time: float = 0.0
    scan_times: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))

    @property
    def replan_count(self) -> int:
        """Replans that reached the controller."""
        return sum(1 for r in self.replans if r.outcome == 'accepted')

    @property
    def recoveries(self) -> int:
        """Back-offs published (a replan failed where no plan in force could be kept)."""
        return sum(1 for r in self.replans if r.outcome == 'recovery')

    def figures(self) -> dict[str, Any]:
        """Return the scalar results, by name (for a table or JSON)."""
        return {'collisions': self.collisions, 'robot_collisions': self.robot_collisions,
                'min_clearance': self.min_clearance, 'lane_exits': self.lane_exits,
                'min_h_lane': self.min_h_lane, 'arrived': self.arrived,
                'arrival_time': self.arrival_time, 'schedule': self.schedule,
                'lateness': self.lateness, 'final_distance': self.final_distance,
                'events': len(self.events), 'ticks': int(self.t.size),
                'update_reduction': self.update_reduction, 'chatter': self.chatter,
                'longest_event_run': self.longest_event_run, 'stalls': len(self.stalls),
                'replans': self.replan_count, 'recoveries': self.recoveries,
                'planner_failures': self.planner_failures,
                'unsafe_start': self.unsafe_start,
                'announced_too_late': self.announced_too_late,
                'filter_infeasible_time': self.filter_infeasible_time}


# -- configurations -------------------------------------------------------------------------

def _defaults(specs: Sequence[Any]) -> dict[str, Any]:
    """Return the default values of ``specs`` as the node declares them (without rclpy)."""
    return {spec.name: ([] if spec.default == DOUBLE_ARRAY else
                        list(spec.default) if isinstance(spec.default, tuple) else spec.default)
            for spec in specs}


def planner_config(values: dict[str, Any] | None = None, **changes: Any) -> PlannerConfig:
    """``planner_node``'s configuration: its declared defaults with ``values`` in place.

    ``values`` uses the parameter names (``'reference.speed'``, ``'nodes'``, ...); keyword
    ``changes`` replace fields of the result (e.g. ``reference=`` any
    :class:`~wmr_planner.reference.Reference`, ``obstacles=`` rows ``[x, y, R]`` or
    ``[x, y, R, vx, vy]``).
    """
    merged = _defaults(PARAMETERS)
    merged.update(values or {})
    config = build_config(merged, PlannerOptions())
    if 'obstacles' in changes:
        rows = np.asarray(changes['obstacles'], dtype=float)
        rows = rows.reshape(-1, rows.shape[-1] if rows.ndim == 2 else 3)
        if rows.shape[1] == 3:
            rows = np.column_stack([rows, np.zeros((rows.shape[0], 2))])
        if rows.shape[1] != 5:
            raise ValueError(f'obstacles must be rows [x, y, R] or [x, y, R, vx, vy], got '
                             f'shape {rows.shape}')
        changes['obstacles'] = rows
    return dataclasses.replace(config, **changes)


def scenario_robots(path: str | pathlib.Path, perceive: bool = False
                    ) -> tuple[list[RobotSetup], FloatArray]:
    """Return the robots of a scenario file, set up as ``run_scenario`` sets up their nodes.

    Returns the robots and the world of :func:`run_replanning`. Without ``perceive``: the
    scenario's (announced) obstacles ``[x, y, R]``; obstacles with ``known: false`` are left
    out (give them as ``obstacles`` and :class:`Announcement` rows instead). With
    ``perceive``: every obstacle of the simulated world ``[x, y, R, vx, vy]`` (known or not;
    ``appear_at`` is refused), and, when the scenario runs trackers, each robot's
    :class:`Sensing` (the ``sim:`` ``scan_*`` keys, ``sim_node``'s defaults otherwise, and
    the ``perception.tracker_parameters``): the planner still knows only the known ones.

    The planner from the scenario's defaults (``planner_node``'s ``scenario_file``), robot k
    planned after robots 0..k-1 (``other_robots``, as the runner sets it); the controller
    from its ``controller:`` section (the keys that are :class:`ControllerConfig` fields; the
    others are about the node's I/O), the robot radius and the limits; the simulator at the
    robot's start (its ``initial_pose``, else its reference's start) with the ``sim:`` keys
    that are :class:`SimulatorConfig` fields (noise, disturbance, rate limits, seed) and
    ``physics_rate`` as its step.
    """
    ctrl_fields = {f.name for f in dataclasses.fields(ControllerConfig)}
    sim_fields = {f.name for f in dataclasses.fields(SimulatorConfig)} - {
        'dt', 'limits', 'robot_radius', 'initial_state'}
    scenario = load_scenario(path)
    robots = []
    for k, robot in enumerate(scenario.robots):
        defaults = scenario_defaults(scenario, robot.name, robot.namespace)
        specs = specs_with_defaults(defaults)
        config = build_config(_defaults(specs), scenario.options)
        limits = scenario.limits
        section = {**dict(scenario.controller), **dict(robot.controller)}
        ctrl = ControllerConfig(**{**{k: v for k, v in section.items() if k in ctrl_fields},
                                   'robot_radius': robot.radius, 'v_min': limits.v_min,
                                   'v_max': limits.v_max, 'omega_min': limits.omega_min,
                                   'omega_max': limits.omega_max})
        sim_section = {**dict(scenario.sim), **dict(robot.sim)}
        extras: dict[str, Any] = {k: v for k, v in sim_section.items() if k in sim_fields}
        if 'physics_rate' in sim_section:
            extras['dt'] = 1.0 / float(sim_section['physics_rate'])
        start = robot.initial_pose if robot.initial_pose is not None \
            else robot.reference.start_state
        x0, y0, th0 = (float(v) for v in start)
        sim = dataclasses.replace(SimulatorConfig(initial_state=(x0, y0, th0),
                                                  robot_radius=robot.radius, limits=limits),
                                  **extras)
        others = tuple(r.name for r in scenario.robots[:k])
        sensing = scenario_sensing(scenario, sim_section, robot.radius) if perceive else None
        robots.append(RobotSetup(robot.name, config, ctrl, sim, others, sensing))
    if not perceive:
        world = np.array([(o.x, o.y, o.radius) for o in scenario.obstacles], dtype=float)
        return robots, world.reshape(-1, 3)
    late = [k for k, w in enumerate(scenario.world_obstacles) if w.appear_at is not None]
    if late:
        raise ValueError(f'{path}: obstacle(s) {late} appear later (appear_at): the ROS-free '
                         'loop puts every obstacle in the world from the start')
    return robots, perceived.rows5([(w.obstacle.x, w.obstacle.y, w.obstacle.radius,
                                     w.obstacle.vx, w.obstacle.vy)
                                    for w in scenario.world_obstacles])


# -- the loop -------------------------------------------------------------------------------

class _Robot:
    """The running state of one robot (see :func:`run_replanning`)."""

    def __init__(self, setup: RobotSetup, obstacles: FloatArray, settings: LoopSettings):
        self.setup = setup
        self.name = setup.name
        self.config = setup.planner
        self.settings = settings
        if setup.planner.reference is None:
            raise ValueError(f'{setup.name}: the planner configuration has no reference')
        self.reference: Reference = setup.planner.reference
        self.controller = EtcController(setup.controller)
        self.sim = Simulator(setup.sim, obstacles[:, :3])
        if np.any(obstacles[:, 3:5]):  # the world's obstacles move from simulation time 0
            self.sim.set_obstacles(obstacles[:, :3], velocities=obstacles[:, 3:5], time=0.0)
        sensing = setup.sensing
        if sensing is not None and sensing.scan_every % settings.odom_every:
            raise ValueError(f'{setup.name}: scan_every ({sensing.scan_every}) must be a '
                             f'multiple of odom_every ({settings.odom_every})')
        self.sensing = None if sensing is None else RobotSensing(sensing, setup.sim.seed)
        # No wall-clock deadline on replans: the loop's time is simulated (reproducible).
        self.session = ReplanSession(wall_time_limit=False)
        self.known = np.asarray(setup.planner.obstacles, dtype=float).reshape(-1, 5)
        self.requests: list[tuple[float, str]] = []
        # The replan being solved: (time it is published, its outcome, its record).
        self.flight: tuple[float, Outcome, ReplanRecord] | None = None
        self.replans: list[ReplanRecord] = []
        self.stalls: list[tuple[float, str]] = []
        self.events: list[EventRecord] = []
        self.commands = 0
        self.t: list[float] = []
        self.truth: list[FloatArray] = []
        self.odom: list[FloatArray] = []
        self.min_gap = math.inf
        self.lane_traj: TimedTrajectory | None = None
        self.lane: LanePath | None = None
        self.lane_outside = False
        self.lane_exits = 0
        self.min_h_lane = math.inf
        self.slow_since: float | None = None
        self.last_stall = -math.inf
        self.last_stall_replan = -math.inf
        self.arrival_time = math.nan
        self.finished = False
        self.plan_end = math.inf
        self.end_point = (math.nan, math.nan)
        self.first_trajectory: TimedTrajectory | None = None
        self.unsafe_start: bool | None = None
        self.busy_until = -math.inf
        self.recovery = RecoveryTracker() if RecoveryTracker is not None else None
        self.announced_too_late = 0

    # planning

    def solve_fn(self) -> tuple[Callable[..., PlanResult], list[float]]:
        """Return a solve function and the list it appends each solve's cost to [s]."""
        cost: list[float] = []
        settings = self.settings

        def solve_fn(problem: Any, options: Any, seed: Any) -> PlanResult:
            cpu = _time.process_time()
            result = solve(problem, options, seed=seed)
            if settings.solve_cost == 'cpu':
                cost.append(_time.process_time() - cpu)
            else:
                cost.append(settings.solve_overhead
                            + settings.solve_per_iteration * result.total_iterations)
            return result

        return solve_fn, cost

    def world(self, others: dict[str, Any]) -> World:
        """Return what the planner avoids: the known obstacles and the perceived ones."""
        tracks = tuple(others[n] for n in self.setup.other_robots if n in others)
        seen = self.sensing
        rows, stamp = perceived.merge(self.known, None,
                                      perceived.rows5([]) if seen is None else seen.rows,
                                      None if seen is None else seen.stamp_ns, 0)
        return World(rows, stamp, tracks)

    def first_plan(self, others: dict[str, Any]) -> Outcome | None:
        solve_fn, cost = self.solve_fn()
        try:
            outcome = self.session.first(0, self.config, self.reference, self.world(others),
                                         solve_fn)
        except PlanningError as exc:
            self.replans.append(ReplanRecord(0.0, 'start-up', 0.0, 0.0, 0.0, 0.0, 'failed',
                                             str(exc)))
            return None
        self.session.accept(outcome)
        self.replans.append(ReplanRecord(0.0, 'start-up', 0.0, cost[-1] if cost else 0.0,
                                         0.0, 0.0, 'first', **_published(outcome)))
        self.controller.set_trajectory(outcome.plan.result.trajectory, 0.0,
                                       self.config.robot_radius)
        self._give_obstacles(outcome)
        self._in_force(outcome)
        self.first_trajectory = outcome.plan.trajectory
        return outcome

    def _in_force(self, outcome: Outcome) -> None:
        """Note the schedule and the end point of the plan now in force."""
        self.plan_end = outcome.plan.end_time
        end = outcome.plan.result.trajectory.states[-1]
        self.end_point = (float(end[0]), float(end[1]))

    def _give_obstacles(self, outcome: Outcome) -> None:
        rows = np.asarray(outcome.obstacles, dtype=float).reshape(-1, 5)
        self.controller.set_obstacles('trajectory', rows.tolist(), outcome.stamp_ns / _NS)

    def start_replan(self, now: float, others: dict[str, Any],
                     odometry: Odometry | None) -> None:
        """Start the oldest request (the others merge into it, as the node's worker does).

        A stall's replan and a recovery's retry start from the robot (``from_robot`` of the
        session, else ``replan_deviation`` 0). A replan that fails after a stall or a
        recovery, or while the plan in force runs into an obstacle, backs the robot off
        (:meth:`ReplanSession.recover`, published at once: no solve) and retries from the
        robot when the back-off ends, at most ``max_recoveries`` times, as ``planner_node``
        does; with a session without recoveries the failure is only recorded.
        """
        if self.flight is not None or not self.requests or self.session.plan is None \
                or now + 1e-9 < self.busy_until:
            return
        reasons = [r for _, r in self.requests]
        requested = self.requests[0][0]
        self.requests = []
        reason = ', '.join(dict.fromkeys(reasons))
        config = self.config
        from_robot = any(r in FROM_ROBOT for r in reasons)
        extra: dict[str, Any] = {}
        if from_robot and _SESSION_FROM_ROBOT:
            extra['from_robot'] = True
        elif from_robot:  # a session without from_robot: plan from the robot's prediction
            config = dataclasses.replace(config, replan_deviation=0.0)
        solve_fn, cost = self.solve_fn()
        now_ns = int(round(now * _NS))
        world = self.world(others)

        def clock_ns() -> int:
            return now_ns + (int(round(cost[-1] * _NS)) if cost else 0)

        try:
            outcome = self.session.replan(now_ns, self.config if extra else config,
                                          self.reference, world, odometry, solve_fn, clock_ns,
                                          **extra)
        except PlanningError as exc:
            spent = cost[-1] if cost else self.settings.solve_overhead
            self.busy_until = now + spent
            self.replans.append(ReplanRecord(requested, reason, now, spent, now + spent,
                                             math.nan, 'failed', str(exc)))
            self._recover(now, now_ns, world, odometry, from_robot, str(exc))
            return
        if outcome is None:
            self.replans.append(ReplanRecord(requested, reason, now, 0.0, now, math.nan,
                                             'skipped', 'the reference ends before a switch '
                                             'could take effect'))
            return
        spent = cost[-1]
        record = ReplanRecord(requested, reason, now, spent, now + spent,
                              outcome.plan.reference_time, 'accepted',
                              '; '.join(outcome.notes + outcome.warnings),
                              **_published(outcome))
        self.flight = (now + spent, outcome, record)

    def _recover(self, now: float, now_ns: int, world: World, odometry: Odometry | None,
                 from_robot: bool, why: str) -> None:
        """Back off after a failed replan when no plan in force can be kept (planner_node)."""
        session, tracker = self.session, self.recovery
        if tracker is None or not hasattr(session, 'recover'):
            return
        if not from_robot and not session.plan_blocked(now_ns, self.config, world):
            return  # the plan in force still keeps the robot off the obstacles
        if odometry is None:
            return
        tracker.max_tries = int(getattr(self.config, 'max_recoveries', tracker.max_tries))
        if tracker.exhausted():
            self.replans.append(ReplanRecord(now, 'recovery', now, 0.0, now, math.nan, 'failed',
                                             f'no plan from here after {tracker.tries} '
                                             f'recovery attempt(s): {why}'))
            return
        try:
            outcome = session.recover(now_ns, self.config, world, odometry,
                                      f'recovery {tracker.tries + 1} of {tracker.max_tries}: '
                                      'backing off')
        except PlanningError as exc:
            self.replans.append(ReplanRecord(now, 'recovery', now, 0.0, now, math.nan, 'failed',
                                             f'no plan from here and no back-off: {exc}'))
            return
        tracker.started(outcome.plan.end_time)
        record = ReplanRecord(now, 'recovery', now, 0.0, now, outcome.plan.reference_time,
                              'recovery', '; '.join(outcome.notes + outcome.warnings),
                              **_published(outcome))
        self.flight = (now, outcome, record)

    def deliver(self, now: float) -> Outcome | None:
        """Publish the plan in flight once its solve time has passed; return it."""
        if self.flight is None or now + 1e-9 < self.flight[0]:
            return None
        _, outcome, record = self.flight
        self.flight = None
        if record.outcome == 'accepted' and self.recovery is not None:
            self.recovery.planned()
        self.session.accept(outcome)
        self.replans.append(record)
        self.controller.switch_trajectory(outcome.plan.result.trajectory,
                                          outcome.plan.reference_time, self.config.robot_radius)
        self._give_obstacles(outcome)
        if record.outcome != 'recovery':  # a back-off keeps the schedule and the goal
            self._in_force(outcome)
        return outcome

    # ticks

    def tick(self, now: float, discs: dict[str, tuple[float, float, float]] | None = None
             ) -> None:
        sim, ctrl = self.sim, self.controller
        pose, twist = sim.odometry()
        truth = sim.state
        self.t.append(now)
        self.truth.append(truth)
        self.odom.append(pose)
        if self.sensing is not None and self.sensing.due(sim.steps):
            self.scan(now, pose, discs or {})
        res = ctrl.step(now, (float(pose[0]), float(pose[1]), float(pose[2])))
        if res.command is not None:
            sim.set_command(res.command[0], res.command[1])
            self.commands += 1
        if res.event is not None:
            self.events.append(res.event)
            if res.event.reason == 'stall':
                self._stall(now, 'controller')
        if len(self.t) == 1:  # the filter's verdict on the start (None: it gives none)
            flag = getattr(ctrl.shield.filter, 'unsafe_start', None)
            self.unsafe_start = None if flag is None else bool(flag)
        self._measure_lane(now, truth)
        self._own_stall_test(now, float(twist[0]))
        if self.recovery is not None and self.recovery.due(now - ctrl.t0):
            self.requests.append((now, 'recovery'))  # the back-off has ended: try again
        self._arrival(now, truth)

    def scan(self, now: float, pose: FloatArray,
             discs: dict[str, tuple[float, float, float]]) -> None:
        """Scan once (:class:`~wmr_bringup.loop_perception.RobotSensing`); replan if material."""
        assert self.sensing is not None
        sim = self.sim
        radii = np.array([o.radius for o in sim.obstacles], dtype=float)
        circles = np.column_stack([sim.obstacle_centres().reshape(-1, 2), radii])
        circles = circles[sim.present()]
        others = [disc for name, disc in discs.items() if name != self.name]
        if others:
            circles = np.vstack([circles, np.array(others, dtype=float).reshape(-1, 3)])
        now_ns = int(round(now * _NS))
        if self.sensing.scan(now, sim.state, pose, circles, self.controller.shield,
                             lambda rows, stamp: self._plan_terms(rows, stamp, now_ns)) \
                and getattr(self.config, 'replan', True):
            self.requests.append((now, 'perceived obstacles'))

    def _plan_terms(self, rows: FloatArray, stamp_ns: int, now_ns: int) -> dict[str, Any]:
        """Return the plan in force's terms of material_change (planner_node's; {}: no plan)."""
        session = self.session
        if session.plan is None or session.origin_ns is None:
            return {}
        return perceived.plan_terms(session.plan.trajectory, session.origin_ns, now_ns, rows,
                                    stamp_ns, self.config.robot_radius, self.config.margin,
                                    self.reference, self.settings.arrival_tolerance)

    def _stall(self, now: float, source: str) -> None:
        """Record a stall; replan from the robot as planner_node does (rate limited)."""
        self.stalls.append((now, source))
        self.last_stall = now
        self.slow_since = None
        config = self.config
        if not getattr(config, 'replan_on_stall', True):
            return
        if self.recovery is not None and self.recovery.retry_at is not None:
            return  # a back-off is in force (slow on purpose): its end replans
        if now - self.last_stall_replan < getattr(config, 'stall_replan_interval', 0.0) - 1e-9:
            return
        self.last_stall_replan = now
        self.requests.append((now, 'stall'))

    def _own_stall_test(self, now: float, speed: float) -> None:
        traj = self.controller.trajectory
        settings = self.settings
        if traj is None or settings.stall_time <= 0.0 or 'stall' in REASONS:
            return  # a controller that reports stalls is trusted with them
        tau = now - self.controller.t0
        moving = tau < traj.t[-1] and abs(traj.sample_scalar(tau)[1][0]) > settings.stall_speed
        if not moving or abs(speed) >= settings.stall_speed:
            self.slow_since = None
            return
        if self.slow_since is None:
            self.slow_since = now
        recent = now - self.last_stall < settings.stall_time
        if now - self.slow_since >= settings.stall_time - 1e-9 and not recent:
            self._stall(now, 'loop')

    def _measure_lane(self, now: float, truth: FloatArray) -> None:
        traj = self.controller.trajectory
        if traj is None:
            return
        if traj is not self.lane_traj:
            self.lane_traj = traj
            self.lane = LanePath(traj)
        assert self.lane is not None
        if not self.lane.valid:
            return
        d, _ = self.lane.project(float(truth[0]), float(truth[1]), now - self.controller.t0)
        h = self.setup.controller.lane_half_width - abs(d)
        self.min_h_lane = min(self.min_h_lane, h)
        outside = h < 0.0
        if outside and not self.lane_outside:
            self.lane_exits += 1
        self.lane_outside = outside

    def _arrival(self, now: float, truth: FloatArray) -> None:
        if self.finished:
            return
        if self.session.plan is None:  # no first plan: the robot never moves (see replans)
            self.finished = True
            return
        tau = now - self.controller.t0
        if self.flight is None and tau >= self.plan_end - 1e-9 and \
                math.hypot(truth[0] - self.end_point[0], truth[1] - self.end_point[1]) <= \
                self.settings.arrival_tolerance:
            self.arrival_time = now
            self.finished = True
        elif tau > self.plan_end + self.settings.arrival_timeout:
            self.finished = True
        if self.finished:  # the run of this robot ends: it holds still from here on
            self.sim.set_command(0.0, 0.0)

    def physics_step(self) -> None:
        self.sim.step()
        gaps = self.sim.gaps()
        if gaps.size:
            self.min_gap = min(self.min_gap, float(gaps.min()))

    def outcome(self) -> RobotOutcome:
        plan = self.session.plan
        truth = np.array(self.truth).reshape(-1, 3)
        t = np.array(self.t)
        if plan is not None and truth.size:
            end = self.end_point
            final = float(math.hypot(truth[-1, 0] - end[0], truth[-1, 1] - end[1]))
            schedule = self.plan_end + self.controller.t0
        else:
            final, schedule = math.nan, math.nan
        ticks = max(int(t.size), 1)
        chatter, longest = event_runs(self.events, self.settings.odom_every * self.sim.dt,
                                      self.settings.chatter_time)
        stats = getattr(self.controller.shield.filter, 'stats', None)
        arrived = math.isfinite(self.arrival_time)
        return RobotOutcome(
            name=self.name, t=t, truth=truth, odom=np.array(self.odom).reshape(-1, 3),
            events=self.events, commands=self.commands, collisions=self.sim.collision_count,
            robot_collisions=self.sim.robot_collision_count, min_clearance=self.min_gap,
            lane_exits=self.lane_exits, min_h_lane=self.min_h_lane, arrived=arrived,
            arrival_time=self.arrival_time, schedule=schedule,
            lateness=self.arrival_time - schedule if arrived else math.inf,
            final_distance=final, update_reduction=1.0 - len(self.events) / ticks,
            chatter=chatter, longest_event_run=longest, stalls=self.stalls,
            replans=self.replans,
            planner_failures=sum(1 for r in self.replans if r.outcome == 'failed'),
            reasons=dict(self.controller.stats.reasons),
            unsafe_start=self.unsafe_start,
            announced_too_late=int(getattr(stats, 'announced_too_late', 0)),
            filter_infeasible_time=float(getattr(stats, 'infeasible_time', 0.0)),
            plan=None if plan is None else plan.trajectory, first_plan=self.first_trajectory,
            scan_times=np.array([] if self.sensing is None else self.sensing.times,
                                dtype=float))


def event_runs(events: Sequence[EventRecord], period: float,
               longest_allowed: float) -> tuple[int, float]:
    """Count runs of events on consecutive ticks longer than ``longest_allowed``; the longest [s].

    Two events are on consecutive ticks when their stamps differ by at most 1.5 ``period``;
    a run lasts from its first event to its last.
    """
    lengths: list[float] = []
    start = last = math.nan
    for event in events:
        if not event.stamp - last <= 1.5 * period:  # a new run (also the first event)
            if math.isfinite(start):
                lengths.append(last - start)
            start = event.stamp
        last = event.stamp
    if math.isfinite(start):
        lengths.append(last - start)
    return sum(1 for x in lengths if x > longest_allowed), max(lengths, default=0.0)


def _published(outcome: Outcome) -> dict[str, Any]:
    """Return the plan and obstacles of a published outcome, for its :class:`ReplanRecord`."""
    rows = np.asarray(outcome.obstacles, dtype=float).reshape(-1, 5)
    return {'trajectory': outcome.plan.trajectory,
            'obstacles': tuple(tuple(row) for row in rows.tolist()),
            'obstacles_ns': outcome.stamp_ns}


def _other_robot(name: str, radius: float, outcome: Outcome) -> OtherRobot:
    traj = outcome.plan.trajectory
    times = np.round(traj.t * _NS).astype(np.int64)
    return OtherRobot(name, radius, times, traj.states[:, :2].copy(), None)


def run_replanning(robots: Sequence[RobotSetup], obstacles: npt.ArrayLike = (),
                   announcements: Sequence[Announcement] = (),
                   settings: LoopSettings | None = None) -> list[RobotOutcome]:
    """Run the robots from their first plans until each arrives or times out.

    Parameters
    ----------
    robots : sequence of RobotSetup
        Planned in this order (a robot's ``other_robots`` must come before it).
    obstacles : array_like, shape (M, 3) or (M, 5)
        Every obstacle of the world ``[x, y, R(, vx, vy)]`` (centres at simulation time 0),
        for the simulators' collisions and LiDARs (the planners know only their configured
        ones, the announced ones and what their robots perceive).
    announcements : sequence of Announcement
    settings : LoopSettings, optional

    Returns
    -------
    list of RobotOutcome, in the order of ``robots``.
    """
    settings = LoopSettings() if settings is None else settings
    world = perceived.rows5(obstacles)
    for ann in announcements:
        extra = np.asarray(ann.obstacles, dtype=float).reshape(-1, 3)
        known = {tuple(row[:3]) for row in world.tolist()}
        new = [row for row in extra.tolist() if tuple(row) not in known]
        if new:
            world = np.vstack([world, perceived.rows5(new)])
    names = [r.name for r in robots]
    if len(set(names)) != len(names):
        raise ValueError(f'robot names must be unique, got {names}')
    running = [_Robot(setup, world, settings) for setup in robots]
    dts = {r.sim.dt for r in running}
    if len(dts) != 1:
        raise ValueError(f'every simulator needs the same physics step, got {sorted(dts)}')
    others: dict[str, OtherRobot] = {}
    for robot in running:
        missing = [n for n in robot.setup.other_robots if n not in others
                   and n not in names[:names.index(robot.name)]]
        if missing:
            raise ValueError(f'{robot.name}: other_robots {missing} are not robots planned '
                             'before it')
        first = robot.first_plan(others)
        if first is not None:
            others[robot.name] = _other_robot(robot.name, robot.config.robot_radius, first)
    pending = sorted(announcements, key=lambda a: a.time)
    longest = max((r.reference.duration for r in running), default=0.0)
    limit = settings.max_duration if settings.max_duration is not None else \
        longest + settings.arrival_timeout + 30.0
    while True:
        now = running[0].sim.time
        while pending and pending[0].time <= now + 1e-9:
            ann = pending.pop(0)
            rows = np.asarray(ann.obstacles, dtype=float).reshape(-1, 3)
            for robot in running:
                robot.known = np.vstack([robot.known, np.column_stack(
                    [rows, np.zeros((rows.shape[0], 2))])])
                robot.controller.set_obstacles('topic', robot.known[:, :3].tolist(), now)
                robot.requests.append((now, 'new obstacles'))
        for robot in running:
            published = robot.deliver(now)
            if published is not None:
                others[robot.name] = _other_robot(robot.name, robot.config.robot_radius,
                                                  published)
                for other in running:
                    if robot.name in other.setup.other_robots:
                        other.requests.append((now, f'new plan of {robot.name}'))
        discs = {r.name: (*r.sim.position, r.sim.config.robot_radius) for r in running}
        for robot in running:
            if not robot.finished:
                robot.tick(now, discs)
        for robot in running:
            if not robot.finished and robot.odom:
                robot.start_replan(now, others, Odometry(robot.odom[-1].copy(),
                                                         int(round(now * _NS))))
        if all(r.finished for r in running) or now >= limit:
            break
        for _ in range(settings.odom_every):
            positions = {r.name: (*r.sim.position, r.sim.config.robot_radius)
                         for r in running}
            for robot in running:
                if len(running) > 1:
                    robot.sim.set_other_robots({n: p for n, p in positions.items()
                                                if n != robot.name})
                robot.physics_step()
    return [robot.outcome() for robot in running]


def run_one_robot(planner: PlannerConfig, controller: ControllerConfig, sim: SimulatorConfig,
                  obstacles: npt.ArrayLike = (), announcements: Sequence[Announcement] = (),
                  settings: LoopSettings | None = None,
                  sensing: Sensing | None = None) -> RobotOutcome:
    """:func:`run_replanning` of one robot named ``'robot'``."""
    return run_replanning([RobotSetup('robot', planner, controller, sim, (), sensing)],
                          obstacles, announcements, settings)[0]
