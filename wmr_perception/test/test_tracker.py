"""The tracker's fits against brute force and closed forms, and tracks of scanned circles."""

import dataclasses
import itertools
import math

from hypothesis import given, strategies as st
import numpy as np
import pytest

from wmr_perception.tracker import (fit_circle, fit_circles, FreeSpace, kasa_fit,
                                    minimal_enclosing_circle, ObstacleTracker, segment,
                                    TrackerConfig)


def _brute_mec(points):
    """Independent oracle: the smallest of all circles through 2 or 3 points that encloses all."""
    best = math.inf
    pts = [np.asarray(p) for p in points]
    candidates = []
    for a, b in itertools.combinations(pts, 2):
        c = 0.5 * (a + b)
        candidates.append((c, 0.5 * np.hypot(*(a - b))))
    for a, b, c in itertools.combinations(pts, 3):
        m = np.array([[2 * (b - a)[0], 2 * (b - a)[1]], [2 * (c - a)[0], 2 * (c - a)[1]]])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        rhs = np.array([b @ b - a @ a, c @ c - a @ a])
        centre = np.linalg.solve(m, rhs)
        candidates.append((centre, np.hypot(*(a - centre))))
    for centre, r in candidates:
        if all(np.hypot(*(p - centre)) <= r + 1e-9 for p in pts):
            best = min(best, r)
    return best


@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=2, max_size=9))
def test_minimal_enclosing_circle_is_the_smallest(points):
    cx, cy, r = minimal_enclosing_circle(np.array(points))
    assert all(math.hypot(x - cx, y - cy) <= r + 1e-9 for x, y in points)
    assert r == pytest.approx(_brute_mec(points), abs=1e-7)


def _arc(cx, cy, r, start, stop, n, noise=0.0, seed=0):
    a = np.linspace(start, stop, n)
    pts = np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])
    return pts + np.random.default_rng(seed).normal(0.0, noise, pts.shape)


def test_kasa_is_exact_on_a_circle_and_the_fit_encloses_its_points():
    cx, cy, r, rms = kasa_fit(_arc(2.0, -1.0, 0.4, 2.0, 4.0, 20))
    assert (cx, cy, r) == pytest.approx((2.0, -1.0, 0.4)) and rms < 1e-12
    # A noisy partial arc seen from the origin: a circle behind the points, enclosing them.
    pts = _arc(3.0, 0.0, 0.3, 0.6 * math.pi, 1.4 * math.pi, 25, noise=0.01)
    fx, fy, fr = fit_circle(pts, (0.0, 0.0), TrackerConfig())
    assert np.all(np.hypot(pts[:, 0] - fx, pts[:, 1] - fy) <= fr + 1e-12)
    assert math.hypot(fx - 3.0, fy) < 0.05 and fr == pytest.approx(0.3, abs=0.05)
    # A straight wall piece is not a circle: its minimal enclosing circle is used.
    wall = np.column_stack([np.linspace(1.0, 1.5, 11), np.full(11, 2.0)])
    wx, wy, wr = fit_circle(wall, (0.0, 0.0), TrackerConfig())
    assert (wx, wy, wr) == pytest.approx((1.25, 2.0, 0.25))


def test_segments_split_at_gaps_wrap_round_and_cut_walls():
    cfg = TrackerConfig(cluster_gap=0.15, min_points=3, max_radius=0.5)
    a = _arc(2.0, 0.0, 0.3, 2.5, 3.8, 10)
    b = _arc(0.0, 2.0, 0.3, -2.0, -1.0, 10)
    speck = np.array([[5.0, 5.0], [5.05, 5.0]])
    assert [len(s) for s in segment(np.concatenate([a, speck, b]), cfg)] == [10, 10]
    # A full-circle scan whose first and last returns are one object: wrap joins them.
    split = np.concatenate([a[5:], b, a[:5]])
    assert sorted(len(s) for s in segment(split, cfg, wrap=True)) == [10, 10]
    wall = np.column_stack([np.linspace(0.0, 3.0, 61), np.full(61, 1.0)])
    pieces = segment(wall, cfg)
    assert len(pieces) >= 3 and all(np.hypot(*(p[-1] - p[0])) <= 1.0 for p in pieces)


