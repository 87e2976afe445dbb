"""Issue 25 item 4: the fast scan filter against the previous exact solver and every return.

Oracles, written here from the math and independent of the fast code paths:

- the previous exact solver: the QP of :meth:`SafetyFilter.solve` (nominal, full box, slow box,
  each with and without ``hold_margin``, the cheaper certified solution) solved by the
  enumeration of its candidates one at a time (``safety_qp_oracle.enumerate_qp``, the solver
  before the dual active-set method of :mod:`wmr_safety.active_set`);
- each return's own row (S_j) (:func:`_return_rows`, numpy from the formula of
  :mod:`wmr_safety.scan_barrier`'s docstring), for all 360 returns of the scan, kept by the
  sector reduction or not;
- the held check's value: the smallest slack over the lane's rows and every return's row,
  with the slow box's certificate (:func:`_reference_slack`).

The scenes: a 360-beam scan cast here (exact ray-circle intersections) from the robot inside a
round room, against 1-6 random circles near it, random poses, and nominal commands over the
whole box; half with a straight lane.
"""

import math
import pathlib
import sys

import numpy as np
import pytest

from wmr_common.lane import LanePath
from wmr_common.unicycle import ActuatorLimits, TimedTrajectory
from wmr_safety import active_set
from wmr_safety.safety import SafetyConfig, SafetyFilter

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from safety_qp_oracle import BOUNDS, enumerate_qp  # noqa: E402, I100


def _cast(sensor, circles, beams=360, range_max=4.0):
    """Return the points of a full-circle scan from ``sensor`` (x, y, yaw) against circles.

    The nearest exact intersection per beam (a ray from inside a circle meets its far side).
    """
    sx, sy, syaw = sensor
    angles = syaw + (-math.pi + 2.0 * math.pi * np.arange(beams) / beams)
    dx, dy = np.cos(angles), np.sin(angles)
    best = np.full(beams, np.inf)
    for cx, cy, radius in circles:
        b = dx * (cx - sx) + dy * (cy - sy)
        c = (sx - cx) ** 2 + (sy - cy) ** 2 - radius ** 2
        disc = b * b - c
        root = np.sqrt(np.maximum(disc, 0.0))
        t = np.where(b - root > 0.0, b - root, b + root)
        hit = (disc >= 0.0) & (t > 0.0) & (t <= range_max)
        best = np.where(hit & (t < best), t, best)
    keep = np.isfinite(best)
    return np.column_stack([sx + best[keep] * dx[keep], sy + best[keep] * dy[keep]])


def _scene(rng):
    """Draw a pose and its scan: the room and 1-6 circles near the kept set, or a corridor.

    The circles' gaps to the kept set's edge are 0-0.25 m, most within 0.03 m.
    """
    pose = (rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1), rng.uniform(-0.6, 0.6))
    circles = [(pose[0], pose[1], float(rng.uniform(1.5, 3.0)))]     # the room: all return
    if rng.uniform() < 0.25:              # a corridor: walls 0.3-0.5 m either side
        axis = pose[2] + rng.uniform(-0.5, 0.5)
        for side in (-1.0, 1.0):
            gap = 100.0 + rng.uniform(0.3, 0.5)
            circles.append((pose[0] - side * gap * math.sin(axis),
                            pose[1] + side * gap * math.cos(axis), 100.0))
        return pose, _cast(pose, circles)
    for _ in range(int(rng.integers(1, 7))):
        radius = rng.uniform(0.05, 0.4)
        angle = rng.uniform(-math.pi, math.pi)
        dist = radius + 0.2 + 0.02 + 0.05 + 0.05 + 0.25 * rng.uniform() ** 3
        circles.append((pose[0] + dist * math.cos(angle), pose[1] + dist * math.sin(angle),
                        radius))
    return pose, _cast(pose, circles)


def _lane():
    times = np.arange(31) * 0.5
    controls = np.array([[0.5, 0.0]] * 30)
    return LanePath(TimedTrajectory.from_rollout(times, [-5.0, 0.0, 0.0], controls))


