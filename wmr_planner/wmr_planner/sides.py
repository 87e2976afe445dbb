"""Side of each obstacle (local minima of (7)-(10)) and the search over them.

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

A replan warm-started from the previous plan's shifted controls (:meth:`SideSearch.run` with
``seed``) solves on the requested grid from the seed first and keeps its sides; the search runs
only when that fails.

**Poor local minima** (issue 22): (7)-(10) is non-convex in the start heading too. From a
start heading out of the lane or backwards, a solve seeded open-loop can end in a minimum
that drives away (Fig. 1's line from (0, -0.25, -0.9): 5.7 m from the reference's end, cost
214 against 0.30). The best plan found is checked (:func:`poor_plan`): it is poor when its
end is farther than ``poor_end_gap`` from the reference's end (an end clear of every
inflated obstacle, so reachable), or when its cost exceeds ``_POOR_COST_RATIO`` times the
cost of a feasible closed-loop seed (``solver.tracking_seed`` of its sides: a cheap upper
bound on the optimum). From a start off the reference's start, a poor plan is solved again
on the requested grid from up to ``retry_seeds`` other seeds (the tracking seed of its sides,
the same at half the gains, the fitted seed), in that order, until one is not poor; the
feasible plan of least cost wins. (From the reference's start those seeds are the search's
own: a poor plan is reported, not retried.) Same inputs, same seeds, same order: the same
plan (a ``time_limit`` aside).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from typing import Iterator, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import TimedTrajectory

from .errors import PlanningError, SolverError
from .problem import PlannerOptions, PlanningProblem
from .solver import (off_path, pushed_path, seed_entry, side_seed, solve_from_seed,
                     SolveOutcome, tracking_seed, warm_start)
from .transcription import ShootingTranscription

FloatArray = npt.NDArray[np.float64]

LEFT = 1
RIGHT = -1
SIDE_NAMES = {LEFT: 'left', RIGHT: 'right'}
# Row buffer [m] of solves warm-started from the coarse grid's solution: the fine optimum is
# within centimetres of it, and fewer rows make each SLSQP iteration cheaper (its QP grows
# with the rows); constraint generation adds any pair that the solve still violates
# (0.2 -> 0.1, measured: three obstacles N = 100 CPU 97-102 -> 86-87 ms, same cost; replans
# CPU p95 N = 100 60-63 -> 49-56 ms).
_WARM_BUFFER = 0.1
# Coarse solves only rank side combinations and seed the fine ones: they stop at this change
# of the cost relative to its scale (the seed's cost; at least 1e-6 absolute). 1e-4 -> 3e-3:
# the same sides and costs (7 digits) on every shipped scenario at N = 50, 100 and 200, coarse
# iterations of Fig. 1 14 -> 8, its CPU -2 ms; the refinements from the looser coarse
# solutions take the same iterations.
_COARSE_RTOL = 3e-3
# A warm start (the shifted previous plan) that enters an inflated obstacle deeper than this
# [m] does not decide its side: the side search runs instead (an SLSQP solve from inside a
# disc has little gradient to follow).
_SEED_ENTRY = 0.02
# With side_ranking='seed' (replans), inflated discs less than this apart [m] are one decision:
# a seed through so narrow a passage makes SLSQP crawl (measured: 2.7 s for a 3 cm gap at
# N = 50, bench_planner.py --replan), past any replan's deadline.
_SEED_RANKING_GAP = 0.1
# A plan whose cost exceeds a feasible tracking seed's by more than this factor is poor (the
# solve from that seed costs at most about the seed's: measured on issue 22's starts, 0.30
# against seeds of 0.34).
_POOR_COST_RATIO = 1.1
# A refinement on the requested grid whose cost exceeds its coarse solution's by more than
# this factor was misled (the two grids' costs of one plan differ by percents): it is solved
# again from a fresh seed of its sides (SideSearch.refine).
_REFINE_COST_RATIO = 2.0
# Retry seeds: the tracking law at these gain scales, then the fitted seed (see the module
# docstring).
_RETRY_GAINS = (1.0, 0.5)


def blocking_obstacles(problem: PlanningProblem, margin: float = 0.0) -> list[int]:
    """Obstacles whose inflated disc the reference itself enters (their side is a choice).

    With ``margin`` [m]: comes within ``margin`` of.
    """
    if problem.obstacles.shape[0] == 0:
        return []
    t = np.linspace(0.0, problem.horizon, 8 * problem.nodes + 1)
    pos = problem.source.sample(t)[0][:, :2]
    centres = problem.centres(t)
    d = np.hypot(pos[:, None, 0] - centres[..., 0],
                 pos[:, None, 1] - centres[..., 1]) - problem.rho - margin
    return [int(j) for j in np.flatnonzero(np.min(d, axis=0) < 0.0)]


def _node_offsets(problem: PlanningProblem, j: int) -> FloatArray:
    """``p_d(t_k) - o_j(t_k)`` at the grid nodes, shape (N + 1, 2) [m]."""
    return problem.grid.states[:, :2] - problem.centres(problem.grid.t)[:, j]


def reference_clearance(problem: PlanningProblem, j: int) -> float:
    """Smallest ``|p_d - o_j| - rho_j`` over the reference's grid nodes [m]."""
    return float(np.min(np.hypot(*_node_offsets(problem, j).T)) - problem.rho[j])


