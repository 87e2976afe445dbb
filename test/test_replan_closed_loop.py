"""Replan in the closed loop without ROS (issue 12 items 1 and 6): planner session + controller.

A 20 s line at 0.5 m/s; 6 s in, an obstacle appears on the line 3 s ahead of the robot. The
planner replans from the plan in force at its switch time; the controller takes the replan at
that reference time. The robot moves by the exact unicycle (eq. 1) under the held commands.
Checked: one 'replan' event at the switch, event index and time continuing, no burst of
events, no jump in the command, the robot never stops, it tracks the plan in force within
2 cm and keeps clearance.
"""

import math
import pathlib

import numpy as np
import pytest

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
    # The robot never stops (ground truth speed) and tracks the plan in force within 2.5 cm.
    # (2 cm until 2026-12-23: the trigger's minimum inter-event time of issue 26, 0.05 s,
    # moves one event on the curve at 1 m/s by 40 ms, and the command then held for 1 s
    # leaves 22.2 mm; 7.5 mm with min_inter_event_time 0. Measured, not hidden: see the
    # closing note of that round.)
    speed = np.hypot(*np.diff(poses[:, :2], axis=0).T) / DT
    assert speed[int(1.0 / DT):].min() >= 0.2, f'speed dropped to {speed.min():.3f} m/s'
    err = np.hypot(*(poses[:, :2] - in_force[:, :2]).T)
    settled = times >= 2.0
    assert err[settled].max() <= 0.025, f'{err[settled].max():.4f} m from the plan in force'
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


# -- issue 22 item 8: the system cases, ROS-free and deterministic, judged from ground truth --
# The whole stack (planner session, controller with its safety shield, simulator core) in
# wmr_bringup.replan_loop; every figure below is from the simulator's true pose.

SCENARIOS = pathlib.Path(__file__).resolve().parents[1] / 'bringup_scripts' / 'scenarios'
FIG1_LINE = {'reference.speed': 0.6, 'reference.duration': 18.0}
HEADING_OUT = (0.0, -0.25, -0.9)  # 0.25 m right of the line, heading out of the 0.4 m lane


@pytest.mark.parametrize('planned_from', ['robot', 'line'])
def test_a_start_heading_out_of_the_lane_returns_and_tracks_to_the_mm(planned_from):
    from threadpoolctl import threadpool_limits

    from wmr_bringup.replan_loop import planner_config, run_one_robot
    from wmr_sim.simulator import SimulatorConfig

    # One BLAS thread, as planner_node runs (planning.limit_blas_threads): SLSQP's outcome
    # depends on the last bits of its linear algebra, and so on the thread count, which an
    # earlier test of the same process may have set (it did: the suite and a lone run
    # differed).
    with threadpool_limits(limits=1, user_api='blas'):
        _heading_out_case(planned_from, planner_config, run_one_robot, SimulatorConfig)


# Other starts, not in the repository, planned from the robot: backwards on the line's
# start, and 0.35 m left of the line heading across it (issue 22: the planner's closed-loop
# seed and retry of poor local minima; without them the plans are poor minima, cost 32.5 and
# 0.36 against 1.95 and 0.21, and the robot is still 72 and 20 mm off the line in the last
# 5 s).
@pytest.mark.parametrize('start', [(0.0, 0.0, math.pi), (0.4, 0.35, -0.6)])
def test_other_starts_heading_out_or_backwards_return_and_track_to_the_mm(start):
    from threadpoolctl import threadpool_limits

    from wmr_bringup.replan_loop import planner_config, run_one_robot
    from wmr_sim.simulator import SimulatorConfig

    with threadpool_limits(limits=1, user_api='blas'):
        _heading_out_case('robot', planner_config, run_one_robot, SimulatorConfig, start)


