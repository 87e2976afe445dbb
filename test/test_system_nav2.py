"""A Nav2-shaped stack with stand-ins, no Nav2 needed (issue 24 item 6).

The base is a ros2_control diff_drive_controller as the sim emulates it: TwistStamped on
``cmd_vel`` (``enable_stamped_cmd_vel``), a command older than ``cmd_vel_timeout`` (0.5 s, by
its stamp) brakes the robot with the warning line ``no good cmd_vel for 0.5 s
(cmd_vel_timeout)``, and a static ``map -> odom`` on ``tf_static`` (odom's origin at
``MAP_TO_ODOM`` in map, not the identity, so that a frame ignored shows as a wrong place).

(a) A stand-in planner_server publishes a NavFn-style staircase ``nav_msgs/Path`` on ``plan``
    (reliable, volatile, depth 1, frame ``map``, identity orientations) to ``controller_node``
    with ``reference_source:=path``. With ``keepalive_period`` 0.2 s the robot reaches the
    path's end (in odom: the map point moved by the transform) and the base does not brake
    while tracking (it brakes only where a gap between commands' stamps exceeds 0.5 s:
    never on an idle machine); with the keep-alive off the controller holds a command as
    long as the trigger says between events, and the base (its watchdog at 0.3 s there)
    brakes in each gap over it, reported by its warning line; both checked gap by gap against
    the stamps the base received (:func:`assert_watchdog_matches_the_gaps`). The same with
    ``safety_filter_node`` between a Twist source (our controller, unstamped, events only,
    on ``cmd_vel_nav``) and the base: Twist in, TwistStamped out, its own keep-alive.
(b) ``bringup_scripts/goal.py`` sends a goal in ``map`` on ``goal_pose`` to ``planner_node``
    (no reference of its own; its ``plan`` output remapped to ``wmr/planner_path`` so that it
    cannot collide with a planner_server's ``plan``), whose plan goes on ``wmr/trajectory`` to
    the controller (stamped, keep-alive) and the stamped base. Mid-run, once the robot is on
    its way, a second goal replaces the first: the robot reaches the second within
    ``goal_tolerance_xy`` (ARRIVED, reason ``goal``, on ``wmr/planner_status``), never the
    first, keeps clear of the obstacle on both routes (ground truth against the obstacle:
    ``|p - c| >= R + r``; sim/collisions 0) and brakes only where the gaps say.
(c) The stand-in planner_server's staircase to ``planner_node`` as its reference path, an
    obstacle on its first leg: the plan (in odom) bends round it and the robot ends on the
    path's end, clear of the obstacle, never braked.

Checked from directly subscribed ground truth (``sim/ground_truth``), the controller's state,
the planner's status and the sim's log. (a) and (b) at real time: the property under test
is the base's watchdog on command stamps against the clock, and the sim's clock in lockstep
stands still while the controller thinks (a keep-alive would never be needed there); the
outcome does not depend on timing (the mid-run goal is sent on the robot's position, not
after a sleep). (c) in lockstep: it tests the route, not time.
"""

from __future__ import annotations

import bisect
import math
import os
import pathlib
import re
import subprocess
import sys
import threading
import time

from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
import pytest
import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String, UInt32

from wmr_bringup.supervisor import ros_args, Supervisor
from wmr_interfaces.msg import PlannerStatus, Trajectory

ROOT = pathlib.Path(__file__).resolve().parents[1]
GOAL_SCRIPT = ROOT / 'bringup_scripts' / 'goal.py'
MAP_TO_ODOM = (1.0, 2.0, 0.0)        # odom's origin in map [x, y, yaw]
ROBOT_RADIUS = 0.2
OBSTACLE = (2.0, 0.05, 0.3)          # odom frame, on the way to the first goal
GOAL_TOLERANCE = 0.1
STARTUP = 60.0                       # [s] a node's start on a loaded 2-core machine
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: The base: a diff_drive_controller with its default cmd_vel_timeout, TwistStamped in.
SIM = {'enable_stamped_cmd_vel': True, 'cmd_vel_timeout': 0.5, 'publish_map_to_odom': True,
       'map_to_odom': list(MAP_TO_ODOM), 'robot_radius': ROBOT_RADIUS}
