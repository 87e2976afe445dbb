"""The pose observer and its bias estimate are transparent when commands act as predicted.

Investigation of the 1-2 mm final error of the benchmark's Fig. 1 row (bench_controller.py,
exact unicycle at 100 Hz, start 0.3 m / 0.2 rad off): it is not the observer. When the plant
applies each command from the tick it is sent (the benchmark, the sweep), the observer's
prediction (eq. 1 with the held command) is exact, the bias estimate stays at rounding level
and every figure equals the run with the observer off. When commands act one tick late (the
node pipeline's transport delay), the estimate lags the odometry after each event and the
bias estimate picks that up for a while, bounded and decaying back to zero. (The row was
0.17 mm before commit 1a117be because learning was on by default then; that commit brought
the observer and switched learning off: with learning on the row is 0.90 mm today.)

Plant and oracle: the exact unicycle (``step_exact``) with the command of each tick (or of
the tick before), errors from the closed-form reference ``x_d = 0.5 t, y_d = 0``.
"""

import math

import numpy as np
import pytest

from wmr_common.references import line_reference, offset_start
from wmr_common.unicycle import step_exact
from wmr_etc_controller.controller import ControllerConfig, EtcController

DT = 0.01


def _run(delay_ticks=0, **changes):
    """Return (final |e_p|, events, max |b_v|, max |b_w|, last (b_v, b_w)) of a Fig. 1 run."""
    traj = line_reference()
    ctrl = EtcController(ControllerConfig(**changes))
    ctrl.set_trajectory(traj, 0.0)
    pose = np.array(offset_start(traj, 0.3, 0.2), dtype=float)
    applied, pending = (0.0, 0.0), []
    observer = ctrl.shield.observer
    bias = []
    final = math.nan
    for i in range(int(round(traj.duration / DT))):
        t = i * DT
        res = ctrl.step(t, tuple(pose))
        bias.append((observer.bias_v, observer.bias_w))
        final = math.hypot(pose[0] - 0.5 * t, pose[1])      # closed-form reference
        if res.command is not None:
            pending.append([delay_ticks, res.command])
        for entry in pending:
            if entry[0] <= 0:
                applied = entry[1]
        pending = [entry for entry in pending if entry[0] > 0]
        pose = step_exact(pose, applied[0], applied[1], DT)
        for entry in pending:
            entry[0] -= 1
    b = np.abs(np.array(bias))
    return final, sum(ctrl.stats.reasons.values()), b[:, 0].max(), b[:, 1].max(), bias[-1]


def test_commands_acting_at_once_leave_the_observer_transparent():
    final, events, b_v, b_w, _ = _run()
    assert ControllerConfig().observer_gain > 0.0 and ControllerConfig().bias_gain > 0.0
    assert b_v < 1e-9 and b_w < 1e-9                 # rounding level only
    for changes in ({'bias_gain': 0.0}, {'observer_gain': 0.0, 'bias_gain': 0.0}):
        other_final, other_events, _, _, _ = _run(**changes)
        assert other_events == events
        assert other_final == pytest.approx(final, abs=1e-9)
    # The residual is the trigger's hold (eq. 25) between events: capping the inter-event
    # time at 1 s removes it (the benchmark's default row: 1.76 mm at 2 s; 42 events, not 38).
    assert final > 5e-4
    capped, _, _, _, _ = _run(max_inter_event_time=1.0)
    assert capped < 1e-4


def test_commands_acting_a_tick_late_give_a_bounded_decaying_bias_estimate():
    final, events, b_v, b_w, (last_v, last_w) = _run(delay_ticks=1)
    assert 1e-4 < b_v < 0.02 and 1e-4 < b_w < 0.02   # the lag is taken for a bias a while
    assert abs(last_v) < 1e-3 and abs(last_w) < 1e-3  # and forgotten (no real bias)
    assert final < 0.01                               # the 1 cm target of issue 5
