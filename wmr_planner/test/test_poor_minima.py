"""Poor local minima of (7)-(10) from starts heading out of the lane or backwards (issue 22).

From Fig. 1's line with the start (0, -0.25, -0.9) the planner used to return a plan that
drives away and ends 5.7 m from the reference's end. Checked here, ROS-free, against
independent oracles (the reference object's own end, the controls rolled out by scipy's RK45
in ``planner_oracle``, the bounds of (6) read from the limits):

- from a set of starts heading out of / backwards to a line, an arc and lines with obstacles
  (the issue's start and others not in the repository), the plan ends within 5 cm of the
  reference's end, keeps (9) along the RK45 roll-out and (6);
- the cases are real traps: the planner without the closed-loop seed and the retry
  (``tracking_seed=False, retry_seeds=0``) fails them;
- the retry itself: a warm start that leads SLSQP into a poor minimum (a replan seeded with
  the line's controls while the robot is elsewhere) is detected and solved again;
- the same inputs give the same plan.

One BLAS thread, as ``planner_node`` runs (SLSQP's path depends on the last bits of its
linear algebra).
"""

import math
import pathlib
import sys

import numpy as np
import pytest

from wmr_common.unicycle import ActuatorLimits
from wmr_planner.errors import PlanningError
from wmr_planner.planning import PlannerOptions, solve
from wmr_planner.problem import PlanningProblem
from wmr_planner.reference import ArcReference, LineReference
from wmr_planner.sides import poor_plan
from wmr_planner.solver import SolveOutcome, tracking_seed
from wmr_planner.transcription import ShootingTranscription

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import min_clearance, rk45_states  # noqa: E402, I100

R_ROBOT, MARGIN = 0.2, 0.1
LIMITS = ActuatorLimits()  # the box U_c of (6): v in [-0.2, 1], omega in [-1.5, 1.5]
END_TOLERANCE = 0.05  # [m]: the plan's end from the reference's end
LINE = LineReference(speed=0.6, duration=18.0)  # Fig. 1's line
REFERENCES = {
    'line': (LINE, np.zeros((0, 3))),
    'arc': (ArcReference(center=(0.0, 2.0), radius=2.0, start_angle=-math.pi / 2, speed=0.5,
                         duration=20.0), np.zeros((0, 3))),
    'line, obstacle ahead': (LINE, np.array([[3.0, 0.05, 0.3]])),
    'line, two obstacles': (LineReference(speed=0.5, duration=20.0),
                            np.array([[1.2, -0.5, 0.2], [4.0, 0.0, 0.3]])),
}
# Starts heading out of the 0.4 m lane or backwards: the issue's (first) and others.
STARTS = [(0.0, -0.25, -0.9), (0.0, 0.25, 0.9), (0.0, 0.0, math.pi), (1.0, 0.3, -3.0),
          (0.0, -0.3, 2.8), (-0.3, 0.1, -2.2), (0.2, -0.15, 1.9), (0.4, 0.35, -0.6)]


@pytest.fixture(autouse=True)
def _one_blas_thread():
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1, user_api='blas'):
        yield


def _problem(name, start, nodes=50):
    reference, obstacles = REFERENCES[name]
    return PlanningProblem.create(reference, obstacles, nodes=nodes, robot_radius=R_ROBOT,
                                  margin=MARGIN, limits=LIMITS, initial_state=start)


def _check_plan(name, start, result):
    """Check the oracle: end near the reference's own end, (9) on the RK45 roll-out, (6)."""
    reference, obstacles = REFERENCES[name]
    traj = result.trajectory
    nodes, dense = rk45_states(traj.t, start, traj.controls)
    end = reference.sample([traj.t[-1]])[0][0]
    gap = math.hypot(nodes[-1, 0] - end[0], nodes[-1, 1] - end[1])
    assert gap <= END_TOLERANCE, f"{name} from {start}: ends {gap:.3f} m from the reference's end"
    u = traj.controls
    assert np.all(u[:, 0] >= LIMITS.v_min - 1e-9) and np.all(u[:, 0] <= LIMITS.v_max + 1e-9)
    assert np.all(u[:, 1] >= LIMITS.omega_min - 1e-9)
    assert np.all(u[:, 1] <= LIMITS.omega_max + 1e-9)
    clear = min_clearance(dense[:, :2], obstacles, R_ROBOT + MARGIN)
    assert clear >= -2e-3, f'{name} from {start}: {clear:.4f} m inside an inflated obstacle'
    return gap


@pytest.mark.parametrize('name', list(REFERENCES))
def test_starts_heading_out_or_backwards_plan_back_to_the_reference_end(name):
    for start in STARTS:
        result = solve(_problem(name, start))
        _check_plan(name, start, result)
        assert result.poor == '', (start, result.poor)


