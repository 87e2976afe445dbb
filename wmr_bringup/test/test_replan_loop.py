"""The ROS-free replanning loop (issue 22 item 6): solve time in simulated time, stalls, arrival.

Every check is against an independent oracle: the simulator's ground truth (its true pose
and collision count), the planner session's own records, or a recomputation here.
"""

import dataclasses
import math

import numpy as np
import pytest

from wmr_bringup.replan_loop import (Announcement, event_runs, LoopSettings, planner_config,
                                     run_one_robot)
from wmr_common.unicycle import ActuatorLimits
from wmr_etc_controller.controller import ControllerConfig
from wmr_etc_controller.records import EventRecord
from wmr_sim.simulator import SimulatorConfig

OBSTACLE = (4.4, -0.05, 0.25)
PERIOD = 0.01  # odometry period of the loop (2 physics steps of 5 ms)


def _line(speed=0.5, duration=20.0, **changes):
    return planner_config({'reference.speed': speed, 'reference.duration': duration},
                          **changes)


def _announced(settings=None, at=6.9):
    return run_one_robot(_line(), ControllerConfig(), SimulatorConfig(), [OBSTACLE],
                         [Announcement(at, (OBSTACLE,))], settings)


def test_a_clear_run_ends_at_arrival_not_at_a_fixed_time():
    out = run_one_robot(_line(duration=10.0), ControllerConfig(), SimulatorConfig())
    assert out.arrived and out.schedule == pytest.approx(10.0)
    # The run stops at the first tick at or after the schedule within 0.1 m of the end.
    assert out.t[-1] == pytest.approx(out.arrival_time)
    assert out.arrival_time == pytest.approx(10.0, abs=PERIOD)
    end = np.array([5.0, 0.0])
    assert np.hypot(*(out.truth[-1, :2] - end)) <= 0.1
    assert out.final_distance == pytest.approx(np.hypot(*(out.truth[-1, :2] - end)))
    assert out.lateness == pytest.approx(out.arrival_time - 10.0)
    assert out.collisions == 0 and out.lane_exits == 0 and not out.stalls
    assert [r.outcome for r in out.replans] == ['first']
    assert out.update_reduction == pytest.approx(1.0 - len(out.events) / out.t.size)


def test_an_announcement_replans_and_the_plan_arrives_after_its_solve_time():
    out = _announced()
    first, replan = out.replans
    assert first.outcome == 'first'
    assert replan.reason == 'new obstacles' and replan.outcome == 'accepted', replan
    assert replan.requested == pytest.approx(6.9) and replan.started == pytest.approx(6.9)
    assert replan.cost > 0.0 and replan.ready == pytest.approx(replan.started + replan.cost)
    # The controller switches at the first tick at or after both the switch time and the
    # plan's publication.
    switch = [e for e in out.events if e.reason in ('replan', 'infeasible')
              and e.stamp >= replan.started]
    take = max(replan.ready, replan.switch)
    assert switch and take - 1e-9 <= switch[0].stamp < take + PERIOD + 1e-9
    assert out.collisions == 0 and out.min_clearance > 0.0
    assert out.arrived and out.lateness <= 3.0


def test_the_solve_time_is_simulated_time_a_slow_solve_switches_late():
    fast = _announced()
    slow = _announced(LoopSettings(solve_per_iteration=0.05))
    r_fast, r_slow = fast.replans[1], slow.replans[1]
    assert r_slow.cost > r_fast.cost
    assert r_slow.ready > r_slow.switch, 'the slow solve must miss its switch time'
    assert 'missed its switch time' in r_slow.message
    switch = [e for e in slow.events if e.reason in ('replan', 'infeasible')
              and e.stamp >= r_slow.started]
    assert r_slow.ready - 1e-9 <= switch[0].stamp < r_slow.ready + PERIOD + 1e-9


def test_the_model_cost_is_reproducible_to_the_bit():
    a, b = _announced(), _announced()
    assert [r.cost for r in a.replans] == [r.cost for r in b.replans]
    assert np.array_equal(a.truth, b.truth)
    assert [e.stamp for e in a.events] == [e.stamp for e in b.events]