#: Our controller below such a base: stamped commands, the held one re-sent at 0.2 s < 0.5 s.
CONTROLLER = {'enable_stamped_cmd_vel': True, 'keepalive_period': 0.2, 'record_bag': False}
#: Lockstep as run_scenario --lockstep sets it: the sim owns the clock and advances a sample
#: only when the controller and the planner have reported it done.
LOCKSTEP_SIM = {'lockstep': True, 'publish_clock': True, 'lockstep_planner': True}
LOCKSTEP = {'lockstep': True, 'use_sim_time': True}


def staircase_path_in_map():
    """Return a NavFn-like grid path (0.05 m cells, identity orientations) from odom's origin.

    1 m along +x, a 45 degree staircase of 1 m x 1 m (alternate x and y cells), 0.5 m along
    +y. Returns the (x, y) points in map.
    """
    cell, (x, y) = 0.05, MAP_TO_ODOM[:2]
    points = [(x, y)]
    for _ in range(20):
        x += cell
        points.append((x, y))
    for _ in range(20):
        x += cell
        points.append((x, y))
        y += cell
        points.append((x, y))
    for _ in range(10):
        y += cell
        points.append((x, y))
    return points


def map_to_odom_point(x, y):
    """Return a map point in odom (yaw of MAP_TO_ODOM is 0)."""
    return x - MAP_TO_ODOM[0], y - MAP_TO_ODOM[1]


class Probe:
    """The test's own node: ground truth, the controller's state, the planner's status."""

    def __init__(self, context, lockstep=False):
        self.node = rclpy.create_node('nav2_probe', context=context)
        self.lock = threading.Lock()
        self.truth: list[tuple[float, float, float]] = []
        self.truth_arrivals: list[tuple[float, float]] = []     # (stamp, arrival) [s]
        self.states: list[str] = []
        self.statuses: list[PlannerStatus] = []
        self.collisions = 0
        self.plans: list[Trajectory] = []
        # In lockstep every sample (the sim runs as fast as the nodes: best effort would drop).
        truth_qos = (QoSProfile(history=HistoryPolicy.KEEP_ALL,
                                reliability=ReliabilityPolicy.RELIABLE) if lockstep
                     else QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.node.create_subscription(Odometry, 'sim/ground_truth', self._on_truth, truth_qos)
        self.node.create_subscription(String, 'wmr/controller_state', self._on_state, LATCHED)
        self.node.create_subscription(PlannerStatus, 'wmr/planner_status', self._on_status,
                                      QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                                                 durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.node.create_subscription(UInt32, 'sim/collisions', self._on_collisions, LATCHED)
        self.node.create_subscription(Trajectory, 'wmr/trajectory', self._on_plan, LATCHED)
        # What the stamped base receives: each command's stamp (the base ages it by that),
        # every one (a sample the writer dropped before this reader took it is counted).
        self.command_stamps: list[float] = []
        self.commands_lost = 0
        if not lockstep:
            self.node.create_subscription(
                TwistStamped, 'cmd_vel', self._on_command,
                QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE),
                event_callbacks=SubscriptionEventCallbacks(message_lost=self._on_lost))
        # Nav2's planner_server: reliable, volatile, depth 1.
        self.plan_pub = self.node.create_publisher(
            Path, 'plan', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.VOLATILE))
        self.goal_pub = self.node.create_publisher(
            PoseStamped, 'goal_pose', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_truth(self, msg):
        p = msg.pose.pose.position
        arrived = time.time()                 # the nodes' clock at real time (system time)
        with self.lock:
            self.truth.append((time.monotonic(), p.x, p.y))
            self.truth_arrivals.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec,
                                        arrived))

    def _on_command(self, msg):
        with self.lock:
            self.command_stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    def _on_lost(self, info):
        with self.lock:
            self.commands_lost += int(info.total_count_change)

    def _on_state(self, msg):
        with self.lock:
            self.states.append(msg.data)

    def _on_status(self, msg):
        with self.lock:
            self.statuses.append(msg)

    def _on_plan(self, msg):
        with self.lock:
            self.plans.append(msg)

    def _on_collisions(self, msg):
        with self.lock:
            self.collisions = int(msg.data)

    def position(self):
        with self.lock:
            return self.truth[-1][1:] if self.truth else None

    def track(self):
        with self.lock:
            return [(x, y) for _, x, y in self.truth]

    def close(self):
        # The spin thread ends before the node goes: destroying it under a spin raised in
        # that thread (InvalidHandle, a None guard condition: pytest's thread warnings).
        self.executor.shutdown()
        self.thread.join(timeout=10.0)
        self.node.destroy_node()


