"""wmr_common.scan: LaserScan ranges to points, REP 117's "no return" values left out."""

import math

import numpy as np
import pytest

from wmr_common.scan import scan_points


def test_nan_and_inf_are_no_returns_even_with_an_unbounded_range():
    """A driver may declare ``range_max = inf``: +inf must still not become a point.

    Beams at 0, pi/2, pi, 3 pi/2 (angle_min 0, increment pi/2); the oracle is by hand.
    """
    ranges = [1.0, math.inf, math.nan, -math.inf, 2.0, 0.01]
    points, beams = scan_points(ranges, 0.0, 0.5 * math.pi, 0.05, math.inf)
    assert beams.tolist() == [0, 4]
    assert points == pytest.approx(np.array([[1.0, 0.0], [2.0 * math.cos(2 * math.pi),
                                                          2.0 * math.sin(2 * math.pi)]]))
    assert np.all(np.isfinite(points))


def test_range_limits_and_reach_and_an_empty_scan():
    ranges = np.array([0.04, 0.05, 1.0, 3.0, 3.5, 9.0])
    points, beams = scan_points(ranges, -0.5, 0.1, 0.05, 8.0, reach=3.0)
    assert beams.tolist() == [1, 2, 3]                 # [range_min, min(range_max, reach)]
    angles = -0.5 + 0.1 * beams
    assert points == pytest.approx(np.column_stack([ranges[beams] * np.cos(angles),
                                                    ranges[beams] * np.sin(angles)]))
    points, beams = scan_points(np.full(5, math.nan), 0.0, 0.1, 0.05, 8.0)
    assert points.shape == (0, 2) and beams.size == 0
    points, beams = scan_points([], 0.0, 0.1, 0.05, 8.0)
    assert points.shape == (0, 2) and beams.size == 0