def _visible_points(pose, circle, beams=180, max_range=8.0):
    """Independent closed form: first hits of a full-circle scan on one circle."""
    x, y = pose
    cx, cy, r = circle
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    d = np.column_stack([np.cos(angles), np.sin(angles)])
    oc = np.array([cx - x, cy - y])
    b = d @ oc
    disc = b * b - (oc @ oc - r * r)
    hit = (disc >= 0) & (b - np.sqrt(np.maximum(disc, 0)) > 0)
    t = b[hit] - np.sqrt(disc[hit])
    t = t[t <= max_range]
    return np.array([x, y]) + d[hit][:len(t)] * t[:, None]


def test_a_static_obstacle_passed_by_is_tracked_and_never_shrinks():
    tracker = ObstacleTracker(TrackerConfig(noise_std=0.01))
    circle = (4.0, 0.6, 0.35)
    rng = np.random.default_rng(1)
    seen = []
    for k in range(40):                       # 4 s at 10 Hz, driving past at 0.5 m/s
        pose = (0.05 * k, 0.0)
        pts = _visible_points(pose, circle)
        pts = pts + rng.normal(0.0, 0.01, pts.shape)
        seen.append(pts)
        tracker.update(0.1 * k, pts, pose, wrap=True, angle_increment=2 * math.pi / 180)
        rows = tracker.obstacles(0.1 * k)
        if k >= 1:
            assert len(rows) == 1
            x, y, r = rows[0, :3]
            recent = np.concatenate(seen[-20:])    # memory 2 s
            assert np.all(np.hypot(recent[:, 0] - x, recent[:, 1] - y) <= r + 1e-9)
    x, y, r, vx, vy = tracker.obstacles(3.9)[0]
    assert math.hypot(x - 4.0, y - 0.6) < 0.05
    assert r >= 0.35 - 0.01
    assert math.hypot(vx, vy) < 0.05


def test_a_crossing_obstacle_gets_its_velocity_and_an_unseen_one_expires():
    tracker = ObstacleTracker(TrackerConfig(track_timeout=0.5))
    for k in range(40):
        t = 0.1 * k
        circle = (3.0, -2.0 + 0.2 * t, 0.3)    # crossing at 0.2 m/s
        tracker.update(t, _visible_points((0.0, 0.0), circle), (0.0, 0.0), wrap=True,
                       angle_increment=2 * math.pi / 180)
    x, y, r, vx, vy = tracker.obstacles(3.9)[0]
    assert vx == pytest.approx(0.0, abs=0.03) and vy == pytest.approx(0.2, abs=0.03)
    assert y == pytest.approx(-2.0 + 0.2 * 3.9, abs=0.05)
    tracker.update(4.0, np.zeros((0, 2)), (0.0, 0.0))
    assert len(tracker.obstacles(4.0)) == 1                 # not seen for 0.1 s: kept
    tracker.update(4.6, np.zeros((0, 2)), (0.0, 0.0))
    assert len(tracker.obstacles(4.6)) == 0                 # 0.7 s > track_timeout: gone


@pytest.mark.parametrize('changes, match', [
    ({'gate': 0.0}, 'gate'), ({'velocity_span': 0.0}, 'velocity_span'),
    ({'min_hits': 0}, 'min_hits'),
    ({'noise_std': -1.0}, 'noise_std'), ({'clear_radius': -0.1}, 'clear_radius'),
    ({'carve_tolerance': -0.1}, 'carve_tolerance'), ({'split_depth': -1}, 'split_depth'),
    ({'body_radius': math.nan}, 'body_radius'), ({'merge_tolerance': -0.01}, 'merge_tolerance'),
    ({'merge_tolerance': math.inf}, 'merge_tolerance'),
])
def test_bad_settings_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        TrackerConfig(**changes)


