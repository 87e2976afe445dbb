"""planner_node with real rclpy in-process: latched outputs, the service, input topics."""

import pathlib
import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from wmr_interfaces.msg import CircleObstacle, ObstacleArray, Trajectory
from wmr_interfaces.srv import PlanTrajectory
from wmr_planner.planner_node import ParameterError, PlannerNode

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _spin_until(executor, condition, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError('timed out waiting')
        executor.spin_once(timeout_sec=0.05)


def test_latched_plan_reaches_a_late_joiner_and_the_service_works(rclpy_context):
    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'fig1.yaml')),
        Parameter('nodes', value=40)])
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    late = None
    try:
        _spin_until(executor, lambda: node.plans_published >= 1)
        first = node.last_result
        assert first.sides == ('right',)
        # A node that joins after the plan was published still gets all three latched topics.
        late = rclpy.create_node('late_joiner', context=rclpy_context)
        executor.add_node(late)
        got = {}
        for topic, kind in (('plan', Path), ('wmr/trajectory', Trajectory),
                            ('wmr/obstacle_markers', MarkerArray)):
            late.create_subscription(kind, topic, lambda m, t=topic: got.setdefault(t, m),
                                     LATCHED)
        _spin_until(executor, lambda: len(got) == 3)
        traj, path, markers = got['wmr/trajectory'], got['plan'], got['wmr/obstacle_markers']
        assert traj.header.frame_id == path.header.frame_id == 'odom'
        assert (traj.header.stamp.sec, traj.header.stamp.nanosec) != (0, 0)
        assert len(traj.t) == len(traj.x) == len(traj.theta) == len(traj.x_ref) == 41
        assert len(traj.v) == len(traj.omega) == len(traj.v_ref) == len(traj.omega_ref) == 40
        assert traj.success and traj.iterations > 0 and traj.solve_time > 0.0
        assert traj.min_clearance >= -1e-3 and traj.max_rollout_gap < 1e-9
        assert (traj.robot_radius, traj.margin) == (0.2, 0.1)
        assert [(o.x, o.y, o.radius) for o in traj.obstacles] == [(5.0, 0.1, 0.5)]
        assert abs(traj.cost - first.cost) < 1e-12
        assert len(path.poses) == 41
        assert path.poses[-1].header.stamp.sec - path.header.stamp.sec in (19, 20)
        assert markers.markers[0].action == Marker.DELETEALL
        assert len(markers.markers) == 3
        assert abs(markers.markers[2].scale.x - 2 * 0.8) < 1e-12  # inflated R + r + eps

        # The service, with the obstacle moved below the line: the plan passes above it.
        client = late.create_client(PlanTrajectory, 'wmr/plan')
        _spin_until(executor, lambda: client.service_is_ready())
        request = PlanTrajectory.Request(use_obstacles=True, publish=False,
                                         obstacles=[CircleObstacle(x=5.0, y=-0.1, radius=0.5)])
        future = client.call_async(request)
        _spin_until(executor, future.done)
        response = future.result()
        assert response.success, response.message
        assert 'sides=[left]' in response.message
        k = min(range(41), key=lambda i: abs(response.trajectory.x[i] - 5.0))
        assert response.trajectory.y[k] > -0.1 + 0.8 - 0.05
        assert node.plans_published == 1, 'publish=False must not publish'

        # An ill-posed request fails with the reason, and the latched plan is kept.
        bad = PlanTrajectory.Request(use_obstacles=True, publish=True,
                                     obstacles=[CircleObstacle(x=0.2, y=0.0, radius=0.5)])
        future = client.call_async(bad)
        _spin_until(executor, future.done)
        assert not future.result().success
        assert 'inside obstacle' in future.result().message
        assert node.plans_published == 1 and node.last_result is first
    finally:
        executor.shutdown()
        if late is not None:
            late.destroy_node()
        node.destroy_node()


