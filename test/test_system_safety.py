"""System tests of the safety filter (issue 11) with the real nodes, checked from the bag.

Two runs of ``run_scenario.py`` (sim_node, planner_node, controller_node, the recorder):

- a disturbed run, with the simulator's own disturbance and noise parameters (yaw-rate bias
  0.2 rad/s, input noise 0.05 m/s and 0.2 rad/s, odometry noise 5 mm and 0.01 rad) at
  0.8 m/s in a 0.3 m lane past an obstacle;
- a run with an obstacle the planner was not told about: the simulator has it, the
  controller knows it from its ``obstacles`` parameter (a map), the plan runs through it.

The bag is read with rosbags (not the project's reader); clearance and lane are recomputed
from ``sim/ground_truth`` and the scenario, independently of ``summary.json``.

Every run is in lockstep (``--lockstep``): what is tested is the filter's geometry against
the disturbance and the obstacles, not time, and in lockstep a run's outcome (with the sim's
seeded noise) is the same on an idle and a loaded machine. And in one process
(``--single-process``): in lockstep the layout does not change a run (the processes and the
one-process runs of ``test_system_replan.py``, ``test_system_unknown.py`` and
``test_system_lockstep_multi.py`` are identical message for message), and one process costs
half the CPU of five.
"""

import json
import math
import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import domain_environ, read_bag, run_scenario, write_scenario  # noqa: E402

ROBOT_RADIUS = 0.2


def _scenario(name, speed, duration, obstacles, sim=None, controller=None):
    return {
        'name': name, 'frame_id': 'odom',
        'reference': {'type': 'line', 'start': [0.0, 0.0], 'heading': 0.0, 'speed': speed,
                      'duration': duration},
        'obstacles': [{'x': x, 'y': y, 'radius': r} for x, y, r in obstacles],
        'robot': {'radius': ROBOT_RADIUS, 'initial_pose': [0.0, 0.0, 0.0]},
        'limits': {'v_min': -0.2, 'v_max': 1.0, 'omega_min': -1.5, 'omega_max': 1.5},
        'planner': {'margin': 0.1, 'nodes': 40},
        'controller': controller or {}, 'sim': sim or {},
    }


def _run(tmp_path_factory, name, scenario):
    base = tmp_path_factory.mktemp(name)
    path = write_scenario(base / f'{name}.yaml', scenario)
    out = base / 'run'
    with domain_environ() as (_, env):
        code, proc = run_scenario([str(path), '--out', str(out), '--lockstep',
                                   '--single-process'], env,
                                  timeout=240.0)
    assert code == 0, proc.output
    bag = read_bag(out / 'bag')
    summary = json.loads((out / 'summary.json').read_text())
    return bag, summary


def _truth(bag):
    msgs = [m for _, m in bag['/sim/ground_truth']]
    return np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in msgs])


def _planned(bag):
    (traj,) = [m for _, m in bag['/wmr/trajectory']][-1:]
    return np.column_stack([traj.x, traj.y])


def _distance_to_polyline(points, poly):
    # Oracle: dense resampling of the planned nodes (1 mm), nearest sample.
    seg = np.diff(poly, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / 0.001)).astype(int)
    dense = np.concatenate([poly[i] + np.outer(np.arange(k) / k, seg[i])
                            for i, k in enumerate(n)] + [poly[-1:]])
    out = np.empty(len(points))
    for i, p in enumerate(points):
        out[i] = np.min(np.hypot(dense[:, 0] - p[0], dense[:, 1] - p[1]))
    return out


@pytest.fixture(scope='module')
def disturbed(tmp_path_factory):
    sim = {'disturbance_bias_omega': 0.2, 'disturbance_std_v': 0.05,
           'disturbance_std_omega': 0.2, 'noise_std_xy': 0.005, 'noise_std_theta': 0.01,
           'seed': 3}
    scenario = _scenario('disturbed', 0.8, 8.0, [(3.5, 0.2, 0.4)], sim,
                         {'lane_half_width': 0.3})
    return _run(tmp_path_factory, 'disturbed', scenario)


