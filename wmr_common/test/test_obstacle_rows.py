"""One rule for a bad obstacle from any source: refused row by row, the rest used (issue 22)."""

import math

import numpy as np
import pytest

from wmr_common.conversions import (check_obstacle_rows, obstacle_rows_from_messages,
                                    obstacle_velocities_from_message, obstacles_from_flat,
                                    obstacles_from_message, obstacles_to_message)
from wmr_interfaces.msg import CircleObstacle, ObstacleArray, Trajectory

NAN, INF = math.nan, math.inf

#: Rows [x, y, R, vx, vy]; index -> the field a refusal must name (None: kept).
ROWS = [((1.0, 0.0, 0.3, 0.0, 0.0), None),
        ((NAN, 0.0, 0.3, 0.0, 0.0), 'x is nan'),
        ((2.0, 1.0, -0.1, 0.0, 0.0), 'radius is -0.1, not > 0'),
        ((3.0, -1.0, 0.2, 0.5, 0.0), None),
        ((4.0, INF, 0.2, 0.0, 0.0), 'y is inf'),
        ((5.0, 0.0, 0.0, 0.0, 0.0), 'radius is 0.0, not > 0'),
        ((6.0, 0.0, 0.2, 0.0, -INF), 'vy is -inf'),
        ((7.0, 0.5, 0.4, 0.0, 0.1), None)]


def _msgs():
    return [CircleObstacle(x=r[0], y=r[1], radius=r[2], vx=r[3], vy=r[4]) for r, _ in ROWS]


def _check(kept, refused, source):
    # Oracle: the table above, by hand.
    np.testing.assert_array_equal(kept, np.array([r for r, why in ROWS if why is None]))
    bad = [(i, why) for i, (_, why) in enumerate(ROWS) if why is not None]
    assert len(refused) == len(bad)
    for line, (i, why) in zip(refused, bad):
        assert '\n' not in line
        assert line.startswith(f'{source}: obstacle {i} refused (') and why in line, line


def test_the_rule_on_rows():
    kept, refused = check_obstacle_rows([r for r, _ in ROWS], 'test')
    _check(kept, refused, 'test')
    kept, refused = check_obstacle_rows(np.zeros((0, 3)))
    assert kept.shape == (0, 3) and refused == []


def test_an_obstacle_array_keeps_its_good_rows_with_their_velocities():
    msg = ObstacleArray(obstacles=_msgs())
    refused = []
    rows = obstacles_from_message(msg, refused)
    want = np.array([r for r, why in ROWS if why is None])
    np.testing.assert_array_equal(rows, want[:, :3])
    # Velocities of the same rows (a zip of the two stays aligned).
    np.testing.assert_array_equal(obstacle_velocities_from_message(msg), want[:, 3:5])
    _check(np.column_stack([rows, want[:, 3:5]]), refused, 'wmr/obstacles')
    # Without a list to take the reasons nothing is dropped unsaid: they are raised.
    with pytest.raises(ValueError, match=r'obstacle 1 refused \(x is nan.*obstacle 2 refused'):
        obstacles_from_message(msg)


def test_trajectory_and_request_obstacles_follow_the_same_rule():
    traj = Trajectory(obstacles=_msgs())
    kept, refused = obstacle_rows_from_messages(traj.obstacles, 'wmr/trajectory')
    _check(kept, refused, 'wmr/trajectory')
    kept, refused = obstacle_rows_from_messages(_msgs(), 'wmr/plan request')
    _check(kept, refused, 'wmr/plan request')


def test_flat_parameters_follow_the_same_rule():
    flat = [v for r, _ in ROWS for v in r[:3]]
    refused = []
    rows = obstacles_from_flat(flat, refused, 'obstacles')
    # Oracle: a bad velocity is no part of a flat [x, y, R] row (rows 0, 3, 6 and 7 kept).
    np.testing.assert_array_equal(rows, np.array([ROWS[i][0][:3] for i in (0, 3, 6, 7)]))
    assert [line.split(' refused')[0] for line in refused] == [
        f'obstacles: obstacle {i}' for i in (1, 2, 4, 5)]
    # A parameter set is refused whole when there is no list, naming the rows.
    with pytest.raises(ValueError, match=r'obstacle 2 refused \(radius is -0.1'):
        obstacles_from_flat(flat)
    with pytest.raises(ValueError, match='triples'):
        obstacles_from_flat([1.0, 2.0], [])
    assert obstacles_from_flat([]).shape == (0, 3)


def test_round_trip_of_good_obstacles_is_unchanged():
    rows = np.array([[1.0, 2.0, 0.3, 0.1, -0.2], [0.0, -1.0, 0.5, 0.0, 0.0]])
    msg = obstacles_to_message(rows)
    refused = []
    np.testing.assert_array_equal(obstacles_from_message(msg, refused), rows[:, :3])
    np.testing.assert_array_equal(obstacle_velocities_from_message(msg), rows[:, 3:])
    assert refused == []
