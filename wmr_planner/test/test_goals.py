"""Goal poses as references (issue 24 item 2): quaternions, obstacles, the reference, arrival."""

import math
import pathlib
import sys

import numpy as np
import pytest

from wmr_planner.goals import (arrived, check_goal_clear, Goal, goal_config, goal_reference,
                               goal_start, GoalError, GoalTracker, turn_rate,
                               yaw_from_quaternion)
from wmr_planner.node_config import build_config, PARAMETERS
from wmr_planner.planning import PlannerOptions, solve
from wmr_planner.reference import LineReference
from wmr_planner.replanning import Odometry, ReplanSession

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import min_clearance  # noqa: E402, I100

S = 1_000_000_000  # ns per s


def _config(**changes):
    values = {spec.name: spec.check(spec.declared_default() if spec.default != 'double_array'
                                    else []) for spec in PARAMETERS}
    values.update(nodes=100, **changes)
    return build_config(values, PlannerOptions())


def _solve(problem, options, seed):
    return solve(problem, options, seed=seed)


def _quaternion(yaw, scale=1.0):
    return (0.0, 0.0, scale * math.sin(yaw / 2.0), scale * math.cos(yaw / 2.0))


@pytest.mark.parametrize('yaw', [0.0, 0.7, -2.0, math.pi - 1e-3, -math.pi + 1e-3])
def test_yaw_of_a_unit_quaternion_is_its_rotation_about_z(yaw):
    got, warning = yaw_from_quaternion(*_quaternion(yaw))
    assert warning is None
    assert abs(math.remainder(got - yaw, 2.0 * math.pi)) < 1e-9
    # Oracle: the rotation matrix's first column is (cos yaw, sin yaw, 0).
    x, y, z, w = _quaternion(yaw)
    assert math.isclose(math.cos(got), 1.0 - 2.0 * (y * y + z * z), abs_tol=1e-9)
    assert math.isclose(math.sin(got), 2.0 * (x * y + w * z), abs_tol=1e-9)


def test_a_non_unit_quaternion_is_normalised_with_a_warning():
    got, warning = yaw_from_quaternion(*_quaternion(1.2, scale=3.0))
    assert math.isclose(got, 1.2, abs_tol=1e-9)
    assert warning is not None and 'norm 3' in warning and 'normalised' in warning
    # Within the tolerance: no warning.
    assert yaw_from_quaternion(*_quaternion(1.2, scale=1.0 + 1e-4))[1] is None


@pytest.mark.parametrize('q', [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, float('nan'), 1.0),
                               (0.0, 0.0, 0.0, float('inf'))])
def test_a_zero_or_non_finite_quaternion_is_refused(q):
    with pytest.raises(GoalError, match='not a rotation') as info:
        yaw_from_quaternion(*q)
    assert info.value.reason == 'goal_orientation'
    assert '\n' not in str(info.value)


def test_a_goal_inside_an_obstacle_is_refused_naming_it():
    rows = np.array([[5.0, 5.0, 0.5], [2.0, 0.0, 0.3]])
    r = 0.2
    check_goal_clear(Goal(2.0 + 0.3 + r + 0.01, 0.0, 0.0), rows, r)  # just clear: accepted
    with pytest.raises(GoalError, match=r'inside obstacle 1 at \(2\.000, 0\.000\)') as info:
        check_goal_clear(Goal(2.0 + 0.3 + r - 0.01, 0.0, 0.0), rows, r)
    assert info.value.reason == 'goal_in_obstacle'
    with pytest.raises(GoalError) as info:
        check_goal_clear(Goal(float('nan'), 0.0, 0.0), rows, r)
    assert info.value.reason == 'goal_invalid'
    check_goal_clear(Goal(0.0, 0.0, 0.0), np.zeros((0, 5)), r)  # no obstacle: accepted


def _derivative_residual(reference):
    """Max |zeta_d' - f(zeta_d, u_d)| of eq. (1) along the reference (finite differences)."""
    t = np.linspace(0.0, reference.duration, 20001)
    states, controls = reference.sample(t)
    mid = 0.5 * (t[:-1] + t[1:])
    ms, mc = reference.sample(mid)
    d = np.diff(states, axis=0) / np.diff(t)[:, None]
    f = np.column_stack([mc[:, 0] * np.cos(ms[:, 2]), mc[:, 0] * np.sin(ms[:, 2]), mc[:, 1]])
    # Skip the samples straddling a segment's end (the controls jump there).
    ok = np.ones(mid.size, bool)
    ok[np.searchsorted(mid, reference.t)[1:-1] - 1] = False
    ok[np.clip(np.searchsorted(mid, reference.t)[1:-1], 0, mid.size - 1)] = False
    return float(np.max(np.abs(d - f)[ok]))


