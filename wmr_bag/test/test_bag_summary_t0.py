"""Regression: the summary's time axis t0 does not inherit the first event's publish latency.

An event's header is stamped when it is published, after its odometry sample was processed
(the first one also sets the trajectory up), so ``stamp - time`` of the first event is t0 plus
that latency; a t0 taken from it shifted the whole error series (a 8 ms shift at 0.5 m/s gave
4.7 mm RMS instead of 1.7 mm on the Fig. 1 run).
"""

import numpy as np
import pytest

from wmr_bag.summary import RunData

T0 = 1000.0
DT = 0.01


def _run(latencies, odom_offset=0.0):
    run = RunData()
    run.odom_t = T0 + odom_offset + DT * np.arange(-50, 500)
    times = np.array([0.0, 0.4, 1.1, 2.0])
    run.event_time = times
    run.event_stamp = T0 + times + np.asarray(latencies)
    return run


def test_t0_is_the_odometry_stamp_that_started_tracking():
    # First event 8 ms late (set-up), the others 1-3 ms.
    assert _run([0.008, 0.001, 0.003, 0.002]).t0 == pytest.approx(T0, abs=1e-9)


def test_t0_snaps_down_within_one_period_only():
    # Odometry on a grid offset by 4 ms: the latest stamp at or below the bound is t0.
    assert _run([0.009, 0.006, 0.007, 0.006], odom_offset=0.004).t0 == pytest.approx(
        T0 + 0.004, abs=1e-9)
    # No odometry, or none within a period below the bound: the bound (least latency).
    run = _run([0.009, 0.002, 0.004, 0.003])
    run.odom_t = np.zeros(0)
    assert run.t0 == pytest.approx(T0 + 0.002, abs=1e-9)
    run.odom_t = T0 - 1.0 + DT * np.arange(50)
    assert run.t0 == pytest.approx(T0 + 0.002, abs=1e-9)


def test_no_events_no_t0():
    assert RunData().t0 is None
