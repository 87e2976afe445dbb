"""ROS 2 node around the planner of eq. (7)-(10): parameters or a scenario in, latched plan out.

Topics (relative, so ``__ns:=/robot1`` namespaces a robot):

- sub ``wmr/reference_path`` (nav_msgs/Path, reliable): a reference from another stack, timed
  by its pose stamps when they increase, else driven at ``nominal_speed``; in ``frame_id`` or
  transformed into it (``tf_static``, ``tf`` with ``use_tf``), else refused
  (``reference_frame``), the reference in force kept;
- sub ``wmr/obstacles`` (wmr_interfaces/ObstacleArray, reliable + transient-local, like the
  simulator's): replaces the obstacles;
- sub ``wmr/perceived_obstacles`` (ObstacleArray, latched, from obstacle_tracker): a source of
  its own beside ``wmr/obstacles`` (neither erases the other); a material change
  (:func:`wmr_planner.perceived.material_change`) replans;
- sub ``odom`` (nav_msgs/Odometry, best effort, as the controller): where the robot is, for
  replans (subscribed only while replanning is on: ``replan_on_change`` or ``replan_rate``,
  after a stall, or from the first goal on);
- sub ``/<ns>/wmr/trajectory`` for each namespace of ``other_robots`` (reliable +
  transient-local): the plans of robots planned before this one, avoided along their plans;
- sub ``wmr/events`` (wmr_interfaces/TriggerEvent, reliable): the controller's clock, and its
  stalls (reason ``stall``): with ``replan_on_stall``, a replan from the robot's odometry, at
  most every ``stall_replan_interval`` s, also with replanning otherwise off;
- sub ``goal_pose`` (geometry_msgs/PoseStamped, reliable; RViz's "2D Goal Pose", Foxglove,
  ``bringup_scripts/goal.py``): a goal (:mod:`wmr_planner.goals`), in ``frame_id`` or
  transformed into it with ``tf_static`` (and ``tf`` with ``use_tf``), else refused
  (``goal_frame``); inside an obstacle: refused, naming it. Planned from the robot's odometry
  (read from the first goal on) to the goal at ``nominal_speed`` round the obstacles, as a
  first plan or, while a plan is in force, as a replan (a new goal replaces the old); ARRIVED
  (reason ``goal``) when the odometry is within ``goal_tolerance_xy`` (and
  ``goal_tolerance_yaw`` when > 0). A plan for it that ends with the robot short of it (a
  stall's replan, a solve cut by its limits) is followed by a plan from the robot (PLANNED,
  reason ``goal_retry``), at most ``max_recoveries`` times per goal, then FAILED (reason
  ``goal_not_reached``);
- pub ``plan`` (nav_msgs/Path), ``wmr/trajectory`` (wmr_interfaces/Trajectory) and
  ``wmr/obstacle_markers`` (visualization_msgs/MarkerArray), reliable + transient-local depth
  1, so a late joiner gets the last plan; stamped with the publish time, in ``frame_id``;
- pub ``wmr/planner_status`` (wmr_interfaces/PlannerStatus, reliable + transient-local depth
  1): the planner's state on every plan, refusal and recovery (IDLE at start-up; PLANNED,
  REFUSED, RECOVERING, ARRIVED, FAILED) with a reason key and the one-line message that is
  logged;
- service ``wmr/plan`` (wmr_interfaces/PlanTrajectory);
- with ``lockstep`` (run_scenario --lockstep, :mod:`wmr_planner.lockstep`): sub
  ``wmr/tick_ack`` (the controller's acknowledgements: the ticks) and each other robot's
  ``wmr/lockstep_planner_done``; pub ``wmr/lockstep_planner_done`` (std_msgs/UInt64MultiArray
  ``[tick_ns, plans published, plans published before the tick]``, reliable +
  transient-local depth 1): replan triggers are taken at a tick, the replan is timed in sim
  time (solve-cost model, no wall deadline) and the tick is reported done once it is
  published, so the simulator holds the clock for it.

The node replans (when ``replan_on_change``) after new obstacles or a parameter change, and
every ``1 / replan_rate`` s when ``replan_rate > 0``. The first plan starts the reference clock
(reference time 0 at its header stamp); a replan keeps it running and starts from where the
robot is at its switch time (:mod:`wmr_planner.replanning`), over min(``window``, remaining
reference), stamped with the switch time and carrying its ``reference_time``. A new reference
(topic or ``reference.*`` parameters) starts a new clock. Plans run on a worker thread, off the
executor; a plan that fails (an ill-posed input, a solver failure) is logged as an error,
published as REFUSED, and the last good plan stays in force. When a replan fails after a stall
or a recovery, or while the plan in force runs into an obstacle, no plan exists from here: the
robot backs off (:mod:`wmr_planner.recovery`, published as a short plan, RECOVERING) and the
planner replans when the back-off ends, at most ``max_recoveries`` times, then FAILED. With
``scenario_file``, the scenario gives the defaults of every other parameter (values given with
``--ros-args -p`` still win). Parameters:
:data:`node_config.PARAMETERS` (``planner_node --help`` lists them).
"""

from __future__ import annotations

import math
import sys
import threading
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from wmr_common.conversions import (add_transforms, ns_from_time, obstacle_rows_from_messages,
                                    obstacles_from_message, time_from_ns)
from wmr_common.frames import FrameBuffer, FrameError, Pose2D
from wmr_common.node_main import init_node_process, spin_until_stopped
from wmr_common.odometry_cdr import OdometryCdrError, planar_pose_from_odometry_cdr
from wmr_common.parameters import (NodeParameters, override_names, ParameterError,
                                   print_help_if_asked, unknown_overrides)