def test_a_still_obstacle_seen_with_jitter_is_at_rest_and_its_points_do_not_smear():
    # Centres jitter by ~2 cm (partial views): a free velocity fit reads cm/s of motion and
    # moves the points it was seen with, growing the radius; significance keeps it at rest.
    circle = (3.0, 1.0, 0.3)
    rng = np.random.default_rng(4)
    free = ObstacleTracker(TrackerConfig(velocity_sigmas=0.0))
    gated = ObstacleTracker(TrackerConfig())
    for k in range(30):
        pose = (0.02 * k, 0.0)
        shift = rng.normal(0.0, 0.02, 2)
        pts = _visible_points(pose, (circle[0] + shift[0], circle[1] + shift[1], circle[2]))
        for tracker in (free, gated):
            tracker.update(0.1 * k, pts, pose, wrap=True, angle_increment=2 * math.pi / 180)
    x, y, r, vx, vy = gated.obstacles(2.9)[0]
    assert (vx, vy) == (0.0, 0.0)
    assert math.hypot(x - 3.0, y - 1.0) < 0.03
    # Oracle: the true disc (radius 0.3) plus the jitter and the inflation, no more.
    assert r <= 0.3 + 3 * 0.02 + 3 * 0.01 + 0.02
    fx, fy, fr, fvx, fvy = free.obstacles(2.9)[0]
    assert math.hypot(fvx, fvy) > 0.0                 # the ungated fit reads some motion


def test_two_obstacles_closer_than_the_breakpoint_are_two_tracks_not_one_big_disc():
    # A crossing obstacle passing 9 cm from a still one: one segment by the gap rule.
    a, b = (3.0, -0.35, 0.3), (3.0, 0.34, 0.3)        # surfaces 9 cm apart
    pts_a = _visible_points((0.0, 0.0), a, beams=720)
    pts_b = _visible_points((0.0, 0.0), b, beams=720)
    pts = np.concatenate([pts_a, pts_b])
    order = np.argsort(np.arctan2(pts[:, 1], pts[:, 0]))
    pts = pts[order]
    cfg = TrackerConfig(noise_std=0.01)
    assert len(segment(pts, cfg, spacing=np.hypot(*pts.T) * math.pi / 360)) == 1
    tracker = ObstacleTracker(cfg)
    for k in range(3):
        tracker.update(0.1 * k, pts, (0.0, 0.0), wrap=True, angle_increment=math.pi / 360)
    rows = tracker.obstacles(0.2)
    assert len(rows) == 2
    # Each disc encloses the visible side of its own obstacle and is no larger than it (plus
    # the inflation): the pair's enclosing disc would have a radius of 0.65 m.
    for (cx, cy, cr), seen in ((a, pts_a), (b, pts_b)):
        j = int(np.argmin(np.hypot(rows[:, 0] - cx, rows[:, 1] - cy)))
        x, y, r = rows[j, :3]
        assert np.all(np.hypot(seen[:, 0] - x, seen[:, 1] - y) <= r + 1e-9)
        assert r <= cr + 0.05


def test_a_disc_that_would_hold_the_sensor_starts_again_from_this_scan():
    # Two obstacles seen as one segment (a far view) make one big disc; up close they are
    # told apart, but the remembered points of both would keep the disc big enough to hold
    # the robot. Free space (the sensor and clear_radius about it) contradicts it. (The
    # segment is not cut into circles here, split_depth 0: the merged view this is about;
    # nor are remembered points carved by the scan's free space, which would shrink it too.)
    a, b = (3.0, -0.5, 0.3), (3.7, 0.45, 0.3)         # b behind a, seen from far away
    cfg = TrackerConfig(noise_std=0.01, clear_radius=0.2, cluster_gap=1.0, split_depth=0)
    tracker = ObstacleTracker(cfg)
    far = (-3.0, 0.0)
    pts = np.concatenate([_visible_points(far, a, beams=720), _visible_points(far, b, 720)])
    pts = pts[np.argsort(np.arctan2(pts[:, 1] - far[1], pts[:, 0] - far[0]))]
    for k in range(3):
        tracker.update(0.1 * k, pts, far, wrap=False, angle_increment=math.pi / 360)
    big = tracker.obstacles(0.2)
    assert big[:, 2].max() > 0.55                       # a disc about a and part of b
    near = (3.1, 0.05)                                  # beside a, 0.26 m from its surface
    own = _visible_points(near, a, beams=720)
    tracker.update(0.3, own, near, wrap=True, angle_increment=math.pi / 360)
    rows = tracker.obstacles(0.3)
    # Oracle: the sensor's disc of clear_radius is free, and a's visible side is enclosed.
    for x, y, r in rows[:, :3]:
        assert math.hypot(x - near[0], y - near[1]) >= r + 0.2 - 1e-9
    j = int(np.argmin(np.hypot(rows[:, 0] - a[0], rows[:, 1] - a[1])))
    assert np.all(np.hypot(own[:, 0] - rows[j, 0], own[:, 1] - rows[j, 1]) <= rows[j, 2] + 1e-9)
    assert rows[j, 2] < 0.45


