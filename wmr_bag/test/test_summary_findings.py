"""summary: what a run failed to do is a key and a problem line (issue 22 item 5).

Synthetic runs of a robot on a 10 s line at 0.5 m/s (ground truth and odometry every 10 ms
from t0 = 100 s), each with one failure built in: a stop the controller does not report,
chatter, infeasible events, an end short of the plan's end pose, a start outside the lane,
planner refusals in a bag written with the project's writer. The oracle of each is the
failure as built (its start, length, count), never the code under test.
"""

import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import UInt32

from wmr_bag.summary import load_run, plan_in_force, RunData, summarize
from wmr_bag.writer import BagWriter
from wmr_common.conversions import fill_odometry, odometry_message, time_from_ns
from wmr_common.unicycle import TimedTrajectory
from wmr_interfaces.msg import PlannerStatus, Trajectory, TriggerEvent

T0, DT, SPEED, DURATION = 100.0, 0.01, 0.5, 10.0
TAU = np.round(DT * np.arange(int(DURATION / DT) + 1), 9)


def _line(speed=SPEED, duration=DURATION, start=(0.0, 0.0)):
    t = np.linspace(0.0, duration, 11)
    return TimedTrajectory.from_rollout(t, [start[0], start[1], 0.0], [[speed, 0.0]] * 10)


def _run(x, y=None, events=None, trajectory=None, **fields):
    """Return a run with ground truth and odometry (x, y) at TAU, events (time, reason)."""
    y = np.zeros_like(x) if y is None else y
    truth = np.column_stack([x, y, np.zeros_like(x)])
    if events is None:
        events = [(0.0, 'first'), (3.0, 'trigger'), (6.0, 'trigger'), (9.0, 'trigger')]
    times = np.array([e[0] for e in events])
    traj = trajectory or _line()
    desired, _ = traj.sample(times)
    at = np.clip(np.round(times / DT).astype(int), 0, TAU.size - 1)
    values = dict(odom_t=T0 + TAU, odom=truth.copy(), truth_t=T0 + TAU, truth=truth,
                  trajectory=traj, robot_radius=0.2, event_stamp=T0 + times, event_time=times,
                  event_dt=np.diff(times, prepend=times[0]),
                  event_reason=[e[1] for e in events],
                  event_error=truth[at] - desired, event_h=np.full(times.size, 0.3),
                  event_u=np.zeros((times.size, 2)))
    values.update(fields)
    return RunData(**values)


def _tracking():
    return SPEED * TAU


def test_a_clean_run_has_no_problem_and_zero_findings():
    summary = summarize(_run(_tracking()), lane_half_width=0.4)
    assert summary['problems'] == []
    assert (summary['stalls'], summary['stall_time'], summary['chatter'],
            summary['chatter_time']) == (0, 0.0, 0, 0.0)
    assert summary['filter_infeasible_time'] == 0.0 and summary['filter_infeasible'] == 0
    assert summary['unsafe_start'] is False
    assert summary['final_goal_distance'] == pytest.approx(0.0, abs=1e-12)
    assert summary['planner_failures'] is None            # no wmr/planner_status: old bag


def test_a_stop_the_controller_does_not_report_is_a_stall_from_the_ground_truth():
    # Stands still from tau 4 s to 7 s (3 s), then goes on at 0.5 m/s and ends 1.5 m short.
    x = SPEED * np.clip(TAU, None, 4.0) + SPEED * np.clip(TAU - 7.0, 0.0, None)
    summary = summarize(_run(x), lane_half_width=0.4)
    assert summary['stalls'] == 1
    assert summary['stall_time'] == pytest.approx(3.0, abs=1e-9)
    lines = [p for p in summary['problems'] if p.startswith('stall:')]
    assert len(lines) == 1 and 'for 3.00 s (longer than 2 s) from tau 4.000 s' in lines[0]
    assert 'did not report it' in lines[0]
    # It ends 1.5 m from the end of the plan (5, 0): not arrived.
    assert summary['final_goal_distance'] == pytest.approx(1.5, abs=1e-9)
    assert any(p.startswith('not arrived: the robot ends 1.500 m') for p in summary['problems'])