def test_the_model_cost_counts_iterations():
    settings = LoopSettings(solve_overhead=0.002, solve_per_iteration=0.003)
    out = _announced(settings)
    replan = out.replans[1]
    iterations = (replan.cost - 0.002) / 0.003
    assert iterations == pytest.approx(round(iterations)) and iterations >= 1


def test_a_robot_that_cannot_move_is_a_stall_replanned_from_where_it_is_and_never_arrives():
    # The base saturates v at 0.01 m/s: the reference runs away, the odometry says ~0 m/s.
    sim = SimulatorConfig(limits=ActuatorLimits(v_min=-0.2, v_max=0.01))
    settings = LoopSettings(arrival_timeout=2.0)
    out = run_one_robot(_line(duration=6.0), ControllerConfig(), sim, settings=settings)
    assert out.stalls, 'no stall reported'
    first = out.stalls[0][0]
    assert first == pytest.approx(1.0, abs=2 * PERIOD), out.stalls
    # The controller reports stalls (its reason 'stall'): the loop adds no second detector.
    assert {source for _, source in out.stalls} == {'controller'}, out.stalls
    times = [t for t, _ in out.stalls]
    assert all(b - a >= 1.0 - 1e-9 for a, b in zip(times, times[1:]))
    stall_replans = [r for r in out.replans if 'stall' in r.reason]
    assert stall_replans and stall_replans[0].requested == pytest.approx(first)
    accepted = [r for r in stall_replans if r.outcome == 'accepted']
    assert accepted and all('from the robot' in r.message for r in accepted)
    # A run tells the truth: not arrived, far from the end, ended by the timeout.
    assert not out.arrived and math.isinf(out.lateness)
    assert out.final_distance > 0.1
    assert out.truth[-1, 0] < 0.1, 'the base moved faster than its limit'
    assert out.t[-1] == pytest.approx(out.schedule + 2.0, abs=2 * PERIOD)


def test_a_refused_first_plan_is_reported_and_the_robot_stays():
    # The robot's centre is inside an obstacle: the planner refuses it.
    config = _line(obstacles=[(0.0, 0.0, 0.5)])
    out = run_one_robot(config, ControllerConfig(), SimulatorConfig())
    assert [r.outcome for r in out.replans] == ['failed']
    assert out.replans[0].message and out.planner_failures == 1
    assert not out.arrived and out.plan is None


def _events(stamps):
    return [EventRecord(i, s, s, 0.0, 0.0, 0.0, 'trigger', (0.0, 0.0, 0.0), 0.4, 0.0, 0.0,
                        0.0) for i, s in enumerate(stamps)]


def test_event_runs_counts_runs_of_consecutive_ticks():
    ticks = [0.0, 1.0] + [2.0 + PERIOD * k for k in range(61)] + [3.0, 3.01, 3.02, 5.0]
    runs, longest = event_runs(_events(ticks), PERIOD, 0.5)
    assert runs == 1 and longest == pytest.approx(0.6)
    assert event_runs(_events(ticks), PERIOD, 0.7) == (0, pytest.approx(0.6))
    assert event_runs(_events([0.0, 0.5, 1.0]), PERIOD, 0.0) == (0, 0.0)
    assert event_runs([], PERIOD, 0.5) == (0, 0.0)


def test_settings_refuse_bad_values():
    with pytest.raises(ValueError, match='solve_cost'):
        LoopSettings(solve_cost='wall')
    with pytest.raises(ValueError, match='arrival_tolerance'):
        LoopSettings(arrival_tolerance=math.nan)
    with pytest.raises(ValueError, match='odom_every'):
        LoopSettings(odom_every=0)
    with pytest.raises(ValueError, match='obstacles'):
        planner_config(obstacles=np.zeros((2, 4)))
    assert dataclasses.replace(LoopSettings(), solve_cost='cpu').solve_cost == 'cpu'


