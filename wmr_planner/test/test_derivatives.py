"""Analytic derivatives of the transcription against central finite differences.

The objective (7), every row of (9) (both between-node modes) and the Gauss-Newton Hessian
are checked on random controls, with turns from straight (omega ~ 0) to sharp, and the
closest points of the exact rows against a brute-force search along the arcs.
"""

import numpy as np
import pytest

from wmr_common.unicycle import CircleObstacle, step_exact
from wmr_planner.planning import PlanningProblem, ShootingTranscription
from wmr_planner.reference import ArcReference, LineReference

H = 1e-6


def _transcription(reference, nodes=12):
    obstacles = [CircleObstacle(1.5, 0.1, 0.3), CircleObstacle(2.0, -0.5, 0.2),
                 CircleObstacle(0.8, 0.6, 0.25)]
    problem = PlanningProblem.create(reference, obstacles, nodes=nodes)
    return ShootingTranscription(problem)


def _controls(tr, seed, stand_still=True):
    rng = np.random.default_rng(seed)
    u = tr.ref_controls + rng.normal(scale=[0.2, 0.5], size=tr.ref_controls.shape)
    u[2, 1] = 1e-7   # straight-line limit of the arc formulas
    u[3, 1] = -3e-5  # inside the Taylor-series band
    if stand_still:
        u[4, 0] = 0.0
    return u


def _fd(fun, u):
    flat = u.ravel()
    cols = []
    for i in range(flat.size):
        e = np.zeros(flat.size)
        e[i] = H
        cols.append((np.asarray(fun((flat + e).reshape(u.shape)))
                     - np.asarray(fun((flat - e).reshape(u.shape)))) / (2.0 * H))
    return np.stack(cols, axis=-1)


REFERENCES = [LineReference(duration=6.0, speed=0.5),
              ArcReference(center=(0.0, 1.5), radius=1.5, start_angle=-np.pi / 2, speed=0.5,
                           duration=6.0)]


@pytest.mark.parametrize('reference', REFERENCES, ids=['line', 'arc'])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_objective_gradient_matches_finite_differences(reference, seed):
    tr = _transcription(reference)
    u = _controls(tr, seed)
    analytic = tr.objective_gradient(u).ravel()
    numeric = _fd(tr.objective, u)
    np.testing.assert_allclose(analytic, numeric, atol=1e-7 * max(1.0, np.abs(numeric).max()))


@pytest.mark.parametrize('between', ['exact', 'samples'])
@pytest.mark.parametrize('reference', REFERENCES, ids=['line', 'arc'])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_every_obstacle_row_matches_finite_differences(between, reference, seed):
    tr = _transcription(reference)
    # At v = 0 every tau minimises, and the interval minimum has a genuine kink in v (moving
    # towards or away from the obstacle): only the smooth 'samples' rows are checked there.
    u = _controls(tr, seed, stand_still=between == 'samples')
    k, j = np.meshgrid(np.arange(tr.N), np.arange(tr.obstacles.shape[0]), indexing='ij')
    k, j = k.ravel(), j.ravel()
    analytic = tr.obstacle_jacobian(u, tr.rollout(u), k, j, between).reshape(-1, u.size)
    numeric = _fd(lambda uu: tr.obstacle_constraints(uu, tr.rollout(uu), k, j, between), u)
    assert analytic.shape == numeric.shape == ((1 if between == 'exact' else 2) * k.size,
                                               u.size)
    np.testing.assert_allclose(analytic, numeric, atol=1e-6)
    # Causality: a row of interval k does not depend on later controls.
    rows_k = np.tile(k, 1 if between == 'exact' else 2)
    later = np.arange(u.size)[None, :] // 2 > rows_k[:, None]
    assert np.all(analytic[later] == 0.0)


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_exact_rows_are_the_minimum_along_each_arc(seed):
    tr = _transcription(REFERENCES[seed % 2])
    u = _controls(tr, seed)
    states = tr.rollout(u)
    k, j = np.meshgrid(np.arange(tr.N), np.arange(tr.obstacles.shape[0]), indexing='ij')
    k, j = k.ravel(), j.ravel()
    tau, q, g = tr.interval_minimum(u, states, k, j)
    taus = np.linspace(0.0, tr.dt, 4001)
    interior = 0
    for r in range(k.size):
        path = step_exact(states[k[r]], u[k[r], 0], u[k[r], 1], taus)[:, :2]
        d2 = np.sum((path - tr.obstacles[j[r], :2]) ** 2, axis=1)
        rho = tr.rho[j[r]]
        brute = (d2.min() - rho * rho) / (2.0 * rho)
        assert g[r] <= brute + 1e-12, f'pair {r}: row {g[r]} above the brute-force minimum'
        assert brute - g[r] < 1e-7, f'pair {r}: row {g[r]} misses the minimum {brute}'
        np.testing.assert_allclose(
            q[r], step_exact(states[k[r]], u[k[r], 0], u[k[r], 1], tau[r])[:2], atol=1e-12)
        interior += 0.0 < tau[r] < tr.dt
    assert interior > 0, 'the draw should include minima strictly between nodes'


