"""The shared helpers of the node tests (wmr_common.testing) against independent oracles.

The ray cast is the oracle of the scan tests, so it is checked here on its own: hand-computed
ranges, and every return of the cast, read back through the scan message and the project's
own :func:`wmr_common.scan.scan_points`, lies on the true circle.
"""

import math

import numpy as np
import pytest

from wmr_common.conversions import pose_from_odometry
from wmr_common.scan import scan_points
from wmr_common.testing import (drive_by_hand, laser_scan, odometry_at, ray_cast_circle,
                                static_transform)


def test_ray_cast_ranges_by_hand():
    """Sensor at the origin heading +x, circle (2, 0) R 0.5: straight ahead 1.5 m, behind none.

    Beam i points at yaw - pi + 2 pi i / 360: beam 180 straight ahead, beam 0 behind. The
    tangent beams are at +-asin(0.5 / 2) = +-14.48 deg: beam 194 (14 deg) hits, 195 (15 deg)
    does not. A range_max short of the circle gives no return.
    """
    ranges = ray_cast_circle((0.0, 0.0, 0.0), (2.0, 0.0, 0.5))
    assert ranges[180] == pytest.approx(1.5, abs=1e-12)
    assert ranges[0] == math.inf and ranges[90] == math.inf
    assert math.isfinite(ranges[194]) and ranges[195] == math.inf
    assert np.count_nonzero(np.isfinite(ranges)) == 29                 # beams 166..194
    # beam 194 at 14 deg: the near root of t^2 - 4 cos(14 deg) t + 3.75 = 0
    c = math.cos(math.radians(14.0))
    assert ranges[194] == pytest.approx(2.0 * c - math.sqrt(4.0 * c * c - 3.75), abs=1e-12)
    assert np.all(ray_cast_circle((0.0, 0.0, 0.0), (2.0, 0.0, 0.5), range_max=1.4) == math.inf)
    # Turned and moved: the sensor at (1, 1) heading +y sees the circle (1, 3) R 0.5 ahead.
    turned = ray_cast_circle((1.0, 1.0, 0.5 * math.pi), (1.0, 3.0, 0.5))
    assert turned[180] == pytest.approx(1.5, abs=1e-12)
    # Inside the circle the ray leaves it behind: no return (the near root is negative).
    assert np.all(ray_cast_circle((2.0, 0.0, 0.0), (2.0, 0.0, 0.5)) == math.inf)


@pytest.mark.parametrize('yaw', [0.0, 1.0, -2.5])
def test_every_cast_return_read_back_from_the_message_lies_on_the_circle(yaw):
    circle = (1.2, -0.7, 0.4)
    msg = laser_scan(3.25, ray_cast_circle((0.0, 0.0, yaw), circle, beams=720), 'laser')
    assert msg.header.frame_id == 'laser' and len(msg.ranges) == 720
    assert msg.header.stamp.sec == 3 and msg.header.stamp.nanosec == 250_000_000
    points, _ = scan_points(msg.ranges, msg.angle_min, msg.angle_increment, msg.range_min,
                            msg.range_max)
    assert len(points) > 20
    c, s = math.cos(yaw), math.sin(yaw)
    world = points @ np.array([[c, s], [-s, c]])              # sensor frame -> plane
    # float32 ranges in the message: micrometres
    assert np.hypot(world[:, 0] - circle[0], world[:, 1] - circle[1]) == pytest.approx(
        np.full(len(points), circle[2]), abs=1e-6)


def test_messages_and_a_node_driven_by_hand():
    odom = odometry_at(2.5, 1.0, -2.0, 0.75)
    assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
    assert pose_from_odometry(odom) == pytest.approx([1.0, -2.0, 0.75], abs=1e-12)
    (tf,) = static_transform('base_link', 'base_scan', 0.1, 0.2, -1.0).transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ('base_link', 'base_scan')
    q = tf.transform.rotation
    assert 2.0 * math.atan2(q.z, q.w) == pytest.approx(-1.0, abs=1e-12)

    class Node:
        pass

    node = Node()
    clock, log = drive_by_hand(node, 100.0)
    assert node._now() == 100.0
    clock[0] += 0.5
    assert node._now() == 100.5
    node.get_logger().warning('one', throttle_duration_sec=1.0)
    node.get_logger().error('two')
    assert log.lines == [('warning', 'one'), ('error', 'two')]
