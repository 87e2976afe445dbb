"""controller_node's safety filter takes the LaserScan itself (``use_scan``, issue 25 item 4).

The callbacks are driven directly with a node clock the test sets and an exact unicycle the
test integrates (no sleeps, no DDS timing). The oracle of the first test is the true circle
the scans are ray-cast against: the robot's disc must never overlap it, and without the scan
(the same loop, ``use_scan`` false: nobody announced the obstacle) it does.
"""

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message

from wmr_common.conversions import time_from_ns
from wmr_common.parameters import ParameterError
from wmr_common.references import line_reference
from wmr_common.testing import (drive_by_hand, laser_scan, odometry_at, ray_cast_circle,
                                static_transform)
from wmr_common.unicycle import step_exact_scalar
from wmr_etc_controller.controller import EtcController
from wmr_etc_controller.controller_node import ControllerNode
from wmr_interfaces.msg import Trajectory

BEAMS = 360
T0 = 100.0
RADIUS = 0.2          # the controller's robot_radius (default)
#: The obstacle nobody announced: on the path, 1.5 m ahead (x, y, R) [m].
CIRCLE = (1.5, 0.0, 0.3)
#: The sensor's mounting on base_link (x, yaw): ahead of the centre, turned, to test placement.
MOUNT = (0.1, 0.5 * math.pi)


def _stamp(t):
    return time_from_ns(int(round(t * 1e9)))


def _odom_raw(t, x, y, theta):
    return serialize_message(odometry_at(t, x, y, theta))


def _ray_cast(pose, circle=CIRCLE):
    """Ranges of a 360-beam scan from the sensor on ``pose`` against the true ``circle``."""
    x, y, th = pose
    sensor = (x + MOUNT[0] * math.cos(th), y + MOUNT[0] * math.sin(th), th + MOUNT[1])
    return ray_cast_circle(sensor, circle, BEAMS)


def _scan(t, ranges, frame='base_scan', range_max=8.0):
    return laser_scan(t, ranges, frame, range_max)


def _trajectory_msg(traj, t):
    msg = Trajectory()
    msg.header.stamp = _stamp(t)
    msg.header.frame_id = 'odom'
    msg.t = traj.t.tolist()
    msg.x, msg.y, msg.theta = (traj.states[:, i].tolist() for i in range(3))
    msg.v, msg.omega = traj.controls[:, 0].tolist(), traj.controls[:, 1].tolist()
    msg.success = True
    msg.status = 'test'
    return msg


class Rig:
    """A controller_node with a settable clock, its log, commands, events and acks."""

    def __init__(self, context, use_scan=True, extra=()):
        self.node = ControllerNode(context=context, parameter_overrides=[
            Parameter('use_scan', value=use_scan), Parameter('record_bag', value=False),
            Parameter('lockstep', value=True), *extra])
        self.clock, self.log = drive_by_hand(self.node, T0)
        self.cmds, self.events, self.acks = [], [], []
        self.node._send_command = lambda cmd, stamp: self.cmds.append(
            (float(cmd[0]), float(cmd[1])))
        self.node._event_pub.publish = self.events.append
        self.node._critic_pub.publish = lambda msg: None
        self.node._tick_ack_pub.publish = lambda msg: self.acks.append(list(msg.data))
        self.node._on_tf(static_transform('base_link', 'base_scan', MOUNT[0], 0.0, MOUNT[1]), True)
        self.pose = (0.0, 0.0, 0.0)

    def odom(self):
        self.node._on_odom(_odom_raw(self.clock[0], *self.pose))

    def scan(self, circle=CIRCLE):
        self.node._on_scan(_scan(self.clock[0], _ray_cast(self.pose, circle)))

    def drive(self, seconds, scans=True, dt=0.02, scan_every=5):
        """Close the loop: odometry every ``dt``, a scan every ``scan_every`` samples.

        The command of a sample uses the scans before it (as a scan arriving just after).

        Returns the smallest gap between the robot's disc and the true circle [m].
        """
        gap = math.inf
        for k in range(int(round(seconds / dt))):
            self.odom()
            if scans and k % scan_every == 0:
                self.scan()            # after the sample of its stamp: placed exactly
            v, w = self.cmds[-1] if self.cmds else (0.0, 0.0)
            self.pose = step_exact_scalar(*self.pose, v, w, dt)
            self.clock[0] += dt
            cx, cy, r = CIRCLE
            gap = min(gap, math.hypot(self.pose[0] - cx, self.pose[1] - cy) - r - RADIUS)
        return gap

    def errors(self):
        return [text for level, text in self.log.lines if level == 'error']