# -- the benchmark's runs with replanning (wmr_bringup.safety_bench) ------------------------

@pytest.mark.parametrize('seed', range(8))
def test_the_benchmark_reference_is_its_trajectory(seed):
    from wmr_bringup.safety_bench import draw_scenario

    scen = draw_scenario(seed)
    traj = scen.trajectory()  # the exact roll-out of (v, v / radius) from the origin
    states, controls = scen.reference().sample(traj.t[:-1])
    assert np.abs(states - traj.states[:-1]).max() < 1e-9
    assert np.abs(controls - traj.controls).max() < 1e-9


def test_an_announcement_comes_one_to_three_seconds_before_the_reference_touches_it():
    from wmr_bringup.safety_bench import (ANNOUNCE_EARLIEST, draw_announcement,
                                          draw_scenario, ROBOT_RADIUS)

    drawn = 0
    for seed in range(40):
        scen = draw_scenario(seed)
        late = draw_announcement(scen)
        assert late == draw_announcement(draw_scenario(seed)), 'not reproducible'
        if late is None:
            continue
        drawn += 1
        index, when = late
        assert when >= ANNOUNCE_EARLIEST
        x, y, radius = scen.obstacles[index]
        t = np.arange(0.0, 8.0, 0.001)
        states, _ = scen.trajectory().sample(t)
        gap = np.hypot(states[:, 0] - x, states[:, 1] - y) - radius - ROBOT_RADIUS
        # Not touching until at least 1 s after the announcement ...
        assert gap[t <= when + 1.0 - 0.01].min() > 0.0, seed
        # ... and touching (or passing closest) at most 3 s after it.
        first = t[np.flatnonzero(gap <= 0.0)[0]] if (gap <= 0.0).any() else t[np.argmin(gap)]
        assert first <= when + 3.0 + 0.01, seed
    assert 10 <= drawn <= 30, f'{drawn} of 40 seeds announce an obstacle'


def test_a_benchmark_run_with_replanning_counts_every_run():
    from wmr_bringup.safety_bench import aggregate_replanning, run_replanning_case

    row = run_replanning_case(2)  # a straight line with an obstacle announced at 2.9 s
    assert row['announced'] is not None and row['replans'] >= 1
    assert row['on_time'] == (row['arrived'] and row['lateness'] <= 3.0)
    assert row['collisions'] == 0 and row['lane_exits'] == 0
    # Excluded, unsafe and late runs stay in the denominator.
    excluded = dict(row, excluded='h(x0) = -0.010 m < 0', on_time=False, arrived=False,
                    lateness=math.inf)
    rows = [dict(row), excluded, dict(row, unsafe_start=True, on_time=False)]
    agg = aggregate_replanning(rows)
    assert agg['runs'] == 3 and agg['on_time'] == 1
    assert agg['on_time_fraction'] == pytest.approx(1 / 3)
    assert agg['excluded'] == 1 and agg['unsafe_start'] == 1 and agg['arrived'] == 2


def test_without_controller_stalls_the_loop_sees_them_from_the_odometry(monkeypatch):
    import wmr_bringup.replan_loop as loop

    # A controller without the 'stall' reason (before issue 22): the loop's own test.
    monkeypatch.setattr(loop, 'REASONS', tuple(r for r in loop.REASONS if r != 'stall'))
    sim = SimulatorConfig(limits=ActuatorLimits(v_min=-0.2, v_max=0.01))
    quiet = ControllerConfig(stall_time=1e4, chatter_time=1e4, filter_hold_time=1e4)
    out = run_one_robot(_line(duration=6.0), quiet, sim, settings=LoopSettings(
        arrival_timeout=1.0))
    assert out.stalls and {source for _, source in out.stalls} == {'loop'}, out.stalls
    times = [t for t, _ in out.stalls]
    assert times[0] == pytest.approx(1.0, abs=2 * PERIOD)
    assert all(b - a >= 1.0 - 1e-9 for a, b in zip(times, times[1:]))
    # Each stall asks for a replan from the robot, at most every stall_replan_interval.
    config = _line(duration=6.0)
    interval = getattr(config, 'stall_replan_interval', 0.0)
    expected = []
    for t in times:
        if not expected or t - expected[-1] >= interval - 1e-9:
            expected.append(t)
    asked = [r.requested for r in out.replans if 'stall' in r.reason]
    assert asked == pytest.approx(expected)


