"""The adaptive event-triggered optimal tracking controller of Section IV.B, tick by tick.

:class:`EtcController` takes a timed reference (:class:`wmr_common.unicycle.TimedTrajectory`,
the planner's zeta'_d with its controls) and, at every odometry sample ``(t, pose)``:

1. samples ``zeta'_d(t)`` and ``u_steady(t)`` (eq. 4) and forms the error (3), (5);
2. with learning on, appends the tick's raw sample (state, applied input) to the learner's
   buffer; the residual (27) and the weight flow (28)-(29) are evaluated only at events
   (``learning.EventLearner``, docs/game_formulation.md);
3. computes the policy the critic gives now, eq. (22)/(24), and the threshold of (25);
4. compares it with the held command, ``e_u = u_held - u_now``; at an event (25) it runs
   the learning of the interval just ended, computes and holds the new command (zero-order
   hold, eq. 24) and returns it with an :class:`EventRecord` and a :class:`CriticRecord`;
   between events it returns no command.

Modes: ``'etc'`` (the paper), ``'periodic'`` (the same policy and learning, an event every
tick) and ``'kanayama'`` (the classical law of Kanayama et al., 1990, every tick). Commands
always lie in U_c of eq. (6): the policy is inside by construction (tanh of eq. 22 with
u_steady clipped into U_c) and the command is clipped once more as the last line of defence.

At the end of the trajectory (t - t0 >= duration) the controller drives on to its end pose
(:mod:`~wmr_etc_controller.liveness`: a go-to-point law through the safety filter, sent by
the same trigger) until the odometry is within ``goal_tolerance`` of it or
``arrival_timeout`` has passed, then sends one zero command (reason ``'end'``) and stops;
``ControllerStats.arrived`` says which. :meth:`EtcController.stop` sends a zero command
(reason ``'stop'``, e.g. stale odometry) and the next sample resumes (reason ``'resume'``).
At every tick stall detection (``liveness.StallDetector``) watches the odometry, the events
and the filter; a stall is one event with reason ``'stall'``, and from it the robot stands
(:meth:`EtcController.braking`: zero nominal command through the filter) until the next
trajectory takes effect, at most ``stall_brake_time``, as the planner's replan from the
robot held where it stalled assumes. Trigger events keep
``min_inter_event_time`` after the previous event (``policy.py``); every event keeps the
reason that caused it and says in ``infeasible`` whether the filter found no input.

Where this implementation goes beyond docs/paper_readings.md (and why):

- Lane (15): ``d_proj`` is measured at the orthogonal projection of the robot onto zeta'_d
  (the paper's "projection point", :class:`~wmr_common.lane.LanePath`), not at the
  current time-indexed reference point (docs/paper_readings.md; still available as
  ``lane_reference='reference_point'``). The barrier reaches the input only through the
  speed, so it makes along-track errors; on a curved path the reference-point frame turns
  them into cross-track errors, and the loop fed itself: on the planner's three-obstacle path
  the periodic controller left a 0.4 m lane, and every variant left a lane as narrow as the
  planner margin (0.1 m) and hit an obstacle. Measured at the projection point, all stay in
  the lane (test/bench/bench_controller.py).
- Q of (17) weighs the reference-frame error eps (equal to the paper's ``e^T Q e`` when the
  two position weights are equal, as by default; rotation invariant otherwise), so the LQR
  initial weights and the running cost use the same Q.
- ubar of (18) is the signed distance to the nearer limit (the paper's absolute values give
  a wrong positive half-width when u_steady lies outside U_c), floored and counted.
- The game uses the ``-alpha^2 |e|^2`` penalty throughout (the paper mixes it with
  ``-(alpha/2)``), and the residual (27) is on-policy with respect to the applied input;
  learning is off by default (docs/game_formulation.md).
- B_bound continues linearly below ``h_cbf = -c/2`` (outside the lane), so V stays finite and
  its gradient keeps pointing into the lane; the running cost floors h_cbf in B.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

from wmr_common.lane import LanePath
from wmr_common.unicycle import TimedTrajectory
from wmr_etc_controller.barrier import LaneBarrier
from wmr_etc_controller.baselines import kanayama_control, KanayamaGains
from wmr_etc_controller.config import (ControllerConfig, ControllerConfigError,
                                       LANE_REFERENCES, MODES)
from wmr_etc_controller.critic import Basis, Critic, game_weights, load_weights, lqr_weights
from wmr_etc_controller.estimation import BiasObserver
from wmr_etc_controller.learning import EventLearner, LearningStats, ProbingSignal
from wmr_etc_controller.learning_safeguards import LyapunovSet
from wmr_etc_controller.liveness import go_to_point, go_to_point_gains, StallDetector
from wmr_etc_controller.policy import saturated_policy_scalar
from wmr_etc_controller.records import (ControllerStats, CriticRecord, EventRecord,
                                        is_trigger_reason, REASONS, TickResult)
from wmr_etc_controller.shield import SafetyShield, ShieldStats
from wmr_etc_controller.tracking import (reference_frame_error_scalar, ubar_scalar,
                                         wrap_scalar)

FloatArray = npt.NDArray[np.float64]

__all__ = ['ControllerConfig', 'ControllerConfigError', 'ControllerStats', 'CriticRecord',
           'EtcController', 'EventRecord', 'LANE_REFERENCES', 'MODES', 'REASONS', 'TickResult']

# Nominal speed for the LQR initial weights when the trajectory's mean speed is below it [m/s].
_MIN_LQR_SPEED = 0.05
#: A new plan keeps the learnt weights if its nominal (v_d, w_d) moved by less than this
#: fraction of the old one's norm (``EtcController._switch_now``).
WEIGHT_CARRY_OVER = 0.1


#: After the end, a robot the filter moved off a closing obstacle comes back to rest once
#: rest has been safe for this long [s] (EtcController._parked; no event every tick).
PARKED_RELEASE = 0.5


class EtcController:
    """Adaptive event-triggered optimal tracking controller with CBF lane keeping.

    Parameters
    ----------
    config : ControllerConfig

    Examples
    --------
    >>> ctrl = EtcController(ControllerConfig())
    >>> ctrl.set_trajectory(trajectory, t0=0.0)             # doctest: +SKIP
    >>> result = ctrl.step(0.0, (0.0, 0.3, 0.2))            # doctest: +SKIP
    >>> result.command                                      # doctest: +SKIP
    (0.43, -0.61)
    """

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.limits = config.limits
        self.rule = config.trigger
        self.basis = Basis(config.basis)
        self.barrier = LaneBarrier(config.lane_half_width, config.k_p, config.c)
        self.kanayama_gains = KanayamaGains(config.kanayama_k_x, config.kanayama_k_y,
                                            config.kanayama_k_theta)
        self.probing = ProbingSignal(config.probing_v, config.probing_omega)
        lim = config.limits
        observer = BiasObserver(config.observer_gain, config.bias_gain,
                                0.5 * (lim.v_max - lim.v_min),
                                0.5 * (lim.omega_max - lim.omega_min))
        # Bias compensation and the safety filter (issue 11), between policy and robot.
        self.shield = SafetyShield(config.safety, observer, lim)
        if not isinstance(config.initial_weights, str):
            self._fixed_w0: FloatArray | None = np.array(config.initial_weights)
        elif config.initial_weights == 'zeros':
            self._fixed_w0 = np.zeros(self.basis.size)
        elif config.initial_weights in ('lqr', 'game'):
            self._fixed_w0 = None
        else:
            try:
                self._fixed_w0 = load_weights(config.initial_weights, self.basis.size)
            except ValueError as exc:
                raise ControllerConfigError(f'initial_weights: {exc}') from None
        # The critic holds W^T Phi; the controller adds B_bound of (26) at the lane point.
        self.critic = Critic(self.basis, np.zeros(self.basis.size), None)
        self._lane: LanePath | None = None
        self.learner = self._make_learner(self.critic.initial_weights)
        self.trajectory: TimedTrajectory | None = None
        self.t0 = 0.0
        self.state = 'waiting_for_reference'
        self.stats = ControllerStats()
        self._resume_reason = 'first'
        self._duration = 0.0
        self._pending_switch: tuple[TimedTrajectory, float] | None = None
        self._prepared: tuple[TimedTrajectory, FloatArray, LanePath] | None = None
        # Liveness (issue 22 item 4): stall detection and the approach to the end pose.
        self.liveness = config.liveness
        self.stall = StallDetector(self.liveness, chatter=config.mode == 'etc')
        self._approach_gains = go_to_point_gains(config.limits)
        self._reset_tracking()

    # -- set-up ------------------------------------------------------------------------------

    def prepare(self, trajectory: TimedTrajectory) -> None:
        """Compute ahead what :meth:`set_trajectory` of ``trajectory`` needs (W0, the lane).

        For a trajectory that waits for its start (the node's ``start_time``): the LQR of
        W0 and the dense lane polyline take 3-6 ms, which would otherwise fall on the first
        tick, when every robot of a run starts at once.
        """
        self._prepared = (trajectory, self.initial_weights_for(trajectory), LanePath(trajectory))

    def _reset_tracking(self) -> None:
        self._held: tuple[float, float] | None = None
        self._t_k = 0.0
        self._k = 0
        self._t_prev: float | None = None
        # What the robot executes (sent + bias estimate) and what was sent.
        self._applied: tuple[float, float] = (0.0, 0.0)
        self._sent: tuple[float, float] = (0.0, 0.0)
        self._cost_prev: float | None = None
        self._held_infeasible = False      # the held command is the filter's fallback
        self._approaching = False          # after the end: driving on to the end pose
        self._t_live: float | None = None  # the last tick stall detection saw
        self._brake_until = -math.inf      # braking after a stall (stall_brake_time)
        self._rest_after = -math.inf       # after the end: evading until then (_parked)
        self.stall.reset()

    def nominal_motion(self, trajectory: TimedTrajectory) -> tuple[float, float]:
        """``(v_d, w_d)`` of the linearisation: the trajectory's mean speed and turn rate.

        ``lqr_speed > 0`` fixes ``(lqr_speed, 0)``; a mean speed below 0.05 m/s is raised to
        it (the lateral error is uncontrollable at rest).
        """
        if self.config.lqr_speed > 0.0:
            return self.config.lqr_speed, 0.0
        dt = np.diff(trajectory.t)
        v_d = float(np.sum(trajectory.controls[:, 0] * dt) / np.sum(dt))
        w_d = float(np.sum(trajectory.controls[:, 1] * dt) / np.sum(dt))
        if abs(v_d) < _MIN_LQR_SPEED:
            v_d = math.copysign(_MIN_LQR_SPEED, v_d) if v_d != 0.0 else _MIN_LQR_SPEED
        return v_d, w_d

    def initial_weights_for(self, trajectory: TimedTrajectory) -> FloatArray:
        """W0 for a trajectory (critic.py), at its :meth:`nominal_motion`.

        ``initial_weights`` ``'game'`` (default): W* of the game Riccati equation, the
        paper's value where the linearisation holds; ``'lqr'``: the LQR value; otherwise the
        fixed weights.
        """
        if self._fixed_w0 is not None:
            return self._fixed_w0.copy()
        v_d, w_d = self.nominal_motion(trajectory)
        cfg = self.config
        if cfg.initial_weights == 'lqr':
            return lqr_weights(self.basis, v_d, w_d, cfg.Q, cfg.R)
        return game_weights(self.basis, v_d, w_d, cfg.Q, cfg.R, cfg.alpha)

    def set_trajectory(self, trajectory: TimedTrajectory, t0: float,
                       robot_radius: float = 0.0) -> None:
        """Track ``trajectory`` with its time 0 at clock time ``t0`` [s].

        Resets the critic to W0 (``'game'``/``'lqr'`` weights are recomputed for this
        trajectory; the learner's stabilising set is centred on its W*), the held command,
        the Bellman integral and the counters. The next :meth:`step` is event 0.
        The safety filter's lane follows the trajectory; a ``robot_radius`` [m] (the
        planner's) larger than the configured one is used instead.
        """
        if not math.isfinite(t0):
            raise ValueError(f't0 must be finite, got {t0!r}')
        prepared = self._prepared if (self._prepared is not None
                                      and self._prepared[0] is trajectory) else None
        self._prepared = None
        w0 = self.initial_weights_for(trajectory) if prepared is None else prepared[1].copy()
        self.critic = Critic(self.basis, w0, None)
        self._lane = None
        if self.config.lane_reference == 'path':
            lane = LanePath(trajectory) if prepared is None else prepared[2].fresh()
            self._lane = lane if lane.valid else None
        self._nominal = self.nominal_motion(trajectory)
        self.learner = self._make_learner(w0, self._nominal)
        self.trajectory = trajectory
        self._duration = trajectory.duration
        self.t0 = float(t0)
        self.state = 'tracking'
        self._pending_switch = None
        self.stats = ControllerStats()
        self._reset_tracking()
        self._resume_reason = 'first'
        self.shield.set_trajectory(trajectory, robot_radius, t0=self.t0,
                                   lane=None if prepared is None else prepared[2].fresh())

    def switch_trajectory(self, trajectory: TimedTrajectory, reference_time: float,
                          robot_radius: float = 0.0) -> None:
        """Take a replan (issue 12) whose node 0 is at reference time ``reference_time`` [s].

        Nothing restarts: ``t0`` is kept (the reference clock keeps running), and so are the
        critic, the learning, the held command, the bias estimate and the event index and
        time. The switch happens at the first :meth:`step` at or after ``reference_time``
        (at once if that has passed: the plan is then sampled at the current reference time,
        never applied late without its time shift) and is an event with reason
        ``'replan'``. Needs a trajectory in force (:meth:`set_trajectory` starts one).
        """
        if self.trajectory is None:
            raise ValueError('switch_trajectory needs a trajectory in force (set_trajectory)')
        if not math.isfinite(reference_time):
            raise ValueError(f'reference_time must be finite, got {reference_time!r}')
        t = np.asarray(trajectory.t, dtype=float)
        shifted = TimedTrajectory(t - t[0] + float(reference_time), trajectory.states,
                                  trajectory.controls)
        self._pending_switch = (shifted, float(robot_radius))

    def _switch_now(self) -> None:
        assert self._pending_switch is not None
        traj, radius = self._pending_switch
        self._pending_switch = None
        self.trajectory = traj
        self._duration = float(traj.t[-1])
        if self.config.lane_reference == 'path':
            lane = LanePath(traj)
            self._lane = lane if lane.valid else None
        # The shield's lane follows the new plan; its bias estimate and counters continue.
        stats, observer = self.shield.stats, dict(vars(self.shield.observer))
        self.shield.set_trajectory(traj, radius)
        vars(self.shield.observer).update(observer)
        self.shield.stats = stats
        if self.state == 'done':
            self.state = 'tracking'
        self._resume_reason = 'replan'
        self._liveness_restart()
        self._hand_over_weights(traj)

    def _hand_over_weights(self, traj: TimedTrajectory) -> None:
        """Hand the critic over across a switch to ``traj`` (issue 26 item 1).

        W* (and the learner's stabilising set) is recomputed at the new plan's nominal
        ``(v_d, w_d)``. If that moved by less than :data:`WEIGHT_CARRY_OVER` (10 %) of the old
        one's norm, the weights carry over, learnt ones included; the learner keeps its
        memory (data of a nearly equal linearisation), its set is re-centred on the new W*
        and the weights are pulled into it if they lie outside, and the interval spanning the
        switch is dropped (its errors refer to two references). Otherwise the critic restarts
        from the new plan's W0 (W* for ``'game'``, the LQR value for ``'lqr'``, the fixed
        weights otherwise) with a fresh learner.
        """
        old = getattr(self, '_nominal', None)
        new = self.nominal_motion(traj)
        self._nominal = new
        if old is not None and (math.hypot(new[0] - old[0], new[1] - old[1])
                                < WEIGHT_CARRY_OVER * math.hypot(*old)):
            learner = self.learner
            learner.cancel()
            if learner.stable_set is not None:
                cfg = self.config
                learner.stable_set = LyapunovSet(self.basis, new[0], new[1], cfg.Q, cfg.R,
                                                 cfg.alpha, cfg.weight_bound)
                learner.project(self.critic.w)
            return
        w0 = self.initial_weights_for(traj)
        self.critic = Critic(self.basis, w0, None)
        self.learner = self._make_learner(w0, new)

    def _liveness_restart(self) -> None:
        """Re-arm stall detection and judge arrival afresh: a new plan is a new attempt."""
        self.stall.reset()
        self._brake_until = -math.inf
        self._approaching = False
        self.stats.arrived = None
        self.stats.arrival_distance = self.stats.arrival_delay = math.nan

    def set_obstacles(self, source: str, obstacles: Sequence[Sequence[float]],
                      stamp: float | None = None) -> None:
        """Set the obstacles ``(x, y, R)`` or ``(x, y, R, vx, vy)`` of one source [m, m/s].

        Sources (e.g. ``'trajectory'`` and ``'topic'``) are kept apart and their union is
        used, so an obstacle only one of them knows still counts. ``(x, y)`` is the centre at
        the clock time ``stamp`` [s] (a message's header stamp), or at reference time 0 if
        None (the trajectory's obstacles); the safety filter predicts the centres at every
        tick from the constant velocity ``(vx, vy)`` (issue 12).
        """
        self.shield.set_obstacles(source, obstacles, stamp)

    @property
    def safety_stats(self) -> ShieldStats:
        """What the safety filter did on this trajectory."""
        return self.shield.stats

    def _make_learner(self, w0: FloatArray,
                      nominal: tuple[float, float] | None = None) -> EventLearner:
        # The learnt part W^T Phi targets the barrier-free game value (W* of the game Riccati
        # equation); B_bound stays a fixed safety term of V in the policy. With B and B_bound
        # in the residual the weights run away (docs/game_formulation.md). With learning on
        # and a nominal motion, W is kept in the Lyapunov set around W* (learning.py).
        cfg = self.config
        stable = None
        if cfg.learning and nominal is not None:
            stable = LyapunovSet(self.basis, nominal[0], nominal[1], cfg.Q, cfg.R, cfg.alpha,
                                 cfg.weight_bound)
        return EventLearner(self.basis, cfg.Q, cfg.R, cfg.alpha, cfg.alpha1, cfg.alpha2, w0,
                            cfg.weight_bound, None, law=cfg.learning_law, stable_set=stable,
                            linearity_tolerance=cfg.linearity_tolerance,
                            monitor_window=cfg.monitor_window)

    @property
    def learning_stats(self) -> LearningStats:
        """What the learning law and its guard did on this trajectory."""
        return self.learner.stats

    # -- per tick ----------------------------------------------------------------------------

    def _event(self, t: float, tau: float, reason: str, command: tuple[float, float],
               error: tuple[float, float, float], h: float, mismatch: float,
               threshold: float, residual: float, infeasible: bool = False) -> EventRecord:
        iet = t - self._t_k if self._k > 0 else 0.0
        st = self.stats
        if self._k > 0:
            if iet > st.max_inter_event_time:
                st.max_inter_event_time = iet
            if is_trigger_reason(reason) and iet < st.min_trigger_inter_event_time:
                st.min_trigger_inter_event_time = iet
        record = EventRecord(self._k, t, tau, iet, mismatch, threshold, reason, error, h,
                             command[0], command[1], residual, infeasible)
        self._k += 1
        self._t_k = t
        st.events += 1
        st.reasons[reason] = st.reasons.get(reason, 0) + 1
        if infeasible:
            st.infeasible_events += 1
        return record

    def _send(self, v: float, w: float) -> tuple[tuple[float, float], bool]:
        """Turn the nominal control into the command to hold: bias, filter, U_c of (6).

        Returns the command and False when the safety filter found no feasible input.
        """
        shield = self.shield
        bias_v, bias_w = shield.observer.bias_v, shield.observer.bias_w
        v_c, w_c, result = shield.command(v, w)
        if result is None and (abs(v_c - (v - bias_v)) > 1e-12
                               or abs(w_c - (w - bias_w)) > 1e-12):
            self.stats.commands_clipped += 1
        command = (v_c, w_c)
        self._held = self._sent = command
        self._applied = (v_c + bias_v, w_c + bias_w)
        feasible = result is None or result.feasible
        self._held_infeasible = not feasible
        return command, feasible

    def _decide(self, t: float, v_now: float, w_now: float,
                thr_sq: float) -> tuple[str | None, float]:
        """Decide one tick's event in mode 'etc' or 'periodic': ``(reason, |e_u|^2)``.

        First, resume and a replan's switch fire at once; then the safety check of the held
        command (exempt from ``min_inter_event_time``), then the trigger (25) with its hold.
        """
        held = self._held
        if held is None or self._resume_reason:  # first, resume, or a replan's switch
            first = self._resume_reason or 'first'
            self._resume_reason = ''
            return first, 0.0
        if self.config.mode != 'etc':
            return 'trigger', 0.0
        shield = self.shield
        elapsed = t - self._t_k + 1e-9
        rule = self.rule
        if shield.held_is_unsafe(held):
            # The held command would leave the safe set: replace it now (exempt). Unless it
            # is the filter's fallback and the filter still finds no admissible input (no
            # command passes the check then): the fallback is re-sent like a trigger, once
            # it moved by the threshold and min_inter_event_time has passed (no chatter).
            v_t, w_t = shield.target(v_now, w_now)
            mismatch_sq = (held[0] - v_t) ** 2 + (held[1] - w_t) ** 2
            if (not self._held_infeasible or shield.last_feasible
                    or (elapsed >= rule.min_inter_event_time and mismatch_sq >= thr_sq)):
                return 'safety', mismatch_sq
            return None, mismatch_sq
        # e_u of (25) against what would be sent now (bias-compensated, filtered).
        v_t, w_t = shield.target(v_now, w_now)
        mismatch_sq = (held[0] - v_t) ** 2 + (held[1] - w_t) ** 2
        reason = rule.check(mismatch_sq, thr_sq, elapsed)
        if reason is None and rule.held(mismatch_sq, thr_sq, elapsed):
            self.stats.trigger_holds += 1
        return reason, mismatch_sq

    def _liveness(self, t: float, reason: str | None, x: float, y: float, x_d: float,
                  y_d: float) -> str | None:
        """Stall detection at the end of a tick's decision: the reason, or ``'stall'``.

        A stall's first tick is an event with reason ``'stall'``: in the place of a trigger
        or safety reason of the same tick (first, resume and replan keep theirs), or, on a
        tick without one, an event that re-sends the held command (:meth:`_stall_report`):
        detecting a stall does not change what the robot does.
        """
        stall = self.stall
        if stall.stalled and self._t_live is not None:
            self.stats.stall_time += t - self._t_live
        self._t_live = t
        stall.update(t, x, y, x_d, y_d)
        stall.filter_active(t, self.shield.nominal_filtered)
        stall.event(t, reason is not None)
        if stall.begins(t):
            self.stats.stalls += 1
            self.stats.last_stall = stall.why
            if self.config.stall_brake_time > 0.0:
                # Stand still until the replan the stall asks for takes effect: the planner
                # plans it from the robot held where it is (wmr_planner.replanning).
                self._brake_until = t + self.config.stall_brake_time
                self.learner.cancel()
            if reason not in ('first', 'resume', 'replan'):
                return 'stall'
        return reason

    def braking(self, t: float) -> bool:
        """Whether the robot stands after a stall at clock time ``t`` (``stall_brake_time``).

        From a stall's first tick until the next trajectory takes effect (a replan's switch,
        a new trajectory, a stop), for at most ``stall_brake_time``: the nominal command is
        zero, and it passes through the bias compensation and the safety filter as every
        command does (the filter still moves the robot away from what closes on it). The
        critic does not learn from it.
        """
        return t < self._brake_until

    def _stall_report(self, t: float, tau: float, error: tuple[float, float, float],
                      h: float) -> TickResult:
        """Report a stall on a tick without another event: brake, or send the held command.

        With ``stall_brake_time`` the stall's event sends the filtered zero command
        (:meth:`braking`); without, detecting a stall does not change what the robot does.
        """
        if self.braking(t):
            command, feasible = self._send(0.0, 0.0)
            infeasible = not feasible
        else:
            command = self._held if self._held is not None else (0.0, 0.0)
            infeasible = self._held_infeasible
        event = self._event(t, tau, 'stall', command, error, h, 0.0, 0.0, 0.0, infeasible)
        return TickResult(command, event, None, error, h)

    def _accumulate_cost(self, t: float, a: float, b: float, c: float, h: float,
                         v_d: float, w_d: float) -> None:
        """Add the last tick to the accumulated cost of what the robot executed (trapezoid)."""
        cfg = self.config
        q, r = cfg.Q, cfg.R
        v_mm = self._applied[0] - v_d
        w_mm = self._applied[1] - w_d
        cost = (q[0] * a * a + q[1] * b * b + q[2] * c * c
                + r[0] * v_mm * v_mm + r[1] * w_mm * w_mm)
        if cfg.use_barrier:
            cost += self.barrier.barrier_cost(h)
        if self._cost_prev is not None and self._t_prev is not None:
            self.stats.cost += 0.5 * (self._cost_prev + cost) * (t - self._t_prev)
        self._cost_prev = cost

    def step(self, t: float, pose: Sequence[float]) -> TickResult:
        """Process one odometry sample: the robot pose ``(x, y, theta)`` at clock time ``t``.

        Returns a :class:`TickResult`; ``command`` is not None only at an event (send it and
        hold it until the next one).
        """
        if self._pending_switch is not None and t - self.t0 >= self._pending_switch[0].t[0]:
            self._switch_now()
        if self.state == 'waiting_for_reference':
            return TickResult()
        if self.state == 'done':
            return self._parked(t, pose)
        traj = self.trajectory
        assert traj is not None
        x, y, theta = float(pose[0]), float(pose[1]), float(pose[2])
        tau = t - self.t0
        if self.state == 'stopped':
            self.state = 'tracking'
        if tau >= self._duration:
            return self._approach(t, tau, x, y, theta)
        self._approaching = False
        # The safety constraints at the measured pose; the policy sees the filtered pose.
        shield = self.shield
        shield.build(pose, tau)
        x_m, y_m, th_m = x, y, theta
        x, y, theta = shield.observe(t, (x, y, theta), self._sent)
        cfg = self.config
        lim = self.limits
        (x_d, y_d, th_d), (v_d, w_d) = traj.sample_scalar(tau)
        if not (lim.v_min <= v_d <= lim.v_max and lim.omega_min <= w_d <= lim.omega_max):
            self.stats.u_steady_clipped += 1
            v_d = min(max(v_d, lim.v_min), lim.v_max)
            w_d = min(max(w_d, lim.omega_min), lim.omega_max)
        # Error (3) in the reference frame at the observer's pose (the policy's input); the
        # reported error (events, TickResult) is (3) at the measured pose, the odometry, so a
        # bag's events agree with its odometry whatever the observer does (it lags whenever
        # a command takes effect later than predicted, noise or not).
        a, b, c = reference_frame_error_scalar(x, y, theta, x_d, y_d, th_d)
        error = (x_m - x_d, y_m - y_d, wrap_scalar(th_m - th_d))
        # The lane (15): signed cross-track distance d and heading psi relative to the lane.
        if self._lane is not None:
            d, th_lane = self._lane.project(x, y, tau)
            psi = wrap_scalar(theta - th_lane)
        else:
            d, psi = b, c
        h = self.barrier.h_cbf(d)
        st = self.stats
        st.ticks += 1
        if h < st.min_h_cbf:
            st.min_h_cbf = h
        vbar, f1 = ubar_scalar(lim.v_min, lim.v_max, v_d, cfg.ubar_floor)
        wbar, f2 = ubar_scalar(lim.omega_min, lim.omega_max, w_d, cfg.ubar_floor)
        if f1 or f2:
            st.ubar_floored += 1
        self._accumulate_cost(t, a, b, c, h, v_d, w_d)
        self._t_prev = t

        if cfg.mode == 'kanayama':
            v, w = kanayama_control(x, y, theta, x_d, y_d, th_d, v_d, w_d, self.kanayama_gains)
            first = self._resume_reason or 'trigger'
            self._resume_reason = ''
            command, feasible = self._send(v, w)
            first = self._liveness(t, first, x_m, y_m, x_d, y_d) or first
            if self.braking(t):
                command, feasible = self._send(0.0, 0.0)
            event = self._event(t, tau, first, command, error, h, 0.0, 0.0, 0.0,
                                not feasible)
            return TickResult(command, event, None, error, h)

        critic = self.critic
        braking = self.braking(t)
        learning = cfg.learning and not braking
        if learning and self._held is not None:
            # Raw sample for the learner (deferred to events): s = applied - u_steady(t).
            applied = self._applied
            self.learner.sample(t, a, b, c, d, psi, vbar, wbar, applied[0] - v_d,
                                applied[1] - w_d)
        # Policy now, eq. (22)-(24), and the threshold of eq. (25).
        g_v, g_w, v_now, w_now, thr_sq = self.policy_now(a, b, c, v_d, w_d, vbar, wbar, d,
                                                         psi)
        if braking:
            v_now = w_now = 0.0
        running = math.nan
        decided, mismatch_sq = self._decide(t, v_now, w_now, thr_sq)
        reason = self._liveness(t, decided, x_m, y_m, x_d, y_d)
        if not braking and self.braking(t):   # a stall begins: brake from this event on
            braking, learning = True, False
            v_now = w_now = 0.0
        if reason is None:
            return TickResult(None, None, None, error, h, math.sqrt(mismatch_sq),
                              math.sqrt(thr_sq), running)
        if decided is None:
            return self._stall_report(t, tau, error, h)

        # An event: the learning of the interval (27)-(29), then the command (24) at W(t_k^+).
        residual = 0.0
        if learning:
            residual = self.learner.event(critic.w)
            g_v, g_w, v_now, w_now, _ = self.policy_now(a, b, c, v_d, w_d, vbar, wbar, d, psi)
        if self.probing.enabled and not braking:
            p_v, p_w = self.probing(tau)
            v_now += p_v
            w_now += p_w
        command, feasible = self._send(v_now, w_now)
        event = self._event(t, tau, reason, command, error, h, math.sqrt(mismatch_sq),
                            math.sqrt(thr_sq), residual, not feasible)
        if learning:
            applied = self._applied
            self.learner.start(t, a, b, c, d, psi, vbar, wbar, applied[0] - v_d,
                               applied[1] - w_d)
        value = critic.value_eps(a, b, c) + (self.barrier.bound(h) if cfg.use_barrier else 0.0)
        crec = CriticRecord(event.index, t, tuple(critic.w), residual, value,
                            critic.weight_drift())
        return TickResult(command, event, crec, error, h, event.mismatch, event.threshold,
                          running)

    def _approach(self, t: float, tau: float, x: float, y: float, theta: float) -> TickResult:
        """After the end of the trajectory: drive on to its end pose (module ``liveness``).

        Until the odometry is within ``goal_tolerance`` of the end position, or
        ``arrival_timeout`` has passed since the end; then the 'end' event. The go-to-point
        command passes through the bias compensation and the safety filter, and is sent by
        the same trigger (smallest threshold gamma, held by ``min_inter_event_time``; every
        tick in the modes 'periodic' and 'kanayama'). No learning, no cost.
        """
        traj = self.trajectory
        assert traj is not None
        x_e, y_e, th_e = (float(v) for v in traj.states[-1])
        live = self.liveness
        distance = math.hypot(x - x_e, y - y_e)
        if not self._approaching:
            self._approaching = True
            self.learner.cancel()
            self._cost_prev = None
            self.stall.clear_progress()
        if distance <= live.goal_tolerance or tau - self._duration >= live.arrival_timeout:
            return self._finish(t, tau, x, y, theta, distance <= live.goal_tolerance)
        shield = self.shield
        shield.build((x, y, theta), tau)
        # The observer keeps estimating the bias; the law and the arrival test use the
        # odometry itself (its error, 5 mm, is a tenth of goal_tolerance).
        shield.observe(t, (x, y, theta), self._sent)
        error = (x - x_e, y - y_e, wrap_scalar(theta - th_e))
        d = (self._lane.project(x, y, tau)[0] if self._lane is not None
             else reference_frame_error_scalar(x, y, theta, x_e, y_e, th_e)[1])
        h = self.barrier.h_cbf(d)
        st = self.stats
        st.ticks += 1
        if h < st.min_h_cbf:
            st.min_h_cbf = h
        self._t_prev = t
        v_now, w_now = go_to_point(x, y, theta, x_e, y_e, self.limits, *self._approach_gains)
        if self.braking(t):
            v_now = w_now = 0.0
        gamma = self.config.gamma
        thr_sq = gamma * gamma
        if self.config.mode == 'kanayama':
            reason: str | None = self._resume_reason or 'trigger'
            self._resume_reason = ''
            mismatch_sq = 0.0
        else:
            reason, mismatch_sq = self._decide(t, v_now, w_now, thr_sq)
        decided = reason
        reason = self._liveness(t, reason, x, y, x_e, y_e)
        if self.braking(t):
            v_now = w_now = 0.0
        if reason is None:
            return TickResult(None, None, None, error, h, math.sqrt(mismatch_sq), gamma)
        if decided is None:
            return self._stall_report(t, tau, error, h)
        command, feasible = self._send(v_now, w_now)
        event = self._event(t, tau, reason, command, error, h, math.sqrt(mismatch_sq), gamma,
                            0.0, not feasible)
        return TickResult(command, event, None, error, h, event.mismatch, gamma)

    def _parked(self, t: float, pose: Sequence[float]) -> TickResult:
        """After the 'end' event: the robot stands, and the safety filter still guards it.

        A moving obstacle can close on a robot at rest: when the command held since the end
        would leave the safe set, or a moving obstacle breaks (S) at rest
        (``SafetyFilter.stop_unsafe``), an event with reason ``'safety'`` sends what the
        filter makes of a zero nominal command (it moves the robot away: the QP, or its best
        effort, docs/safety.md), again whenever that moves by ``gamma``; once rest has been
        safe for ``PARKED_RELEASE`` (0.5 s), one more event sends zero. No learning,
        no cost, no tick counted (the run's figures end with the trajectory). Without the
        filter: nothing, as before.
        """
        shield = self.shield
        if shield.filter is None:
            return TickResult()
        tau = t - self.t0
        shield.build((float(pose[0]), float(pose[1]), float(pose[2])), tau)
        held = self._held if self._held is not None else (0.0, 0.0)
        nan3 = (math.nan, math.nan, math.nan)
        at_rest = held == (0.0, 0.0)
        gamma = self.config.gamma
        unsafe = shield.held_is_unsafe(held)          # counted once per tick
        if unsafe or shield.filter.stop_unsafe:
            self._rest_after = t + PARKED_RELEASE
            v_t, w_t = shield.target(0.0, 0.0)
            # The held command leaves the set: replace it now; unless it is the filter's
            # fallback and still nothing is admissible: then, as _decide, it is re-sent like
            # a trigger (moved by gamma, min_inter_event_time after the last event).
            replace = unsafe and not (self._held_infeasible and not shield.last_feasible)
            moved = (held[0] - v_t) ** 2 + (held[1] - w_t) ** 2 >= gamma * gamma
            due = t - self._t_k >= self.rule.min_inter_event_time - 1e-9
            if not (replace or (moved and due)):
                return TickResult()
            command, feasible = self._send(0.0, 0.0)
        elif not at_rest and t >= self._rest_after and not shield.held_is_unsafe((0.0, 0.0)):
            command, feasible = (0.0, 0.0), True
            self._held = self._applied = self._sent = command
            self._held_infeasible = False
        else:
            return TickResult()
        event = self._event(t, tau, 'safety', command, nan3, math.nan, 0.0, 0.0, 0.0,
                            not feasible)
        return TickResult(command, event, None, None)

    def policy_now(self, a: float, b: float, c: float, v_d: float, w_d: float, vbar: float,
                   wbar: float, d: float, psi: float) -> tuple[float, float, float, float, float]:
        """Return the control the critic gives now and the squared threshold of eq. (25).

        ``G^T grad V`` of eq. (26) with the current weights: ``W^T Phi`` at ``eps = (a, b,
        c)`` plus ``B_bound`` at the lane point, which reaches the input only through the
        speed, ``sin(psi) dB_bound/dd`` (``d`` the signed cross-track distance, ``psi`` the
        heading relative to the lane there); then the command ``u_now = u_steady + u_mm`` of
        eq. (22)/(24) with ``ubar = (vbar, wbar)`` of (18), and the threshold of the
        configured trigger form.

        Returns
        -------
        (g_v, g_w, v_now, w_now, threshold_sq) : tuple of floats
        """
        g_v, g_w = self.critic.control_gradient(a, b, c)
        if self.config.use_barrier:
            g_v += math.sin(psi) * self.barrier.lateral_slope(d)
        r_v, r_w = self.config.R
        v_mm, w_mm = saturated_policy_scalar(g_v, g_w, vbar, wbar, r_v, r_w)
        return g_v, g_w, v_d + v_mm, w_d + w_mm, self.rule.threshold_sq(g_v, g_w)

    def evaluate_trigger(self, a: float, b: float, c: float, v_d: float, w_d: float,
                         vbar: float, wbar: float, d: float, psi: float,
                         elapsed: float) -> str | None:
        """One evaluation of the trigger (25) against the held command, as :meth:`step` does.

        The per-tick cost of the event-triggered scheme beyond sampling the reference (the
        benchmark times it). Returns the event reason or None; needs a held command.
        """
        held = self._held
        if held is None:
            raise ValueError('evaluate_trigger needs a held command (call step first)')
        if self.shield.held_is_unsafe(held):
            return 'safety'
        _, _, v_now, w_now, thr_sq = self.policy_now(a, b, c, v_d, w_d, vbar, wbar, d, psi)
        v_t, w_t = self.shield.target(v_now, w_now)
        mismatch_sq = (held[0] - v_t) ** 2 + (held[1] - w_t) ** 2
        return self.rule.check(mismatch_sq, thr_sq, elapsed)

    def _finish(self, t: float, tau: float, x: float, y: float, theta: float,
                arrived: bool) -> TickResult:
        traj = self.trajectory
        assert traj is not None
        x_e, y_e, th_e = (float(v) for v in traj.states[-1])
        _, d, c = reference_frame_error_scalar(x, y, theta, x_e, y_e, th_e)
        ex, ey = x - x_e, y - y_e
        if self._lane is not None:
            d = self._lane.project(x, y, tau)[0]
        h = self.barrier.h_cbf(d)
        self.state = 'done'
        st = self.stats
        st.arrived = arrived
        st.arrival_distance = math.hypot(ex, ey)
        st.arrival_delay = tau - self._duration
        if self.stall.stalled and self._t_live is not None:
            st.stall_time += t - self._t_live
        self.stall.reset()
        event = self._event(t, tau, 'end', (0.0, 0.0), (ex, ey, c), h, 0.0, 0.0, 0.0)
        self._held = self._applied = self._sent = (0.0, 0.0)
        self._approaching = False
        self.learner.cancel()
        return TickResult((0.0, 0.0), event, None, (ex, ey, c), h)

    def stop(self, t: float) -> TickResult:
        """Send a zero command now (reason ``'stop'``), e.g. on stale or invalid odometry.

        Only while tracking (otherwise nothing is sent). The Bellman interval is dropped and
        the next :meth:`step` fires an event with reason ``'resume'``.
        """
        if self.state != 'tracking':
            return TickResult()
        self.state = 'stopped'
        tau = t - self.t0
        nan3 = (math.nan, math.nan, math.nan)
        event = self._event(t, tau, 'stop', (0.0, 0.0), nan3, math.nan, 0.0, 0.0, 0.0)
        self._held = None
        self._applied = self._sent = (0.0, 0.0)
        self.shield.observer.reset(keep_bias=True)
        self._t_prev = None
        self._cost_prev = None
        self._resume_reason = 'resume'
        self.learner.cancel()
        if self.stall.stalled and self._t_live is not None:
            self.stats.stall_time += t - self._t_live
        self.stall.reset()
        self._t_live = None
        return TickResult((0.0, 0.0), event, None, None)