def _scan(pose, circles, beams=360, max_range=8.0):
    """Independent closed form: a full-circle scan of a union of circles (inf: no return)."""
    x, y = pose
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    d = np.column_stack([np.cos(angles), np.sin(angles)])
    ranges = np.full(beams, np.inf)
    for cx, cy, r in circles:
        oc = np.array([cx - x, cy - y])
        b = d @ oc
        disc = b * b - (oc @ oc - r * r)
        t = b - np.sqrt(np.maximum(disc, 0.0))
        ranges = np.where((disc >= 0.0) & (t > 0.0), np.minimum(ranges, t), ranges)
    ranges[ranges > max_range] = np.inf
    return angles, d, ranges


def _free_depth(pose, d, ranges, discs, max_range=8.0):
    """How deep the space the scan saw free (each ray up to its return) enters any disc [m]."""
    s = np.linspace(0.0, 1.0, 200)
    worst = -math.inf
    for k in range(len(ranges)):
        p = np.asarray(pose) + d[k] * (s[:, None] * min(ranges[k], max_range))
        for x, y, r in discs:
            worst = max(worst, float(np.max(r - np.hypot(p[:, 0] - x, p[:, 1] - y))))
    return worst


def test_touching_obstacles_are_fitted_as_circles_that_leave_the_free_space_free():
    # A crossing obstacle overlapping a still one (unknown world seed 11 at t = 12 s), seen
    # from the robot: one segment with no gap and no range maximum between them (the
    # valley cut does not apply). The minimal enclosing circle of the whole bulged 0.4 m
    # into the space the scan saw free; a robot beside them was "inside" it.
    pose = (5.0, -0.7)
    crossing, still = (5.62, 0.22, 0.24), (6.10, 0.28, 0.38)
    angles, d, ranges = _scan(pose, [crossing, still], beams=360)
    hit = np.isfinite(ranges)
    pts = np.asarray(pose) + d[hit] * ranges[hit][:, None]
    cfg = TrackerConfig(noise_std=0.01)
    segments = segment(pts, cfg, wrap=True, spacing=ranges[hit] * 2 * math.pi / 360,
                       sensor=pose)
    assert len(segments) == 1
    one = fit_circle(segments[0], pose, cfg)
    assert _free_depth(pose, d, ranges, [one]) > 0.3          # the old single disc
    fits = fit_circles(segments[0], pose, cfg)
    assert len(fits) >= 2
    # Oracle: the scan's free rays stay out of every disc (to 2 cm), and every return is
    # inside the disc of its own piece, the pieces together being the whole segment.
    assert _free_depth(pose, d, ranges, [c for c, _ in fits]) < 0.02
    assert sum(len(piece) for _, piece in fits) == len(segments[0])
    for (x, y, r), piece in fits:
        assert np.all(np.hypot(piece[:, 0] - x, piece[:, 1] - y) <= r + 1e-9)
    # A single circle is still one circle.
    alone = _visible_points(pose, still, beams=360)
    assert len(fit_circles(alone, pose, cfg)) == 1