def test_disturbed_run_keeps_clearance_and_lane(disturbed):
    bag, summary = disturbed
    truth = _truth(bag)
    collisions = [m.data for _, m in bag.get('/sim/collisions', [])]
    assert not collisions or max(collisions) == 0
    gap = np.hypot(truth[:, 0] - 3.5, truth[:, 1] - 0.2) - 0.4 - ROBOT_RADIUS
    assert float(np.min(gap)) >= 0.02 - 1e-3           # the controller's safety_margin
    planned = _planned(bag)
    ahead = truth[(truth[:, 0] >= planned[0, 0]) & (truth[:, 0] <= planned[-1, 0])]
    assert float(np.max(_distance_to_polyline(ahead[::5], planned))) <= 0.3
    assert summary['lane_exits'] == 0 and summary['collisions'] in (0, None)
    assert isinstance(summary['filter_infeasible'], int)
    # No chatter under the noise: events against odometry samples while tracking.
    events = [m for _, m in bag['/wmr/events']]
    start = min(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in events)
    end = max(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in events)
    ticks = sum(1 for _, m in bag['/odom']
                if start <= m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec <= end)
    assert ticks > 500 and 1.0 - len(events) / ticks >= 0.9, (len(events), ticks)


@pytest.fixture(scope='module')
def unknown_obstacle(tmp_path_factory):
    extra = [2.5, 0.3, 0.25]                              # across the path, unknown to the plan
    scenario = _scenario('unknown_obstacle', 0.5, 10.0, [(8.0, 3.0, 0.2)],
                         {'obstacles': [8.0, 3.0, 0.2] + extra},
                         {'obstacles': extra, 'lane_half_width': 0.6})
    return _run(tmp_path_factory, 'unknown', scenario)


def test_an_obstacle_the_planner_was_not_told_about_is_avoided(unknown_obstacle):
    bag, summary = unknown_obstacle
    planned = _planned(bag)
    plan_gap = np.hypot(planned[:, 0] - 2.5, planned[:, 1] - 0.3) - 0.25 - ROBOT_RADIUS
    assert float(np.min(plan_gap)) < 0.0                 # the plan runs through it
    truth = _truth(bag)
    collisions = [m.data for _, m in bag.get('/sim/collisions', [])]
    assert not collisions or max(collisions) == 0
    gap = np.hypot(truth[:, 0] - 2.5, truth[:, 1] - 0.3) - 0.25 - ROBOT_RADIUS
    assert float(np.min(gap)) >= 0.02 - 1e-3
    assert truth[-1, 0] > 2.5 + 0.25 + ROBOT_RADIUS         # it went past it, it did not stop
    assert math.isfinite(summary['rms_tracking_error'])


@pytest.fixture(scope='module')
def heading_out(tmp_path_factory):
    """Run issue 22's case 1 in lockstep (deterministic).

    Fig. 1's line at 0.6 m/s for 18 s, the robot 0.25 m right of it and heading -0.9 rad,
    out of the 0.4 m lane; planned from there.
    """
    scenario = _scenario('heading_out', 0.6, 18.0, [(5.0, 0.1, 0.5)])
    scenario['robot']['initial_pose'] = [0.0, -0.25, -0.9]
    scenario['planner']['nodes'] = 90
    base = tmp_path_factory.mktemp('heading_out')
    path = write_scenario(base / 'heading_out.yaml', scenario)
    out = base / 'run'
    with domain_environ() as (_, env):
        code, proc = run_scenario([str(path), '--out', str(out), '--lockstep',
                                   '--single-process'], env,
                                  timeout=240.0)
    assert code == 0, proc.output
    return read_bag(out / 'bag'), json.loads((out / 'summary.json').read_text())


def test_a_start_heading_out_of_the_lane_returns_and_tracks_to_the_mm(heading_out):
    """From the bag's ground truth: back in the lane, then on the plan to the millimetre.

    Before issue 22 the filter held this robot in a strip along the first segment's chord and
    it drove off in a straight line (final error 8.47 m) while the summary saw no lane exit.
    """
    bag, summary = heading_out
    truth = _truth(bag)
    (plan,) = [m for _, m in bag['/wmr/trajectory']][-1:]
    planned = np.column_stack([plan.x, plan.y])
    distance = _distance_to_polyline(truth[::10], planned)
    # It never leaves the lane around the plan (r_hw 0.4 m), and the last 5 s are on it.
    assert float(distance.max()) <= 0.4, float(distance.max())
    tail = _distance_to_polyline(truth[-500:], planned)
    assert float(tail.max()) <= 0.005, float(tail.max())
    end = np.hypot(*(truth[-1] - planned[-1]))
    assert end <= 0.05, end
    assert summary['problems'] == [] and summary['lane_exits'] == 0
