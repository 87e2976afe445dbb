"""bringup_scripts/goal.py: one PoseStamped delivered to a subscriber, or a one-line failure."""

import math
import os
import pathlib
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / 'bringup_scripts' / 'goal.py'


def test_a_goal_reaches_a_namespaced_subscriber(rclpy_context, ros_domain):
    node = rclpy.create_node('goal_listener', namespace='robot1', context=rclpy_context)
    got = []
    node.create_subscription(PoseStamped, 'goal_pose', got.append,
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    proc = subprocess.Popen([sys.executable, str(SCRIPT), '2.5', '-1', '1.2', '--ns', 'robot1',
                             '--frame', 'map'], env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0      # bounds a hang only
        while proc.poll() is None or not got:
            assert time.monotonic() < deadline, proc.stderr.read() if proc.poll() else ''
            executor.spin_once(timeout_sec=0.05)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, err
    assert 'sent (2.5, -1, 1.2 rad) in map on /robot1/goal_pose' in out
    (goal,) = got
    assert goal.header.frame_id == 'map'
    assert (goal.pose.position.x, goal.pose.position.y) == (2.5, -1.0)
    q = goal.pose.orientation
    assert math.isclose(math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z), 1.2, abs_tol=1e-12)


@pytest.mark.parametrize('args, code, text', [
    (['1', '2', '--timeout', '0.5'], 1, 'no subscriber on /goal_pose within 0.5 s'),
    (['nan', '2'], 2, 'x must be a finite number'),
    (['1', '2', '--frame', ''], 2, 'non-empty names'),
])
def test_failures_are_one_line(ros_domain, args, code, text):
    out = subprocess.run([sys.executable, str(SCRIPT), *args], env=dict(os.environ),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == code
    assert text in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
