"""The planner of eq. (7)-(10): Fig. 1, three obstacles, Lemma 1 and ill-posed input."""

import dataclasses
import itertools
import pathlib
import sys

import numpy as np
import pytest

from wmr_common.unicycle import ActuatorLimits, CircleObstacle
from wmr_planner import sides as side_search
from wmr_planner.errors import InfeasibleProblemError, PlanningError, SolverError
from wmr_planner.planning import plan, PlannerOptions, PlanningProblem, solve, Weights
from wmr_planner.reference import LineReference
from wmr_planner.scenario import load_scenario

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import min_clearance, rk45_states  # noqa: E402, I100

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
TOL = 1e-3  # (9) must hold to within 1 mm


def _check_plan(result, problem):
    traj = result.trajectory
    # Lemma 1: the published states are the motion of eq. (1) under the published
    # piecewise-constant controls from zeta(0), here integrated numerically (RK45), not by
    # the planner's own closed-form arc.
    nodes, dense = rk45_states(traj.t, problem.initial_state, traj.controls)
    np.testing.assert_allclose(traj.states, nodes, atol=1e-7)
    assert result.max_rollout_gap < 1e-9
    assert problem.limits.contains(traj.controls), 'controls leave U_c of eq. (6)'
    clear = min_clearance(dense[:, :2], problem.obstacles, problem.inflation)
    assert clear >= -TOL, f'eq. (9) violated between nodes by {-clear:.4f} m'
    assert result.min_clearance <= clear + 1e-6, 'reported clearance above the RK45 check'
    assert result.success


@pytest.fixture(scope='module')
def fig1():
    scenario = load_scenario(SCENARIOS / 'fig1.yaml')
    problem = scenario.problem()
    return problem, solve(problem, scenario.options)


def test_fig1_passes_below_the_obstacle_and_returns_to_the_line(fig1):
    problem, result = fig1
    _check_plan(result, problem)
    assert result.sides == ('right',), 'travelling +x, below the obstacle is its right'
    states = result.trajectory.states
    k = int(np.argmin(np.abs(states[:, 0] - 5.0)))
    assert states[k, 1] < 0.1 - problem.rho[0] + 0.05, f'not below the obstacle: y={states[k, 1]}'
    end_gap = np.hypot(*(states[-1, :2] - problem.grid.states[-1, :2]))
    assert end_gap < 0.05, f'end deviation {end_gap:.3f} m from the line'
    assert result.converged
    # The passing side is the cheaper one.
    other = solve(problem, sides={0: 'left'})
    _check_plan(other, problem)
    assert other.sides == ('left',)
    assert result.cost < other.cost


def test_fig1_reports_what_it_searched(fig1):
    problem, result = fig1
    assert result.iterations > 0 and result.total_iterations >= result.iterations
    assert 0.0 < result.final_solve_time <= result.solve_time
    assert {c.sides for c in result.candidates} == {(1,), (-1,)}
    assert 'cost=' in result.summary() and 'sides=[right]' in result.summary()
    np.testing.assert_allclose(result.reference.states, problem.grid.states)


def test_three_obstacles_within_half_a_percent_of_the_best_side_combination():
    scenario = load_scenario(SCENARIOS / 'three_obstacles.yaml')
    problem = scenario.problem()
    result = solve(problem, scenario.options)
    _check_plan(result, problem)
    costs = {}
    for combo in itertools.product(('left', 'right'), repeat=3):
        try:
            forced = solve(problem, scenario.options, sides=dict(enumerate(combo)))
        except SolverError:
            continue
        _check_plan(forced, problem)
        costs[combo] = forced.cost
    best = min(costs.values())
    assert len(costs) >= 4
    assert result.cost <= best * 1.005, f'{result.cost} vs best {best} over {costs}'
    # The first obstacle sits on the reference: whichever side, the search decided it.
    assert result.sides[1] == 'left' and result.sides[2] == 'right'


def test_samples_mode_keeps_clearance_and_costs_a_little_more(fig1):
    problem, exact = fig1
    sampled = solve(problem, PlannerOptions(between='samples'))
    _check_plan(sampled, problem)
    assert exact.cost <= sampled.cost <= exact.cost * 1.05


