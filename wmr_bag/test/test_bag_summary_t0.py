"""Regression: the summary's time axis t0 does not inherit the first event's publish latency.

Bags recorded before 2026-12-15: an event's header is stamped when it is published, after
its odometry sample was processed (the first one also sets the trajectory up), so
``stamp - time`` of the first event is t0 plus that latency; a t0 taken from it shifted the
whole error series (a 8 ms shift at 0.5 m/s gave 4.7 mm RMS instead of 1.7 mm on the Fig. 1
run). Since then events carry their sample's stamp, and stamp - time is t0 itself.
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
    assert _run([0.009, 0.006, 0.007, 0.0065], odom_offset=0.004).t0 == pytest.approx(
        T0 + 0.004, abs=1e-9)
    # No odometry, or none within a period below the bound: the bound (least latency).
    run = _run([0.009, 0.002, 0.004, 0.003])
    run.odom_t = np.zeros(0)
    assert run.t0 == pytest.approx(T0 + 0.002, abs=1e-9)
    run.odom_t = T0 - 1.0 + DT * np.arange(50)
    assert run.t0 == pytest.approx(T0 + 0.002, abs=1e-9)


def test_events_stamped_with_their_samples_give_t0_itself_off_the_odometry_grid():
    # Since 2026-12-15 events carry their sample's stamp, so stamp - time is t0 for all of
    # them; a common start (start_time) need not be an odometry stamp and is not snapped.
    start = T0 + 0.0037
    run = RunData()
    run.odom_t = T0 + DT * np.arange(-50, 500)
    run.event_stamp = run.odom_t[[51, 90, 160, 250]]     # samples after the start
    run.event_time = run.event_stamp - start
    assert run.t0 == pytest.approx(start, abs=1e-9)
    # A stop event stamped when published (no sample) does not hide them.
    run.event_stamp = np.append(run.event_stamp, T0 + 3.0123)
    run.event_time = np.append(run.event_time, 3.0123 - 0.0037 - 0.001)
    assert run.t0 == pytest.approx(start, abs=1e-9)
    # Real stamps (~1.8e9 s) round to ~0.2 us: still on the grid.
    big = RunData()
    big.odom_t = 1.797e9 + DT * np.arange(0, 500)
    big.event_stamp = big.odom_t[[3, 40, 90]]
    big.event_time = big.event_stamp - (1.797e9 + 0.0237)
    assert big.t0 == pytest.approx(1.797e9 + 0.0237, abs=1e-6)


def test_no_events_no_t0():
    assert RunData().t0 is None
