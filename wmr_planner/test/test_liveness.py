"""The planner never strands the robot (issue 22 item 4): relaxed starts, back-off, retries.

Oracles are independent of the planner's own checks: clearances are measured on the published
trajectory's dense exact roll-out and on an RK45 integration of its controls
(``planner_oracle``), against the obstacle's geometry; the relaxed margin is recomputed from
its definition in the module docstring of :mod:`wmr_planner.problem`.
"""

import dataclasses
import pathlib
import sys

import numpy as np
import pytest

from wmr_common.unicycle import ActuatorLimits
from wmr_planner.errors import InfeasibleProblemError, PlanningError
from wmr_planner.planning import PlanningProblem, solve
from wmr_planner.recovery import (backoff_trajectory, escape_direction, physical_clearance,
                                  RecoveryTracker)
from wmr_planner.reference import LineReference, ShiftedReference
from wmr_planner.replanning import Odometry, ReplanSession

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import rk45_states  # noqa: E402, I100
from test_replanning import _config, REFERENCE, S  # noqa: E402

# Issue 22's case: a clear line at 0.5 m/s; at t = 7 s an obstacle is announced 0.5 m ahead;
# the filter (margin 0.02 m) brakes the robot at (3.898, 0), inside the planner's margin.
OBSTACLE = np.array([[4.4, -0.05, 0.25]])
ROBOT = np.array([3.898, 0.0, 0.0])
R_PLUS_R = 0.25 + 0.2  # the obstacle's radius plus the robot's


def _solve_untimed(problem, options, seed):
    """Solve without the replan's wall-clock deadline (tests must not depend on the load)."""
    return solve(problem, dataclasses.replace(options, time_limit=None), seed=seed)


def _clearance(points):
    """Oracle: distance of the robot's disc to the obstacle's, per point (K, 2) [m]."""
    return np.hypot(points[:, 0] - OBSTACLE[0, 0], points[:, 1] - OBSTACLE[0, 1]) - R_PLUS_R


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _relaxed_margin(c0, margin, relief_time, t):
    """Return the bound of the module docstring, from its definition (not the planner's)."""
    eps0 = c0 - min(0.005, 0.5 * c0)
    return margin - max(margin - eps0, 0.0) * (1.0 - _smoothstep(t / relief_time))


def _session_with_a_clear_line(config):
    session = ReplanSession()
    session.accept(session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve_untimed))
    return session


@pytest.mark.parametrize('pose', [ROBOT, [3.8985, 0.0, 0.0], [3.895, 0.01, 0.0]])
def test_the_issue_case_goes_round_from_inside_the_margin(pose):
    """The robot 0.054 m from the obstacle (margin 0.1 m) gets a plan round it, not a refusal.

    A stall's replan (``from_robot``) 8.2 s in, the robot braked to a stop there: from the
    odometry pose, held to the switch time. Three poses within a millimetre of the issue's:
    at some switch times (7.8, 8.0, 9.0 s) SLSQP fails from some of them and not others
    (measured 2026-12-24; the node then backs off and retries); at 8.2 s all three solve,
    in about 30 iterations each.
    """
    pose = np.asarray(pose, dtype=float)
    config = _config()
    session = _session_with_a_clear_line(config)
    odom = Odometry(pose.copy(), int(8.1 * S))
    outcome = session.replan(int(8.2 * S), config, REFERENCE, OBSTACLE, odom, _solve_untimed,
                             from_robot=True)
    assert 'robot (held) state' in outcome.notes[0]
    plan = outcome.plan.trajectory
    t_s = outcome.plan.reference_time
    np.testing.assert_allclose(plan.states[0], pose, atol=1e-12)
    assert any('relaxed' in note for note in outcome.notes), outcome.notes
    c0 = float(_clearance(pose[None, :2])[0])
    assert 0.0 < c0 < config.margin, 'the case starts inside the inflated disc'
    # Oracle 1: the trajectory's own dense roll-out; each interval against the bound at its
    # start (the staircase the planner imposes), which is non-decreasing to the margin.
    times, dense = plan.dense(40)
    local = times - t_s
    dt = plan.t[1] - plan.t[0]
    interval_start = np.minimum(np.floor(local / dt + 1e-9), plan.t.size - 2) * dt
    bound = _relaxed_margin(c0, config.margin, 2.0, interval_start)
    assert np.all(np.diff(bound) >= -1e-15), 'the relaxed margin never decreases'
    clear = _clearance(dense[:, :2])
    assert np.min(clear - bound) >= -1e-3, f'{np.min(clear - bound):.4f} m below the bound'
    assert np.min(clear) >= c0 - 0.005 - 1e-3, 'never closer than at the start'
    assert np.min(clear[local >= 2.0]) >= config.margin - 1e-3, 'back to the margin after 2 s'
    # Oracle 2: RK45 of eq. (1) under the published controls keeps the same clearance.
    _, rk = rk45_states(plan.t, plan.states[0], plan.controls, samples=10)
    assert float(np.min(_clearance(rk[:, :2]))) >= c0 - 0.005 - 1e-3
    # It goes round (passes the obstacle's x beside it) and ends at the reference's end.
    passing = np.argmin(np.abs(dense[:, 0] - OBSTACLE[0, 0]))
    assert abs(dense[passing, 1] - OBSTACLE[0, 1]) >= R_PLUS_R + config.margin - 1e-3
    assert np.hypot(*(plan.states[-1, :2] - [10.0, 0.0])) < 0.05
    assert outcome.plan.result.min_clearance >= -1e-3


