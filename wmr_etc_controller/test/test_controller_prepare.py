"""EtcController.prepare: set_trajectory's work done ahead changes nothing of the tracking."""

import numpy as np

from wmr_common.unicycle import step_exact, TimedTrajectory
from wmr_etc_controller.controller import ControllerConfig, EtcController


def _curve(turn=0.3):
    t = np.linspace(0.0, 8.0, 81)
    controls = np.column_stack([np.full(80, 0.5), turn * np.sin(np.linspace(0.0, 3.0, 80))])
    return TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], controls)


def _run(ctrl, traj, t0, ticks=400, dt=0.01):
    """Run the closed loop from an offset start; return each tick's command, event, weights."""
    ctrl.set_trajectory(traj, t0, 0.2)
    pose = np.array([0.02, -0.04, 0.05])
    applied = (0.0, 0.0)
    out = []
    for i in range(ticks):
        res = ctrl.step(t0 + i * dt, tuple(pose))
        if res.command is not None:
            applied = res.command
        out.append((res.command, None if res.event is None else
                    (res.event.reason, res.event.tracking_error),
                    tuple(ctrl.critic.weights)))
        pose = step_exact(pose, applied[0], applied[1], dt)
    return out


def test_prepared_trajectory_tracks_exactly_as_an_unprepared_one():
    traj = _curve()
    plain = _run(EtcController(ControllerConfig()), traj, 50.0)
    ctrl = EtcController(ControllerConfig())
    ctrl.prepare(traj)
    assert ctrl._prepared is not None
    prepared = _run(ctrl, traj, 50.0)
    assert ctrl._prepared is None                      # used once
    assert sum(1 for _, event, _ in plain if event is not None) > 3
    assert prepared == plain
    # Prepared again after a run: the same again.
    ctrl.prepare(traj)
    assert _run(ctrl, traj, 50.0) == plain


def test_preparing_another_trajectory_is_not_used_for_this_one():
    traj, other = _curve(), _curve(turn=-0.6)          # another path: another lane and W0
    plain = _run(EtcController(ControllerConfig()), traj, 0.0)
    ctrl = EtcController(ControllerConfig())
    ctrl.prepare(other)
    assert _run(ctrl, traj, 0.0) == plain
    assert ctrl._prepared is None