@pytest.mark.parametrize('omega', [0.0, 1e-320, -1e-120, 1e-60])
def test_exact_rows_of_straight_and_nearly_straight_arcs(omega):
    """Turn rates of 0 and below round-off (denormal too): the straight segment's minimum."""
    tr = _transcription(REFERENCES[0])
    u = _controls(tr, 2)
    u[::2, 1] = omega
    states = tr.rollout(u)
    k, j = np.meshgrid(np.arange(tr.N), np.arange(tr.obstacles.shape[0]), indexing='ij')
    k, j = k.ravel(), j.ravel()
    for tau0 in (None, np.full(k.size, 0.5 * tr.dt)):  # cold and warm starts
        tau, q, g = tr.interval_minimum(u, states, k, j, tau0)
        assert np.all(np.isfinite(g)) and np.all(np.isfinite(q))
        taus = np.linspace(0.0, tr.dt, 4001)
        for r in np.flatnonzero(k % 2 == 0):
            path = step_exact(states[k[r]], u[k[r], 0], u[k[r], 1], taus)[:, :2]
            rho = tr.rho[j[r]]
            brute = (np.min(np.sum((path - tr.obstacles[j[r], :2]) ** 2, axis=1))
                     - rho * rho) / (2.0 * rho)
            assert brute - 1e-7 < g[r] <= brute + 1e-12, f'pair {r}'


def test_sample_rows_imply_clearance_between_nodes():
    tr = _transcription(REFERENCES[0], nodes=10)
    delta = tr.sample_inflation()
    assert np.all(delta > 0.0)
    rng = np.random.default_rng(5)
    lim = tr.problem.limits
    worst = np.inf
    for _ in range(200):
        u = np.column_stack([rng.uniform(lim.v_min, lim.v_max, tr.N),
                             rng.uniform(lim.omega_min, lim.omega_max, tr.N)])
        states = tr.rollout(u)
        k, j = np.meshgrid(np.arange(tr.N), np.arange(3), indexing='ij')
        g_samples = tr.obstacle_constraints(u, states, k.ravel(), j.ravel(), 'samples')
        g_exact = tr.interval_minimum(u, states, k.ravel(), j.ravel())[2]
        both_clear = (g_samples[:k.size] >= 0.0) & (g_samples[k.size:] >= 0.0)
        # The node at the start of each interval is the previous interval's end row.
        start_ok = np.concatenate([[True] * 3, g_samples[k.size:][:-3] >= 0.0])
        ok = both_clear & start_ok
        if np.any(ok):
            worst = min(worst, float(np.min(g_exact[ok])))
    assert worst >= 0.0, 'sample rows with the inflation must imply (9) on the whole interval'


def test_gauss_newton_hessian_is_the_hessian_at_zero_residual():
    """With the reference equal to the roll-out of u, the Hessian of (7) at u is J^T J."""
    tr0 = _transcription(REFERENCES[1], nodes=8)
    u = _controls(tr0, 4)
    tr = tr0.with_reference(tr0.rollout(u), u.copy())
    analytic = tr.gauss_newton_hessian(u)
    numeric = _fd(lambda uu: tr.objective_gradient(uu).ravel(), u)
    np.testing.assert_allclose(analytic, numeric, atol=1e-6)
    assert np.min(np.linalg.eigvalsh(analytic)) > 0.0
    # The lower triangle alone (what the solver factorises) is the same.
    lower = np.tril(tr.gauss_newton_hessian(u, lower_only=True))
    np.testing.assert_array_equal(lower, np.tril(analytic))


def test_arc_sensitivities_match_finite_differences():
    tr = _transcription(REFERENCES[0])
    u = _controls(tr, 7)
    states = tr.rollout(u)
    k = np.arange(tr.N)
    tau = np.linspace(0.1, 1.0, tr.N) * tr.dt
    d_v, d_w = tr.arc_sensitivities(u, states, k, tau)

    def disp(v, w):
        return step_exact(states[k], v, w, tau)[:, :2]

    num_v = (disp(u[:, 0] + H, u[:, 1]) - disp(u[:, 0] - H, u[:, 1])) / (2 * H)
    num_w = (disp(u[:, 0], u[:, 1] + H) - disp(u[:, 0], u[:, 1] - H)) / (2 * H)
    np.testing.assert_allclose(d_v, num_v, atol=1e-8)
    np.testing.assert_allclose(d_w, num_w, atol=1e-8)
