"""The terminal weight of the cost (7) (our extension, ``Weights.w_terminal``; issue 25 item 5).

A plan bent round an obstacle next to the reference's end must still end at the end: the
unknown-world benchmark counts an arrival only when the plan ends within 0.1 m of the goal.
"""

import dataclasses
import math

import numpy as np
import pytest

from wmr_common.parameters import DOUBLE_ARRAY
from wmr_planner import solver
from wmr_planner.errors import PlanningError
from wmr_planner.node_config import build_config, PARAMETERS
from wmr_planner.planning import (plan, PlannerOptions, PlanningProblem, ShootingTranscription,
                                  solve, Weights)
from wmr_planner.problem import TERMINAL_WEIGHT, TERMINAL_WEIGHT_ON
from wmr_planner.reference import LineReference

SPEED, DURATION = 0.5, 12.0
#: The line's end in closed form: from the origin along +x at SPEED for DURATION.
GOAL = np.array([SPEED * DURATION, 0.0])
ROBOT_RADIUS, MARGIN = 0.2, 0.1
#: The arrival tolerance of bench_unknown_world.py [m].
TOLERANCE = 0.1
#: Obstacles ``(distance before the end along the line, lateral offset, R)``: the reference's
#: end 0.7-0.9 m past the centre, the goal clear of the inflated disc, the line through it.
NEAR_END = [(0.8, 0.15, 0.3), (0.7, 0.1, 0.3), (0.9, 0.2, 0.4)]


def _reference():
    return LineReference((0.0, 0.0), 0.0, SPEED, DURATION)


def _obstacle(before, lateral, radius):
    return (float(GOAL[0] - before), float(lateral), float(radius))


def _plan(obstacle, w_terminal):
    return plan(_reference(), [obstacle], nodes=48, robot_radius=ROBOT_RADIUS, margin=MARGIN,
                weights=Weights(w_terminal=w_terminal))


def _end_offset(result):
    return float(np.hypot(*(result.trajectory.states[-1, :2] - GOAL)))


@pytest.mark.parametrize('before, lateral, radius', NEAR_END)
def test_plan_round_an_obstacle_next_to_the_goal_ends_at_the_goal(before, lateral, radius):
    obstacle = _obstacle(before, lateral, radius)
    rho = radius + ROBOT_RADIUS + MARGIN
    # The geometry the test is about: the goal is clear by r + epsilon, the line is not.
    assert math.hypot(before, lateral) > rho
    assert abs(lateral) < rho
    result = _plan(obstacle, TERMINAL_WEIGHT_ON)
    assert _end_offset(result) <= TOLERANCE
    traj = result.trajectory
    states, _ = traj.sample(np.linspace(0.0, float(traj.t[-1]), 4001))
    clearance = np.hypot(states[:, 0] - obstacle[0], states[:, 1] - obstacle[1]) - rho
    assert clearance.min() >= -PlannerOptions().clearance_tolerance


@pytest.mark.parametrize('before, lateral, radius', NEAR_END)
def test_the_papers_cost_alone_ends_off_the_goal_there(before, lateral, radius):
    """Without the terminal term (7) trades the end for the detour: why the term exists."""
    assert _end_offset(_plan(_obstacle(before, lateral, radius), 0.0)) > TOLERANCE


def test_terminal_term_is_the_weighted_end_error_in_the_cost_and_its_gradient():
    reference = _reference()
    obstacles = [_obstacle(*NEAR_END[0])]
    paper = ShootingTranscription(PlanningProblem.create(reference, obstacles, nodes=24))
    weighted = ShootingTranscription(PlanningProblem.create(
        reference, obstacles, nodes=24, weights=Weights(w_terminal=7.0)))
    rng = np.random.default_rng(3)
    u = paper.ref_controls + rng.normal(scale=[0.1, 0.3], size=paper.ref_controls.shape)
    end = paper.rollout(u)[-1, :2]
    oracle = paper.objective(u) + 7.0 * float(np.sum((end - GOAL) ** 2))
    assert weighted.objective(u) == pytest.approx(oracle, rel=1e-12)
    h = 1e-6
    flat = u.ravel()
    numeric = np.empty(flat.size)
    for i in range(flat.size):
        e = np.zeros(flat.size)
        e[i] = h
        numeric[i] = (weighted.objective((flat + e).reshape(u.shape))
                      - weighted.objective((flat - e).reshape(u.shape))) / (2.0 * h)
    assert np.allclose(weighted.objective_gradient(u).ravel(), numeric, rtol=1e-5, atol=1e-6)