from wmr_interfaces.msg import ObstacleArray, PlannerStatus, Trajectory, TriggerEvent
from wmr_interfaces.srv import PlanTrajectory

from . import conversions, goals, perceived
from .errors import InfeasibleProblemError, PlanningError, SolverError
from .node_config import (build_config, load_defaults, PARAMETERS, PlannerConfig,
                          REFERENCE_PARAMETERS, SOURCE_PARAMETERS, specs_with_defaults)
from .planner_lockstep import PlannerLockstepMixin
from .planning import limit_blas_threads, PlanningProblem, PlanResult, solve
from .recovery import RecoveryTracker
from .reference import Reference
from .replanning import (FROM_ROBOT, modelled_solve_time, Odometry as OdometryState,
                         OtherRobot, Outcome, Plan, ReplanSession, World)

__all__ = ['ParameterError', 'PlannerNode', 'main']

#: How long destroy_node waits for a solve in progress [s]: the worker is a daemon thread
#: that publishes nothing once stopped, so shutdown never waits for the solver.
_WORKER_JOIN_TIMEOUT = 0.2
# Samples kept for late joiners on wmr/trajectory, plan and wmr/planner_status (latched).
PLAN_HISTORY = 100
#: Longest wait for the plans of ``other_robots`` before the first plan [s].
OTHERS_TIMEOUT = 10.0
#: Longest wait for the controller's first event before replanning on the plan's clock [s].
ALIGN_WAIT = 5.0
#: Another robot whose controller runs its plan this much off the plan's stamp is replanned
#: against [s].
OTHER_CLOCK_REPLAN = 0.05
#: PlannerStatus reason of a plan, by what asked for it (others: 'replan').
PLAN_REASONS = {'start-up': 'initial', 'stall': 'stall', 'recovery': 'recovery',
                'wmr/plan': 'service', 'goal': 'goal', 'goal_retry': 'goal_retry'}


def refusal_reason(exc: Exception) -> str:
    """Return the PlannerStatus reason key of a failed plan."""
    if isinstance(exc, InfeasibleProblemError):
        text = str(exc)
        return ('start_inside_obstacle' if 'initial position' in text else 'infeasible')
    if isinstance(exc, SolverError):
        return 'solver_failed'
    return 'invalid' if isinstance(exc, PlanningError) else 'error'


