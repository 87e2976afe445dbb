"""summary: each tick's clearance against the obstacle set in force at that tick.

A bag (the project's writer) of a robot driving +x at 0.5 m/s for 10 s. Obstacle A (3.5, 0.6)
is in the plan and the simulator from the start; 4 s in, a ``wmr/obstacles`` message replaces
it by B (1.0, 0.7), the simulator republishes ``sim/obstacles`` and the planner a replan with
B. The robot passes A's place after the replacement and B's before it, so the union of every
obstacle ever seen (the old rule) gives a far smaller clearance (0.1 m) than the sets in force.

Oracle: per sample, written here with plain loops: of each source the latest message received
(bag log time) at or before the sample's, a source's first message also before it when it
came before t0; the sources' sets together; the gap to each obstacle of those.
"""

import math

import pytest
from rclpy.serialization import serialize_message

from wmr_bag.summary import load_run, obstacle_clearance, obstacle_periods, summarize
from wmr_bag.writer import BagWriter
from wmr_common.conversions import fill_odometry, odometry_message, time_from_ns
from wmr_interfaces.msg import CircleObstacle, ObstacleArray, Trajectory, TriggerEvent

T0, DT, SPEED, R_ROBOT = 100.0, 0.01, 0.5, 0.2
A = dict(x=3.5, y=0.6, radius=0.3)
B = dict(x=1.0, y=0.7, radius=0.3)
C = dict(x=5.0, y=-5.0, radius=0.1)
SAMPLES = range(-20, 1001)           # tau = k * DT, log time = stamp


def _header(msg, stamp):
    time_from_ns(int(round(stamp * 1e9)), msg.header.stamp)
    msg.header.frame_id = 'odom'
    return msg


def _odometry(stamp, x):
    return fill_odometry(odometry_message('odom', 'base_link'), int(round(stamp * 1e9)),
                         (x, 0.0, 0.0), (SPEED, 0.0))


def _trajectory(x0, duration, obstacle, reference_time, stamp):
    n = int(duration) + 1
    t = [duration * i / (n - 1) for i in range(n)]
    traj = Trajectory(t=t, x=[x0 + SPEED * a for a in t], y=[0.0] * n, theta=[0.0] * n,
                      v=[SPEED] * (n - 1) + [0.0], omega=[0.0] * n, robot_radius=R_ROBOT,
                      margin=0.1, reference_time=reference_time)
    traj.obstacles = [CircleObstacle(**obstacle)]
    return _header(traj, stamp)


def _obstacles(obstacle, stamp):
    return _header(ObstacleArray(obstacles=[CircleObstacle(**obstacle)]), stamp)


#: (topic, log time [s], obstacle) of every obstacles message of the full bag.
FULL = [('/wmr/trajectory', T0 - 0.3, A), ('/sim/obstacles', T0 - 0.25, A),
        ('/wmr/obstacles', T0 + 4.005, B), ('/sim/obstacles', T0 + 4.015, B),
        ('/wmr/trajectory', T0 + 4.105, B)]


def _write(path, obstacle_messages, stamps=None):
    """Write the bag; the obstacles messages stamped at their log time unless in ``stamps``."""
    items = []
    for topic, log, obstacle in obstacle_messages:
        if topic == '/wmr/trajectory':
            first = log < T0
            msg = (_trajectory(0.0, 10.0, obstacle, 0.0, log) if first
                   else _trajectory(2.25, 5.5, obstacle, 4.5, T0 + 4.5))
            items.append((topic, 'wmr_interfaces/msg/Trajectory', msg, log))
        else:
            stamp = (stamps or {}).get(topic, log)
            items.append((topic, 'wmr_interfaces/msg/ObstacleArray',
                          _obstacles(obstacle, stamp), log))
    for k, tau in enumerate([0.0, 3.0, 6.0, 9.0]):
        event = _header(TriggerEvent(index=k, time=tau, reason='first' if k == 0 else 'trigger',
                                     v=SPEED), T0 + tau + 0.002)
        items.append(('/wmr/events', 'wmr_interfaces/msg/TriggerEvent', event, T0 + tau))
    for k in SAMPLES:
        stamp = T0 + k * DT
        x = SPEED * max(k * DT, 0.0)
        for topic in ('/odom', '/sim/ground_truth'):
            items.append((topic, 'nav_msgs/msg/Odometry', _odometry(stamp, x), stamp))
    items.sort(key=lambda item: item[3])
    with BagWriter(path) as writer:
        for topic, msgtype in sorted({(i[0], i[1]) for i in items}):
            writer.add_topic(topic, msgtype)
        for topic, _, msg, stamp in items:
            writer.write(topic, serialize_message(msg), int(round(stamp * 1e9)))
    return path


