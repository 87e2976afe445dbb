"""The planner's own SLSQP loop (``solver._slsqp``) against ``scipy.optimize.minimize``.

The loop drives scipy's C SLSQP step directly (a private module of scipy >= 1.16); these
tests hold it to the public ``minimize(method='SLSQP')`` on the planner's own problems: the
same iterates, iteration counts and exit messages, with rows of (9), with none, and when a
callback stops the solve.
"""

import numpy as np
import pytest
from scipy.optimize import minimize

from wmr_common.unicycle import CircleObstacle
from wmr_planner import solver
from wmr_planner.planning import PlannerOptions, PlanningProblem, ShootingTranscription
from wmr_planner.reference import LineReference


def _evaluator(obstacles, nodes=40, between='exact'):
    problem = PlanningProblem.create(LineReference(speed=0.5, duration=10.0), obstacles,
                                     nodes=nodes)
    tr = ShootingTranscription(problem)
    u0 = solver.side_seed(tr, {0: -1} if obstacles else {}, PlannerOptions())
    states = tr.rollout(u0)
    g = tr.all_clearances(u0, states, screen=0.5)
    k, j = np.nonzero(g < 0.5)
    bounds = solver._bound_rows(u0, problem.limits, np.zeros((0, 3)), tol=-0.1)
    return solver._Evaluator(tr, u0, solver._preconditioner(tr, u0), (k, j), bounds,
                             between), u0.size


def _scipy(ev, z0, maxiter, ftol, callback=None):
    constraints = [{'type': 'ineq', 'fun': ev.cons, 'jac': ev.cons_jac}] if ev.rows else []
    res = minimize(ev.fun, z0, jac=ev.grad, method='SLSQP', constraints=constraints,
                   options={'maxiter': maxiter, 'ftol': ftol}, callback=callback)
    return res.x, int(res.nit), str(res.message), res.status == 0


@pytest.mark.parametrize('obstacles, between', [
    ([CircleObstacle(2.5, 0.05, 0.4)], 'exact'),
    ([CircleObstacle(2.5, 0.05, 0.4), CircleObstacle(3.6, -0.3, 0.3)], 'samples'),
    ([], 'exact'),
])
def test_same_iterates_as_scipy_minimize(obstacles, between):
    if solver._slsqp_step is None:
        pytest.skip('this scipy has no C SLSQP step: the planner calls minimize itself')
    ev, n = _evaluator(obstacles, between=between)
    assert (ev.rows > 0) == bool(obstacles)
    for maxiter, ftol in ((200, 1e-9), (3, 1e-9)):
        z_own, nit_own, msg_own, conv_own = solver._slsqp(ev, np.zeros(n), maxiter, ftol, None)
        z_ref, nit_ref, msg_ref, conv_ref = _scipy(ev, np.zeros(n), maxiter, ftol)
        assert (nit_own, msg_own, conv_own) == (nit_ref, msg_ref, conv_ref)
        np.testing.assert_allclose(z_own, z_ref, rtol=0.0, atol=1e-12)
    if obstacles:  # the iteration limit, as minimize words it (without rows: converged)
        assert conv_own is False and nit_own == 3
        assert msg_own == 'Iteration limit reached'


def test_callback_stop_is_not_converged():
    if solver._slsqp_step is None:
        pytest.skip('this scipy has no C SLSQP step')
    ev, n = _evaluator([CircleObstacle(2.5, 0.05, 0.4)])
    calls = []

    def stop(*_):
        calls.append(1)
        if len(calls) == 2:
            raise StopIteration

    z, nit, msg, converged = solver._slsqp(ev, np.zeros(n), 200, 1e-9, stop)
    assert not converged and nit == 2 and 'StopIteration' in msg
    assert np.all(np.isfinite(z))


