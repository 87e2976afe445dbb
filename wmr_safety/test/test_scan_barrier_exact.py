"""Issue 25 item 4: the fast scan rows, held check and QP equal straightforward references.

The references are written from the math of :mod:`wmr_safety.scan_barrier`'s docstring
(here: per sector, per return, plain Python with ``math.hypot``) and from the active-set
enumeration of the filter's QP (one candidate at a time; ``safety_qp_oracle.enumerate_qp``,
shared with ``test_scan_filter_fast.py``; :mod:`wmr_safety.active_set` now solves it by the
dual active-set method), so that a vectorisation or a solver that
changes a row, a tightening, a left-out row, a slack or a QP solution by more than 1e-12
fails on some of a few hundred random scans, poses and line sets.
"""

import math
import pathlib
import sys

import numpy as np
import pytest

from wmr_common.unicycle import ActuatorLimits
from wmr_safety import active_set
from wmr_safety.safety import SafetyConfig, SafetyFilter

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from safety_qp_oracle import BOUNDS, enumerate_qp  # noqa: E402, I100


def _reference_rows(bar, points, origin, q, heading):
    """Return each sector's nearest return within reach, its row and tau (the docstring's math)."""
    qx, qy = q
    co, si = heading
    off = bar.inflated + bar.e_h
    k = bar.cbf_rate
    groups = {}
    for x, y in points:
        angle = math.atan2(y - origin[1], x - origin[0])
        g = min(int((angle + math.pi) * (bar.sectors / (2.0 * math.pi))), bar.sectors - 1)
        groups.setdefault(g, []).append((x, y))
    rows = []
    for g in sorted(groups):
        pts = groups[g]
        dists = [math.hypot(qx - x, qy - y) for x, y in pts]
        i = min(range(len(pts)), key=dists.__getitem__)
        d_k = dists[i]
        if d_k * d_k >= bar.reach * bar.reach:
            continue

        def normal(x, y, d):
            return ((qx - x) / d, (qy - y) / d) if d > 0.0 else (co, si)
        n_k = normal(*pts[i], d_k)
        taus = []
        for spread in (bar.spread, bar.spread_slow):
            tau = 0.0
            for (x, y), d_j in zip(pts, dists):
                n_j = normal(x, y, d_j)
                gap = math.hypot(n_j[0] - n_k[0], n_j[1] - n_k[1])
                tau = max(tau, gap * spread - k * (max(d_j, off) - max(d_k, off)))
            taus.append(tau)
        a_v = n_k[0] * co + n_k[1] * si
        a_w = bar.look_ahead * (n_k[1] * co - n_k[0] * si)
        base = k * (off - d_k) + abs(a_v) * bar.dbar_v + abs(a_w) * bar.dbar_w
        b, b_slow = base + taus[0] + bar.margin, base + taus[1] + bar.margin_slow
        v_lo, v_hi, w_lo, w_hi = bar.box
        least_w = min(a_w * w_lo, a_w * w_hi)
        if (min(a_v * v_lo, a_v * v_hi) + least_w < b
                or min(a_v * bar.slow_box[0], a_v * bar.slow_box[1]) + least_w < b_slow):
            rows.append((a_v, a_w, b, b_slow, d_k - off, f'scan {g}'))
    return rows


def _reference_slack(bar, points, q, heading, v, omega):
    """Return the smallest slack of every return's own row (S_j), full and slow margins."""
    co, si = heading
    off = bar.inflated + bar.e_h
    least = math.inf
    for x, y in points:
        rx, ry = x - q[0], y - q[1]
        d = math.hypot(rx, ry)
        bx, by = (rx * co + ry * si) / d, (-rx * si + ry * co) / d
        value = bar.cbf_rate * (d - off) - (bx * v + by * bar.look_ahead * omega
                                            + abs(bx) * bar.dbar_v
                                            + abs(by) * bar.look_ahead * bar.dbar_w)
        least = min(least, value)
    return least - bar.margin, least - bar.margin_slow


def _scene(rng):
    """Draw a random pose and scan: returns clustered near q, and far ones."""
    pose = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
    qx, qy = pose[0] + 0.05 * math.cos(pose[2]), pose[1] + 0.05 * math.sin(pose[2])
    n = int(rng.integers(1, 200))
    r = rng.uniform(0.05, 1.5, n) ** rng.uniform(0.5, 2.0)
    phi = rng.uniform(-math.pi, math.pi) + rng.uniform(-1.0, 1.0, n) * rng.uniform(0.3, 3.2)
    points = np.column_stack([qx + r * np.cos(phi), qy + r * np.sin(phi)])
    origin = (pose[0] + rng.uniform(-0.1, 0.1), pose[1] + rng.uniform(-0.1, 0.1))
    return pose, (qx, qy), points, origin


