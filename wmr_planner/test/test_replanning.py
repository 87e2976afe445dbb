"""Replanning in reference time (issue 12 item 1): switch state, remaining reference, clock."""

import dataclasses
import pathlib
import sys

import numpy as np
import pytest

from wmr_planner.node_config import build_config, PARAMETERS
from wmr_planner.planning import PlannerOptions, solve
from wmr_planner.reference import LineReference, ShiftedReference
from wmr_planner.replanning import (Odometry, predict, ReplanSession, shifted_seed,
                                    switch_state)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import min_clearance, rk45_states  # noqa: E402, I100

S = 1_000_000_000  # ns per s
REFERENCE = LineReference(speed=0.5, duration=20.0)  # 10 m along +x


def _config(**changes):
    values = {spec.name: spec.check(spec.declared_default() if spec.default != 'double_array'
                                    else []) for spec in PARAMETERS}
    values.update(nodes=100, **changes)
    return build_config(values, PlannerOptions())


def _solve(problem, options, seed):
    return solve(problem, options, seed=seed)


def test_shifted_reference_is_the_source_from_its_offset():
    rest = ShiftedReference(REFERENCE, 6.0, window=10.0)
    assert rest.duration == 10.0
    states, controls = rest.sample([0.0, 2.5, 10.0])
    np.testing.assert_allclose(states[:, 0], [3.0, 4.25, 8.0])
    np.testing.assert_allclose(controls[:2, 0], 0.5)
    assert ShiftedReference(REFERENCE, 16.0, window=10.0).duration == 4.0
    with pytest.raises(ValueError, match='offset'):
        ShiftedReference(REFERENCE, 20.0)


def test_predict_matches_an_rk45_integration_of_the_plan_controls():
    session = ReplanSession()
    outcome = session.first(0, _config(), REFERENCE, np.array([[5.0, 0.1, 0.5]]), _solve)
    plan = outcome.plan.trajectory
    start = np.array([2.0, -0.3, 0.2])
    got = predict(start, 3.9, 6.7, plan)
    # Oracle: RK45 of eq. (1) over the plan's intervals between the two times.
    cuts = np.concatenate([[3.9], plan.t[(plan.t > 3.9) & (plan.t < 6.7)], [6.7]])
    controls = [plan.sample(0.5 * (a + b))[1] for a, b in zip(cuts[:-1], cuts[1:])]
    nodes, _ = rk45_states(cuts, start, controls)
    np.testing.assert_allclose(got, nodes[-1], atol=1e-7)


def test_switch_state_is_the_plan_unless_the_robot_is_far_from_it():
    session = ReplanSession()
    outcome = session.first(0, _config(), REFERENCE, np.zeros((0, 3)), _solve)
    plan = outcome.plan.trajectory
    on_plan = plan.sample(5.0)[0]
    state, source = switch_state(plan, 5.3, (on_plan + [0.05, 0.05, 0.0], 5.0))
    assert source == 'plan'
    np.testing.assert_allclose(state, plan.sample(5.3)[0])
    state, source = switch_state(plan, 5.3, (on_plan + [0.0, 0.5, 2 * np.pi], 5.0))
    assert source == 'robot'
    np.testing.assert_allclose(state[:2], [on_plan[0] + 0.15, on_plan[1] + 0.5], atol=1e-9)
    assert abs(state[2] - on_plan[2]) < 1e-9, 'heading kept on the branch of the plan'
    state, source = switch_state(plan, 5.3, None)
    assert source == 'plan'


def test_obstacle_announced_mid_run_replans_from_the_plan_in_reference_time():
    # w_p = 5: the plan returns to the line within 2 s of passing (w_p = 1 takes longer).
    config = _config(w_p=5.0)
    session = ReplanSession()
    first = session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve)
    session.accept(first)
    assert first.plan.reference_time == 0.0 and first.stamp_ns == 0
    old = first.plan.trajectory
    # Six seconds in (the robot at x = 3 m), an obstacle 3 s ahead, on the line.
    obstacle = np.array([[4.5, 0.0, 0.3]])
    odom = Odometry(old.sample(5.95)[0], int(5.95 * S))
    outcome = session.replan(6 * S, config, REFERENCE, obstacle, odom, _solve)
    t_s = outcome.plan.reference_time
    assert t_s == pytest.approx(6.0 + config.switch_lead)
    assert outcome.stamp_ns == int(round(t_s * S)), 'stamped with the switch time'
    assert outcome.warnings == () and 'plan state' in outcome.notes[0]
    new = outcome.plan.trajectory
    # Eq. (10) at the new initial state: the plan in force's state at the switch time.
    np.testing.assert_allclose(new.states[0], old.sample(t_s)[0], atol=1e-12)
    np.testing.assert_allclose(new.controls[0], old.sample(t_s)[1], atol=0.05)
    # Over the remaining reference, in reference time: ends where the reference ends.
    assert new.t[0] == pytest.approx(t_s) and new.t[-1] == pytest.approx(20.0)
    assert abs(np.diff(new.t).mean() - 0.2) < 0.005, 'about the grid step of the first plan'
    np.testing.assert_allclose(outcome.plan.result.reference.states[-1], [10.0, 0.0, 0.0],
                               atol=1e-9)
    # (9) holds along the RK45 motion under the new controls, and the plan stays near the
    # reference away from the obstacle (more than 2 s of travel from passing it).
    _, dense = rk45_states(new.t, new.states[0], new.controls, samples=10)
    assert min_clearance(dense[:, :2], obstacle, 0.3) >= -1e-3
    away = np.abs(new.t - 9.0) > 2.0
    ref_states, _ = REFERENCE.sample(new.t)
    err = np.hypot(*(new.states[away, :2] - ref_states[away, :2]).T)
    assert err.max() < 0.02, f'{err.max():.3f} m off the reference away from the obstacle'
    session.accept(outcome)
    assert session.plan is outcome.plan and session.origin_ns == 0


