"""The controller's safety filter against a moving obstacle (issue 12 item 3), ROS-free.

Oracles are independent of the filter: the ground-truth gap between the robot disc and the
obstacle's true centre ``c + c' t`` along the closed loop, and the barrier recomputed by hand
at the moved centre.
"""

import math

import numpy as np
import pytest

from wmr_bringup.closed_loop import line_reference, run_closed_loop
from wmr_etc_controller.config import ControllerConfig
from wmr_etc_controller.controller import EtcController
from wmr_safety.safety import SafetyConfig, SafetyFilter

ROBOT_RADIUS = 0.2
# Crosses the line y = 0 at t = 2 / 0.35 = 5.7 s, when the reference is at x = 2.86 m.
OBSTACLE = (3.0, -2.0, 0.3)
VELOCITY = (0.0, 0.35)


def _gap(result, velocity=VELOCITY):
    """Smallest true distance robot disc - obstacle over the run [m]."""
    cx = OBSTACLE[0] + velocity[0] * result.t
    cy = OBSTACLE[1] + velocity[1] * result.t
    dist = np.hypot(result.poses[:, 0] - cx, result.poses[:, 1] - cy)
    return float(np.min(dist - OBSTACLE[2] - ROBOT_RADIUS))


def _run(safety_filter, obstacle_row):
    ctrl = EtcController(ControllerConfig(safety_filter=safety_filter,
                                          robot_radius=ROBOT_RADIUS))
    traj = line_reference(0.5, 12.0)
    if obstacle_row is not None:
        ctrl.set_obstacles('topic', [obstacle_row])
    return ctrl, run_closed_loop(ctrl, traj, (0.0, 0.0, 0.0), 0.02)


def test_crossing_obstacle_is_avoided_with_its_predicted_centre():
    _, off = _run(False, None)
    assert _gap(off) < 0.0                         # the crossing hits a robot that tracks
    # Told the obstacle as still (its position at t = 0), the filter protects the wrong place.
    _, still = _run(True, OBSTACLE)
    assert _gap(still) < 0.0
    ctrl, on = _run(True, OBSTACLE + VELOCITY)
    eps_s = ctrl.config.safety_margin
    assert _gap(on) >= eps_s - 1e-3                 # |p - c(t)| >= R + r + eps_s, every tick
    # It gave way and then went on: the robot ends near the end of the line.
    assert on.poses[-1, 0] > 4.0


def test_barrier_uses_the_moved_centre():
    cfg = SafetyConfig(odom_error_xy=0.0, odom_error_theta=0.0, lane_half_width=0.0)
    moving, still = SafetyFilter(cfg), SafetyFilter(cfg)
    x0, y0, radius, vx, vy, t_ref = 2.0, 1.0, 0.3, -0.4, 0.2, 1.5
    moving.set_obstacles([(x0, y0, radius, vx, vy, t_ref)])
    t = 4.0
    cx, cy = x0 + vx * (t - t_ref), y0 + vy * (t - t_ref)
    still.set_obstacles([(cx, cy, radius)])
    pose = (0.416, 1.753, 0.3)              # q 0.6 m from the centre, where it is heading
    h = moving.build(*pose, time=t)
    still.build(*pose, time=t)
    qx = pose[0] + cfg.look_ahead * math.cos(pose[2])
    qy = pose[1] + cfg.look_ahead * math.sin(pose[2])
    inflated = radius + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
    assert h == pytest.approx(math.hypot(qx - cx, qy - cy) - inflated, abs=1e-12)
    assert moving.obstacle_centres(t) == [pytest.approx((cx, cy))]
    (a_v, a_w, b, _), = moving.constraints
    (s_v, s_w, s_b, _), = still.constraints
    assert (a_v, a_w) == pytest.approx((s_v, s_w))
    # h' = n^T (q' - c'): the row needs n^T c' more (here the obstacle approaches: n^T c' > 0),
    # plus a larger one-tick margin for the relative speed.
    n = np.array([qx - cx, qy - cy]) / math.hypot(qx - cx, qy - cy)
    approach = float(n @ np.array([vx, vy]))
    assert approach > 0.0
    assert b >= s_b + approach - 1e-12


def test_topic_obstacle_is_placed_at_its_stamp():
    ctrl = EtcController(ControllerConfig(robot_radius=ROBOT_RADIUS))
    ctrl.set_trajectory(line_reference(0.5, 12.0), 100.0)
    # Seen at clock 102 s (reference time 2 s) at (3, -2), moving +y at 0.35 m/s.
    ctrl.set_obstacles('topic', [OBSTACLE + VELOCITY], stamp=102.0)
    filt = ctrl.shield.filter
    assert filt is not None
    (cx, cy), = filt.obstacle_centres(5.0)
    assert (cx, cy) == pytest.approx((3.0, -2.0 + 0.35 * 3.0))
    # The trajectory's obstacles are given at reference time 0.
    ctrl.set_obstacles('topic', [])
    ctrl.set_obstacles('trajectory', [OBSTACLE + VELOCITY])
    (cx, cy), = filt.obstacle_centres(5.0)
    assert (cx, cy) == pytest.approx((3.0, -2.0 + 0.35 * 5.0))


def test_bad_obstacle_rows_are_refused_with_a_clear_error():
    ctrl = EtcController(ControllerConfig())
    with pytest.raises(ValueError, match='x, y, R'):
        ctrl.set_obstacles('topic', [(1.0, 2.0, 0.3, 0.1)])
    with pytest.raises(ValueError, match='stamp must be finite'):
        ctrl.set_obstacles('topic', [(1.0, 2.0, 0.3)], stamp=math.nan)
    with pytest.raises(ValueError, match='velocity and time must be finite'):
        SafetyFilter(SafetyConfig()).set_obstacles([(1.0, 2.0, 0.3, math.inf, 0.0)])