@pytest.mark.parametrize('chunk', range(4))
def test_scan_rows_and_held_check_equal_the_reference(chunk):
    """300 random scans and poses: the rows (names, a, b, b_slow, h) and the slacks agree.

    Catches a tightening from the wrong box or without its clamp, a wrong nearest per
    sector, a dropped sector, a wrong left-out test, a sign or term of the held check.
    """
    rng = np.random.default_rng(2500 + chunk)
    checked = 0
    for case in range(75):
        sectors = int(rng.choice([1, 3, 16, 37]))
        cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0, scan_sectors=sectors,
                           limits=ActuatorLimits(v_min=float(rng.choice([0.0, -0.3]))))
        pose, q, points, origin = _scene(rng)
        filt = SafetyFilter(cfg)
        filt.set_scan(points, origin)
        filt.build(*pose)
        bar = filt._scan.reduction.barrier
        heading = (math.cos(pose[2]), math.sin(pose[2]))
        want = _reference_rows(bar, points.tolist(), origin, q, heading)
        got = filt._scan.reduction.rows(q[0], q[1], *heading)[1]
        assert [row[5] for row in got] == [row[5] for row in want], case
        if want:
            assert np.allclose(np.array([row[:5] for row in got]),
                               np.array([row[:5] for row in want]), rtol=0.0, atol=1e-12)
        checked += len(want)
        for v, w in ((0.8, 0.2), (-0.2, -1.3), (0.1, 1.5)):
            got_s = filt._scan.reduction.slack(q[0], q[1], *heading, v, w)
            want_s = _reference_slack(bar, points.tolist(), q, heading, v, w)
            assert got_s == pytest.approx(want_s, rel=0.0, abs=1e-12)
    assert checked > 100                 # the cases had rows to compare


