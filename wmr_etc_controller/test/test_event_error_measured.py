"""Events report the measured tracking error, whatever the pose observer estimates."""

import math

import numpy as np
import pytest

from wmr_common.unicycle import step_exact, TimedTrajectory
from wmr_etc_controller.controller import ControllerConfig, EtcController


def test_event_error_is_the_odometry_minus_the_plan_when_commands_act_late():
    """A noise-free plant that applies every new command one tick late (transport delay).

    The observer predicts with the command from the tick it was sent, so its prediction is
    off after every event and its estimate lags the (exact) odometry; the bias estimate moves
    away from zero, which shows it. The events must still report e of eq. (3) at the
    odometry pose. Oracle: the reference is the straight line x_d = 0.5 t, y_d = 0,
    theta_d = 0, in closed form.
    """
    t = np.linspace(0.0, 6.0, 31)
    traj = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], [[0.5, 0.0]] * 30)
    ctrl = EtcController(ControllerConfig())
    assert ctrl.config.observer_gain > 0.0          # the observer is on by default
    ctrl.set_trajectory(traj, 0.0)
    dt = 0.01
    pose = np.array([0.0, 0.05, 0.1])                # start off the line: events follow
    applied, pending = (0.0, 0.0), None
    events = []
    for i in range(500):
        tick = i * dt
        res = ctrl.step(tick, tuple(pose))
        if res.event is not None:
            events.append((tick, tuple(pose), res.event))
            assert res.tracking_error == res.event.tracking_error
        if pending is not None:
            applied = pending                            # last tick's command acts now
        pending = res.command if res.command is not None else None
        pose = step_exact(pose, applied[0], applied[1], dt)
    assert len(events) > 5
    assert abs(ctrl.shield.observer.bias_v) + abs(ctrl.shield.observer.bias_w) > 1e-6
    for tick, (x, y, theta), event in events:
        expected = (x - 0.5 * tick, y, math.atan2(math.sin(theta), math.cos(theta)))
        assert event.tracking_error == pytest.approx(expected, abs=1e-9), event
