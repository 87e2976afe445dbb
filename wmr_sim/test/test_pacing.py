"""Real-time pacing (wmr_sim.pacing): step counts against clock arithmetic done by hand."""

import math

import pytest

from wmr_sim.pacing import MAX_WAIT, NodeClockPacer, OwnClockPacer, tick_steps

DT = 0.005


def _drive(pacer, clock, steps):
    """Tick at one clock reading until no step is owed; return the steps taken."""
    while True:
        tick = pacer.due(clock, steps)
        steps += tick.run
        if not tick.more:
            return steps, tick


def test_tick_is_one_odometry_period_but_at_most_10_ms():
    assert tick_steps(2, DT) == 2             # 100 Hz odometry at 200 Hz physics
    assert tick_steps(20, DT) == 2            # 10 Hz odometry: still a tick every 10 ms
    assert tick_steps(1, 0.05) == 1           # a coarse step: every step


@pytest.mark.parametrize('factor', [1.0, 3.0, 0.5])
def test_own_clock_runs_factor_times_wall_time_and_stamps_exact_steps(factor):
    pacer = OwnClockPacer(DT, factor, 2, steps=7, wall_now=100.0)
    steps = 7
    for k in range(1, 400):
        wall = 100.0 + k * 0.0037               # an irregular wake-up pattern
        steps, tick = _drive(pacer, wall, steps)
        assert not tick.lagged
        # All steps due by then, none ahead: floor(elapsed * factor / dt).
        assert steps - 7 == math.floor(k * 0.0037 * factor / DT + 1e-9)
    assert pacer.stamp_ns(7) == 0
    assert pacer.stamp_ns(steps) == round((steps - 7) * DT * 1e9)


def test_own_clock_wakes_at_the_next_tick_boundary():
    pacer = OwnClockPacer(DT, 2.0, 2, steps=0, wall_now=0.0)
    steps, _ = _drive(pacer, 0.0126, 0)          # 25.2 ms of sim time: 5 steps
    assert steps == 5
    # The next tick boundary is step 6, sim time 30 ms, wall time 15 ms.
    assert pacer.wait(0.0126, steps) == pytest.approx(0.015 - 0.0126)
    assert pacer.wait(0.0, 0) == pytest.approx(0.005)
    assert pacer.wait(-5.0, 0) == MAX_WAIT


def test_own_clock_overload_slows_sim_time_and_skips_no_step():
    factor = 10.0
    pacer = OwnClockPacer(DT, factor, 2, steps=0, wall_now=0.0)
    # The process was away 1 s of wall time: 2000 steps owed, more than 0.25 s of wall time.
    tick = pacer.due(1.0, 0)
    assert tick.lagged and tick.owed == pytest.approx(2000 * DT)
    # One tick runs at most 20 ms of wall time worth of steps (40 steps at this factor).
    assert tick.run == math.ceil(0.02 * factor / DT) and not tick.more
    steps = tick.run
    # Sim time moved on by exactly the steps taken: the anchor moved, nothing was skipped,
    # and from there the sim runs at the factor again.
    steps, tick = _drive(pacer, 1.0 + 0.1, steps)
    assert not tick.lagged
    assert steps == 40 + math.floor(0.1 * factor / DT + 1e-9)
    assert pacer.stamp_ns(steps) == round(steps * DT * 1e9)


def test_own_clock_moderate_debt_is_caught_up_in_budgeted_ticks():
    pacer = OwnClockPacer(DT, 1.0, 2, steps=0, wall_now=0.0)
    tick = pacer.due(0.1, 0)                 # 20 steps owed, under the 0.25 s lag
    assert not tick.lagged and tick.run == 4 and tick.more   # 20 ms per tick
    steps, tick = _drive(pacer, 0.1, 0)
    assert steps == 20 and not tick.lagged


def test_node_clock_runs_due_steps_and_drops_a_long_gap():
    t0 = 5_000_000_000
    pacer = NodeClockPacer(DT, 2, t0, steps=3, max_lag=0.25)
    steps, tick = _drive(pacer, t0 + 12_300_000, 3)      # 12.3 ms: 2 steps
    assert steps == 5 and tick.run == 2
    assert pacer.stamp_ns(5) == t0 + 10_000_000
    assert pacer.wait(t0 + 12_300_000, 5) == pytest.approx(0.0027)   # step 6 at 15 ms
    # 0.2 s late: caught up (under the lag).
    steps, tick = _drive(pacer, t0 + 212_300_000, steps)
    assert steps == 3 + 42 and not tick.lagged
    # Then a 0.4 s gap: re-anchored, the robot stands still over it.
    late = t0 + 612_300_000
    tick = pacer.due(late, steps)
    assert tick.lagged and tick.run == 0 and tick.dropped == 80
    assert tick.owed == pytest.approx(0.4)
    assert pacer.stamp_ns(steps) == late
    steps, tick = _drive(pacer, late + 10_000_000, steps)
    assert steps == 45 + 2 and not tick.lagged


def test_node_clock_jump_back_reanchors_without_dropping():
    pacer = NodeClockPacer(DT, 2, 10**9, steps=0)
    _drive(pacer, 10**9 + 50_000_000, 0)
    tick = pacer.due(10**9 - 100_000_000, 10)
    assert tick.lagged and tick.dropped == 0 and tick.run == 0
    assert pacer.stamp_ns(10) == 10**9 - 100_000_000


def test_follower_first_clock_message_is_no_lag_event_and_later_debt_is_caught_up():
    pacer = NodeClockPacer(DT, 2, 0, steps=0, max_lag=5.0, follower=True)
    # The first /clock message jumps from 0 to 50 s: silently re-anchored.
    tick = pacer.due(50 * 10**9, 0)
    assert not tick.lagged and tick.run == 0
    assert pacer.stamp_ns(0) == 50 * 10**9
    # A starved follower, 2 s behind: every owed step is run.
    steps, tick = _drive(pacer, 52 * 10**9, 0)
    assert steps == 400 and not tick.lagged