def test_inputs_replan_and_bad_input_keeps_the_last_plan(rclpy_context):
    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('nodes', value=30), Parameter('reference.duration', value=10.0)])
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    peer = rclpy.create_node('peer', context=rclpy_context)
    executor.add_node(peer)
    try:
        _spin_until(executor, lambda: node.plans_published >= 1)
        assert node.last_result.sides == ()
        # Obstacles from the topic replace the configured ones (none) and trigger a replan.
        obstacles = peer.create_publisher(ObstacleArray, 'wmr/obstacles', LATCHED)
        obstacles.publish(ObstacleArray(obstacles=[CircleObstacle(x=2.5, y=-0.05, radius=0.3)]))
        _spin_until(executor, lambda: node.plans_published >= 2)
        assert node.last_result.sides == ('left',)
        # A reference path from another stack (untimed: nominal_speed 0.5 m/s).
        reference = peer.create_publisher(Path, 'wmr/reference_path', 1)
        path = Path()
        for x, y in ((0.0, 0.0), (2.0, 0.0), (4.0, 1.0)):
            pose = PoseStamped()
            pose.pose.position.x, pose.pose.position.y = x, y
            path.poses.append(pose)
        _spin_until(executor, lambda: reference.get_subscription_count() >= 1)
        reference.publish(path)
        _spin_until(executor, lambda: node.plans_published >= 3)
        result = node.last_result
        assert abs(result.reference.states[-1, 0] - 4.0) < 1e-9
        assert abs(result.reference.duration - (2.0 + 5 ** 0.5) / 0.5) < 1e-9
        # Bad input: an obstacle over where the robot is (a replan starts from the plan in
        # force at its switch time, within the first seconds of the path). Logged, no new
        # plan, the last one kept.
        obstacles.publish(ObstacleArray(obstacles=[CircleObstacle(x=1.0, y=0.0, radius=3.0)]))
        _spin_until(executor, lambda: node.plans_failed >= 1)
        assert node.plans_published == 3 and node.last_result is result
        # Invalid parameter values are rejected with the reason, valid ones replan.
        res = node.set_parameters([Parameter('w_p', value=-1.0)])[0]
        assert not res.successful and 'w_p' in res.reason
        res = node.set_parameters([Parameter('v_min', value=2.0)])[0]
        assert not res.successful and 'v_min' in res.reason
        res = node.set_parameters([Parameter('obstacles', value=[2.0, 1.0, 0.2])])[0]
        assert res.successful
        _spin_until(executor, lambda: node.plans_published >= 4)
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()


@pytest.mark.parametrize('name, value', [('robot_radius', 0.0), ('margin', -1.0),
                                         ('reference.type', 'spiral'), ('obstacles', [1.0]),
                                         ('scenario_file', '/no/such.yaml')])
def test_invalid_parameters_stop_the_node_with_a_clear_error(rclpy_context, name, value):
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
        PlannerNode(context=rclpy_context, parameter_overrides=[Parameter(name, value=value)])