def clusters(problem: PlanningProblem, gap: float = 0.0) -> list[list[int]]:
    """Group the obstacles whose inflated discs overlap (transitively), in index order.

    Moving discs count as overlapping when they do at some grid node's time; with ``gap``
    [m], also discs less than ``gap`` apart (a passage that narrow is not searched).
    """
    rho = problem.rho
    m = problem.obstacles.shape[0]
    centres = problem.centres(problem.grid.t) if problem.moving else problem.obstacles[None, :, :2]
    parent = list(range(m))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a in range(m):
        for b in range(a + 1, m):
            distance = np.min(np.hypot(*(centres[:, a] - centres[:, b]).T))
            if distance < rho[a] + rho[b] + gap:
                parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for i in range(m):
        groups.setdefault(find(i), []).append(i)
    return sorted(groups.values())


def closest_reference_node(problem: PlanningProblem, j: int) -> int:
    """Return the grid node where the reference comes closest to obstacle ``j``."""
    return int(np.argmin(np.hypot(*_node_offsets(problem, j).T)))


def _side_normal(problem: PlanningProblem, j: int, k: int) -> FloatArray:
    """Left normal of the reference's motion relative to obstacle ``j`` at node ``k``.

    For a still obstacle, the left of the reference's direction; for a moving one, the left of
    the relative velocity (so that 'left'/'right' of a crossing obstacle tell passing behind
    it from passing in front of it).
    """
    theta = problem.grid.states[k, 2]
    direction = np.array([math.cos(theta), math.sin(theta)])
    if problem.moving:
        i = min(k, problem.nodes - 1)
        speed = float(problem.grid.controls[i, 0])
        t = problem.grid.t[[i, i + 1]]
        centre_velocity = np.diff(problem.centres(t)[:, j], axis=0)[0] / (t[1] - t[0])
        relative = speed * direction - centre_velocity
        if np.hypot(*relative) > 1e-9:
            direction = relative / np.hypot(*relative)
    return np.array([-direction[1], direction[0]])


def natural_side(problem: PlanningProblem, j: int) -> int:
    """Return the side away from the obstacle's centre, seen from the reference (tie: left)."""
    k = closest_reference_node(problem, j)
    offset = float(_side_normal(problem, j, k) @ -_node_offsets(problem, j)[k])
    return RIGHT if offset > 1e-9 else LEFT


def path_sides(problem: PlanningProblem, states: FloatArray) -> tuple[str, ...]:
    """Side ('left'/'right' of the reference's direction) on which ``states`` pass each obstacle.

    Taken at the grid node where the reference comes closest to the obstacle (for a moving
    obstacle, relative to the reference's motion relative to it: see ``_side_normal``).
    """
    sides = []
    centres = problem.centres(problem.grid.t)
    for j in range(problem.obstacles.shape[0]):
        k = closest_reference_node(problem, j)
        offset = float(_side_normal(problem, j, k) @ (states[k, :2] - centres[k, j]))
        sides.append(SIDE_NAMES[LEFT if offset >= 0.0 else RIGHT])
    return tuple(sides)


def coarse_nodes_for(problem: PlanningProblem, blocking: Sequence[int],
                     options: PlannerOptions) -> int:
    """Return the intervals of the coarse grid (about half an inflated radius of travel)."""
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


