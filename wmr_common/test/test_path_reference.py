"""Feasible references from grid paths: staircases smoothed, corners filleted, inputs in U_c."""

import math

from hypothesis import given, strategies as st
import numpy as np
import pytest

from wmr_common.path_reference import (feasible_path_reference, PathReferenceError,
                                       simplify_polyline)

SPEED, OMEGA_MAX, CELL = 0.5, 1.5, 0.05


def _staircase(steps, dx, dy, cell=CELL):
    """Return a NavFn-style path: unit grid moves, one cell at a time (dx, dy in {-1, 0, 1})."""
    pts, x, y = [(0.0, 0.0)], 0, 0
    for k in range(steps):
        if dx and (not dy or k % 2 == 0):
            x += dx
        elif dy:
            y += dy
        pts.append((x * cell, y * cell))
    return np.array(pts)


def _polyline_distance(points, polyline):
    """Independent oracle: distance of each point to the nearest segment, by brute force."""
    a, b = polyline[:-1], polyline[1:]
    d = b - a
    best = np.full(len(points), np.inf)
    for ak, dk in zip(a, d):
        s = np.clip(((points - ak) @ dk) / (dk @ dk), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(points - ak - s[:, None] * dk).T))
    return best


def _check_feasible(traj, path, tolerance):
    times, states = traj.dense(8)
    assert np.all(traj.controls[:, 0] > 0.0) and np.all(traj.controls[:, 0] <= SPEED + 1e-12)
    assert np.all(np.abs(traj.controls[:, 1]) <= OMEGA_MAX + 1e-9)
    # The roll-out is the trajectory (eq. 1 holds by construction): it ends on the path's end.
    assert np.allclose(states[-1, :2], path[-1], atol=1e-6)
    assert np.allclose(states[0, :2], path[0], atol=1e-12)
    # It stays near the path: the simplification tolerance plus each fillet's bulge.
    rho = SPEED / OMEGA_MAX
    bulge = rho * (1.0 / math.cos(math.radians(45.0)) - 1.0)   # 90-degree corners at most
    assert _polyline_distance(states[:, :2], path).max() <= tolerance + bulge + 1e-9


@pytest.mark.parametrize('dx, dy', [(0, 1), (-1, 0), (1, 1), (-1, 1), (1, -1), (0, -1)])
def test_navfn_staircases_in_every_direction_are_accepted_and_feasible(dx, dy):
    path = _staircase(80, dx, dy)
    traj = feasible_path_reference(path, SPEED, OMEGA_MAX, tolerance=CELL)
    _check_feasible(traj, path, CELL)
    # The start heading is the path's direction, whatever a pose's quaternion said.
    assert math.isclose(traj.states[0, 2], math.atan2(dy, dx), abs_tol=0.1)


def test_an_l_shaped_grid_path_gets_a_fillet_at_full_speed():
    path = np.array([(0.05 * k, 0.0) for k in range(41)] + [(2.0, 0.05 * k) for k in range(1, 41)])
    traj = feasible_path_reference(path, SPEED, OMEGA_MAX, tolerance=CELL)
    _check_feasible(traj, path, CELL)
    turning = np.abs(traj.controls[:, 1]) > 0.0
    assert np.allclose(np.abs(traj.controls[turning, 1]), OMEGA_MAX)    # radius v / omega_max
    assert np.all(traj.controls[:, 0] == SPEED)
    assert math.isclose(traj.states[-1, 2], math.pi / 2.0, abs_tol=1e-9)


def test_a_tight_zigzag_is_driven_slower_rather_than_refused():
    path = np.array([(0.0, 0.0), (0.1, 0.0), (0.1, 0.1), (0.2, 0.1), (0.2, 0.2)])
    traj = feasible_path_reference(path, SPEED, OMEGA_MAX, tolerance=0.0)
    assert np.all(np.abs(traj.controls[:, 1]) <= OMEGA_MAX + 1e-9)
    assert traj.controls[:, 0].min() < SPEED                    # slower on the tight fillets
    assert np.allclose(traj.states[-1, :2], path[-1], atol=1e-9)


@pytest.mark.parametrize('path, match', [
    ([(0.0, 0.0)], '1 distinct'),
    ([(0.0, 0.0), (0.0, 0.0)], '1 distinct'),
    ([(0.0, 0.0), (math.nan, 1.0)], 'waypoint 1 has a NaN'),
    ([(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)], 'waypoint 1 reverses'),
])
def test_paths_no_unicycle_can_follow_are_refused_naming_the_waypoint(path, match):
    with pytest.raises(PathReferenceError, match=match):
        feasible_path_reference(path, SPEED, OMEGA_MAX)


@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=3, max_size=30),
       st.floats(0.0, 0.2))
def test_simplification_keeps_every_point_within_the_tolerance(points, tolerance):
    pts = np.array(points)
    kept = simplify_polyline(pts, tolerance)
    assert np.array_equal(kept[0], pts[0]) and np.array_equal(kept[-1], pts[-1])
    if len(kept) >= 2 and np.all(np.hypot(*np.diff(kept, axis=0).T) > 0):
        assert _polyline_distance(pts, kept).max() <= tolerance + 1e-9
