"""Unknown worlds (issue 25 item 5): the drawn worlds, the perception loop, its honesty.

Deterministic (fixed seeds, solve times from the cost model in simulated time). The oracles
are independent of the loop: the true obstacle geometry recomputed here, the rows the
perception itself emitted (recorded by a spy around it), and the drawing rules.
"""

import dataclasses
import math
import pathlib

import numpy as np
import pytest

from wmr_bringup.replan_loop import Sensing
from wmr_bringup.safety_bench import ROBOT_RADIUS
from wmr_bringup.unknown_world import (avoid_times, draw_world, first_returns, LIDAR,
                                       MARGIN_ENDS, run_world, SCAN_EVERY, ScanPerception,
                                       unavoidable, UnknownWorld)

#: A straight 6 m line at 0.5 m/s with one still obstacle standing on it at x = 3 m.
EASY = UnknownWorld(7, 'straight', 0.5, 6.0, 5.0, ((3.0, 0.05, 0.3, 0.0, 0.0),), 0.0, 0.0)


class Spy:
    """A perception that records every row it hands on, with its time."""

    emitted: dict[int, np.ndarray] = {}

    def __init__(self):
        self.inner = ScanPerception()

    def update(self, time, ranges, pose):
        rows = self.inner.update(time, ranges, pose)
        Spy.emitted[int(round(time * 1e9))] = np.array(rows, dtype=float).reshape(-1, 5)
        return rows


def _true_gap(out, row):
    x, y, radius = row[:3]
    return float(np.min(np.hypot(out.truth[:, 0] - x, out.truth[:, 1] - y))) - radius \
        - ROBOT_RADIUS


def _plan_gap(trajectory, row):
    states, _ = trajectory.sample(np.arange(trajectory.t[0], trajectory.t[-1], 0.02))
    return float(np.min(np.hypot(states[:, 0] - row[0], states[:, 1] - row[1]))) - row[2] \
        - ROBOT_RADIUS


@pytest.fixture(scope='module')
def perceived():
    Spy.emitted = {}
    out = run_world(EASY, 'perceived', Sensing(LIDAR, Spy, SCAN_EVERY))
    return out, dict(Spy.emitted)


def test_the_easy_world_is_crossed_without_collision_and_on_time(perceived):
    out, _ = perceived
    row = EASY.obstacles[0]
    assert out.collisions == 0 and _true_gap(out, row) > 0.0
    assert out.arrived and out.lateness <= 5.0
    assert np.hypot(out.truth[-1, 0] - 6.0, out.truth[-1, 1]) <= 0.1 + 0.05
    # The LiDAR ran at 10 Hz for the whole run.
    assert np.allclose(np.diff(out.scan_times), 0.1)


def test_the_planner_learns_the_obstacle_only_from_scans(perceived):
    out, emitted = perceived
    row = EASY.obstacles[0]
    first = out.replans[0]
    # It started knowing nothing: the first plan runs straight through the obstacle.
    assert first.outcome == 'first' and first.obstacles == ()
    assert _plan_gap(first.trajectory, row) < -0.3
    # A replan on the perceived obstacle clears it (the plan in force at the end too).
    assert any(r.reason.startswith('perceived') and r.outcome == 'accepted'
               for r in out.replans)
    assert _plan_gap(out.plan, row) > 0.0
    # Every obstacle any plan avoided is exactly what the perception emitted last before the
    # plan started, moved at its own velocity to the plan's stamp (a loop that hands the
    # planner the true obstacle, or anything else, fails here).
    planned = [r for r in out.replans if r.obstacles]
    assert planned
    for record in planned:
        stamp = max(k for k in emitted if k <= round(record.started * 1e9))
        rows = emitted[stamp].copy()
        rows[:, :2] += rows[:, 3:5] * (record.obstacles_ns - stamp) * 1e-9
        assert np.allclose(np.array(record.obstacles), rows, rtol=0.0, atol=1e-12), record
    # And those rows are perceptions, not the truth: never the true disc exactly.
    true = np.array(row)
    assert not any(np.allclose(r, true) for rows in emitted.values() for r in rows)