def test_the_dual_active_set_qp_equals_the_enumeration():
    """400 random line sets: :func:`active_set.nearest_point` gives the enumeration's point.

    Cases with repeated lines, lines 5e-8 apart and lines mirrored about the nominal. Catches
    a step of the dual method that ends at a feasible point that is not the nearest (a
    multiplier that goes negative is not dropped), a wrong vertex or projection formula, an
    infeasibility verdict where a point exists, and another violation tolerance. (The order
    among vertices at equal distances cannot change the solution: the minimiser is unique.)
    The copies 5e-8 higher lie within the enumeration's acceptance of 1e-7: it may stop 5e-8
    inside a lower copy, where the dual method (every line to 1e-9) goes on to the exact
    optimum, so those cases are compared with the enumeration accepting 1e-13 (the exact
    optimum), and with the 1e-7 one to 1e-5.
    """
    rng = np.random.default_rng(77)
    solved = none = 0
    for case in range(400):
        n = int(rng.integers(13, 30))
        angle = rng.uniform(-math.pi, math.pi, n)
        b = rng.uniform(-1.0, 0.1, n)
        scale = rng.uniform(0.2, 2.0, n)
        p0, p1 = rng.uniform(-1, 1, 2)
        if case % 4 == 0:                          # repeated lines: ties among the vertices
            angle[n // 2:] = angle[:n - n // 2]
        elif case % 4 == 1:                        # copies 5e-8 higher: at the tolerance
            b[n // 2:] = b[:n - n // 2] + 5e-8
            angle[n // 2:] = angle[:n - n // 2]
            scale[n // 2:] = scale[:n - n // 2]
        elif case % 4 == 2:                        # mirrored lines about p1 = 0: equal
            angle[n // 2:] = -angle[:n - n // 2]   # distances of distinct vertices
            b[n // 2:] = b[:n - n // 2]
            scale[n // 2:] = scale[:n - n // 2]
            p1 = 0.0
        lines = [(math.cos(a) * s, math.sin(a) * s, float(c)) for a, s, c in zip(angle, scale, b)]
        lines = [lines[i] for i in rng.permutation(n)]
        want = enumerate_qp(lines, p0, p1, accept=1e-13 if case % 4 == 1 else 1e-7)
        got = active_set.nearest_point(lines, p0, p1)
        if want is None:
            assert got is None, case
            none += 1
            continue
        assert got is not None, case
        assert got[0] == pytest.approx(want[0], abs=1e-12)
        assert got[1] == pytest.approx(want[1], abs=1e-12)
        assert all(a0 * got[0] + a1 * got[1] >= c - 1e-9 for a0, a1, c in lines), case
        if case % 4 == 1:
            loose = enumerate_qp(lines, p0, p1)
            assert loose is not None and math.dist(loose, got) <= 1e-5, case
        # The module's own enumeration (its fallback) is the reference's.
        assert active_set.enumerate_nearest(lines, p0, p1) == enumerate_qp(lines, p0, p1)
        solved += 1
    assert solved > 200 and none > 5, (solved, none)


def test_rows_of_a_corridor_equal_the_reference():
    """Two dense walls near q, the other returns far: the rows of the few sectors in reach.

    Most sectors' nearest return is beyond reach, so the rows are formed on the sectors in
    reach alone (a cheaper path of :meth:`ScanBarrier.rows`). Catches a sector taken from
    the wrong row of the padded returns there, or its nearest return's index not shifted.
    """
    rng = np.random.default_rng(2550)
    checked = 0
    for case in range(40):
        sectors = int(rng.choice([16, 37, 90]))
        cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0, scan_sectors=sectors)
        pose = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi))
        q = (pose[0] + 0.05 * math.cos(pose[2]), pose[1] + 0.05 * math.sin(pose[2]))
        heading = (math.cos(pose[2]), math.sin(pose[2]))
        # Random spacing: no two returns exactly as far from q (a tie's nearest is either).
        along = np.sort(rng.uniform(-3.0, 3.0, 300))
        walls = []
        axis = pose[2] + rng.uniform(-0.8, 0.8)           # the corridor's direction
        ux, uy = math.cos(axis), math.sin(axis)
        for side in (-1.0, 1.0):
            gap = rng.uniform(0.27, 0.33)
            walls.append(np.column_stack([q[0] + along * ux - side * gap * uy,
                                          q[1] + along * uy + side * gap * ux]))
        far = rng.uniform(-math.pi, math.pi, 60)
        points = np.vstack(walls + [np.column_stack([q[0] + 3.0 * np.cos(far),
                                                     q[1] + 3.0 * np.sin(far)])])
        origin = (pose[0], pose[1])
        filt = SafetyFilter(cfg)
        filt.set_scan(points, origin)
        filt.build(*pose)
        reduction = filt._scan.reduction
        # The sectors' padded rows of distances: most returns are out of reach.
        d = reduction._flat(*q)[1].take(reduction._pad)
        in_reach = (d.min(axis=1) < reduction.barrier.reach)
        assert int((d < 1e5)[~in_reach].sum()) >= 256            # the cheaper path
        want = _reference_rows(reduction.barrier, points.tolist(), origin, q, heading)
        got = reduction.rows(q[0], q[1], *heading)[1]
        assert [row[5] for row in got] == [row[5] for row in want], case
        assert want and np.allclose(np.array([row[:5] for row in got]),
                                    np.array([row[:5] for row in want]), rtol=0.0, atol=1e-12)
        checked += len(want)
    assert checked > 80


def test_held_check_with_q_on_a_return_equals_the_reference():
    """At q exactly on a return, and 1e-13 m from one: the slack of ``max(d, 1e-12)``.

    A return at q has no normal; its bracket ``(x v + y l omega + ...) / max(d, 1e-12)`` is
    0 there (``x = y = 0``), and finite 1e-13 m away. Catches the division by ``d`` itself
    taken when the nearest return is nearer than 1e-12 m (a NaN or an infinite slack).
    """
    rng = np.random.default_rng(2560)
    for case in range(60):
        cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0, scan_sectors=16)
        pose, q, points, origin = _scene(rng)
        gap = 0.0 if case % 2 == 0 else 1e-13
        points = np.vstack([points, [[q[0] + gap, q[1]]]])
        filt = SafetyFilter(cfg)
        filt.set_scan(points, origin)
        bar = filt._scan.reduction.barrier
        co, si = math.cos(pose[2]), math.sin(pose[2])
        off = bar.inflated + bar.e_h
        for v, w in ((0.8, 0.2), (-0.2, -1.3)):
            least = math.inf
            for x, y in points.tolist():
                rx, ry = x - q[0], y - q[1]
                d = math.hypot(rx, ry)
                bx, by = rx * co + ry * si, -rx * si + ry * co
                bracket = (bx * v + by * bar.look_ahead * w + abs(bx) * bar.dbar_v
                           + abs(by) * bar.look_ahead * bar.dbar_w)
                least = min(least, bar.cbf_rate * (d - off) - bracket / max(d, 1e-12))
            got = filt._scan.reduction.slack(q[0], q[1], co, si, v, w)
            assert math.isfinite(got[0]), case
            assert got == pytest.approx((least - bar.margin, least - bar.margin_slow),
                                        rel=0.0, abs=1e-9), case
