"""Replans in sim time and the planner's lockstep gate (issue 23 item 2), without ROS.

- ``ReplanSession(solve_model=...)`` times a replan by the model, not by the clock: the lead
  of the next replan is 1.5 x the modelled cost (not the clock's reading, however slow), the
  solve gets no wall deadline, and two sessions fed the same inputs give the same plan at the
  same reference time;
- :class:`wmr_planner.lockstep.TickGate`: a tick waits for the events its previous tick's
  acknowledgement counted, for the other planners' reports, and takes exactly the other
  robots' plans published before it.
"""

import dataclasses

import numpy as np
import pytest

from wmr_common.parameters import DOUBLE_ARRAY
from wmr_planner.lockstep import Report, TickGate
from wmr_planner.node_config import build_config, PARAMETERS
from wmr_planner.planning import PlannerOptions, solve
from wmr_planner.replanning import (modelled_solve_time, Odometry, ReplanSession,
                                    SOLVE_OVERHEAD, SOLVE_PER_ITERATION)

NS = 1_000_000_000


def _defaults():
    return {s.name: ([] if s.default == DOUBLE_ARRAY else
                     list(s.default) if isinstance(s.default, tuple) else s.default)
            for s in PARAMETERS}


def _config(**values):
    merged = _defaults()
    merged.update({'reference.type': 'line', 'reference.speed': 0.5,
                   'reference.duration': 10.0, 'nodes': 40, 'obstacles': []}, **values)
    return build_config(merged, PlannerOptions())


def _session_and_replan(clock_cost_s, obstacles):
    """Return a first plan and a replan at reference time 2 s whose solve 'takes' clock_cost_s."""
    config = _config()
    session = ReplanSession(solve_model=modelled_solve_time)
    calls = []

    def solve_fn(problem, options, seed):
        calls.append(options)
        return solve(problem, options, seed=seed)

    first = session.first(0, config, config.reference, np.zeros((0, 5)), solve_fn)
    session.accept(first)
    now = 2 * NS
    clock = iter([now, now + int(clock_cost_s * NS)] * 3)
    outcome = session.replan(now, config, config.reference, obstacles,
                             Odometry(first.plan.trajectory.sample(2.0)[0], now), solve_fn,
                             lambda: next(clock))
    return session, outcome, calls


def test_the_model_times_a_replan_not_the_clock():
    obstacles = np.array([[3.0, 0.05, 0.3, 0.0, 0.0]])
    session, outcome, calls = _session_and_replan(30.0, obstacles)  # a 30 s 'wall' solve
    assert outcome is not None and not outcome.warnings, outcome.warnings
    iterations = outcome.plan.result.total_iterations
    cost = SOLVE_OVERHEAD + SOLVE_PER_ITERATION * iterations
    assert modelled_solve_time(outcome.plan.result) == pytest.approx(cost)
    # The next lead comes from the model's cost, not from the 30 s the clock said.
    assert session.expected_solve_time(0.0) == pytest.approx(1.5 * cost, abs=1e-9)
    assert calls[-1].time_limit is None          # no wall deadline, only the cap
    assert calls[-1].maxiter <= 100
    # Same inputs, other clock readings: the same plan at the same reference time.
    _, again, _ = _session_and_replan(0.001, obstacles)
    assert again.plan.reference_time == outcome.plan.reference_time
    assert np.array_equal(again.plan.result.trajectory.states,
                          outcome.plan.result.trajectory.states)


def test_without_a_model_the_clock_times_the_replan():
    config = _config()
    session = ReplanSession()
    first = session.first(0, config, config.reference, np.zeros((0, 5)),
                          lambda p, o, s: solve(p, o, seed=s))
    session.accept(first)
    now = 2 * NS
    clock = iter([now, now + 4 * NS])
    outcome = session.replan(now, config, config.reference, np.zeros((0, 5)), None,
                             lambda p, o, s: solve(p, o, seed=s), lambda: next(clock))
    assert session.expected_solve_time(0.0) == pytest.approx(6.0)  # 1.5 x the 4 s
    assert any('missed its switch time' in w for w in outcome.warnings)


def test_lockstep_config_drops_the_wall_deadline_of_the_first_plan():
    base = dataclasses.replace(PlannerOptions(), time_limit=2.0)
    merged = _defaults()
    merged.update({'reference.type': 'line', 'obstacles': []})
    assert build_config(dict(merged), base).options.time_limit == 2.0
    config = build_config(dict(merged, lockstep=True), base)
    assert config.lockstep and config.options.time_limit is None


def test_a_tick_waits_for_the_events_its_previous_tick_counted():
    gate = TickGate()
    assert gate.opened(10) and gate.missing() == []       # the first tick: nothing before
    gate.finish()
    assert gate.acknowledged(10, commands=3, keepalives=1) is False   # tick 10 is done
    assert gate.opened(20)
    assert gate.missing() == ['2 event(s) of the controller']
    gate.event(0)
    assert gate.missing() == ['1 event(s) of the controller']
    gate.event(1)
    assert gate.missing() == []
    # A repeat of a done sample opens nothing; a later one waits for the tick in hand.
    assert gate.finish() == 20
    assert not gate.opened(20) and not gate.opened(10)


def test_a_tick_without_the_previous_acknowledgement_waits():
    gate = TickGate()
    gate.opened(10)
    gate.finish()
    gate.opened(20)          # odometry 20 came before the acknowledgement of 10
    assert gate.missing() == ['the acknowledgement of the previous sample']
    gate.acknowledged(10, 0, 0)
    assert gate.missing() == []


def test_other_robots_plans_published_before_the_tick_are_taken_exactly():
    gate = TickGate(['/robot1'])
    gate.opened(10)
    assert gate.other_plans_due('/robot1') == 0       # no report yet at the first tick
    gate.finish()
    gate.acknowledged(10, 0, 0)
    gate.opened(20)
    # robot1 reported 10 done having published 1 plan before it and 2 by its end.
    gate.report('/robot1', Report(10, 2, 1))
    assert gate.other_plans_due('/robot1') == 2
    assert gate.missing() == ['2 plan(s) of /robot1']   # reported, not received yet
    gate.other_plan('/robot1')
    gate.other_plan('/robot1')
    assert gate.missing() == []
    # Its report of 20 (it went first): the plans before 20 are 2, not its 3.
    gate.report('/robot1', Report(20, 3, 2))
    assert gate.other_plans_due('/robot1') == 2
    gate.finish()
    gate.acknowledged(20, 0, 0)
    gate.opened(30)
    assert gate.other_plans_due('/robot1') == 3
    assert gate.missing() == ['1 plan(s) of /robot1']
    gate.report('/robot1', Report(5, 9, 9))            # an older report changes nothing
    assert gate.other_plans_due('/robot1') == 3


def test_a_report_older_than_the_previous_tick_cannot_tell():
    gate = TickGate(['/robot1'])
    for stamp in (10, 20):
        gate.opened(stamp)
        gate.acknowledged(stamp, 0, 0)
        gate.finish()
    gate.opened(30)
    gate.report('/robot1', Report(10, 1, 1))
    assert gate.other_plans_due('/robot1') is None
    assert gate.missing() == ["the report of /robot1's planner"]


def test_report_round_trip_and_malformed():
    assert Report.from_data(Report(5, 2, 1).data()) == Report(5, 2, 1)
    assert Report.from_data([5, 2]) is None