def test_the_time_to_avoid_runs_from_the_first_return_to_the_clearing_plan(perceived):
    out, _ = perceived
    seen, = first_returns(out, EASY)
    # In range from the start (5 m range of an 8 m LiDAR): seen at the first scan.
    assert seen == pytest.approx(out.scan_times[0])
    (latency,), clear = avoid_times(out, EASY)
    assert clear == 0 and 0.0 < latency < 2.0
    ready = next(r.ready for r in out.replans if r.trajectory is not None and r.ready > seen
                 and _plan_gap(r.trajectory, EASY.obstacles[0]) >= 0.0)
    assert latency == pytest.approx(ready - seen, abs=0.05)


def test_announced_at_the_start_the_first_plan_avoids_it():
    out = run_world(EASY, 'announced')
    assert out.collisions == 0 and out.arrived
    assert _plan_gap(out.replans[0].trajectory, EASY.obstacles[0]) > 0.0
    assert out.scan_times.size == 0 and out.replan_count == 0


@pytest.mark.parametrize('seed', range(12))
def test_the_drawn_worlds_follow_the_rules(seed):
    world = draw_world(seed)
    assert world == draw_world(seed)             # deterministic
    assert 10.0 <= world.length <= 20.0 and 0.3 <= world.speed <= 0.8
    assert 1 <= len(world.obstacles) <= 6
    reference = world.reference()
    t = np.linspace(0.0, world.duration, 2001)
    states, _ = reference.sample(t)
    assert np.hypot(*(states[-1, :2] - states[0, :2])) > 0.5 * world.length
    for x, y, radius, vx, vy in world.obstacles:
        assert 0.1 <= radius <= 0.6
        speed = math.hypot(vx, vy)
        if speed == 0.0:
            # Near the reference, not by its ends.
            d = np.hypot(states[:, 0] - x, states[:, 1] - y)
            assert d.min() <= 1.0 + 1e-9
            s = world.speed * t[int(np.argmin(d))]
            assert MARGIN_ENDS - 0.2 <= s <= world.length - MARGIN_ENDS + 0.2
            continue
        assert 0.05 <= speed <= 0.2 + 1e-12
        # It crosses the reference, moving along its normal there: never chasing the robot.
        times = np.linspace(0.0, world.duration + 3.0, 4001)
        path = np.column_stack([x + vx * times, y + vy * times])
        d = np.hypot(path[:, None, 0] - states[None, ::20, 0],
                     path[:, None, 1] - states[None, ::20, 1])
        k, i = np.unravel_index(np.argmin(d), d.shape)
        assert d[k, i] < 0.1
        heading = states[::20][i, 2]
        along = vx * math.cos(heading) + vy * math.sin(heading)
        assert abs(along) <= 0.02 * speed + 1e-9
    assert unavoidable(world) == ''


def test_the_unavoidable_test_names_a_start_or_a_goal_that_no_one_could_clear():
    on_start = dataclasses.replace(EASY, obstacles=((0.3, 0.0, 0.2, 0.0, 0.0),))
    assert 'overlaps the start' in unavoidable(on_start)
    rushing = dataclasses.replace(EASY, obstacles=((0.0, 0.48, 0.2, 0.0, -0.2),))
    assert 'before the robot can leave' in unavoidable(rushing)
    leaving = dataclasses.replace(EASY, obstacles=((0.0, 0.48, 0.2, 0.0, 0.2),))
    assert unavoidable(leaving) == ''
    on_goal = dataclasses.replace(EASY, obstacles=((6.0, 0.0, 0.4, 0.0, 0.0),))
    assert 'covers the end' in unavoidable(on_goal)
    beside_goal = dataclasses.replace(EASY, obstacles=((6.0, 0.75, 0.4, 0.0, 0.0),))
    assert unavoidable(beside_goal) == ''