def test_replan_is_stamped_with_its_switch_time_in_reference_time(rclpy_context):
    from nav_msgs.msg import Odometry

    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('nodes', value=50), Parameter('reference.duration', value=20.0),
        Parameter('switch_lead', value=0.5)])
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    peer = rclpy.create_node('peer', context=rclpy_context)
    executor.add_node(peer)
    got = []
    peer.create_subscription(Trajectory, 'wmr/trajectory', got.append, LATCHED)
    odom = peer.create_publisher(Odometry, 'odom', 10)
    try:
        _spin_until(executor, lambda: len(got) >= 1)
        first = got[0]
        assert first.reference_time == 0.0
        # The robot is where the plan says (odometry stamped now, on the line).
        t0 = first.header.stamp.sec + 1e-9 * first.header.stamp.nanosec
        now = node.get_clock().now().nanoseconds * 1e-9
        msg = Odometry()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose.pose.position.x = 0.5 * (now - t0)
        msg.pose.pose.orientation.w = 1.0
        _spin_until(executor, lambda: odom.get_subscription_count() >= 1)
        stamp_ns = node.get_clock().now().nanoseconds
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        # Until the planner has taken this sample (best effort: sent again until it has), so
        # the replan below knows where the robot is.
        _spin_until(executor, lambda: (node._odometry is not None
                                       and node._odometry.stamp_ns == stamp_ns)
                    or odom.publish(msg))
        obstacles = peer.create_publisher(ObstacleArray, 'wmr/obstacles', LATCHED)
        obstacles.publish(ObstacleArray(obstacles=[CircleObstacle(x=6.0, y=0.0, radius=0.3)]))
        _spin_until(executor, lambda: len(got) >= 2)
        replan = got[1]
        t_s = replan.reference_time
        stamp = replan.header.stamp.sec + 1e-9 * replan.header.stamp.nanosec
        assert t_s >= 0.5, 'the switch is at least switch_lead ahead'
        assert abs(stamp - (t0 + t_s)) < 1e-6, 'stamped with the switch time'
        # Eq. (10): it starts from the first plan's state at the switch time (x = 0.5 t).
        assert abs(replan.x[0] - 0.5 * t_s) < 1e-6 and abs(replan.y[0]) < 1e-6
        assert abs(t_s + replan.t[-1] - 20.0) < 1e-6, 'over the remaining reference'
        assert [(o.x, o.y, o.vx, o.vy) for o in replan.obstacles] == [(6.0, 0.0, 0.0, 0.0)]
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()


def test_odometry_is_taken_only_while_replanning_is_on(rclpy_context):
    # With replanning off nothing reads odometry: no subscription (in lockstep that is one
    # callback per tick spared); turning replanning on subscribes, off again unsubscribes.
    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'fig1.yaml')),
        Parameter('nodes', value=40), Parameter('replan_on_change', value=False)])
    odom_topic = node.resolve_topic_name('odom')
    try:
        assert node.count_subscribers(odom_topic) == 0
        assert node.set_parameters([Parameter('replan_rate', value=2.0)])[0].successful
        assert node.count_subscribers(odom_topic) == 1
        assert node.set_parameters([Parameter('replan_rate', value=0.0)])[0].successful
        assert node.count_subscribers(odom_topic) == 0
        assert node.set_parameters([Parameter('replan_on_change', value=True)])[0].successful
        assert node.count_subscribers(odom_topic) == 1
    finally:
        node.destroy_node()