def _gap(x, obstacle):
    return math.hypot(x - obstacle['x'], obstacle['y']) - obstacle['radius'] - R_ROBOT


def _oracle(obstacle_messages):
    """Per sample: the gap to the nearest obstacle of the sets in force (see the docstring)."""
    gaps = []
    for k in SAMPLES:
        stamp = T0 + k * DT
        x = SPEED * max(k * DT, 0.0)
        in_force = []
        for topic in ('/wmr/trajectory', '/wmr/obstacles', '/sim/obstacles'):
            own = [(log, o) for t, log, o in obstacle_messages if t == topic]
            latest = [o for log, o in own if log <= stamp + 1e-9]
            if latest:
                in_force.append(latest[-1])
            elif own and own[0][0] <= T0:
                in_force.append(own[0][1])
        gaps.append(min([_gap(x, o) for o in in_force], default=math.inf))
    return gaps


def test_clearance_before_and_after_a_replacement_is_against_the_set_in_force(tmp_path):
    run = load_run(_write(tmp_path / 'bag', FULL))
    assert run.t0 == pytest.approx(T0, abs=1e-9)
    stamps, gaps = obstacle_clearance(run)
    expected = _oracle(FULL)
    assert stamps.tolist() == pytest.approx([T0 + k * DT for k in SAMPLES], abs=1e-9)
    assert gaps.tolist() == pytest.approx(expected, abs=1e-9)
    tau = stamps - T0
    # Before the replacement: A alone (B, near the robot at tau = 2 s, is not there yet).
    before = tau < 4.005
    assert gaps[before].tolist() == pytest.approx(
        [_gap(SPEED * max(a, 0.0), A) for a in tau[before]], abs=1e-9)
    # Once every source has B (the replan from 4.11 s): B alone (A's place is passed at 7 s).
    after = tau > 4.105
    assert gaps[after].tolist() == pytest.approx([_gap(SPEED * a, B) for a in tau[after]],
                                                 abs=1e-9)
    summary = summarize(run, lane_half_width=0.4)
    assert summary['min_obstacle_clearance'] == pytest.approx(min(expected), abs=1e-9)
    assert summary['min_obstacle_clearance'] == pytest.approx(_gap(2.005, B), abs=1e-9)
    union = min(_gap(SPEED * max(k * DT, 0.0), o) for k in SAMPLES for o in (A, B))
    assert union == pytest.approx(0.1) and summary['min_obstacle_clearance'] > union + 0.5


def test_a_source_keeps_its_set_until_its_next_message(tmp_path):
    # No replan and no simulator topic: the plan's A stays in force for the whole run (so
    # the run passes it at 7 s), and B counts only from its message on.
    messages = [FULL[0], FULL[2]]
    run = load_run(_write(tmp_path / 'bag', messages))
    _, gaps = obstacle_clearance(run)
    expected = _oracle(messages)
    assert gaps.tolist() == pytest.approx(expected, abs=1e-9)
    assert summarize(run)['min_obstacle_clearance'] == pytest.approx(_gap(3.5, A), abs=1e-9)
    # tau = 2 s, x = 1: the gap to A, not the 0.2 m to B (not there yet).
    assert gaps[220] == pytest.approx(_gap(1.0, A), abs=1e-9) and _gap(1.0, B) < 0.21


