"""summary: each tick's clearance against each obstacle where it is at that tick (issue 12).

A bag of a robot driving +x at 0.5 m/s while an obstacle crosses its path in -y: the
clearance must equal an independent per-sample computation with the obstacle moved from its
message's stamp; the clearance against the obstacle held still at its (x, y) is far larger.
"""

import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from wmr_bag.summary import load_run, summarize
from wmr_bag.writer import BagWriter
from wmr_common.conversions import fill_odometry, odometry_message, time_from_ns
from wmr_interfaces.msg import CircleObstacle, ObstacleArray, Trajectory, TriggerEvent

T0 = 100.0                   # clock time of tau = 0 [s]
DT = 0.01                    # odometry and ground-truth period [s]
SPEED, R_ROBOT = 0.5, 0.2
# Crosses y = 0 at x = 3 at tau = 7.5 s, when the robot is at x = 3.75: it passes close
# behind the robot (a small positive gap); held still at (3, 3.25) it stays > 2 m away.
OBSTACLE = dict(x=3.0, y=3.25, radius=0.3, vx=0.0, vy=-0.5)   # (x, y) at clock time T0 + 1


def _header(msg, stamp):
    time_from_ns(int(round(stamp * 1e9)), msg.header.stamp)
    msg.header.frame_id = 'odom'
    return msg


def _odometry(stamp, x):
    return fill_odometry(odometry_message('odom', 'base_link'), int(round(stamp * 1e9)),
                         (x, 0.0, 0.0), (SPEED, 0.0))


def _write(path, sim_obstacles=True, trajectory_velocity=True):
    t = np.linspace(0.0, 10.0, 11)
    traj = Trajectory(t=t.tolist(), x=(SPEED * t).tolist(), y=[0.0] * 11, theta=[0.0] * 11,
                      v=[SPEED] * 10 + [0.0], omega=[0.0] * 11, robot_radius=R_ROBOT,
                      margin=0.1)
    # The plan's own copy: at reference time 0 (clock T0), where the obstacle was 1 s earlier.
    moving = dict(OBSTACLE, y=OBSTACLE['y'] + 0.5) if trajectory_velocity else dict(
        OBSTACLE, y=OBSTACLE['y'] + 0.5, vx=0.0, vy=0.0)
    traj.obstacles = [CircleObstacle(**moving)]
    _header(traj, T0 - 0.3)
    items = [('/wmr/trajectory', 'wmr_interfaces/msg/Trajectory', traj, T0 - 0.3)]
    if sim_obstacles:
        sim = _header(ObstacleArray(obstacles=[CircleObstacle(**OBSTACLE)]), T0 + 1.0)
        items.append(('/sim/obstacles', 'wmr_interfaces/msg/ObstacleArray', sim, T0 - 0.2))
    for k, tau in enumerate([0.0, 3.0, 6.0, 9.0]):
        event = _header(TriggerEvent(index=k, time=tau, reason='first' if k == 0 else 'trigger',
                                     v=SPEED), T0 + tau + 0.002)
        items.append(('/wmr/events', 'wmr_interfaces/msg/TriggerEvent', event, T0 + tau))
    for k in range(-20, 1001):
        stamp = T0 + k * DT
        x = SPEED * max(k * DT, 0.0)
        items.append(('/odom', 'nav_msgs/msg/Odometry', _odometry(stamp, x), stamp))
        items.append(('/sim/ground_truth', 'nav_msgs/msg/Odometry', _odometry(stamp, x),
                      stamp))
    with BagWriter(path) as writer:
        for topic, msgtype, _, _ in items:
            writer.add_topic(topic, msgtype)
        for topic, _, msg, stamp in items:
            writer.write(topic, serialize_message(msg), int(round(stamp * 1e9)))
    return path


def _oracle(moving=True):
    """Independent: loop over the samples, the obstacle moved from (x, y) at T0 + 1."""
    gaps = []
    for k in range(-20, 1001):
        stamp, x = T0 + k * DT, SPEED * max(k * DT, 0.0)
        age = (stamp - (T0 + 1.0)) if moving else 0.0
        cx = OBSTACLE['x'] + OBSTACLE['vx'] * age
        cy = OBSTACLE['y'] + OBSTACLE['vy'] * age
        gaps.append(math.hypot(x - cx, 0.0 - cy) - OBSTACLE['radius'] - R_ROBOT)
    return min(gaps)


def test_clearance_against_the_moving_obstacle_of_the_simulator(tmp_path):
    run = load_run(_write(tmp_path / 'bag'))
    assert run.t0 == pytest.approx(T0, abs=1e-9)
    summary = summarize(run, lane_half_width=0.4)
    expected, still = _oracle(moving=True), _oracle(moving=False)
    assert 0.0 < expected < 0.3                   # it passes close behind the robot
    assert still > 2.0                            # a still-obstacle summary would say so
    assert summary['min_obstacle_clearance'] == pytest.approx(expected, abs=1e-9)


def test_the_trajectory_obstacle_moves_from_reference_time_zero(tmp_path):
    # No sim/obstacles: the plan's copy, at reference time 0 (t0 = T0), is the same motion.
    run = load_run(_write(tmp_path / 'bag', sim_obstacles=False))
    summary = summarize(run, lane_half_width=0.4)
    assert summary['min_obstacle_clearance'] == pytest.approx(_oracle(moving=True), abs=1e-9)


def test_still_obstacles_summarise_as_before(tmp_path):
    # vx = vy = 0 (as every obstacle of a bag recorded before the velocities): held still.
    run = load_run(_write(tmp_path / 'bag', sim_obstacles=False, trajectory_velocity=False))
    summary = summarize(run, lane_half_width=0.4)
    truth_x = SPEED * np.maximum(np.arange(-20, 1001) * DT, 0.0)
    cy = OBSTACLE['y'] + 0.5
    expected = np.min(np.hypot(truth_x - OBSTACLE['x'], cy)) - OBSTACLE['radius'] - R_ROBOT
    assert summary['min_obstacle_clearance'] == pytest.approx(expected, abs=1e-12)