@pytest.mark.parametrize('name', ['fig1', 'three_obstacles'])
def test_exact_rows_without_implied_rows_reach_the_same_optimum(name):
    """``implied_rows=False`` (replans): a third of the rows, (9) still exact between nodes."""
    scenario = load_scenario(SCENARIOS / f'{name}.yaml')
    problem = scenario.problem().regrid(60)
    full = solve(problem, scenario.options)
    lean = solve(problem, dataclasses.replace(scenario.options, implied_rows=False))
    _check_plan(lean, problem)  # RK45 oracle: Lemma 1 and (9) between the nodes
    assert lean.sides == full.sides
    assert lean.cost == pytest.approx(full.cost, rel=1e-4)


@pytest.mark.parametrize('name', ['side_search', 'two_phase', 'implied_rows'])
def test_boolean_options_must_be_booleans(name):
    with pytest.raises(PlanningError, match=f'option {name} must be true or false'):
        PlannerOptions(**{name: 'no'})


def test_no_obstacle_tracks_the_reference_exactly():
    result = plan(LineReference(duration=5.0), [], nodes=20)
    np.testing.assert_allclose(result.trajectory.states, result.reference.states, atol=1e-9)
    assert result.cost < 1e-12 and result.sides == ()


def test_offset_start_and_heading_wrap():
    ref = LineReference(duration=10.0, speed=0.5)
    result = plan(ref, [CircleObstacle(2.5, 0.0, 0.3)], nodes=40,
                  initial_state=(0.0, 0.3, 2.0 * np.pi + 0.1))
    assert abs(result.trajectory.states[0, 2] - 0.1) < 1e-12, 'heading taken nearest theta_d'
    assert np.hypot(*(result.trajectory.states[-1, :2] - (5.0, 0.0))) < 0.05


@pytest.mark.parametrize('kwargs, match', [
    ({'robot_radius': 0.0}, 'robot_radius'),
    ({'robot_radius': -0.1}, 'robot_radius'),
    ({'margin': -0.01}, 'margin'),
    ({'nodes': 0}, 'nodes'),
    ({'nodes': 1}, 'nodes'),
    ({'step': 0.0}, 'step'),
    ({'horizon': -1.0}, 'horizon'),
    ({'weights': None, 'w': ('w_v', 0.0)}, 'w_v'),
    ({'weights': None, 'w': ('w_p', -1.0)}, 'w_p'),
])
def test_non_positive_inputs_are_errors(kwargs, match):
    kwargs = dict(kwargs)
    if 'w' in kwargs:
        name, value = kwargs.pop('w')
        with pytest.raises(PlanningError, match=match):
            Weights(**{name: value})
        return
    with pytest.raises(PlanningError, match=match):
        plan(LineReference(duration=5.0), [CircleObstacle(2.0, 0.5, 0.3)], **kwargs)


def test_obstacle_radius_must_be_positive():
    with pytest.raises(PlanningError, match='radius'):
        plan(LineReference(duration=5.0), np.array([[2.0, 0.5, 0.0]]))
    with pytest.raises(ValueError, match='radius'):
        CircleObstacle(2.0, 0.5, -1.0)


def test_start_inside_an_inflated_obstacle_is_infeasible():
    with pytest.raises(InfeasibleProblemError, match=r'inside obstacle 0.*eq\. \(9\)'):
        plan(LineReference(duration=5.0), [CircleObstacle(0.5, 0.0, 0.4)], nodes=20)


def test_bounds_excluding_the_reference_speed_are_infeasible():
    with pytest.raises(InfeasibleProblemError, match='exclude the reference speed'):
        plan(LineReference(duration=5.0, speed=0.5), [], nodes=20,
             limits=ActuatorLimits(-0.2, 0.4, -1.0, 1.0))
    from wmr_planner.reference import ArcReference
    with pytest.raises(InfeasibleProblemError, match='turn rate'):
        plan(ArcReference(radius=0.2, speed=0.5), [], nodes=20,
             limits=ActuatorLimits(-0.2, 1.0, -1.5, 1.5))