def test_a_short_stop_or_a_stop_with_the_reference_is_no_stall():
    short = SPEED * np.clip(TAU, None, 4.0) + SPEED * np.clip(TAU - 4.9, 0.0, None)
    # 0.9 s: no stall (ends 0.45 m short: that is the only problem)
    summary = summarize(_run(short), lane_half_width=0.4)
    assert summary['stalls'] == 0 and summary['stall_time'] == 0.0
    assert [p.split(':')[0] for p in summary['problems']] == ['not arrived']
    # The reference itself stands from 4 s to 7 s: the robot standing with it is no stall.
    t = np.array([0.0, 4.0, 7.0, 10.0])
    halting = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0],
                                           [[SPEED, 0.0], [0.0, 0.0], [SPEED, 0.0]])
    x = SPEED * np.clip(TAU, None, 4.0) + SPEED * np.clip(TAU - 7.0, 0.0, None)
    summary = summarize(_run(x, trajectory=halting), lane_half_width=0.4)
    assert summary['stalls'] == 0 and summary['problems'] == []


def test_the_controllers_stall_events_join_the_measured_stall_or_count_alone():
    x = SPEED * np.clip(TAU, None, 4.0) + SPEED * np.clip(TAU - 5.5, 0.0, None)
    events = [(0.0, 'first'), (5.0, 'stall'), (5.5, 'stall'), (8.0, 'stall'), (8.2, 'stall')]
    summary = summarize(_run(x, events=events), lane_half_width=0.4)
    # One measured stall (4 s - 5.5 s) holding two events, one reported-only stall at 8 s.
    assert summary['stalls'] == 2
    assert summary['stall_time'] == pytest.approx(1.5, abs=1e-9)
    lines = [p for p in summary['problems'] if p.startswith('stall:')]
    assert 'for 1.50 s from tau 4.000 s' in lines[0] and '(2 stall event(s))' in lines[0]
    assert 'longer than' not in lines[0]
    assert 'reported a stall at tau 8.000 s (2 event(s))' in lines[1]


def test_runs_of_one_tick_events_longer_than_half_a_second_are_chatter():
    chatter = [(round(2.0 + DT * k, 9), 'trigger') for k in range(61)]     # 2.0 .. 2.6 s
    brief = [(round(5.0 + DT * k, 9), 'trigger') for k in range(41)]       # 5.0 .. 5.4 s
    every_other = [(round(7.0 + 2 * DT * k, 9), 'trigger') for k in range(51)]   # 1 s, 2 ticks
    events = [(0.0, 'first')] + chatter + brief + every_other + [(9.0, 'trigger')]
    summary = summarize(_run(_tracking(), events=events), lane_half_width=0.4)
    assert summary['chatter'] == 1
    assert summary['chatter_time'] == pytest.approx(0.6, abs=1e-9)
    assert [p for p in summary['problems'] if p.startswith('chatter:')] == [
        'chatter: 61 events on consecutive odometry ticks for 0.60 s from tau 2.000 s']
    assert summary['one_tick_intervals'] == 60 + 40


def test_infeasible_time_sums_the_intervals_the_fallback_held_old_and_new_bags():
    events = [(0.0, 'first'), (2.0, 'trigger'), (2.5, 'trigger'), (5.0, 'infeasible'),
              (5.3, 'trigger'), (9.0, 'trigger')]
    flags = np.array([False, True, False, False, False, True])
    summary = summarize(_run(_tracking(), events=events, event_infeasible=flags),
                        lane_half_width=0.4)
    # 2.0 -> 2.5 (flag), 5.0 -> 5.3 (old reason), 9.0 -> the last odometry sample at 10.0.
    assert summary['filter_infeasible'] == 3
    assert summary['filter_infeasible_time'] == pytest.approx(0.5 + 0.3 + 1.0, abs=1e-9)
    line = [p for p in summary['problems'] if p.startswith('filter infeasible:')]
    assert line == ['filter infeasible: the safety filter found no admissible input at 3 '
                    'event(s); its fallback command was in force for 1.800 s']


