"""Liveness of the controller (issue 22 items 3-5, issue 26 item 5), on deterministic loops.

Stall detection (no progress, chatter, filter hold), the approach to the end pose after the
trajectory, the minimum inter-event time of trigger events and the ``infeasible`` flag. The
closed loops are ROS-free (``wmr_bringup.closed_loop``) and judged from the simulator's
ground truth or from hand-computed figures, not from the controller's own counters (here,
not in wmr_etc_controller/test: they use the simulator, which the controller never imports).
"""

import dataclasses
import math

from builtin_interfaces.msg import Time
import numpy as np
import pytest

from wmr_bringup.closed_loop import run_closed_loop, run_simulated
from wmr_common.references import arc_reference, line_reference, offset_start
from wmr_common.unicycle import ActuatorLimits, CircleObstacle, step_exact, TimedTrajectory
from wmr_etc_controller.config import ControllerConfig, ControllerConfigError
from wmr_etc_controller.controller import EtcController
from wmr_etc_controller.conversions import event_message
from wmr_etc_controller.liveness import (go_to_point, go_to_point_gains, LivenessConfig,
                                         StallDetector)
from wmr_etc_controller.records import (EXEMPT_REASONS, is_trigger_reason, REASON_CLASS,
                                        REASONS, TRIGGER_REASONS)
from wmr_sim.simulator import Simulator, SimulatorConfig

DT = 0.01
# The weights do not matter here; the LQR's are fixed (the default's computation may change).
BASE = {'initial_weights': 'lqr'}


def _config(**changes):
    return ControllerConfig(**{**BASE, **changes})


def _simulate(config, trajectory, pose0, obstacles=(), max_duration=None):
    sim = Simulator(SimulatorConfig(dt=0.005, initial_state=tuple(pose0)),
                    obstacles=[CircleObstacle(*o) for o in obstacles])
    ctrl = EtcController(config)
    ctrl.set_obstacles('trajectory', obstacles)
    run = run_simulated(ctrl, sim, trajectory, odom_every=2, max_duration=max_duration)
    return ctrl, run


# -- the reasons and their classes ------------------------------------------------------------

def test_every_reason_is_classed_trigger_or_exempt():
    assert set(REASONS) <= set(REASON_CLASS) and 'infeasible' in REASON_CLASS
    assert set(REASON_CLASS.values()) == {'trigger', 'exempt'}
    assert set(TRIGGER_REASONS) == {'trigger', 'max_interval'}
    assert set(TRIGGER_REASONS) | set(EXEMPT_REASONS) == set(REASON_CLASS)
    for reason in ('safety', 'infeasible', 'stall', 'stop', 'resume', 'replan', 'end',
                   'first'):
        assert not is_trigger_reason(reason), reason
    assert not is_trigger_reason('no such reason')


# -- stall detection --------------------------------------------------------------------------

def test_stall_detector_one_event_per_episode_and_rearmed_when_it_clears():
    det = StallDetector(LivenessConfig())
    begins = []
    x = 0.0
    for k in range(601):
        t = k * DT
        moving = 3.0 <= t < 4.0            # still 0-3 s, moves 0.5 m/s for 1 s, still again
        if moving:
            x += 0.5 * DT
        det.update(t, x, 0.0, 0.5 * t, 0.0)         # the reference runs at 0.5 m/s
        det.filter_active(t, False)
        det.event(t, False)
        if det.begins(t):
            begins.append(round(t, 2))
    # Mean speed over the last 1 s below 0.05 m/s: from t = 1 s (a full window), and again
    # once the window holds less than 0.05 m of the motion that ended at 4 s: t > 4.9 s.
    assert begins[0] == 1.0 and len(begins) == 2
    assert 4.89 < begins[1] <= 5.0
    assert det.criterion == 'no_progress' and 'no progress' in det.why