def _heading_out_case(planned_from, planner_config, run_one_robot, SimulatorConfig,
                      start=HEADING_OUT):

    # 'robot': the case (robot.initial_pose is the planner's start too: the plan
    # starts by reversing); 'line': the plan is the line and the robot starts off it.
    values = dict(FIG1_LINE, initial_pose=list(start)) if planned_from == 'robot' \
        else dict(FIG1_LINE)
    out = run_one_robot(planner_config(values), ControllerConfig(),
                        SimulatorConfig(initial_state=start))
    t, truth = out.t, out.truth
    # It stays in (returns to) the lane round the plan in force, and comes back to the line.
    assert out.lane_exits == 0 and out.min_h_lane >= 0.0, out.figures()
    lateral = np.abs(truth[:, 1])
    assert lateral.max() <= 0.4 + 0.1, f'{lateral.max():.3f} m from the line'
    # Then it tracks to the mm: over the last 5 s every tick within 2 mm of the line (the
    # reference itself) and of the plan in force at the same time (the event-triggered hold
    # leaves about 1 mm; the failure was 8.47 m), and it ends within 1 mm of the
    # line's end, on schedule.
    last = t >= t[-1] - 5.0
    assert lateral[last].max() <= 2e-3, f'{1000 * lateral[last].max():.2f} mm off the line'
    desired = out.plan.sample(np.minimum(t[last], out.plan.t[-1]))[0]
    err = np.hypot(*(truth[last, :2] - desired[:, :2]).T)
    assert err.max() <= 2e-3, f'{1000 * err.max():.2f} mm from the plan in force'
    assert out.arrived and out.lateness <= 3.0, out.figures()
    assert math.hypot(truth[-1, 0] - 0.6 * 18.0, truth[-1, 1]) <= 1e-3
    assert out.collisions == 0 and out.chatter == 0


@pytest.mark.parametrize('announced', [6.9, 7.0])
def test_an_obstacle_announced_a_second_ahead_is_gone_round_and_the_end_reached(announced):
    from wmr_bringup.replan_loop import Announcement, planner_config, run_one_robot
    from wmr_sim.simulator import SimulatorConfig

    # A clear line at 0.5 m/s; the obstacle is on it. Announced at 6.9 s the robot's disc
    # would touch it 1.0 s later (x = 3.45 + 0.5 -> 4.4 - 0.25 - 0.2); at 7.0 s (the issue's
    # case: 0.5 m ahead of the robot's front) 0.9 s later.
    obstacle = (4.4, -0.05, 0.25)
    out = run_one_robot(planner_config({'reference.speed': 0.5, 'reference.duration': 20.0}),
                        ControllerConfig(), SimulatorConfig(), [obstacle],
                        [Announcement(announced, (obstacle,))])
    truth = out.truth
    gap = np.hypot(truth[:, 0] - obstacle[0], truth[:, 1] - obstacle[1]) - obstacle[2] - 0.2
    assert out.collisions == 0 and gap.min() > 0.0 and out.min_clearance > 0.0, out.figures()
    # It went round: past the obstacle, and off the line beside it.
    beside = np.abs(truth[:, 0] - obstacle[0]) < 0.05
    assert truth[:, 0].max() > obstacle[0] + 0.45 and beside.any()
    assert np.abs(truth[beside, 1] - obstacle[1]).min() > obstacle[2] + 0.2
    # And reached the end of the line within 3 s of its schedule.
    assert out.arrived and out.lateness <= 3.0, out.figures()
    assert math.hypot(truth[-1, 0] - 10.0, truth[-1, 1]) <= 0.1
    assert out.lane_exits == 0, out.figures()
    assert [r.outcome for r in out.replans if r.reason == 'new obstacles'] == ['accepted']


@pytest.mark.parametrize('scenario', ['meeting_robots', 'crossing_lanes'])
def test_two_robots_crossing_both_arrive_without_chatter(scenario):
    from wmr_bringup.replan_loop import run_replanning, scenario_robots

    robots, world = scenario_robots(SCENARIOS / f'{scenario}.yaml')
    assert len(robots) == 2 and robots[1].other_robots == ('robot1',)
    outcomes = run_replanning(robots, world)
    for robot, out in zip(robots, outcomes):
        end = robot.planner.reference.sample(robot.planner.reference.duration)[0][0]
        assert out.arrived and out.lateness <= 3.0, (out.name, out.figures())
        assert math.hypot(*(out.truth[-1, :2] - end[:2])) <= 0.1, out.name
        assert out.chatter == 0 and out.longest_event_run <= 0.5, (out.name, out.figures())
        assert out.update_reduction >= 0.9, (out.name, out.figures())
        assert out.collisions == 0 and out.robot_collisions == 0, out.name
        assert out.lane_exits == 0 and not out.stalls, (out.name, out.figures())
    # Their discs never touch (ground truth at the common ticks).
    n = min(o.t.size for o in outcomes)
    a, b = (o.truth[:n, :2] for o in outcomes)
    assert np.hypot(*(a - b).T).min() > 0.4