def test_the_cases_are_traps_for_the_planner_without_the_fix():
    # The same oracle fails the planner seeded open-loop with no retry (the code before
    # issue 22): these starts end far from the reference's end or cost many times more.
    old = PlannerOptions(tracking_seed=False, retry_seeds=0)
    for name, start in (('arc', (0.0, 0.0, math.pi)), ('arc', (1.0, 0.3, -3.0))):
        problem = _problem(name, start)
        new, before = solve(problem), solve(problem, old)
        traj = before.trajectory
        end = REFERENCES[name][0].sample([traj.t[-1]])[0][0]
        gap = math.hypot(*(rk45_states(traj.t, start, traj.controls)[0][-1, :2] - end[:2]))
        assert gap > 0.5 or before.cost > 3.0 * new.cost, (name, start, gap, before.cost)


# A replan warm-started from the line's controls while the robot is elsewhere: the warm start
# is solved directly (no side search, no closed-loop seed), and SLSQP ends in a poor minimum;
# N = 40 and 40 iterations keep the traps quick. (0.2, -0.15, 1.9): 3.7 m from the end;
# (1.0, 0.3, -3.0): 1 cm from the end at 3.5 times the cost (the cost bound catches it).
RETRY_CASES = [(0.2, -0.15, 1.9), (1.0, 0.3, -3.0)]


@pytest.mark.parametrize('start', RETRY_CASES)
def test_a_poor_warm_started_plan_is_detected_and_solved_again(start):
    problem = _problem('line', start, nodes=40)
    options = PlannerOptions(maxiter=40)
    seed = problem.grid.controls  # the reference's controls: open-loop from the start
    without = solve(problem, PlannerOptions(maxiter=40, retry_seeds=0), seed=seed)
    result = solve(problem, options, seed=seed)
    searched = solve(problem, options)  # no warm start: the search and its seeds
    # The warm start alone is a trap (what a mutation disabling the retry returns) ...
    traj = without.trajectory
    end = LINE.sample([traj.t[-1]])[0][0]
    gap = math.hypot(*(rk45_states(traj.t, start, traj.controls)[0][-1, :2] - end[:2]))
    assert gap > 0.5 or without.cost > 3.0 * searched.cost, (gap, without.cost, searched.cost)
    # ... the retry returns the good plan: near the end, as cheap as the search's.
    assert result.retries >= 1 and result.poor == ''
    _check_plan('line', start, result)
    assert result.cost <= 1.01 * searched.cost, (result.cost, searched.cost)
    assert result.cost < without.cost
    assert f'retries={result.retries}' in result.summary()


def test_same_inputs_same_plan():
    # The issue's start at N = 100 (the node's grid), and a retried warm start.
    for problem, seed, options in (
            (_problem('line', STARTS[0], nodes=100), None, PlannerOptions()),
            (_problem('line', RETRY_CASES[0], nodes=40), 'grid', PlannerOptions(maxiter=40))):
        seed = problem.grid.controls if seed == 'grid' else None
        a, b = (solve(problem, options, seed=seed) for _ in range(2))
        assert np.array_equal(a.trajectory.controls, b.trajectory.controls)
        assert a.cost == b.cost and a.retries == b.retries


def test_the_issue_case_at_the_nodes_grid():
    # Fig. 1's line, N = 100, the issue's start: was 5.7-6.0 m from the end, cost 214.
    result = solve(_problem('line', STARTS[0], nodes=100))
    gap = _check_plan('line', STARTS[0], result)
    assert gap <= 1e-3 and result.cost < 0.5


def _outcome(u, tr, feasible=True):
    states = tr.rollout(u)
    return SolveOutcome(u, tr.objective(u, states), True, 'ok', 1, feasible, 0.0, 0, 0.0)


def test_poor_plan_names_each_reason():
    problem = _problem('line', STARTS[0], nodes=40)
    tr = ShootingTranscription(problem)
    options = PlannerOptions()
    stop = np.zeros((40, 2))  # stands still: ends 10.8 m from the line's end
    assert poor_plan(tr, None, math.inf, options) == 'no feasible plan'
    assert poor_plan(tr, _outcome(stop, tr, feasible=False), math.inf,
                     options) == 'no feasible plan'
    reason = poor_plan(tr, _outcome(stop, tr), math.inf, options)
    assert "m from the reference's end" in reason and '10.8' in reason
    good = tracking_seed(tr, tr.ref_states, tr.ref_controls)
    out = _outcome(good, tr)
    assert poor_plan(tr, out, math.inf, options) == ''
    assert poor_plan(tr, out, out.cost, options) == ''  # at the bound: not poor
    assert 'exceeds a feasible seed' in poor_plan(tr, out, 0.5 * out.cost, options)
    # A looser poor_end_gap accepts the standing plan's end.
    assert 'exceeds' not in poor_plan(tr, _outcome(stop, tr), math.inf,
                                      PlannerOptions(poor_end_gap=20.0))


