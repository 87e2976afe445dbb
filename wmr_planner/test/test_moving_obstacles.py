"""Moving obstacles in (9) (issue 12 item 3): constant-velocity centres and tracks.

Oracles independent of the planner's arc and Newton code: positions by RK45 of eq. (1), the
centres by their definition ``o_j + v_j t`` (or the track), distances by dense sampling.
"""

import pathlib
import sys

import numpy as np
import pytest

from wmr_common.unicycle import CircleObstacle
from wmr_planner.planning import plan, PlanningProblem, ShootingTranscription, solve
from wmr_planner.reference import LineReference

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import rk45_states  # noqa: E402, I100

H = 1e-6
REFERENCE = LineReference(duration=10.0, speed=0.5)  # 5 m along +x
# Crosses the line from below at x = 2.5 m: at y = 0 at t = 5 s, when the reference is there.
CROSSING = CircleObstacle(2.5, -1.5, 0.25, vx=0.0, vy=0.3)


def _moving_clearance(traj, obstacles, inflation, samples=20):
    """Smallest |p(t) - o_j(t)| - (R_j + inflation) along the RK45 motion [m]."""
    t_dense = np.concatenate([np.linspace(a, b, samples, endpoint=False)
                              for a, b in zip(traj.t[:-1], traj.t[1:])] + [traj.t[-1:]])
    _, dense = rk45_states(traj.t, traj.states[0], traj.controls, samples=samples)
    worst = np.inf
    for o in obstacles:
        cx, cy = o.x + o.vx * t_dense, o.y + o.vy * t_dense
        d = np.hypot(dense[:, 0] - cx, dense[:, 1] - cy) - o.radius - inflation
        worst = min(worst, float(d.min()))
    return worst


def test_interval_minimum_of_a_moving_centre_matches_dense_search():
    problem = PlanningProblem.create(REFERENCE, [CROSSING, CircleObstacle(1.0, 1.0, 0.2,
                                                                          vx=0.2, vy=-0.4)],
                                     nodes=20)
    tr = ShootingTranscription(problem)
    rng = np.random.default_rng(3)
    u = tr.ref_controls + rng.normal(scale=[0.2, 0.6], size=tr.ref_controls.shape)
    states = tr.rollout(u)
    k, j = np.meshgrid(np.arange(tr.N), np.arange(2), indexing='ij')
    tau, q, g = tr.interval_minimum(u, states, k.ravel(), j.ravel())
    for kk, jj, gg in zip(k.ravel(), j.ravel(), g):
        t = np.linspace(0.0, tr.dt, 2001)
        nodes, dense = rk45_states([0.0, tr.dt], states[kk], [u[kk]], samples=2000)
        o = problem.obstacles[jj, :2] + (tr.dt * kk + t)[:, None] * problem.velocities[jj]
        f = np.min(np.sum((dense[:, :2] - o) ** 2, axis=1))
        rho = problem.rho[jj]
        assert gg <= (f - rho * rho) / (2 * rho) + 1e-7, 'above the true minimum'
        assert gg >= (f - rho * rho) / (2 * rho) - 1e-5, f'interval {kk}, obstacle {jj}'


@pytest.mark.parametrize('between', ['exact', 'samples'])
def test_rows_of_a_moving_obstacle_match_finite_differences(between):
    problem = PlanningProblem.create(REFERENCE, [CROSSING], nodes=12)
    tr = ShootingTranscription(problem)
    rng = np.random.default_rng(1)
    u = tr.ref_controls + rng.normal(scale=[0.2, 0.5], size=tr.ref_controls.shape)
    k = np.arange(tr.N)
    j = np.zeros(tr.N, dtype=int)
    analytic = tr.obstacle_jacobian(u, tr.rollout(u), k, j, between).reshape(-1, u.size)
    flat = u.ravel()
    cols = []
    for i in range(flat.size):
        e = np.zeros(flat.size)
        e[i] = H
        up, um = (flat + e).reshape(u.shape), (flat - e).reshape(u.shape)
        cols.append((tr.obstacle_constraints(up, tr.rollout(up), k, j, between)
                     - tr.obstacle_constraints(um, tr.rollout(um), k, j, between)) / (2 * H))
    np.testing.assert_allclose(analytic, np.stack(cols, axis=-1), atol=1e-6)


@pytest.mark.parametrize('between', ['exact', 'samples'])
def test_plan_keeps_clearance_from_a_crossing_obstacle_at_every_time(between):
    from wmr_planner.planning import PlannerOptions

    result = plan(REFERENCE, [CROSSING], nodes=50, options=PlannerOptions(between=between))
    clear = _moving_clearance(result.trajectory, [CROSSING], 0.3)
    assert clear >= -1e-3, f'eq. (9) against the moving centre violated by {-clear:.4f} m'
    assert result.min_clearance <= clear + 1e-6
    # Planned against the still obstacle at its t = 0 position instead, the path would run
    # through the moving one: the motion is what the plan avoided.
    still = plan(REFERENCE, [CircleObstacle(CROSSING.x, CROSSING.y, CROSSING.radius)],
                 nodes=50)
    assert _moving_clearance(still.trajectory, [CROSSING], 0.3) < -0.3


def test_side_search_decides_before_or_after_a_crossing_obstacle():
    problem = PlanningProblem.create(REFERENCE, [CROSSING], nodes=50)
    results = {side: solve(problem, sides={0: side}) for side in ('left', 'right')}
    best = solve(problem)
    assert best.cost <= min(r.cost for r in results.values()) * 1.005
    for side, result in results.items():
        assert result.sides == (side,)
        assert _moving_clearance(result.trajectory, [CROSSING], 0.3) >= -1e-3
    # Relative to the obstacle's motion (+y), 'left' of the relative velocity (0.5, -0.3) is
    # ahead of it: that pass reaches x = 2.5 m before the obstacle's centre gets to y = 0.
    ahead = results['left'].trajectory
    k = int(np.argmin(np.abs(ahead.states[:, 0] - 2.5)))
    assert ahead.states[k, 1] - (CROSSING.y + CROSSING.vy * ahead.t[k]) > 0.0


def test_track_obstacle_follows_its_samples():
    times = np.array([0.0, 5.0, 10.0])
    positions = np.array([[5.0, 0.0], [2.5, 0.0], [0.0, 0.0]])  # head-on along the line
    problem = PlanningProblem.create(LineReference(duration=10.0, speed=0.5, start=(0, 0.0)),
                                     np.array([[9.0, 9.0, 0.2]]), nodes=50,
                                     tracks={0: (times, positions)})
    np.testing.assert_allclose(problem.centres([2.5])[0, 0], [3.75, 0.0])
    result = solve(problem)
    states = result.trajectory.states
    centres = problem.centres(result.trajectory.t)[:, 0]
    gap = np.hypot(*(states[:, :2] - centres).T) - problem.rho[0]
    assert gap.min() >= -1e-3


def test_bad_velocities_and_tracks_are_errors():
    from wmr_planner.errors import PlanningError

    with pytest.raises(ValueError, match='velocity'):
        CircleObstacle(1.0, 0.0, 0.2, vx=float('nan'))
    with pytest.raises(PlanningError, match='velocity'):
        plan(REFERENCE, np.array([[2.0, 1.0, 0.2, np.inf, 0.0]]))
    with pytest.raises(PlanningError, match='columns'):
        plan(REFERENCE, np.array([[2.0, 1.0, 0.2, 0.0]]))
    with pytest.raises(PlanningError, match='tracks'):
        PlanningProblem.create(REFERENCE, [CROSSING], tracks={0: ([1.0, 0.5], [[0, 0], [1, 1]])})
