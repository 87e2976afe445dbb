"""A replan whose refinement loses its way is solved again (issue 25 item 5, world 39).

Oracle: the reference's end (a plan that does the job ends there) and the coarse cost the
refinement started from; the obstacles' geometry for the clearance.
"""

import numpy as np

from wmr_planner.node_config import build_config, PARAMETERS
from wmr_planner.planning import PlannerOptions, solve
from wmr_planner.reference import LineReference
from wmr_planner.replanning import modelled_solve_time, Odometry, ReplanSession, World

#: Unknown world 39's reference: 14.4 m along +x at 0.367 m/s.
REFERENCE = LineReference((0.0, 0.0), 0.0, 0.3667832636783322, 39.32428906677378)
#: The first two obstacles its robot perceived (at 0.1 s), centres at 0.4 s.
SEEN = np.array([[5.19, -0.50, 0.50, 0.0, 0.0], [5.98, 0.14, 0.53, 0.0, 0.0]])


def _config():
    values = {spec.name: spec.check(spec.declared_default() if spec.default != 'double_array'
                                    else []) for spec in PARAMETERS}
    values.update(nodes=157, margin=0.2, robot_radius=0.2)
    return build_config(values, PlannerOptions())


def _solve(problem, options, seed):
    return solve(problem, options, seed=seed)


def test_a_replan_refined_to_a_plan_that_drives_off_is_solved_again():
    # The first plan knows no obstacle; at 0.1 s the robot sees two on the line. The replan's
    # one refinement (SLSQP from the coarse solution, cost 4.6) stopped on incompatible
    # linearised rows at cost 1067 with a plan ending 11.5 m from the goal, and was
    # published: the robot turned round and lost 25 s.
    config = _config()
    session = ReplanSession(wall_time_limit=False, solve_model=modelled_solve_time)
    session.accept(session.first(0, config, REFERENCE, World(np.zeros((0, 5))), _solve))
    out = session.replan(100_000_000, config, REFERENCE, World(SEEN, 400_000_000),
                         Odometry(np.array([0.04, 0.0, 0.0]), 100_000_000), _solve)
    result = out.plan.result
    goal = REFERENCE.sample(np.array([REFERENCE.duration]))[0][0]
    assert np.hypot(*(result.trajectory.states[-1, :2] - goal[:2])) <= 0.1
    assert not result.poor
    coarse = min(c.coarse_cost for c in result.candidates if np.isfinite(c.coarse_cost))
    assert result.cost <= 2.0 * coarse
    # Clear of both discs by R + r (the margin's relaxation aside: the start is far).
    t = np.linspace(0.0, result.trajectory.duration, 4000)
    states, _ = result.trajectory.sample(t)
    gap = np.hypot(states[:, None, 0] - SEEN[None, :, 0], states[:, None, 1] - SEEN[None, :, 1]) \
        - SEEN[None, :, 2] - 0.2
    assert gap.min() >= 0.0
