"""The controller node with real rclpy: odometry in, commands out only at events, the bag.

A peer node plays the robot: it publishes /clock (the controller runs on sim time), the
reference and odometry of an exact unicycle driven by the last command it received. The test
waits for the controller to process each sample (its ``samples_processed`` counter) and for
every command it published to arrive, so the loop is deterministic without sleeping.
"""

import math
import pathlib
import re
import shutil
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped, Twist
from mcap.reader import make_reader
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from wmr_bag.recover import recover
from wmr_common.references import line_reference
from wmr_common.unicycle import step_exact, TimedTrajectory
from wmr_etc_controller.controller_node import ControllerNode
from wmr_interfaces.msg import CriticState, Trajectory, TriggerEvent

DT = 0.01
T0 = 1000.0
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def _stamp(msg, t):
    msg.sec = int(math.floor(t))
    msg.nanosec = int(round((t - math.floor(t)) * 1e9))
    if msg.nanosec >= 1_000_000_000:
        msg.sec += 1
        msg.nanosec -= 1_000_000_000


def _trajectory_msg(traj, t):
    msg = Trajectory()
    _stamp(msg.header.stamp, t)
    msg.header.frame_id = 'odom'
    msg.t = traj.t.tolist()
    msg.x, msg.y, msg.theta = (traj.states[:, i].tolist() for i in range(3))
    msg.v, msg.omega = traj.controls[:, 0].tolist(), traj.controls[:, 1].tolist()
    msg.success = True
    msg.status = 'test'
    return msg


