"""wmr_interfaces: every message and the service, through real rclpy and its serialisation."""

import math

from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from wmr_interfaces.msg import (CircleObstacle, CriticState, ObstacleArray, Trajectory,
                                TriggerEvent)
from wmr_interfaces.srv import PlanTrajectory


def _obstacles():
    return [CircleObstacle(x=5.0, y=0.1, radius=0.5), CircleObstacle(x=-1.5, y=2.25, radius=0.1)]


def _sample_messages():
    """One message of each type, every field set to a value other than its default."""
    traj = Trajectory()
    traj.header.stamp.sec, traj.header.stamp.nanosec, traj.header.frame_id = 12, 345, 'odom'
    n = 5
    traj.t = [0.0, 0.2, 0.4, 0.6, 0.8]
    traj.x, traj.y, traj.theta = [0.1 * k for k in range(n)], [0.01, -0.02, 0.3, 0.0, 1e-9], \
        [math.pi, -0.5, 0.25, 2.0, -3.0]
    traj.v, traj.omega = [0.5, 0.6, 0.7, -0.2], [1.5, -1.5, 0.0, 0.25]
    traj.x_ref, traj.y_ref, traj.theta_ref = [0.0, 0.1, 0.2, 0.3, 0.4], [0.0] * n, [0.0] * n
    traj.v_ref, traj.omega_ref = [0.5] * 4, [0.0] * 4
    traj.obstacles = _obstacles()
    traj.robot_radius, traj.margin, traj.cost = 0.2, 0.1, 1.25
    traj.success, traj.status, traj.iterations = True, 'Optimization terminated successfully', 17
    traj.solve_time, traj.min_clearance, traj.max_rollout_gap = 0.031, 2.5e-4, 3e-9

    obstacles = ObstacleArray(obstacles=_obstacles())
    obstacles.header.frame_id = 'map'

    event = TriggerEvent(index=7, time=3.21, inter_event_time=0.42, mismatch=0.05,
                         threshold=0.04, reason='trigger', h_cbf=0.31, v=0.48, omega=-0.2,
                         bellman_residual=-0.003)
    event.tracking_error = [0.01, -0.02, 0.03]
    event.header.stamp.sec = 99

    critic = CriticState(event_index=7, weights=[1.0, 0.5, -0.25, 2.0, 0.0, 1e-3],
                         bellman_residual=0.002, value=0.75, weight_drift=0.1)
    critic.header.frame_id = 'odom'
    return [traj, CircleObstacle(x=1.0, y=-2.0, radius=0.3), obstacles, event, critic]


def _fields_equal(a, b):
    """Compare two ROS messages field by field (arrays elementwise, nested recursively)."""
    assert type(a) is type(b)
    for name in a.get_fields_and_field_types():
        va, vb = getattr(a, name), getattr(b, name)
        if hasattr(va, 'get_fields_and_field_types'):
            _fields_equal(va, vb)
        elif isinstance(va, (list, tuple)) and va and hasattr(va[0], 'get_fields_and_field_types'):
            assert len(va) == len(vb), name
            for ea, eb in zip(va, vb):
                _fields_equal(ea, eb)
        elif isinstance(va, (list, tuple, np.ndarray)) or isinstance(vb, np.ndarray):
            assert np.array_equal(np.asarray(va), np.asarray(vb)), name
        else:
            assert va == vb, name


@pytest.mark.parametrize('msg', _sample_messages(), ids=lambda m: type(m).__name__)
def test_serialisation_round_trip(msg):
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 0
    back = deserialize_message(data, type(msg))
    _fields_equal(msg, back)
    assert back == msg


def test_round_trip_detects_a_changed_field():
    """The comparison above is not vacuous: a changed field is noticed."""
    traj = _sample_messages()[0]
    back = deserialize_message(serialize_message(traj), Trajectory)
    back.y[2] += 1e-12
    with pytest.raises(AssertionError):
        _fields_equal(traj, back)


def test_publish_and_receive_every_message(rclpy_context):
    """Each message goes through DDS between two nodes in-process, unchanged."""
    messages = _sample_messages()
    qos = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                     durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    talker = rclpy.create_node('wmr_test_talker', context=rclpy_context)
    listener = rclpy.create_node('wmr_test_listener', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    try:
        received = {}
        for i, msg in enumerate(messages):
            topic = f'wmr_test/m{i}'
            talker.create_publisher(type(msg), topic, qos).publish(msg)
            listener.create_subscription(
                type(msg), topic, lambda m, i=i: received.setdefault(i, m), qos)
        executor.add_node(talker)
        executor.add_node(listener)
        for _ in range(200):
            if len(received) == len(messages):
                break
            executor.spin_once(timeout_sec=0.05)
        assert sorted(received) == list(range(len(messages)))
        for i, msg in enumerate(messages):
            _fields_equal(msg, received[i])
    finally:
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()


def test_service_types_round_trip():
    req = PlanTrajectory.Request(nominal_speed=0.5, obstacles=_obstacles(), use_obstacles=True,
                                 publish=True)
    pose = PoseStamped()
    pose.pose.position.x = 2.0
    req.reference.poses = [PoseStamped(), pose]
    _fields_equal(req, deserialize_message(serialize_message(req), PlanTrajectory.Request))
    res = PlanTrajectory.Response(success=True, message='ok', trajectory=_sample_messages()[0])
    _fields_equal(res, deserialize_message(serialize_message(res), PlanTrajectory.Response))