def test_free_space_tells_the_points_it_saw_through_from_those_on_or_behind_a_return():
    pose, circle = (1.0, 2.0), (4.0, 3.0, 0.5)
    angles, d, ranges = _scan(pose, [circle], beams=360)
    free = FreeSpace.from_scan(ranges, -math.pi, 2 * math.pi / 360, 0.05, 8.0, 0.0)
    around = np.linspace(0.0, 2 * math.pi, 60)
    surface = np.column_stack([4.0 + 0.5 * np.cos(around), 3.0 + 0.5 * np.sin(around)])
    assert not np.any(free.contradicts(surface, pose, 0.05))   # seen or hidden: not free
    # In front of the obstacle, in the open, beyond range_max, on a beam that told nothing.
    probe = np.array([[3.0, 2.6], [1.0, 4.0], [9.5, 2.0]])
    assert free.contradicts(probe, pose, 0.05).tolist() == [True, True, False]
    blind = ranges.copy()
    blind[:] = np.nan
    nothing = FreeSpace.from_scan(blind, -math.pi, 2 * math.pi / 360, 0.05, 8.0, 0.0)
    assert not np.any(nothing.contradicts(probe, pose, 0.05))


def test_remembered_points_where_the_scan_now_sees_free_space_are_forgotten():
    # A still obstacle a and a crossing one b close beside it, seen for three scans (some
    # of b's returns joined a's track), then b has gone and a is seen alone. The points
    # remembered of b (memory 2 s) kept a's disc over the free space where b was, for 2 s.
    a, b = (3.0, -0.3, 0.3), (3.1, 0.4, 0.3)
    cfg = TrackerConfig(noise_std=0.01, cluster_gap=1.0, split_depth=0)
    sensor = (-3.0, 0.0)

    def run(carve):
        tracker = ObstacleTracker(cfg)
        for k in range(6):
            _, d, ranges = _scan(sensor, [a, b] if k < 3 else [a], beams=720)
            hit = np.isfinite(ranges)
            pts = np.asarray(sensor) + d[hit] * ranges[hit][:, None]
            free = FreeSpace.from_scan(ranges, -math.pi, math.pi / 360, 0.05, 8.0, 0.0)
            tracker.update(0.1 * k, pts, sensor, wrap=True, angle_increment=math.pi / 360,
                           free=free if carve else None)
        return tracker.obstacles(0.5), d, ranges, pts

    kept, d, ranges, _ = run(False)
    assert _free_depth(sensor, d, ranges, kept[:, :3]) > 0.3      # the old: b's points
    rows, d, ranges, pts = run(True)
    # Oracle: the last scan's free rays enter no disc deeper than the carving tolerance and
    # the inflation (and the centre's drift from the first, merged, fit); a's returns are
    # inside a disc.
    assert _free_depth(sensor, d, ranges, rows[:, :3]) < 0.05 + 0.03 + 0.05
    inside = [np.hypot(pts[:, 0] - x, pts[:, 1] - y) <= r + 1e-9 for x, y, r in rows[:, :3]]
    assert np.all(np.any(inside, axis=0))


def test_a_track_whose_every_point_the_scan_sees_through_is_dropped():
    # A crossing obstacle that left the sensor's view of it free (it moved off, its track
    # lost): its track was reported, predicted, for track_timeout (1 s) over free space.
    gone = (3.0, 1.0, 0.3)
    sensor = (0.0, 0.0)
    cfg = TrackerConfig(noise_std=0.01)
    results = {}
    for carve in (False, True):
        tracker = ObstacleTracker(cfg)
        for k in range(4):
            world = [gone] if k < 3 else []
            _, d, ranges = _scan(sensor, world, beams=360)
            hit = np.isfinite(ranges)
            pts = np.asarray(sensor) + d[hit] * ranges[hit][:, None]
            free = FreeSpace.from_scan(ranges, -math.pi, 2 * math.pi / 360, 0.05, 8.0, 0.0)
            tracker.update(0.1 * k, pts, sensor, wrap=True, angle_increment=2 * math.pi / 360,
                           free=free if carve else None)
        results[carve] = tracker.obstacles(0.3)
    assert len(results[False]) == 1                 # the old: reported over free space
    assert len(results[True]) == 0
    # One hidden behind another obstacle (not seen free) is kept.
    tracker = ObstacleTracker(cfg)
    for k in range(4):
        world = [gone] if k < 3 else [(1.5, 0.5, 0.3)]     # now in front of it
        _, d, ranges = _scan(sensor, world, beams=360)
        hit = np.isfinite(ranges)
        pts = np.asarray(sensor) + d[hit] * ranges[hit][:, None]
        tracker.update(0.1 * k, pts, sensor, wrap=True, angle_increment=2 * math.pi / 360,
                       free=FreeSpace.from_scan(ranges, -math.pi, 2 * math.pi / 360, 0.05,
                                                8.0, 0.0))
    rows = tracker.obstacles(0.3)
    assert np.min(np.hypot(rows[:, 0] - gone[0], rows[:, 1] - gone[1])) < 0.05