class _Captured(Exception):
    pass


def test_a_plan_state_inside_the_new_obstacle_starts_from_the_robot():
    """Not a stall: a plan state inside the new obstacle gives way to the robot's state.

    The plan in force's state at the switch time (on the line, through the new obstacle) and
    the robot's prediction under its controls (into it) both overlap the obstacle, so the
    problem starts where the robot is; a robot whose prediction is clear of it is predicted.
    """
    config = _config()
    session = _session_with_a_clear_line(config)
    seen = []

    def capture(problem, options, seed):
        seen.append(problem.initial_state.copy())
        raise _Captured

    with pytest.raises(_Captured):
        session.replan(9 * S, config, REFERENCE, OBSTACLE, Odometry(ROBOT, int(8.9 * S)),
                       capture)
    np.testing.assert_allclose(seen[-1], ROBOT, atol=1e-12)
    # Robot 0.6 m behind, off the line: its prediction (0.5 m/s for 0.4 s) is clear of the
    # obstacle while the plan's state at 9.3 s (x = 4.65) overlaps it.
    behind = np.array([3.3, 0.3, 0.0])
    with pytest.raises(_Captured):
        session.replan(9 * S, config, REFERENCE, OBSTACLE, Odometry(behind, int(8.9 * S)),
                       capture)
    np.testing.assert_allclose(seen[-1][:2], [3.3 + 0.5 * 0.4, 0.3], atol=1e-9)
    # The plan's state at 9.3 s, (4.65, 0), only inside the margin of an obstacle (0.07 m
    # from R + r), not overlapping it, and the robot within replan_deviation of it: the
    # robot's prediction (4.65, -0.15), 0.22 m clear, is planned from.
    beside = np.array([[4.65, 0.52, 0.25]])
    with pytest.raises(_Captured):
        session.replan(9 * S, config, REFERENCE, beside,
                       Odometry(np.array([4.45, -0.15, 0.0]), int(8.9 * S)), capture)
    np.testing.assert_allclose(seen[-1][:2], [4.65, -0.15], atol=1e-9)
    # A robot on the plan: planned from the plan's state, as before.
    with pytest.raises(_Captured):
        session.replan(9 * S, config, REFERENCE, np.array([[4.65, 3.0, 0.25]]),
                       Odometry(np.array([4.45, 0.0, 0.0]), int(8.9 * S)), capture)
    np.testing.assert_allclose(seen[-1], [4.65, 0.0, 0.0], atol=1e-9)


def test_without_relief_the_same_start_is_refused_as_before():
    """``start_relief_time`` 0 restores the old refusal: the relaxation is what plans."""
    config = dataclasses.replace(_config(), start_relief_time=0.0)
    session = _session_with_a_clear_line(config)
    with pytest.raises(InfeasibleProblemError, match='inside obstacle 0'):
        session.replan(9 * S, config, REFERENCE, OBSTACLE, Odometry(ROBOT, 9 * S),
                       _solve_untimed, from_robot=True)


