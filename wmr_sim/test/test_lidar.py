"""The simulated LiDAR against brute-force ray marching, and its sensor model (REP 117)."""

import math

from hypothesis import assume, given, strategies as st
import numpy as np
import pytest

from wmr_common.scan import scan_points
from wmr_sim.lidar import cast, LidarConfig, sensor_pose


def _march(origin, angle, circles, step=2e-4, limit=9.0):
    """Independent oracle: walk along the ray until a point lies in or on a circle."""
    t = np.arange(0.0, limit, step)
    px, py = origin[0] + t * math.cos(angle), origin[1] + t * math.sin(angle)
    inside = np.zeros(t.size, dtype=bool)
    for cx, cy, r in circles:
        inside |= np.hypot(px - cx, py - cy) <= r
    start = inside[0]
    change = np.flatnonzero(inside != start)
    return t[change[0]] if change.size else math.inf


@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(-math.pi, math.pi),
       st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.05, 1.0)),
                min_size=1, max_size=4))
def test_ranges_match_ray_marching(x, y, th, circles):
    config = LidarConfig(beams=12, range_min=0.0, range_max=9.0, offset=(0.1, -0.05, 0.3))
    sx, sy, syaw = sensor_pose((x, y, th), config.offset)
    # A sensor inside an obstacle is not a state a robot can be in (its disc would overlap).
    assume(all(math.hypot(sx - cx, sy - cy) > r + 1e-3 for cx, cy, r in circles))
    ranges = cast((x, y, th), circles, config)
    for angle, got in zip(syaw + config.beam_angles(), ranges):
        want = _march((sx, sy), angle, circles)
        if math.isinf(want):
            assert math.isinf(got) or got > 8.99
        else:
            assert got == pytest.approx(want, abs=4e-4)


def test_rep117_classes_and_the_points_of_a_scan():
    config = LidarConfig(beams=4, range_min=0.2, range_max=3.0)
    # Beams at -pi, -pi/2, 0, pi/2: a circle ahead at 2 m, one behind closer than range_min,
    # one to the left beyond range_max; nothing to the right.
    circles = [(2.5, 0.0, 0.5), (-0.15, 0.0, 0.1), (0.0, 5.0, 0.5)]
    ranges = cast((0.0, 0.0, 0.0), circles, config)
    assert ranges[2] == pytest.approx(2.0)
    assert ranges[0] == -math.inf and ranges[3] == math.inf and ranges[1] == math.inf
    points, beams = scan_points(ranges, config.angle_min, config.angle_increment,
                                config.range_min, config.range_max)
    assert beams.tolist() == [2] and points == pytest.approx(np.array([[2.0, 0.0]]))
    points, beams = scan_points([1.0, math.nan, 2.0], 0.0, 0.5, 0.1, 5.0, reach=1.5)
    assert beams.tolist() == [0]


def test_noise_and_dropout_follow_their_parameters():
    config = LidarConfig(beams=2000, range_max=20.0, noise_std=0.02, dropout=0.1)
    rng = np.random.default_rng(4)
    ranges = cast((0.0, 0.0, 0.0), [(0.0, 0.0, 5.0)], config, rng)   # inside a 5 m ring
    dropped = np.isnan(ranges)
    assert 0.08 < dropped.mean() < 0.12
    assert np.std(ranges[~dropped] - 5.0) == pytest.approx(0.02, rel=0.1)
    with pytest.raises(ValueError, match='needs an rng'):
        cast((0.0, 0.0, 0.0), [], config)


@pytest.mark.parametrize('changes, match', [
    ({'beams': 0}, 'beams'), ({'fov': 7.0}, 'fov'),
    ({'range_min': 2.0, 'range_max': 1.0}, 'range_min < range_max'),
    ({'dropout': 1.0}, 'dropout'), ({'offset': (0.0, math.nan, 0.0)}, 'offset'),
])
def test_bad_settings_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        LidarConfig(**changes)