def test_a_robot_off_the_plan_is_planned_from_and_missing_odometry_warns():
    config = _config()
    session = ReplanSession()
    session.accept(session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve))
    plan = session.plan.trajectory
    pushed = plan.sample(4.0)[0] + [0.0, 0.4, 0.0]
    outcome = session.replan(4 * S, config, REFERENCE, np.zeros((0, 3)),
                             Odometry(pushed, 4 * S), _solve)
    expect = predict(pushed, 4.0, outcome.plan.reference_time, plan)
    np.testing.assert_allclose(outcome.plan.trajectory.states[0], expect, atol=1e-9)
    assert 'robot state' in outcome.notes[0]
    missing = session.replan(5 * S, config, REFERENCE, np.zeros((0, 3)), None, _solve)
    assert any('no odometry' in w for w in missing.warnings)
    t_s = missing.plan.reference_time
    np.testing.assert_allclose(missing.plan.trajectory.states[0], plan.sample(t_s)[0])
    assert t_s > 5.0, 'never from the scenario start mid-run'
    stale = session.replan(9 * S, config, REFERENCE, np.zeros((0, 3)),
                           Odometry(pushed, 4 * S), _solve)
    assert any('5.00 s old' in w for w in stale.warnings)


def test_window_covers_the_least_of_window_and_remaining_reference():
    config = _config(window=10.0)
    session = ReplanSession()
    first = session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve)
    assert first.plan.trajectory.t[-1] == pytest.approx(10.0)
    assert first.plan.trajectory.t.size == 51, 'N = 50 on 10 s at the 0.2 s step'
    session.accept(first)
    mid = session.replan(3 * S, config, REFERENCE, np.zeros((0, 3)), None, _solve)
    assert mid.plan.trajectory.t[-1] == pytest.approx(mid.plan.reference_time + 10.0)
    # The robot on schedule at 14 s (the plan in force, which ended at 10 s, would hold it at
    # x = 5 m, 4 s behind: such a robot gets a re-timed rest, test_replanning_retime.py).
    on_time = Odometry(REFERENCE.sample(np.array([14.0]))[0][0], 14 * S)
    late = session.replan(14 * S, config, REFERENCE, np.zeros((0, 3)), on_time, _solve)
    assert late.plan.trajectory.t[-1] == pytest.approx(20.0)
    at_end = Odometry(REFERENCE.sample(np.array([19.9]))[0][0], 19.9 * S)
    assert session.replan(19.9 * S, config, REFERENCE, np.zeros((0, 3)), at_end, _solve) is None


def test_shifted_seed_is_the_plan_in_force_later_in_time():
    config = _config()
    session = ReplanSession()
    obstacle = np.array([[5.0, 0.1, 0.5]])
    session.accept(session.first(0, config, REFERENCE, obstacle, _solve))
    plan = session.plan.trajectory
    outcome = session.replan(2 * S, config, REFERENCE, obstacle, None, _solve)
    problem_grid = outcome.plan.result.reference
    seed = shifted_seed(plan, outcome.plan.reference_time,
                        dataclasses.replace(_Problem(problem_grid), limits=config.limits))
    mid = outcome.plan.reference_time + 0.5 * (problem_grid.t[:-1] + problem_grid.t[1:])
    np.testing.assert_allclose(seed, plan.sample(mid)[1])
    # Warm-started from it, the replan keeps the side and needs no side search.
    assert outcome.plan.result.sides == ('right',)
    assert outcome.plan.result.total_iterations == outcome.plan.result.iterations


@dataclasses.dataclass
class _Problem:
    grid: object
    limits: object = None


def test_clock_follows_the_controller_that_started_late():
    config = _config()
    session = ReplanSession()
    assert not session.align(5 * S), 'no plan in force: nothing to align'
    session.accept(session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve))
    # The controller took the first plan up 0.8 s after its stamp (events: stamp - time).
    assert session.align(int(0.83 * S)), 'the first estimate replaces the stamp'
    assert not session.align(int(0.9 * S)), 'a later estimate (a longer delay) is ignored'
    assert session.align(int(0.8 * S)), 'an earlier one (a shorter delay) is taken'
    outcome = session.replan(int(4.8 * S), config, REFERENCE, np.zeros((0, 3)), None, _solve)
    assert outcome.plan.reference_time == pytest.approx(4.0 + config.switch_lead)
    assert outcome.stamp_ns == int(0.8 * S) + int(round(outcome.plan.reference_time * S))
