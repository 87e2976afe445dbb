"""Oracles shared by the scan filter's tests (issue 25 item 4): the QP by enumeration.

The safety filter's QP (:mod:`wmr_safety.safety`) in its scaled coordinates is the nearest
point of a polygon ``{w : a_i^T w >= b_i}`` to the nominal input. :func:`enumerate_qp` solves
it as the filter did before the dual active-set method of :mod:`wmr_safety.active_set`, one
candidate at a time, written here independently of that module. Imported by
``test_scan_filter_fast.py`` and ``test_scan_barrier_exact.py`` (this directory on
``sys.path``, as ``wmr_planner/test`` imports its ``planner_oracle``).
"""

#: The disturbance and odometry bounds of the scan filter's tests.
BOUNDS = {'disturbance_bound_v': 0.1, 'disturbance_bound_omega': 0.6,
          'odom_error_xy': 0.01, 'odom_error_theta': 0.02}


def enumerate_qp(lines, p0, p1, tol=1e-9, accept=1e-7):
    """Solve the 2-D QP (scaled coordinates) by active-set enumeration, one candidate a time.

    ``p`` itself when no line is violated by more than ``tol``; else the projection onto each
    violated line in line order, then the vertices of a violated line with every other line
    (parallel ones skipped, ``|det| < 1e-12``) nearest first; the first candidate where every
    line holds to ``accept`` (the filter's enumeration: 1e-7). None: the polygon is empty.
    """
    def feasible(c0, c1):
        return all(a0 * c0 + a1 * c1 >= b - accept for a0, a1, b in lines)
    violated = [i for i, (a0, a1, b) in enumerate(lines) if a0 * p0 + a1 * p1 < b - tol]
    if not violated:
        return p0, p1
    for i in violated:
        a0, a1, b = lines[i]
        t = (b - a0 * p0 - a1 * p1) / (a0 * a0 + a1 * a1)
        if feasible(p0 + t * a0, p1 + t * a1):
            return p0 + t * a0, p1 + t * a1
    vertices = []
    for i in violated:
        a0, a1, b = lines[i]
        for j, (e0, e1, f) in enumerate(lines):
            det = a0 * e1 - a1 * e0
            if j == i or abs(det) < 1e-12:
                continue
            c0, c1 = (b * e1 - a1 * f) / det, (a0 * f - b * e0) / det
            vertices.append(((c0 - p0) ** 2 + (c1 - p1) ** 2, c0, c1))
    vertices.sort(key=lambda item: item[0])
    for _, c0, c1 in vertices:
        if feasible(c0, c1):
            return c0, c1
    return None
