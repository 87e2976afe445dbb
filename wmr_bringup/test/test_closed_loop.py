"""Closed-loop tests with the exact unicycle (no ROS): the properties issue 5 asks for.

Fig. 1 straight reference and a curved feasible one (arc of radius 2.5 m), both at 0.5 m/s
for 20 s; start 0.3 m off the path laterally with a 0.2 rad heading error (both signs), lane
half-width 0.4 m, ticks at 100 Hz.
"""

import math

import numpy as np
import pytest

from wmr_bringup.closed_loop import (arc_reference, line_reference, offset_start,
                                     run_closed_loop)
from wmr_common.unicycle import TimedTrajectory
from wmr_etc_controller.controller import ControllerConfig, EtcController

DT = 0.01
REFERENCES = {'straight': line_reference(), 'arc': arc_reference()}
CASES = [(name, head) for name in REFERENCES for head in (0.2, -0.2)]
_periodic_cache = {}


def _run(config, name, lateral=0.3, heading=0.2, duration=None):
    traj = REFERENCES[name] if isinstance(name, str) else name
    ctrl = EtcController(config)
    result = run_closed_loop(ctrl, traj, offset_start(traj, lateral, heading), DT, duration)
    return ctrl, result


@pytest.fixture(scope='module', params=CASES, ids=[f'{n}-head{h:+.1f}' for n, h in CASES])
def etc_run(request):
    name, head = request.param
    ctrl, result = _run(ControllerConfig(), name, 0.3, head)
    return name, head, ctrl, result


def test_tracking_error_ends_in_a_small_ball(etc_run):
    name, head, ctrl, res = etc_run
    rms = res.rms_position_error(last=5.0)
    assert rms < 0.01, f'{name} head {head}: RMS over the last 5 s {rms:.4f} m'
    assert abs(res.errors[-1, 2]) < 0.01


def test_lane_barrier_stays_positive_every_tick(etc_run):
    name, head, ctrl, res = etc_run
    assert np.all(res.h_cbf > 0.0), f'{name}: min h_cbf {np.min(res.h_cbf)}'
    assert ctrl.stats.min_h_cbf == pytest.approx(np.min(res.h_cbf))


def test_commands_inside_the_input_box_and_only_at_events(etc_run):
    name, head, ctrl, res = etc_run
    lim = ctrl.config.limits
    sent = np.array([[e.v, e.omega] for e in res.events])
    assert lim.contains(sent) and lim.contains(res.commands)
    assert ctrl.stats.commands_clipped == 0
    # The applied command only changes at event ticks (zero-order hold in between).
    changes = np.flatnonzero(np.any(np.diff(res.commands, axis=0) != 0.0, axis=1)) + 1
    event_ticks = {int(round(e.stamp / DT)) for e in res.events}
    assert set(changes.tolist()) <= event_ticks


def test_no_two_events_closer_than_one_tick(etc_run):
    name, head, ctrl, res = etc_run
    times = np.array([e.stamp for e in res.events])
    assert np.all(np.diff(times) >= DT * (1.0 - 1e-6))
    assert [e.index for e in res.events] == list(range(len(res.events)))
    assert res.events[0].reason == 'first'
    assert max(e.inter_event_time for e in res.events) \
        <= ctrl.config.max_inter_event_time + DT + 1e-9


def test_far_fewer_updates_than_periodic(etc_run):
    name, head, ctrl, res = etc_run
    key = (name, head)
    if key not in _periodic_cache:
        _periodic_cache[key] = _run(ControllerConfig(mode='periodic'), name, 0.3, head)
    pctrl, pres = _periodic_cache[key]
    assert len(pres.events) == len(pres.t)            # periodic: an event every tick
    reduction = 1.0 - len(res.events) / len(pres.events)
    assert reduction >= 0.95, f'{name}: {len(res.events)} vs {len(pres.events)} updates'
    assert pres.rms_position_error(last=5.0) < 0.01


def test_critic_weights_stay_bounded(etc_run):
    name, head, _, _ = etc_run
    # Learning is off by default (issue 13, docs/game_formulation.md): switch it on here.
    ctrl, res = _run(ControllerConfig(learning=True), name, 0.3, head)
    w = np.array([c.weights for c in res.critic])
    assert np.all(np.isfinite(w))
    drift = [c.weight_drift for c in res.critic]
    assert max(drift) <= ctrl.config.weight_bound + 1e-12
    assert ctrl.learning_stats.updates > 0
    assert np.all(np.isfinite([c.bellman_residual for c in res.critic]))


