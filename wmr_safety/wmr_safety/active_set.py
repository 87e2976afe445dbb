"""The safety filter's QP: the exact nearest point of a 2-D polygon (issue 11; issue 25 item 4).

The QP of :mod:`wmr_safety.safety`, ``min (u - u_nom)^T diag(R) (u - u_nom)`` subject to the
rows (S) and the input box, is, in the scaled coordinates ``w = (sqrt(R_v) v, sqrt(R_w)
omega)``, the Euclidean projection of ``p = w_nom`` onto the polygon ``P = {w : a_i^T w >=
b_i}``. It is two-dimensional: at the optimum at most two lines are active, and the optimum
is one of ``p`` (feasible), the projection of ``p`` onto one line, or the vertex of two lines.

Two exact solvers of it, with the same answer (the minimiser is unique):

- :func:`enumerate_nearest`, the enumeration of those candidates: ``p`` if feasible; else the
  projection onto each line ``p`` violates, in line order (optimal if feasible, since P lies
  in that half-plane); else the vertices of a violated line and another line, nearest first
  (at the optimum at least one active line is violated by ``p``); the first feasible one.
  Up to ``O(n^3)`` operations on ``n`` lines.
- :func:`nearest_point`, the dual active-set method of Goldfarb and Idnani (Math. Program. 27,
  1983) for the unit Hessian: from ``x = p`` with no active line, it takes the most violated
  line ``q`` and moves ``x`` along ``q``'s normal projected on the active lines' null space,
  raising ``q``'s multiplier and lowering the active ones (dropping one that reaches zero),
  until ``q`` holds; repeated until no line is violated. Every iterate is the optimum of the
  lines active so far (the duals stay feasible, the dual objective rises), so it ends at the
  optimum, or proves P empty when the violated line's normal is a non-positive combination
  of the active ones. In 2-D there are at most two active lines, so each step is a few
  scalar operations and a pass over the lines: ``O(n)`` per added line, typically two or
  three passes, in plain Python (no numpy: at these sizes a numpy call costs more than the
  arithmetic). The final point is recomputed from its active set with the enumeration's
  formulas (projection or vertex), so both solvers return the same floats on the same
  active set.

Feasibility tolerances: a line is violated at ``a^T x < b - 1e-9`` (:data:`TOLERANCE`); the
enumeration accepts a candidate with ``a^T x >= b - 1e-7`` (:data:`ACCEPT`), so on lines
within 1e-7 of each other (repeated or nearly parallel constraints) the two may differ by
that much; :func:`nearest_point`'s answer satisfies every line to 1e-9.
"""

from __future__ import annotations

import math
from typing import Sequence

#: One line (a0, a1, b) of the polygon: a0 w0 + a1 w1 >= b (scaled coordinates).
Line = tuple[float, float, float]

#: A line is violated at a point when ``a^T x < b - TOLERANCE``.
TOLERANCE = 1e-9
#: :func:`enumerate_nearest` accepts a candidate with ``a^T x >= b - ACCEPT``.
ACCEPT = 1e-7
# Lines with |det| below this are parallel (no vertex); |z|^2 below _NULL |a|^2: a normal in
# the span of the active ones.
_PARALLEL = 1e-12
_NULL = 1e-20


def _first(item: tuple[float, float, float]) -> float:
    return item[0]


def _feasible(lines: Sequence[Line], c0: float, c1: float) -> bool:
    for a0, a1, b in lines:
        if a0 * c0 + a1 * c1 < b - ACCEPT:
            return False
    return True


def enumerate_nearest(lines: Sequence[Line], p0: float, p1: float
                      ) -> tuple[float, float] | None:
    """Return the point of the polygon ``lines`` nearest ``(p0, p1)`` by enumeration; None: empty.

    The candidates of the module docstring, one at a time: ``p``, the projections onto the
    violated lines in line order, then their vertices with every other line by distance (a
    stable sort: of equal distances the first in line order); the first feasible one.
    """
    violated = [i for i, (a0, a1, b) in enumerate(lines) if a0 * p0 + a1 * p1 < b - TOLERANCE]
    if not violated:
        return p0, p1
    for i in violated:
        a0, a1, b = lines[i]
        t = (b - a0 * p0 - a1 * p1) / (a0 * a0 + a1 * a1)
        c0, c1 = p0 + t * a0, p1 + t * a1
        if _feasible(lines, c0, c1):
            return c0, c1
    vertices = []
    for i in violated:
        a0, a1, b = lines[i]
        for j, (e0, e1, f) in enumerate(lines):
            if j == i:
                continue
            det = a0 * e1 - a1 * e0
            if abs(det) < _PARALLEL:
                continue
            c0 = (b * e1 - a1 * f) / det
            c1 = (a0 * f - b * e0) / det
            vertices.append(((c0 - p0) ** 2 + (c1 - p1) ** 2, c0, c1))
    vertices.sort(key=_first)
    for _, c0, c1 in vertices:
        if _feasible(lines, c0, c1):
            return c0, c1
    return None