def test_stall_detector_needs_a_moving_reference():
    det = StallDetector(LivenessConfig())
    for k in range(300):                 # robot and reference at rest (after the end)
        t = k * DT
        assert not det.update(t, 1.0, 2.0, 1.3, 2.0)
        det.event(t, False)
        assert not det.begins(t)
    for k in range(300, 600):            # the reference moves at 0.04 m/s: below stall_speed
        t = k * DT
        assert not det.update(t, 1.0, 2.0, 1.3 + 0.04 * (t - 3.0), 2.0)


def test_stall_detector_chatter_and_filter_hold_times():
    cfg = LivenessConfig()
    det = StallDetector(cfg)
    first = None
    for k in range(100):                 # an event on every tick, the robot moving
        t = k * DT
        det.update(t, 0.5 * t, 0.0, 0.5 * t, 0.0)
        det.filter_active(t, False)
        det.event(t, True)
        if det.begins(t):
            first = first if first is not None else t
    assert first == pytest.approx(0.51) and det.criterion == 'chatter'
    # Without the chatter criterion (modes that send every tick) nothing.
    det = StallDetector(cfg, chatter=False)
    for k in range(100):
        t = k * DT
        det.update(t, 0.5 * t, 0.0, 0.5 * t, 0.0)
        det.event(t, True)
        assert not det.begins(t)
    # The filter holding the command for more than 2 s, then letting go, then again.
    det = StallDetector(cfg)
    fired = []
    for k in range(800):
        t = k * DT
        det.update(t, 0.5 * t, 0.0, 0.5 * t, 0.0)
        det.filter_active(t, not 2.6 <= t < 2.7)
        det.event(t, False)
        if det.begins(t):
            fired.append(round(t, 2))
    assert fired == [2.01, 4.71] and det.criterion == 'filter_hold'


def test_blocked_robot_reports_one_stall_within_a_second_and_a_clear_one_none():
    # Fig. 1's line at 0.5 m/s with an obstacle on it at x = 3 m (R 0.3 m): the safety filter
    # stops the robot in front of it; its odometry stops moving while the reference runs on.
    # stall_brake_time 0: detection alone (the braking that follows a stall is tested below).
    traj = line_reference(duration=10.0)
    ctrl, run = _simulate(_config(arrival_timeout=2.0, stall_brake_time=0.0), traj,
                          (0.0, 0.0, 0.0), obstacles=[(3.0, 0.0, 0.3)])
    assert run.collisions == 0
    # Ground truth: the first sample from which the robot stays within 2 cm of where it ends
    # (it dithers by a few mm in front of the obstacle).
    away = np.hypot(*(run.truth[:, :2] - run.truth[-1, :2]).T) > 0.02
    slow_from = run.odom_t[np.flatnonzero(away)[-1] + 1] - run.t0
    assert 4.0 < slow_from < 6.0
    stalls = [e for e in run.events if e.reason == 'stall']
    assert len(stalls) == 1, [(e.time, e.reason) for e in stalls]
    assert slow_from < stalls[0].time <= slow_from + 1.2
    assert ctrl.stats.stalls == 1 and 'no progress' in ctrl.stats.last_stall
    # The stall event re-sends the held command (detection does not steer the robot).
    before = [e for e in run.events if e.index < stalls[0].index][-1]
    assert (stalls[0].v, stalls[0].omega) == (before.v, before.omega)
    # The stall lasted to the end: its time is counted, and the robot did not arrive.
    end = run.events[-1]
    assert end.reason == 'end' and ctrl.stats.arrived is False
    assert end.time == pytest.approx(traj.duration + 2.0, abs=0.02)
    true_gap = math.hypot(*(run.truth[-1, :2] - traj.states[-1, :2]))
    assert ctrl.stats.arrival_distance == pytest.approx(true_gap, abs=1e-9) and true_gap > 2.0
    assert ctrl.stats.stall_time == pytest.approx(end.time - stalls[0].time, abs=0.03)
    # The same line without the obstacle: no stall, arrived at the end.
    ctrl, run = _simulate(_config(), traj, (0.0, 0.0, 0.0))
    assert ctrl.stats.stalls == 0 and ctrl.stats.arrived is True
    assert not any(e.reason == 'stall' for e in run.events)