@pytest.mark.parametrize('obstacles, between', [
    ([CircleObstacle(2.5, 0.05, 0.4)], 'exact'),
    ([CircleObstacle(2.5, 0.05, 0.4), CircleObstacle(3.6, -0.3, 0.3)], 'samples'),
    ([CircleObstacle(2.5, 0.05, 0.4, vx=0.05, vy=-0.1)], 'exact'),
])
def test_preconditioned_derivatives_match_finite_differences(obstacles, between):
    """``grad`` and ``cons_jac`` in z (u = u0 + L^-T z) against central differences."""
    ev, n = _evaluator(obstacles, between=between)
    assert ev.b_idx.size > 0 and ev.n_obs_rows > 0, 'the draw should have both kinds of row'
    rng = np.random.default_rng(7)
    z = 0.05 * rng.standard_normal(n)
    grad, jac = ev.grad(z).copy(), ev.cons_jac(z).copy()
    h = 1e-6
    fd_grad, fd_jac = np.empty(n), np.empty((ev.rows, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        fd_grad[i] = (ev.fun(z + e) - ev.fun(z - e)) / (2 * h)
        fd_jac[:, i] = (ev.cons(z + e) - ev.cons(z - e)) / (2 * h)
    np.testing.assert_allclose(grad, fd_grad, rtol=0.0, atol=1e-6 * max(1.0, abs(grad).max()))
    np.testing.assert_allclose(jac, fd_jac, rtol=0.0, atol=1e-5 * max(1.0, abs(jac).max()))


def _z_for(ev, u):
    """Preconditioned point of controls ``u``: z = L^T (u - u0)."""
    return np.tril(np.asarray(ev.L)).T @ (u.ravel() - ev.u0)


def test_bound_watch_stops_only_for_bounds_without_rows():
    ev, n = _evaluator([CircleObstacle(2.5, 0.05, 0.4)])
    limits = ev.tr.problem.limits
    with_row = {(int(i), float(s)) for i, s in zip(ev.b_idx, ev.b_sign)}
    free = next(i for i in range(0, n, 2) if (i, -1.0) not in with_row)  # v <= v_max, no row
    calls = []
    watch = solver._BoundWatch(ev, limits, lambda x: calls.append(1))
    inside = ev.u0.reshape(-1, 2).copy()
    for _ in range(solver._BOUND_WATCH_ITERATIONS + 1):  # in the box: never stops
        watch(_z_for(ev, inside))
    assert not watch.tripped and len(calls) == solver._BOUND_WATCH_ITERATIONS + 1
    assert with_row, 'the draw should have bound rows (the seed comes near omega bounds)'
    i, s = min(with_row)  # a bound that has its row: SLSQP sees it, the watch lets it be
    out = inside.copy().ravel()
    out[i] = (limits.lower if s > 0 else limits.upper)[i % 2] - s * 0.5
    watch(_z_for(ev, out))
    assert not watch.tripped
    out = inside.copy().ravel()
    out[free] = limits.v_max + 0.01
    with pytest.raises(StopIteration):
        watch(_z_for(ev, out))
    assert watch.tripped


def test_a_round_stopped_by_the_watch_ends_where_the_full_rounds_end(monkeypatch):
    """A start 1 m behind under v_max = 0.7: rounds leave (6) catching up, and are cut short.

    The solve still converges inside (6) and (9), at the cost of the solve whose rounds run
    to SLSQP's own end. (In this draw the stopped iterate is also 2 mm inside the disc: a
    stop by the watch is not taken for a failure of SLSQP.)
    """
    from wmr_common.unicycle import ActuatorLimits
    limits = ActuatorLimits(v_max=0.7)
    problem = PlanningProblem.create(LineReference(speed=0.5, duration=10.0),
                                     [CircleObstacle(2.5, 0.0, 0.4)], nodes=50, limits=limits,
                                     initial_state=[-1.0, 0.0, 0.0])
    tr = ShootingTranscription(problem)
    options = PlannerOptions()
    seed = solver.side_seed(tr, {0: -1}, options)
    trips = []

    class Spy(solver._BoundWatch):
        def __call__(self, x):
            try:
                super().__call__(x)
            finally:
                trips.append(self.tripped)

    monkeypatch.setattr(solver, '_BoundWatch', Spy)
    out = solver.solve_from_seed(tr, seed, options)
    assert any(trips), 'the draw should leave the bounds mid-round'
    assert out.converged and out.feasible, out.status
    assert limits.contains(out.u)
    monkeypatch.setattr(solver, '_BOUND_WATCH_ITERATIONS', 10 ** 6)  # never stops a round
    full = solver.solve_from_seed(tr, seed, options)
    assert full.converged and full.feasible
    assert abs(out.cost - full.cost) <= 1e-7 * full.cost