def test_no_disc_reaches_into_the_body_about_the_sensor():
    # A partial view's enclosing circle bulges towards the sensor: beside two touching
    # obstacles the reported disc could hold the robot's own body, which is free space (the
    # robot is there); the filter then held the robot and the planner refused its start.
    # (Segments not cut into circles, split_depth 0: the bulge this is about.)
    cfg = TrackerConfig(noise_std=0.01, split_depth=0)
    pose = (5.6, -0.4)                             # 0.38 m from the nearer surface
    circles = [(5.62, 0.22, 0.24), (6.10, 0.28, 0.38)]
    _, d, ranges = _scan(pose, circles, beams=360)
    hit = np.isfinite(ranges)
    pts = np.asarray(pose) + d[hit] * ranges[hit][:, None]
    results = {}
    for body in (None, 0.2):
        tracker = ObstacleTracker(dataclasses.replace(cfg, body_radius=body))
        for k in range(3):
            tracker.update(0.1 * k, pts, pose, wrap=True, angle_increment=2 * math.pi / 360)
        results[body] = tracker.obstacles(0.2)
    reach = [math.hypot(x - pose[0], y - pose[1]) - r for x, y, r in results[None][:, :3]]
    assert min(reach) < 0.2                          # the old: a disc inside the body
    rows = results[0.2]
    # Oracle: every disc ends at least body_radius from the sensor, and is only shrunk by
    # what it took of the body (same centres, radius min(R, distance - body)).
    for (x, y, r), (_, _, r0) in zip(rows[:, :3], results[None][:, :3]):
        assert math.hypot(x - pose[0], y - pose[1]) >= r + 0.2 - 1e-9
        assert r == pytest.approx(min(r0, math.hypot(x - pose[0], y - pose[1]) - 0.2))
    assert np.allclose(rows[:, [0, 1, 3, 4]], results[None][:, [0, 1, 3, 4]])


def _scan_pair(tracker, obstacles, path, t0, t1, seed=3, beams=360):
    """Drive a sensor along ``path(t)`` past moving circles; return each reported row's error.

    Oracle: the exact first hits of every beam on the true circles (``ray_cast_circle``, a
    closed form, the nearest over the circles) with 1 cm range noise. Each reported row is
    compared with the true obstacle whose centre is nearest: ``(time, index, radius excess,
    velocity error)``.
    """
    from wmr_common.testing import ray_cast_circle
    rng = np.random.default_rng(seed)
    angles = -math.pi + 2 * math.pi / beams * np.arange(beams)
    rows = []
    for k in range(int(round((t1 - t0) / 0.1)) + 1):
        t = t0 + 0.1 * k
        sx, sy = path(t)
        circles = [(x + vx * t, y + vy * t, r) for x, y, r, vx, vy in obstacles]
        ranges = np.min([ray_cast_circle((sx, sy, 0.0), c, beams) for c in circles], axis=0)
        ranges = ranges + np.where(np.isfinite(ranges), rng.normal(0.0, 0.01, beams), 0.0)
        hit = np.isfinite(ranges)
        pts = np.column_stack([sx + ranges[hit] * np.cos(angles[hit]),
                               sy + ranges[hit] * np.sin(angles[hit])])
        free = FreeSpace.from_scan(ranges, -math.pi, 2 * math.pi / beams, 0.05, 8.0, 0.0)
        tracker.update(t, pts, (sx, sy), wrap=True, angle_increment=2 * math.pi / beams,
                       free=free)
        for x, y, radius, vx, vy in tracker.obstacles(t):
            j = int(np.argmin([math.hypot(x - c[0], y - c[1]) for c in circles]))
            true_v = obstacles[j][3:5]
            rows.append((t, j, radius - circles[j][2],
                         math.hypot(vx - true_v[0], vy - true_v[1])))
    return rows