@pytest.fixture
def rig(rclpy_context):
    rigs = []

    def make(**kwargs):
        rigs.append(Rig(rclpy_context, **kwargs))
        return rigs[-1]

    yield make
    for r in rigs:
        r.node.destroy_node()


def test_a_scan_of_an_unannounced_obstacle_keeps_the_robot_off_the_true_circle(rig):
    """The reference runs through a circle nobody announced: only the scan shows it.

    Without the scan the same loop drives the robot's disc into the circle (the test can
    tell); with it, the disc stays clear of the true circle, the filter changed commands, and
    the scan was placed right (the nearest return on the circle's boundary).
    """
    blind = rig(use_scan=False)
    blind.node._on_trajectory(_trajectory_msg(line_reference(0.5, 8.0), T0))
    assert blind.drive(5.0, scans=False) < -0.1            # collides, deep

    seeing = rig()
    seeing.node._on_trajectory(_trajectory_msg(line_reference(0.5, 8.0), T0))
    gap = seeing.drive(5.0)
    assert gap >= 0.0, gap                                 # never touches the true circle
    assert seeing.pose[0] > 0.6                            # it did drive (not stuck at start)
    assert seeing.node.scans == 50 and seeing.node.scan_refusals == 0
    assert seeing.node.controller.safety_stats.filtered > 0
    points = seeing.node._scan.points
    cx, cy, r = CIRCLE
    assert np.hypot(points[:, 0] - cx, points[:, 1] - cy) == pytest.approx(
        np.full(len(points), r), abs=1e-6)      # on the true circle (float32 ranges)


def test_a_stale_scan_brakes_and_holds_until_a_fresh_one(rig):
    """The held scan older than scan_timeout: one zero command, one error line, then held."""
    r = rig(extra=[Parameter('scan_timeout', value=0.3)])
    r.node._on_trajectory(_trajectory_msg(line_reference(0.5, 20.0), T0))
    far = (30.0, 0.0, 0.3)
    for _ in range(10):                                    # 0.2 s, one scan at its start
        r.odom()
        if r.node._scan is None:
            r.scan(far)
        v, w = r.cmds[-1] if r.cmds else (0.0, 0.0)
        r.pose = step_exact_scalar(*r.pose, v, w, 0.02)
        r.clock[0] += 0.02
    assert r.cmds and r.cmds[-1][0] > 0.1 and not r.errors()
    sent = len(r.cmds)
    scan_stamp = r.node._scan.stamp
    while r.clock[0] - scan_stamp <= 0.3 + 1e-9:           # still fresh: the command holds
        r.odom()
        r.clock[0] += 0.02
    assert r.node.scan_stops == 0
    r.odom()                                               # the first tick with it stale
    assert r.cmds[sent:][-1] == (0.0, 0.0) and r.node.scan_stops == 1
    assert r.events[-1].reason == 'stop'
    errors = r.errors()
    assert len(errors) == 1 and '\n' not in errors[0]
    assert 's old (scan_timeout 0.3 s)' in errors[0] and 'held until a fresh scan' in errors[0]
    assert r.node.state.startswith('fault: the newest scan is')
    held, stamps = len(r.cmds), []
    for _ in range(20):                                    # held: nothing passes, no repeat
        r.clock[0] += 0.02
        r.odom()
        stamps.append(int(round(r.clock[0] * 1e9)))
    assert len(r.cmds) == held and len(r.errors()) == 1
    assert [a[0] for a in r.acks[-20:]] == stamps          # lockstep: every sample answered
    r.node._on_scan(_scan(r.clock[0] - 0.31, _ray_cast(r.pose, far)))
    assert r.node.scan_refusals == 1 and 'scan refused: stamped 0.310 s ago' in \
        r.log.lines[-1][1]
    r.scan(far)
    r.clock[0] += 0.02
    r.odom()
    assert len(r.cmds) == held + 1 and r.cmds[-1][0] > 0.0   # fresh: commands pass again
    assert r.events[-1].reason == 'resume' and r.node.state == 'tracking'
    assert ('info', 'fresh scan: commands pass again') in r.log.lines