def _return_rows(cfg, points, pose):
    """Return ``a_v, a_w, b, b_slow`` of every return's row (S_j) at ``pose`` (the math)."""
    filt = SafetyFilter(cfg)
    bar = filt._scan.reduction.barrier          # the constants m, rho of a point obstacle
    x, y, th = pose
    co, si = math.cos(th), math.sin(th)
    q = np.array([x + cfg.look_ahead * co, y + cfg.look_ahead * si])
    rel = q - points
    d = np.hypot(rel[:, 0], rel[:, 1])
    n = rel / d[:, None]
    a_v = n[:, 0] * co + n[:, 1] * si
    a_w = cfg.look_ahead * (n[:, 1] * co - n[:, 0] * si)
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    h = d - (cfg.robot_radius + cfg.safety_margin + cfg.look_ahead) - e_h
    base = (-cfg.cbf_rate * h + np.abs(a_v) * cfg.disturbance_bound_v
            + np.abs(a_w) * cfg.disturbance_bound_omega)
    return a_v, a_w, base + bar.margin, base + bar.margin_slow


def _slow_range(cfg):
    lim = cfg.limits
    return max(lim.v_min, -cfg.slow_speed), min(lim.v_max, cfg.slow_speed)


def _reference_solve(filt, v_nom, w_nom):
    """Return ``(mode, v, omega)`` of the previous exact solver on the filter's rows.

    ``mode`` 'nominal', 'qp', 'slow', or 'infeasible' (then no command).
    """
    cfg = filt.config
    lim = cfg.limits
    v0 = min(max(v_nom, lim.v_min), lim.v_max)
    w0 = min(max(w_nom, lim.omega_min), lim.omega_max)
    full, slow = filt.constraints, filt.slow_constraints
    if all((a_v * v0 + a_w * w0 - b) / math.hypot(a_v, a_w) >= -1e-9 for a_v, a_w, b, _ in full):
        return 'nominal', v0, w0
    slow_lo, slow_hi = _slow_range(cfg)
    if (slow_lo - 1e-12 <= v0 <= slow_hi + 1e-12
            and all(a_v * v0 + a_w * w0 >= b - 1e-9 for a_v, a_w, b, _ in slow)):
        return 'nominal', v0, w0
    r_v, r_w = cfg.weights
    sv, sw = math.sqrt(r_v), math.sqrt(r_w)
    best = None
    for tier, rows, (v_lo, v_hi) in (('qp', full, (lim.v_min, lim.v_max)),
                                     ('slow', slow, (slow_lo, slow_hi))):
        if tier == 'slow' and best is not None and (
                r_v * max(0.0, v0 - v_hi, v_lo - v0) ** 2 >= best[0]):
            break
        box = [(1.0, 0.0, sv * v_lo), (-1.0, 0.0, -sv * v_hi),
               (0.0, 1.0, sw * lim.omega_min), (0.0, -1.0, -sw * lim.omega_max)]
        for extra in ((cfg.hold_margin, 0.0) if cfg.hold_margin > 0.0 else (0.0,)):
            lines = [(a_v / sv, a_w / sw, b + extra) for a_v, a_w, b, _ in rows] + box
            point = enumerate_qp(lines, sv * v0, sw * w0)
            if point is not None:
                v, w = point[0] / sv, point[1] / sw
                cost = r_v * (v - v0) ** 2 + r_w * (w - w0) ** 2
                if best is None or cost < best[0] - 1e-12:
                    best = (cost, tier, v, w)
                break
    if best is None:
        return 'infeasible', None, None
    _, tier, v, w = best
    return tier, min(max(v, lim.v_min), lim.v_max), min(max(w, lim.omega_min), lim.omega_max)


def _config(rng):
    # hold_margin 0 half the time: its extra slack would hide a row a little too loose.
    return SafetyConfig(**BOUNDS, scan_sectors=int(rng.choice([4, 16, 37])),
                        hold_margin=float(rng.choice([0.0, 0.05])),
                        limits=ActuatorLimits(v_min=float(rng.choice([-0.2, 0.0]))))


