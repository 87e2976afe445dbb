"""The SLSQP driver: one solve of the shooting problem from a seed, with constraint generation.

- **Preconditioning**: the Hessian of (7) in the controls is badly conditioned (positions are
  integrals of the controls) and SLSQP's BFGS starts from the identity. The variables handed
  to SLSQP are ``z = L^T (u - u0)`` with ``L L^T`` the Gauss-Newton Hessian of (7) at the
  seed, so the quasi-Newton model starts close to the true curvature.
- **Few constraint rows** (SLSQP's dense QP grows with them, and scipy turns every finite
  bound into extra rows): rows of (9) only for the (interval, obstacle) pairs within
  ``constraint_buffer`` of the seed path, control bounds of (6) only where the seed comes
  within 0.1 of them; after each solve every pair (screened by a node-distance bound) and
  every bound is checked, missing ones are added and the solve resumes from there, with a
  fresh Gauss-Newton model since SLSQP restarts its quasi-Newton one. A round stops early
  when an iterate leaves a bound it has no row for (:class:`_BoundWatch`).
- **Implied rows where the minimum is degenerate**: where the optimal path rides an inflated
  circle every tau of an interval minimises the distance and the exact row has a kink; the
  exact solve therefore also carries, per pair, the rows at the midpoint and the end of the
  interval against the same ``rho_j``. The interval minimum implies them (the feasible set is
  unchanged), and they give the QP a smooth local model of the wrapped arc. Replans go
  without them (``PlannerOptions.implied_rows``): at their looser ftol a third of the rows
  makes each QP cheaper for about the same iterations.
- **Seeds** go round each chosen obstacle on its chosen side (:func:`side_seed`), fitted by
  Gauss-Newton (:func:`fit_controls`). From a start off that path (heading out of the lane,
  backwards), the fit is open-loop and may point SLSQP at a poor local minimum; a closed-loop
  seed (:func:`tracking_seed`: a tracking law rolled out from the start) returns to the path
  first, and the cheaper of the two by (7) seeds the solve (issue 22).
- **The SLSQP loop** (:func:`_slsqp`) is scipy's own, without ``minimize``'s wrappers (the
  same iterates; ``minimize`` itself on a scipy without the C step).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Mapping

import numpy as np
import numpy.typing as npt
from scipy.linalg import blas, lapack
from scipy.optimize import minimize
try:  # the C SLSQP step that scipy.optimize.minimize drives (scipy >= 1.16; private)
    from scipy.optimize._slsqplib import slsqp as _slsqp_step
except ImportError:  # older scipy: minimize() itself (see _slsqp)
    _slsqp_step = None

from wmr_common.unicycle import ActuatorLimits, step_exact_scalar, TimedTrajectory

from .problem import PlannerOptions, PlanningProblem
from .transcription import (Arcs, displacement_sensitivities, IndexArray, row_jacobian,
                            ShootingTranscription)

FloatArray = npt.NDArray[np.float64]

_SEED_FIT_ITERATIONS = 6  # Gauss-Newton steps fitting a seed to its pushed path (at most)
# A side seed's fit stops at a step below this [m/s, rad/s]: it only starts SLSQP. Gauss-Newton
# converges quadratically here (steps 0.3-1.1, 0.01-0.07, then below 0.005 on the shipped
# scenarios), so this saves the third step (measured: Fig. 1 CPU -0.6 ms, same solves after).
_SEED_FIT_TOL = 3e-2
# A control bound counts as violated beyond this [m/s or rad/s]; results are clipped after.
_BOUND_TOL = 1e-9
# A constraint g_kj of (9) counts as violated below this [m] when generating rows.
_ACTIVE_TOL = 1e-7
# Bounds of (6) get rows from the start where the seed comes within this of them [m/s, rad/s]
# (a bound found violated after a solve adds its row and restarts SLSQP).
_SEED_BOUND_MARGIN = 0.1


@dataclasses.dataclass
class SolveOutcome:
    u: FloatArray
    cost: float
    converged: bool
    status: str
    iterations: int
    feasible: bool
    min_g: float
    rows: int
    time: float


class _Evaluator:
    """Objective and constraints of one SLSQP solve in preconditioned variables ``z``.

    ``u = u0 + M z`` with ``M = L^{-T}``, ``L L^T`` the Gauss-Newton Hessian at ``u0``; ``M``
    is applied by triangular solves with ``L`` (``factor``), never formed (its inverse cost
    more than every solve with it: 0.32 ms for N = 100, against 0.06 ms a Jacobian).
    Rows of (9) per pair (k, j): with ``between='samples'`` the midpoint and end of the
    interval against ``rho_j + delta_j``; with 'exact' the interval minimum and, against the
    same ``rho_j``, the midpoint and end, which it implies (see the module docstring).
    Control bounds are rows ``s (u_i - b) >= 0`` for the selected (index, sign, bound).
    Everything derived from one ``z`` (the roll-out and its arc terms, the closest points,
    the sensitivities) is computed once and shared by ``fun``, ``cons``, ``grad`` and
    ``cons_jac``; what depends only on the rows (their intervals, obstacles, radii and the
    causality masks of their Jacobian) once per solve.
    """

    def __init__(self, tr: ShootingTranscription, u0: FloatArray, factor: FloatArray,
                 pairs: tuple[IndexArray, IndexArray], bounds: FloatArray,
                 between: str, implied: bool = True) -> None:
        self.tr = tr
        self.u0 = u0.ravel()
        self.L = factor
        k, j = pairs
        self.n_pairs = n = k.size
        self.n_exact = n if between == 'exact' else 0
        # Midpoint (and end) rows: always with 'samples'; implied ones with 'exact'.
        fixed = implied or between != 'exact'
        self.n_fixed = n if fixed else 0
        # Rows: [interval minima (exact only)], [midpoints, ends].
        copies = (1 if between == 'exact' else 0) + (2 if fixed else 0)
        self.k = np.concatenate([k] * copies)
        self.j = np.concatenate([j] * copies)
        if tr.relieved:
            rho = tr.rho_kj if self.n_exact else tr.rho_kj + tr.interval_sample_inflation()
            self.rho = rho[self.k, self.j]
        else:
            rho = tr.rho if self.n_exact else tr.rho + tr.sample_inflation()
            self.rho = rho[self.j]
        # Centres at the rows' times: o_k + V tau (tau: the minimiser, dt / 2, dt).
        self.centre0 = tr.centre0[self.k, self.j]
        self.centre_velocity = tr.centre_velocity[self.k, self.j]
        nf = self.n_fixed
        self._fixed_tau = np.concatenate([np.full(nf, 0.5 * tr.dt), np.full(nf, tr.dt)])
        self.centre = self.centre0 + self._row_tau(None)[:, None] * self.centre_velocity
        self.moving = tr.moving
        self.before = tr.column_interval[None, :] < self.k[:, None]
        self.b_idx = bounds[:, 0].astype(np.intp)
        self.b_sign = bounds[:, 1]
        self.b_val = bounds[:, 2]
        self.n_obs_rows = self.k.size
        self._jac = np.empty((self.rows, self.u0.size))
        if self.b_idx.size:  # rows s e_i^T M of the bounds
            unit = np.zeros((self.b_idx.size, self.u0.size))
            unit[np.arange(self.b_idx.size), self.b_idx] = self.b_sign
            self._jac[self.n_obs_rows:] = _times_m(factor, unit)
        self._z: FloatArray | None = None
        self._key = b''
        self._tau: FloatArray | None = None

    def _row_tau(self, tau: FloatArray | None) -> FloatArray:
        """Time into its interval of every obstacle row (exact rows: their minimisers)."""
        exact = np.zeros(self.n_exact) if tau is None else tau
        return np.concatenate([exact, self._fixed_tau])

    @property
    def rows(self) -> int:
        return self.n_obs_rows + self.b_idx.size

    def controls(self, z: FloatArray) -> FloatArray:
        return (self.u0 + blas.dtrsv(self.L, z, lower=1, trans=1)).reshape(-1, 2)

    def _at(self, z: FloatArray) -> Arcs:
        # SLSQP asks for f, g, the rows and their Jacobian at one x: roll it out once.
        key = np.asarray(z, dtype=float).tobytes()
        if key != self._key:
            self._key = key
            self._z = np.array(z, dtype=float)
            self._arcs = self.tr.arcs(self.controls(self._z))
            self._rows: tuple | None = None
        return self._arcs

    def _obstacle_rows(self) -> tuple[FloatArray, FloatArray]:
        """``(q, g)`` of every row at the current point (closest points: ``self._tau``)."""
        if self._rows is None:
            arcs, n, ne = self._arcs, self.n_pairs, self.n_exact
            k = self.k[:n]
            q = np.empty((self.n_obs_rows, 2))
            if ne:
                # Iterates move little: the last minimisers warm-start the closest points.
                self._tau, q[:ne], _ = self.tr.closest_points(
                    arcs.states, k, arcs.cos[k], arcs.sin[k], arcs.v[k], arcs.w[k],
                    self.j[:ne], self._tau)
            if self.n_fixed:
                a, b = arcs.half()
                c, s = arcs.cos[k], arcs.sin[k]
                vh = (0.5 * arcs.dt) * arcs.v[k]
                q[ne:ne + n, 0] = arcs.states[k, 0] + vh * (c * a[k] - s * b[k])
                q[ne:ne + n, 1] = arcs.states[k, 1] + vh * (s * a[k] + c * b[k])
                q[ne + n:] = arcs.states[k + 1, :2]
            if self.moving and ne:
                self.centre = (self.centre0
                               + self._row_tau(self._tau)[:, None] * self.centre_velocity)
            d = q - self.centre
            rho = self.rho
            self._rows = q, (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] - rho * rho) / (2.0 * rho)
        return self._rows

    def fun(self, z: FloatArray) -> float:
        arcs = self._at(z)
        return self.tr.objective(arcs.u, arcs.states)

    def grad(self, z: FloatArray) -> FloatArray:
        arcs = self._at(z)
        grad = self.tr.objective_gradient(arcs.u, arcs.states, arcs.sensitivities())
        return blas.dtrsv(self.L, grad.ravel(), lower=1)  # M^T grad

    def cons(self, z: FloatArray) -> FloatArray:
        arcs = self._at(z)
        g = self._obstacle_rows()[1]
        gb = self.b_sign * (arcs.u.ravel()[self.b_idx] - self.b_val)
        return np.concatenate([g, gb])

    def cons_jac(self, z: FloatArray) -> FloatArray:
        arcs = self._at(z)
        if not self.n_obs_rows:
            return self._jac
        q, _ = self._obstacle_rows()
        k = self.k
        wv = (q - self.centre) / self.rho[:, None]
        # Every row's own interval at its time tau (minimiser, dt / 2 or dt), in one call.
        tau = self._row_tau(self._tau)
        dv_k, dw_k = displacement_sensitivities(arcs.cos[k], arcs.sin[k], arcs.v[k],
                                                arcs.w[k] * tau, tau)
        jac = row_jacobian(arcs, wv, q, k, self.before, dv_k, dw_k)
        self._jac[:self.n_obs_rows] = _times_m(self.L, jac)
        return self._jac


def _preconditioner(tr: ShootingTranscription, u0: FloatArray) -> FloatArray:
    """``L`` (lower, Fortran order) with ``L L^T`` the Gauss-Newton Hessian of (7) at ``u0``.

    The preconditioner is ``M = L^{-T}`` (:class:`_Evaluator`). At an iterate SLSQP has
    thrown far out of the box (6) (controls of 1e10, seen with a terminal weight, whose
    Hessian loses its positive definiteness to round-off) the model is taken at the
    controls clipped to the box instead: any positive definite metric is a valid
    preconditioner, and the solve goes on (the result is still clipped and checked against
    (9)) rather than failing the whole plan.
    """
    try:
        return _cholesky(tr.gauss_newton_hessian(u0, lower_only=True))
    except np.linalg.LinAlgError:
        clipped = tr.problem.limits.clip(np.where(np.isfinite(u0), u0, 0.0))
        if np.array_equal(clipped, u0):
            raise
        return _cholesky(tr.gauss_newton_hessian(clipped, lower_only=True))


def _cholesky(hess: FloatArray) -> FloatArray:
    """Lower Cholesky factor of ``hess`` from its lower triangle (the upper one is not read)."""
    chol, info = lapack.dpotrf(hess, lower=1, clean=0)
    if info != 0:
        raise np.linalg.LinAlgError(f'Gauss-Newton Hessian not positive definite ({info})')
    return chol


def _times_m(factor: FloatArray, rows: FloatArray) -> FloatArray:
    """``rows @ M`` with ``M = L^{-T}``: the triangular solve ``X L^T = rows``."""
    return blas.dtrsm(1.0, factor, rows, side=1, lower=1, trans_a=1)


def _bound_rows(u: FloatArray, limits: ActuatorLimits, existing: FloatArray,
                tol: float = _BOUND_TOL) -> FloatArray:
    """Rows (index, sign, bound) for bounds of (6) that ``u`` violates, minus existing."""
    flat = u.ravel()
    lower = np.tile(limits.lower, u.shape[0])
    upper = np.tile(limits.upper, u.shape[0])
    rows = []
    have = {(int(i), float(s)) for i, s, _ in existing}
    for i in np.flatnonzero(flat < lower - tol):
        for n in range(i % 2 if i < 4 else i - 4, min(flat.size, i + 5), 2):  # same channel
            if (n, 1.0) not in have:
                rows.append((n, 1.0, lower[n]))
                have.add((n, 1.0))
    for i in np.flatnonzero(flat > upper + tol):
        for n in range(i % 2 if i < 4 else i - 4, min(flat.size, i + 5), 2):
            if (n, -1.0) not in have:
                rows.append((n, -1.0, upper[n]))
                have.add((n, -1.0))
    return np.array(rows, dtype=float).reshape(-1, 3)


def _select_pairs(g_all: FloatArray, threshold: float, existing: set[tuple[int, int]],
                  spread: int = 0) -> list[tuple[int, int]]:
    """Pairs (k, j) with ``g_kj < threshold`` (and ``spread`` neighbours in k), not existing."""
    n = g_all.shape[0]
    new = []
    for k, j in zip(*np.nonzero(g_all < threshold)):
        for kk in range(max(0, k - spread), min(n, k + spread + 1)):
            if (kk, int(j)) not in existing:
                existing.add((kk, int(j)))
                new.append((kk, int(j)))
    return new


# Exit modes of SLSQP, as scipy.optimize.minimize words them.
_SLSQP_MESSAGES = {
    -1: 'Gradient evaluation required (g & a)', 0: 'Optimization terminated successfully',
    1: 'Function evaluation required (f & c)',
    2: 'More equality constraints than independent variables',
    3: 'More than 3*n iterations in LSQ subproblem', 4: 'Inequality constraints incompatible',
    5: 'Singular matrix E in LSQ subproblem', 6: 'Singular matrix C in LSQ subproblem',
    7: 'Rank-deficient equality constraint subproblem HFTI',
    8: 'Positive directional derivative for linesearch', 9: 'Iteration limit reached',
    99: '`callback` raised `StopIteration`.'}


def _slsqp(ev: _Evaluator, z0: FloatArray, maxiter: int, ftol: float,
           callback: Any) -> tuple[FloatArray, int, str, bool]:
    """SLSQP on ``ev`` from ``z0``: ``(z, iterations, status message, converged)``.

    The reverse-communication loop of ``scipy.optimize.minimize(method='SLSQP')`` (scipy
    1.17), without its wrappers: the same iterates (``test_solver_driver.py`` compares them),
    about 6% less CPU time per replan (its per-call set-up, finite-difference machinery and
    copies; measured on 200 replans of bench_planner.py). Falls back to ``minimize`` when
    scipy has no C SLSQP.
    """
    m = ev.rows
    if _slsqp_step is None:
        constraints = [{'type': 'ineq', 'fun': ev.cons, 'jac': ev.cons_jac}] if m else []
        res = minimize(ev.fun, z0, jac=ev.grad, method='SLSQP', constraints=constraints,
                       options={'maxiter': maxiter, 'ftol': ftol}, callback=callback)
        return res.x, int(res.nit), str(res.message), res.status == 0
    x = np.array(z0, dtype=float)
    n = x.size
    state: dict[str, Any] = {
        'acc': ftol, 'alpha': 0.0, 'f0': 0.0, 'gs': 0.0, 'h1': 0.0, 'h2': 0.0, 'h3': 0.0,
        'h4': 0.0, 't': 0.0, 't0': 0.0, 'tol': 10.0 * ftol, 'exact': 0, 'inconsistent': 0,
        'reset': 0, 'iter': 0, 'itermax': int(maxiter), 'line': 0, 'm': m, 'meq': 0,
        'mode': 0, 'n': n}
    # Workspace as scipy sizes it (meq = 0).
    size = n * (n + 1) // 2 + 3 * m * n + 9 * m + 8 * n * n + 35 * n + 28
    if m == 0:
        size += 2 * n * (n + 1)
    buffer = np.zeros(size)
    indices = np.zeros(m + 2 * n + 2, dtype=np.int32)
    mult = np.zeros(m + 2 * n + 2)
    jac = np.zeros((max(1, m), n), order='F')
    d = np.zeros(max(1, m))
    lower, upper = np.full(n, np.nan), np.full(n, np.nan)  # no bounds: (6) is rows
    fx, g = float(ev.fun(x)), np.asarray(ev.grad(x), dtype=float)
    if m:
        d[:] = ev.cons(x)
        jac[:] = ev.cons_jac(x)
    last = 0
    while True:
        _slsqp_step(state, fx, g, jac, d, x, mult, lower, upper, buffer, indices)
        mode = int(state['mode'])
        if mode == 1:  # function and constraint values at the new x
            fx = float(ev.fun(x))
            if m:
                d[:] = ev.cons(x)
        elif mode == -1:  # their derivatives
            g = np.asarray(ev.grad(x), dtype=float)
            if m:
                jac[:] = ev.cons_jac(x)
        if state['iter'] > last and callback is not None:
            try:
                callback(x)
            except StopIteration:
                mode = 99
                break
        if abs(mode) != 1:
            break
        last = state['iter']
    return x.copy(), int(state['iter']), _SLSQP_MESSAGES.get(mode, f'exit mode {mode}'), mode == 0


# A round stops at the first iterate (after this many iterations) that leaves a bound of (6)
# which it has no row for by more than _BOUND_WATCH_TOL [m/s, rad/s]: the row is added and
# SLSQP restarts from there, instead of converging first to a point outside (6) that is
# thrown away (measured, bench_planner.py --replan 200 over 5 seeds, N = 100: replan CPU p95
# 57.3 -> 51.9 ms, p90 46.7 -> 43.1; after 2 or 6 iterations: no better; in the full problem
# of three obstacles the side search's solves trip it: 60 iterations in all instead of 70, the
# same cost; Fig. 1 never does).
_BOUND_WATCH_ITERATIONS = 4
_BOUND_WATCH_TOL = 1e-3


class _BoundWatch:
    """SLSQP callback: stop the round once an iterate leaves a bound of (6) it has no row for.

    Calls ``inner`` (the deadline callback) first. ``tripped`` tells the caller that the stop
    was this one's: a new bound row, not a failure of SLSQP.
    """

    def __init__(self, ev: _Evaluator, limits: ActuatorLimits, inner: Any) -> None:
        self.ev, self.inner = ev, inner
        self.iterations, self.tripped = 0, False
        n = ev.u0.size // 2
        self.lower = np.tile(limits.lower, n) - _BOUND_WATCH_TOL
        self.upper = np.tile(limits.upper, n) + _BOUND_WATCH_TOL
        self.lower[ev.b_idx[ev.b_sign > 0]] = -np.inf  # these have rows: SLSQP sees them
        self.upper[ev.b_idx[ev.b_sign < 0]] = np.inf

    def __call__(self, x: FloatArray) -> None:
        if self.inner is not None:
            self.inner(x)
        self.iterations += 1
        if self.iterations >= _BOUND_WATCH_ITERATIONS:
            u = self.ev.controls(x).ravel()
            if np.any(u < self.lower) or np.any(u > self.upper):
                self.tripped = True
                raise StopIteration


def _deadline_callback(deadline: float | None) -> Any:
    """Return an SLSQP callback that stops the solve once ``deadline`` has passed."""
    if deadline is None:
        return None

    def callback(*_: Any) -> None:
        if time.perf_counter() > deadline:
            raise StopIteration

    return callback


def solve_from_seed(tr: ShootingTranscription, u_seed: FloatArray,
                    options: PlannerOptions, deadline: float | None = None) -> SolveOutcome:
    """SLSQP on the preconditioned shooting problem with constraint generation.

    ``deadline`` (a ``time.perf_counter()`` value) stops SLSQP and the rounds when passed.
    """
    t0 = time.perf_counter()
    callback = _deadline_callback(deadline)
    problem = tr.problem
    states = tr.rollout(u_seed)
    g_seed = tr.all_clearances(u_seed, states, screen=options.constraint_buffer)
    pairs: set[tuple[int, int]] = set()
    _select_pairs(g_seed, options.constraint_buffer, pairs)
    bounds = _bound_rows(u_seed, problem.limits, np.zeros((0, 3)), tol=-_SEED_BOUND_MARGIN)
    precond = _preconditioner(tr, u_seed)
    z = np.zeros(u_seed.size)
    iterations = 0
    status, converged = 'not run', False
    # Exact rows from a seed: first converge loosely on the smooth 'samples' rows (SLSQP
    # accepts full steps there), then polish on the exact ones from that point (measured:
    # fewer iterations in all than the exact rows alone from far seeds, e.g. 179 instead of
    # 292 over a three-obstacle side search on exact rows).
    phases = ([('samples', max(options.ftol, 1e-6)), ('exact', options.ftol)]
              if options.between == 'exact' and options.two_phase
              else [(options.between, options.ftol)])
    u_base = u = u_seed
    seed_precond = precond
    for phase, (between, ftol) in enumerate(phases):
        if phase and converged:  # a fresh Gauss-Newton model at the first phase's solution
            u_base, z = u, np.zeros(u_seed.size)
            precond = _preconditioner(tr, u_base)
        elif phase:  # the smooth phase failed (e.g. a start within its inflation): restart
            u_base, z, precond = u_seed, np.zeros(u_seed.size), seed_precond
        for round_ in range(options.max_rounds):
            order = sorted(pairs)
            k = np.array([p[0] for p in order], dtype=np.intp)
            j = np.array([p[1] for p in order], dtype=np.intp)
            ev = _Evaluator(tr, u_base, precond, (k, j), bounds, between,
                            options.implied_rows)
            # The last round runs to SLSQP's own end.
            watch = (_BoundWatch(ev, problem.limits, callback)
                     if round_ < options.max_rounds - 1 else None)
            z, nit, status, converged = _slsqp(ev, z, options.maxiter, ftol, watch or callback)
            iterations += nit
            tripped = watch is not None and watch.tripped
            u = ev.controls(z)
            states = tr.rollout(u)
            g_all = tr.all_clearances(u, states, screen=0.0)
            if (not converged and not tripped and ev.rows
                    and np.min(ev.cons(z)) < -options.clearance_tolerance):
                break  # SLSQP failed on the rows it had: more rows cannot help
            if deadline is not None and time.perf_counter() > deadline:
                break
            new_pairs = _select_pairs(g_all, -_ACTIVE_TOL, pairs, spread=2)
            new_bounds = _bound_rows(u, problem.limits, bounds)
            if not new_pairs and not new_bounds.size:
                break
            bounds = np.vstack([bounds, new_bounds])
            # SLSQP restarts from the identity: a fresh Gauss-Newton model from here.
            u_base, z = u, np.zeros(u_seed.size)
            precond = _preconditioner(tr, u_base)
    clipped = problem.limits.clip(u)
    if not np.array_equal(clipped, u):
        u = clipped
        states = tr.rollout(u)
        g_all = tr.all_clearances(u, states, screen=0.0)
    min_g = float(np.min(g_all)) if g_all.size else math.inf
    feasible = bool(min_g >= -options.clearance_tolerance and np.all(np.isfinite(u)))
    per_pair = (3 if options.implied_rows else 1) if phases[-1][0] == 'exact' else 2
    rows = len(pairs) * per_pair + bounds.shape[0]
    return SolveOutcome(u, tr.objective(u, states), converged, status, iterations, feasible,
                        min_g, rows, time.perf_counter() - t0)


def side_seed(tr: ShootingTranscription, sides: Mapping[int, int],
              options: PlannerOptions) -> FloatArray:
    """Build controls whose roll-out goes round each obstacle of ``sides`` on that side.

    The reference positions inside ``(1 + seed_inflation) rho_j`` are pushed laterally (with
    respect to the reference heading) onto that circle on the chosen side
    (:func:`pushed_path`); a few Gauss-Newton steps then fit controls to the pushed path
    (cost (7) with the pushed path as target).

    A start off the pushed path (``options.tracking_seed``): the fit is open-loop from there
    (with no obstacle to round it is the reference's own controls, which from a start heading
    out of the lane drive straight away: issue 22's 5.7 m local minimum); the closed-loop
    :func:`tracking_seed` of the same path is built too, and the cheaper of the two by (7)
    returned unless the tracking one enters the inflated obstacles deeper
    (:func:`seed_entry`). A start on the path keeps the fit alone (the shipped scenarios'
    seeds).

    A start inside an inflated obstacle (``problem.relieved``): the circle grows from the
    relaxed radius at the start (``PlanningProblem.rho_at``) to the inflated one, as (9)
    does (measured on the issue-22 case, starts 0.05 m from the obstacle at switch times
    7.3-10.3 s: 4 of 4 solved, against 3 of 4 with the fixed circle and 2 of 4 when the
    pushed path also starts at the robot).
    """
    target, controls = pushed_path(tr, sides, options)
    if not sides:
        u = tr.ref_controls.copy()
    else:
        # From the pushed path's own controls, not the reference's: 3 Gauss-Newton steps
        # instead of 5-6 (measured on the shipped scenarios; same solves after).
        u = fit_controls(tr, target, controls, controls.copy(), tol=_SEED_FIT_TOL)
    if options.tracking_seed and off_path(tr.state0, target[0]):
        tracked = tracking_seed(tr, target, controls)
        if tr.objective(tracked) < tr.objective(u):
            entry = seed_entry(tr, tracked)  # the fit's only when this one enters a disc
            if entry >= -options.clearance_tolerance or entry >= seed_entry(tr, u):
                return tracked
    return u


def seed_entry(tr: ShootingTranscription, u: FloatArray) -> float:
    """Smallest row ``g_kj`` of (9) along the roll-out of ``u`` [m] (inf without obstacles).

    Seeds are ranked by (7) only among those that enter the inflated obstacles no deeper:
    a cheaper seed that cuts through a disc costs SLSQP more iterations than it saves
    (measured on a replan 1 m behind its window's start with four obstacles: 33 iterations,
    0.77 s from the tracking seed at g = -0.26 m against 26, 0.14 s from the fitted one).
    """
    if not tr.obstacles.shape[0]:
        return math.inf
    g = tr.all_clearances(u, tr.rollout(u), screen=0.0)
    return float(np.min(g)) if g.size else math.inf


def pushed_path(tr: ShootingTranscription, sides: Mapping[int, int],
                options: PlannerOptions) -> tuple[FloatArray, FloatArray]:
    """Push the reference round each obstacle of ``sides``: states (N + 1, 3), controls (N, 2).

    Positions inside ``(1 + seed_inflation) rho_j`` go laterally onto that circle on the
    chosen side; headings from the pushed positions, turn rates their differences (the
    reference's speeds). No side: the reference itself.
    """
    ref = tr.ref_states
    if not sides:
        return ref, tr.ref_controls
    p = ref[:, :2].copy()
    tangent = np.column_stack([np.cos(ref[:, 2]), np.sin(ref[:, 2])])
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    problem = tr.problem
    centres = problem.centres(problem.grid.t)
    radii = (1.0 + options.seed_inflation) * np.broadcast_to(tr.rho, centres.shape[:2])
    if problem.relieved:
        x = np.clip(problem.grid.t / problem.relief_time, 0.0, 1.0)
        grow = (x * x * (3.0 - 2.0 * x))[:, None]
        radii = problem.rho_at(problem.grid.t) * (1.0 + options.seed_inflation * grow)
    for _ in range(3):  # repeated passes: pushing out of one disc may enter a neighbour
        for j, side in sides.items():
            if side == 0:
                continue
            o = centres[:, j]  # the centre at each node's time (moving obstacles)
            radius = radii[:, j]
            d = p - o
            along = np.sum(d * tangent, axis=1)
            lateral = np.sum(d * normal, axis=1)
            inside = np.abs(along) < radius
            need = np.sqrt(np.maximum(radius * radius - along * along, 0.0))
            lat_new = np.where(inside, side * np.maximum(side * lateral, need), lateral)
            p = o + along[:, None] * tangent + lat_new[:, None] * normal
    heading = np.empty(p.shape[0])
    grad_p = np.gradient(p, axis=0)
    heading[:] = np.arctan2(grad_p[:, 1], grad_p[:, 0])
    heading = ref[:, 2] + np.asarray(np.angle(np.exp(1j * (heading - ref[:, 2]))))
    target = np.column_stack([p, heading])
    controls = np.column_stack([tr.ref_controls[:, 0], np.diff(heading) / tr.dt])
    return target, controls


# A start this far from the seed path's start [m, rad] is off it (tracking_seed is tried).
_OFF_PATH_TOL = 1e-6
# Gains of the tracking law of tracking_seed, at most _TRACKING_GAIN_DT / dt so that the
# discrete loop stays damped on coarse grids: k_x [1/s], k_theta [1/s], k_y [1/m^2].
_TRACKING_GAINS = (1.0, 2.0, 4.0)
_TRACKING_GAIN_DT = 0.5


def off_path(state0: FloatArray, start: FloatArray) -> bool:
    """Whether ``state0`` is off the path's start ``start`` (position or heading)."""
    return bool(math.hypot(state0[0] - start[0], state0[1] - start[1]) > _OFF_PATH_TOL
                or abs(math.remainder(state0[2] - start[2], 2.0 * math.pi)) > _OFF_PATH_TOL)


def tracking_seed(tr: ShootingTranscription, states: FloatArray, controls: FloatArray,
                  gain: float = 1.0) -> FloatArray:
    """Roll a tracking law out from the start: controls back onto a path, then along it.

    The classical unicycle tracking law (Samson; Canudas de Wit, Siciliano and Bastin,
    "Theory of Robot Control", 1996, ch. 8) on the error in the robot's frame ``e_x, e_y``
    and the heading error ``e_theta`` (wrapped to [-pi, pi]) against the path's node k::

        v = v_d cos(e_theta) + k_x e_x
        omega = omega_d + k_y v_d e_y sin(e_theta) / e_theta + k_theta e_theta

    held on each interval (clipped into U_c of (6)) and advanced by the exact arc of (8).
    Unlike an open-loop fit it turns toward the path and reverses onto it where that is
    shorter (``v_d cos(e_theta) < 0`` for a heading away from the path), so from a start off
    the path its roll-out comes back and follows it: a seed near the good local minimum of
    (7)-(10). ``gain`` scales every gain (another seed of the same kind). Deterministic:
    plain floats in a fixed order.
    """
    lim = tr.problem.limits
    dt = tr.dt
    cap = _TRACKING_GAIN_DT / dt
    k_x, k_theta, k_y = (min(gain * k, cap) for k in _TRACKING_GAINS)
    x, y, theta = (float(value) for value in tr.state0)
    path = np.asarray(states, dtype=float).tolist()
    ctrl = np.asarray(controls, dtype=float).tolist()
    out = []
    for k in range(tr.N):
        xd, yd, theta_d = path[k]
        v_d, omega_d = ctrl[k]
        dx, dy = xd - x, yd - y
        c, s = math.cos(theta), math.sin(theta)
        e_x, e_y = c * dx + s * dy, c * dy - s * dx
        e_theta = math.remainder(theta_d - theta, 2.0 * math.pi)
        sinc = math.sin(e_theta) / e_theta if e_theta != 0.0 else 1.0
        v = v_d * math.cos(e_theta) + k_x * e_x
        omega = omega_d + k_y * v_d * e_y * sinc + k_theta * e_theta
        v = min(max(v, lim.v_min), lim.v_max)
        omega = min(max(omega, lim.omega_min), lim.omega_max)
        out.append((v, omega))
        x, y, theta = step_exact_scalar(x, y, theta, v, omega, dt)
    return np.array(out, dtype=float).reshape(-1, 2)


def fit_controls(tr: ShootingTranscription, states: FloatArray, controls: FloatArray,
                 u: FloatArray, tol: float = 1e-3) -> FloatArray:
    """Fit controls to target states and controls: Gauss-Newton on the cost (7) against them.

    Stops after the first step smaller than ``tol`` (largest entry) [m/s, rad/s].
    """
    fit = tr.with_reference(states, controls)
    for _ in range(_SEED_FIT_ITERATIONS):
        arcs = fit.arcs(u)
        sens = arcs.sensitivities()
        grad = fit.objective_gradient(u, arcs.states, sens).ravel()
        chol = _cholesky(fit.gauss_newton_hessian(u, arcs.states, sens, lower_only=True))
        step = lapack.dpotrs(chol, grad, lower=1)[0].reshape(-1, 2)
        u = u - step
        if np.max(np.abs(step)) < tol:
            break
    return u


def warm_start(u: FloatArray, src: PlanningProblem, tr_dst: ShootingTranscription
               ) -> FloatArray:
    """Fit controls on the destination grid whose roll-out follows the source grid's path.

    The source roll-out is sampled along its exact arcs at the destination nodes and the
    controls fitted to it, so a grid that does not nest the source one does not drift off.
    On a grid that nests it (same horizon and start, N_dst a multiple of N_src), the source
    controls held on each sub-interval are that roll-out exactly (the arcs of eq. 8 compose):
    no fit (measured: about 0.9 ms saved per refinement at N = 100).
    """
    dst = tr_dst.problem
    ratio, rest = divmod(dst.nodes, src.nodes)
    if (not rest and dst.horizon == src.horizon
            and np.array_equal(dst.initial_state, src.initial_state)):
        return np.repeat(np.asarray(u, dtype=float).reshape(-1, 2), ratio, axis=0)
    traj = TimedTrajectory.from_rollout(src.grid.t, src.initial_state, u)
    states, _ = traj.sample(dst.grid.t)
    mid = 0.5 * (dst.grid.t[:-1] + dst.grid.t[1:])
    controls = traj.sample(mid)[1]
    return fit_controls(tr_dst, states, controls, controls.copy())
