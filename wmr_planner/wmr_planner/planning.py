"""The obstacle-avoidant trajectory planner of Section IV.A (eq. 7-10), solved with SLSQP.

Problem (7)-(10): over a horizon T, find controls ``u(t) = (v, omega)`` in the box U_c of
eq. (6) minimising::

    J = int_0^T w_p |p - p_d|^2 + w_theta (theta - theta_d)^2
              + w_v (v - v_d)^2 + w_omega (omega - omega_d)^2 dt            (7)

subject to the unicycle (8), the initial state (10) and, for every obstacle j and all t,
``|p(t) - o_j| >= rho_j = R_j + r + epsilon`` (9).

Transcription (why it is fast with SLSQP)
-----------------------------------------
Measured on the project's 2-core machines, SLSQP's time goes into its dense QP subproblem,
which costs O(n^3) per iteration in the number n of variables and grows with the number m of
constraint rows (n = 200: 0.7 ms per iteration with 50 rows, 2 ms with 150); scipy's SLSQP
also turns every finite bound into extra rows (n = 200 and 30 rows: 0.6 ms per iteration
without bounds, 13 ms with them); and evaluating the functions in Python costs about as
much again unless each iterate is evaluated once. So:

- **Condensed single shooting**: the decision variables are the N piecewise-constant controls
  only (n = 2N). The states are the exact roll-out through the closed-form unicycle arc
  (``wmr_common.unicycle.rollout``), so (8) and (10) hold by construction and Lemma 1 is literal:
  the optimiser's nodes *are* the published roll-out (the reported gap is round-off).
- **Analytic derivatives** by forward sensitivities of the arc: with ``Delta_i`` the
  displacement on interval i, ``dp_k/dv_i = Delta_i / v_i`` and ``dp_k/domega_i =
  dDelta_i/domega_i + dt J (p_k - p_{i+1})`` for i < k (J the 90-degree rotation), which gives
  the gradient of (7) in O(N) by suffix sums (an adjoint) and each constraint row in O(N).
- **Preconditioning**: the Hessian of (7) in the controls is badly conditioned (positions are
  integrals of the controls) and SLSQP's BFGS starts from the identity. The variables handed
  to SLSQP are ``z = L^T (u - u0)`` with ``L L^T`` the Gauss-Newton Hessian of (7) at the
  seed, so the quasi-Newton model starts close to the true curvature and few iterations are
  needed. That Hessian is assembled in O(N^2) (a rank-3 product of suffix sums, see
  :meth:`ShootingTranscription.gauss_newton_hessian`) rather than as ``S^T S`` in O(N^3).
- **Few constraint rows**: (9) for all t is imposed exactly per interval: on interval k the
  path is an arc, the smallest distance to obstacle j along it is found by safeguarded Newton
  steps on ``|q(tau) - o_j|^2`` (from the chord projection, with the two nodes as fall-backs),
  and ``g_kj = (min_tau |q(tau) - o_j|^2 - rho_j^2) / (2 rho_j) >= 0`` (metres near the
  boundary). By the envelope theorem its gradient is the partial derivative at the minimiser.
  So no node-only gap and no chord inflation: (9) holds between nodes too. Rows are generated
  only for (interval, obstacle) pairs that can be active (within ``constraint_buffer`` of the
  seed path; 0.2 m of a warm start from the coarse grid, whose optimum is centimetres away),
  and control bounds only where the seed comes within 0.1 of them; after each solve every
  pair (screened by a node-distance bound) and every bound is checked, missing ones are
  added and the solve resumes from there (constraint generation), with a fresh
  Gauss-Newton model since SLSQP restarts its quasi-Newton one.
- **Implied rows where the minimum is degenerate**: the row is C^1 where its minimiser is
  unique, but at the optimum the path rides the inflated circle on the intervals that wrap
  round an obstacle (measured: the arc's curvature equals ``1 / rho_j`` there), every tau is
  a minimiser and the row has a kink (the minimiser jumps between iterates). SLSQP then
  dithered (measured, N = 50-200: 13-53 iterations of 2-4 line-search steps each, polishing
  a cost that the first step had found to within 5e-5). So the exact solve also carries,
  per pair, the rows at the midpoint and the end of the interval against the same
  ``rho_j``: the interval minimum implies them, so the feasible set is unchanged, but they
  give the QP a smooth local model of the wrapped arc; the exact phase then takes 5-12
  iterations, nearly all full steps, to the same optimum.
- **One roll-out per point**: SLSQP evaluates the cost, the rows and their derivatives at the
  same iterate; the roll-out, the arc terms and the sensitivities are computed once per
  iterate and shared, the Jacobian rows are ``w . F`` for one (2, 2N) matrix F masked by
  causality, and everything that depends on the rows only (indices, radii, masks) is built
  once per solve.
- **Single-threaded BLAS**: multi-threaded OpenBLAS made a plan about 4x slower and noisier
  on 2 cores; :func:`solve` runs with one BLAS thread (``_blas.single_threaded_blas``) and the
  CLI, node and benchmark also set ``OPENBLAS_NUM_THREADS=1`` before numpy is imported.

Side of each obstacle (local minima)
------------------------------------
A reference through an obstacle's centre gives (9) no gradient, and each side of each
obstacle is a different local minimum. For the obstacles that the reference itself violates,
every side combination (up to ``max_side_combinations``; beyond, a greedy flip search) is
seeded by pushing the reference out of the inflated discs on the chosen sides, fitting
controls to it by Gauss-Newton and solving on a coarse grid (smooth rows, to a relative
cost change of 1e-4: these solves only rank), the natural sides (away from each centre)
first; a combination is skipped when a lower bound (the cost of one cluster alone on a
flipped side: a relaxation, solved only when it could prune) exceeds the best cost found.
The cheapest few are then solved on the exact rows of the requested grid from their coarse
solutions, and the cheapest feasible roll-out wins. The sides passed are reported relative
to the reference's direction of travel.

Reference: "Event-Triggered Optimal Control with Safety Guarantees for Obstacle-Avoidant
Navigation of Nonholonomic Robots", Section IV.A, eq. (6)-(10) and Lemma 1.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from typing import Mapping, Sequence

import numpy as np
import numpy.typing as npt
from scipy import linalg
from scipy.linalg import lapack
from scipy.optimize import minimize

from wmr_common.unicycle import (ActuatorLimits, CircleObstacle, clearance, obstacle_array,
                                 rollout, step_exact, TimedTrajectory)

from ._blas import single_threaded_blas
from .errors import InfeasibleProblemError, PlanningError, SolverError
from .reference import Reference, SampledReference

FloatArray = npt.NDArray[np.float64]

# Below this |omega tau| the arc coefficients use their Taylor series (as wmr_common does).
_SMALL_TURN = 1e-4
_SEED_FIT_ITERATIONS = 6  # Gauss-Newton steps fitting a seed to its pushed path (at most)
# A control bound counts as violated beyond this [m/s or rad/s]; results are clipped after.
_BOUND_TOL = 1e-9
# A constraint g_kj of (9) counts as violated below this [m] when generating rows.
_ACTIVE_TOL = 1e-7
# Row buffer [m] of solves warm-started from the coarse grid's solution: the fine optimum is
# within centimetres of it, and fewer rows make each SLSQP iteration cheaper (its QP grows
# with the rows); constraint generation adds any pair that the solve still violates.
_WARM_BUFFER = 0.2
# Bounds of (6) get rows from the start where the seed comes within this of them [m/s, rad/s]
# (a bound found violated after a solve adds its row and restarts SLSQP).
_SEED_BOUND_MARGIN = 0.1
# Coarse solves only rank side combinations and seed the fine ones: they stop at this change
# of the cost relative to its scale (the seed's cost; at least 1e-6 absolute).
_COARSE_RTOL = 1e-4

LEFT = 1
RIGHT = -1
_SIDE_NAMES = {LEFT: 'left', RIGHT: 'right'}


@dataclasses.dataclass(frozen=True)
class Weights:
    """The weights of the cost (7), all > 0 (the paper's w_p, w_theta, w_v, w_omega)."""

    w_p: float = 1.0
    w_theta: float = 0.1
    w_v: float = 0.1
    w_omega: float = 0.1

    def __post_init__(self) -> None:
        for name in ('w_p', 'w_theta', 'w_v', 'w_omega'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise PlanningError(f'weight {name} must be positive and finite, got {value!r}')


@dataclasses.dataclass(frozen=True)
class PlannerOptions:
    """Solver settings (none changes the problem (7)-(10), only how it is searched).

    Attributes
    ----------
    maxiter : int
        SLSQP iterations per solve.
    ftol : float
        SLSQP's accuracy ``acc`` (on the cost and on the step in preconditioned variables).
    side_search : bool
        Try both sides of each obstacle the reference violates (else: the side away from the
        obstacle's centre only).
    max_side_combinations : int
        Enumerate all side combinations up to this many; beyond, a greedy flip search.
    side_tolerance : float
        Side combinations whose coarse cost is within this fraction of the best are solved
        on the full grid (at most ``max_refined`` of them).
    max_refined : int
        Most side combinations solved on the full grid.
    coarse_nodes : int or None
        Intervals of the coarse grid of the side search; None chooses from the geometry
        (about half an inflated radius of travel per interval); 0 disables the coarse grid.
    constraint_buffer : float
        Pairs (interval, obstacle) get a row of (9) when the seed path comes within this
        distance of the inflated obstacle [m].
    clearance_tolerance : float
        Largest violation of (9) accepted in the result [m].
    max_rounds : int
        Constraint-generation rounds per solve.
    seed_inflation : float
        Seeds go round the inflated discs at ``(1 + seed_inflation) rho``.
    between : {'exact', 'samples'}
        How (9) is imposed between nodes: 'exact' (default) one row per interval, its exact
        minimum distance along the arc (C^1, no conservatism); 'samples' two smooth rows per
        interval (midpoint and end) against a radius inflated so that they imply (9) for all
        t (see ``ShootingTranscription.sample_inflation``), for solvers that need smooth
        second derivatives (the IPOPT benchmark).
    two_phase : bool
        With 'exact', from a seed: converge first (loosely) on the smooth 'samples' rows,
        then on the exact ones; the result is the same optimum, reached in fewer iterations.
        (Solves warm-started from the coarse grid's solution take the exact rows directly.)
    """

    maxiter: int = 200
    ftol: float = 1e-9
    side_search: bool = True
    max_side_combinations: int = 16
    side_tolerance: float = 0.05
    max_refined: int = 3
    coarse_nodes: int | None = None
    constraint_buffer: float = 0.5
    clearance_tolerance: float = 1e-3
    max_rounds: int = 6
    seed_inflation: float = 0.15
    between: str = 'exact'
    two_phase: bool = True

    def __post_init__(self) -> None:
        for name in ('maxiter', 'max_side_combinations', 'max_refined', 'max_rounds'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise PlanningError(f'option {name} must be a positive integer, got {value!r}')
        for name in ('ftol', 'constraint_buffer', 'clearance_tolerance'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise PlanningError(f'option {name} must be positive, got {value!r}')
        for name in ('side_tolerance', 'seed_inflation'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise PlanningError(f'option {name} must be non-negative, got {value!r}')
        if self.between not in ('exact', 'samples'):
            raise PlanningError(f"option between must be 'exact' or 'samples', "
                                f'got {self.between!r}')
        if self.coarse_nodes is not None and (isinstance(self.coarse_nodes, bool)
                                              or not isinstance(self.coarse_nodes, int)
                                              or self.coarse_nodes < 0):
            raise PlanningError('option coarse_nodes must be None or an integer >= 0, '
                                f'got {self.coarse_nodes!r}')


@dataclasses.dataclass(frozen=True)
class PlanningProblem:
    """Problem (7)-(10) on a uniform grid of N intervals.

    Build with :meth:`create` (which validates the input); ``grid`` is the reference sampled
    on the planner's grid and ``source`` the continuous reference (for coarser grids).

    Attributes
    ----------
    source : Reference
    grid : TimedTrajectory
        Reference states (N + 1, 3) and controls (N, 2) on ``t_k = k T / N``.
    obstacles : ndarray, shape (M, 3)
        Rows ``[x_o, y_o, R]`` [m].
    robot_radius : float
        r [m].
    margin : float
        epsilon [m].
    weights : Weights
    limits : ActuatorLimits
        The box U_c of eq. (6).
    initial_state : ndarray, shape (3,)
        zeta(0) of eq. (10); its heading shifted by a multiple of 2 pi to the one nearest
        theta_d(0).
    """

    source: Reference
    grid: TimedTrajectory
    obstacles: FloatArray
    robot_radius: float
    margin: float
    weights: Weights
    limits: ActuatorLimits
    initial_state: FloatArray

    @classmethod
    def create(cls, reference: Reference | TimedTrajectory,
               obstacles: Sequence[CircleObstacle] | npt.ArrayLike = (), *,
               nodes: int | None = 100, step: float | None = None,
               horizon: float | None = None, robot_radius: float = 0.2,
               margin: float = 0.1, weights: Weights | None = None,
               limits: ActuatorLimits | None = None,
               initial_state: npt.ArrayLike | None = None) -> 'PlanningProblem':
        """Validate the input and sample the reference on the grid.

        Parameters
        ----------
        reference : Reference or TimedTrajectory
            The reference zeta_d, u_ss; a TimedTrajectory is taken as samples (its states
            and the controls of each interval) and resampled on the grid.
        obstacles : sequence of CircleObstacle, or array_like of shape (M, 3)
            Obstacles of (9), rows ``[x_o, y_o, R]`` [m].
        nodes : int, optional
            Number N of intervals (>= 2); ignored when ``step`` is given.
        step : float, optional
            Grid step [s] (> 0); N = round(T / step).
        horizon : float, optional
            T [s] (> 0); the reference's duration by default.
        robot_radius, margin : float
            r > 0 and epsilon >= 0 of (9) [m].
        weights : Weights, optional
        limits : ActuatorLimits, optional
        initial_state : array_like, shape (3,), optional
            zeta(0) [m, m, rad]; the reference's start by default.

        Raises
        ------
        PlanningError
            For a non-positive radius, weight, horizon, step or node count.
        InfeasibleProblemError
            When the start is inside an inflated obstacle or the bounds of (6) exclude the
            reference's speed or turn rate.
        """
        if isinstance(reference, TimedTrajectory):
            reference = _trajectory_reference(reference)
        if not isinstance(reference, Reference):
            raise PlanningError(f'reference must be a Reference, got {type(reference)!r}')
        weights = Weights() if weights is None else weights
        limits = ActuatorLimits() if limits is None else limits
        horizon = reference.duration if horizon is None else horizon
        if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0):
            raise PlanningError(f'horizon must be positive, got {horizon!r}')
        if step is not None:
            if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0.0):
                raise PlanningError(f'step must be positive, got {step!r}')
            nodes = max(1, int(round(horizon / step)))
        if (isinstance(nodes, bool) or not isinstance(nodes, (int, np.integer))
                or nodes < 2):
            raise PlanningError(f'nodes must be an integer >= 2, got {nodes!r}')
        if not (isinstance(robot_radius, (int, float)) and math.isfinite(robot_radius)
                and robot_radius > 0.0):
            raise PlanningError(f'robot_radius must be positive, got {robot_radius!r}')
        if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 0.0):
            raise PlanningError(f'margin must be non-negative, got {margin!r}')
        obs = _as_obstacle_array(obstacles)
        grid = reference.on_grid(int(nodes), float(horizon))
        if initial_state is None:
            state0 = grid.states[0].copy()
        else:
            state0 = np.asarray(initial_state, dtype=float).ravel()
            if state0.shape != (3,) or not np.all(np.isfinite(state0)):
                raise PlanningError(f'initial_state must be 3 finite values [x, y, theta], '
                                    f'got {initial_state!r}')
            state0 = state0.copy()
        # Eq. (7) compares unwrapped headings: take the start heading nearest theta_d(0).
        state0[2] += 2.0 * math.pi * round((grid.states[0, 2] - state0[2]) / (2.0 * math.pi))
        problem = cls(reference, grid, obs, float(robot_radius), float(margin), weights,
                      limits, state0)
        problem._check_feasible()
        return problem

    @property
    def nodes(self) -> int:
        """Number N of intervals."""
        return self.grid.t.size - 1

    @property
    def horizon(self) -> float:
        """T [s]."""
        return self.grid.duration

    @property
    def dt(self) -> float:
        """Grid step T / N [s]."""
        return self.horizon / self.nodes

    @property
    def inflation(self) -> float:
        """``r + epsilon`` [m]: what (9) adds to each obstacle radius."""
        return self.robot_radius + self.margin

    @property
    def rho(self) -> FloatArray:
        """Inflated radii ``R_j + r + epsilon`` of (9), shape (M,) [m]."""
        return self.obstacles[:, 2] + self.inflation

    def regrid(self, nodes: int) -> 'PlanningProblem':
        """Return the same problem on a grid of ``nodes`` intervals over the same horizon."""
        grid = self.source.on_grid(int(nodes), self.horizon)
        return dataclasses.replace(self, grid=grid)

    def _check_feasible(self) -> None:
        if self.obstacles.shape[0]:
            start_clearance = (np.hypot(self.initial_state[0] - self.obstacles[:, 0],
                                        self.initial_state[1] - self.obstacles[:, 1])
                               - self.rho)
            j = int(np.argmin(start_clearance))
            if start_clearance[j] < 0.0:
                x, y, radius = self.obstacles[j]
                raise InfeasibleProblemError(
                    f'the initial position ({self.initial_state[0]:.3f}, '
                    f'{self.initial_state[1]:.3f}) is inside obstacle {j} at ({x:.3f}, {y:.3f}) '
                    f'inflated to R + r + epsilon = {self.rho[j]:.3f} m (clearance '
                    f'{start_clearance[j]:.3f} m): eq. (9) fails at t = 0')
        lim = self.limits
        v_d, omega_d = self.grid.controls[:, 0], self.grid.controls[:, 1]
        tol = 1e-9
        bad = np.flatnonzero((v_d < lim.v_min - tol) | (v_d > lim.v_max + tol))
        if bad.size:
            k = int(bad[0])
            raise InfeasibleProblemError(
                f'the bounds [v_min, v_max] = [{lim.v_min}, {lim.v_max}] m/s of eq. (6) exclude '
                f'the reference speed v_d = {v_d[k]:.4g} m/s at t = {self.grid.t[k]:.3f} s')
        if self.source.omega_is_rate:
            bad = np.flatnonzero((omega_d < lim.omega_min - tol) | (omega_d > lim.omega_max + tol))
            if bad.size:
                k = int(bad[0])
                raise InfeasibleProblemError(
                    f'the bounds [omega_min, omega_max] = [{lim.omega_min}, {lim.omega_max}] '
                    f'rad/s of eq. (6) exclude the reference turn rate omega_d = '
                    f'{omega_d[k]:.4g} rad/s at t = {self.grid.t[k]:.3f} s')


def _as_obstacle_array(obstacles: Sequence[CircleObstacle] | npt.ArrayLike) -> FloatArray:
    if isinstance(obstacles, np.ndarray):
        obs = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    else:
        items = list(obstacles)
        if all(isinstance(o, CircleObstacle) for o in items):
            obs = obstacle_array(items)
        else:
            obs = np.asarray(items, dtype=float).reshape(-1, 3)
    for j, (x, y, radius) in enumerate(obs):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PlanningError(f'obstacle {j}: centre must be finite, got ({x}, {y})')
        if not (math.isfinite(radius) and radius > 0.0):
            raise PlanningError(f'obstacle {j}: radius must be positive, got {radius}')
    return obs.copy()


def _trajectory_reference(traj: TimedTrajectory) -> SampledReference:
    speeds = np.concatenate([traj.controls[:, 0], traj.controls[-1:, 0]])
    return SampledReference(traj.t, traj.states[:, :2], traj.states[:, 2], speeds)


def _arc_terms(phi: FloatArray, derivatives: bool = True) -> tuple[FloatArray, ...]:
    """Return ``A = sin(phi)/phi``, ``B = (1 - cos(phi))/phi``, their phi-derivatives, sin, cos.

    These are the coefficients of the exact arc of eq. (8) (``wmr_common.unicycle.step_exact``)
    and what its sensitivities need. With ``h = phi / 2`` and ``S = sin(h) / h`` (1 at 0),
    ``A = S cos(h)`` and ``B = S sin(h)``: no cancellation and no branch near phi = 0;
    the derivatives use their Taylor series there. Returns ``(A, B, A', B', sin(phi),
    cos(phi))``, or ``(A, B, sin(phi), cos(phi))`` without the derivatives.
    """
    phi = np.asarray(phi, dtype=float)
    h = 0.5 * phi
    sin_h, cos_h = np.sin(h), np.cos(h)
    sinc = np.divide(sin_h, h, out=np.ones_like(h), where=h != 0.0)
    a = sinc * cos_h
    b = sinc * sin_h
    sin = 2.0 * sin_h * cos_h
    cos = 1.0 - 2.0 * sin_h * sin_h
    if not derivatives:
        return a, b, sin, cos
    return (a, b) + _arc_derivatives(phi, a, b, sin, cos) + (sin, cos)


def _arc_derivatives(phi: FloatArray, a: FloatArray, b: FloatArray, sin: FloatArray,
                     cos: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``A'(phi) = (cos - A) / phi`` and ``B'(phi) = (sin - B) / phi`` (series near 0)."""
    small = np.abs(phi) < _SMALL_TURN
    if not small.any():
        return (cos - a) / phi, (sin - b) / phi
    s = np.where(small, 1.0, phi)
    p2 = phi * phi
    return (np.where(small, -phi / 3.0 + phi * p2 / 30.0, (cos - a) / s),
            np.where(small, 0.5 - p2 / 8.0 + p2 * p2 / 144.0, (sin - b) / s))


class _Arcs:
    """The exact roll-out of controls ``u`` (eq. 8 from 10) and the arc terms it shares.

    One object per evaluation point: the states, ``cos``/``sin`` of the node headings and
    the sensitivities of every interval (computed when first needed: line-search points
    need the cost and rows only) are reused by the cost, its gradient, the rows of (9) and
    their Jacobian. The states equal ``wmr_common.unicycle.rollout`` to round-off.
    """

    def __init__(self, tr: 'ShootingTranscription', u: FloatArray) -> None:
        self.u = u
        self.v, self.w = u[:, 0], u[:, 1]
        self.dt = dt = tr.dt
        self.phi = self.w * dt
        states = np.empty((tr.N + 1, 3))
        states[0] = tr.state0
        states[1:, 2] = tr.state0[2] + np.cumsum(self.phi)
        self._terms = _arc_terms(self.phi, derivatives=False)
        a, b = self._terms[:2]
        self.cos, self.sin = c, s = np.cos(states[:-1, 2]), np.sin(states[:-1, 2])
        dist = self.v * dt
        states[1:, 0] = states[0, 0] + np.cumsum(dist * (c * a - s * b))
        states[1:, 1] = states[0, 1] + np.cumsum(dist * (s * a + c * b))
        self.states = states
        self._sens: tuple[FloatArray, FloatArray] | None = None
        self._half: tuple[FloatArray, ...] | None = None
        self._cols: FloatArray | None = None

    def sensitivities(self) -> tuple[FloatArray, FloatArray]:
        """``dDelta_k/dv_k`` and ``dDelta_k/domega_k`` of every interval, (N, 2) each."""
        if self._sens is None:
            a, b = self._terms[:2]
            da, db = _arc_derivatives(self.phi, *self._terms)
            c, s, dt = self.cos, self.sin, self.dt
            vdt2 = self.v * dt * dt
            d_v = np.empty((c.size, 2))
            d_w = np.empty((c.size, 2))
            d_v[:, 0] = dt * (c * a - s * b)
            d_v[:, 1] = dt * (s * a + c * b)
            d_w[:, 0] = vdt2 * (c * da - s * db)
            d_w[:, 1] = vdt2 * (s * da + c * db)
            self._sens = d_v, d_w
        return self._sens

    def half(self, derivatives: bool = False) -> tuple[FloatArray, ...]:
        """Arc terms ``(A, B)`` at ``tau = dt / 2`` of every interval (with ``A', B'``)."""
        if self._half is None:
            self._half = _arc_terms(0.5 * self.phi, derivatives=False)
            self._half_d: tuple[FloatArray, FloatArray] | None = None
        if not derivatives:
            return self._half[:2]
        if self._half_d is None:
            self._half_d = _arc_derivatives(0.5 * self.phi, *self._half)
        return self._half[:2] + self._half_d

    def columns(self) -> FloatArray:
        """``F`` (2, 2N): columns ``2i``, ``2i + 1`` are ``d_v,i``, ``d_w,i - dt J p_{i+1}``.

        For a point q after interval i, ``dq/du_i = F[:, col] + [0, dt J q]`` (see
        :meth:`ShootingTranscription.obstacle_jacobian`).
        """
        if self._cols is None:
            d_v, d_w = self.sensitivities()
            p_next = self.states[1:, :2]
            cols = np.empty((2, 2 * d_v.shape[0]))
            cols[:, 0::2] = d_v.T
            cols[0, 1::2] = d_w[:, 0] + self.dt * p_next[:, 1]
            cols[1, 1::2] = d_w[:, 1] - self.dt * p_next[:, 0]
            self._cols = cols
        return self._cols


class ShootingTranscription:
    """Condensed single-shooting transcription of (7)-(10) on the problem's grid.

    Decision variables: the controls ``u``, shape (N, 2), held on each interval; states are
    the exact roll-out from ``zeta(0)`` (eq. 8, 10). Cost (7) by the trapezoid rule for the
    state terms and exactly for the piecewise-constant control terms::

        J = sum_k c_k [w_p |p_k - p_dk|^2 + w_theta (theta_k - theta_dk)^2]
            + dt sum_k [w_v (v_k - v_dk)^2 + w_omega (omega_k - omega_dk)^2]

    with ``c_k = dt`` (``dt / 2`` at both ends). Obstacle rows of (9) are ``g_kj`` of the
    module docstring, in metres.
    """

    def __init__(self, problem: PlanningProblem,
                 reference_states: FloatArray | None = None,
                 reference_controls: FloatArray | None = None) -> None:
        self.problem = problem
        self.N = problem.nodes
        self.dt = problem.dt
        self.state0 = problem.initial_state
        self.ref_states = problem.grid.states if reference_states is None else reference_states
        self.ref_controls = (problem.grid.controls if reference_controls is None
                             else reference_controls)
        w = problem.weights
        c = np.full(self.N + 1, self.dt)
        c[0] = c[-1] = 0.5 * self.dt
        self.c_p = w.w_p * c
        self.c_theta = w.w_theta * c
        self.c_u = self.dt * np.array([w.w_v, w.w_omega])
        self.obstacles = problem.obstacles
        self.rho = problem.rho
        self._c_flat = np.tile(self.c_u, self.N)
        self._interval = np.repeat(np.arange(self.N), 2)  # interval of each flat control
        self._omega_col = np.tile([0.0, 1.0], self.N)      # 1 on the omega columns
        self._inflation: FloatArray | None = None

    def with_reference(self, states: FloatArray, controls: FloatArray) -> 'ShootingTranscription':
        """Return the same transcription tracking other targets (used to fit seeds)."""
        return ShootingTranscription(self.problem, states, controls)

    # -- the roll-out and its sensitivities -------------------------------------------------

    def rollout(self, u: FloatArray) -> FloatArray:
        """States at the nodes, shape (N + 1, 3): the exact roll-out of eq. (8) from (10)."""
        return rollout(self.state0, u, self.dt)

    def arcs(self, u: FloatArray) -> _Arcs:
        """Roll ``u`` out, keeping the arc terms its derivatives share (see :class:`_Arcs`)."""
        return _Arcs(self, np.asarray(u, dtype=float).reshape(-1, 2))

    def arc_sensitivities(self, u: FloatArray, states: FloatArray,
                          k: npt.ArrayLike | None = None,
                          tau: npt.ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
        """Differentiate the displacement ``Delta(tau)`` on intervals ``k`` in (v_k, omega_k).

        ``Delta = v tau R(theta_k) [A(omega tau), B(omega tau)]`` (the arc of eq. 8), so
        ``dDelta/dv = tau R(theta_k) [A, B]`` and ``dDelta/domega = v tau^2 R(theta_k) [A', B']``.

        Returns
        -------
        d_v, d_w : ndarray, shape (len(k), 2)
        """
        k = np.arange(self.N) if k is None else np.asarray(k)
        tau = np.full(k.shape, self.dt) if tau is None else np.asarray(tau, dtype=float)
        theta = states[k, 2]
        return _displacement_sensitivities(np.cos(theta), np.sin(theta), u[k, 0],
                                           u[k, 1] * tau, tau)

    # -- cost (7) -----------------------------------------------------------------------------

    def objective(self, u: FloatArray, states: FloatArray | None = None) -> float:
        """Cost J of (7) (discretised as in the class docstring)."""
        states = self.rollout(u) if states is None else states
        e = states - self.ref_states
        eu = u - self.ref_controls
        return float(self.c_p @ (e[:, 0] ** 2 + e[:, 1] ** 2) + self.c_theta @ (e[:, 2] ** 2)
                     + np.sum(eu * eu * self.c_u))

    def objective_gradient(self, u: FloatArray, states: FloatArray | None = None,
                           sens: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
        """dJ/du, shape (N, 2), in O(N) by suffix sums over the sensitivities (an adjoint).

        ``sens`` may pass :meth:`arc_sensitivities` of all intervals if already computed.
        """
        states = self.rollout(u) if states is None else states
        d_v, d_w = self.arc_sensitivities(u, states) if sens is None else sens
        e = states - self.ref_states
        # Suffix sums over the nodes k > i of g_p,k = 2 c_p,k e_k, of g_p,k . J p_k and of
        # the heading terms, all in one cumulative sum.
        terms = np.empty((self.N, 4))
        terms[:, :2] = (2.0 * self.c_p[1:, None]) * e[1:, :2]
        p_next = states[1:, :2]
        terms[:, 2] = terms[:, 1] * p_next[:, 0] - terms[:, 0] * p_next[:, 1]
        terms[:, 3] = (2.0 * self.c_theta[1:]) * e[1:, 2]
        tail = np.cumsum(terms[::-1], axis=0)[::-1]
        s_x, s_y = tail[:, 0], tail[:, 1]
        grad = 2.0 * self.c_u * (u - self.ref_controls)
        grad[:, 0] += s_x * d_v[:, 0] + s_y * d_v[:, 1]
        grad[:, 1] += (s_x * d_w[:, 0] + s_y * d_w[:, 1]
                       + self.dt * (tail[:, 2] - s_y * p_next[:, 0] + s_x * p_next[:, 1]
                                    + tail[:, 3]))
        return grad

    def gauss_newton_hessian(self, u: FloatArray, states: FloatArray | None = None,
                             sens: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
        """Gauss-Newton Hessian of (7) in the flattened controls, shape (2N, 2N).

        ``H = 2 sum_k [c_p,k S_k^T S_k + c_theta,k T_k^T T_k] + 2 diag(c_u)`` with ``S_k`` the
        position and ``T_k`` the heading sensitivities of node k; positive definite because
        the control weights are. Column c (interval i) of ``S_k`` is ``a_c + beta_c dt J p_k``
        for i < k (``a_c`` as in :meth:`_Arcs.columns`, positions relative to ``p_0``;
        ``beta_c`` 1 on omega columns), so
        with suffix sums over k > m of ``c_p,k``, ``c_p,k p_k`` and ``c_p,k |p_k|^2 +
        c_theta,k`` the block of columns c, d is ``K_cd = r_c . a_d + beta_d s_c`` for
        ``i_c >= i_d`` (m = i_c): a rank-3 product, O(N^2) instead of O(N^3).
        """
        states = self.rollout(u) if states is None else states
        n, dt = self.N, self.dt
        d_v, d_w = self.arc_sensitivities(u, states) if sens is None else sens
        p = states[:, :2] - states[0, :2]  # only differences of positions enter S_k
        a = np.empty((2 * n, 2))
        a[0::2] = d_v
        a[1::2, 0] = d_w[:, 0] + dt * p[1:, 1]
        a[1::2, 1] = d_w[:, 1] - dt * p[1:, 0]
        w = self.c_p[1:]
        sums = np.empty((n, 4))
        sums[:, 0] = w
        sums[:, 1:3] = w[:, None] * p[1:]
        sums[:, 3] = w * (p[1:, 0] ** 2 + p[1:, 1] ** 2) + self.c_theta[1:]
        tail = np.cumsum(sums[::-1], axis=0)[::-1][self._interval]  # sums over k > i_c
        beta = self._omega_col
        q = np.column_stack([-tail[:, 2], tail[:, 1]])  # J sum c_p,k p_k
        left = np.empty((2 * n, 3))
        left[:, :2] = tail[:, :1] * a + (dt * beta)[:, None] * q
        left[:, 2] = dt * (np.sum(a * q, axis=1) + dt * beta * tail[:, 3])
        right = np.empty((3, 2 * n))
        right[:2] = a.T
        right[2] = beta
        k_mat = left @ right
        ic = self._interval
        hess = np.where(ic[:, None] >= ic[None, :], k_mat, k_mat.T)
        hess *= 2.0
        hess[np.diag_indices(2 * n)] += 2.0 * self._c_flat
        return hess

    # -- obstacle constraint (9), between nodes too --------------------------------------------

    def interval_minimum(self, u: FloatArray, states: FloatArray, k: npt.ArrayLike,
                         j: npt.ArrayLike, tau0: FloatArray | None = None
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Closest point to obstacle ``j`` on the arc of interval ``k`` (arrays of pairs).

        ``f(tau) = |q(tau) - o_j|^2`` along the exact arc ``q(tau) = p_k + v tau R(theta_k)
        [A(omega tau), B(omega tau)]`` (eq. 8) of the interval: three safeguarded Newton
        steps (only where ``f'' > 0``) from the chord projection (or two from ``tau0``, a
        nearby minimiser such as the previous iterate's), then compared with both nodes.

        Returns
        -------
        tau : ndarray, shape (m,)
            Minimiser in ``[0, dt]`` [s].
        q : ndarray, shape (m, 2)
            Closest point [m].
        g : ndarray, shape (m,)
            ``(|q - o_j|^2 - rho_j^2) / (2 rho_j)`` [m]: the row of (9), >= 0 when clear.
        """
        k = np.asarray(k, dtype=np.intp)
        j = np.asarray(j, dtype=np.intp)
        th = states[k, 2]
        return self._closest(states, k, np.cos(th), np.sin(th), u[k, 0], u[k, 1], j, tau0)

    def _closest(self, states: FloatArray, k: FloatArray, c0: FloatArray, s0: FloatArray,
                 v: FloatArray, w: FloatArray, j: FloatArray, tau0: FloatArray | None
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`interval_minimum` given the headings' cos/sin and the controls per pair."""
        dt = self.dt
        x0, y0 = states[k, 0], states[k, 1]
        x1, y1 = states[k + 1, 0], states[k + 1, 1]
        ox, oy = self.obstacles[j, 0], self.obstacles[j, 1]
        if tau0 is None:
            cx, cy = x1 - x0, y1 - y0
            cc = cx * cx + cy * cy
            moving = cc > 1e-24
            proj = ((ox - x0) * cx + (oy - y0) * cy) / np.where(moving, cc, 1.0)
            tau = dt * np.clip(np.where(moving, proj, 0.0), 0.0, 1.0)
        else:
            tau = np.clip(tau0, 0.0, dt)
        for step in range(4 if tau0 is None else 3):
            a, b, sin, cos = _arc_terms(w * tau, derivatives=False)
            vt = v * tau
            qx = x0 + vt * (c0 * a - s0 * b)
            qy = y0 + vt * (s0 * a + c0 * b)
            if step == (3 if tau0 is None else 2):
                break
            rx, ry = qx - ox, qy - oy
            c = c0 * cos - s0 * sin  # heading at tau
            s = s0 * cos + c0 * sin
            f1 = v * (rx * c + ry * s)
            f2 = v * v + v * w * (ry * c - rx * s)
            tau = np.clip(tau - f1 / np.where(f2 > 1e-12, f2, np.inf), 0.0, dt)
        f = (qx - ox) ** 2 + (qy - oy) ** 2
        f0 = (x0 - ox) ** 2 + (y0 - oy) ** 2
        f1 = (x1 - ox) ** 2 + (y1 - oy) ** 2
        at0 = f0 < f
        tau = np.where(at0, 0.0, tau)
        qx, qy, f = np.where(at0, x0, qx), np.where(at0, y0, qy), np.minimum(f, f0)
        at1 = f1 < f
        tau = np.where(at1, dt, tau)
        qx, qy, f = np.where(at1, x1, qx), np.where(at1, y1, qy), np.minimum(f, f1)
        rho = self.rho[j]
        return tau, np.column_stack([qx, qy]), (f - rho * rho) / (2.0 * rho)

    def all_clearances(self, u: FloatArray, states: FloatArray,
                       screen: float | None = None) -> FloatArray:
        """``g_kj`` of (9) (exact interval minima) for every interval and obstacle, (N, M) [m].

        With ``screen``, a pair whose arc cannot come within it (every point of an arc is
        within half its length ``|v| dt / 2`` of a node) gets that lower bound, >= ``screen``,
        instead of its exact minimum: enough to select rows below a threshold or to check
        (9), at a fraction of the Newton steps.
        """
        m = self.obstacles.shape[0]
        if m == 0:
            return np.full((self.N, 0), np.inf)
        if screen is None:
            k, j = np.meshgrid(np.arange(self.N), np.arange(m), indexing='ij')
            return self.interval_minimum(u, states, k.ravel(), j.ravel())[2].reshape(self.N, m)
        p = states[:, :2]
        d_node = np.hypot(p[:, None, 0] - self.obstacles[:, 0],
                          p[:, None, 1] - self.obstacles[:, 1])
        d_low = np.maximum(np.minimum(d_node[:-1], d_node[1:])
                           - (0.5 * self.dt) * np.abs(u[:, :1]), 0.0)
        g = (d_low * d_low - self.rho * self.rho) / (2.0 * self.rho)
        k, j = np.nonzero(g < screen)
        if k.size:
            g[k, j] = self.interval_minimum(u, states, k, j)[2]
        return g

    def sample_inflation(self) -> FloatArray:
        """Inflation delta_j of the 'samples' rows that makes them imply (9) for all t, (M,).

        Rows at the midpoint and the end of each interval cut it into sub-arcs of time
        ``h = dt / 2``, chord ``c <= |v|_max h`` and sagitta ``s <= c |omega|_max h / 8``.
        With both ends at least ``rho + delta`` from the centre, every chord point is at
        least ``sqrt((rho + delta)^2 - c^2 / 4)`` away and the arc within ``s`` of its chord,
        so ``delta = sqrt((rho + s)^2 + c^2 / 4) - rho`` keeps the whole arc outside rho.
        """
        if self._inflation is None:
            lim = self.problem.limits
            h = 0.5 * self.dt
            chord = max(abs(lim.v_min), abs(lim.v_max)) * h
            sag = chord * min(max(abs(lim.omega_min), abs(lim.omega_max)) * h, math.pi) / 8.0
            self._inflation = np.sqrt((self.rho + sag) ** 2 + 0.25 * chord * chord) - self.rho
        return self._inflation

    def constraint_rows(self, u: FloatArray, states: FloatArray, k: FloatArray, j: FloatArray,
                        between: str = 'exact', tau0: FloatArray | None = None
                        ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Rows of (9) for the pairs ``(k, j)`` and where they are taken.

        ``between='exact'``: one row per pair, the interval minimum (:meth:`interval_minimum`).
        ``between='samples'``: two rows per pair, at ``tau = dt / 2`` and ``tau = dt``, against
        ``rho_j + delta_j`` (:meth:`sample_inflation`); smooth, for solvers that need it.

        Returns
        -------
        k, j, tau, q, g : ndarrays, shape (r,), (r,), (r,), (r, 2), (r,)
        """
        if between == 'exact':
            tau, q, g = self.interval_minimum(u, states, k, j, tau0)
            return k, j, tau, q, g
        if between != 'samples':
            raise PlanningError(f"between must be 'exact' or 'samples', got {between!r}")
        k = np.concatenate([k, k])
        j = np.concatenate([j, j])
        tau = np.concatenate([np.full(k.size // 2, 0.5 * self.dt), np.full(k.size // 2, self.dt)])
        q = step_exact(states[k], u[k, 0], u[k, 1], tau)[:, :2]
        rho = self.rho[j] + self.sample_inflation()[j]
        g = (np.sum((q - self.obstacles[j, :2]) ** 2, axis=1) - rho * rho) / (2.0 * rho)
        return k, j, tau, q, g

    def obstacle_constraints(self, u: FloatArray, states: FloatArray, k: npt.ArrayLike,
                             j: npt.ArrayLike, between: str = 'exact') -> FloatArray:
        """Rows ``g >= 0`` of (9) for the pairs ``(k, j)`` [m]; see :meth:`constraint_rows`."""
        k = np.asarray(k, dtype=np.intp)
        j = np.asarray(j, dtype=np.intp)
        return self.constraint_rows(u, states, k, j, between)[4]

    def obstacle_jacobian(self, u: FloatArray, states: FloatArray, k: npt.ArrayLike,
                          j: npt.ArrayLike, between: str = 'exact',
                          rows: tuple | None = None,
                          sens: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
        """d(rows)/du, shape (r, N, 2), at the points of :meth:`constraint_rows`.

        The point's time ``tau`` in its interval is held fixed (for 'exact', the envelope
        theorem at the minimiser). With ``q`` the point and ``w = (q - o_j) / rho``:
        ``dg/dv_i = w . d_v,i`` and ``dg/domega_i = w . (d_w,i + dt J (q - p_{i+1}))`` for
        i < k, the arc terms at ``tau`` for i = k, zero for i > k (causality).
        """
        if rows is None:
            rows = self.constraint_rows(u, states, np.asarray(k, dtype=np.intp),
                                        np.asarray(j, dtype=np.intp), between)
        k, j, tau, q, _ = rows
        rho = self.rho[j] if between == 'exact' else self.rho[j] + self.sample_inflation()[j]
        wv = (q - self.obstacles[j, :2]) / rho[:, None]
        arcs = self.arcs(u)
        if sens is not None:
            arcs._sens = sens
        before = self._interval[None, :] < k[:, None]
        theta = states[k, 2]
        dv_k, dw_k = _displacement_sensitivities(np.cos(theta), np.sin(theta), u[k, 0],
                                                 u[k, 1] * tau, tau)
        return _row_jacobian(arcs, wv, q, k, before, dv_k, dw_k).reshape(k.size, self.N, 2)


def _displacement_sensitivities(c: FloatArray, s: FloatArray, v: FloatArray, phi: FloatArray,
                                tau: FloatArray, terms: tuple | None = None
                                ) -> tuple[FloatArray, FloatArray]:
    """``tau R(theta) [A, B]`` and ``v tau^2 R(theta) [A', B']`` (arc of eq. 8), (r, 2) each.

    ``c, s`` are cos/sin of the interval's start heading, ``phi = omega tau``; ``terms`` may
    pass ``_arc_terms(phi)`` if already known.
    """
    a, b, da, db = (_arc_terms(phi) if terms is None else terms)[:4]
    vt2 = v * tau * tau
    d_v = np.empty((c.size, 2))
    d_w = np.empty((c.size, 2))
    d_v[:, 0] = tau * (c * a - s * b)
    d_v[:, 1] = tau * (s * a + c * b)
    d_w[:, 0] = vt2 * (c * da - s * db)
    d_w[:, 1] = vt2 * (s * da + c * db)
    return d_v, d_w


def _row_jacobian(arcs: _Arcs, wv: FloatArray, q: FloatArray, k: FloatArray,
                  before: FloatArray, dv_k: FloatArray, dw_k: FloatArray) -> FloatArray:
    """Rows ``dg/du`` (r, 2N) of points ``q`` on intervals ``k``, ``wv = dg/dq``.

    ``wv @ F`` (:meth:`_Arcs.columns`) plus ``dt wv . J q`` on the omega columns, masked to
    the intervals before k (``before``, boolean (r, 2N)); the point's own interval from its
    arc sensitivities ``dv_k, dw_k``.
    """
    jac = wv @ arcs.columns()
    jac[:, 1::2] += (arcs.dt * (wv[:, 1] * q[:, 0] - wv[:, 0] * q[:, 1]))[:, None]
    jac *= before
    idx = np.arange(k.size)
    jac[idx, 2 * k] = wv[:, 0] * dv_k[:, 0] + wv[:, 1] * dv_k[:, 1]
    jac[idx, 2 * k + 1] = wv[:, 0] * dw_k[:, 0] + wv[:, 1] * dw_k[:, 1]
    return jac


@dataclasses.dataclass(frozen=True)
class SideCandidate:
    """One side combination tried by the side search.

    Attributes
    ----------
    sides : tuple of int
        Per obstacle: +1 (left of the reference's direction), -1 (right) or 0 (not decided
        by the search: the reference does not violate it).
    lower_bound : float
        Largest cost of the single-cluster relaxations solved for these sides (0 when none
        was needed, nan if not used); a combination whose bound exceeds the best cost found
        is not solved.
    coarse_cost : float
        Cost on the coarse grid (inf when that solve failed; nan when not solved there).
    cost : float
        Cost on the requested grid (nan when not refined, inf when that solve failed).
    """

    sides: tuple[int, ...]
    lower_bound: float
    coarse_cost: float
    cost: float


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """The planner's output: the roll-out of the optimal controls (Lemma 1) and its figures.

    Attributes
    ----------
    trajectory : TimedTrajectory
        zeta'_d and u*_ss: the exact roll-out (eq. 8) of the optimal controls from (10),
        controls clipped into U_c (eq. 6).
    reference : TimedTrajectory
        zeta_d and u_ss on the same grid (headings unwrapped).
    cost : float
        J of (7) for ``trajectory``.
    success : bool
        The roll-out satisfies (9) (to ``clearance_tolerance``) and (6).
    converged : bool
        SLSQP reported convergence (exit mode 0).
    status : str
        SLSQP's message for the chosen solve.
    iterations : int
        SLSQP iterations of the chosen solve (all constraint-generation rounds).
    total_iterations : int
        SLSQP iterations of every solve, side search included.
    solve_time : float
        Wall time of the whole plan, side search included [s].
    final_solve_time : float
        Wall time of the chosen candidate's solve on the requested grid [s].
    min_clearance : float
        Smallest ``|p(t) - o_j| - rho_j`` over all t (exact per-interval minimum, checked on
        a dense resampling) [m]; >= 0 means (9) holds everywhere.
    max_rollout_gap : float
        Largest position gap between the optimiser's nodes and the published roll-out [m].
    sides : tuple of str
        Per obstacle, 'left' or 'right' of the reference's direction where the reference
        passes closest to it.
    candidates : tuple of SideCandidate
        What the side search tried.
    active_constraints : int
        Rows of (9) and of (6) in the final solve.
    """

    trajectory: TimedTrajectory
    reference: TimedTrajectory
    cost: float
    success: bool
    converged: bool
    status: str
    iterations: int
    total_iterations: int
    solve_time: float
    final_solve_time: float
    min_clearance: float
    max_rollout_gap: float
    sides: tuple[str, ...]
    candidates: tuple[SideCandidate, ...]
    active_constraints: int

    def summary(self) -> str:
        """Return a one-line summary: cost, solve time, minimum clearance, sides, status."""
        sides = ','.join(self.sides) if self.sides else '-'
        return (f'cost={self.cost:.6g} solve_time={self.solve_time:.3f}s '
                f'iterations={self.iterations} min_clearance={self.min_clearance:.3g}m '
                f'max_rollout_gap={self.max_rollout_gap:.2e}m sides=[{sides}] '
                f'status="{self.status}"')


@dataclasses.dataclass
class _SolveOutcome:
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

    ``u = u0 + M z`` with ``M = L^{-T}``, ``L L^T`` the Gauss-Newton Hessian at ``u0``.
    Rows of (9) per pair (k, j): with ``between='samples'`` the midpoint and end of the
    interval against ``rho_j + delta_j``; with 'exact' the interval minimum and, against the
    same ``rho_j``, the midpoint and end, which it implies (see the module docstring).
    Control bounds are rows ``s (u_i - b) >= 0`` for the selected (index, sign, bound).
    Everything derived from one ``z`` (the roll-out and its arc terms, the closest points,
    the sensitivities) is computed once and shared by ``fun``, ``cons``, ``grad`` and
    ``cons_jac``; what depends only on the rows (their intervals, obstacles, radii and the
    causality masks of their Jacobian) once per solve.
    """

    def __init__(self, tr: ShootingTranscription, u0: FloatArray, precond: FloatArray,
                 pairs: tuple[FloatArray, FloatArray], bounds: FloatArray,
                 between: str) -> None:
        self.tr = tr
        self.u0 = u0.ravel()
        self.M = precond
        k, j = pairs
        self.n_pairs = n = k.size
        self.n_exact = n if between == 'exact' else 0
        # Rows: [interval minima (exact only)], midpoints, ends.
        self.k = np.concatenate([k] * (3 if self.n_exact else 2))
        self.j = np.concatenate([j] * (3 if self.n_exact else 2))
        rho = tr.rho if self.n_exact else tr.rho + tr.sample_inflation()
        self.rho = rho[self.j]
        self.centre = tr.obstacles[self.j, :2]
        self.before = tr._interval[None, :] < self.k[:, None]
        self.b_idx = bounds[:, 0].astype(np.intp)
        self.b_sign = bounds[:, 1]
        self.b_val = bounds[:, 2]
        self.n_obs_rows = self.k.size
        self._half = np.full(n, 0.5 * tr.dt)
        self._jac = np.empty((self.rows, self.u0.size))
        self._jac[self.n_obs_rows:] = self.b_sign[:, None] * precond[self.b_idx]
        self._z: FloatArray | None = None
        self._tau: FloatArray | None = None

    @property
    def rows(self) -> int:
        return self.n_obs_rows + self.b_idx.size

    def controls(self, z: FloatArray) -> FloatArray:
        return (self.u0 + self.M @ z).reshape(-1, 2)

    def _at(self, z: FloatArray) -> _Arcs:
        if self._z is None or not np.array_equal(z, self._z):
            self._z = np.array(z, dtype=float)
            self._arcs = self.tr.arcs(self.controls(self._z))
            self._rows: tuple | None = None
        return self._arcs

    def _obstacle_rows(self) -> tuple[FloatArray, FloatArray]:
        """``(q, g)`` of every row at the current point (closest points: ``self._tau``)."""
        if self._rows is None:
            arcs, n, ne = self._arcs, self.n_pairs, self.n_exact
            k = self.k[ne:ne + n]
            q = np.empty((self.n_obs_rows, 2))
            if ne:
                # Iterates move little: the last minimisers warm-start the closest points.
                self._tau, q[:ne], _ = self.tr._closest(
                    arcs.states, k, arcs.cos[k], arcs.sin[k], arcs.v[k], arcs.w[k],
                    self.j[:ne], self._tau)
            a, b = arcs.half()[:2]
            c, s = arcs.cos[k], arcs.sin[k]
            vh = (0.5 * arcs.dt) * arcs.v[k]
            q[ne:ne + n, 0] = arcs.states[k, 0] + vh * (c * a[k] - s * b[k])
            q[ne:ne + n, 1] = arcs.states[k, 1] + vh * (s * a[k] + c * b[k])
            q[ne + n:] = arcs.states[k + 1, :2]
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
        return grad.ravel() @ self.M

    def cons(self, z: FloatArray) -> FloatArray:
        arcs = self._at(z)
        g = self._obstacle_rows()[1]
        gb = self.b_sign * (arcs.u.ravel()[self.b_idx] - self.b_val)
        return np.concatenate([g, gb])

    def cons_jac(self, z: FloatArray) -> FloatArray:
        arcs = self._at(z)
        q, _ = self._obstacle_rows()
        n, ne = self.n_pairs, self.n_exact
        k = self.k[ne:ne + n]
        wv = (q - self.centre) / self.rho[:, None]
        c, s, v = arcs.cos[k], arcs.sin[k], arcs.v[k]
        d_v, d_w = arcs.sensitivities()
        dv_h, dw_h = _displacement_sensitivities(c, s, v, None, self._half,
                                                 tuple(t[k] for t in arcs.half(True)))
        parts_v, parts_w = [dv_h, d_v[k]], [dw_h, d_w[k]]
        if ne:
            tau = self._tau
            dv_e, dw_e = _displacement_sensitivities(c, s, v, arcs.w[k] * tau, tau)
            parts_v.insert(0, dv_e)
            parts_w.insert(0, dw_e)
        jac = _row_jacobian(arcs, wv, q, self.k, self.before, np.concatenate(parts_v),
                            np.concatenate(parts_w))
        np.matmul(jac, self.M, out=self._jac[:self.n_obs_rows])
        return self._jac


def _preconditioner(tr: ShootingTranscription, u0: FloatArray) -> FloatArray:
    """``M = L^{-T}`` with ``L L^T`` the Gauss-Newton Hessian of (7) at ``u0``."""
    chol, info = lapack.dpotrf(tr.gauss_newton_hessian(u0), lower=1, clean=1)
    if info == 0:
        inv, info = lapack.dtrtri(chol, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f'Gauss-Newton Hessian not positive definite ({info})')
    return inv.T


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


def _solve(tr: ShootingTranscription, u_seed: FloatArray,
           options: PlannerOptions) -> _SolveOutcome:
    """SLSQP on the preconditioned shooting problem with constraint generation."""
    t0 = time.perf_counter()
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
        for _ in range(options.max_rounds):
            order = sorted(pairs)
            k = np.array([p[0] for p in order], dtype=np.intp)
            j = np.array([p[1] for p in order], dtype=np.intp)
            ev = _Evaluator(tr, u_base, precond, (k, j), bounds, between)
            constraints = ([{'type': 'ineq', 'fun': ev.cons, 'jac': ev.cons_jac}]
                           if ev.rows else [])
            res = minimize(ev.fun, z, jac=ev.grad, method='SLSQP', constraints=constraints,
                           options={'maxiter': options.maxiter, 'ftol': ftol})
            iterations += int(res.nit)
            status, converged = str(res.message), res.status == 0
            z = res.x
            u = ev.controls(z)
            states = tr.rollout(u)
            g_all = tr.all_clearances(u, states, screen=0.0)
            if not converged and ev.rows and np.min(ev.cons(z)) < -options.clearance_tolerance:
                break  # SLSQP failed on the rows it had: more rows cannot help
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
    rows = len(pairs) * (3 if phases[-1][0] == 'exact' else 2) + bounds.shape[0]
    return _SolveOutcome(u, tr.objective(u, states), converged, status, iterations, feasible,
                         min_g, rows, time.perf_counter() - t0)


def _seed(tr: ShootingTranscription, sides: Mapping[int, int],
          options: PlannerOptions) -> FloatArray:
    """Build controls whose roll-out goes round each obstacle of ``sides`` on that side.

    The reference positions inside ``(1 + seed_inflation) rho_j`` are pushed laterally (with
    respect to the reference heading) onto that circle on the chosen side; a few Gauss-Newton
    steps then fit controls to the pushed path (cost (7) with the pushed path as target).
    """
    ref = tr.ref_states
    u = tr.ref_controls.copy()
    if not sides:
        return u
    p = ref[:, :2].copy()
    tangent = np.column_stack([np.cos(ref[:, 2]), np.sin(ref[:, 2])])
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    for _ in range(3):  # repeated passes: pushing out of one disc may enter a neighbour
        for j, side in sides.items():
            if side == 0:
                continue
            o = tr.obstacles[j, :2]
            radius = (1.0 + options.seed_inflation) * tr.rho[j]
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
    return _fit(tr, target, controls, u)


def _fit(tr: ShootingTranscription, states: FloatArray, controls: FloatArray,
         u: FloatArray) -> FloatArray:
    """Fit controls to target states and controls: Gauss-Newton on the cost (7) against them."""
    fit = tr.with_reference(states, controls)
    for _ in range(_SEED_FIT_ITERATIONS):
        arcs = fit.arcs(u)
        sens = arcs.sensitivities()
        grad = fit.objective_gradient(u, arcs.states, sens).ravel()
        step = linalg.cho_solve(linalg.cho_factor(
            fit.gauss_newton_hessian(u, arcs.states, sens), check_finite=False),
            grad, check_finite=False).reshape(-1, 2)
        u = u - step
        if np.max(np.abs(step)) < 1e-3:
            break
    return u


def _blocking(problem: PlanningProblem) -> list[int]:
    """Obstacles whose inflated disc the reference itself enters (their side is a choice)."""
    if problem.obstacles.shape[0] == 0:
        return []
    t = np.linspace(0.0, problem.horizon, 8 * problem.nodes + 1)
    pos = problem.source.sample(t)[0][:, :2]
    d = np.hypot(pos[:, None, 0] - problem.obstacles[:, 0],
                 pos[:, None, 1] - problem.obstacles[:, 1]) - problem.rho
    return [int(j) for j in np.flatnonzero(np.min(d, axis=0) < 0.0)]


def _reference_clearance(problem: PlanningProblem, j: int) -> float:
    """Smallest ``|p_d - o_j| - rho_j`` over the reference's grid nodes [m]."""
    p = problem.grid.states[:, :2]
    return float(np.min(np.hypot(*(p - problem.obstacles[j, :2]).T)) - problem.rho[j])


def _clusters(problem: PlanningProblem) -> list[list[int]]:
    """Group the obstacles whose inflated discs overlap (transitively), in index order."""
    obs, rho = problem.obstacles, problem.rho
    parent = list(range(obs.shape[0]))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a in range(obs.shape[0]):
        for b in range(a + 1, obs.shape[0]):
            if math.hypot(*(obs[a, :2] - obs[b, :2])) < rho[a] + rho[b]:
                parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for i in range(obs.shape[0]):
        groups.setdefault(find(i), []).append(i)
    return sorted(groups.values())


def _closest_reference_node(problem: PlanningProblem, j: int) -> int:
    p = problem.grid.states[:, :2]
    return int(np.argmin(np.hypot(*(p - problem.obstacles[j, :2]).T)))


def _natural_side(problem: PlanningProblem, j: int) -> int:
    """Return the side away from the obstacle's centre, seen from the reference (tie: left)."""
    k = _closest_reference_node(problem, j)
    theta = problem.grid.states[k, 2]
    normal = np.array([-math.sin(theta), math.cos(theta)])
    offset = float(normal @ (problem.obstacles[j, :2] - problem.grid.states[k, :2]))
    return RIGHT if offset > 1e-9 else LEFT


def path_sides(problem: PlanningProblem, states: FloatArray) -> tuple[str, ...]:
    """Side ('left'/'right' of the reference's direction) on which ``states`` pass each obstacle.

    Taken at the grid node where the reference comes closest to the obstacle.
    """
    sides = []
    for j in range(problem.obstacles.shape[0]):
        k = _closest_reference_node(problem, j)
        theta = problem.grid.states[k, 2]
        normal = np.array([-math.sin(theta), math.cos(theta)])
        offset = float(normal @ (states[k, :2] - problem.obstacles[j, :2]))
        sides.append(_SIDE_NAMES[LEFT if offset >= 0.0 else RIGHT])
    return tuple(sides)


def _coarse_nodes(problem: PlanningProblem, blocking: Sequence[int],
                  options: PlannerOptions) -> int:
    n = problem.nodes
    if options.coarse_nodes is not None:
        return n if options.coarse_nodes == 0 else min(n, max(2, options.coarse_nodes))
    speed = max(float(np.max(np.abs(problem.grid.controls[:, 0]))), 1e-3)
    rho = float(np.min(problem.rho[list(blocking)])) if blocking else 1.0
    want = max(10, math.ceil(problem.horizon / (0.5 * rho / speed)))
    if want >= 0.6 * n:
        return n
    divisors = [d for d in range(want, n // 2 + 1) if n % d == 0]
    return divisors[0] if divisors else want


def _warm_start(u: FloatArray, src: PlanningProblem, tr_dst: ShootingTranscription
                ) -> FloatArray:
    """Fit controls on the destination grid whose roll-out follows the source grid's path.

    The source roll-out is sampled along its exact arcs at the destination nodes and the
    controls fitted to it, so a grid that does not nest the source one does not drift off.
    """
    dst = tr_dst.problem
    traj = TimedTrajectory.from_rollout(src.grid.t, src.initial_state, u)
    states, _ = traj.sample(dst.grid.t)
    mid = 0.5 * (dst.grid.t[:-1] + dst.grid.t[1:])
    controls = traj.sample(mid)[1]
    return _fit(tr_dst, states, controls, controls.copy())


def _keeps_sides(problem: PlanningProblem, u: FloatArray, assign: Mapping[int, int]) -> bool:
    """Whether the roll-out of ``u`` passes every assigned obstacle on its assigned side."""
    states = TimedTrajectory.from_rollout(problem.grid.t, problem.initial_state, u).states
    sides = path_sides(problem, states)
    return all(sides[j] == _SIDE_NAMES[side] for j, side in assign.items() if side)


def _subproblem(problem: PlanningProblem, keep: Sequence[int]) -> PlanningProblem:
    """Return the problem with only the obstacles ``keep`` (a relaxation: lower optimum)."""
    return dataclasses.replace(problem, obstacles=problem.obstacles[list(keep)])


def solve(problem: PlanningProblem, options: PlannerOptions | None = None,
          sides: Mapping[int, int | str] | Sequence[int | str | None] | None = None
          ) -> PlanResult:
    """Solve (7)-(10) with SLSQP, choosing the cheaper side of each obstacle.

    The obstacles that the reference itself enters are the side decisions (see the module
    docstring). With several, combinations are solved on the coarse grid from the natural
    sides outwards; before one with a flipped side is solved, that cluster is solved alone
    on that side: dropping obstacles relaxes the problem, so the largest of those costs is a
    lower bound for the combination, and combinations whose bound exceeds the best cost
    found (by more than ``side_tolerance``) are not solved at all.

    Parameters
    ----------
    problem : PlanningProblem
    options : PlannerOptions, optional
    sides : mapping or sequence, optional
        Force the side of some obstacles: per obstacle index, 'left'/'right' (or +1/-1) of
        the reference's direction; None (or absent) leaves it to the search.

    Returns
    -------
    PlanResult

    Raises
    ------
    SolverError
        When no solve gives a roll-out that satisfies (9); never returns such a path.
    """
    options = PlannerOptions() if options is None else options
    with single_threaded_blas():
        try:
            return _solve_problem(problem, options, _forced_sides(problem, sides))
        except np.linalg.LinAlgError as exc:
            # Positive definite by construction; should it ever fail numerically, the caller
            # gets the planner's own error, not numpy's.
            raise SolverError(f'linear algebra failed in the solver: {exc}') from None


def _solve_problem(problem: PlanningProblem, options: PlannerOptions,
                   forced: dict[int, int]) -> PlanResult:
    t_start = time.perf_counter()
    n_obs = problem.obstacles.shape[0]
    entered = set(_blocking(problem))
    # Overlapping inflated discs cannot be passed between: each cluster is one decision.
    clusters = [c for c in _clusters(problem) if entered & set(c)]
    for c in clusters:  # a forced member decides its cluster
        side = next((forced[j] for j in c if j in forced), None)
        if side is not None:
            forced.update({j: forced.get(j, side) for j in c})
    decisions = [c for c in clusters if not any(j in forced for j in c)]
    blocking = [j for c in decisions for j in c if j in entered]
    coarse_n = _coarse_nodes(problem, blocking, options) if blocking else problem.nodes
    coarse = problem if coarse_n == problem.nodes else problem.regrid(coarse_n)
    # Coarse solves only rank side combinations: a looser tolerance and the smooth rows
    # (the same inflation for every combination) are enough. On the requested grid too:
    # the chosen ones are then refined on the exact rows from there.
    coarse_options = dataclasses.replace(options, ftol=max(options.ftol, 1e-6),
                                         between='samples')
    tr_coarse = ShootingTranscription(coarse)
    tr_fine = tr_coarse if coarse is problem else ShootingTranscription(problem)
    total_iterations = 0
    outcomes: dict[tuple[int, ...], _SolveOutcome] = {}
    assigns: dict[tuple[int, ...], dict[int, int]] = {}
    bounds: dict[tuple[int, ...], float] = {}

    def key(assign: Mapping[int, int]) -> tuple[int, ...]:
        return tuple(int(assign.get(j, 0)) for j in range(n_obs))

    def score(out: _SolveOutcome) -> float:
        return out.cost if out.feasible else math.inf

    def run(tr: ShootingTranscription, seed_sides: Mapping[int, int],
            opts: PlannerOptions, u0: FloatArray | None = None) -> _SolveOutcome:
        nonlocal total_iterations
        u0 = _seed(tr, seed_sides, opts) if u0 is None else u0
        if opts is coarse_options:  # a tolerance relative to the cost's scale (the seed's)
            opts = dataclasses.replace(opts, ftol=max(opts.ftol,
                                                      _COARSE_RTOL * tr.objective(u0)))
        out = _solve(tr, u0, opts)
        total_iterations += out.iterations
        return out

    def evaluate(assign: dict[int, int]) -> float:
        kk = key(assign)
        if kk not in outcomes:
            outcomes[kk] = run(tr_coarse, assign, coarse_options)
            assigns[kk] = assign
        return score(outcomes[kk])

    def expand(combo: Sequence[int]) -> dict[int, int]:
        out = {j: side for c, side in zip(decisions, combo) for j in c}
        out.update(forced)
        return out

    natural = [_natural_side(problem, min((j for j in c if j in entered),
                                          key=lambda j: _reference_clearance(problem, j)))
               for c in decisions]
    if not decisions or not options.side_search:
        evaluate(expand(natural))
    elif 2 ** len(decisions) <= options.max_side_combinations:
        # The natural sides first, then combinations with more and more sides flipped; a
        # relaxation (one cluster alone, on a flipped side) is solved only when its bound
        # could prune the combination at hand.
        combos = sorted(itertools.product((LEFT, RIGHT), repeat=len(decisions)),
                        key=lambda c: sum(sd != nat for sd, nat in zip(c, natural)))
        lower: dict[tuple[int, int], float] = {}
        members = {j for c in decisions for j in c}
        others = [j for j in range(n_obs) if j not in members]
        relaxations: dict[int, ShootingTranscription] = {}

        def relax(i: int, side: int) -> None:
            keep = others + list(decisions[i])
            if i not in relaxations:
                relaxations[i] = ShootingTranscription(_subproblem(coarse, keep))
            seed_sides = {keep.index(j): sd for j, sd in forced.items() if j in keep}
            seed_sides.update({keep.index(j): side for j in decisions[i]})
            out = run(relaxations[i], seed_sides, coarse_options)
            lower[i, side] = out.cost if out.feasible else 0.0

        def bound(combo: tuple[int, ...]) -> float:
            return max(lower.get((i, sd), 0.0) for i, sd in enumerate(combo))

        best = math.inf
        for combo in combos:
            assign = expand(combo)
            limit = best * (1.0 + options.side_tolerance)
            for i, sd in enumerate(combo):
                if (len(decisions) > 1 and sd != natural[i] and (i, sd) not in lower
                        and bound(combo) <= limit < math.inf):
                    relax(i, sd)
            bounds[key(assign)] = bound(combo)
            if bound(combo) > limit:
                assigns[key(assign)] = assign
                continue
            best = min(best, evaluate(assign))
    else:
        # Too many combinations to enumerate: greedy single flips from the natural sides.
        current = list(natural)
        best = evaluate(expand(current))
        for i in range(len(decisions)):
            flipped = current[:i] + [-current[i]] + current[i + 1:]
            cost = evaluate(expand(flipped))
            if cost < best:
                current, best = flipped, cost

    ranked = sorted(outcomes, key=lambda kk: score(outcomes[kk]))
    best_coarse = score(outcomes[ranked[0]])
    chosen = [kk for kk in ranked
              if score(outcomes[kk]) <= best_coarse * (1.0 + options.side_tolerance)]
    chosen = chosen[:options.max_refined] or ranked[:1]
    refined: dict[tuple[int, ...], _SolveOutcome] = {}
    warm_options = dataclasses.replace(
        options, two_phase=False,
        constraint_buffer=min(options.constraint_buffer, _WARM_BUFFER))

    def refine(kk: tuple[int, ...]) -> None:
        # From the coarse solution the exact rows alone converge in fewer iterations than
        # the two phases (the smooth phase pays off only from a seed), and rows are needed
        # only near the warm start (see _WARM_BUFFER).
        u0 = (outcomes[kk].u if tr_fine is tr_coarse
              else _warm_start(outcomes[kk].u, coarse, tr_fine))
        fine = run(tr_fine, {}, warm_options, u0)
        if not fine.feasible or not _keeps_sides(problem, fine.u, assigns[kk]):
            # The warm start misled the solve (infeasible, or round another side): a fresh
            # seed for these sides, and the better of the two.
            fresh = run(tr_fine, assigns[kk], options)
            if score(fresh) < score(fine):
                fine = fresh
        refined[kk] = fine

    for kk in chosen:
        refine(kk)
    for kk in ranked:  # none of the best few worked on the full grid: the others, in order
        if any(out.feasible for out in refined.values()):
            break
        if kk not in refined and outcomes[kk].feasible:
            refine(kk)
    candidates = tuple(
        SideCandidate(kk, bounds.get(kk, math.nan),
                      score(outcomes[kk]) if kk in outcomes else math.nan,
                      score(refined[kk]) if kk in refined else math.nan)
        for kk in sorted(assigns, key=lambda kk: (score(outcomes[kk]) if kk in outcomes
                                                  else math.inf, bounds.get(kk, 0.0))))
    feasible = {kk: out for kk, out in refined.items() if out.feasible}
    if not feasible:
        closest = max(refined.values(), key=lambda out: out.min_g)
        raise SolverError(
            f'SLSQP found no path that satisfies eq. (9): the best roll-out still comes '
            f'{-closest.min_g:.4f} m inside R + r + epsilon after {closest.iterations} '
            f'iterations ("{closest.status}"); sides tried: '
            f'{[_describe_sides(kk) for kk in refined]}')
    best_out = min(feasible.values(), key=lambda out: out.cost)
    return _result(problem, tr_fine, best_out, candidates, total_iterations,
                   time.perf_counter() - t_start, options)


def _describe_sides(kk: tuple[int, ...]) -> str:
    return ','.join(_SIDE_NAMES.get(s, '-') for s in kk)


def _forced_sides(problem: PlanningProblem,
                  sides: Mapping[int, int | str] | Sequence[int | str | None] | None
                  ) -> dict[int, int]:
    if sides is None:
        return {}
    items = sides.items() if isinstance(sides, Mapping) else enumerate(sides)
    forced = {}
    for j, side in items:
        if side is None:
            continue
        if not (isinstance(j, (int, np.integer)) and 0 <= j < problem.obstacles.shape[0]):
            raise PlanningError(f'sides: no obstacle {j!r} (there are '
                                f'{problem.obstacles.shape[0]})')
        value = {'left': LEFT, 'right': RIGHT, LEFT: LEFT, RIGHT: RIGHT}.get(side)
        if value is None:
            raise PlanningError(f"sides[{j}] must be 'left', 'right', +1 or -1, got {side!r}")
        forced[int(j)] = value
    return forced


def _result(problem: PlanningProblem, tr: ShootingTranscription, out: _SolveOutcome,
            candidates: tuple[SideCandidate, ...], total_iterations: int, elapsed: float,
            options: PlannerOptions) -> PlanResult:
    traj = TimedTrajectory.from_rollout(problem.grid.t, problem.initial_state, out.u)
    # Lemma 1: the published roll-out against the optimiser's own nodes.
    nodes = tr.rollout(out.u)
    gap = float(np.max(np.hypot(*(traj.states[:, :2] - nodes[:, :2]).T)))
    min_clearance = out.min_g
    if problem.obstacles.shape[0]:
        _, dense = traj.dense(20)
        dense_clear = float(np.min(clearance(dense[:, :2], problem.obstacles,
                                             problem.inflation)))
        exact = tr.all_clearances(out.u, traj.states)
        # g = (d^2 - rho^2) / (2 rho) -> d - rho
        rho = problem.rho[None, :]
        d = np.sqrt(np.maximum(2.0 * rho * exact + rho * rho, 0.0))
        min_clearance = min(dense_clear, float(np.min(d - rho)))
    else:
        min_clearance = math.inf
    success = bool(min_clearance >= -options.clearance_tolerance
                   and problem.limits.contains(traj.controls))
    if not success:
        raise SolverError(f'the roll-out violates eq. (9) by {-min_clearance:.4f} m '
                          f'("{out.status}")')
    return PlanResult(
        trajectory=traj, reference=problem.grid, cost=tr.objective(out.u, traj.states),
        success=success, converged=out.converged, status=out.status,
        iterations=out.iterations, total_iterations=total_iterations, solve_time=elapsed,
        final_solve_time=out.time, min_clearance=min_clearance, max_rollout_gap=gap,
        sides=path_sides(problem, traj.states), candidates=candidates,
        active_constraints=out.rows)


def plan(reference: Reference | TimedTrajectory,
         obstacles: Sequence[CircleObstacle] | npt.ArrayLike = (), *,
         nodes: int | None = 100, step: float | None = None, horizon: float | None = None,
         robot_radius: float = 0.2, margin: float = 0.1, weights: Weights | None = None,
         limits: ActuatorLimits | None = None, initial_state: npt.ArrayLike | None = None,
         options: PlannerOptions | None = None,
         sides: Mapping[int, int | str] | Sequence[int | str | None] | None = None
         ) -> PlanResult:
    """Plan an obstacle-avoidant trajectory: :meth:`PlanningProblem.create` then :func:`solve`.

    See those for the parameters; raises :class:`PlanningError` (or a subclass) for
    ill-posed input and when no path satisfies eq. (9).
    """
    problem = PlanningProblem.create(reference, obstacles, nodes=nodes, step=step,
                                     horizon=horizon, robot_radius=robot_radius, margin=margin,
                                     weights=weights, limits=limits,
                                     initial_state=initial_state)
    return solve(problem, options, sides)