def test_robots_started_together_need_no_replan_and_a_clock_shift_does(rclpy_context):
    """Other robots' first plans are timed on this robot's clock (a common start).

    robot2 plans after robot1's plan (stamped when solved, about 0.1-1 s earlier than
    robot2's). Both controllers then start at one common t0, as run_scenario starts them:
    their events agree on t0, and robot2 does not replan (it did, for every robot before it,
    when the other's plan stamp was taken as its clock). robot1's controller running 0.2 s
    off robot2's (its events say so) is a replan against its clock.
    """
    from wmr_interfaces.msg import TriggerEvent

    scenario = str(SCENARIOS / 'meeting_robots.yaml')
    robot1 = PlannerNode(context=rclpy_context, namespace='/robot1', parameter_overrides=[
        Parameter('scenario_file', value=scenario), Parameter('nodes', value=40)])
    robot2 = PlannerNode(context=rclpy_context, namespace='/robot2', parameter_overrides=[
        Parameter('scenario_file', value=scenario), Parameter('nodes', value=40),
        Parameter('other_robots', value=['/robot1'])])
    executor = SingleThreadedExecutor(context=rclpy_context)
    peer = rclpy.create_node('controllers', context=rclpy_context)
    for node in (robot1, robot2, peer):
        executor.add_node(node)
    events = {ns: peer.create_publisher(TriggerEvent, f'/{ns}/wmr/events', 100)
              for ns in ('robot1', 'robot2')}

    def event(ns, t0_ns, tau):
        msg = TriggerEvent(time=tau, reason='first' if tau == 0.0 else 'trigger')
        stamp = t0_ns + int(round(tau * 1e9))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        events[ns].publish(msg)

    # What robot2 was asked to plan, and how many of each controller's events it has taken:
    # the replan decision is made in the event's callback (_check_other_clocks), so once
    # robot2 has taken every event, a replan it decided on is in ``requests``.
    requests, taken = [], {'own': 0, 'other': 0}
    request_plan, on_event, on_other = (robot2.request_plan, robot2._on_event,
                                        robot2._on_other_event)

    def spy_request(why):
        requests.append(why)
        request_plan(why)

    def spy_event(msg):
        on_event(msg)
        taken['own'] += 1

    def spy_other(name, msg):
        on_other(name, msg)
        taken['other'] += 1

    try:
        _spin_until(executor, lambda: robot2.plans_published >= 1)
        assert robot1.plans_published == 1
        # robot1's events reach both planners (robot2 reads them as another robot's).
        _spin_until(executor, lambda: events['robot1'].get_subscription_count() >= 2
                    and events['robot2'].get_subscription_count() >= 1)
        robot2.request_plan, robot2._on_event, robot2._on_other_event = (
            spy_request, spy_event, spy_other)
        t0 = robot2.get_clock().now().nanoseconds + 200_000_000     # the common start
        for tau in (0.0, 0.05, 0.4):
            event('robot1', t0, tau)
            event('robot2', t0, tau)
        _spin_until(executor, lambda: taken == {'own': 3, 'other': 3})
        assert requests == [] and robot2.plans_published == 1, 'a common start needs no replan'
        event('robot1', t0 - 200_000_000, 0.6)         # robot1 runs 0.2 s ahead of robot2
        _spin_until(executor, lambda: robot2.plans_published >= 2)
        assert requests == ["clock of /robot1's controller"], requests
        assert robot1.plans_published == 1
    finally:
        executor.shutdown()
        for node in (peer, robot2, robot1):
            node.destroy_node()


