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


def _brute_force_path_distance(points, trajectory, samples_per_interval):
    """Oracle: the distance to every segment of the dense polyline, then the minimum."""
    _, states = trajectory.dense(samples_per_interval)
    xy = states[:, :2]
    xy = xy[np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-9])]
    a, d = xy[:-1], np.diff(xy, axis=0)
    lo, hi = np.zeros(len(a)), np.ones(len(a))
    lo[0], hi[-1] = -np.inf, np.inf
    s = np.clip(np.einsum('knj,nj->kn', points[:, None, :] - a[None], d)
                / np.einsum('nj,nj->n', d, d), lo, hi)
    return np.linalg.norm(points[:, None, :] - (a[None] + s[..., None] * d[None]), axis=2).min(1)


def test_pruned_path_distance_equals_the_search_over_every_segment():
    rng = np.random.default_rng(14)
    for trial in range(40):
        n = int(rng.integers(1, 120))
        t = np.cumsum(np.r_[0.0, rng.uniform(0.05, 0.4, n)])
        controls = np.column_stack([rng.uniform(-0.2, 1.0, n), rng.uniform(-1.5, 1.5, n)])
        controls[:, 1] *= 4.0 if trial % 5 == 0 else 1.0       # tight loops: the path recrosses
        if trial % 7 == 0:
            controls[: n // 2, 0] = 0.0                          # standing: repeated points
        traj = TimedTrajectory.from_rollout(t, rng.uniform(-1.0, 1.0, 3), controls)
        spread = rng.choice([0.01, 0.3, 1.0 + np.ptp(traj.states[:, :2], axis=0).max()])
        pts = traj.states[rng.integers(0, n + 1, 1500), :2] + rng.normal(0.0, spread, (1500, 2))
        spi = int(rng.choice([1, 4, 20]))
        assert path_distance(pts, traj, spi) == pytest.approx(
            _brute_force_path_distance(pts, traj, spi), rel=1e-12, abs=1e-12), trial