def wait_for(condition, timeout, what, logs=(), raises=True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.05)
    if not raises:
        return False
    tails = '\n'.join(f'--- {c.name}\n{c.log_tail(25)}' for c in logs)
    raise AssertionError(f'{what} not within {timeout} s\n{tails}')


def wait_ready(child, text, timeout=STARTUP):
    wait_for(lambda: text in child.log_path.read_text(errors='replace') or not child.running,
             timeout, f'{child.name}: {text!r}', [child])
    assert child.running, child.log_tail(30)


def _stamps(child, text):
    """Wall-clock stamps [s] of the log lines of ``child`` holding ``text``."""
    found = []
    for line in child.log_path.read_text(errors='replace').splitlines():
        match = re.match(r'\[\w+\] \[(\d+\.\d+)\]', line)
        if match and text in line:
            found.append(float(match.group(1)))
    return found


def brakes_while_tracking(sim, controller):
    """Return the base's brake lines before the controller's 'trajectory done' line.

    After the end the controller sends one zero command and no keep-alive (it is not
    tracking), so the base's watchdog fires 0.5 s later on a robot at rest: not counted.
    """
    done = _stamps(controller, 'trajectory done')
    assert done, controller.log_tail(30)
    return sum(1 for t in _stamps(sim, 'no good cmd_vel for ') if t < done[-1])


def assert_watchdog_matches_the_gaps(probe, sim, controller, timeout=0.5):
    """Assert the base braked while tracking where the command stamps say it must, only there.

    The base (``cmd_vel_timeout`` = ``timeout``) ages a command by its stamp: at each physics
    step it brakes once the held command's stamp is ``timeout`` old. The stamps are the
    probe's copy of what the base received (every one, KEEP_ALL). Gaps between consecutive
    stamps ``s1 < s2`` (and from the last to the controller's 'trajectory done'):

    - **must brake**: the step of sim time ``s1 + timeout`` ran before the next command was
      set, which is certain when a ground-truth sample stamped at or after that step reached
      the probe before ``s2`` (the step ran before its publication, and the command is set
      after its stamp). This bounds the physics' lateness by what was seen, not by an
      assumed slack. A command lost on the way voids this bound.
    - **may brake**: gaps over ``timeout - 0.15``: a command delivered more than ``timeout -
      gap`` after its stamp finds the base braked; 0.15 s of delivery is allowed.

    So ``#must <= brakes <= #may``: the watchdog's outcome is tested, not the event pattern,
    which depends on odometry's timing at real time (a 5.8 s run without keep-alive had 44
    events and no gap over 0.5 s, so the base rightly never braked). On an idle machine a
    keep-alive of 0.2 s leaves no gap over 0.35 s: no brake. Returns the gaps [s].
    """
    done = _stamps(controller, 'trajectory done')
    assert done, controller.log_tail(30)
    with probe.lock:
        stamps = [t for t in probe.command_stamps if t < done[-1]]
        lost = probe.commands_lost
        truth = sorted(probe.truth_arrivals)
    assert stamps, 'the base received no command while tracking'
    ends = stamps[1:] + [done[-1]]
    gaps = [b - a for a, b in zip(stamps, ends)]
    brakes = brakes_while_tracking(sim, controller)
    truth_stamps = [t for t, _ in truth]

    def stepped_before(due, deadline):
        k = bisect.bisect_left(truth_stamps, due)
        return k < len(truth) and truth[k][1] < deadline
    must = 0 if lost else sum(b - a > timeout and stepped_before(a + timeout, b)
                              for a, b in zip(stamps, ends))
    may = sum(g > timeout - 0.15 for g in gaps)
    what = (f'{brakes} brakes, {len(gaps)} gaps, longest {max(gaps):.3f} s, {must} certain, '
            f'{may} over {timeout - 0.15:g} s; {lost} lost\n{sim.log_tail(30)}')
    assert must <= brakes <= may, what
    print(what.splitlines()[0])
    return gaps