def test_a_stalled_robot_stands_until_stall_brake_time_and_turns_on_without_it():
    # An arc (R 2.5 m) blocked by an obstacle on it: the filter stops the robot's advance,
    # and the tracking law, left alone, turns it on the spot after the reference (what made
    # the planner's replan from the robot "held" where it stalled start from a stale heading).
    a, radius = 1.0, 2.5
    obstacle = (radius * math.sin(a), radius * (1.0 - math.cos(a)), 0.3)
    traj = arc_reference(speed=0.5, radius=radius, duration=10.0)
    turned = {}
    for brake in (0.0, 3.0):
        ctrl, run = _simulate(_config(arrival_timeout=2.0, stall_brake_time=brake), traj,
                              (0.0, 0.0, 0.0), obstacles=[obstacle])
        assert run.collisions == 0
        stall = next(e for e in run.events if e.reason == 'stall')
        tau = run.odom_t - run.t0
        k0, k1 = np.searchsorted(tau, [stall.time, stall.time + 2.9])
        turned[brake] = abs(run.truth[k1, 2] - run.truth[k0, 2])
        moved = math.hypot(*(run.truth[k1, :2] - run.truth[k0, :2]))
        window = [e for e in run.events if stall.time <= e.time < stall.time + 2.9]
        if brake:
            # Ground truth: it stands (no bias here, nothing closes on it: the filter keeps 0).
            assert moved < 1e-6 and turned[brake] < 1e-6
            assert all(abs(e.v) < 1e-9 and abs(e.omega) < 1e-9 for e in window), window
            # After stall_brake_time without a replan it tracks again: a stall comes again.
            later = [e for e in run.events if e.reason != 'stall' and e.time > stall.time + 3.0
                     and e.time < traj.duration and abs(e.omega) > 0.05]
            assert later, 'never resumed tracking'
        else:
            assert stall.omega != 0.0 and turned[brake] > 0.3
    assert turned[3.0] < 0.01 * turned[0.0]


def test_braking_ends_when_the_replan_takes_effect_and_never_learns():
    # A robot that never moves: odometry fixed at the start, the reference runs on.
    # No bias observer: with odometry that never moves, it would read the whole command as a
    # bias and the zero command's compensation as motion.
    traj = line_reference(duration=10.0)
    ctrl = EtcController(_config(stall_brake_time=3.0, observer_gain=0.0, bias_gain=0.0))
    ctrl.set_trajectory(traj, t0=0.0)
    pose = (0.0, 0.0, 0.0)
    t, stall = 0.0, None
    while stall is None:
        t = round(t + DT, 2)
        result = ctrl.step(t, pose)
        if result.event is not None and result.event.reason == 'stall':
            stall = result.event
    assert stall.stamp == pytest.approx(1.0, abs=0.02) and (stall.v, stall.omega) == (0.0, 0.0)
    assert ctrl.braking(t) and not ctrl.braking(t + 3.0 + 1e-9)
    weights = list(ctrl.critic.w)
    # The replan: 5 s of the line from reference time t + 0.5, from where the robot stands.
    replan = TimedTrajectory.from_rollout(traj.t[:51].copy(), [0.0, 0.0, 0.0],
                                          np.tile([0.5, 0.0], (50, 1)))
    ctrl.switch_trajectory(replan, t + 0.5)
    sent = []
    while t < stall.stamp + 1.2:   # the next stall could come 1 s after the switch
        t = round(t + DT, 2)
        result = ctrl.step(t, pose)
        if result.event is not None:
            sent.append((round(t, 2), result.event.reason, result.event.v))
        if t < stall.stamp + 0.5 - 1e-9:
            assert ctrl.braking(t) and list(ctrl.critic.w) == weights
    before = [s for s in sent if s[0] < stall.stamp + 0.5 - 1e-9]
    after = [s for s in sent if s[0] >= stall.stamp + 0.5 - 1e-9]
    assert all(v == 0.0 for _, _, v in before), before
    assert after[0][1] == 'replan' and after[0][2] > 0.1, after
    assert not ctrl.braking(t)