class Robot:
    """The peer: clock, odometry of an exact unicycle, and what the controller sends."""

    def __init__(self, context, controller, stamped=None):
        self.node = rclpy.create_node('robot_peer', context=context)
        self.controller = controller
        self.clock_pub = self.node.create_publisher(Clock, '/clock', 10)
        self.odom_pub = self.node.create_publisher(Odometry, 'odom', RELIABLE)
        self.traj_pub = self.node.create_publisher(Trajectory, 'wmr/trajectory', LATCHED)
        self.path_pub = self.node.create_publisher(Path, 'plan', LATCHED)
        self.cmds, self.events, self.critic, self.states = [], [], [], []
        if stamped is None:
            self.node.create_subscription(Twist, 'cmd_vel', self.cmds.append, RELIABLE)
        else:                       # TwistStamped commands: kept whole in ``stamped``
            from geometry_msgs.msg import TwistStamped
            self.node.create_subscription(
                TwistStamped, 'cmd_vel', lambda m: (stamped.append(m), self.cmds.append(m.twist)),
                RELIABLE)
        self.node.create_subscription(TriggerEvent, 'wmr/events', self.events.append, RELIABLE)
        self.node.create_subscription(CriticState, 'wmr/critic', self.critic.append, RELIABLE)
        self.node.create_subscription(String, 'wmr/controller_state',
                                      lambda m: self.states.append(m.data),
                                      QoSProfile(depth=50,
                                                 reliability=ReliabilityPolicy.RELIABLE,
                                                 durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(controller)
        self.t = T0
        self.pose = np.array([0.0, 0.3, 0.2])
        self.u = (0.0, 0.0)

    def spin_until(self, predicate, timeout=30.0):
        deadline = time.monotonic() + timeout           # bounds a hang only
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.005)
        return True

    def publish_clock(self):
        msg = Clock()
        _stamp(msg.clock, self.t)
        self.clock_pub.publish(msg)

    def publish_odom(self, pose=None):
        pose = self.pose if pose is None else pose
        msg = Odometry()
        _stamp(msg.header.stamp, self.t)
        msg.header.frame_id = 'odom'
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
        msg.pose.pose.orientation.z = math.sin(0.5 * pose[2])
        msg.pose.pose.orientation.w = math.cos(0.5 * pose[2])
        before = self.controller.samples_processed
        self.odom_pub.publish(msg)
        assert self.spin_until(lambda: self.controller.samples_processed > before)
        sent = self.controller.commands_published
        assert self.spin_until(lambda: len(self.cmds) >= sent)
        assert self.spin_until(lambda: len(self.events) >= self.controller.events_published)
        if self.cmds:
            self.u = (self.cmds[-1].linear.x, self.cmds[-1].angular.z)

    def tick(self, odom=True):
        """One 10 ms step: clock, odometry (optionally), then the plant moves."""
        self.publish_clock()
        if odom:
            self.publish_odom()
        else:
            self.spin_until(lambda: False, timeout=0.002)
        self.pose = step_exact(self.pose, self.u[0], self.u[1], DT)
        self.t += DT


def _make_node(context, tmp_path, **params):
    overrides = [Parameter('use_sim_time', value=True),
                 Parameter('record_bag', value=True),
                 Parameter('bag_path', value=str(tmp_path / 'bag')),
                 Parameter('bag_flush_interval', value=0.2),
                 Parameter('odom_timeout', value=0.3)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ControllerNode(context=context, parameter_overrides=overrides)


def test_node_closed_loop_events_faults_and_bag(rclpy_context, tmp_path):
    node = _make_node(rclpy_context, tmp_path)
    robot = Robot(rclpy_context, node)
    try:
        assert robot.spin_until(lambda: robot.odom_pub.get_subscription_count() > 0
                                and node._cmd_pub.get_subscription_count() > 0
                                and node._event_pub.get_subscription_count() > 0)
        # No reference yet: odometry gives no command.
        for _ in range(20):
            robot.tick()
        assert robot.spin_until(lambda: 'waiting_for_reference' in robot.states)
        assert robot.cmds == [] and robot.events == []

        traj = line_reference(duration=8.0)
        robot.traj_pub.publish(_trajectory_msg(traj, robot.t))
        assert robot.spin_until(lambda: node.state == 'waiting_for_odometry')
        for _ in range(300):                       # 3 s of tracking
            robot.tick()
        assert node.state == 'tracking'
        n_before_gap = len(robot.events)
        # A crash loses at most the last flush interval: snapshots of the unfinished bag,
        # recovered, hold every event once a flush has happened (polled: how soon the flush
        # timer runs is up to the scheduler, not what is tested), and never a wrong one.
        deadline = time.monotonic() + 30.0
        for attempt in range(10 ** 6):
            robot.spin_until(lambda: False, timeout=0.25)
            crashed = tmp_path / f'crashed{attempt}'
            shutil.copytree(tmp_path / 'bag', crashed)
            assert not (crashed / 'metadata.yaml').exists()
            recover(crashed)
            with AnyReader([crashed], default_typestore=get_typestore(Stores.EMPTY)) as reader:
                early = [reader.deserialize(raw, c.msgtype).index
                         for c, _, raw in reader.messages() if c.topic == '/wmr/events']
            assert early == list(range(len(early)))       # a prefix, in order
            if len(early) >= n_before_gap or time.monotonic() > deadline:
                break
        assert early == list(range(n_before_gap))
        # Stale odometry: the clock runs on, odometry stops -> one zero command.
        for _ in range(50):
            robot.tick(odom=False)
        assert robot.spin_until(lambda: node.state.startswith('fault: stale odometry'))
        assert robot.spin_until(lambda: len(robot.cmds) == node.commands_published)
        assert robot.events[-1].reason == 'stop'
        assert (robot.cmds[-1].linear.x, robot.cmds[-1].angular.z) == (0.0, 0.0)
        assert len(robot.events) == n_before_gap + 1
        robot.u = (0.0, 0.0)
        robot.tick()                               # good again: resume
        assert robot.events[-1].reason == 'resume' and node.state == 'tracking'
        # Non-finite odometry: stop at once, resume on the next good sample.
        robot.publish_clock()
        robot.publish_odom(pose=[math.nan, 0.0, 0.0])
        assert robot.events[-1].reason == 'stop' and node.state.startswith('fault: non-finite')
        for _ in range(600):
            robot.tick()
            if node.state == 'done':
                break
        assert robot.spin_until(lambda: 'done' in robot.states)
        assert robot.events[-1].reason == 'end'
        processed = node.samples_processed
        n_tick = len(robot.events)
        for _ in range(10):                        # after the end: nothing more
            robot.tick()
        assert len(robot.events) == n_tick and node.samples_processed == processed + 10
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()

    events, cmds, critic = robot.events, robot.cmds, robot.critic
    reasons = [e.reason for e in events]
    assert reasons[0] == 'first' and reasons.count('stop') == 2
    assert reasons.count('resume') == 2 and reasons[-1] == 'end'
    # Commands only at events: one command per event, equal to the event's command.
    assert len(cmds) == len(events)
    assert [(c.linear.x, c.angular.z) for c in cmds] == [(e.v, e.omega) for e in events]
    assert [e.index for e in events] == list(range(len(events)))
    # Far fewer commands than odometry samples while tracking (about 800).
    assert len(events) < 0.1 * 800, f'{len(events)} events'
    learning = [e for e in events if e.reason in ('first', 'trigger', 'max_interval',
                                                  'resume')]
    assert len(critic) == len(learning) and len(critic[0].weights) == 6
    assert all(-1.0 <= c.linear.x <= 1.0 and abs(c.angular.z) <= 1.5 for c in cmds)
    # Tracked well before the end despite the faults.
    tracking = [e for e in events if e.reason in ('trigger', 'max_interval')]
    assert math.hypot(*tracking[-1].tracking_error[:2]) < 0.02
    for expected in ('waiting_for_reference', 'waiting_for_odometry', 'tracking', 'done'):
        assert expected in robot.states
    assert any(s.startswith('fault: stale odometry') for s in robot.states)

    # The bag: rosbag2 layout, finalised, readable by rosbags and by the mcap library.
    bag = tmp_path / 'bag'
    assert (bag / 'metadata.yaml').is_file()
    mcaps = sorted(bag.glob('*.mcap'))
    assert len(mcaps) == 1
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        got = {}
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    assert [m.reason for m in got['/wmr/events']] == reasons
    assert [m.event_index for m in got['/wmr/critic']] == [c.event_index for c in critic]
    assert len(got['/cmd_vel']) == len(cmds)
    assert got['/wmr/controller_state'][-1].data == 'done'
    with mcaps[0].open('rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        decoded = [deserialize_message(msg.data, TriggerEvent)
                   for _, channel, msg in reader.iter_messages(topics=['/wmr/events'])]
    assert [(m.index, m.reason, m.v) for m in decoded] == \
        [(e.index, e.reason, e.v) for e in events]


def test_node_follows_a_path_reference(rclpy_context, tmp_path):
    node = _make_node(rclpy_context, tmp_path, reference_source='path', nominal_speed=0.4,
                      record_bag=False)
    robot = Robot(rclpy_context, node)
    robot.pose = np.array([0.0, -0.2, 0.0])
    try:
        assert robot.spin_until(lambda: robot.path_pub.get_subscription_count() > 0
                                and node._cmd_pub.get_subscription_count() > 0)
        path = Path()
        path.header.frame_id = 'odom'
        for x in np.linspace(0.0, 2.4, 13):
            pose = PoseStamped()
            pose.pose.position.x = float(x)
            pose.pose.orientation.w = 1.0
            path.poses.append(pose)
        robot.traj_pub.publish(Trajectory())      # ignored with reference_source=path
        robot.path_pub.publish(path)
        assert robot.spin_until(lambda: node.state == 'waiting_for_odometry')
        for _ in range(650):
            robot.tick()
        assert robot.spin_until(lambda: 'done' in robot.states)
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()
    assert robot.events[0].reason == 'first' and robot.events[-1].reason == 'end'
    assert len(robot.cmds) == len(robot.events) < 65
    assert abs(robot.pose[1]) < 0.02 and robot.pose[0] == pytest.approx(2.4, abs=0.05)
    assert not (tmp_path / 'bag').exists()


# Each bad value and the text its one line must give: as ``-p name:=value`` and in-process.
BAD_PARAMETERS = [
    # Theorem 1's gain condition holds for the law (28)-(29) only (issue 26 item 4).
    ({'alpha1': 1.0, 'learning_law': 'paper'}, r'alpha1 must lie in \(0, 1\)'),
    ({'alpha1': 0.0}, 'alpha1 must be a positive finite rate'),
    ({'alpha2': 0.7}, r"'alpha2' = 0.7: out of range; allowed: in \[0, 0.5\]"),
    ({'alpha': True}, r"'alpha' = True: wrong type"),
    ({'alpha': 0.9}, r'alpha\^2 must exceed'),
    ({'trigger_form': 'relative'}, 'trigger_form'),
    ({'reference_source': 'topic'}, 'reference_source'),
]


@pytest.mark.parametrize('values,pattern', BAD_PARAMETERS)
def test_invalid_parameters_are_refused_with_the_reason(rclpy_context, values, pattern):
    """The node refuses each bad value with a ParameterError naming it (what main() prints)."""
    from wmr_common.parameters import ParameterError

    with pytest.raises(ParameterError, match=pattern):
        ControllerNode(context=rclpy_context, parameter_overrides=[
            Parameter(k, value=v) for k, v in values.items()])


@pytest.mark.parametrize('values,pattern', [BAD_PARAMETERS[0], BAD_PARAMETERS[3]])
def test_invalid_parameters_stop_the_node_with_one_clear_error(ros_domain, values, pattern):
    """One FATAL line naming the parameter and what is allowed; exit code 2.

    As a process for a check of the configuration (alpha1) and one of the parameter table
    (a wrong type from the command line); every bad value is refused in-process above.
    """
    args = [a for k, v in values.items() for a in ('-p', f'{k}:={str(v).lower()}')]
    proc = subprocess.run([sys.executable, '-m', 'wmr_etc_controller.controller_node',
                           '--ros-args', *args], capture_output=True, text=True, timeout=60,
                          cwd=pathlib.Path(__file__).parent)
    assert proc.returncode == 2
    output = proc.stdout + proc.stderr
    assert 'Traceback' not in output
    lines = [ln for ln in output.splitlines() if 'ERROR' in ln or 'FATAL' in ln]
    assert len(lines) == 1 and re.search(pattern, lines[0]), output


def test_stamped_commands_and_runtime_parameter_validation(rclpy_context, tmp_path):
    from geometry_msgs.msg import TwistStamped
    node = _make_node(rclpy_context, tmp_path, enable_stamped_cmd_vel=True, record_bag=False,
                      base_frame_id='robot_base')
    peer = rclpy.create_node('stamped_peer', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    got = []
    peer.create_subscription(TwistStamped, 'cmd_vel', got.append, RELIABLE)
    traj_pub = peer.create_publisher(Trajectory, 'wmr/trajectory', LATCHED)
    odom_pub = peer.create_publisher(Odometry, 'odom', RELIABLE)
    try:
        deadline = time.monotonic() + 30.0           # bounds a hang only
        while (odom_pub.get_subscription_count() == 0
               or node._cmd_pub.get_subscription_count() == 0):
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.01)
        # Invalid values are refused with the reason; the node keeps the old ones.
        for name, value, pattern in (('alpha1', 0.0, 'alpha1'), ('alpha', 0.5, 'alpha'),
                                     ('mode', 'mpc', 'mode'), ('c', 0.45, 'lane_half_width')):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and re.search(pattern, result.reason)
        assert node.config.alpha1 == 0.5
        # A valid change applies at once while no trajectory is tracked.
        assert node.set_parameters([Parameter('trigger_form', value='paper')])[0].successful
        assert node.config.trigger_form == 'paper' and node.controller.rule.form == 'paper'
        traj_pub.publish(_trajectory_msg(line_reference(duration=2.0), 0.0))
        deadline = time.monotonic() + 30.0           # bounds a hang only
        while node.state != 'waiting_for_odometry':
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.01)
        odom = Odometry()
        odom.pose.pose.orientation.w = 1.0
        odom_pub.publish(odom)             # zero stamp: the node's clock time is used
        deadline = time.monotonic() + 30.0           # bounds a hang only
        while not got:
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.01)
        assert got[0].header.frame_id == 'robot_base'
        assert got[0].twist.linear.x > 0.0
        # While tracking, a change waits for the next trajectory.
        assert node.set_parameters([Parameter('trigger_form', value='guarded')])[0].successful
        assert node.controller.rule.form == 'paper'
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_integer_given_for_a_double_parameter_is_accepted(rclpy_context, tmp_path):
    """``-p alpha:=2`` means 2.0, as for the simulator; the range still applies."""
    node = _make_node(rclpy_context, tmp_path, alpha=2, record_bag=False)
    try:
        assert node.config.alpha == 2.0 and isinstance(node.get_parameter('alpha').value, float)
    finally:
        node.destroy_node()


