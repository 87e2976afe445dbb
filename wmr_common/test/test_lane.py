"""Tests of the shared lane geometry (issue 22 item 3): the lane is the path itself.

Oracles are independent of :class:`LanePath`: the path sampled 400 times per interval along
its exact arcs (``TimedTrajectory.dense``), the nearest sample by brute force.
"""

import math

import numpy as np
import pytest

from wmr_common import lane as lane_module
from wmr_common.lane import LanePath
from wmr_common.unicycle import TimedTrajectory


def _traj(controls, dt=0.2, start=(0.0, 0.0, 0.0)):
    controls = np.asarray(controls, dtype=float)
    t = np.arange(controls.shape[0] + 1) * dt
    return TimedTrajectory.from_rollout(t, list(start), controls)


def _line():
    return _traj([[0.5, 0.0]] * 40)


def _arc():
    return _traj([[0.5, 0.8]] * 40)                   # radius 0.625 m, 3.2 rad


def _polyline():
    # Straight, turn on the spot, straight, turn on the spot, straight: corners of 90 deg.
    return _traj([[0.5, 0.0]] * 10 + [[0.0, 1.5708 / 0.4]] * 2 + [[0.5, 0.0]] * 10
                 + [[0.0, -1.5708 / 0.4]] * 2 + [[0.5, 0.0]] * 10)


def _s_bend():
    return _traj([[0.5, 0.8 * math.sin(k / 6.0)] for k in range(60)])


def _hairpin():
    # Out 3 m, a half turn of radius 0.31 m, back 3 m: the legs are 0.61 m apart.
    return _traj([[0.5, 0.0]] * 30 + [[0.3, math.pi / 3.2]] * 16 + [[0.5, 0.0]] * 30, dt=0.2)


def _reversing_start():
    # Issue 22's plan: it starts by reversing (v -0.2, omega 1.5), then drives forwards.
    return _traj([[-0.2, 1.5]] * 5 + [[0.6, -0.6]] * 5 + [[0.6, 0.0]] * 20,
                 start=(0.0, -0.25, -0.9))


def _replanned():
    # The plan in force across a replan: a kink where the new plan starts (30 deg).
    first = _traj([[0.5, 0.0]] * 10)
    second = _traj([[0.5, 0.3]] * 10, start=tuple(first.states[-1, :2]) + (0.5,))
    t = np.concatenate([first.t, first.t[-1] + second.t[1:]])
    states = np.concatenate([first.states[:-1], second.states])
    controls = np.concatenate([first.controls, second.controls])
    return TimedTrajectory(t, states, controls)


PATHS = {'line': _line, 'arc': _arc, 'polyline': _polyline, 's_bend': _s_bend,
         'hairpin': _hairpin, 'reversing_start': _reversing_start, 'replanned': _replanned}


def _oracle(traj):
    """Sample the path densely along its exact arcs: the unique points (M, 2)."""
    _, states = traj.dense(400)
    xy = states[:, :2]
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-12])
    return xy[keep]


def _oracle_distance(xy, x, y):
    return float(np.min(np.hypot(xy[:, 0] - x, xy[:, 1] - y)))


def _points_around(traj, rng, count, spread):
    """Points scattered about the path: around its samples and beyond both ends."""
    _, states = traj.dense(4)
    k = rng.integers(0, states.shape[0], count)
    return states[k, :2] + rng.uniform(-spread, spread, (count, 2))


@pytest.mark.parametrize('name', sorted(PATHS))
def test_distance_is_the_brute_force_nearest_distance(name):
    traj = PATHS[name]()
    lane = LanePath(traj)
    oracle = _oracle(traj)
    rng = np.random.default_rng(3)
    pts = _points_around(traj, rng, 300, 1.2)
    far = rng.uniform(-6.0, 6.0, (40, 2))            # well off the path: the slow path
    pts = np.concatenate([pts, far])
    dist = lane.distances(pts[:, 0], pts[:, 1])
    for (x, y), dv in zip(pts, dist):
        ref = _oracle_distance(oracle, x, y)
        # Any reference time: the projection never depends on where the search starts.
        d, _ = lane.project(x, y, float(rng.uniform(-5.0, 20.0)))
        assert abs(d) == pytest.approx(ref, abs=1e-3)     # chord error < 0.3 mm
        assert dv == pytest.approx(abs(d), abs=1e-12)