def min_gap(track, obstacle, radius):
    """Smallest |p - c| - (R + r) over the ground-truth track [m]."""
    cx, cy, r_obs = obstacle
    return min(math.hypot(x - cx, y - cy) - r_obs - radius for x, y in track)


def _path_message(probe, points):
    msg = Path()
    msg.header.frame_id = 'map'
    msg.header.stamp = probe.node.get_clock().now().to_msg()
    for x, y in points:
        pose = PoseStamped()
        pose.header = msg.header
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.w = 1.0          # NavFn: identity orientations
        msg.poses.append(pose)
    return msg


@pytest.mark.parametrize('chain, keepalive', [('direct', 0.2), ('direct', 0.0),
                                              ('filter', 0.2), ('filter', 0.0)])
def test_nav2_path_to_a_stamped_base_with_and_without_keepalive(rclpy_context, tmp_path,
                                                                chain, keepalive):
    """Run a Nav2-style path to a stamped base, directly or through the filter.

    (a); ``filter``: our controller as a Twist source (events only, no keep-alive) into
    ``safety_filter_node`` (Twist in, TwistStamped out, the keep-alive) into the base.
    """
    probe = Probe(rclpy_context)
    with Supervisor(tmp_path, env=os.environ) as sup:
        # Without a keep-alive the base's watchdog is 0.3 s (diff_drive_controller's 0.5 s
        # with it): the trigger's gaps between events exceed 0.3 s several times a run (5-6
        # in 26 on an idle machine), so the brakes' lower bound below is rarely empty.
        timeout = SIM['cmd_vel_timeout'] if keepalive > 0.0 else 0.3
        sim = sup.python('sim', 'wmr_sim.sim_node', ros_args(params={
            **SIM, 'cmd_vel_timeout': timeout}))
        params = {**CONTROLLER, 'keepalive_period': keepalive, 'reference_source': 'path'}
        if chain == 'filter':
            params.update(enable_stamped_cmd_vel=False, keepalive_period=0.0)
            flt = sup.python('filter', 'wmr_safety.safety_filter_node', ros_args(
                params={'stamped_input': False, 'stamped_output': True,
                        'keepalive_period': keepalive, 'robot_radius': ROBOT_RADIUS},
                remaps={'cmd_vel_in': 'cmd_vel_nav', 'cmd_vel_out': 'cmd_vel'}))
        ctl = sup.python('controller', 'wmr_etc_controller.controller_node', ros_args(
            params=params, remaps={'cmd_vel': 'cmd_vel_nav'} if chain == 'filter' else {}))
        try:
            wait_ready(sim, 'sim ready')
            wait_ready(ctl, 'ready:')
            if chain == 'filter':
                wait_ready(flt, 'ready:')
            # Volatile: publish once the controller's subscription has matched (as Nav2's
            # planner_server, whose first plan comes after the controller is up).
            wait_for(lambda: probe.plan_pub.get_subscription_count() > 0, STARTUP,
                     'the controller subscribing plan', [ctl])
            wait_for(lambda: probe.position() is not None, STARTUP, 'ground truth', [sim])
            points = staircase_path_in_map()
            # As planner_server, about once a second until the controller takes it (it
            # refuses a map path until tf_static from the sim has reached it).
            for _ in range(int(STARTUP)):
                probe.plan_pub.publish(_path_message(probe, points))
                if wait_for(lambda: 'tracking' in probe.states, 1.0, '', raises=False):
                    break
            wait_for(lambda: 'done' in probe.states, 60.0, 'the controller done', [ctl, sim])
        finally:
            sup.stop_all(['controller', 'filter', 'sim'])
            probe.close()
    end = map_to_odom_point(*points[-1])
    x, y = probe.track()[-1]
    assert math.hypot(x - end[0], y - end[1]) < GOAL_TOLERANCE, (x, y, end)
    log = ctl.log_path.read_text(errors='replace')
    # Refused only while the transform had not arrived, never once known.
    assert log.count('plan rejected') == log.count("frame 'odom' is unknown"), log[-3000:]
    # Without the keep-alive the held command goes stale in each gap between events over
    # 0.3 s (the base brakes, and says so); with it the commands come every 0.2 s or sooner
    # and the base brakes only where the load held one back over 0.35 s (never when idle).
    assert_watchdog_matches_the_gaps(probe, sim, ctl, timeout)