def test_status_is_latched_and_a_stall_replans_refuses_recovers_and_fails(rclpy_context):
    """wmr/planner_status (issue 22 item 5) on a plan, a stall's replan, a refusal, a recovery.

    Replanning is off (as in lockstep): only stalls replan, from the odometry pose. A stall
    with the robot over an obstacle is refused (start_inside_obstacle), backed off from
    (RECOVERING, a short reversing plan away from it), retried when the back-off ends, and
    reported FAILED after max_recoveries.
    """
    from nav_msgs.msg import Odometry

    from wmr_interfaces.msg import PlannerStatus, TriggerEvent

    peer = rclpy.create_node('controller', context=rclpy_context)
    statuses, plans = [], []
    # A reader keeps a few: a refusal and the failure it leads to come back to back.
    every = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
    peer.create_subscription(PlannerStatus, 'wmr/planner_status', statuses.append, every)
    peer.create_subscription(Trajectory, 'wmr/trajectory', plans.append, LATCHED)
    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('nodes', value=30), Parameter('reference.duration', value=20.0),
        Parameter('replan_on_change', value=False), Parameter('stall_replan_interval', value=0.0),
        Parameter('max_recoveries', value=1)])
    executor = SingleThreadedExecutor(context=rclpy_context)
    for n in (node, peer):
        executor.add_node(n)
    events = peer.create_publisher(TriggerEvent, 'wmr/events', 100)
    odom = peer.create_publisher(Odometry, 'odom', 10)
    pose = [1.0, 0.2]

    def send_odometry():
        msg = Odometry()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose.pose.position.x, msg.pose.pose.position.y = pose
        msg.pose.pose.orientation.w = 1.0
        odom.publish(msg)

    def stall():
        first = plans[0]
        t0 = first.header.stamp.sec * 10 ** 9 + first.header.stamp.nanosec
        now = node.get_clock().now().nanoseconds
        msg = TriggerEvent(time=(now - t0) * 1e-9, reason='stall')
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 10 ** 9)
        events.publish(msg)

    def spin_sending(condition):
        deadline = time.monotonic() + 60.0
        while not condition():
            assert time.monotonic() < deadline, 'timed out waiting'
            send_odometry()
            executor.spin_once(timeout_sec=0.05)

    def states():
        return [(s.state, s.reason) for s in statuses]

    try:
        _spin_until(executor, lambda: len(plans) >= 1 and len(statuses) >= 1)
        _spin_until(executor, lambda: states()[-1] == (PlannerStatus.PLANNED, 'initial'))
        last = statuses[-1]
        assert last.header.frame_id == 'odom' and 'planned (start-up)' in last.message
        assert (last.header.stamp.sec, last.header.stamp.nanosec) != (0, 0)
        assert node.count_subscribers(node.resolve_topic_name('odom')) == 0, 'replanning off'
        _spin_until(executor, lambda: events.get_subscription_count() >= 1)
        # A stall: a replan from where the robot is (odometry, subscribed on the stall).
        stall()
        spin_sending(lambda: len(plans) >= 2)
        assert abs(plans[1].x[0] - 1.0) < 1e-9 and abs(plans[1].y[0] - 0.2) < 1e-9
        _spin_until(executor, lambda: states()[-1] == (PlannerStatus.PLANNED, 'stall'))
        # An obstacle over the robot (no replan on change), then a stall: refused, then a
        # back-off away from it, retried at its end, refused again (the robot has not moved:
        # the same odometry), and FAILED after max_recoveries = 1.
        obstacles = peer.create_publisher(ObstacleArray, 'wmr/obstacles', LATCHED)
        obstacles.publish(ObstacleArray(obstacles=[CircleObstacle(x=1.3, y=0.2, radius=0.2)]))
        _spin_until(executor, lambda: node._obstacles.shape[0] == 1)
        stall()
        spin_sending(lambda: (PlannerStatus.FAILED, 'no_plan') in states())
        seen = states()[states().index((PlannerStatus.PLANNED, 'stall')) + 1:]
        assert seen == [(PlannerStatus.REFUSED, 'start_inside_obstacle'),
                        (PlannerStatus.RECOVERING, 'recovery'),
                        (PlannerStatus.REFUSED, 'start_inside_obstacle'),
                        (PlannerStatus.FAILED, 'no_plan')], seen
        refused = next(s for s in statuses if s.state == PlannerStatus.REFUSED)
        assert 'overlaps obstacle 0' in refused.message and '(stall)' in refused.message
        assert len(plans) == 3 and node.plans_failed == 2
        backoff = plans[2]
        assert abs(backoff.x[0] - 1.0) < 1e-9 and all(v < 0.0 for v in backoff.v), 'reverses'
        assert backoff.x[-1] < 1.0 - 0.14, 'backs off 0.15 m away from the obstacle (+x)'
        assert 'recovery 1 of 1' in backoff.status
        # A late joiner gets the last state (latched).
        late = []
        peer.create_subscription(PlannerStatus, 'wmr/planner_status', late.append, LATCHED)
        _spin_until(executor, lambda: len(late) >= 1)
        assert late[0].state == PlannerStatus.FAILED and 'max_recoveries 1' in late[0].message
        # Stalls are rate limited: within stall_replan_interval one is not replanned.
        assert node.set_parameters([Parameter('stall_replan_interval', value=1e3)])[0].successful
        before, seen_before = node._last_stall_ns, node.stalls_seen
        stall()
        _spin_until(executor, lambda: node.stalls_seen > seen_before)
        assert node._last_stall_ns == before, 'within the interval: no replan'
        # Nor while a back-off is in force (its end replans; turning in place is slow).
        assert node.set_parameters([Parameter('stall_replan_interval', value=0.0)])[0].successful
        node._recovery.retry_at = 1e6
        stall()
        _spin_until(executor, lambda: node.stalls_seen > seen_before + 1)
        assert node._last_stall_ns == before, 'a back-off in force: no replan'
        node._recovery.retry_at = None
        stall()
        _spin_until(executor, lambda: node.stalls_seen > seen_before + 2)
        assert node._last_stall_ns != before, 'no back-off and no interval: replanned'
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()