def keeps_sides(problem: PlanningProblem, u: FloatArray, assign: Mapping[int, int]) -> bool:
    """Whether the roll-out of ``u`` passes every assigned obstacle on its assigned side."""
    states = TimedTrajectory.from_rollout(problem.grid.t, problem.initial_state, u).states
    sides = path_sides(problem, states)
    return all(sides[j] == SIDE_NAMES[side] for j, side in assign.items() if side)


def subproblem(problem: PlanningProblem, keep: Sequence[int]) -> PlanningProblem:
    """Return the problem with only the obstacles ``keep`` (a relaxation: lower optimum)."""
    return problem.subset(keep)


def describe_sides(kk: tuple[int, ...]) -> str:
    """Return the sides of a key as 'left,right,-' ('-' for undecided)."""
    return ','.join(SIDE_NAMES.get(s, '-') for s in kk)


def forced_sides(problem: PlanningProblem,
                 sides: Mapping[int, int | str] | Sequence[int | str | None] | None
                 ) -> dict[int, int]:
    """Validate the caller's forced sides into obstacle index -> LEFT or RIGHT."""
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
class SearchOutcome:
    """What :meth:`SideSearch.run` found: the best feasible solve on the requested grid.

    ``retries``: solves from other seeds because the best was poor; ``poor``: why the plan
    kept is still poor (:func:`poor_plan`; '' when it is not).
    """

    best: SolveOutcome
    transcription: ShootingTranscription
    candidates: tuple[SideCandidate, ...]
    total_iterations: int
    retries: int = 0
    poor: str = ''


def end_gap(tr: ShootingTranscription, u: FloatArray) -> float:
    """Distance from the roll-out's end to the reference's end on ``tr``'s grid [m]."""
    end = tr.rollout(u)[-1]
    return float(math.hypot(end[0] - tr.ref_states[-1, 0], end[1] - tr.ref_states[-1, 1]))


def reference_end_clear(problem: PlanningProblem) -> bool:
    """Whether the reference's end lies outside every inflated obstacle at the horizon."""
    if not problem.obstacles.shape[0]:
        return True
    end = problem.grid.states[-1, :2]
    centres = problem.centres([problem.horizon])[0]
    return bool(np.all(np.hypot(end[0] - centres[:, 0], end[1] - centres[:, 1])
                       > problem.rho))


def far_from_end(tr: ShootingTranscription, out: SolveOutcome,
                 options: PlannerOptions) -> bool:
    """Whether ``out`` ends farther than ``poor_end_gap`` from a reachable reference end."""
    return end_gap(tr, out.u) > options.poor_end_gap and reference_end_clear(tr.problem)


def poor_plan(tr: ShootingTranscription, out: SolveOutcome | None, bound: float,
              options: PlannerOptions) -> str:
    """Why ``out`` is a poor local minimum of (7)-(10) ('' when it is not).

    Poor: no feasible plan; an end farther than ``options.poor_end_gap`` from the
    reference's end where that end is clear of the obstacles (:func:`far_from_end`); a cost
    above ``_POOR_COST_RATIO`` times ``bound`` (the cost of a feasible seed: inf when none).
    """
    if out is None or not out.feasible:
        return 'no feasible plan'
    if far_from_end(tr, out, options):
        return (f"its end is {end_gap(tr, out.u):.3f} m from the reference's end "
                f'(poor_end_gap {options.poor_end_gap:g} m)')
    if out.cost > _POOR_COST_RATIO * bound:
        return f"its cost {out.cost:.6g} exceeds a feasible seed's {bound:.6g}"
    return ''


def _score(out: SolveOutcome) -> float:
    """Cost of a feasible solve, inf otherwise (the ranking of the search)."""
    return out.cost if out.feasible else math.inf


