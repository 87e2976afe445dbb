"""summary: per-tick lane h and clearance from the ground truth, lane exits, infeasible count."""

import math

import numpy as np
import pytest

from wmr_bag.summary import path_distance, RunData, summarize
from wmr_common.unicycle import TimedTrajectory


def _line(duration=10.0, speed=0.5):
    t = np.linspace(0.0, duration, 11)
    return TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], [[speed, 0.0]] * 10)


def _run(truth_y, extra=()):
    t = 0.01 * np.arange(truth_y.size)
    truth = np.column_stack([0.5 * t, truth_y, np.zeros_like(t)])
    return RunData(odom_t=t, odom=truth.copy(), truth_t=t, truth=truth,
                   trajectory=_line(), robot_radius=0.2,
                   obstacles=np.array([[3.0, 0.9, 0.3]]),
                   extra_obstacles=np.array(extra, dtype=float).reshape(-1, 3),
                   event_stamp=np.array([0.0, 2.0, 2.01, 5.0]),
                   event_time=np.array([0.0, 2.0, 2.01, 5.0]),
                   event_dt=np.array([0.0, 2.0, 0.01, 2.99]),
                   event_reason=['first', 'safety', 'infeasible', 'trigger'],
                   event_error=np.zeros((4, 3)), event_h=np.full(4, 0.3),
                   event_u=np.zeros((4, 2)))


def test_an_exit_between_events_is_counted_from_the_ground_truth():
    y = np.zeros(1000)
    y[300:340] = 0.45                    # out of a 0.4 m lane for 0.4 s, twice
    y[600:610] = -0.5
    summary = summarize(_run(y), lane_half_width=0.4)
    assert summary['lane_exits'] == 2
    assert summary['min_h_lane'] == pytest.approx(0.4 - 0.5)
    assert summary['min_h_cbf'] == pytest.approx(0.3)              # the events saw nothing
    assert summary['filter_infeasible'] == 1
    # clearance against the trajectory's obstacle at (3, 0.9), R 0.3: robot near x = 3, y = 0
    assert summary['min_obstacle_clearance'] == pytest.approx(0.9 - 0.3 - 0.2, abs=1e-3)


def test_an_obstacle_the_plan_does_not_know_counts():
    y = np.zeros(1000)
    summary = summarize(_run(y, extra=[(4.0, -0.6, 0.3)]), lane_half_width=0.4)
    assert summary['min_obstacle_clearance'] == pytest.approx(0.6 - 0.3 - 0.2, abs=1e-9)
    assert summary['lane_exits'] == 0 and summary['min_h_lane'] == pytest.approx(0.4)


def test_path_distance_of_a_bend_and_past_the_ends():
    t = np.linspace(0.0, math.pi, 41)
    arc = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], [[1.0, 1.0]] * 40)  # unit circle
    pts = np.array([[0.0, 1.0], [0.0, 0.5], [1.0, 1.0], [-0.5, 2.0 - 0.3]])
    # oracle: the circle of radius 1 about (0, 1); past the end (0, 2) heading -x, sideways
    dist = path_distance(pts, arc)
    assert dist[:3] == pytest.approx([1.0, 0.5, 0.0], abs=1e-3)
    assert dist[3] == pytest.approx(0.3, abs=0.01)     # the last chord's tangent, not exact