def test_the_goal_reference_is_feasible_and_ends_at_the_goal_pose():
    start = np.array([0.0, 0.0, 0.3 + 4.0 * math.pi])   # its branch is kept
    goal = Goal(3.0, 4.0, -2.5)
    ref = goal_reference(start, goal, speed=0.5, rate=0.75, start_time=2.0)
    line = math.atan2(4.0, 3.0)
    turn2 = abs(math.remainder(-2.5 - line, 2 * math.pi))
    # Oracle: hold, 5 m at 0.5 m/s along the line, turn, hold.
    assert ref.duration == pytest.approx(2.0 + 10.0 + turn2 / 0.75 + 1.0)
    states, controls = ref.sample([0.0, 1.9, ref.duration])
    along = np.array([0.0, 0.0, line + 4.0 * math.pi])     # the line's heading, start's branch
    np.testing.assert_allclose(states[0], along, atol=1e-12)
    np.testing.assert_allclose(states[1], along, atol=1e-12)   # held until start_time
    np.testing.assert_allclose(ref.sample(7.0)[0][0, :2], [1.5, 2.0], atol=1e-12)
    np.testing.assert_allclose(controls[:2], 0.0, atol=1e-12)
    np.testing.assert_allclose(states[2, :2], [3.0, 4.0], atol=1e-12)
    assert abs(math.remainder(states[2, 2] - (-2.5), 2 * math.pi)) < 1e-12
    assert abs(states[2, 2] - start[2]) < 2 * math.pi      # unwrapped from the start's branch
    t = np.linspace(0.0, ref.duration, 2001)
    _, u = ref.sample(t)
    assert np.max(np.abs(u[:, 1])) == pytest.approx(0.75)
    assert np.max(u[:, 0]) == pytest.approx(0.5) and np.min(u[:, 0]) >= 0.0
    assert _derivative_residual(ref) < 1e-6                  # Assumption 1


def test_a_goal_at_the_start_is_a_turn_in_place_or_a_hold():
    ref = goal_reference([1.0, 1.0, 0.0], Goal(1.0, 1.0, 1.0), 0.5, 0.5)
    assert ref.duration == pytest.approx(2.0 + 1.0)
    ref = goal_reference([1.0, 1.0, 0.0], Goal(1.0, 1.0, 0.0), 0.5, 0.5)
    assert ref.duration == pytest.approx(1.0)
    with pytest.raises(ValueError, match='speed'):
        goal_reference([0.0, 0.0, 0.0], Goal(1.0, 0.0, 0.0), 0.0, 0.5)
    with pytest.raises(ValueError, match='start'):
        goal_reference([0.0, float('nan'), 0.0], Goal(1.0, 0.0, 0.0), 0.5, 0.5)


def test_turn_rate_is_a_fraction_of_the_smaller_bound():
    assert turn_rate(_config(omega_min=-1.0, omega_max=1.5).limits) == pytest.approx(0.5)


@pytest.mark.parametrize('pose, tol_yaw, expected', [
    ([2.95, 1.0, 0.0], 0.0, True), ([2.89, 1.0, 0.0], 0.0, False),
    ([3.0, 1.0, math.pi - 0.05], 0.1, True),      # goal yaw -pi + 0.02: wraps
    ([3.0, 1.0, 2.9], 0.1, False), ([3.0, 1.0, 2.9], 0.0, True),
    ([float('nan'), 1.0, 0.0], 0.0, False)])
def test_arrival_is_within_the_position_and_optional_heading_tolerance(pose, tol_yaw,
                                                                       expected):
    assert arrived(pose, Goal(3.0, 1.0, -math.pi + 0.02), 0.1, tol_yaw) is expected


def test_goal_tracker_reports_arrival_once_and_a_new_goal_replaces_the_old():
    tracker = GoalTracker()
    assert not tracker.check([0.0, 0.0, 0.0], 0.1)
    tracker.set(Goal(0.0, 0.0, 0.0))
    assert not tracker.check([0.0, 0.0, 0.0], 0.1)     # not planned yet
    assert tracker.take_new() == Goal(0.0, 0.0, 0.0) and tracker.take_new() is None
    assert tracker.check([0.05, 0.0, 0.0], 0.1)
    assert not tracker.check([0.0, 0.0, 0.0], 0.1)     # once
    tracker.set(Goal(5.0, 0.0, 0.0))
    assert tracker.take_new() is not None
    assert not tracker.check([0.0, 0.0, 0.0], 0.1)     # the old goal no longer counts
    assert tracker.check([4.95, 0.0, 0.0], 0.1) and tracker.count == 2