def test_help_prints_every_parameter_and_exits(ros_domain):
    proc = subprocess.run([sys.executable, '-m', 'wmr_etc_controller.controller_node', '--help'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    from wmr_etc_controller.controller_node import PARAMETERS
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.startswith('  ')}
    assert listed == {spec.name for spec in PARAMETERS}
    assert 'lane_half_width' in proc.stdout and 'default 0.4' in proc.stdout


def test_misspelt_parameter_warns_with_the_closest_name(ros_domain):
    proc = subprocess.Popen([sys.executable, '-m', 'wmr_etc_controller.controller_node',
                             '--ros-args', '-p', 'lane_half_widht:=0.2', '-p',
                             'record_bag:=false'], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if 'unknown parameter' in line or not line:
                break
    finally:
        proc.send_signal(2)
        proc.wait(timeout=30)
    assert any("unknown parameter 'lane_half_widht' ignored; did you mean 'lane_half_width'?"
               in line for line in lines), lines


def test_default_bag_goes_under_ros_home_not_the_working_directory(rclpy_context, tmp_path,
                                                                   monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'roshome'))
    work = tmp_path / 'work'
    work.mkdir()
    monkeypatch.chdir(work)
    node = ControllerNode(context=rclpy_context,
                          parameter_overrides=[Parameter('record_bag', value=True)])
    try:
        bag = pathlib.Path(node.bag_path)
        assert bag.parent == tmp_path / 'roshome' / 'wmr_controller_bags'
        assert bag.name.startswith('controller_bag_')
    finally:
        node.destroy_node()
    assert list(work.iterdir()) == []
    assert (bag / 'metadata.yaml').exists()


def test_obstacles_from_the_trajectory_and_the_topic_both_reach_the_filter(rclpy_context,
                                                                           tmp_path):
    from wmr_interfaces.msg import CircleObstacle, ObstacleArray
    node = _make_node(rclpy_context, tmp_path, record_bag=False, obstacles=[7.0, 7.0, 0.5])
    peer = rclpy.create_node('obstacle_peer', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        traj_pub = peer.create_publisher(Trajectory, 'wmr/trajectory', LATCHED)
        obs_pub = peer.create_publisher(ObstacleArray, 'wmr/obstacles', LATCHED)
        msg = _trajectory_msg(line_reference(duration=2.0), 0.0)
        msg.obstacles = [CircleObstacle(x=1.0, y=0.5, radius=0.2)]
        msg.robot_radius = 0.25
        traj_pub.publish(msg)
        extra = ObstacleArray()
        extra.obstacles = [CircleObstacle(x=3.0, y=-0.4, radius=0.3),
                           CircleObstacle(x=1.0, y=0.5, radius=-1.0)]      # invalid: refused
        obs_pub.publish(extra)
        good = ObstacleArray()
        good.obstacles = [CircleObstacle(x=3.0, y=-0.4, radius=0.3)]
        deadline = time.monotonic() + 30.0           # bounds a hang only
        while len(node.controller.shield.obstacles) < 2 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        obs_pub.publish(good)
        deadline = time.monotonic() + 30.0           # bounds a hang only
        while len(node.controller.shield.obstacles) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        assert node.controller.shield.obstacles == [(1.0, 0.5, 0.2), (3.0, -0.4, 0.3),
                                                    (7.0, 7.0, 0.5)]
        assert node._robot_radius == 0.25
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_a_replans_moving_obstacles_are_placed_at_its_reference_time(rclpy_context, tmp_path):
    # The message contract: a replan's obstacle centres are at its reference (switch) time,
    # a first plan's at reference time 0. The filter must predict the centre at reference
    # time tau as c + v (tau - reference_time), not c + v tau.
    from wmr_interfaces.msg import CircleObstacle
    node = _make_node(rclpy_context, tmp_path, record_bag=False)
    robot = Robot(rclpy_context, node)
    try:
        assert robot.spin_until(lambda: robot.odom_pub.get_subscription_count() > 0
                                and node._cmd_pub.get_subscription_count() > 0)
        first = _trajectory_msg(line_reference(duration=8.0), robot.t)
        first.obstacles = [CircleObstacle(x=2.0, y=1.5, radius=0.2, vx=0.0, vy=-0.1)]
        robot.traj_pub.publish(first)
        assert robot.spin_until(lambda: node.state == 'waiting_for_odometry')
        for _ in range(150):                                    # 1.5 s of tracking
            robot.tick()
        assert node.state == 'tracking'
        filt = node.controller.shield.filter
        # First plan: centre (2, 1.5) at reference time 0.
        assert np.allclose(filt.obstacle_centres(0.0), [(2.0, 1.5)])
        reference_time = 2.0
        # The rest of the line from x = 1 m (reference time 2 s), stamped with its switch time.
        rest = line_reference(duration=6.0)
        rest = TimedTrajectory(rest.t, rest.states + [1.0, 0.0, 0.0], rest.controls)
        replan = _trajectory_msg(rest, node.controller.t0 + reference_time)
        replan.reference_time = reference_time
        # The same obstacle, as the planner sends it in a replan: at its switch time.
        replan.obstacles = [CircleObstacle(x=2.0, y=1.3, radius=0.2, vx=0.0, vy=-0.1)]
        robot.traj_pub.publish(replan)
        assert robot.spin_until(
            lambda: node.controller.shield.obstacles == [(2.0, 1.3, 0.2)])
        for tau in (0.0, 2.0, 5.0):
            assert np.allclose(filt.obstacle_centres(tau), [(2.0, 1.5 - 0.1 * tau)]), (
                tau, filt.obstacle_centres(tau))
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()


def _waiting_for_start_time(context, tmp_path):
    """Return a controller on start_mode start_time holding a 4 s line, and its robot."""
    node = _make_node(context, tmp_path, record_bag=False, start_mode='start_time')
    robot = Robot(context, node)
    assert robot.spin_until(lambda: robot.odom_pub.get_subscription_count() > 0
                            and node._cmd_pub.get_subscription_count() > 0)
    robot.traj_pub.publish(_trajectory_msg(line_reference(duration=4.0), robot.t))
    return node, robot


def test_common_start_time_is_t0_and_events_carry_their_sample_stamps(rclpy_context, tmp_path):
    # start_mode start_time: t0 is start_time itself, even when the first sample this
    # controller receives at or after it is a few ticks later (another robot's got an earlier
    # one); every event is stamped with its odometry sample, so stamp - time = t0 exactly.
    node, robot = _waiting_for_start_time(rclpy_context, tmp_path)
    try:
        for _ in range(5):                       # waits for its start time: no command
            robot.tick()
        assert node.state != 'tracking' and not robot.cmds
        start = robot.t + 0.0323                 # 3 ticks ahead, off the odometry grid
        node.set_parameters([Parameter('start_time', value=start)])
        for _ in range(3):                       # samples before the start: still waiting
            robot.tick()
        robot.t += 3 * DT                        # three samples lost: the first one
        # received at or after the start is 27.7 ms after it
        for _ in range(100):
            robot.tick()
        assert node.state == 'tracking'
        assert node.controller.t0 == pytest.approx(start, abs=1e-9)
        assert robot.events and robot.events[0].reason == 'first'
        assert robot.events[0].time == pytest.approx(0.0277, abs=1e-6)
        for msg in robot.events:
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            assert stamp - msg.time == pytest.approx(start, abs=1e-6), msg.reason
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()


def test_a_start_time_that_arrives_late_is_warned_about_and_kept(rclpy_context, tmp_path, capfd):
    # A start_time already 0.3 s past when it arrives: the robot starts that far behind its
    # reference (t0 is still the common start), and the log says so.
    node, robot = _waiting_for_start_time(rclpy_context, tmp_path)
    try:
        for _ in range(40):
            robot.tick()
        start = robot.t - 0.3
        node.set_parameters([Parameter('start_time', value=start)])
        for _ in range(5):
            robot.tick()
        assert node.controller.t0 == pytest.approx(start, abs=1e-9)
        assert robot.events[0].time == pytest.approx(0.3, abs=1e-6)
        err = capfd.readouterr().err
        # Late by 0.29-0.3 s on the node's clock (its last /clock is one tick behind).
        assert re.search(r'start_time \d+\.\d{3} s arrived 0\.[23]\d\d s after it: the robot '
                         r'starts 0\.[23]\d\d s behind its reference', err), err
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()


def test_a_robot_that_cannot_move_gets_a_stall_event_and_a_done_without_arrival(rclpy_context,
                                                                                tmp_path):
    # Issue 22 items 4-5 on the node's interface: the peer's base ignores every command (it
    # stands still), the reference runs at 0.5 m/s. One 'stall' event on wmr/events after
    # about 1 s (from odometry only), then after the 2 s trajectory and arrival_timeout 0.5 s
    # the 'end' event, 1 m from the end pose, and the state 'done' as before.
    node = _make_node(rclpy_context, tmp_path, record_bag=False, arrival_timeout=0.5,
                      initial_weights='lqr')
    robot = Robot(rclpy_context, node)
    try:
        assert robot.spin_until(lambda: robot.odom_pub.get_subscription_count() > 0
                                and node._event_pub.get_subscription_count() > 0)
        robot.pose = np.array([0.0, 0.0, 0.0])
        traj = line_reference(duration=2.0)
        robot.traj_pub.publish(_trajectory_msg(traj, robot.t))
        assert robot.spin_until(lambda: node.state == 'waiting_for_odometry')
        for _ in range(400):
            robot.publish_clock()
            robot.publish_odom()                   # the pose never changes
            robot.t += DT
            if node.state == 'done':
                break
        assert robot.spin_until(lambda: 'done' in robot.states)
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()
    reasons = [e.reason for e in robot.events]
    assert reasons.count('stall') == 1 and reasons[-1] == 'end'
    stall = robot.events[reasons.index('stall')]
    assert stall.time == pytest.approx(1.0, abs=0.015) and stall.infeasible is False
    end = robot.events[-1]
    assert end.time == pytest.approx(2.5, abs=0.015)
    assert math.hypot(end.tracking_error[0], end.tracking_error[1]) == pytest.approx(1.0)
    assert node.controller.stats.arrived is False
    assert not any(e.infeasible for e in robot.events)


def _grid_path(frame, points):
    """Return a NavFn-style nav_msgs/Path: poses on grid steps with identity orientations."""
    path = Path()
    path.header.frame_id = frame
    for x, y in points:
        pose = PoseStamped()
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    return path


def test_a_nav2_plan_in_map_is_transformed_and_each_new_one_is_a_switch(rclpy_context,
                                                                        tmp_path):
    """Nav2's plan: volatile, frame map, identity orientations; republished while tracking."""
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    node = _make_node(rclpy_context, tmp_path, reference_source='path', nominal_speed=0.4,
                      record_bag=False)
    robot = Robot(rclpy_context, node)
    robot.pose = np.array([0.0, 0.0, math.pi / 2])
    nav2 = robot.node.create_publisher(Path, 'plan', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE))          # planner_server's QoS
    static = robot.node.create_publisher(TFMessage, 'tf_static', LATCHED)
    try:
        assert robot.spin_until(lambda: nav2.get_subscription_count() > 0
                                and static.get_subscription_count() > 0
                                and node._cmd_pub.get_subscription_count() > 0)
        tf = TransformStamped()
        tf.header.frame_id, tf.child_frame_id = 'map', 'odom'
        tf.transform.translation.x, tf.transform.translation.y = 1.0, 0.5
        tf.transform.rotation.w = 1.0
        static.publish(TFMessage(transforms=[tf]))
        assert robot.spin_until(lambda: 'map' in node.frames.frames)
        # A zig-zag of grid cells along +y in map from the robot (odom (0, 0) is map (1, 0.5)).
        cells = [(1.0 + 0.05 * ((k + 1) // 2 % 2), 0.5 + 0.05 * k) for k in range(40)]
        nav2.publish(_grid_path('map', cells))
        assert robot.spin_until(lambda: node.state == 'waiting_for_odometry')
        for _ in range(150):
            robot.tick()
        traj = node.controller.trajectory
        assert np.allclose(traj.states[0, :2], (0.0, 0.0), atol=1e-9)   # in odom
        assert abs(traj.states[0, 2] - math.pi / 2) < 0.1               # from the geometry
        first_events = len(robot.events)
        # Republished from where the robot is (as Nav2 does): a switch, not a restart.
        x, y = robot.pose[0] + 1.0, robot.pose[1] + 0.5
        nav2.publish(_grid_path('map', [(x, y + 0.05 * k) for k in range(30)]))
        for _ in range(50):
            robot.tick()
        reasons = [e.reason for e in robot.events[first_events:]]
        assert 'replan' in reasons and 'first' not in reasons
        assert [e.index for e in robot.events] == list(range(len(robot.events)))
        # A path in a frame nobody transforms is refused; the reference in force is kept.
        kept = node.controller.trajectory
        nav2.publish(_grid_path('elsewhere', [(0.0, 0.0), (0.0, 1.0)]))
        for _ in range(20):
            robot.tick()
        assert node.controller.trajectory is kept or np.array_equal(
            node.controller.trajectory.states, kept.states)
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()


def test_keepalive_resends_the_held_command_with_fresh_stamps(rclpy_context, tmp_path):
    from geometry_msgs.msg import TwistStamped

    node = _make_node(rclpy_context, tmp_path, keepalive_period=0.1, record_bag=False,
                      enable_stamped_cmd_vel=True)
    stamped: list[TwistStamped] = []
    robot = Robot(rclpy_context, node, stamped)
    try:
        assert robot.spin_until(lambda: node._cmd_pub.get_subscription_count() > 0)
        robot.traj_pub.publish(_trajectory_msg(line_reference(duration=4.0), robot.t))
        assert robot.spin_until(lambda: node.state == 'waiting_for_odometry')
        for _ in range(200):                          # 2 s of sim time: 20 keep-alive periods
            robot.tick()
        assert robot.spin_until(lambda: len(stamped) >= node.commands_published)
    finally:
        robot.executor.shutdown()
        node.destroy_node()
        robot.node.destroy_node()
    assert node.keepalives_published >= 15
    assert node.commands_published == node.events_published + node.keepalives_published
    times = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in stamped]
    assert all(b >= a for a, b in zip(times, times[1:]))   # each stamped when it was sent
    # No gap between two messages is longer than the keep-alive period (plus one tick).
    assert max(np.diff(times)) <= 0.1 + DT + 1e-9
