"""Robots that avoid each other (issue 12 item 4), ROS-free: meeting_robots.yaml planned in order.

robot1 is planned alone; robot2 is planned against robot1's plan (``World.others``), which
enforces ``|p2(t) - p1(t)| >= r1 + r2 + epsilon`` at every time. Oracle: both plans integrated
by RK45 of eq. (1) and compared at the same times on a dense grid.
"""

import pathlib
import sys

import numpy as np

from wmr_planner.node_config import build_config, PARAMETERS, scenario_defaults
from wmr_planner.planning import solve
from wmr_planner.replanning import OtherRobot, ReplanSession, World
from wmr_planner.scenario import load_scenario

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import rk45_states  # noqa: E402, I100

SCENARIO = (pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
            / 'meeting_robots.yaml')
S = 1_000_000_000


def _config(scenario, robot):
    values = {spec.name: spec.check(spec.declared_default() if spec.default != 'double_array'
                                    else []) for spec in PARAMETERS}
    values.update(scenario_defaults(scenario, robot, ''))
    return build_config(values, scenario.options)


def _solve(problem, options, seed):
    return solve(problem, options, seed=seed)


def _dense(traj, times):
    t = np.asarray(traj.t)
    nodes, dense = rk45_states(t, traj.states[0], traj.controls, samples=10)
    t_dense = np.concatenate([np.linspace(a, b, 10, endpoint=False)
                              for a, b in zip(t[:-1], t[1:])] + [t[-1:]])
    return np.column_stack([np.interp(times, t_dense, dense[:, i]) for i in range(2)])


def test_meeting_robots_pass_each_other_with_clearance():
    scenario = load_scenario(SCENARIO)
    first = ReplanSession().first(0, _config(scenario, 'robot1'), scenario.robot_named(
        'robot1').reference, np.zeros((0, 3)), _solve)
    traj1 = first.plan.trajectory
    # Without coordination the references meet: discs overlap by 0.4 m at t = 10 s.
    ref2 = scenario.robot_named('robot2').reference
    times = np.linspace(0.0, 20.0, 4001)
    apart = np.hypot(*(ref2.sample(times)[0][:, :2] - _dense(traj1, times)).T)
    assert apart.min() < 0.1
    other = OtherRobot('/robot1', 0.2, (traj1.t * S).astype(np.int64), traj1.states[:, :2])
    second = ReplanSession().first(0, _config(scenario, 'robot2'), ref2,
                                   World(np.zeros((0, 3)), None, (other,)), _solve)
    traj2 = second.plan.trajectory
    gap = np.hypot(*(_dense(traj2, times) - _dense(traj1, times)).T)
    need = 0.2 + 0.2 + 0.1  # r1 + r2 + epsilon
    assert gap.min() >= need - 2e-3, f'robots {gap.min():.3f} m apart, need {need} m'
    # Only near the meeting does robot2 leave its reference.
    off = np.hypot(*(_dense(traj2, times) - ref2.sample(times)[0][:, :2]).T)
    assert off[np.abs(times - 10.0) > 5.0].max() < 0.05
    assert second.obstacles.shape == (0, 5), 'other robots are not published as obstacles'