@pytest.mark.parametrize('chunk', range(4))
def test_the_fast_solve_is_the_previous_solvers_and_keeps_every_return(chunk):
    """150 scans x 4 nominals: the previous solver's command, and every return's row holds.

    Catches a QP that stops at a feasible but not optimal point (a dual step that does not
    drop a line whose multiplier reaches zero, a vertex taken before the projection), a
    wrong infeasibility verdict, a tier or a ``hold_margin`` retry skipped, and (with the
    rows of all 360 returns) a reduced row that no longer implies its sector's returns.
    """
    rng = np.random.default_rng(2510 + chunk)
    compared = modified = infeasible = 0
    worst = 0.0
    for case in range(150):
        cfg = _config(rng)
        pose, points = _scene(rng)
        assert len(points) == 360
        filt = SafetyFilter(cfg)
        if case % 2:
            filt.set_lane(_lane())
        filt.set_scan(points, (pose[0], pose[1]))
        a_v, a_w, b, b_slow = _return_rows(cfg, points, pose)
        for _ in range(4):
            v_nom = rng.uniform(cfg.limits.v_min - 0.2, cfg.limits.v_max + 0.2)
            w_nom = rng.uniform(cfg.limits.omega_min - 0.2, cfg.limits.omega_max + 0.2)
            filt.build(*pose)
            want = _reference_solve(filt, v_nom, w_nom)
            got = filt.solve(v_nom, w_nom)
            if want[0] == 'infeasible':
                assert not got.feasible, (case, want, got)
                infeasible += 1
                continue
            assert got.feasible and got.mode == want[0], (case, want, got)
            worst = max(worst, abs(got.v - want[1]), abs(got.omega - want[2]))
            assert got.v == pytest.approx(want[1], abs=1e-9), (case, want, got)
            assert got.omega == pytest.approx(want[2], abs=1e-9), (case, want, got)
            compared += 1
            modified += got.mode != 'nominal'
            # Every return's own row at the command: the full box's margins, or the slow
            # box's for a command of the slow box certified there.
            slack = a_v * got.v + a_w * got.omega
            slow_lo, slow_hi = _slow_range(cfg)
            in_slow = slow_lo - 1e-12 <= got.v <= slow_hi + 1e-12
            full_ok = bool(np.all(slack >= b - 1e-9))
            slow_ok = in_slow and bool(np.all(slack >= b_slow - 1e-9))
            assert full_ok or slow_ok, (case, got, float(np.min(slack - b)))
            if got.mode == 'qp':
                assert full_ok, (case, got)
    assert compared > 400 and modified > 100 and infeasible > 5, (compared, modified, infeasible)
    assert worst <= 1e-9


def _reference_slack(filt, cfg, rows, v, w):
    """Return the held check's value: the lane rows' and every return's row's least slack."""
    a_v, a_w, b, b_slow = rows
    lane = [row for row in filt.constraints if row[3].startswith('lane')]
    lane_slow = [row for row in filt.slow_constraints if row[3].startswith('lane')]
    full = min([a * v + c * w - d for a, c, d, _ in lane]
               + [float(np.min(a_v * v + a_w * w - b))])
    slow_lo, slow_hi = _slow_range(cfg)
    if full < 0.0 and slow_lo - 1e-12 <= v <= slow_hi + 1e-12:
        slow = min([a * v + c * w - d for a, c, d, _ in lane_slow]
                   + [float(np.min(a_v * v + a_w * w - b_slow))])
        full = max(full, slow)
    if full < 0.0 and v == 0.0 and w == 0.0:
        full = 0.0
    return full