def test_before_the_first_scan_nothing_passes_and_lockstep_goes_on(rig):
    """No scan yet: no command, a throttled warning, and every lockstep sample acknowledged."""
    r = rig()
    r.node._on_trajectory(_trajectory_msg(line_reference(0.5, 20.0), T0))
    for _ in range(5):
        r.odom()
        r.clock[0] += 0.02
    assert r.cmds == [] and [a[0] for a in r.acks][-5:] == [
        int(round((T0 + 0.02 * k) * 1e9)) for k in range(5)]
    assert all(a[2] == 1 for a in r.acks[-5:])             # ready: the sim's clock goes on
    warnings = {text for level, text in r.log.lines if level == 'warning'}
    assert warnings == {'no scan yet: command not passed'} and not r.errors()
    r.scan()
    r.odom()
    assert len(r.cmds) == 1 and ('info', 'first scan: commands pass') in r.log.lines


def test_a_scan_before_the_first_odometry_or_tf_is_refused_in_one_line(rig):
    """The sensor pose is unknown: refused, one line each (frames named), nothing kept."""
    r = rig()
    r.node._on_scan(_scan(r.clock[0], _ray_cast(r.pose)))          # no odometry yet
    assert r.node.scan_refusals == 1 and r.node._scan is None
    level, text = r.log.lines[-1]
    assert level == 'warning' and '\n' not in text
    assert "scan refused: in frame 'base_scan', no transform to the planning frame 'odom'" \
        in text
    r.odom()
    r.node._on_scan(_scan(r.clock[0], _ray_cast(r.pose), frame='laser_mount'))  # no TF
    assert r.node.scan_refusals == 2 and "'laser_mount'" in r.log.lines[-1][1]
    r.node._on_scan(_scan(r.clock[0], _ray_cast(r.pose), frame=''))
    assert r.node.scan_refusals == 3 and 'no frame_id' in r.log.lines[-1][1]
    r.node._on_scan(_scan(r.clock[0], _ray_cast(r.pose), range_max=0.5))
    assert r.node.scan_refusals == 4 and 'range_max 0.5 m is shorter' in r.log.lines[-1][1]
    assert r.node._scan is None and r.node.controller.shield.scan_count == 0
    r.scan()
    assert r.node.scans == 1 and r.node.controller.shield.scan_count > 0


def test_scan_parameters_are_checked(rclpy_context):
    with pytest.raises(ParameterError, match="'scan_reach' = 0.5: shorter than the safety "
                                             'filter needs'):
        ControllerNode(context=rclpy_context, parameter_overrides=[
            Parameter('use_scan', value=True), Parameter('scan_reach', value=0.5),
            Parameter('record_bag', value=False)])
    with pytest.raises(ParameterError, match="'use_scan' = True: .*safety_filter is false"):
        ControllerNode(context=rclpy_context, parameter_overrides=[
            Parameter('use_scan', value=True), Parameter('safety_filter', value=False),
            Parameter('record_bag', value=False)])
    node = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('scan_sectors', value=24), Parameter('record_bag', value=False)])
    try:
        assert node.controller.shield.filter.config.scan_sectors == 24
        assert not node.get_subscriptions_info_by_topic('scan')   # use_scan off: none
    finally:
        node.destroy_node()


def test_the_shield_keeps_the_scan_when_a_larger_robot_rebuilds_its_filter():
    """A trajectory with a larger robot radius rebuilds the filter: the scan stays in it."""
    from wmr_etc_controller.config import ControllerConfig

    config = ControllerConfig()
    shield = EtcController(config).shield
    shield.set_scan([(1.0, 0.0), (1.0, 0.1)], (0.0, 0.0), T0)
    old = shield.filter
    shield.set_trajectory(line_reference(0.5, 8.0), robot_radius=0.35, t0=T0)
    assert shield.filter is not old and shield.filter.config.robot_radius == 0.35
    assert shield.scan_count == 2 and shield.filter.scan_time == T0
    # The larger disc is kept off the return: from 0.5 m (gap 0.15 m) full speed is refused.
    shield.build((0.5 - config.look_ahead, 0.0, 0.0), 0.0)
    assert shield.command(1.0, 0.0)[0] < 1.0
    shield.set_scan(None, (0.0, 0.0))
    assert shield.scan_count == 0