def test_gauss_newton_hessian_takes_the_terminal_term():
    """At zero residual the Gauss-Newton Hessian is the Hessian: 2 J^T W J over the nodes."""
    reference = _reference()
    problem = PlanningProblem.create(reference, nodes=8, weights=Weights(w_terminal=5.0))
    tr = ShootingTranscription(problem)
    u = tr.ref_controls.copy()
    h = 1e-5
    flat = u.ravel()
    grads = []
    for i in range(flat.size):
        e = np.zeros(flat.size)
        e[i] = h
        grads.append((tr.objective_gradient((flat + e).reshape(u.shape)).ravel()
                      - tr.objective_gradient((flat - e).reshape(u.shape)).ravel()) / (2 * h))
    numeric = np.stack(grads, axis=1)
    assert np.allclose(tr.gauss_newton_hessian(u), numeric, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize('bad', [-1.0, math.nan, math.inf, True, '1'])
def test_bad_terminal_weight_is_refused_in_one_line(bad):
    with pytest.raises(PlanningError, match='w_terminal must be non-negative') as info:
        Weights(w_terminal=bad)
    assert '\n' not in str(info.value)


def test_the_paper_default_and_the_nodes_default():
    assert Weights().w_terminal == 0.0  # the library's problem is the paper's (7)
    defaults = {spec.name: ([] if spec.default == DOUBLE_ARRAY else spec.default)
                for spec in PARAMETERS}
    assert defaults['w_terminal'] == TERMINAL_WEIGHT == 0.0       # the node's: the paper's too
    assert build_config(defaults, PlannerOptions()).weights == Weights()
    config = build_config({**defaults, 'w_terminal': TERMINAL_WEIGHT_ON}, PlannerOptions())
    assert config.weights.w_terminal == TERMINAL_WEIGHT_ON


def test_a_diverged_iterate_gets_the_preconditioner_of_its_clipped_controls():
    """An iterate thrown out of the box (6) whose Gauss-Newton Hessian fails Cholesky.

    Seen in bench_unknown_world (controls of 1e10, the Hessian not positive definite by
    round-off): the model is taken at the controls clipped to the box, not the plan failed.
    Round-off is not reproducible here, so the Hessian is made to fail outside the box.
    """
    problem = PlanningProblem.create(_reference(), [_obstacle(*NEAR_END[0])], nodes=20,
                                     weights=Weights(w_terminal=TERMINAL_WEIGHT_ON))
    tr = ShootingTranscription(problem)
    honest = tr.gauss_newton_hessian
    limits = problem.limits

    def hessian(u, *args, **kwargs):
        if not np.array_equal(limits.clip(u), u):
            return -np.eye(u.size)
        return honest(u, *args, **kwargs)

    tr.gauss_newton_hessian = hessian
    u0 = tr.ref_controls.copy()
    u0[3] = [5e10, -3e9]
    factor = np.tril(solver._preconditioner(tr, u0))
    assert np.allclose(factor @ factor.T, honest(limits.clip(u0)), rtol=1e-9, atol=1e-12)
    tr.gauss_newton_hessian = lambda u, *a, **k: -np.eye(u.size)  # in the box: still an error
    with pytest.raises(np.linalg.LinAlgError, match='not positive definite'):
        solver._preconditioner(tr, tr.ref_controls.copy())


# -- the terminal weight on demand (PlannerOptions.end_weight; ReplanSession's END_WEIGHT) ----

def _clearance(result, obstacle):
    traj = result.trajectory
    states, _ = traj.sample(np.linspace(0.0, float(traj.t[-1]), 4001))
    rho = obstacle[2] + ROBOT_RADIUS + MARGIN
    return float(np.min(np.hypot(states[:, 0] - obstacle[0], states[:, 1] - obstacle[1]) - rho))


@pytest.mark.parametrize('before, lateral, radius', NEAR_END)
def test_a_plan_ending_off_a_clear_end_is_solved_again_to_end_there(before, lateral, radius):
    """The paper's cost ends off the goal there (test above); end_weight re-solves to it."""
    obstacle = _obstacle(before, lateral, radius)
    problem = PlanningProblem.create(_reference(), [obstacle], nodes=48,
                                     robot_radius=ROBOT_RADIUS, margin=MARGIN)
    paper = solve(problem, PlannerOptions())
    again = solve(problem, PlannerOptions(end_weight=TERMINAL_WEIGHT_ON))
    assert _end_offset(paper) > TOLERANCE
    assert _end_offset(again) <= TOLERANCE < _end_offset(paper)
    assert _clearance(again, obstacle) >= -PlannerOptions().clearance_tolerance   # (9)
    assert again.total_iterations > paper.total_iterations     # both solves are counted


def test_a_plan_that_ends_at_the_end_is_not_solved_again():
    """An obstacle mid-route: the plan of (7) ends at the end, bit for bit the same plan."""
    obstacle = (3.0, 0.1, 0.3)
    problem = PlanningProblem.create(_reference(), [obstacle], nodes=48,
                                     robot_radius=ROBOT_RADIUS, margin=MARGIN)
    paper = solve(problem, PlannerOptions())
    again = solve(problem, PlannerOptions(end_weight=TERMINAL_WEIGHT_ON))
    assert _end_offset(paper) <= 0.05
    np.testing.assert_array_equal(again.trajectory.states, paper.trajectory.states)
    assert again.total_iterations == paper.total_iterations


@pytest.mark.parametrize('bad', [-1.0, math.nan, math.inf])
def test_a_bad_end_weight_is_refused_in_one_line(bad):
    with pytest.raises(PlanningError, match='end_weight must be non-negative') as info:
        PlannerOptions(end_weight=bad)
    assert '\n' not in str(info.value)


def test_the_session_sets_the_end_weight_only_where_the_plan_reaches_the_end():
    """First plan over the whole reference, a replan to the end: END_WEIGHT; a window: 0."""
    from wmr_planner.replanning import END_WEIGHT, Odometry, ReplanSession

    seen = []

    def solve_fn(problem, options, seed):
        seen.append(options.end_weight)
        return solve(problem, options, seed=seed)

    defaults = {spec.name: ([] if spec.default == DOUBLE_ARRAY else spec.default)
                for spec in PARAMETERS}
    rows = np.array([[*_obstacle(*NEAR_END[0]), 0.0, 0.0]])
    whole = build_config({**defaults, 'nodes': 48}, PlannerOptions())
    session = ReplanSession(wall_time_limit=False)
    first = session.first(0, whole, _reference(), rows, solve_fn)
    session.accept(first)
    assert _end_offset(first.plan.result) <= TOLERANCE
    robot = first.plan.trajectory.sample(4.0)[0]
    replan = session.replan(4 * 10**9, whole, _reference(), rows, Odometry(robot, 4 * 10**9),
                            solve_fn)
    assert replan is not None and _end_offset(replan.plan.result) <= TOLERANCE
    windowed = dataclasses.replace(whole, window=4.0)
    session = ReplanSession(wall_time_limit=False)
    session.accept(session.first(0, windowed, _reference(), rows, solve_fn))
    assert seen == [END_WEIGHT, END_WEIGHT, 0.0] and END_WEIGHT > 0.0