def test_the_goal_is_the_end_pose_of_the_plan_in_force_not_the_first_plan():
    # A replan at 5 s ends at (4.5, 1.0); the robot follows the first plan to (5, 0).
    first = _line()
    replan = TimedTrajectory.from_rollout(np.linspace(0.0, 5.0, 6), [2.5, 0.0, 0.0],
                                          [[0.4, 0.0]] * 5)
    replan = TimedTrajectory(replan.t, replan.states + [0.0, 1.0, 0.0], replan.controls)
    composite = plan_in_force([(0.0, first), (5.0, replan)])
    summary = summarize(_run(_tracking(), trajectory=composite), lane_half_width=2.0)
    assert summary['final_goal_distance'] == pytest.approx(math.hypot(0.5, 1.0), abs=1e-9)
    assert any(p.startswith('not arrived') and '(4.500, 1.000)' in p
               for p in summary['problems'])
    # At 9 cm from the end pose it has arrived; at 11 cm not.
    for short, problem in ((0.09, False), (0.11, True)):
        x = np.minimum(_tracking(), 5.0 - short)
        found = summarize(_run(x), lane_half_width=0.4)
        assert any(p.startswith('not arrived') for p in found['problems']) is problem, short


def test_a_lane_exit_h_cbf_below_zero_and_an_unsafe_start_are_problems():
    y = np.where((TAU > 3.0) & (TAU < 3.5), 0.5, 0.0)
    run = _run(_tracking(), y)
    run.event_h = np.array([0.3, -0.1, 0.3, 0.3])
    summary = summarize(run, lane_half_width=0.4)
    assert summary['lane_exits'] == 1 and summary['unsafe_start'] is False
    lines = summary['problems']
    assert any(p.startswith('lane exit: the robot left the lane 1 time(s)') for p in lines)
    assert any(p.startswith('min h_cbf -0.100 m < 0') for p in lines)
    # Starting 0.5 m off a 0.4 m lane (and coming back) is an unsafe start.
    start = summarize(_run(_tracking(), np.where(TAU < 1.0, 0.5, 0.0)), lane_half_width=0.4)
    assert start['unsafe_start'] is True
    assert any(p.startswith('unsafe start:') for p in start['problems'])
    # ... and so is the filter's word for it, inside the lane.
    said = _run(_tracking(), events=[(0.0, 'unsafe_start'), (3.0, 'trigger')])
    assert summarize(said, lane_half_width=0.4)['unsafe_start'] is True


def test_collisions_are_problem_lines_with_the_least_clearance_and_when():
    """The simulator's counts are one problem line per kind (a run tells the truth).

    Oracle, by construction: the robot (radius 0.2) drives along y = 0 at 0.5 m/s past a
    circle at (2.5, 0.25) of radius 0.1, so it is nearest at x = 2.5, tau 5 s, where the gap
    is 0.25 - (0.1 + 0.2) = -0.05 m.
    """
    run = _run(_tracking(), obstacles=np.array([[2.5, 0.25, 0.1]]), collisions=2,
               robot_collisions=1)
    summary = summarize(run, lane_half_width=0.4)
    assert summary['min_obstacle_clearance'] == pytest.approx(-0.05, abs=1e-9)
    obstacle = [p for p in summary['problems'] if p.startswith('collision: ')]
    robot = [p for p in summary['problems'] if p.startswith('robot collision: ')]
    assert obstacle == ['collision: the simulator counted 2 collision(s) with obstacles '
                        '(sim/collisions); least obstacle clearance -0.050 m at tau 5.000 s '
                        '(ground truth)']
    assert robot == ["robot collision: the simulator counted 1 contact(s) with another "
                     "robot's disc (sim/robot_collisions)"]
    # A count the bag's obstacles cannot explain (none recorded) is still said, as such.
    blind = summarize(_run(_tracking(), collisions=1), lane_half_width=0.4)
    assert [p for p in blind['problems'] if 'collision' in p] == [
        'collision: the simulator counted 1 collision(s) with obstacles (sim/collisions); the '
        'bag holds no obstacle to measure the clearance against']


