"""The obstacle-avoidant trajectory planner of Section IV.A (eq. 7-10), solved with SLSQP.

The entry points of the library: :func:`plan` (build the problem and solve it) and
:func:`solve`. The work is split by responsibility:

- :mod:`wmr_planner.problem`: the problem (7)-(10) as data (:class:`PlanningProblem`,
  :class:`Weights`, :class:`PlannerOptions`) and the validation of the input;
- :mod:`wmr_planner.transcription`: condensed single shooting on the N piecewise-constant
  controls, the exact arc roll-out (so (8), (10) and Lemma 1 hold by construction), cost (7),
  rows of (9) between nodes and their analytic derivatives;
- :mod:`wmr_planner.solver`: one SLSQP solve, preconditioned by the Gauss-Newton Hessian of
  (7), with constraint generation; seeds round chosen sides;
- :mod:`wmr_planner.sides`: which side of each obstacle (each is a local minimum), searched on
  a coarse grid and refined on the requested one, or kept from a warm start; a plan that is
  a poor local minimum (far from the reference's end, or dearer than a feasible seed) is
  solved again from other seeds (issue 22);
- :mod:`wmr_planner.result`: :class:`PlanResult` and the final check of (9) and (6).

The planner never returns a path that violates (9): it raises
:class:`~wmr_planner.errors.SolverError` instead. BLAS threads are the caller's to set: the
node, the ``plan`` CLI and the benchmark limit BLAS to one thread in ``main()``
(:func:`limit_blas_threads`); the matrices are small, and more threads only add overhead on
a shared machine (see ``test/bench/bench_planner.py``).

Reference: "Event-Triggered Optimal Control with Safety Guarantees for Obstacle-Avoidant
Navigation of Nonholonomic Robots", Section IV.A, eq. (6)-(10) and Lemma 1.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import ActuatorLimits, CircleObstacle, TimedTrajectory

from .errors import SolverError
from .problem import PlannerOptions, PlanningProblem, Weights
from .reference import Reference
from .result import build_result, PlanResult
from .sides import (end_gap, forced_sides, LEFT, path_sides, reference_end_clear, RIGHT,
                    SideCandidate, SideSearch)
from .transcription import ShootingTranscription

__all__ = ['LEFT', 'RIGHT', 'PlannerOptions', 'PlanningProblem', 'PlanResult', 'SideCandidate',
           'ShootingTranscription', 'Weights', 'limit_blas_threads', 'path_sides', 'plan',
           'solve']

#: A plan that ends farther than this from a clear reference end [m] is solved again with
#: ``PlannerOptions.end_weight`` (half the arrival tolerance of bench_unknown_world.py).
END_GAP = 0.05


def limit_blas_threads(threads: int = 1) -> Any:
    """Limit the BLAS libraries loaded in this process to ``threads`` (for ``main()``).

    Returns threadpoolctl's limiter (kept for the life of the process by the caller), or
    None when threadpoolctl is not installed.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # an optional speed-up, not a requirement of the method
        return None
    return threadpool_limits(limits=threads, user_api='blas')


def solve(problem: PlanningProblem, options: PlannerOptions | None = None,
          sides: Mapping[int, int | str] | Sequence[int | str | None] | None = None,
          seed: npt.ArrayLike | None = None) -> PlanResult:
    """Solve (7)-(10) with SLSQP, choosing the cheaper side of each obstacle.

    The obstacles that the reference itself enters are the side decisions (see
    :mod:`wmr_planner.sides`). With several, combinations are solved on the coarse grid from
    the natural sides outwards; before one with a flipped side is solved, that cluster is
    solved alone on that side: dropping obstacles relaxes the problem, so the largest of those
    costs is a lower bound for the combination, and combinations whose bound exceeds the best
    cost found (by more than ``side_tolerance``) are not solved at all.

    Parameters
    ----------
    problem : PlanningProblem
    options : PlannerOptions, optional
    sides : mapping or sequence, optional
        Force the side of some obstacles: per obstacle index, 'left'/'right' (or +1/-1) of
        the reference's direction; None (or absent) leaves it to the search.
    seed : array_like, shape (N, 2), optional
        Controls to warm-start from (a replan: the previous plan's controls shifted in time).
        Solved from directly, keeping the sides it passes on; the side search runs only when
        that fails.

    Returns
    -------
    PlanResult

    Raises
    ------
    SolverError
        When no solve gives a roll-out that satisfies (9); never returns such a path.
    """
    options = PlannerOptions() if options is None else options
    t_start = time.perf_counter()
    if seed is not None:
        seed = np.asarray(seed, dtype=float)
        if seed.shape != (problem.nodes, 2) or not np.all(np.isfinite(seed)):
            seed = None  # a seed of another grid is no warm start: search from scratch
    try:
        search = SideSearch(problem, options, forced_sides(problem, sides)).run(seed)
        result = build_result(problem, search.transcription, search.best, search.candidates,
                              search.total_iterations, time.perf_counter() - t_start, options,
                              search.retries, search.poor)
        if options.end_weight > problem.weights.w_terminal:
            result = _end_at_reference(problem, options, sides, search, result, t_start)
        return result
    except np.linalg.LinAlgError as exc:
        # Positive definite by construction; should it ever fail numerically, the caller
        # gets the planner's own error, not numpy's.
        raise SolverError(f'linear algebra failed in the solver: {exc}') from None


def _end_at_reference(problem: PlanningProblem, options: PlannerOptions,
                      sides: Any, search: Any, result: PlanResult, t_start: float
                      ) -> PlanResult:
    """Solve again with ``options.end_weight`` when the plan ends off a clear reference end.

    ``PlannerOptions.end_weight``: from the plan's own controls (its sides kept), the problem
    with ``w_terminal = end_weight``, no retry seeds; the re-solve's plan is returned when it
    ends nearer the reference's end than ``result`` (which is returned otherwise, also when
    the re-solve finds no plan). Its ``total_iterations`` count both solves.
    """
    gap = end_gap(search.transcription, search.best.u)
    if gap <= END_GAP or not reference_end_clear(problem):
        return result
    weighted = dataclasses.replace(problem, weights=dataclasses.replace(
        problem.weights, w_terminal=options.end_weight))
    again = dataclasses.replace(options, end_weight=0.0, retry_seeds=0)
    try:
        second = SideSearch(weighted, again, forced_sides(weighted, sides)).run(search.best.u)
    except (SolverError, np.linalg.LinAlgError):
        return result   # the plan of (7) stands
    if end_gap(second.transcription, second.best.u) >= gap:
        return result
    return build_result(weighted, second.transcription, second.best, second.candidates,
                        search.total_iterations + second.total_iterations,
                        time.perf_counter() - t_start, again, search.retries, second.poor)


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
