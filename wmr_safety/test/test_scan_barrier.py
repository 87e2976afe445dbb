"""Issue 25 item 4: scan returns as point obstacles of the safety filter, reduced per sector.

Oracles, independent of :mod:`wmr_safety.scan_barrier`:

- each return's exact row (S_j) is the row the filter forms for a *circle obstacle* of radius
  1e-12 at that return (the obstacle code path, one filter per return);
- the closed loop's true geometry: the robot disc against a known circle, the scan cast here
  (exact ray-circle intersections), the plant the exact unicycle arc under a disturbance at
  the corners of its declared bound.
"""

import math

import numpy as np
import pytest

from wmr_common.unicycle import ActuatorLimits, step_exact
from wmr_safety.safety import SafetyConfig, SafetyFilter

BOUNDS = {'disturbance_bound_v': 0.1, 'disturbance_bound_omega': 0.6,
          'odom_error_xy': 0.01, 'odom_error_theta': 0.02}


def _exact_rows(cfg, points, pose):
    """(a_v, a_w, b, b_slow) of each return's own row: a circle of radius 1e-12 there."""
    rows = []
    for x, y in points:
        filt = SafetyFilter(cfg)
        filt.set_obstacles([(float(x), float(y), 1e-12)])
        filt.build(*pose)
        full, slow = filt.constraints, filt.slow_constraints
        if full:      # beyond the filter's reach a return has no row: no input violates it
            rows.append((full[0][0], full[0][1], full[0][2], slow[0][2]))
    return np.array(rows).reshape(-1, 4)


def _wall_and_clutter(rng, pose, n_wall=60, n_clutter=40):
    """Dense returns near the look-ahead point: a wall segment and scattered points."""
    x, y, th = pose
    qx, qy = x + 0.05 * math.cos(th), y + 0.05 * math.sin(th)
    angle = rng.uniform(-math.pi, math.pi)
    dist = rng.uniform(0.3, 0.38)
    normal = np.array([math.cos(angle), math.sin(angle)])
    along = np.linspace(-0.5, 0.5, n_wall)
    wall = np.array([qx, qy]) + dist * normal + along[:, None] * np.array([-normal[1], normal[0]])
    r = rng.uniform(0.3, 0.45, n_clutter)
    phi = angle + rng.uniform(-1.0, 1.0, n_clutter)      # on the wall's side
    clutter = np.column_stack([qx + r * np.cos(phi), qy + r * np.sin(phi)])
    return np.vstack([wall, clutter])


def _scanned(cfg, points, pose, at=None):
    """Return a filter holding the scan ``points`` taken at ``pose``, built at ``at`` (pose)."""
    filt = SafetyFilter(cfg)
    filt.set_scan(points, (pose[0], pose[1]))
    filt.build(*(pose if at is None else at))
    return filt


@pytest.mark.parametrize('seed', range(6))
def test_the_reduced_rows_imply_every_returns_own_row(seed):
    """On a grid of the box: (reduced rows hold) => (every return's exact row holds).

    Catches a reduction without its tightening tau (a dropped return's row then fails at
    inputs the kept rows accept), and a tau from the wrong box.
    """
    rng = np.random.default_rng(seed)
    cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0)
    pose = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi))
    points = _wall_and_clutter(rng, pose)
    filt = _scanned(cfg, points, pose)
    reduced = np.array([row[:3] for row in filt.constraints])
    reduced_slow = np.array([row[2] for row in filt.slow_constraints])
    exact = _exact_rows(cfg, points, pose)
    assert 1 <= len(reduced) <= cfg.scan_sectors < len(exact)
    lim = cfg.limits
    v, w = np.meshgrid(np.linspace(lim.v_min, lim.v_max, 61),
                       np.linspace(lim.omega_min, lim.omega_max, 61))
    v, w = v.ravel(), w.ravel()
    v_lo, v_hi = max(lim.v_min, -cfg.slow_speed), min(lim.v_max, cfg.slow_speed)
    checked = 0
    for b_col, kept_b, box in ((2, reduced[:, 2], (lim.v_min, lim.v_max)),
                               (3, reduced_slow, (v_lo, v_hi))):
        inside = (v >= box[0]) & (v <= box[1])
        kept_ok = np.all(reduced[:, :1] * v + reduced[:, 1:2] * w >= kept_b[:, None] - 1e-12,
                         axis=0) & inside
        checked += int(kept_ok.sum())
        lhs = exact[:, :1] * v[kept_ok] + exact[:, 1:2] * w[kept_ok]
        assert np.all(lhs >= exact[:, b_col:b_col + 1] - 1e-9)
    assert checked > 50                     # the test had inputs to check