@pytest.mark.parametrize('name', sorted(PATHS))
def test_grad_d_is_the_left_normal_of_the_direction(name):
    """The filter's lane rows take grad d as the direction's left normal (safety.build).

    Checked by central differences of |d| (d's sign may switch where the nearest point
    jumps, |d| is the distance), at points whose nearest point is unique.
    """
    traj = PATHS[name]()
    lane = LanePath(traj)
    oracle = _oracle(traj)
    rng = np.random.default_rng(5)
    h = 1e-6
    checked = 0
    for x, y in _points_around(traj, rng, 300, 0.5):
        dist = np.hypot(oracle[:, 0] - x, oracle[:, 1] - y)
        k = int(np.argmin(dist))
        # Unique nearest point: every sample more than 5 cm from it is >= 1 cm farther.
        apart = np.hypot(oracle[:, 0] - oracle[k, 0], oracle[:, 1] - oracle[k, 1]) > 0.05
        if dist[k] < 1e-3 or np.min(dist[apart]) < dist[k] + 0.01:
            continue
        d, heading = lane.project(x, y, 0.0)
        gx = (abs(lane.project(x + h, y, 0.0)[0]) - abs(lane.project(x - h, y, 0.0)[0])) / 2 / h
        gy = (abs(lane.project(x, y + h, 0.0)[0]) - abs(lane.project(x, y - h, 0.0)[0])) / 2 / h
        nx, ny = -math.sin(heading), math.cos(heading)
        sign = math.copysign(1.0, d)
        assert (gx, gy) == pytest.approx((sign * nx, sign * ny), abs=1e-4)
        # And it points away from the nearest point: -grad|d| leads back to the path.
        assert sign * (nx * (x - oracle[k, 0]) + ny * (y - oracle[k, 1])) \
            == pytest.approx(dist[k], abs=2e-3)
        checked += 1
    assert checked > 60


@pytest.mark.parametrize('name', ['line', 'arc', 's_bend', 'hairpin'])
def test_sign_is_positive_on_the_left_and_the_direction_is_the_tangent(name):
    traj = PATHS[name]()
    lane = LanePath(traj)
    oracle = _oracle(traj)
    rng = np.random.default_rng(11)
    checked = 0
    times = np.linspace(0.3, traj.t[-1] - 0.3, 60)
    states, _ = traj.sample(times)
    for (x0, y0, th), time in zip(states, times):
        offset = float(rng.uniform(-0.28, 0.28))
        x, y = x0 - offset * math.sin(th), y0 + offset * math.cos(th)
        d, heading = lane.project(x, y, float(time))
        assert abs(d) == pytest.approx(_oracle_distance(oracle, x, y), abs=1e-3)
        if _oracle_distance(oracle, x, y) < abs(offset) - 1e-3:
            continue          # inside the hairpin's turn: another part of the path is nearer
        assert d == pytest.approx(offset, abs=1e-3)
        assert math.cos(heading - th) > math.cos(0.05)
        checked += 1
    assert checked > 40