def test_only_a_start_that_overlaps_the_obstacle_is_refused():
    rest = ShiftedReference(LineReference(speed=0.5, duration=20.0), 9.0, None)
    inside = [4.4 - 0.44, -0.05, 0.0]  # 0.01 m inside R + r
    with pytest.raises(InfeasibleProblemError, match='overlaps obstacle 0'):
        PlanningProblem.create(rest, OBSTACLE, step=0.2, initial_state=inside,
                               start_relief_time=2.0)
    problem = PlanningProblem.create(rest, OBSTACLE, step=0.2, initial_state=ROBOT,
                                     start_relief_time=2.0)
    c0 = float(_clearance(ROBOT[None, :2])[0])
    assert problem.relieved
    np.testing.assert_allclose(problem.start_clearance(), [c0])
    t = np.linspace(0.0, 3.0, 31)
    np.testing.assert_allclose(problem.margin_at(t)[:, 0],
                               [_relaxed_margin(c0, 0.1, 2.0, x) for x in t], atol=1e-12)
    # The first interval's radius is below the start's distance: (9) holds at t = 0.
    assert problem.interval_rho()[0, 0] < R_PLUS_R + c0
    np.testing.assert_allclose(problem.interval_rho()[-1], problem.rho)
    # A start outside every inflated disc is not relieved: (9) exactly as the paper's.
    far = PlanningProblem.create(rest, OBSTACLE, step=0.2, initial_state=[3.0, 0.0, 0.0],
                                 start_relief_time=2.0)
    assert not far.relieved
    np.testing.assert_allclose(far.interval_rho(), np.broadcast_to(far.rho, (far.nodes, 1)))
    with pytest.raises(PlanningError, match='start_relief_time'):
        PlanningProblem.create(rest, OBSTACLE, step=0.2, start_relief_time=-1.0)


def _min_clearance_along(traj, rows, radius=0.2):
    """Oracle: smallest disc-to-disc clearance along an RK45 integration of its controls."""
    _, dense = rk45_states(traj.t, traj.states[0], traj.controls, samples=10)
    d = np.hypot(dense[:, None, 0] - rows[:, 0], dense[:, None, 1] - rows[:, 1])
    return np.min(d - rows[:, 2] - radius, axis=1), dense


@pytest.mark.parametrize('heading, v_min, reverse', [
    (0.0, -0.2, True),    # facing the obstacle, reversing allowed: backs straight out
    (0.0, 0.0, False),    # facing it, no reversing: turns, then drives away
    (np.pi, -0.2, False),  # facing away: drives forward
])
def test_backoff_moves_away_along_the_escape_direction(heading, v_min, reverse):
    limits = ActuatorLimits(v_min=v_min, v_max=1.0, omega_min=-1.5, omega_max=1.5)
    state = np.array([ROBOT[0], ROBOT[1], heading])
    traj = backoff_trajectory(state, OBSTACLE, 0.2, limits)
    assert limits.contains(traj.controls), 'controls in U_c of eq. (6)'
    along, dense = _min_clearance_along(traj, OBSTACLE)
    start = along[0]
    assert np.all(np.diff(along) >= -1e-9), 'the clearance never decreases'
    moved = np.hypot(*(dense[-1, :2] - dense[0, :2]))
    assert moved >= 0.15 - 1e-3 and along[-1] >= start + 0.14, (moved, along[-1] - start)
    assert np.all(traj.controls[:, 0] <= 1e-12) if reverse else np.all(traj.controls[:, 0] >= 0)
    # The escape direction points from the obstacle to the robot (one obstacle).
    away = ROBOT[:2] - OBSTACLE[0, :2]
    np.testing.assert_allclose(escape_direction(ROBOT, OBSTACLE, 0.2), away / np.hypot(*away))
    # Its nodes are the exact roll-out of its controls (Lemma 1).
    nodes, _ = rk45_states(traj.t, traj.states[0], traj.controls)
    np.testing.assert_allclose(traj.states, nodes, atol=1e-7)


def test_backoff_between_two_obstacles_keeps_off_both_or_says_why():
    rows = np.array([[0.0, 0.5, 0.25], [0.0, -0.5, 0.25]])  # the robot midway, facing +x
    limits = ActuatorLimits()
    traj = backoff_trajectory([0.0, 0.0, 0.0], rows, 0.2, limits)
    along, _ = _min_clearance_along(traj, rows)
    assert np.min(along) >= along[0] - 1e-9 and along[-1] > along[0]
    with pytest.raises(PlanningError, match='no obstacle'):
        backoff_trajectory([0.0, 0.0, 0.0], np.zeros((0, 3)), 0.2, limits)
    # Boxed in by obstacles all round: no back-off moves away, and the error says so.
    ring = np.array([[np.cos(a), np.sin(a), 0.55] for a in np.linspace(0, 2 * np.pi, 9)[:-1]])
    with pytest.raises(PlanningError, match='no driving sense'):
        backoff_trajectory([0.0, 0.0, 0.3], ring, 0.2, limits)


