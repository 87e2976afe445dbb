"""Replan in the closed loop without ROS (issue 12 items 1 and 6): planner session + controller.

A 20 s line at 0.5 m/s; 6 s in, an obstacle appears on the line 3 s ahead of the robot. The
planner replans from the plan in force at its switch time; the controller takes the replan at
that reference time. The robot moves by the exact unicycle (eq. 1) under the held commands.
Checked: one 'replan' event at the switch, event index and time continuing, no burst of
events, no jump in the command, the robot never stops, it tracks the plan in force within
2 cm and keeps clearance.
"""

import math

import numpy as np

from wmr_common.unicycle import step_exact
from wmr_etc_controller.controller import ControllerConfig, EtcController
from wmr_planner.node_config import build_config, PARAMETERS
from wmr_planner.planning import PlannerOptions, solve
from wmr_planner.reference import LineReference
from wmr_planner.replanning import Odometry, ReplanSession

S = 1_000_000_000
DT = 0.02  # controller tick and odometry period [s]
OBSTACLE = np.array([[4.5, 0.0, 0.3]])  # on the line, reached at t = 9 s


def _planner_config(**changes):
    values = {spec.name: spec.check(spec.declared_default() if spec.default != 'double_array'
                                    else []) for spec in PARAMETERS}
    values.update(nodes=100, w_p=5.0, **changes)
    return build_config(values, PlannerOptions())


def _solve(problem, options, seed):
    return solve(problem, options, seed=seed)


def test_replan_mid_run_switches_once_without_jump_burst_or_stop():
    reference = LineReference(speed=0.5, duration=20.0)
    config = _planner_config()
    session = ReplanSession()
    first = session.first(0, config, reference, np.zeros((0, 3)), _solve)
    session.accept(first)
    controller = EtcController(ControllerConfig())
    controller.set_trajectory(first.plan.trajectory, 0.0)
    pose = np.zeros(3)
    u = (0.0, 0.0)
    events, commands, poses, times, in_force = [], [], [], [], []
    replan = None
    for i in range(int(19.0 / DT)):
        t = i * DT
        if replan is None and t >= 6.0:  # the obstacle is announced
            replan = session.replan(int(round(t * S)), config, reference, OBSTACLE,
                                    Odometry(pose.copy(), int(round(t * S))), _solve)
            session.accept(replan)
            controller.switch_trajectory(replan.plan.result.trajectory,
                                         replan.plan.reference_time)
        res = controller.step(t, tuple(pose))
        if res.command is not None:
            u = res.command
        if res.event is not None:
            events.append(res.event)
        plan = (replan if replan is not None and t >= replan.plan.reference_time
                else first).plan.trajectory
        in_force.append(plan.sample(t)[0])
        commands.append(u)
        poses.append(pose.copy())
        times.append(t)
        pose = step_exact(pose, u[0], u[1], DT)
    times, poses, commands = np.array(times), np.array(poses), np.array(commands)
    in_force = np.array(in_force)
    t_s = replan.plan.reference_time

    switch = [e for e in events if e.reason == 'replan']
    assert len(switch) == 1, [e.reason for e in events]
    assert t_s <= switch[0].time < t_s + DT + 1e-9, 'the switch is at its reference time'
    assert [e.index for e in events] == list(range(len(events))), 'index continues'
    assert all(b.time > a.time for a, b in zip(events, events[1:])), 'time continues'
    assert abs(switch[0].time - switch[0].stamp) < 1e-12, 'reference time = clock - t0 (0)'
    # No burst: after the switch events come no faster than the plan's own control steps
    # (one per 0.2 s node interval on the curve round the obstacle; a burst would be events
    # on consecutive ticks).
    soon = [e for e in events if t_s < e.time < t_s + 1.0]
    assert all(e.inter_event_time >= 0.15 for e in soon), [
        (round(e.time, 2), round(e.inter_event_time, 3)) for e in soon]
    assert sum(e.time < t_s + 0.5 for e in soon) <= 2
    # No jump in the command at the switch.
    k = int(np.searchsorted(times, switch[0].time))
    jump = np.abs(commands[k] - commands[k - 1])
    assert jump[0] < 0.05 and jump[1] < 0.2, f'command jump {jump} at the switch'
    # The robot never stops (ground truth speed) and tracks the plan in force within 2 cm.
    speed = np.hypot(*np.diff(poses[:, :2], axis=0).T) / DT
    assert speed[int(1.0 / DT):].min() >= 0.2, f'speed dropped to {speed.min():.3f} m/s'
    err = np.hypot(*(poses[:, :2] - in_force[:, :2]).T)
    settled = times >= 2.0
    assert err[settled].max() <= 0.02, f'{err[settled].max():.4f} m from the plan in force'
    # Away from the obstacle (outside +-2 s of passing it at t = 9 s): near the reference.
    ref = reference.sample(times)[0]
    away = settled & (np.abs(times - 9.0) > 2.0)
    off = np.hypot(*(poses[away, :2] - ref[away, :2]).T)
    assert off.max() <= 0.02 + 0.015, f'{off.max():.4f} m from the reference away from it'
    # Clearance from the obstacle: robot disc (r = 0.2 m) outside the obstacle.
    d = np.hypot(poses[:, 0] - OBSTACLE[0, 0], poses[:, 1] - OBSTACLE[0, 1])
    assert (d - OBSTACLE[0, 2] - 0.2).min() > 0.05, 'the robot disc enters the obstacle'
    assert math.isfinite(replan.plan.result.min_clearance)


def test_runner_plans_robots_in_order():
    import pathlib

    from wmr_bringup.run_parameters import robot_runs
    from wmr_planner.scenario import load_scenario

    path = (pathlib.Path(__file__).resolve().parents[1] / 'bringup_scripts' / 'scenarios'
            / 'meeting_robots.yaml')
    runs = robot_runs(load_scenario(path), path, pathlib.Path('/tmp/unused'), False, 1.0)
    assert 'other_robots' not in runs[0].planner_params
    assert runs[1].planner_params['other_robots'] == ['/robot1']
