"""The escape of the safety filter: the input of U_c that maximises the smallest barrier rate.

When no input satisfies the robust CBF condition (S) of :mod:`wmr_safety.safety` and some
barrier is measured outside the kept set (``h_i - e_h < 0``), the filter takes the input of
the box that maximises the smallest *normalised slack* of (S)::

    max_u  min_i  g_i(u),   g_i(u) = (a_i^T u - b_i) / |a_i|,   u in U_c,  u satisfies (S0)

with (S0) the rows of (S) where ``h_i - e_h`` is replaced by ``max(h_i - e_h, 0)``
(:func:`s0_rows`): the inside barriers are asked what (S) asks, the outside ones not to fall
in the worst case (docs/safety.md, "The fallback decides").

That is the LP ``max t`` s.t. ``g_i(u) >= t``, u in the polygon P of the box and (S0). Its
optimum is a vertex: two of P's edges, a P edge where two ``g`` are equal, or a point where
three ``g`` are equal; :func:`max_min_lp` enumerates those candidates (vectorised), so it is
exact, with no generic solver per tick.

Hysteresis (:func:`best_escape`): the escape direction (the signs of ``v`` and ``omega``)
chosen at one tick is held while (S) stays infeasible, unless the other side is better by
more than a given amount, so that odometry noise cannot flip the turn tick to tick.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import numpy as np

#: One constraint row (a_v, a_w, b): a_v v + a_w omega >= b.
Row = tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class EscapeProblem:
    """One max-min LP of the escape: the rows of (S), those of (S0), and a box.

    Attributes
    ----------
    rows : sequence of Row
        The rows of (S) whose normalised slacks are maximised (their smallest).
    hard : sequence of Row
        Rows the escape must satisfy ((S0), or none for a best effort).
    v_range, omega_range : tuple of 2 floats
        The box ``[v_lo, v_hi] x [omega_lo, omega_hi]`` [m/s, rad/s].
    """

    rows: Sequence[Row]
    hard: Sequence[Row]
    v_range: tuple[float, float]
    omega_range: tuple[float, float]


def s0_rows(rows: Sequence[Row], hs: Sequence[float], cbf_rate: float) -> list[Row]:
    """Return (S0): the rows of (S) with ``h - e_h`` replaced by ``max(h - e_h, 0)``.

    ``hs`` are the rows' ``h - e_h`` [m]; (S) carries ``-k_alpha (h - e_h)`` on its right, so
    a row with ``h - e_h < 0`` gets ``b + k_alpha (h - e_h)``: it asks the barrier not to fall.
    """
    return [(a_v, a_w, b + cbf_rate * min(h, 0.0)) for (a_v, a_w, b), h in zip(rows, hs)]


@functools.lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``i < j`` of ``n`` lines (cached: the per-tick sizes repeat)."""
    first, second = np.triu_indices(n, 1)
    return first, second


def max_min_lp(objective: Sequence[Row], hard: Sequence[Row], v_range: tuple[float, float],
               w_range: tuple[float, float], signs: tuple[float, float] | None = None
               ) -> tuple[float, float, float] | None:
    """Exact ``max_u min_i (o_i^T u - c_i)`` over the polygon of ``hard`` rows and the box.

    ``objective``: rows ``(o_v, o_w, c)``; ``hard``: rows ``(a_v, a_w, b)``, ``a^T u >= b``;
    the box ``v_range x w_range``; ``signs`` ``(s_v, s_w)``: also ``s_v v >= 0`` and ``s_w
    omega >= 0`` (0: free). The optimum of the LP ``max t, g_i(u) >= t, u in P`` is a vertex:
    two of P's edges, one edge where two ``g`` are equal, or a point where three are equal,
    so enumerating those candidates (and, harmlessly, a few more feasible points: any two
    equal-slack lines) is exact; vectorised with numpy. Returns ``(value, v, omega)``, None
    if P is empty.
    """
    v_lo, v_hi = v_range
    w_lo, w_hi = w_range
    lines: list[Row] = list(hard) + [(1.0, 0.0, v_lo), (-1.0, 0.0, -v_hi),
                                     (0.0, 1.0, w_lo), (0.0, -1.0, -w_hi)]
    if signs is not None:
        if signs[0] != 0.0:
            lines.append((signs[0], 0.0, 0.0))
        if signs[1] != 0.0:
            lines.append((0.0, signs[1], 0.0))
    # Equal-slack lines g_i - g_j = 0 as rows (o_i - o_j)^T u = c_i - c_j.
    diffs = [(oi[0] - oj[0], oi[1] - oj[1], oi[2] - oj[2])
             for i, oi in enumerate(objective) for oj in objective[i + 1:]]
    edges = np.array(lines + diffs, dtype=float)
    first, second = _pairs(len(edges))
    a0, a1, b = edges[first, 0], edges[first, 1], edges[first, 2]
    e0, e1, f = edges[second, 0], edges[second, 1], edges[second, 2]
    det = a0 * e1 - a1 * e0
    ok = np.abs(det) >= 1e-12
    det = np.where(ok, det, 1.0)
    v = ((b * e1 - a1 * f) / det)[ok]
    w = ((a0 * f - b * e0) / det)[ok]
    rows = edges[:len(lines)]
    feasible = np.all(rows[:, :1] * v + rows[:, 1:2] * w >= rows[:, 2:] - 1e-9, axis=0)
    if not feasible.any():
        return None
    v, w = v[feasible], w[feasible]
    if objective:
        obj = np.array(objective, dtype=float)
        values = np.min(obj[:, :1] * v + obj[:, 1:2] * w - obj[:, 2:], axis=0)
    else:
        values = np.full(len(v), math.inf)
    # The first candidate within 1e-12 of the best (deterministic ties).
    k = int(np.flatnonzero(values >= values.max() - 1e-12)[0])
    return float(values[k]), float(v[k]), float(w[k])


def best_escape(problems: Sequence[EscapeProblem], held: tuple[float, float] | None,
                hysteresis: float) -> tuple[float, float, float] | None:
    """Return the best ``(value, v, omega)`` of the max-min LPs of ``problems``, or None.

    ``value`` is the smallest normalised slack ``(a_i^T u - b_i) / |a_i|`` of the problem's
    rows at ``(v, omega)`` [m/s]. With a ``held`` direction ``(s_v, s_w)`` (signs, 0: free),
    the best solution on that side is taken unless the free optimum is better by more than
    ``hysteresis``. None: no problem has a feasible input.
    """
    free = None
    kept = None
    for problem in problems:
        objective = []
        for a_v, a_w, b in problem.rows:
            n = math.hypot(a_v, a_w)
            objective.append((a_v / n, a_w / n, b / n))
        sol = max_min_lp(objective, problem.hard, problem.v_range, problem.omega_range)
        if sol is not None and (free is None or sol[0] > free[0]):
            free = sol
        if held is None:
            continue
        restricted: tuple[float, float, float] | None = sol
        if sol is None or sol[1] * held[0] < 0.0 or sol[2] * held[1] < 0.0:
            # The free optimum is not on the held side: solve on that side.
            restricted = max_min_lp(objective, problem.hard, problem.v_range,
                                    problem.omega_range, held)
        if restricted is not None and (kept is None or restricted[0] > kept[0]):
            kept = restricted
    if kept is not None and free is not None and kept[0] >= free[0] - hysteresis:
        return kept
    return free