def test_removing_the_barrier_leaves_the_lane():
    # Built to show it: deliberately weak cross-track tracking and a start heading 0.6 rad
    # out of the lane, 0.3 m off the path. The barrier only acts through G^T grad B (the
    # speed channel): it keeps the lane by slowing down, which is what it is seen to do.
    # The paper's barrier alone (the safety filter of issue 11 would keep the lane itself).
    weak = dict(Q=(1.0, 0.1, 0.2), R=(10.0, 1.0), alpha=5.0, safety_filter=False)
    ctrl, res = _run(ControllerConfig(**weak), 'straight', 0.3, 0.6)
    assert np.all(res.h_cbf > 0.0), f'with barrier: min h_cbf {np.min(res.h_cbf)}'
    assert np.min(res.commands[:, 0]) < 0.1       # it slowed down to keep the lane
    ctrl_nb, res_nb = _run(ControllerConfig(use_barrier=False, **weak), 'straight', 0.3, 0.6)
    assert np.min(res_nb.h_cbf) < -0.05, f'without barrier: min h_cbf {np.min(res_nb.h_cbf)}'


def test_paper_trigger_locks_out_and_guarded_trigger_does_not():
    # Built for it: 3 m off the path, heading 2 rad away, no lane (the start is outside any
    # lane). The threshold of eq. (25) grows with |G^T grad V| beyond any mismatch the input
    # box allows, so after a few events the robot runs on one old command.
    # Built with the LQR critic (the default before issue 26); with W* (the default now) it
    # locks out too, later: 6 events, the last at 13.6 s, then more than 8 m away.
    base = dict(use_barrier=False, learning=False, safety_filter=False, initial_weights='lqr')
    p_ctrl, p_res = _run(ControllerConfig(trigger_form='paper', **base), 'straight', 3.0, 2.0)
    g_ctrl, g_res = _run(ControllerConfig(trigger_form='guarded', **base), 'straight', 3.0,
                         2.0)
    last_paper = p_res.events[-1].stamp
    assert last_paper < 10.0 and len(p_res.events) < 10
    late = p_res.t > last_paper
    assert np.all(p_res.position_error[late] > 1.0)        # locked out, far away
    assert p_res.final_position_error() > 5.0
    assert g_res.final_position_error() < 0.01
    gaps = np.diff([e.stamp for e in g_res.events])
    assert np.max(gaps) <= g_ctrl.config.max_inter_event_time + DT + 1e-9


@pytest.mark.parametrize('name', ['straight', 'arc'])
def test_kanayama_baseline_tracks(name):
    ctrl, res = _run(ControllerConfig(mode='kanayama'), name, 0.3, 0.2)
    assert res.rms_position_error(last=5.0) < 0.01
    assert len(res.events) == len(res.t) and ctrl.config.limits.contains(res.commands)
    assert res.critic == []


def test_learning_off_keeps_the_weights():
    ctrl, res = _run(ControllerConfig(learning=False), 'straight')
    w0 = res.critic[0].weights
    assert all(c.weights == w0 for c in res.critic)
    assert res.rms_position_error(last=5.0) < 0.01


def test_reference_on_an_actuator_limit_floors_ubar_and_stays_in_the_box():
    t = np.linspace(0.0, 5.0, 51)
    traj = TimedTrajectory.from_rollout(t, [0, 0, 0], np.tile([1.0, 0.0], (50, 1)))
    ctrl, res = _run(ControllerConfig(), traj, 0.1, 0.1)
    assert ctrl.stats.ubar_floored == len(res.t)
    assert ctrl.config.limits.contains(res.commands)
    assert all(math.isfinite(e.v) and math.isfinite(e.omega) for e in res.events)


def test_end_stop_and_resume():
    traj = line_reference(duration=2.0)
    ctrl = EtcController(ControllerConfig())
    assert ctrl.step(0.0, (0, 0, 0)).command is None          # no reference: nothing
    ctrl.set_trajectory(traj, t0=10.0)
    first = ctrl.step(10.0, (0.0, 0.1, 0.0))
    assert first.event.reason == 'first' and first.command is not None
    stop = ctrl.stop(10.5)
    assert stop.command == (0.0, 0.0) and stop.event.reason == 'stop'
    assert ctrl.stop(10.6).command is None                    # already stopped
    resume = ctrl.step(10.7, (0.1, 0.1, 0.0))
    assert resume.event.reason == 'resume' and resume.command is not None
    # Within goal_tolerance (0.05 m) of the end pose (1, 0) at the end: 'end' at once (from
    # farther it drives on first: wmr_etc_controller/test/test_liveness.py).
    end = ctrl.step(12.0, (0.97, 0.0, 0.0))
    assert end.command == (0.0, 0.0) and end.event.reason == 'end'
    assert ctrl.state == 'done' and ctrl.step(12.1, (1.0, 0.0, 0.0)).command is None
    assert [ctrl.stats.reasons[r] for r in ('first', 'stop', 'resume', 'end')] == [1] * 4