def _parked_run(safety_filter):
    """Run a 2 s line to x = 1 m, then rest; an obstacle (R 0.3 m) drives into the rest pose.

    Returns the events and the least true gap |p - c| - R - r over the run.
    """
    traj = line_reference(duration=2.0)
    obstacle = (1.0, 1.6, 0.3, 0.0, -0.15)       # closes on (1, 0) from 1.6 m at 0.15 m/s
    sim = Simulator(SimulatorConfig(dt=0.005, initial_state=(0.0, 0.0, 0.0)))
    sim.set_obstacles(np.array([obstacle[:3]]), velocities=np.array([obstacle[3:]]), time=0.0)
    ctrl = EtcController(_config(safety_filter=safety_filter))
    ctrl.set_obstacles('topic', [obstacle], 0.0)
    ctrl.set_trajectory(traj, 0.0)
    events, least = [], math.inf
    while sim.time < 14.0:
        t = sim.time
        pose, _ = sim.odometry()
        result = ctrl.step(t, tuple(float(v) for v in pose))
        if result.command is not None:
            sim.set_command(*result.command)
        if result.event is not None:
            events.append(result.event)
        x, y = sim.state[:2]
        c = np.array(obstacle[:2]) + t * np.array(obstacle[3:])
        least = min(least, math.hypot(x - c[0], y - c[1]) - obstacle[2] - ctrl.config.robot_radius)
        sim.advance(2)
    return events, least, sim.collision_count


def test_a_robot_at_rest_after_its_trajectory_is_still_kept_off_a_moving_obstacle():
    # Ground truth: without the filter the obstacle runs into the parked robot (the oracle
    # that this run can fail); with it, the filter moves the robot away and it never touches.
    _, least, collisions = _parked_run(safety_filter=False)
    assert collisions >= 1 and least < -0.1
    events, least, collisions = _parked_run(safety_filter=True)
    assert collisions == 0 and least >= 0.0, least
    end = next(k for k, e in enumerate(events) if e.reason == 'end')
    after = events[end + 1:]
    assert after and all(e.reason == 'safety' for e in after)
    assert any(math.hypot(e.v, e.omega) > 0.05 for e in after)
    # At rest until the obstacle comes near: nothing is sent for the first 3 s after the end.
    assert after[0].stamp > events[end].stamp + 3.0


def _chattering(ctrl):
    """Make the policy alternate omega = +-1.5 rad/s on every tick (a one-tick flip)."""
    original = ctrl.policy_now

    def policy_now(a, b, c, v_d, w_d, vbar, wbar, d, psi):
        g_v, g_w, v_now, _, thr_sq = original(a, b, c, v_d, w_d, vbar, wbar, d, psi)
        sign = 1.0 if ctrl.stats.ticks % 2 else -1.0
        return g_v, g_w, v_now, 1.5 * sign, thr_sq

    ctrl.policy_now = policy_now


