"""Errors of the planner: ill-posed input and solver failure, all ``ValueError`` subclasses.

Every message names the offending argument and value, so a node can log it as it is and a
caller can tell a bad request (``InfeasibleProblemError``) from a solver that gave up
(``SolverError``). None of them ever comes with a path that violates eq. (9).
"""


class PlanningError(ValueError):
    """Base class: the planning problem of eq. (7)-(10) is ill-posed or could not be solved."""


class InfeasibleProblemError(PlanningError):
    """The problem has no admissible solution.

    For instance the start lies inside an inflated obstacle (eq. 9 fails at t = 0), or the
    bounds of eq. (6) exclude the reference speed.
    """


class SolverError(PlanningError):
    """SLSQP did not return a roll-out that satisfies eq. (9) and the bounds of eq. (6)."""
