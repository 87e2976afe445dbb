"""wmr_common.scan_placement: the scan checks every scan node shares (ROS-free).

The messages are plain stand-ins (duck typing, as the module reads them); the oracle of the
sensor pose is the transforms composed by hand.
"""

import math
from types import SimpleNamespace

import pytest

from wmr_common.frames import FrameBuffer, Pose2D
from wmr_common.scan_placement import fresh_scan_stamp, ScanRefused, sensor_pose, stamp_seconds


def _scan(sec, nanosec, frame='base_scan'):
    return SimpleNamespace(header=SimpleNamespace(
        frame_id=frame, stamp=SimpleNamespace(sec=sec, nanosec=nanosec)))


def test_a_fresh_scan_gives_its_stamp_and_a_stale_or_frameless_one_is_refused():
    assert stamp_seconds(SimpleNamespace(sec=3, nanosec=250_000_000)) == 3.25
    assert fresh_scan_stamp(_scan(10, 0), 0.5, 10.5) == 10.0        # exactly the timeout
    assert fresh_scan_stamp(_scan(11, 0), 0.5, 10.0) == 11.0        # ahead of the clock
    with pytest.raises(ScanRefused, match=r'^stamped 0\.600 s ago \(scan_timeout 0\.5 s\): '
                                          r'not used$'):
        fresh_scan_stamp(_scan(10, 0), 0.5, 10.6)
    with pytest.raises(ScanRefused, match='^has no frame_id: the sensor pose is unknown$'):
        fresh_scan_stamp(_scan(10, 0, frame=''), 0.5, 10.0)


def test_the_sensor_pose_at_the_stamp_or_a_one_line_refusal():
    frames = FrameBuffer(tolerance=0.0)
    frames.set_transform('base_link', 'base_scan', Pose2D(0.1, 0.0, 0.0), static=True)
    frames.set_transform('odom', 'base_link', Pose2D(1.0, 2.0, 0.0), 10.0)
    frames.set_transform('odom', 'base_link', Pose2D(2.0, 2.0, math.pi / 2), 11.0)
    pose = sensor_pose(_scan(11, 0), frames, 'odom', 11.0)
    # base_link at (2, 2) facing +y; the sensor 0.1 m ahead of it: (2, 2.1).
    assert (pose.x, pose.y, pose.yaw) == pytest.approx((2.0, 2.1, math.pi / 2))
    with pytest.raises(ScanRefused) as refused:
        sensor_pose(_scan(12, 0), frames, 'odom', 12.0)             # after the newest pose
    line = str(refused.value)
    assert line.startswith("in frame 'base_scan', no transform to the planning frame 'odom': ")
    assert '\n' not in line
    with pytest.raises(ScanRefused, match="^in frame 'laser_9', no transform"):
        sensor_pose(_scan(11, 0, frame='laser_9'), frames, 'odom', 11.0)