@pytest.mark.parametrize('chunk', range(2))
def test_the_held_check_is_the_least_slack_of_every_return(chunk):
    """200 scans x 6 commands: ``slack`` equals the all-returns value, so "holds" is true.

    With and without a lane, commands over the whole box and in the slow box, and scenes
    far from every return (where the nearest-return bound decides without numpy) as well
    as near. Catches a bound without the disturbance's or the command's term (it says
    "holds" while a near return's row fails), a shortcut taken below the other rows' least
    slack, and a check that tests only the reduced rows.
    """
    rng = np.random.default_rng(2600 + chunk)
    holds = fails = shortcut = 0
    for case in range(200):
        cfg = _config(rng)
        pose, points = _scene(rng)
        if case % 3 == 0:                # far: every return at >= 1 m, the room only
            points = _cast(pose, [(pose[0], pose[1], float(rng.uniform(1.0, 2.5)))])
        filt = SafetyFilter(cfg)
        if case % 2:
            filt.set_lane(_lane())
        filt.set_scan(points, (pose[0], pose[1]))
        filt.build(*pose)
        rows = _return_rows(cfg, points, pose)
        slow_lo, slow_hi = _slow_range(cfg)
        for _ in range(6):
            v = rng.uniform(cfg.limits.v_min, cfg.limits.v_max)
            if rng.uniform() < 0.4:
                v = rng.uniform(slow_lo, slow_hi)
            w = rng.uniform(cfg.limits.omega_min, cfg.limits.omega_max)
            want = _reference_slack(filt, cfg, rows, v, w)
            got = filt.slack(v, w)
            assert got == pytest.approx(want, abs=1e-9), (case, v, w)
            if got >= 0.0:
                assert want >= -1e-9
                holds += 1
            else:
                fails += 1
            lane = [a * v + c * w - d for a, c, d, name in filt.constraints
                    if name.startswith('lane')]
            if lane and min(lane) >= 0.0 and filt._scan.least_slack(v, w) >= min(lane):
                shortcut += 1
    assert holds > 200 and fails > 100 and shortcut > 50, (holds, fails, shortcut)


def test_the_dual_active_set_is_the_exact_optimum_on_degenerate_lines():
    """Near-parallel and concurrent lines: the nearest point's KKT conditions hold.

    An oracle that needs no solver: at the answer ``x`` every line holds to 1e-9, and
    ``x - p`` is a non-negative combination of the active lines' normals (solved for the
    at most two multipliers). Catches a step that leaves a violated line or keeps a line
    whose multiplier went negative (a feasible point that is not the nearest).
    """
    rng = np.random.default_rng(11)
    checked = 0
    for case in range(2000):
        n = int(rng.integers(2, 12))
        angle = rng.uniform(-math.pi, math.pi, n)
        if case % 2:
            angle[1:] = angle[0] + rng.normal(0.0, 1e-4, n - 1)     # nearly parallel
        b = rng.uniform(-1.0, 0.3, n)
        if case % 3 == 0:                                          # concurrent at one point
            c = rng.uniform(-0.5, 0.5, 2)
            b = np.cos(angle) * c[0] + np.sin(angle) * c[1]
        lines = [(math.cos(a), math.sin(a), float(c)) for a, c in zip(angle, b)]
        p = rng.uniform(-1.0, 1.0, 2)
        x = active_set.nearest_point(lines, float(p[0]), float(p[1]))
        if x is None:
            continue
        assert all(a0 * x[0] + a1 * x[1] >= c - 1e-9 for a0, a1, c in lines), case
        act = [(a0, a1) for a0, a1, c in lines if abs(a0 * x[0] + a1 * x[1] - c) <= 1e-9]
        g = np.array([x[0] - p[0], x[1] - p[1]])
        if not act:
            assert np.allclose(g, 0.0, atol=1e-12), case
            continue
        normals = np.array(act).T
        lam = np.linalg.lstsq(normals, g, rcond=None)[0]
        # Among the active normals, some non-negative combination must give x - p.
        ok = bool(np.all(lam >= -1e-6) and np.allclose(normals @ lam, g, atol=1e-7))
        if not ok:
            ok = any(np.allclose(np.array(a) * max(0.0, float(np.dot(a, g))), g, atol=1e-7)
                     for a in act)
        if not ok and len(act) >= 2:
            for i in range(len(act)):
                for j in range(i + 1, len(act)):
                    sub = np.array([act[i], act[j]]).T
                    if abs(np.linalg.det(sub)) < 1e-12:
                        continue
                    mu = np.linalg.solve(sub, g)
                    ok = ok or bool(np.all(mu >= -1e-6))
        assert ok, (case, lam)
        checked += 1
    assert checked > 1000
