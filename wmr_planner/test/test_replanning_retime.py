"""Replans for a robot that lags the reference (issue 25 item 5): re-timed, ending at the goal.

Oracles: the reference's end point and closed forms of a line at constant speed (a robot at
x on a line from the origin at speed v has progress x / v).
"""

import math

import numpy as np
import pytest

from wmr_planner.node_config import build_config, PARAMETERS
from wmr_planner.planning import PlannerOptions, solve
from wmr_planner.reference import LineReference
from wmr_planner.replanning import (CATCH_UP, Odometry, reference_lag, ReplanSession,
                                    retime_delay, RETIME_LAG)

S = 1_000_000_000
REFERENCE = LineReference(speed=0.5, duration=20.0)  # 10 m along +x
GOAL = np.array([10.0, 0.0])


def _config(**changes):
    values = {spec.name: spec.check(spec.declared_default() if spec.default != 'double_array'
                                    else []) for spec in PARAMETERS}
    values.update(nodes=80, **changes)
    return build_config(values, PlannerOptions())


def _solve(problem, options, seed):
    return solve(problem, options, seed=seed)


def test_the_lag_is_the_progress_behind_the_switch_time():
    # At x = 2 m the progress is 4 s: 6 s behind a switch at 10 s; on time or ahead: 0.
    assert reference_lag(REFERENCE, [2.0, 0.3, 0.0], 10.0) == pytest.approx(6.0, abs=0.05)
    assert reference_lag(REFERENCE, [5.0, 0.0, 0.0], 10.0) == pytest.approx(0.0, abs=0.05)
    assert reference_lag(REFERENCE, [7.0, 0.0, 0.0], 10.0) == 0.0
    # Looked for only RETIME_SPAN (10 s) back.
    assert reference_lag(REFERENCE, [0.0, 0.0, 0.0], 15.0) == pytest.approx(10.0, abs=0.05)


def test_the_delay_is_what_cannot_be_caught_up_at_catch_up_speed():
    v_max = 1.0
    fast = CATCH_UP * v_max
    # 2 s behind at 10 s of 20: 6 m left at 0.8 m/s take 7.5 s of the 10 s left: nothing
    # to re-time.
    assert retime_delay(REFERENCE, [4.0, 0.0, 0.0], 10.0, 20.0, v_max) == 0.0
    # 6 s behind at 18 s: 4 m left take 5 s at 0.8 m/s; 2 s are left: 3 s re-timed (the
    # robot catches up the other 3 s of its lag over the re-timed rest).
    delay = retime_delay(REFERENCE, [6.0, 0.0, 0.0], 18.0, 20.0, v_max)
    assert delay == pytest.approx(18.0 + 4.0 / fast - 20.0, abs=0.06)
    # The oracle: at 0.8 m/s from x = 6 at 18 s the robot is at the goal at 18 + 5 s, and
    # the re-timed reference (the rest of the reference from 18 - delay) ends there then.
    assert 18.0 + 4.0 / fast == pytest.approx(REFERENCE.duration + delay, abs=0.06)
    # 1.5 s behind at 19.5 s, near the end: 1 m in 1.25 s: 0.75 s re-timed; 0.5 s behind:
    # 0.5 m in 0.625 s: 0.125 s, below RETIME_LAG.
    delay = retime_delay(REFERENCE, [9.0, 0.0, 0.0], 19.5, 20.0, v_max)
    assert delay == pytest.approx(19.5 + 1.0 / fast - 20.0, abs=0.06)
    assert retime_delay(REFERENCE, [9.5, 0.0, 0.0], 19.5, 20.0, v_max) == 0.0
    # Beside the last stretch but 2 m off the end with 0.5 s left (after a back-off): the
    # time to the end at CATCH_UP v_max.
    delay = retime_delay(REFERENCE, [9.75, 2.0, 0.0], 19.5, 20.0, v_max)
    away = math.hypot(0.25, 2.0)
    assert delay == pytest.approx(19.5 + away / fast - 20.0, abs=0.06)
    assert delay > RETIME_LAG
    # A reference faster than CATCH_UP v_max is not caught up: 6 s behind, and 7.2 m to
    # the end take 9 s at 0.8 m/s, 7 s more than are left.
    fast_reference = LineReference(speed=0.9, duration=20.0)
    delay = retime_delay(fast_reference, [0.9 * 12.0, 0.0, 0.0], 18.0, 20.0, v_max)
    assert delay == pytest.approx(18.0 + 7.2 / fast - 20.0, abs=0.06) and delay >= 6.0
    # Never more than the lag, never before reference time 0.
    assert retime_delay(REFERENCE, [0.0, 0.0, 0.0], 3.0, 20.0, v_max) == 0.0


def test_a_robot_far_behind_late_in_the_run_gets_a_plan_that_ends_at_the_goal():
    config = _config()
    session = ReplanSession(wall_time_limit=False)
    session.accept(session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve))
    # At 16 s the robot (held by an obstacle, say) is at x = 4 m: 8 s behind, 4 s left.
    robot = Odometry(np.array([4.0, 0.0, 0.0]), 16 * S)
    outcome = session.replan(16 * S, config, REFERENCE, np.zeros((0, 3)), robot, _solve,
                             from_robot=True)
    end = outcome.plan.trajectory.states[-1, :2]
    assert np.hypot(*(end - GOAL)) < 0.05
    assert outcome.plan.end_time > REFERENCE.duration + 2.0       # late, by what it lags
    assert any('re-timed' in note for note in outcome.notes)
    # Not a plan over the 4 s the clock has left (which ended short of the goal before).
    assert outcome.plan.result.trajectory.duration > 4.0 + 2.0


def test_a_robot_on_schedule_keeps_the_reference_clock():
    config = _config()
    session = ReplanSession(wall_time_limit=False)
    session.accept(session.first(0, config, REFERENCE, np.zeros((0, 3)), _solve))
    state = session.plan.trajectory.sample(8.0)[0]
    outcome = session.replan(8 * S, config, REFERENCE, np.zeros((0, 3)),
                             Odometry(state, 8 * S), _solve)
    assert outcome.plan.end_time == pytest.approx(REFERENCE.duration, abs=1e-9)
    assert not any('re-timed' in note for note in outcome.notes)