def test_a_sliver_of_a_still_obstacle_beside_a_crossing_one_does_not_grow_it():
    """A still obstacle half hidden by one crossing in front keeps about its own radius.

    While the crossing obstacle (0.39 m, 0.057 m/s) passes in front of the still one
    (0.49 m) as the sensor drives by, some scans see only 4-6 returns of the still one; a
    circle fitted to such a sliver is far off (0.86, 0.97 m). Oracle: the true radii; every
    reported disc is at most 0.25 m larger than the obstacle nearest its centre (inflation
    and the fitted far side). Catches the far side bounded by the latest fit alone (the
    still one reported with up to 1.5 m for one scan: the goal beside it looked covered).
    """
    obstacles = [(16.327, -0.229, 0.493, 0.0, 0.0), (15.812, -1.639, 0.390, 0.0, 0.057)]
    rows = _scan_pair(ObstacleTracker(TrackerConfig(noise_std=0.01, body_radius=0.2)),
                      obstacles, lambda t: (min(0.527 * t, 17.41), 1.1), 20.0, 36.0)
    assert {j for _, j, _, _ in rows} == {0, 1}          # both tracked
    worst = max(rows, key=lambda row: row[2])
    assert worst[2] <= 0.25, f'a disc {worst[2]:.2f} m larger than obstacle {worst[1]} ' \
        f'at t = {worst[0]:.1f} s'


def test_crossing_obstacles_that_hide_each_other_keep_their_own_velocities():
    """Two obstacles crossing through each other, the small one hidden: no one takes the other's.

    A 0.30 m obstacle at +0.193 m/s and a 0.45 m one at -0.178 m/s cross the sensor's view
    at the same place (the small one hidden behind the large one for a while). Oracle: the
    true velocities; a track may not know its velocity yet (0 before ``velocity_span``), so
    its error may reach the obstacle's speed, but no more (+0.05 m/s): a track that took the
    other obstacle's fit and motion is ~0.37 m/s off. Catches association by the centres'
    distance alone (the hidden small one's track takes the large one's fit: 0.38 m/s).
    """
    obstacles = [(8.546, -2.950, 0.303, 0.0, 0.193), (8.595, 2.556, 0.446, 0.0, -0.178)]
    rows = _scan_pair(ObstacleTracker(TrackerConfig(noise_std=0.01, body_radius=0.2)),
                      obstacles, lambda t: (min(0.45 * t, 6.5), 0.0), 5.0, 25.0)
    assert {j for _, j, _, _ in rows} == {0, 1}
    for t, j, _, error in rows:
        speed = math.hypot(*obstacles[j][3:5])
        assert error <= speed + 0.05, f'obstacle {j} at t = {t:.1f} s: velocity {error:.2f} ' \
            f'm/s off (its speed {speed:.2f})'