class PlannerNode(PlannerLockstepMixin, Node):
    """The planner node; see the module docstring for topics and parameters.

    Raises
    ------
    ParameterError
        At construction, when a parameter is invalid (the node is destroyed again).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('planner_node', **kwargs)
        self._stop = False
        self._worker: threading.Thread | None = None
        try:
            source = NodeParameters(self, SOURCE_PARAMETERS)
            defaults, self._base_options = load_defaults(
                source['scenario_file'], source['robot_name'], self.get_namespace())
            self._params = NodeParameters(
                self, specs_with_defaults(defaults),
                lambda values: build_config(values, self._base_options),
                self._apply_parameters)
        except ParameterError:
            self.destroy_node()
            raise
        self._config: PlannerConfig = self._params.validated
        self._reference = self._config.reference
        self._obstacles = self._config.obstacles
        self._obstacle_stamp_ns: int | None = None  # None: centres at reference time 0
        self._others: dict[str, OtherRobot] = {}

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # The plans and statuses are latched with a history (PLAN_HISTORY): a late joiner
        # with depth 1 (a controller, RViz) gets the plan in force, a recorder (depth >= 1000)
        # every plan since the start, however late its discovery matched (a bag that joined
        # after the first replan lost the first plan; CI, 2026-12-24).
        history = QoSProfile(depth=PLAN_HISTORY, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._plan_pub = self.create_publisher(Path, 'plan', history)
        self._traj_pub = self.create_publisher(Trajectory, 'wmr/trajectory', history)
        self._marker_pub = self.create_publisher(MarkerArray, 'wmr/obstacle_markers', latched)
        self._status_pub = self.create_publisher(PlannerStatus, 'wmr/planner_status', history)
        self.last_status: PlannerStatus | None = None
        self._recovery = RecoveryTracker(self._config.max_recoveries)
        self._last_stall_ns: int | None = None
        self._stall_waiting = False  # a stall's replan waits for the first odometry sample
        self.stalls_seen = 0
        self._path_sub = self.create_subscription(
            Path, 'wmr/reference_path', self._on_reference_path,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        # Obstacles are latched world state, as the simulator subscribes to them.
        self._obstacle_sub = self.create_subscription(ObstacleArray, 'wmr/obstacles',
                                                      self._on_obstacles, latched)
        # Perception's tracks (issue 25): kept apart, joined when a plan is made.
        self._perceived = perceived.rows5([])
        self._perceived_ns: int | None = None
        self._perceived_planned: tuple[np.ndarray, int] | None = None
        self.create_subscription(ObstacleArray, 'wmr/perceived_obstacles', self._on_perceived,
                                 latched)
        self._srv = self.create_service(PlanTrajectory, 'wmr/plan', self._on_plan_request)
        # Other robots: their plans, and their controllers' clocks (a controller starts a plan
        # when it arrives, which can be seconds after its stamp: where robot i is at time T
        # is its plan at T - t0_i).
        self._other_plans: dict[str, tuple[np.ndarray, int | None, np.ndarray, float]] = {}
        self._other_origins: dict[str, int] = {}
        # Each other robot's clock relative to this robot's [ns] as the plan in force assumed
        # it (0: a common start); a replan is needed when it moves (_check_other_clocks).
        self._planned_offsets: dict[str, int] = {}
        for name in self._config.other_robots:
            base = '/' + name.strip('/') if name.strip('/') else ''
            self.create_subscription(Trajectory, f'{base}/wmr/trajectory',
                                     lambda msg, n=name: self._on_other_robot(n, msg), latched)
            self.create_subscription(
                TriggerEvent, f'{base}/wmr/events',
                lambda raw, n=name: self._on_other_event(n, self._decode_event(raw)),
                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self._odom_sub: Any = None
        self._odometry: OdometryState | None = None
        # Lockstep: replans timed by the solve-cost model in sim time, no wall deadline.
        self._session = (ReplanSession(solve_model=modelled_solve_time)
                         if self._config.lockstep else ReplanSession())
        self._last_periodic_ns = 0
        self._deferred: str | None = None
        self._periodic = self.create_timer(0.05, self._on_periodic)
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        # Goals (goal_pose): the goal in force, the reference built for it and its start.
        self._goals = goals.GoalTracker()
        self._goal_plan: tuple[Reference, np.ndarray] | None = None
        self._goal_waiting = False  # a goal waits for the first odometry sample
        self._goal_followed = -1    # plans_published when the goal's plan was last followed up
        self.frames = FrameBuffer()
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal,
                                 QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(TFMessage, 'tf_static', lambda m: self._on_tf(m, True),
                                 latched)
        if self._config.use_tf:
            self.create_subscription(TFMessage, 'tf', lambda m: self._on_tf(m, False),
                                     QoSProfile(depth=100,
                                                reliability=ReliabilityPolicy.RELIABLE))
        self._update_odometry_subscription()
        self._pending: str | None = None
        self._busy = False     # the worker is on a request (lockstep waits for it)
        if self._config.lockstep:
            self._start_lockstep()
        self.last_result: PlanResult | None = None
        self.plans_published = 0
        self.plans_failed = 0
        self._worker = threading.Thread(target=self._run_worker, name='planner_worker',
                                        daemon=True)
        self._worker.start()
        # The controller's events carry its clock: stamp - time = its t0, the reference
        # clock's origin as the robot runs it (it starts on receipt of the first plan).
        # Raw, decoded here: an event that does not decode is skipped, never fatal.
        events = self.create_subscription(
            TriggerEvent, 'wmr/events', lambda raw: self._on_event(self._decode_event(raw)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self._events_topic = events.topic_name
        self._waiting_for_others = bool(self._config.other_robots)
        if self._reference is not None and not self._waiting_for_others:
            self.request_plan('start-up')
        elif self._reference is not None:
            # The first plan avoids the robots planned before this one: wait for their plans
            # (at most OTHERS_TIMEOUT s, then plan without the missing ones, with a warning).
            self._others_timer = self.create_timer(OTHERS_TIMEOUT, self._on_others_timeout)
        source = (type(self._reference).__name__ if self._reference is not None
                  else 'none yet (wmr/reference_path)')
        self._publish_status(PlannerStatus.IDLE, '' if self._reference is not None
                             else 'no_reference', f'planner ready: reference {source}')
        self.get_logger().info(f'planner ready: reference {source}, '
                               f'{self._obstacles.shape[0]} obstacle(s), '
                               f'N = {self._config.nodes}, frame {self._config.frame_id!r}')

    # -- inputs ------------------------------------------------------------------------------

    def _apply_parameters(self, values: dict[str, Any], changed: list[str],
                          config: PlannerConfig) -> None:
        """Post-set: take the validated configuration and replan (the change was checked)."""
        names = set(changed)
        with self._lock:
            self._config = config
            if names & REFERENCE_PARAMETERS:
                self._reference = config.reference
                self._session.reset()
            if names & {'obstacles', 'obstacle_velocities'}:
                self._obstacles = config.obstacles
                self._obstacle_stamp_ns = None
        self._update_odometry_subscription()
        if config.replan and names - {'replan_on_change'}:
            self.request_plan('parameters changed')

    def _update_odometry_subscription(self) -> None:
        """Subscribe to ``odom`` while replanning is on (replans start from it), else not.

        With replanning off nothing reads odometry; not taking it spares a callback per
        sample (in lockstep, where replanning is off, one per tick of the run).
        """
        wanted = (self._config.replan or self._config.replan_rate > 0.0
                  or (self._config.replan_on_stall and self.stalls_seen > 0)
                  or self._goals.goal is not None)
        if wanted and self._odom_sub is None:
            # Best effort matches both reliable and best-effort odometry publishers. Raw: only
            # the stamp and pose are read (wmr_common.odometry_cdr, 1.5 us instead of 37 us).
            # Lockstep: a replan at tick S waits for the sample S (lost: the sim sends it again).
            self._odom_sub = self.create_subscription(
                Odometry, 'odom', self._on_odom,
                QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)
        elif not wanted and self._odom_sub is not None:
            self.destroy_subscription(self._odom_sub)
            self._odom_sub = None
            with self._lock:
                self._odometry = None

    def _on_reference_path(self, msg: Path) -> None:
        frame, planning = msg.header.frame_id.lstrip('/'), self._config.frame_id
        try:
            if frame and frame != planning:  # e.g. Nav2's global path, in map
                try:
                    pose = self.frames.lookup(planning, frame)
                except FrameError as exc:
                    raise goals.GoalError('reference_frame', f'path in frame {frame!r}, not '
                                          f'the planning frame {planning!r}, and no '
                                          f'transform: {exc}') from None
                for p in msg.poses:  # positions only: headings come from the geometry
                    p.pose.position.x, p.pose.position.y = (float(v) for v in pose.apply(
                        np.array([p.pose.position.x, p.pose.position.y])))
            reference = conversions.path_to_reference(msg, self._config.nominal_speed)
        except PlanningError as exc:
            line = f'ignoring wmr/reference_path: {exc}; the reference in force is kept'
            self.get_logger().error(line)
            self._publish_status(PlannerStatus.REFUSED, getattr(exc, 'reason', 'invalid'), line)
            return
        with self._lock:
            self._reference = reference
            self._session.reset()
            self._goals.clear()  # a reference from another stack replaces the goal
        if self._config.replan:
            self.request_plan('new reference path')

    def _on_tf(self, msg: TFMessage, static: bool) -> None:
        for line in add_transforms(self.frames, msg, static):
            self.get_logger().warning(line, throttle_duration_sec=5.0)

    def _refuse_goal(self, reason: str, text: str) -> None:
        line = f'goal refused: {text}; the plan in force is kept'
        self.get_logger().error(line)
        self._publish_status(PlannerStatus.REFUSED, reason, line)

    def _on_goal(self, msg: PoseStamped) -> None:
        """Take a goal (goal_pose): check it, express it in frame_id, plan it (worker)."""
        config = self._config
        p, q = msg.pose.position, msg.pose.orientation
        try:
            yaw, warning = goals.yaw_from_quaternion(q.x, q.y, q.z, q.w)
            frame = msg.header.frame_id.lstrip('/')
            pose = Pose2D(float(p.x), float(p.y), yaw)
            if frame and frame != config.frame_id:
                try:
                    pose = self.frames.transform_pose(config.frame_id, frame, pose)
                except FrameError as exc:
                    raise goals.GoalError('goal_frame', f'goal in frame {frame!r}, not the '
                                          f'planning frame {config.frame_id!r}, and no '
                                          f'transform: {exc}') from None
            goal = goals.Goal(pose.x, pose.y, pose.yaw)
            with self._lock:
                session = self._session
                origin = session.origin_ns if session.origin_ns is not None else self._now_ns()
                rows, _ = World(self._obstacles, self._obstacle_stamp_ns).at(
                    origin, session.reference_time(self._now_ns()) or 0.0)
            goals.check_goal_clear(goal, rows, config.robot_radius)
        except goals.GoalError as exc:
            self._refuse_goal(exc.reason, str(exc))
            return
        if warning:
            self.get_logger().warning(warning)
        self.get_logger().info(f'goal ({goal.x:.3f}, {goal.y:.3f}, {goal.yaw:.3f}) in '
                               f'{config.frame_id!r} (from {frame or config.frame_id!r})')
        with self._lock:
            self._goals.set(goal)
            waiting = self._odometry is None
            self._goal_waiting = waiting
        self._update_odometry_subscription()
        if not waiting:
            self.request_plan('goal')  # else on the first odometry sample (_on_odom)

    def _goal_reference(self, goal: goals.Goal, config: PlannerConfig,
                        odometry: OdometryState) -> Reference | None:
        """Build the goal's reference from the robot (None: refused) and make it current."""
        session = self._session
        try:
            start, t_start = goals.goal_start(
                session.plan, session.origin_ns, self._now_ns(), odometry,
                session.expected_solve_time(config.switch_lead))
            reference = goals.goal_reference(
                start, goal, min(config.nominal_speed, config.limits.v_max),
                goals.turn_rate(config.limits), t_start)
        except PlanningError as exc:
            self._refuse_goal('goal_invalid', str(exc))
            return None
        with self._lock:
            self._reference = reference
            self._goal_plan = (reference, start)
        return reference

    def _decode_event(self, raw: bytes) -> TriggerEvent | None:
        try:
            return deserialize_message(raw, TriggerEvent)
        except Exception as exc:  # a malformed event must not stop the planner
            self.get_logger().warning(f'skipping an event that does not decode: {exc!r}',
                                      throttle_duration_sec=10.0)
            return None

    def _on_event(self, msg: TriggerEvent | None) -> None:
        if msg is None:
            return
        stamp = ns_from_time(msg.header.stamp)
        if not stamp or not math.isfinite(msg.time):
            return
        with self._lock:
            # The plan in force stays (the controller runs it on its clock); later switch
            # times and stamps are on that clock. No replan is needed for it.
            self._session.align(stamp - int(round(msg.time * 1e9)))
        if msg.reason == 'stall':
            self._on_stall(stamp if self._config.lockstep else None)
        if self._config.other_robots:
            self._check_other_clocks()
        if self._config.lockstep:
            self._ls_on_event(int(msg.index))

    def _on_stall(self, stamp_ns: int | None = None) -> None:
        """Replan from the robot on the controller's stall (rate limited, by its stamp)."""
        self.stalls_seen += 1
        config = self._config
        if not config.replan_on_stall or self._session.plan is None:
            return
        with self._lock:
            backing_off = self._recovery.retry_at is not None
            at_goal = self._goals.reached
        if backing_off or at_goal:  # a back-off turning in place is slow on purpose: its end
            return                  # replans; a robot at its goal creeps the last centimetres
        now = self._now_ns() if stamp_ns is None else stamp_ns
        if (self._last_stall_ns is not None
                and now - self._last_stall_ns < config.stall_replan_interval * 1e9):
            return
        self._last_stall_ns = now
        if self._odom_sub is None:  # first stall with replanning off: odometry from now on
            self._update_odometry_subscription()
        with self._lock:
            waiting = self._odometry is None
            self._stall_waiting = waiting
        if not waiting:
            self.request_plan('stall')  # else on the first odometry sample (_on_odom)

    def _on_other_event(self, name: str, msg: TriggerEvent | None) -> None:
        if msg is None:
            return
        stamp = ns_from_time(msg.header.stamp)
        if not stamp or not math.isfinite(msg.time):
            return
        origin = stamp - int(round(msg.time * 1e9))
        with self._lock:
            known = self._other_origins.get(name)
            if known is not None and origin >= known - 20_000_000:
                return  # the least publishing delay is the best estimate of its t0
            self._other_origins[name] = origin
            self._update_other(name)
        self._check_other_clocks()

    @staticmethod
    def _clock_offsets(others: Any, own: int | None) -> dict[str, int]:
        """Each of ``others``' (OtherRobot) clock origin minus ``own`` [ns] (0: common start)."""
        return {other.name: (0 if other.origin_ns is None or own is None
                             else other.origin_ns - own) for other in others}

    def _check_other_clocks(self) -> None:
        """Replan when another robot runs its plan off the timing the plan in force assumed.

        Robots of one run start together, so a first plan times the others' first plans on
        this robot's clock; their controllers' events (and this robot's own) tell the truth.
        Checked once this robot's clock is known (its controller's first event; ALIGN_WAIT
        does not count: a controller waiting for a common start sends no event for as long as
        it waits), by more than ``OTHER_CLOCK_REPLAN``.
        """
        if not self._config.replan or self._session.plan is None or not (
                self._session.aligned or self.count_publishers(self._events_topic) == 0):
            return
        with self._lock:
            now = self._clock_offsets(self._others.values(), self._session.origin_ns)
            moved = [name for name, offset in now.items()
                     if abs(offset - self._planned_offsets.get(name, 0))
                     > OTHER_CLOCK_REPLAN * 1e9]
            self._planned_offsets.update(now)
        if moved:
            self.request_plan(f"clock of {moved[0]}'s controller")

    def _update_other(self, name: str) -> None:
        """Rebuild the timed plan of another robot (call with the lock held)."""
        if name not in self._other_plans:
            return
        offsets, stamp_origin, positions, radius = self._other_plans[name]
        origin = self._other_origins.get(name, stamp_origin)
        self._others[name] = OtherRobot(name, radius, offsets, positions, origin)

    def _clock_ready(self) -> bool:
        """Tell whether replans may run (the controller's clock, or none to wait for).

        True when the clock is aligned, no controller publishes events, or ALIGN_WAIT s
        passed without its first one.
        """
        session = self._session
        if session.aligned or session.origin_ns is None:
            return True
        if self.count_publishers(self._events_topic) == 0:
            return True
        return self._now_ns() - session.origin_ns > ALIGN_WAIT * 1e9

    def _on_others_timeout(self) -> None:
        self._others_timer.cancel()
        if self._waiting_for_others:
            self._waiting_for_others = False
            missing = [n for n in self._config.other_robots if n not in self._others]
            self.get_logger().warning(f'no plan from {missing} after {OTHERS_TIMEOUT:g} s: '
                                      'planning without them')
            self.request_plan('start-up')

    def _on_odom(self, raw: bytes) -> None:
        try:
            stamp, x, y, yaw = planar_pose_from_odometry_cdr(raw)
        except OdometryCdrError as exc:
            self.get_logger().error(f'ignoring odometry: {exc}', throttle_duration_sec=5.0)
            return
        pose = np.array([x, y, yaw])
        if not np.all(np.isfinite(pose)):
            self.get_logger().warning('ignoring odometry with a non-finite pose',
                                      throttle_duration_sec=5.0)
            return
        stamp = stamp or self.get_clock().now().nanoseconds
        config = self._config
        with self._lock:
            self._odometry = OdometryState(pose, stamp)
            stall, self._stall_waiting = self._stall_waiting, False
            goal, self._goal_waiting = self._goal_waiting, False
            reached = self._goals.check(pose, config.goal_tolerance_xy,
                                        config.goal_tolerance_yaw)
            unfinished = self._goal_unfinished(pose, config)
        if stall or goal:
            self.request_plan('goal' if goal else 'stall')
        if unfinished is not None:
            self._retry_goal(unfinished, pose, config)
        if config.lockstep:
            self._ls_on_odom(stamp)     # a tick; a replan staged at it waits for this sample
        if reached:
            target = self._goals.goal
            line = (f'goal ({target.x:.3f}, {target.y:.3f}, {target.yaw:.3f}) reached: robot at '
                    f'({x:.3f}, {y:.3f}, {yaw:.3f}) (goal_tolerance_xy '
                    f'{config.goal_tolerance_xy:g} m)')
            self.get_logger().info(line)
            self._publish_status(PlannerStatus.ARRIVED, 'goal', line)

    def _goal_unfinished(self, pose: np.ndarray, config: PlannerConfig) -> bool | None:
        """(Lock held.) The goal's plan ended short of it: True to retry, False when spent.

        None when there is nothing to do: no goal, it is reached or new, a request or a
        back-off is in hand, or this plan was already followed up.
        """
        session = self._session
        if (session.plan is None or self._pending is not None
                or self._recovery.retry_at is not None
                or self._goal_followed == self.plans_published
                or not self._goals.unfinished(pose, session.plan.end_time,
                                              session.reference_time(self._now_ns()),
                                              config.goal_tolerance_xy,
                                              config.goal_tolerance_yaw)):
            return None
        self._goal_followed = self.plans_published
        if self._goals.retries >= config.max_recoveries:
            return False
        self._goals.retry()
        return True

    def _retry_goal(self, retry: bool, pose: np.ndarray, config: PlannerConfig) -> None:
        """Plan the goal again from the robot, or say FAILED when the retries are spent."""
        target = self._goals.goal
        assert target is not None
        away = math.hypot(pose[0] - target.x, pose[1] - target.y)
        where = (f'the plan for goal ({target.x:.3f}, {target.y:.3f}, {target.yaw:.3f}) ended '
                 f'with the robot {away:.3f} m from it (goal_tolerance_xy '
                 f'{config.goal_tolerance_xy:g} m)')
        if retry:
            self.get_logger().warning(f'{where}: planning it again from the robot '
                                      f'({self._goals.retries} of {config.max_recoveries})')
            self.request_plan('goal_retry')
            return
        line = (f'goal not reached: {where} after {self._goals.retries} retries '
                f'(max_recoveries {config.max_recoveries}); send the goal again to retry')
        self.get_logger().error(line)
        self._publish_status(PlannerStatus.FAILED, 'goal_not_reached', line)

    def _on_periodic(self) -> None:
        if self._config.lockstep and not self._ls_releasing:
            return      # lockstep: at each tick, on the tick's time (planner_lockstep)
        if self._deferred is not None and self._clock_ready():
            why, self._deferred = self._deferred, None
            self.request_plan(why)
        with self._lock:
            due = self._recovery.due(self._session.reference_time(self._now_ns()))
        if due:
            self.request_plan('recovery')  # the back-off has ended: try again from there
        rate = self._config.replan_rate
        if rate <= 0.0 or self._session.plan is None:
            return
        now = self._now_ns()
        if now - self._last_periodic_ns >= 1e9 / rate:
            self._last_periodic_ns = now
            if self._config.lockstep:
                self.request_plan('periodic')
                return
            with self._wake:
                if self._pending is None:
                    self._pending = 'periodic'
                    self._wake.notify()

    def _on_obstacles(self, msg: ObstacleArray) -> None:
        if self._config.lockstep and self._ls_hold_obstacles(msg):
            return      # stamped ahead of the tick: taken at that tick (planner_lockstep)
        # Bad rows are refused one by one, the rest is used (issue 22, one rule in wmr_common).
        obstacles, refused = obstacle_rows_from_messages(msg.obstacles, 'wmr/obstacles')
        if refused:
            self.get_logger().error('; '.join(refused) + '; the rest is used')
        stamp = ns_from_time(msg.header.stamp) or self._now_ns()
        with self._lock:
            still = not np.any(obstacles[:, 3:5]) and not np.any(self._obstacles[:, 3:5])
            if (still and obstacles.shape == self._obstacles.shape
                    and np.allclose(obstacles, self._obstacles)):
                return  # the same still obstacles again (a latched re-delivery)
            self._obstacles = obstacles
            self._obstacle_stamp_ns = stamp
        if self._config.replan:
            self.request_plan('new obstacles')

    def _on_perceived(self, msg: ObstacleArray) -> None:
        rows, refused = obstacle_rows_from_messages(msg.obstacles, 'wmr/perceived_obstacles')
        if refused:
            self.get_logger().error('; '.join(refused) + '; the rest is used',
                                    throttle_duration_sec=2.0)
        stamp = ns_from_time(msg.header.stamp) or self._now_ns()
        with self._lock:
            self._perceived, self._perceived_ns = perceived.rows5(rows), stamp
            planned = self._perceived_planned
            session, config = self._session, self._config
            # Material only where the plan in force comes near (wmr_planner.perceived).
            terms = {} if session.plan is None or session.origin_ns is None else \
                perceived.plan_terms(session.plan.trajectory, session.origin_ns,
                                     self._now_ns(), self._perceived, stamp,
                                     config.robot_radius, config.margin, self._reference)
            material = perceived.material_change(
                None if planned is None else planned[0], None if planned is None
                else planned[1], self._perceived, stamp, **terms)
            if material:
                self._perceived_planned = (self._perceived, stamp)
        if material and self._config.replan:
            self.request_plan('perceived obstacles')

    def _on_other_robot(self, name: str, msg: Trajectory) -> None:
        if self._config.lockstep and self._ls_hold_plan(name, msg):
            return      # taken at the tick after the one it was published at
        if len(msg.t) < 2 or len(msg.x) != len(msg.t) or len(msg.y) != len(msg.t):
            self.get_logger().error(f'ignoring the trajectory of {name}: {len(msg.t)} times, '
                                    f'{len(msg.x)} x, {len(msg.y)} y')
            return
        stamp = ns_from_time(msg.header.stamp)
        reference_time = float(getattr(msg, 'reference_time', 0.0))
        offsets = np.round((reference_time + np.asarray(msg.t, dtype=float)) * 1e9
                           ).astype(np.int64)
        positions = np.column_stack([msg.x, msg.y]).astype(float)
        if not np.all(np.isfinite(positions)) or np.any(np.diff(offsets) <= 0):
            self.get_logger().error(f'ignoring the trajectory of {name}: non-finite positions '
                                    'or times not increasing')
            return
        # A replan is stamped on the clock its robot runs (its switch time); a first plan
        # (reference time 0) is not: its controller starts it at the run's common start.
        origin = stamp - int(round(reference_time * 1e9)) if reference_time > 0.0 else None
        with self._lock:
            self._other_plans[name] = (offsets, origin, positions, float(msg.robot_radius))
            self._update_other(name)
        if self._waiting_for_others:
            if all(n in self._others for n in self._config.other_robots):
                self._waiting_for_others = False
                self.request_plan('start-up')
        elif self._config.replan and self._session.plan is not None:
            self.request_plan(f'new plan of {name}')

    # -- planning ----------------------------------------------------------------------------

    def request_plan(self, why: str) -> None:
        """Ask the worker thread to (re)plan with the current inputs.

        A pending replan from the robot (a stall, a recovery's retry) is not replaced by
        another request: it plans with the current inputs too. Lockstep: a replan is staged
        and planned at the next tick (:mod:`wmr_planner.planner_lockstep`).
        """
        if self._config.lockstep and self._ls_stage(why):
            return
        with self._wake:
            if self._pending not in FROM_ROBOT or why in FROM_ROBOT:
                self._pending = why
            self._wake.notify()

    def _publish_status(self, state: int, reason: str, message: str) -> None:
        """Publish the planner's state on ``wmr/planner_status`` (latched)."""
        msg = PlannerStatus()
        msg.header.stamp = time_from_ns(self._now_ns())
        msg.header.frame_id = self._config.frame_id
        msg.state = int(state)
        msg.reason = reason
        msg.message = message
        with self._lock:
            if self._stop:
                return
            self._status_pub.publish(msg)
            self.last_status = msg

    def _refused(self, why: str, exc: Exception, config: PlannerConfig, obstacles: World,
                 odometry: OdometryState | None) -> None:
        """Report a failed plan (REFUSED); recover when no plan in force can be kept."""
        self.plans_failed += 1
        reason = refusal_reason(exc)
        text = (f'planning failed ({why}): {exc}' if reason != 'error'
                else f'planning failed unexpectedly ({why}): {exc!r}')
        self.get_logger().error(f'{text}; keeping the last good plan')
        self._publish_status(PlannerStatus.REFUSED, reason, f'{text}; keeping the last good plan')
        session = self._session
        if session.plan is None or reason == 'error':
            return
        now = self._now_ns()
        if why not in FROM_ROBOT and not session.plan_blocked(now, config, obstacles):
            return  # the plan in force still keeps the robot off the obstacles
        if odometry is None:
            self.get_logger().warning('no odometry received on odom: no recovery (a back-off '
                                      "needs the robot's pose)", throttle_duration_sec=10.0)
            return
        with self._lock:
            self._recovery.max_tries = config.max_recoveries
            exhausted = self._recovery.exhausted()
        if exhausted:
            line = (f'no plan from here after {self._recovery.tries} recovery attempt(s) '
                    f'(max_recoveries {config.max_recoveries}): {exc}')
            self.get_logger().error(line)
            self._publish_status(PlannerStatus.FAILED, 'no_plan', line)
            return
        try:
            outcome = session.recover(now, config, obstacles, odometry,
                                      f'recovery {self._recovery.tries + 1} of '
                                      f'{config.max_recoveries}: backing off')
        except PlanningError as backoff:
            line = f'no plan from here and no back-off: {backoff} (after: {exc})'
            self.get_logger().error(line)
            self._publish_status(PlannerStatus.FAILED, 'no_plan', line)
            return
        for line in outcome.warnings:
            self.get_logger().warning(line)
        self._publish(outcome, config, outcome.obstacles)
        with self._lock:
            n = self._recovery.started(outcome.plan.end_time)
        line = (f'recovering ({n} of {config.max_recoveries}) after {reason} ({why}): '
                f'{outcome.notes[0]}; replanning when it ends')
        self.get_logger().warning(line)
        self._publish_status(PlannerStatus.RECOVERING, 'recovery', line)

    def _run_worker(self) -> None:
        while True:
            if self._config.lockstep:
                with self._wake:
                    self._busy = False
                self._ls_worker_idle()
            with self._wake:
                while self._pending is None and not self._stop:
                    self._wake.wait()
                if self._stop:
                    return
                why, self._pending = self._pending, None
                self._busy = True
                config, reference = self._config, self._reference
                rows, stamp = perceived.merge(
                    self._obstacles, self._obstacle_stamp_ns, self._perceived,
                    self._perceived_ns, self._session.origin_ns if self._session.plan
                    is not None and self._session.origin_ns is not None else self._now_ns())
                obstacles = World(rows, stamp, tuple(self._others.values()))
                odometry = self._odometry
            if reference is None and not self._goals.new:
                self.get_logger().warning(f'cannot plan ({why}): no reference yet')
                continue
            if self._session.plan is not None and not self._clock_ready():
                # Replans wait for the controller's clock (its first event), so that their
                # switch times are on the clock the robot runs; the alignment replans.
                self._deferred = why
                continue
            with self._lock:
                goal = self._goals.take_new() if odometry is not None else None
            if goal is not None:
                why = 'goal_retry' if why == 'goal_retry' else 'goal'
                reference = self._goal_reference(goal, config, odometry)
            if reference is None:
                continue
            if self._goal_plan is not None and self._goal_plan[0] is reference:
                config = goals.goal_config(config, reference, self._goal_plan[1],
                                           config.goal_step)
            # The reference clock's origin the plan times the others on (a first plan: now).
            origin = self._session.origin_ns if self._session.plan is not None \
                else self._now_ns()
            try:
                outcome = self._plan(config, reference, obstacles, odometry, origin,
                                     why in FROM_ROBOT)
            except Exception as exc:  # PlanningError; and a worker must not die silently
                if not self._stop:
                    self._refused(why, exc, config, obstacles, odometry)
                continue
            if outcome is None:
                if why != 'periodic':
                    line = (f'no replan ({why}): the reference ends before a switch could '
                            'take effect')
                    self.get_logger().info(line)
                    if why in FROM_ROBOT:
                        self._publish_status(PlannerStatus.REFUSED, 'reference_ended', line)
                continue
            if self._stop:
                return
            for line in outcome.warnings:
                self.get_logger().warning(line)
            self._publish(outcome, config, outcome.obstacles)
            with self._lock:
                self._planned_offsets = self._clock_offsets(obstacles.others, origin)
                self._recovery.planned()
            if not self._stop:
                detail = ''.join(f'; {n}' for n in outcome.notes)
                line = f'planned ({why}){detail}: {outcome.plan.result.summary()}'
                # A plan still poor after the retries (sides.poor_plan) is said, not hidden.
                # Two call sites: rclpy refuses one call site at two severities (ValueError
                # 'Logger severity cannot be changed between calls'), which killed the worker.
                if outcome.plan.result.poor:
                    self.get_logger().warning(line)
                else:
                    self.get_logger().info(line)
                self._publish_status(PlannerStatus.PLANNED, PLAN_REASONS.get(why, 'replan'),
                                     line)

    def _now_ns(self) -> int:
        """Return the node clock [ns]; lockstep: the tick in hand (once there is one)."""
        tick = self.lockstep_tick if self._config.lockstep else None
        return self.get_clock().now().nanoseconds if tick is None else tick

    def _plan(self, config: PlannerConfig, reference: Reference, obstacles: World,
              odometry: OdometryState | None, first_ns: int,
              from_robot: bool = False) -> Outcome | None:
        def solve_fn(problem: PlanningProblem, options: Any, seed: Any) -> PlanResult:
            return solve(problem, options, seed=seed)

        if self._session.plan is None:
            # Stamped when solved: the controller starts it on arrival, about then.
            return self._session.first(first_ns, config, reference, obstacles, solve_fn,
                                       self._now_ns)
        return self._session.replan(self._now_ns(), config, reference, obstacles, odometry,
                                    solve_fn, self._now_ns, from_robot=from_robot)

    def _solve(self, config: PlannerConfig, reference: Reference,
               obstacles: np.ndarray) -> PlanResult:
        problem = PlanningProblem.create(
            reference, obstacles, nodes=config.nodes, horizon=config.horizon,
            robot_radius=config.robot_radius, margin=config.margin, weights=config.weights,
            limits=config.limits, initial_state=config.initial_pose)
        return solve(problem, config.options)

    def _publish(self, outcome: Outcome, config: PlannerConfig,
                 obstacles: np.ndarray) -> None:
        result = outcome.plan.result
        stamp = time_from_ns(outcome.stamp_ns)
        traj = conversions.trajectory_message(result, obstacles, config.robot_radius,
                                              config.margin, config.frame_id, stamp,
                                              outcome.plan.reference_time)
        path = conversions.path_message(result.trajectory, config.frame_id, stamp)
        markers = conversions.obstacle_markers(obstacles, config.robot_radius + config.margin,
                                               config.frame_id, stamp)
        with self._lock:
            if self._stop:  # shutting down: the publishers may be gone
                return
            self._session.accept(outcome)
            self._traj_pub.publish(traj)
            self._plan_pub.publish(path)
            self._marker_pub.publish(markers)
            self.last_result = result
            self.plans_published += 1

    def _on_plan_request(self, request: PlanTrajectory.Request,
                         response: PlanTrajectory.Response) -> PlanTrajectory.Response:
        with self._lock:
            config, reference, obstacles = self._config, self._reference, self._obstacles
        refused: list[str] = []       # bad obstacle rows: refused one by one, the rest used
        try:
            if request.reference.poses:
                speed = request.nominal_speed if request.nominal_speed > 0.0 \
                    else config.nominal_speed
                reference = conversions.path_to_reference(request.reference, speed)
            if request.use_obstacles:
                obstacles = obstacles_from_message(ObstacleArray(obstacles=request.obstacles),
                                                   refused, 'wmr/plan request')
                if refused:
                    self.get_logger().error('; '.join(refused) + '; the rest is used')
            if reference is None:
                raise PlanningError('no reference: give one in the request or configure one')
            result = self._solve(config, reference, obstacles)
        except ValueError as exc:  # PlanningError and bad obstacle values
            response.success = False
            response.message = str(exc)
            response.trajectory = Trajectory()
            response.trajectory.header.frame_id = config.frame_id
            response.trajectory.header.stamp = self.get_clock().now().to_msg()
            response.trajectory.status = str(exc)
            self.get_logger().error(f'wmr/plan request failed: {exc}')
            return response
        if request.publish:  # a plan of its own: it starts a new reference clock
            with self._lock:
                self._session.reset()
            self._publish(Outcome(Plan(result, 0.0), self._now_ns(), (), (), obstacles),
                          config, obstacles)
            with self._lock:
                self._recovery.planned()
            self._publish_status(PlannerStatus.PLANNED, 'service',
                                 f'planned (wmr/plan): {result.summary()}')
        response.success = True
        response.message = '; '.join(refused + [result.summary()])
        response.trajectory = conversions.trajectory_message(
            result, obstacles, config.robot_radius, config.margin, config.frame_id,
            self.get_clock().now().to_msg())
        return response

    def destroy_node(self) -> None:
        """Stop the worker thread (without waiting for a solve in progress), then destroy."""
        worker = self._worker
        if worker is not None:
            with self._wake:
                self._stop = True
                self._wake.notify()
            if worker.is_alive() and threading.current_thread() is not worker:
                worker.join(timeout=_WORKER_JOIN_TIMEOUT)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the planner node; exit code 2 on invalid parameters (one error line).

    ``--help`` prints the parameters and exits 0; a misspelt ``-p`` name is warned about,
    naming the closest declared parameter. BLAS runs single-threaded (small matrices).
    """
    argv = list(sys.argv if args is None else args)
    specs = SOURCE_PARAMETERS + PARAMETERS
    if print_help_if_asked(argv, 'planner_node', __doc__.split('\n\n')[0], specs):
        return 0
    blas = limit_blas_threads(1)  # noqa: F841 (held for the life of the process)
    stop = init_node_process(argv)   # signals only set a flag (wmr_common.node_main)
    for line in unknown_overrides(override_names(argv, 'planner_node'), specs):
        rclpy.logging.get_logger('planner_node').warning(line)
    node = None
    try:
        node = PlannerNode()
        spin_until_stopped(node, stop, events=node._config.lockstep)
    except ParameterError as exc:
        rclpy.logging.get_logger('planner_node').fatal(str(exc))
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