def test_one_tick_chatter_is_a_stall_without_the_hold_and_held_with_it():
    traj = line_reference(duration=3.0)
    safe = {'safety_filter': False}
    ctrl = EtcController(_config(min_inter_event_time=0.0, stall_brake_time=0.0, **safe))
    _chattering(ctrl)
    res = run_closed_loop(ctrl, traj, (0.0, 0.0, 0.0), DT)
    stalls = [e for e in res.events if e.reason == 'stall']
    gaps = np.diff([e.stamp for e in res.events])
    assert np.count_nonzero(gaps < 1.5 * DT) > 200          # it does chatter, every tick
    assert len(stalls) == 1 and stalls[0].time == pytest.approx(0.51, abs=1e-6)
    assert ctrl.stall.criterion == 'chatter'
    # With the braking that follows a stall (stall_brake_time 3 s), the chatter ends there.
    ctrl = EtcController(_config(min_inter_event_time=0.0, **safe))
    _chattering(ctrl)
    res = run_closed_loop(ctrl, traj, (0.0, 0.0, 0.0), DT)
    stall = next(e for e in res.events if e.reason == 'stall')
    assert stall.time == pytest.approx(0.51, abs=1e-6)
    after = [e for e in res.events if stall.time <= e.time < traj.duration]
    assert len(after) <= 3 and all(abs(e.v) + abs(e.omega) < 1e-12 for e in after), after
    # The default minimum inter-event time holds the same source to one event per 0.05 s.
    ctrl = EtcController(_config(**safe))
    _chattering(ctrl)
    res = run_closed_loop(ctrl, traj, (0.0, 0.0, 0.0), DT)
    trig = [e for e in res.events if is_trigger_reason(e.reason)]
    assert len(trig) > 40
    assert min(e.inter_event_time for e in trig) >= 0.05 - 1e-9
    assert not any(e.reason == 'stall' for e in res.events)
    assert ctrl.stats.trigger_holds > 100
    assert ctrl.stats.min_trigger_inter_event_time >= 0.05 - 1e-9


def test_exempt_safety_events_every_tick_are_still_reported_as_chatter():
    # A filter whose check fails the held command on every tick: safety events are exempt
    # from the minimum inter-event time, so they come every tick, and that is a stall.
    traj = line_reference(duration=2.0)
    ctrl = EtcController(_config())
    ctrl.shield.held_is_unsafe = lambda held: True
    res = run_closed_loop(ctrl, traj, (0.0, 0.0, 0.0), DT)
    reasons = [e.reason for e in res.events]
    assert reasons.count('safety') > 150 and reasons.count('stall') == 1
    stall = next(e for e in res.events if e.reason == 'stall')
    assert stall.time == pytest.approx(0.51, abs=1e-6)
    assert 'chatter' in ctrl.stats.last_stall


def test_a_flipping_fallback_is_not_resent_every_tick_and_the_stall_is_reported():
    # The filter finds no admissible input and its fallback flips the turn sign on every
    # call (issue 22, "What happens today" 4; the filter's hysteresis is its own fix). The
    # held fallback fails the check on every tick, but no command can pass it: the controller
    # re-sends the fallback at most every min_inter_event_time, not on every tick.
    traj = line_reference(duration=3.0)
    ctrl = EtcController(_config())
    ctrl.set_trajectory(traj, 0.0)
    solve = ctrl.shield.filter.solve
    calls = []

    def flipping(v, w):
        calls.append(1)
        sign = 1.0 if len(calls) % 2 else -1.0
        return dataclasses.replace(solve(v, w), v=0.0, omega=1.5 * sign, feasible=False,
                                   modified=True)

    ctrl.shield.filter.solve = flipping
    ctrl.shield.filter.slack = lambda v, w: -1.0       # no command satisfies (S)
    pose = np.zeros(3)
    events = []
    u = (0.0, 0.0)
    for k in range(300):
        r = ctrl.step(k * DT, tuple(pose))
        if r.event is not None:
            events.append(r.event)
            u = r.command
        pose = step_exact(pose, u[0], u[1], DT)
    resent = [e for e in events[1:] if e.reason == 'safety']
    assert len(resent) > 20 and all(e.infeasible for e in resent)
    stamps = [e.stamp for e in events if e.reason != 'stall']
    assert min(np.diff(stamps)) >= 0.05 - 1e-9
    stalls = [e for e in events if e.reason == 'stall']
    assert len(stalls) == 1 and 'no progress' in ctrl.stats.last_stall
    assert 0.95 <= stalls[0].time <= 1.05          # standing since the start


# -- the minimum inter-event time -------------------------------------------------------------

def _zigzag(duration=6.0, period=0.3):
    """Build a feasible reference whose u_steady jumps between omega = +-1 every ``period``."""
    t = np.arange(0.0, duration + 1e-9, 0.05)
    n = len(t) - 1
    omega = np.where((t[:-1] // period) % 2 == 0, 1.0, -1.0)
    return TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0],
                                        np.column_stack([np.full(n, 0.5), omega]))