@pytest.mark.parametrize('seed', range(4))
def test_the_held_check_is_every_returns_exact_row(seed):
    """``slack`` with a scan equals the smallest slack over the returns' own rows.

    Catches a wrong sign or term of the vectorised per-return check, and a check that tests
    the reduced rows only (it would be smaller: tau).
    """
    rng = np.random.default_rng(100 + seed)
    cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0, limits=ActuatorLimits(v_min=-0.3))
    pose = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi))
    points = _wall_and_clutter(rng, pose)
    filt = _scanned(cfg, points, pose)
    exact = _exact_rows(cfg, points, pose)
    for v, w in ((0.8, 0.2), (0.5, -1.2), (-0.25, 0.7), (1.0, 1.5)):
        want = float(np.min(exact[:, 0] * v + exact[:, 1] * w - exact[:, 2]))
        assert filt.slack(v, w) == pytest.approx(want, abs=1e-9)
    for v, w in ((0.15, 0.4), (-0.1, -1.0)):     # slow box: either certificate suffices
        full = float(np.min(exact[:, 0] * v + exact[:, 1] * w - exact[:, 2]))
        slow = float(np.min(exact[:, 0] * v + exact[:, 1] * w - exact[:, 3]))
        assert filt.slack(v, w) == pytest.approx(full if full >= 0 else max(full, slow),
                                                 abs=1e-9)


def test_radius_zero_stays_refused_for_announced_obstacles():
    """A scan return is a point; an announced obstacle of radius 0 is still a bad row."""
    filt = SafetyFilter(SafetyConfig())
    with pytest.raises(ValueError, match='R > 0'):
        filt.set_obstacles([(1.0, 0.0, 0.0)])
    filt.set_scan([(0.4, 0.0)], (0.0, 0.0))
    assert filt.scan_count == 1
    assert filt.build(0.0, 0.0, 0.0) == pytest.approx(0.4 - 0.05 - 0.2 - 0.02 - 0.05 - 0.005
                                                      - 0.05 * 0.01)


@pytest.mark.parametrize('sectors', [0, 361, 2.5, True])
def test_scan_sectors_must_be_an_integer_in_range(sectors):
    with pytest.raises(ValueError, match='scan_sectors must be an integer in'):
        SafetyConfig(scan_sectors=sectors)


def test_non_finite_points_are_not_returns():
    filt = SafetyFilter(SafetyConfig())
    filt.set_scan([(math.nan, 0.0), (0.5, math.inf), (1.0, 0.0)], (0.0, 0.0))
    assert filt.scan_count == 1
    filt.set_scan(None, (0.0, 0.0))
    assert filt.scan_count == 0 and filt.build(0.0, 0.0, 0.0) == math.inf


def test_the_scan_rows_are_formed_once_per_build_and_a_fork_keeps_its_own():
    """The held scan's state (scan_barrier.HeldScan): rows once per build, forks apart.

    Oracle: the filter's own figures before the fork and each return's exact row. Catches
    rows appended again on every read of ``constraints`` (pending not cleared), rows kept
    from the previous build's pose, and a fork that shares the original's scan (a new scan
    or build of the fork would change the original's slack and rows).
    """
    rng = np.random.default_rng(7)
    cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0)
    pose = (0.2, -0.1, 0.4)
    points = _wall_and_clutter(rng, pose)
    filt = _scanned(cfg, points, pose)
    rows = filt.constraints
    assert 1 <= len(rows) <= cfg.scan_sectors
    assert filt.constraints == rows and filt.slow_constraints == filt.slow_constraints
    assert len(filt.constraints) == len(rows)               # read twice: not appended again
    held = filt.slack(0.6, 0.3)
    exact = _exact_rows(cfg, points, pose)
    assert held == pytest.approx(float(np.min(exact[:, 0] * 0.6 + exact[:, 1] * 0.3
                                              - exact[:, 2])), abs=1e-9)
    other = filt.fork()
    other.set_scan(points[:3] + 0.05, (pose[0], pose[1]))
    other.build(pose[0] + 0.1, pose[1], pose[2] - 0.5)
    assert other.constraints != rows and other.scan_count == 3
    assert filt.scan_count == len(points) and filt.constraints == rows
    assert filt.slack(0.6, 0.3) == held
    # A new build of the original forms its rows at the new pose (not the old ones).
    moved = (pose[0] - 0.05, pose[1] + 0.02, pose[2] + 0.3)
    filt.build(*moved)
    fresh = _scanned(cfg, points, pose, at=moved)
    assert filt.constraints == fresh.constraints != rows