def test_recover_publishes_a_backoff_from_the_robot_and_the_tracker_bounds_tries():
    config = _config()
    session = _session_with_a_clear_line(config)
    outcome = session.recover(9 * S, config, OBSTACLE, Odometry(ROBOT, int(8.95 * S)))
    plan = outcome.plan
    assert plan.reference_time == pytest.approx(9.0 + config.switch_lead)
    assert outcome.stamp_ns == int(round(plan.reference_time * S))
    np.testing.assert_allclose(plan.trajectory.states[0], ROBOT, atol=1e-12)
    assert np.all(plan.result.trajectory.controls[:, 0] < 0.0), 'faces it: reverses'
    end = plan.trajectory.states[-1]
    assert _clearance(end[None, :2])[0] >= config.margin, 'ends outside the margin'
    assert physical_clearance(plan.trajectory, OBSTACLE, plan.reference_time,
                              plan.reference_time, 0.2) == pytest.approx(
                                  float(_clearance(ROBOT[None, :2])[0]), abs=1e-9)
    # The clear line of the plan in force runs into the obstacle from now on.
    assert physical_clearance(session.plan.trajectory, OBSTACLE, 9.0, 9.0, 0.2) < 0.0
    tracker = RecoveryTracker(max_tries=2)
    assert not tracker.due(10.0), 'no back-off in force'
    assert tracker.started(plan.end_time) == 1
    assert not tracker.due(plan.end_time - 0.01) and tracker.due(plan.end_time)
    assert not tracker.due(plan.end_time + 1.0), 'a retry is taken once'
    assert not tracker.exhausted() and tracker.started(12.0) == 2 and tracker.exhausted()
    tracker.planned()
    assert tracker.tries == 0 and not tracker.exhausted()


def test_a_plan_in_force_through_a_robot_of_higher_priority_is_blocked():
    """Priorities resolve two robots: the one planned after gives way (issue 22 item 4).

    robot2's plan in force (the clear line) meets robot1's new plan, which crosses it at
    t = 12 s: it is blocked (so a failed replan backs off), while robot1's old plan, or one
    that stays 0.45 m off, does not block it.
    """
    from wmr_planner.replanning import OtherRobot, World

    config = _config()
    session = _session_with_a_clear_line(config)
    times = np.linspace(0.0, 20.0, 201)
    crossing = np.column_stack([np.full_like(times, 6.0), (times - 12.0) * 0.5])
    parallel = np.column_stack([times * 0.5, np.full_like(times, 0.45)])
    for positions, blocked in ((crossing, True), (parallel, False)):
        other = OtherRobot('/robot1', 0.2, (times * S).astype(np.int64), positions)
        world = World(np.zeros((0, 3)), None, (other,))
        assert session.plan_blocked(9 * S, config, world) is blocked
    # The crossing is behind the robot at 13 s: no longer blocking.
    other = OtherRobot('/robot1', 0.2, (times * S).astype(np.int64), crossing)
    assert not session.plan_blocked(13 * S, config, World(np.zeros((0, 3)), None, (other,)))
    assert session.plan_blocked(9 * S, config, OBSTACLE)
    assert not session.plan_blocked(9 * S, config, np.array([[4.4, 1.0, 0.25]]))


@pytest.mark.parametrize('wall', [True, False])
def test_a_session_without_a_wall_time_limit_gives_its_replans_no_deadline(wall):
    """A loop on simulated time replans reproducibly: the iteration cap only, no deadline."""
    config = _config()
    session = ReplanSession(wall_time_limit=wall)
    session.accept(session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve_untimed))
    limits = []

    def spy(problem, options, seed):
        limits.append(options.time_limit)
        return _solve_untimed(problem, options, seed)

    session.replan(int(6.0 * S), config, REFERENCE, OBSTACLE,
                   Odometry(np.array([3.0, 0.0, 0.0]), int(6.0 * S)), spy)
    assert limits and all((limit is not None) == wall for limit in limits), limits
