"""The planar TF buffer against homogeneous matrices, and its one-line refusals."""

import math

from hypothesis import given, strategies as st
import numpy as np
import pytest

from wmr_common.frames import FrameBuffer, FrameError, Pose2D

coord = st.floats(-50, 50)
angle = st.floats(-math.pi, math.pi)


def _matrix(p):
    """Independent oracle: the 3x3 homogeneous matrix of a planar transform."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    return np.array([[c, -s, p.x], [s, c, p.y], [0.0, 0.0, 1.0]])


def _pose(m):
    return Pose2D(m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0]))


def _same(a, b, tol=1e-9):
    return (math.isclose(a.x, b.x, abs_tol=tol) and math.isclose(a.y, b.y, abs_tol=tol)
            and abs(math.remainder(a.yaw - b.yaw, 2 * math.pi)) < tol)


@given(coord, coord, angle, coord, coord, angle)
def test_compose_and_inverse_are_the_matrix_products(x1, y1, a1, x2, y2, a2):
    p, q = Pose2D(x1, y1, a1), Pose2D(x2, y2, a2)
    assert _same(p.compose(q), _pose(_matrix(p) @ _matrix(q)), 1e-7)
    assert _same(p.inverse(), _pose(np.linalg.inv(_matrix(p))), 1e-7)
    pts = np.array([[1.0, 2.0], [-3.0, 0.5]])
    hom = (_matrix(p) @ np.c_[pts, np.ones(2)].T).T[:, :2]
    assert np.allclose(p.apply(pts), hom, atol=1e-7)


def test_map_odom_base_link_chain():
    buf = FrameBuffer()
    map_odom = Pose2D(2.0, -1.0, 0.5)
    buf.set_transform('map', 'odom', map_odom, static=True)
    buf.set_transform('odom', 'base_link', Pose2D(1.0, 0.0, 0.0), stamp=1.0)
    buf.set_transform('odom', 'base_link', Pose2D(3.0, 0.0, 1.0), stamp=2.0)
    got = buf.lookup('map', 'base_link', 1.5)             # interpolated halfway
    want = _pose(_matrix(map_odom) @ _matrix(Pose2D(2.0, 0.0, 0.5)))
    assert _same(got, want)
    # The other direction is the inverse; a map-frame goal in odom, as the planner needs.
    assert _same(buf.lookup('base_link', 'map', 1.5), want.inverse())
    goal = buf.transform_pose('odom', 'map', Pose2D(5.0, 5.0, 0.0))
    assert _same(goal, _pose(np.linalg.inv(_matrix(map_odom)) @ _matrix(Pose2D(5, 5, 0))))
    assert _same(buf.lookup('/odom', 'odom'), Pose2D(0.0, 0.0, 0.0))


def test_yaw_interpolates_the_short_way_across_pi():
    buf = FrameBuffer()
    buf.set_transform('odom', 'base_link', Pose2D(0.0, 0.0, math.pi - 0.1), stamp=0.0)
    buf.set_transform('odom', 'base_link', Pose2D(0.0, 0.0, -math.pi + 0.1), stamp=1.0)
    assert abs(abs(buf.lookup('odom', 'base_link', 0.5).yaw) - math.pi) < 1e-12


@pytest.mark.parametrize('setup, target, source, time, match', [
    ([], 'map', 'odom', None, "frame 'map' is unknown"),
    ([('map', 'odom'), ('world', 'base_link')], 'map', 'base_link', None, 'not connected'),
    ([('odom', 'base_link')], 'odom', 'base_link', 5.0, r'known for \[1.000, 1.000\] s'),
])
def test_unanswerable_lookups_are_refused_with_one_line(setup, target, source, time, match):
    buf = FrameBuffer(tolerance=0.5)
    for parent, child in setup:
        buf.set_transform(parent, child, Pose2D(0.0, 0.0, 0.0), stamp=1.0)
    with pytest.raises(FrameError, match=match) as info:
        buf.lookup(target, source, time)
    assert '\n' not in str(info.value)


def test_bad_transforms_are_refused():
    buf = FrameBuffer()
    buf.set_transform('map', 'odom', Pose2D(0.0, 0.0, 0.0), static=True)
    with pytest.raises(FrameError, match="already has parent 'map'"):
        buf.set_transform('world', 'odom', Pose2D(0.0, 0.0, 0.0), static=True)
    with pytest.raises(FrameError, match='NaN'):
        buf.set_transform('odom', 'base_link', Pose2D(math.nan, 0.0, 0.0))
    with pytest.raises(FrameError, match='different non-empty'):
        buf.set_transform('odom', 'odom', Pose2D(0.0, 0.0, 0.0))


def test_history_is_bounded_and_late_messages_are_inserted_in_order():
    buf = FrameBuffer(history=1.0, tolerance=0.0)
    for k in range(30):
        buf.set_transform('odom', 'base_link', Pose2D(0.1 * k, 0.0, 0.0), stamp=0.1 * k)
    buf.set_transform('odom', 'base_link', Pose2D(2.85, 0.0, 0.0), stamp=2.85)
    assert math.isclose(buf.lookup('odom', 'base_link', 2.85).x, 2.85)
    assert math.isclose(buf.lookup('odom', 'base_link', 2.875).x, 2.875)
    with pytest.raises(FrameError, match='not at 0.500 s'):
        buf.lookup('odom', 'base_link', 0.5)               # older than the history


def test_a_transformed_trajectory_is_the_roll_out_of_the_same_controls():
    """Rigid motions map solutions of eq. (1) to solutions: the roll-out is the oracle."""
    from wmr_common.frames import transform_obstacle_rows, transform_trajectory
    from wmr_common.unicycle import TimedTrajectory

    controls = np.array([[0.5, 0.3], [0.4, -0.6], [0.6, 0.0]])
    traj = TimedTrajectory.from_rollout([0.0, 1.0, 2.5, 3.0], [1.0, 2.0, 0.4], controls)
    pose = Pose2D(-3.0, 1.5, 2.2)
    moved = transform_trajectory(traj, pose)
    start = pose.compose(Pose2D(*traj.states[0]))
    rolled = TimedTrajectory.from_rollout(traj.t, [start.x, start.y, start.yaw], controls)
    assert np.allclose(moved.states[:, :2], rolled.states[:, :2], atol=1e-12)
    assert np.allclose(np.remainder(moved.states[:, 2] - rolled.states[:, 2] + np.pi,
                                    2 * np.pi) - np.pi, 0.0, atol=1e-12)
    rows = transform_obstacle_rows([[1.0, 0.0, 0.3, 0.2, 0.0]], pose)
    assert rows[0, 2] == 0.3
    assert np.allclose(rows[0, :2], pose.apply(np.array([1.0, 0.0])))
    assert np.allclose(rows[0, 3:], [0.2 * math.cos(2.2), 0.2 * math.sin(2.2)])


def test_to_frame_is_none_in_the_frame_and_one_line_otherwise():
    buf = FrameBuffer()
    buf.set_transform('map', 'odom', Pose2D(1.0, 0.0, 0.0), static=True)
    assert buf.to_frame('odom', '', 'plan') is None and buf.to_frame('odom', '/odom', 'x') is None
    assert _same(buf.to_frame('odom', 'map', 'plan'), Pose2D(-1.0, 0.0, 0.0))
    with pytest.raises(FrameError, match="plan in frame 'lidar', not the planning frame 'odom'"):
        buf.to_frame('odom', 'lidar', 'plan')