@pytest.mark.parametrize('form', ['guarded', 'paper'])
def test_trigger_events_keep_min_inter_event_time_and_exempt_ones_need_not(form):
    traj = _zigzag()
    pose0 = offset_start(traj, 0.1, 0.1)
    # Without the hold this reference has one-tick trigger intervals (the test can fail).
    ctrl = EtcController(_config(trigger_form=form, min_inter_event_time=0.0))
    res = run_closed_loop(ctrl, traj, pose0, DT)
    gaps = [e.inter_event_time for e in res.events if is_trigger_reason(e.reason)]
    assert min(gaps) < 1.5 * DT
    # With it: every trigger event at least 0.05 s after the event before it ...
    ctrl = EtcController(_config(trigger_form=form))
    ctrl.set_trajectory(traj, 0.0)
    pose = np.array(pose0, dtype=float)
    u = (0.0, 0.0)
    events = []
    for k in range(int(traj.duration / DT)):
        t = k * DT
        if k in (150, 400):                # a stop (stale odometry) and the resume one tick on
            res_stop = ctrl.stop(t)
            events.append(res_stop.event)
            u = res_stop.command
        else:
            r = ctrl.step(t, tuple(pose))
            if r.event is not None:
                events.append(r.event)
                u = r.command
        pose = step_exact(pose, u[0], u[1], DT)
    trig = [e for e in events if is_trigger_reason(e.reason)]
    exempt = [e for e in events[1:] if not is_trigger_reason(e.reason)]
    assert len(trig) > 20
    assert min(e.inter_event_time for e in trig) >= 0.05 - 1e-9
    assert ctrl.stats.min_trigger_inter_event_time == pytest.approx(
        min(e.inter_event_time for e in trig))
    # ... while the exempt ones are not held: the resume one tick after the stop.
    resumes = [e for e in exempt if e.reason == 'resume']
    assert len(resumes) == 2 and all(e.inter_event_time == pytest.approx(DT) for e in resumes)
    assert ctrl.stats.trigger_holds > 0


def test_min_inter_event_time_is_validated():
    with pytest.raises(ControllerConfigError, match='min_inter_event_time'):
        _config(min_inter_event_time=3.0)
    with pytest.raises(ControllerConfigError, match='min_inter_event_time'):
        _config(min_inter_event_time=-0.1)
    with pytest.raises(ControllerConfigError, match='goal_tolerance'):
        _config(goal_tolerance=0.0)
    with pytest.raises(ControllerConfigError, match='arrival_timeout'):
        _config(arrival_timeout=math.nan)


# -- the infeasible flag ----------------------------------------------------------------------

def test_an_infeasible_event_keeps_its_reason_and_carries_the_flag():
    traj = line_reference(duration=2.0)
    ctrl = EtcController(_config())
    ctrl.set_trajectory(traj, 0.0)
    solve = ctrl.shield.filter.solve

    def infeasible(v, w):                # the filter finds no admissible input
        return dataclasses.replace(solve(v, w), feasible=False)

    ctrl.shield.filter.solve = infeasible
    first = ctrl.step(0.0, (0.0, 0.05, 0.0))
    assert first.event.reason == 'first' and first.event.infeasible
    assert ctrl.stats.infeasible_events == 1 and 'infeasible' not in ctrl.stats.reasons
    msg = event_message(first.event, Time(sec=1), 'odom')
    assert msg.infeasible is True and msg.reason == 'first'
    ctrl.shield.filter.solve = solve
    later = [ctrl.step(k * DT, (0.5 * k * DT, 0.05, 0.0)) for k in range(1, 200)]
    flagged = [r.event for r in later if r.event is not None and r.event.infeasible]
    assert flagged == [] and ctrl.stats.infeasible_events == 1
    feasible = next(r.event for r in later if r.event is not None)
    assert event_message(feasible, Time(), 'odom').infeasible is False