def test_a_replan_that_fails_on_a_blocked_plan_backs_off_then_gives_up(monkeypatch):
    import wmr_bringup.replan_loop as loop
    from wmr_planner.errors import SolverError
    from wmr_planner.replanning import ReplanSession

    if not hasattr(ReplanSession, 'recover') or loop.RecoveryTracker is None:
        pytest.skip('this planner has no recoveries (issue 22 item 4)')
    solve = loop.solve

    def first_only(problem, options, seed=None):  # the first plan, then every replan fails
        if seed is not None:
            raise SolverError('no path (test)')
        return solve(problem, options, seed=seed)

    monkeypatch.setattr(loop, 'solve', first_only)
    config = _line()
    out = run_one_robot(
        config, ControllerConfig(), SimulatorConfig(), [OBSTACLE],
        [Announcement(6.9, (OBSTACLE,))], LoopSettings(arrival_timeout=1.0))
    tries = getattr(config, 'max_recoveries', 3)
    backoffs = [k for k, r in enumerate(out.replans) if r.outcome == 'recovery']
    assert len(backoffs) == tries, [(r.reason, r.outcome) for r in out.replans]
    # The plan in force runs into the announced obstacle and its replan fails: back off.
    assert out.replans[backoffs[0] - 1].reason == 'new obstacles'
    for k, index in enumerate(backoffs):
        failed = out.replans[index - 1]
        assert failed.outcome == 'failed' and failed.message == 'no path (test)'
        if k:  # each retry is asked for after the previous back-off started, from the robot
            assert failed.reason == 'recovery'
            assert failed.requested > out.replans[backoffs[k - 1]].switch
    last = out.replans[-1]
    assert last.outcome == 'failed' and f'no plan from here after {tries}' in last.message
    # Ground truth: it backed away from the obstacle, never touched it, and did not arrive.
    at = int(np.searchsorted(out.t, 6.9))
    assert out.truth[-1, 0] < out.truth[at, 0] - 0.3
    assert out.collisions == 0 and out.min_clearance > 0.0 and not out.arrived


def test_the_cpu_cost_is_the_solve_measured():
    out = _announced(LoopSettings(solve_cost='cpu'))
    replan = out.replans[1]
    assert replan.outcome == 'accepted' and 0.0 < replan.cost < 10.0
    assert replan.ready == pytest.approx(replan.started + replan.cost)
    assert out.collisions == 0 and out.arrived


def test_a_robot_replans_on_the_new_plan_of_a_robot_planned_before_it():
    import pathlib

    from wmr_bringup.replan_loop import run_replanning, scenario_robots

    scenario = (pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
                / 'meeting_robots.yaml')
    robots, world = scenario_robots(scenario)
    obstacle = (3.0, 0.0, 0.2)  # on robot1's line, announced 1.5 m ahead of it
    one, two = run_replanning(robots, [obstacle], [Announcement(3.0, (obstacle,))])
    mine = [r for r in one.replans if r.reason == 'new obstacles']
    assert [r.outcome for r in mine] == ['accepted']
    # robot2 replans on robot1's new plan: asked at the tick robot1's plan is published,
    # started when its own replan (of the announcement) is done: one solve at a time.
    theirs = [r for r in two.replans if r.reason == 'new plan of robot1']
    own = [r for r in two.replans if r.reason == 'new obstacles'][0]
    assert len(theirs) == 1 and theirs[0].outcome == 'accepted'
    assert mine[0].ready <= theirs[0].requested < mine[0].ready + PERIOD + 1e-9
    assert theirs[0].started >= own.ready - 1e-9
    for out in (one, two):
        assert out.arrived and out.lateness <= 3.0 and out.collisions == 0, out.figures()
        assert out.robot_collisions == 0 and out.lane_exits == 0
    n = min(one.t.size, two.t.size)
    assert np.hypot(*(one.truth[:n, :2] - two.truth[:n, :2]).T).min() > 0.4
    assert world.shape == (0, 3)