def _send_goal_script(probe, x, y, yaw, frame):
    """Send a goal with goal.py until the planner plans it (not refused for its frame).

    The planner refuses a map goal until tf_static from the sim has reached it, as it
    should; a user would click again. Returns the number of sends.
    """
    for attempt in range(1, 11):
        with probe.lock:
            seen = len(probe.statuses)
        out = subprocess.run([sys.executable, str(GOAL_SCRIPT), str(x), str(y), str(yaw),
                              '--frame', frame, '--timeout', str(STARTUP)],
                             env=dict(os.environ), capture_output=True, text=True,
                             timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr

        def answered():
            with probe.lock:
                return [(s.state, s.reason) for s in probe.statuses[seen:]
                        if s.state in (PlannerStatus.PLANNED, PlannerStatus.REFUSED)]
        wait_for(answered, 30.0, 'an answer to the goal')
        if answered()[0] != (PlannerStatus.REFUSED, 'goal_frame'):
            assert answered()[0] == (PlannerStatus.PLANNED, 'goal'), answered()
            return attempt
        time.sleep(1.0)  # as a user clicking again; the next answer decides
    raise AssertionError('the goal in map was refused 10 times (no map -> odom)')


def test_goal_pose_to_planner_controller_and_a_stamped_base(rclpy_context, tmp_path):
    probe = Probe(rclpy_context)
    obstacle_param = list(OBSTACLE)
    planner = {'reference.type': 'none', 'obstacles': obstacle_param,
               'robot_radius': ROBOT_RADIUS, 'margin': 0.1, 'goal_tolerance_xy': GOAL_TOLERANCE}
    with Supervisor(tmp_path, env=os.environ) as sup:
        sim = sup.python('sim', 'wmr_sim.sim_node', ros_args(params={
            **SIM, 'obstacles': obstacle_param}))
        ctl = sup.python('controller', 'wmr_etc_controller.controller_node',
                         ros_args(params=CONTROLLER))
        # A Nav2 stack's planner_server owns `plan`: ours is moved out of its way.
        pln = sup.python('planner', 'wmr_planner.planner_node',
                         ros_args(params=planner, remaps={'plan': 'wmr/planner_path'}))
        logs = [pln, ctl, sim]
        try:
            for child, text in ((sim, 'sim ready'), (ctl, 'ready:'), (pln, 'planner ready')):
                wait_ready(child, text)
            wait_for(lambda: probe.position() is not None, STARTUP, 'ground truth', [sim])
            # Goal 1, in map, past the obstacle: the robot sets off towards it.
            goal1 = (4.5 + MAP_TO_ODOM[0], 0.0 + MAP_TO_ODOM[1], 0.0)
            sends = _send_goal_script(probe, *goal1, 'map')
            wait_for(lambda: (probe.position() or (0.0, 0.0))[0] > 0.8, 60.0,
                     'the robot on its way to goal 1', logs)
            # Goal 2 mid-run (in odom, the planner's frame), off to the left.
            goal2 = (1.0, 1.8, math.pi / 2)
            msg = PoseStamped()
            msg.header.frame_id = 'odom'
            msg.header.stamp = probe.node.get_clock().now().to_msg()
            msg.pose.position.x, msg.pose.position.y = goal2[:2]
            msg.pose.orientation.z = math.sin(goal2[2] / 2.0)
            msg.pose.orientation.w = math.cos(goal2[2] / 2.0)
            probe.goal_pub.publish(msg)

            def arrived():
                with probe.lock:
                    return any(s.state == PlannerStatus.ARRIVED for s in probe.statuses)
            wait_for(arrived, 90.0, 'ARRIVED', logs)
            wait_for(lambda: 'done' in probe.states, 30.0, 'the controller done', logs)
        finally:
            sup.stop_all(['planner', 'controller', 'sim'])
            probe.close()
    track = probe.track()
    statuses = [(s.state, s.reason) for s in probe.statuses]
    arrivals = [s for s in probe.statuses if s.state == PlannerStatus.ARRIVED]
    assert len(arrivals) == 1 and arrivals[0].reason == 'goal', statuses
    assert (PlannerStatus.PLANNED, 'goal') in statuses
    g1 = map_to_odom_point(*goal1[:2])
    # Goal 1 was given in map: its plan, in odom, ends at the transformed point; goal 2's is a
    # replan on the running clock (reference_time > 0), not a restart. Any later plan is one
    # from the robot for goal 2 (a stall's replan, a back-off, a retry of a plan that ended
    # short: under load a replan cut by its limits can need one; CI, once), never a new goal.
    planned = [(s.state, s.reason) for s in probe.statuses
               if s.state in (PlannerStatus.PLANNED, PlannerStatus.RECOVERING)]
    assert planned[:2] == [(PlannerStatus.PLANNED, 'goal')] * 2, statuses
    assert all(reason in ('stall', 'recovery', 'goal_retry') for _, reason in planned[2:]), \
        statuses
    assert len(probe.plans) == len(planned), ([p.reference_time for p in probe.plans], statuses)
    first, second = probe.plans[:2]
    assert first.header.frame_id == 'odom' and first.reference_time == 0.0
    assert math.hypot(first.x[-1] - g1[0], first.y[-1] - g1[1]) < GOAL_TOLERANCE
    assert second.reference_time > 0.0
    assert math.hypot(second.x[-1] - goal2[0], second.y[-1] - goal2[1]) < GOAL_TOLERANCE
    # The first goal was replaced: the robot never got near it.
    assert min(math.hypot(x - g1[0], y - g1[1]) for x, y in track) > 1.0
    x, y = track[-1]
    assert math.hypot(x - goal2[0], y - goal2[1]) < GOAL_TOLERANCE, (x, y)
    assert min_gap(track, OBSTACLE, ROBOT_RADIUS) >= 0.0
    assert probe.collisions == 0
    assert_watchdog_matches_the_gaps(probe, sim, ctl)
    text = pln.log_path.read_text(errors='replace')
    # Refused only for the frame, before tf_static reached the planner.
    assert text.count('goal refused') == sends - 1, text[-3000:]


def _publish_path_until_planned(probe, points, logs):
    """Publish the path to the planner again only when it refused it for its frame.

    The planner refuses a map path until tf_static from the sim has reached it (REFUSED,
    reason reference_frame). Not again after a fixed wait: a plan that took longer than the
    wait (2.3 s under load, once) was planned twice, a new path being a new reference.
    """
    end = time.monotonic() + STARTUP
    while time.monotonic() < end:
        with probe.lock:
            seen = len(probe.statuses)
        probe.plan_pub.publish(_path_message(probe, points))

        def answered():
            with probe.lock:
                return bool(probe.plans) or any(s.state == PlannerStatus.REFUSED
                                                for s in probe.statuses[seen:])
        wait_for(answered, STARTUP, 'the planner planning or refusing the path', logs)
        with probe.lock:
            if probe.plans:
                return
            refusals = [(s.reason, s.message) for s in probe.statuses[seen:]
                        if s.state == PlannerStatus.REFUSED]
        assert refusals[0][0] == 'reference_frame', refusals
        time.sleep(0.2)             # as planner_server, a moment before the next try
    raise AssertionError('the map path was refused for its frame until the timeout')


def test_nav2_global_path_through_our_planner_round_an_obstacle(rclpy_context, tmp_path):
    """The recommended route: Nav2's global path to planner_node, its plan to the controller.

    The stand-in planner_server's staircase (in map) goes to the planner as its reference
    (``-r wmr/reference_path:=plan``; the planner's own ``plan`` moved to
    ``wmr/planner_path``); an obstacle stands on the path's first leg. The planner's plan (in
    odom) bends round it, the controller tracks it on the stamped base with the keep-alive.
    The path is published once (until planned): a republished path restarts the planner's
    reference clock from its initial pose today (a new reference is a new clock).

    In lockstep (the sim owns the clock; the controller and the planner are in its
    handshake, as ``run_scenario.py --lockstep`` sets them): what is tested is the route, its
    frames and the plan round the obstacle, and how closely the robot ends on the path's end,
    which at real time depends on the machine's load (at load 14 it ended 0.107 m off). The
    base's watchdog still ages each command by its stamp on the sim's clock, and the
    keep-alive runs on that clock.
    """
    probe = Probe(rclpy_context, lockstep=True)
    obstacle = (0.8, 0.02, 0.15)                       # odom frame, on the first leg
    with Supervisor(tmp_path, env=os.environ) as sup:
        sim = sup.python('sim', 'wmr_sim.sim_node', ros_args(params={
            **SIM, 'obstacles': list(obstacle), **LOCKSTEP_SIM}))
        ctl = sup.python('controller', 'wmr_etc_controller.controller_node',
                         ros_args(params={**CONTROLLER, **LOCKSTEP}))
        pln = sup.python('planner', 'wmr_planner.planner_node', ros_args(
            params={'reference.type': 'none', 'obstacles': list(obstacle),
                    'robot_radius': ROBOT_RADIUS, 'margin': 0.1, **LOCKSTEP},
            remaps={'wmr/reference_path': 'plan', 'plan': 'wmr/planner_path'}))
        logs = [pln, ctl, sim]
        try:
            for child, text in ((sim, 'sim ready'), (ctl, 'ready:'), (pln, 'planner ready')):
                wait_ready(child, text)
            wait_for(lambda: probe.plan_pub.get_subscription_count() > 0, STARTUP,
                     'the planner subscribing plan', logs)
            points = staircase_path_in_map()
            _publish_path_until_planned(probe, points, logs)
            wait_for(lambda: 'done' in probe.states, 60.0, 'the controller done', logs)
        finally:
            sup.stop_all(['planner', 'controller', 'sim'])
            probe.close()
    assert len(probe.plans) == 1, [p.reference_time for p in probe.plans]
    plan = probe.plans[0]
    end = map_to_odom_point(*points[-1])
    assert plan.header.frame_id == 'odom'
    assert math.hypot(plan.x[-1] - end[0], plan.y[-1] - end[1]) < GOAL_TOLERANCE
    track = probe.track()
    x, y = track[-1]
    assert math.hypot(x - end[0], y - end[1]) < GOAL_TOLERANCE, (x, y, end)
    assert min_gap(track, obstacle, ROBOT_RADIUS) >= 0.0
    assert probe.collisions == 0
    assert brakes_while_tracking(sim, ctl) == 0, sim.log_tail(30)