# -- arrival ----------------------------------------------------------------------------------

@pytest.mark.parametrize('name, traj, tolerance', [
    ('line', line_reference(duration=1.0), 0.05), ('arc', arc_reference(duration=1.0), 0.05),
    ('line', line_reference(duration=2.0), 0.02), ('arc', arc_reference(duration=2.0), 0.02)])
def test_drives_on_to_the_end_pose_from_a_tenth_of_a_metre_offset(name, traj, tolerance):
    # From 0.1 m off the path: tracking has not converged at the end; the robot drives on.
    pose0 = offset_start(traj, 0.1, 0.0)
    ctrl, run = _simulate(_config(goal_tolerance=tolerance), traj, pose0)
    end_idx = int(np.searchsorted(run.odom_t - run.t0, traj.duration - 1e-9))
    at_end = math.hypot(*(run.truth[end_idx, :2] - traj.states[-1, :2]))
    assert at_end > tolerance, f'{name}: the approach was not needed ({at_end:.4f} m)'
    end = run.events[-1]
    assert end.reason == 'end' and run.done and ctrl.stats.arrived is True
    true_gap = math.hypot(*(run.truth[-1, :2] - traj.states[-1, :2]))
    assert true_gap <= tolerance and ctrl.stats.arrival_distance == pytest.approx(true_gap)
    assert 0.0 < ctrl.stats.arrival_delay < 3.0
    after = [e for e in run.events[:-1] if e.time >= traj.duration]
    assert after and all(ctrl.config.limits.contains(np.array([[e.v, e.omega]]))
                         for e in after)
    assert all(is_trigger_reason(e.reason) for e in after)
    assert min(e.inter_event_time for e in after) >= 0.05 - 1e-9
    # arrival_timeout 0: 'end' at the end of the trajectory, reported as not arrived.
    ctrl, run = _simulate(_config(goal_tolerance=tolerance, arrival_timeout=0.0), traj, pose0)
    assert run.events[-1].reason == 'end' and ctrl.stats.arrived is False
    assert ctrl.stats.arrival_delay == pytest.approx(0.0, abs=DT)


def test_go_to_point_converges_from_every_bearing_under_a_10ms_hold():
    # The argument of liveness.py: rho never grows (continuous flow) and the position
    # converges from every start, the goal behind included (reversing, v_min < 0).
    limits = ActuatorLimits(-0.2, 1.0, -1.5, 1.5)
    k_rho, k_a = go_to_point_gains(limits)
    assert k_a > k_rho and min(-limits.omega_min, limits.omega_max) > k_rho / 2
    for dist in (0.1, 0.5, 2.0):
        for bearing in np.linspace(-math.pi, math.pi, 17):
            for heading in (0.0, 2.0):
                x, y, th = -dist * math.cos(bearing), -dist * math.sin(bearing), heading
                rho = dist
                for _ in range(3000):
                    v, w = go_to_point(x, y, th, 0.0, 0.0, limits, k_rho, k_a)
                    assert -0.2 <= v <= 1.0 and -1.5 <= w <= 1.5
                    # The exact unicycle over one held tick (as wmr_common.unicycle.step_exact).
                    if abs(w) > 1e-9:
                        x += v / w * (math.sin(th + w * DT) - math.sin(th))
                        y -= v / w * (math.cos(th + w * DT) - math.cos(th))
                    else:
                        x += v * DT * math.cos(th)
                        y += v * DT * math.sin(th)
                    th += w * DT
                    new = math.hypot(x, y)
                    assert new <= rho + 1e-3 * DT, (dist, bearing, heading, rho, new)
                    rho = new
                    if rho < 0.005:
                        break
                assert rho < 0.005, (dist, bearing, heading, rho)
    # A small turn-rate bound lowers the gains to keep the conditions.
    k_rho, k_a = go_to_point_gains(ActuatorLimits(-0.2, 1.0, -0.3, 0.3))
    assert k_rho == pytest.approx(0.54) and k_a > k_rho and 0.3 > k_rho / 2