def test_no_collision_no_collision_line():
    """Zero counts and counts not recorded (None) give no collision line; a near miss neither."""
    for counts in ({'collisions': 0, 'robot_collisions': 0}, {}):
        run = _run(_tracking(), obstacles=np.array([[2.5, 0.35, 0.1]]), **counts)
        summary = summarize(run, lane_half_width=0.4)
        assert summary['min_obstacle_clearance'] == pytest.approx(0.05, abs=1e-9)
        assert summary['problems'] == [], summary['problems']


# -- from a bag: wmr/planner_status and TriggerEvent.infeasible ------------------------------

def _header(msg, stamp):
    time_from_ns(int(round(stamp * 1e9)), msg.header.stamp)
    msg.header.frame_id = 'odom'
    return msg


def _write_bag(path, statuses, extra=()):
    traj = _line()
    items = [('/wmr/trajectory', 'wmr_interfaces/msg/Trajectory', _header(Trajectory(
        t=list(traj.t), x=list(traj.states[:, 0]), y=list(traj.states[:, 1]),
        theta=list(traj.states[:, 2]), v=list(traj.controls[:, 0]) + [0.0],
        omega=[0.0] * 11, robot_radius=0.2, margin=0.1, success=True), T0 - 0.5), T0 - 0.5)]
    for k, (tau, infeasible) in enumerate([(0.0, False), (4.0, True), (4.25, False)]):
        event = _header(TriggerEvent(index=k, time=tau, reason='first' if k == 0 else 'trigger',
                                     v=SPEED, h_cbf=0.4, infeasible=infeasible), T0 + tau)
        items.append(('/wmr/events', 'wmr_interfaces/msg/TriggerEvent', event, T0 + tau))
    for tau in TAU:
        odom = fill_odometry(odometry_message('odom', 'base_link'),
                             int(round((T0 + tau) * 1e9)), (SPEED * tau, 0.0, 0.0), (SPEED, 0.0))
        for topic in ('/odom', '/sim/ground_truth'):
            items.append((topic, 'nav_msgs/msg/Odometry', odom, T0 + tau))
    for stamp, state, reason, message in statuses:
        items.append(('/wmr/planner_status', 'wmr_interfaces/msg/PlannerStatus', _header(
            PlannerStatus(state=state, reason=reason, message=message), stamp), stamp))
    items += list(extra)
    items.sort(key=lambda item: item[3])
    with BagWriter(path) as writer:
        for topic, msgtype in sorted({(i[0], i[1]) for i in items}):
            writer.add_topic(topic, msgtype)
        for topic, _, msg, stamp in items:
            writer.write(topic, serialize_message(msg), int(round(stamp * 1e9)))
    return path


def test_planner_refusals_and_the_infeasible_flag_are_read_from_the_bag(tmp_path):
    refused = ('the initial position (3.898, 0.000) is inside obstacle 0; keeping the last '
               'good plan')
    statuses = [(T0 - 0.5, PlannerStatus.PLANNED, 'initial', 'plan 1'),
                (T0 + 7.0, PlannerStatus.REFUSED, 'start_inside_obstacle', refused),
                (T0 + 7.5, PlannerStatus.REFUSED, 'start_inside_obstacle', refused),
                (T0 + 8.0, PlannerStatus.FAILED, 'no_plan', 'recovery exhausted')]
    run = load_run(_write_bag(tmp_path / 'bag', statuses))
    assert run.planner_status is not None and len(run.planner_status) == 4
    assert run.event_infeasible.tolist() == [False, True, False]
    summary = summarize(run, lane_half_width=0.4)
    assert summary['planner_failures'] == 3
    assert summary['filter_infeasible'] == 1
    assert summary['filter_infeasible_time'] == pytest.approx(0.25, abs=1e-9)
    lines = [p for p in summary['problems'] if p.startswith('planner ')]
    assert lines == ['planner REFUSED (start_inside_obstacle) 2 times, first at tau 7.000 s: '
                     + refused, 'planner FAILED (no_plan) at tau 8.000 s: recovery exhausted']