def test_goal_start_predicts_the_robot_to_the_switch_time():
    session = ReplanSession()
    outcome = session.first(0, _config(), LineReference(speed=0.5, duration=20.0),
                            np.zeros((0, 3)), _solve)
    session.accept(outcome)
    odom = Odometry(np.array([2.0, 0.1, 0.0 + 2 * math.pi]), 4 * S)
    state, t_start = goal_start(session.plan, session.origin_ns, 5 * S, odom, 0.5)
    assert t_start == pytest.approx(5.5)
    # The plan drives along +x at about 0.5 m/s: 1.5 s on from the odometry pose.
    assert state[0] == pytest.approx(2.0 + 0.5 * 1.5, abs=0.02)
    assert state[1] == pytest.approx(0.1, abs=0.02)
    assert abs(state[2]) < 0.05                          # the plan's branch, not 2 pi
    # No plan in force: the odometry pose at reference time 0.
    state, t_start = goal_start(None, None, 5 * S, odom, 0.5)
    np.testing.assert_array_equal(state, odom.pose)
    assert t_start == 0.0


def test_a_goal_is_planned_round_an_obstacle_and_a_second_replaces_it_mid_run():
    """First goal as a first plan, a second one as a replan on the running clock."""
    config = _config(nominal_speed=0.5)
    r, eps = config.robot_radius, config.margin
    rows = np.array([[2.0, 0.05, 0.3, 0.0, 0.0]])
    rate = turn_rate(config.limits)
    session = ReplanSession()
    odom = Odometry(np.array([0.0, 0.0, 0.0]), 0)
    goal = Goal(4.0, 0.0, 0.0)
    start, t0 = goal_start(session.plan, session.origin_ns, 0, odom, 0.3)
    ref = goal_reference(start, goal, config.nominal_speed, rate, t0)
    first = session.first(0, goal_config(config, ref, start, 0.2), ref, rows, _solve)
    session.accept(first)
    traj = first.plan.trajectory
    assert first.plan.reference_time == 0.0
    assert math.hypot(traj.states[-1, 0] - 4.0, traj.states[-1, 1]) < 0.1
    # Oracle: the clearance of the dense roll-out to the obstacle (eq. 9).
    assert min_clearance(traj.dense(20)[1], rows[:, :3], r) >= eps - 1e-3
    # A second goal at reference time 3 s: a replan from the robot on the plan, not a reset.
    robot = traj.sample(3.0)[0]
    odom = Odometry(robot, 3 * S)
    goal2 = Goal(2.0, 2.0, math.pi / 2)
    start, t_start = goal_start(session.plan, session.origin_ns, 3 * S, odom,
                                session.expected_solve_time(config.switch_lead))
    ref2 = goal_reference(start, goal2, config.nominal_speed, rate, t_start)
    second = session.replan(3 * S, goal_config(config, ref2, start, 0.2), ref2, rows, odom,
                            _solve)
    assert second is not None
    assert second.plan.reference_time == pytest.approx(t_start, abs=1e-9)
    np.testing.assert_allclose(second.plan.result.trajectory.states[0, :2], start[:2],
                               atol=0.05)
    end = second.plan.result.trajectory.states[-1]
    assert math.hypot(end[0] - 2.0, end[1] - 2.0) < 0.1
    assert abs(math.remainder(end[2] - math.pi / 2, 2 * math.pi)) < 0.3
    assert min_clearance(second.plan.result.trajectory.dense(20)[1], rows[:, :3], r) >= eps - 1e-3


# -- planner_node with real rclpy in-process: goal_pose in, status and plan out ----------------