def test_an_end_inside_an_obstacle_is_no_reason_to_retry():
    # The reference ends inside an inflated obstacle: no plan can end there, so a far end is
    # not poor by itself (every retry would end as far).
    problem = PlanningProblem.create(LINE, np.array([[10.8, 0.0, 0.3]]), nodes=40,
                                     robot_radius=R_ROBOT, margin=MARGIN)
    tr = ShootingTranscription(problem)
    stop = np.zeros((40, 2))
    assert poor_plan(tr, _outcome(stop, tr), math.inf, PlannerOptions()) == ''


@pytest.mark.parametrize('start', STARTS)
def test_the_tracking_seed_returns_to_the_line_within_the_bounds(start):
    # RK45 roll-out of the seed's controls (not the planner's arc): back on the line within
    # 1 cm by its end, controls in U_c.
    problem = _problem('line', start, nodes=100)
    tr = ShootingTranscription(problem)
    u = tracking_seed(tr, tr.ref_states, tr.ref_controls)
    assert np.all(u >= LIMITS.lower - 1e-12) and np.all(u <= LIMITS.upper + 1e-12)
    nodes, _ = rk45_states(problem.grid.t, start, u)
    line = LINE.sample(problem.grid.t)[0]
    err = np.hypot(*(nodes[:, :2] - line[:, :2]).T)
    assert err[-1] <= 0.01, f'{err[-1]:.4f} m from the line at the end'
    assert err[-20:].max() <= 0.05


@pytest.mark.parametrize('field, value', [('retry_seeds', -1), ('retry_seeds', True),
                                          ('retry_seeds', 1.5), ('poor_end_gap', 0.0),
                                          ('poor_end_gap', math.nan), ('tracking_seed', 'yes')])
def test_bad_options_are_refused_by_name(field, value):
    with pytest.raises(PlanningError, match=field):
        PlannerOptions(**{field: value})


def test_the_seed_is_the_cheaper_of_the_fit_and_the_tracking_seed_unless_that_cuts_a_disc():
    from wmr_planner.solver import pushed_path, seed_entry, side_seed

    # No obstacle, the issue's start: the tracking seed (cost 0.34) against the reference's
    # open-loop controls (driving away: cost > 100).
    problem = _problem('line', STARTS[0], nodes=100)
    tr = ShootingTranscription(problem)
    tracked = tracking_seed(tr, tr.ref_states, tr.ref_controls)
    assert np.array_equal(side_seed(tr, {}, PlannerOptions()), tracked)
    assert np.array_equal(side_seed(tr, {}, PlannerOptions(tracking_seed=False)),
                          tr.ref_controls)
    assert tr.objective(tracked) < 0.01 * tr.objective(tr.ref_controls)
    # A replan 1.04 m behind its window's start (bench_planner --replan, seed 0, case 30):
    # the tracking seed is cheaper but cuts the discs (g = -0.26 m), the fit clears them;
    # the fit seeds the solve.
    reference = LineReference(start=(1.04482493, 0.0), speed=0.5, duration=10.0)
    obstacles = np.array([[4.15996526, -0.37125893, 0.27976475],
                          [2.77690035, 0.43554000, 0.11720249],
                          [4.57319547, 0.07729538, 0.23923090],
                          [3.23507214, -0.01860127, 0.16559646]])
    problem = PlanningProblem.create(reference, obstacles, nodes=100, robot_radius=R_ROBOT,
                                     margin=MARGIN, initial_state=(0.0, 0.0, 0.0))
    tr = ShootingTranscription(problem)
    sides = {0: -1, 1: -1, 2: -1, 3: -1}
    options = PlannerOptions()
    fitted = side_seed(tr, sides, PlannerOptions(tracking_seed=False))
    tracked = tracking_seed(tr, *pushed_path(tr, sides, options))
    assert tr.objective(tracked) < tr.objective(fitted)

    def entry(u):  # the oracle's clearance of the RK45 roll-out
        return min_clearance(rk45_states(problem.grid.t, (0.0, 0.0, 0.0), u)[1][:, :2],
                             obstacles, R_ROBOT + MARGIN)

    assert entry(tracked) < -0.1 and entry(fitted) >= 0.0
    assert seed_entry(tr, tracked) < seed_entry(tr, fitted)
    assert np.array_equal(side_seed(tr, sides, options), fitted)