def test_a_crossing_obstacle_passing_through_a_still_one_leaves_both_as_they_are():
    """A crossing obstacle that passes through a still one: no phantom motion, no swap.

    A 0.28 m obstacle crossing at 0.113 m/s passes through a still 0.43 m one (their discs
    overlap for about 8 s), seen by a still sensor (benchmark seed 24's geometry). Their
    outline is one segment, often one Kasa circle (0.5-0.8 m) or mostly the crossing one's
    arc with a few returns of the still one. Oracle: the true circles, every scan: each
    obstacle has exactly one reported disc near it, the still one's speed stays within
    0.06 m/s (0.05 measured, from partial views as the crossing one leaves it), the crossing
    one's velocity (once 1 s seen) within 0.03 m/s of the truth, and no reported disc is
    more than 0.025 m (2.5 noise sigmas) inside its obstacle. Catches feeding such fits to a
    track (``merge_tolerance`` None, the tracker before): the two swap, the still one moves
    at 0.19 m/s, and its disc is reported 0.033 m inside it.
    """
    obstacles = [(5.21, -1.73, 0.43, 0.0, 0.0), (6.03, 0.03, 0.28, -0.063, -0.094)]
    t0, t1 = 8.0, 24.0
    rows = _scan_pair(ObstacleTracker(TrackerConfig(noise_std=0.01, body_radius=0.2)),
                      obstacles, lambda t: (4.1, -1.25), t0, t1)
    for k in range(1, int(round((t1 - t0) / 0.1)) + 1):  # reported from the second scan
        t = t0 + 0.1 * k
        now = [j for time, j, _, _ in rows if abs(time - t) < 1e-6]
        assert sorted(now) == [0, 1], f'at t = {t:.1f} s discs near obstacles {now}'
    for t, j, excess, error in rows:
        assert excess >= -0.025, f'obstacle {j} at t = {t:.1f} s reported {-excess:.3f} m small'
        if j == 0:
            assert error <= 0.06, f'the still one moves at {error:.3f} m/s at t = {t:.1f} s'
        elif t >= t0 + 1.0:
            assert error <= 0.03, f'the crossing one is {error:.3f} m/s off at t = {t:.1f} s'


def test_an_obstacle_that_went_away_from_beside_another_is_dropped_not_coasted():
    """A still obstacle overlapping another goes away: its track goes, it does not coast on.

    A 0.25 m obstacle overlaps a 0.4 m one (as seen from a still sensor, their outline is one
    segment whose points both discs hold: both tracks coast) and is removed at t = 3 s. The
    scan then sees through where it was (its remembered points lie in free space in front of
    the larger one). Oracle: the true world, each scan from 0.3 s after the removal: one
    reported disc, on the remaining obstacle and not smaller than it. Caught, before the
    rule that a fit one track holds nearly whole is that track's own, a coasting track
    spared the free-space drop as a track seen this scan is (the removed one reported on for
    ever, the remaining one "merged" with it never measured again); with that rule this world
    no longer coasts them after the removal, and the test guards the outcome.
    """
    from wmr_common.testing import ray_cast_circle
    big, small = (3.0, 0.0, 0.4), (2.7, 0.35, 0.25)
    tracker = ObstacleTracker(TrackerConfig(noise_std=0.01))
    rng = np.random.default_rng(3)
    beams = 360
    angles = -math.pi + 2 * math.pi / beams * np.arange(beams)
    for k in range(60):
        t = 0.1 * k
        circles = [big, small] if t < 3.0 else [big]
        ranges = np.min([ray_cast_circle((0.0, 0.0, 0.0), c, beams) for c in circles], axis=0)
        ranges = ranges + np.where(np.isfinite(ranges), rng.normal(0.0, 0.01, beams), 0.0)
        hit = np.isfinite(ranges)
        pts = np.column_stack([ranges[hit] * np.cos(angles[hit]),
                               ranges[hit] * np.sin(angles[hit])])
        free = FreeSpace.from_scan(ranges, -math.pi, 2 * math.pi / beams, 0.05, 8.0, 0.0)
        tracker.update(t, pts, (0.0, 0.0), wrap=True, angle_increment=2 * math.pi / beams,
                       free=free)
        rows = tracker.obstacles(t)
        if 1 <= k < 30:
            assert len(rows) == 2, f'at t = {t:.1f} s {len(rows)} discs for two obstacles'
        elif k >= 33:
            assert len(rows) == 1, f'at t = {t:.1f} s {len(rows)} discs for one obstacle'
            x, y, r = rows[0, :3]
            assert math.hypot(x - big[0], y - big[1]) < 0.05 and r >= big[2]
