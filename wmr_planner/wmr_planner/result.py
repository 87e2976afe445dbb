"""The planner's output (:class:`PlanResult`) and its final check against (9) and (6)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import clearance, TimedTrajectory

from .errors import SolverError
from .problem import PlannerOptions, PlanningProblem
from .sides import path_sides, SideCandidate
from .solver import SolveOutcome
from .transcription import ShootingTranscription

FloatArray = npt.NDArray[np.float64]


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
        a dense resampling) [m]; >= 0 means (9) holds everywhere (against the relaxed
        ``rho_kj`` when the start is relieved, :mod:`wmr_planner.problem`).
    max_rollout_gap : float
        Largest position gap between the optimiser's nodes and the published roll-out [m].
    sides : tuple of str
        Per obstacle, 'left' or 'right' of the reference's direction where the reference
        passes closest to it.
    candidates : tuple of SideCandidate
        What the side search tried.
    active_constraints : int
        Rows of (9) and of (6) in the final solve.
    retries : int
        Solves from other seeds because the best plan was a poor local minimum
        (:mod:`wmr_planner.sides`, issue 22); 0 when it was not.
    poor : str
        Why the plan returned is still poor (it ends far from the reference's end, or costs
        more than a feasible seed): '' when it is not. A caller reports it.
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
    retries: int = 0
    poor: str = ''

    def summary(self) -> str:
        """Return a one-line summary: cost, solve time, minimum clearance, sides, status."""
        sides = ','.join(self.sides) if self.sides else '-'
        retried = f' retries={self.retries}' if self.retries else ''
        poor = f' poor="{self.poor}"' if self.poor else ''
        return (f'cost={self.cost:.6g} solve_time={self.solve_time:.3f}s '
                f'iterations={self.iterations} min_clearance={self.min_clearance:.3g}m '
                f'max_rollout_gap={self.max_rollout_gap:.2e}m sides=[{sides}] '
                f'status="{self.status}"{retried}{poor}')


def build_result(problem: PlanningProblem, tr: ShootingTranscription, out: SolveOutcome,
                 candidates: tuple[SideCandidate, ...], total_iterations: int, elapsed: float,
                 options: PlannerOptions, retries: int = 0, poor: str = '') -> PlanResult:
    """Check the chosen solve against (9) (exact and dense) and (6); build the result."""
    traj = TimedTrajectory.from_rollout(problem.grid.t, problem.initial_state, out.u)
    # Lemma 1: the published roll-out (wmr_common's) against the optimiser's own nodes (the
    # transcription's arcs, which the cost and rows were evaluated on).
    nodes = tr.arcs(out.u).states
    gap = float(np.max(np.hypot(*(traj.states[:, :2] - nodes[:, :2]).T)))
    min_clearance = out.min_g
    if problem.obstacles.shape[0]:
        times, dense = traj.dense(20)
        if problem.relieved:  # (9) relaxed at the start: each sample against its interval's
            interval = np.minimum(np.floor(times / problem.dt + 1e-9), problem.nodes - 1)
            gap_d = np.hypot(*(dense[:, None, :2] - problem.centres(times)).transpose(2, 0, 1))
            dense_clear = float(np.min(gap_d - problem.rho_at(interval * problem.dt)))
        elif problem.moving:  # against the centres at the same times
            gap_d = np.hypot(*(dense[:, None, :2] - problem.centres(times)).transpose(2, 0, 1))
            dense_clear = float(np.min(gap_d - problem.rho[None, :]))
        else:
            dense_clear = float(np.min(clearance(dense[:, :2], problem.obstacles,
                                                 problem.inflation)))
        exact = tr.all_clearances(out.u, traj.states)
        # g = (d^2 - rho^2) / (2 rho) -> d - rho
        rho = tr.rho_kj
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
        active_constraints=out.rows, retries=retries, poor=poor)