def test_a_fork_built_elsewhere_on_the_same_scan_leaves_the_original_alone():
    """A fork holding the same returns, built at another pose: the original's rows and slack.

    The returns' distances at the last build are kept in arrays filled in place
    (``ScanBarrier._relative``), and the original's rows are formed lazily from them.
    Oracle: a fresh filter built at the original's pose. Catches a fork that shares those
    arrays (its build overwrites the distances the original's rows and held check then use).
    """
    rng = np.random.default_rng(8)
    cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0)
    pose = (0.2, -0.1, 0.4)
    points = _wall_and_clutter(rng, pose)
    fresh = _scanned(cfg, points, pose)
    filt = _scanned(cfg, points, pose)
    other = filt.fork()
    other.build(pose[0] + 0.15, pose[1] - 0.05, pose[2] - 0.5)
    assert other.constraints != fresh.constraints
    assert filt.constraints == fresh.constraints
    assert filt.slack(0.6, 0.3) == fresh.slack(0.6, 0.3)
    assert filt.solve(0.9, 0.4) == fresh.solve(0.9, 0.4)


def _cast(sensor, circle, beams=360, range_max=4.0):
    """Exact ranges of a full-circle scan from ``sensor`` (x, y, yaw) against one circle."""
    sx, sy, syaw = sensor
    cx, cy, radius = circle
    angles = syaw + (-math.pi + 2.0 * math.pi * np.arange(beams) / beams)
    dx, dy = np.cos(angles), np.sin(angles)
    b = dx * (cx - sx) + dy * (cy - sy)
    c = (sx - cx) ** 2 + (sy - cy) ** 2 - radius ** 2
    disc = b * b - c
    with np.errstate(invalid='ignore'):
        t = b - np.sqrt(disc)
    hit = (disc >= 0.0) & (t >= 0.0) & (t <= range_max)
    return np.where(hit, t, np.inf), angles - syaw


@pytest.mark.parametrize('seed', range(8))
def test_a_scanned_circle_is_kept_clear_in_closed_loop(seed):
    """Ground truth: the robot disc never comes within eps_s (less the beam spacing) of it.

    The filter knows the circle only from a 10 Hz 360-beam scan, reduced to 16 sectors; the
    nominal command drives at it at full speed; odometry errs by its full bound; the
    disturbance is a corner of its bound every physics step. Without the scan rows (or with
    rows of the wrong sign) the robot drives into the circle.
    """
    rng = np.random.default_rng(seed)
    cfg = SafetyConfig(**BOUNDS, lane_half_width=0.0)
    circle = (1.5, rng.uniform(-0.3, 0.3), rng.uniform(0.2, 0.6))
    pose = np.array([0.0, 0.0, rng.uniform(-0.3, 0.3)])
    filt = SafetyFilter(cfg)
    held = None
    least = math.inf
    modified = 0
    dbar = np.array([cfg.disturbance_bound_v, cfg.disturbance_bound_omega])
    for tick in range(200):                          # 4 s at T = 0.02 s
        if tick % 5 == 0:
            ranges, angles = _cast(tuple(pose), circle)
            ok = np.isfinite(ranges) & (ranges <= 2.0)
            pts = np.column_stack([pose[0] + ranges[ok] * np.cos(pose[2] + angles[ok]),
                                   pose[1] + ranges[ok] * np.sin(pose[2] + angles[ok])])
            filt.set_scan(pts, (pose[0], pose[1]))
        err = rng.uniform(-1, 1, 3)
        err[:2] *= cfg.odom_error_xy / max(np.hypot(*err[:2]), 1e-9) / math.sqrt(2.0)
        err[2] = math.copysign(cfg.odom_error_theta, err[2])
        measured = pose + err
        filt.build(*measured)
        if held is None or filt.slack(*held) < 0.0:
            result = filt.solve(1.0, 0.3 * math.sin(0.05 * tick + seed))
            held = (result.v, result.omega)
            modified += result.modified
        for _ in range(4):
            if held == (0.0, 0.0):
                applied = np.zeros(2)                # A2: no disturbance at rest
            else:
                applied = np.array(held) + dbar * rng.choice([-1.0, 1.0], 2)
            pose = np.asarray(step_exact(pose, applied[0], applied[1], 0.005), dtype=float)
            gap = (math.hypot(pose[0] - circle[0], pose[1] - circle[1]) - circle[2]
                   - cfg.robot_radius)
            least = min(least, gap)
    # The filter was needed (the nominal drives through the circle: it came within 0.2 m and
    # was modified) and kept eps_s, less the beam spacing at the ranges that bind (half a
    # chord of 2 pi / 360 at 0.5 m: 4.4 mm).
    assert least < 0.2 and modified > 0
    assert least >= cfg.safety_margin - 0.0045