def test_a_latched_set_recorded_late_counts_from_the_start(tmp_path):
    # The recorder got the latched sim/obstacles (stamped before t0) only 2 s into tracking,
    # as it can when it matches the publisher late: that set was there from the start. (The
    # plan, for r, knows only a far obstacle C, never the nearest.)
    plan = ('/wmr/trajectory', T0 - 0.3, C)
    run = load_run(_write(tmp_path / 'bag', [plan, ('/sim/obstacles', T0 + 2.0, A)],
                          stamps={'/sim/obstacles': T0 - 0.5}))
    _, gaps = obstacle_clearance(run)
    assert gaps.tolist() == pytest.approx([_gap(SPEED * max(k * DT, 0.0), A) for k in SAMPLES],
                                          abs=1e-9)
    # Stamped after t0 (a set that came mid-run): from its receipt on, only C before.
    run = load_run(_write(tmp_path / 'bag2', [plan, ('/sim/obstacles', T0 + 2.0, A)]))
    stamps, gaps = obstacle_clearance(run)
    before = stamps < T0 + 2.0 - 1e-9
    assert gaps[before].tolist() == pytest.approx(
        [_gap(SPEED * max(k * DT, 0.0), C) for k in range(-20, 200)], abs=1e-9)
    assert gaps[~before].tolist() == pytest.approx(
        [_gap(SPEED * k * DT, A) for k in range(200, 1001)], abs=1e-9)


def test_a_set_re_sent_unchanged_continues_its_rows():
    # Periods by hand: obstacle P in every message until the last, Q in two stretches.
    class Run:
        t0, simulator_obstacles = 0.0, False

    p, q = (1.0, 2.0, 0.3, 0.0, 0.0, 0.0), (5.0, 2.0, 0.3, 0.0, 0.0, 0.0)
    samples = [(k * 0.125, k * 100) for k in range(100)]        # stamp [s], log time [ns]
    sets = [('wmr/obstacles', -5, 0.0, [p]), ('wmr/obstacles', 100, 0.125, [p, q]),
            ('wmr/obstacles', 150, 0.2, [p]), ('wmr/obstacles', 300, 0.375, [q])]
    # The third message is received between samples 1 and 2: in force from 0.25 s.
    assert obstacle_periods(Run(), sets, samples).tolist() == [
        [*p[:5], 0.0, -math.inf, 0.375], [*q[:5], 0.0, 0.125, 0.25],
        [*q[:5], 0.0, 0.375, math.inf]]


def test_a_bag_that_starts_with_a_replan_is_measured_from_its_reference_time(tmp_path):
    # The recorder joined after the latched first plan was replaced: the bag's only plan is
    # the replan (reference time 4.5 s). Its times count from its reference time, not from 0.
    t = [0.5 * i for i in range(12)]                   # 0 .. 5.5 s, from x = 2.25 m
    replan = _header(Trajectory(t=t, x=[2.25 + SPEED * a for a in t], y=[0.0] * 12,
                                theta=[0.0] * 12, v=[SPEED] * 11, omega=[0.0] * 11,
                                robot_radius=R_ROBOT, margin=0.1, reference_time=4.5),
                     T0 + 4.5)
    items = [('/wmr/trajectory', 'wmr_interfaces/msg/Trajectory', replan, T0 + 4.105)]
    for k, tau in enumerate([0.0, 3.0, 6.0, 9.0]):
        event = _header(TriggerEvent(index=k, time=tau, reason='first' if k == 0 else 'trigger',
                                     v=SPEED), T0 + tau + 0.002)
        items.append(('/wmr/events', 'wmr_interfaces/msg/TriggerEvent', event, T0 + tau))
    for k in range(0, 1001):
        stamp = T0 + k * DT
        items.append(('/odom', 'nav_msgs/msg/Odometry', _odometry(stamp, SPEED * k * DT), stamp))
    items.sort(key=lambda item: item[3])
    with BagWriter(tmp_path / 'bag') as writer:
        for topic, msgtype in sorted({(i[0], i[1]) for i in items}):
            writer.add_topic(topic, msgtype)
        for topic, _, msg, stamp in items:
            writer.write(topic, serialize_message(msg), int(round(stamp * 1e9)))
    run = load_run(tmp_path / 'bag')
    summary = summarize(run)
    assert summary['tracking_window_end'] == pytest.approx(10.0)
    assert summary['rms_tracking_error'] < 1e-9        # the robot is on the replan throughout
    assert summary['final_tracking_error'] < 1e-9      # (old rule: 2.25 m, from tau = 0)
    assert summary['ticks'] == 551                     # tau 4.5 .. 10.0
    assert any('no plan before reference time 4.500 s' in p for p in run.problems)
