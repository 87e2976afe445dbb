"""Figures of a run from its bag: tracking error, events, update reduction, safety (no rclpy).

A run's bag holds (under an optional namespace, e.g. ``/robot1``) ``odom`` and
``sim/ground_truth`` (nav_msgs/Odometry), ``sim/collisions`` (std_msgs/UInt32, cumulative),
``plan`` (nav_msgs/Path), ``wmr/trajectory`` (wmr_interfaces/Trajectory: the planned
zeta'_d with its controls, the reference zeta_d, the obstacles, r and epsilon),
``wmr/events`` (TriggerEvent, eq. 25) and ``wmr/critic`` (CriticState, eq. 26-28). Messages
are decoded from the bag's own schemas, so no ROS install is needed.

Time axis: the trajectory clock ``tau = stamp - t0``; t0 from the events' header stamps
minus their ``time`` fields (t_k - t_0), snapped to the odometry stamps (see
:attr:`RunData.t0`). Definitions:

- tracking window: ``0 <= tau <= tau_end``, ``tau_end`` the trajectory's duration, or the
  time of the first 'stop'/'end' event if that is earlier;
- ticks: odometry samples in the window (the controller samples at each, eq. 25);
- events: TriggerEvents in the window; update reduction ``1 - events / ticks``;
- tracking error at a tick: ``e = zeta - zeta'_d(tau)`` with zeta from odometry and the
  plan in force at that tick sampled exactly (``TimedTrajectory.sample``): every
  ``wmr/trajectory`` of the run, each from its ``reference_time`` (issue 12: a replan is in
  force from its switch time until the next one; bags from before the field have one plan,
  from 0) and composed by :func:`plan_in_force`; RMS and final of
  ``|e_p| = sqrt(e_x^2 + e_y^2)``, RMS of the wrapped heading error;
- min h_cbf: smallest ``h_cbf`` (eq. 15) the controller reported at an event;
- min obstacle clearance: ``min |p(t) - c(t)| - (R + r)`` over the ground-truth samples
  (odometry if there is none): the gap between the robot disc and the obstacles (< 0 =
  contact), each obstacle at its position at that sample: ``c(t) = (x, y) + (vx, vy)(t - s)``,
  ``s`` the stamp its ``(x, y)`` refer to (an ObstacleArray's header stamp; the trajectory's
  obstacles at reference time 0, t0). Moving obstacles come from ``sim/obstacles`` (the
  simulator's truth) when the bag has it, else from the trajectory and ``wmr/obstacles``;
  still ones (``vx = vy = 0``, and all of a bag recorded before the velocities) from every
  source, as before. Each tick is measured against the obstacle set in force at that tick:
  of each source (``wmr/trajectory``, ``wmr/obstacles``, ``sim/obstacles``) its latest
  message received at or before the tick's sample (the bag's log times: a message replaces
  its source's previous set from there on), the sources' sets together; a source's first
  message counts from the start of the bag when it was received or stamped before the
  tracking began (t0: a latched set the recorder may have got late). A moving obstacle of a
  trajectory message is at its ``(x, y)`` at that plan's reference time (``t0 +
  reference_time``: a replan's obstacles are at its switch time);
- lane half-width r_hw (eq. 15): given, or inferred from the events as the median of
  ``h_cbf + |eps_lat|``, eps_lat the lane distance of the event's pose (below);
- per-tick safety (issue 11), at every ground-truth sample in the tracking window:
  ``h_lane = r_hw - dist(p, path)`` with the distance to the path of the plan in force at
  that sample as a curve, the safety filter's own lane geometry (``wmr_common.lane``, issue
  22: the dense polyline of the exact arcs, nothing past its ends), and the obstacle
  clearance against the obstacles in force at that sample (above): the trajectory's, the
  latched ``wmr/obstacles`` and ``sim/obstacles`` (ObstacleArray; the simulator's own, when it
  publishes them); ``lane_exits`` counts entries into ``h_lane < 0``;
- ``filter_infeasible``: events flagged ``infeasible`` (TriggerEvent.infeasible; in bags
  before the flag, reason 'infeasible'): the safety filter found no input;
- what the run failed to do (issue 22 item 5, :mod:`wmr_bag.findings`): stalls, chatter,
  planner failures (``wmr/planner_status``), the filter's infeasible time, the distance of
  the end from the plan's end pose, the simulator's collision counts (with the least obstacle
  clearance and when); and ``unsafe_start`` (:func:`unsafe_start`). Each is a problem line
  when non-zero or true, as are a lane exit and ``min_h_cbf`` < 0.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np
import numpy.typing as npt

from wmr_bag.clearance import (obstacle_clearance, obstacle_periods,  # noqa: F401
                               obstacle_tracks, track_clearance)
from wmr_bag.findings import findings, infeasible_flags
from wmr_bag.reader import BagReader
from wmr_common.lane import LanePath
from wmr_common.unicycle import TimedTrajectory, wrap_angle

FloatArray = npt.NDArray[np.float64]
TOPICS = ('odom', 'sim/ground_truth', 'sim/collisions', 'sim/robot_collisions', 'cmd_vel',
          'plan', 'wmr/trajectory', 'wmr/events', 'wmr/critic', 'wmr/obstacles', 'sim/obstacles',
          'wmr/planner_status')


def topic_name(namespace: str, relative: str) -> str:
    """Return the full name of a relative topic under ``namespace`` ('' or '/robot1')."""
    namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{namespace}/{relative}'


def run_namespaces(topic_names: Any) -> list[str]:
    """Return the namespaces ('' or '/robot1') under which a bag holds a run's topics, sorted.

    A namespace counts when it has ``odom`` or ``wmr/events`` (a robot that moved or a
    controller that ran).
    """
    found = set()
    for name in topic_names:
        for relative in ('odom', 'wmr/events'):
            if name == '/' + relative or name.endswith('/' + relative):
                found.add(name[:-len(relative) - 1])
    return sorted(found)


def header_seconds(header: Any) -> float:
    """Return a decoded message header's stamp [s] (any object with ``stamp.sec/nanosec``)."""
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def quaternion_yaw(q: Any) -> float:
    """Return the yaw [rad] of a decoded quaternion (any object with ``x, y, z, w``)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


@dataclasses.dataclass
class RunData:
    """The decoded series of one run (times in seconds; see the module docstring)."""

    namespace: str = ''
    odom_t: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    odom: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    odom_u: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    truth_t: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    truth: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    collisions: int | None = None
    robot_collisions: int | None = None
    #: Stamps [s] at which ``sim/collisions`` and ``sim/robot_collisions`` rose (each rise's
    #: message has no stamp: the first ground-truth, else odometry, sample recorded at or
    #: after it, :func:`count_rises`); empty in a RunData made by hand.
    collision_onsets: list[float] = dataclasses.field(default_factory=list)
    robot_collision_onsets: list[float] = dataclasses.field(default_factory=list)
    plan_xy: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    trajectory: TimedTrajectory | None = None
    #: Every ``wmr/trajectory`` of the run that parsed, ``(reference_time, plan)`` in the order
    #: published: each sample's lane is the plan in force (:func:`lane_distances`).
    plans: list[tuple[float, TimedTrajectory]] = dataclasses.field(default_factory=list)
    reference_xy: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    obstacles: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    #: Velocities ``(vx, vy)`` of the trajectory's obstacles [m/s] (zeros in old bags), (M, 2).
    obstacle_velocities: FloatArray = dataclasses.field(
        default_factory=lambda: np.zeros((0, 2)))
    #: Still obstacles from ``wmr/obstacles`` and ``sim/obstacles`` (every message's, in addition).
    extra_obstacles: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    #: Moving obstacles of the topics, rows ``[x, y, R, vx, vy, s]`` (centre (x, y) at clock
    #: time s [s]): ``sim/obstacles``' if the bag has that topic, else ``wmr/obstacles``'.
    moving_obstacles: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 6)))
    #: True when the bag holds ``sim/obstacles`` (then its moving obstacles are the truth).
    simulator_obstacles: bool = False
    #: The obstacles with the stamps between which they are in force (:func:`load_run`),
    #: rows ``[x, y, R, vx, vy, s, start, end]``: centre ``(x, y) + (vx, vy)(t - s)``, counted
    #: at the samples with ``start <= t < end`` (stamp clock; +-inf: open). None (a RunData
    #: made by hand): ``obstacles``, ``extra_obstacles`` and ``moving_obstacles`` count on
    #: every tick.
    obstacle_periods: FloatArray | None = None
    robot_radius: float = 0.0
    margin: float = 0.0
    event_stamp: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    event_time: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    event_dt: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    event_reason: list[str] = dataclasses.field(default_factory=list)
    event_error: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    event_h: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    event_u: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    #: Per event: TriggerEvent.infeasible (the filter's fallback; False in bags before it).
    event_infeasible: npt.NDArray[np.bool_] = dataclasses.field(
        default_factory=lambda: np.zeros(0, dtype=bool))
    #: ``wmr/planner_status`` rows ``(stamp, state, reason, message)`` in the order received;
    #: None when the bag has no such topic (recorded before 2026-12-23).
    planner_status: list[tuple[float, int, str, str]] | None = None
    critic_stamp: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    critic_index: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    critic_weights: list[FloatArray] = dataclasses.field(default_factory=list)
    bag_duration: float = 0.0
    #: Messages on ``cmd_vel`` (events and keep-alive re-sends alike); None without the topic.
    cmd_vel_messages: int | None = None
    problems: list[str] = dataclasses.field(default_factory=list)

    @property
    def t0(self) -> float | None:
        """Start of the trajectory clock (stamp clock) [s], from the events and odometry.

        An event's ``time`` is ``t_k - t0``, ``t_k`` the stamp of the odometry sample it was
        computed at. Its header carries that stamp, so for events stamped with an odometry
        stamp (within 1 us; two or more) ``stamp - time`` is t0 itself (a common start need
        not lie on the odometry grid). Bags recorded before 2026-12-15 stamped events when
        they were published, after the sample was processed: ``stamp - time = t0 +
        latency``. The least latency bounds t0 from above; t0 was then an odometry stamp (of
        the sample that started the tracking), so it is the latest odometry stamp at or
        below that bound when one lies within an odometry period of it, else the bound.
        """
        if self.event_time.size == 0:
            return None
        origins = self.event_stamp - self.event_time
        if self.odom_t.size >= 2:
            at = np.clip(np.searchsorted(self.odom_t, self.event_stamp), 1, self.odom_t.size - 1)
            apart = np.minimum(np.abs(self.odom_t[at] - self.event_stamp),
                               np.abs(self.odom_t[at - 1] - self.event_stamp))
            on_grid = apart <= 1e-6
            if np.count_nonzero(on_grid) >= 2:
                return float(np.min(origins[on_grid]))
        bound = float(np.min(origins))
        if self.odom_t.size >= 2:
            k = int(np.searchsorted(self.odom_t, bound + 1e-9, side='right')) - 1
            period = float(np.median(np.diff(self.odom_t)))
            if k >= 0 and bound - self.odom_t[k] < period:
                return float(self.odom_t[k])
        return bound


def load_run(path: str | os.PathLike, namespace: str = '',
             reader: BagReader | None = None) -> RunData:
    """Decode the run topics of a bag (missing topics stay empty; see ``problems``)."""
    problems: list[str] = []
    reader = reader or BagReader(path, on_problem=problems.append)
    run = RunData(namespace=namespace, problems=problems)
    names = {topic_name(namespace, t): t for t in TOPICS}
    odom: list[tuple[float, ...]] = []
    truth: list[tuple[float, ...]] = []
    events: list[Any] = []
    critic: list[Any] = []
    trajectory = None
    plans: list[tuple[float, TimedTrajectory]] = []
    extra: list[tuple[float, float, float]] = []
    moving: dict[str, list[tuple[float, ...]]] = {'wmr/obstacles': [], 'sim/obstacles': []}
    # Every obstacles message: (source, log time [ns], header stamp, rows (x, y, R, vx, vy, s)).
    sets: list[tuple[str, int, float, list[tuple[float, ...]]]] = []
    received: dict[str, list[tuple[float, int]]] = {'odom': [], 'sim/ground_truth': []}
    statuses: list[tuple[float, int, str, str]] = []
    # (log time [ns], count) of every collision count message, per topic.
    counts: dict[str, list[tuple[int, int]]] = {'sim/collisions': [], 'sim/robot_collisions': []}
    cmd_topic = topic_name(namespace, 'cmd_vel')
    if cmd_topic in reader.topics:
        run.cmd_vel_messages = int(reader.topics[cmd_topic].message_count)
    for message, msg in reader.decoded(topics=[n for n in names if n in reader.topics
                                               and names[n] != 'cmd_vel']):
        kind = names[message.topic]
        if kind in ('odom', 'sim/ground_truth'):
            pose, twist = msg.pose.pose, msg.twist.twist
            row = (header_seconds(msg.header), pose.position.x, pose.position.y,
                   quaternion_yaw(pose.orientation), twist.linear.x, twist.angular.z)
            (odom if kind == 'odom' else truth).append(row)
            received[kind].append((row[0], message.log_time))
        elif kind == 'sim/collisions':
            run.collisions = max(int(msg.data), run.collisions or 0)
            counts[kind].append((message.log_time, int(msg.data)))
        elif kind == 'sim/robot_collisions':
            run.robot_collisions = max(int(msg.data), run.robot_collisions or 0)
            counts[kind].append((message.log_time, int(msg.data)))
        elif kind == 'plan':
            run.plan_xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses],
                                   dtype=float).reshape(-1, 2)
        elif kind == 'wmr/trajectory':
            trajectory = msg
            try:
                plans.append((float(getattr(msg, 'reference_time', 0.0)), TimedTrajectory(
                    np.asarray(msg.t, dtype=float),
                    np.column_stack([msg.x, msg.y, msg.theta]),
                    np.column_stack([msg.v, msg.omega]))))
            except ValueError as err:
                problems.append(f'trajectory message unusable: {err}')
            # (x, y) at the plan's reference time (t0 + reference_time; s filled in below).
            sets.append(('trajectory', message.log_time, header_seconds(msg.header), [
                (float(o.x), float(o.y), float(o.radius), float(getattr(o, 'vx', 0.0)),
                 float(getattr(o, 'vy', 0.0)), float(getattr(msg, 'reference_time', 0.0)))
                for o in msg.obstacles]))
        elif kind == 'wmr/events':
            events.append(msg)
        elif kind == 'wmr/critic':
            critic.append(msg)
        elif kind == 'wmr/planner_status':
            statuses.append((header_seconds(msg.header), int(msg.state), str(msg.reason),
                             str(msg.message)))
        elif kind in ('wmr/obstacles', 'sim/obstacles'):
            run.simulator_obstacles |= kind == 'sim/obstacles'
            rows: list[tuple[float, ...]] = []
            for o in msg.obstacles:
                circle = (float(o.x), float(o.y), float(o.radius))
                vx, vy = float(getattr(o, 'vx', 0.0)), float(getattr(o, 'vy', 0.0))
                rows.append(circle + (vx, vy, header_seconds(msg.header)))
                if vx or vy:
                    moving[kind].append(rows[-1])
                else:
                    extra.append(circle)
            sets.append((kind, message.log_time, header_seconds(msg.header), rows))
    if odom:
        arr = np.array(sorted(odom), dtype=np.float64)
        run.odom_t, run.odom, run.odom_u = arr[:, 0], arr[:, 1:4], arr[:, 4:6]
    if truth:
        arr = np.array(sorted(truth), dtype=np.float64)
        run.truth_t, run.truth = arr[:, 0], arr[:, 1:4]
    if trajectory is not None:
        t = np.asarray(trajectory.t, dtype=float)
        states = np.column_stack([trajectory.x, trajectory.y, trajectory.theta])
        controls = np.column_stack([trajectory.v, trajectory.omega])
        try:
            run.trajectory = (plan_in_force(plans) if len(plans) > 1 or plans and plans[0][0]
                              else TimedTrajectory(t, states, controls))
        except ValueError as err:
            problems.append(f'trajectory message unusable: {err}')
        run.plans = plans
        if plans and plans[0][0] > 0.0:
            # A latched plan replaced before the recorder joined: the bag starts with a replan.
            problems.append(f'the bag holds no plan before reference time {plans[0][0]:.3f} s '
                            '(the recorder joined after it was replaced): tracking errors '
                            'are measured from there')
        if len(trajectory.x_ref) and len(trajectory.x_ref) == len(trajectory.y_ref):
            run.reference_xy = np.column_stack([trajectory.x_ref, trajectory.y_ref])
        run.obstacles = np.array([[o.x, o.y, o.radius] for o in trajectory.obstacles],
                                 dtype=float).reshape(-1, 3)
        run.obstacle_velocities = np.array(
            [[float(getattr(o, 'vx', 0.0)), float(getattr(o, 'vy', 0.0))]
             for o in trajectory.obstacles], dtype=float).reshape(-1, 2)
        run.robot_radius = float(trajectory.robot_radius)
        run.margin = float(trajectory.margin)
    if events:
        events.sort(key=lambda e: (int(e.index), header_seconds(e.header)))
        run.event_stamp = np.array([header_seconds(e.header) for e in events])
        run.event_time = np.array([float(e.time) for e in events])
        run.event_dt = np.array([float(e.inter_event_time) for e in events])
        run.event_reason = [str(e.reason) for e in events]
        run.event_error = np.array([list(e.tracking_error) for e in events], dtype=float)
        run.event_h = np.array([float(e.h_cbf) for e in events])
        run.event_u = np.array([[float(e.v), float(e.omega)] for e in events])
        run.event_infeasible = np.array([bool(getattr(e, 'infeasible', False))
                                         for e in events], dtype=bool)
    if topic_name(namespace, 'wmr/planner_status') in reader.topics:
        run.planner_status = statuses
    if critic:
        critic.sort(key=lambda c: (int(c.event_index), header_seconds(c.header)))
        run.critic_stamp = np.array([header_seconds(c.header) for c in critic])
        run.critic_index = np.array([int(c.event_index) for c in critic], dtype=float)
        run.critic_weights = [np.asarray(c.weights, dtype=float) for c in critic]
    if extra:
        run.extra_obstacles = np.array(sorted(set(extra)), dtype=float).reshape(-1, 3)
    tracks = moving['sim/obstacles' if run.simulator_obstacles else 'wmr/obstacles']
    run.moving_obstacles = np.array(sorted(set(tracks)), dtype=float).reshape(-1, 6)
    samples = received['sim/ground_truth'] or received['odom']
    run.obstacle_periods = obstacle_periods(run, sets, samples)
    run.collision_onsets = count_rises(counts['sim/collisions'], samples)
    run.robot_collision_onsets = count_rises(counts['sim/robot_collisions'], samples)
    run.bag_duration = reader.duration_ns * 1e-9
    return run


def count_rises(counts: list[tuple[int, int]], samples: list[tuple[float, int]]) -> list[float]:
    """Return the stamps [s] at which a cumulative count rose, one per rise message.

    ``counts``: ``(log time [ns], count)`` of the count's messages (std_msgs/UInt32, no
    stamp); ``samples``: ``(stamp [s], log time [ns])`` of the ground truth (or odometry). A
    message whose count is above every earlier one is placed at the earliest stamp of the
    samples recorded at or after it (the physics step it was published after); one after the
    last sample is left out (its time is unknown).
    """
    if not counts or not samples:
        return []
    logs = np.array([log for _, log in samples], dtype=np.int64)
    order = np.argsort(logs, kind='stable')
    logs = logs[order]
    first_after = np.minimum.accumulate(
        np.array([stamp for stamp, _ in samples], dtype=float)[order][::-1])[::-1]
    out, most = [], 0
    for log, count in sorted(counts):
        if count > most:
            most = count
            k = int(np.searchsorted(logs, log, side='left'))
            if k < logs.size:
                out.append(float(first_after[k]))
    return out


def plan_in_force(plans: list[tuple[float, TimedTrajectory]]) -> TimedTrajectory:
    """Compose the plans of a run, in the order published, into the plan in force (issue 12).

    ``plans`` holds ``(reference_time, trajectory)`` with the trajectory's times from 0. Plan
    i is in force from ``s_i = max(reference_time_i, s_{i-1})`` until ``s_{i+1}``; the
    composite has a node at every ``s_i`` (plan i's state there) and plan i's nodes between,
    with plan i's controls, so sampling it is sampling the plan in force exactly.
    """
    starts: list[float] = []
    for reference_time, _ in plans:
        starts.append(max([reference_time] + starts[-1:]))
    times: list[float] = []
    states: list[FloatArray] = []
    controls: list[FloatArray] = []
    final: tuple[float, FloatArray] | None = None
    for i, (reference_time, traj) in enumerate(plans):
        shifted = TimedTrajectory(traj.t - traj.t[0] + reference_time, traj.states,
                                  traj.controls)
        begin = starts[i]
        end = starts[i + 1] if i + 1 < len(plans) else float(shifted.t[-1])
        if end <= begin or begin >= shifted.t[-1]:
            continue
        stop = min(end, float(shifted.t[-1]))  # past its end a plan holds its last state
        t = shifted.t
        seg = np.concatenate([[begin], t[(t > begin) & (t < stop)], [stop]])
        x, _ = shifted.sample(seg)
        _, u = shifted.sample(0.5 * (seg[:-1] + seg[1:]))
        times.extend(seg[:-1].tolist())
        states.extend(x[:-1])
        controls.extend(u)
        if stop < end:  # standing at its end until the next plan takes force
            times.append(stop)
            states.append(x[-1])
            controls.append(np.zeros(2))
        final = (end if stop < end else stop, x[-1])
    if final is None:
        raise ValueError('no plan is ever in force')
    times.append(final[0])
    states.append(final[1])
    return TimedTrajectory(np.array(times), np.array(states), np.array(controls))


def all_obstacles(run: RunData) -> FloatArray:
    """Every obstacle known to the run (trajectory, wmr/obstacles, sim/obstacles), (M, 3).

    Moving obstacles at the ``(x, y)`` of their messages (for drawing).
    """
    rows = {tuple(float(v) for v in row) for row in run.obstacles}
    rows |= {tuple(float(v) for v in row) for row in run.extra_obstacles}
    rows |= {tuple(float(v) for v in row[:3]) for row in run.moving_obstacles}
    return np.array(sorted(rows), dtype=float).reshape(-1, 3)


def path_distance(points: FloatArray, trajectory: TimedTrajectory,
                  samples_per_interval: int = 4) -> FloatArray:
    """Distance of each point (K, 2) from the path of ``trajectory`` [m], (K,).

    The lane geometry of the safety filter itself (:class:`wmr_common.lane.LanePath`, issue
    22): the dense polyline of the exact arcs, no extension past either end (a point beyond
    an end is measured to the end point), the exact minimum over every segment. NaN where
    the path is a point.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return LanePath(trajectory, samples_per_interval).distances(p[:, 0], p[:, 1])


def _plan_lanes(run: RunData) -> tuple[FloatArray, list[LanePath]] | None:
    """Each plan's start of force ``s_i`` (as :func:`plan_in_force`) and lane; None: one plan."""
    if len(run.plans) < 2:
        return None
    starts: list[float] = []
    for reference_time, _ in run.plans:
        starts.append(max([reference_time] + starts[-1:]))
    return np.array(starts), [LanePath(traj) for _, traj in run.plans]


def lane_distances(run: RunData, tau: FloatArray, points: FloatArray) -> FloatArray:
    """Distance [m] of each point (K, 2) from the plan in force at its trajectory time tau.

    What the safety filter enforced there: the lane of the plan it had then, the whole plan
    (the controller's filter takes each plan whole at its switch time ``s_i``; before the
    first switch, the first plan). A run with one plan (or none known by message, a RunData
    made by hand) is measured against ``run.trajectory``. NaN where the plan is a point.
    """
    tau = np.asarray(tau, dtype=float).ravel()
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    lanes = _plan_lanes(run)
    if lanes is None:
        if run.trajectory is None:
            return np.full(p.shape[0], np.nan)
        return path_distance(p, run.trajectory)
    starts, paths = lanes
    which = np.maximum(np.searchsorted(starts, tau + 1e-9, side='right') - 1, 0)
    out = np.full(p.shape[0], np.nan)
    for i in np.unique(which):
        rows = which == i
        out[rows] = paths[int(i)].distances(p[rows, 0], p[rows, 1])
    return out


def tick_safety(run: RunData, lane_half_width: float | None) -> dict[str, Any]:
    """Per-tick h_lane and obstacle clearance from the ground truth (module docstring)."""
    t0, end = run.t0, tracking_window_end(run)
    path, stamps = (run.truth, run.truth_t) if run.truth.size else (run.odom, run.odom_t)
    out: dict[str, Any] = {'min_h_lane': None, 'lane_exits': None,
                           'min_obstacle_clearance': None}
    if path.size == 0:
        return out
    window = np.ones(stamps.shape[0], dtype=bool)
    if t0 is not None and end is not None:
        window = (stamps >= t0 - 1e-6) & (stamps <= t0 + end + 1e-6)
    _, gaps = obstacle_clearance(run)
    if np.any(np.isfinite(gaps)):
        out['min_obstacle_clearance'] = float(np.min(gaps))
    if lane_half_width is None or run.trajectory is None or not np.any(window):
        return out
    tau = stamps[window] - (t0 if t0 is not None else 0.0)
    h = lane_half_width - lane_distances(run, tau, path[window, :2])
    if not np.any(np.isfinite(h)):
        return out                          # the plans are points: no lane
    outside = h < 0.0
    out['min_h_lane'] = float(np.nanmin(h))
    out['lane_exits'] = int(outside[0]) + int(np.count_nonzero(outside[1:] & ~outside[:-1]))
    return out


def tracking_window_end(run: RunData) -> float | None:
    """``tau_end``: trajectory duration, or the first 'stop'/'end' event if earlier [s]."""
    if run.trajectory is None:
        return float(run.event_time.max()) if run.event_time.size else None
    end = run.trajectory.t[-1]
    for time, reason in zip(run.event_time, run.event_reason):
        if reason in ('stop', 'end'):
            end = min(end, time)
            break
    return float(end)


def tracking_errors(run: RunData) -> tuple[FloatArray, FloatArray]:
    """Trajectory times tau (K,) and errors e = zeta - zeta'_d(tau) (K, 3) at the ticks."""
    t0, end = run.t0, tracking_window_end(run)
    if t0 is None or end is None or run.trajectory is None or run.odom_t.size == 0:
        return np.zeros(0), np.zeros((0, 3))
    tau = run.odom_t - t0
    # From the first plan's start: 0, or a replan's reference time when the bag has no plan
    # before it.
    keep = (tau >= float(run.trajectory.t[0]) - 1e-6) & (tau <= end + 1e-6)
    tau = tau[keep]
    desired, _ = run.trajectory.sample(tau)
    error = run.odom[keep] - desired
    error[:, 2] = wrap_angle(error[:, 2])
    return tau, error


def lateral_errors(run: RunData) -> FloatArray:
    """Lateral errors eps_lat [m] of the events: the lane distance d of their poses.

    The event's pose is zeta'_d(t_k) plus its tracking error (the measured pose); its
    distance from the plan in force at t_k is the shared lane's (:func:`lane_distances`),
    the ``d`` of the controller's ``h_cbf = r_hw - |d|``, eq. (15).
    """
    if run.trajectory is None or run.event_time.size == 0:
        return np.zeros(0)
    desired, _ = run.trajectory.sample(run.event_time)
    return lane_distances(run, run.event_time, desired[:, :2] + run.event_error[:, :2])


def infer_lane_half_width(run: RunData) -> float | None:
    """r_hw of eq. (15) from the events: median of h_cbf + |eps_lat| (None without events)."""
    lateral = lateral_errors(run)
    if lateral.size == 0:
        return None
    width = run.event_h + np.abs(lateral)
    width = width[np.isfinite(width)]
    if width.size == 0:
        return None
    return float(np.median(width))


def stamp_gaps(stamps: FloatArray, label: str, ticks: float = 2.0) -> list[str]:
    """Problem lines for gaps between consecutive stamps longer than ``ticks`` periods.

    The period is the median spacing of ``stamps`` [s]. A gap in ``odom`` is odometry that
    was not published or not recorded; a gap in ``sim/ground_truth`` is physics that stood
    still (the simulator dropped time it could not keep up with).
    """
    if stamps.size < 3:
        return []
    diffs = np.diff(stamps)
    period = float(np.median(diffs))
    if not period > 0:
        return []
    lines = []
    for k in np.flatnonzero(diffs > ticks * period + 1e-6):
        lines.append(f'{label} gap of {diffs[k]:.3f} s ({diffs[k] / period:.0f} ticks of '
                     f'{period * 1000.0:g} ms), {stamps[k] - stamps[0]:.3f} s after its first '
                     f'sample')
    return lines


#: Reasons of the events the trigger (eq. 25) fires, which keep min_inter_event_time (the
#: controller's records.REASON_CLASS; wmr_bag cannot import the controller).
TRIGGER_REASONS = frozenset({'trigger', 'max_interval'})


def summarize(run: RunData, lane_half_width: float | None = None) -> dict[str, Any]:
    """Return the summary figures of a run (JSON-friendly; None where not available)."""
    tau, error = tracking_errors(run)
    end = tracking_window_end(run)
    in_window = (run.event_time <= end + 1e-6) if end is not None else run.event_time >= 0
    events = int(np.count_nonzero(in_window))
    ticks = int(tau.size)
    position = np.hypot(error[:, 0], error[:, 1])
    inferred = infer_lane_half_width(run)
    safety = tick_safety(run, lane_half_width if lane_half_width is not None else inferred)
    reasons: dict[str, int] = {}
    for reason, inside in zip(run.event_reason, in_window):
        if inside:
            reasons[reason] = reasons.get(reason, 0) + 1
    dt = run.event_dt[in_window][1:] if events > 1 else np.zeros(0)
    # Zeno check (issue 26): the controller holds min_inter_event_time for trigger events
    # only; events of the exempt reasons (first, safety, stall, stop, resume, replan, end)
    # may follow one tick apart, and are counted apart.
    window_reasons = [r for r, inside in zip(run.event_reason, in_window) if inside][1:]
    is_trigger = np.array([r in TRIGGER_REASONS for r in window_reasons], dtype=bool)
    trigger_dt = dt[is_trigger] if dt.size else dt
    tick = float(np.median(np.diff(run.odom_t))) if run.odom_t.size > 1 else None
    one_tick = int(np.count_nonzero(trigger_dt <= 1.5 * tick)) if tick and dt.size else 0
    exempt_one_tick = (int(np.count_nonzero(dt[~is_trigger] <= 1.5 * tick))
                       if tick and dt.size else 0)
    width = lane_half_width if lane_half_width is not None else inferred
    found, truths = findings(run)
    summary = {
        'namespace': run.namespace,
        'ticks': ticks,
        'events': events,
        'events_by_reason': reasons,
        'update_reduction': (1.0 - events / ticks) if ticks else None,
        'cmd_vel_messages': run.cmd_vel_messages,
        'message_reduction': (1.0 - run.cmd_vel_messages / ticks
                              if ticks and run.cmd_vel_messages is not None else None),
        'rms_tracking_error': float(np.sqrt(np.mean(position ** 2))) if ticks else None,
        'final_tracking_error': float(position[-1]) if ticks else None,
        'rms_heading_error': float(np.sqrt(np.mean(error[:, 2] ** 2))) if ticks else None,
        'max_tracking_error': float(position.max()) if ticks else None,
        'min_h_cbf': float(run.event_h[in_window].min()) if events else None,
        'min_obstacle_clearance': safety['min_obstacle_clearance'],
        'min_h_lane': safety['min_h_lane'],
        'lane_exits': safety['lane_exits'],
        'filter_infeasible': (int(np.count_nonzero(infeasible_flags(run)))
                              if run.event_reason else None),
        'collisions': run.collisions,
        'robot_collisions': run.robot_collisions,
        'duration': float(tau[-1] - tau[0]) if ticks else None,
        'tracking_window_end': end,
        'bag_duration': run.bag_duration,
        'mean_inter_event_time': float(dt.mean()) if dt.size else None,
        'max_inter_event_time': float(dt.max()) if dt.size else None,
        'min_inter_event_time': float(trigger_dt.min()) if trigger_dt.size else None,
        'one_tick_intervals': one_tick if trigger_dt.size else None,
        'exempt_one_tick_intervals': exempt_one_tick if dt.size else None,
        'lane_half_width': lane_half_width if lane_half_width is not None else inferred,
        'lane_half_width_source': ('given' if lane_half_width is not None
                                   else 'inferred' if inferred is not None else None),
        'robot_radius': run.robot_radius,
        'margin': run.margin,
        **found,
        'unsafe_start': unsafe_start(run, width),
        'problems': list(run.problems) + stamp_gaps(run.odom_t, 'odometry')
        + stamp_gaps(run.truth_t, 'physics (sim/ground_truth)'),
    }
    summary['problems'] += safety_problems(summary) + truths
    return summary


def safety_problems(summary: dict[str, Any]) -> list[str]:
    """Problem lines of a summary's safety figures: lane exits, h_cbf < 0, an unsafe start."""
    lines = []
    if summary.get('unsafe_start'):
        lines.append('unsafe start: the robot started outside the set the safety filter keeps '
                     '(the filter said so, or the ground truth starts outside the lane or in '
                     'contact with an obstacle)')
    if summary.get('lane_exits'):
        lines.append(f"lane exit: the robot left the lane {summary['lane_exits']} time(s) "
                     f"(ground truth; min h_lane {summary['min_h_lane']:.3f} m)")
    h_cbf = summary.get('min_h_cbf')
    if h_cbf is not None and h_cbf < 0.0:
        lines.append(f'min h_cbf {h_cbf:.3f} m < 0: the controller measured the robot outside '
                     'its lane')
    return lines


def unsafe_start(run: RunData, lane_half_width: float | None) -> bool | None:
    """Tell whether the run started outside the kept set of the filter (None: no data).

    The filter's word (an event with reason 'unsafe_start'), or the ground truth's (odometry
    if there is none) first sample of the tracking window outside the lane (distance from the
    path above r_hw) or in contact with an obstacle.
    """
    if 'unsafe_start' in run.event_reason:
        return True
    t0 = run.t0
    path, stamps = (run.truth, run.truth_t) if run.truth.size else (run.odom, run.odom_t)
    if t0 is None or stamps.size == 0:
        return None if not run.event_reason else False
    first = int(np.searchsorted(stamps, t0 - 1e-6))
    if first >= stamps.size:
        return False
    if lane_half_width is not None and run.trajectory is not None:
        # The lane of the plan in force at that sample, as h_lane (:func:`lane_distances`).
        distance = lane_distances(run, stamps[first:first + 1] - t0, path[first:first + 1, :2])
        if float(distance[0]) > lane_half_width:
            return True
    _, gaps = obstacle_clearance(run)
    return bool(gaps.size > first and gaps[first] < 0.0)