def test_a_scenario_sets_up_the_robot_as_its_nodes(tmp_path):
    from wmr_bringup.replan_loop import scenario_robots

    path = tmp_path / 'case.yaml'
    path.write_text(
        'name: case\nframe_id: odom\n'
        'reference: {type: line, start: [0.0, 1.0], heading: 0.0, speed: 0.4, duration: 9.0}\n'
        'obstacles:\n  - {x: 2.0, y: 1.1, radius: 0.3}\n'
        'robot: {radius: 0.25, initial_pose: [0.0, 0.8, 0.1]}\n'
        'limits: {v_min: -0.2, v_max: 0.8, omega_min: -1.2, omega_max: 1.2}\n'
        'planner: {margin: 0.15, nodes: 45}\n'
        'controller: {lane_half_width: 0.3, bag_path: /tmp/unused}\n'
        'sim: {noise_std_xy: 0.004, seed: 7, physics_rate: 400.0}\n', encoding='utf-8')
    (robot,), world = scenario_robots(path)
    assert world.tolist() == [[2.0, 1.1, 0.3]]
    assert robot.planner.margin == 0.15 and robot.planner.nodes == 45
    assert robot.planner.robot_radius == 0.25 and robot.planner.limits.v_max == 0.8
    assert robot.planner.obstacles[:, :3].tolist() == [[2.0, 1.1, 0.3]]
    assert robot.controller.lane_half_width == 0.3 and robot.controller.robot_radius == 0.25
    assert robot.controller.omega_max == 1.2
    assert robot.sim.initial_state == (0.0, 0.8, 0.1) and robot.sim.robot_radius == 0.25
    assert robot.sim.noise_std_xy == 0.004 and robot.sim.seed == 7
    assert robot.sim.dt == pytest.approx(1.0 / 400.0) and robot.sim.limits.v_max == 0.8
    assert robot.other_robots == ()


def test_a_stall_during_a_back_off_is_not_replanned(monkeypatch):
    import wmr_bringup.replan_loop as loop
    from wmr_planner.errors import SolverError
    from wmr_planner.replanning import ReplanSession

    if not hasattr(ReplanSession, 'recover') or loop.RecoveryTracker is None:
        pytest.skip('this planner has no recoveries (issue 22 item 4)')
    solve = loop.solve

    def first_only(problem, options, seed=None):
        if seed is not None:
            raise SolverError('no path (test)')
        return solve(problem, options, seed=seed)

    monkeypatch.setattr(loop, 'solve', first_only)
    # A base too slow for its back-offs: the controller reports stalls during them.
    sim = SimulatorConfig(limits=ActuatorLimits(v_min=-0.2, v_max=0.01))
    out = run_one_robot(_line(duration=12.0, obstacles=[(0.8, 0.0, 0.2)]), ControllerConfig(),
                        sim, [(0.8, 0.0, 0.2)], settings=LoopSettings(arrival_timeout=1.0))
    records = out.replans
    # A back-off is in force from its publication to its retry (asked when it ends).
    spans = []
    for k, r in enumerate(records):
        if r.outcome == 'recovery':
            retry = next(x for x in records[k + 1:] if x.reason == 'recovery')
            spans.append((r.ready, retry.requested))
    inside = [t for t, _ in out.stalls if any(a < t < b for a, b in spans)]
    assert spans and inside, (spans, out.stalls)
    asked = [r.requested for r in records if 'stall' in r.reason]
    assert not [t for t in asked if any(a < t < b for a, b in spans)], (asked, spans)
    assert asked and asked[0] == pytest.approx(out.stalls[0][0])