def test_planner_node_takes_goals_and_refuses_bad_ones_in_one_line(rclpy_context):
    """Frame, quaternion and obstacle refusals, a map goal planned in odom, then ARRIVED."""
    import time

    from geometry_msgs.msg import PoseStamped, TransformStamped
    from nav_msgs.msg import Odometry, Path
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from tf2_msgs.msg import TFMessage

    from wmr_interfaces.msg import PlannerStatus
    from wmr_planner.planner_node import PlannerNode

    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('reference.type', value='none'), Parameter('obstacles', value=[2.0, 0.0, 0.3]),
        Parameter('goal_tolerance_xy', value=0.1)])
    peer = rclpy.create_node('goal_peer', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    tf_pub = peer.create_publisher(TFMessage, 'tf_static', latched)
    goal_pub = peer.create_publisher(PoseStamped, 'goal_pose',
                                     QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
    odom_pub = peer.create_publisher(Odometry, 'odom', 10)
    path_pub = peer.create_publisher(Path, 'wmr/reference_path',
                                     QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))

    def send_path(points, frame):
        before = node.last_status
        msg = Path()
        msg.header.frame_id = frame
        for x, y in points:
            pose = PoseStamped()
            pose.pose.position.x, pose.pose.position.y = x, y
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        path_pub.publish(msg)
        spin_until(lambda: node.last_status is not before)
        return node.last_status
    robot = [0.0, 0.0]

    def odometry():
        msg = Odometry()
        msg.header.stamp = peer.get_clock().now().to_msg()
        msg.header.frame_id = 'odom'
        msg.pose.pose.position.x, msg.pose.pose.position.y = robot
        msg.pose.pose.orientation.w = 1.0
        odom_pub.publish(msg)
    peer.create_timer(0.02, odometry)

    def spin_until(condition, timeout=30.0):
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, 'timed out waiting'
            executor.spin_once(timeout_sec=0.02)

    def send(x, y, frame='odom', q=(0.0, 0.0, 0.0, 1.0)):
        before = node.last_status
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y = x, y
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = q
        goal_pub.publish(msg)
        spin_until(lambda: node.last_status is not before)
        return node.last_status

    try:
        spin_until(lambda: goal_pub.get_subscription_count() > 0)
        status = send(3.0, 0.0, frame='map')             # no map -> odom yet
        assert (status.state, status.reason) == (PlannerStatus.REFUSED, 'goal_frame')
        assert "frame 'map'" in status.message and '\n' not in status.message
        status = send(3.0, 0.0, q=(0.0, 0.0, 0.0, 0.0))
        assert (status.state, status.reason) == (PlannerStatus.REFUSED, 'goal_orientation')
        status = send(2.1, 0.2)
        assert (status.state, status.reason) == (PlannerStatus.REFUSED, 'goal_in_obstacle')
        assert 'obstacle 0 at (2.000, 0.000)' in status.message
        status = send_path([(1.0, 2.0), (3.0, 2.0)], 'map')   # a Nav2 path, no map -> odom
        assert (status.state, status.reason) == (PlannerStatus.REFUSED, 'reference_frame')
        assert node.plans_published == 0
        # map -> odom: odom's origin at (1, 2) in map, turned by 0.5 rad.
        tf = TransformStamped()
        tf.header.frame_id, tf.child_frame_id = 'map', 'odom'
        tf.transform.translation.x, tf.transform.translation.y = 1.0, 2.0
        tf.transform.rotation.z, tf.transform.rotation.w = math.sin(0.25), math.cos(0.25)
        tf_pub.publish(TFMessage(transforms=[tf]))
        spin_until(lambda: 'odom' in node.frames.frames)
        # The goal (3, 1) in odom, given in map; a quaternion of norm 2 (normalised), yaw 1.0
        # in map = 0.5 in odom.
        c, s = math.cos(0.5), math.sin(0.5)
        gx, gy = 1.0 + c * 3.0 - s * 1.0, 2.0 + s * 3.0 + c * 1.0
        status = send(gx, gy, frame='map', q=(0.0, 0.0, 2 * math.sin(0.5), 2 * math.cos(0.5)))
        spin_until(lambda: node.plans_published == 1)
        spin_until(lambda: node.last_status.state != PlannerStatus.IDLE
                   and node.last_status.reason == 'goal')
        assert node.last_status.state == PlannerStatus.PLANNED, node.last_status.message
        end = node.last_result.trajectory.states[-1]
        assert math.hypot(end[0] - 3.0, end[1] - 1.0) < 0.1
        assert abs(math.remainder(end[2] - 0.5, 2 * math.pi)) < 0.3
        start = node.last_result.trajectory.states[0]
        assert math.hypot(start[0], start[1]) < 1e-9     # from the robot's odometry
        robot[:] = [2.95, 1.0]                           # the robot at the goal
        spin_until(lambda: node.last_status.state == PlannerStatus.ARRIVED)
        assert node.last_status.reason == 'goal'
        # A path in map is planned in odom: map (1, 2) -> (3, 2) is odom (0, 0) -> 2 m along
        # the turned x axis (cos 0.5, -sin 0.5).
        status = send_path([(1.0, 2.0), (3.0, 2.0)], 'map')
        spin_until(lambda: node.plans_published == 2)
        ref = node.last_result.trajectory.states
        np.testing.assert_allclose(ref[0, :2], [0.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(ref[-1, :2], [2 * c, -2 * s], atol=0.05)
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()


def test_an_unfinished_goal_is_retried_from_the_robot_then_failed(rclpy_context):
    """A goal whose plans end with the robot short of it is planned again, then FAILED.

    The robot's odometry never moves (a robot that cannot follow its plans): each plan for the
    goal ends, and 1 s later (RETRY_AFTER) the planner plans it again from the robot (PLANNED,
    goal_retry), ``max_recoveries`` (2) times, then says FAILED (goal_not_reached) once and
    plans no more. In real time on the node's clock, as the test above; the outcome does not
    depend on timing (the odometry is constant).
    """
    import time

    from nav_msgs.msg import Odometry as OdometryMsg
    from geometry_msgs.msg import PoseStamped
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from wmr_interfaces.msg import PlannerStatus, Trajectory
    from wmr_planner.goals import RETRY_AFTER
    from wmr_planner.planner_node import PlannerNode

    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('reference.type', value='none'), Parameter('max_recoveries', value=2),
        Parameter('nominal_speed', value=1.0), Parameter('goal_tolerance_xy', value=0.1)])
    peer = rclpy.create_node('retry_peer', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    history = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    statuses, plans = [], []
    peer.create_subscription(PlannerStatus, 'wmr/planner_status', statuses.append, history)
    peer.create_subscription(Trajectory, 'wmr/trajectory', plans.append, history)
    goal_pub = peer.create_publisher(PoseStamped, 'goal_pose',
                                     QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
    odom_pub = peer.create_publisher(OdometryMsg, 'odom', 10)

    def odometry():
        msg = OdometryMsg()
        msg.header.stamp = peer.get_clock().now().to_msg()
        msg.header.frame_id = 'odom'
        msg.pose.pose.orientation.w = 1.0                # at (0, 0), heading 0, always
        odom_pub.publish(msg)
    peer.create_timer(0.02, odometry)

    def spin_until(condition, timeout=60.0):
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, [(s.state, s.reason) for s in statuses]
            executor.spin_once(timeout_sec=0.02)

    def failed():
        return any(s.state == PlannerStatus.FAILED for s in statuses)
    try:
        spin_until(lambda: goal_pub.get_subscription_count() > 0)
        msg = PoseStamped()
        msg.header.frame_id = 'odom'
        msg.pose.position.x = 0.6
        msg.pose.orientation.w = 1.0
        goal_pub.publish(msg)
        spin_until(failed)
        settled = time.monotonic() + 2.0 * RETRY_AFTER + 1.0    # nothing more after FAILED
        spin_until(lambda: time.monotonic() > settled)
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()
    said = [(s.state, s.reason) for s in statuses if s.state != PlannerStatus.IDLE]
    assert said == [(PlannerStatus.PLANNED, 'goal'), (PlannerStatus.PLANNED, 'goal_retry'),
                    (PlannerStatus.PLANNED, 'goal_retry'),
                    (PlannerStatus.FAILED, 'goal_not_reached')], said
    assert '0.600 m from it' in statuses[-1].message and '\n' not in statuses[-1].message
    assert len(plans) == 3
    for before, plan in zip(plans, plans[1:]):
        # Each retry starts where the robot is, after the plan before it ended and settled.
        assert math.hypot(plan.x[0], plan.y[0]) < 0.02, (plan.x[0], plan.y[0])
        assert plan.reference_time >= before.reference_time + before.t[-1] + RETRY_AFTER
    for plan in plans:
        assert math.hypot(plan.x[-1] - 0.6, plan.y[-1]) < 0.1     # each one ends at the goal


def test_goal_tracker_tells_an_unfinished_goal_and_counts_its_retries():
    tracker = GoalTracker()
    assert not tracker.unfinished([0.0, 0.0, 0.0], 2.0, 10.0, 0.1)        # no goal
    tracker.set(Goal(1.0, 0.0, 0.0))
    assert not tracker.unfinished([0.0, 0.0, 0.0], 2.0, 10.0, 0.1)        # not planned yet
    tracker.take_new()
    assert not tracker.unfinished([0.0, 0.0, 0.0], 2.0, None, 0.1)        # no clock
    assert not tracker.unfinished([0.0, 0.0, 0.0], 2.0, 2.0 + 0.99, 0.1)  # settling
    assert tracker.unfinished([0.0, 0.0, 0.0], 2.0, 3.01, 0.1)
    assert not tracker.unfinished([0.95, 0.0, 0.0], 2.0, 3.01, 0.1)       # there
    tracker.retry()
    assert tracker.retries == 1 and tracker.take_new() == Goal(1.0, 0.0, 0.0)
    tracker.set(Goal(2.0, 0.0, 0.0))
    assert tracker.retries == 0                                          # a new goal