def _most_violated(lines: Sequence[Line], x0: float, x1: float) -> int:
    """Index of the line with the smallest ``a^T x - b`` below ``-TOLERANCE`` (-1: none)."""
    worst, index = -TOLERANCE, -1
    i = 0
    for a0, a1, b in lines:
        s = a0 * x0 + a1 * x1 - b
        if s < worst:
            worst, index = s, i
        i += 1
    return index


def nearest_point(lines: Sequence[Line], p0: float, p1: float
                  ) -> tuple[float, float] | None:
    """Return the point of the polygon ``lines`` nearest ``(p0, p1)``; None when it is empty.

    The dual active-set method of the module docstring. Exact: the same minimiser as
    :func:`enumerate_nearest` (to which it falls back if it has not ended after ``4 n + 8``
    steps, a guard against a rounding cycle; never seen).
    """
    q = _most_violated(lines, p0, p1)
    if q < 0:
        return p0, p1
    # The first step (no line active yet): the projection onto the most violated line.
    a0, a1, b = lines[q]
    norm = a0 * a0 + a1 * a1
    if norm == 0.0:
        return None                                # 0 >= b > 0: empty
    t = (b - a0 * p0 - a1 * p1) / norm
    x0, x1 = p0 + t * a0, p1 + t * a1
    active = [q]                 # at most 2 lines, linearly independent
    lam = [t]                    # their multipliers, >= 0
    steps = 4 * len(lines) + 8
    q = _most_violated(lines, x0, x1)
    while q >= 0:
        c0, c1, bq = lines[q]
        lam_q = 0.0
        while True:
            steps -= 1
            if steps < 0:
                return enumerate_nearest(lines, p0, p1)
            # z: q's normal projected on the active lines' null space; r: its coefficients
            # on the active normals (n_q = N r + z).
            if not active:
                z0, z1, r = c0, c1, ()
            elif len(active) == 1:
                e0, e1, _ = lines[active[0]]
                coef = (c0 * e0 + c1 * e1) / (e0 * e0 + e1 * e1)
                z0, z1, r = c0 - coef * e0, c1 - coef * e1, (coef,)
            else:
                e0, e1, _ = lines[active[0]]
                g0, g1, _ = lines[active[1]]
                det = e0 * g1 - e1 * g0
                z0 = z1 = 0.0
                r = ((c0 * g1 - c1 * g0) / det, (e0 * c1 - e1 * c0) / det)
            zz = z0 * c0 + z1 * c1
            full = math.inf
            if zz > _NULL * (c0 * c0 + c1 * c1):
                full = (bq - c0 * x0 - c1 * x1) / zz
            partial, drop = math.inf, -1
            for k, coef in enumerate(r):
                if coef > 0.0 and lam[k] / coef < partial:
                    partial, drop = lam[k] / coef, k
            if full == math.inf and partial == math.inf:
                return None                        # n_q <= 0 on the active normals: empty
            step = min(full, partial)
            if step > 0.0 and (z0 != 0.0 or z1 != 0.0):
                x0 += step * z0
                x1 += step * z1
            for k, coef in enumerate(r):
                lam[k] -= step * coef
            lam_q += step
            if full <= partial:
                active.append(q)
                lam.append(lam_q)
                break
            del active[drop]
            del lam[drop]
        # The exact point of the active set (the enumeration's formulas).
        if len(active) == 1:
            a0, a1, b = lines[active[0]]
            t = (b - a0 * p0 - a1 * p1) / (a0 * a0 + a1 * a1)
            x0, x1 = p0 + t * a0, p1 + t * a1
        else:
            a0, a1, b = lines[active[0]]
            e0, e1, f = lines[active[1]]
            det = a0 * e1 - a1 * e0
            x0 = (b * e1 - a1 * f) / det
            x1 = (a0 * f - b * e0) / det
        q = _most_violated(lines, x0, x1)
    return x0, x1
