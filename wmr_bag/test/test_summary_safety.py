"""summary: per-tick lane h and clearance from the ground truth, lane exits, infeasible count."""

import math

import numpy as np
import pytest

from wmr_bag.summary import (infer_lane_half_width, path_distance, plan_in_force, RunData,
                             summarize)
from wmr_common.lane import LanePath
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
    # oracle: the circle of radius 1 about (0, 1); past the end (0, 2) heading -x, the end
    # point itself (issue 22: the lane is the path; it was 0.3, sideways from the last chord)
    dist = path_distance(pts, arc)
    assert dist[:3] == pytest.approx([1.0, 0.5, 0.0], abs=1e-3)
    assert dist[3] == pytest.approx(math.hypot(0.5, 0.3), abs=1e-6)


def _brute_force_path_distance(points, trajectory, samples_per_interval):
    """Oracle: the distance to every segment of the dense polyline, then the minimum."""
    _, states = trajectory.dense(samples_per_interval)
    xy = states[:, :2]
    xy = xy[np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-9])]
    a, d = xy[:-1], np.diff(xy, axis=0)
    lo, hi = np.zeros(len(a)), np.ones(len(a))           # nothing past the ends (issue 22)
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
        pts = traj.states[rng.integers(0, n + 1, 500), :2] + rng.normal(0.0, spread, (500, 2))
        spi = int(rng.choice([1, 4, 20]))
        assert path_distance(pts, traj, spi) == pytest.approx(
            _brute_force_path_distance(pts, traj, spi), rel=1e-12, abs=1e-12), trial


def _events_run(trajectory, truth, plans=()):
    """Make a run of its ground truth (t, x, y) from t = 0, events at 0 s and 1 s (t0 = 0)."""
    t = truth[:, 0]
    pose = np.column_stack([truth[:, 1:3], np.zeros_like(t)])
    return RunData(odom_t=t, odom=pose.copy(), truth_t=t, truth=pose, trajectory=trajectory,
                   plans=list(plans), event_stamp=np.array([0.0, 1.0]),
                   event_time=np.array([0.0, 1.0]), event_dt=np.array([0.0, 1.0]),
                   event_reason=['first', 'trigger'], event_error=np.zeros((2, 3)),
                   event_h=np.full(2, 0.4), event_u=np.zeros((2, 2)))


def test_a_robot_driving_off_a_reversing_start_is_out_of_the_lane():
    """Issue 22 item 1: the plan starts by reversing; the robot drives off along its heading.

    The old geometry continued the first chord backwards, along the robot's heading, and
    scored the run lane_exits 0, min_h_lane 0.139. The lane is the path itself now.
    """
    t = np.arange(31) * 0.2
    controls = np.array([[-0.2, 1.5]] * 5 + [[0.6, -0.6]] * 5 + [[0.6, 0.0]] * 20)
    plan = TimedTrajectory.from_rollout(t, [0.0, -0.25, -0.9], controls)
    times = 0.01 * np.arange(601)
    truth = np.column_stack([times, 0.6 * times * math.cos(-0.9),
                             -0.25 + 0.6 * times * math.sin(-0.9)])
    summary = summarize(_events_run(plan, truth), lane_half_width=0.4)
    assert summary['lane_exits'] == 1
    # Oracle: 3.6 m driven straight away; the path's nearest point (brute force, dense).
    _, dense = plan.dense(400)
    far = np.min(np.hypot(dense[:, 0] - truth[-1, 1], dense[:, 1] - truth[-1, 2]))
    assert far > 2.5
    assert summary['min_h_lane'] == pytest.approx(0.4 - far, abs=1e-3)
    # And it is the filter's geometry: the same distance as LanePath's projection.
    d, _ = LanePath(plan).project(truth[-1, 1], truth[-1, 2], 6.0)
    assert summary['min_h_lane'] == pytest.approx(0.4 - abs(d), abs=1e-9)


def _two_plans():
    first = TimedTrajectory.from_rollout(np.linspace(0.0, 10.0, 11), [0.0, 0.0, 0.0],
                                         [[0.5, 0.0]] * 10)           # along +x, 5 m
    second = TimedTrajectory.from_rollout(np.linspace(0.0, 6.0, 7), [2.0, 0.0, math.pi / 2],
                                          [[0.5, 0.0]] * 6)          # from (2, 0) along +y
    return [(0.0, first), (4.0, second)]


def test_each_sample_is_measured_against_the_plan_in_force():
    """After a replan the old plan's path is no lane (the filter holds the new one whole)."""
    plans = _two_plans()
    times = 0.01 * np.arange(701)
    # Along the first plan to (2, 0) at 4 s, then back along it to (0.5, 0) at 7 s.
    x = np.where(times <= 4.0, 0.5 * times, 2.0 - 0.5 * (times - 4.0))
    truth = np.column_stack([times, x, np.zeros_like(times)])
    run = _events_run(plan_in_force(plans), truth, plans)
    summary = summarize(run, lane_half_width=0.4)
    # Oracle: after 4 s the distance from the second plan's path is 2 - x (its start
    # (2, 0) is the nearest point); out when 2 - x > 0.4, once; least h 0.4 - 1.5.
    assert summary['lane_exits'] == 1
    assert summary['min_h_lane'] == pytest.approx(0.4 - 1.5, abs=1e-9)
    # The composite of the pieces in force (the old measure) called this inside the lane.
    assert np.max(path_distance(truth[:, 1:], run.trajectory)) < 1e-9
    # Before the switch the first plan alone: a sample beside the second plan's future
    # path at (2, 1.0) is 1.0 m out at 3 s, whatever the second plan.
    beside = truth.copy()
    beside[300, 1:] = [2.0, 1.0]
    summary = summarize(_events_run(plan_in_force(plans), beside, plans), lane_half_width=0.4)
    assert summary['min_h_lane'] == pytest.approx(0.4 - 1.5, abs=1e-9)
    assert summary['lane_exits'] == 2


def test_lane_half_width_is_inferred_with_the_lane_distance():
    """h_cbf + |d| with d the lane distance of the event's pose (the controller's d)."""
    t = np.linspace(0.0, math.pi, 41)
    arc = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], [[1.0, 1.0]] * 40)  # unit circle
    truth = np.column_stack([np.linspace(0.0, 1.0, 5), np.zeros(5), np.zeros(5)])
    run = _events_run(arc, truth)
    run.event_time = run.event_stamp = np.array([1.0, 2.0])
    # The events' poses lag 0.3 rad along the circle: on the path (d = 0), yet 0.045 m
    # off in the frame of zeta'_d(t_k); the controller reported h_cbf = r_hw = 0.4.
    desired, _ = arc.sample(run.event_time)
    lag = np.column_stack([np.sin(run.event_time - 0.3), 1.0 - np.cos(run.event_time - 0.3)])
    run.event_error = np.column_stack([lag - desired[:, :2], np.zeros(2)])
    assert infer_lane_half_width(run) == pytest.approx(0.4, abs=1e-3)