class SideSearch:
    """Choose the side of each obstacle that the reference enters (module docstring).

    Parameters
    ----------
    problem : PlanningProblem
    options : PlannerOptions
    forced : dict of int to int
        Obstacle index -> LEFT or RIGHT, fixed by the caller (see :func:`forced_sides`).
    seed : ndarray, shape (N, 2), optional
        Controls to start the solve on the requested grid from (a shifted previous plan):
        tried first, and the search on the coarse grid only when it fails or changes sides.
    """

    def __init__(self, problem: PlanningProblem, options: PlannerOptions,
                 forced: dict[int, int]) -> None:
        self.problem = problem
        self.options = options
        self.forced = dict(forced)
        self.n_obs = problem.obstacles.shape[0]
        # Overlapping inflated discs cannot be passed between: each cluster is one decision.
        # With seed ranking, discs closer than the gap are one cluster too, and a disc that
        # the reference comes within half the gap of (say, between two such discs) is a
        # decision.
        gap = _SEED_RANKING_GAP if options.side_ranking == 'seed' else 0.0
        self.entered = set(blocking_obstacles(problem, 0.5 * gap))
        groups = [c for c in clusters(problem, gap) if self.entered & set(c)]
        for c in groups:  # a forced member decides its cluster
            side = next((self.forced[j] for j in c if j in self.forced), None)
            if side is not None:
                self.forced.update({j: self.forced.get(j, side) for j in c})
        self.decisions = [c for c in groups if not any(j in self.forced for j in c)]
        blocking = [j for c in self.decisions for j in c if j in self.entered]
        coarse_n = (coarse_nodes_for(problem, blocking, options) if blocking
                    else problem.nodes)
        self.coarse = problem if coarse_n == problem.nodes else problem.regrid(coarse_n)
        # Coarse solves only rank side combinations: a looser tolerance and the smooth rows
        # (the same inflation for every combination) are enough. On the requested grid too:
        # the chosen ones are then refined on the exact rows from there.
        self.coarse_options = dataclasses.replace(options, ftol=max(options.ftol, 1e-6),
                                                  between='samples')
        # From a coarse solution the exact rows alone converge in fewer iterations than the
        # two phases (the smooth phase pays off only from a seed), and rows are needed only
        # near the warm start (see _WARM_BUFFER).
        self.warm_options = dataclasses.replace(
            options, two_phase=False,
            constraint_buffer=min(options.constraint_buffer, _WARM_BUFFER))
        self.tr_coarse = ShootingTranscription(self.coarse)
        self.tr_fine = (self.tr_coarse if self.coarse is problem
                        else ShootingTranscription(problem))
        self.total_iterations = 0
        self.outcomes: dict[tuple[int, ...], SolveOutcome] = {}
        self.assigns: dict[tuple[int, ...], dict[int, int]] = {}
        self.bounds: dict[tuple[int, ...], float] = {}
        self.lower: dict[tuple[int, int], float] = {}
        self.relaxations: dict[int, ShootingTranscription] = {}
        self.refined: dict[tuple[int, ...], SolveOutcome] = {}
        self.seeds: dict[tuple[int, ...], FloatArray] = {}  # coarse seeds made for ranking
        self.retried: list[SolveOutcome] = []  # solves from other seeds of a poor plan
        self.poor = ''
        self.deadline = (None if options.time_limit is None
                         else time.perf_counter() + options.time_limit)

    # -- one solve -----------------------------------------------------------------------------

    def key(self, assign: Mapping[int, int]) -> tuple[int, ...]:
        """Return the side of every obstacle (0: not decided) as a hashable key."""
        return tuple(int(assign.get(j, 0)) for j in range(self.n_obs))

    def solve_once(self, tr: ShootingTranscription, seed_sides: Mapping[int, int],
                   opts: PlannerOptions, u0: FloatArray | None = None,
                   limited: bool = True) -> SolveOutcome:
        """One SLSQP solve from ``u0`` (or a seed round ``seed_sides``), counted.

        ``limited``: stopped at the time limit (the first refinement is not: a plan late is
        better than none).
        """
        u0 = side_seed(tr, seed_sides, opts) if u0 is None else u0
        if opts is self.coarse_options:  # a tolerance relative to the cost's scale
            opts = dataclasses.replace(opts, ftol=max(opts.ftol,
                                                      _COARSE_RTOL * tr.objective(u0)))
        out = solve_from_seed(tr, u0, opts, self.deadline if limited else None)
        self.total_iterations += out.iterations
        return out

    def expired(self) -> bool:
        """Whether the time limit (``options.time_limit``) has passed."""
        return self.deadline is not None and time.perf_counter() > self.deadline

    def evaluate(self, assign: dict[int, int]) -> float:
        """Solve one side combination on the coarse grid (once) and return its score."""
        kk = self.key(assign)
        if kk not in self.outcomes:
            self.outcomes[kk] = self.solve_once(self.tr_coarse, assign, self.coarse_options,
                                                self.seeds.pop(kk, None))
            self.assigns[kk] = assign
        return _score(self.outcomes[kk])

    def expand(self, combo: Sequence[int]) -> dict[int, int]:
        """Sides per obstacle of one side per decision, plus the forced ones."""
        out = {j: side for c, side in zip(self.decisions, combo) for j in c}
        out.update(self.forced)
        return out

    def relax(self, i: int, side: int) -> None:
        """Solve decision ``i`` alone on ``side`` (a relaxation: a lower bound)."""
        members = {j for c in self.decisions for j in c}
        keep = [j for j in range(self.n_obs) if j not in members] + list(self.decisions[i])
        if i not in self.relaxations:
            self.relaxations[i] = ShootingTranscription(subproblem(self.coarse, keep))
        seed_sides = {keep.index(j): sd for j, sd in self.forced.items() if j in keep}
        seed_sides.update({keep.index(j): side for j in self.decisions[i]})
        out = self.solve_once(self.relaxations[i], seed_sides, self.coarse_options)
        self.lower[i, side] = out.cost if out.feasible else 0.0

    def bound(self, combo: tuple[int, ...]) -> float:
        """Largest relaxation cost known for the sides of ``combo`` (0 when none)."""
        return max((self.lower.get((i, sd), 0.0) for i, sd in enumerate(combo)), default=0.0)

    # -- the search ----------------------------------------------------------------------------

    def natural(self) -> list[int]:
        """Return the side away from each decision's most violated centre."""
        return [natural_side(self.problem,
                             min((j for j in c if j in self.entered),
                                 key=lambda j: reference_clearance(self.problem, j)))
                for c in self.decisions]

    def enumerate_combinations(self, natural: list[int]) -> None:
        """All combinations from the natural sides outwards, pruned by relaxation bounds."""
        combos = sorted(itertools.product((LEFT, RIGHT), repeat=len(self.decisions)),
                        key=lambda c: sum(sd != nat for sd, nat in zip(c, natural)))
        best = math.inf
        for combo in combos:
            if self.outcomes and self.expired():
                break
            assign = self.expand(combo)
            limit = best * (1.0 + self.options.side_tolerance)
            for i, sd in enumerate(combo):
                if (len(self.decisions) > 1 and sd != natural[i] and (i, sd) not in self.lower
                        and self.bound(combo) <= limit < math.inf):
                    self.relax(i, sd)
            self.bounds[self.key(assign)] = self.bound(combo)
            if self.bound(combo) > limit:
                self.assigns[self.key(assign)] = assign
                continue
            best = min(best, self.evaluate(assign))

    def greedy_flips(self, natural: list[int]) -> None:
        """Too many combinations to enumerate: single flips from the natural sides."""
        current = list(natural)
        best = self.evaluate(self.expand(current))
        for i in range(len(self.decisions)):
            if self.expired():
                break
            flipped = current[:i] + [-current[i]] + current[i + 1:]
            cost = self.evaluate(self.expand(flipped))
            if cost < best:
                current, best = flipped, cost

    def rank_by_seeds(self, natural: list[int]) -> None:
        """``side_ranking='seed'``: solve on the coarse grid only the cheapest seeds.

        Every combination (beyond ``max_side_combinations``: the natural sides and their
        single flips) is ranked by the cost (7) of its seed on the coarse grid; the cheapest
        is solved, and the next ones only while the solves fail.
        """
        if 2 ** len(self.decisions) <= self.options.max_side_combinations:
            combos = list(itertools.product((LEFT, RIGHT), repeat=len(self.decisions)))
        else:
            combos = [tuple(natural)] + [tuple(natural[:i] + [-natural[i]] + natural[i + 1:])
                                         for i in range(len(self.decisions))]
        costs = []
        for combo in combos:
            assign = self.expand(combo)
            u0 = self.seeds[self.key(assign)] = side_seed(self.tr_coarse, assign,
                                                          self.coarse_options)
            costs.append((self.tr_coarse.objective(u0), combo))
            self.assigns[self.key(assign)] = assign
        for _, combo in sorted(costs):
            if self.outcomes and self.expired():
                break
            if self.evaluate(self.expand(combo)) < math.inf:
                break

    def refine(self, kk: tuple[int, ...]) -> None:
        """Solve combination ``kk`` on the requested grid from its coarse solution."""
        out = self.outcomes[kk]
        u0 = (out.u if self.tr_fine is self.tr_coarse
              else warm_start(out.u, self.coarse, self.tr_fine))
        first = not self.refined
        fine = self.solve_once(self.tr_fine, {}, self.warm_options, u0, limited=not first)
        diverged = out.feasible and fine.cost > _REFINE_COST_RATIO * max(out.cost, 1e-12)
        if not fine.feasible or diverged or (
                self.deadline is None and not keeps_sides(self.problem, fine.u,
                                                          self.assigns[kk])):
            # The warm start misled the solve (infeasible, round another side, or to a cost
            # far above the coarse solution it started from: SLSQP lost its way, e.g. on
            # incompatible linearised rows, and stopped at a plan that drives off, 11.5 m
            # from the reference's end at 230 times the coarse cost): a fresh seed for these
            # sides, and the better of the two. (Under a deadline a feasible solve round other
            # sides is kept: it is a plan, and the fresh one is costly.)
            fresh = self.solve_once(self.tr_fine, self.assigns[kk], self.options,
                                    limited=not first)
            if _score(fresh) < _score(fine):
                fine = fresh
        self.refined[kk] = fine

    def run(self, seed: FloatArray | None = None) -> SearchOutcome:
        """Search the sides, refine the best few; raise SolverError if none is feasible.

        Then a poor plan is solved again from other seeds (:meth:`retry_poor`).
        """
        if seed is not None and self.warm_started(seed):
            self.retry_poor()
            return self._outcome()
        natural = self.natural()
        if not self.decisions or not self.options.side_search:
            self.evaluate(self.expand(natural))
        elif self.options.side_ranking == 'seed':
            self.rank_by_seeds(natural)
        elif 2 ** len(self.decisions) <= self.options.max_side_combinations:
            self.enumerate_combinations(natural)
        else:
            self.greedy_flips(natural)
        ranked = sorted(self.outcomes, key=lambda kk: _score(self.outcomes[kk]))
        best_coarse = _score(self.outcomes[ranked[0]])
        limit = best_coarse * (1.0 + self.options.side_tolerance)
        chosen = [kk for kk in ranked if _score(self.outcomes[kk]) <= limit]
        for kk in chosen[:self.options.max_refined] or ranked[:1]:
            self.refine(kk)
        for kk in ranked:  # none of the best few worked on the full grid: the others, in order
            if any(out.feasible for out in self.refined.values()) or self.expired():
                break
            if kk not in self.refined and self.outcomes[kk].feasible:
                self.refine(kk)
        self.retry_poor()
        return self._outcome()

    def best(self) -> SolveOutcome | None:
        """Return the feasible solve of least cost on the requested grid so far (None: none)."""
        feasible = [out for out in list(self.refined.values()) + self.retried if out.feasible]
        return min(feasible, key=lambda out: out.cost) if feasible else None

    def retry_seeds(self, best: SolveOutcome | None) -> Iterator[FloatArray]:
        """Other seeds on the requested grid for the sides of ``best`` (natural: none).

        The tracking seed of those sides' pushed path at each of ``_RETRY_GAINS``, then the
        fitted seed (``solver.side_seed`` without the tracking one); built as they are asked.
        """
        assign = next((self.assigns[kk] for kk, out in self.refined.items() if out is best),
                      None)
        if assign is None and best is not None:  # a retry's plan: the sides it passes on
            sides = path_sides(self.problem, self.tr_fine.rollout(best.u))
            assign = self.expand(self.natural())
            assign.update({j: (LEFT if sides[j] == 'left' else RIGHT)
                           for c in self.decisions for j in c})
        elif assign is None:
            assign = self.expand(self.natural())
        target, controls = pushed_path(self.tr_fine, assign, self.options)
        for gain in _RETRY_GAINS:
            yield tracking_seed(self.tr_fine, target, controls, gain)
        yield side_seed(self.tr_fine, assign,
                        dataclasses.replace(self.options, tracking_seed=False))

    def retry_poor(self) -> None:
        """Solve from other seeds while the best plan is poor (:func:`poor_plan`).

        Only from a start off the reference's start (elsewhere the retry seeds are the
        search's own). At most ``options.retry_seeds`` solves, in the order of
        :meth:`retry_seeds`, until the best is not poor, within the ``time_limit``; when there
        is no plan or it ends far from the reference's end (such a plan does not do the job),
        the first retry gets at least one more ``time_limit`` of its own. Sets ``self.poor``
        to why the best is still poor ('' when it is not).
        """
        if not self.options.retry_seeds:
            return
        best = self.best()
        if not off_path(self.problem.initial_state, self.tr_fine.ref_states[0]):
            # A start on the reference's start: the search's seeds start on their paths and
            # the closed-loop seed of a path from its own start is the open-loop one, so no
            # retry (it would repeat the search: a problem with no plan took 5.7 s instead
            # of 3.7 s to refuse); a poor plan is still said.
            self.poor = poor_plan(self.tr_fine, best, math.inf, self.options)
            return
        seeds = self.retry_seeds(best)
        first = next(seeds)  # the bound: its cost when it clears the obstacles
        bound = (self.tr_fine.objective(first)
                 if seed_entry(self.tr_fine, first) >= -self.options.clearance_tolerance
                 else math.inf)
        self.poor = poor_plan(self.tr_fine, best, bound, self.options)
        tried: list[FloatArray] = []
        pending: FloatArray | None = first
        while self.poor and len(self.retried) < self.options.retry_seeds:
            u0 = pending if pending is not None else next(seeds, None)
            pending = None
            if u0 is None:
                break
            if any(np.array_equal(u0, other) for other in tried):
                continue
            urgent = not self.retried and (best is None
                                           or far_from_end(self.tr_fine, best, self.options))
            if urgent and self.deadline is not None:
                # A plan that does not do the job: the first retry gets at least one more
                # time_limit (it takes 10-30 ms where it helps; bounded so that a hard
                # problem cannot hold a replan for seconds).
                self.deadline = max(self.deadline,
                                    time.perf_counter() + (self.options.time_limit or 0.0))
            elif self.expired():
                break
            tried.append(u0)
            self.retried.append(self.solve_once(self.tr_fine, {}, self.options, u0))
            best = self.best()
            self.poor = poor_plan(self.tr_fine, best, bound, self.options)

    def warm_started(self, seed: FloatArray) -> bool:
        """Solve on the requested grid from ``seed`` alone; False when that is not enough.

        Accepted when feasible and every decision keeps the side the seed passes it on (a
        replan keeps its sides; a new obstacle on the path goes to the full search).
        """
        seed = self.problem.limits.clip(np.asarray(seed, dtype=float).reshape(-1, 2))
        states = self.tr_fine.rollout(seed)
        seed_sides = path_sides(self.problem, states)
        g = self.tr_fine.all_clearances(seed, states, screen=0.0)
        if g.size and float(np.min(g)) < -_SEED_ENTRY:
            return False  # the seed runs into an obstacle (a new one?): its side is open
        out = self.solve_once(self.tr_fine, {}, self.warm_options, seed)
        if not out.feasible:
            return False
        assign = {j: (LEFT if seed_sides[j] == 'left' else RIGHT)
                  for c in self.decisions for j in c}
        if assign and not keeps_sides(self.problem, out.u, assign):
            return False
        kk = self.key(assign)
        self.outcomes[kk] = self.refined[kk] = out
        self.assigns[kk] = assign
        return True

    def _outcome(self) -> SearchOutcome:
        outcomes, bounds, refined = self.outcomes, self.bounds, self.refined
        candidates = tuple(
            SideCandidate(kk, bounds.get(kk, math.nan),
                          _score(outcomes[kk]) if kk in outcomes else math.nan,
                          _score(refined[kk]) if kk in refined else math.nan)
            for kk in sorted(self.assigns, key=lambda kk: (
                _score(outcomes[kk]) if kk in outcomes else math.inf, bounds.get(kk, 0.0))))
        best = self.best()
        if best is None:
            closest = max(list(refined.values()) + self.retried, key=lambda out: out.min_g)
            retried = (f' and {len(self.retried)} retry seed(s)' if self.retried else '')
            raise SolverError(
                f'SLSQP found no path that satisfies eq. (9): the best roll-out still comes '
                f'{-closest.min_g:.4f} m inside R + r + epsilon after {closest.iterations} '
                f'iterations ("{closest.status}"); sides tried: '
                f'{[describe_sides(kk) for kk in refined]}{retried}')
        return SearchOutcome(best, self.tr_fine, candidates, self.total_iterations,
                             len(self.retried), self.poor)