def test_no_strip_before_a_reversing_start():
    """Issue 22 item 1: the robot drives away along its start heading, out of the lane.

    Fig. 1's line at 0.6 m/s, the start 0.25 m right of it heading -0.9 rad, the plan
    starting by reversing (v -0.2, omega 1.5). The old geometry extended the first segment
    backwards along its chord (along the robot's heading) and called the robot 0.26 m from
    the path all the way out. The distance must grow as the robot drives off.
    """
    traj = _reversing_start()
    lane = LanePath(traj)
    oracle = _oracle(traj)
    times = np.linspace(0.0, 15.0, 151)
    x0, y0, th0 = traj.states[0]
    xs = x0 + 0.6 * times * math.cos(th0)
    ys = y0 + 0.6 * times * math.sin(th0)
    dist = lane.distances(xs, ys)
    ref = np.array([_oracle_distance(oracle, x, y) for x, y in zip(xs, ys)])
    assert dist == pytest.approx(ref, abs=1e-3)
    assert np.all(np.diff(dist[10:]) > 0.0)                  # growing once off the plan
    assert dist[-1] > 7.0                                  # 9 m driven: no 0.26 m strip
    assert np.count_nonzero(dist > 0.4) > 120               # outside a 0.4 m lane
    # The filter's lane rows push back: the look-ahead point's -grad |d| leads to the path.
    for x, y, time in zip(xs[20::20], ys[20::20], times[20::20]):
        qx, qy = x + 0.05 * math.cos(th0), y + 0.05 * math.sin(th0)
        d, heading = lane.project(qx, qy, float(time))
        back = -math.copysign(1.0, d) * np.array([-math.sin(heading), math.cos(heading)])
        step = np.array([qx, qy]) + 1e-3 * back
        assert _oracle_distance(oracle, *step) < _oracle_distance(oracle, qx, qy) - 0.9e-3


def test_reversing_start_look_ahead_point_is_inside_by_the_look_ahead():
    """A robot on the start pose of a reversing plan: q is l behind the path's start."""
    traj = _reversing_start()
    lane = LanePath(traj)
    x0, y0, th0 = traj.states[0]
    assert lane.start_heading == pytest.approx(th0)
    for l_ in (0.05, 0.1):
        d, _ = lane.project(x0 + l_ * math.cos(th0), y0 + l_ * math.sin(th0), 0.0)
        assert abs(d) == pytest.approx(l_, abs=1e-6)


def test_the_lane_ends_with_the_path():
    """No extension past either end: a point beyond an end is measured to the end point."""
    traj = TimedTrajectory.from_rollout(np.linspace(0, 2, 3), [0, 0, 0], [[1.0, 0.0]] * 2)
    lane = LanePath(traj)
    assert lane.valid
    assert lane.project(1.0, 0.2, 1.0) == pytest.approx((0.2, 0.0))     # beside: lateral
    d, heading = lane.project(3.0, 0.2, 2.0)                           # beyond the end
    assert abs(d) == pytest.approx(math.hypot(1.0, 0.2))
    # grad d = sign(d) * unit(z - end): left normal of the direction returned.
    g = np.array([1.0, 0.2]) / math.hypot(1.0, 0.2) * math.copysign(1.0, d)
    assert (-math.sin(heading), math.cos(heading)) == pytest.approx(tuple(g))
    d, _ = lane.project(-1.0, -0.1, 0.0)                               # before the start
    assert d == pytest.approx(-math.hypot(1.0, 0.1))
    assert lane.distances([5.0, -3.0], [0.0, 0.0]) == pytest.approx([3.0, 3.0])
    still = TimedTrajectory.from_rollout(np.linspace(0, 2, 3), [0, 0, 0], [[0.0, 0.5]] * 2)
    assert not LanePath(still).valid
    assert np.all(np.isnan(LanePath(still).distances([0.0], [0.0])))


def test_hairpin_projection_is_the_nearer_leg_whatever_the_hint():
    """Drifting from one leg of a hairpin to the other: always the nearer leg, both ways."""
    traj = _hairpin()
    lane = LanePath(traj)
    oracle = _oracle(traj)
    # The legs: y = 0 (out, t < 6 s) and y ~ 0.6 (back, t > 9.2 s); x = 1.5 is on both.
    y_back = float(traj.sample(12.0)[0][1])
    for y in np.linspace(-0.2, y_back + 0.2, 41):
        for time in (3.0, 12.0):             # reference on the out leg, then the back leg
            d, heading = lane.project(1.5, float(y), time)
            assert abs(d) == pytest.approx(_oracle_distance(oracle, 1.5, y), abs=1e-3)
            nearer_out = abs(y) < abs(y - y_back)
            if abs(abs(y) - abs(y - y_back)) > 1e-3:
                assert math.cos(heading) == pytest.approx(1.0 if nearer_out else -1.0, abs=1e-3)
    # The old search walked from its hint: a walk along the out leg to x = 1.5 stayed there
    # with the robot 0.1 m from the back leg. Same sequence, now the true distance.
    lane = LanePath(traj)
    for x in np.linspace(0.0, 1.5, 16):
        lane.project(float(x), 0.0, float(x) / 0.5)
    d, _ = lane.project(1.5, y_back - 0.1, 3.0)
    assert abs(d) == pytest.approx(0.1, abs=1e-3)