def test_the_shipped_scenario_runs_perceived_in_the_loop():
    from wmr_bringup.replan_loop import run_replanning, scenario_robots
    path = (pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
            / 'unknown_obstacles.yaml')
    (robot,), world = scenario_robots(path, perceive=True)
    # The simulator's world has the three unannounced obstacles (the moving one moving);
    # the planner none of them, and the robot a LiDAR and a tracker.
    assert world.shape == (3, 5) and world[2, 4] == pytest.approx(0.15)
    assert robot.planner.obstacles.size == 0 and robot.sensing is not None
    out, = run_replanning([robot], world)
    assert out.collisions == 0 and out.robot_collisions == 0
    assert min(_true_gap_moving(out, row) for row in world) > 0.0
    assert out.arrived and out.lateness <= 5.0
    assert any(r.reason.startswith('perceived') and r.outcome == 'accepted'
               for r in out.replans)
    # Without perceive the loop keeps its old world: the known obstacles only (none here).
    _, known = scenario_robots(path)
    assert known.shape == (0, 3)


def _true_gap_moving(out, row):
    x = row[0] + row[3] * out.t
    y = row[1] + row[4] * out.t
    return float(np.min(np.hypot(out.truth[:, 0] - x, out.truth[:, 1] - y))) - row[2] \
        - ROBOT_RADIUS


class Blind:
    """A tracker that never reports anything: only the scan's returns can save the robot."""

    def update(self, time, ranges, pose):
        return np.zeros((0, 5))


def test_the_loops_filter_takes_the_scan_returns_as_controller_node_does_with_use_scan():
    # The planner never learns of the obstacle on the line; the filter sees its returns.
    with_scan = run_world(EASY, 'perceived', Sensing(LIDAR, Blind, SCAN_EVERY))
    without = run_world(EASY, 'perceived', Sensing(LIDAR, Blind, SCAN_EVERY, scan_reach=None))
    # Oracle: the simulator's ground truth (its exact geometry at every physics step).
    assert without.collisions >= 1 and without.min_clearance < 0.0
    assert with_scan.collisions == 0 and with_scan.min_clearance >= 0.0


#: Benchmark world 51 (written out, independent of the generator): a crossing obstacle
#: overlapping a still one beside the curve, a third just past them. Seen from the robot the
#: three are one or two segments with no gap and no range maximum between them.
TOUCHING = UnknownWorld(
    51, 'curved', 0.6645469425163844, 14.676904539674211, -6.180097252616983,
    ((4.546931628555531, -3.354330428185221, 0.5960242918410831, 0.0, 0.0),
     (4.170198331566502, -3.628016195993985, 0.48020524485184934, 0.10532896693652151,
      0.06445929902125087),
     (5.591977494097102, -1.7859574445453856, 0.3162353072328228, 0.0, 0.0)),
    0.01699865121707457, -0.0716987430843859)


def test_touching_obstacles_perceived_leave_the_robot_its_way_and_its_schedule():
    # Before the tracker cut touching obstacles into circles and forgot what the scan saw
    # through, one disc of R + r = 1.26 m about the three held the robot (its true gap 0.4
    # m): every replan was refused as starting inside an obstacle, nine back-offs, 10.5 s
    # late. Oracle: the simulator's ground truth and the reference's end time.
    Spy.emitted = {}
    out = run_world(TOUCHING, 'perceived', Sensing(LIDAR, Spy, SCAN_EVERY))
    assert out.collisions == 0
    assert min(_true_gap_moving(out, np.array(row)) for row in TOUCHING.obstacles) > 0.0
    end = TOUCHING.reference().sample(np.array([TOUCHING.duration]))[0][0, :2]
    assert out.arrived and out.arrival_time - TOUCHING.duration <= 5.0
    assert np.hypot(*(out.plan.states[-1, :2] - end)) <= 0.1
    assert not [r.message for r in out.replans if r.outcome == 'failed']
    # No disc the perception emitted held the robot's true position (its body is free).
    index = {int(round(t * 1e9)): k for k, t in enumerate(out.t.tolist())}
    for stamp, rows in Spy.emitted.items():
        x, y = out.truth[index[stamp], :2]
        assert np.all(np.hypot(rows[:, 0] - x, rows[:, 1] - y) >= rows[:, 2])