def test_a_bag_with_planner_status_and_no_failure_and_one_without_the_topic(tmp_path):
    ok = load_run(_write_bag(tmp_path / 'ok', [(T0 - 0.5, PlannerStatus.PLANNED, 'initial',
                                                'plan 1')]))
    summary = summarize(ok, lane_half_width=0.4)
    assert summary['planner_failures'] == 0
    assert not any(p.startswith('planner ') for p in summary['problems'])
    old = summarize(load_run(_write_bag(tmp_path / 'old', [])), lane_half_width=0.4)
    assert old['planner_failures'] is None
    assert not any(p.startswith('planner ') for p in old['problems'])


def test_cmd_vel_messages_count_every_message_on_the_wire(tmp_path):
    """Events and keep-alive re-sends alike: the bag's cmd_vel count, by topic."""
    from geometry_msgs.msg import Twist

    path = tmp_path / 'bag'
    with BagWriter(path) as writer:
        writer.add_topic('/robot1/cmd_vel', 'geometry_msgs/msg/Twist')
        writer.add_topic('/robot2/cmd_vel', 'geometry_msgs/msg/Twist')
        for k in range(7):
            writer.write('/robot1/cmd_vel', serialize_message(Twist()), 10 ** 9 * (k + 1))
        writer.write('/robot2/cmd_vel', serialize_message(Twist()), 10 ** 9)
    assert load_run(path, '/robot1').cmd_vel_messages == 7
    assert load_run(path, '/robot2').cmd_vel_messages == 1
    assert load_run(path, '/robot3').cmd_vel_messages is None


def test_a_plan_that_ends_far_from_its_reference_is_a_problem():
    """The robot arrives at its plan's end, but the plan stops 0.6 m from the reference's."""
    plan_end = _line().states[-1, :2]
    near = np.array([[0.0, 0.0], plan_end + (0.3, 0.0)])
    far = np.array([[0.0, 0.0], plan_end + (0.0, 0.6)])
    ok = summarize(_run(_tracking(), reference_xy=near), lane_half_width=0.4)
    assert ok['plan_end_gap'] == pytest.approx(0.3)
    assert not any(p.startswith('plan short') for p in ok['problems'])
    bad = summarize(_run(_tracking(), reference_xy=far), lane_half_width=0.4)
    assert bad['plan_end_gap'] == pytest.approx(0.6)
    assert [p for p in bad['problems'] if p.startswith('plan short')] == [
        "plan short of its reference: the plan in force ends 0.600 m from the reference's "
        'end, more than 0.5 m (a local minimum of the planner, or an end the obstacles block)']
    assert summarize(_run(_tracking()), lane_half_width=0.4)['plan_end_gap'] is None


def test_the_collision_lines_say_when_the_counts_rose_from_a_bag(tmp_path):
    """The counts have no stamp: each rise is placed at the first sample recorded after it.

    Built: sim/collisions 0 at the start, 1 logged 5 ms after the sample of tau 2.00 s, the
    same 1 again (a re-send: no rise), 2 just after tau 6.00 s; sim/robot_collisions 1 just
    after tau 4.00 s. Oracle: the rises at tau 2.01, 6.01 and 4.01 s (the next 10 ms sample).
    """
    def count(topic, value, tau):
        return (topic, 'std_msgs/msg/UInt32', UInt32(data=value), T0 + tau)

    extra = [count('/sim/collisions', 0, 0.0), count('/sim/collisions', 1, 2.005),
             count('/sim/collisions', 1, 3.0), count('/sim/collisions', 2, 6.005),
             count('/sim/robot_collisions', 1, 4.005)]
    run = load_run(_write_bag(tmp_path / 'bag', [], extra))
    assert run.collisions == 2 and run.robot_collisions == 1
    assert np.array(run.collision_onsets) - T0 == pytest.approx([2.01, 6.01], abs=1e-9)
    assert np.array(run.robot_collision_onsets) - T0 == pytest.approx([4.01], abs=1e-9)
    lines = [p for p in summarize(run)['problems'] if 'collision' in p]
    assert lines == [
        'collision: the simulator counted 2 collision(s) with obstacles (sim/collisions), '
        'rising at tau 2.010, 6.010 s; the bag holds no obstacle to measure the clearance '
        'against',
        "robot collision: the simulator counted 1 contact(s) with another robot's disc "
        '(sim/robot_collisions), rising at tau 4.010 s']