def test_fast_path_is_exact_at_the_reach_of_the_cell_lists():
    """Points at the reach of a cell's segment list: the global nearest, both sides of it."""
    traj = _s_bend()
    lane = LanePath(traj)
    oracle = _oracle(traj)
    reach = lane_module._CELL_REACH
    times = np.linspace(0.5, traj.t[-1] - 0.5, 40)
    states, _ = traj.sample(times)
    for (x0, y0, th), time in zip(states, times):
        for offset in (reach - 1e-3, reach, reach + 1e-3, -reach - 1e-3, 2.5 * reach):
            x, y = x0 - offset * math.sin(th), y0 + offset * math.cos(th)
            d, _ = lane.project(x, y, float(time))
            assert abs(d) == pytest.approx(_oracle_distance(oracle, x, y), abs=1e-3)


def test_fresh_copy_shares_the_polyline_not_the_history():
    traj = _hairpin()
    lane = LanePath(traj)
    lane.project(1.5, 0.55, 12.0)
    copy = lane.fresh()
    assert copy._hinted is False and lane._hinted is True
    for x, y in ((0.5, 0.1), (1.5, 0.4), (2.9, 0.3)):
        assert copy.project(x, y, 1.0) == lane.project(x, y, 1.0) \
            == LanePath(traj).project(x, y, 1.0)
    assert lane.index_at(-1.0) == 0 and lane.index_at(1e9) == lane._n - 1


def test_bad_points_are_refused_naming_them():
    lane = LanePath(_line())
    with pytest.raises(ValueError, match='non-finite point'):
        lane.project(math.nan, 0.0, 0.0)
    with pytest.raises(ValueError, match='differ in size'):
        lane.distances([0.0, 1.0], [0.0])


def _brute_force_distance(traj, x, y):
    """Independent oracle: signed distance to a very dense sampling of the exact arcs."""
    _, states = traj.dense(400)
    d2 = (states[:, 0] - x) ** 2 + (states[:, 1] - y) ** 2
    k = int(np.argmin(d2))
    th = states[k, 2]
    lat = -math.sin(th) * (x - states[k, 0]) + math.cos(th) * (y - states[k, 1])
    return math.copysign(math.sqrt(d2[k]), lat), th


def test_projection_matches_brute_force_on_a_curved_path():
    t = np.linspace(0.0, 10.0, 51)
    controls = np.column_stack([np.full(50, 0.5), 0.8 * np.sin(np.linspace(0, 4, 50))])
    traj = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.3], controls)
    lane = LanePath(traj)
    rng = np.random.default_rng(7)
    for time in np.linspace(0.2, 9.8, 40):
        state, _ = traj.sample(time)
        # A point up to 0.35 m off the path, projected from a reference time 1 s away.
        offset = rng.uniform(-0.35, 0.35)
        x = state[0] - offset * math.sin(state[2])
        y = state[1] + offset * math.cos(state[2])
        d, heading = lane.project(x, y, time + rng.uniform(-1.0, 1.0))
        d_ref, th_ref = _brute_force_distance(traj, x, y)
        assert d == pytest.approx(d_ref, abs=1e-3)
        assert d == pytest.approx(offset, abs=2e-3)
        assert math.cos(heading - th_ref) > math.cos(0.05)