def test_solver_failure_is_an_error_never_a_colliding_path():
    # Must drive forward (v >= 0.4) and can hardly turn: the large obstacle ahead cannot be
    # avoided on either side, so no path satisfies (9) (at |omega| <= 0.05 the robot moves
    # sideways by about 0.25 m before it reaches x = 2, against 1.3 m needed: on any grid;
    # a coarse one is a third of the time of 30 nodes).
    with pytest.raises(SolverError, match=r'eq\. \(9\)'):
        plan(LineReference(duration=8.0, speed=0.5), [CircleObstacle(2.0, 0.0, 1.0)],
             nodes=15, limits=ActuatorLimits(0.4, 1.0, -0.05, 0.05))


def test_forced_side_must_name_an_obstacle_and_a_side():
    problem = PlanningProblem.create(LineReference(duration=5.0), [CircleObstacle(2, 0, .3)],
                                     nodes=20)
    with pytest.raises(PlanningError, match='no obstacle'):
        solve(problem, sides={3: 'left'})
    with pytest.raises(PlanningError, match='left'):
        solve(problem, sides={0: 'up'})


def test_sharp_polyline_corner_is_rounded_within_the_bounds():
    from wmr_planner.reference import polyline_reference
    ref = polyline_reference([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]], 0.5)
    problem = PlanningProblem.create(ref, [CircleObstacle(1.0, 1.0, 0.2)], nodes=40)
    result = solve(problem)
    _check_plan(result, problem)
    # The reference turns 90 degrees at once; the plan may not exceed omega_max doing so.
    assert np.max(np.abs(result.trajectory.controls[:, 1])) <= problem.limits.omega_max
    assert np.max(np.abs(result.trajectory.controls[:, 1])) > 0.9 * problem.limits.omega_max


def test_seed_ranking_solves_fewer_combinations_for_the_same_sides():
    scenario = load_scenario(SCENARIOS / 'three_obstacles.yaml')
    problem = scenario.problem()
    searched = solve(problem, scenario.options)
    options = dataclasses.replace(scenario.options, side_ranking='seed')
    ranked = solve(problem, options)
    _check_plan(ranked, problem)
    assert ranked.sides == searched.sides
    assert ranked.cost <= searched.cost * (1.0 + 1e-6)
    coarse = [c for c in ranked.candidates if np.isfinite(c.coarse_cost)]
    assert len(coarse) == 1, f'seed ranking solved {len(coarse)} combinations on the coarse grid'
    assert len(ranked.candidates) == 8, 'every combination is ranked by its seed'


def test_seed_ranking_does_not_thread_a_passage_narrower_than_its_gap():
    # Inflated radii 0.57 and 0.49 m (r = 0.2, epsilon = 0.1) 1.09 m apart: a 3 cm gap, and
    # the reference runs through it, entering neither disc.
    obstacles = [CircleObstacle(4.0, -0.58, 0.27), CircleObstacle(4.0, 0.51, 0.19)]
    problem = PlanningProblem.create(LineReference(speed=0.5, duration=12.0), obstacles,
                                     nodes=60, robot_radius=0.2, margin=0.1)
    assert side_search.clusters(problem) == [[0], [1]]
    assert side_search.clusters(problem, 0.1) == [[0, 1]]
    assert side_search.blocking_obstacles(problem) == []
    result = solve(problem, PlannerOptions(side_ranking='seed'))
    _check_plan(result, problem)
    assert result.sides[0] == result.sides[1], f'threaded the gap: {result.sides}'
    states = result.trajectory.states
    y = states[int(np.argmin(np.abs(states[:, 0] - 4.0))), 1]
    assert y > 0.51 + 0.49 - TOL or y < -0.58 - 0.57 + TOL, f'y = {y:.3f} m at the pair'


def test_side_ranking_must_be_solve_or_seed():
    with pytest.raises(PlanningError, match='side_ranking'):
        PlannerOptions(side_ranking='cheapest')
