"""A sweep's run moves the scenario's moving obstacles, as the node pipeline does (issue 12).

Fig. 1 with its obstacle crossing the lane in -y at 0.15 m/s. Oracle: the clearance of the
logged ground-truth poses from the obstacle's centre ``c0 + v (t - t0)``, computed here sample
by sample; the same obstacle held still at c0 gives a clearance far larger, so a sweep that
dropped the velocities (the simulator's, the safety filter's or the summary's) fails.
"""

import math
import pathlib

import pytest
import yaml

from wmr_bringup.sweep_params import robot_setups
from wmr_bringup.sweep_run import plan_layout, PlanTask, run_robot, simulate_robot
from wmr_planner.scenario import parse_scenario

FIG1 = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts/scenarios/fig1.yaml'
OBSTACLE = {'x': 6.0, 'y': 1.6, 'radius': 0.4, 'vx': 0.0, 'vy': -0.15}


def _scenario(**changes):
    data = yaml.safe_load(FIG1.read_text())
    data['obstacles'] = [dict(OBSTACLE)]
    data['planner']['nodes'] = 60
    data.update(changes)
    return data


def _gaps(run, radius, moving=True):
    """Independent: per logged sample, the gap to the obstacle where it is at that sample."""
    gaps = []
    for stamp, (x, y, _) in zip(run.odom_t, run.truth):
        age = (stamp - run.t0) if moving else 0.0
        cx, cy = OBSTACLE['x'] + OBSTACLE['vx'] * age, OBSTACLE['y'] + OBSTACLE['vy'] * age
        gaps.append(math.hypot(x - cx, y - cy) - OBSTACLE['radius'] - radius)
    return gaps


def test_the_closed_loop_and_its_summary_move_the_obstacle():
    data = _scenario()
    (setup,) = robot_setups(parse_scenario(data, str(FIG1)))
    assert setup.obstacles == ((6.0, 1.6, 0.4, 0.0, -0.15),)
    outcome = plan_layout(PlanTask('moving', data, str(FIG1)))
    assert outcome.error is None
    plan = outcome.plans[setup.name]
    run = simulate_robot(setup, plan)
    assert run.done and run.collisions == 0
    moving, still = min(_gaps(run, setup.robot_radius)), min(
        _gaps(run, setup.robot_radius, moving=False))
    # The plan keeps the margin from the moving obstacle (0.1 m), the still one is far.
    assert moving == pytest.approx(0.1, abs=0.03)
    assert still > moving + 0.3
    summary = run_robot(setup, plan)
    assert summary['min_obstacle_clearance'] == pytest.approx(moving, abs=1e-9)
    assert summary['collisions'] == 0 and summary['done']


def test_velocities_that_do_not_match_the_obstacles_are_one_line_errors():
    data = _scenario(sim={'obstacles': [5.0, 0.1, 0.5, 9.0, 9.0, 0.5]})
    with pytest.raises(ValueError, match='1 scenario obstacle velocities for 2 simulator'):
        robot_setups(parse_scenario(data, str(FIG1)))
    data = _scenario(obstacles=[{'x': 5.0, 'y': 0.1, 'radius': 0.5}],
                     sim={'obstacle_velocities': [0.0, 0.1], 'obstacles_stamp': 3.0})
    with pytest.raises(ValueError, match='obstacles_stamp = 3 is a clock time'):
        robot_setups(parse_scenario(data, str(FIG1)))
