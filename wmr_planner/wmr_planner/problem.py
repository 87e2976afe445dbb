"""Problem (7)-(10) of Section IV.A as data: the weights, the solver options and the problem.

Over a horizon T, find controls ``u(t) = (v, omega)`` in the box U_c of eq. (6) minimising::

    J = int_0^T w_p |p - p_d|^2 + w_theta (theta - theta_d)^2
              + w_v (v - v_d)^2 + w_omega (omega - omega_d)^2 dt            (7)
        [+ w_terminal |p(T) - p_d(T)|^2: our extension, 0 by default (:class:`Weights`)]

subject to the unicycle (8), the initial state (10) and, for every obstacle j and all t,
``|p(t) - o_j| >= rho_j = R_j + r + epsilon`` (9). :meth:`PlanningProblem.create` validates
the input (one :class:`~wmr_planner.errors.PlanningError` naming the argument) and samples the
reference on the planner's uniform grid.

**A start inside an inflated obstacle** (issue 22 item 4: the safety filter lets the robot come
closer than epsilon, so a replan may start there). With ``start_relief_time`` T > 0, (9) is
relaxed at the start to the current clearance and grows back to epsilon along the path::

    |p(t) - o_j(t)| >= rho_j(t_k) = R_j + r + eps_j(t_k)   on interval k, t in [t_k, t_{k+1}]
    eps_j(t) = epsilon - a_j (1 - s(t / T)),   s(x) = 3 x^2 - 2 x^3 on [0, 1] (1 after)
    a_j = max(0, epsilon - eps0_j),   eps0_j = c0_j - min(START_SLACK, c0_j / 2)

with ``c0_j = |p(0) - o_j(0)| - R_j - r`` the start's clearance of the robot's disc: eps_j
starts below c0_j (the start satisfies its row), is non-decreasing (smoothstep: zero slope at
the start, so a robot heading at the obstacle has time to turn or back off), and is epsilon
from T on. Each interval takes the bound at its start (the lowest over it): a staircase that
the exact interval minimum imposes for all t. Only a start that overlaps the obstacle itself
(``c0_j <= 0``) is refused; without ``start_relief_time`` (None, the default of
:meth:`PlanningProblem.create`) every start inside an inflated obstacle is refused, as before.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import ActuatorLimits, CircleObstacle, TimedTrajectory

from .errors import InfeasibleProblemError, PlanningError
from .reference import Reference, SampledReference

FloatArray = npt.NDArray[np.float64]

#: ``planner_node``'s (and a scenario's) default terminal weight ``w_terminal`` [1/m^2]: 0,
#: the paper's (7). On bench_unknown_world seeds 0-99, 10 moved the failures (33 and 50 end
#: 0.11-0.17 m off the goal without it; 27 and 41 stalled with it: 98.0% arrivals each) with
#: more stalls (57 against 49), recoveries (18 against 13) and refused replans (30 against
#: 22), and one world's solves 5 times slower (seed 75: 1,518 s of wall against 283 s): an
#: option for references that end next to obstacles, not the default.
TERMINAL_WEIGHT = 0.0
#: A terminal weight that does pull a plan's end onto the reference's (the tests', 1/m^2).
TERMINAL_WEIGHT_ON = 10.0
#: The relaxed margin at the start stays this far below the start's clearance [m] (at most
#: half of it): the start satisfies its row with room for round-off and the solver's steps.
START_SLACK = 0.005


@dataclasses.dataclass(frozen=True)
class Weights:
    """The weights of the cost (7), all > 0 (the paper's w_p, w_theta, w_v, w_omega).

    ``w_terminal`` >= 0 [1/m^2] is our extension of (7) (not the paper's): a terminal term
    ``w_terminal |p(T) - p_d(T)|^2`` on the plan's last position, so that a plan bent round an
    obstacle near the reference's end still ends at it (a pure tracking cost trades the end
    off against the detour: 0.10-0.17 m off the goal in bench_unknown_world seeds 33 and 50).
    It changes the cost only, not the constraints (8)-(10): the feasible set, and so every
    infeasibility verdict, is the paper's. 0 (the default here, and :data:`TERMINAL_WEIGHT`,
    ``planner_node``'s): (7) as the paper states it.
    """

    w_p: float = 1.0
    w_theta: float = 0.1
    w_v: float = 0.1
    w_omega: float = 0.1
    w_terminal: float = 0.0

    def __post_init__(self) -> None:
        for name in ('w_p', 'w_theta', 'w_v', 'w_omega'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise PlanningError(f'weight {name} must be positive and finite, got {value!r}')
        value = self.w_terminal
        if isinstance(value, bool) or not (isinstance(value, (int, float))
                                           and math.isfinite(value) and value >= 0.0):
            raise PlanningError(f'weight w_terminal must be non-negative and finite, got '
                                f'{value!r}')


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
    implied_rows : bool
        With 'exact', also the rows at each pair's midpoint and end against the same radius
        (implied by the interval minimum: the feasible set is unchanged). True (default):
        a smooth local model of a wrapped arc, fewer iterations at a tight ``ftol``
        (Fig. 1 at N = 100: 11 instead of 21). False: a third of the rows, so each SLSQP
        iteration is cheaper; replans take it (at their looser ftol the iterations are
        about the same; measured: bench_planner.py --replan, CPU p95 at N = 100 -25%).
    time_limit : float or None
        Wall time [s] after which SLSQP is stopped and no further side combination is tried
        (a replan's deadline); None: no limit. The result is still checked against (9).
        Under a limit, a feasible refinement that passes an obstacle on another side than
        its coarse solution is kept (not solved again from a fresh seed).
    side_ranking : {'solve', 'seed'}
        How the side search ranks side combinations: 'solve' (default) by an SLSQP solve of
        each on the coarse grid; 'seed' by the cost (7) of each one's seed (the reference
        pushed round the discs on those sides and fitted), solving only the cheapest on the
        coarse grid (the next ones if it fails), and inflated discs less than 0.1 m apart
        count as one decision (no passage between them): for replans, which have a
        deadline.
    tracking_seed : bool
        From a start off the seed path (a start heading out of the lane, backwards), also
        build the closed-loop seed of ``solver.tracking_seed`` (a tracking law rolled out
        from the start) and seed from the cheaper of it and the fitted one by (7).
    retry_seeds : int
        A plan that is a poor local minimum (``sides.poor_plan``: its end farther than
        ``poor_end_gap`` from the reference's end where that end is clear of the obstacles,
        or its cost above a feasible tracking seed's) from a start off the reference's start
        is solved again from up to this many other seeds (tracking seeds of its sides at two
        gains, then the fitted one); the feasible plan of least cost is kept. 0: no retry
        (the search's own seeds only). ``PlanResult.poor`` says why a plan is still poor.
    poor_end_gap : float
        The end gap [m] beyond which a plan is poor (the summary's ``plan_end_gap`` problem
        is 0.5 m too).
    end_weight : float
        Our extension of (7), on demand. When it is above the problem's ``w_terminal`` and a
        plan ends more than ``planning.END_GAP`` (0.05 m) from the reference's end where that
        end is clear of every inflated obstacle, the plan is solved again from its own
        controls with the terminal weight ``w_terminal = end_weight``. The re-solve is kept
        when it ends nearer. The cost (7) trades the end of a plan bent round an obstacle
        next to it for the detour (0.10-0.38 m short in bench_unknown_world). A weight on
        every plan slows SLSQP and pulls a window's end onto the reference mid-route, so it
        is applied only where it is needed. Set only for plans whose horizon reaches the
        reference's end: :class:`~wmr_planner.replanning.ReplanSession` uses
        ``replanning.END_WEIGHT``. 0 (the default): never.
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
    implied_rows: bool = True
    time_limit: float | None = None
    side_ranking: str = 'solve'
    tracking_seed: bool = True
    retry_seeds: int = 2
    poor_end_gap: float = 0.5
    end_weight: float = 0.0

    def __post_init__(self) -> None:
        for name in ('maxiter', 'max_side_combinations', 'max_refined', 'max_rounds'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise PlanningError(f'option {name} must be a positive integer, got {value!r}')
        if (isinstance(self.retry_seeds, bool) or not isinstance(self.retry_seeds, int)
                or self.retry_seeds < 0):
            raise PlanningError(f'option retry_seeds must be an integer >= 0, got '
                                f'{self.retry_seeds!r}')
        for name in ('side_search', 'two_phase', 'implied_rows', 'tracking_seed'):
            if not isinstance(getattr(self, name), bool):
                raise PlanningError(f'option {name} must be true or false, got '
                                    f'{getattr(self, name)!r}')
        for name in ('ftol', 'constraint_buffer', 'clearance_tolerance', 'poor_end_gap'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise PlanningError(f'option {name} must be positive, got {value!r}')
        for name in ('side_tolerance', 'seed_inflation', 'end_weight'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise PlanningError(f'option {name} must be non-negative, got {value!r}')
        if self.time_limit is not None and not (math.isfinite(self.time_limit)
                                                and self.time_limit > 0.0):
            raise PlanningError(f'option time_limit must be None or positive, got '
                                f'{self.time_limit!r}')
        if self.between not in ('exact', 'samples'):
            raise PlanningError(f"option between must be 'exact' or 'samples', "
                                f'got {self.between!r}')
        if self.side_ranking not in ('solve', 'seed'):
            raise PlanningError(f"option side_ranking must be 'solve' or 'seed', "
                                f'got {self.side_ranking!r}')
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
        Rows ``[x_o, y_o, R]`` [m]: centres at t = 0 of the problem.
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
    velocities : ndarray, shape (M, 2)
        Constant velocity ``(vx, vy)`` [m/s] of each centre (issue 12): ``o_j(t) = o_j + v_j
        t`` in (9); zeros for still obstacles.
    tracks : tuple of (int, ndarray, ndarray)
        Obstacles that move along a track instead (another robot's plan): ``(j, times (K,),
        positions (K, 2))``, linear between samples, held before and after.
    start_relief : ndarray, shape (M,)
        ``a_j`` of the module docstring: how far below epsilon the margin of (9) starts for
        obstacle j [m] (zeros, or empty: (9) as the paper states it).
    relief_time : float
        T of the module docstring: when the margin is back to epsilon [s] (0: no relief).
    """

    source: Reference
    grid: TimedTrajectory
    obstacles: FloatArray
    robot_radius: float
    margin: float
    weights: Weights
    limits: ActuatorLimits
    initial_state: FloatArray
    velocities: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    tracks: tuple[tuple[int, FloatArray, FloatArray], ...] = ()
    start_relief: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    relief_time: float = 0.0

    @classmethod
    def create(cls, reference: Reference | TimedTrajectory,
               obstacles: Sequence[CircleObstacle] | npt.ArrayLike = (), *,
               nodes: int | None = 100, step: float | None = None,
               horizon: float | None = None, robot_radius: float = 0.2,
               margin: float = 0.1, weights: Weights | None = None,
               limits: ActuatorLimits | None = None,
               initial_state: npt.ArrayLike | None = None,
               tracks: Mapping[int, tuple[npt.ArrayLike, npt.ArrayLike]] | None = None,
               start_relief_time: float | None = None) -> 'PlanningProblem':
        """Validate the input and sample the reference on the grid.

        Parameters
        ----------
        reference : Reference or TimedTrajectory
            The reference zeta_d, u_ss; a TimedTrajectory is taken as samples (its states
            and the controls of each interval) and resampled on the grid.
        obstacles : sequence of CircleObstacle, or array_like of shape (M, 3) or (M, 5)
            Obstacles of (9), rows ``[x_o, y_o, R]`` or ``[x_o, y_o, R, vx, vy]`` [m, m/s]:
            centres at t = 0, moving at constant velocity (issue 12).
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
        tracks : mapping, optional
            Obstacle index -> ``(times, positions)``: that obstacle's centre moves along the
            track (times [s] of this problem, increasing; positions (K, 2) [m]).
        start_relief_time : float, optional
            T > 0 [s]: a start inside an inflated obstacle relaxes (9) there, back to epsilon
            after T (module docstring); None (default): such a start is refused.

        Raises
        ------
        PlanningError
            For a non-positive radius, weight, horizon, step, node count or relief time.
        InfeasibleProblemError
            When the start is inside an inflated obstacle (with ``start_relief_time``: inside
            the obstacle's disc grown by the robot's radius) or the bounds of (6) exclude the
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
        if start_relief_time is not None and not (
                isinstance(start_relief_time, (int, float)) and math.isfinite(start_relief_time)
                and start_relief_time > 0.0):
            raise PlanningError(f'start_relief_time must be None or positive, got '
                                f'{start_relief_time!r}')
        obs, velocities = _as_obstacle_array(obstacles)
        track_rows = _tracks(tracks, obs.shape[0])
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
                      limits, state0, velocities, track_rows)
        if start_relief_time is not None:
            problem = problem._relieved(float(start_relief_time))
        problem._check_feasible()
        return problem

    def start_clearance(self) -> FloatArray:
        """``c0_j = |p(0) - o_j(0)| - R_j - r`` per obstacle, shape (M,) [m] (the robot's disc)."""
        if not self.obstacles.shape[0]:
            return np.zeros(0)
        centres = self.centres([0.0])[0]
        return (np.hypot(self.initial_state[0] - centres[:, 0],
                         self.initial_state[1] - centres[:, 1])
                - self.obstacles[:, 2] - self.robot_radius)

    def _relieved(self, relief_time: float) -> 'PlanningProblem':
        """Relax (9) at the start (module docstring); refuse a start that overlaps."""
        c0 = self.start_clearance()
        if not c0.size or np.all(c0 >= self.margin):
            return self
        j = int(np.argmin(c0))
        if c0[j] <= 0.0:
            x, y = self.centres([0.0])[0][j]
            raise InfeasibleProblemError(
                f'the initial position ({self.initial_state[0]:.3f}, '
                f'{self.initial_state[1]:.3f}) overlaps obstacle {j} at ({x:.3f}, {y:.3f}): '
                f'{c0[j]:.3f} m from R + r = {self.obstacles[j, 2] + self.robot_radius:.3f} m '
                '(the robot is inside it; eq. (9) cannot be relaxed to that)')
        eps0 = c0 - np.minimum(START_SLACK, 0.5 * c0)
        relief = np.maximum(self.margin - eps0, 0.0)
        return dataclasses.replace(self, start_relief=relief, relief_time=relief_time)

    @property
    def relieved(self) -> bool:
        """Whether (9) is relaxed at the start (some ``start_relief`` > 0)."""
        return bool(self.start_relief.size) and bool(np.any(self.start_relief > 0.0))

    def margin_at(self, t: npt.ArrayLike) -> FloatArray:
        """``eps_j(t)`` of the module docstring at times ``t`` (K,), shape (K, M) [m]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        m = self.obstacles.shape[0]
        out = np.full((t.size, m), self.margin)
        if self.relieved:
            x = np.clip(t / self.relief_time, 0.0, 1.0)
            fade = 1.0 - x * x * (3.0 - 2.0 * x)
            out -= fade[:, None] * self.start_relief[None, :]
        return out

    def rho_at(self, t: npt.ArrayLike) -> FloatArray:
        """``R_j + r + eps_j(t)`` at times ``t`` (K,), shape (K, M) [m] (``rho``: no relief)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        rho = np.broadcast_to(self.rho, (t.size, self.obstacles.shape[0]))
        if not self.relieved:
            return rho.copy()
        x = np.clip(t / self.relief_time, 0.0, 1.0)
        return rho - (1.0 - x * x * (3.0 - 2.0 * x))[:, None] * self.start_relief[None, :]

    def interval_rho(self, t: npt.ArrayLike | None = None) -> FloatArray:
        """Return the radius of (9) on each interval: ``rho_at`` its start, (N, M) [m].

        ``t``: the grid's node times (N + 1,) of another grid of this problem (a coarse one);
        this problem's grid by default.
        """
        t = self.grid.t if t is None else np.asarray(t, dtype=float)
        if not self.relieved:  # a read-only view: (9) as the paper's on every interval
            return np.broadcast_to(self.rho, (t.size - 1, self.obstacles.shape[0]))
        return self.rho_at(t[:-1])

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

    @property
    def moving(self) -> bool:
        """Whether any obstacle centre moves."""
        return bool(self.tracks) or bool(np.any(self.velocities != 0.0))

    def centres(self, t: npt.ArrayLike) -> FloatArray:
        """Obstacle centres at the problem's times ``t`` (shape (K,)), shape (K, M, 2) [m]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        m = self.obstacles.shape[0]
        out = np.empty((t.size, m, 2))
        out[:] = self.obstacles[None, :, :2]
        if m and self.velocities.shape[0] == m:
            out += t[:, None, None] * self.velocities[None, :, :]
        for j, times, positions in self.tracks:
            out[:, j, 0] = np.interp(t, times, positions[:, 0])
            out[:, j, 1] = np.interp(t, times, positions[:, 1])
        return out

    def subset(self, keep: Sequence[int]) -> 'PlanningProblem':
        """Return the problem with only the obstacles ``keep`` (a relaxation: lower optimum)."""
        keep = list(keep)
        index = {j: i for i, j in enumerate(keep)}
        tracks = tuple((index[j], t, p) for j, t, p in self.tracks if j in index)
        velocities = (self.velocities[keep] if self.velocities.shape[0]
                      else np.zeros((len(keep), 2)))
        relief = self.start_relief[keep] if self.start_relief.size else self.start_relief
        return dataclasses.replace(self, obstacles=self.obstacles[keep], velocities=velocities,
                                   tracks=tracks, start_relief=relief)

    def regrid(self, nodes: int) -> 'PlanningProblem':
        """Return the same problem on a grid of ``nodes`` intervals over the same horizon."""
        grid = self.source.on_grid(int(nodes), self.horizon)
        return dataclasses.replace(self, grid=grid)

    def _check_feasible(self) -> None:
        if self.obstacles.shape[0]:
            centres = self.centres([0.0])[0]
            start_clearance = (np.hypot(self.initial_state[0] - centres[:, 0],
                                        self.initial_state[1] - centres[:, 1])
                               - self.rho_at([0.0])[0])
            j = int(np.argmin(start_clearance))
            if start_clearance[j] < 0.0:
                x, y = centres[j]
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


def _as_obstacle_array(obstacles: Sequence[CircleObstacle] | npt.ArrayLike
                       ) -> tuple[FloatArray, FloatArray]:
    """Rows ``[x, y, R]`` (M, 3) and velocities (M, 2) of the given obstacles, validated."""
    if isinstance(obstacles, np.ndarray) or not isinstance(obstacles, Iterable):
        arr = np.asarray(obstacles, dtype=float)
    else:
        items = list(obstacles)
        circles = [o for o in items if isinstance(o, CircleObstacle)]
        if items and len(circles) == len(items):
            arr = np.array([(o.x, o.y, o.radius, getattr(o, 'vx', 0.0), getattr(o, 'vy', 0.0))
                            for o in circles], dtype=float)
        else:
            arr = np.asarray(items, dtype=float)
    width = arr.shape[-1] if arr.ndim == 2 and arr.size else 3
    if width not in (3, 5):
        raise PlanningError(f'obstacle rows must be [x, y, R] or [x, y, R, vx, vy], got '
                            f'{width} columns')
    arr = arr.reshape(-1, width)
    obs = arr[:, :3].copy()
    velocities = arr[:, 3:5].copy() if width == 5 else np.zeros((obs.shape[0], 2))
    for j, (x, y, radius) in enumerate(obs):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PlanningError(f'obstacle {j}: centre must be finite, got ({x}, {y})')
        if not (math.isfinite(radius) and radius > 0.0):
            raise PlanningError(f'obstacle {j}: radius must be positive, got {radius}')
        if not np.all(np.isfinite(velocities[j])):
            raise PlanningError(f'obstacle {j}: velocity must be finite, got '
                                f'{velocities[j].tolist()}')
    return obs, velocities


def _tracks(tracks: Mapping[int, tuple[npt.ArrayLike, npt.ArrayLike]] | None,
            m: int) -> tuple[tuple[int, FloatArray, FloatArray], ...]:
    """Validate obstacle tracks (index -> (times, positions))."""
    out = []
    for j, (times, positions) in (tracks or {}).items():
        t = np.asarray(times, dtype=float).ravel()
        p = np.asarray(positions, dtype=float).reshape(-1, 2)
        if not 0 <= int(j) < m:
            raise PlanningError(f'tracks: no obstacle {j} (there are {m})')
        if t.size < 1 or t.size != p.shape[0] or not np.all(np.isfinite(t)) \
                or not np.all(np.isfinite(p)) or np.any(np.diff(t) <= 0.0):
            raise PlanningError(f'tracks[{j}]: need increasing finite times and as many '
                                f'finite positions, got {t.size} and {p.shape[0]}')
        out.append((int(j), t, p))
    return tuple(out)


def _trajectory_reference(traj: TimedTrajectory) -> SampledReference:
    speeds = np.concatenate([traj.controls[:, 0], traj.controls[-1:, 0]])
    return SampledReference(traj.t, traj.states[:, :2], traj.states[:, 2], speeds)
